"""The Arti4D evaluation protocol (the paper's supplementary S.1), one row per interaction.

Predicted segments are matched one-to-one to ground-truth segments by 1-D IoU > 0.5; each match is
scored by the axis angle θ_err, for revolute joints the axis-line distance d, and the joint type; where
the truth has the joint's value per frame (generated sequences), also by how much of the motion its θ
range covers (`range_ratio`).
Every ground-truth interaction gets an `Outcome` (estimated, wrong type, failed with the estimator's
cause, or missed with the segmenter's), and every unmatched predicted segment a row of its own.
Results whose poses came from odometry live in the estimated world frame: pass `world_align`, the
transform from that frame to the ground-truth world (`align_world`, fitted over the whole trajectory
from the full camera poses). Odometry that restarted after losing track has one world per map, each
registered on its own frames (`align_maps`), as multi-map SLAM is evaluated; each result is carried by
the alignment of the map it says it is in."""

from __future__ import annotations

import logging
from dataclasses import dataclass, fields
from enum import StrEnum

import numpy as np

from estimator.metrics import axis_angle_error, axis_distance
from streamer.poses.metrics import align_poses
from streamer.sources.base import GroundTruth

log = logging.getLogger(__name__)

IOU_MATCH = 0.5


def iou_1d(a: tuple[int, int], b: tuple[int, int]) -> float:
    """IoU of two inclusive frame intervals."""
    inter = min(a[1], b[1]) - max(a[0], b[0]) + 1
    union = max(a[1], b[1]) - min(a[0], b[0]) + 1
    return max(inter, 0) / union if union > 0 else 0.0


def match_segments(pred: list[tuple[int, int]], gt: list[tuple[int, int]]) -> list[tuple[int, int, float]]:
    """Greedy one-to-one matching, best IoU first; only pairs with IoU > 0.5 (which makes greedy
    optimal: an interval can overlap two disjoint ones by more than half at most once)."""
    pairs = sorted(((iou_1d(p, g), i, j) for i, p in enumerate(pred) for j, g in enumerate(gt)), reverse=True)
    used_p, used_g, out = set(), set(), []
    for iou, i, j in pairs:
        if iou <= IOU_MATCH:
            break
        if i not in used_p and j not in used_g:
            used_p.add(i)
            used_g.add(j)
            out.append((i, j, iou))
    return sorted(out)


def align_world(T_est: np.ndarray, T_gt: np.ndarray) -> np.ndarray:
    """gt_T_est: the rigid transform from the estimated world to the ground-truth world, fitted over the
    whole trajectory from the full camera poses (orientation and position; no scale: RGB-D odometry is
    metric), as the paper registers DROID-SLAM maps before scoring. Frames unknown in either are left out.

    Why full poses and not positions only (Umeyama on camera centres): θ_err is the angle between axis
    directions, so it inherits the alignment's rotation error one to one. Positions of a handheld path
    spanning a metre or two, often close to a line, pin that rotation poorly (a 2 cm ATE tilted the fit
    by ~5°, and the rotation about a straight path's line is not observed at all), while each frame's
    orientation observes the whole rotation: R is the chordal mean of R_gt R_estᵀ, then t the mean of
    p_gt − R p_est (`streamer.poses.metrics.align_poses`)."""
    ok = np.isfinite(T_est).all(axis=(1, 2)) & np.isfinite(T_gt).all(axis=(1, 2))
    if ok.sum() < 3:
        raise ValueError("fewer than 3 frames have both an estimated and a ground-truth pose")
    return align_poses(T_est, T_gt)


def align_maps(T_est: np.ndarray, T_gt: np.ndarray, maps: np.ndarray) -> dict[int, np.ndarray]:
    """{map: gt_T_map} for every map with at least 3 frames known in both (`align_world` on its frames).
    maps: (N,) the map of each estimated pose (-1: unknown)."""
    T_est, maps = np.asarray(T_est, float), np.asarray(maps)
    out = {}
    for m in np.unique(maps[maps >= 0]):
        T_m = np.where((maps == m)[:, None, None], T_est, np.nan)
        try:
            out[int(m)] = align_world(T_m, T_gt)
        except ValueError:
            log.warning("map %d: fewer than 3 frames with ground truth; its results cannot be registered", m)
    return out


