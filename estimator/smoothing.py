"""Trajectory smoothing (paper eq. 1).

    E(p) = Σ_t v_t ‖p_t − p̂_t‖² + λ_vel ‖p_t − p_{t−1}‖² + λ_jerk ‖p_t − 3p_{t−1} + 3p_{t−2} − p_{t−3}‖²

with p̂ the observed (lifted) points and v_t ∈ {0, 1} (or any weight ≥ 0) their visibility. E is
quadratic and separable per coordinate, so its minimiser solves the normal equations

    (V + λ_vel D₁ᵀD₁ + λ_jerk D₃ᵀD₃) p = V p̂,

D₁, D₃ the first- and third-difference operators. The matrix is symmetric and banded (bandwidth 3: D₃
couples four consecutive frames). It is positive definite as soon as one v_t > 0 when λ_vel > 0 (the
null spaces of D₁ and D₃ intersect in the constants only), and with λ_vel = 0 once three frames are
seen (D₃'s null space is the quadratics). A banded Cholesky then solves it exactly in O(T) — cheap
enough to re-solve a growing track from scratch at every chunk, which keeps the result identical to a
batch solve. With both λ zero there is nothing to smooth: the observations are returned.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import solveh_banded

_BW = 3  # half bandwidth


def _difference_bands(T: int, lambda_vel: float, lambda_jerk: float) -> np.ndarray:
    """Upper banded form (scipy `solveh_banded`, shape (4, T)) of λ_vel D₁ᵀD₁ + λ_jerk D₃ᵀD₃."""
    ab = np.zeros((_BW + 1, T))
    # Accumulate each difference row's outer product cᵀc into the bands: row i of D_k touches frames
    # i..i+k with coefficients c; entry (i+a, i+b), b ≥ a, lands in ab[BW − (b − a), i + b].
    for lam, c in ((lambda_vel, np.array([-1.0, 1.0])), (lambda_jerk, np.array([-1.0, 3.0, -3.0, 1.0]))):
        k = len(c) - 1
        if lam == 0.0 or T <= k:
            continue
        rows = T - k
        for a in range(k + 1):
            for b in range(a, k + 1):
                ab[_BW - (b - a), b : b + rows] += lam * c[a] * c[b]
    return ab


def _singular(v: np.ndarray, lambda_vel: float, lambda_jerk: float) -> bool:
    """Whether the system is singular for weights v: no velocity term, and no jerk term or fewer than
    three frames seen (D₃'s null space, the quadratics, is then not pinned)."""
    return lambda_vel == 0.0 and (lambda_jerk == 0.0 or np.count_nonzero(v > 0) < 3)


def smooth_track(
    p_hat: np.ndarray, v: np.ndarray, lambda_vel: float = 0.0, lambda_jerk: float = 5.0
) -> np.ndarray:
    """Minimise E for one track. p_hat (T, D) observations (NaN allowed where v = 0), v (T,) weights.

    Returns (T, D); all NaN if no frame has weight (E has no unique minimiser then).
    """
    p_hat = np.asarray(p_hat, dtype=float)
    v = np.asarray(v, dtype=float).reshape(-1)
    T = p_hat.shape[0]
    if T == 0 or not np.any(v > 0):
        return np.full_like(p_hat, np.nan)
    obs = np.where(v[:, None] > 0, np.nan_to_num(p_hat), 0.0)
    if _singular(v, lambda_vel, lambda_jerk):
        if lambda_jerk == 0.0:
            return np.where(v[:, None] > 0, p_hat, np.nan)
        lambda_vel = 1e-6  # a quadratic through fewer than three points is not unique: the nearest constant one
    ab = _difference_bands(T, lambda_vel, lambda_jerk)
    ab[_BW] += v
    return solveh_banded(ab, v[:, None] * obs, lower=False, check_finite=False)


def smooth_tracks(
    p_hat: np.ndarray, visible: np.ndarray, lambda_vel: float = 0.0, lambda_jerk: float = 5.0
) -> np.ndarray:
    """Smooth every track of a (T, N, 3) array with (T, N) visibility; the difference bands are shared."""
    p_hat = np.asarray(p_hat, dtype=float)
    T, N = p_hat.shape[:2]
    out = np.full_like(p_hat, np.nan)
    if T == 0:
        return out
    base = _difference_bands(T, lambda_vel, lambda_jerk)
    v_all = np.asarray(visible, dtype=float)
    for j in range(N):
        v = v_all[:, j]
        if not np.any(v > 0):
            continue
        if _singular(v, lambda_vel, lambda_jerk):
            out[:, j] = smooth_track(p_hat[:, j], v, lambda_vel, lambda_jerk)
            continue
        ab = base.copy()
        ab[_BW] += v
        obs = np.where(v[:, None] > 0, np.nan_to_num(p_hat[:, j]), 0.0)
        out[:, j] = solveh_banded(ab, v[:, None] * obs, lower=False, check_finite=False)
    return out


def smoothing_energy(
    p: np.ndarray, p_hat: np.ndarray, v: np.ndarray, lambda_vel: float, lambda_jerk: float
) -> float:
    """E(p) evaluated directly from its definition (for tests and diagnostics)."""
    p = np.asarray(p, dtype=float)
    obs = np.where(np.asarray(v)[:, None] > 0, np.nan_to_num(p_hat), 0.0)
    e = float(np.sum(np.asarray(v, dtype=float) * np.sum((p - obs) ** 2, axis=1)))
    if len(p) > 1:
        e += lambda_vel * float(np.sum((p[1:] - p[:-1]) ** 2))
    if len(p) > 3:
        e += lambda_jerk * float(np.sum((p[3:] - 3 * p[2:-1] + 3 * p[1:-2] - p[:-3]) ** 2))
    return e
