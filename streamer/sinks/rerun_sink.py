"""The Rerun sink: everything the estimator sees and believes, per frame, on two timelines.

Timelines: `frame` (the stream index) and `time` (the sensor's timestamp). Entity paths are the
constants in `streamer.sinks.blueprint`; the layout there arranges them.

Cost is what decides most choices here. The RGB image goes out as JPEG (cv2, ~3 ms at 640×480), depth
as uint16 millimetres and the coloured cloud only every `depth_every` / `points_every` frames, the hand
mask only while there is one, the 3-D tracks only when the estimator updates them (per chunk), and
growing paths are decimated so that no per-frame message grows with the sequence length.
"""

from __future__ import annotations

import math
import subprocess
import sys
import time
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from estimator.frame import Frame
from estimator.geometry import so3_exp
from estimator.metrics import axis_angle_error, axis_distance
from estimator.types import (
    PRISMATIC,
    REVOLUTE,
    ArticulationResult,
    FrontEndOutput,
    JointEstimate,
    StepOutput,
    WorldTracks,
)
from streamer.config import VizConfig
from streamer.sinks import blueprint as bp
from streamer.sources.base import GroundTruth, GtAxis, Source

# Colours (RGB): dynamic tracks warm, static cool, ground truth green, the hand translucent magenta.
DYNAMIC = (255, 110, 30)
STATIC = (60, 170, 255)
GT_COLOUR = (40, 220, 90)
EST_TRAJ = (255, 200, 0)
HAND_RGBA = (255, 0, 200, 255)
SEGMENT_PALETTE = [
    (230, 60, 60),
    (60, 120, 230),
    (240, 170, 20),
    (170, 70, 220),
    (20, 190, 190),
    (230, 100, 170),
    (130, 180, 40),
    (250, 130, 70),
]

AXIS_LENGTH = 0.6  # m: drawn length of an axis arrow, centred on its origin for revolute joints
FRAME_SCALE = 0.06  # m: the part pose triads along θ
N_POSE_FRAMES = 7  # part pose triads drawn across the θ range
ARTICULATION_PARTS = ("axis", "origin", "frames", "path", "points", "tracks", "gt_axis")
MAX_PATH_POINTS = 500  # a growing camera path is decimated to at most this many vertices
PATH_EVERY = 5  # frames between updates of the growing camera paths


def _is_pose(T: np.ndarray | None) -> bool:
    return T is not None and bool(np.all(np.isfinite(T)))


def _metric(fn, *args) -> float:
    """A SPEC §7 metric, NaN (not logged) for a degenerate axis rather than an exception mid-stream."""
    try:
        return fn(*args)
    except ValueError:
        return float("nan")


def joint_motion(joint: JointEstimate, theta: float) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) of the joint's motion by θ in the world frame: x ↦ R x + t.

    Built from the world-frame axis and origin (not the twist), so it does not depend on the frame
    the back-end expresses ξ in: a revolute joint rotates about the line through `origin`, a
    prismatic one translates along `axis`.
    """
    a = np.asarray(joint.axis, float)
    if joint.type == PRISMATIC:
        return np.eye(3), theta * a
    R = so3_exp(a * theta)
    o = np.asarray(joint.origin, float)
    return R, o - R @ o


def _match_gt_axis(gt: GroundTruth, start: int, end: int, centroid: np.ndarray | None) -> GtAxis | None:
    """The ground-truth axis of the object handled in frames [start, end], if it can be told.

    The ground-truth interval overlapping most names its object (synthetic sequences and any source
    that fills `GtSegment.object`). Without a name: the only axis of the sequence, or else the axis
    line nearest to the moving points, since a hand turns the part that hangs on that axis.
    """
    if not gt.axes:
        return None
    best, best_overlap = None, 0
    for seg in gt.segments:
        overlap = min(end, seg.end) - max(start, seg.start) + 1
        if overlap > best_overlap:
            best, best_overlap = seg, overlap
    if best is not None and best.object in gt.axes:
        return gt.axes[best.object]
    if len(gt.axes) == 1:
        return next(iter(gt.axes.values()))
    if centroid is None:
        return None

    def line_dist(ax: GtAxis) -> float:
        a = ax.axis / np.linalg.norm(ax.axis)
        return float(np.linalg.norm(np.cross(centroid - ax.position, a)))

    return min(gt.axes.values(), key=line_dist)


def padded_strips(p: np.ndarray, ok: np.ndarray, min_points: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Per-track polylines as one (M, T, D) array: Rerun converts an equal-length batch in one go,
    where a list of ragged strips costs a Python round trip per strip (≈ 1 s per 100 frames of trails).

    `p` (T, N, D) positions, `ok` (T, N) validity. A gap repeats the last valid vertex and the part
    before the first valid one repeats that one: repeated vertices draw nothing, so each strip looks
    exactly like its valid points joined in order. Returns (strips, column index of each strip)."""
    cols = np.flatnonzero(ok.sum(axis=0) >= min_points)
    if len(cols) == 0:
        return np.zeros((0, p.shape[0], p.shape[2]), p.dtype), cols
    okc = ok[:, cols]
    T = p.shape[0]
    t = np.arange(T)[:, None]
    last_valid = np.maximum.accumulate(np.where(okc, t, 0), axis=0)
    idx = np.maximum(last_valid, np.argmax(okc, axis=0)[None, :])
    strips = np.take_along_axis(p[:, cols], idx[..., None], axis=0)
    return np.ascontiguousarray(strips.transpose(1, 0, 2)), cols


