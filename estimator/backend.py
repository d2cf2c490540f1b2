"""The online back-end of one interaction segment (SPEC §2 steps 7–9) and per-object fusion.

Per chunk, `SegmentEstimator.update` turns the new rows of the segment's world tracks into per-frame
pose summaries of the robust point factors (estimator.graph), adds them to two iSAM2 graphs — one per
joint type — and returns the BIC-selected live estimate. At segment close, `finalize` re-solves the
whole segment in batch from the final (filtered, smoothed) tracks: a rigid bundle adjustment by
alternation (landmarks ↔ per-frame poses, outlier tracks rejected), then LM on both joint models.

Frames: the anchor frame A has the world's orientation and its origin c at the mean of the anchor
row's points (paper §3.4); landmarks P_j are the track's point in A at θ = 0; the graph works in A and
results are shifted back by c.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from estimator.config import GraphConfig
from estimator.graph import GraphNoise, JointGraph, JointParams, chi2, residuals
from estimator.joint import ModelFit, closed_form, fit_model, num_params, robust_chi2, select, to_estimate
from estimator.metrics import axis_angle_error
from estimator.types import PRISMATIC, REVOLUTE, ArticulationResult, Failure, JointEstimate, WorldTracks

log = logging.getLogger(__name__)

MIN_TRACKS = 4  # per frame, for a pose summary (3 is the bare minimum; 4 leaves a residual)
MIN_ANCHOR_TRACKS = 6  # visible tracks for a row to serve as the anchor
MIN_SPREAD = 0.01  # m: RMS extent of a row's tracks across their main direction (see `spread`)
MIN_FRAMES = 5  # summarised frames before a first estimate
MIN_MOTION_M = 0.005  # RMS landmark displacement (m) before the joint is observable at all
MOTION_NOISE_FACTOR = 3.0  # ... and this many σ of a frame's pose (point σ / √tracks) beyond noise
OUTLIER_REL = 2.0  # a track is an outlier when its RMS residual exceeds this × the median track's
HARD_CUTOFF = 3.5  # points beyond this × the robust residual scale get zero weight in a frame
OUTLIER_MIN_FRAMES = 5
SIGMA_FLOOR = 2e-4  # m: point σ never below this (quantised depth, numerics)
HOLD_MARGIN = 50.0  # BIC units: beyond this the losing model is updated only every HOLD_EVERY
HOLD_EVERY = 8
RESEED_FACTOR = 2.0  # re-seed both models each time the part's motion doubles
REBUILD_EVERY = 3  # updates between rebuilds at most
REBUILD_SHARE = 0.03  # fraction of the graphs' point weight on newly found outlier tracks
# Huber kernel (whitened units) on the final refinement's per-frame pose factors. A frame's Λ comes
# from the segment's point σ and its track layout; a frame seen by a few tracks near the hand can be
# off by several times what Λ says (measured: 11° on a hard drawer, Λ claiming 2.6°), and a revolute
# joint absorbs a tilted frame that a prismatic one cannot. A whitened 6-D residual has norm ≈ √6 ≈ 2.4,
# so 3 leaves consistent frames quadratic.
FRAME_HUBER = 3.0
_NORM_MEDIAN_3D = 1.5382  # median of ‖n‖ for n ~ N(0, I₃): converts median residual norm to σ


# ----------------------------------------------------------------------------------------------------
# Per-frame robust rigid summaries (batched over frames)
# ----------------------------------------------------------------------------------------------------


def _kabsch_batch(P: np.ndarray, p: np.ndarray, W: np.ndarray, finite: bool = False):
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
    d = np.where(d == 0, 1.0, d)
    D = np.tile(np.eye(3), (len(W), 1, 1))
    D[:, 2, 2] = d
    R = U @ D @ Vt
    t = mu_d - np.matmul(R, mu_s[..., None])[..., 0]
    return R, t


def _row_median(r: np.ndarray, M: np.ndarray) -> np.ndarray:
    """Median of each row of r over the entries where M is True (0 for empty rows); np.nanmedian is
    ~50× slower on these small arrays."""
    n = M.sum(1)
    srt = np.sort(np.where(M, r, np.inf), axis=1)
    lo = np.clip((n - 1) // 2, 0, None)
    hi = np.clip(n // 2, 0, None)
    k = np.arange(len(r))
    med = 0.5 * (srt[k, lo] + srt[k, hi])
    return np.where(n > 0, med, 0.0)


def robust_summaries(
    P: np.ndarray, p: np.ndarray, M: np.ndarray, huber_k: float, sigma: float | None, iters: int = 3
):
    """IRLS-Huber rigid fits of landmarks P (N,3) to observations p (K,N,3) where M (K,N) is True.

    Returns Z (K,4,4), W (K,N) final robust weights, r (K,N) residual norms (NaN where unused), and the
    per-frame residual scale. `sigma` fixes the Huber scale (else each frame's robust residual scale).
    """
    K = p.shape[0]
    W = M.astype(float)
    Pz, pz = np.nan_to_num(P), np.nan_to_num(p)
    for _ in range(iters):
        R, t = _kabsch_batch(Pz, pz, W, finite=True)
        pred = np.matmul(Pz[None], R.swapaxes(1, 2)) + t[:, None]
        r = np.sqrt(((pz - pred) ** 2).sum(2))
        r = np.where(M, r, np.nan)
        s_frame = np.maximum(_row_median(r, M) / _NORM_MEDIAN_3D, SIGMA_FLOOR)
        s = s_frame[:, None] if sigma is None else np.maximum(sigma, s_frame[:, None])
        thr = huber_k * s
        with np.errstate(divide="ignore", invalid="ignore"):
            W = np.where(M, np.minimum(1.0, thr / np.maximum(np.nan_to_num(r), 1e-12)), 0.0)
        # Huber keeps a gross outlier's pull bounded but not zero; past HARD_CUTOFF·scale it is
        # dropped from this frame (a redescending tail).
        W = np.where(np.nan_to_num(r, nan=np.inf) > HARD_CUTOFF * s, 0.0, W)
    Z = np.tile(np.eye(4), (K, 1, 1))
    Z[:, :3, :3] = R
    Z[:, :3, 3] = t
    return Z, W, r, s_frame


def spread(P: np.ndarray, M: np.ndarray) -> np.ndarray:
    """Per row k of M (K, N): the RMS extent of the points P[M[k]] (N, 3) along their second principal
    direction (m), 0 for fewer than 3 points. A rigid fit of points along a line leaves the rotation
    about that line to the noise: Kabsch then returns any angle about it, 170° measured on a drawer seen
    by 4 nearly collinear tracks, and a gauge or a pose summary built on that row is wrong for the whole
    segment. A planar set (a drawer's front) is fine: two extents fix all three rotations."""
    W = np.asarray(M, dtype=float)
    Pz = np.nan_to_num(P)
    n = W.sum(1)
    mu = (W @ Pz) / np.maximum(n, 1)[:, None]
    S = np.einsum("kn,ni,nj->kij", W, Pz, Pz) / np.maximum(n, 1)[:, None, None] - mu[:, :, None] * mu[:, None, :]
    ev = np.linalg.eigvalsh(S)  # ascending
    return np.where(n >= 3, np.sqrt(np.maximum(ev[:, 1], 0.0)), 0.0)


def well_posed(P: np.ndarray, W: np.ndarray) -> np.ndarray:
    """(K,) rows whose robust fit rests on at least MIN_TRACKS tracks (weight > 0) spread at least
    MIN_SPREAD: the Huber cut-off can leave a few collinear tracks of a row that had many."""
    used = np.asarray(W) > 0
    return (used.sum(1) >= MIN_TRACKS) & (spread(P, used) >= MIN_SPREAD)


def _anchor_row(p_w: np.ndarray, masks: np.ndarray, min_tracks: int, share: float = 0.0) -> int | None:
    """The first row whose visible tracks spread at least MIN_SPREAD and number at least `min_tracks`
    and `share` × the most any row has; else the best-spread row with `min_tracks`; None when no row
    has them. An early anchor keeps θ = 0 near the segment start; online, where the anchor's landmarks
    are the only ones until rows get summarised, one that sees few of the tracks can leave no row well
    posed, so the online choice asks for half the most tracks."""
    counts = masks.sum(1)
    rows = np.flatnonzero(counts >= min_tracks)
    if len(rows) == 0:
        return None
    sp = np.array([spread(p_w[r], masks[r][None])[0] for r in rows])
    good = rows[(sp >= MIN_SPREAD) & (counts[rows] >= share * counts.max())]
    return int(good[0]) if len(good) else int(rows[np.argmax(sp)])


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


def _rms_motion(Z: np.ndarray, P: np.ndarray, W: np.ndarray) -> np.ndarray:
    """RMS displacement of the weighted landmarks under each Z: how far the part has moved (m)."""
    Pz = np.nan_to_num(P)
    d = np.einsum("kij,nj->kni", Z[:, :3, :3], Pz) + Z[:, None, :3, 3] - Pz[None]
    ws = np.maximum(W.sum(1), 1e-12)
    return np.sqrt(np.einsum("kn,kn->k", W, (d**2).sum(2)) / ws)


def _theta_guess(kind: str, params: JointParams, Z: np.ndarray) -> np.ndarray:
    """θ of poses Z under a joint (initial values for new frames): the rotation angle about the axis of
    Z·B⁻¹ (revolute) or its translation along d (prismatic)."""
    rel = Z @ np.linalg.inv(params.B)
    a = params.axis
    if kind == REVOLUTE:
        # For a rotation by θ about a: vee(R − Rᵀ)/2 = sin θ·a and (tr R − 1)/2 = cos θ.
        R = rel[:, :3, :3]
        sk = 0.5 * np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], 1)
        return np.arctan2(sk @ a, 0.5 * (np.trace(R, axis1=1, axis2=2) - 1.0))
    return rel[:, :3, 3] @ a


