"""The frame loop of `artistream run`, as one object that reads top to bottom.

    Runner.from_args(args, cfg)   source, pose provider, estimator, sink, playback: built in one place
        .run()                    per frame: next item → skipped? → pose → estimator step → sink →
                                  bookkeeping; then the results (also after Ctrl-C, with the segments
                                  finished so far)

Every pose provider is called the same way, `poses(frame, exclusion)`: the `Exclusion` computes the
estimator's masks of what odometry must ignore only when something reads them (an odometry provider,
or `--record-exclusion`), as they cost a few milliseconds a frame.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from estimator.frame import Frame
from estimator.types import StepOutput
from streamer.errors import FrameError, InputError, interruption
from streamer.formats import MaskRecording
from streamer.outputs import check_writable
from streamer.playback import Playback, Skipped, parse_playback
from streamer.poses.base import Exclusion, PoseEstimate
from streamer.results import stage_stats, write_json_atomic

log = logging.getLogger("artistream.run")


@dataclass
class RunOutput:
    results: dict  # the results JSON
    frames: np.ndarray  # (N,) indices of the processed frames
    T_wc: np.ndarray  # (N, 4, 4) the provider's poses of them (NaN where unknown)
    maps: np.ndarray  # (N,) int, the map each pose is in (-1 where unknown)


@dataclass
class RunOptions:
    """What `run` does around the estimator, from its flags and config."""

    poses: str = "gt"  # the --poses spec, as the results name it
    strict: bool = False  # a corrupt frame, or frames dropped in realtime playback, are fatal
    quiet: bool = False  # no progress bar
    results: str | None = None  # write the results JSON here
    record_exclusion: str | None = None  # save the masks odometry was told to ignore here (.npz)
    exclude_part_plane: bool = True  # odometry ignores the moving part's plane region, not only its hull


class SegmentMaps:
    """Keeps each segment in one world. Odometry that lost track restarts in a new map (and may later
    join an older one), and poses of different maps are not registered to each other: a segment's
    tracks lifted through both would mix two worlds. So the open segment keeps the map of its first
    frame with a pose, and a frame whose pose is in another map is shown but not used for estimation,
    like a frame without a pose. `of_segment` gives each segment's map: the world its axes are in.
    Not guarded: a map change within the pre-roll frames a segment reaches back over."""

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


class Trajectory:
    """The provider's poses of the processed frames, what `RunOutput` returns (unknown: NaN, map -1)."""

    def __init__(self):
        self.frames: list[int] = []
        self.T_wc: list[np.ndarray] = []
        self.maps: list[int] = []

    def add(self, index: int, pose: PoseEstimate) -> None:
        known = pose.T_wc is not None
        self.frames.append(index)
        self.T_wc.append(pose.T_wc if known else np.full((4, 4), np.nan))
        self.maps.append(pose.map if known else -1)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return (np.asarray(self.frames, int), np.asarray(self.T_wc).reshape(-1, 4, 4),
                np.asarray(self.maps, int))


class Throttle:
    """For a warning that may repeat every frame: True the first `first` times, then every `every`-th."""

    def __init__(self, first: int = 3, every: int = 100):
        self.first, self.every, self.count = first, every, 0

    def __call__(self) -> bool:
        self.count += 1
        return self.count <= self.first or self.count % self.every == 0


