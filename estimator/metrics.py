"""Articulation error metrics of the Arti4D protocol (paper supplementary S.1; docs/evaluation.md)."""

from __future__ import annotations

import numpy as np

# Below this ‖â×a‖ the two axes count as parallel and d falls back to the point-to-line distance.
_PARALLEL = 1e-4


def _unit(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    n = np.linalg.norm(a)
    if not np.isfinite(n) or n == 0.0:
        raise ValueError(f"axis must be a non-zero finite vector, got {a}")
    return a / n


def axis_angle_error(a_hat: np.ndarray, a: np.ndarray) -> float:
    """θ_err = arccos(|â·a|) in radians: the angle between the axis lines, direction sign ignored."""
    return float(np.arccos(np.clip(abs(np.dot(_unit(a_hat), _unit(a))), 0.0, 1.0)))


def axis_distance(p_hat: np.ndarray, a_hat: np.ndarray, p: np.ndarray, a: np.ndarray) -> float:
    """Line-to-line distance d (m) between the predicted axis (p̂, â) and the true one (p, a).

    d = |(p̂ − p)·(â×a)| / ‖â×a‖, or ‖(p̂ − p)×a‖ when ‖â×a‖ ≤ 1e-4 (nearly parallel axes).
    """
    a_hat, a = _unit(a_hat), _unit(a)
    dp = np.asarray(p_hat, dtype=float) - np.asarray(p, dtype=float)
    n = np.cross(a_hat, a)
    nn = float(np.linalg.norm(n))
    if nn <= _PARALLEL:
        return float(np.linalg.norm(np.cross(dp, a)))
    return float(abs(np.dot(dp, n)) / nn)