class Outcome(StrEnum):
    ESTIMATED = "estimated"  # matched, estimated, the right type
    WRONG_TYPE = "wrong_type"  # matched and estimated, the other type
    FAILED = "failed"  # matched, but the estimator gave no joint (`cause`: its Failure)
    UNREGISTERED = "unregistered"  # estimated in an odometry map with no alignment to the ground truth
    MISSED = "missed"  # no predicted segment matches (`cause`: what the segmenter did instead)
    SPURIOUS = "spurious"  # a predicted segment that matches no interaction


# Why an interaction was missed, from the segments and discarded segments that overlap it.
NO_SEGMENT = "no_segment"  # nothing overlaps it: the hand signal never opened a segment
MERGED = "merged"  # a segment spans it and another interaction (the hand stayed in view)
BOUNDARIES = "boundaries"  # a segment overlaps it, but by IoU ≤ 0.5
DISCARDED_LONG = "discarded_long"  # the segment was dropped for exceeding T_max
DISCARDED_SHORT = "discarded_short"  # ... or for being shorter than T_min

ESTIMATE_OUTCOMES = (Outcome.ESTIMATED, Outcome.WRONG_TYPE)


@dataclass
class Interaction:
    """One ground-truth interaction (or one spurious predicted segment) and how it was scored."""

    sequence: str
    scene: str
    outcome: Outcome
    cause: str = ""  # the Failure value (failed) or a missed cause; "" otherwise
    object: str | None = None
    gt_type: str | None = None
    difficulty: str | None = None  # the object's EASY/HARD (the paper's tables)
    material: str | None = None  # the part's front (generated sequences: matte, dark, metal, glass, flat)
    gt_start: int = -1
    gt_end: int = -1
    segment_id: int = -1  # the predicted segment, when there is one
    pred_start: int = -1
    pred_end: int = -1
    iou: float = float("nan")
    pred_type: str | None = None  # None unless estimated
    evidence: str | None = None  # what the estimate came from: "tracks" or "hand" (the hand cue)
    theta_err_deg: float = float("nan")
    d_m: float = float("nan")  # revolute only
    axis_sigma_deg: float = float("nan")
    num_tracks: int = 0
    first_estimate_frame: int = -1
    map: int = 0
    # The estimate's θ span over the true one during the interaction (right type only, where the truth
    # has joint values): a planner reads theta_range as how far the part opens.
    range_ratio: float = float("nan")

    @property
    def has_estimate(self) -> bool:
        return self.outcome in ESTIMATE_OUTCOMES

    @classmethod
    def from_dict(cls, d: dict) -> Interaction:
        """Back from JSON, where unknown numbers are null."""
        kw = {}
        for f in fields(cls):
            if f.name in d:
                v = d[f.name]
                kw[f.name] = float("nan") if v is None and f.type == "float" else v
        kw["outcome"] = Outcome(kw["outcome"])
        return cls(**kw)


def _missed_cause(gt: tuple[int, int], others: list[tuple[int, int]], pred: list[tuple[int, int]],
                  discarded: list[tuple[int, int, str]]) -> str:
    overlapping = [p for p in pred if iou_1d(p, gt) > 0]
    if any(any(iou_1d(p, o) > 0 for o in others) for p in overlapping):
        return MERGED
    if overlapping:
        return BOUNDARIES
    for start, end, reason in discarded:
        if iou_1d((start, end), gt) > 0:
            return DISCARDED_LONG if "T_max" in reason else DISCARDED_SHORT
    return NO_SEGMENT


