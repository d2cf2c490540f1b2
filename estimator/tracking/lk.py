"""Pyramidal Lucas–Kanade point tracking in CoTracker-style online chunks (`tracking.backend=lk`).

LK is causal and frame-to-frame, so each fed frame is tracked at once (flat per-frame cost, positions
for the viewer without a chunk of latency); the chunk structure is kept for the consumers: every `step`
frames a chunk completes, the late queries collected since the last chunk are tracked backwards to the
segment start together (one pass over the frame buffer per chunk, not per keyframe), and the last
`window` frames are returned — the same shape of update CoTracker3's online mode gives.

`LKTracker` is put together from three modules: `lk_step` (one step a → b: the motion prediction, LK
and the visibility checks), `lk_recovery` (points a step lost, looked for again from their last
sighting) and this one (the segment's buffers, queries, chunks and backward tracking, and the
re-alignment against each track's query patch).

Chained frame-to-frame steps accumulate their errors, so every `anchor_every` frames each track is
also re-aligned with the patch it was queried on, under an affine warp (`anchor.AffineAnchors`,
`anchor_radius` > 0, its pixels sampled every `anchor_sample` px), starting from where the chain put
it: its error stays that of one alignment instead of growing with its age. With an exposure
(`blur_exposure` > 0, the fraction of the frame interval the shutter is open, or `estimate_exposure`:
found online by `exposure.ExposureEstimate`) the two are compared at equal motion blur (each frame's
blur: the camera's image motion over the last frame interval, from `motion_prior` or else the tracks'
median step, times the exposure), and the points a step loses are looked for again by that
re-alignment (`_correct`) — only then: without the blur compared, looking again did more harm than good.

docs/tracking.md is the user's account of these options and what they cost.
"""

from __future__ import annotations

import cv2
import numpy as np

from estimator.tracking.anchor import AffineAnchors
from estimator.tracking.base import MotionPrior, TrackWindow
from estimator.tracking.exposure import ExposureEstimate
from estimator.tracking.lk_recovery import Recovery
from estimator.tracking.lk_step import FrameStep, normalize_contrast

RESCUE_NCC = 0.8  # the correlation with its query patch a point the step lost needs to be found again
MAX_BLUR = 20.0  # px: motion-blur kernels are clipped to this length


