"""One LK step a → b for the tracks of `lk.LKTracker`: where to start, pyramidal LK, which points it kept.

Each point's search starts from a prediction (`_guess`): with a motion prior, where the camera's motion
puts it plus its own motion beyond the camera's over its last step; without, constant velocity.

Visibility is the forward–backward check (Kalal et al. 2010): a point tracked a → b and back b → a
must land within `fb_thresh` px of where it started; the two patches must correlate (ZNCC ≥ `min_ncc`,
insensitive to exposure changes); its flow must be shared by one of its nearest neighbours; and it must
not land on the `occluder` mask (the hand). Occlusion, the image border or a patch that changes break
these; `lk_recovery` looks again for the points that fail.

With `normalize_sigma` > 0, LK aligns locally contrast-normalised copies of the frames
(`normalize_contrast`), robust to exposure and shading changes; the patch checks still compare the
frames themselves (ZNCC is already invariant to gain and offset, and normalisation amplifies noise).
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.spatial import cKDTree

from estimator.tracking.base import MotionPrior, TrackStore

OWN_MOTION_MIN = 1.0  # px: a point's step beyond the camera's motion below this is the prior's own error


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
    resolution: they vary slowly, and a full-size Gaussian costs many times more."""
    H, W = gray.shape[:2]
    small = (max(1, W // 4), max(1, H // 4))
    # In place where it can: the function is bound by memory traffic over full-size float images, and
    # allocating each result anew costs more than the arithmetic.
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


class FrameStep(TrackStore):
    """The step a → b of `LKTracker` (its state and parameters, set there)."""

    _img: list[np.ndarray]
    _lk: list[np.ndarray]
    _occ: list[np.ndarray | None]
    _shape: tuple[int, int] | None
    _last_prior: tuple | None
    motion_prior: MotionPrior | None
    win: tuple[int, int]
    max_level: int
    criteria: tuple
    fb_thresh: float
    min_ncc: float
    motion_tol: float

    def _guess(self, a: int, b: int, ids: np.ndarray, c: int) -> np.ndarray | None:
        """Predicted displacement a → b of points `ids`. With a `motion_prior` (the camera's motion, from
        poses and depth): that, plus each point's own motion relative to the static scene over its last
        step c → a, which carries on. A point on the moving part is not where the camera's motion puts
        it: a fast-pulled drawer leaves LK's basin around that prediction, and its points then lock onto
        the static texture behind. Without a prior: constant velocity c → a."""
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
            # The FB check alone passes many points whose surface was replaced (LK converges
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
