"""Shared fixtures: tiny sequences written in the exact Arti4D raw and TUM RGB-D layouts.

The scene is a textured wall (the plane y = 2 in a z-up world) seen by a camera that moves and turns a
little; a white marker sits at a known world point, so tests can check that poses, calibration and
the 180° flip put the marker's back-projection in the same place in every frame."""

from __future__ import annotations

import json
import os
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

os.environ.setdefault("RERUN_ANALYTICS", "0")

W, H, F = 80, 60, 60.0
K = np.array([[F, 0, (W - 1) / 2], [0, F, (H - 1) / 2], [0, 0, 1.0]])
MARKER_W = np.array([0.1, 2.0, 0.95])  # on the wall
WALL_Y = 2.0
T0_NS = 1_700_000_000_000_000_000
BASE_T_DEPTH = np.eye(4)
BASE_T_DEPTH[:3, :3] = Rotation.from_euler("xyz", [8, -5, 12], degrees=True).as_matrix()
BASE_T_DEPTH[:3, 3] = [0.05, -0.02, 0.10]
DEPTH_T_RGB = np.eye(4)
DEPTH_T_RGB[:3, :3] = Rotation.from_euler("xyz", [0.5, 1.0, -0.3], degrees=True).as_matrix()
DEPTH_T_RGB[:3, 3] = [-0.032, 0.002, 0.004]
RZ180 = np.diag([-1.0, -1.0, 1.0, 1.0])


def physical_camera_pose(i: int) -> np.ndarray:
    """T_w_rgb of the colour camera at frame i: looking along +y, drifting and turning slightly."""
    look = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])  # columns: camera x, y, z in the world
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", [0.4 * i, -0.3 * i, 0.5 * i], degrees=True).as_matrix() @ look
    T[:3, 3] = [0.02 * i - 0.05, 0.01 * i, 1.0 + 0.005 * i]
    return T


