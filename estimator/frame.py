"""The one type that crosses from `streamer` (I/O) into `estimator` (computation)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class Frame:
    """One RGB-D observation.

    Conventions: pixels are (u, v) = (column, row); K is the 3x3 pinhole matrix of the (registered)
    colour camera; depth is pixel-aligned with rgb, in metres, 0 or NaN where invalid; T_wc is the
    camera-to-world pose (OpenCV camera axes: x right, y down, z forward), None when unknown.
    """

    index: int
    timestamp: float  # seconds
    rgb: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray  # (H, W) float32, metres
    K: np.ndarray  # (3, 3) float64
    T_wc: np.ndarray | None = None  # (4, 4) float64
    hand_mask: np.ndarray | None = None  # (H, W) bool, ground truth when the source has it

    @property
    def size(self) -> tuple[int, int]:
        """(width, height)."""
        return self.rgb.shape[1], self.rgb.shape[0]

    def with_pose(self, T_wc: np.ndarray | None) -> Frame:
        return Frame(self.index, self.timestamp, self.rgb, self.depth, self.K, T_wc, self.hand_mask)
