"""Lie-group helpers for SO(3)/SE(3) and closed-form point-set alignment.

Twists are ξ = (ω, v), rotation part first (the convention of the paper and of GTSAM's Pose3), so that
exp(ξθ) with ‖ω‖ = 1 is a rotation by θ about the line through ω×v with direction ω, and with ω = 0,
‖v‖ = 1 a translation by θ along v.
"""

from __future__ import annotations

import numpy as np

_EPS = 1e-10


def hat(w: np.ndarray) -> np.ndarray:
    """so(3) hat: the skew matrix [w]× with [w]× x = w × x."""
    w = np.asarray(w, dtype=float)
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def vee(W: np.ndarray) -> np.ndarray:
    """Inverse of `hat` (takes the skew part, so slightly non-skew input is tolerated)."""
    W = np.asarray(W, dtype=float)
    return 0.5 * np.array([W[2, 1] - W[1, 2], W[0, 2] - W[2, 0], W[1, 0] - W[0, 1]])


def se3_hat(xi: np.ndarray) -> np.ndarray:
    """se(3) hat: (ω, v) → the 4×4 matrix [[ω]×, v; 0, 0]."""
    xi = np.asarray(xi, dtype=float)
    X = np.zeros((4, 4))
    X[:3, :3] = hat(xi[:3])
    X[:3, 3] = xi[3:]
    return X


def se3_vee(X: np.ndarray) -> np.ndarray:
    X = np.asarray(X, dtype=float)
    return np.concatenate([vee(X[:3, :3]), X[:3, 3]])


def _coeffs(theta: float) -> tuple[float, float, float]:
    """A = sin θ/θ, B = (1−cos θ)/θ², C = (θ − sin θ)/θ³, with Taylor series near 0 (no cancellation)."""
    if theta < 1e-4:
        t2 = theta * theta
        return 1.0 - t2 / 6.0, 0.5 - t2 / 24.0, 1.0 / 6.0 - t2 / 120.0
    s, c = np.sin(theta), np.cos(theta)
    return s / theta, (1.0 - c) / theta**2, (theta - s) / theta**3


def so3_exp(w: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation vector → R ∈ SO(3)."""
    w = np.asarray(w, dtype=float)
    A, B, _ = _coeffs(float(np.linalg.norm(w)))
    W = hat(w)
    return np.eye(3) + A * W + B * (W @ W)


def so3_log(R: np.ndarray) -> np.ndarray:
    """R ∈ SO(3) → rotation vector with angle in [0, π]; robust near 0 and near π."""
    R = np.asarray(R, dtype=float)
    cos_t = np.clip(0.5 * (np.trace(R) - 1.0), -1.0, 1.0)
    theta = float(np.arccos(cos_t))
    if theta < 1e-4:
        # sin θ ≈ θ: the skew part is already θ·axis to second order.
        return vee(R) * (1.0 + theta**2 / 6.0)
    if np.pi - theta < 1e-3:
        # sin θ → 0: read the axis from the symmetric part, R + Rᵀ = 2cosθ I + 2(1−cosθ) a aᵀ.
        S = 0.5 * (R + R.T) - cos_t * np.eye(3)
        k = int(np.argmax(np.diag(S)))
        a = S[:, k] / np.sqrt(max(S[k, k], _EPS))
        a /= np.linalg.norm(a)
        # The sign of a follows the (small) skew part; at exactly π either sign is right.
        if np.dot(vee(R), a) < 0:
            a = -a
        return theta * a
    return vee(R) * (theta / np.sin(theta))


def so3_left_jacobian(w: np.ndarray) -> np.ndarray:
    """J_l(w) = I + B[w]× + C[w]×², the V matrix of the SE(3) exponential."""
    A, B, C = _coeffs(float(np.linalg.norm(w)))
    W = hat(w)
    return np.eye(3) + B * W + C * (W @ W)


def so3_left_jacobian_inv(w: np.ndarray) -> np.ndarray:
    w = np.asarray(w, dtype=float)
    theta = float(np.linalg.norm(w))
    W = hat(w)
    if theta < 1e-4:
        return np.eye(3) - 0.5 * W + (W @ W) / 12.0
    half = 0.5 * theta
    D = (1.0 - half * np.cos(half) / np.sin(half)) / theta**2
    return np.eye(3) - 0.5 * W + D * (W @ W)


def se3_exp(xi: np.ndarray) -> np.ndarray:
    """Twist ξ = (ω, v) → 4×4 homogeneous transform."""
    xi = np.asarray(xi, dtype=float)
    T = np.eye(4)
    T[:3, :3] = so3_exp(xi[:3])
    T[:3, 3] = so3_left_jacobian(xi[:3]) @ xi[3:]
    return T


def se3_log(T: np.ndarray) -> np.ndarray:
    """4×4 transform → twist (ω, v) with ‖ω‖ ≤ π."""
    T = np.asarray(T, dtype=float)
    w = so3_log(T[:3, :3])
    return np.concatenate([w, so3_left_jacobian_inv(w) @ T[:3, 3]])


def se3_inv(T: np.ndarray) -> np.ndarray:
    """Inverse of one (4,4) or a stack (N,4,4) of rigid transforms."""
    T = np.asarray(T, dtype=float)
    R = T[..., :3, :3]
    Rt = np.swapaxes(R, -1, -2)
    out = np.zeros_like(T)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def make_T(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def quat_to_R(q: np.ndarray) -> np.ndarray:
    """Unit quaternion (qx, qy, qz, qw) — the TUM/Sturm order — → rotation matrix (normalised first)."""
    x, y, z, w = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def project_to_so3(M: np.ndarray) -> np.ndarray:
    """The rotation nearest to M in the Frobenius norm."""
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def umeyama(
    src: np.ndarray, dst: np.ndarray, with_scale: bool = False, weights: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares similarity (R, t, s) with dst ≈ s·R·src + t (Umeyama 1991; Kabsch when s = 1).

    src, dst: (N, 3) corresponding points; weights: optional (N,) non-negative. Needs ≥ 3
    non-collinear points for a unique rotation; with fewer the rotation is the minimum-norm solution
    the SVD happens to give (callers check their point counts).
    """
    src = np.asarray(src, dtype=float)
    dst = np.asarray(dst, dtype=float)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3:
        raise ValueError(f"umeyama: src and dst must both be (N,3), got {src.shape} and {dst.shape}")
    w = np.ones(len(src)) if weights is None else np.asarray(weights, dtype=float)
    wsum = float(w.sum())
    if len(src) == 0 or wsum <= 0:
        raise ValueError("umeyama: no points (or all weights zero)")
    mu_s = (w[:, None] * src).sum(0) / wsum
    mu_d = (w[:, None] * dst).sum(0) / wsum
    xs, xd = src - mu_s, dst - mu_d
    Sigma = (w[:, None] * xd).T @ xs / wsum  # cross-covariance dst·srcᵀ
    U, S, Vt = np.linalg.svd(Sigma)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U) * np.linalg.det(Vt))])
    R = U @ D @ Vt
    s = 1.0
    if with_scale:
        var_s = float((w * (xs**2).sum(1)).sum() / wsum)
        s = float(np.trace(np.diag(S) @ D) / var_s) if var_s > _EPS else 1.0
    t = mu_d - s * R @ mu_s
    return R, t, s
