"""The classical hand detector (`SkinHands`): CPU-only, stateful over one stream.

Colour alone cannot tell a hand from light wood, cardboard or warm paint (same hue and chrominance), so
colour only proposes and geometry decides, with cues that hold for real hands as well as rendered ones:

1. colour: the skin cluster of both YCrCb and HSV, then a per-sequence (hue, saturation) model that
   removes the colours of this scene's skin-coloured surfaces (learnt from confident detections and
   from skin-coloured pixels away from them);
2. depth cut: skin-coloured pixels on the far side of a depth discontinuity are removed, which
   separates a hand from the surface it is in front of;
3. occlusion: a hand occludes what is behind it, so most of its outline (image border excluded) is the
   near side of a discontinuity; a cabinet front is continuous with, or behind, part of its
   surroundings;
4. scenery (with camera poses): a region whose surface a past frame saw at the same place in the world
   is fixed scenery; a new region must move; last frame's hand keeps its identity through weaker
   evidence, but not through staying fixed for long;
5. a region touching a skin-coloured surface with no depth step is split at the surface's plane.

All sizes are in pixels of a fixed working resolution (`work_px`), so the detector behaves the same at
any input size. The paper uses a learned hand segmenter; this is the backend that needs no weights.

One module, over the usual 400 lines, because it is one detector: the five cues share one per-stream
state (past frames, last frame's hand, the colour model) and one parameter set (`SkinParams`).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import cv2
import numpy as np

from estimator.frame import Frame


@dataclass
class SkinParams:
    """`SkinHands`' thresholds; sizes in pixels of the working resolution (`work_px`)."""

    # YCrCb skin cluster (Chai & Ngan 1999, widened for shading and sensor white balance).
    cr: tuple[int, int] = (135, 180)
    cb: tuple[int, int] = (80, 130)
    # HSV (OpenCV: H in [0, 180), 2° per unit): skin hues are red-orange, about 0°–28°. The window is
    # wider (36°) so that blurred and highlighted skin stays in; the orange-brown wood, cardboard and warm
    # paint it also lets in are for the geometric tests and the colour model to reject.
    hue_max: int = 18  # hue in [0, hue_max] ∪ [180 − hue_wrap, 180)
    hue_wrap: int = 10
    sat: tuple[int, int] = (40, 160)
    val_min: int = 50
    # Working resolution: the image is resized so that its shorter side has `work_px` pixels, and every
    # size below is in working pixels — the detector behaves the same at any input resolution.
    work_px: int = 120
    open_px: int = 3
    close_px: int = 7
    min_region: float = 0.001  # fraction of the image a connected region must cover
    max_regions: int = 2  # two hands at most
    # Occlusion test. A depth step is a discontinuity when it exceeds step_abs + step_rel·z (the
    # Kinect driver's own mixed-pixel rule). Skin-coloured pixels on the far side of a discontinuity
    # within cut_px are removed, which separates a hand from the skin-coloured surface it is in front of;
    # a region is a hand when at least `occluding` of its outline (image border excluded) lies on the
    # near side of a discontinuity within near_px: a hand or arm is in front of whatever is around it,
    # a cabinet front or a wall is continuous with, or behind, at least part of its surroundings.
    step_abs: float = 0.02
    step_rel: float = 0.03
    cut_px: int = 2
    near_px: int = 3
    occluding: float = 0.5
    # Scenery test (needs camera poses): a region whose surface, moved into the frame `static_lag`
    # frames back with the relative camera pose, lands on the depth seen there (within the step rule)
    # for at least `static_frac` of `static_samples` sampled pixels is fixed in the world while the camera
    # moves — a skin-coloured object, not a hand. A region that continues last frame's hand (`_overlap`
    # at least `keep_overlap`) may be fixed for up to `hold_still` frames (a hand holding still, or a
    # forearm sliding along itself, looks fixed) and needs only `hold_occluding`.
    static_lag: int = 8
    static_min_lag: int = 3
    static_frac: float = 0.5
    static_samples: int = 300
    keep_overlap: float = 0.5
    hold_still: int = 40  # frames
    hold_occluding: float = 0.25  # the occlusion a region continuing last frame's hand needs
    known_min: float = 0.8  # below this fraction of the outline with depth outside, the occlusion test is unsure
    moving: float = 0.3  # an unsure region qualifies if at most this fraction of it is fixed in the world
    # Plane split (see `split_off_plane`).
    plane_iters: int = 40
    plane_frac: float = 0.4
    split_min: float = 0.01  # fraction of the image a rejected region must cover to be split
    # Adaptive colour model (see `colour_model_mask`): learnt per sequence, it takes out the skin-coloured
    # surfaces of this scene that never behave like a hand, before regions are formed.
    adapt: bool = True
    adapt_bins_h: int = 180  # OpenCV hue units of 2°
    adapt_bins_s: int = 16
    adapt_occluding: float = 0.8  # a hand region this occluding teaches the hand histogram
    adapt_ratio: float = 1.5
    adapt_spread: float = 1.0  # bins
    adapt_known: float = 0.3  # hand colours: (smoothed) hand histogram above this share of its peak
    adapt_min_p: float = 0.002
    adapt_mass: float = 2000.0  # pixels
    adapt_decay: float = 0.98
    # Depth gate: a region's median valid depth must lie in [near, far]; a region without valid depth
    # (hands nearer than the sensor's range have none) is kept only if it is large and continues a hand.
    near: float = 0.15
    far: float = 1.3
    no_depth_min_region: float = 0.01


