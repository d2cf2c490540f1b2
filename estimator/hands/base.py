"""What every hand detector shares: the `HandDetector` protocol, the hand signal d_t and the contact c_t.

A detector turns a frame into a binary hand mask H_t (paper §3.1); the front-end reduces the mask to
d_t (`hand_signal`) and segments interactions on its moving average, and, with `segments.mode=contact`,
to the contact signal c_t (`hand_contact`) that splits an interval where the hand lets go and stays.
A new backend (the oracle, the classical skin detector, a learned segmenter) implements the protocol
and is added to `estimator.hands.make_hand_detector`.
"""

from __future__ import annotations

from typing import Protocol

import cv2
import numpy as np

from estimator.frame import Frame


class HandDetector(Protocol):
    """A hand detector: called once per frame, in stream order. It may keep state over a stream (the
    skin detector does); a frame index that does not increase starts a new stream."""

    name: str  # the `hands.detector` value that selects it

    def __call__(self, frame: Frame) -> np.ndarray:
        """(H, W) bool hand mask of the frame."""
        ...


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
    if not mask.size or np.count_nonzero(mask) / mask.size < min_area:  # a bool mean costs 10 times more
        return False
    return min_reach <= 0 or float(border_distance(mask.shape)[mask].max()) >= min_reach


TIP_SHARE = 0.2  # of the hand's pixels, furthest from the forearm's entry: the grasp point
TIP_PIXELS = 4000  # hand pixels sampled per frame: a median over the tip needs no more
CONTACT_GAP = 0.35  # m: scene depth this close to the hand's tip is within the hand's reach
CONTACT_RING = 0.04  # m: width of the band around the tip whose depth is compared
CONTACT_SHARE = 0.05  # of the band's valid depth within CONTACT_GAP: the hand is at a surface
CONTACT_MIN_PIXELS = 10  # valid depth pixels on the tip and on the band, each, to tell at all
CONTACT_WIDTH = 160  # px: the contact test runs on the image subsampled to about this width


def hand_tip(mask: np.ndarray) -> np.ndarray:
    """Flat pixel indices of the hand's tip, where it grasps. A hand mask usually holds the forearm
    too, which enters at the image border and pivots about the elbow: the tip is the TIP_SHARE of the
    mask's pixels furthest from where it touches the border (the whole mask when it does not),
    sampled down to about TIP_PIXELS."""
    H, W = mask.shape
    idx = np.flatnonzero(mask)
    if len(idx) > TIP_PIXELS:
        idx = idx[:: len(idx) // TIP_PIXELS]
    u, v = idx % W, idx // W
    border = (u <= 1) | (v <= 1) | (u >= W - 2) | (v >= H - 2)
    if border.any():
        far = np.hypot(u - u[border].mean(), v - v[border].mean())
        idx = idx[far >= np.quantile(far, 1.0 - TIP_SHARE)]
    return idx


def hand_contact(mask: np.ndarray, depth: np.ndarray, K: np.ndarray, d_min: float, d_max: float) -> bool | None:
    """c_t: whether the hand is at a surface, touching it or within reach — the scene's depth in a
    CONTACT_RING band around the hand's tip lies within CONTACT_GAP of the tip's own depth on at least
    CONTACT_SHARE of the band. A hand held in free space (resting between two interactions) has the
    scene far behind it all round. The test is loose on purpose: a hand pulling a drawer hides the front
    it holds, and around it the camera sees the drawer's inside and the carcass 10-30 cm further back.
    None where it cannot be told: no hand, or too little valid depth on the tip or around it (a glass or
    black front)."""
    s = max(1, mask.shape[1] // CONTACT_WIDTH)  # a 4 cm band needs no finer image
    mask, depth = mask[::s, ::s], depth[::s, ::s]
    idx = hand_tip(mask)
    if len(idx) < CONTACT_MIN_PIXELS:
        return None
    H, W = mask.shape
    z = depth.reshape(-1)[idx]
    z = z[(z >= d_min) & (z <= d_max)]
    if len(z) < CONTACT_MIN_PIXELS:
        return None
    z_tip = float(np.median(z))
    r = max(2, int(np.ceil(K[0, 0] / s * CONTACT_RING / z_tip)))
    u, v = idx % W, idx // W
    u0, v0 = max(int(u.min()) - r, 0), max(int(v.min()) - r, 0)
    u1, v1 = min(int(u.max()) + r + 1, W), min(int(v.max()) + r + 1, H)
    tip = np.zeros((v1 - v0, u1 - u0), np.uint8)
    tip[v - v0, u - u0] = 1
    band = cv2.dilate(tip, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)))
    hand = cv2.dilate(mask[v0:v1, u0:u1].astype(np.uint8), np.ones((3, 3), np.uint8))
    z_band = depth[v0:v1, u0:u1][(band > 0) & (hand == 0)]
    z_band = z_band[(z_band >= d_min) & (z_band <= d_max)]
    if len(z_band) < CONTACT_MIN_PIXELS:
        return None
    return bool(np.mean(np.abs(z_band - z_tip) < CONTACT_GAP) >= CONTACT_SHARE)
