"""2-D tracks → 3-D points in the world (paper §3.3, first two steps).

Depth at a tracked pixel is unreliable exactly where features like to be: at object boundaries, where
the sensor mixes foreground and background or returns nothing. So the depth of a point is the depth of
the *nearest valid pixel* within a small window (radius `radius`), accepted only if enough of the
window's valid depths agree with it (`support`): a point on a one-pixel sliver or straddling a depth
edge is marked not visible instead of being lifted onto the wrong surface. Depth outside
[depth.min, depth.max] counts as invalid. Pixel (u, v) integer coordinates are pixel centres (OpenCV).
"""

from __future__ import annotations

import numpy as np


def _offsets(radius: int) -> tuple[np.ndarray, np.ndarray]:
    r = np.arange(-radius, radius + 1)
    dy, dx = np.meshgrid(r, r, indexing="ij")
    return dx.reshape(-1), dy.reshape(-1)


def sample_depth(
    depth: np.ndarray,
    uv: np.ndarray,
    d_min: float = 0.25,
    d_max: float = 3.0,
    radius: int = 2,
    rel_tol: float = 0.03,
    abs_tol: float = 0.01,
    support: float = 0.4,
    scale: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Depth z (N,) at pixels uv (N, 2) and a validity flag (N,).

    z is the depth of the valid pixel nearest to uv within the (2r+1)² window; it is valid when at least
    `support` of the window's valid pixels lie within max(abs_tol, rel_tol·z) of it. `scale` converts
    the stored depth to metres (e.g. 0.001 for a uint16 millimetre image), so no full-image copy is made.
    """
    uv = np.asarray(uv, dtype=float).reshape(-1, 2)
    N = len(uv)
    H, W = depth.shape
    z = np.full(N, np.nan)
    ok = np.zeros(N, dtype=bool)
    finite = np.all(np.isfinite(uv), axis=1)
    if not np.any(finite):
        return z, ok
    idx = np.flatnonzero(finite)
    u, v = uv[idx, 0], uv[idx, 1]
    dx, dy = _offsets(radius)
    cu = np.rint(u)[:, None] + dx[None, :]
    cv = np.rint(v)[:, None] + dy[None, :]
    inside = (cu >= 0) & (cu < W) & (cv >= 0) & (cv < H)
    iv, iu = np.clip(cv, 0, H - 1).astype(np.intp), np.clip(cu, 0, W - 1).astype(np.intp)
    d = depth[iv, iu].astype(float) * scale
    valid = inside & np.isfinite(d) & (d >= d_min) & (d <= d_max)
    dist2 = (cu - u[:, None]) ** 2 + (cv - v[:, None]) ** 2
    dist2 = np.where(valid, dist2, np.inf)
    best = np.argmin(dist2, axis=1)
    has = np.isfinite(dist2[np.arange(len(idx)), best])
    zc = d[np.arange(len(idx)), best]
    tol = np.maximum(abs_tol, rel_tol * np.abs(zc))
    agree = valid & (np.abs(d - zc[:, None]) <= tol[:, None])
    frac = agree.sum(axis=1) / np.maximum(valid.sum(axis=1), 1)
    good = has & (frac >= support)
    z[idx[good]] = zc[good]
    ok[idx[good]] = True
    return z, ok


def backproject(uv: np.ndarray, z: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Pinhole back-projection: p_c = z · K⁻¹ (u, v, 1)ᵀ, (N, 3) in the camera frame."""
    uv = np.asarray(uv, dtype=float).reshape(-1, 2)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    x = (uv[:, 0] - cx - K[0, 1] * (uv[:, 1] - cy) / fy) / fx
    y = (uv[:, 1] - cy) / fy
    return np.stack([x * z, y * z, z], axis=1)


def transform(T_ab: np.ndarray, p_b: np.ndarray) -> np.ndarray:
    """p_a = T_ab · p_b for (N, 3) points."""
    return p_b @ T_ab[:3, :3].T + T_ab[:3, 3]


def project(K: np.ndarray, p_c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) camera points → pixels (N, 2) and depth (N,)."""
    z = p_c[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uvw = p_c @ K.T
        uv = uvw[:, :2] / uvw[:, 2:3]
    return uv, z


def triangulate(R: np.ndarray, t: np.ndarray, K: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """The point X (3,) whose projections π(K (R_k X + t_k)) best match pixels uv (M, 2) in M views
    (R (M, 3, 3), t (M, 3): X's frame → each camera): linear (DLT) least squares, x_k × (R_k X + t_k) = 0
    with two independent rows per view. NaN with fewer than two views."""
    if len(uv) < 2:
        return np.full(3, np.nan)
    x = np.column_stack([uv, np.ones(len(uv))]) @ np.linalg.inv(K).T  # normalised rays
    A = np.concatenate([x[:, 0:1] * R[:, 2] - R[:, 0], x[:, 1:2] * R[:, 2] - R[:, 1]])
    b = np.concatenate([t[:, 0] - x[:, 0] * t[:, 2], t[:, 1] - x[:, 1] * t[:, 2]])
    return np.linalg.lstsq(A, b, rcond=None)[0]


def lift(
    uv: np.ndarray,
    visible: np.ndarray,
    depth: np.ndarray,
    K: np.ndarray,
    T_wc: np.ndarray | None,
    d_min: float = 0.25,
    d_max: float = 3.0,
    radius: int = 2,
    depth_scale: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Tracked pixels of one frame → world points p_w = T_wc · p_c (N, 3) and 3-D visibility (N,).

    A point is visible in 3-D when the tracker saw it, its depth passed `sample_depth` and the frame has
    a pose; otherwise its p_w is NaN.
    """
    uv = np.asarray(uv, dtype=float).reshape(-1, 2)
    N = len(uv)
    p_w = np.full((N, 3), np.nan)
    vis = np.asarray(visible, dtype=bool).reshape(-1).copy()
    if T_wc is None or N == 0:
        return p_w, np.zeros(N, dtype=bool)
    z, ok = sample_depth(depth, uv, d_min, d_max, radius, scale=depth_scale)
    vis &= ok
    if np.any(vis):
        p_w[vis] = transform(np.asarray(T_wc, dtype=float), backproject(uv[vis], z[vis], K))
    return p_w, vis
