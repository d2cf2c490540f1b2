"""Open3D RGB-D odometry: dense, multi-scale, hybrid photometric + geometric alignment (Park et al.
2017: intensity residuals plus point-to-plane depth residuals), frame to keyframe.

Why hybrid: handheld indoor views are often dominated by a few planes (a cabinet front, a wall) on
which geometry alone slides; the photometric term pins the in-plane motion wherever there is texture,
the geometric term keeps it stable where there is none.

Why keyframes: chaining frame-to-frame estimates integrates every frame's error. Each frame is instead
aligned to the current keyframe, so error grows only when the keyframe changes — when the camera has
moved or turned far enough from it, or when the overlap with it drops.

Why revisits: a handheld camera in a room keeps coming back to views it has seen (it turns from one
cabinet to the next and back). Keyframes are kept (the first `max_keyframes`, shared between maps, at
the reduced resolution, with their poses); when the keyframe must change and a kept keyframe lies
within the keyframe radius of the current pose, the frame is aligned to that old keyframe and, if it
overlaps well, moves less than 2 cm / 1° from the running estimate and agrees photometrically at least
as well as with the current keyframe, the old keyframe becomes the reference and the frame's pose is
re-expressed through it. Drift then stops growing in places already mapped, instead of accumulating
with every new keyframe (a frame-to-model scheme without the model's cost: one extra alignment per
keyframe change).

Basins: each alignment starts twice, from the constant-velocity prediction and from "no motion since
the previous frame", and the result whose photometric disagreement with the keyframe is lower wins
(the solver's own fitness counts geometric inliers, which a slide along a plane keeps). A result that
jumps away from the prediction is re-solved against the previous frame, which becomes the keyframe.
After frames without a pose (a covered view, a transit too fast for the pyramid) only a keyframe-grade
overlap re-acquires tracking: the camera may have turned far meanwhile, and a weak match is then a
wrong basin. A 4-level pyramid (coarsest 40×30 for 640×480 input) lets fast transits converge — the
synthetic camera moves up to 12 cm and 6° per frame between interactions on easy sequences.

Why sparse relocalisation: beyond the pyramid's basin (a 10 cm, 5° step facing a wall 1.4 m away is
already beyond it) both dense starts converge to a wrong basin whose geometry still fits — a slide
along the wall — and nothing flags it. So whenever the keyframe alignment fails or jumps, ORB features
of the frame are matched to those of the last tracked frame and of the keyframe, lifted with the
reference's depth and solved by PnP RANSAC; that pose, refined densely, joins the dense candidates
(keyframe-grade fitness required) and the photometric disagreement picks among them. It needs no
start, so it also re-acquires a camera that moved on while frames were lost, as long as the view still
overlaps the last tracked frame or keyframe; while lost, `relocalise_keyframes` kept keyframes a frame
are also tried in turn (a place seen before), each accepted only if the dense refinement leaves its
sparse pose nearly unchanged. Every other candidate must lie within a handheld camera's step of the
last pose (`max_step_*`, times the frames since it).

Why maps: a transit fast and blurred enough that no frame overlaps the last tracked one (office hard 5:
12 cm, 11° a frame, 70–300 ORB features left), or a static-scene check whose reference went stale
(below), loses track in a place not seen before, and the camera may never come back close enough to a
kept keyframe (office hard 5's revisits: dense fitness 0.23–0.39 from the true pose). Staying unknown
until then left 24–90 % of each hard sequence without a pose. So after `reset_after` frames without one,
the next frame with depth that still re-acquires nothing (the last frame, the keyframe, kept keyframes)
starts tracking again as a new map: anchored where the camera was last
seen (a guess, off by the unknown motion while lost), its poses tagged with a new map id
(`PoseEstimate.map`). Poses of one map are consistent with each other, not with those of another map.
While in such a map, `join_keyframes` kept keyframes of older maps a frame are tried as places seen
before (sparse pose, dense refinement, keyframe-grade fitness); when one matches, the current map is
re-expressed in that older map's frame, and its id is resumed (a join). Downstream, the map id keeps a
segment from mixing worlds (`streamer.commands.run`) and evaluation registers each map on its own.

Backend: `o3d.pipelines.odometry.compute_rgbd_odometry` with `RGBDOdometryJacobianFromHybridTerm`.
Open3D's tensor pipeline (`o3d.t.pipelines.odometry.rgbd_odometry_multi_scale`, `Method.Hybrid`) is
about 3× cheaper per alignment here, but its basin of convergence was far narrower on the synthetic
sequences (from rest, 4 cm of motion: 40–70 mm error against < 1 mm for this one), so it is not used.

Each image's gain is normalised (mean intensity over the pixels used) so that auto-exposure changes are
not read as motion. Frames are aligned at a reduced resolution (`downscale`). The hand and the moving
part (`exclude`) are removed by zeroing their depth, which removes them from both terms; in the view
kept as the next frames' reference, what `exclude` adds to its core (a part's plane region) comes back
where it agrees with the static scene (`_reference`).

Why a static-scene check: `exclude` misses part of a moving object — the hull of the points tracked on
a drawer's front leaves out its box behind the front and the front's growth as it comes closer (kitchen
hard: 40–55 % of a drawer that fills 60 % of the view). What is left in drags the alignment, and more so
once the keyframe is renewed mid-interaction: the new keyframe holds the same moving pixels, a frame's
step of motion away, and they agree. So while more than `clean_max_excluded` of a frame is excluded (a
part is being operated), the aligned frame is checked against the last keyframe taken while little was
excluded (the static scene): pixels that land more than `moving_threshold` (plus the sensor's noise)
in front of or behind that keyframe's surface have moved since, and the frame is re-solved without
them; the reduced frame is what later frames and keyframes see. The part's displacement since that
keyframe grows with every frame, so it crosses the threshold however slowly it moves. Only regions of
such pixels touching the excluded area count (what moves is the operated object; a wrong pose would
instead put disagreement all over the view). The removal is not capped: a drawer pulled towards the
camera may take most of the view, and keeping half of it in drags the estimate by centimetres (the
drawer-pull test: 46 mm with a cap at half the pixels, 2–4 mm without); the re-solve must still pass
`min_fitness`, else the frame keeps its first solution. Not solved: in a long interaction the camera
may turn 25–35° away from the clean keyframe; disocclusions and small pose errors then make static
pixels disagree as well, the check removes most of the static scene along with the part, and the
alignments that follow fail (kitchen hard at frame 344; tracking then goes on in a new map, see "Why
maps"). Guards tried
on recorded exclusion masks: a bound on the clean keyframe's distance (20 cm, 16°), flagging only
pixels in front of its surface, and a bound on the disagreement far from the mask raised kitchen
hard's ATE from 0.68 % to 1.8, 1.1 and 1.5 % (the last also fails the drawer-pull test); a minimum
overlap with the clean keyframe left kitchen hard 5 lost from frame 46. What did cure kitchen hard 5's
loss at frame 46 (it now tracks to frame 416) is bounding the re-solve: removing what moved may correct
the pose by a part's step, not by more than the jump bounds.

Poses are in the OpenCV camera frame; the world is anchored at the first frame's pose (its
ground-truth pose when it has one, else identity).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from estimator.frame import Frame
from estimator.geometry import make_T, project_to_so3, se3_inv, so3_log
from estimator.lifting import backproject
from streamer.config import OdometryConfig
from streamer.poses.base import NO_EXCLUSION, Exclusion, PoseEstimate, untrusted
from streamer.poses.kiss_icp import anchor


def _open3d():
    try:
        import open3d as o3d
    except ImportError as e:
        raise ImportError(
            "--poses open3d needs open3d (pip install 'open3d>=0.19'; on Debian it also needs the system "
            "library libusb-1.0: apt-get install libusb-1.0-0)"
        ) from e
    return o3d


@dataclass
class _View:
    """One frame as the odometry sees it: Open3D's RGB-D image, its valid-depth count, and the numpy
    intensity and depth (at the reduced resolution) it was built from."""

    rgbd: object
    n: int
    gray: np.ndarray
    depth: np.ndarray
    gain: float
    features: tuple | None = None  # (pixels (n, 2), ORB descriptors) once `_features` computed them


@dataclass
class _Candidate:
    """A pose for a frame the keyframe alignment failed on: T_ref_c against `ref` (view, T_w_ref), from
    a dense start (`dense`), sparse matches to the last frame or keyframe (`sparse`) or to a kept
    keyframe while lost (`stored`)."""

    ref: tuple
    T_ref_c: np.ndarray
    fitness: float
    kind: str
    map: int  # the map `ref` belongs to


def _depth_at(view: _View, uv: np.ndarray) -> np.ndarray:
    """The view's depth at the pixels nearest to `uv` (N, 2) (0: none)."""
    h, w = view.depth.shape
    u = np.clip(np.round(uv[:, 0]).astype(int), 0, w - 1)
    v = np.clip(np.round(uv[:, 1]).astype(int), 0, h - 1)
    return view.depth[v, u].astype(np.float64)


