"""Drift correction for a frame-to-frame tracker: each track is re-aligned with the patch it was
queried on (its anchor) under an affine warp.

Chained frame-to-frame LK accumulates every step's error, so its drift grows with the track's age.
Aligning with the first appearance instead, starting from where the chain put the point (the drift
correction of Matthews, Ishikawa & Baker 2004, "The template update problem"), bounds the error by that
of one alignment. A part turns and comes closer, so the template is warped affinely (six parameters
per track, kept from one alignment to the next), solved inverse-compositionally (Baker & Matthews
2004): the template's gradient and Gauss–Newton Hessian are computed once per track, and each
iteration only samples the current image.

All tracks are aligned together (one `cv2.remap` over every patch per iteration), so the cost does not
grow with the number of keyframes the tracks were queried on. The alignment may sample the template's
pixels every `sample_step` px in each direction (its gradient is still taken from every pixel): a
patch seen through motion blur varies smoothly, so a sparse grid over a wider patch aligns about as
well; sharp frames lose by it, so every pixel is the default.

Motion blur changes a patch's appearance with the camera's speed: a template taken while the camera
turned fast does not look like the same surface seen still, and the alignment between them is pulled
by whichever texture the two blurs leave alike. Given each frame's blur (a linear kernel, the image
motion during the exposure), the two are compared at equal blur instead (Jin, Favaro & Cipolla 2005):
the template blurred by the current frame's kernel, the current frame by the template's, so both
carry both kernels (convolutions commute). docs/tracking.md gives the measured effect.
"""

from __future__ import annotations

import cv2
import numpy as np


def line_kernel(blur: np.ndarray, max_len: float) -> np.ndarray | None:
    """The motion-blur kernel of an image motion `blur` (du, dv) px during the exposure: a box along it,
    centred, its length clipped to `max_len`, anti-aliased (bilinear splats); None below 1 px."""
    blur = np.asarray(blur, float)
    n = float(np.hypot(*blur))
    if not n >= 1.0:
        return None
    d = blur / n * min(n, max_len)
    half = int(np.ceil(max(abs(d[0]), abs(d[1])) / 2)) + 1
    ker = np.zeros((2 * half + 1, 2 * half + 1), np.float32)
    k = 4 * int(np.ceil(n))  # samples a quarter pixel apart, at the middles of equal steps
    s = (np.arange(k) + 0.5) / k - 0.5
    x, y = half + s * d[0], half + s * d[1]
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = (x - x0).astype(np.float32), (y - y0).astype(np.float32)
    for dy, dx, w in ((0, 0, (1 - fx) * (1 - fy)), (0, 1, fx * (1 - fy)), (1, 0, (1 - fx) * fy), (1, 1, fx * fy)):
        np.add.at(ker, (y0 + dy, x0 + dx), w)
    return ker / ker.sum()


# px between the taps that blur a frame's patch along a kernel: bilinear taps 2 px apart track as
# well as 1 px apart on the generated hard sequences (0.85 px median error either way), at 80 % of the
# cost (3 px apart: 0.91 against 0.89 px, r = 12 sampled every 2nd pixel).
TAP_STEP = 2.0


