"""Pose providers: where T_wc comes from, one frame at a time (ground truth, a file, odometry).

Every provider is called the same way, `provider(frame, exclusion)`, so a caller need not know which
kind it holds. The exclusion masks cost ~2 ms a frame, so `Exclusion` computes them only when a
provider reads them: odometry does, ground truth and files do not."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from estimator.frame import Frame


@dataclass
class PoseEstimate:
    T_wc: np.ndarray | None  # (4, 4) camera-to-world, None when unknown
    reason: str = ""  # why unknown
    map: int = 0  # the world frame T_wc is in: odometry that restarts after losing track starts a new one


class Exclusion:
    """The pixels of a frame odometry must not trust: `mask` (H, W) bool, the hand and the currently
    moving part, and `core` ⊆ `mask`, what must be ignored even where the rest of `mask` leaves too
    little to register the frame (None: no core given). Both None: nothing known to exclude.

    `Exclusion(mask, core)` holds given masks; `Exclusion.lazy(compute)` calls `compute()` → (mask,
    core) or None on the first read of either, once."""

    __slots__ = ("_compute", "_masks")

    def __init__(self, mask: np.ndarray | None = None, core: np.ndarray | None = None):
        self._compute: Callable[[], tuple[np.ndarray, np.ndarray] | None] | None = None
        self._masks: tuple[np.ndarray | None, np.ndarray | None] | None = (mask, core)

    @classmethod
    def lazy(cls, compute: Callable[[], tuple[np.ndarray, np.ndarray] | None]) -> Exclusion:
        ex = cls()
        ex._compute, ex._masks = compute, None
        return ex

    def _get(self) -> tuple[np.ndarray | None, np.ndarray | None]:
        if self._masks is None:
            self._masks = self._compute() or (None, None)
            self._compute = None
        return self._masks

    @property
    def mask(self) -> np.ndarray | None:
        return self._get()[0]

    @property
    def core(self) -> np.ndarray | None:
        return self._get()[1]


NO_EXCLUSION = Exclusion()


class PoseProvider(Protocol):
    name: str

    def __call__(self, frame: Frame, exclusion: Exclusion = NO_EXCLUSION) -> PoseEstimate:
        """The pose of `frame`; odometry ignores `exclusion.mask` (Open3D falls back to
        `exclusion.core` where the mask leaves too little; KISS-ICP, whose point clouds keep enough,
        always ignores all of the mask). Providers that do not look at the pixels never read it."""
        ...


def untrusted(frame: Frame, exclude: np.ndarray | None) -> np.ndarray | None:
    """`exclude` (the caller's mask, from the previous frame during `run`) together with this frame's own
    hand mask when the frame carries one: the hand moves tens of pixels a frame, so the previous mask
    alone can leave its edge in."""
    hand = frame.hand_mask
    if exclude is None or hand is None:
        return hand if exclude is None else exclude
    return np.asarray(exclude, dtype=bool) | np.asarray(hand, dtype=bool)
