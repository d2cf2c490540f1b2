"""Query points on keyframes (paper §3.2).

1. A prompt grid around the hand: √P × √P points spread uniformly over the bounding box of the hand's
   tip (`hand_tip`: the far end of hand + forearm, the part that touches the object) grown by a margin,
   hand pixels excluded. The paper prompts MobileSAM with them.
2. Object masks near the hand from a `MaskSource`. Built in, without a network: `DepthMasks` — pixels
   whose depth lies within `dist_thresh` of the hand's depth (the object the hand touches is at the
   hand's depth; the far background is not), inside the neighbourhood of the hand, cut at depth
   discontinuities, split into connected regions; a region is an object mask when a prompt point falls
   on it and it touches the hand's neighbourhood (within `touch` px of the hand's tip). The paper's
   MobileSAM, prompted with the same grid, plugs in behind the same protocol (`estimator.masks_sam`,
   `queries.mask_source=mobilesam`).
3. Shi–Tomasi (GFTT) corners inside each mask, hand (dilated by `hands.dilate_kernel`) excluded, at most
   `max_feat_points` per mask. Corners within `min_distance` of a point already tracked are dropped: the
   online tracker keeps old queries alive, so re-querying the same texture would only duplicate tracks.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import cv2
import numpy as np

from estimator.config import QueriesConfig
from estimator.frame import Frame


def hand_bbox(hand_mask: np.ndarray) -> tuple[int, int, int, int] | None:
    """(x0, y0, x1, y1) inclusive, or None for an empty mask."""
    m = np.ascontiguousarray(hand_mask)
    x, y, w, h = cv2.boundingRect(m.view(np.uint8) if m.dtype == bool else m.astype(np.uint8))
    if w == 0:
        return None
    return x, y, x + w - 1, y + h - 1


def grow_box(box, margin: float, min_margin: int, W: int, H: int) -> tuple[int, int, int, int]:
    x0, y0, x1, y1 = box
    mx = max(min_margin, int(round(margin * (x1 - x0 + 1))))
    my = max(min_margin, int(round(margin * (y1 - y0 + 1))))
    return max(0, x0 - mx), max(0, y0 - my), min(W - 1, x1 + mx), min(H - 1, y1 + my)


def prompt_grid(hand_mask: np.ndarray, n_points: int = 25, margin: float = 0.5,
                min_margin: int = 20) -> np.ndarray:
    """Prompt points (P, 2) (u, v) on a uniform grid around the hand, not on it."""
    H, W = hand_mask.shape
    box = hand_bbox(hand_mask)
    if box is None:
        return np.zeros((0, 2), dtype=np.float32)
    x0, y0, x1, y1 = grow_box(box, margin, min_margin, W, H)
    g = max(1, int(round(np.sqrt(n_points))))
    us, vs = np.meshgrid(np.linspace(x0, x1, g), np.linspace(y0, y1, g))
    pts = np.stack([us.ravel(), vs.ravel()], axis=1)
    on_hand = hand_mask[np.rint(pts[:, 1]).astype(int), np.rint(pts[:, 0]).astype(int)]
    return pts[~on_hand].astype(np.float32)


def hand_tip(hand_mask: np.ndarray, depth: np.ndarray, d_min: float = 0.25, d_max: float = 3.0,
             reach: float = 0.15, min_px: int = 20) -> tuple[np.ndarray, float | None]:
    """The part of the hand mask that does the interacting, and its depth.

    A hand mask often includes the forearm, which in an ego-centric view runs from the image border
    towards the object, its bounding box covering half the image. The hand that touches the object is
    the arm's far end, so the tip is the mask's pixels within `reach` of its far depth (the 90th
    percentile of its valid depths, the fingers being a small part of hand + arm). Without enough
    valid depth the whole mask is returned, depth None.
    """
    box = hand_bbox(hand_mask)
    if box is None:
        return hand_mask, None
    # On the mask's bounding box, grown by the 5×5 kernels' reach: the same pixels, a fraction of the
    # image's work (the keyframe's share of the query stage).
    H, W = hand_mask.shape
    x0, y0, x1, y1 = max(0, box[0] - 3), max(0, box[1] - 3), min(W, box[2] + 4), min(H, box[3] + 4)
    tip, z = _tip(hand_mask[y0:y1, x0:x1], depth[y0:y1, x0:x1], d_min, d_max, reach, min_px)
    out = np.zeros((H, W), dtype=bool)
    out[y0:y1, x0:x1] = tip
    return out, z


def _tip(hand_mask: np.ndarray, depth: np.ndarray, d_min: float, d_max: float, reach: float,
         min_px: int) -> tuple[np.ndarray, float | None]:
    # One hand at a time: the largest connected region (a second hand, or a false detection far away,
    # would otherwise pull the "far end" onto itself).
    n, lab, stats, _ = cv2.connectedComponentsWithStats(hand_mask.astype(np.uint8), connectivity=8)
    if n > 2:
        hand_mask = lab == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    d = np.nan_to_num(depth)
    # Depth statistics away from the mask's outline, where depth mixes hand and background.
    core = cv2.erode(hand_mask.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    z = d[core if core.sum() >= min_px else hand_mask]
    z = z[(z >= d_min) & (z <= d_max)]
    if len(z) < min_px:
        return hand_mask, None
    z_far = float(np.percentile(z, 98))
    # Select on the core too: a detected mask a pixel too wide has a rim of background depth all along
    # the arm, which would otherwise join the tip wherever the background is as far as the hand.
    if core.sum() < min_px:
        core = hand_mask
    tip_core = core & (d >= z_far - reach) & (d <= d_max)
    if tip_core.sum() < min_px:
        return hand_mask, None
    tip = cv2.dilate(tip_core.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool) & hand_mask
    return tip, float(np.median(d[tip_core]))


class MaskSource(Protocol):
    def __call__(self, frame: Frame, hand_mask: np.ndarray, prompts: np.ndarray) -> list[np.ndarray]:
        """Object masks (each (H, W) bool) near the hand, one per object hit by a prompt."""
        ...


@dataclass
class DepthMasks:
    """Depth-connected regions at the hand's depth, touching the prompts (see module docstring)."""

    dist_thresh: float = 0.2  # m
    d_min: float = 0.25
    d_max: float = 3.0
    roi_margin: float = 1.0  # neighbourhood of the hand: its box grown by this × its size
    roi_min_margin: int = 40  # px
    edge_rel: float = 0.03  # depth step between neighbours (× depth) that separates two surfaces
    edge_abs: float = 0.01  # m
    min_area: int = 100  # px
    snap: int = 3  # a prompt within this many px of a region selects it
    touch: int = 12  # px: a selected region must come this close to the hand

    def __call__(self, frame: Frame, hand_mask: np.ndarray, prompts: np.ndarray) -> list[np.ndarray]:
        H, W = hand_mask.shape
        box = hand_bbox(hand_mask)
        if box is None or len(prompts) == 0:
            return []
        x0, y0, x1, y1 = grow_box(box, self.roi_margin, self.roi_min_margin, W, H)
        d = np.nan_to_num(frame.depth[y0 : y1 + 1, x0 : x1 + 1]).astype(np.float32, copy=False)
        hand = hand_mask[y0 : y1 + 1, x0 : x1 + 1]
        valid = (d >= self.d_min) & (d <= self.d_max)
        hz = d[hand & valid]
        if len(hz) < 10:  # hand without depth (too close, or masked out): use the prompts' depths
            pu = np.rint(prompts[:, 0]).astype(int) - x0
            pv = np.rint(prompts[:, 1]).astype(int) - y0
            pz = d[pv, pu]
            hz = pz[(pz >= self.d_min) & (pz <= self.d_max)]
            if len(hz) == 0:
                return []
        z_hand = float(np.median(hz))
        cand = valid & ~hand & (np.abs(d - z_hand) <= self.dist_thresh)
        # Cut at depth discontinuities: a pixel whose right or lower neighbour is at a different depth.
        tol = np.maximum(self.edge_abs, self.edge_rel * d)
        edge = np.zeros_like(cand)
        edge[:, :-1] |= np.abs(np.diff(d, axis=1)) > tol[:, :-1]
        edge[:-1, :] |= np.abs(np.diff(d, axis=0)) > tol[:-1, :]
        cand &= ~edge
        n, lab, stats, _ = cv2.connectedComponentsWithStats(cand.astype(np.uint8), connectivity=4)
        if n <= 1:
            return []
        # Regions hit by a prompt (snapped: a prompt off every region takes the largest label within
        # `snap` px, so prompts on a region's edge pixels still count).
        hit = set()
        r = self.snap
        for u, v in np.rint(prompts).astype(int):
            ul, vl = u - x0, v - y0
            if 0 <= ul < lab.shape[1] and 0 <= vl < lab.shape[0]:
                k = lab[vl, ul] or lab[max(0, vl - r) : vl + r + 1, max(0, ul - r) : ul + r + 1].max()
                if k > 0:
                    hit.add(int(k))
        # ... and touching the hand's neighbourhood: a region that a prompt hits but the hand does not
        # reach (the floor beside the forearm, a wall behind) is not what the hand is operating.
        near = cv2.dilate(hand.astype(np.uint8), np.ones((2 * self.touch + 1,) * 2, np.uint8)).astype(bool)
        touching = set(np.unique(lab[near & (lab > 0)]).tolist())
        masks = []
        for k in sorted(hit & touching):
            if stats[k, cv2.CC_STAT_AREA] < self.min_area:
                continue
            m = np.zeros((H, W), dtype=bool)
            m[y0 : y1 + 1, x0 : x1 + 1] = lab == k
            masks.append(m)
        return masks


