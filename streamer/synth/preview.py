"""Small PNGs of one generated frame (RGB, colour-mapped depth, hand mask) for the README."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from .truth import frame_stems, read_cues


def pick_frame(seq_dir: Path) -> int:
    """A frame in the middle of the first interaction whose hand mask is clearly visible."""
    seq_dir = Path(seq_dir)
    stems = frame_stems(seq_dir)
    best, best_px = len(stems) // 2, -1
    for start, end, _ in read_cues(seq_dir)[:2]:
        for i in range(start + (end - start) // 3, start + 2 * (end - start) // 3 + 1, 2):
            m = cv2.imread(str(seq_dir / "hand_masks" / f"{stems[i]}.png"), cv2.IMREAD_GRAYSCALE)
            px = int(np.count_nonzero(m))
            if px > best_px:
                best, best_px = i, px
        if best_px > 0:
            break
    return best


def write_preview(seq_dir: Path, out_dir: Path, index: int | None = None, width: int = 320) -> list[Path]:
    seq_dir, out_dir = Path(seq_dir), Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    stems = frame_stems(seq_dir)
    i = pick_frame(seq_dir) if index is None else index
    rgb = cv2.imread(str(seq_dir / "rgb" / f"{stems[i]}.jpg"))
    depth = cv2.imread(str(seq_dir / "depth" / f"{stems[i]}.png"), cv2.IMREAD_UNCHANGED)
    mask = cv2.imread(str(seq_dir / "hand_masks" / f"{stems[i]}.png"), cv2.IMREAD_GRAYSCALE)
    scale = width / rgb.shape[1]
    size = (width, int(round(rgb.shape[0] * scale)))
    z = depth.astype(np.float32) / 1000.0
    zc = cv2.applyColorMap(np.clip((z - 0.3) / 3.2 * 255, 0, 255).astype(np.uint8), cv2.COLORMAP_TURBO)
    zc[depth == 0] = 0  # invalid depth in black
    out = []
    for name, img, interp in (
        ("synth_rgb.png", rgb, cv2.INTER_AREA),
        ("synth_depth.png", zc, cv2.INTER_NEAREST),
        ("synth_hand_mask.png", mask, cv2.INTER_NEAREST),
    ):
        p = out_dir / name
        cv2.imwrite(str(p), cv2.resize(img, size, interpolation=interp), [cv2.IMWRITE_PNG_COMPRESSION, 9])
        out.append(p)
    return out
