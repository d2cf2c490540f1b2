"""`artistream run SEQ`: the streaming estimator on one sequence (SPEC §4, §6, §9).

source → playback → pose provider → estimator step → sink, one frame at a time; results JSON at the end
(also after Ctrl-C, with the segments finished so far)."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from streamer.cli import add_config_arguments
from streamer.config import load_config
from streamer.errors import FrameError
from streamer.playback import Playback, Skipped, parse_playback
from streamer.results import stage_stats, write_json_atomic

log = logging.getLogger("artistream.run")


def add_arguments(p) -> None:
    p.add_argument("seq", metavar="SEQ", help="sequence directory (Arti4D raw layout or TUM RGB-D)")
    p.add_argument("--poses", default="gt", help="gt | kiss-icp | open3d | PATH to a trajectory file "
                   "(TUM, Arti4D odom CSV, DROID-SLAM cam_trajectory.csv)")
    p.add_argument("--hands", choices=("auto", "oracle", "skin"), help="hand detector (config hands.detector)")
    p.add_argument("--tracker", choices=("lk", "cotracker3"), help="point tracker (config tracking.backend)")
    p.add_argument("--playback", default="fast", help="fast | realtime[:SPEED]")
    p.add_argument("--rerun", default="none", help="none | spawn | save:PATH | connect[:ADDR] | serve[:PORT]")
    p.add_argument("--results", metavar="PATH", help="write the results JSON (SPEC §6) here")
    p.add_argument("--start", type=int, default=0, help="first frame")
    p.add_argument("--frames", type=int, default=None, help="process at most N frames")
    p.add_argument("--strict", action="store_true", help="a corrupt or missing frame is fatal")
    add_config_arguments(p)


def config_from_args(args):
    """Flags that are config keys become overrides, so they are validated the same way."""
    flags = {"hands.detector": getattr(args, "hands", None), "tracking.backend": getattr(args, "tracker", None)}
    extra = [f"{k}={v}" for k, v in flags.items() if v]
    return load_config(args.config, [*extra, *args.overrides])


@dataclass
class RunOutput:
    results: dict  # SPEC §6
    frames: np.ndarray  # (N,) indices of the processed frames
    T_wc: np.ndarray  # (N, 4, 4) the poses used for them (NaN where unknown)


def run_sequence(args, cfg=None, sink=None) -> RunOutput:
    """Run the estimator on `args.seq`; returns the results (and writes them when asked)."""
    cfg = cfg or config_from_args(args)  # validated before any data is read
    realtime, speed = parse_playback(args.playback)

    from estimator.pipeline import ArtiStream
    from streamer.poses import make_pose_provider
    from streamer.sinks import open_sink
    from streamer.sources import open_source

    source = open_source(args.seq)
    poses = make_pose_provider(args.poses, source, cfg)
    estimator = ArtiStream.from_config(cfg, has_hand_masks=source.gt.has_hand_masks)
    sink = sink or open_sink(args.rerun, cfg.viz, recording_name=source.name)
    stop = None if args.frames is None else args.start + args.frames
    playback = Playback(source, realtime=realtime, speed=speed, start=args.start, stop=stop)

    stages: dict[str, list[float]] = {}
    frames = skipped = no_pose = 0
    frame = None
    used_frames, used_T_wc = [], []
    interrupted = False
    sink.start(source)
    t_start = time.perf_counter()
    bar = tqdm(total=len(playback.indices), unit="frame", disable=args.quiet, desc=source.name)
    try:
        for item in playback:
            bar.update(1)
            if isinstance(item, Skipped):
                if args.strict:
                    raise item.error
                skipped += 1
                log.warning("%s (frame %d skipped)", item.error, item.index)
                sink.warn(f"frame {item.index} skipped: {item.error}", item.index)
                continue
            t0 = time.perf_counter()
            pose = poses(item, exclude=estimator.exclusion_mask() if poses.uses_exclude else None)
            stages.setdefault("pose", []).append((time.perf_counter() - t0) * 1e3)
            frame = item.with_pose(pose.T_wc)
            used_frames.append(frame.index)
            used_T_wc.append(pose.T_wc if pose.T_wc is not None else np.full((4, 4), np.nan))
            if pose.T_wc is None:
                no_pose += 1
                if no_pose <= 3 or no_pose % 100 == 0:
                    log.warning("frame %d has no pose (%s): shown, not used for estimation", frame.index, pose.reason)
                sink.warn(f"frame {frame.index}: no pose ({pose.reason})", frame.index)
            out = estimator.step(frame)
            t1 = time.perf_counter()
            sink.log(frame, out)
            stages.setdefault("sink", []).append((time.perf_counter() - t1) * 1e3)
            for stage, ms in out.timings_ms.items():
                stages.setdefault(stage, []).append(ms)
            stages.setdefault("frame", []).append((time.perf_counter() - t0) * 1e3)
            frames += 1
        if args.strict and playback.dropped:
            raise FrameError(f"{playback.dropped} frames dropped in realtime playback (--strict)")
        for out in estimator.finish():  # a segment still open when the stream ends
            sink.log(frame, out)
    except KeyboardInterrupt:
        interrupted = True
        log.warning("interrupted: writing the results of the segments finished so far")
    except BaseException:
        bar.close()
        sink.close()
        raise
    bar.close()
    wall = time.perf_counter() - t_start
    results = {
        "sequence": source.name,
        "frames": frames,
        "skipped_frames": skipped,
        "dropped_frames": playback.dropped,
        "poses": args.poses,
        "articulations": [r.to_json() for r in estimator.results],
        "timing": {"fps": frames / wall if wall > 0 else 0.0, "per_stage_ms": stage_stats(stages)},
    }
    if interrupted:
        results["interrupted"] = True
    try:
        if args.results:  # before the sink closes: closing a served viewer may wait for the user
            write_json_atomic(Path(args.results), results)
    finally:
        if interrupted and hasattr(sink, "wait_on_close"):
            sink.wait_on_close = False  # the user already pressed Ctrl-C once
        sink.close()
    if interrupted:
        raise KeyboardInterrupt
    return RunOutput(results, np.asarray(used_frames, int), np.asarray(used_T_wc).reshape(-1, 4, 4))


def main(args) -> int:
    results = run_sequence(args).results
    n_ok = sum(a["status"] == "ok" for a in results["articulations"])
    print(f"{results['sequence']}: {results['frames']} frames at {results['timing']['fps']:.1f} fps, "
          f"{len(results['articulations'])} segments ({n_ok} estimated), {results['skipped_frames']} skipped, "
          f"{results['dropped_frames']} dropped" + (f"; results: {args.results}" if args.results else ""))
    return 0
