"""Reprojection factors: the part's pose in a frame from tracked pixels without depth.

Dark, glossy and glass fronts return no depth, while their texture, a label or a reflection edge may
still be tracked in the image. A track's landmark P_j (its point in the anchor frame A at θ = 0, see
rigid.py) seen at pixel u_tj constrains the part's pose Z_t = A_T_t in that frame through its
reprojection

    û_tj = π(K · T_cw,t · (Z_t · P_j + c))

which must land on u_tj. A frame's pose is the Gauss–Newton minimum of its 3-D point residuals (σ, the
robust weights of its rigid fit) and its reprojection residuals (σ_px, Huber). The 6-D pose factor the
joint graphs use then carries the information of both, Λ = Λ_3D + Σ_j w_j J_jᵀJ_j / σ_px², in the same
right-perturbation coordinates as `point_information`. A frame with too few 3-D points for a rigid fit
of its own (a handle: a line of points) gets a pose where the pixels make up for them.

Such a track's landmark starts where its first posed ray meets the part's rest plane (the face it rests
flush with, measured around the grasp before the part moves; the anchor is the part at rest), and is
then triangulated from all its posed rays, alternating with the poses.
"""

from __future__ import annotations

import numpy as np

from estimator import lifting
from estimator.backend.rigid import MIN_SPREAD, RigidPart, kabsch_batch, spread
from estimator.geometry import so3_exp
from estimator.lifting import backproject, transform
from estimator.types import WorldTracks

PIXEL_SIGMA = (0.5, 4.0)  # px: bounds of the pixels' noise, estimated from their residuals
HUBER_PX = 1.345  # × σ_px: Huber threshold of a reprojection residual
CUTOFF_PX = 3.5  # × σ_px: a pixel further off gets no weight in its frame
OUTLIER_PX = 3.0  # × σ_px: a track whose RMS reprojection residual exceeds this is dropped
GN_ITERATIONS = 6
PASSES = 2  # poses ↔ triangulated landmarks
MAX_POSE_SIGMA = (np.radians(2.0), 0.02)  # rad, m: a frame posed with the pixels' help is kept within these
_MEDIAN_2D = 1.1774  # median of ‖n‖ for n ~ N(0, I₂): converts a median residual norm to σ


def project(Z: np.ndarray, P: np.ndarray, c: np.ndarray, T_cw: np.ndarray, K: np.ndarray):
    """Pixels (N, 2) and camera-frame points (N, 3) of landmarks P (N, 3) under part pose Z (4, 4)."""
    p_c = transform(T_cw, transform(Z, P) + c)
    return lifting.project(K, p_c)[0], p_c


def _point_jacobian(R: np.ndarray, P: np.ndarray) -> np.ndarray:
    """G_j = R[−[P_j]×, I] (N, 3, 6): how Z·P_j moves for Z ← Z · Exp(δ), δ = (ω, v)."""
    H = np.zeros((len(P), 3, 3))
    H[:, 0, 1], H[:, 0, 2], H[:, 1, 2] = -P[:, 2], P[:, 1], -P[:, 0]
    G = np.zeros((len(P), 3, 6))
    G[:, :, :3] = -np.einsum("ij,njk->nik", R, H - np.swapaxes(H, 1, 2))
    G[:, :, 3:] = R
    return G


def jacobian(Z: np.ndarray, P: np.ndarray, p_c: np.ndarray, T_cw: np.ndarray, K: np.ndarray) -> np.ndarray:
    """∂û/∂δ (N, 2, 6) for Z ← Z · Exp(δ), δ = (ω, v): the landmark moves by R(ω × P + v) in A."""
    fx, fy = K[0, 0], K[1, 1]
    x, y, z = p_c[:, 0], p_c[:, 1], p_c[:, 2]
    Jpi = np.zeros((len(P), 2, 3))
    Jpi[:, 0, 0], Jpi[:, 0, 2] = fx / z, -fx * x / z**2
    Jpi[:, 1, 1], Jpi[:, 1, 2] = fy / z, -fy * y / z**2
    return Jpi @ (T_cw[:3, :3] @ _point_jacobian(Z[:3, :3], P))