# ----------------------------------------------------------------------------------------------------
# The rigid track model of one segment (landmarks, summaries, outliers)
# ----------------------------------------------------------------------------------------------------


@dataclass
class _Rigid:
    """Landmarks and per-row pose summaries of a segment's part, built row by row."""

    huber_k: float
    point_sigma_max: float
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
    _sig_samples: list = field(default_factory=list)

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

    def usable(self, mask_row: np.ndarray) -> np.ndarray:
        return mask_row & np.isfinite(self.P[:, 0]) & ~self.outlier

    def summarise(self, rows: list[int], p_w: np.ndarray, masks: np.ndarray):
        """Pose summaries of `rows` (p_w (K,N,3), masks (K,N)), batched over the rows: returns the rows
        that had enough landmark tracks, and updates landmarks of tracks seen for the first time (from
        the first summarised row that sees them), per-track residual statistics and σ. Rows that lack
        landmarks until such new tracks get theirs are retried once."""
        rows = list(rows)
        done = np.zeros(len(rows), bool)
        out = []
        for _ in range(2):
            m = masks & np.isfinite(self.P[:, 0])[None] & ~self.outlier[None]
            ok = (m.sum(1) >= MIN_TRACKS) & ~done
            if not ok.any():
                break
            idx = np.flatnonzero(ok)
            pa = p_w[idx] - self.c
            sig = self.sigma if np.isfinite(self.sigma) else None
            Z, W, r, s_frame = robust_summaries(self.P, pa, m[idx], self.huber_k, sig)
            good = well_posed(self.P, W)
            if not good.any():  # no new landmarks either: a second pass would see the same
                break
            idx, pa, Z, W, r, s_frame = idx[good], pa[good], Z[good], W[good], r[good], s_frame[good]
            done[idx] = True
            self._sig_samples.extend(float(x) for x in s_frame)
            used = m[idx]
            self.res2 += np.where(used, np.nan_to_num(r) ** 2, 0.0).sum(0)
            self.nres += used.sum(0)
            Zi = np.linalg.inv(Z)
            q = np.einsum("kij,knj->kni", Zi[:, :3, :3], np.nan_to_num(pa)) + Zi[:, None, :3, 3]
            seen = masks[idx] & ~self.outlier[None]
            new = seen.any(0) & ~np.isfinite(self.P[:, 0])
            if new.any():
                first = np.argmax(seen[:, new], axis=0)
                self.P[new] = q[first, np.flatnonzero(new)]
            self.sums += np.einsum("kn,kni->ni", seen.astype(float), q)
            self.counts += seen.sum(0)
            mot = _rms_motion(Z, self.P, W)
            for k, i in enumerate(idx):
                row = rows[i]
                self.Z[row], self.Wsum[row], self.motion[row] = Z[k], W[k], float(mot[k])
                out.append(row)
        out.sort()
        self.rows.extend(out)
        return out, None, None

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
        s = float(np.median(self._sig_samples)) if self._sig_samples else self.point_sigma_max
        return float(np.clip(s, SIGMA_FLOOR, self.point_sigma_max))

    def refine_landmarks(self) -> None:
        """Landmarks ← mean of their observations mapped to A, with the rigid part of the change removed
        (aligned back onto the anchor-row landmarks) so later summaries stay in the same gauge."""
        ok = self.counts > 0
        if not ok.any():
            return
        Pbar = np.full_like(self.P, np.nan)
        Pbar[ok] = self.sums[ok] / self.counts[ok, None]
        g = ok & np.isfinite(self.P0[:, 0]) & ~self.outlier
        if g.sum() >= 3:
            R, t = _kabsch_batch(Pbar[g], self.P0[g][None], np.ones((1, int(g.sum()))))
            Pbar[ok] = Pbar[ok] @ R[0].T + t[0]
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


