"""`artistream evaluate ROOT`: run every sequence under ROOT, score it with the Arti4D protocol (SPEC §7)."""

from __future__ import annotations

import argparse
import json
import logging
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from streamer.cli import add_config_arguments
from streamer.errors import InputError
from streamer.results import write_json_atomic

log = logging.getLogger("artistream.evaluate")


def add_arguments(p) -> None:
    p.add_argument("root", metavar="ROOT", help="a folder of sequences (any depth)")
    p.add_argument("--out", default="out/evaluate", help="per-sequence results and metrics.json go here")
    p.add_argument("--workers", type=int, default=1, help="sequences run in parallel")
    p.add_argument("--poses", default="gt", help="gt | kiss-icp | open3d (as for run)")
    p.add_argument("--hands", choices=("auto", "oracle", "skin"))
    p.add_argument("--tracker", choices=("lk", "cotracker3"))
    add_config_arguments(p)


def find_sequences(root: Path) -> list[Path]:
    """Folders in the Arti4D raw layout (rgb/ and depth/) or the TUM layout (rgb.txt), sorted. Symbolic
    links are followed (an evaluation folder is often links to sequences stored elsewhere), each real
    folder once; a sequence's own subfolders are not searched."""
    found, seen = [], set()
    for top, dirs, files in os.walk(root, followlinks=True):
        real = os.path.realpath(top)
        if real in seen:  # a link back up the tree, or a second link to the same folder
            dirs[:] = []
            continue
        seen.add(real)
        if ("rgb" in dirs and "depth" in dirs) or "rgb.txt" in files:
            found.append(Path(top))
            dirs[:] = []
        dirs.sort()
    return sorted(found)


def _run_one(seq: Path, args: argparse.Namespace, out: Path):
    from streamer.commands.run import run_sequence

    one = argparse.Namespace(**{**vars(args), "seq": str(seq), "playback": "fast", "rerun": "none",
                                "results": str(out / f"{seq.name}.json"), "start": 0, "frames": None,
                                "strict": False, "quiet": True})
    return run_sequence(one)


def _odometry(seq: Path, source, run, out: Path) -> dict:
    """The estimated trajectory, written next to the results (`out/SEQ.tum`, with its maps: `run
    --poses` reads it back), and its ATE per map when the sequence has ground-truth poses."""
    import numpy as np

    from streamer.formats import write_tum
    from streamer.poses.metrics import per_map

    write_tum(out / f"{seq.name}.tum", np.asarray(source.timestamps)[run.frames], run.T_wc, run.maps)
    row = {"frames": int(len(run.frames)), "no_pose": int((run.maps < 0).sum()), "maps": None}
    if source.gt.T_wc is not None:
        row["maps"] = per_map(run.T_wc, np.asarray(source.gt.T_wc)[run.frames], run.maps)
        log.info("%s: %d frames without a pose; %s", seq.name, row["no_pose"],
                 "; ".join(_describe(m) for m in row["maps"]))
    return row


def _describe(m: dict) -> str:
    """One map's line of the log: its frames, and its ATE when it has one."""
    frames = f"map {m['map']} {m['frames']} frames"
    if m["ate_m"] is None:
        return frames
    return f"{frames} ATE {m['ate_percent']:.2f} % ({m['ate_m'] * 100:.1f} cm), ATE-rot {m['ate_rot_deg']:.2f}°"


def main(args) -> int:
    from streamer.commands.run import config_from_args
    from streamer.evaluation import align_maps, format_summary, score_sequence, summarize
    from streamer.sources import open_source

    config_from_args(args)  # validate before any work
    root, out = Path(args.root), Path(args.out)
    seqs = find_sequences(root)
    if not seqs:
        raise InputError(f"{root}: no sequence found (expected rgb/ and depth/ folders, or rgb.txt)")
    out.mkdir(parents=True, exist_ok=True)
    if args.workers > 1:
        # Workers get the options only: the parsed namespace also holds the command's module (`_module`),
        # which cannot be pickled.
        job = argparse.Namespace(**{k: v for k, v in vars(args).items() if not k.startswith("_")})
        with ProcessPoolExecutor(args.workers) as pool:
            all_results = list(pool.map(_run_one, seqs, [job] * len(seqs), [out] * len(seqs)))
    else:
        all_results = [_run_one(s, args, out) for s in seqs]
    matches, counts, odometry = [], [], {}
    for seq, run in zip(seqs, all_results, strict=True):
        source, results = open_source(seq), run.results
        align = None
        if args.poses != "gt":
            odometry[seq.name] = _odometry(seq, source, run, out)
            if source.gt.T_wc is not None:
                align = align_maps(run.T_wc, source.gt.T_wc[run.frames], run.maps)
        m, c = score_sequence(results, source.gt, scene=seq.parent.name, world_align=align)
        matches += m
        counts.append(c)
        log.info("%s: %d matched of %d predicted / %d true segments", seq.name, c["matched"], c["predicted"],
                 c["ground_truth"])
    summary = summarize(matches, counts)
    summary["sequences"] = [str(s) for s in seqs]
    summary["poses"] = args.poses
    if odometry:
        summary["odometry"] = odometry
    write_json_atomic(out / "metrics.json", summary)
    print(format_summary(summary))
    print(f"metrics: {out / 'metrics.json'}")
    if not args.quiet:
        print(json.dumps(summary["by_difficulty"], indent=1)[:2000])
    return 0
