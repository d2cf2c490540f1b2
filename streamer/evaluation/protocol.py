"""The Arti4D evaluation protocol (SPEC §7; paper supplementary S.1).

Predicted segments are matched one-to-one to ground-truth segments by 1-D IoU > 0.5; each match is
scored by the axis angle θ_err, for revolute joints the axis-line distance d, and the joint type.
Results whose poses came from odometry live in the estimated world frame: pass `world_align`, the
transform from that frame to the ground-truth world (`align_world`, fitted over the whole trajectory
from the full camera poses). Odometry that restarted after losing track has one world per map, each
registered on its own frames (`align_maps`), as multi-map SLAM is evaluated; each result is carried by
the alignment of the map it says it is in."""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass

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


@dataclass
class Match:
    sequence: str
    scene: str
    object: str | None
    gt_type: str | None
    pred_type: str | None
    difficulty: str | None
    iou: float
    theta_err_deg: float
    d_m: float  # revolute only, NaN otherwise


def score_sequence(results: dict, gt: GroundTruth, scene: str = "",
                   world_align: np.ndarray | dict[int, np.ndarray] | None = None) -> tuple[list[Match], dict]:
    """Matches of one sequence's results (SPEC §6 dict) and its detection counts. world_align: one
    transform for all results, or {map: transform} (`align_maps`); a result in a map without one
    cannot be put in the ground-truth world and is scored as failed."""
    arts = results["articulations"]
    pred = [tuple(a["segment"]) for a in arts]
    truth = [(s.start, s.end) for s in gt.segments]
    matches = []
    for i, j, iou in match_segments(pred, truth):
        art, seg = arts[i], gt.segments[j]
        only = next(iter(gt.axes.values())) if len(gt.axes) == 1 else None
        axis_gt = gt.axes.get(seg.object) if seg.object else only
        if axis_gt is None:
            log.warning("%s: ground-truth segment %s names no known object; scored for detection only",
                        results["sequence"], (seg.start, seg.end))
            continue
        ok = art["status"] == "ok"
        align = world_align.get(art.get("map", 0)) if isinstance(world_align, dict) else world_align
        if ok and isinstance(world_align, dict) and align is None:
            log.warning("%s: segment %s is in map %s, which has no alignment; scored as failed",
                        results["sequence"], tuple(art["segment"]), art.get("map", 0))
            ok = False
        theta = d = float("nan")
        if ok:
            axis, origin = np.asarray(art["axis"], float), np.asarray(art["origin"], float)
            if align is not None:
                axis, origin = align[:3, :3] @ axis, align[:3, :3] @ origin + align[:3, 3]
            theta = np.degrees(axis_angle_error(axis, axis_gt.axis))
            if axis_gt.type == "revolute":
                d = axis_distance(origin, axis, axis_gt.position, axis_gt.axis)
        matches.append(Match(results["sequence"], scene, axis_gt.name, axis_gt.type, art["type"] if ok else None,
                             axis_gt.difficulty, iou, float(theta), float(d)))
    counts = {"predicted": len(pred), "ground_truth": len(truth),
              "matched": len(match_segments(pred, truth))}
    return matches, counts


def _mean(values) -> float | None:
    values = [v for v in values if np.isfinite(v)]
    return float(np.mean(values)) if values else None


def summarize(matches: list[Match], counts: list[dict]) -> dict:
    """SPEC §7's table: mean θ_err per type, mean d (revolute), type accuracy per GT type, each also by
    difficulty and scene; detection precision and recall. A failed segment counts as a wrong type."""

    def table(ms: list[Match]) -> dict:
        out = {}
        for kind in ("prismatic", "revolute"):
            of = [m for m in ms if m.gt_type == kind]
            out[kind] = {
                "n": len(of),
                "theta_err_deg": _mean([m.theta_err_deg for m in of]),
                "type_accuracy": (sum(m.pred_type == kind for m in of) / len(of)) if of else None,
            }
            if kind == "revolute":
                out[kind]["d_m"] = _mean([m.d_m for m in of])
        return out

    n_pred = sum(c["predicted"] for c in counts)
    n_gt = sum(c["ground_truth"] for c in counts)
    n_match = sum(c["matched"] for c in counts)
    return {
        "overall": table(matches),
        "by_difficulty": {d: table([m for m in matches if m.difficulty == d]) for d in ("EASY", "HARD")},
        "by_scene": {s: table([m for m in matches if m.scene == s]) for s in sorted({m.scene for m in matches})},
        "detection": {"precision": n_match / n_pred if n_pred else None,
                      "recall": n_match / n_gt if n_gt else None,
                      "predicted": n_pred, "ground_truth": n_gt, "matched": n_match},
        "matches": [asdict(m) for m in matches],
    }


def format_summary(summary: dict) -> str:
    o, det = summary["overall"], summary["detection"]
    f = lambda x, spec: "–" if x is None else format(x, spec)  # noqa: E731
    lines = [
        "                 θ_err [deg]   d [m]   type acc.   n",
        f"  prismatic      {f(o['prismatic']['theta_err_deg'], '9.2f')}      –     "
        f"{f(o['prismatic']['type_accuracy'], '7.2f')}   {o['prismatic']['n']}",
        f"  revolute       {f(o['revolute']['theta_err_deg'], '9.2f')}   {f(o['revolute']['d_m'], '6.3f')}  "
        f"{f(o['revolute']['type_accuracy'], '7.2f')}   {o['revolute']['n']}",
        f"  segments: precision {f(det['precision'], '.2f')}, recall {f(det['recall'], '.2f')} "
        f"({det['matched']} matched of {det['predicted']} predicted, {det['ground_truth']} true)",
    ]
    return "\n".join(lines)