class _Trails2D:
    """The last `length` image positions of each track, as rolling arrays (frames × track columns)."""

    def __init__(self, length: int):
        self.L = length
        self.uv = np.zeros((length, 0, 2), np.float32)
        self.ok = np.zeros((length, 0), bool)
        self.col: dict[int, int] = {}

    def push(self, ids: np.ndarray, uv: np.ndarray, vis: np.ndarray) -> np.ndarray:
        """Add this frame; returns the track column of each input row."""
        for tid in ids.tolist():
            if tid not in self.col:
                self.col[tid] = len(self.col)
        n = len(self.col)
        if n > self.uv.shape[1]:
            grow = n - self.uv.shape[1]
            self.uv = np.concatenate([self.uv, np.zeros((self.L, grow, 2), np.float32)], axis=1)
            self.ok = np.concatenate([self.ok, np.zeros((self.L, grow), bool)], axis=1)
        cols = np.fromiter((self.col[t] for t in ids.tolist()), int, len(ids))
        self.uv[:-1], self.ok[:-1] = self.uv[1:], self.ok[1:]
        self.ok[-1] = False
        self.uv[-1, cols] = uv
        self.ok[-1, cols] = vis
        return cols

    def strips(self) -> tuple[np.ndarray, np.ndarray]:
        """Trails of the tracks visible now, each back to where it was last lost (a stale tail misleads)."""
        run = np.cumprod(self.ok[::-1], axis=0).sum(axis=0)
        ok = self.ok & (np.arange(self.L)[:, None] >= self.L - run[None, :])
        return padded_strips(self.uv, ok)


@dataclass
class _SegmentState:
    """What the sink remembers about one open segment."""

    id: int
    start: int
    anchor: np.ndarray | None = None  # centroid of the part's points in the anchor (first) frame
    centroid: np.ndarray | None = None  # centroid of the part's latest points
    last_axis: np.ndarray | None = None
    updates: int = 0
    trails_2d: _Trails2D | None = None