_CROSS = np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], np.uint8)


def _square(r: int) -> np.ndarray:
    return np.ones((2 * r + 1, 2 * r + 1), np.uint8)


class SkinHands:
    """The classical detector (see the module docstring). One instance per stream; a frame index that
    does not increase starts a new stream (`reset`)."""

    name = "skin"

    def __init__(self, params: SkinParams | None = None):
        self.p = params or SkinParams()
        k = self.p
        self._open = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k.open_px, k.open_px))
        self._close = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k.close_px, k.close_px))
        self.last_regions: list[dict] = []  # diagnostics of the last frame's candidate regions
        # (frame index, working-resolution depth, its 3x3 min / max, T_wc) of recent frames
        self._past: deque[tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = deque(
            maxlen=max(1, self.p.static_lag))
        self._prev_hand: np.ndarray | None = None  # last frame's hand mask at working resolution
        self._prev_index: int | None = None
        self._first = 0  # first frame index of the stream
        self._still = 0  # consecutive frames in which a kept hand region was fixed in the world
        self._still_now = False
        self._rng = np.random.default_rng(0)
        # the per-sequence colour model: (hue, saturation) histograms of hand and of background
        self._hh = np.zeros((self.p.adapt_bins_h, self.p.adapt_bins_s), np.float32)
        self._hb = np.zeros_like(self._hh)

    def skin_pixels(self, bgr_or_rgb: np.ndarray, is_rgb: bool = True) -> np.ndarray:
        """Per-pixel colour test (uint8 0/255), before morphology and the depth tests."""
        p = self.p
        code_y = cv2.COLOR_RGB2YCrCb if is_rgb else cv2.COLOR_BGR2YCrCb
        code_h = cv2.COLOR_RGB2HSV if is_rgb else cv2.COLOR_BGR2HSV
        ycc = cv2.cvtColor(bgr_or_rgb, code_y)
        hsv = cv2.cvtColor(bgr_or_rgb, code_h)
        m1 = cv2.inRange(ycc, (0, p.cr[0], p.cb[0]), (255, p.cr[1], p.cb[1]))
        m2 = cv2.inRange(hsv, (0, p.sat[0], p.val_min), (p.hue_max, p.sat[1], 255))
        m3 = cv2.inRange(hsv, (180 - p.hue_wrap, p.sat[0], p.val_min), (180, p.sat[1], 255))
        return cv2.bitwise_and(m1, cv2.bitwise_or(m2, m3))

    def depth_cut(self, z: np.ndarray) -> np.ndarray:
        """Pixels to cut out of the skin mask, from depth z (0 = invalid): valid pixels with a much nearer
        valid pixel within cut_px (the far side of an occluding edge: whatever a hand is in front of),
        and invalid pixels between a near and a far one (the sensor drops mixed pixels at discontinuities)."""
        p = self.p
        valid = z > 0
        big = np.float32(1e6)
        zmin = cv2.erode(np.where(valid, z, big).astype(np.float32), _square(p.cut_px))
        zmax = cv2.dilate(z, _square(p.cut_px))
        tol = p.step_abs + p.step_rel * zmin
        far = valid & (z - zmin > tol)
        gap = ~valid & (zmin < big) & (zmax - zmin > tol)
        return far | gap

    def outline_occlusion(self, region: np.ndarray, z: np.ndarray) -> tuple[int, int, int]:
        """(outline, known, occluding) pixel counts of a region's outline (image border excluded): `known`
        has a valid depth outside the region within near_px, `occluding` a much farther one (the region
        is the near side of a discontinuity there)."""
        p = self.p
        r = p.near_px
        ys, xs = np.nonzero(region)
        y0, y1 = max(0, ys.min() - r), min(region.shape[0], ys.max() + r + 1)
        x0, x1 = max(0, xs.min() - r), min(region.shape[1], xs.max() + r + 1)
        reg = region[y0:y1, x0:x1].astype(np.uint8)
        zr = z[y0:y1, x0:x1]
        out = (zr > 0) & (reg == 0)
        z_out = np.where(out, zr, 0).astype(np.float32)
        zmax = cv2.dilate(z_out, _square(r))
        known = cv2.dilate(out.astype(np.uint8), _square(r)) > 0
        inner = cv2.erode(reg, _CROSS, borderType=cv2.BORDER_REPLICATE)
        outline = (reg > 0) & (inner == 0)
        H, W = region.shape
        if y0 == 0:
            outline[0, :] = False
        if y1 == H:
            outline[-1, :] = False
        if x0 == 0:
            outline[:, 0] = False
        if x1 == W:
            outline[:, -1] = False
        kn = outline & known & (zr > 0)
        occl = kn & (zmax - zr > p.step_abs + p.step_rel * zr)
        return int(outline.sum()), int(kn.sum()), int(occl.sum())

    def world_static(self, region: np.ndarray, z: np.ndarray, K: np.ndarray, T_wc: np.ndarray | None,
                     index: int) -> float:
        """Fraction of the region's sampled surface points that a past frame saw at the same place in
        the world (NaN when there is no pose or no past frame at least static_min_lag frames back)."""
        p = self.p
        past = [q for q in self._past if index - q[0] >= p.static_min_lag and q[4] is not None]
        if T_wc is None or not past:
            return float("nan")
        v, u = np.nonzero(region & (z > 0))
        if len(v) < 10:
            return float("nan")
        if len(v) > p.static_samples:
            pick = self._rng.choice(len(v), p.static_samples, replace=False)
            v, u = v[pick], u[pick]
        zz = z[v, u].astype(np.float64)
        X = np.stack([(u - K[0, 2]) / K[0, 0] * zz, (v - K[1, 2]) / K[1, 1] * zz, zz])
        # The oldest past frame (most motion) that saw most of the region's points in its view; with a
        # fast camera near a hand the oldest ones may not have.
        for _, _, zlo, zhi, T0 in past:
            T = np.linalg.solve(T0, T_wc)  # this camera → past camera
            Y = T[:3, :3] @ X + T[:3, 3:4]
            ok = Y[2] > p.near
            uu = np.rint(K[0, 0] * Y[0] / np.where(ok, Y[2], 1) + K[0, 2]).astype(int)
            vv = np.rint(K[1, 1] * Y[1] / np.where(ok, Y[2], 1) + K[1, 2]).astype(int)
            ok &= (uu >= 0) & (uu < z.shape[1]) & (vv >= 0) & (vv < z.shape[0])
            if ok.sum() < max(10, 0.5 * len(v)):
                continue
            zp, lo, hi = Y[2][ok], zlo[vv[ok], uu[ok]], zhi[vv[ok], uu[ok]]
            tol = p.step_abs + p.step_rel * zp
            same = (hi > 0) & (zp >= lo - tol) & (zp <= hi + tol)
            return float(same.mean())
        return float("nan")

    @staticmethod
    def _overlap(region: np.ndarray, prev: np.ndarray | None) -> float:
        """How much the region continues last frame's hand: the share of it that the hand covered, or,
        for a region at most twice the hand's size (a hand the camera approaches grows fast), the share
        of the hand it covers. A hand that merges with a large surface does not pass its identity on."""
        if prev is None or not prev.any():
            return 0.0
        both = float(np.count_nonzero(prev[region]))
        n_reg, n_prev = np.count_nonzero(region), np.count_nonzero(prev)
        share = both / max(1, n_reg)
        return max(share, both / n_prev) if n_reg <= 2 * n_prev else share

    def _judge(self, region: np.ndarray, depth: np.ndarray, K: np.ndarray, frame: Frame,
               prev: np.ndarray | None, area_img: float) -> dict:
        """Is this skin-coloured region a hand? Its outline must occlude, its depth be within reach, and
        (with poses) it must not be fixed in the world, unless it continues last frame's hand."""
        p = self.p
        area = int(region.sum())
        d = depth[region]
        d = d[d > 0]
        n_ol, n_kn, n_occ = self.outline_occlusion(region, depth)
        occl = n_occ / n_kn if n_kn else float("nan")
        z = float(np.median(d)) if len(d) >= 0.1 * area else float("nan")
        occludes = bool(n_kn and occl >= p.occluding)
        # Where depth is missing around much of the outline (a hand in front of a black or glossy
        # surface), the occlusion test has too little to go on.
        unsure = n_kn < p.known_min * n_ol
        held = self._overlap(region, prev)
        static = float("nan")
        posed = frame.T_wc is not None
        if np.isnan(z):
            # Hardly any depth in the region: a hand nearer than the sensor's minimum range (skin is not
            # one of the dark or glossy materials that return nothing) — kept if it continues last
            # frame's hand and is large.
            ok = held >= p.keep_overlap and area >= p.no_depth_min_region * area_img
        elif not p.near <= z <= p.far:
            ok = False
        elif held >= p.keep_overlap:
            # Last frame's hand: it keeps its identity through a weaker occlusion (blur, the hand
            # pressing on a surface), but not through staying fixed in the world for long — a hand may
            # hold still for a moment, a part that was moved and left (a door swung open) stays still.
            ok = occludes or unsure or occl >= p.hold_occluding
            if ok and posed:
                static = self.world_static(region, depth, K, frame.T_wc, frame.index)
                if static >= p.static_frac:  # not for long
                    ok = self._still < p.hold_still
                    self._still_now = True
        elif not posed:
            ok = occludes
        elif occludes:
            # A new region must prove that it moves in the world. One that cannot be compared with the
            # past (stream start, a part of the scene the camera has just turned to) waits for a later
            # frame, unless nearly all of its outline occludes (an arm entering the view).
            static = self.world_static(region, depth, K, frame.T_wc, frame.index)
            if np.isnan(static):
                ok = occl >= p.adapt_occluding and not unsure and frame.index - self._first >= p.static_lag
            else:
                ok = static < p.static_frac
        elif unsure:  # little depth around it: it must clearly move in the world
            static = self.world_static(region, depth, K, frame.T_wc, frame.index)
            ok = static <= p.moving
        else:
            ok = False
        return {"area": area / area_img, "occluding": float(occl) if n_kn else 0.0,
                "known": n_kn / max(1, n_ol), "z": z, "static": static, "held": held, "hand": bool(ok)}

    def split_off_plane(self, region: np.ndarray, z: np.ndarray, K: np.ndarray,
                        area_img: float) -> list[np.ndarray]:
        """The parts of a region that lie in front of its dominant plane (RANSAC on sampled pixels;
        inliers within the step rule), as connected regions of at least min_region. Empty when no plane
        holds `plane_frac` of the region."""
        p = self.p
        v, u = np.nonzero(region & (z > 0))
        if len(v) < 50:
            return []
        if len(v) > p.static_samples:
            pick = self._rng.choice(len(v), p.static_samples, replace=False)
            vs, us = v[pick], u[pick]
        else:
            vs, us = v, u
        zs = z[vs, us].astype(np.float64)
        X = np.stack([(us - K[0, 2]) / K[0, 0] * zs, (vs - K[1, 2]) / K[1, 1] * zs, zs], 1)
        tol = p.step_abs + p.step_rel * zs
        # All hypotheses at once: planes through random point triples, scored by their inlier counts.
        tri = X[self._rng.integers(0, len(X), (p.plane_iters, 3))]
        nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        ln = np.linalg.norm(nrm, axis=1)
        good = ln > 1e-9
        if not good.any():
            return []
        nrm = nrm[good] / ln[good, None]
        off = -np.einsum("ij,ij->i", nrm, tri[good, 0])
        flip = off < 0  # orient each normal so that the camera centre is on the positive side
        nrm[flip], off[flip] = -nrm[flip], -off[flip]
        counts = (np.abs(X @ nrm.T + off) < tol[:, None]).sum(0)
        k = int(np.argmax(counts))
        if counts[k] < p.plane_frac * len(X):
            return []
        best = (nrm[k], off[k])
        nrm, off = best
        zz = z[v, u].astype(np.float64)
        Xa = np.stack([(u - K[0, 2]) / K[0, 0] * zz, (v - K[1, 2]) / K[1, 1] * zz, zz], 1)
        front = Xa @ nrm + off > p.step_abs + p.step_rel * zz
        rest = np.zeros(region.shape, np.uint8)
        rest[v[front], u[front]] = 255
        rest = cv2.morphologyEx(rest, cv2.MORPH_OPEN, self._open)
        n, lab, stats, _ = cv2.connectedComponentsWithStats(rest, connectivity=8)
        return [lab == i for i in range(1, n) if stats[i, cv2.CC_STAT_AREA] >= p.min_region * area_img]

    def colour_model_mask(self, hsv: np.ndarray) -> np.ndarray:
        """uint8 0/255: pixels whose colour the per-sequence model does not call background. A colour is
        background when the background histogram holds it `adapt_ratio` times more often than the hand
        histogram (both normalised) and at least `adapt_min_p`; unseen colours pass. All pass until the
        hand model has `adapt_mass` pixels."""
        p = self.p
        if self._hh.sum() < p.adapt_mass or self._hb.sum() <= 0:
            return np.full(hsv.shape[:2], 255, np.uint8)
        # Hue and saturation of a hand spread under blur, shading and exposure changes: the hand
        # histogram is smoothed over neighbouring bins, so that only colours well away from it go.
        ph = cv2.GaussianBlur(self._hh, (0, 0), p.adapt_spread, borderType=cv2.BORDER_CONSTANT)
        ph /= max(1e-9, float(ph.sum()))
        pb = self._hb / self._hb.sum()
        lut = np.where((pb > p.adapt_ratio * ph) & (pb > p.adapt_min_p), 0.0, 255.0).astype(np.float32)
        bp = cv2.calcBackProject([hsv], [0, 1], lut, [0, 180, 0, 256], 1)
        return bp

    def update_colour_model(self, hsv: np.ndarray, cand: np.ndarray, hand: np.ndarray,
                            sure: np.ndarray) -> None:
        """Hand histogram from the interior of confidently detected hands; background histogram from the
        skin-coloured pixels away from any detected hand whose colour the hand model does not know.
        Each decays by `adapt_decay` per update, so the model follows lighting and leaves a mistake
        behind."""
        p = self.p
        nb = (p.adapt_bins_h, p.adapt_bins_s)
        if sure.any():
            inner = cv2.erode(sure, _square(1))
            if inner.any():
                hh = cv2.calcHist([hsv], [0, 1], inner, nb, [0, 180, 0, 256])
                self._hh = p.adapt_decay * self._hh + hh
        near_hand = cv2.dilate(hand, _square(p.near_px)) > 0
        bg = (cand & ~near_hand).astype(np.uint8)
        if bg.any() and self._hh.sum() >= p.adapt_mass:
            # A hand the detector missed (at rest, blurred) would teach the model to remove itself:
            # colours at the core of the hand model are never learnt as background.
            ph = cv2.GaussianBlur(self._hh, (0, 0), p.adapt_spread, borderType=cv2.BORDER_CONSTANT)
            lut = np.where(ph > p.adapt_known * ph.max(), 0.0, 1.0).astype(np.float32)
            bg &= cv2.calcBackProject([hsv], [0, 1], lut, [0, 180, 0, 256], 1)
        if bg.any():
            hb = cv2.calcHist([hsv], [0, 1], bg, nb, [0, 180, 0, 256])
            self._hb = p.adapt_decay * self._hb + hb

    def reset(self) -> None:
        self._past.clear()
        self._prev_hand = None
        self._prev_index = None
        self._still = 0
        self._hh[:] = 0
        self._hb[:] = 0

    def __call__(self, frame: Frame) -> np.ndarray:
        p = self.p
        if self._prev_index is not None and frame.index <= self._prev_index:
            self.reset()  # a new stream
        if self._prev_index is None:
            self._first = frame.index
        H, W = frame.rgb.shape[:2]
        s = p.work_px / min(H, W)
        w, h = max(1, int(round(W * s))), max(1, int(round(H * s)))
        depth = np.asarray(frame.depth, dtype=np.float32)
        if (w, h) != (W, H):
            rgb = cv2.resize(frame.rgb, (w, h), interpolation=cv2.INTER_AREA)
            depth = cv2.resize(depth, (w, h), interpolation=cv2.INTER_NEAREST)
        else:
            rgb = frame.rgb
        depth = np.nan_to_num(depth, nan=0.0, posinf=0.0, neginf=0.0)
        K = np.asarray(frame.K, dtype=np.float64).copy()
        K[0] *= w / W
        K[1] *= h / H
        prev = self._prev_hand
        if prev is not None and prev.any():  # the hand moves between frames, fast in a fast camera
            prev = cv2.dilate(prev.astype(np.uint8), _square(p.near_px)) > 0
        m = self.skin_pixels(rgb)
        hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV) if p.adapt else None
        if p.adapt:
            cand = m.copy()
            m = cv2.bitwise_and(m, self.colour_model_mask(hsv))
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, self._open)
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, self._close)
        m[self.depth_cut(depth)] = 0
        n, lab, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
        area_img = float(h * w)
        keep: list[tuple[int, int]] = []
        masks: list[np.ndarray] = []
        confident: list[bool] = []
        self.last_regions = []
        self._still_now = False
        todo = [(lab == i, True) for i in range(1, n) if stats[i, cv2.CC_STAT_AREA] >= p.min_region * area_img]
        while todo:
            region, may_split = todo.pop()
            info = self._judge(region, depth, K, frame, prev, area_img)
            self.last_regions.append(info)
            if info["hand"]:
                keep.append((int(region.sum()), len(masks)))
                masks.append(region)
                confident.append(info["occluding"] >= p.adapt_occluding and info["known"] >= p.known_min)
            elif may_split and region.sum() >= p.split_min * area_img:
                # A hand touching a skin-coloured surface (a palm on a wooden door) joins it in one
                # region with no depth step at the contact: take out the region's dominant plane and
                # judge what stands in front of it on its own.
                todo += [(r, False) for r in self.split_off_plane(region, depth, K, area_img)]
        out = np.zeros(m.shape, dtype=np.uint8)
        sure = np.zeros(m.shape, dtype=np.uint8)
        for _, i in sorted(keep, reverse=True)[: p.max_regions]:
            out[masks[i]] = 1
            if confident[i]:
                sure[masks[i]] = 255
        if p.adapt:
            self.update_colour_model(hsv, cand > 0, out, sure)
        self._prev_hand = out.astype(bool)
        self._prev_index = frame.index
        self._still = self._still + 1 if self._still_now else 0
        if frame.T_wc is not None:
            valid = depth > 0
            lo = cv2.erode(np.where(valid, depth, np.float32(1e6)).astype(np.float32), _square(1))
            self._past.append((frame.index, depth, lo, cv2.dilate(depth, _square(1)),
                               np.asarray(frame.T_wc, dtype=np.float64)))
        if out.shape != (H, W):
            out = cv2.resize(out, (W, H), interpolation=cv2.INTER_NEAREST)
        return out.astype(bool)
