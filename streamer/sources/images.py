"""Decoding of the image files the sources read; corrupt files raise FrameError."""

from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np

from streamer.errors import FrameError

_STAMP = re.compile(r"(\d+)$")


def stamp_of(path: Path) -> int | None:
    """The trailing digits of a file stem (`..._<nanoseconds>`), or None."""
    m = _STAMP.search(path.stem)
    return int(m.group(1)) if m else None


def read_rgb(path: Path) -> np.ndarray:
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise FrameError(f"{path}: cannot decode image")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def read_depth(path: Path, scale: float) -> np.ndarray:
    """A 16-bit depth PNG → float32 metres (`scale` units per metre: 1000 Arti4D, 5000 TUM); 0 = invalid."""
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise FrameError(f"{path}: cannot decode depth image")
    if raw.ndim != 2 or raw.dtype != np.uint16:
        raise FrameError(f"{path}: depth must be a single-channel 16-bit PNG, got {raw.dtype} {raw.shape}")
    return raw.astype(np.float32) / np.float32(scale)


def read_mask(path: Path) -> np.ndarray:
    raw = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if raw is None:
        raise FrameError(f"{path}: cannot decode mask")
    return raw > 127


def check_shapes(path: Path, rgb: np.ndarray, depth: np.ndarray, size: tuple[int, int] | None) -> None:
    if rgb.shape[:2] != depth.shape:
        (h, w), (dh, dw) = rgb.shape[:2], depth.shape
        raise FrameError(f"{path}: rgb {w}x{h} and depth {dw}x{dh} differ")
    if size is not None and (rgb.shape[1], rgb.shape[0]) != size:
        raise FrameError(f"{path}: image is {rgb.shape[1]}x{rgb.shape[0]}, camera_info says {size[0]}x{size[1]}")