# ----------------------------------------------------------------------------------------------------
# Online estimator
# ----------------------------------------------------------------------------------------------------


def _motion_threshold(sigma: float, n_tracks: int) -> float:
    """RMS landmark displacement below which the part has not visibly moved: the noise of a
    frame's rigid fit is about σ/√n, the floor keeps sub-centimetre jitter from opening a joint."""
    return max(MIN_MOTION_M, MOTION_NOISE_FACTOR * sigma / np.sqrt(max(n_tracks, 1)))


def _visible_masks(tracks: WorldTracks, rows) -> np.ndarray:
    vis = np.asarray(tracks.visible[rows], dtype=bool) & np.asarray(tracks.dynamic, dtype=bool)[None]
    return vis & np.all(np.isfinite(tracks.p_w[rows]), axis=2)


class SegmentEstimator:
    """The online articulation estimate of one segment: call `update` every chunk, `finalize` at close."""

    def __init__(self, cfg: GraphConfig | None = None, segment_id: int = 0):
        self.cfg = cfg or GraphConfig()
        self.segment_id = int(segment_id)
        self._rows_done = 0
        self._cols_done = 0
        self._rigid = _Rigid(huber_k=self.cfg.huber_k, point_sigma_max=self.cfg.point_sigma)
        self._graphs: dict[str, JointGraph] | None = None
        self._n_obs = 0.0
        self._graph_rows: list[int] = []
        self.first_estimate_frame = -1
        self.last_estimate: JointEstimate | None = None
        self.last_kind: str | None = None
        self._stats = {"rebuilds": 0}
        self._losing: set[str] = set()
        self._full_check = True
        self._seed_motion = np.inf
        self._n_updates = 0
        self._track_ids = np.zeros(0, int)
        self._last_build = 0
        self._pending_outliers = np.zeros(0, bool)

    # -- helpers ----------------------------------------------------------------------------------
    def _noise(self) -> GraphNoise:
        return GraphNoise(
            twist_sigma=self.cfg.twist_sigma,
            theta_sigma=np.deg2rad(self.cfg.theta_prior_sigma_deg),
            huber_k=None,  # robustness is inside the summaries (Huber point weights, outlier tracks)
        )

    def _count_obs(self, W: np.ndarray) -> None:
        self._n_obs += 3.0 * float((W > 0).sum())

    # -- the online API ---------------------------------------------------------------------------
    def update(self, tracks: WorldTracks, frame: int) -> JointEstimate | None:
        """Add the rows (and columns) that are new since the last call; the live estimate, or None
        until the part has moved enough. A numerical breakdown is logged, never raised: the graphs
        are dropped and rebuilt from the stored summaries at the next update."""
        try:
            return self._update(tracks, frame)
        except (RuntimeError, np.linalg.LinAlgError, ValueError) as e:
            log.warning("segment %d: back-end update at frame %d failed (%s: %s); restarting the graphs",
                        self.segment_id, frame, type(e).__name__, e)
            self._graphs = None
            self._rows_done = max(self._rows_done, len(tracks.frames))
            return self.last_estimate

    def _update(self, tracks: WorldTracks, frame: int) -> JointEstimate | None:
        T, N = tracks.visible.shape
        if self._graphs is None and self._rigid.anchor_row >= 0 and len(self._rigid.rows) < MIN_FRAMES:
            # An anchor whose tracks leave too few well-posed rows is a dead end: rows are summarised
            # only on tracks with landmarks, and landmarks come from summarised rows. Nothing is in a
            # graph yet, so start over and choose the anchor again among all rows, with the tracks
            # the front-end has found dynamic since (a flap edge-on: 7 tracks on row 12, 49 by row 48).
            self._rigid = _Rigid(huber_k=self.cfg.huber_k, point_sigma_max=self.cfg.point_sigma)
            self._rows_done = self._cols_done = 0
        rig = self._rigid
        rig.grow(N)
        if len(self._pending_outliers) < N:
            self._pending_outliers = np.concatenate(
                [self._pending_outliers, np.zeros(N - len(self._pending_outliers), bool)])
        if N == 0 or T == 0:
            return None
        # Backward-tracked rows of columns that are new since the last call refine their landmarks.
        if N > self._cols_done and self._rows_done > 0:
            old_rows = list(range(self._rows_done))
            masks = _visible_masks(tracks, old_rows)
            masks[:, : self._cols_done] = False
            rig.add_backfill(old_rows, tracks.p_w[old_rows], masks)
        self._cols_done = N
        self._track_ids = np.asarray(tracks.track_ids)
        new_rows = list(range(self._rows_done, T))
        if rig.anchor_row < 0:
            # Nothing is in a graph yet: the front-end may only now call tracks dynamic that were
            # tracked from the segment start, so look for the anchor from row 0, not from the new rows.
            new_rows = list(range(T))
            masks = _visible_masks(tracks, new_rows)
            a = _anchor_row(tracks.p_w, masks, MIN_ANCHOR_TRACKS, share=0.5)
            if a is None:
                self._rows_done = T
                return None
            rig.set_anchor(a, tracks.p_w[a], masks[a])
            new_rows = [r for r in new_rows if r >= a]
        self._rows_done = T
        if not new_rows:
            return self.last_estimate
        masks = _visible_masks(tracks, new_rows)
        rows_ok, _, _ = rig.summarise(new_rows, tracks.p_w[new_rows], masks)
        rig.refine_landmarks()
        if self._graphs is None:
            self._try_start(frame)
        elif rows_ok:
            self._extend(rows_ok)
            moved = max(rig.motion[r] for r in rows_ok)
            if moved >= RESEED_FACTOR * self._seed_motion:
                self._seed_motion = moved
                self._rebuild(tracks, reseed=True)
            newly = rig.flag_outliers()
            if newly.any():
                self._pending_outliers |= newly
            # Re-summarising every frame costs O(M): do it only when the outliers found since the
            # last build carry a noticeable share of the information already in the graphs, and
            # at most every REBUILD_EVERY updates (Huber weights already damp them meanwhile).
            if self._pending_outliers.any() and self._n_updates - self._last_build >= REBUILD_EVERY:
                share = self._weight_share(self._pending_outliers)
                if share >= REBUILD_SHARE:
                    self._rebuild(tracks)
        if self._graphs is None:
            return None
        est = self._estimate(frame, T)
        if self.first_estimate_frame < 0:
            self.first_estimate_frame = int(frame)
        self.last_estimate = est
        return est

    def _try_start(self, frame: int) -> None:
        rig = self._rigid
        if len(rig.rows) < MIN_FRAMES:
            return
        rig.sigma = rig.estimate_sigma()
        moved = max(rig.motion.values())
        if moved < _motion_threshold(rig.sigma, self._num_inliers()):
            rig.sigma = float("nan")  # keep estimating σ until the graph starts
            return
        rig.flag_outliers()
        self._build(init=None)
        self._seed_motion = moved

    def _build(self, init: dict | None) -> None:
        """(Re)create both graphs from all stored summaries, batch-solved, iSAM2 seeded with the result."""
        rig = self._rigid
        rows = list(rig.rows)
        Z = np.array([rig.Z[r] for r in rows])
        W = rig.weights(rows)
        W[:, rig.outlier] = 0.0
        Lam = point_information(rig.P, W, rig.sigma)
        a = rows.index(rig.anchor_row) if rig.anchor_row in rows else 0
        self._graphs = {}
        for kind in (REVOLUTE, PRISMATIC):
            warm = init is not None and init.get(kind) is not None
            if warm:
                p = init[kind]
                J0, B0 = (p.L if kind == REVOLUTE else p.d), p.B
                th0 = np.interp(rows, p.frames, p.thetas)
            else:
                J0, B0, th0 = closed_form(kind, Z, a, np.zeros(3))
            g = JointGraph(kind, J0, B0, anchor_frame=rows[a], noise=self._noise())
            g.add(rows, Z, Lam, th0)
            # From the closed form: LM to convergence; warm (a rebuild): iSAM2's own GN step suffices.
            if not warm:
                g.start(max_iterations=20)
            else:
                g.update()
            self._graphs[kind] = g
        self._graph_rows = rows
        self._last_build = self._n_updates
        self._pending_outliers = np.zeros(len(rig.P), bool)
        self._n_obs = 0.0
        self._count_obs(W)

    def _weight_share(self, cols: np.ndarray) -> float:
        W = self._rigid.weights(self._graph_rows)
        tot = W.sum()
        return float(W[:, cols[: W.shape[1]]].sum() / tot) if tot > 0 else 0.0

    def _rebuild(self, tracks: WorldTracks, reseed: bool = False) -> None:
        """Re-summarise every row with the refined landmarks and without the outlier tracks, and
        rebuild both graphs warm-started. reseed: also try each model's closed form on the new
        summaries and keep whichever of it and the current estimate fits better — a model started
        on a few millimetres of motion (the revolute one, typically) can sit in a poor basin with
        its twist prior centred there; re-seeding recentres it as the motion grows."""
        rig = self._rigid
        init = {k: g.params() for k, g in self._graphs.items()}
        rows = list(rig.rows)
        masks = _visible_masks(tracks, rows) & ~rig.outlier[None] & np.isfinite(rig.P[:, 0])[None]
        keep = masks.sum(1) >= MIN_TRACKS
        rows = [r for r, k in zip(rows, keep, strict=True) if k]
        Z, W, _, _ = robust_summaries(rig.P, tracks.p_w[rows] - rig.c, masks[keep], rig.huber_k, rig.sigma)
        good = well_posed(rig.P, W)
        rows, Z, W = [r for r, g in zip(rows, good, strict=True) if g], Z[good], W[good]
        if len(rows) < MIN_FRAMES:  # nothing well posed to rebuild from: keep the graphs as they are
            return
        rig.rows = rows
        rig.Z = dict(zip(rows, Z, strict=True))
        rig.Wsum = dict(zip(rows, W, strict=True))
        if rig.anchor_row not in rows:
            rig.anchor_row = rows[0]
        if reseed:
            a = rows.index(rig.anchor_row)
            Lam = point_information(rig.P, W * ~rig.outlier[None], rig.sigma)
            for kind, p in list(init.items()):
                warm = JointParams(kind, p.L, p.d, p.B, np.array(rows), np.interp(rows, p.frames, p.thetas))
                J0, B0, th0 = closed_form(kind, Z, a, np.zeros(3))
                cold = JointParams(kind, J0 if kind == REVOLUTE else None, None if kind == REVOLUTE else J0,
                                   B0, np.array(rows), th0)
                if chi2(cold, Z, Lam) < chi2(warm, Z, Lam):
                    init[kind] = None  # _build: closed form + LM
            self._stats["reseeds"] = self._stats.get("reseeds", 0) + 1
        self._build(init)
        self._stats["rebuilds"] += 1

    def _extend(self, rows: list[int]) -> None:
        rig = self._rigid
        Z = np.array([rig.Z[r] for r in rows])
        W = rig.weights(rows)
        W[:, rig.outlier] = 0.0
        Lam = point_information(rig.P, W, rig.sigma)
        self._n_updates += 1
        self._full_check = self._n_updates % HOLD_EVERY == 0 or not self._losing
        for kind, g in self._graphs.items():
            g.add(rows, Z, Lam, _theta_guess(kind, g.params(), Z))
            # A model losing the selection by far is not worth an iSAM2 step per chunk: its chunks
            # are staged and solved together every HOLD_EVERY-th update, when the selection is
            # re-checked (so it can still win if the evidence turns).
            if kind not in self._losing or self._full_check:
                g.update()
        self._graph_rows.extend(rows)
        self._count_obs(W)

    def _fits(self) -> dict[str, ModelFit]:
        rows = self._graph_rows
        fits = {}
        for kind, g in self._graphs.items():
            p = g.params()
            e = residuals(p, g.Z, g.Zinv)
            fits[kind] = ModelFit(kind, p, robust_chi2(e, g.Lam, None), num_params(kind, len(rows)), g)
        return fits

    def _estimate(self, frame: int, T: int) -> JointEstimate:
        if self._full_check or self.last_kind is None:
            fits = self._fits()
            kind = select(fits, self._n_obs, np.radians(self.cfg.min_revolute_swing_deg),
                          self.cfg.max_revolute_radius, np.zeros(3), self.cfg.swing_prior_radius)
            bic = {k: f.bic(self._n_obs) for k, f in fits.items()}
            self._losing = {k for k in bic if bic[k] - bic[kind] > HOLD_MARGIN}
            self.last_kind = kind
        kind = self.last_kind
        g = self._graphs[kind]
        p = g.params(with_covariance=True)
        fit = ModelFit(kind, p, float("nan"), num_params(kind, len(self._graph_rows)), g)
        th = np.interp(np.arange(T), p.frames, p.thetas)
        return to_estimate(fit, np.zeros(3), offset=self._rigid.c, frame=frame,
                           num_tracks=int(self._num_inliers()), thetas=th)

    def _num_inliers(self) -> int:
        rig = self._rigid
        return int((np.isfinite(rig.P[:, 0]) & ~rig.outlier).sum())

    # -- segment close ----------------------------------------------------------------------------
    def finalize(self, tracks: WorldTracks) -> ArticulationResult:
        frames = np.asarray(tracks.frames)
        seg = (int(frames[0]), int(frames[-1])) if len(frames) else (-1, -1)
        res = ArticulationResult(id=self.segment_id, segment=seg, joint=None,
                                 first_estimate_frame=self.first_estimate_frame)
        try:
            joint, n_tracks, failure, reason = _refine(tracks, self.cfg, self._online_init())
            if joint is None and failure is Failure.TOO_FEW_FRAMES:
                # The earliest usable anchor can see only a few of the tracks (6 of 59 on a door seen
                # through Open3D poses): its landmarks then leave no later frame well posed. Retry with
                # an anchor that sees at least half of the most, as the online pass chooses it.
                joint, n_tracks, failure, reason = _refine(tracks, self.cfg, self._online_init(),
                                                           anchor_share=0.5)
        except (np.linalg.LinAlgError, RuntimeError, ValueError) as e:  # numerical breakdown
            log.warning("segment %d: final refinement failed: %s", self.segment_id, e)
            joint, n_tracks, failure, reason = None, 0, Failure.NUMERICAL, f"numerical failure ({type(e).__name__})"
        res.num_tracks = n_tracks
        if joint is None:
            res.status, res.failure = f"failed: {reason}", failure
            return res
        joint.frame = int(frames[-1])
        res.joint = joint
        return res

    def _online_init(self):
        """The online solution as warm start for the final refinement (graph frame A, anchor c)."""
        if self._graphs is None:
            return None
        return {"c": self._rigid.c.copy(), "params": {k: g.params() for k, g in self._graphs.items()},
                "rows": list(self._graph_rows), "outlier_ids": self._outlier_ids()}

    def _outlier_ids(self) -> np.ndarray:
        ids = self._track_ids
        out = self._rigid.outlier[: len(ids)]
        return ids[out] if len(ids) else np.zeros(0, int)


