"""Decoding of the image files the sources read; a damaged file raises FrameError (kind "corrupt"), an
absent one FrameError (kind "missing")."""

from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np

from streamer.errors import FrameError, InputError

_STAMP = re.compile(r"(\d+)$")
_PNG = b"\x89PNG\r\n\x1a\n"
_PNG_END = b"IEND\xaeB`\x82"  # the IEND chunk and its (constant) CRC


def stamp_of(path: Path) -> int | None:
    """The trailing digits of a file stem (`..._<nanoseconds>`), or None; InputError when they do not
    fit in 64 bits."""
    m = _STAMP.search(path.stem)
    if not m:
        return None
    digits = m.group(1)
    if len(digits.lstrip("0")) > 19 or int(digits) >= 2**63:
        raise InputError(f"{path}: the timestamp {digits[:24]}{'...' if len(digits) > 24 else ''} in the "
                         "file name does not fit in 64 bits (expected nanoseconds)")
    return int(digits)


def _damage(data: bytes) -> str | None:
    """Why a JPEG or PNG is cut short, else None: libjpeg decodes a truncated JPEG with only a warning
    (the rest of the image grey), so the end markers are checked before decoding."""
    end = data.rstrip(b"\0")  # some writers pad files with zero bytes
    if data.startswith(b"\xff\xd8") and not end.endswith(b"\xff\xd9"):
        return "truncated JPEG: no end-of-image marker"
    if data.startswith(_PNG) and not end.endswith(_PNG_END):
        return "truncated PNG: no IEND chunk at the end"
    return None


def _decode(path: Path, flags: int, what: str) -> np.ndarray:
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        raise FrameError(f"{path}: {what} file is missing", kind="missing") from None
    except (OSError, ValueError) as e:
        raise FrameError(f"{path}: cannot read {what} ({getattr(e, 'strerror', None) or e})") from None
    damage = _damage(data)
    if damage:
        raise FrameError(f"{path}: cannot decode {what} ({damage})")
    image = cv2.imdecode(np.frombuffer(data, np.uint8), flags) if data else None
    if image is None:
        raise FrameError(f"{path}: cannot decode {what}")
    return image


def read_rgb(path: Path) -> np.ndarray:
    return cv2.cvtColor(_decode(path, cv2.IMREAD_COLOR, "image"), cv2.COLOR_BGR2RGB)


def read_depth(path: Path, scale: float) -> np.ndarray:
    """A 16-bit depth PNG → float32 metres (`scale` units per metre: 1000 Arti4D, 5000 TUM); 0 = invalid."""
    raw = _decode(path, cv2.IMREAD_UNCHANGED, "depth image")
    if raw.ndim != 2 or raw.dtype != np.uint16:
        raise FrameError(f"{path}: depth must be a single-channel 16-bit PNG, got {raw.dtype} {raw.shape}")
    return raw.astype(np.float32) / np.float32(scale)


def read_mask(path: Path, shape: tuple[int, int] | None = None) -> np.ndarray:
    """A hand mask (> 127: hand); FrameError when it is not `shape` (H, W), the colour image's size."""
    raw = _decode(path, cv2.IMREAD_GRAYSCALE, "mask")
    if shape is not None and raw.shape != tuple(shape):
        raise FrameError(f"{path}: mask is {raw.shape[1]}x{raw.shape[0]}, the colour image "
                         f"{shape[1]}x{shape[0]}")
    return raw > 127


def check_shapes(rgb_path: Path, depth_path: Path, rgb: np.ndarray, depth: np.ndarray,
                 size: tuple[int, int] | None) -> None:
    if rgb.shape[:2] != depth.shape:
        (h, w), (dh, dw) = rgb.shape[:2], depth.shape
        raise FrameError(f"{depth_path}: depth is {dw}x{dh}, the colour image {Path(rgb_path).name} {w}x{h}")
    if size is not None and (rgb.shape[1], rgb.shape[0]) != size:
        raise FrameError(f"{rgb_path}: image is {rgb.shape[1]}x{rgb.shape[0]}, camera_info says {size[0]}x{size[1]}")
