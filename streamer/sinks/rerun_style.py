"""How the Rerun sink draws: colours and sizes, and the conversions of estimator arrays into batches
that Rerun takes in one call. Shared by the sink and its articulation drawing."""

from __future__ import annotations

import numpy as np

from streamer.sinks import blueprint as bp

# Colours (RGB): dynamic tracks warm, static cool, ground truth green, the hand translucent magenta.
DYNAMIC = (255, 110, 30)
STATIC = (60, 170, 255)
GT_COLOUR = (40, 220, 90)
EST_TRAJ = (255, 200, 0)
HAND_RGBA = (255, 0, 200, 255)
SEGMENT_PALETTE = [
    (230, 60, 60),
    (60, 120, 230),
    (240, 170, 20),
    (170, 70, 220),
    (20, 190, 190),
    (230, 100, 170),
    (130, 180, 40),
    (250, 130, 70),
]

AXIS_LENGTH = 0.6  # m: drawn length of an axis arrow, centred on its origin for revolute joints
FRAME_SCALE = 0.06  # m: the part pose triads along θ
N_POSE_FRAMES = 7  # part pose triads drawn across the θ range

# Name and colour of each plotted series, logged once as static styles.
SERIES_STYLES = {
    f"{bp.PLOTS_HAND}/raw": ("d_t (hand detected)", (150, 150, 150)),
    f"{bp.PLOTS_HAND}/avg": ("moving average", (255, 0, 200)),
    f"{bp.PLOTS_HAND}/threshold": ("τ_h", (255, 60, 60)),
    f"{bp.PLOTS_HAND}/contact": ("c_t (hand touches)", (60, 200, 255)),
    f"{bp.PLOTS_SEGMENTS}/open": ("estimated segment open", (255, 110, 30)),
    f"{bp.PLOTS_SEGMENTS}/gt": ("ground-truth interaction", GT_COLOUR),
    f"{bp.PLOTS_TRACKS}/visible": ("2-D tracks visible", (200, 200, 200)),
    f"{bp.PLOTS_TRACKS}/dynamic": ("dynamic tracks", DYNAMIC),
    f"{bp.PLOTS_ESTIMATE}/axis_change_deg": ("axis change per update (deg)", (255, 200, 0)),
    f"{bp.PLOTS_ESTIMATE}/sigma_deg": ("axis σ (deg)", (60, 170, 255)),
    f"{bp.PLOTS_ESTIMATE}/theta_err_deg": ("θ_err vs ground truth (deg)", (255, 60, 60)),
    f"{bp.PLOTS_ESTIMATE}/d_m": ("d vs ground truth (m)", (255, 60, 60)),
    f"{bp.PLOTS_TIMING}/rerun": ("rerun log", (150, 150, 150)),
}


def is_pose(T: np.ndarray | None) -> bool:
    return T is not None and bool(np.all(np.isfinite(T)))


def track_colours(dynamic: np.ndarray) -> np.ndarray:
    return np.where(np.asarray(dynamic, bool)[:, None], np.array(DYNAMIC), np.array(STATIC)).astype(np.uint8)


def palette(i: int) -> tuple[int, int, int]:
    return SEGMENT_PALETTE[int(i) % len(SEGMENT_PALETTE)]


def entity_part(name: str) -> str:
    """An entity-path part: Rerun splits on '/', and spaces read badly in the tree."""
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in str(name)) or "_"


def depth_mm(depth: np.ndarray) -> np.ndarray:
    """Depth as uint16 millimetres, 0 where unknown: half the bytes of float32 metres, and the sensor's
    own resolution."""
    d = np.nan_to_num(depth, nan=0.0, posinf=0.0, neginf=0.0)
    return np.clip(d * 1000.0, 0, 65535).astype(np.uint16)


