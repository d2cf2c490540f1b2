"""Procedural albedo textures (uint8 RGB, square) and the atlas the renderer samples them from.

Every texture is built so that it carries 2-D structure (wood knots, tile corners, print, blobs):
the front-end's Shi-Tomasi corners need corners, not only edges. "Flat" textures are the deliberate
exception: near-uniform paint, the paper's textureless cases.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

TEX = 384  # texels per texture side
PAD = 2  # border (wrapped or replicated) so bilinear sampling never bleeds into a neighbour


def value_noise(
    rng: np.random.Generator, size: int, octaves: tuple[int, ...] = (4, 8, 16, 32, 64)
) -> np.ndarray:
    """Fractal value noise in [0, 1], tileable (each octave's grid is wrapped before upsampling)."""
    out = np.zeros((size, size), np.float32)
    total = 0.0
    for k, cells in enumerate(octaves):
        g = rng.random((cells, cells)).astype(np.float32)
        g = np.pad(g, 1, mode="wrap")
        scale = size / cells
        up = cv2.resize(g, (int(round((cells + 2) * scale)),) * 2, interpolation=cv2.INTER_CUBIC)
        off = int(round(scale))
        up = up[off : off + size, off : off + size]
        w = 0.6**k
        out += w * up
        total += w
    out /= total
    lo, hi = np.percentile(out, [1, 99])
    return np.clip((out - lo) / max(hi - lo, 1e-6), 0, 1)


def _mix(c0, c1, t: np.ndarray) -> np.ndarray:
    c0 = np.asarray(c0, np.float32)
    c1 = np.asarray(c1, np.float32)
    return c0 + (c1 - c0) * t[..., None]


def _to_u8(img: np.ndarray) -> np.ndarray:
    return np.clip(img, 0, 255).astype(np.uint8)


def wood(rng, base=(150, 100, 60), dark=(95, 60, 32), size=TEX) -> np.ndarray:
    """Wood grain: distorted growth rings along one axis, fine fibres, and a few knots."""
    y, x = np.mgrid[0:size, 0:size].astype(np.float32) / size
    n = value_noise(rng, size)
    rings = 0.5 + 0.5 * np.sin(2 * np.pi * (x * rng.uniform(6, 12) + 2.5 * n))
    fib = value_noise(rng, size, (64, 128))
    t = 0.65 * rings**3 + 0.35 * fib
    img = _mix(base, dark, t)
    for _ in range(rng.integers(2, 5)):  # knots: dark elliptic blobs with rings around them
        cx, cy = rng.uniform(0.1, 0.9, 2)
        r = np.sqrt(((x - cx) / 0.035) ** 2 + ((y - cy) / 0.09) ** 2)
        knot = np.clip(1.3 - r, 0, 1) * (0.6 + 0.4 * np.cos(6 * r))
        img = img * (1 - 0.55 * knot[..., None])
    return _to_u8(img)


def noise_paint(rng, base, amp=18.0, size=TEX) -> np.ndarray:
    """Paint or plaster with blotchy low-frequency variation and speckle."""
    n = value_noise(rng, size) - 0.5
    speck = (rng.random((size, size)) < 0.004).astype(np.float32)
    speck = cv2.GaussianBlur(speck, (0, 0), 1.2) * 6
    img = np.asarray(base, np.float32) + amp * n[..., None] * 2 - 60 * speck[..., None]
    return _to_u8(img)


def flat(rng, base, size=TEX) -> np.ndarray:
    """Almost uniform lacquer: the textureless parts (very few Shi-Tomasi corners)."""
    n = value_noise(rng, size, (2, 4)) - 0.5
    return _to_u8(np.asarray(base, np.float32) + 4 * n[..., None])


def tiles(rng, base=(225, 225, 220), grout=(120, 120, 115), n_tiles=4, size=TEX) -> np.ndarray:
    """Square tiles with grout lines and per-tile tint: corners at every grout crossing."""
    img = np.empty((size, size, 3), np.float32)
    step = size // n_tiles
    for i in range(n_tiles):
        for j in range(n_tiles):
            tint = rng.uniform(-14, 14, 3)
            img[i * step : (i + 1) * step, j * step : (j + 1) * step] = np.asarray(base) + tint
    img += 10 * (value_noise(rng, size)[..., None] - 0.5)
    g = max(2, size // 96)
    for k in range(n_tiles):
        img[k * step : k * step + g] = grout
        img[:, k * step : k * step + g] = grout
    return _to_u8(img)


def checker(rng, c0, c1, n=6, size=TEX) -> np.ndarray:
    y, x = np.mgrid[0:size, 0:size] * n // size
    t = ((x + y) % 2).astype(np.float32)
    img = _mix(c0, c1, t) + 8 * (value_noise(rng, size)[..., None] - 0.5)
    return _to_u8(img)


def bricks(rng, base=(150, 70, 55), mortar=(190, 185, 175), size=TEX) -> np.ndarray:
    img = np.empty((size, size, 3), np.float32)
    rows, cols = 8, 4
    h, w = size // rows, size // cols
    for r in range(rows):
        off = (w // 2) * (r % 2)
        for c in range(-1, cols + 1):
            x0 = c * w + off
            tint = rng.uniform(-25, 25)
            img[r * h : (r + 1) * h, max(x0, 0) : max(min(x0 + w, size), 0)] = np.asarray(base) + tint
    img += 20 * (value_noise(rng, size)[..., None] - 0.5)
    g = max(2, size // 80)
    for r in range(rows):
        img[r * h : r * h + g] = mortar
        off = (w // 2) * (r % 2)
        for c in range(cols + 1):
            x0 = (c * w + off) % size
            img[r * h : (r + 1) * h, x0 : x0 + g] = mortar
    return _to_u8(img)


def brushed_metal(rng, base=(165, 168, 172), size=TEX) -> np.ndarray:
    """Brushed steel: streaks along one axis, a few scratches and rivets (for corners)."""
    streak = cv2.GaussianBlur(rng.random((size, size)).astype(np.float32), (0, 0), sigmaX=40, sigmaY=0.8)
    streak = (streak - streak.mean()) / (streak.std() + 1e-6)
    img = _to_u8(np.asarray(base, np.float32) + 6 * streak[..., None])
    for _ in range(rng.integers(4, 9)):
        cx, cy = rng.integers(10, size - 10, 2)
        cv2.circle(img, (int(cx), int(cy)), int(rng.integers(3, 6)), (70, 70, 75), -1)
    return img


def fabric(rng, base, size=TEX) -> np.ndarray:
    y, x = np.mgrid[0:size, 0:size].astype(np.float32)
    weave = 0.5 + 0.25 * np.sin(x * 0.9) + 0.25 * np.sin(y * 0.9)
    img = np.asarray(base, np.float32) * (0.8 + 0.3 * weave[..., None])
    img += 20 * (value_noise(rng, size)[..., None] - 0.5)
    return _to_u8(img)


_WORDS = [
    "FRAGILE",
    "LAB-023",
    "KEEP DRY",
    "ARCHIVE",
    "TOOLS",
    "SPARE",
    "B-17",
    "CAUTION",
    "FILES 2023",
    "SAMPLES",
    "CABLES",
    "STOCK",
    "No. 42",
    "PARTS",
    "CHEM",
    "OFFICE",
    "KITCHEN",
    "MISC",
]


def printed_label(rng, img: np.ndarray, n: int = 1, scale: float = 1.0) -> np.ndarray:
    """Print sticker labels onto a texture: white card, black text, a barcode, a coloured band."""
    img = img.copy()
    size = img.shape[0]
    for _ in range(n):
        w = int(size * rng.uniform(0.35, 0.55) * scale)
        h = int(w * rng.uniform(0.45, 0.65))
        x0 = int(rng.integers(size // 10, max(size - w - size // 10, size // 10 + 1)))
        y0 = int(rng.integers(size // 10, max(size - h - size // 10, size // 10 + 1)))
        paper = int(rng.uniform(225, 250))
        cv2.rectangle(img, (x0, y0), (x0 + w, y0 + h), (paper, paper, paper - 8), -1)
        band = tuple(int(c) for c in rng.integers(30, 220, 3))
        cv2.rectangle(img, (x0, y0), (x0 + w, y0 + h // 5), band, -1)
        word = _WORDS[int(rng.integers(len(_WORDS)))]
        fs = w / 160.0
        cv2.putText(
            img,
            word,
            (x0 + w // 14, y0 + int(h * 0.55)),
            cv2.FONT_HERSHEY_SIMPLEX,
            fs,
            (20, 20, 20),
            max(1, int(2 * fs)),
            cv2.LINE_AA,
        )
        bx = x0 + w // 14
        by0, by1 = y0 + int(h * 0.68), y0 + int(h * 0.92)
        while bx < x0 + w - w // 14:  # barcode bars of random width
            bw = int(rng.integers(1, 4))
            if rng.random() < 0.55:
                cv2.rectangle(img, (bx, by0), (bx + bw - 1, by1), (15, 15, 15), -1)
            bx += bw
    return img


def poster(rng, size=TEX) -> np.ndarray:
    """A wall poster / whiteboard: coloured shapes and lines of text on paper."""
    img = np.full((size, size, 3), int(rng.uniform(215, 245)), np.uint8)
    for _ in range(rng.integers(3, 7)):
        col = tuple(int(c) for c in rng.integers(20, 230, 3))
        kind = rng.integers(3)
        p = rng.integers(20, size - 20, 2)
        if kind == 0:
            cv2.circle(img, (int(p[0]), int(p[1])), int(rng.integers(10, 50)), col, -1)
        elif kind == 1:
            q = p + rng.integers(20, 90, 2)
            cv2.rectangle(img, (int(p[0]), int(p[1])), (int(q[0]), int(q[1])), col, -1)
        else:
            pts = rng.integers(10, size - 10, (3, 2)).astype(np.int32)
            cv2.fillPoly(img, [pts], col)
    for k in range(rng.integers(3, 7)):
        word = " ".join(_WORDS[int(i)] for i in rng.integers(len(_WORDS), size=2))
        cv2.putText(img, word, (15, 30 + 40 * k), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (30, 30, 40), 2, cv2.LINE_AA)
    return img


def skin(rng, tone, size=TEX) -> np.ndarray:
    n = value_noise(rng, size, (4, 8, 16)) - 0.5
    fine = value_noise(rng, size, (64, 128)) - 0.5
    img = np.asarray(tone, np.float32) * (1 + 0.10 * n[..., None] + 0.05 * fine[..., None])
    return _to_u8(img)


@dataclass
class Atlas:
    """All textures of a scene side by side (with padding) so one cv2.remap samples every pixel."""

    image: np.ndarray  # (rows*(TEX+2PAD), cols*(TEX+2PAD), 3) uint8
    origins: np.ndarray  # (n, 2) top-left texel (x, y) of texture k's interior
    size: int = TEX


class AtlasBuilder:
    def __init__(self) -> None:
        self._tex: list[tuple[np.ndarray, bool]] = []

    def add(self, tex: np.ndarray, wrap: bool = True) -> int:
        assert tex.shape == (TEX, TEX, 3), tex.shape
        self._tex.append((tex, wrap))
        return len(self._tex) - 1

    def build(self) -> Atlas:
        n = len(self._tex)
        cols = min(8, n)
        rows = (n + cols - 1) // cols
        cell = TEX + 2 * PAD
        img = np.zeros((rows * cell, cols * cell, 3), np.uint8)
        origins = np.zeros((n, 2), np.float32)
        for k, (tex, wrap) in enumerate(self._tex):
            r, c = divmod(k, cols)
            padded = np.pad(tex, ((PAD, PAD), (PAD, PAD), (0, 0)), mode="wrap" if wrap else "edge")
            img[r * cell : (r + 1) * cell, c * cell : (c + 1) * cell] = padded
            origins[k] = (c * cell + PAD, r * cell + PAD)
        return Atlas(img, origins)