class Runner:
    """One sequence through the estimator: `source` played back by `playback`, posed by `poses`,
    estimated by `estimator` (`ArtiStream`), shown by `sink`."""

    def __init__(self, source, poses, estimator, sink, playback: Playback, options: RunOptions | None = None):
        self.source, self.poses, self.estimator = source, poses, estimator
        self.sink, self.playback, self.options = sink, playback, options or RunOptions()
        self.stages: dict[str, list[float]] = {}  # milliseconds per frame, by stage
        self.frames = 0
        self.skipped = {"corrupt": 0, "missing": 0}  # frames skipped, by FrameError kind
        self.last: Frame | None = None  # the last frame the estimator stepped on
        self.trajectory = Trajectory()
        self.segment_maps, self.map = SegmentMaps(), 0
        self.recording = MaskRecording() if self.options.record_exclusion else None
        self.no_pose = Throttle()
        self.interrupted: KeyboardInterrupt | None = None  # Ctrl-C or SIGTERM (`streamer.cli.Terminated`)

    @classmethod
    def from_args(cls, args, cfg, sink=None) -> Runner:
        """`artistream run`'s arguments and config; `sink` replaces the one `--rerun` names."""
        realtime, speed = parse_playback(args.playback)  # before any data is read

        from estimator.pipeline import ArtiStream
        from streamer.poses import make_pose_provider
        from streamer.sinks import open_sink, parse_sink_spec
        from streamer.sources import open_source

        # the outputs are written at the end: a path that cannot be written must not cost the run
        opts = parse_sink_spec(args.rerun)[1] if sink is None else {}
        outputs = {"--results": args.results, "--record-exclusion": getattr(args, "record_exclusion", None),
                   "--rerun save:": opts.get("path")}
        for flag, path in outputs.items():
            if path:
                check_writable(path, flag)

        source = open_source(args.seq, topics=getattr(args, "topic", None), tf_chain=getattr(args, "tf_chain", None))
        if cfg.hands.detector == "oracle" and not source.gt.has_hand_masks:
            raise InputError(f"{args.seq}: --hands oracle needs ground-truth hand masks (hand_masks/), and this "
                             "sequence has none; use --hands skin or auto")
        poses = make_pose_provider(args.poses, source, cfg)
        estimator = ArtiStream.from_config(cfg, has_hand_masks=source.gt.has_hand_masks)
        sink = sink or open_sink(args.rerun, cfg.viz, recording_name=source.name)
        stop = None if args.frames is None else args.start + args.frames
        playback = Playback(source, realtime=realtime, speed=speed, start=args.start, stop=stop)
        options = RunOptions(poses=args.poses, strict=args.strict, quiet=args.quiet, results=args.results,
                             record_exclusion=getattr(args, "record_exclusion", None),
                             exclude_part_plane=cfg.odometry.exclude_part_plane)
        return cls(source, poses, estimator, sink, playback, options)

    def run(self) -> RunOutput:
        """The whole stream, then the results (written when asked). After Ctrl-C or SIGTERM the results of
        the segments finished so far are written and the sink closed, then the interrupt is raised again."""
        t_start = time.perf_counter()
        bar = tqdm(total=len(self.playback.indices), unit="frame", disable=True if self.options.quiet else None,
                   desc=self.source.name)
        try:
            self.sink.start(self.source)  # inside: a signal while the viewer starts still closes it
            for item in self.playback:
                bar.update(1)
                if isinstance(item, Skipped):
                    self._skip(item)
                    continue
                t0 = time.perf_counter()
                pose = self._pose(item)
                self.last = frame = item.with_pose(pose.T_wc)
                out = self.estimator.step(frame)
                self.segment_maps.update(out.segment_id, pose)
                self._log(frame, out, t0)
                self.frames += 1
            self._end_of_stream()
        except BaseException as e:
            self.interrupted = interruption(e)
            if self.interrupted is None:
                bar.close()
                self.sink.close()
                raise
            log.warning("interrupted: writing the results of the segments finished so far")
        bar.close()
        return self._close(self.results(time.perf_counter() - t_start))

    # -- the steps of a frame ---------------------------------------------------------------------
    def _skip(self, item: Skipped) -> None:
        """A frame that could not be decoded: fatal with --strict, else counted and warned about."""
        if self.options.strict:
            raise item.error
        self.skipped[item.error.kind] = self.skipped.get(item.error.kind, 0) + 1
        self._warn(item.index, f"{item.error} (frame {item.index} skipped)",
                   f"frame {item.index} skipped: {item.error}")

    def _pose(self, frame: Frame) -> PoseEstimate:
        """The provider's pose of `frame`, kept for `RunOutput`; returned as the open segment may use it
        (`SegmentMaps`): None with the reason where it cannot."""
        t0 = time.perf_counter()
        exclusion = Exclusion.lazy(lambda: self.estimator.exclusion_masks(self.options.exclude_part_plane))
        pose = self.poses(frame, exclusion)
        if self.recording is not None and exclusion.mask is not None:
            self.recording.add(frame.index, exclusion.mask, exclusion.core)
        self._time("pose", t0)
        self.trajectory.add(frame.index, pose)
        if pose.T_wc is not None and pose.map != self.map:
            message = f"frame {frame.index}: odometry continues in map {pose.map} (was {self.map})"
            self._warn(frame.index, message, message)
            self.map = pose.map
        used = self.segment_maps.pose(pose)
        if used.T_wc is None:
            self._warn(frame.index, f"frame {frame.index} has no pose ({used.reason}): shown, not used for "
                       "estimation", f"frame {frame.index}: no pose ({used.reason})", self.no_pose)
        return used

    def _log(self, frame: Frame, out: StepOutput, t0: float) -> None:
        """The sink, then the frame's timings (its stages and the whole frame since `t0`)."""
        t1 = time.perf_counter()
        self.sink.log(frame, out)
        self._time("sink", t1)
        for stage, ms in out.timings_ms.items():
            self.stages.setdefault(stage, []).append(ms)
        self._time("frame", t0)

    def _end_of_stream(self) -> None:
        if self.options.strict and self.playback.dropped:
            raise FrameError(f"{self.playback.dropped} frames dropped in realtime playback (--strict)")
        for out in self.estimator.finish():  # a segment still open when the stream ends
            self.sink.log(self.last, out)

    # -- helpers ----------------------------------------------------------------------------------
    def _time(self, stage: str, since: float) -> None:
        self.stages.setdefault(stage, []).append((time.perf_counter() - since) * 1e3)

    def _warn(self, index: int, logged: str, shown: str, throttle: Throttle | None = None) -> None:
        """A warning to the log and to the viewer; with `throttle`, logged only when it says so."""
        if throttle is None or throttle():
            log.warning(logged)
        self.sink.warn(shown, index)

    # -- the end ----------------------------------------------------------------------------------
    def results(self, wall: float) -> dict:
        """The results JSON: what was streamed, each segment's articulation (with the map its axes are
        in) and the timing over `wall` seconds."""
        results = {
            "sequence": self.source.name,
            "frames": self.frames,
            "skipped_frames": sum(self.skipped.values()),
            "skipped_by_kind": dict(self.skipped),
            "dropped_frames": self.playback.dropped,
            "poses": self.options.poses,
            "articulations": [{**r.to_json(), "map": self.segment_maps.of_segment.get(r.id, 0)}
                              for r in self.estimator.results],
            "objects": [{"object_id": o.object_id, "type": o.type, "axis": o.axis.tolist(),
                         "origin": o.origin.tolist(), "segments": list(o.members)}
                        for o in self.estimator.fusion.objects],
            "timing": {"fps": self.frames / wall if wall > 0 else 0.0, "per_stage_ms": stage_stats(self.stages)},
        }
        if self.interrupted is not None:
            results["interrupted"] = True
        return results

    def _close(self, results: dict) -> RunOutput:
        try:
            if self.options.results:  # before the sink closes: closing a served viewer may wait for the user
                write_json_atomic(Path(self.options.results), results)
            if self.recording is not None:
                Path(self.options.record_exclusion).parent.mkdir(parents=True, exist_ok=True)
                self.recording.save(self.options.record_exclusion)
        finally:
            if self.interrupted is not None:
                self.sink.wait_on_close = False  # the user already asked to stop
            self.sink.close()
        if self.interrupted is not None:
            raise self.interrupted
        return RunOutput(results, *self.trajectory.arrays())
