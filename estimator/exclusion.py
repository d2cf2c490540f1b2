"""The pixels odometry must not trust in the next frame: the hand and the moving part.

The moving part is first the hull of the open segment's tracked points. Those are queries around the
hand, so on a large part the hull covers only what the hand reaches, and the rest of a moving door
drags the odometry with it. So the hull is grown to the surface its points lie on: doors, drawer
fronts, lids and panels are planar, and the part is the region of the image, connected to the tracked
points, whose depth lies on one of their two dominant planes (RANSAC; `part_region` says why two). A
static surface coplanar with the part (the neighbouring doors of a closed cabinet) joins it while the
part is still nearly closed, which costs odometry some static scene. A region of more than
MAX_REGION_SHARE of the valid depth is left out: it is a part barely opened together with what is
coplanar with it, which has hardly moved yet, and excluding it would leave odometry too little to align
on. Open3D puts the static pixels the region took back into a frame it keeps as a reference
(`Open3dPoses._reference`), and aligns on the core alone when the region leaves too little
(`exclude_core`).
`odometry.exclude_part_plane=false` excludes the hull alone (docs/odometry.md)."""

from __future__ import annotations

import cv2
import numpy as np

from estimator.lifting import backproject, sample_depth

RANSAC_ITERATIONS = 64
MIN_PLANE_POINTS = 8
MIN_PLANE_SHARE = 0.3  # of the points with depth: a smaller consensus is no dominant surface
MAX_PLANES = 2
PLANE_TOL = 0.01  # m, plus a depth-noise term growing with z² (below)
REGION_SCALE = 4  # the region is found at 1/4 resolution: it is dilated afterwards anyway
MAX_REGION_SHARE = 0.6  # of the valid-depth pixels (module docstring)
DILATE = 31  # px: the hand and the part move between the frame the mask is made on and the next


def _plane_tol(z: np.ndarray) -> np.ndarray:
    # A Kinect-class sensor's axial noise is σ(z) ≈ 1.2 mm + 1.9 mm·(z − 0.4)²; 3σ on top of the floor.
    return PLANE_TOL + 3.0 * (0.0012 + 0.0019 * (z - 0.4) ** 2)


def dominant_plane(p_c: np.ndarray, seed: int = 0, tol: float | None = None, min_share: float = MIN_PLANE_SHARE,
                   iterations: int = RANSAC_ITERATIONS) -> tuple[np.ndarray, float, np.ndarray] | None:
    """The plane n·p + d = 0 (‖n‖ = 1) most of the points (M, 3) lie on, refined by least squares on its
    inliers, and the inlier mask; None without a consensus of `min_share`. Inliers lie within `tol` m
    (default: PLANE_TOL plus the sensor's depth noise). Seeded: the same points give the same plane
    (odometry replays must be reproducible)."""
    M = len(p_c)
    if M < MIN_PLANE_POINTS:
        return None
    rng = np.random.default_rng(seed)
    tol = _plane_tol(p_c[:, 2]) if tol is None else np.full(M, tol)
    # All hypotheses at once: the plane through each of `iterations` random triples.
    a, b, c = (p_c[i] for i in rng.integers(0, M, (3, iterations)))
    u, w = b - a, c - a
    n = np.stack([u[:, 1] * w[:, 2] - u[:, 2] * w[:, 1], u[:, 2] * w[:, 0] - u[:, 0] * w[:, 2],
                  u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0]], 1)
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 1e-9  # degenerate triples (repeated or collinear points) propose nothing
    if not ok.any():
        return None
    n = n[ok] / norm[ok, None]
    inliers = np.abs(p_c @ n.T - np.sum(n * a[ok], 1)) < tol[:, None]  # (M, hypotheses)
    best = inliers[:, np.argmax(inliers.sum(0))]
    if best.sum() < max(MIN_PLANE_POINTS, min_share * M):
        return None
    q = p_c[best]
    c = q.mean(0)
    n = np.linalg.svd(q - c, full_matrices=False)[2][2]
    inl = np.abs((p_c - c) @ n) < tol
    return n, float(-n @ c), inl


