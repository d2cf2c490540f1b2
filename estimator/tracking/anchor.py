"""Drift correction for a frame-to-frame tracker: each track is re-aligned with the patch it was
queried on (its anchor) under an affine warp.

Chained frame-to-frame LK accumulates every step's error, so its drift grows with the track's age
(generated sequences: 0.1–1.4 px a step under blur and noise; 1.5–6.6 px 11–40 frames after the query
on drawers pulled towards the camera). Aligning with the first appearance instead, starting from where the chain put the
point (the drift correction of Matthews, Ishikawa & Baker 2004, "The template update problem"), bounds
the error by that of one alignment. A part turns and comes closer, so the template is warped affinely
(six parameters per track, kept from one alignment to the next), solved inverse-compositionally
(Baker & Matthews 2004): the template's gradient and Gauss–Newton Hessian are computed once per
track, and each iteration only samples the current image.

All tracks are aligned together (one `cv2.remap` over every patch per iteration), so the cost does not
grow with the number of keyframes the tracks were queried on.
"""

from __future__ import annotations

import cv2
import numpy as np


class AffineAnchors:
    """Templates and affine warps, one per track id.

    `radius` r: (2r+1)² template, Gaussian-weighted towards its centre; `iters` Gauss–Newton
    iterations at most. An alignment is accepted when its last step is below `tol` px, it moves the
    point at most `max_shift` px from where the tracker put it, the warp's scale stays within
    [1/`max_scale`, `max_scale`] and the patch correlates with the template (ZNCC ≥ `min_ncc`);
    otherwise the tracker's position stands and the warp is kept.
    """

    def __init__(self, radius: int = 10, iters: int = 4, tol: float = 0.3, max_shift: float = 3.0,
                 max_scale: float = 1.6, min_ncc: float = 0.5):
        self.r, self.iters, self.tol = int(radius), int(iters), float(tol)
        self.max_shift, self.max_scale, self.min_ncc = float(max_shift), float(max_scale), float(min_ncc)
        g = np.arange(-self.r, self.r + 1, dtype=np.float32)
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

    def _sample(self, img: np.ndarray, rx: np.ndarray, ry: np.ndarray) -> np.ndarray:
        """(Q, P) float32 samples of img under the warps whose rows are rx = [a11 a12 cx] and
        ry = [a21 a22 cy] (Q, 3), bilinear. An 8-bit frame is sampled as 8-bit: converting it to float
        for a few thousand samples costs more than the alignment, and rounding to a grey level is far
        below the noise of the contrast-stretched frames the tracker aligns."""
        out = cv2.remap(img, rx @ self._xy1t, ry @ self._xy1t, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        return out.astype(np.float32, copy=False)

    def _centre(self, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each row less its weighted mean, and the weighted norm of that: (Q, P), (Q,)."""
        v = v - (v @ self._wn)[:, None]
        return v, np.sqrt((v * v) @ self._w)

    def add(self, ids: np.ndarray, img: np.ndarray, uv: np.ndarray) -> None:
        """Templates for tracks `ids` at their query positions uv (Q, 2) in img (the image the tracker
        aligns); their warps start as the identity. Flat patches get none."""
        ids = np.asarray(ids, int)
        if len(ids) == 0:
            return
        self._ensure(int(ids.max()) + 1)
        f = img.astype(np.float32)  # the template at full precision: it is sampled once
        c = np.asarray(uv, np.float32)
        one, zero = np.ones((len(c), 1), np.float32), np.zeros((len(c), 1), np.float32)

        def at(dx, dy):
            return self._sample(f, np.hstack([one, zero, c[:, :1] + dx]), np.hstack([zero, one, c[:, 1:] + dy]))

        gx, gy = 0.5 * (at(1, 0) - at(-1, 0)), 0.5 * (at(0, 1) - at(0, -1))
        x, y = self._xy1[:, 0], self._xy1[:, 1]
        # ∂W/∂p at the identity for p = (a11, a12, tx, a21, a22, ty): x' = (1 + a11) x + a12 y + tx, …
        sd = np.stack([gx * x, gx * y, gx, gy * x, gy * y, gy], axis=1)  # (Q, 6, P)
        sd -= (sd @ self._wn)[..., None]  # the patch's offset is solved for: the residual has zero mean
        H = (sd * self._w) @ sd.transpose(0, 2, 1)
        ok = np.linalg.cond(H) < 1e7
        self._Hinv[ids[ok]] = np.linalg.inv(H[ok])
        t0, tn = self._centre(at(0, 0))
        self._g[ids] = np.stack([gx, gy], 1) * self._w
        self._tmpl[ids], self._tn[ids] = t0, np.maximum(tn, 1e-6)
        self._A[ids] = np.eye(2, dtype=np.float32)
        self._valid[ids] = ok

    def refine(self, ids: np.ndarray, img: np.ndarray, uv: np.ndarray, warps: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
        """Align the templates of tracks `ids` with img, starting at uv (Q, 2) and their last warps:
        (uv refined (Q, 2), accepted (Q,)); where not accepted, uv is returned unchanged. Accepted
        warps are kept per track for the next call; a pass in the other direction (backward tracking)
        keeps its own in `warps` (≥ max(ids) + 1, 2, 2), updated in place."""
        ids = np.asarray(ids, int)
        uv = np.asarray(uv, np.float32)
        out, acc = uv.copy(), np.zeros(len(ids), bool)
        if len(ids) == 0:
            return out, acc
        self._ensure(int(ids.max()) + 1)
        sel = np.flatnonzero(self._valid[ids] & np.all(np.isfinite(uv), axis=1))
        if len(sel) == 0:
            return out, acc
        tid = ids[sel]
        store = self._A if warps is None else warps
        g, Hinv, tmpl, tn = self._g[tid], self._Hinv[tid], self._tmpl[tid], self._tn[tid]
        rx = np.concatenate([store[tid, 0], uv[sel, :1]], 1).astype(np.float32)  # [a11 a12 cx]
        ry = np.concatenate([store[tid, 1], uv[sel, 1:]], 1).astype(np.float32)  # [a21 a22 cy]
        for _ in range(self.iters):
            # Exposure and shading change a patch by a gain and an offset: the warped patch is brought
            # to the template's before the residual is taken.
            cur, n = self._centre(self._sample(img, rx, ry))
            n = np.maximum(n, 1e-6)
            ncc = (cur * tmpl) @ self._w / (n * tn)  # before the last step, which moved < tol if accepted
            e = cur * (tn / n)[:, None] - tmpl
            # Σ w ∇T ∂W/∂p e without forming the steepest-descent images: ∂W/∂p is (x, y, 1) per axis.
            b = ((g * e[:, None, :]).reshape(2 * len(sel), -1) @ self._xy1).reshape(len(sel), 6)
            dp = (Hinv @ b[:, :, None])[:, :, 0]
            # Inverse composition W ← W ∘ W(Δp)⁻¹, W(Δp): x ↦ (I + D) x + d, (I + D)⁻¹ in closed form.
            m11, m12, m21, m22 = 1 + dp[:, 0], dp[:, 1], dp[:, 3], 1 + dp[:, 4]
            det = m11 * m22 - m12 * m21
            det = np.where(np.abs(det) > 1e-6, det, 1e-6)
            shift = []
            for r in (rx, ry):
                a1, a2 = r[:, 0].copy(), r[:, 1].copy()
                r[:, 0] = (a1 * m22 - a2 * m21) / det
                r[:, 1] = (a2 * m11 - a1 * m12) / det
                shift.append(r[:, 0] * dp[:, 2] + r[:, 1] * dp[:, 5])  # the new A times d
                r[:, 2] -= shift[-1]
            step = np.hypot(*shift)
            if step.max() < 0.1 * self.tol:
                break
        A = np.stack([rx[:, :2], ry[:, :2]], 1)
        c = np.stack([rx[:, 2], ry[:, 2]], 1)
        s_max, s_min = _singular_values2(A)
        good = ((step < self.tol) & (np.linalg.norm(c - uv[sel], axis=1) <= self.max_shift)
                & (s_max <= self.max_scale) & (s_min >= 1 / self.max_scale) & (ncc >= self.min_ncc)
                & np.all(np.isfinite(c), axis=1))
        out[sel[good]] = c[good]
        acc[sel[good]] = True
        store[tid[good]] = A[good]
        return out, acc


def _singular_values2(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(largest, smallest) singular values of (Q, 2, 2) matrices, in closed form."""
    a, b, c, d = A[:, 0, 0], A[:, 0, 1], A[:, 1, 0], A[:, 1, 1]
    s1 = np.hypot(a + d, c - b)
    s2 = np.hypot(a - d, c + b)
    return 0.5 * (s1 + s2), 0.5 * np.abs(s1 - s2)