def _right_update(Z: np.ndarray, delta: np.ndarray) -> np.ndarray:
    D = np.eye(4)
    D[:3, :3] = so3_exp(delta[:3])
    D[:3, 3] = delta[3:]
    return Z @ D


def point_terms(Z: np.ndarray, P: np.ndarray, p: np.ndarray, w: np.ndarray, sigma: float):
    """Gauss–Newton terms (H, g) of 3-D point residuals Z·P − p (in A) with weights w, noise σ."""
    r = transform(Z, P) - p
    G = _point_jacobian(Z[:3, :3], P)
    H = np.einsum("n,nki,nkj->ij", w, G, G) / sigma**2
    g = np.einsum("n,nki,nk->i", w, G, r) / sigma**2
    return H, g


def pixel_weights(e: np.ndarray, sigma_px: float) -> np.ndarray:
    """Huber weights of reprojection residual norms e, zero past CUTOFF_PX·σ_px."""
    thr = HUBER_PX * sigma_px
    w = np.minimum(1.0, thr / np.maximum(e, 1e-12))
    return np.where(e > CUTOFF_PX * sigma_px, 0.0, w)


def solve_pose(Z: np.ndarray, c: np.ndarray, T_cw: np.ndarray, K: np.ndarray, sigma_px: float,
               P2: np.ndarray, u2: np.ndarray, P3: np.ndarray | None = None, p3: np.ndarray | None = None,
               w3: np.ndarray | None = None, sigma: float = 1.0):
    """Gauss–Newton on one frame's pose from pixels u2 (N2, 2) of landmarks P2 and, optionally, 3-D
    points p3 (in A) of landmarks P3 with weights w3. Returns (Z, Λ_2D, residual norms (N2,), weights
    (N2,)); Z is None when the pixels do not hold the pose (behind the camera, singular)."""
    for _ in range(GN_ITERATIONS):
        uv, p_c = project(Z, P2, c, T_cw, K)
        if np.any(p_c[:, 2] <= 1e-3):
            return None, None, None, None
        res = uv - u2
        e = np.linalg.norm(res, axis=1)
        # Far from the minimum every pixel is off: weigh them on their own spread until it reaches σ_px.
        w2 = pixel_weights(e, max(sigma_px, float(np.median(e)) / _MEDIAN_2D))
        J = jacobian(Z, P2, p_c, T_cw, K)
        H = np.einsum("n,nki,nkj->ij", w2, J, J) / sigma_px**2
        g = np.einsum("n,nki,nk->i", w2, J, res) / sigma_px**2
        if P3 is not None and len(P3):
            H3, g3 = point_terms(Z, P3, p3, w3, sigma)
            H, g = H + H3, g + g3
        try:
            delta = -np.linalg.solve(H + 1e-9 * np.eye(6), g)
        except np.linalg.LinAlgError:
            return None, None, None, None
        Z = _right_update(Z, delta)
        if np.linalg.norm(delta) < 1e-7:
            break
    uv, p_c = project(Z, P2, c, T_cw, K)
    e = np.linalg.norm(uv - u2, axis=1)
    w2 = pixel_weights(e, sigma_px)
    J = jacobian(Z, P2, p_c, T_cw, K)
    Lam2 = np.einsum("n,nki,nkj->ij", w2, J, J) / sigma_px**2
    return Z, Lam2, e, w2


def well_held(Lam: np.ndarray) -> bool:
    """Whether information Λ (6, 6) pins the pose within MAX_POSE_SIGMA (rotation, translation)."""
    try:
        C = np.linalg.inv(Lam)
    except np.linalg.LinAlgError:
        return False
    ev_r, ev_t = np.linalg.eigvalsh(C[:3, :3]), np.linalg.eigvalsh(C[3:, 3:])
    return bool(np.sqrt(max(ev_r[-1], 0)) <= MAX_POSE_SIGMA[0] and np.sqrt(max(ev_t[-1], 0)) <= MAX_POSE_SIGMA[1])


