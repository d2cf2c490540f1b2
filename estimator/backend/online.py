"""The online estimate of one open segment: per chunk, incremental iSAM2 on both joint types.

Per chunk, `SegmentEstimator.update` turns the new rows of the segment's world tracks into per-frame
pose summaries (estimator.backend.rigid), adds them to two iSAM2 graphs, one per joint type, and returns
the BIC-selected live estimate. `finalize` hands the closed segment to the batch refinement
(estimator.backend.refine), which starts afresh from the closed segment's tracks.
"""

from __future__ import annotations

import logging

import numpy as np

from estimator.backend.refine import refine_segment
from estimator.backend.rigid import (
    ANCHOR_MARGIN,
    RigidPart,
    choose_anchor,
    motion_threshold,
    point_information,
    robust_summaries,
    visible_masks,
    well_posed,
)
from estimator.config import GraphConfig
from estimator.graph import GraphNoise, JointGraph, JointParams, chi2, residuals
from estimator.handcue import carried_by_hand, hand_joint_if_lost, joint_from_hand
from estimator.joint import ModelFit, closed_form, fit_model, num_params, robust_chi2, select, to_estimate
from estimator.types import PRISMATIC, REVOLUTE, ArticulationResult, Evidence, Failure, JointEstimate, WorldTracks

log = logging.getLogger(__name__)

# A model losing the selection by more than HOLD_MARGIN (BIC units) is not worth an iSAM2 step per
# chunk: it is solved every HOLD_EVERY-th update, when the selection is checked again.
HOLD_MARGIN = 50.0
HOLD_EVERY = 8
RESEED_FACTOR = 2.0  # re-seed both models each time the part's motion doubles (see `_rebuild`)
REBUILD_EVERY = 3  # re-summarising every row costs O(frames): at most every this many updates ...
REBUILD_SHARE = 0.03  # ... and once new outlier tracks carry this share of the graphs' point weight
# The part's tracks failed for lack of evidence, not because the part did not move: the hand may tell.
HAND_CUE_FAILURES = (Failure.TOO_FEW_TRACKS, Failure.NO_DEPTH, Failure.TOO_FEW_FRAMES)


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