def make_mask_source(cfg: QueriesConfig, d_min: float, d_max: float, device: str = "auto") -> MaskSource:
    """`queries.mask_source`: depth | mobilesam (the extra `artistream[mobilesam]` and queries.sam_checkpoint;
    `device` is `models.device`)."""
    if cfg.mask_source == "depth":
        return DepthMasks(dist_thresh=cfg.dist_thresh, d_min=d_min, d_max=d_max)
    if cfg.mask_source == "mobilesam":
        # Imported here: the source pulls in torch and the optional `mobile_sam` package.
        from estimator.masks_sam import MaskFilter, SamMasks

        return SamMasks(cfg.sam_checkpoint, device,
                        MaskFilter(dist_thresh=cfg.dist_thresh, d_min=d_min, d_max=d_max))
    raise ValueError(f"queries.mask_source: unknown {cfg.mask_source!r} (depth | mobilesam)")


def depth_edges(depth: np.ndarray, radius: int, rel: float = 0.02, abs_m: float = 0.01) -> np.ndarray:
    """Pixels within `radius` of a depth discontinuity or of missing depth. A discontinuity is where
    the depth range over a 3×3 neighbourhood exceeds `abs_m` + `rel`·z: a step, not the slope of a
    tilted plane (which changes by millimetres from one pixel to the next even at grazing angles)."""
    d = np.ascontiguousarray(depth, dtype=np.float32)
    k3 = np.ones((3, 3), np.uint8)
    hi, lo = cv2.dilate(d, k3), cv2.erode(d, k3)
    edge = ((lo <= 0) | (hi - lo > abs_m + rel * hi)).astype(np.uint8)
    return cv2.dilate(edge, cv2.getStructuringElement(cv2.MORPH_RECT, (2 * radius + 1,) * 2)).astype(bool)


