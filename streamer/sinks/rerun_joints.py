"""The articulations in the Rerun recording: each segment's live estimate and final result drawn as an
axis, part frames along θ and the path the part sweeps, beside the matched ground-truth axis, with the
convergence curves (axis change, σ, θ_err, d)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from estimator.geometry import so3_exp
from estimator.metrics import axis_angle_error, axis_distance
from estimator.types import PRISMATIC, REVOLUTE, ArticulationResult, Evidence, JointEstimate, WorldTracks
from streamer.sinks import blueprint as bp
from streamer.sinks.rerun_style import (
    AXIS_LENGTH,
    FRAME_SCALE,
    GT_COLOUR,
    N_POSE_FRAMES,
    Trails2D,
    padded_strips,
    palette,
)
from streamer.sources.base import GroundTruth, GtAxis

ARTICULATION_PARTS = ("axis", "origin", "frames", "path", "points", "tracks", "gt_axis")


def _metric(fn, *args) -> float:
    """An error metric, NaN (not logged) for a degenerate axis rather than an exception mid-stream."""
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


def match_gt_axis(gt: GroundTruth, start: int, end: int, centroid: np.ndarray | None) -> GtAxis | None:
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


@dataclass
class SegmentState:
    """What the sink remembers about one open segment."""

    id: int
    start: int
    anchor: np.ndarray | None = None  # centroid of the part's points in the anchor (first) frame
    centroid: np.ndarray | None = None  # centroid of the part's latest points
    last_axis: np.ndarray | None = None
    updates: int = 0
    trails_2d: Trails2D | None = None


class ArticulationDrawing:
    """The articulation half of `RerunSink`, mixed into it: the sink's recording (`rr`, `rec`), its
    ground truth (`gt`), the open segment's state (`_seg`) and its `_text`, `_scalar` and `_clear`
    helpers are shared."""

    rr: object
    rec: object
    gt: GroundTruth
    _seg: SegmentState | None

    def _clear_articulation(self, seg_id: int) -> None:
        root = f"{bp.ARTICULATIONS}/{seg_id}"
        self._clear(*(f"{root}/{part}" for part in ARTICULATION_PARTS))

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
        colour = palette(seg_id)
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
            seg = self._seg = SegmentState(seg_id, f)
        axis = np.asarray(est.axis, float)
        if seg.last_axis is not None:
            change = math.degrees(_metric(axis_angle_error, axis, seg.last_axis))
            self._scalar(f"{bp.PLOTS_ESTIMATE}/axis_change_deg", change)
        seg.last_axis = axis
        seg.updates += 1
        self._scalar(f"{bp.PLOTS_ESTIMATE}/sigma_deg", est.axis_sigma_deg)
        gt = match_gt_axis(self.gt, seg.start, f, seg.centroid)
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
                rec.log(f"{root}/points", rr.Points3D(last, colors=[palette(res.id)], radii=[0.008]))
            if len(strips):
                rec.log(f"{root}/tracks",
                        rr.LineStrips3D(strips.astype(np.float32), colors=[palette(res.id)], radii=[0.0015]))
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
        gt = match_gt_axis(self.gt, res.segment[0], res.segment[1], centroid)
        label += self._gt_plots(j, gt, root)
        self._draw_joint(res.id, j, anchor, label)
        ax = ", ".join(f"{x:+.2f}" for x in j.axis)
        source = f"{res.num_tracks} tracks"
        if res.evidence == Evidence.HAND:
            source = "from the hand's trajectory (the part's tracks gave no joint, or did not follow the hand)"
        self._text(
            f"joint estimated: segment {res.id} [{res.segment[0]}–{res.segment[1]}] {label}, "
            f"axis ({ax}), {source}",
            "INFO",
        )
