"""The Arti4D raw layout writer, with the synthetic additions (docs/formats.md).

OUT/ (sequence NAME = OUT's name):
  rgb/NAME_<ts>.jpg, depth/NAME_<ts>.png (uint16 mm), hand_masks/NAME_<ts>.png (0/255),
  labels/NAME_<ts>.png (uint8: 0 static, k = 1..K the k-th object of NAME.json, 255 hand and arm),
  rgb/camera_info.txt, depth/camera_info.txt, odom/NAME.csv, azure_tf.json, NAME.json,
  matched_cues.csv, metadata.yaml, joint_states.csv (frame,object,theta),
  compressed_mesh.ply (the scene as at the first frame, like the release's TSDF mesh).
"""

from __future__ import annotations

import json
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np
import yaml
from scipy.spatial.transform import Rotation

T0_NS = 1_700_000_000_000_000_000
_PNG_DEPTH = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY]
_PNG_MASK = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE]

# calibration of the synthetic rig: the tracker base sits a few cm from the depth camera, slightly
# rotated, and the colour camera is 3.2 cm beside the depth camera (Azure Kinect-like)
BASE_T_DEPTH = (Rotation.from_euler("xyz", [2.0, -3.0, 1.5], degrees=True), np.array([0.035, -0.052, 0.081]))
DEPTH_T_RGB = (
    Rotation.from_euler("xyz", [0.25, -0.1, 0.05], degrees=True),
    np.array([-0.032, -0.0021, 0.0039]),
)


def _T(rt) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = rt[0].as_matrix()
    T[:3, 3] = rt[1]
    return T


def base_T_rgb() -> np.ndarray:
    return _T(BASE_T_DEPTH) @ _T(DEPTH_T_RGB)


def timestamps_ns(n: int, fps: float) -> np.ndarray:
    return T0_NS + np.arange(n, dtype=np.int64) * int(round(1e9 / fps))


def _tuple(vals) -> str:
    return "(" + ", ".join(repr(float(v)) for v in vals) + ")"


def camera_info(K: np.ndarray, size: tuple[int, int]) -> str:
    W, H = size
    P = np.zeros((3, 4))
    P[:, :3] = K
    return "\n".join(
        [
            f"height: {H}",
            f"width: {W}",
            "distortion_model: plumb_bob",
            f"D: {_tuple([0.0] * 5)}",
            f"K: {_tuple(K.ravel())}",
            f"R: {_tuple(np.eye(3).ravel())}",
            f"P: {_tuple(P.ravel())}",
            "",
        ]
    )


def _tf(rt) -> dict:
    q = rt[0].as_quat()  # x, y, z, w
    return {
        "rotation": dict(zip("xyzw", map(float, q), strict=True)),
        "translation": dict(zip("xyz", map(float, rt[1]), strict=True)),
    }