class RerunSink:
    """Implements `streamer.sinks.base.Sink` on a `rerun.RecordingStream` whose output (file, viewer,
    server) is already set; `open_sink` builds one from a `--rerun` spec."""

    def __init__(
        self,
        rec,
        cfg: VizConfig | None = None,
        recording_name: str | None = None,
        server: subprocess.Popen | None = None,
        wait_on_close: bool = False,
        on_close_message: str | None = None,
    ):
        import rerun as rr

        self.rr = rr
        self.rec = rec
        self.cfg = cfg or VizConfig()
        self.recording_name = recording_name
        self.server = server
        self.wait_on_close = wait_on_close
        self.on_close_message = on_close_message
        self.gt = GroundTruth()
        self._K: np.ndarray | None = None
        self._size: tuple[int, int] | None = None
        self._hand_shown = False
        self._tracks_shown = False
        self._seg: _SegmentState | None = None
        self._traj: list[np.ndarray] = []  # estimated camera positions, decimated
        self._traj_stride = 1
        self._traj_seen = 0
        self._poses_are_gt = True
        self._last_log_ms: float | None = None
        self._closed = False
        self._gt_ok = np.zeros(0, bool)
        self._last_frame: int | None = None
        self.log_ms: list[float] = []  # wall time of each log() call, for the benchmark

    # -- Sink protocol ------------------------------------------------------------------------------

    def start(self, source: Source) -> None:
        rr, rec = self.rr, self.rec
        name = self.recording_name or getattr(source, "name", None)
        if name:
            rec.send_recording_name(name)
        self.gt = getattr(source, "gt", None) or GroundTruth()

        # The world is Z-up (ROS / the Arti4D tracker); the camera follows OpenCV (x right, y down, z fwd).
        rec.log(bp.WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        rec.log(
            bp.HAND,
            rr.AnnotationContext(
                [
                    rr.AnnotationInfo(id=0, label="background", color=(0, 0, 0, 0)),
                    rr.AnnotationInfo(id=1, label="hand", color=HAND_RGBA),
                ]
            ),
            static=True,
        )
        self._series_styles()

        T = self.gt.T_wc
        self._gt_ok = (np.all(np.isfinite(T.reshape(len(T), -1)), axis=1) if T is not None and len(T)
                       else np.zeros(0, bool))
        if self.gt.segments:
            self._gt_segment_curve(len(source) if hasattr(source, "__len__") else None)
        self.rec.set_time("frame", sequence=0)  # so the line shows in the event log of the `frame` timeline
        self._text(
            f"start: {name or 'stream'} ({len(self.gt.axes)} ground-truth axes, "
            f"{len(self.gt.segments)} ground-truth segments)",
            "INFO",
        )

    def log(self, frame: Frame, out: StepOutput) -> None:
        t0 = time.perf_counter()
        rr, rec, cfg = self.rr, self.rec, self.cfg
        f = int(frame.index)
        self._set_time(f, frame.timestamp)
        # The end of the stream can hand over a last output for a frame already shown (a segment
        # closed by `finish()`): then only the estimator's side is new.
        fresh = f != self._last_frame
        self._last_frame = f

        if fresh:
            self._camera(frame)
            if f % PATH_EVERY == 0:
                self._gt_path(f)
            if f % cfg.image_every == 0:
                self._rgb(frame.rgb)
            if cfg.depth_every > 0 and f % cfg.depth_every == 0:
                # uint16 millimetres: half the bytes of float32 metres, and the sensor's own resolution.
                d = np.nan_to_num(frame.depth, nan=0.0, posinf=0.0, neginf=0.0)
                mm = np.clip(d * 1000.0, 0, 65535).astype(np.uint16)
                rec.log(bp.DEPTH, rr.DepthImage(mm, meter=1000.0, colormap="turbo"))
            if cfg.points_every > 0 and f % cfg.points_every == 0 and _is_pose(frame.T_wc):
                self._cloud(frame)

        for ev in out.events:
            self._event(f, ev)
        if out.segment_id is not None and (self._seg is None or self._seg.id != out.segment_id):
            self._seg = _SegmentState(out.segment_id, f)  # joined mid-segment: no `opened` seen
        if fresh:
            self._hand(out.front)
            self._tracks_2d(out.front)
        if out.world is not None:
            self._tracks_3d(out.world)
        if out.estimate is not None:
            sid = out.world.segment_id if out.world is not None else out.segment_id
            if sid is not None:
                self._estimate(f, sid, out.estimate)
        for res in out.results:
            self._result(f, res, out.closed_tracks)
        if fresh:
            self._timing(out)

        self._last_log_ms = (time.perf_counter() - t0) * 1e3
        self.log_ms.append(self._last_log_ms)

    def warn(self, message: str, frame: int | None = None) -> None:
        if frame is not None:
            self.rec.set_time("frame", sequence=int(frame))
        self._text(message, "WARN")

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self.rec.flush()
            self.rec.disconnect()
        finally:
            if self.on_close_message:
                print(self.on_close_message, file=sys.stderr)
            if self.server is not None:
                if self.wait_on_close:
                    try:
                        print("artistream: the web viewer keeps serving; Ctrl-C stops it", file=sys.stderr)
                        self.server.wait()
                    except KeyboardInterrupt:
                        pass
                self.server.terminate()
                try:
                    self.server.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    self.server.kill()

    def __enter__(self) -> RerunSink:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- pieces -------------------------------------------------------------------------------------

    def _set_time(self, f: int, timestamp: float) -> None:
        self.rec.set_time("frame", sequence=f)
        # Recorded sensors stamp frames with Unix time; synthetic or relative clocks start near 0.
        if timestamp > 1e9:
            self.rec.set_time("time", timestamp=float(timestamp))
        else:
            self.rec.set_time("time", duration=float(timestamp))

    def _text(self, text: str, level: str = "INFO") -> None:
        self.rec.log(bp.EVENTS, self.rr.TextLog(text, level=level))

    def _clear(self, *paths: str) -> None:
        for path in paths:
            self.rec.log(path, self.rr.Clear(recursive=False))

    def _clear_articulation(self, seg_id: int) -> None:
        root = f"{bp.ARTICULATIONS}/{seg_id}"
        self._clear(*(f"{root}/{part}" for part in ARTICULATION_PARTS))

    def _scalar(self, path: str, value: float) -> None:
        if value is not None and math.isfinite(value):
            self.rec.log(path, self.rr.Scalars([float(value)]))

    def _series_styles(self) -> None:
        rr, rec = self.rr, self.rec
        styles = {
            f"{bp.PLOTS_HAND}/raw": ("d_t (hand detected)", (150, 150, 150)),
            f"{bp.PLOTS_HAND}/avg": ("moving average", (255, 0, 200)),
            f"{bp.PLOTS_HAND}/threshold": ("τ_h", (255, 60, 60)),
            f"{bp.PLOTS_SEGMENTS}/open": ("estimated segment open", (255, 110, 30)),
            f"{bp.PLOTS_SEGMENTS}/gt": ("ground-truth interaction", GT_COLOUR),
            f"{bp.PLOTS_TRACKS}/visible": ("2-D tracks visible", (200, 200, 200)),
            f"{bp.PLOTS_TRACKS}/dynamic": ("dynamic tracks", DYNAMIC),
            f"{bp.PLOTS_ESTIMATE}/axis_change_deg": ("axis change per update (deg)", (255, 200, 0)),
            f"{bp.PLOTS_ESTIMATE}/sigma_deg": ("axis σ (deg)", (60, 170, 255)),
            f"{bp.PLOTS_ESTIMATE}/theta_err_deg": ("θ_err vs ground truth (deg)", (255, 60, 60)),
            f"{bp.PLOTS_ESTIMATE}/d_m": ("d vs ground truth (m)", (255, 60, 60)),
            f"{bp.PLOTS_TIMING}/rerun": ("rerun log", (150, 150, 150)),
        }
        for path, (name, colour) in styles.items():
            rec.log(path, rr.SeriesLines(names=[name], colors=[colour]), static=True)
        rec.log(
            f"{bp.PLOTS_ESTIMATE}/axis_change_deg",
            rr.SeriesPoints(
                names=["axis change per update (deg)"], colors=[(255, 200, 0)], marker_sizes=[2.0]
            ),
            static=True,
        )

    def _gt_segment_curve(self, n_frames: int | None) -> None:
        """The ground-truth intervals as a 0/1 curve (one sample at each edge: cheap and exact)."""
        rr, rec = self.rr, self.rec
        for seg in self.gt.segments:
            for f, v in ((seg.start - 1, 0.0), (seg.start, 0.9), (seg.end, 0.9), (seg.end + 1, 0.0)):
                if f < 0 or (n_frames is not None and f >= n_frames):
                    continue
                rec.set_time("frame", sequence=int(f))
                rec.log(f"{bp.PLOTS_SEGMENTS}/gt", rr.Scalars([v]))
        rec.disable_timeline("frame")

    def _camera(self, frame: Frame) -> None:
        rr, rec = self.rr, self.rec
        K = np.asarray(frame.K, float)
        size = frame.size
        if self._K is None or size != self._size or not np.allclose(K, self._K):
            self._K, self._size = K.copy(), size
            rec.log(
                bp.CAMERA,
                rr.Pinhole(
                    image_from_camera=K,
                    resolution=list(size),
                    camera_xyz=rr.ViewCoordinates.RDF,
                    image_plane_distance=0.25,
                ),
                static=True,
            )
        T = frame.T_wc
        if not _is_pose(T):
            return
        # Transform3D maps the child (camera) into the parent (world): exactly T_wc.
        rec.log(bp.CAMERA, rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
        self._trajectory(frame.index, T)

    def _gt_path(self, f: int) -> None:
        """The ground-truth camera path up to frame f: the stream shows what has happened so far (the
        whole path at once would also zoom the 3-D view out to the room)."""
        ok = self._gt_ok[: f + 1]
        idx = np.flatnonzero(ok)
        if len(idx) < 2:
            return
        idx = np.r_[idx[:: int(np.ceil(len(idx) / MAX_PATH_POINTS))], idx[-1]]
        self.rec.log(bp.TRAJECTORY_GT, self.rr.LineStrips3D([self.gt.T_wc[idx, :3, 3]], colors=[GT_COLOUR],
                                                            radii=[0.003]))

    def _trajectory(self, f: int, T: np.ndarray) -> None:
        gt = self.gt.T_wc
        if self._poses_are_gt:
            same = gt is not None and f < len(gt) and _is_pose(gt[f]) and np.allclose(gt[f], T, atol=1e-6)
            if same:
                return  # the ground-truth path, drawn by _gt_path
            self._poses_are_gt = False
        self._traj_seen += 1
        if (self._traj_seen - 1) % self._traj_stride == 0:
            self._traj.append(T[:3, 3].copy())
            if len(self._traj) > MAX_PATH_POINTS:
                self._traj = self._traj[::2]
                self._traj_stride *= 2
        if len(self._traj) >= 2 and self._traj_seen % PATH_EVERY == 0:
            self.rec.log(
                bp.TRAJECTORY_EST,
                self.rr.LineStrips3D(
                    [np.asarray(self._traj + [T[:3, 3]])],
                    colors=[EST_TRAJ],
                    radii=[0.003],
                ),
            )

    def _rgb(self, rgb: np.ndarray) -> None:
        import cv2

        ok, buf = cv2.imencode(
            ".jpg",
            cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
            [cv2.IMWRITE_JPEG_QUALITY, int(self.cfg.jpeg_quality)],
        )
        if ok:
            self.rec.log(bp.RGB, self.rr.EncodedImage(contents=buf.tobytes(), media_type="image/jpeg"))

    def _cloud(self, frame: Frame) -> None:
        s = self.cfg.points_stride
        d = frame.depth[::s, ::s]
        H, W = frame.depth.shape
        v, u = np.mgrid[0:H:s, 0:W:s]
        ok = np.isfinite(d) & (d > 0)
        if not ok.any():
            return
        z = d[ok].astype(np.float64)
        K = frame.K
        x = (u[ok] - K[0, 2]) / K[0, 0] * z
        y = (v[ok] - K[1, 2]) / K[1, 1] * z
        p_c = np.stack([x, y, z], axis=1)
        T = frame.T_wc
        p_w = p_c @ T[:3, :3].T + T[:3, 3]
        colours = frame.rgb[::s, ::s][ok]
        self.rec.log(bp.CLOUD, self.rr.Points3D(p_w.astype(np.float32), colors=colours, radii=[0.004]))

    def _hand(self, out: FrontEndOutput) -> None:
        rr, rec = self.rr, self.rec
        self._scalar(f"{bp.PLOTS_HAND}/raw", out.hand_raw)
        self._scalar(f"{bp.PLOTS_HAND}/avg", out.hand_avg)
        self._scalar(f"{bp.PLOTS_HAND}/threshold", out.hand_threshold)
        self._scalar(f"{bp.PLOTS_SEGMENTS}/open", 1.0 if out.segment_id is not None else 0.0)
        m = out.hand_mask
        if m is not None and m.any():
            rec.log(bp.HAND, rr.SegmentationImage(m.astype(np.uint8), opacity=0.5, draw_order=5.0))
            self._hand_shown = True
        elif self._hand_shown:
            rec.log(bp.HAND, rr.Clear(recursive=False))
            self._hand_shown = False

    def _tracks_2d(self, out: FrontEndOutput) -> None:
        rr, rec = self.rr, self.rec
        uv = out.tracks_uv
        if uv is None or len(uv) == 0:
            if self._seg is not None:
                self._seg.trails_2d = None
            if self._tracks_shown:
                self._clear(bp.TRACKS_2D, bp.TRAILS_2D)
                self._tracks_shown = False
            return
        self._tracks_shown = True
        n = len(uv)
        vis = out.tracks_visible if out.tracks_visible is not None else np.ones(n, bool)
        vis = vis & np.isfinite(uv).all(axis=1)
        dyn = out.tracks_dynamic if out.tracks_dynamic is not None else np.zeros(n, bool)
        ids = out.track_ids if out.track_ids is not None else np.arange(n)
        colours = _track_colours(dyn)
        rec.log(bp.TRACKS_2D, rr.Points2D(uv[vis], colors=colours[vis], radii=[3.0], draw_order=10.0))
        self._scalar(f"{bp.PLOTS_TRACKS}/visible", float(vis.sum()))
        self._scalar(f"{bp.PLOTS_TRACKS}/dynamic", float((vis & dyn).sum()))

        if self.cfg.trail <= 0 or self._seg is None:
            return
        if self._seg.trails_2d is None:
            self._seg.trails_2d = _Trails2D(self.cfg.trail + 1)
        trails = self._seg.trails_2d
        cols = trails.push(np.asarray(ids), uv.astype(np.float32), vis)
        dyn_col = np.zeros(trails.uv.shape[1], bool)
        dyn_col[cols] = dyn
        strips, which = trails.strips()
        if len(strips):
            colours = _track_colours(dyn_col[which])
            rec.log(bp.TRAILS_2D, rr.LineStrips2D(strips, colors=colours, radii=[1.0], draw_order=9.0))
        else:
            self._clear(bp.TRAILS_2D)

    def _tracks_3d(self, world: WorldTracks) -> None:
        rr, rec = self.rr, self.rec
        if len(world.frames) == 0 or world.p_w.shape[1] == 0:
            return
        visible = world.visible & np.isfinite(world.p_w).all(axis=-1)
        last, vis = world.p_w[-1], visible[-1]
        colours = _track_colours(world.dynamic)
        rec.log(bp.TRACKS_3D, rr.Points3D(last[vis], colors=colours[vis], radii=[0.006]))
        if self.cfg.trail > 0:
            k = self.cfg.trail + 1
            strips, which = padded_strips(world.p_w[-k:], visible[-k:])
            if len(strips):
                rec.log(bp.TRAILS_3D, rr.LineStrips3D(strips.astype(np.float32), colors=colours[which],
                                                      radii=[0.002]))

        seg = self._seg
        if seg is not None and seg.id == world.segment_id:
            part = world.dynamic
            if part.any():
                # The anchor frame A is the segment's first frame (origin = mean of the first points).
                first = np.argmax(visible[:, part].any(axis=1))
                v0 = visible[first] & part
                seg.anchor = world.p_w[first, v0].mean(axis=0)
                vl = vis & part
                if vl.any():
                    seg.centroid = last[vl].mean(axis=0)
                    rec.log(
                        f"{bp.ARTICULATIONS}/{seg.id}/points",
                        rr.Points3D(last[vl], colors=[_palette(seg.id)], radii=[0.008]),
                    )

    def _event(self, f: int, ev) -> None:
        level = "INFO"
        if ev.kind == "opened":
            self._seg = _SegmentState(ev.segment_id, int(ev.start))
            text = f"segment {ev.segment_id} opened at frame {ev.start}"
        elif ev.kind == "closed":
            text = f"segment {ev.segment_id} closed: frames {ev.start}–{ev.end}"
        elif ev.kind == "discarded":
            level = "WARN"
            why = ev.reason or "no reason given"
            text = f"segment {ev.segment_id} discarded ({why}): frames {ev.start}–{ev.end}"
            # A discarded segment gives no result: its live estimate must not linger in the world.
            self._clear_articulation(ev.segment_id)
        else:
            text = f"segment {ev.segment_id} {ev.kind}"
        if ev.kind in ("closed", "discarded"):
            self._clear(bp.TRACKS_3D, bp.TRAILS_3D)
            if self._seg is not None and self._seg.id == ev.segment_id:
                self._seg.trails_2d = None
        self._text(text, level)

    def _axis_arrow(self, origin, axis, jtype, colour, label):
        a = np.asarray(axis, float)
        a = a / max(np.linalg.norm(a), 1e-12)
        o = np.asarray(origin, float)
        start = o - 0.5 * AXIS_LENGTH * a if jtype != PRISMATIC else o
        return self.rr.Arrows3D(
            vectors=[a * AXIS_LENGTH],
            origins=[start],
            colors=[colour],
            radii=[0.008],
            labels=[label],
            show_labels=False,
        )

    def _draw_joint(self, seg_id: int, joint: JointEstimate, anchor: np.ndarray | None, label: str) -> None:
        rr, rec = self.rr, self.rec
        root = f"{bp.ARTICULATIONS}/{seg_id}"
        colour = _palette(seg_id)
        rec.log(f"{root}/axis", self._axis_arrow(joint.origin, joint.axis, joint.type, colour, label))
        rec.log(f"{root}/origin", rr.Points3D([joint.origin], colors=[colour], radii=[0.015]))
        if anchor is None:
            return
        lo, hi = joint.theta_range
        lo, hi = min(lo, 0.0), max(hi, 0.0)
        # Part pose frames A_T_m along θ: the anchor frame (world-aligned, at the part's first centroid)
        # carried by the joint's motion; and the path that centroid sweeps.
        thetas = np.linspace(lo, hi, N_POSE_FRAMES) if hi > lo else np.array([0.0])
        origins, vectors, colours = [], [], []
        for th in thetas:
            R, t = joint_motion(joint, float(th))
            p = R @ anchor + t
            for k, c in enumerate(((255, 0, 0), (0, 200, 0), (0, 90, 255))):
                origins.append(p)
                vectors.append(R[:, k] * FRAME_SCALE)
                colours.append(c)
        rec.log(
            f"{root}/frames", rr.Arrows3D(vectors=vectors, origins=origins, colors=colours, radii=[0.003])
        )
        dense = np.linspace(lo, hi, 32) if hi > lo else np.array([0.0, 0.0])
        path = [
            joint_motion(joint, float(th))[0] @ anchor + joint_motion(joint, float(th))[1] for th in dense
        ]
        rec.log(f"{root}/path", rr.LineStrips3D([np.asarray(path)], colors=[colour], radii=[0.003]))

    def _errors(self, joint: JointEstimate, gt: GtAxis) -> tuple[float, float]:
        """(θ_err in degrees, d in metres or NaN when not revolute) against a ground-truth axis."""
        err = math.degrees(_metric(axis_angle_error, joint.axis, gt.axis))
        d = float("nan")
        if (gt.type or joint.type) == REVOLUTE:
            d = _metric(axis_distance, joint.origin, joint.axis, gt.position, gt.axis)
        return err, d

    def _gt_plots(self, joint: JointEstimate, gt: GtAxis | None, root: str) -> str:
        """Log θ_err and d (the convergence curve) and the matched ground-truth axis; returns a label part."""
        if gt is None:
            return ""
        err, d = self._errors(joint, gt)
        self._scalar(f"{bp.PLOTS_ESTIMATE}/theta_err_deg", err)
        self._scalar(f"{bp.PLOTS_ESTIMATE}/d_m", d)
        # Drawn beside the estimate: a revolute axis at the point of its line nearest the estimated
        # origin (the file's point may be anywhere on it, e.g. on the floor); a prismatic one, whose
        # position means nothing, from the estimated origin, so the two directions compare at a glance.
        a = np.asarray(gt.axis, float) / np.linalg.norm(gt.axis)
        o_hat = np.asarray(joint.origin, float)
        if (gt.type or joint.type) == REVOLUTE:
            at = gt.position + a * float((o_hat - gt.position) @ a)
        else:
            at = o_hat
        self.rec.log(f"{root}/gt_axis", self._axis_arrow(at, a, gt.type, GT_COLOUR, f"GT {gt.name}"))
        return f", θ_err {err:.1f}°" + (f", d {d:.3f} m" if math.isfinite(d) else "")

    def _estimate(self, f: int, seg_id: int, est: JointEstimate) -> None:
        if not (np.all(np.isfinite(est.axis)) and np.all(np.isfinite(est.origin))):
            self._text(f"segment {seg_id}: estimate at frame {f} is not finite; not drawn", "WARN")
            return
        seg = self._seg
        if seg is None or seg.id != seg_id:
            seg = self._seg = _SegmentState(seg_id, f)
        axis = np.asarray(est.axis, float)
        if seg.last_axis is not None:
            change = math.degrees(_metric(axis_angle_error, axis, seg.last_axis))
            self._scalar(f"{bp.PLOTS_ESTIMATE}/axis_change_deg", change)
        seg.last_axis = axis
        seg.updates += 1
        self._scalar(f"{bp.PLOTS_ESTIMATE}/sigma_deg", est.axis_sigma_deg)
        gt = _match_gt_axis(self.gt, seg.start, f, seg.centroid)
        label = f"{est.type} (σ {est.axis_sigma_deg:.2f}°, {est.num_tracks} tracks)"
        label += self._gt_plots(est, gt, f"{bp.ARTICULATIONS}/{seg_id}")
        self._draw_joint(seg_id, est, seg.anchor, label)
        if seg.updates == 1:
            self._text(f"segment {seg_id}: first estimate at frame {f}: {label}", "INFO")

    def _result(self, f: int, res: ArticulationResult, closed: WorldTracks | None) -> None:
        rr, rec = self.rr, self.rec
        root = f"{bp.ARTICULATIONS}/{res.id}"
        if res.joint is None or res.status != "ok" or not np.all(np.isfinite(res.joint.axis)):
            self._clear_articulation(res.id)
            self._text(f"segment {res.id} [{res.segment[0]}–{res.segment[1]}]: {res.status}", "WARN")
            return
        j = res.joint
        anchor, centroid = None, None
        if (
            closed is not None
            and closed.segment_id == res.id
            and closed.p_w.shape[1]
            and closed.dynamic.any()
        ):
            part = closed.dynamic
            visible = closed.visible & np.isfinite(closed.p_w).all(axis=-1)
            first = np.argmax(visible[:, part].any(axis=1))
            anchor = closed.p_w[first, visible[first] & part].mean(axis=0)
            strips, _ = padded_strips(closed.p_w[:, part], visible[:, part])
            last = closed.p_w[-1, visible[-1] & part]
            if len(last):
                centroid = last.mean(axis=0)
                rec.log(f"{root}/points", rr.Points3D(last, colors=[_palette(res.id)], radii=[0.008]))
            if len(strips):
                rec.log(f"{root}/tracks",
                        rr.LineStrips3D(strips.astype(np.float32), colors=[_palette(res.id)], radii=[0.0015]))
        elif self._seg is not None and self._seg.id == res.id:
            anchor, centroid = self._seg.anchor, self._seg.centroid
        lo, hi = j.theta_range
        unit = "°" if j.type == REVOLUTE else " m"
        span = (
            f"{math.degrees(lo):.0f}…{math.degrees(hi):.0f}{unit}"
            if j.type == REVOLUTE
            else f"{lo:.2f}…{hi:.2f}{unit}"
        )
        label = f"{j.type} (σ {j.axis_sigma_deg:.2f}°, θ {span})"
        # The final refinement's errors close the convergence curve.
        self._scalar(f"{bp.PLOTS_ESTIMATE}/sigma_deg", j.axis_sigma_deg)
        gt = _match_gt_axis(self.gt, res.segment[0], res.segment[1], centroid)
        label += self._gt_plots(j, gt, root)
        self._draw_joint(res.id, j, anchor, label)
        ax = ", ".join(f"{x:+.2f}" for x in j.axis)
        self._text(
            f"joint estimated: segment {res.id} [{res.segment[0]}–{res.segment[1]}] {label}, "
            f"axis ({ax}), {res.num_tracks} tracks",
            "INFO",
        )

    def _timing(self, out: StepOutput) -> None:
        for stage, ms in out.timings_ms.items():
            self._scalar(f"{bp.PLOTS_TIMING}/{_safe(stage)}", ms)
        if self._last_log_ms is not None:  # this sink's own cost, one frame late
            self._scalar(f"{bp.PLOTS_TIMING}/rerun", self._last_log_ms)


def _track_colours(dynamic: np.ndarray) -> np.ndarray:
    return np.where(np.asarray(dynamic, bool)[:, None], np.array(DYNAMIC), np.array(STATIC)).astype(np.uint8)


def _palette(i: int) -> tuple[int, int, int]:
    return SEGMENT_PALETTE[int(i) % len(SEGMENT_PALETTE)]


def _safe(name: str) -> str:
    """An entity-path part: Rerun splits on '/', and spaces read badly in the tree."""
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in str(name)) or "_"


# -- benchmark ----------------------------------------------------------------------------------------


@dataclass
class LogCost:
    frames: int
    frame_period_ms: float
    log_ms_median: float
    log_ms_p95: float
    log_ms_mean: float
    cpu_ms_per_frame: float  # all threads (Rerun encodes and writes in background threads), incl. close
    fraction: float  # max(mean wall, CPU per frame) ÷ frame period: the figure held against ≤ 0.35
    file_mb: float

    def to_json(self) -> dict:
        return dict(self.__dict__)


def measure_log_cost(
    pairs: Iterable[tuple[Frame, StepOutput]],
    path,
    cfg: VizConfig | None = None,
    fps: float = 15.0,
    source: Source | None = None,
) -> LogCost:
    """Cost of saving a recording: log every (frame, output) pair to a fresh `.rrd` at `path`.

    Both the wall time spent inside `log()` and the process CPU time over the whole run (which
    includes Rerun's own encoder and writer threads and the final flush) are measured; the larger,
    per frame, is compared with the frame period. Frames and outputs should be prepared beforehand so
    that producing them is not counted.
    """
    import os
    from pathlib import Path

    from streamer.sinks import open_sink

    pairs = list(pairs)
    sink = open_sink(f"save:{path}", cfg or VizConfig(), recording_name="log-cost")
    cpu0 = time.process_time()
    if source is not None:
        sink.start(source)
    for frame, out in pairs:
        sink.log(frame, out)
    sink.close()
    cpu = (time.process_time() - cpu0) * 1e3
    n = max(len(pairs), 1)
    ms = np.asarray(sink.log_ms or [0.0])
    period = 1e3 / fps
    cpu_per = cpu / n
    return LogCost(
        frames=len(pairs),
        frame_period_ms=period,
        log_ms_median=float(np.median(ms)),
        log_ms_p95=float(np.percentile(ms, 95)),
        log_ms_mean=float(ms.mean()),
        cpu_ms_per_frame=cpu_per,
        fraction=max(float(ms.mean()), cpu_per) / period,
        file_mb=os.path.getsize(Path(path)) / 2**20,
    )
