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
from streamer.formats import MaskRecording
from streamer.playback import Playback, Skipped, parse_playback
from streamer.poses.base import PoseEstimate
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
    p.add_argument("--record-exclusion", metavar="PATH.npz", help="save the mask of pixels each frame's "
                   "odometry was told to ignore (hand, moving part), for `odometry --exclude PATH.npz`")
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
    T_wc: np.ndarray  # (N, 4, 4) the provider's poses of them (NaN where unknown)
    maps: np.ndarray  # (N,) int, the map each pose is in (-1 where unknown)


class SegmentMaps:
    """Keeps each segment in one world. Odometry that lost track restarts in a new map (and may later
    join an older one), and poses of different maps are not registered to each other: a segment's
    tracks lifted through both would mix two worlds. So the open segment keeps the map of its first
    frame with a pose, and a frame whose pose is in another map is shown but not used for estimation
    (SPEC §9), like a frame without a pose. `of_segment` gives each segment's map: the world its axes
    are in. Not guarded: a map change within the pre-roll frames a segment reaches back over."""

    def __init__(self):
        self.of_segment: dict[int, int] = {}
        self._segment: int | None = None

    def pose(self, pose: PoseEstimate) -> PoseEstimate:
        """`pose` as the estimator may use it for the open segment."""
        m = self.of_segment.get(self._segment) if self._segment is not None else None
        if pose.T_wc is not None and m is not None and pose.map != m:
            return PoseEstimate(None, f"pose in map {pose.map}, the open segment's world is map {m}", pose.map)
        return pose

    def update(self, segment_id: int | None, pose: PoseEstimate) -> None:
        """After the estimator's step on a frame with `pose`: the segment open now, if any."""
        self._segment = segment_id
        if segment_id is not None and segment_id not in self.of_segment and pose.T_wc is not None:
            self.of_segment[segment_id] = pose.map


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
    used_frames, used_T_wc, used_maps = [], [], []
    segment_maps, last_map = SegmentMaps(), 0
    recording = MaskRecording() if getattr(args, "record_exclusion", None) else None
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
            exclude = core = None
            if poses.uses_exclude or recording is not None:
                exclude, core = estimator.exclusion_masks(cfg.odometry.exclude_part_plane) or (None, None)
            if recording is not None and exclude is not None:
                recording.add(item.index, exclude, core)
            if poses.uses_exclude:
                pose = poses(item, exclude=exclude, exclude_core=core)
            else:
                pose = poses(item)
            stages.setdefault("pose", []).append((time.perf_counter() - t0) * 1e3)
            used_frames.append(item.index)
            used_T_wc.append(pose.T_wc if pose.T_wc is not None else np.full((4, 4), np.nan))
            used_maps.append(pose.map if pose.T_wc is not None else -1)
            if pose.T_wc is not None and pose.map != last_map:
                log.warning("frame %d: odometry continues in map %d (was %d)", item.index, pose.map, last_map)
                sink.warn(f"frame {item.index}: odometry continues in map {pose.map} (was {last_map})", item.index)
                last_map = pose.map
            used = segment_maps.pose(pose)
            frame = item.with_pose(used.T_wc)
            if used.T_wc is None:
                no_pose += 1
                if no_pose <= 3 or no_pose % 100 == 0:
                    log.warning("frame %d has no pose (%s): shown, not used for estimation", frame.index, used.reason)
                sink.warn(f"frame {frame.index}: no pose ({used.reason})", frame.index)
            out = estimator.step(frame)
            segment_maps.update(out.segment_id, used)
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
        "articulations": [{**r.to_json(), "map": segment_maps.of_segment.get(r.id, 0)} for r in estimator.results],
        "timing": {"fps": frames / wall if wall > 0 else 0.0, "per_stage_ms": stage_stats(stages)},
    }
    if interrupted:
        results["interrupted"] = True
    try:
        if args.results:  # before the sink closes: closing a served viewer may wait for the user
            write_json_atomic(Path(args.results), results)
        if recording is not None:
            recording.save(args.record_exclusion)
    finally:
        if interrupted and hasattr(sink, "wait_on_close"):
            sink.wait_on_close = False  # the user already pressed Ctrl-C once
        sink.close()
    if interrupted:
        raise KeyboardInterrupt
    return RunOutput(results, np.asarray(used_frames, int), np.asarray(used_T_wc).reshape(-1, 4, 4),
                     np.asarray(used_maps, int))


def main(args) -> int:
    results = run_sequence(args).results
    n_ok = sum(a["status"] == "ok" for a in results["articulations"])
    print(f"{results['sequence']}: {results['frames']} frames at {results['timing']['fps']:.1f} fps, "
          f"{len(results['articulations'])} segments ({n_ok} estimated), {results['skipped_frames']} skipped, "
          f"{results['dropped_frames']} dropped" + (f"; results: {args.results}" if args.results else ""))
    return 0