class SequenceWriter:
    def __init__(
        self,
        out: Path,
        K: np.ndarray,
        size: tuple[int, int],
        fps: float,
        n_frames: int,
        jpeg_quality: int = 92,
    ):
        self.out = Path(out)
        self.name = self.out.name
        self.ts = timestamps_ns(n_frames, fps)
        self.q = jpeg_quality
        for d in ("rgb", "depth", "hand_masks", "labels", "odom"):
            (self.out / d).mkdir(parents=True, exist_ok=True)
        info = camera_info(K, size)
        (self.out / "rgb" / "camera_info.txt").write_text(info)
        (self.out / "depth" / "camera_info.txt").write_text(info)
        tf = {"depth_T_rgb": _tf(DEPTH_T_RGB), "base_T_depth": _tf(BASE_T_DEPTH), "flipped": False}
        (self.out / "azure_tf.json").write_text(json.dumps(tf, indent=2))
        # image encoding releases the GIL: two writer threads overlap it with rendering
        self.pool = ThreadPoolExecutor(max_workers=2)
        self.pending = []

    def stem(self, i: int) -> str:
        return f"{self.name}_{self.ts[i]}"

    def frame(self, i: int, rgb: np.ndarray, depth_mm: np.ndarray, labels: np.ndarray) -> None:
        s = self.stem(i)
        jobs = [
            (
                self.out / "rgb" / f"{s}.jpg",
                cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                [cv2.IMWRITE_JPEG_QUALITY, self.q],
            ),
            # noisy depth hardly compresses with LZ77: Huffman-only is faster and no larger
            (self.out / "depth" / f"{s}.png", depth_mm, _PNG_DEPTH),
            (
                self.out / "hand_masks" / f"{s}.png",
                (labels == 255).view(np.uint8) * np.uint8(255),
                _PNG_MASK,
            ),
            (self.out / "labels" / f"{s}.png", labels, _PNG_MASK),
        ]
        self.pending = [f for f in self.pending if not f.done()]
        while len(self.pending) > 16:  # bounded queue: memory stays flat
            self.pending.pop(0).result()
        for path, img, params in jobs:
            self.pending.append(self.pool.submit(_imwrite, path, img, params))

    def finish(self, T_wc: np.ndarray, objects: list, cues: list, thetas: np.ndarray, metadata: dict) -> None:
        for f in self.pending:
            f.result()
        self.pool.shutdown()
        # odom: pose of the tracker base, world_T_base = T_wc · (base_T_depth · depth_T_rgb)⁻¹
        rgb_T_base = np.linalg.inv(base_T_rgb())
        lines = ["timestamp,x,y,z,qx,qy,qz,qw"]
        for ts, T in zip(self.ts, T_wc, strict=True):
            B = T @ rgb_T_base
            q = Rotation.from_matrix(B[:3, :3]).as_quat()
            # seconds, as the authors' loader compares them with the image names' seconds
            lines.append(f"{ts // 10**9}.{ts % 10**9:09d}," + ",".join(f"{v:.9f}" for v in (*B[:3, 3], *q)))
        (self.out / "odom" / f"{self.name}.csv").write_text("\n".join(lines) + "\n")
        axes = {
            p.name: {
                "position": [float(v) for v in p.origin],
                "axis": [float(v) for v in p.axis],
                "type": p.type,
            }
            for p in objects
        }
        (self.out / f"{self.name}.json").write_text(json.dumps(axes, indent=2))
        rows = ["CUE_START,CUE_END,VERIFICATION,OBJECT"] + [f"{s},{e},VERIFIED,{o}" for s, e, o in cues]
        (self.out / "matched_cues.csv").write_text("\n".join(rows) + "\n")
        js = ["frame,object,theta"]
        for i in range(thetas.shape[0]):
            for k, p in enumerate(objects):
                js.append(f"{i},{p.name},{thetas[i, k]:.9f}")
        (self.out / "joint_states.csv").write_text("\n".join(js) + "\n")
        (self.out / "metadata.yaml").write_text(yaml.safe_dump(metadata, sort_keys=False))

    def mesh(self, V: np.ndarray, F: np.ndarray, colors: np.ndarray) -> None:
        """`compressed_mesh.ply`: vertices (n, 3) in the world, faces (m, 3), vertex colours (n, 3) uint8."""
        write_ply(self.out / "compressed_mesh.ply", V, F, colors)


def write_ply(path: Path, V: np.ndarray, F: np.ndarray, colors: np.ndarray) -> None:
    """A binary little-endian PLY triangle mesh with vertex colours (what Open3D and Rerun read)."""
    vertex = np.empty(len(V), dtype=[("p", "<f4", 3), ("c", "u1", 3)])
    vertex["p"], vertex["c"] = V, colors
    face = np.empty(len(F), dtype=[("n", "u1"), ("i", "<i4", 3)])
    face["n"], face["i"] = 3, F
    header = "\n".join([
        "ply", "format binary_little_endian 1.0", f"element vertex {len(V)}",
        "property float x", "property float y", "property float z",
        "property uchar red", "property uchar green", "property uchar blue",
        f"element face {len(F)}", "property list uchar int vertex_indices", "end_header", "",
    ])
    with open(path, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(vertex.tobytes())
        f.write(face.tobytes())


def _imwrite(path: Path, img: np.ndarray, params) -> None:
    if not cv2.imwrite(str(path), img, params):
        raise OSError(f"cannot write {path}")
