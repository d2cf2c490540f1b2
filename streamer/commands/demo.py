"""`artistream demo`: generate a synthetic sequence, run the streaming estimator on it with a Rerun
recording, print the errors against ground truth and how to open the recording. No data, network or
GPU needed."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from streamer.cli import add_config_arguments
from streamer.commands.synth import image_size


def add_arguments(p) -> None:
    p.add_argument("--out", default="out/demo", help="folder for the sequence, results and recording")
    p.add_argument("--scene", default="kitchen", choices=("kitchen", "lab", "office", "storage"))
    p.add_argument("--preset", default="easy", choices=("easy", "hard"))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--frames", type=int, default=450, help="length of the generated sequence")
    p.add_argument("--size", type=image_size, default=(640, 480), metavar="WxH", help="image size")
    p.add_argument("--poses", default="gt", help="gt | kiss-icp | open3d")
    p.add_argument("--hands", choices=("auto", "oracle", "skin", "deeplab"))
    p.add_argument("--tracker", choices=("lk", "cotracker3"))
    p.add_argument("--no-rerun", action="store_true", help="do not save a recording")
    add_config_arguments(p)


def main(args) -> int:
    from streamer.commands.run import config_from_args, run_sequence
    from streamer.evaluation import Outcome, format_summary, score_sequence, summarize
    from streamer.sources import open_source
    from streamer.synth import generate

    cfg = config_from_args(args)
    out = Path(args.out)
    seq = out / f"{args.scene}_{args.preset}_{args.seed}"  # generate() overwrites only what artistream wrote
    print(f"demo: generating a synthetic {args.preset} '{args.scene}' sequence ({args.frames} frames, "
          f"{args.size[0]}x{args.size[1]}) in {seq}", flush=True)
    generate(seq, scene=args.scene, preset=args.preset, seed=args.seed, frames=args.frames,
             size=args.size, progress=not args.quiet)
    rrd = out / "demo.rrd"
    run_args = argparse.Namespace(**{**vars(args), "seq": str(seq), "playback": "fast",
                                     "rerun": "none" if args.no_rerun else f"save:{rrd}",
                                     "results": str(out / "results.json"), "start": 0, "frames": None,
                                     "strict": False})
    print(f"demo: running the streaming estimator (poses: {args.poses}, tracker: {cfg.tracking.backend}, "
          f"hands: {cfg.hands.detector})", flush=True)
    results = run_sequence(run_args, cfg).results
    source = open_source(seq)
    rows, _ = score_sequence(results, source.gt, scene=args.scene)
    print(f"\n{results['frames']} frames at {results['timing']['fps']:.1f} fps "
          f"({results['timing']['fps'] / 15:.1f}x real time at 15 Hz)")
    for r in rows:
        if r.outcome is Outcome.SPURIOUS:
            print(f"  segment [{r.pred_start}, {r.pred_end}] matches no interaction")
        elif r.outcome is Outcome.MISSED:
            print(f"  {r.object:<14} true {r.gt_type:<9} missed ({r.cause})")
        elif not r.has_estimate:
            print(f"  {r.object:<14} true {r.gt_type:<9} estimate {r.outcome} ({r.cause}; segment IoU {r.iou:.2f})")
        else:
            d = f", d = {r.d_m * 100:.1f} cm" if r.d_m == r.d_m else ""
            print(f"  {r.object:<14} true {r.gt_type:<9} estimated {r.pred_type:<9} "
                  f"θ_err = {r.theta_err_deg:.1f}°{d}  (segment IoU {r.iou:.2f})")
    for a in results["articulations"]:
        if a["status"] != "ok":
            print(f"  segment {a['segment']}: {a['status']}")
    print(format_summary(summarize(rows)))
    print(f"\nresults: {out / 'results.json'}")
    if not args.no_rerun:
        rerun = Path(sys.executable).with_name("rerun")
        print(f"recording: {rrd}\nopen it with: {rerun if rerun.exists() else 'rerun'} {rrd}")
    return 0
