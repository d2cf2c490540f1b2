"""Track filters (paper §3.3): reliability, static tracks, DBSCAN outliers.

Applied in that order, each on the survivors of the previous one:
1. reliability: a track occluded (not tracked in the image) in more than σ_reliable of its frames, or
   with a 3-D point in fewer than `min_visible`, is dropped — its trajectory is too fragmentary to
   constrain a part pose. Occlusion is the image's: a dark or glossy front loses depth in many frames
   while its pixels are still tracked, and those constrain the part through reprojection.
   "Its frames" (`reliable_over`): the whole segment in the paper, where CoTracker follows every query
   through the whole clip; by default here the track's lifetime (first to last sighting). A door's face
   that turns away from the camera halfway is occluded for half the segment, for any tracker, and
   the paper's test then drops every track on it.
2. static: two tests, `filter.static_method`:
   - "variance2d" (the paper's release): the variance of the track's image positions; tracks below the
     `static_percentile`-th percentile are static. Relative by construction: it always drops that
     fraction, whether or not the segment has static tracks, and camera motion moves static points in
     the image too.
   - "metric": in the world frame, where static points do not move whatever the camera does: the
     track's extent, the 90th percentile of ‖p_t − median_t p_t‖, must reach `static_min_motion`
     metres and three times its frame-to-frame jitter (far, noisy depth). An absolute test, so a
     segment whose tracks all lie on the moving part keeps them all.
3. outliers: DBSCAN (eps = `dbscan_eps` m, `dbscan_min_samples`) on the tracks' median world positions;
   tracks labelled noise are dropped and, of the clusters, the largest is kept (the part in the hand).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from estimator.config import FilterConfig
from estimator.lifting import project, triangulate


def dbscan(X: np.ndarray, eps: float, min_samples: int) -> np.ndarray:
    """DBSCAN labels (N,) for points X (N, D): −1 noise, clusters 0, 1, … (sklearn's conventions: a
    point's neighbourhood includes itself; border points join the first cluster that reaches them)."""
    X = np.asarray(X, dtype=float)
    N = len(X)
    labels = np.full(N, -1, dtype=int)
    if N == 0:
        return labels
    tree = cKDTree(X)
    nbrs = tree.query_ball_point(X, r=eps)
    core = np.array([len(n) >= min_samples for n in nbrs], dtype=bool)
    cluster = 0
    for i in range(N):
        if labels[i] != -1 or not core[i]:
            continue
        labels[i] = cluster
        stack = [i]
        while stack:
            j = stack.pop()
            if not core[j]:
                continue
            for k in nbrs[j]:
                if labels[k] == -1:
                    labels[k] = cluster
                    if core[k]:
                        stack.append(k)
        cluster += 1
    return labels


def reliable_tracks(visible: np.ndarray, sigma_reliable: float, over: str = "segment",
                    min_visible: int = 1) -> np.ndarray:
    """(N,) True where the occluded fraction is at most σ_reliable and the track is visible in at least
    `min_visible` frames. `over`: the fraction of all T frames ("segment", the paper's), or of the
    frames between the track's first and last sighting ("lifetime")."""
    visible = np.asarray(visible, dtype=bool)
    T = visible.shape[0]
    if T == 0:
        return np.zeros(visible.shape[1], dtype=bool)
    seen = visible.sum(axis=0)
    if over == "segment":
        span = np.full(visible.shape[1], T)
    elif over == "lifetime":
        first = visible.argmax(axis=0)
        last = T - 1 - visible[::-1].argmax(axis=0)
        span = np.where(seen > 0, last - first + 1, T)
    else:
        raise ValueError(f"filter.reliable_over: unknown {over!r} (segment | lifetime)")
    occluded = 1.0 - seen / span
    return (occluded <= sigma_reliable) & (seen >= max(1, min_visible))


def variance_2d(uv: np.ndarray, visible: np.ndarray) -> np.ndarray:
    """Per-track variance of the image positions over visible frames, var(u) + var(v), (N,)."""
    m = np.asarray(visible, dtype=bool)[..., None]
    n = np.maximum(m.sum(axis=0), 1)
    x = np.where(m, np.nan_to_num(uv), 0.0)
    mean = x.sum(axis=0) / n
    var = (np.where(m, (x - mean) ** 2, 0.0)).sum(axis=0) / n
    return var.sum(axis=1)


def nanpercentile_columns(X: np.ndarray, q: float) -> np.ndarray:
    """np.nanpercentile(X, q, axis=0) (linear interpolation; the same values, bit for bit) for a 2-D X:
    numpy's runs one Python-level quantile per column when NaNs are present, 24 ms for a segment's
    1500 tracks at every chunk update; one sort is 1.6 ms."""
    if X.shape[0] == 0:
        return np.full(X.shape[1], np.nan)
    S = np.sort(X, axis=0)  # NaNs sort last
    n = np.count_nonzero(~np.isnan(X), axis=0)
    idx = (n - 1) * (q / 100.0)
    lo = np.floor(idx)
    g = idx - lo
    lo = np.clip(lo.astype(int), 0, None)
    hi = np.minimum(lo + 1, np.maximum(n - 1, 0))
    cols = np.arange(X.shape[1])
    a, b = S[lo, cols], S[hi, cols]
    d = b - a
    # numpy's interpolation, which switches form at g = 0.5 (so that g = 1 gives b exactly)
    out = np.where(g >= 0.5, b - d * (1 - g), a + d * g)
    return np.where(n > 0, out, np.nan)


def world_motion(p_w: np.ndarray, visible: np.ndarray) -> np.ndarray:
    """Per-track extent in the world: 90th percentile of ‖p_t − median_t p_t‖ over visible frames (N,)."""
    vis = np.asarray(visible, dtype=bool)
    P = np.where(vis[..., None], p_w, np.nan)
    with warnings.catch_warnings():  # all-NaN columns (never-visible tracks) are expected
        warnings.simplefilter("ignore", RuntimeWarning)
        med = np.nanmedian(P, axis=0)
        dist = np.linalg.norm(P - med[None], axis=2)
    out = nanpercentile_columns(dist, 90)
    return np.where(vis.any(axis=0), out, 0.0)


def world_jitter(p_w: np.ndarray, visible: np.ndarray) -> np.ndarray:
    """Per-track frame-to-frame noise: median ‖p_t − p_{t−1}‖ over consecutive visible frames (N,)."""
    vis = np.asarray(visible, dtype=bool)
    both = vis[1:] & vis[:-1]
    step = np.linalg.norm(np.diff(np.where(vis[..., None], p_w, np.nan), axis=0), axis=2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        out = np.nanmedian(np.where(both, step, np.nan), axis=0)
    return np.nan_to_num(out, nan=0.0)


def median_positions(p_w: np.ndarray, visible: np.ndarray) -> np.ndarray:
    P = np.where(np.asarray(visible, dtype=bool)[..., None], p_w, np.nan)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmedian(P, axis=0)


@dataclass
class FilterResult:
    reliable: np.ndarray  # (N,) passed the reliability test
    moving: np.ndarray  # (N,) passed the static test (among reliable tracks)
    inlier: np.ndarray  # (N,) passed DBSCAN (among reliable, moving tracks)

    @property
    def keep(self) -> np.ndarray:
        return self.reliable & self.moving & self.inlier


def filter_tracks(
    p_w: np.ndarray, visible: np.ndarray, uv: np.ndarray | None, cfg: FilterConfig
) -> FilterResult:
    """The three filters on one segment's tracks: p_w (T, N, 3), visible (T, N), uv (T, N, 2)."""
    visible = np.asarray(visible, dtype=bool)
    N = visible.shape[1]
    tracked = visible if uv is None else visible | np.all(np.isfinite(uv), axis=2)
    reliable = reliable_tracks(tracked, cfg.sigma_reliable, cfg.reliable_over) & (visible.sum(0) >= cfg.min_visible)
    moving = np.zeros(N, dtype=bool)
    inlier = np.zeros(N, dtype=bool)
    idx = np.flatnonzero(reliable)
    if len(idx) == 0:
        return FilterResult(reliable, moving, inlier)
    if cfg.static_method == "variance2d":
        if uv is None:
            raise ValueError("filter.static_method=variance2d needs the 2-D tracks")
        var = variance_2d(uv[:, idx], visible[:, idx])
        thr = np.percentile(var, cfg.static_percentile)
        # Strictly above the percentile, except that a single track (or all-equal variances) survives.
        mov = var > thr if np.ptp(var) > 0 else np.ones(len(idx), dtype=bool)
    elif cfg.static_method == "metric":
        ext = world_motion(p_w[:, idx], visible[:, idx])
        # Far points are noisy (depth noise grows with z²): their extent must also stand out of their
        # own frame-to-frame jitter, which a smooth articulation does by far and sensor noise does not.
        mov = (ext >= cfg.static_min_motion) & (ext >= 3.0 * world_jitter(p_w[:, idx], visible[:, idx]))
    else:
        raise ValueError(f"filter.static_method: unknown {cfg.static_method!r} (variance2d | metric)")
    moving[idx[mov]] = True
    idx = idx[mov]
    if len(idx) == 0:
        return FilterResult(reliable, moving, inlier)
    labels = dbscan(median_positions(p_w[:, idx], visible[:, idx]), cfg.dbscan_eps, cfg.dbscan_min_samples)
    if np.any(labels >= 0):
        largest = np.bincount(labels[labels >= 0]).argmax()
        inlier[idx[labels == largest]] = True
    return FilterResult(reliable, moving, inlier)


STATIC_PX = 3.0  # px: RMS reprojection residual of the best static point beyond which a pixel track moves
MIN_PIXEL_ROWS = 8  # rows a track without depth must be tracked in to count


def static_residual(uv: np.ndarray, T_wc: np.ndarray, K: np.ndarray) -> float:
    """RMS reprojection residual (px) of the static world point that best explains one track's pixels
    uv (T, 2) (NaN: not tracked) in cameras T_wc (T, 4, 4): DLT triangulation, then its residuals. Small
    for a point of the static scene whatever the camera does (a short baseline fixes its depth poorly,
    not its fit); large for a point that moves with a part."""
    ok = np.all(np.isfinite(uv), axis=1) & np.all(np.isfinite(T_wc.reshape(len(T_wc), -1)), axis=1)
    if ok.sum() < 2:
        return 0.0
    T_cw = np.linalg.inv(T_wc[ok])
    R, t = T_cw[:, :3, :3], T_cw[:, :3, 3]
    p_c = np.einsum("kij,j->ki", R, triangulate(R, t, K, uv[ok])) + t
    if np.any(p_c[:, 2] <= 0):
        return np.inf
    return float(np.sqrt(np.mean(np.sum((project(K, p_c)[0] - uv[ok]) ** 2, axis=1))))


def pixel_tracks(p_w: np.ndarray, uv: np.ndarray, visible: np.ndarray, keep: np.ndarray, T_wc: np.ndarray,
                 K: np.ndarray, cfg: FilterConfig) -> np.ndarray:
    """(N,) the tracks with no depth in any frame that still belong to the moving part: reliable in
    the image, tracked in MIN_PIXEL_ROWS rows, explained by no static point (`static_residual`
    above STATIC_PX), and within `dbscan_eps` (in pixels at the part's depth) of the part's kept tracks
    in the image — or of pixel tracks already taken, so a dark front joins through its neighbours. A
    dark, glossy or glass front's own texture, constrained through reprojection."""
    tracked = np.all(np.isfinite(uv), axis=2)
    visible = np.asarray(visible, dtype=bool)
    cand = (~keep & ~visible.any(0) & (tracked.sum(0) >= MIN_PIXEL_ROWS)
            & reliable_tracks(tracked, cfg.sigma_reliable, cfg.reliable_over))
    out = np.zeros(len(keep), dtype=bool)
    if not cand.any() or not keep.any():
        return out
    moving = np.array([static_residual(uv[:, j], T_wc, K) > STATIC_PX for j in np.flatnonzero(cand)])
    cand[np.flatnonzero(cand)[~moving]] = False
    # the part's depth (its kept points' median, in the camera) and each track's median pixel
    cams = np.all(np.isfinite(T_wc.reshape(len(T_wc), -1)), axis=1)
    T_cw = np.linalg.inv(T_wc[cams])
    z_c = np.einsum("kj,knj->kn", T_cw[:, 2, :3], p_w[cams][:, keep]) + T_cw[:, 2, 3][:, None]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        z = np.nanmedian(np.where(visible[cams][:, keep], z_c, np.nan))
        med = np.nanmedian(np.where(tracked[..., None], uv, np.nan), axis=0)
    if not np.isfinite(z) or z <= 0:
        return out
    eps_px = K[0, 0] * cfg.dbscan_eps / z
    member = keep.copy()
    for _ in range(len(keep)):
        near = cKDTree(med[member]).query(med[cand & ~out], distance_upper_bound=eps_px)[0] <= eps_px
        if not near.any():
            break
        grow = np.flatnonzero(cand & ~out)[near]
        out[grow] = True
        member[grow] = True
    return out
