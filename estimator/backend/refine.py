"""The batch refinement of a closed segment, from its final (filtered, smoothed) tracks.

A rigid bundle adjustment by alternation (landmarks ↔ per-frame poses, outlier tracks rejected), then
Levenberg–Marquardt on both joint models, each from two initialisations of its own (the closed form on
the whole segment, and the fit of its first half), and the type chosen by BIC (estimator.joint), a
small swing's by the grasping hand where it tells (estimator.handcue.followed_by_hand). The result is a
function of the tracks (and the hand's points that come with them) alone: the online pass's state (its
warm start, its outlier list) does not enter, so a warm start cannot lock in a type.
"""

from __future__ import annotations

import numpy as np

from estimator.backend.reprojection import pose_with_pixels
from estimator.backend.rigid import (
    ANCHOR_MARGIN,
    RigidPart,
    align_to_gauge,
    choose_anchor,
    motion_threshold,
    point_information,
    rms_motion,
    robust_summaries,
    to_anchor,
    visible_masks,
    well_posed,
)
from estimator.config import GraphConfig
from estimator.graph import GraphNoise
from estimator.handcue import followed_by_hand
from estimator.joint import fit_model, select, to_estimate
from estimator.types import PRISMATIC, REVOLUTE, Failure, JointEstimate, WorldTracks

# Huber kernel (whitened units) on the per-frame pose factors. A frame seen by a few tracks near the
# hand can be off by several times what its Λ says, and a revolute joint absorbs a tilted frame that a
# prismatic one cannot; a consistent frame's whitened 6-D residual has norm ≈ √6 ≈ 2.4, so 3 leaves
# those quadratic.
FRAME_HUBER = 3.0
PREFIX_SHARES = (0.5,)  # the early parts of a segment whose fits also start the final LM
ALTERNATIONS = 4  # landmark ↔ pose passes of the bundle adjustment; outliers are flagged in all but the last
# Frames in a row without a pose that split a segment. The part moved unseen for a second or more (a
# door swung through 90° in 18 frames, every track lost): the few tracks the tracker re-finds after it
# land elsewhere, and posing the frames after the gap on them tilts the whole fit. On the development
# segments the longest gap the part's poses bridged correctly was 11 frames.
MAX_GAP = 15


def refine_segment(
    tracks: WorldTracks, cfg: GraphConfig
) -> tuple[JointEstimate | None, int, Failure | None, str]:
    """Batch refinement of a whole segment: (joint or None, num_tracks, failure or None, reason).
    The anchor is chosen as online (`choose_anchor`)."""
    T, N = tracks.visible.shape if np.ndim(tracks.visible) == 2 else (0, 0)
    dyn = np.asarray(tracks.dynamic, dtype=bool) if N else np.zeros(0, bool)
    min_tracks = cfg.min_tracks
    if T == 0 or N == 0 or dyn.sum() < min_tracks:
        return (None, int(dyn.sum()), Failure.TOO_FEW_TRACKS,
                f"too few tracks ({int(dyn.sum())} dynamic, need {min_tracks})")
    rows = list(range(T))
    masks = visible_masks(tracks, rows)
    if not masks.any():
        return None, int(dyn.sum()), Failure.NO_DEPTH, "no depth (no visible 3-D point on a dynamic track)"
    counts = masks.sum(1)
    if counts.max() < min_tracks:
        return (None, int(dyn.sum()), Failure.TOO_FEW_TRACKS,
                f"too few tracks (at most {int(counts.max())} visible in one frame)")
    rig = RigidPart.from_config(cfg)
    rig.gated = False  # the result users get: every row starts from its consensus
    rig.grow(N)
    usable = masks
    a = choose_anchor(tracks.p_w, usable, min(min_tracks + ANCHOR_MARGIN, int(usable.sum(1).max())))
    rig.set_anchor(a, tracks.p_w[a], masks[a] & ~rig.outlier)
    rig.summarise(rows[a:], tracks.p_w[a:], masks[a:])
    # First outlier pass against the anchor landmarks, before averaging lets a wrong track's landmark
    # drift to where it fits best (a static point on a slightly opened door hides that way).
    rig.sigma = rig.estimate_sigma()
    rig.flag_outliers()
    _bundle_adjust(rig, tracks.p_w - rig.c, masks, cfg)
    pixel_info = pose_with_pixels(rig, tracks, masks, min_tracks)
    sel = rig.rows
    part = _posed_stretch(sel, rig.anchor_row, cfg.min_frames)
    if part is not None:
        lo, hi = part
        joint, n_tracks, failure, reason = refine_segment(_rows(tracks, lo, hi), cfg)
        if joint is not None:
            joint.thetas = np.interp(np.arange(T), np.arange(lo, hi + 1), joint.thetas)
            joint.posed = joint.posed + lo
            return joint, n_tracks, failure, reason
    if len(sel) < cfg.min_frames:
        return (None, int(dyn.sum()), Failure.TOO_FEW_FRAMES,
                f"too few frames with ≥ {min_tracks} well-spread tracks ({len(sel)})")
    Z, W = rig.stacked(sel)
    n_tracks = int(((W > 0).any(0)).sum())
    moved = float(rms_motion(Z, rig.P, W).max())
    if moved < motion_threshold(rig.sigma, n_tracks, cfg.min_motion):
        return None, n_tracks, Failure.NO_MOTION, f"no motion (part moved {moved * 1000:.1f} mm RMS)"
    Lam = point_information(rig.P, W, rig.sigma)
    for k, r in enumerate(sel):
        Lam[k] += pixel_info.get(r, 0.0)
    a_idx = sel.index(rig.anchor_row) if rig.anchor_row in sel else 0
    noise = GraphNoise(twist_sigma=cfg.twist_sigma, theta_sigma=np.deg2rad(cfg.theta_prior_sigma_deg),
                       huber_k=FRAME_HUBER)
    fits = {}
    frames = np.array(sel)
    prefixes = sorted({max(cfg.min_frames, int(share * len(sel))) for share in PREFIX_SHARES})
    for kind in (REVOLUTE, PRISMATIC):
        # From the closed form on the whole segment, and from the fits of its first part(s) (1e-5
        # relative change in χ² is far below what moves the axis by a hundredth of a degree). Both: the
        # closed form of a door's whole swing can start LM in a basin of its own, while an early part's
        # fit, as the online pass saw it, is the better start on short segments.
        fits[kind] = fit_model(kind, frames, Z, Lam, a_idx, np.zeros(3), noise, max_iterations=20,
                               rel_tol=1e-5)
        for n in prefixes:
            if not a_idx < n < len(sel):
                continue
            early = fit_model(kind, frames[:n], Z[:n], Lam[:n], a_idx, np.zeros(3), noise,
                              max_iterations=10, rel_tol=1e-5)
            warm = fit_model(kind, frames, Z, Lam, a_idx, np.zeros(3), noise, init=early.params,
                             max_iterations=10, rel_tol=1e-5)
            if warm.rho2 < fits[kind].rho2:
                fits[kind] = warm
    n_obs = 3.0 * float((W > 0).sum())
    estimates = {}
    for kind, fit in fits.items():
        th = np.interp(np.arange(T), fit.params.frames, fit.params.thetas)
        estimates[kind] = to_estimate(fit, np.zeros(3), offset=rig.c, num_tracks=n_tracks, thetas=th)
        estimates[kind].posed = np.asarray(fit.params.frames, dtype=int)
    hand = followed_by_hand(estimates, tracks.hand_w) if cfg.hand_cue and tracks.hand_w is not None else None
    kind = select(fits, n_obs, np.radians(cfg.min_revolute_swing_deg), centre=np.zeros(3),
                  swing_radius=cfg.swing_prior_radius, max_radius=cfg.max_revolute_radius, hand=hand)
    return estimates[kind], n_tracks, None, ""


