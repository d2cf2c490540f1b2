"""`artistream bench`: the speed, latency and memory figures, measured in one run on this machine, written as
JSON."""

from __future__ import annotations

import argparse
import json
import multiprocessing
import time
from pathlib import Path

import numpy as np

from streamer.cli import add_config_arguments

# The front-end's figure is each frame's fastest of this many runs: other processes on a shared machine
# only ever add time (two single runs of the same code can differ by more than the changes measured).
FRONTEND_REPEATS = 3


def add_arguments(p) -> None:
    p.add_argument("--quick", action="store_true", help="skip the 3000-frame memory run (figures null)")
    p.add_argument("--out", default="out/bench.json", help="JSON figures go here")
    p.add_argument("--data", default="out/bench-data", help="where the generated sequences are kept")
    p.add_argument("--frames", type=int, default=450, help="length of the generated sequence")
    p.add_argument("--preset", choices=("easy", "hard"), default="easy",
                   help="the generated sequence's preset (hard: motion blur, noise, faster camera)")
    add_config_arguments(p)


class RecordingSink:
    """A sink that keeps what the latency figures need and, optionally, the RSS along the stream."""

    wait_on_close = False

    def __init__(self, rss_at=()):
        self.opened, self.first_estimate, self.close_ms = {}, {}, []
        self.rss_at, self.rss = set(rss_at), {}
        self.n = 0

    def start(self, source):
        pass

    def warn(self, message, frame=None):
        pass

    def close(self):
        pass

    def log(self, frame, out):
        from streamer.bench import rss_mb

        self.n += 1
        for e in out.events:
            if e.kind == "opened":
                self.opened[e.segment_id] = out.frame
        if out.estimate is not None and out.segment_id is not None:
            self.first_estimate.setdefault(out.segment_id, out.frame)
        if out.results:
            self.close_ms.append(out.timings_ms.get("backend", 0.0))
        if self.n in self.rss_at:
            self.rss[self.n] = rss_mb()


def _run(seq: Path, cfg, sink=None, **kw):
    from streamer.commands.run import run_sequence

    args = argparse.Namespace(seq=str(seq), poses="gt", playback="fast", rerun="none", results=None, start=0,
                              frames=None, strict=False, quiet=True, config=[], overrides=[])
    for k, v in kw.items():
        setattr(args, k, v)
    t0 = time.perf_counter()
    out = run_sequence(args, cfg, sink=sink)
    return out.results, time.perf_counter() - t0


def _memory_run(seq: str, files: list[str], overrides: list[str]) -> dict:
    """In a fresh process, so that peak RSS is this run's alone (its allocator tuned as `artistream`'s)."""
    from streamer.allocator import keep_freed_memory
    from streamer.bench import peak_rss_mb
    from streamer.config import load_config

    keep_freed_memory()
    sink = RecordingSink(rss_at=(1, 1000, 2000, 3000))
    results, wall = _run(Path(seq), load_config(files, overrides), sink=sink)
    return {"frames": results["frames"], "fps": results["frames"] / wall, "rss_mb": sink.rss,
            "peak_rss_mb": peak_rss_mb()}