def plane_region(depth: np.ndarray, K: np.ndarray, n: np.ndarray, d: float, seeds_uv: np.ndarray,
                 d_min: float, d_max: float) -> np.ndarray:
    """Full-resolution mask of the pixels whose depth lies on the plane (n, d) and that connect in the
    image to one of `seeds_uv`; empty when that region would take most of the valid depth."""
    H, W = depth.shape
    s = REGION_SCALE
    z = np.asarray(depth[s // 2 :: s, s // 2 :: s], dtype=np.float64)
    h, w = z.shape
    v, u = np.mgrid[0:h, 0:w]
    uf, vf = u * s + s // 2, v * s + s // 2  # the full-resolution pixel each sample was taken at
    valid = np.isfinite(z) & (z >= d_min) & (z <= d_max)
    zs = np.where(valid, z, 0.0)
    p = np.stack([(uf - K[0, 2]) / K[0, 0] * zs, (vf - K[1, 2]) / K[1, 1] * zs, zs], -1)
    on = valid & (np.abs(p @ n + d) < _plane_tol(zs))
    _, labels = cv2.connectedComponents(on.astype(np.uint8), connectivity=8)
    su = np.clip(np.rint((seeds_uv[:, 0] - s // 2) / s).astype(int), 0, w - 1)
    sv = np.clip(np.rint((seeds_uv[:, 1] - s // 2) / s).astype(int), 0, h - 1)
    keep = np.unique(labels[sv, su])
    region = np.isin(labels, keep[keep > 0])
    if region.sum() > MAX_REGION_SHARE * max(int(valid.sum()), 1):
        return np.zeros((H, W), bool)
    return cv2.resize(region.astype(np.uint8), (W, H), interpolation=cv2.INTER_NEAREST).astype(bool)


def part_region(uv: np.ndarray, dynamic: np.ndarray | None, depth: np.ndarray, K: np.ndarray,
                d_min: float, d_max: float) -> np.ndarray | None:
    """The plane regions (module docstring) of the tracked points uv (N, 2); None when no plane is found.

    The planes come from the points the filters found dynamic when there are enough of them (they are
    on the moving part). Before that, the tracked points are those around the hand, on the part and on
    the static surfaces next to it, which part as the part moves (a door opened 10° lies 9 cm off its
    neighbour's plane at its edge): the two dominant planes are both taken, lest the static one, with
    more points, hide the part."""
    ok = np.isfinite(uv).all(1)
    uv = uv[ok]
    z, has = sample_depth(depth, uv, d_min, d_max)
    if dynamic is not None and np.count_nonzero(np.asarray(dynamic, bool)[ok] & has) >= MIN_PLANE_POINTS:
        has &= np.asarray(dynamic, bool)[ok]
    uv, p_c = uv[has], backproject(uv[has], z[has], K)
    region = None
    for _ in range(MAX_PLANES):
        plane = dominant_plane(p_c)
        if plane is None:
            break
        n, d, inl = plane
        r = plane_region(depth, K, n, d, uv[inl], d_min, d_max)
        region = r if region is None else region | r
        uv, p_c = uv[~inl], p_c[~inl]
    return region


def exclusion_mask(hand: np.ndarray, uv: np.ndarray | None, region: np.ndarray | None = None) -> np.ndarray:
    """The hand, the hull of the tracked points uv (N, 2) and the part's plane `region`, dilated."""
    mask = np.asarray(hand, dtype=bool).copy()
    if uv is not None:
        pts = uv[np.isfinite(uv).all(1)]
        if len(pts) >= 3:
            hull = cv2.convexHull(pts.astype(np.float32)).astype(np.int32)
            cv2.fillConvexPoly(mask.view(np.uint8), hull, 1)
    if region is not None:
        mask |= region
    return dilate(mask)


def dilate(mask: np.ndarray) -> np.ndarray:
    """`mask` grown by DILATE/2 px. Dilation distributes over union: dilate(a | b) = dilate(a) | dilate(b)."""
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (DILATE, DILATE))
    return cv2.dilate(mask.astype(np.uint8), kernel).astype(bool)