class AffineAnchors:
    """Templates and affine warps, one per track id.

    `radius` r: (2r+1)² template, Gaussian-weighted towards its centre, sampled every `sample_step` px
    in each direction (1: every pixel); `iters` Gauss–Newton iterations at most. An alignment is
    accepted when its last step is below `tol` px, it moves the point at most `max_shift` px from
    where the tracker put it, the warp's scale stays within
    [1/`max_scale`, `max_scale`] and the patch correlates with the template (ZNCC ≥ `min_ncc`);
    otherwise the tracker's position stands and the warp is kept.

    `max_blur` > 0 (px) compares at equal motion blur: `add` and `refine` then take each image's motion
    (du, dv) px over the frame interval, and `refine` the exposure (the fraction of that interval the
    shutter is open): an image's blur is the two's product, kernels longer than `max_blur` clipped. Each
    track keeps its raw patch with a margin for the template's blurring.
    """

    def __init__(self, radius: int = 10, iters: int = 4, tol: float = 0.3, max_shift: float = 3.0,
                 max_scale: float = 1.6, min_ncc: float = 0.5, max_blur: float = 0.0, sample_step: int = 1):
        self.r, self.iters, self.tol = int(radius), int(iters), float(tol)
        self.max_shift, self.max_scale, self.min_ncc = float(max_shift), float(max_scale), float(min_ncc)
        self.max_blur = float(max_blur)
        # The raw patch's margin: half the longest kernel, plus one pixel for the template's gradient.
        self.m = int(np.ceil(self.max_blur / 2)) + 2 if self.max_blur > 0 else 0
        # The pixels sampled: every step-th row and column counted from the centre's, so the pattern
        # is symmetric about the point tracked (`_prepare` slices the patch the same way).
        self.step = max(1, int(sample_step))
        g = np.arange(-self.r, self.r + 1, dtype=np.float32)[self.r % self.step :: self.step]
        gy, gx = np.meshgrid(g, g, indexing="ij")
        x = np.stack([gx.ravel(), gy.ravel()], 1)  # (P, 2) template coordinates about its centre
        self._xy1 = np.concatenate([x, np.ones((len(x), 1), np.float32)], 1)  # (P, 3)
        self._xy1t = np.ascontiguousarray(self._xy1.T)
        # The centre is the point tracked; the rim is where an affine model of a surface near an edge
        # fails first.
        w = np.exp(-0.5 * (x ** 2).sum(1) / (0.6 * self.r + 0.5) ** 2).astype(np.float32)
        self._w, self._wn = w, w / w.sum()
        self.clear()

    def clear(self) -> None:
        P = len(self._w)
        self._tmpl = np.zeros((0, P), np.float32)  # the template less its (weighted) mean
        self._tn = np.ones(0, np.float32)  # its weighted norm
        self._g = np.zeros((0, 2, P), np.float32)  # its gradient, weighted
        self._Hinv = np.zeros((0, 6, 6), np.float32)
        self._A = np.zeros((0, 2, 2), np.float32)  # the last accepted warp's linear part
        self._valid = np.zeros(0, bool)
        S = 2 * (self.r + self.m) + 1
        self._raw = np.zeros((0, S, S) if self.m else (0, 0, 0), np.float32)  # query patch with margin
        self._motion_q = np.zeros((0, 2), np.float32)  # the query image's motion

    def _ensure(self, n: int) -> None:
        m = len(self._valid)
        if n <= m:
            return
        k = max(n, 2 * m, 64)

        def grow(a, fill=0.0):
            out = np.full((k, *a.shape[1:]), fill, a.dtype)
            out[:m] = a
            return out

        self._tmpl, self._tn, self._g = grow(self._tmpl), grow(self._tn, 1.0), grow(self._g)
        self._Hinv, self._A, self._valid = grow(self._Hinv), grow(self._A), grow(self._valid, False)
        self._raw, self._motion_q = grow(self._raw), grow(self._motion_q)

    def _centre(self, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each row less its weighted mean, and the weighted norm of that: (Q, P), (Q,)."""
        v = v - (v @ self._wn)[:, None]
        return v, np.sqrt((v * v) @ self._w)

    def add(self, ids: np.ndarray, img: np.ndarray, uv: np.ndarray, motion: np.ndarray | None = None) -> None:
        """Templates for tracks `ids` at their query positions uv (Q, 2) in img (the image the tracker
        aligns), whose image motion over the frame interval is `motion` (du, dv) px; their warps start as
        the identity. Flat patches get none."""
        ids = np.asarray(ids, int)
        if len(ids) == 0:
            return
        self._ensure(int(ids.max()) + 1)
        f = img.astype(np.float32)  # the template at full precision: it is sampled once
        c = np.asarray(uv, np.float32)
        if self.m:
            self._raw[ids] = _grid_patches(f, c, self.r + self.m)
            self._motion_q[ids] = np.zeros(2) if motion is None else np.asarray(motion, np.float32)
            k = self.m - 1
            patch = self._raw[ids, k:-k, k:-k]
        else:
            patch = _grid_patches(f, c, self.r + 1)
        t0, tn, gw, Hinv, ok = self._prepare(patch)
        self._Hinv[ids], self._g[ids], self._tmpl[ids], self._tn[ids] = Hinv, gw, t0, tn
        self._A[ids] = np.eye(2, dtype=np.float32)
        self._valid[ids] = ok

    def _prepare(self, patch: np.ndarray):
        """Inverse-compositional quantities of templates given as (Q, 2r+3, 2r+3) patches (one pixel of
        margin for the central-difference gradient), at the pixels sampled: the template less its mean,
        its norm, its weighted gradient, the inverse Gauss–Newton Hessian, and whether that is well
        conditioned."""
        Q, r, s = len(patch), self.r, self.step
        o = r % s  # the first row and column sampled (the centre's, r, is one of them)

        def at(dy: int, dx: int) -> np.ndarray:  # the patch at the sampled pixels, shifted by (dx, dy)
            return patch[:, 1 + o + dy : 2 * r + 2 + dy : s, 1 + o + dx : 2 * r + 2 + dx : s].reshape(Q, -1)

        gx, gy = 0.5 * (at(0, 1) - at(0, -1)), 0.5 * (at(1, 0) - at(-1, 0))
        x, y = self._xy1[:, 0], self._xy1[:, 1]
        # ∂W/∂p at the identity for p = (a11, a12, tx, a21, a22, ty): x' = (1 + a11) x + a12 y + tx, …
        sd = np.stack([gx * x, gx * y, gx, gy * x, gy * y, gy], axis=1)  # (Q, 6, P)
        sd -= (sd @ self._wn)[..., None]  # the patch's offset is solved for: the residual has zero mean
        H = (sd * self._w) @ sd.transpose(0, 2, 1)
        lam = np.linalg.eigvalsh(H)  # ascending: the condition number is the ratio of the ends
        ok = lam[:, -1] < 1e7 * lam[:, 0]
        Hinv = np.zeros_like(H)
        Hinv[ok] = np.linalg.inv(H[ok])
        t0, tn = self._centre(at(0, 0))
        return t0, np.maximum(tn, 1e-6), np.stack([gx, gy], 1) * self._w, Hinv, ok

    def refine(self, ids: np.ndarray, img: np.ndarray, uv: np.ndarray, warps: np.ndarray | None = None,
               motion: np.ndarray | None = None, exposure: float = 0.0,
               min_ncc: float | np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Align the templates of tracks `ids` with img, starting at uv (Q, 2) and their last warps:
        (uv refined (Q, 2), accepted (Q,)); where not accepted, uv is returned unchanged. Accepted
        warps are kept per track for the next call; a pass in the other direction (backward tracking)
        keeps its own in `warps` (≥ max(ids) + 1, 2, 2), updated in place. `motion` (du, dv) px is img's
        image motion and `exposure` the shutter's fraction of the frame interval (with `max_blur` > 0);
        `min_ncc` overrides the correlation an alignment needs (one for all, or one per track)."""
        uv = np.asarray(uv, np.float32)
        out, acc = uv.copy(), np.zeros(len(ids), bool)
        fit = self._align(ids, img, uv, warps, motion, exposure)
        if fit is None:
            return out, acc
        sel, tid, A, c, step, ncc = fit
        s_max, s_min = _singular_values2(A)
        need = np.broadcast_to(np.float32(self.min_ncc) if min_ncc is None else min_ncc, len(ids))[sel]
        good = ((step < self.tol) & (np.linalg.norm(c - uv[sel], axis=1) <= self.max_shift)
                & (s_max <= self.max_scale) & (s_min >= 1 / self.max_scale) & (ncc >= need)
                & np.all(np.isfinite(c), axis=1))
        out[sel[good]] = c[good]
        acc[sel[good]] = True
        (self._A if warps is None else warps)[tid[good]] = A[good]
        return out, acc

    def score(self, ids: np.ndarray, img: np.ndarray, uv: np.ndarray, motion: np.ndarray, exposure: float
              ) -> np.ndarray:
        """The correlation (ZNCC) of each track's template with img once aligned from uv (Q, 2) at this
        exposure, NaN where a track has no template; nothing is kept (`ExposureEstimate` compares
        exposures by it)."""
        uv = np.asarray(uv, np.float32)
        out = np.full(len(ids), np.nan, np.float32)
        fit = self._align(ids, img, uv, None, motion, exposure)
        if fit is not None:
            out[fit[0]] = fit[5]
        return out

    def _align(self, ids, img, uv, warps, motion, exposure):
        """The Gauss–Newton alignment shared by `refine` and `score`: (rows of ids aligned, their track
        ids, warps' linear parts (n, 2, 2), centres (n, 2), last steps, ZNCC before the last step), or
        None when no track has a template."""
        ids = np.asarray(ids, int)
        if len(ids) == 0:
            return None
        self._ensure(int(ids.max()) + 1)
        sel = np.flatnonzero(self._valid[ids] & np.all(np.isfinite(uv), axis=1))
        if len(sel) == 0:
            return None
        tid = ids[sel]
        store = self._A if warps is None else warps
        # Each track's warp [A | c] (Q, 2, 3), x ↦ A x + c from the template's coordinates to img's.
        W = np.concatenate([store[tid], uv[sel, :, None]], 2).astype(np.float32)
        exposure = float(exposure)  # a Python float: it keeps the float32 arrays float32
        blurred = bool(self.m and motion is not None and exposure > 0)
        if not blurred:
            g, Hinv, tmpl, tn = self._g[tid], self._Hinv[tid], self._tmpl[tid], self._tn[tid]
        else:
            # The template blurred by this frame's kernel (one filter over all the raw patches stacked:
            # a kernel reaches at most m − 1 px, so the part kept never mixes neighbouring patches) ...
            c = self.m - 1  # the part kept: the template and its gradient's one-pixel rim
            ker = line_kernel(exposure * np.asarray(motion, float), self.max_blur)
            if ker is None:
                patch = self._raw[tid, c:-c, c:-c]
            else:
                # Only as much margin as this kernel reaches is filtered (the margin is sized for the
                # longest): the kept part is the same, at a fraction of the pixels for a short kernel.
                h = len(ker) // 2
                e = c - h
                raw = np.ascontiguousarray(self._raw[tid, e:-e, e:-e]) if e > 0 else self._raw[tid]
                S = raw.shape[1]
                raw = cv2.filter2D(raw.reshape(-1, S), -1, ker, borderType=cv2.BORDER_REPLICATE).reshape(raw.shape)
                patch = raw[:, c - e:S - (c - e), c - e:S - (c - e)]
            tmpl, tn, g, Hinv, ok = self._prepare(patch)
            # ... and this frame by the template's, as it appears here (the warp maps the template's
            # frame into this one): a box of taps along it, as many as its length needs (a sharp template
            # costs one sample, not the longest kernel's count).
            v = exposure * np.einsum("qij,qj->qi", store[tid], self._motion_q[tid])[ok]
            n = np.linalg.norm(v, axis=1)
            v *= np.minimum(1.0, self.max_blur / np.maximum(n, 1e-6))[:, None]
            # k taps at the middles of k equal steps are n / k ≤ TAP_STEP px apart (k a multiple of 3:
            # fewer blocks below).
            n_taps = np.where(n < 1.5, 1, 3 * np.ceil(np.minimum(n, self.max_blur) / (3 * TAP_STEP))).astype(int)
            sel, tid, W = sel[ok], tid[ok], W[ok]
            tmpl, tn, g, Hinv = tmpl[ok], tn[ok], g[ok], Hinv[ok]
            if len(sel) == 0:
                return None
            # Every track's taps in one table, ordered by their number and then by track (so that each
            # number's rows form one block): each row's track (`trk`) and offset along v, as
            # `line_kernel` places them.
            by_k = np.argsort(n_taps, kind="stable")
            trk = np.repeat(by_k, n_taps[by_k])
            first = np.repeat(np.cumsum(n_taps[by_k]) - n_taps[by_k], n_taps[by_k])
            s = ((np.arange(len(trk)) - first + 0.5) / n_taps[trk] - 0.5).astype(np.float32)
            tap_dx, tap_dy = s[:, None] * v[trk, :1], s[:, None] * v[trk, 1:]
            blocks, lo = [], 0
            for k in np.unique(n_taps):
                tracks = by_k[n_taps[by_k] == k]
                blocks.append((int(k), lo, lo + k * len(tracks), tracks))
                lo += k * len(tracks)

        def sample(W):
            mx, my = np.ascontiguousarray(W[:, 0]) @ self._xy1t, np.ascontiguousarray(W[:, 1]) @ self._xy1t
            if not blurred:
                return _remap(img, mx, my)
            # Every track's taps in one remap, summed per track a block at a time: the alignment
            # normalises each patch's gain, so a sum of taps compares as their mean.
            taps = _remap(img, mx[trk] + tap_dx, my[trk] + tap_dy)
            out = np.empty_like(mx)
            for k, a, b, tracks in blocks:
                out[tracks] = taps[a:b].reshape(len(tracks), k, -1).sum(1)
            return out

        # Every track is sampled on every iteration, and one whose step fell below tol / 10 is done (its
        # warp, step and correlation kept): a call aligns a few dozen tracks, and its cost is mostly per
        # numpy operation, not per track.
        Q = len(sel)
        step, ncc = np.full(Q, np.inf, np.float32), np.zeros(Q, np.float32)
        done = np.zeros(Q, bool)
        for _ in range(self.iters):
            # Exposure and shading change a patch by a gain and an offset: the warped patch is brought
            # to the template's before the residual is taken.
            cur, n = self._centre(sample(W))
            n = np.maximum(n, 1e-6)
            # before the last step, which moved < tol if accepted
            ncc = np.where(done, ncc, (cur * tmpl) @ self._w / (n * tn))
            e = cur * (tn / n)[:, None] - tmpl
            # Σ w ∇T ∂W/∂p e without forming the steepest-descent images: ∂W/∂p is (x, y, 1) per axis.
            b = ((g * e[:, None, :]).reshape(2 * Q, -1) @ self._xy1).reshape(Q, 6)
            dp = (Hinv @ b[:, :, None])[:, :, 0]
            # Inverse composition W ← W ∘ W(Δp)⁻¹, W(Δp): x ↦ (I + D) x + d, (I + D)⁻¹ in closed form.
            m11, m12, m21, m22 = (1 + dp[:, 0, None], dp[:, 1, None], dp[:, 3, None], 1 + dp[:, 4, None])
            det = m11 * m22 - m12 * m21
            det = np.where(np.abs(det) > 1e-6, det, 1e-6)
            a1, a2 = W[:, :, 0], W[:, :, 1]  # both rows of A at once: (Q, 2) each
            a1, a2 = (a1 * m22 - a2 * m21) / det, (a2 * m11 - a1 * m12) / det
            shift = a1 * dp[:, 2, None] + a2 * dp[:, 5, None]  # the new A times d
            W = np.where(done[:, None, None], W, np.stack([a1, a2, W[:, :, 2] - shift], 2))
            step = np.where(done, step, np.hypot(shift[:, 0], shift[:, 1]))
            done |= step < 0.1 * self.tol
            if done.all():
                break
        return sel, tid, W[:, :, :2], W[:, :, 2], step, ncc


def _grid_patches(f: np.ndarray, c: np.ndarray, R: int) -> np.ndarray:
    """(Q, 2R+1, 2R+1) bilinear samples of float image f on the pixel grid around the points c (Q, 2)."""
    g = np.arange(-R, R + 1, dtype=np.float32)
    S = len(g)
    mx = np.broadcast_to(c[:, None, None, 0] + g[None, None, :], (len(c), S, S))
    my = np.broadcast_to(c[:, None, None, 1] + g[None, :, None], (len(c), S, S))
    return cv2.remap(f, np.ascontiguousarray(mx).reshape(-1, S), np.ascontiguousarray(my).reshape(-1, S),
                     cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).reshape(len(c), S, S)


def _remap(img: np.ndarray, mx: np.ndarray, my: np.ndarray) -> np.ndarray:
    """img sampled bilinearly at (mx, my), as float32. An 8-bit frame is sampled as 8-bit: converting it
    to float for a few thousand samples costs more than the alignment, and rounding to a grey level is
    far below the noise of the contrast-stretched frames the tracker aligns."""
    out = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out.astype(np.float32, copy=False)


def _singular_values2(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(largest, smallest) singular values of (Q, 2, 2) matrices, in closed form."""
    a, b, c, d = A[:, 0, 0], A[:, 0, 1], A[:, 1, 0], A[:, 1, 1]
    s1 = np.hypot(a + d, c - b)
    s2 = np.hypot(a - d, c + b)
    return 0.5 * (s1 + s2), 0.5 * np.abs(s1 - s2)
