"""Small PNGs of one generated frame (RGB, colour-mapped depth, hand mask) for the documentation."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from .truth import frame_stems, load_axes, read_cues


def pick_frame(seq_dir: Path) -> int:
    """A frame of the first interactions in which both the hand and much of the moving part show:
    the largest part area among frames where the hand covers at least 0.5 % of the image."""
    seq_dir = Path(seq_dir)
    stems = frame_stems(seq_dir)
    names = list(load_axes(seq_dir))
    best, best_score = len(stems) // 2, -1.0
    for start, end, obj in read_cues(seq_dir)[:3]:
        k = names.index(obj) + 1 if obj in names else None
        for i in range(start + (end - start) // 4, start + 3 * (end - start) // 4 + 1, 2):
            lab = cv2.imread(str(seq_dir / "labels" / f"{stems[i]}.png"), cv2.IMREAD_UNCHANGED)
            hand = np.mean(lab == 255)
            score = float(np.mean(lab == k)) if k is not None else hand
            if hand > 0.005 and score > best_score:
                best, best_score = i, score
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
    lo, hi = np.percentile(z[depth > 0], [2, 98]) if np.any(depth > 0) else (0.3, 3.5)
    zc = cv2.applyColorMap(
        np.clip((z - lo) / max(hi - lo, 0.1) * 255, 0, 255).astype(np.uint8), cv2.COLORMAP_TURBO
    )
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
