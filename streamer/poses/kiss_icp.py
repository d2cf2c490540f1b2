"""KISS-ICP odometry on depth images: each frame's depth back-projected into the camera frame, the hand
and the moving part masked out, registered against KISS-ICP's local voxel map.

KISS-ICP is a LiDAR odometry; its defaults (100 m range, 2 m initial threshold, 0.1 m minimum motion)
assume a car-mounted scanner moving metres per scan. A handheld RGB-D camera moves millimetres to a
few centimetres per frame and sees 0.3–4 m, so (`OdometryConfig`):
- voxel_size 3 cm: the map keeps enough indoor detail (cabinet edges) to constrain ICP, at a cost
  that keeps `run` real-time; 2 cm gave about the same ATE on the easy sequences and a little less
  rotation error, but at 2–3× the cost per frame, too slow for real time;
- initial_threshold ~5 cm and min_motion_th ~2 mm: the correspondence gate starts near the per-frame
  motion, and the adaptive threshold learns from frames that actually moved, not from a stationary
  start whose near-zero deviations would never enter its statistics under the LiDAR 0.1 m minimum;
- min/max range as the depth camera's useful range: far depth is noisy (error grows with z²), and
  3 m beat 4 m on the synthetic sequences;
- max_points_per_voxel ~5 (LiDAR default 20) and max_iterations ~30 (default 500): a dense depth
  image fills every voxel, and each ICP iteration searches 27 voxels per point, so the LiDAR values
  cost 5–10× more per frame for no consistent accuracy gain here;
- deskew off: a global-shutter depth image has no intra-scan motion;
- pixel_stride: a regular depth subsample; KISS-ICP voxelises again, so the stride only bounds cost.

Camera frame conventions: points stay in the OpenCV camera frame (x right, y down, z forward) of each
frame; KISS-ICP's poses are then T_c0_ck, and the world is anchored at the first frame's pose: the
first ground-truth pose when given (so results are comparable to ground truth up to drift), else
identity.
"""

from __future__ import annotations

import numpy as np

from estimator.frame import Frame
from streamer.config import OdometryConfig
from streamer.poses.base import NO_EXCLUSION, Exclusion, PoseEstimate, untrusted


def _kiss_icp():
    try:
        from kiss_icp.config import KISSConfig
        from kiss_icp.kiss_icp import KissICP
    except ImportError as e:  # a dependency of the package, but keep the message clear
        raise ImportError("--poses kiss-icp needs the kiss-icp package: pip install 'kiss-icp>=1.2'") from e
    return KISSConfig, KissICP


def depth_to_points(
    depth: np.ndarray,
    K: np.ndarray,
    stride: int = 1,
    exclude: np.ndarray | None = None,
    min_range: float = 0.0,
    max_range: float = np.inf,
) -> np.ndarray:
    """(M, 3) points p_c in the OpenCV camera frame from a metric depth image, every `stride`-th pixel,
    skipping invalid depth (0, NaN), pixels outside [min_range, max_range] (in z) and `exclude` pixels."""
    z = depth[::stride, ::stride].astype(np.float64)
    h, w = z.shape
    v, u = np.mgrid[0:h, 0:w]
    u, v = u * stride, v * stride
    ok = np.isfinite(z) & (z > max(min_range, 0.0)) & (z < max_range)
    if exclude is not None:
        ok &= ~np.asarray(exclude, dtype=bool)[::stride, ::stride]
    z, u, v = z[ok], u[ok], v[ok]
    fx, fy, cx, cy, s = K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1]
    y = (v - cy) / fy
    x = (u - cx - s * y) / fx
    return np.stack([x * z, y * z, z], axis=1)


def anchor(frame: Frame) -> np.ndarray:
    """The world anchor of an odometry: the first frame's ground-truth pose if it has one, else identity."""
    T = frame.T_wc
    return np.asarray(T, dtype=float).copy() if T is not None and np.isfinite(T).all() else np.eye(4)


class KissIcpPoses:
    """Online KISS-ICP odometry: `provider(frame, exclusion)` → T_wc of this frame.

    cfg: the `odometry` config section; T_w_c0: pose of the first frame in the world (None: the first
    frame's own `T_wc` — its ground truth — when it has one, else identity).
    """

    name = "kiss-icp"

    def __init__(self, cfg: OdometryConfig | None = None, T_w_c0: np.ndarray | None = None,
                 min_points: int = 500):
        KISSConfig, KissICP = _kiss_icp()
        self.cfg = cfg or OdometryConfig()
        kc = KISSConfig()
        kc.data.max_range = self.cfg.max_range
        kc.data.min_range = self.cfg.min_range
        kc.data.deskew = False
        kc.mapping.voxel_size = self.cfg.voxel_size
        kc.adaptive_threshold.initial_threshold = self.cfg.initial_threshold
        kc.adaptive_threshold.min_motion_th = self.cfg.min_motion_th
        kc.mapping.max_points_per_voxel = self.cfg.max_points_per_voxel
        kc.registration.max_num_iterations = self.cfg.max_iterations
        self._kiss = KissICP(kc)
        self.T_w_c0 = None if T_w_c0 is None else np.asarray(T_w_c0, dtype=float)
        self.min_points = min_points
        self.frames = 0

    def __call__(self, frame: Frame, exclusion: Exclusion = NO_EXCLUSION) -> PoseEstimate:
        exclude = untrusted(frame, exclusion.mask)  # all of it: the clouds keep enough (no core fallback)
        p_c = depth_to_points(frame.depth, frame.K, self.cfg.pixel_stride, exclude,
                              self.cfg.min_range, self.cfg.max_range)
        if len(p_c) < self.min_points:
            # Too little geometry to register against: keep the constant-velocity prediction out of
            # the map (it would drift unchecked) and report the frame as unknown.
            return PoseEstimate(None, f"kiss-icp: only {len(p_c)} valid depth points (< {self.min_points})")
        if self.T_w_c0 is None:
            self.T_w_c0 = anchor(frame)
        self._kiss.register_frame(p_c, np.zeros(0))
        self.frames += 1
        return PoseEstimate(self.T_w_c0 @ self._kiss.last_pose)