def _posed_stretch(rows: list[int], anchor: int, min_frames: int) -> tuple[int, int] | None:
    """Where gaps of more than MAX_GAP rows split the posed `rows`: the stretch (first, last row) to
    refine alone — the anchor's if it holds `min_frames` posed rows, else the one with the most. None
    when nothing splits them."""
    if len(rows) < 2:
        return None
    cuts = np.flatnonzero(np.diff(rows) > MAX_GAP + 1)
    if not len(cuts):
        return None
    parts = np.split(np.asarray(rows), cuts + 1)
    own = [p for p in parts if p[0] <= anchor <= p[-1] and len(p) >= min_frames]
    best = own[0] if own else max(parts, key=len)
    return int(best[0]), int(best[-1])


def _rows(tracks: WorldTracks, lo: int, hi: int) -> WorldTracks:
    """The segment's tracks on rows lo..hi only."""
    sl = slice(lo, hi + 1)
    def rows(x):
        return None if x is None else x[sl]

    return WorldTracks(tracks.segment_id, tracks.frames[sl], tracks.p_w[sl], tracks.visible[sl], tracks.track_ids,
                       tracks.dynamic, rows(tracks.hand_w), tracks.face, rows(tracks.uv), rows(tracks.T_wc), tracks.K)


def _bundle_adjust(rig: RigidPart, p_a: np.ndarray, masks: np.ndarray, cfg: GraphConfig) -> None:
    """Rigid bundle adjustment by alternation on all rows (p_a (T,N,3) in A, masks (T,N)): landmarks ←
    their weighted mean in A under the current poses, kept in the anchor's gauge; poses ← robust Kabsch
    on the landmarks, the per-track residual statistics and σ's samples afresh; tracks that fit no
    rigid motion are dropped. Leaves `rig.rows` the well-posed rows of the last pass."""
    T, N = masks.shape
    for it in range(ALTERNATIONS):
        if len(rig.rows) < cfg.min_frames:  # no well-posed rows left to alternate on
            break
        rig.sigma = rig.estimate_sigma()
        sel = rig.rows
        Zs = np.array([rig.Z[r] for r in sel])
        m = masks[sel] & ~rig.outlier[None]
        q = to_anchor(Zs, p_a[sel])
        w = rig.weights(sel) * m
        wsum = w.sum(0)
        ok = wsum > 0
        Pbar = np.full((N, 3), np.nan)
        Pbar[ok] = np.einsum("kn,kni->ni", w[:, ok], q[:, ok]) / wsum[ok, None]
        align_to_gauge(Pbar, ok, rig.P0, rig.outlier)  # ok has no outlier track: w is 0 there
        rig.P = Pbar
        m = masks & np.isfinite(rig.P[:, 0])[None] & ~rig.outlier[None]
        keep = [r for r in range(T) if m[r].sum() >= cfg.min_tracks]
        if not keep:
            break
        Z, W, r, s_frame = robust_summaries(rig.P, p_a[keep], m[keep], cfg.huber_k, rig.sigma, gated=False)
        good = well_posed(rig.P, W, cfg.min_tracks)
        rig.set_summaries([k for k, g in zip(keep, good, strict=True) if g], Z[good], W[good])
        rig.sig_samples = list(s_frame)
        rig.res2 = np.nansum(np.where(m[keep], r, np.nan) ** 2, axis=0)
        rig.nres = m[keep].sum(0).astype(float)
        if it < ALTERNATIONS - 1:
            rig.flag_outliers()
