"""A tiny layered RGB-D scene with an exact ground truth, for the front-end's tests (not a test file).

World = the camera frame of frame 0 (x right, y down, z forward). Three fronto-parallel layers, nearest
wins: a textured wall (z = 1.5 m), a textured drawer front (z = 1.2 m) sliding along +x, and a
skin-coloured hand (z = 1.1 m) that holds the drawer's handle while it is present (or, while it rests,
hangs in view in free space at z = 0.5 m, the drawer still; the drawer may close again). The camera translates
slowly, so every layer moves in the image. Everything is analytic: the world point under each pixel, its
layer (labels: 0 wall, 1 drawer, 255 hand) and where a point of any layer is in any frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from estimator.frame import Frame

WALL_Z, DRAWER_Z, HAND_Z, HAND_REST_Z = 1.5, 1.2, 1.1, 0.5
SKIN_RGB = np.array([222.0, 170.0, 138.0])


def _noise_texture(seed: int, size: int = 1024) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = np.zeros((size, size), np.float32)
    for cell, amp in ((64, 0.5), (16, 0.3), (4, 0.2)):
        base = rng.random((size // cell + 1, size // cell + 1)).astype(np.float32)
        img += amp * cv2.resize(base, (size, size), interpolation=cv2.INTER_CUBIC)
    img = (img - img.min()) / (img.max() - img.min())
    return img


@dataclass
class Scene:
    W: int = 320
    H: int = 240
    n: int = 100
    hand_on: tuple[int, int] = (20, 69)  # frames with the hand, inclusive
    move: tuple[int, int] = (26, 64)  # frames over which the drawer opens
    travel: float = 0.2  # m
    cam_speed: float = 0.002  # m/frame along x
    seed: int = 0
    rest: tuple[int, int] | None = None  # frames the hand lets go and hangs in view, inclusive
    move_back: tuple[int, int] | None = None  # frames over which the drawer closes again

    def __post_init__(self):
        f = 0.95 * self.W
        self.K = np.array([[f, 0, (self.W - 1) / 2], [0, f, (self.H - 1) / 2], [0, 0, 1.0]])
        self._tex_wall = _noise_texture(self.seed)
        self._tex_drawer = _noise_texture(self.seed + 1)
        self.drawer0 = np.array([-0.35, -0.17, 0.15, 0.17])  # x0, y0, x1, y1 at s = 0

    # -- ground truth -----------------------------------------------------------------------------
    def slide(self, t: int) -> float:
        def ramp(a, b):
            s = np.clip((t - a) / max(1, b - a), 0.0, 1.0)
            return 3 * s**2 - 2 * s**3

        back = ramp(*self.move_back) if self.move_back else 0.0
        return float(self.travel * (ramp(*self.move) - back))

    def T_wc(self, t: int) -> np.ndarray:
        T = np.eye(4)
        T[0, 3] = self.cam_speed * t
        T[1, 3] = 0.01 * np.sin(0.1 * t)
        return T

    def hand_visible(self, t: int) -> bool:
        return self.hand_on[0] <= t <= self.hand_on[1]

    def resting(self, t: int) -> bool:
        return self.rest is not None and self.rest[0] <= t <= self.rest[1]

    def hand_z(self, t: int) -> float:
        return HAND_REST_Z if self.resting(t) else HAND_Z

    def hand_centre(self, t: int) -> np.ndarray:
        if self.resting(t):  # below and right of the view's centre, clear of the border
            return np.array([self.T_wc(t)[0, 3] + 0.1, 0.08])
        x0, y0, x1, y1 = self.drawer0
        s = self.slide(t)
        # Enter from the right and leave the same way: 5 frames of approach/retreat.
        a, b = self.hand_on
        k = min(t - a, b - t, 5) / 5.0
        return np.array([x1 - 0.05 + s + (1 - k) * 0.25, 0.0])

    def point_at(self, label: int, p0_w: np.ndarray, t0: int, t: int) -> np.ndarray:
        """Where the world point p0_w of layer `label` seen at frame t0 is at frame t."""
        if label == 1:
            return p0_w + np.array([self.slide(t) - self.slide(t0), 0, 0])
        return p0_w

    # -- rendering --------------------------------------------------------------------------------
    def _rays(self, t):
        u, v = np.meshgrid(np.arange(self.W, dtype=np.float64), np.arange(self.H, dtype=np.float64))
        xn = (u - self.K[0, 2]) / self.K[0, 0]
        yn = (v - self.K[1, 2]) / self.K[1, 1]
        c = self.T_wc(t)[:3, 3]
        return xn, yn, c

    def render(self, t: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """rgb (H, W, 3) uint8, depth (H, W) float32, labels (H, W) uint8, world points (H, W, 3)."""
        xn, yn, c = self._rays(t)

        def hit(Z):
            s = Z - c[2]
            return c[0] + s * xn, c[1] + s * yn

        wx, wy = hit(WALL_Z)
        depth = np.full(xn.shape, WALL_Z - c[2])
        labels = np.zeros(xn.shape, np.uint8)
        P = np.stack([wx, wy, np.full_like(wx, WALL_Z)], -1)
        g = cv2.remap(self._tex_wall, (wx * 400 + 512).astype(np.float32),
                      (wy * 400 + 512).astype(np.float32), cv2.INTER_LINEAR)
        rgb = np.stack([60 + 120 * g, 70 + 110 * g, 90 + 100 * g], -1)  # bluish-grey wall
        s = self.slide(t)
        dx, dy = hit(DRAWER_Z)
        x0, y0, x1, y1 = self.drawer0
        on = (dx >= x0 + s) & (dx <= x1 + s) & (dy >= y0) & (dy <= y1)
        gd = cv2.remap(self._tex_drawer, ((dx - s) * 500 + 512).astype(np.float32),
                       (dy * 500 + 512).astype(np.float32), cv2.INTER_LINEAR)
        drawer_rgb = np.stack([110 + 100 * gd, 90 + 80 * gd, 40 + 40 * gd], -1)  # wood-ish
        rgb[on] = drawer_rgb[on]
        depth[on] = DRAWER_Z - c[2]
        labels[on] = 1
        P[on] = np.stack([dx, dy, np.full_like(dx, DRAWER_Z)], -1)[on]
        if self.hand_visible(t):
            hx, hy = hit(self.hand_z(t))
            cx, cy = self.hand_centre(t)
            r2 = ((hx - cx) / 0.07) ** 2 + ((hy - cy) / 0.045) ** 2
            arm = (hx > cx) & (np.abs(hy - cy) < 0.03)  # forearm out of the right edge
            hand = (r2 <= 1.0) | arm
            shade = 0.85 + 0.15 * np.clip(1 - r2, 0, 1)
            rgb[hand] = (SKIN_RGB[None] * shade[hand, None])
            depth[hand] = self.hand_z(t) - c[2]
            labels[hand] = 255
            P[hand] = np.stack([hx, hy, np.full_like(hx, self.hand_z(t))], -1)[hand]
        rng = np.random.default_rng(1000 * self.seed + t)
        rgb = np.clip(rgb + rng.normal(0, 1.5, rgb.shape), 0, 255).astype(np.uint8)
        return rgb, depth.astype(np.float32), labels, P

    def frame(self, t: int, with_mask: bool = True) -> Frame:
        rgb, depth, labels, _ = self.render(t)
        return Frame(t, t / 15.0, rgb, depth, self.K, self.T_wc(t), (labels == 255) if with_mask else None)