def render_wall(T_wc: np.ndarray, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """RGB (with the marker) and depth (metres) of the wall seen from camera pose T_wc."""
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    rays_c = np.stack([(u - K[0, 2]) / F, (v - K[1, 2]) / F, np.ones_like(u, float)], -1)
    rays_w = rays_c @ T_wc[:3, :3].T
    s = (WALL_Y - T_wc[1, 3]) / rays_w[..., 1]  # z_c of the hit, since rays_c has z = 1
    hit = T_wc[:3, 3] + s[..., None] * rays_w
    rng = np.random.default_rng(seed)
    tex = (80 + 40 * np.sin(hit[..., 0] * 40) * np.cos(hit[..., 2] * 35) + rng.normal(0, 3, s.shape))
    rgb = np.repeat(np.clip(tex, 0, 160)[..., None], 3, -1).astype(np.uint8)
    p_c = np.linalg.inv(T_wc) @ np.append(MARKER_W, 1.0)
    mu, mv = K[0, 0] * p_c[0] / p_c[2] + K[0, 2], K[1, 1] * p_c[1] / p_c[2] + K[1, 2]
    rgb[int(round(mv)) - 1:int(round(mv)) + 2, int(round(mu)) - 1:int(round(mu)) + 2] = 255
    return rgb, s.astype(np.float32)


def camera_info_text(k: np.ndarray = K, width: int = W, height: int = H) -> str:
    nums = lambda a: "(" + ", ".join(f"{x:.6f}" for x in np.ravel(a)) + ")"  # noqa: E731
    P = np.hstack([k, np.zeros((3, 1))])
    return (f"header: \n  seq: 0\n  frame_id: \"rgb_camera_link\"\nheight: {height}\nwidth: {width}\n"
            f"distortion_model: \"plumb_bob\"\nD: (0.0, 0.0, 0.0, 0.0, 0.0)\nK: {nums(k)}\n"
            f"R: {nums(np.eye(3))}\nP: {nums(P)}\nbinning_x: 0\nbinning_y: 0\n")


def _tf(T: np.ndarray) -> dict:
    q = Rotation.from_matrix(T[:3, :3]).as_quat()
    return {"rotation": dict(zip("xyzw", q.tolist(), strict=True)),
            "translation": dict(zip("xyz", T[:3, 3].tolist(), strict=True))}


def write_arti4d(root: Path, n: int = 8, flipped: bool = True, name: str = "seq_a",
                 in_sequence_calibration: bool = False) -> Path:
    """A release-like tree: root/meta/calibration/azure_tf.json, root/metadata.yaml, root/SCENE/name/."""
    seq = root / "SCENE" / name
    for sub in ("rgb", "depth", "odom", "hand_masks"):
        (seq / sub).mkdir(parents=True, exist_ok=True)
    (seq / "rgb" / "camera_info.txt").write_text(camera_info_text())
    (seq / "depth" / "camera_info.txt").write_text(camera_info_text())
    calib = {"depth_T_rgb": _tf(DEPTH_T_RGB), "base_T_depth": _tf(BASE_T_DEPTH)}
    if in_sequence_calibration:
        (seq / "azure_tf.json").write_text(json.dumps({**calib, "flipped": flipped}))
    else:
        (root / "meta" / "calibration").mkdir(parents=True, exist_ok=True)
        release_calib = calib if flipped else {**calib, "flipped": False}  # the release omits the key
        (root / "meta" / "calibration" / "azure_tf.json").write_text(json.dumps(release_calib))
    rows = ["timestamp,x,y,z,qx,qy,qz,qw"]
    for i in range(n):
        stamp = T0_NS + i * 66_666_667
        T_w_rgb = physical_camera_pose(i)
        rgb, depth = render_wall(T_w_rgb, seed=i)
        if flipped:  # Arti4D stores the images rotated by 180°
            rgb, depth = rgb[::-1, ::-1].copy(), depth[::-1, ::-1].copy()
        cv2.imwrite(str(seq / "rgb" / f"{name}_{stamp}.jpg"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                    [cv2.IMWRITE_JPEG_QUALITY, 95])
        cv2.imwrite(str(seq / "depth" / f"{name}_{stamp}.png"), np.round(depth * 1000).astype(np.uint16))
        mask = np.zeros((H, W), np.uint8)
        mask[: 10 + i, :12] = 255
        cv2.imwrite(str(seq / "hand_masks" / f"{name}_{stamp}.png"), mask)
        world_T_base = T_w_rgb @ np.linalg.inv(BASE_T_DEPTH @ DEPTH_T_RGB)
        q = Rotation.from_matrix(world_T_base[:3, :3]).as_quat()
        x, y, z = world_T_base[:3, 3]
        rows.append(f"{stamp + 4_000_000},{x},{y},{z},{q[0]},{q[1]},{q[2]},{q[3]}")  # tracker 4 ms late
    (seq / "odom" / f"{name}.csv").write_text("\n".join(rows) + "\n")
    (seq / f"{name}.json").write_text(json.dumps({
        "door_1": {"position": [0.5, 2.0, 0.0], "axis": [0, 0, 2.0]},
        "drawer_1": {"position": [0.0, 2.0, 0.5], "axis": [0, -1, 0]},
    }))
    (seq / "matched_cues.csv").write_text("CUE_START,CUE_END,VERIFICATION\n1,5,VERIFIED\n6,7,REJECTED\n")
    (root / "metadata.yaml").write_text(
        "SCENE:\n  " + name + ":\n    door_1: {type: revolute, difficulty: easy}\n"
        "    drawer_1: {joint_type: PRISMATIC, difficulty: HARD}\n")
    return seq


def write_tum(root: Path, n: int = 6) -> Path:
    """A TUM RGB-D layout; depth 10 ms after rgb; ground truth at 100 Hz."""
    seq = root / "rgbd_dataset_freiburg1_fixture"
    (seq / "rgb").mkdir(parents=True)
    (seq / "depth").mkdir()
    rgb_lines, depth_lines, gt_lines = ["# rgb"], ["# depth"], ["# timestamp tx ty tz qx qy qz qw"]
    for i in range(n):
        t = 1305031102.0 + i / 30
        rgb, depth = render_wall(physical_camera_pose(i), seed=i)
        cv2.imwrite(str(seq / "rgb" / f"{t:.6f}.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(seq / "depth" / f"{t + 0.01:.6f}.png"), np.round(depth * 5000).astype(np.uint16))
        rgb_lines.append(f"{t:.6f} rgb/{t:.6f}.png")
        depth_lines.append(f"{t + 0.01:.6f} depth/{t + 0.01:.6f}.png")
    for k in range(int(n / 30 * 100) + 5):
        t = 1305031102.0 + k / 100
        T = physical_camera_pose(int(round(k * 30 / 100)))
        q = Rotation.from_matrix(T[:3, :3]).as_quat()
        gt_lines.append(f"{t:.4f} {T[0, 3]} {T[1, 3]} {T[2, 3]} {q[0]} {q[1]} {q[2]} {q[3]}")
    (seq / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
    (seq / "depth.txt").write_text("\n".join(depth_lines) + "\n")
    (seq / "groundtruth.txt").write_text("\n".join(gt_lines) + "\n")
    return seq


def marker_world(frame) -> np.ndarray:
    """Back-project the white marker of a fixture frame with the frame's K, depth and T_wc."""
    v, u = np.nonzero(frame.rgb.min(axis=2) > 200)
    uc, vc = u.mean(), v.mean()
    z = float(np.median(frame.depth[v, u]))
    p_c = np.array([(uc - frame.K[0, 2]) * z / frame.K[0, 0], (vc - frame.K[1, 2]) * z / frame.K[1, 1], z, 1.0])
    return (frame.T_wc @ p_c)[:3]


@pytest.fixture
def arti4d_seq(tmp_path) -> Path:
    return write_arti4d(tmp_path / "release")


@pytest.fixture
def tum_seq(tmp_path) -> Path:
    return write_tum(tmp_path)
