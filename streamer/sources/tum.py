"""The TUM RGB-D benchmark layout: rgb.txt, depth.txt, groundtruth.txt (TUM trajectory, the optical
centre of the colour camera in the world), depth PNGs at 5000 units per metre."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from estimator.frame import Frame
from streamer.errors import FrameError, InputError
from streamer.formats import read_text, read_tum
from streamer.sources.base import GroundTruth
from streamer.sources.images import check_shapes, read_depth, read_rgb

log = logging.getLogger(__name__)

DEPTH_SCALE = 5000.0
ASSOCIATION_S = 0.02  # the benchmark's associate.py default max difference
POSE_TOLERANCE_S = 0.02

# Factory intrinsics of the benchmark's Kinects (the ROS default for unknown sequences).
INTRINSICS = {"freiburg1": (517.3, 516.5, 318.6, 255.3), "freiburg2": (520.9, 521.0, 325.1, 249.7),
              "freiburg3": (535.4, 539.2, 320.1, 247.6), None: (525.0, 525.0, 319.5, 239.5)}


def _read_list(path: Path) -> list[tuple[float, Path]]:
    if not path.is_file():
        raise InputError(f"{path}: missing (expected the TUM RGB-D layout)")
    out = []
    for n, line in enumerate(read_text(path).splitlines(), 1):
        if not line.strip() or line.startswith("#"):
            continue
        parts = line.split()
        try:
            t = float(parts[0])
            out.append((t, path.parent / parts[1]))
        except (ValueError, IndexError):
            raise InputError(f"{path}:{n}: expected 'timestamp filename', got {line!r}") from None
        if not np.isfinite(t):
            raise InputError(f"{path}:{n}: timestamp {parts[0]!r} is not finite")
    return sorted(out, key=lambda x: x[0])


def _associate(a: list[tuple[float, Path]], b: list[tuple[float, Path]], max_dt: float):
    """Greedy one-to-one association by time difference, as the benchmark's associate.py does: each
    entry of `a` with its partner in `b`, or None."""
    tb = np.array([t for t, _ in b])
    used, pairs = set(), []
    for t, path in a:
        j = int(np.argmin(np.abs(tb - t))) if len(tb) else -1
        if j >= 0 and abs(tb[j] - t) <= max_dt and j not in used:
            used.add(j)
            pairs.append((t, path, b[j][1]))
        else:
            pairs.append((t, path, None))
    return pairs


class TumSequence:
    def __init__(self, path: str | Path, intrinsics: tuple[float, float, float, float] | None = None):
        self.path = Path(path)
        if not self.path.is_dir():
            raise InputError(f"{self.path}: sequence directory not found")
        self.name = self.path.name
        # Every colour image is a frame; one without depth reads as a missing frame (skipped and counted).
        pairs = _associate(_read_list(self.path / "rgb.txt"), _read_list(self.path / "depth.txt"), ASSOCIATION_S)
        unpaired = sum(p[2] is None for p in pairs)
        if unpaired == len(pairs):
            raise InputError(f"{self.path}: no rgb image has a depth image within {ASSOCIATION_S * 1e3:.0f} ms")
        if unpaired:
            log.warning("%s: %d of %d colour frames have no depth image within %.0f ms (skipped as missing)",
                        self.path, unpaired, len(pairs), ASSOCIATION_S * 1e3)
        self.timestamps = np.array([p[0] for p in pairs])
        self._rgb = [p[1] for p in pairs]
        self._depth = [p[2] for p in pairs]
        key = next((k for k in INTRINSICS if k and k in self.name), None)
        fx, fy, cx, cy = intrinsics or INTRINSICS[key]
        self.K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
        gt = self.path / "groundtruth.txt"
        T_wc = read_tum(gt).associate(self.timestamps, POSE_TOLERANCE_S) if gt.is_file() else None
        self.gt = GroundTruth(T_wc=T_wc)

    def __len__(self) -> int:
        return len(self._rgb)

    def __getitem__(self, i: int) -> Frame:
        if not 0 <= i < len(self):
            raise IndexError(i)
        if self._depth[i] is None:
            raise FrameError(f"{self._rgb[i]}: no depth image within {ASSOCIATION_S * 1e3:.0f} ms in "
                             f"{self.path / 'depth.txt'}", kind="missing")
        rgb, depth = read_rgb(self._rgb[i]), read_depth(self._depth[i], DEPTH_SCALE)
        check_shapes(self._rgb[i], self._depth[i], rgb, depth, None)
        T_wc = self.gt.T_wc[i] if self.gt.T_wc is not None and np.isfinite(self.gt.T_wc[i]).all() else None
        return Frame(i, float(self.timestamps[i]), rgb, depth, self.K, T_wc)
