"""The oracle hand detector: the sequence's ground-truth hand masks (synthetic data has them)."""

from __future__ import annotations

import numpy as np

from estimator.frame import Frame


class OracleHands:
    """Ground-truth hand masks; a frame without one (a source that lost it) has no hand."""

    name = "oracle"

    def __call__(self, frame: Frame) -> np.ndarray:
        if frame.hand_mask is None:
            return np.zeros(frame.rgb.shape[:2], dtype=bool)
        return np.asarray(frame.hand_mask, dtype=bool)
