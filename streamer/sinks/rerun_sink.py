"""The Rerun sink: everything the estimator sees and believes, per frame, on two timelines.

Timelines: `frame` (the stream index) and `time` (the sensor's timestamp). Entity paths are the
constants in `streamer.sinks.blueprint`; the layout there arranges them. The articulations are drawn
by `rerun_joints`; colours, sizes and array conversions are in `rerun_style`.

Cost is what decides most choices here. The RGB image goes out as JPEG (cv2, ~3 ms at 640×480), depth
as uint16 millimetres and the coloured cloud only every `depth_every` / `points_every` frames, the hand
mask only while there is one, the 3-D tracks only when the estimator updates them (per chunk), and
growing paths are decimated so that no per-frame message grows with the sequence length.

One module, a little over the usual 400 lines, because it is one job: each method logs one kind of
the estimator's output, and all of them share the sink's throttling state.
"""

from __future__ import annotations

import logging
import math
import subprocess
import sys
import time

import numpy as np

from estimator.frame import Frame
from estimator.types import FrontEndOutput, StepOutput, WorldTracks
from streamer.config import VizConfig
from streamer.sinks import blueprint as bp
from streamer.sinks import stop_server
from streamer.sinks.rerun_joints import ArticulationDrawing, SegmentState
from streamer.sinks.rerun_style import (
    EST_TRAJ,
    GT_COLOUR,
    HAND_RGBA,
    SERIES_STYLES,
    Trails2D,
    coloured_cloud,
    depth_mm,
    entity_part,
    is_pose,
    jpeg,
    padded_strips,
    palette,
    track_colours,
)
from streamer.sources.base import GroundTruth, Source

MAX_PATH_POINTS = 500  # a growing camera path is decimated to at most this many vertices
PATH_EVERY = 5  # frames between updates of the growing camera paths

log = logging.getLogger(__name__)


