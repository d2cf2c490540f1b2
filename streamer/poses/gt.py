"""Ground-truth camera poses: what the sequence itself records (Arti4D odometry, synthetic truth)."""

from __future__ import annotations

import numpy as np

from estimator.frame import Frame
from streamer.poses.base import NO_EXCLUSION, Exclusion, PoseEstimate


class GroundTruthPoses:
    """T_wc from `source.gt.T_wc[frame.index]` when the source has a ground-truth table, else `frame.T_wc`.

    A frame whose ground-truth pose is missing or not finite is unknown (shown, not used for estimation).
    """

    name = "gt"

    def __init__(self, source=None):
        gt = getattr(source, "gt", None) if source is not None else None
        T = getattr(gt, "T_wc", None)
        self._T_wc = None if T is None else np.asarray(T, dtype=float)

    def __call__(self, frame: Frame, exclusion: Exclusion = NO_EXCLUSION) -> PoseEstimate:
        if self._T_wc is not None:
            if not 0 <= frame.index < len(self._T_wc):
                return PoseEstimate(None, f"no ground-truth pose for frame {frame.index}")
            T = self._T_wc[frame.index]
        elif frame.T_wc is not None:
            T = np.asarray(frame.T_wc, dtype=float)
        else:
            return PoseEstimate(None, "the sequence has no ground-truth pose for this frame")
        if not np.isfinite(T).all():
            return PoseEstimate(None, f"ground-truth pose of frame {frame.index} is missing (NaN)")
        return PoseEstimate(T.copy())