def jpeg(rgb: np.ndarray, quality: int) -> bytes | None:
    """The RGB image as JPEG bytes, None if encoding fails: far fewer bytes than raw pixels, and quick
    to encode with cv2."""
    import cv2

    ok, buf = cv2.imencode(
        ".jpg",
        cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
        [cv2.IMWRITE_JPEG_QUALITY, int(quality)],
    )
    return buf.tobytes() if ok else None


def coloured_cloud(frame, stride: int) -> tuple[np.ndarray, np.ndarray] | None:
    """Every `stride`-th pixel with depth, back-projected into the world with its colour: (points as
    float32, RGB), or None when no pixel has depth."""
    s = stride
    d = frame.depth[::s, ::s]
    H, W = frame.depth.shape
    v, u = np.mgrid[0:H:s, 0:W:s]
    ok = np.isfinite(d) & (d > 0)
    if not ok.any():
        return None
    z = d[ok].astype(np.float64)
    K = frame.K
    x = (u[ok] - K[0, 2]) / K[0, 0] * z
    y = (v[ok] - K[1, 2]) / K[1, 1] * z
    p_c = np.stack([x, y, z], axis=1)
    T = frame.T_wc
    p_w = p_c @ T[:3, :3].T + T[:3, 3]
    return p_w.astype(np.float32), frame.rgb[::s, ::s][ok]


def padded_strips(p: np.ndarray, ok: np.ndarray, min_points: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Per-track polylines as one (M, T, D) array: Rerun converts an equal-length batch in one go,
    where a list of ragged strips costs a Python round trip per strip (≈ 1 s per 100 frames of trails).

    `p` (T, N, D) positions, `ok` (T, N) validity. A gap repeats the last valid vertex and the part
    before the first valid one repeats that one: repeated vertices draw nothing, so each strip looks
    exactly like its valid points joined in order. Returns (strips, column index of each strip)."""
    cols = np.flatnonzero(ok.sum(axis=0) >= min_points)
    if len(cols) == 0:
        return np.zeros((0, p.shape[0], p.shape[2]), p.dtype), cols
    okc = ok[:, cols]
    T = p.shape[0]
    t = np.arange(T)[:, None]
    last_valid = np.maximum.accumulate(np.where(okc, t, 0), axis=0)
    idx = np.maximum(last_valid, np.argmax(okc, axis=0)[None, :])
    strips = np.take_along_axis(p[:, cols], idx[..., None], axis=0)
    return np.ascontiguousarray(strips.transpose(1, 0, 2)), cols


class Trails2D:
    """The last `length` image positions of each track, as rolling arrays (frames × track columns)."""

    def __init__(self, length: int):
        self.L = length
        self.uv = np.zeros((length, 0, 2), np.float32)
        self.ok = np.zeros((length, 0), bool)
        self.col: dict[int, int] = {}

    def push(self, ids: np.ndarray, uv: np.ndarray, vis: np.ndarray) -> np.ndarray:
        """Add this frame; returns the track column of each input row."""
        for tid in ids.tolist():
            if tid not in self.col:
                self.col[tid] = len(self.col)
        n = len(self.col)
        if n > self.uv.shape[1]:
            grow = n - self.uv.shape[1]
            self.uv = np.concatenate([self.uv, np.zeros((self.L, grow, 2), np.float32)], axis=1)
            self.ok = np.concatenate([self.ok, np.zeros((self.L, grow), bool)], axis=1)
        cols = np.fromiter((self.col[t] for t in ids.tolist()), int, len(ids))
        self.uv[:-1], self.ok[:-1] = self.uv[1:], self.ok[1:]
        self.ok[-1] = False
        self.uv[-1, cols] = uv
        self.ok[-1, cols] = vis
        return cols

    def strips(self) -> tuple[np.ndarray, np.ndarray]:
        """Trails of the tracks visible now, each back to where it was last lost (a stale tail misleads)."""
        run = np.cumprod(self.ok[::-1], axis=0).sum(axis=0)
        ok = self.ok & (np.arange(self.L)[:, None] >= self.L - run[None, :])
        return padded_strips(self.uv, ok)