class RerunSink(ArticulationDrawing):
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
        self._seg: SegmentState | None = None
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
        if self.cfg.scene_mesh and getattr(source, "scene_model", None) is not None:
            self._scene_model(source.scene_model)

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
                rec.log(bp.DEPTH, rr.DepthImage(depth_mm(frame.depth), meter=1000.0, colormap="turbo"))
            if cfg.points_every > 0 and f % cfg.points_every == 0 and is_pose(frame.T_wc):
                self._cloud(frame)

        for ev in out.events:
            self._event(f, ev)
        if out.segment_id is not None and (self._seg is None or self._seg.id != out.segment_id):
            self._seg = SegmentState(out.segment_id, f)  # joined mid-segment: no `opened` seen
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
        except RuntimeError as e:  # the viewer went away mid-run: the results are written already
            print(f"artistream: warning: the Rerun stream did not finish: {e}", file=sys.stderr)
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
                stop_server(self.server)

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

    def _scalar(self, path: str, value: float) -> None:
        if value is not None and math.isfinite(value):
            self.rec.log(path, self.rr.Scalars([float(value)]))

    def _series_styles(self) -> None:
        rr, rec = self.rr, self.rec
        for path, (name, colour) in SERIES_STYLES.items():
            rec.log(path, rr.SeriesLines(names=[name], colors=[colour]), static=True)
        rec.log(
            f"{bp.PLOTS_ESTIMATE}/axis_change_deg",
            rr.SeriesPoints(
                names=["axis change per update (deg)"], colors=[(255, 200, 0)], marker_sizes=[2.0]
            ),
            static=True,
        )

    def _scene_model(self, path) -> None:
        """The sequence's reconstruction (a PLY mesh, or a point cloud), once, as the static world."""
        import open3d as o3d

        mesh = o3d.io.read_triangle_mesh(str(path))
        if len(mesh.triangles):
            colors = np.asarray(mesh.vertex_colors) if mesh.has_vertex_colors() else None
            self.rec.log(bp.SCENE, self.rr.Mesh3D(vertex_positions=np.asarray(mesh.vertices, np.float32),
                                                  triangle_indices=np.asarray(mesh.triangles, np.uint32),
                                                  vertex_colors=colors), static=True)
            return
        cloud = o3d.io.read_point_cloud(str(path))
        if not len(cloud.points):
            log.warning("%s: no triangles or points read; the scene model is not shown", path)
            return
        colors = np.asarray(cloud.colors) if cloud.has_colors() else None
        self.rec.log(bp.SCENE, self.rr.Points3D(np.asarray(cloud.points, np.float32), colors=colors,
                                                radii=self.rr.Radius.ui_points(1.0)), static=True)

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
        if not is_pose(T):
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
            same = gt is not None and f < len(gt) and is_pose(gt[f]) and np.allclose(gt[f], T, atol=1e-6)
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
        buf = jpeg(rgb, self.cfg.jpeg_quality)
        if buf is not None:
            self.rec.log(bp.RGB, self.rr.EncodedImage(contents=buf, media_type="image/jpeg"))

    def _cloud(self, frame: Frame) -> None:
        cloud = coloured_cloud(frame, self.cfg.points_stride)
        if cloud is not None:
            p_w, colours = cloud
            self.rec.log(bp.CLOUD, self.rr.Points3D(p_w, colors=colours, radii=[0.004]))

    def _hand(self, out: FrontEndOutput) -> None:
        rr, rec = self.rr, self.rec
        self._scalar(f"{bp.PLOTS_HAND}/raw", out.hand_raw)
        self._scalar(f"{bp.PLOTS_HAND}/avg", out.hand_avg)
        self._scalar(f"{bp.PLOTS_HAND}/threshold", out.hand_threshold)
        if out.hand_contact is not None:
            self._scalar(f"{bp.PLOTS_HAND}/contact", float(out.hand_contact))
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
        colours = track_colours(dyn)
        rec.log(bp.TRACKS_2D, rr.Points2D(uv[vis], colors=colours[vis], radii=[3.0], draw_order=10.0))
        self._scalar(f"{bp.PLOTS_TRACKS}/visible", float(vis.sum()))
        self._scalar(f"{bp.PLOTS_TRACKS}/dynamic", float((vis & dyn).sum()))

        if self.cfg.trail <= 0 or self._seg is None:
            return
        if self._seg.trails_2d is None:
            self._seg.trails_2d = Trails2D(self.cfg.trail + 1)
        trails = self._seg.trails_2d
        cols = trails.push(np.asarray(ids), uv.astype(np.float32), vis)
        dyn_col = np.zeros(trails.uv.shape[1], bool)
        dyn_col[cols] = dyn
        strips, which = trails.strips()
        if len(strips):
            colours = track_colours(dyn_col[which])
            rec.log(bp.TRAILS_2D, rr.LineStrips2D(strips, colors=colours, radii=[1.0], draw_order=9.0))
        else:
            self._clear(bp.TRAILS_2D)

    def _tracks_3d(self, world: WorldTracks) -> None:
        rr, rec = self.rr, self.rec
        if len(world.frames) == 0 or world.p_w.shape[1] == 0:
            return
        visible = world.visible & np.isfinite(world.p_w).all(axis=-1)
        last, vis = world.p_w[-1], visible[-1]
        colours = track_colours(world.dynamic)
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
                        rr.Points3D(last[vl], colors=[palette(seg.id)], radii=[0.008]),
                    )

    def _event(self, f: int, ev) -> None:
        level = "INFO"
        if ev.kind == "opened":
            self._seg = SegmentState(ev.segment_id, int(ev.start))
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

    def _timing(self, out: StepOutput) -> None:
        for stage, ms in out.timings_ms.items():
            self._scalar(f"{bp.PLOTS_TIMING}/{entity_part(stage)}", ms)
        if self._last_log_ms is not None:  # this sink's own cost, one frame late
            self._scalar(f"{bp.PLOTS_TIMING}/rerun", self._last_log_ms)
