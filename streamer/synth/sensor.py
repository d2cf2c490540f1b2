"""Sensor model of an Azure-Kinect-like RGB-D camera.

Depth: axial noise σ(z) = 1.2 mm + 1.9 mm·(z − 0.4 m)² (the common Kinect model), millimetre
quantisation, range limits, no return at depth discontinuities (mixed pixels are filtered by the
driver), at grazing incidence, and on dark / specular / glass materials (the paper's metal and glass
cases), plus sparse random dropouts. RGB: auto-exposure that drifts and reacts to the scene,
vignetting, motion blur from camera motion (hard), signal-dependent noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .textures import value_noise

Z_MIN, Z_MAX = 0.25, 4.0


def depth_sigma(z: np.ndarray) -> np.ndarray:
    return 0.0012 + 0.0019 * (z - 0.4) ** 2


@dataclass
class SensorParams:
    edge_drop: float = 0.6  # probability of losing a pixel at a depth discontinuity
    edge_dilate: bool = False
    random_drop: float = 0.002
    grazing_cos: float = 0.12
    exposure_drift: float = 0.05  # relative std of the slow exposure drift
    exposure_react: float = 0.3  # how strongly auto-exposure compensates scene brightness
    blur_exposure: float = 0.0  # fraction of the frame interval the shutter is open (0: no blur)
    rgb_noise: float = 1.5  # grey levels at black


def params_for(preset: str) -> SensorParams:
    if preset == "hard":
        return SensorParams(
            edge_drop=0.9,
            edge_dilate=True,
            random_drop=0.005,
            grazing_cos=0.18,
            exposure_drift=0.12,
            exposure_react=0.5,
            blur_exposure=0.6,
            rgb_noise=2.5,
        )
    return SensorParams(blur_exposure=0.15)


class Sensor:
    def __init__(
        self,
        params: SensorParams,
        material_dropout: np.ndarray,
        size: tuple[int, int],
        fps: float,
        rng: np.random.Generator,
    ):
        self.p = params
        self.dropout = np.asarray(material_dropout, np.float32)
        self.W, self.H = size
        self.fps = fps
        self.rng = rng
        # blob field for material dropouts: a large tileable noise image, cropped at random each frame
        n = value_noise(rng, 512, (8, 16, 32, 64))
        self.blobs = cv2.resize(
            np.tile(n, (2, 2)), None, fx=max(1.0, self.W / 512), fy=max(1.0, self.W / 512)
        )
        y, x = np.mgrid[0 : self.H, 0 : self.W].astype(np.float32)
        r2 = ((x - self.W / 2) ** 2 + (y - self.H / 2) ** 2) / (0.25 * (self.W**2 + self.H**2))
        self.vignette = (1 - 0.22 * r2)[..., None].astype(np.float32)
        self.gain = 1.0
        self.drift = 0.0
        # white-noise banks, read at a random offset each frame (drawing 10⁶ normals per frame costs
        # more than rendering); offsets come from the seeded generator, so output stays deterministic
        pad = 64
        self._n1 = rng.standard_normal((self.H + pad, self.W + pad)).astype(np.float32)
        self._n3 = rng.standard_normal((self.H + pad, self.W + pad, 3)).astype(np.float32)
        self._u1 = rng.random((self.H + pad, self.W + pad)).astype(np.float32)
        self._pad = pad

    def _bank(self, bank: np.ndarray) -> np.ndarray:
        oy, ox = self.rng.integers(0, self._pad, 2)
        flip = self.rng.random() < 0.5
        b = bank[oy : oy + self.H, ox : ox + self.W]
        return b[::-1] if flip else b

    # -- depth
    def depth_mm(self, z: np.ndarray, material: np.ndarray, cos_in: np.ndarray) -> np.ndarray:
        rng = self.rng
        finite = np.isfinite(z)
        zc = np.where(finite, z, 0).astype(np.float32)
        noisy = zc + self._bank(self._n1) * depth_sigma(zc)
        valid = finite & (zc >= Z_MIN) & (zc <= Z_MAX)
        # discontinuities: a 4-neighbour differs by more than 2 cm + 3 % of the depth
        zp = np.where(finite, zc, 1e3)
        jump = np.zeros(z.shape, bool)
        tol = 0.02 + 0.03 * zc
        for dy, dx in ((0, 1), (1, 0)):
            a = zp[: zp.shape[0] - dy, : zp.shape[1] - dx]
            b = zp[dy:, dx:]
            j = np.abs(a - b) > tol[: zp.shape[0] - dy, : zp.shape[1] - dx]
            near_a = j & (a > b)  # the farther pixel of the pair is the mixed one, usually
            jump[: zp.shape[0] - dy, : zp.shape[1] - dx] |= near_a
            jump[dy:, dx:] |= j & (b >= a)
        if self.p.edge_dilate:
            jump = cv2.dilate(jump.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        valid &= ~(jump & (self._bank(self._u1) < self.p.edge_drop))
        valid &= cos_in >= self.p.grazing_cos
        # dark / specular / glass materials: blobs of missing depth covering `dropout` of their pixels
        drop = self.dropout[np.maximum(material, 0)] * (material >= 0)
        if np.any(drop > 0):
            oy = int(rng.integers(0, self.blobs.shape[0] - self.H))
            ox = int(rng.integers(0, self.blobs.shape[1] - self.W))
            field = self.blobs[oy : oy + self.H, ox : ox + self.W]
            valid &= ~(field < drop)
        valid &= self._bank(self._u1) >= self.p.random_drop
        mm = np.where(valid, np.round(noisy * 1000.0), 0)
        return np.clip(mm, 0, 65535).astype(np.uint16)

    # -- colour
    def rgb(self, color: np.ndarray, flow_px: np.ndarray | None) -> np.ndarray:
        """`color` linear RGB in [0, 1+]; `flow_px` the image motion (du, dv) over one frame interval."""
        rng = self.rng
        img = color * self.vignette
        if self.p.blur_exposure > 0 and flow_px is not None:
            L = self.p.blur_exposure * flow_px
            n = float(np.hypot(*L))
            if n > 1.0:
                k = int(np.ceil(n)) | 1
                ker = np.zeros((k, k), np.float32)
                c = k // 2
                d = L / n
                for s in np.linspace(-n / 2, n / 2, 2 * k):
                    x, y = int(round(c + d[0] * s)), int(round(c + d[1] * s))
                    ker[y, x] += 1
                img = cv2.filter2D(img, -1, ker / ker.sum(), borderType=cv2.BORDER_REFLECT)
        # auto exposure: a slow random drift plus a partial reaction to the scene's mean brightness
        self.drift = 0.97 * self.drift + self.p.exposure_drift * 0.25 * rng.standard_normal()
        mean = float(img.mean()) + 1e-3
        target = (0.45 / mean) ** self.p.exposure_react
        self.gain += 0.25 * (target - self.gain)
        out = img * np.float32(255.0 * self.gain * np.exp(self.drift))
        np.clip(out, 0, 255, out=out)
        # signal-dependent noise: read noise plus a shot-noise-like term growing with intensity
        out += self._bank(self._n3) * (np.float32(self.p.rgb_noise) + np.float32(0.012) * out)
        out += 0.5
        return np.clip(out, 0, 255).astype(np.uint8)