def _motion(T: np.ndarray) -> tuple[float, float]:
    """(translation m, rotation rad) of a rigid transform."""
    return float(np.linalg.norm(T[:3, 3])), float(np.linalg.norm(so3_log(T[:3, :3])))


class Open3dPoses:
    """Online Open3D RGB-D odometry: `provider(frame, exclude)` → T_wc of this frame.

    cfg: the `odometry` section (min/max range bound the depth used); T_w_c0: the first frame's pose in
    the world (None: the first frame's own `T_wc` — its ground truth — when it has one, else identity).
    downscale: integer image reduction before alignment; iterations: per
    pyramid level, coarse to fine. The keyframe changes when the camera is `kf_translation` m or
    `kf_rotation_deg` from it, or its fitness drops below `kf_min_fitness`. A result more than
    `jump_translation` m / `jump_rotation_deg` from the constant-velocity prediction is distrusted.
    At most `max_keyframes` keyframes are kept for revisits (0: no revisits; ~1.2 MB each at
    downscale 2 for 640×480); a revisit may correct the running pose by at most `revisit_translation`
    m / `revisit_rotation_deg`. `relocalise`: try sparse ORB + PnP poses when the dense alignment fails
    or jumps (each needs `sparse_min_inliers` RANSAC inliers; while lost, also against
    `relocalise_keyframes` kept keyframes a frame); a recovered pose more than `max_step_translation` m
    / `max_step_rotation_deg` a frame from the last one is rejected. After `reset_after` frames without a
    pose a new map starts (0: never); while in one, `join_keyframes` kept keyframes of older maps a frame
    are tried for a join (module docstring).
    """

    name = "open3d"
    uses_exclude = True

    def __init__(
        self,
        cfg: OdometryConfig | None = None,
        T_w_c0: np.ndarray | None = None,
        downscale: int = 2,
        iterations: tuple[int, ...] = (20, 20, 10, 5),
        depth_outlier: float = 0.03,
        kf_translation: float = 0.10,
        kf_rotation_deg: float = 8.0,
        kf_min_fitness: float = 0.6,
        jump_translation: float = 0.03,
        jump_rotation_deg: float = 3.0,
        min_fitness: float = 0.2,
        two_starts: bool = True,
        moving_threshold: float = 0.02,
        moving_min_fraction: float = 0.02,
        clean_max_excluded: float = 0.1,
        max_keyframes: int = 100,
        revisit_translation: float = 0.02,
        revisit_rotation_deg: float = 1.0,
        max_step_translation: float = 0.3,
        max_step_rotation_deg: float = 30.0,
        relocalise: bool = True,
        relocalise_keyframes: int = 8,
        sparse_min_inliers: int = 30,
        reset_after: int = 5,
        join_keyframes: int = 2,
    ):
        self.o3d = _open3d()
        self.cfg = cfg or OdometryConfig()
        self.T_w_c0 = None if T_w_c0 is None else np.asarray(T_w_c0, dtype=float)
        self.downscale = int(max(1, downscale))
        odo = self.o3d.pipelines.odometry
        self._jacobian = odo.RGBDOdometryJacobianFromHybridTerm()
        # Open3D reads the iteration counts coarse to fine, like `iterations`.
        self._option = odo.OdometryOption(
            iteration_number_per_pyramid_level=self.o3d.utility.IntVector([int(n) for n in iterations]),
            depth_diff_max=depth_outlier,
            depth_min=self.cfg.min_range,
            depth_max=self.cfg.max_range,
        )
        self.kf_translation, self.kf_rotation = kf_translation, np.radians(kf_rotation_deg)
        self.kf_min_fitness = kf_min_fitness
        self.jump_translation, self.jump_rotation = jump_translation, np.radians(jump_rotation_deg)
        self.min_fitness = min_fitness
        self.two_starts = two_starts
        self.moving_threshold = moving_threshold
        self.moving_min_fraction = moving_min_fraction
        self.clean_max_excluded = clean_max_excluded
        self.core_only = 0  # frames aligned with only the core of the exclusion (`__call__`)
        self.moving_pixels = 0  # pixels the static-scene check removed from the last frame it changed
        self._Ks = None
        self._intrinsic = None
        self._kf = None  # (rgbd, T_w_k)
        self._clean = None  # the last keyframe taken while at most `clean_max_excluded` was excluded
        self._prev = None  # (rgbd, T_w_c) of the last tracked frame
        self._T_k_prev = np.eye(4)
        self._velocity = np.eye(4)  # T_prev_c of the last step: the constant-velocity prediction
        self.max_keyframes = int(max_keyframes)
        self.revisit_translation, self.revisit_rotation = revisit_translation, np.radians(revisit_rotation_deg)
        self._kept: list[tuple[_View, np.ndarray, int]] = []  # kept keyframes: (view, T_w_k, map)
        self.keyframes = 0
        self.recoveries = 0
        self.relocalisations = 0
        self.relocalise = relocalise
        self.max_step_translation, self.max_step_rotation = max_step_translation, np.radians(max_step_rotation_deg)
        self.relocalise_keyframes = int(relocalise_keyframes)
        self._cursor = 0  # the next kept keyframe to try while lost (round robin)
        self.sparse_min_inliers = int(sparse_min_inliers)
        self._orb = cv2.ORB_create(nfeatures=1500, fastThreshold=7, edgeThreshold=19, patchSize=19)
        self._matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
        self.revisits = 0
        self._lost = 0  # frames without a pose since the last tracked one
        self.reset_after = int(reset_after)
        self.join_keyframes = int(join_keyframes)
        self.map = 0  # the current map: poses of different maps are not registered to each other
        self.resets = 0
        self.joins = 0
        self._join_cursor = 0

    def _rgbd(self, frame: Frame, exclude: np.ndarray | None, gray: np.ndarray | None = None) -> _View:
        """The frame's view without the `exclude` pixels' depth; `gray`: the frame's reduced intensity
        when another view of the same frame has it already."""
        s = self.downscale
        depth = np.asarray(frame.depth, dtype=np.float32).copy()
        depth[~np.isfinite(depth)] = 0.0
        if exclude is not None:
            depth[np.asarray(exclude, dtype=bool)] = 0.0
        depth[(depth < self.cfg.min_range) | (depth > self.cfg.max_range)] = 0.0
        if s > 1:
            h, w = depth.shape[0] // s, depth.shape[1] // s
            # Nearest keeps depth edges sharp (no mixed foreground/background depths).
            depth = np.ascontiguousarray(depth[s // 2 :: s, s // 2 :: s][:h, :w])
        if self._intrinsic is None:
            K = np.asarray(frame.K, dtype=float)
            h, w = depth.shape
            # Pixel centres of a block-averaged image: u' = (u + 0.5)/s − 0.5.
            self._Ks = np.array([[K[0, 0] / s, 0.0, (K[0, 2] + 0.5) / s - 0.5],
                                 [0.0, K[1, 1] / s, (K[1, 2] + 0.5) / s - 0.5], [0.0, 0.0, 1.0]])
            self._intrinsic = self.o3d.camera.PinholeCameraIntrinsic(
                w, h, self._Ks[0, 0], self._Ks[1, 1], self._Ks[0, 2], self._Ks[1, 2])
        if gray is None:
            rgb = np.asarray(frame.rgb)
            if s > 1:
                rgb = cv2.resize(rgb, depth.shape[::-1], interpolation=cv2.INTER_AREA)
            gray = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY).astype(np.float32)
        return self._view(gray, depth)

    def _view(self, gray: np.ndarray, depth: np.ndarray) -> _View:
        o3d = self.o3d
        valid = depth > 0
        # Auto-exposure rescales the whole image as the hand or a dark part enters the view, which the
        # photometric term would read as motion: normalise the gain by the mean over the pixels used.
        gain = 0.5 / max(float(gray[valid].mean()) if valid.any() else float(gray.mean()), 1.0)
        rgbd = o3d.geometry.RGBDImage()
        rgbd.color = o3d.geometry.Image(np.ascontiguousarray(gray * gain))
        rgbd.depth = o3d.geometry.Image(depth)
        return _View(rgbd, int(valid.sum()), gray, depth, gain)

    def _project(self, cur: _View, kf: _View, T_k_c: np.ndarray):
        """Move `cur`'s valid pixels into `kf` by T_k_c: their pixel (v, u) in cur, their depth z_k in the
        keyframe's camera, the keyframe's depth and pixel where they land (0 / -1 where outside)."""
        v, u = np.nonzero(cur.depth > 0)
        z = cur.depth[v, u].astype(np.float64)
        Ks = self._Ks
        p_c = np.stack([(u - Ks[0, 2]) / Ks[0, 0] * z, (v - Ks[1, 2]) / Ks[1, 1] * z, z], 1)
        p_k = p_c @ T_k_c[:3, :3].T + T_k_c[:3, 3]
        front = p_k[:, 2] > 1e-3
        zs = np.where(front, p_k[:, 2], 1.0)
        uk = np.round(Ks[0, 0] * p_k[:, 0] / zs + Ks[0, 2]).astype(int)
        vk = np.round(Ks[1, 1] * p_k[:, 1] / zs + Ks[1, 2]).astype(int)
        h, w = kf.depth.shape
        inside = front & (uk >= 0) & (uk < w) & (vk >= 0) & (vk < h)
        uk, vk = np.where(inside, uk, 0), np.where(inside, vk, 0)
        z_kf = np.where(inside, kf.depth[vk, uk], 0.0)
        return v, u, p_k[:, 2], z_kf, vk, uk

    def _tolerance(self, z: np.ndarray) -> np.ndarray:
        """How far a static pixel at depth z may land from the keyframe's surface: the sensor's axial
        noise grows with z² (σ ≈ 1.2 mm + 1.9 mm·(z − 0.4)²), 3σ plus `moving_threshold`."""
        return self.moving_threshold + 3.0 * (0.0012 + 0.0019 * (z - 0.4) ** 2)

    def _moving(self, cur: _View, kf: _View, T_k_c: np.ndarray) -> np.ndarray:
        """Pixels of `cur` whose depth, moved into the keyframe by T_k_c, lands well in front of or
        behind the keyframe's surface: things that moved (a door swinging, an arm) rather than the
        camera. Both images are of the same static scene elsewhere, so a correct T_k_c leaves only
        noise there."""
        v, u, z, z_kf, _, _ = self._project(cur, kf, T_k_c)
        moved = (z_kf > 0) & (np.abs(z - z_kf) > self._tolerance(z))
        mask = np.zeros(cur.depth.shape, bool)
        mask[v[moved], u[moved]] = True
        return mask

    def _without_moving(self, cur: _View, exclude: np.ndarray, T_w_k: np.ndarray, T_k_c: np.ndarray,
                        fitness: float) -> tuple[_View, np.ndarray, float, np.ndarray | None]:
        """The static-scene check (module docstring): `cur` without the pixels that disagree with the
        last clean keyframe, re-solved against the current keyframe, and those pixels — or everything
        unchanged (and None) when there is nothing to remove or the check is not trusted."""
        if self._clean is None or self._clean[0] is self._kf[0]:
            return cur, T_k_c, fitness, None  # the alignment itself was against the static scene
        clean, T_w_s = self._clean
        moving = self._moving(cur, clean, se3_inv(T_w_s) @ T_w_k @ T_k_c)
        s = self.downscale
        h, w = cur.depth.shape
        near = cv2.dilate(np.asarray(exclude, np.uint8)[s // 2 :: s, s // 2 :: s][:h, :w],
                          np.ones((31, 31), np.uint8)) > 0
        _, regions = cv2.connectedComponents(moving.astype(np.uint8), connectivity=8)
        touching = np.unique(regions[near & moving])
        moving = np.isin(regions, touching[touching > 0])
        n = int(moving.sum())
        if n <= self.moving_min_fraction * cur.n:
            return cur, T_k_c, fitness, None
        depth = cur.depth.copy()
        depth[moving] = 0.0
        still = self._view(cur.gray, depth)
        if still.n < 500:
            return cur, T_k_c, fitness, None
        T2, fit2 = self._align(still, self._kf[0], T_k_c)
        # Removing what moved corrects the pose by what the part dragged it in one frame (millimetres to
        # a part's step); a re-solve that jumps further has lost its basin on the reduced view (a 150-frame
        # test sequence: 27 cm, in some runs only: Open3D's sums are not always deterministic).
        t, r = _motion(se3_inv(T_k_c) @ T2)
        if fit2 < self.min_fitness or t > self.jump_translation or r > self.jump_rotation:
            return cur, T_k_c, fitness, None
        self.moving_pixels = n
        return still, T2, fit2, moving

    def _score(self, cur: _View, kf: _View, T_k_c: np.ndarray) -> float:
        """Photometric disagreement of an alignment (lower is better): the mean absolute difference of
        gain-normalised intensity over the pixels whose geometry agrees, with pixels that leave the
        keyframe counted as a full mismatch. Unlike the fitness (a geometric inlier count), this
        separates the right answer from one slid along a plane."""
        v, u, z, z_kf, vk, uk = self._project(cur, kf, T_k_c)
        if len(z) == 0:
            return np.inf
        agree = (z_kf > 0) & (np.abs(z - z_kf) < self._option.depth_diff_max)
        g_cur = cur.gray[v, u] * cur.gain
        g_kf = kf.gray[vk, uk] * kf.gain
        err = np.where(agree, np.abs(g_cur - g_kf), 0.5)
        return float(err.mean())

    def _align(self, source: _View, target: _View, T_init: np.ndarray) -> tuple[np.ndarray, float]:
        """T_target_source and its fitness: the fraction of the target's valid pixels with a
        correspondence (0 when the alignment failed)."""
        ok, T, info = self.o3d.pipelines.odometry.compute_rgbd_odometry(
            source.rgbd, target.rgbd, self._intrinsic, np.asarray(T_init, dtype=float),
            self._jacobian, self._option,
        )
        T = np.array(T, dtype=float)
        if not ok or not np.isfinite(T).all():
            return np.asarray(T_init, dtype=float), 0.0
        # Open3D solves in float32: its rotation is orthonormal to ~1e-6 only, and it builds on T_init,
        # so through keyframe chains and velocity predictions the error compounds (measured: rotation
        # blocks 3–87 % off orthonormal after 450 frames, i.e. poses that scale and shear the world).
        T[:3, :3] = project_to_so3(T[:3, :3])
        # The information matrix is Σ GᵀG over the correspondences, with a 1 in the z-translation
        # entry of one row per correspondence: entry (5, 5) counts them.
        return T, float(np.asarray(info)[5, 5]) / max(target.n, 1)

    def _plausible(self, step: np.ndarray) -> bool:
        """Is `step` (T_prev_c) within the jump bounds of the constant-velocity prediction?"""
        t, r = _motion(se3_inv(self._velocity) @ step)
        return t <= self.jump_translation and r <= self.jump_rotation

    def _two_starts(self, cur: _View, kf_view: _View, min_fit: float) -> tuple[np.ndarray, float]:
        """Two starts, the constant-velocity prediction and "no motion since the previous frame": the
        hybrid cost has shallow local minima near the truth on planar, repetitively textured views, and
        handheld motion is too jerky for either start to be always the nearer. The photometric
        disagreement of each result (`_score`) picks the basin."""
        T_k_c, fitness = self._align(cur, kf_view, self._T_k_prev @ self._velocity)
        if self.two_starts:
            T_k_c2, fitness2 = self._align(cur, kf_view, self._T_k_prev)
            if fitness2 >= min_fit and (
                    fitness < min_fit
                    or self._score(cur, kf_view, T_k_c2) < self._score(cur, kf_view, T_k_c)):
                T_k_c, fitness = T_k_c2, fitness2
        return T_k_c, fitness

    def __call__(self, frame: Frame, exclusion: Exclusion = NO_EXCLUSION) -> PoseEstimate:
        exclude = untrusted(frame, exclusion.mask)
        core = None if exclusion.core is None else untrusted(frame, exclusion.core)
        cur = self._rgbd(frame, exclude)
        if self._kf is None:
            return self._start_map(frame, cur) if cur.n >= 500 else self._lose(
                f"open3d: only {cur.n} valid depth pixels")
        kf_view, T_w_k = self._kf
        # Re-acquiring after frames without a pose, the camera may have turned far (kitchen hard: 100°
        # in 9 frames while the view was covered): only a keyframe-grade overlap is evidence enough,
        # a weak one is a wrong basin that would put every later pose off by the turn.
        min_fit = self.min_fitness if self._lost == 0 else self.kf_min_fitness
        T_k_c, fitness = self._two_starts(cur, kf_view, min_fit) if cur.n >= 500 else (self._T_k_prev, 0.0)
        if fitness < min_fit and core is not None and self._lost == 0:
            # What `exclude` adds to its core (the plane region of a part, with the static surfaces
            # coplanar with it) may leave too little to align on (kitchen hard seed 5: 87 % of the view
            # excluded, fitness 0.07): the core alone is excluded then; the part's drag is the lesser
            # harm than losing track.
            cur2 = self._rgbd(frame, core, cur.gray) if not np.array_equal(core, exclude) else None
            if cur2 is not None and cur2.n >= 500:
                T2, fit2 = self._two_starts(cur2, kf_view, min_fit)
                if fit2 > fitness:
                    cur, exclude, T_k_c, fitness = cur2, core, T2, fit2
                    self.core_only += 1
        if cur.n < 500:
            return self._lose(f"open3d: only {cur.n} valid depth pixels")
        if fitness < min_fit or not self._plausible(se3_inv(self._T_k_prev) @ T_k_c):
            # Wrong basin or lost overlap with the keyframe: re-solve against the previous frame, from
            # the prediction and from rest, and from sparse matches, which need no start (a turn faster
            # than the pyramid's basin, or a camera that moved on while frames were lost, leaves both
            # dense starts in a wrong basin whose geometry still fits, e.g. sliding along a wall). The
            # photometric disagreement picks among them.
            candidates = []
            for init in (self._velocity, np.eye(4)):
                T_p_c, fit = self._align(cur, self._prev[0], init)
                if fit >= min_fit:
                    candidates.append(_Candidate(self._prev, T_p_c, fit, "dense", self.map))
            if self.relocalise:
                candidates += self._sparse_candidates(cur)
            # A handheld camera does not move more than `max_step` between frames (30 cm, 30° at
            # 15 Hz: the fastest synthetic transits are 30 cm, 22°): a larger step is a wrong basin
            # that happens to fit, such as a plane matched to another plane (office hard: 68°). A kept
            # keyframe matched while lost has no such bound: the camera may be anywhere by then.
            candidates = [c for c in candidates if c.kind == "stored" or self._within_step(
                se3_inv(self._prev[1]) @ c.ref[1] @ c.T_ref_c, self._lost + 1)]
            if not candidates:
                if self.reset_after and self._lost >= self.reset_after:
                    return self._start_map(frame, cur)  # lost for good here: track on in a new map
                return self._lose("open3d: RGB-D odometry found no consistent alignment")
            best = min(candidates, key=lambda c: self._score(cur, c.ref[0], c.T_ref_c))
            self.recoveries += 1
            self.relocalisations += best.kind != "dense"
            self.map = best.map  # a kept keyframe of an older map, matched while lost, resumes that map
            if best.ref[0] is not self._kf[0]:
                self._kf = best.ref
                self.keyframes += 1
                if best.kind != "stored":  # a stored one is kept already
                    self._keep(self._kf)
            T_w_k, T_k_c, fitness = best.ref[1], best.T_ref_c, best.fitness
        excluded = 0.0 if exclude is None else float(np.mean(exclude))
        moved = None
        if self.moving_threshold > 0 and excluded > self.clean_max_excluded:
            cur, T_k_c, fitness, moved = self._without_moving(cur, exclude, T_w_k, T_k_c, fitness)
        T_w_c = T_w_k @ T_k_c
        ref = self._reference(frame, cur, exclude, core, moved, T_w_c)
        self._velocity = se3_inv(self._prev[1]) @ T_w_c if self._lost == 0 else np.eye(4)
        self._lost = 0
        self._prev = (ref, T_w_c)
        self._T_k_prev = T_k_c
        t, r = _motion(T_k_c)
        if t > self.kf_translation or r > self.kf_rotation or fitness < self.kf_min_fitness:
            old = self._revisit(cur, T_w_c, self._score(cur, self._kf[0], T_k_c))
            if old is not None:
                # A kept keyframe sees this place: it becomes the reference, and the frame's pose is
                # re-expressed through it (the drift since that keyframe is dropped, not carried on).
                self._kf, self._T_k_prev = (old[0], old[1]), old[2]
                T_w_c = old[1] @ old[2]
                self._prev = (ref, T_w_c)
                self.revisits += 1
            else:
                # This frame, well registered, becomes the new reference.
                self._kf = (ref, T_w_c)
                self._T_k_prev = np.eye(4)
                self.keyframes += 1
                self._keep(self._kf)
                if excluded <= self.clean_max_excluded:
                    self._clean = self._kf
        if self.map > 0 and self.relocalise:
            T_w_c = self._join(cur, T_w_c)
        return PoseEstimate(T_w_c, map=self.map)

    def _reference(self, frame: Frame, cur: _View, exclude: np.ndarray | None, core: np.ndarray | None,
                   moved: np.ndarray | None, T_w_c: np.ndarray) -> _View:
        """The view of this frame that later frames align to (as the previous frame or a keyframe).

        What `exclude` adds to its core (the part's plane region) is mostly the part, but with it the
        static surfaces coplanar with a part barely opened, and a reference without them can lose what
        pins the view: office easy 4, frame 64 against the keyframe of frame 54, whose region had taken
        7 000 more pixels (13 %) than the ground-truth object masks, came out 25–28 mm off whatever
        frame 64 excluded, and 0.3 mm off against frame 54 with only the object masks out. Nor can the
        reference simply keep the part: unexcluded pixels of it in later frames then match it a step
        away and drag them (kitchen hard 5, a drawer pulled towards the camera: 6° in one frame). So
        the added pixels go back into the reference where they agree with the last clean keyframe (the
        static scene, `_moving`'s test), i.e. where nothing has moved since; the rest stay out, as do
        the pixels the static-scene check removed (`moved`)."""
        if core is None or exclude is None or core is exclude or np.array_equal(core, exclude) \
                or self._clean is None:
            return cur
        ref = self._rgbd(frame, core, cur.gray)
        s = self.downscale
        h, w = ref.depth.shape
        added = (exclude & ~core)[s // 2 :: s, s // 2 :: s][:h, :w] & (ref.depth > 0)
        clean, T_w_s = self._clean
        v, u, z, z_kf, _, _ = self._project(ref, clean, se3_inv(T_w_s) @ T_w_c)
        agree = np.zeros(ref.depth.shape, bool)
        ok = (z_kf > 0) & (np.abs(z - z_kf) <= self._tolerance(z))
        agree[v[ok], u[ok]] = True
        drop = added & ~agree if moved is None else (added & ~agree) | moved
        return self._view(ref.gray, np.where(drop, 0.0, ref.depth).astype(np.float32))

    def _start_map(self, frame: Frame, cur: _View) -> PoseEstimate:
        """Start a map at this frame: the first one at the world's anchor; when a frame with depth still
        finds no alignment after `reset_after` frames without a pose, a new one where the camera was last
        seen. That is only a guess, its offset from the old map unknown (the motion while lost), so its
        poses carry a new map id until a kept keyframe of an older map is matched (`_join`)."""
        if self._kf is None:
            if self.T_w_c0 is None:
                self.T_w_c0 = anchor(frame)
            T_w_c = self.T_w_c0.copy()
        else:
            T_w_c = self._prev[1].copy()
            self.resets += 1
            self.map = self.resets
        self._kf = (cur, T_w_c)
        self._prev = (cur, T_w_c.copy())
        self._clean = self._kf
        self._T_k_prev, self._velocity = np.eye(4), np.eye(4)
        self.keyframes += 1
        self._lost = 0
        self._keep(self._kf)
        return PoseEstimate(T_w_c.copy(), map=self.map)

    def _join(self, cur: _View, T_w_c: np.ndarray) -> np.ndarray:
        """While in a map started after losing track, try `join_keyframes` kept keyframes of older maps
        a frame (round robin) as places seen before: when `cur` relocalises to one (`_relocalise_to`,
        as to any kept keyframe), the current map is re-expressed in that older map's frame and
        tracking goes on there. Returns T_w_c in the map tracked after this frame."""
        older = [kf for kf in self._kept if kf[2] < self.map]
        for i in range(min(self.join_keyframes, len(older))):
            view, T_w_k, m = older[(self._join_cursor + i) % len(older)]
            found = self._relocalise_to(cur, view, unchanged=True)
            if found is None:
                continue
            C = T_w_k @ found[0] @ se3_inv(T_w_c)  # the current map's frame → map m's frame
            self._kept = [(v, C @ T, m) if mk == self.map else (v, T, mk) for v, T, mk in self._kept]
            self._kf, self._prev = (self._kf[0], C @ self._kf[1]), (self._prev[0], C @ self._prev[1])
            self._clean = (self._clean[0], C @ self._clean[1])
            self.map = m
            self.joins += 1
            return C @ T_w_c
        self._join_cursor += self.join_keyframes
        return T_w_c

    def _within_step(self, T_prev_c: np.ndarray, frames: int) -> bool:
        t, r = _motion(T_prev_c)
        return t <= self.max_step_translation * frames and r <= self.max_step_rotation * frames

    def _features(self, view: _View) -> tuple[np.ndarray, np.ndarray | None]:
        if view.features is None:
            keypoints, descriptors = self._orb.detectAndCompute(np.clip(view.gray, 0, 255).astype(np.uint8), None)
            view.features = (np.array([k.pt for k in keypoints], np.float32).reshape(-1, 2), descriptors)
        return view.features

    def _sparse(self, cur: _View, ref: _View) -> np.ndarray | None:
        """T_ref_c from ORB matches, with no initial guess: `ref`'s keypoints lifted with its depth,
        PnP RANSAC on `cur`'s. Only keypoints with valid depth in both count, so the hand and the moving
        part (their depth is zeroed) take no part. None when too few matches agree."""
        uv_c, des_c = self._features(cur)
        uv_r, des_r = self._features(ref)
        if des_c is None or des_r is None or len(uv_c) < 2 or len(uv_r) < 2:
            return None
        pairs = [m[0] for m in self._matcher.knnMatch(des_r, des_c, k=2)
                 if len(m) == 2 and m[0].distance < 0.8 * m[1].distance]
        if len(pairs) < self.sparse_min_inliers:
            return None
        uv_r = uv_r[[m.queryIdx for m in pairs]]
        uv_c = uv_c[[m.trainIdx for m in pairs]]
        z = _depth_at(ref, uv_r)
        ok = (z > 0) & (_depth_at(cur, uv_c) > 0)
        if ok.sum() < self.sparse_min_inliers:
            return None
        p_r = backproject(uv_r[ok], z[ok], self._Ks)
        found, rvec, tvec, inliers = cv2.solvePnPRansac(
            p_r, uv_c[ok].astype(np.float64), self._Ks, None, iterationsCount=200, reprojectionError=2.0,
            confidence=0.999)
        if not found or inliers is None or len(inliers) < self.sparse_min_inliers:
            return None
        return se3_inv(make_T(cv2.Rodrigues(rvec)[0], np.ravel(tvec)))

    def _sparse_candidates(self, cur: _View) -> list[_Candidate]:
        """Relocalisations (`_relocalise_to`) against the last tracked frame and the keyframe — and,
        while lost, `relocalise_keyframes` of the kept keyframes in turn."""
        refs = [self._prev] + ([self._kf] if self._kf[0] is not self._prev[0] else [])
        stored = []
        if self._lost > 0 and self._kept:
            n = len(self._kept)
            stored = [self._kept[(self._cursor + i) % n] for i in range(min(self.relocalise_keyframes, n))]
            self._cursor = (self._cursor + len(stored)) % n
            stored = [kf for kf in stored if all(kf[0] is not ref[0] for ref in refs)]
        out = []
        for ref, kind, m in [(ref, "sparse", self.map) for ref in refs] + [(kf[:2], "stored", kf[2]) for kf in stored]:
            found = self._relocalise_to(cur, ref[0], unchanged=kind == "stored")
            if found is not None:
                out.append(_Candidate(ref, *found, kind, m))
        return out

    def _relocalise_to(self, cur: _View, ref: _View, unchanged: bool) -> tuple[np.ndarray, float] | None:
        """(T_ref_c, fitness) from sparse matches refined densely, if the fitness is keyframe-grade (a
        relocalisation needs more evidence than tracking does) and, with `unchanged`, the refinement
        leaves the sparse pose within 5 cm / 5°: a kept keyframe has no running estimate to agree with."""
        T0 = self._sparse(cur, ref)
        if T0 is None:
            return None
        T, fit = self._align(cur, ref, T0)
        t, r = _motion(se3_inv(T0) @ T)
        if fit < self.kf_min_fitness or (unchanged and (t > 0.05 or r > np.radians(5.0))):
            return None
        return T, fit

    def _lose(self, reason: str) -> PoseEstimate:
        # The motion before the gap predicts nothing after it.
        self._lost += 1
        self._velocity = np.eye(4)
        return PoseEstimate(None, reason)

    def _keep(self, kf: tuple[_View, np.ndarray]) -> None:
        """Keep `kf` (in the current map) for revisits, joins and relocalisation. The first keyframes of
        a place are the least drifted, so a full store keeps what it has, except that maps share it: a
        map started after losing track would otherwise keep nothing once the first map had filled the
        store (kitchen and lab hard: full at the restart, frames 347 and 343 of 450), and could neither
        revisit nor be joined. So while the current map holds fewer than the largest one, that map gives
        up the keyframe that covers least: the one nearest to another of its own."""
        if self.max_keyframes <= 0:
            return
        if len(self._kept) >= self.max_keyframes:
            counts = np.bincount([m for _, _, m in self._kept])
            big = int(np.argmax(counts))
            if counts[big] <= (counts[self.map] if self.map < len(counts) else 0) + 1:
                return
            mine = [i for i, k in enumerate(self._kept) if k[2] == big][::-1]  # ties: the newest goes
            self._kept.pop(mine[int(np.argmin([self._nearest(self._kept[i][1], mine, i) for i in mine]))])
        self._kept.append((kf[0], kf[1], self.map))

    def _nearest(self, T_w_k: np.ndarray, among: list[int], skip: int) -> float:
        """Distance from T_w_k to the nearest kept keyframe in `among` (indices, not `skip`), in keyframe
        radii (as `_revisit` measures it)."""
        d = np.inf
        for j in among:
            if j != skip:
                d = min(d, self._radii(se3_inv(self._kept[j][1]) @ T_w_k))
        return d

    def _radii(self, T: np.ndarray) -> float:
        """How far a relative pose moves, in keyframe radii (the larger of its translation and rotation,
        each over the keyframe threshold)."""
        t, r = _motion(T)
        return max(t / self.kf_translation, r / self.kf_rotation)

    def _revisit(self, cur: _View, T_w_c: np.ndarray, score: float):
        """(view, T_w_k, T_k_c) of the kept keyframe nearest to `T_w_c` (within the keyframe radius, not
        the current keyframe) if `cur` aligns to it with keyframe-grade fitness, moves less than the
        revisit bounds from the running estimate (drift between visits is small: a larger correction
        is a wrong basin) and agrees with it photometrically at least as well as with the current
        keyframe (`score`); else None."""
        best, best_d = None, 1.0
        for view, T_w_k, m in self._kept:
            if view is self._kf[0] or m != self.map:
                continue
            d = self._radii(se3_inv(T_w_k) @ T_w_c)  # < 1: inside the keyframe radius
            if d < best_d:
                best, best_d = (view, T_w_k), d
        if best is None:
            return None
        view, T_w_k = best
        T_k_c0 = se3_inv(T_w_k) @ T_w_c
        T_k_c, fitness = self._align(cur, view, T_k_c0)
        t, r = _motion(se3_inv(T_k_c0) @ T_k_c)
        if fitness < self.kf_min_fitness or t > self.revisit_translation or r > self.revisit_rotation:
            return None
        if self._score(cur, view, T_k_c) > score:
            return None
        return view, T_w_k, T_k_c