GFTT_BLOCK = 5  # px: the corner detector's neighbourhood
# Corner strength kept, relative to the mask's strongest corner. A drawer front's label or barcode can
# be a hundred times stronger than its paint's grain, and at 0.01 the grain gave a handful of corners
# where it tracks well enough for forty; the `max_points` strongest are taken either way.
GFTT_QUALITY = 0.001


def gftt_in_mask(
    gray: np.ndarray, mask: np.ndarray, max_points: int, quality: float = GFTT_QUALITY, min_distance: float = 5.0,
    block_size: int = GFTT_BLOCK,
) -> np.ndarray:
    """Shi–Tomasi corners (N, 2) inside `mask`, computed on the mask's bounding box only (speed)."""
    box = hand_bbox(mask)
    if box is None or max_points <= 0:
        return np.zeros((0, 2), dtype=np.float32)
    x0, y0, x1, y1 = box
    pad = block_size
    H, W = gray.shape
    xa, ya, xb, yb = max(0, x0 - pad), max(0, y0 - pad), min(W, x1 + pad + 1), min(H, y1 + pad + 1)
    sub = np.ascontiguousarray(gray[ya:yb, xa:xb])
    msub = mask[ya:yb, xa:xb].astype(np.uint8)
    if sub.shape[0] < 3 or sub.shape[1] < 3:
        return np.zeros((0, 2), dtype=np.float32)
    c = cv2.goodFeaturesToTrack(sub, maxCorners=int(max_points), qualityLevel=quality,
                                minDistance=min_distance,
                                mask=msub, blockSize=block_size)
    if c is None:
        return np.zeros((0, 2), dtype=np.float32)
    return c.reshape(-1, 2) + np.array([xa, ya], dtype=np.float32)


@dataclass
class Queries:
    points: np.ndarray  # (Q, 2) float32 (u, v) new query points
    prompts: np.ndarray  # (P, 2)
    masks: list[np.ndarray] = field(default_factory=list)


