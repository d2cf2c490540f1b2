"""The rigid model of a segment's moving part: batched robust rigid fits and the landmarks they rest on.

Frames: the anchor frame A has the world's orientation and its origin c at the mean of the anchor
row's points (paper §3.4); landmarks P_j are the track's point in A at θ = 0. Each summarised row gets a
pose summary Z = A_T_row (an IRLS-Huber Kabsch fit started from a least-median-of-squares consensus)
whose point cost is one 6-D pose factor with information Λ (`point_information`) in the joint graphs
(estimator.graph).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from estimator.config import GraphConfig
from estimator.types import WorldTracks

# The anchor row's landmarks are the only ones until later rows are summarised on them, and those need
# min_tracks of them: the anchor asks for this many more, so a few lost tracks leave no dead end.
ANCHOR_MARGIN = 2
ANCHOR_SHARE = 0.5  # the anchor row sees at least this share of the most tracks any row sees
MIN_SPREAD = 0.01  # m: tracks spread less across their main direction leave a rotation unfixed (`spread`)
MOTION_NOISE_FACTOR = 3.0  # the part has moved once beyond this many σ of a frame's pose fit (σ/√tracks)
OUTLIER_REL = 2.0  # a track is an outlier when its RMS residual exceeds this × the median track's
HARD_CUTOFF = 3.5  # points beyond this × the robust residual scale get zero weight in a frame
OUTLIER_MIN_FRAMES = 5  # residuals of fewer frames say too little to call a track an outlier
CONSENSUS_SAMPLES = 24  # three-track rigid fits per row tried as the IRLS start (`_consensus_weights`)
CONSENSUS_SCORED = 32  # tracks of a row its candidate fits are scored on
# A least-squares fit whose median residual norm is within this × σ (the norm's median for noise alone
# is 1.54 σ) is consistent: its row needs no consensus.
CONSENSUS_TRIGGER = 2.0
SIGMA_FLOOR = 2e-4  # m: point σ never below this (quantised depth, numerics)
_NORM_MEDIAN_3D = 1.5382  # median of ‖n‖ for n ~ N(0, I₃): converts median residual norm to σ


# ----------------------------------------------------------------------------------------------------
# Batched rigid fits (K frames at once)
# ----------------------------------------------------------------------------------------------------


def kabsch_batch(P: np.ndarray, p: np.ndarray, W: np.ndarray, finite: bool = False):
    """Weighted Kabsch for K frames at once: P (N,3) landmarks, p (K,N,3) observations, W (K,N) ≥ 0.
    Returns R (K,3,3), t (K,3) with p ≈ R P + t."""
    ws = W.sum(1)[:, None]
    ws = np.where(ws > 0, ws, 1.0)
    # Unused entries have zero weight; NaN there would still poison the sums.
    Pz = P if finite else np.nan_to_num(P)
    pz = p if finite else np.nan_to_num(p)
    mu_s = (W @ Pz) / ws
    mu_d = np.matmul(W[:, None, :], pz)[:, 0] / ws
    xs = Pz[None] - mu_s[:, None]
    xd = pz - mu_d[:, None]
    Sig = np.matmul((W[..., None] * xd).swapaxes(1, 2), xs)
    U, _, Vt = np.linalg.svd(Sig)
    d = np.sign(np.linalg.det(U @ Vt))
    U[..., :, 2] *= np.where(d == 0, 1.0, d)[..., None]  # U·diag(1, 1, d): a reflection made a rotation
    R = U @ Vt
    t = mu_d - np.matmul(R, mu_s[..., None])[..., 0]
    return R, t


def _row_median(r: np.ndarray, M: np.ndarray) -> np.ndarray:
    """Median of each row of r over the entries where M is True (0 for empty rows); np.nanmedian is
    much slower on these small arrays."""
    n = M.sum(1)
    srt = np.sort(np.where(M, r, np.inf), axis=1)
    lo = np.clip((n - 1) // 2, 0, None)
    hi = np.clip(n // 2, 0, None)
    k = np.arange(len(r))
    med = 0.5 * (srt[k, lo] + srt[k, hi])
    return np.where(n > 0, med, 0.0)


def robust_summaries(
    P: np.ndarray, p: np.ndarray, M: np.ndarray, huber_k: float, sigma: float | None, iters: int = 3,
    gated: bool = True,
):
    """IRLS-Huber rigid fits of landmarks P (N,3) to observations p (K,N,3) where M (K,N) is True,
    each started from its row's consensus inliers (`_consensus_weights`; `gated`: only rows whose
    least-squares fit is inconsistent).

    Returns Z (K,4,4), W (K,N) final robust weights, r (K,N) residual norms (NaN where unused), and the
    per-frame residual scale. `sigma` fixes the Huber scale (else each frame's robust residual scale).
    """
    K = p.shape[0]
    Pz, pz = np.nan_to_num(P), np.nan_to_num(p)
    W = _consensus_weights(Pz, pz, M, sigma, gated)
    for _ in range(iters):
        R, t = kabsch_batch(Pz, pz, W, finite=True)
        pred = np.matmul(Pz[None], R.swapaxes(1, 2)) + t[:, None]
        r = np.sqrt(((pz - pred) ** 2).sum(2))  # finite: the unused entries are masked by M below
        s_frame = np.maximum(_row_median(r, M) / _NORM_MEDIAN_3D, SIGMA_FLOOR)
        s = s_frame[:, None] if sigma is None else np.maximum(sigma, s_frame[:, None])
        W = np.where(M, np.minimum(1.0, huber_k * s / np.maximum(r, 1e-12)), 0.0)
        # Huber keeps a gross outlier's pull bounded but not zero; past HARD_CUTOFF·scale it is
        # dropped from this frame (a redescending tail).
        W[r > HARD_CUTOFF * s] = 0.0
    Z = np.tile(np.eye(4), (K, 1, 1))
    Z[:, :3, :3] = R
    Z[:, :3, 3] = t
    return Z, W, np.where(M, r, np.nan), s_frame


def _kabsch_small(A: np.ndarray, B: np.ndarray):
    """Unweighted Kabsch on stacked small point sets A, B (..., n, 3): R, t with B ≈ R A + t."""
    mu_a, mu_b = A.mean(-2), B.mean(-2)
    S = np.matmul((B - mu_b[..., None, :]).swapaxes(-1, -2), A - mu_a[..., None, :])
    U, _, Vt = np.linalg.svd(S)
    d = np.sign(np.linalg.det(U @ Vt))
    U[..., :, 2] *= np.where(d == 0, 1.0, d)[..., None]
    R = U @ Vt
    return R, mu_b - np.matmul(R, mu_a[..., None])[..., 0]


def _consensus_weights(Pz: np.ndarray, pz: np.ndarray, M: np.ndarray, sigma: float | None,
                       gated: bool = True) -> np.ndarray:
    """(K, N) start weights for the IRLS. `gated`: a row whose least-squares fit leaves a median residual
    within CONSENSUS_TRIGGER × σ starts from all its tracks (cheap; but σ is estimated from these fits,
    and a contaminated segment inflates it). Any other row (every row when not gated or σ unknown)
    starts from the inliers of the rigid motion with the least median residual (LMedS, scored on up to
    CONSENSUS_SCORED of its tracks) among the least-squares fit and CONSENSUS_SAMPLES three-track fits.
    A least-squares start averages two motions when a third of the tracks move otherwise (a static
    object's points beside a pulled drawer), and Huber's IRLS stays in that average."""
    W = M.astype(float)
    R0, t0 = kabsch_batch(Pz, pz, W, finite=True)
    r0 = np.linalg.norm(pz - (np.matmul(Pz[None], R0.swapaxes(1, 2)) + t0[:, None]), axis=2)
    need = np.ones(len(M), bool)
    if gated and sigma is not None:
        need = _row_median(r0, M) > CONSENSUS_TRIGGER * sigma
    if not need.any():
        return W
    M, pk = M[need], pz[need]
    K, N = M.shape
    n = M.sum(1)
    rng = np.random.default_rng(0)
    order = np.argsort(rng.random((K, N)) + ~M, axis=1)  # each row's visible tracks first, shuffled
    pos = (rng.random((K, CONSENSUS_SAMPLES, 3)) * np.maximum(n, 1)[:, None, None]).astype(int)
    idx = np.take_along_axis(order[:, None, :], pos, axis=2)  # (K, H, 3) track indices
    kk = np.arange(K)
    R, t = _kabsch_small(Pz[idx], pk[kk[:, None, None], idx])
    R = np.concatenate([R0[need][:, None], R], axis=1)  # (K, H+1, 3, 3), the least-squares fit first
    t = np.concatenate([t0[need][:, None], t], axis=1)
    S = min(N, CONSENSUS_SCORED)
    js = order[:, :S]  # (K, S) scored tracks
    pred = np.matmul(R, Pz[js].swapaxes(1, 2)[:, None]) + t[..., None]  # (K, H+1, 3, S)
    r2 = ((pk[kk[:, None], js].swapaxes(1, 2)[:, None] - pred) ** 2).sum(2)
    ns = np.minimum(n, S)
    r2 = np.sort(np.where(np.arange(S) < ns[:, None, None], r2, np.inf), axis=2)
    med2 = r2[kk, :, np.maximum(ns - 1, 0) // 2]  # (K, H+1) lower median
    best = np.argmin(med2, axis=1)
    Rb, tb = R[kk, best], t[kk, best]
    rb = np.linalg.norm(pk - (np.matmul(Pz[None], Rb.swapaxes(1, 2)) + tb[:, None]), axis=2)
    s_b = np.maximum(np.sqrt(med2[kk, best]) / _NORM_MEDIAN_3D, SIGMA_FLOOR)
    if sigma is not None:
        s_b = np.maximum(s_b, sigma)
    W[need] = M & (rb <= HARD_CUTOFF * s_b[:, None])
    return W


def to_anchor(Z: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Observations p (K,N,3) in A mapped back through the inverses of their rows' poses Z (K,4,4)."""
    Zi = np.linalg.inv(Z)
    return np.einsum("kij,knj->kni", Zi[:, :3, :3], np.nan_to_num(p)) + Zi[:, None, :3, 3]


def align_to_gauge(Pbar: np.ndarray, ok: np.ndarray, P0: np.ndarray, outlier: np.ndarray) -> None:
    """Remove the rigid part of a landmark update in place: Pbar[ok] aligned onto the anchor-row
    landmarks P0 (Kabsch over the inlier tracks that have both), so later summaries stay in A's gauge."""
    g = ok & np.isfinite(P0[:, 0]) & ~outlier
    if g.sum() >= 3:
        R, t = kabsch_batch(Pbar[g], P0[g][None], np.ones((1, int(g.sum()))))
        Pbar[ok] = Pbar[ok] @ R[0].T + t[0]


def spread(P: np.ndarray, M: np.ndarray) -> np.ndarray:
    """Per row k of M (K, N): the RMS extent of the points P[M[k]] (N, 3) along their second principal
    direction (m), 0 for fewer than 3 points. A rigid fit of points along a line leaves the rotation
    about that line to the noise, and a gauge or a pose summary built on that row is then wrong for the
    whole segment. A planar set (a drawer's front) is fine: two extents fix all three rotations."""
    W = np.asarray(M, dtype=float)
    Pz = np.nan_to_num(P)
    n = W.sum(1)
    mu = (W @ Pz) / np.maximum(n, 1)[:, None]
    S = np.einsum("kn,ni,nj->kij", W, Pz, Pz) / np.maximum(n, 1)[:, None, None] - mu[:, :, None] * mu[:, None, :]
    ev = np.linalg.eigvalsh(S)  # ascending
    return np.where(n >= 3, np.sqrt(np.maximum(ev[:, 1], 0.0)), 0.0)


def well_posed(P: np.ndarray, W: np.ndarray, min_tracks: int) -> np.ndarray:
    """(K,) rows whose robust fit rests on at least `min_tracks` tracks (weight > 0) spread at least
    MIN_SPREAD: the Huber cut-off can leave a few collinear tracks of a row that had many."""
    used = np.asarray(W) > 0
    return (used.sum(1) >= min_tracks) & (spread(P, used) >= MIN_SPREAD)


def choose_anchor(p_w: np.ndarray, masks: np.ndarray, min_tracks: int) -> int | None:
    """The first row whose visible tracks spread at least MIN_SPREAD and number at least `min_tracks`
    and ANCHOR_SHARE × the most any row has; else the first row with `min_tracks` (a line of points, a
    handle: no rigid fit of its own, but the part's rest, where pixels without depth meet its rest
    plane); None when no row has them. An early anchor keeps θ = 0 near the segment start; one that sees
    few of the tracks rests the whole fit on them, and those can be another object's (a static
    drawer's points beside the pulled one, the first to be tracked) or leave no later row well posed."""
    counts = masks.sum(1)
    rows = np.flatnonzero(counts >= min_tracks)
    if len(rows) == 0:
        return None
    sp = np.array([spread(p_w[r], masks[r][None])[0] for r in rows])
    good = rows[(sp >= MIN_SPREAD) & (counts[rows] >= ANCHOR_SHARE * counts.max())]
    return int(good[0]) if len(good) else int(rows[0])


def point_information(P: np.ndarray, W: np.ndarray, sigma: float) -> np.ndarray:
    """Λ_m = Σ_j w_j G_jᵀG_j / σ², G_j = R[−[P_j]×, I] — the exact quadratic of the frame's point cost
    in the right-perturbation coordinates of A_T_m (R drops out of GᵀG)."""
    Pz = np.nan_to_num(P)
    sw = W.sum(1)
    sp = W @ Pz  # Σ w P
    spp = np.einsum("kn,ni,nj->kij", W, Pz, Pz)
    sq = np.einsum("kn,n->k", W, (Pz**2).sum(1))
    K = len(W)
    Lam = np.zeros((K, 6, 6))
    Lam[:, :3, :3] = sq[:, None, None] * np.eye(3) - spp
    X = np.zeros((K, 3, 3))
    X[:, 0, 1], X[:, 0, 2], X[:, 1, 2] = -sp[:, 2], sp[:, 1], -sp[:, 0]
    X = X - np.swapaxes(X, 1, 2)  # [Σ w P]×
    Lam[:, :3, 3:] = X
    Lam[:, 3:, :3] = -X
    Lam[:, 3:, 3:] = sw[:, None, None] * np.eye(3)
    return Lam / sigma**2


def rms_motion(Z: np.ndarray, P: np.ndarray, W: np.ndarray) -> np.ndarray:
    """RMS displacement of the weighted landmarks under each Z: how far the part has moved (m)."""
    Pz = np.nan_to_num(P)
    d = np.einsum("kij,nj->kni", Z[:, :3, :3], Pz) + Z[:, None, :3, 3] - Pz[None]
    ws = np.maximum(W.sum(1), 1e-12)
    return np.sqrt(np.einsum("kn,kn->k", W, (d**2).sum(2)) / ws)


def motion_threshold(sigma: float, n_tracks: int, min_motion: float) -> float:
    """RMS landmark displacement below which the part has not visibly moved: the noise of a frame's
    rigid fit is about σ/√n; the floor `min_motion` keeps sub-centimetre jitter from opening a joint."""
    return max(min_motion, MOTION_NOISE_FACTOR * sigma / np.sqrt(max(n_tracks, 1)))


def visible_masks(tracks: WorldTracks, rows) -> np.ndarray:
    """(K, N): the dynamic tracks with a finite 3-D point in each of `rows`."""
    vis = np.asarray(tracks.visible[rows], dtype=bool) & np.asarray(tracks.dynamic, dtype=bool)[None]
    return vis & np.all(np.isfinite(tracks.p_w[rows]), axis=2)


# ----------------------------------------------------------------------------------------------------
# The rigid track model of one segment (landmarks, summaries, outliers)
# ----------------------------------------------------------------------------------------------------


@dataclass
class RigidPart:
    """Landmarks and per-row pose summaries of a segment's part, built row by row."""

    huber_k: float
    point_sigma_max: float
    min_tracks: int
    anchor_row: int = -1
    c: np.ndarray = field(default_factory=lambda: np.zeros(3))
    P: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # (N,3) landmarks in A, NaN unknown
    P0: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # anchor-row landmarks: the gauge
    sums: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    counts: np.ndarray = field(default_factory=lambda: np.zeros(0))
    res2: np.ndarray = field(default_factory=lambda: np.zeros(0))  # Σ residual² per track
    nres: np.ndarray = field(default_factory=lambda: np.zeros(0))  # frames in res2 per track
    outlier: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    rows: list = field(default_factory=list)  # rows with a summary
    Z: dict = field(default_factory=dict)  # row → (4,4) A_T_row
    Wsum: dict = field(default_factory=dict)  # row → weights (N,) used
    motion: dict = field(default_factory=dict)  # row → RMS displacement
    sigma: float = float("nan")  # the segment's point σ (m)
    sig_samples: list = field(default_factory=list)  # per-frame residual scales σ is estimated from
    # Consensus starts only where the least-squares fit is inconsistent (`_consensus_weights`): the
    # online pass, where each chunk's update has a few milliseconds.
    gated: bool = True

    @classmethod
    def from_config(cls, cfg: GraphConfig) -> RigidPart:
        return cls(huber_k=cfg.huber_k, point_sigma_max=cfg.point_sigma, min_tracks=cfg.min_tracks)

    def grow(self, N: int) -> None:
        n0 = len(self.P)
        if N <= n0:
            return
        pad = N - n0
        self.P = np.vstack([self.P, np.full((pad, 3), np.nan)])
        self.P0 = np.vstack([self.P0, np.full((pad, 3), np.nan)])
        self.sums = np.vstack([self.sums, np.zeros((pad, 3))])
        self.counts = np.concatenate([self.counts, np.zeros(pad)])
        self.res2 = np.concatenate([self.res2, np.zeros(pad)])
        self.nres = np.concatenate([self.nres, np.zeros(pad)])
        self.outlier = np.concatenate([self.outlier, np.zeros(pad, bool)])

    def set_anchor(self, row: int, p_w: np.ndarray, mask: np.ndarray) -> None:
        self.anchor_row = row
        self.c = p_w[mask].mean(0)
        self.P[mask] = p_w[mask] - self.c
        self.P0[mask] = self.P[mask]
        self.sums[mask] = self.P[mask]
        self.counts[mask] = 1

    def weights(self, rows) -> np.ndarray:
        """Stored robust weights of `rows` as (K, N), zero-padded for columns added since."""
        N = len(self.P)
        W = np.zeros((len(rows), N))
        for k, r in enumerate(rows):
            w = self.Wsum[r]
            W[k, : len(w)] = w
        return W

    def stacked(self, rows) -> tuple[np.ndarray, np.ndarray]:
        """Pose summaries Z (K,4,4) and robust weights W (K,N) of `rows`, outlier tracks at weight 0."""
        Z = np.array([self.Z[r] for r in rows])
        W = self.weights(rows)
        W[:, self.outlier] = 0.0
        return Z, W

    def set_summaries(self, rows: list[int], Z: np.ndarray, W: np.ndarray) -> None:
        """Replace all summaries by those of `rows` (poses Z, weights W)."""
        self.rows = rows
        self.Z = dict(zip(rows, Z, strict=True))
        self.Wsum = dict(zip(rows, W, strict=True))

    def summarise(self, rows: list[int], p_w: np.ndarray, masks: np.ndarray) -> list[int]:
        """Pose summaries of `rows` (p_w (K,N,3), masks (K,N)), batched over the rows: returns the rows
        that had enough landmark tracks, and updates landmarks of tracks seen for the first time (from
        the first summarised row that sees them), per-track residual statistics and σ. Rows that lack
        landmarks until such new tracks get theirs are retried once."""
        rows = list(rows)
        done = np.zeros(len(rows), bool)
        out = []
        for _ in range(2):
            m = masks & np.isfinite(self.P[:, 0])[None] & ~self.outlier[None]
            ok = (m.sum(1) >= self.min_tracks) & ~done
            if not ok.any():
                break
            idx = np.flatnonzero(ok)
            pa = p_w[idx] - self.c
            sig = self.sigma if np.isfinite(self.sigma) else None
            Z, W, r, s_frame = robust_summaries(self.P, pa, m[idx], self.huber_k, sig, gated=self.gated)
            good = well_posed(self.P, W, self.min_tracks)
            if not good.any():  # no new landmarks either: a second pass would see the same
                break
            idx, pa, Z, W, r, s_frame = idx[good], pa[good], Z[good], W[good], r[good], s_frame[good]
            done[idx] = True
            self.sig_samples.extend(float(x) for x in s_frame)
            used = m[idx]
            self.res2 += np.where(used, np.nan_to_num(r) ** 2, 0.0).sum(0)
            self.nres += used.sum(0)
            q = to_anchor(Z, pa)
            seen = masks[idx] & ~self.outlier[None]
            new = seen.any(0) & ~np.isfinite(self.P[:, 0])
            if new.any():
                first = np.argmax(seen[:, new], axis=0)
                self.P[new] = q[first, np.flatnonzero(new)]
            self.sums += np.einsum("kn,kni->ni", seen.astype(float), q)
            self.counts += seen.sum(0)
            mot = rms_motion(Z, self.P, W)
            for k, i in enumerate(idx):
                row = rows[i]
                self.Z[row], self.Wsum[row], self.motion[row] = Z[k], W[k], float(mot[k])
                out.append(row)
        out.sort()
        self.rows.extend(out)
        return out

    def add_backfill(self, rows: list[int], p_w: np.ndarray, masks: np.ndarray) -> None:
        """Earlier observations of newly appeared tracks (backward tracking): refine their landmarks
        with the already-known poses, without touching those rows' summaries."""
        for k, row in enumerate(rows):
            Z = self.Z.get(row)
            if Z is None:
                continue
            m = masks[k] & ~self.outlier
            if not m.any():
                continue
            Zi = np.linalg.inv(Z)
            q = (Zi[:3, :3] @ (p_w[k] - self.c).T).T + Zi[:3, 3]
            new = m & ~np.isfinite(self.P[:, 0])
            self.P[new] = q[new]
            self.sums[m] += q[m]
            self.counts[m] += 1

    def estimate_sigma(self) -> float:
        s = float(np.median(self.sig_samples)) if self.sig_samples else self.point_sigma_max
        return float(np.clip(s, SIGMA_FLOOR, self.point_sigma_max))

    def refine_landmarks(self) -> None:
        """Landmarks ← mean of their observations mapped to A, kept in the anchor's gauge."""
        ok = self.counts > 0
        if not ok.any():
            return
        Pbar = np.full_like(self.P, np.nan)
        Pbar[ok] = self.sums[ok] / self.counts[ok, None]
        align_to_gauge(Pbar, ok, self.P0, self.outlier)
        self.P[ok] = Pbar[ok]

    def flag_outliers(self) -> np.ndarray:
        """Tracks that move with no rigid motion of the majority: RMS residual (over ≥
        OUTLIER_MIN_FRAMES frames, every visible frame counted, down-weighted or not) above
        OUTLIER_REL × the median track's RMS and above 2·√3·σ (the RMS of a 3-D residual norm is
        √3·σ). Relative to the median track because the residual of a fitted pose is not the raw noise
        and σ itself is estimated. Returns the newly flagged mask."""
        n = self.nres
        with np.errstate(invalid="ignore", divide="ignore"):
            rms = np.sqrt(self.res2 / np.maximum(n, 1))
        ok = (n >= OUTLIER_MIN_FRAMES) & ~self.outlier
        if ok.sum() < 3:
            return np.zeros(len(n), bool)
        s = self.sigma if np.isfinite(self.sigma) else self.estimate_sigma()
        thr = max(OUTLIER_REL * float(np.median(rms[ok])), 2.0 * np.sqrt(3.0) * s)
        bad = ok & (rms > thr)
        # Never flag the majority: if most tracks disagree, the rigid model is what is wrong.
        if bad.sum() + self.outlier.sum() > 0.5 * max((n > 0).sum(), 1):
            return np.zeros_like(bad)
        self.outlier |= bad
        return bad