def _refine(tracks: WorldTracks, cfg: GraphConfig, online, anchor_share: float = 0.0):
    """Batch refinement of a whole segment. Returns (JointEstimate | None, num_tracks, Failure | None,
    reason)
    The anchor is the first row with enough well-spread tracks and at least `anchor_share` × the most
    any row has."""
    T, N = tracks.visible.shape if np.ndim(tracks.visible) == 2 else (0, 0)
    dyn = np.asarray(tracks.dynamic, dtype=bool) if N else np.zeros(0, bool)
    if T == 0 or N == 0 or dyn.sum() < MIN_TRACKS:
        return (None, int(dyn.sum()), Failure.TOO_FEW_TRACKS,
                f"too few tracks ({int(dyn.sum())} dynamic, need {MIN_TRACKS})")
    rows = list(range(T))
    masks = _visible_masks(tracks, rows)
    if not masks.any():
        return None, int(dyn.sum()), Failure.NO_DEPTH, "no depth (no visible 3-D point on a dynamic track)"
    counts = masks.sum(1)
    if counts.max() < MIN_TRACKS:
        return (None, int(dyn.sum()), Failure.TOO_FEW_TRACKS,
                f"too few tracks (at most {int(counts.max())} visible in one frame)")
    rig = _Rigid(huber_k=cfg.huber_k, point_sigma_max=cfg.point_sigma)
    rig.grow(N)
    if online is not None and len(online.get("outlier_ids", ())):
        # Tracks the online pass already found inconsistent stay out (matched by track id).
        rig.outlier |= np.isin(np.asarray(tracks.track_ids), online["outlier_ids"])
    usable = masks & ~rig.outlier[None]
    if usable.sum(1).max() < MIN_TRACKS:
        return None, int(dyn.sum()), Failure.TOO_FEW_TRACKS, "too few tracks besides the online pass's outliers"
    a = _anchor_row(tracks.p_w, usable, min(MIN_ANCHOR_TRACKS, int(usable.sum(1).max())), share=anchor_share)
    rig.set_anchor(a, tracks.p_w[a], masks[a] & ~rig.outlier)
    rig.summarise(rows[a:], tracks.p_w[a:], masks[a:])
    # First outlier pass against the anchor landmarks, before averaging lets a wrong track's landmark
    # drift to where it fits best (a static point on a slightly opened door hides that way).
    rig.sigma = rig.estimate_sigma()
    rig.flag_outliers()
    # Rigid bundle adjustment by alternation: landmarks ← their mean in A under the current poses;
    # poses ← robust Kabsch on the landmarks; tracks that fit no rigid motion are dropped.
    p_a = tracks.p_w - rig.c
    for it in range(4):
        if len(rig.rows) < MIN_FRAMES:  # no well-posed rows left to alternate on
            break
        rig.sigma = rig.estimate_sigma()
        sel = rig.rows
        Zs = np.array([rig.Z[r] for r in sel])
        m = masks[sel] & ~rig.outlier[None]
        Zi = np.linalg.inv(Zs)
        q = np.einsum("kij,knj->kni", Zi[:, :3, :3], np.nan_to_num(p_a[sel])) + Zi[:, None, :3, 3]
        w = rig.weights(sel) * m
        wsum = w.sum(0)
        ok = wsum > 0
        Pbar = np.full((N, 3), np.nan)
        Pbar[ok] = np.einsum("kn,kni->ni", w[:, ok], q[:, ok]) / wsum[ok, None]
        g = ok & np.isfinite(rig.P0[:, 0])
        if g.sum() >= 3:
            R, t = _kabsch_batch(Pbar[g], rig.P0[g][None], np.ones((1, int(g.sum()))))
            Pbar[ok] = Pbar[ok] @ R[0].T + t[0]
        rig.P = Pbar
        m = masks & np.isfinite(rig.P[:, 0])[None] & ~rig.outlier[None]
        keep = [r for r in range(T) if m[r].sum() >= MIN_TRACKS]
        if not keep:
            break
        Z, W, r, s_frame = robust_summaries(rig.P, p_a[keep], m[keep], cfg.huber_k, rig.sigma)
        good = well_posed(rig.P, W)
        rig.rows = [k for k, g in zip(keep, good, strict=True) if g]
        rig.Z = dict(zip(rig.rows, Z[good], strict=True))
        rig.Wsum = dict(zip(rig.rows, W[good], strict=True))
        rig._sig_samples = list(s_frame)
        res2 = np.nansum(np.where(m[keep], r, np.nan) ** 2, axis=0)
        nobs = m[keep].sum(0)
        rig.res2, rig.nres = res2, nobs.astype(float)
        if it < 3:
            rig.flag_outliers()
    sel = rig.rows
    if len(sel) < MIN_FRAMES:
        return (None, int(dyn.sum()), Failure.TOO_FEW_FRAMES,
                f"too few frames with ≥ {MIN_TRACKS} well-spread tracks ({len(sel)})")
    Z = np.array([rig.Z[r] for r in sel])
    W = rig.weights(sel)
    W[:, rig.outlier] = 0.0
    n_tracks = int(((W > 0).any(0)).sum())
    moved = float(_rms_motion(Z, rig.P, W).max())
    if moved < _motion_threshold(rig.sigma, n_tracks):
        return None, n_tracks, Failure.NO_MOTION, f"no motion (part moved {moved * 1000:.1f} mm RMS)"
    Lam = point_information(rig.P, W, rig.sigma)
    a_idx = sel.index(rig.anchor_row) if rig.anchor_row in sel else 0
    noise = GraphNoise(twist_sigma=cfg.twist_sigma, theta_sigma=np.deg2rad(cfg.theta_prior_sigma_deg),
                       huber_k=FRAME_HUBER)
    fits = {}
    for kind in (REVOLUTE, PRISMATIC):
        # From the closed form on the whole segment, and warm from the online solution (a few LM steps
        # converge; 1e-5 relative change in χ² is far below what moves the axis by a hundredth of a
        # degree). Both: an online solution found on the first centimetres of a door's swing can sit in
        # a basin the whole swing no longer fits (measured: χ² 3.3e6 warm against 1.4e3 fresh, and the
        # door typed prismatic), while on short segments the warm start is the better of the two.
        fresh = fit_model(kind, np.array(sel), Z, Lam, a_idx, np.zeros(3), noise, max_iterations=20,
                          rel_tol=1e-5, with_covariance=False)
        fits[kind] = fresh
        if online is not None and kind in online["params"]:
            init = _shift_params(online["params"][kind], online["c"] - rig.c)
            warm = fit_model(kind, np.array(sel), Z, Lam, a_idx, np.zeros(3), noise, init=init,
                             max_iterations=10, rel_tol=1e-5, with_covariance=False)
            if warm.rho2 < fresh.rho2:
                fits[kind] = warm
    n_obs = 3.0 * float((W > 0).sum())
    kind = select(fits, n_obs, np.radians(cfg.min_revolute_swing_deg), cfg.max_revolute_radius, np.zeros(3),
                  cfg.swing_prior_radius)
    fits[kind].params = fits[kind].graph.params(with_covariance=True, batch=True)
    th = np.interp(np.arange(T), fits[kind].params.frames, fits[kind].params.thetas)
    est = to_estimate(fits[kind], np.zeros(3), offset=rig.c, num_tracks=n_tracks, thetas=th)
    return est, n_tracks, None, ""


