"""Dense RGB-D alignment of one view to another: Open3D's multi-scale hybrid odometry (Park et al.
2017: intensity residuals plus point-to-plane depth residuals), the views it aligns, and the
photometric score that judges its results.

Why hybrid: handheld indoor views are often dominated by a few planes (a cabinet front, a wall) on
which geometry alone slides; the photometric term pins the in-plane motion wherever there is texture,
the geometric term keeps it stable where there is none. Why this backend
(`o3d.pipelines.odometry.compute_rgbd_odometry` with `RGBDOdometryJacobianFromHybridTerm`): Open3D's
tensor pipeline (`rgbd_odometry_multi_scale`, `Method.Hybrid`) is about 3× cheaper per alignment, but
its basin of convergence was far narrower on the synthetic sequences.

A view is a frame at reduced resolution (`downscale`), with the pixels odometry must not trust removed
by zeroing their depth, which takes them out of both terms, and its gain normalised so that
auto-exposure changes are not read as motion. Open3D's fitness counts geometric inliers, which a slide
along a plane keeps, so results are compared by their photometric disagreement instead (`score`).

Cost: each `compute_rgbd_odometry` call rebuilds both images' pyramids, which at 320×240 costs about
as much as its iterations; at half that resolution a call is 3–4× cheaper. So a view also holds a
half-resolution image (`coarse`), which tracking aligns on first (provider.py says when the full one
is used), and the two starts of a frame run on two threads (Open3D releases the GIL while it aligns).
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import cv2
import numpy as np

from estimator.frame import Frame
from estimator.geometry import project_to_so3, so3_log
from streamer.poses.open3d.config import Open3dOdometryConfig

MIN_PIXELS = 500  # valid depth pixels a view needs to be aligned at all
COARSE_MIN_WIDTH = 160  # px: the half-resolution tracking images are at least this wide, or not used


def load_open3d():
    try:
        import open3d as o3d
    except ImportError as e:
        raise ImportError(
            "--poses open3d needs open3d (pip install 'open3d>=0.19'; on Debian it also needs the system "
            "library libusb-1.0: apt-get install libusb-1.0-0)"
        ) from e
    return o3d


@dataclass
class View:
    """One frame as the odometry sees it: Open3D's RGB-D image, its valid-depth count, and the numpy
    intensity and depth (at the reduced resolution) it was built from."""

    rgbd: object
    n: int
    gray: np.ndarray
    depth: np.ndarray
    gain: float
    coarse: object = None  # the RGB-D image at half the view's resolution, for tracking
    n_coarse: int = 0
    features: tuple | None = None  # (pixels (n, 2), ORB descriptors) once the relocaliser computed them


def motion(T: np.ndarray) -> tuple[float, float]:
    """(translation m, rotation rad) of a rigid transform."""
    return float(np.linalg.norm(T[:3, 3])), float(np.linalg.norm(so3_log(T[:3, :3])))


class Aligner:
    """Builds views of frames and aligns them. The intrinsics come from the first frame it sees."""

    def __init__(self, cfg: Open3dOdometryConfig):
        self.o3d = load_open3d()
        self.downscale = int(max(1, cfg.downscale))
        self.min_range, self.max_range = cfg.min_range, cfg.max_range
        self.two_starts = cfg.two_starts
        odo = self.o3d.pipelines.odometry
        self._jacobian = odo.RGBDOdometryJacobianFromHybridTerm()
        # Open3D reads the iteration counts coarse to fine, like `iterations`.
        self.option, self.option_coarse = (odo.OdometryOption(
            iteration_number_per_pyramid_level=self.o3d.utility.IntVector([int(n) for n in its]),
            depth_diff_max=cfg.depth_outlier,
            depth_min=cfg.min_range,
            depth_max=cfg.max_range,
        ) for its in (cfg.iterations, cfg.coarse_iterations))
        self.coarse = bool(cfg.coarse_iterations)
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="open3d-align")
        self.Ks = None  # the reduced views' intrinsics
        self._intrinsic = self._intrinsic_coarse = None

    def reduced(self, image: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
        """A full-resolution mask or image sampled like a view's depth, cropped to `shape`."""
        s = self.downscale
        h, w = shape
        return image[s // 2 :: s, s // 2 :: s][:h, :w]

    def view(self, frame: Frame, exclude: np.ndarray | None, gray: np.ndarray | None = None) -> View:
        """The frame's view without the `exclude` pixels' depth; `gray`: the frame's reduced intensity
        when another view of the same frame has it already."""
        s = self.downscale
        depth = np.asarray(frame.depth, dtype=np.float32).copy()
        depth[~np.isfinite(depth)] = 0.0
        if exclude is not None:
            depth[np.asarray(exclude, dtype=bool)] = 0.0
        depth[(depth < self.min_range) | (depth > self.max_range)] = 0.0
        if s > 1:
            h, w = depth.shape[0] // s, depth.shape[1] // s
            # Nearest keeps depth edges sharp (no mixed foreground/background depths).
            depth = np.ascontiguousarray(self.reduced(depth, (h, w)))
        if self._intrinsic is None:
            K = np.asarray(frame.K, dtype=float)
            h, w = depth.shape
            # Pixel centres of a block-averaged image: u' = (u + 0.5)/s − 0.5.
            self.Ks = np.array([[K[0, 0] / s, 0.0, (K[0, 2] + 0.5) / s - 0.5],
                                [0.0, K[1, 1] / s, (K[1, 2] + 0.5) / s - 0.5], [0.0, 0.0, 1.0]])
            self._intrinsic = self.o3d.camera.PinholeCameraIntrinsic(
                w, h, self.Ks[0, 0], self.Ks[1, 1], self.Ks[0, 2], self.Ks[1, 2])
            # Below 160×120 the coarsest levels hold too few pixels to track on (a 320×240 input at
            # downscale 2 tracks at full resolution, which then costs what a 640×480 one does coarse).
            self.coarse = self.coarse and w // 2 >= COARSE_MIN_WIDTH
            c = (self.Ks[:2, 2] + 0.5) / 2 - 0.5
            self._intrinsic_coarse = self.o3d.camera.PinholeCameraIntrinsic(
                w // 2, h // 2, self.Ks[0, 0] / 2, self.Ks[1, 1] / 2, c[0], c[1])
        if gray is None:
            rgb = np.asarray(frame.rgb)
            if s > 1:
                rgb = cv2.resize(rgb, depth.shape[::-1], interpolation=cv2.INTER_AREA)
            gray = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY).astype(np.float32)
        return self.view_of(gray, depth)

    def view_of(self, gray: np.ndarray, depth: np.ndarray) -> View:
        """A view from reduced intensity and depth (0: not used)."""
        valid = depth > 0
        # Auto-exposure rescales the whole image as the hand or a dark part enters the view, which the
        # photometric term would read as motion: normalise the gain by the mean over the pixels used.
        gain = 0.5 / max(float(gray[valid].mean()) if valid.any() else float(gray.mean()), 1.0)
        view = View(self._rgbd(gray * gain, depth), int(valid.sum()), gray, depth, gain)
        if self.coarse:
            h, w = depth.shape[0] // 2, depth.shape[1] // 2
            depth_c = np.ascontiguousarray(depth[1::2, 1::2][:h, :w])
            view.coarse = self._rgbd(cv2.resize(gray * gain, (w, h), interpolation=cv2.INTER_AREA), depth_c)
            view.n_coarse = int((depth_c > 0).sum())
        return view

    def _rgbd(self, gray: np.ndarray, depth: np.ndarray):
        rgbd = self.o3d.geometry.RGBDImage()
        rgbd.color = self.o3d.geometry.Image(np.ascontiguousarray(gray, dtype=np.float32))
        rgbd.depth = self.o3d.geometry.Image(np.ascontiguousarray(depth, dtype=np.float32))
        return rgbd

    def project(self, cur: View, kf: View, T_k_c: np.ndarray, step: int = 1):
        """Move `cur`'s valid pixels (every `step`-th row and column) into `kf` by T_k_c: their pixel
        (v, u) in cur, their depth z_k in the keyframe's camera, the keyframe's depth and pixel where
        they land (0 / -1 where outside)."""
        v, u = np.nonzero(cur.depth[::step, ::step] > 0)
        v, u = v * step, u * step
        z = cur.depth[v, u].astype(np.float64)
        Ks = self.Ks
        p_c = np.stack([(u - Ks[0, 2]) / Ks[0, 0] * z, (v - Ks[1, 2]) / Ks[1, 1] * z, z], 1)
        p_k = p_c @ T_k_c[:3, :3].T + T_k_c[:3, 3]
        front = p_k[:, 2] > 1e-3  # in front of the keyframe's camera (and no division by ~0)
        zs = np.where(front, p_k[:, 2], 1.0)
        uk = np.round(Ks[0, 0] * p_k[:, 0] / zs + Ks[0, 2]).astype(int)
        vk = np.round(Ks[1, 1] * p_k[:, 1] / zs + Ks[1, 2]).astype(int)
        h, w = kf.depth.shape
        inside = front & (uk >= 0) & (uk < w) & (vk >= 0) & (vk < h)
        uk, vk = np.where(inside, uk, 0), np.where(inside, vk, 0)
        z_kf = np.where(inside, kf.depth[vk, uk], 0.0)
        return v, u, p_k[:, 2], z_kf, vk, uk

    def score(self, cur: View, kf: View, T_k_c: np.ndarray) -> float:
        """Photometric disagreement of an alignment (lower is better): the mean absolute difference of
        gain-normalised intensity over the pixels whose geometry agrees, with pixels that leave the
        keyframe counted as a full mismatch. Unlike the fitness (a geometric inlier count), this
        separates the right answer from one slid along a plane. A mean: every other row and column is
        enough."""
        v, u, z, z_kf, vk, uk = self.project(cur, kf, T_k_c, step=2)
        if len(z) == 0:
            return np.inf
        agree = (z_kf > 0) & (np.abs(z - z_kf) < self.option.depth_diff_max)
        g_cur = cur.gray[v, u] * cur.gain
        g_kf = kf.gray[vk, uk] * kf.gain
        err = np.where(agree, np.abs(g_cur - g_kf), 0.5)
        return float(err.mean())

    def align(self, source: View, target: View, T_init: np.ndarray, coarse: bool = False) -> tuple[np.ndarray, float]:
        """T_target_source and its fitness: the fraction of the target's valid pixels with a
        correspondence (0 when the alignment failed). `coarse`: on the half-resolution images."""
        coarse = coarse and self.coarse
        ok, T, info = self.o3d.pipelines.odometry.compute_rgbd_odometry(
            source.coarse if coarse else source.rgbd, target.coarse if coarse else target.rgbd,
            self._intrinsic_coarse if coarse else self._intrinsic, np.asarray(T_init, dtype=float),
            self._jacobian, self.option_coarse if coarse else self.option,
        )
        T = np.array(T, dtype=float)
        if not ok or not np.isfinite(T).all():
            return np.asarray(T_init, dtype=float), 0.0
        # Open3D solves in float32: its rotation is orthonormal to ~1e-6 only, and it builds on T_init,
        # so through keyframe chains and velocity predictions the error compounds into poses that scale
        # and shear the world.
        T[:3, :3] = project_to_so3(T[:3, :3])
        # The information matrix is Σ GᵀG over the correspondences, with a 1 in the z-translation
        # entry of one row per correspondence: entry (5, 5) counts them.
        return T, float(np.asarray(info)[5, 5]) / max(target.n_coarse if coarse else target.n, 1)

    def align_each(self, jobs: list[tuple[View, View, np.ndarray]],
                   coarse: bool = False) -> list[tuple[np.ndarray, float]]:
        """`align(source, target, T_init, coarse)` for each job, concurrently: Open3D releases the GIL while
        it aligns, so on two cores two starts cost about one."""
        later = [self._pool.submit(self.align, *job, coarse) for job in jobs[1:]]
        return [self.align(*jobs[0], coarse), *(f.result() for f in later)]

    def align_two_starts(self, cur: View, ref: View, T_r_prev: np.ndarray, velocity: np.ndarray,
                         min_fit: float, coarse: bool = False) -> tuple[np.ndarray, float]:
        """T_ref_cur from two starts, the constant-velocity prediction (`T_r_prev`, the previous frame in
        `ref`, times `velocity`) and "no motion since the previous frame": the hybrid cost has shallow
        local minima near the truth on planar, repetitively textured views, and handheld motion is too
        jerky for either start to be always the nearer. The photometric disagreement of each result
        (`score`) picks the basin."""
        if not self.two_starts:
            return self.align(cur, ref, T_r_prev @ velocity, coarse)
        (T_r_c, fitness), (T_r_c2, fitness2) = self.align_each(
            [(cur, ref, T_r_prev @ velocity), (cur, ref, T_r_prev)], coarse)
        if fitness2 >= min_fit and (fitness < min_fit or self.score(cur, ref, T_r_c2) < self.score(cur, ref, T_r_c)):
            T_r_c, fitness = T_r_c2, fitness2
        return T_r_c, fitness