def main(args) -> int:
    from streamer.bench import decode_bench, loop_sequence
    from streamer.bench_backend import backend_bench
    from streamer.bench_frontend import bench_frontend
    from streamer.commands.run import config_from_args
    from streamer.config import to_dict
    from streamer.sources.arti4d import Arti4DSequence
    from streamer.synth import generate

    cfg = config_from_args(args)
    data = Path(args.data)
    seq = data / ("bench_kitchen" if args.preset == "easy" else f"bench_kitchen_{args.preset}")
    say = (lambda *a: None) if args.quiet else (lambda *a: print("bench:", *a, flush=True))
    if not (seq / "rgb").is_dir() or len(list((seq / "rgb").glob("*.jpg"))) != args.frames:
        say(f"generating {args.frames} frames at 640x480 in {seq}")
        generate(seq, scene="kitchen", preset=args.preset, seed=0, frames=args.frames, size=(640, 480),
                 progress=not args.quiet)
    fig: dict = {"machine": {"cpus": multiprocessing.cpu_count()}, "sequence": str(seq), "frames": args.frames,
                 "config": to_dict(cfg)}

    say("decode + associate (fast playback)")
    fig["decode"] = decode_bench(seq)

    say(f"front-end per frame, 300 tracks, {FRONTEND_REPEATS} runs")
    fig["frontend"] = bench_frontend(Arti4DSequence(seq), cfg, tracks=300, repeats=FRONTEND_REPEATS)

    say("estimator, ground-truth poses, Rerun off")
    sink = RecordingSink()
    res, wall = _run(seq, cfg, sink=sink)
    fps_gt = res["frames"] / wall
    fig["per_stage_ms"] = res["timing"]["per_stage_ms"]
    fig["first_estimate_frames"] = [sink.first_estimate[s] - sink.opened[s]
                                    for s in sink.opened if s in sink.first_estimate]
    fig["close_latency_s"] = float(np.max(sink.close_ms) / 1e3) if sink.close_ms else None

    say("estimator, ground-truth poses, saving a Rerun recording")
    res_rr, wall_rr = _run(seq, cfg, rerun=f"save:{data / 'bench.rrd'}")
    say("estimator, KISS-ICP odometry")
    res_kiss, wall_kiss = _run(seq, cfg, poses="kiss-icp")
    fig["realtime_factor"] = {"gt": fps_gt / 15, "gt_rerun": res_rr["frames"] / wall_rr / 15,
                              "kiss_icp": res_kiss["frames"] / wall_kiss / 15}
    say("realtime playback at 15 Hz")
    res_live, _ = _run(seq, cfg, playback="realtime")
    fig["realtime_dropped_frames"] = res_live["dropped_frames"]

    say("back-end: incremental iSAM2 vs batch re-solve per chunk")
    fig["backend"] = backend_bench()

    fig["peak_rss_mb"] = fig["rss_growth_mb"] = None
    if not args.quick:
        say("memory over a 3000-frame sequence (fresh process)")
        long_seq = loop_sequence(seq, data / "bench_long", 3000)
        ctx = multiprocessing.get_context("spawn")
        with ctx.Pool(1) as pool:
            mem = pool.apply(_memory_run, (str(long_seq), list(args.config), list(args.overrides)))
        fig["memory_run"] = mem
        fig["peak_rss_mb"] = mem["peak_rss_mb"]
        fig["rss_growth_mb"] = mem["rss_mb"][3000] - mem["rss_mb"][1000]

    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(fig, indent=2, default=float))
    rt = fig["realtime_factor"]
    print(f"real-time factor: gt {rt['gt']:.2f}, gt+rerun {rt['gt_rerun']:.2f}, kiss-icp {rt['kiss_icp']:.2f} "
          f"(targets 2, 1.3, 1); realtime playback dropped {fig['realtime_dropped_frames']} frames")
    fe = fig["frontend"]["per_stage_ms"]["frontend"]
    print(f"front-end per frame in interactions, 300 tracks: median {fe['median']:.1f} ms, p95 {fe['p95']:.1f} ms "
          f"(target: median 15 ms; each frame's fastest of {FRONTEND_REPEATS} runs)")
    print(f"decode+associate {fig['decode']['fps']:.0f} frames/s; first estimate after "
          f"{fig['first_estimate_frames']} frames; close latency {fig['close_latency_s']} s")
    b = fig["backend"]
    print("back-end incremental/batch ratio: " + ", ".join(f"{k}: {v['ratio']:.1f}x" for k, v in b.items()
                                                          if isinstance(v, dict) and "ratio" in v))
    if fig["peak_rss_mb"] is not None:
        print(f"peak RSS {fig['peak_rss_mb']:.0f} MB, growth 1000→3000 frames {fig['rss_growth_mb']:.1f} MB")
    print(f"figures: {args.out}")
    return 0
