"""Per-object fusion: repeated interactions with one object get one object_id and a fused axis."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from estimator.config import FusionConfig
from estimator.metrics import axis_angle_error
from estimator.types import REVOLUTE, ArticulationResult

UNKNOWN_SIGMA_DEG = 5.0  # deg: the axis σ that weights a result without a finite one of its own


@dataclass
class FusedObject:
    object_id: int
    type: str
    axis: np.ndarray
    origin: np.ndarray
    weight: float
    members: list = field(default_factory=list)  # result ids


def _point_line(x, p, a) -> float:
    a = a / np.linalg.norm(a)
    return float(np.linalg.norm(np.cross(np.asarray(x) - p, a)))


class ObjectFusion:
    """Repeated interactions with one object → one object_id.

    A result joins an existing object of the same type whose axis is within `max_angle_deg` and whose
    axis line passes within `max_dist` (revolute) / `max_dist_prismatic` (prismatic, whose line is only
    defined by the part's points) of this result's; the object's axis is then the σ-weighted mean.
    """

    def __init__(self, cfg: FusionConfig | None = None):
        self.cfg = cfg or FusionConfig()
        self.max_angle = np.deg2rad(self.cfg.max_angle_deg)
        self.max_dist = self.cfg.max_dist
        self.max_dist_prismatic = self.cfg.max_dist_prismatic
        self.objects: list[FusedObject] = []

    def add(self, result: ArticulationResult) -> int:
        j = result.joint
        if j is None or result.failure is not None:
            result.object_id = -1
            return -1
        s = j.axis_sigma_deg if np.isfinite(j.axis_sigma_deg) and j.axis_sigma_deg > 0 else UNKNOWN_SIGMA_DEG
        w = 1.0 / s**2
        best, best_d = None, np.inf
        for o in self.objects:
            if o.type != j.type:
                continue
            ang = axis_angle_error(j.axis, o.axis)
            # Near the parts, not where two almost parallel lines cross far away: each origin's
            # distance to the other's line, averaged.
            d = 0.5 * (_point_line(j.origin, o.origin, o.axis) + _point_line(o.origin, j.origin, j.axis))
            lim = self.max_dist if j.type == REVOLUTE else self.max_dist_prismatic
            if ang <= self.max_angle and d <= lim and d < best_d:
                best, best_d = o, d
        if best is None:
            best = FusedObject(len(self.objects), j.type, j.axis.copy(), j.origin.copy(), 0.0)
            self.objects.append(best)
            best.weight = w
        else:
            a = j.axis if np.dot(j.axis, best.axis) >= 0 else -j.axis
            tot = best.weight + w
            ax = best.weight * best.axis + w * a
            best.axis = ax / np.linalg.norm(ax)
            best.origin = (best.weight * best.origin + w * j.origin) / tot  # σ-weighted too
            best.weight = tot
        best.members.append(result.id)
        result.object_id = best.object_id
        return best.object_id
