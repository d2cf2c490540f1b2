"""Benchmarks behind `artistream bench`: throughput, latency, memory, incremental vs batch.

Every figure comes from one run on this machine; speed is never asserted in tests. `run_bench` runs
them all (docs/benchmarks.md lists the steps); the pieces:

    pipeline   decoding alone, whole-estimator runs, the latency sink, the memory run
    frontend   the front-end alone: per-stage times, and scores against the generator's ground truth
    backend    iSAM2 per chunk vs a batch re-solve, on synthetic world tracks
    memory     RSS now and at peak, the long looped sequence
    sink_cost  what saving a Rerun recording costs per frame
    poses      `fit_poses` on generated pose problems (time per problem, accuracy)
    synth      the generator's throughput against a bare ray cast
    report     the printed summary and the README's table, from the JSON

Imports are lazy: `artistream --help` and the spawned memory run load only what they use.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable
from pathlib import Path

# The front-end's figure is each frame's fastest of this many runs: other processes on a shared machine
# only ever add time (two single runs of the same code can differ by more than the changes measured).
FRONTEND_REPEATS = 3


def pose_providers(seq: Path, data: Path) -> list[tuple[str, str]]:
    """(figure key, --poses value) of the providers timed besides ground truth: a TUM file of the
    sequence's own poses, KISS-ICP and Open3D."""
    import numpy as np

    from streamer.formats import write_tum
    from streamer.sources.arti4d import Arti4DSequence

    src = Arti4DSequence(seq)
    tum = data / f"{seq.name}_gt.tum"
    write_tum(tum, np.asarray(src.timestamps), np.asarray(src.gt.T_wc))
    return [("file", str(tum)), ("kiss_icp", "kiss-icp"), ("open3d", "open3d")]


def run_bench(cfg, data: Path, frames: int = 450, preset: str = "easy", quick: bool = False,
              config_files: list[str] = (), overrides: list[str] = (),
              say: Callable[..., None] = lambda *a: None, progress: bool = False) -> dict:
    """Every figure of `artistream bench`, as the JSON's dict. The sequence is generated into `data`
    unless it is there with `frames` frames; `config_files` and `overrides` are what `cfg` was loaded
    from, for the memory run's fresh process."""
    import numpy as np

    from streamer.bench.backend import backend_bench
    from streamer.bench.frontend import bench_frontend
    from streamer.bench.memory import loop_sequence
    from streamer.bench.pipeline import RecordingSink, decode_bench, memory_run, run_once
    from streamer.bench.poses import bench_fit_poses
    from streamer.config import to_dict
    from streamer.sources.arti4d import Arti4DSequence
    from streamer.synth import generate

    seq = data / ("bench_kitchen" if preset == "easy" else f"bench_kitchen_{preset}")
    if not (seq / "rgb").is_dir() or len(list((seq / "rgb").glob("*.jpg"))) != frames:
        say(f"generating {frames} frames at 640x480 in {seq}")
        generate(seq, scene="kitchen", preset=preset, seed=0, frames=frames, size=(640, 480), progress=progress)
    fig: dict = {"machine": {"cpus": multiprocessing.cpu_count()}, "sequence": str(seq), "frames": frames,
                 "config": to_dict(cfg)}

    say("decode + associate (fast playback)")
    fig["decode"] = decode_bench(seq)

    say(f"front-end per frame, 300 tracks, {FRONTEND_REPEATS} runs")
    fig["frontend"] = bench_frontend(Arti4DSequence(seq), cfg, tracks=300, repeats=FRONTEND_REPEATS)

    say("estimator, ground-truth poses, Rerun off")
    sink = RecordingSink()
    res, wall = run_once(seq, cfg, sink=sink)
    fps_gt = res["frames"] / wall
    fig["per_stage_ms"] = res["timing"]["per_stage_ms"]
    fig["first_estimate_frames"] = [sink.first_estimate[s] - sink.opened[s]
                                    for s in sink.opened if s in sink.first_estimate]
    fig["close_latency_s"] = float(np.max(sink.close_ms) / 1e3) if sink.close_ms else None

    say("estimator, ground-truth poses, saving a Rerun recording")
    res_rr, wall_rr = run_once(seq, cfg, rerun=f"save:{data / 'bench.rrd'}")
    fig["realtime_factor"] = {"gt": fps_gt / 15, "gt_rerun": res_rr["frames"] / wall_rr / 15}
    fig["pose_stage_ms"] = {"gt": fig["per_stage_ms"]["pose"]}
    for key, poses in pose_providers(seq, data):
        say(f"estimator, --poses {poses if key != 'file' else 'FILE.tum'}")
        res, wall = run_once(seq, cfg, poses=poses)
        fig["realtime_factor"][key] = res["frames"] / wall / 15
        fig["pose_stage_ms"][key] = res["timing"]["per_stage_ms"]["pose"]
    say("realtime playback at 15 Hz")
    res_live, _ = run_once(seq, cfg, playback="realtime")
    fig["realtime_dropped_frames"] = res_live["dropped_frames"]

    say("back-end: incremental iSAM2 vs batch re-solve per chunk")
    fig["backend"] = backend_bench()
    say("fit_poses on 120 generated pose problems")
    fig["fit_poses"] = bench_fit_poses(cfg=cfg.graph)

    fig["peak_rss_mb"] = fig["rss_growth_mb"] = None
    if not quick:
        say("memory over a 3000-frame sequence (fresh process)")
        long_seq = loop_sequence(seq, data / "bench_long", 3000)
        ctx = multiprocessing.get_context("spawn")
        with ctx.Pool(1) as pool:
            mem = pool.apply(memory_run, (str(long_seq), list(config_files), list(overrides)))
        fig["memory_run"] = mem
        fig["peak_rss_mb"] = mem["peak_rss_mb"]
        fig["rss_growth_mb"] = mem["rss_mb"][3000] - mem["rss_mb"][1000]
    return fig