def score_sequence(results: dict, gt: GroundTruth, scene: str = "",
                   world_align: np.ndarray | dict[int, np.ndarray] | None = None,
                   discarded: list[tuple[int, int, str]] = (),
                   materials: dict[str, str] | None = None,
                   joint_states: dict[str, np.ndarray] | None = None) -> tuple[list[Interaction], dict]:
    """Rows of one sequence's results (the results JSON's dict) and its detection counts.

    world_align: one transform for all results, or {map: transform} (`align_maps`); a result in a map
    without one cannot be put in the ground-truth world and is `UNREGISTERED`. discarded: (start,
    end, reason) of the segments the segmenter dropped, to tell why an interaction was missed.
    materials: {object: front material}, where the sequence says. joint_states: {object: θ per frame},
    where the truth has them."""
    arts = results["articulations"]
    name = results["sequence"]
    pred = [tuple(a["segment"]) for a in arts]
    truth = [(s.start, s.end) for s in gt.segments]
    matched = {j: (i, iou) for i, j, iou in match_segments(pred, truth)}
    only = next(iter(gt.axes.values())) if len(gt.axes) == 1 else None
    rows = []
    for j, seg in enumerate(gt.segments):
        axis_gt = gt.axes.get(seg.object) if seg.object else only
        if axis_gt is None:
            log.warning("%s: ground-truth segment %s names no known object; scored for detection only",
                        name, (seg.start, seg.end))
            continue
        row = Interaction(name, scene, Outcome.MISSED, object=axis_gt.name, gt_type=axis_gt.type,
                          difficulty=axis_gt.difficulty, gt_start=seg.start, gt_end=seg.end,
                          material=(materials or {}).get(axis_gt.name))
        rows.append(row)
        if j not in matched:
            others = [t for k, t in enumerate(truth) if k != j]
            row.cause = _missed_cause(truth[j], others, pred, list(discarded))
            continue
        i, row.iou = matched[j]
        art = arts[i]
        row.segment_id, (row.pred_start, row.pred_end) = int(art.get("id", i)), art["segment"]
        row.num_tracks, row.map = int(art.get("num_tracks") or 0), int(art.get("map") or 0)
        row.first_estimate_frame = int(art.get("first_estimate_frame", -1) or -1)
        if art["status"] != "ok":
            row.outcome, row.cause = Outcome.FAILED, art.get("failure") or "unknown"
            continue
        align = world_align.get(row.map) if isinstance(world_align, dict) else world_align
        if isinstance(world_align, dict) and align is None:
            log.warning("%s: segment %s is in map %s, which has no alignment; scored as unregistered",
                        name, tuple(art["segment"]), row.map)
            row.outcome, row.cause = Outcome.UNREGISTERED, Outcome.UNREGISTERED.value
            continue
        axis, origin = np.asarray(art["axis"], float), np.asarray(art["origin"], float)
        if align is not None:
            axis, origin = align[:3, :3] @ axis, align[:3, :3] @ origin + align[:3, 3]
        row.theta_err_deg = float(np.degrees(axis_angle_error(axis, axis_gt.axis)))
        if axis_gt.type == "revolute":
            row.d_m = float(axis_distance(origin, axis, axis_gt.position, axis_gt.axis))
        row.pred_type, row.evidence = art["type"], art.get("evidence") or "tracks"
        row.axis_sigma_deg = float(art["axis_sigma_deg"]) if art.get("axis_sigma_deg") is not None else np.nan
        right = axis_gt.type is None or art["type"] == axis_gt.type
        row.outcome = Outcome.ESTIMATED if right else Outcome.WRONG_TYPE
        row.cause = "" if right else Outcome.WRONG_TYPE.value
        theta_gt = (joint_states or {}).get(axis_gt.name)
        if right and theta_gt is not None and art.get("theta_range") is not None:
            span = float(np.ptp(theta_gt[seg.start: seg.end + 1]))
            lo, hi = art["theta_range"]
            row.range_ratio = (hi - lo) / span if span > 0 else float("nan")
    hit = {i for i, _ in matched.values()}
    for i, art in enumerate(arts):
        if i not in hit:
            rows.append(Interaction(name, scene, Outcome.SPURIOUS, cause=Outcome.SPURIOUS.value,
                                    segment_id=int(art.get("id", i)), pred_start=int(art["segment"][0]),
                                    pred_end=int(art["segment"][1]), pred_type=art.get("type")))
    counts = {"predicted": len(pred), "ground_truth": len(truth), "matched": len(matched)}
    return rows, counts
