"""Hand detection (paper §3.1): a binary hand mask H_t per frame, behind a small protocol.

Backends:
- `OracleHands`: the sequence's ground-truth masks (`Frame.hand_mask`; synthetic data has them).
- `SkinHands`: classical and CPU-only. A pixel is skin when it lies in the skin cluster of *both*
  YCrCb (chrominance, robust to brightness) and HSV (hue and saturation, which reject grey and
  unsaturated surfaces that YCrCb lets through); morphology removes speckle and fills the hand; a depth
  gate keeps only connected regions whose median depth is within arm's reach, which rejects skin-like
  surfaces further away (wood, cardboard, warm walls) — the main failure of colour detectors.
The paper uses a learned hand segmenter; learned backends plug in behind the same `HandDetector`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import cv2
import numpy as np

from estimator.frame import Frame


class HandDetector(Protocol):
    def __call__(self, frame: Frame) -> np.ndarray:
        """(H, W) bool hand mask of the frame."""
        ...


class OracleHands:
    """Ground-truth hand masks; a frame without one (a source that lost it) has no hand."""

    name = "oracle"

    def __call__(self, frame: Frame) -> np.ndarray:
        if frame.hand_mask is None:
            return np.zeros(frame.rgb.shape[:2], dtype=bool)
        return np.asarray(frame.hand_mask, dtype=bool)


@dataclass
class SkinParams:
    # YCrCb skin cluster (Chai & Ngan 1999, widened for shading and sensor white balance).
    cr: tuple[int, int] = (135, 180)
    cb: tuple[int, int] = (80, 130)
    # HSV (OpenCV: H in [0, 180), 2° per unit): skin hues are red-orange, 0°–28°; orange-brown wood,
    # cardboard and warm paint sit at 30°–45° with the same chrominance, and hue is what separates them.
    hue_max: int = 14  # hue in [0, hue_max] ∪ [180 − hue_wrap, 180)
    hue_wrap: int = 10
    sat: tuple[int, int] = (40, 160)
    val_min: int = 50
    # Morphology and regions.
    open_px: int = 3
    close_px: int = 9
    min_region: float = 0.001  # fraction of the image a connected region must cover
    max_regions: int = 2  # two hands at most
    # Depth gate: a region's median valid depth must lie in [near, far]; a region without valid depth
    # (hands very close to the sensor often have none) is kept only if it is large.
    near: float = 0.15
    far: float = 1.3
    no_depth_min_region: float = 0.01
    scale: float = 0.5  # work at this image scale (speed); the mask is returned at full size


class SkinHands:
    name = "skin"

    def __init__(self, params: SkinParams | None = None):
        self.p = params or SkinParams()
        k = self.p
        self._open = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k.open_px, k.open_px))
        self._close = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k.close_px, k.close_px))

    def skin_pixels(self, bgr_or_rgb: np.ndarray, is_rgb: bool = True) -> np.ndarray:
        """Per-pixel colour test (uint8 0/255), before morphology and the depth gate."""
        p = self.p
        code_y = cv2.COLOR_RGB2YCrCb if is_rgb else cv2.COLOR_BGR2YCrCb
        code_h = cv2.COLOR_RGB2HSV if is_rgb else cv2.COLOR_BGR2HSV
        ycc = cv2.cvtColor(bgr_or_rgb, code_y)
        hsv = cv2.cvtColor(bgr_or_rgb, code_h)
        m1 = cv2.inRange(ycc, (0, p.cr[0], p.cb[0]), (255, p.cr[1], p.cb[1]))
        m2 = cv2.inRange(hsv, (0, p.sat[0], p.val_min), (p.hue_max, p.sat[1], 255))
        m3 = cv2.inRange(hsv, (180 - p.hue_wrap, p.sat[0], p.val_min), (180, p.sat[1], 255))
        return cv2.bitwise_and(m1, cv2.bitwise_or(m2, m3))

    def __call__(self, frame: Frame) -> np.ndarray:
        p = self.p
        H, W = frame.rgb.shape[:2]
        if p.scale != 1.0:
            w, h = max(1, int(round(W * p.scale))), max(1, int(round(H * p.scale)))
            rgb = cv2.resize(frame.rgb, (w, h), interpolation=cv2.INTER_AREA)
            depth = cv2.resize(np.nan_to_num(frame.depth).astype(np.float32), (w, h),
                               interpolation=cv2.INTER_NEAREST)
        else:
            rgb, depth = frame.rgb, np.nan_to_num(frame.depth).astype(np.float32)
        m = self.skin_pixels(rgb)
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, self._open)
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, self._close)
        n, lab, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
        area_img = float(m.shape[0] * m.shape[1])
        keep: list[tuple[int, int]] = []
        for i in range(1, n):
            area = int(stats[i, cv2.CC_STAT_AREA])
            if area < p.min_region * area_img:
                continue
            x, y, bw, bh = stats[i, :4]
            sub = lab[y : y + bh, x : x + bw] == i
            d = depth[y : y + bh, x : x + bw][sub]
            d = d[d > 0]
            if len(d) < 0.1 * area:
                if area < p.no_depth_min_region * area_img:
                    continue
            else:
                z = float(np.median(d))
                if not (p.near <= z <= p.far):
                    continue
            keep.append((area, i))
        out = np.zeros(m.shape, dtype=np.uint8)
        for _, i in sorted(keep, reverse=True)[: p.max_regions]:
            out[lab == i] = 1
        if out.shape != (H, W):
            out = cv2.resize(out, (W, H), interpolation=cv2.INTER_NEAREST)
        return out.astype(bool)


def make_hand_detector(name: str, has_masks: bool, params: SkinParams | None = None) -> HandDetector:
    """`hands.detector`: auto (oracle when the source has ground-truth masks, else skin) | oracle | skin."""
    if name == "auto":
        name = "oracle" if has_masks else "skin"
    if name == "oracle":
        if not has_masks:
            raise ValueError("hands.detector=oracle: this sequence has no ground-truth hand masks "
                             "(choose skin or auto)")
        return OracleHands()
    if name == "skin":
        return SkinHands(params)
    raise ValueError(f"hands.detector: unknown {name!r} (auto | oracle | skin)")


_BORDER_DIST: dict[tuple[int, int], np.ndarray] = {}


def border_distance(shape: tuple[int, int]) -> np.ndarray:
    """(H, W) distance of each pixel to the image border, in units of the shorter side (cached)."""
    if shape not in _BORDER_DIST:
        H, W = shape
        r = np.minimum(np.arange(H)[:, None], np.arange(H)[::-1, None])
        c = np.minimum(np.arange(W)[None, :], np.arange(W)[None, ::-1])
        _BORDER_DIST[shape] = (np.minimum(r, c) / max(1, min(H, W))).astype(np.float32)
    return _BORDER_DIST[shape]


def hand_signal(mask: np.ndarray, min_area: float, min_reach: float = 0.0) -> bool:
    """d_t: the hand is visible when its mask covers at least `min_area` of the image and reaches at
    least `min_reach` (fraction of the shorter side) in from the image border. The second test tells a
    hand reaching into the scene from a forearm resting at the edge of the view between two
    interactions, which would otherwise join them into one (and usually over-long) segment."""
    if not mask.size or mask.mean() < min_area:
        return False
    return min_reach <= 0 or float(border_distance(mask.shape)[mask].max()) >= min_reach