def on_plane(u: np.ndarray, T_wc: np.ndarray, K: np.ndarray, plane: np.ndarray) -> np.ndarray:
    """Where the rays of pixels u (N, 2) meet the plane (n, offset) (4,), n·p + offset = 0: (N, 3) in
    the world, NaN where a ray is parallel to it or meets it behind the camera."""
    d_w = backproject(u, np.ones(len(u)), K) @ T_wc[:3, :3].T
    o = T_wc[:3, 3]
    n, off = plane[:3], plane[3]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = -(n @ o + off) / (d_w @ n)
    s = np.where(s > 0, s, np.nan)
    return o + s[:, None] * d_w


def triangulate(Zs: np.ndarray, T_cws: np.ndarray, K: np.ndarray, c: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The landmark P (3,) in A whose reprojections under part poses Zs (K, 4, 4) and cameras T_cws best
    match pixels u (K, 2): linear (DLT) least squares, NaN with fewer than two views."""
    M = np.einsum("kij,kjl->kil", T_cws[:, :3, :3], Zs[:, :3, :3])  # A → camera
    t = np.einsum("kij,kj->ki", T_cws[:, :3, :3], Zs[:, :3, 3] + c) + T_cws[:, :3, 3]
    return lifting.triangulate(M, t, K, u)


def estimate_pixel_sigma(e: np.ndarray) -> float:
    """σ_px from reprojection residual norms (robust: their median), within PIXEL_SIGMA."""
    if not len(e):
        return PIXEL_SIGMA[1]
    return float(np.clip(np.median(e) / _MEDIAN_2D, *PIXEL_SIGMA))


def pose_with_pixels(rig: RigidPart, tracks: WorldTracks, masks: np.ndarray, min_tracks: int) -> dict[int, np.ndarray]:
    """Reprojection factors on the rigid part's pose summaries, in place. The pixels are those of the
    dynamic tracks with no 3-D point in any row (masks (T, N): the 3-D points used). Every frame that
    sees them is re-posed from its 3-D points and pixels together, and a frame the 3-D points alone
    left unposed gets a pose where the pixels hold it (`well_held`). Landmarks come from the rest plane,
    then by triangulation; tracks whose pixels fit no pose are dropped. Returns Λ_2D per re-posed row,
    to add to its 3-D information. Nothing changes without such pixels, cameras or an anchor."""
    if tracks.uv is None or tracks.T_wc is None or tracks.K is None or rig.anchor_row < 0:
        return {}
    T, N = masks.shape
    T_wc, K, c, a = tracks.T_wc, tracks.K, rig.c, rig.anchor_row
    cams = np.all(np.isfinite(T_wc.reshape(T, -1)), axis=1)
    # Only tracks that never had depth: a track with some has smoothed 3-D points and raw pixels a few
    # pixels apart, and those pixels pulled the part's poses off more than they added.
    no_depth = ~np.any(masks, axis=0)
    pix = (np.asarray(tracks.dynamic, bool)[None] & np.all(np.isfinite(tracks.uv), axis=2) & no_depth[None]
           & cams[:, None] & ~rig.outlier[None])
    if not pix.any() or not cams[a]:
        return {}
    T_cw = np.full_like(T_wc, np.nan)
    T_cw[cams] = np.linalg.inv(T_wc[cams])
    if a not in rig.Z:  # the anchor's landmarks are where they were seen: the gauge, Z = I
        rig.Z[a], rig.Wsum[a] = np.eye(4), masks[a].astype(float)
        rig.rows = sorted({*rig.rows, a})
    fresh = pix.any(0) & ~np.isfinite(rig.P[:, 0])
    if fresh.any() and tracks.face is not None:
        for j in np.flatnonzero(fresh):
            r = next((r for r in [a, *np.flatnonzero(pix[:, j])] if pix[r, j] and r in rig.Z), None)
            if r is None:
                continue
            p_w = on_plane(tracks.uv[r, j][None], T_wc[r], K, tracks.face)[0]
            Zi = np.linalg.inv(rig.Z[r])
            rig.P[j] = Zi[:3, :3] @ (p_w - c) + Zi[:3, 3]
    only_pixels = fresh & np.isfinite(rig.P[:, 0])
    sigma = rig.sigma if np.isfinite(rig.sigma) else rig.estimate_sigma()
    sigma_px = PIXEL_SIGMA[1]
    dropped = np.zeros(N, bool)
    posed3 = set(rig.rows)
    order = [*range(a + 1, T), *range(a - 1, -1, -1)]  # outwards from the anchor: each starts at its neighbour
    Lam2: dict[int, np.ndarray] = {}
    for _ in range(PASSES):
        Lam2, res = {}, [[] for _ in range(N)]
        for r in order:
            known = np.isfinite(rig.P[:, 0]) & ~dropped
            m2 = pix[r] & known
            if not m2.any():
                continue
            m3 = masks[r] & known & ~rig.outlier
            w3 = rig.Wsum[r] * m3 if r in rig.Wsum else m3.astype(float)
            if m2.sum() + (w3 > 0).sum() < min_tracks:
                continue
            Z0 = rig.Z.get(r)
            if Z0 is None:
                Z0 = _start(rig, r, a, tracks.p_w[r] - c, w3 > 0)
            use3 = w3 > 0
            Z, L2, e, w2 = solve_pose(Z0, c, T_cw[r], K, sigma_px, rig.P[m2], tracks.uv[r, m2], rig.P[use3],
                                      tracks.p_w[r, use3] - c, w3[use3], sigma)
            if r not in posed3:
                H3 = point_terms(Z, rig.P[use3], tracks.p_w[r, use3] - c, w3[use3], sigma)[0] if Z is not None else None
                if Z is None or not well_held(L2 + H3):
                    continue
                rig.Wsum[r] = w3
            elif Z is None:
                continue
            rig.Z[r], Lam2[r] = Z, L2
            for j, ej in zip(np.flatnonzero(m2), e, strict=True):
                res[j].append(ej)
        e_all = np.concatenate([np.asarray(x) for x in res if x]) if any(res) else np.zeros(0)
        sigma_px = estimate_pixel_sigma(e_all)
        n = np.array([len(x) for x in res])
        rms = np.array([np.sqrt(np.mean(np.square(x))) if x else 0.0 for x in res])
        bad = (n >= 3) & (rms > OUTLIER_PX * sigma_px)
        if bad.sum() <= 0.5 * max((n > 0).sum(), 1):  # never the majority: then the poses are what is wrong
            dropped |= bad
        for j in np.flatnonzero(only_pixels & ~dropped):
            rows = [r for r in np.flatnonzero(pix[:, j]) if r in rig.Z]
            if len(rows) >= 2:
                P = triangulate(np.array([rig.Z[r] for r in rows]), T_cw[rows], K, c, tracks.uv[rows, j])
                rig.P[j] = P if np.all(np.isfinite(P)) else rig.P[j]
    for r in set(rig.Z) - posed3 - set(Lam2):  # posed by pixels once, not held by them in the last pass
        del rig.Z[r], rig.Wsum[r]
    rig.rows = sorted(rig.Z)
    return Lam2


def _start(rig: RigidPart, r: int, a: int, p_a: np.ndarray, m3: np.ndarray) -> np.ndarray:
    """A first pose for row r that its 3-D points alone did not pose: a rigid fit of the points it has
    where they spread (`spread`), else the nearest posed row's pose moved onto the points it has."""
    if m3.sum() >= 3 and spread(rig.P, m3[None])[0] >= MIN_SPREAD:
        R, t = kabsch_batch(rig.P[m3], p_a[m3][None], np.ones((1, int(m3.sum()))))
        Z = np.eye(4)
        Z[:3, :3], Z[:3, 3] = R[0], t[0]
        return Z
    Z = rig.Z[min(rig.Z, key=lambda k: (abs(k - r), k != a))].copy()
    if m3.any():  # a few points, or a line of them (a handle): they fix where the part is, not its turn
        Z[:3, 3] += (p_a[m3] - rig.P[m3] @ Z[:3, :3].T - Z[:3, 3]).mean(0)
    return Z
