"""Pyramidal Lucas–Kanade point tracking in CoTracker-style online chunks (SPEC §2.4).

LK is causal and frame-to-frame, so each fed frame is tracked at once (flat per-frame cost, positions
for the viewer without a chunk of latency); the chunk structure is kept for the consumers: every `step`
frames a chunk completes, the late queries collected since the last chunk are tracked backwards to the
segment start together (one pass over the frame buffer per chunk, not per keyframe), and the last
`window` frames are returned — the same shape of update CoTracker3's online mode gives.

Visibility is the forward–backward check (Kalal et al. 2010): a point tracked a → b and back b → a
must land within `fb_thresh` px of where it started; the two patches must correlate (ZNCC ≥ `min_ncc`,
insensitive to exposure changes); its flow must be shared by one of its nearest neighbours; and it must
not land on the `occluder` mask (the hand). Occlusion, the image border or a patch that changes break
these. A point that fails is not dropped at once: for up to `max_gap` frames it is searched for again
from its last sighting, around where its neighbours' motion puts it (`_recover`: its last good
patch matched by ZNCC; on every frame, or on a schedule: `recover_every`), which bridges one-frame
glitches and short occlusions; the frames in between are interpolated and marked not visible. Points
unseen for longer are dropped; fresh queries on later keyframes replace them.

Chained frame-to-frame steps accumulate their errors, so every `anchor_every` frames each track is
also re-aligned with the patch it was queried on, under an affine warp (`anchor.AffineAnchors`,
`anchor_radius` > 0, its pixels sampled every `anchor_sample` px), starting from where the chain put
it: its error stays that of one alignment instead of growing with its age. With an exposure
(`blur_exposure` > 0, the fraction of the frame interval the shutter is open, or `estimate_exposure`:
found online by `exposure.ExposureEstimate`) the two are compared at equal motion blur (each frame's
blur: the camera's image motion over the last frame interval, from `motion_prior` or else the tracks'
median step, times the exposure), and the points a step loses are looked for again by that
re-alignment (`_correct`). Without the blur compared, looking again made the hard sequences' doors
worse.

With `normalize_sigma` > 0, LK aligns locally contrast-normalised copies of the frames
(`normalize_contrast`), robust to exposure and shading changes; the patch checks above still compare the
frames themselves (ZNCC is already invariant to gain and offset, and normalisation amplifies noise).
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.spatial import cKDTree

from estimator.tracking.anchor import AffineAnchors
from estimator.tracking.base import MotionPrior, TrackStore, TrackWindow
from estimator.tracking.exposure import ExposureEstimate

OWN_MOTION_MIN = 1.0  # px: a point's step beyond the camera's motion below this is the prior's own error
RESCUE_NCC = 0.8  # the correlation with its query patch a point the step lost needs to be found again
MAX_BLUR = 20.0  # px: motion-blur kernels are clipped to this length (generated hard sequences: p90 18 px)


def patch_zncc(img_a: np.ndarray, pa: np.ndarray, img_b: np.ndarray, pb: np.ndarray,
               radius: int = 5) -> np.ndarray:
    """Zero-mean normalised cross-correlation of the (2r+1)² patches around pa in img_a and pb in img_b
    (bilinear, sub-pixel), (N,) in [−1, 1]; 0 for flat patches."""
    r = np.arange(-radius, radius + 1, dtype=np.float32)
    dy, dx = np.meshgrid(r, r, indexing="ij")
    dx, dy = dx.ravel(), dy.ravel()

    def sample(img, p):
        mx = (p[:, 0:1] + dx[None]).astype(np.float32)
        my = (p[:, 1:2] + dy[None]).astype(np.float32)
        return cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(np.float32)

    a, b = sample(img_a, pa), sample(img_b, pb)
    a -= a.mean(axis=1, keepdims=True)
    b -= b.mean(axis=1, keepdims=True)
    den = np.sqrt((a * a).sum(1) * (b * b).sum(1))
    return np.where(den > 1e-6, (a * b).sum(1) / np.maximum(den, 1e-6), 0.0)


def normalize_contrast(gray: np.ndarray, sigma: float, floor: float = 12.0, gain: float = 40.0) -> np.ndarray:
    """Local contrast normalisation, gain · (I − μ) / (σ_I + floor) + 128 as uint8, μ and σ_I the local
    mean and standard deviation at scale `sigma` px. LK assumes brightness constancy, which
    auto-exposure, vignetting and the shading of a turning part break; each is a gain and offset that
    varies slowly over the image, and this cancels them. `floor` (grey levels) keeps flat, noisy regions
    from being amplified into texture. The local statistics are computed at a quarter of the
    resolution: they vary slowly, and a full-size Gaussian at σ = 10 px costs ten times more."""
    H, W = gray.shape[:2]
    small = (max(1, W // 4), max(1, H // 4))
    # In place where it can: the function is bound by memory traffic over full-size float images
    # (640×480, a different frame each call: 4.1 ms allocating each result, 2.5 ms like this, the
    # same bytes out).
    f = gray.astype(np.float32)
    buf = np.empty_like(f)

    def local_mean(x, dst):
        y = cv2.resize(x, small, interpolation=cv2.INTER_AREA)
        cv2.GaussianBlur(y, (0, 0), sigma / 4, dst=y)
        return cv2.resize(y, (W, H), dst=dst, interpolation=cv2.INTER_LINEAR)

    d = cv2.subtract(f, local_mean(f, buf), dst=f)
    sd = local_mean(cv2.multiply(d, d, dst=buf), buf)
    cv2.add(cv2.sqrt(sd, dst=sd), floor, dst=sd)
    return cv2.add(cv2.divide(d, sd, dst=d, scale=gain), 128.0, dtype=cv2.CV_8U)


def _motion_support(p0: np.ndarray, p1: np.ndarray, ok: np.ndarray, tol: float, k: int = 6) -> np.ndarray:
    """A point's frame-to-frame displacement must agree (within `tol` px, or a tenth of its own length)
    with the displacement of at least one of its k nearest tracked neighbours. Surfaces move coherently
    — a drawer's points with the drawer, the wall's with the camera — so a point whose flow nobody near
    it shares has jumped onto other texture, which the FB and patch checks can miss on smooth texture."""
    idx = np.flatnonzero(ok)
    keep = ok.copy()
    flow = p1[idx] - p0[idx]
    kk = min(k + 1, len(idx))
    _, nb = cKDTree(p0[idx]).query(p0[idx], k=kk)
    nb = nb[:, 1:]
    dev = np.linalg.norm(flow[nb] - flow[:, None, :], axis=2).min(axis=1)
    tol_i = np.maximum(tol, 0.1 * np.linalg.norm(flow, axis=1))
    keep[idx[dev > tol_i]] = False
    return keep


def _parabola(a: float, b: float, c: float) -> float:
    """Offset of the vertex of the parabola through (−1, a), (0, b), (1, c), clipped to ±0.5."""
    den = a - 2 * b + c
    return float(np.clip(0.5 * (a - c) / den, -0.5, 0.5)) if den < 0 else 0.0


class LKTracker(TrackStore):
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
        # t − g is a multiple of it (1: every frame). Few come back late, and each look is a template
        # match (kitchen hard 4: 39–43 % of the looks at t − g = 2 succeed, 4 % at 3, 0.2–2.3 % from 4
        # on, where 80 % of the looks were).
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

    # -- LK ---------------------------------------------------------------------------------------
    def _guess(self, a: int, b: int, ids: np.ndarray, c: int) -> np.ndarray | None:
        """Predicted displacement a → b of points `ids`. With a `motion_prior` (the camera's motion, from
        poses and depth): that, plus each point's own motion relative to the static scene over its last
        step c → a, which carries on. A point on the moving part is not where the camera's motion puts
        it: a drawer pulled at 15–20 px a frame left LK's basin around that prediction, and recovery then
        locked its points onto the static texture behind, 120 px off (lab hard seed 4). Without a prior:
        constant velocity c → a."""
        if self.motion_prior is not None:
            own = self._own_motion(a, c, ids)  # first: it reuses what the last guess predicted for c → a
            d = self._prior(a, b, ids, keep=True) - self._uv[a, ids]
            good = np.all(np.isfinite(d), axis=1)
            if np.any(good):
                d[~good] = np.median(d[good], axis=0)
                return d + own
        return self._velocity(a, c, ids)

    def _prior(self, a: int, b: int, ids: np.ndarray, keep: bool = False) -> np.ndarray:
        """`motion_prior` a → b at the frame-a positions of points `ids`. Each fed frame asks for c → a
        what the frame before asked as a → b (`_own_motion`), so the last call's values are reused
        for the points whose frame-a position is unchanged (backward tracking may have rewritten
        others); `keep` makes this call the one to reuse."""
        uv = self._uv[a, ids]
        key = (self._frames[a], self._frames[b])
        out = np.full((len(ids), 2), np.nan)
        todo = np.ones(len(ids), dtype=bool)
        if self._last_prior is not None and self._last_prior[0] == key:
            _, ids0, uv0, pred0 = self._last_prior
            row = np.full(self._N, -1)
            row[ids0] = np.arange(len(ids0))
            j = row[ids]
            hit = np.flatnonzero(j >= 0)
            hit = hit[np.all(uv0[j[hit]] == uv[hit], axis=1)]
            out[hit] = pred0[j[hit]]
            todo[hit] = False
        if todo.any():
            out[todo] = np.asarray(self.motion_prior(self._frames[a], self._frames[b], uv[todo]), dtype=float)
        if keep:
            self._last_prior = (key, ids.copy(), uv.copy(), out)
        return out

    def _own_motion(self, a: int, c: int, ids: np.ndarray) -> np.ndarray:
        """(Q, 2) step c → a of points `ids` seen in both, less the camera's motion; zero where it is
        within OWN_MOTION_MIN px (the prior's own error on static points) or unknown."""
        own = np.zeros((len(ids), 2))
        if not 0 <= c < self._T:
            return own
        seen = np.flatnonzero(self._vis[a, ids] & self._vis[c, ids])
        if len(seen) == 0:
            return own
        r = self._uv[a, ids[seen]] - self._prior(c, a, ids[seen])
        moving = np.all(np.isfinite(r), axis=1) & (np.linalg.norm(r, axis=1) > OWN_MOTION_MIN)
        own[seen[moving]] = r[moving]
        return own

    def _velocity(self, a: int, c: int, ids: np.ndarray) -> np.ndarray | None:
        """Displacement c → a of points `ids` (both frames known), NaN-free: each point's own, else the
        median over the points that have one; None when no point has both positions."""
        if c < 0 or c >= self._T:
            return None
        d = self._uv[a, ids] - self._uv[c, ids]
        good = np.all(np.isfinite(d), axis=1)
        if not np.any(good):
            return None
        d[~good] = np.median(d[good], axis=0)
        return d

    def _track(self, a: int, b: int, pts: np.ndarray, guess: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
        """Track (Q, 2) points from local frame a to b with the forward–backward check. `guess` (Q, 2) is
        a predicted displacement: LK then searches around pts + guess, so fast but smooth motion (a
        turning head moves the image 20 px and more per frame at 15 Hz) stays within its basin."""
        if len(pts) == 0:
            return pts.reshape(0, 2), np.zeros(0, dtype=bool)
        p0 = np.ascontiguousarray(pts, dtype=np.float32).reshape(-1, 1, 2)
        if guess is None:
            p1, st1, _ = cv2.calcOpticalFlowPyrLK(self._lk[a], self._lk[b], p0, None, winSize=self.win,
                                                  maxLevel=self.max_level, criteria=self.criteria)
            init_back = None
        else:
            g = np.ascontiguousarray(guess, dtype=np.float32).reshape(-1, 1, 2)
            p1, st1, _ = cv2.calcOpticalFlowPyrLK(self._lk[a], self._lk[b], p0, p0 + g, winSize=self.win,
                                                  maxLevel=self.max_level, criteria=self.criteria,
                                                  flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
            init_back = p1 - g
        if init_back is None:
            p0r, st2, _ = cv2.calcOpticalFlowPyrLK(self._lk[b], self._lk[a], p1, None, winSize=self.win,
                                                   maxLevel=self.max_level, criteria=self.criteria)
        else:
            p0r, st2, _ = cv2.calcOpticalFlowPyrLK(self._lk[b], self._lk[a], p1, init_back.copy(),
                                                   winSize=self.win, maxLevel=self.max_level,
                                                   criteria=self.criteria, flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
        p1 = p1.reshape(-1, 2)
        fb = np.linalg.norm(p0r.reshape(-1, 2) - p0.reshape(-1, 2), axis=1)
        ok = (st1.ravel() == 1) & (st2.ravel() == 1) & (fb < self.fb_thresh) & self._in_image(p1)
        if self.min_ncc > -1.0 and np.any(ok):
            # The FB check alone passes ~20 % of points whose surface was replaced (LK converges
            # consistently on the new texture both ways); the patches must also look alike.
            idx = np.flatnonzero(ok)
            ncc = patch_zncc(self._img[a], p0.reshape(-1, 2)[idx], self._img[b], p1[idx])
            ok[idx[ncc < self.min_ncc]] = False
        if self.motion_tol > 0 and np.count_nonzero(ok) >= 4:
            ok &= _motion_support(p0.reshape(-1, 2), p1, ok, self.motion_tol)
        return p1, self._off_occluder(b, p1, ok)

    def _in_image(self, uv: np.ndarray) -> np.ndarray:
        H, W = self._shape
        return (uv[:, 0] >= 0) & (uv[:, 0] <= W - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= H - 1)

    def _off_occluder(self, t: int, uv: np.ndarray, ok: np.ndarray) -> np.ndarray:
        """`ok` less the points (inside the image) that land on frame t's occluder mask (the hand)."""
        occ = self._occ[t]
        if occ is not None and np.any(ok):
            idx = np.flatnonzero(ok)
            ok[idx[occ[np.rint(uv[idx, 1]).astype(int), np.rint(uv[idx, 0]).astype(int)]]] = False
        return ok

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

    def _correct(self, t: int, ids: np.ndarray, uv: np.ndarray, lost: np.ndarray | None = None,
                 pred: np.ndarray | None = None, warps: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Points `ids` at uv in local frame t corrected against their query patches, and points `lost`
        (the step into t lost them) looked for by the same re-alignment from where the motion predicts
        them (`pred`), in one call: its cost is mostly per call below a few hundred points. Returns
        (uv corrected, the lost points' uv, found).

        A step fails where consecutive frames differ more than the point moved: the camera jerked, its
        blur changed; the query patch, compared at this frame's blur, still finds the point (generated
        hard sequences: the one-frame gaps these leave are 11–12 px off when interpolated). A lost
        point is found where its patch correlates well (`RESCUE_NCC`), off the occluder and inside the
        image."""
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

    def _accept(self, t: int, ids: np.ndarray, uv: np.ndarray) -> None:
        """Points `ids` found at local frame t; a gap since their last sighting gets interpolated
        positions (not visible: they were not seen there)."""
        if len(ids) == 0:
            return
        last = self._last[ids]
        for g in np.unique(last[last < t - 1]):
            sel = last == g
            a, b = self._uv[g, ids[sel]], uv[sel]
            for r in range(g + 1, t):
                w = (r - g) / (t - g)
                self._uv[r, ids[sel]] = (1 - w) * a + w * b
        self._uv[t, ids] = uv
        self._vis[t, ids] = True
        self._last[ids] = t

    def _neighbour_flow(self, g: int, t: int, ids: np.ndarray) -> np.ndarray | None:
        """Displacement g → t predicted for points `ids` from their k nearest points seen in both frames
        (median: a surface moves coherently), None when fewer than 3 such points exist."""
        both = np.flatnonzero(self._vis[g, : self._N] & self._vis[t, : self._N])
        if len(both) < 3:
            return None
        k = min(6, len(both))
        _, nb = cKDTree(self._uv[g, both]).query(self._uv[g, ids], k=k)
        nb = np.asarray(nb).reshape(len(ids), k)
        disp = self._uv[t, both] - self._uv[g, both]
        return np.median(disp[nb], axis=1)

    def _recover(self, t: int, ids: np.ndarray) -> None:
        """Points lost since their last sighting g < t are searched for again, from frame g, around
        where their neighbours' motion puts them. Most losses are one-frame glitches (aliasing on fine
        print, a window clipped by the hand's edge, JPEG blocks); a 1 % loss per frame would otherwise
        kill half the tracks over a 60-frame interaction. After `max_gap` frames unseen a point is dead."""
        if len(ids) == 0:
            return
        last = self._last[ids]
        dead = ids[t - last > self.max_gap]
        self._alive[dead] = False
        ids, last = ids[t - last <= self.max_gap], last[t - last <= self.max_gap]
        for g in np.unique(last[last < t - 1]):  # the frame after a loss: the loss itself is fresh
            if not self._looks_again(t - g):
                continue
            sel = ids[last == g]
            p1, ok = self._rematch(int(g), t, sel)
            self._accept(t, sel[ok], p1[ok])

    def _looks_again(self, gap: int) -> bool:
        """Whether a point unseen for `gap` frames is looked for in this frame (`recover_every`)."""
        return gap <= self.recover_every or gap % self.recover_every == 0

    def _rematch(self, g: int, t: int, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Search frame t for points `ids` last seen in frame g: their (2r+1)² patch from frame g is
        matched (ZNCC, `cv2.matchTemplate`) within `recover_radius` px of where their neighbours' motion
        g → t puts them, to sub-pixel by a parabola through the peak. Comparing with the last good
        appearance (not with frame t − 1, where the point was hidden) is what lets a point come back
        after an occlusion; a per-point template match costs microseconds, where LK from frame g would
        rebuild both images' pyramids for every distinct g."""
        found = np.zeros(len(ids), dtype=bool)
        out = np.full((len(ids), 2), np.nan, dtype=np.float32)
        guess = self._neighbour_flow(g, t, ids)
        if guess is None:
            return out, found
        r, s = 5, int(np.ceil(self.recover_radius))
        H, W = self._shape
        img_g, img_t, occ = self._img[g], self._img[t], self._occ[t]
        pred = self._uv[g, ids] + guess
        for i, (p0, pp) in enumerate(zip(self._uv[g, ids], pred, strict=True)):
            if not (r + s <= pp[0] < W - r - s - 1 and r + s <= pp[1] < H - r - s - 1):
                continue
            tmpl = cv2.getRectSubPix(img_g, (2 * r + 1, 2 * r + 1), (float(p0[0]), float(p0[1])))
            win = cv2.getRectSubPix(img_t, (2 * (r + s) + 1,) * 2, (float(pp[0]), float(pp[1])))
            res = cv2.matchTemplate(win, tmpl, cv2.TM_CCOEFF_NORMED)
            _, score, _, (mx, my) = cv2.minMaxLoc(res)
            if score < self.recover_ncc:
                continue
            nx, ny = res.shape[1] - 1, res.shape[0] - 1
            dx = _parabola(res[my, mx - 1], res[my, mx], res[my, mx + 1]) if 0 < mx < nx else 0.0
            dy = _parabola(res[my - 1, mx], res[my, mx], res[my + 1, mx]) if 0 < my < ny else 0.0
            q = pp + np.array([mx + dx - s, my + dy - s])
            if occ is not None and occ[int(round(q[1])), int(round(q[0]))]:
                continue
            out[i], found[i] = q, True
        return out, found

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

    def _complete_chunk(self) -> TrackWindow:
        self._backward()
        self._since_chunk = 0
        a = max(0, self._T - self.window)
        return TrackWindow(np.asarray(self._frames[a:]), self._uv[a : self._T, : self._N].copy(),
                           self._vis[a : self._T, : self._N].copy())

    def flush(self) -> TrackWindow | None:
        if self._since_chunk == 0 and not self._pending:
            return None
        return self._complete_chunk()

    def latest(self) -> tuple[int, np.ndarray, np.ndarray] | None:
        if self._T == 0:
            return None
        t = self._T - 1
        return self._frames[t], self._uv[t, : self._N], self._vis[t, : self._N]