class SegmentEstimator:
    """The online articulation estimate of one segment: call `update` every chunk, `finalize` at close."""

    def __init__(self, cfg: GraphConfig | None = None, segment_id: int = 0):
        self.cfg = cfg or GraphConfig()
        self.segment_id = int(segment_id)
        self._rows_done = 0
        self._cols_done = 0
        self._rigid = RigidPart.from_config(self.cfg)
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
        if self._graphs is None and self._rigid.anchor_row >= 0 and len(self._rigid.rows) < self.cfg.min_frames:
            # An anchor whose tracks leave too few well-posed rows is a dead end: rows are summarised
            # only on tracks with landmarks, and landmarks come from summarised rows. Nothing is in a
            # graph yet, so start over and choose the anchor again among all rows, with the tracks
            # the front-end has found dynamic since.
            self._rigid = RigidPart.from_config(self.cfg)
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
            masks = visible_masks(tracks, old_rows)
            masks[:, : self._cols_done] = False
            rig.add_backfill(old_rows, tracks.p_w[old_rows], masks)
        self._cols_done = N
        new_rows = list(range(self._rows_done, T))
        if rig.anchor_row < 0:
            # Nothing is in a graph yet: the front-end may only now call tracks dynamic that were
            # tracked from the segment start, so look for the anchor from row 0, not from the new rows.
            new_rows = list(range(T))
            masks = visible_masks(tracks, new_rows)
            a = choose_anchor(tracks.p_w, masks, self.cfg.min_tracks + ANCHOR_MARGIN)
            if a is None:
                self._rows_done = T
                return None
            rig.set_anchor(a, tracks.p_w[a], masks[a])
            new_rows = [r for r in new_rows if r >= a]
        self._rows_done = T
        if not new_rows:
            return self.last_estimate
        masks = visible_masks(tracks, new_rows)
        rows_ok = rig.summarise(new_rows, tracks.p_w[new_rows], masks)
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
            # Huber weights already damp the new outlier tracks; re-summarise without them only when
            # they matter (REBUILD_SHARE) and not more often than every REBUILD_EVERY updates.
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
        if len(rig.rows) < self.cfg.min_frames:
            return
        rig.sigma = rig.estimate_sigma()
        moved = max(rig.motion.values())
        if moved < motion_threshold(rig.sigma, self._num_inliers(), self.cfg.min_motion):
            rig.sigma = float("nan")  # keep estimating σ until the graph starts
            return
        rig.flag_outliers()
        self._build(init=None)
        self._seed_motion = moved

    def _build(self, init: dict | None) -> None:
        """(Re)create both graphs from all stored summaries, batch-solved, iSAM2 seeded with the result."""
        rig = self._rigid
        rows = list(rig.rows)
        Z, W = rig.stacked(rows)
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
            # From the closed form: LM to convergence (the same graph solved by the vectorised
            # batch_lm, not GTSAM's per-factor Python calls); warm (a rebuild): iSAM2's own GN step.
            if not warm:
                fit = fit_model(kind, np.asarray(rows), Z, Lam, a, np.zeros(3), self._noise(), max_iterations=20)
                g.start(seed=fit.params)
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
        min_tracks = self.cfg.min_tracks
        init = {k: g.params() for k, g in self._graphs.items()}
        rows = list(rig.rows)
        masks = visible_masks(tracks, rows) & ~rig.outlier[None] & np.isfinite(rig.P[:, 0])[None]
        keep = masks.sum(1) >= min_tracks
        rows = [r for r, k in zip(rows, keep, strict=True) if k]
        Z, W, _, _ = robust_summaries(rig.P, tracks.p_w[rows] - rig.c, masks[keep], rig.huber_k, rig.sigma)
        good = well_posed(rig.P, W, min_tracks)
        rows, Z, W = [r for r, g in zip(rows, good, strict=True) if g], Z[good], W[good]
        if len(rows) < self.cfg.min_frames:  # nothing well posed to rebuild from: keep the graphs as they are
            return
        rig.set_summaries(rows, Z, W)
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
        Z, W = rig.stacked(rows)
        Lam = point_information(rig.P, W, rig.sigma)
        self._n_updates += 1
        self._full_check = self._n_updates % HOLD_EVERY == 0 or not self._losing
        for kind, g in self._graphs.items():
            g.add(rows, Z, Lam, _theta_guess(kind, g.params(), Z))
            # A losing model's chunks are staged and solved together at the next full check, so it
            # can still win if the evidence turns.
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
            fits[kind] = ModelFit(kind, p, robust_chi2(e, g.Lam, None), num_params(kind, len(rows)))
        return fits

    def _estimate(self, frame: int, T: int) -> JointEstimate:
        if self._full_check or self.last_kind is None:
            fits = self._fits()
            kind = select(fits, self._n_obs, np.radians(self.cfg.min_revolute_swing_deg), centre=np.zeros(3),
                          swing_radius=self.cfg.swing_prior_radius, max_radius=self.cfg.max_revolute_radius)
            bic = {k: f.bic(self._n_obs) for k, f in fits.items()}
            self._losing = {k for k in bic if bic[k] - bic[kind] > HOLD_MARGIN}
            self.last_kind = kind
        kind = self.last_kind
        g = self._graphs[kind]
        p = g.params(with_covariance=True)
        fit = ModelFit(kind, p, float("nan"), num_params(kind, len(self._graph_rows)))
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
            joint, n_tracks, failure, reason = refine_segment(tracks, self.cfg)
        except (np.linalg.LinAlgError, RuntimeError, ValueError) as e:  # numerical breakdown
            log.warning("segment %d: final refinement failed: %s", self.segment_id, e)
            joint, n_tracks, failure, reason = None, 0, Failure.NUMERICAL, f"numerical failure ({type(e).__name__})"
        res.num_tracks = n_tracks
        evidence = Evidence.TRACKS
        if joint is None and failure in HAND_CUE_FAILURES and self.cfg.hand_cue and tracks.hand_w is not None:
            joint = joint_from_hand(tracks.hand_w, np.radians(self.cfg.min_revolute_swing_deg), plane=tracks.face)
            evidence = Evidence.HAND
            if joint is None:
                reason += "; the hand's trajectory traces no joint either"
        elif joint is not None and self.cfg.hand_cue and tracks.hand_w is not None:
            posed = np.flatnonzero(visible_masks(tracks, slice(None)).sum(1) >= self.cfg.min_tracks)
            hand = hand_joint_if_lost(joint, tracks.hand_w, posed, np.radians(self.cfg.min_revolute_swing_deg),
                                      plane=tracks.face)
            if hand is not None:
                log.info("segment %d: its tracks did not follow the hand; the hand's joint replaces theirs",
                         self.segment_id)
                joint, evidence = hand, Evidence.HAND
            else:
                joint = carried_by_hand(joint, tracks.hand_w, joint.posed)
        if joint is None:
            res.status, res.failure = f"failed: {reason}", failure
            return res
        joint.frame = int(frames[-1])
        res.joint, res.evidence = joint, evidence
        if evidence is Evidence.HAND:
            res.num_tracks = 0  # the joint used none of them
        return res
