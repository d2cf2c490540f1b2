"""What every hand detector shares: the `HandDetector` protocol and the hand signal d_t.

A detector turns a frame into a binary hand mask H_t (paper §3.1); the front-end reduces the mask to
d_t (`hand_signal`) and segments interactions on its moving average. A new backend (the oracle, the
classical skin detector, a learned segmenter) implements the protocol and is added to
`estimator.hands.make_hand_detector`.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from estimator.frame import Frame


class HandDetector(Protocol):
    """A hand detector: called once per frame, in stream order. It may keep state over a stream (the
    skin detector does); a frame index that does not increase starts a new stream."""

    name: str  # the `hands.detector` value that selects it

    def __call__(self, frame: Frame) -> np.ndarray:
        """(H, W) bool hand mask of the frame."""
        ...


_BORDER_DIST: dict[tuple[int, int], np.ndarray] = {}


def border_distance(shape: tuple[int, int]) -> np.ndarray:
    """(H, W) distance of each pixel to the image border, in units of the shorter side (cached)."""
    if shape not in _BORDER_DIST:
        H, W = shape
        r = np.minimum(np.arange(H)[:, None], np.arange(H)[::-1, None])
        c = np.minimum(np.arange(W)[None, :], np.arange(W)[None, ::-1])
        _BORDER_DIST[shape] = (np.minimum(r, c) / max(1, min(H, W))).astype(np.float32)
    return _BORDER_DIST[shape]


def hand_signal(mask: np.ndarray, min_area: float, min_reach: float = 0.0) -> bool:
    """d_t: the hand is visible when its mask covers at least `min_area` of the image and reaches at
    least `min_reach` (fraction of the shorter side) in from the image border. The second test tells a
    hand reaching into the scene from a forearm resting at the edge of the view between two
    interactions, which would otherwise join them into one (and usually over-long) segment."""
    if not mask.size or np.count_nonzero(mask) / mask.size < min_area:  # a bool mean costs 10 times more
        return False
    return min_reach <= 0 or float(border_distance(mask.shape)[mask].max()) >= min_reach