class LKTracker(FrameStep, Recovery):
    """The `PointTracker` on pyramidal LK (see the module docstring); one segment at a time."""

    name = "lk"

    def __init__(
        self,
        window: int = 16,
        step: int = 8,
        backward: bool = True,
        win_size: int = 21,
        max_level: int = 3,
        fb_thresh: float = 1.0,
        min_ncc: float = 0.5,
        motion_tol: float = 2.0,
        max_gap: int = 16,
        recover_radius: float = 4.0,
        recover_ncc: float = 0.85,
        recover_every: int = 1,
        iters: int = 30,
        normalize_sigma: float = 0.0,
        anchor_radius: int = 0,
        anchor_every: int = 2,
        anchor_sample: int = 1,
        blur_exposure: float = 0.0,
        estimate_exposure: bool = False,
        motion_prior: MotionPrior | None = None,
    ):
        self.window, self.step, self.backward = int(window), int(step), bool(backward)
        self.win = (int(win_size), int(win_size))
        self.max_level = int(max_level)
        self.fb_thresh = float(fb_thresh)
        self.min_ncc = float(min_ncc)
        self.motion_tol = float(motion_tol)
        self.max_gap, self.recover_radius = int(max_gap), float(recover_radius)
        self.recover_ncc = float(recover_ncc)
        # A point unseen since frame g is looked for in frame t when t − g ≤ recover_every, then when
        # t − g is a multiple of it (1: every frame): few points come back late, and each look is a
        # template match.
        self.recover_every = max(1, int(recover_every))
        # `MotionPrior`: the front-end gives it (`set_motion_prior`) from poses and depth, so fast
        # camera motion starts LK near the answer.
        self.motion_prior: MotionPrior | None = motion_prior
        self.normalize_sigma = float(normalize_sigma)
        # Drift correction against each track's query patch (`AffineAnchors`); 0: chained LK alone.
        # The exposure in use (0: the blur is not compared): the one given, else the estimate once
        # there is one. The estimate is the camera's, so it outlives the segment it was found in.
        self.exposure = float(blur_exposure) if anchor_radius > 0 else 0.0
        self.exposure_estimate = ExposureEstimate() if anchor_radius > 0 and estimate_exposure else None
        blur = bool(self.exposure > 0 or self.exposure_estimate is not None)
        self.anchors = (AffineAnchors(radius=int(anchor_radius), max_blur=MAX_BLUR if blur else 0.0,
                                      sample_step=int(anchor_sample))
                        if anchor_radius > 0 else None)
        self.anchor_every = max(1, int(anchor_every))
        self.criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, int(iters), 0.01)
        self.start()

    def set_motion_prior(self, prior: MotionPrior | None) -> None:
        self.motion_prior = prior

    # -- state -----------------------------------------------------------------------------------
    def start(self) -> None:
        self._frames: list[int] = []
        # The segment's frame buffer. (OpenCV 5's Python binding takes images, not prebuilt pyramids.)
        self._img: list[np.ndarray] = []
        self._lk: list[np.ndarray] = []  # what LK aligns: the frames contrast-normalised (or themselves)
        self._occ: list[np.ndarray | None] = []
        self._motion: list[np.ndarray] = []  # per frame: its image motion (du, dv) px, when blur may be compared
        self._uv = np.full((0, 0, 2), np.nan, dtype=np.float32)
        self._vis = np.zeros((0, 0), dtype=bool)
        self._T = 0
        self._N = 0
        self._alive = np.zeros(0, dtype=bool)
        self._last = np.zeros(0, dtype=int)  # per track: last local frame it was seen in
        self._query_local: list[int] = []  # per track: the local frame it was queried on
        self._pending: list[tuple[int, np.ndarray]] = []  # (local frame, ids) awaiting backward tracking
        self._since_chunk = 0
        self._shape: tuple[int, int] | None = None
        self._last_prior = None  # ((frame a, frame b), ids, uv at a, prediction at b) of the last a → b guess
        if self.anchors is not None:
            self.anchors.clear()

    def _grow(self, T: int, N: int) -> None:
        nN = super()._grow(T, N)
        if nN is None:
            return
        alive = np.zeros(nN, dtype=bool)
        alive[: len(self._alive)] = self._alive
        self._alive = alive
        last = np.full(nN, -1, dtype=int)
        last[: len(self._last)] = self._last
        self._last = last

    # -- protocol ---------------------------------------------------------------------------------
    def feed(self, frame_index: int, gray: np.ndarray,
             occluder: np.ndarray | None = None) -> TrackWindow | None:
        if self._shape is None:
            self._shape = gray.shape[:2]
        elif gray.shape[:2] != self._shape:
            raise ValueError(f"frame {frame_index}: size {gray.shape[:2]} differs from the segment's "
                             f"{self._shape}")
        self._frames.append(int(frame_index))
        self._img.append(np.ascontiguousarray(gray, dtype=np.uint8))
        self._lk.append(normalize_contrast(self._img[-1], self.normalize_sigma) if self.normalize_sigma > 0
                        else self._img[-1])
        self._occ.append(None if occluder is None else np.asarray(occluder, dtype=bool))
        t = self._T
        self._grow(t + 1, self._N)
        self._T = t + 1
        if t == 0 and self._with_motion:
            self._motion.append(np.zeros(2))  # no frame before: taken as sharp
        if t > 0:
            alive = np.flatnonzero(self._alive[: self._N])
            last = self._last[alive]
            ids = alive[last == t - 1]
            guess = None
            if len(ids):
                guess = self._guess(t - 1, t, ids, t - 2)
                p1, ok = self._track(t - 1, t, self._uv[t - 1, ids], guess)
                self._accept(t, ids[ok], p1[ok])
            if self._with_motion:
                self._motion.append(self._camera_step(t, ids))
            if self.exposure_estimate is not None and len(ids):
                self._estimate_exposure(t, ids[ok])
            lost, pred = np.zeros(0, int), np.zeros((0, 2), np.float32)
            if self.exposure and len(ids):  # looked for again at equal blur only
                lost = ids[~ok]
                pred = self._uv[t - 1, lost] + (0.0 if guess is None else guess[~ok])
            self._recover(t, np.flatnonzero(self._alive[: self._N] & (self._last[: self._N] < t)))
            if self.anchors is not None:
                # Tracked and recovered points are corrected, and the points the step lost looked for,
                # together; a recovered point's gap keeps its interpolation from before.
                seen = np.flatnonzero(self._vis[t, : self._N])
                self._uv[t, seen], uv, found = self._correct(t, seen, self._uv[t, seen], lost, pred)
                self._accept(t, lost[found], uv[found])
        self._since_chunk += 1
        if self._since_chunk >= self.step:
            return self._complete_chunk()
        return None

    def add_queries(self, frame_index: int, points: np.ndarray) -> np.ndarray:
        if len(points) == 0:
            return np.zeros(0, dtype=int)
        f, ids, pts = self._append_queries(frame_index, points)
        if self.anchors is not None:
            self.anchors.add(ids, self._lk[f], pts, self._motion[f] if self._with_motion else None)
        self._alive[ids] = True
        self._last[ids] = f
        # A query on an earlier frame catches up to the latest one now.
        cur = ids
        for b in range(f + 1, self._T):
            p1, ok = self._track(b - 1, b, self._uv[b - 1, cur], self._guess(b - 1, b, cur, b - 2))
            self._uv[b, cur[ok]] = self._correct(b, cur[ok], p1[ok])[0]
            self._vis[b, cur[ok]] = True
            self._last[cur[ok]] = b
            self._alive[cur[~ok]] = False
            cur = cur[ok]
            if len(cur) == 0:
                break
        if self.backward and f > 0:
            self._pending.append((f, ids))
        return ids

    def flush(self) -> TrackWindow | None:
        if self._since_chunk == 0 and not self._pending:
            return None
        return self._complete_chunk()

    def latest(self) -> tuple[int, np.ndarray, np.ndarray] | None:
        if self._T == 0:
            return None
        t = self._T - 1
        return self._frames[t], self._uv[t, : self._N], self._vis[t, : self._N]

    # -- chunks and backward tracking -----------------------------------------------------------
    def _complete_chunk(self) -> TrackWindow:
        self._backward()
        self._since_chunk = 0
        a = max(0, self._T - self.window)
        return TrackWindow(np.asarray(self._frames[a:]), self._uv[a : self._T, : self._N].copy(),
                           self._vis[a : self._T, : self._N].copy())

    def _backward(self) -> None:
        """Track all pending late queries back to the segment start in one pass over the buffer, with
        the same short-gap recovery as forward tracking (a point lost going back is searched for again
        from where it was last seen, for up to `max_gap` frames)."""
        if not self._pending:
            return
        starts: dict[int, list[np.ndarray]] = {}
        for f, ids in self._pending:
            starts.setdefault(f, []).append(ids)
        self._pending = []
        active = np.zeros(0, dtype=int)
        lost: dict[int, np.ndarray] = {}  # frame last seen (going back) -> ids
        # The re-alignment's warps going back, each from the identity at its query.
        warps = None if self.anchors is None else np.tile(np.eye(2, dtype=np.float32), (self._N, 1, 1))
        for b in range(max(starts), 0, -1):
            if b in starts:
                active = np.concatenate([active, *starts[b]])
            t = b - 1
            if len(active):
                guess = self._guess(b, t, active, b + 1)
                p0, ok = self._track(b, t, self._uv[b, active], guess)
                miss = np.flatnonzero(~ok) if self.exposure else np.zeros(0, int)
                pred = self._uv[b, active[miss]] + (0.0 if guess is None else guess[miss])
                uv, uv_r, found = self._correct(t, active[ok], p0[ok], active[miss], pred, warps)
                self._uv[t, active[ok]] = uv
                self._uv[t, active[miss[found]]] = uv_r[found]
                ok[miss[found]] = True
                self._vis[t, active[ok]] = True
                if np.any(~ok):
                    lost[b] = np.concatenate([lost.get(b, np.zeros(0, dtype=int)), active[~ok]])
                active = active[ok]
            for g in sorted(lost):
                ids = lost[g]
                if g - t > self.max_gap or len(ids) == 0:
                    del lost[g]
                    continue
                if g - t < 2 or not self._looks_again(g - t):  # just lost: the attempt above failed
                    continue
                p1, ok = self._rematch(g, t, ids)
                if np.any(ok):
                    found = ids[ok]
                    p1 = self._correct(t, found, p1[ok], warps=warps)[0]
                    for r in range(t + 1, g):  # the gap: interpolated, not visible
                        w = (r - t) / (g - t)
                        self._uv[r, found] = (1 - w) * p1 + w * self._uv[g, found]
                    self._uv[t, found] = p1
                    self._vis[t, found] = True
                    active = np.concatenate([active, found])
                    lost[g] = ids[~ok]

    # -- re-alignment against the query patch ---------------------------------------------------
    def _correct(self, t: int, ids: np.ndarray, uv: np.ndarray, lost: np.ndarray | None = None,
                 pred: np.ndarray | None = None, warps: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Points `ids` at uv in local frame t corrected against their query patches, and points `lost`
        (the step into t lost them) looked for by the same re-alignment from where the motion predicts
        them (`pred`), in one call: its cost is mostly per call below a few hundred points. Returns
        (uv corrected, the lost points' uv, found).

        A step fails where consecutive frames differ more than the point moved: the camera jerked, its
        blur changed; the query patch, compared at this frame's blur, still finds the point, where
        interpolating over the gap would not. A lost point is found where its patch correlates well
        (`RESCUE_NCC`), off the occluder and inside the image."""
        if lost is None:
            lost, pred = np.zeros(0, int), np.zeros((0, 2), np.float32)
        if self.anchors is None or len(ids) + len(lost) == 0:
            return uv, np.zeros((len(lost), 2), np.float32), np.zeros(len(lost), bool)
        # Each track every `anchor_every` frames, staggered by id so that each frame costs the same;
        # between corrections a track drifts for that many chained steps only.
        sel = np.flatnonzero((ids + t) % self.anchor_every == 0)
        k = len(sel)
        uv0 = np.concatenate([uv[sel], pred]).astype(np.float32)
        need = np.r_[np.full(k, self.anchors.min_ncc), np.full(len(lost), RESCUE_NCC)]
        motion = self._motion[t] if self._with_motion else None
        fit, ok = self.anchors.refine(np.r_[ids[sel], lost], self._lk[t], uv0, warps, motion, self.exposure,
                                      min_ncc=need)
        uv = uv.copy()
        uv[sel] = fit[:k]
        found = self._off_occluder(t, fit[k:], ok[k:] & self._in_image(fit[k:]))
        return uv, fit[k:], found

    def _camera_step(self, t: int, ids: np.ndarray) -> np.ndarray:
        """The image motion (du, dv) t − 1 → t that blurs frame t: with a `motion_prior`, the median
        of its prediction over a grid on the whole image (the camera's motion, at the scene's depths:
        the points tracked crowd around the hand, nearer than the scene and partly on the moving
        part); else the median step of the points tracked into t; zero without either."""
        if self.motion_prior is not None:
            H, W = self._shape
            gu, gv = np.meshgrid(np.linspace(0.1, 0.9, 7) * (W - 1), np.linspace(0.1, 0.9, 7) * (H - 1))
            grid = np.stack([gu.ravel(), gv.ravel()], 1)
            d = np.asarray(self.motion_prior(self._frames[t - 1], self._frames[t], grid), float) - grid
            d = d[np.all(np.isfinite(d), axis=1)]
            if len(d):
                return np.median(d, axis=0)
        both = ids[self._vis[t, ids] & self._vis[t - 1, ids]] if len(ids) else ids
        if len(both) == 0:
            return np.zeros(2)
        return np.median(self._uv[t, both] - self._uv[t - 1, both], axis=0)

    @property
    def _with_motion(self) -> bool:
        """Whether each frame's image motion is kept: the blur is or may come to be compared."""
        return self.anchors is not None and self.anchors.max_blur > 0

    def _estimate_exposure(self, t: int, ids: np.ndarray) -> None:
        """Feed the exposure estimate with frame t: the correlation of points `ids` (tracked into t)
        with their query patches, aligned at each exposure of its grid. About 50 points (every k-th)
        tell the exposure as well as all of them; each exposure costs one alignment."""
        est = self.exposure_estimate
        if not est.wants(self._motion[t], len(ids)):
            return
        ids = ids[:: max(1, len(ids) // 48)]
        uv = self._uv[t, ids]
        est.add(np.stack([self.anchors.score(ids, self._lk[t], uv, self._motion[t], e) for e in est.grid]))
        if est.value is not None:
            self.exposure = est.value