def _shift_params(p: JointParams, dc: np.ndarray) -> JointParams:
    """Express a joint fitted in an anchor frame with origin c_old in one with origin c_new
    (dc = c_old − c_new): a pure translation of the frame, so B and L translate and d is unchanged."""
    Sh = np.eye(4)
    Sh[:3, 3] = dc
    L = Sh @ p.L if p.L is not None else None
    B = Sh @ p.B @ np.linalg.inv(Sh) if p.B is not None else None
    return JointParams(p.kind, L, p.d, B, p.frames, p.thetas)


# ----------------------------------------------------------------------------------------------------
# Per-object fusion
# ----------------------------------------------------------------------------------------------------


@dataclass
class FusedObject:
    object_id: int
    type: str
    axis: np.ndarray
    origin: np.ndarray
    weight: float
    members: list = field(default_factory=list)  # result ids


def _point_line(x, p, a) -> float:
    a = a / np.linalg.norm(a)
    return float(np.linalg.norm(np.cross(np.asarray(x) - p, a)))


class ObjectFusion:
    """Repeated interactions with one object → one object_id.

    A result joins an existing object of the same type whose axis is within `max_angle_deg` and whose
    axis line passes within `max_dist` (revolute) / `max_dist_prismatic` (prismatic, whose line is only
    defined by the part's points) of this result's; the object's axis is then the σ-weighted mean.
    """

    def __init__(self, max_angle_deg: float = 15.0, max_dist: float = 0.10, max_dist_prismatic: float = 0.30):
        self.max_angle = np.deg2rad(max_angle_deg)
        self.max_dist = max_dist
        self.max_dist_prismatic = max_dist_prismatic
        self.objects: list[FusedObject] = []

    def add(self, result: ArticulationResult) -> int:
        j = result.joint
        if j is None or result.failure is not None:
            result.object_id = -1
            return -1
        s = j.axis_sigma_deg if np.isfinite(j.axis_sigma_deg) and j.axis_sigma_deg > 0 else 5.0
        w = 1.0 / s**2
        best, best_d = None, np.inf
        for o in self.objects:
            if o.type != j.type:
                continue
            ang = axis_angle_error(j.axis, o.axis)
            # Near the parts, not where two almost parallel lines cross far away: each origin's
            # distance to the other's line, averaged.
            d = 0.5 * (_point_line(j.origin, o.origin, o.axis) + _point_line(o.origin, j.origin, j.axis))
            lim = self.max_dist if j.type == REVOLUTE else self.max_dist_prismatic
            if ang <= self.max_angle and d <= lim and d < best_d:
                best, best_d = o, d
        if best is None:
            best = FusedObject(len(self.objects), j.type, j.axis.copy(), j.origin.copy(), 0.0)
            self.objects.append(best)
            best.weight = w
        else:
            a = j.axis if np.dot(j.axis, best.axis) >= 0 else -j.axis
            tot = best.weight + w
            ax = best.weight * best.axis + w * a
            best.axis = ax / np.linalg.norm(ax)
            # The new origin: project this result's origin onto the fused line's neighbourhood.
            best.origin = (best.weight * best.origin + w * j.origin) / tot
            best.weight = tot
        best.members.append(result.id)
        result.object_id = best.object_id
        return best.object_id


__all__ = ["ObjectFusion", "SegmentEstimator", "PRISMATIC", "REVOLUTE"]
