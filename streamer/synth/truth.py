"""Ground truth beyond the Arti4D layout that synthetic sequences carry, and the exact 2-D motion it implies.

- labels/NAME_<ts>.png: uint8 per pixel, 0 static scene, k = 1..K the k-th object of NAME.json, 255 the
  hand and arm;
- joint_states.csv: `frame,object,theta`, the joint value of every object at every frame (rad or m,
  0 = closed), with exp(ξθ) about the NAME.json axis moving the part from closed to that state.

A pixel (u, v) with depth z in frame i moves to frame j by: back-project with K, to world with T_wc[i],
through the part's exp(ξ θ_j) exp(ξ θ_i)⁻¹ if its label is a part, to camera j with T_wc[j]⁻¹, project.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import cv2
import numpy as np

from .furniture import joint_transform


class SynthTruth(NamedTuple):
    labels: Callable[[int], np.ndarray]  # frame index -> (H, W) uint8 label image
    theta: np.ndarray  # (N, K) joint values, columns in NAME.json order
    names: list[str]  # the K objects, NAME.json order (label k is names[k - 1])


def frame_stems(seq_dir: Path) -> list[str]:
    """File stems of the frames in time order (the timestamp suffix sorts numerically)."""
    stems = [p.stem for p in (Path(seq_dir) / "rgb").glob("*.jpg")]
    return sorted(stems, key=lambda s: int(s.rsplit("_", 1)[1]))


def read_cues(seq_dir: Path) -> list[tuple[int, int, str]]:
    with open(Path(seq_dir) / "matched_cues.csv", newline="") as f:
        return [
            (int(r["CUE_START"]), int(r["CUE_END"]), r.get("OBJECT", ""))
            for r in csv.DictReader(f)
            if r["VERIFICATION"] == "VERIFIED"
        ]


def load_axes(seq_dir: Path) -> dict[str, dict]:
    seq_dir = Path(seq_dir)
    with open(seq_dir / f"{seq_dir.name}.json") as f:
        return json.load(f)


def read_joint_states(seq_dir: Path, names: list[str], frames: int) -> np.ndarray:
    """(frames, K) joint values from joint_states.csv, columns in `names` order."""
    theta = np.zeros((frames, len(names)))
    col = {n: k for k, n in enumerate(names)}
    with open(Path(seq_dir) / "joint_states.csv", newline="") as f:
        for r in csv.DictReader(f):
            theta[int(r["frame"]), col[r["object"]]] = float(r["theta"])
    return theta


def load_truth(seq_dir) -> SynthTruth:
    seq_dir = Path(seq_dir)
    names = list(load_axes(seq_dir))
    stems = frame_stems(seq_dir)
    theta = read_joint_states(seq_dir, names, len(stems))

    def labels(i: int) -> np.ndarray:
        img = cv2.imread(str(seq_dir / "labels" / f"{stems[i]}.png"), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise FileNotFoundError(seq_dir / "labels" / f"{stems[i]}.png")
        return img

    return SynthTruth(labels, theta, names)


def part_motion(entry: dict, theta_from: float, theta_to: float) -> np.ndarray:
    """World motion exp(ξθ_to) exp(ξθ_from)⁻¹ of a part between two joint values (NAME.json entry)."""
    T = lambda th: joint_transform(entry["type"], entry["position"], entry["axis"], th)  # noqa: E731
    return T(theta_to) @ np.linalg.inv(T(theta_from))


def move_pixels(
    uv: np.ndarray,
    z: np.ndarray,
    lab: np.ndarray,
    i: int,
    j: int,
    K: np.ndarray,
    T_wc: np.ndarray,
    axes: dict,
    truth: SynthTruth,
) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth position (u, v) and depth in frame j of pixels `uv` (M, 2) with depth `z` (M,) and
    label `lab` (M,) in frame i. Static pixels (label 0) move with the camera only; hand pixels
    (255) are not predictable from this ground truth and come back as NaN."""
    uv = np.asarray(uv, float)
    z = np.asarray(z, float)
    p_c = np.stack([(uv[:, 0] - K[0, 2]) / K[0, 0] * z, (uv[:, 1] - K[1, 2]) / K[1, 1] * z, z], 1)
    p_w = p_c @ T_wc[i][:3, :3].T + T_wc[i][:3, 3]
    for k, name in enumerate(truth.names, start=1):
        sel = lab == k
        if np.any(sel):
            M = part_motion(axes[name], truth.theta[i, k - 1], truth.theta[j, k - 1])
            p_w[sel] = p_w[sel] @ M[:3, :3].T + M[:3, 3]
    p_w[lab == 255] = np.nan
    Tcw = np.linalg.inv(T_wc[j])
    q = p_w @ Tcw[:3, :3].T + Tcw[:3, 3]
    uv_j = np.stack([K[0, 0] * q[:, 0] / q[:, 2] + K[0, 2], K[1, 1] * q[:, 1] / q[:, 2] + K[1, 2]], 1)
    return uv_j, q[:, 2]


def move_normals(n_c: np.ndarray, lab: np.ndarray, i: int, j: int, T_wc: np.ndarray, axes: dict,
                 truth: SynthTruth) -> np.ndarray:
    """Surface normals (M, 3) in camera i of pixels labelled `lab`, expressed in camera j: rotated with
    the camera, and with its part's motion for part pixels (hand pixels: NaN)."""
    n_w = np.asarray(n_c, float) @ T_wc[i][:3, :3].T
    for k, name in enumerate(truth.names, start=1):
        sel = lab == k
        if np.any(sel):
            R = part_motion(axes[name], truth.theta[i, k - 1], truth.theta[j, k - 1])[:3, :3]
            n_w[sel] = n_w[sel] @ R.T
    n_w[lab == 255] = np.nan
    return n_w @ T_wc[j][:3, :3]


def depth_normals(depth: np.ndarray, uv: np.ndarray, K: np.ndarray, step: int = 3) -> np.ndarray:
    """Unit surface normals (M, 3) in the camera frame at integer pixels `uv`, from the depth image's
    central differences `step` px either side, oriented towards the camera; NaN where a neighbour has no
    depth or lies across a depth edge."""
    H, W = depth.shape
    u = np.clip(uv[:, 0].astype(int), step, W - 1 - step)
    v = np.clip(uv[:, 1].astype(int), step, H - 1 - step)

    def point(du, dv):
        z = depth[v + dv, u + du].astype(float)
        return np.stack([(u + du - K[0, 2]) / K[0, 0] * z, (v + dv - K[1, 2]) / K[1, 1] * z, z], 1)

    c, ex, ey = point(0, 0), point(step, 0) - point(-step, 0), point(0, step) - point(0, -step)
    n = np.cross(ex, ey)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    n[np.sum(n * c, axis=1) > 0] *= -1
    zs = np.stack([depth[v, u + step], depth[v, u - step], depth[v + step, u], depth[v - step, u]], 1)
    bad = (zs <= 0).any(1) | (np.abs(zs - c[:, 2:3]) > 0.05 * c[:, 2:3] + 0.02).any(1)
    n[bad] = np.nan
    return n