class QuerySelector:
    def __init__(self, cfg: QueriesConfig, dilate_kernel: int = 5, d_min: float = 0.25, d_max: float = 3.0,
                 mask_source: MaskSource | None = None, min_distance: float = 6.0, edge_margin: int = 3,
                 patch_radius: int = 5):
        self.cfg = cfg
        self.mask_source = mask_source or make_mask_source(cfg, d_min, d_max)
        self.min_distance = float(min_distance)
        self._patch_radius = int(patch_radius)  # the trackers' appearance patch (LK's ZNCC, recovery)
        self.d_min, self.d_max = float(d_min), float(d_max)
        k = max(1, int(dilate_kernel))
        self._dilate = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
        self._erode = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * edge_margin + 1,) * 2)
        # `select` filters the masks' bounding box grown by the farthest any step looks (depth_edges'
        # radius + 1, the erosion's and the hand dilation's radii, GFTT's block): the same corners as on
        # the whole image, at a fraction of its cost.
        self._roi_pad = max(self._patch_radius + 1, int(edge_margin), k // 2, GFTT_BLOCK) + 1

    def select(self, frame: Frame, gray: np.ndarray, hand_mask: np.ndarray, budget: int,
               existing_uv: np.ndarray | None = None) -> Queries:
        """New queries for a keyframe: at most `budget` (what is left of `max_queries`)."""
        empty = np.zeros((0, 2), dtype=np.float32)
        if budget <= 0:  # nothing wanted: not even the hand's tip (milliseconds a keyframe at 640×480)
            return Queries(empty, empty)
        # Prompts and masks come from the hand's tip (not the forearm); all of the hand is excluded.
        tip, _ = hand_tip(hand_mask, frame.depth, self.d_min, self.d_max)
        prompts = prompt_grid(tip, self.cfg.prompt_points)
        if len(prompts):
            on_hand = hand_mask[np.rint(prompts[:, 1]).astype(int), np.rint(prompts[:, 0]).astype(int)]
            prompts = prompts[~on_hand]
        if len(prompts) == 0:
            return Queries(empty, prompts)
        masks = self.mask_source(frame, tip, prompts)
        boxes = [b for b in map(hand_bbox, masks) if b is not None]
        if not boxes:
            return Queries(empty, prompts, masks)
        H, W = hand_mask.shape
        pad = self._roi_pad
        x0, y0 = max(0, min(b[0] for b in boxes) - pad), max(0, min(b[1] for b in boxes) - pad)
        x1, y1 = min(W, max(b[2] for b in boxes) + pad + 1), min(H, max(b[3] for b in boxes) + pad + 1)
        roi = (slice(y0, y1), slice(x0, x1))
        hand_d = cv2.dilate(hand_mask[roi].astype(np.uint8), self._dilate).astype(bool)
        # Away from depth edges (inside the masks too: a drawer's top edge against the cabinet, a handle):
        # a patch straddling two surfaces holds no point of either — it changes as soon as they move
        # apart, and the corner detector likes it best. Depth is also unreliable there.
        smooth = ~depth_edges(frame.depth[roi], self._patch_radius)
        pts = []
        for m in masks:
            # Away from the mask's outline: it runs along depth edges, where corners are silhouettes
            # (they slide along the edge as the view changes) and depth is unreliable.
            inner = cv2.erode(m[roi].astype(np.uint8), self._erode).astype(bool)
            c = gftt_in_mask(gray[roi], inner & smooth & ~hand_d, self.cfg.max_feat_points,
                             min_distance=self.min_distance)
            c += np.array([x0, y0], dtype=np.float32)
            if len(c):
                pts.append(c)
        if not pts:
            return Queries(empty, prompts, masks)
        P = np.concatenate(pts).astype(np.float32)
        # Masks may overlap (a MobileSAM source): drop corners that repeat one already taken.
        P = _thin(P, self.min_distance)
        if existing_uv is not None and len(existing_uv):
            ex = existing_uv[np.all(np.isfinite(existing_uv), axis=1)]
            if len(ex):
                d2 = ((P[:, None, :] - ex[None, :, :]) ** 2).sum(-1).min(axis=1)
                P = P[d2 >= self.min_distance**2]
        return Queries(P[:budget], prompts, masks)


def _thin(P: np.ndarray, r: float) -> np.ndarray:
    if len(P) < 2:
        return P
    d2 = ((P[:, None, :] - P[None, :, :]) ** 2).sum(-1)
    keep = np.ones(len(P), dtype=bool)
    for i in range(len(P)):
        if keep[i]:
            close = d2[i] < r * r
            close[: i + 1] = False
            keep &= ~close
    return P[keep]
