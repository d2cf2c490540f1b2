"""Pose providers: where T_wc comes from, one frame at a time (ground truth, a file, odometry)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from estimator.frame import Frame


@dataclass
class PoseEstimate:
    T_wc: np.ndarray | None  # (4, 4) camera-to-world, None when unknown
    reason: str = ""  # why unknown
    map: int = 0  # the world frame T_wc is in: odometry that restarts after losing track starts a new one


class PoseProvider(Protocol):
    name: str
    uses_exclude: bool  # False: the caller need not compute `exclude` (it costs ~2 ms a frame)

    def __call__(self, frame: Frame, exclude: np.ndarray | None = None,
                 exclude_core: np.ndarray | None = None) -> PoseEstimate:
        """The pose of `frame`. `exclude` (H, W) bool marks pixels not to trust (the hand and the
        currently moving part), which odometry must ignore. `exclude_core` ⊆ `exclude`, when given, is
        what must be ignored even where the rest of `exclude` leaves too little to register the frame
        (Open3D uses it; KISS-ICP, whose point clouds keep enough, always ignores all of `exclude`)."""
        ...


def untrusted(frame: Frame, exclude: np.ndarray | None) -> np.ndarray | None:
    """`exclude` (the caller's mask, from the previous frame during `run`) together with this frame's own
    hand mask when the frame carries one: the hand moves tens of pixels a frame, so the previous mask
    alone can leave its edge in."""
    hand = frame.hand_mask
    if exclude is None or hand is None:
        return hand if exclude is None else exclude
    return np.asarray(exclude, dtype=bool) | np.asarray(hand, dtype=bool)
