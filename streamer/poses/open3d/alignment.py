"""Dense RGB-D alignment of one view to another: Open3D's hybrid odometry (Park et al. 2017: intensity
residuals plus depth residuals, multi-scale Gauss-Newton), the views it aligns, and the photometric
score that judges its results.

Why hybrid: handheld indoor views are often dominated by a few planes (a cabinet front, a wall) on
which geometry alone slides; the photometric term pins the in-plane motion wherever there is texture,
the geometric term keeps it stable where there is none.

How: each view keeps its own image pyramid (`Level`), built once, and a view aligned to as a target
also keeps its gradients, so a keyframe's are computed once for all the frames aligned to it. Each
Gauss-Newton step is one call of Open3D's tensor kernel (`o3d.t.pipelines.odometry.
compute_odometry_result_hybrid`), which takes those precomputed images; the loop over levels is here.
Pyramid, weights, intensity normalisation and correspondences follow Open3D's legacy
`compute_rgbd_odometry` with its hybrid Jacobian, whose basin the rest of the odometry was built
around: on the test views both recover the same poses to within a millimetre
(tests/test_open3d_alignment.py). The legacy
call rebuilt both images' pyramids every time, which cost as much as its iterations; Open3D's own
tensor pipeline (`rgbd_odometry_multi_scale`) does the same and weighs the terms differently, and its
basin was far narrower on the synthetic sequences.

A view is a frame at reduced resolution (`downscale`), with the pixels odometry must not trust removed
by taking their depth away, which takes them out of both terms, and its gain normalised so that
auto-exposure changes are not read as motion. Tracking aligns on the pyramid without its finest level
(`coarse`); provider.py says when the finest is used. The two starts of a frame run on two threads.
Open3D's fitness counts geometric inliers, which a slide along a plane keeps, so results are compared
by their photometric disagreement instead (`score`).
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import cv2
import numpy as np

from estimator.frame import Frame
from estimator.geometry import project_to_so3, so3_log
from estimator.lifting import backproject, transform
from streamer.poses.open3d.config import Open3dOdometryConfig

MIN_PIXELS = 500  # valid depth pixels a view needs to be aligned at all
MIN_CORRESPONDENCES = 50  # a level with fewer gives no reliable step and is skipped
# Open3D's legacy hybrid term weighs intensity 0.032 against depth 0.968; its tensor kernel weighs both
# 0.5. Scaling the intensity by the square root of their ratio keeps the legacy objective.
PHOTOMETRIC_WEIGHT = float(np.sqrt(0.032 / 0.968))
HUBER_OFF = 1e6  # the kernel's Huber deltas: plain least squares, as the legacy odometry
CONVERGED = 1e-6  # a level stops iterating once a step moves less than this (m, and rotation entries)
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
class Level:
    """One pyramid level of a view as Open3D's tensor kernels take it: depth (NaN where not used), weighted
    intensity and vertex map, each (h, w, c) float32 and shared with the `tensors`, and the level's
    intrinsics. The gradients a target needs are computed on its first use as one and kept: a keyframe
    is the target of every frame until the next."""

    depth: np.ndarray
    intensity: np.ndarray
    vertices: np.ndarray
    tensors: tuple  # depth, intensity, vertex map as o3d.core.Tensor
    K: np.ndarray  # (3, 3) float64
    n: int  # valid depth pixels
    gradients: tuple | None = None  # depth dx, dy, intensity dx, dy as o3d.core.Tensor


@dataclass
class View:
    """One frame as the odometry sees it: its pyramid (`levels`, finest first, the finest at the reduced
    resolution), its valid-depth count, and the numpy intensity and depth (at the reduced resolution) it
    was built from."""

    levels: list[Level]
    n: int
    gray: np.ndarray
    depth: np.ndarray
    gain: float
    features: tuple | None = None  # (pixels (n, 2), ORB descriptors) once the relocaliser computed them


def land(p: np.ndarray, T: np.ndarray, K: np.ndarray, shape: tuple[int, int]):
    """Points p (n, 3) moved by T and projected by K into an image of `shape`: their depth there, their
    pixel (v, u) (0, 0 where they miss it), and whether they land in it in front of the camera. In p's
    precision."""
    q = transform(T.astype(p.dtype), p)
    front = q[:, 2] > 1e-3  # in front of the camera (and no division by ~0)
    z = np.where(front, q[:, 2], 1.0)
    u = np.round(K[0, 0] * q[:, 0] / z + K[0, 2]).astype(int)
    v = np.round(K[1, 1] * q[:, 1] / z + K[1, 2]).astype(int)
    h, w = shape
    inside = front & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    return q[:, 2], np.where(inside, v, 0), np.where(inside, u, 0), inside


def motion(T: np.ndarray) -> tuple[float, float]:
    """(translation m, rotation rad) of a rigid transform."""
    return float(np.linalg.norm(T[:3, 3])), float(np.linalg.norm(so3_log(T[:3, :3])))


class Aligner:
    """Builds views of frames and aligns them. The intrinsics come from the first frame it sees."""

    def __init__(self, cfg: Open3dOdometryConfig):
        self.o3d = load_open3d()
        # Open3D's tensor kernels size their thread pool from the machine, not from OMP_NUM_THREADS: follow
        # it, so that a process limited to one thread (as `evaluate`'s tests are) sums in a fixed order
        # and gives the same poses every run.
        if os.environ.get("OMP_NUM_THREADS", "").isdigit() and int(os.environ["OMP_NUM_THREADS"]) > 0:
            self.o3d.utility.set_max_threads(int(os.environ["OMP_NUM_THREADS"]))
        self.downscale = int(max(1, cfg.downscale))
        self.min_range, self.max_range = cfg.min_range, cfg.max_range
        self.depth_outlier = cfg.depth_outlier
        self.two_starts = cfg.two_starts
        # Iteration counts per level, coarse to fine: the full alignment on the whole pyramid, tracking on
        # all but its finest level.
        self.iterations, self.coarse_iterations = tuple(cfg.iterations), tuple(cfg.coarse_iterations)
        self.coarse = bool(self.coarse_iterations) and len(self.coarse_iterations) < len(self.iterations)
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="open3d-align")
        self.Ks = None  # the reduced views' intrinsics
        self._levels = None  # (view shape, per level: intrinsics and pixel rays)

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
        if self.Ks is None:
            K = np.asarray(frame.K, dtype=float)
            # Pixel centres of a block-averaged image: u' = (u + 0.5)/s − 0.5.
            self.Ks = np.array([[K[0, 0] / s, 0.0, (K[0, 2] + 0.5) / s - 0.5],
                                [0.0, K[1, 1] / s, (K[1, 2] + 0.5) / s - 0.5], [0.0, 0.0, 1.0]])
            # Below 160×120 the coarsest levels hold too few pixels to track on (a 320×240 input at
            # downscale 2 tracks at full resolution, which then costs what a 640×480 one does coarse).
            self.coarse = self.coarse and depth.shape[1] // 2 >= COARSE_MIN_WIDTH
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
        return View(self._pyramid(gray * (gain * PHOTOMETRIC_WEIGHT), depth), int(valid.sum()), gray, depth, gain)

    def _pyramid(self, intensity: np.ndarray, depth: np.ndarray) -> list[Level]:
        """The view's levels, built as Open3D's legacy odometry builds them: intensity and depth smoothed
        by a 3×3 Gaussian (depth without a valid 3×3 neighbourhood becomes invalid, which drops the
        mixed pixels at depth edges), then halved level by level, intensity smoothed and averaged 2×2,
        depth averaged 2×2 where all four are valid."""
        o3c = self.o3d.core
        depth = cv2.GaussianBlur(np.where(depth > 0, depth, np.float32(np.nan)).astype(np.float32), (3, 3), 0,
                                 borderType=cv2.BORDER_REPLICATE)
        intensity = cv2.GaussianBlur(np.asarray(intensity, dtype=np.float32), (3, 3), 0)
        levels = []
        for i, (K, rays) in enumerate(self._rays(depth.shape)):
            if i:
                h, w = depth.shape[0] // 2, depth.shape[1] // 2
                depth = (depth[0 : 2 * h : 2, 0 : 2 * w : 2] + depth[0 : 2 * h : 2, 1 : 2 * w : 2]
                         + depth[1 : 2 * h : 2, 0 : 2 * w : 2] + depth[1 : 2 * h : 2, 1 : 2 * w : 2]) * np.float32(0.25)
                intensity = cv2.resize(cv2.GaussianBlur(intensity, (3, 3), 0), (w, h), interpolation=cv2.INTER_AREA)
            vertices = np.empty((*depth.shape, 3), np.float32)
            np.multiply(rays, depth[..., None], out=vertices)
            d, g = depth[..., None], np.ascontiguousarray(intensity[..., None])
            levels.append(Level(d, g, vertices, tuple(o3c.Tensor.from_numpy(a) for a in (d, g, vertices)),
                                K, int(np.count_nonzero(depth == depth))))
        return levels

    def _rays(self, shape: tuple[int, int]) -> list:
        """Per pyramid level of a view of `shape`: its intrinsics and each pixel's ray
        ((u − cx)/fx, (v − cy)/fy, 1), which a depth map scales into the vertex map."""
        if self._levels is None or self._levels[0] != shape:
            levels, K, (h, w) = [], self.Ks.copy(), shape
            for i in range(len(self.iterations)):
                if i:
                    h, w = h // 2, w // 2
                    K = K.copy()
                    K[:2] /= 2  # the pixel-centre shift of a 2×2 average is below what the iterations resolve
                v, u = np.mgrid[0:h, 0:w].astype(np.float32)
                rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
                levels.append((K, rays.astype(np.float32)))
            self._levels = (shape, levels)
        return self._levels[1]

    def _gradients(self, level: Level) -> tuple:
        """The level's depth and intensity gradients, computed on its first use as a target."""
        if level.gradients is None:
            o3c = self.o3d.core
            d, g = level.depth[..., 0], level.intensity[..., 0]
            # Unscaled 3×3 Sobel, as Open3D's kernels expect (they scale by 1/8); no depth gradient at
            # the edge of valid depth, as in Open3D's legacy odometry.
            grads = [np.nan_to_num(cv2.Sobel(d, cv2.CV_32F, *order, ksize=3), nan=0.0) for order in ((1, 0), (0, 1))]
            grads += [cv2.Sobel(g, cv2.CV_32F, *order, ksize=3) for order in ((1, 0), (0, 1))]
            level.gradients = tuple(o3c.Tensor.from_numpy(np.ascontiguousarray(x[..., None])) for x in grads)
        return level.gradients

    def project(self, cur: View, kf: View, T_k_c: np.ndarray, step: int = 1):
        """Move `cur`'s valid pixels (every `step`-th row and column) into `kf` by T_k_c: their pixel
        (v, u) in cur, their depth z_k in the keyframe's camera, the keyframe's depth and pixel where
        they land (0 / -1 where outside)."""
        v, u = np.nonzero(cur.depth[::step, ::step] > 0)
        v, u = v * step, u * step
        p_c = backproject(np.stack([u, v], 1), cur.depth[v, u].astype(np.float64), self.Ks)
        z_k, vk, uk, inside = land(p_c, T_k_c, self.Ks, kf.depth.shape)
        return v, u, z_k, np.where(inside, kf.depth[vk, uk], 0.0), vk, uk

    def score(self, cur: View, kf: View, T_k_c: np.ndarray) -> float:
        """Photometric disagreement of an alignment (lower is better): the mean absolute difference of
        gain-normalised intensity over the pixels whose geometry agrees, with pixels that leave the
        keyframe counted as a full mismatch. Unlike the fitness (a geometric inlier count), this
        separates the right answer from one slid along a plane. A mean: every other row and column is
        enough."""
        v, u, z, z_kf, vk, uk = self.project(cur, kf, T_k_c, step=2)
        if len(z) == 0:
            return np.inf
        agree = (z_kf > 0) & (np.abs(z - z_kf) < self.depth_outlier)
        g_cur = cur.gray[v, u] * cur.gain
        g_kf = kf.gray[vk, uk] * kf.gain
        err = np.where(agree, np.abs(g_cur - g_kf), 0.5)
        return float(err.mean())

    def align(self, source: View, target: View, T_init: np.ndarray, coarse: bool = False) -> tuple[np.ndarray, float]:
        """T_target_source and its fitness: the fraction of the target's valid pixels with a
        correspondence (0 when the alignment failed). `coarse`: without the finest level."""
        coarse = coarse and self.coarse
        iterations = self.coarse_iterations if coarse else self.iterations
        first = len(self.iterations) - len(iterations)
        odo, o3c = self.o3d.t.pipelines.odometry, self.o3d.core
        T = np.asarray(T_init, dtype=float)
        gain = self._relative_gain(source.levels[first], target.levels[first], T)
        for i, n_iter in zip(range(len(self.iterations) - 1, first - 1, -1), iterations, strict=True):
            src, tgt = source.levels[i], target.levels[i]
            intensity = o3c.Tensor.from_numpy(src.intensity * np.float32(gain))
            d_dx, d_dy, i_dx, i_dy = self._gradients(tgt)
            K = o3c.Tensor(tgt.K)
            for _ in range(n_iter):
                try:
                    r = odo.compute_odometry_result_hybrid(
                        src.tensors[0], tgt.tensors[0], intensity, tgt.tensors[1], d_dx, d_dy, i_dx, i_dy,
                        src.tensors[2], K, o3c.Tensor(T), self.depth_outlier, HUBER_OFF, HUBER_OFF)
                    delta = r.transformation.numpy()
                except RuntimeError:  # a singular system
                    delta = None
                # Too few correspondences on a level: the coarse levels only widen the basin, so the
                # alignment goes on at the next finer one.
                if delta is None or r.fitness * src.depth.size < MIN_CORRESPONDENCES or not np.isfinite(delta).all():
                    break
                T = delta @ T
                if np.abs(delta[:3, 3]).max() < CONVERGED and np.abs(delta[:3, :3] - np.eye(3)).max() < CONVERGED:
                    break
        fitness = len(self._correspondences(source.levels[first], target.levels[first], T)[0]) \
            / max(target.levels[first].n, 1)
        if fitness == 0.0:
            return np.asarray(T_init, dtype=float), 0.0
        # Open3D solves in float32: its rotation is orthonormal to ~1e-6 only, and it builds on T_init,
        # so through keyframe chains and velocity predictions the error compounds into poses that scale
        # and shear the world.
        T[:3, :3] = project_to_so3(T[:3, :3])
        return T, fitness

    def _relative_gain(self, source: Level, target: Level, T_t_s: np.ndarray) -> float:
        """The factor that brings the source's mean intensity over its correspondences at T_t_s to the
        target's (Open3D's legacy odometry normalises both so): each view's gain is normalised over its
        own valid pixels, and views with different exclusions would otherwise differ by an offset that
        the photometric term reads as motion along a plane."""
        i_s, i_t = self._correspondences(source, target, T_t_s)
        if len(i_s) == 0:
            return 1.0
        mean_s = float(source.intensity.reshape(-1)[i_s].mean())
        return float(target.intensity.reshape(-1)[i_t].mean()) / mean_s if mean_s > 0 else 1.0

    def _correspondences(self, source: Level, target: Level, T_t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Source pixels that, moved by T_t_s, land on a target pixel within the outlier distance of its
        depth: their flat indices in the source and in the target."""
        valid = np.flatnonzero(np.isfinite(source.depth[..., 0]))
        z, v, u, inside = land(source.vertices.reshape(-1, 3)[valid], T_t_s, target.K, target.depth.shape[:2])
        # NaN (no target depth) compares False.
        agree = inside & (np.abs(target.depth[v, u, 0] - z) <= self.depth_outlier)
        w = target.depth.shape[1]
        return valid[agree], v[agree] * w + u[agree]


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
