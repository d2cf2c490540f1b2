"""What of a frame has moved since the static scene was seen: the static-scene check, and the view of a
frame that later frames align to.

Why the check: the exclusion misses part of a moving object — the hull of the points tracked on a
drawer's front leaves out its box behind the front and the front's growth as it comes closer. What is
left in drags the alignment, and more so once the keyframe is renewed mid-interaction: the new keyframe
holds the same moving pixels, a frame's step of motion away, and they agree. So while more than
`clean_max_excluded` of a frame is excluded (a part is being operated), the aligned frame is compared
with the *clean keyframe*, the last one taken while little was excluded: pixels that land more than
`moving_threshold` (plus the sensor's noise) in front of or behind its surface have moved since, and
the frame is re-solved without them. The part's displacement since that keyframe grows with every
frame, so it crosses the threshold however slowly it moves. Only regions of such pixels touching the
excluded area count: what moves is the operated object, while a wrong pose would put disagreement all
over the view. The removal is not capped, since a drawer pulled towards the camera may take most of the
view and keeping half of it in drags the estimate by centimetres; but the re-solve must pass
`min_fitness` and stay within the jump bounds (removing what moved corrects the pose by a part's step,
no more), else the frame keeps its first solution.

Not solved: in a long interaction the camera may turn far from the clean keyframe; disocclusions and
small pose errors then make static pixels disagree as well, the check removes most of the static scene
along with the part, and the alignments that follow fail (tracking then goes on in a new map, maps.py).
Bounding the clean keyframe's distance, flagging only pixels in front of its surface, or bounding the
disagreement far from the mask each did worse.
"""

from __future__ import annotations

import cv2
import numpy as np

from estimator.frame import Frame
from estimator.geometry import se3_inv
from streamer.poses.open3d.alignment import MIN_PIXELS, Aligner, View, motion
from streamer.poses.open3d.config import Open3dOdometryConfig

NEAR_EXCLUDED_PX = 31  # reduced pixels: the square within which a moved region counts as touching the exclusion


class StaticScene:
    def __init__(self, cfg: Open3dOdometryConfig, aligner: Aligner):
        self.aligner = aligner
        self.threshold = cfg.moving_threshold
        self.min_fraction = cfg.moving_min_fraction
        self.min_fitness = cfg.min_fitness
        self.jump_translation, self.jump_rotation = cfg.jump_translation, np.radians(cfg.jump_rotation_deg)

    def tolerance(self, z: np.ndarray) -> np.ndarray:
        """How far a static pixel at depth z may land from the keyframe's surface: the sensor's axial
        noise grows with z² (σ ≈ 1.2 mm + 1.9 mm·(z − 0.4)²), 3σ plus `moving_threshold`."""
        return self.threshold + 3.0 * (0.0012 + 0.0019 * (z - 0.4) ** 2)

    def moving(self, cur: View, kf: View, T_k_c: np.ndarray) -> np.ndarray:
        """Pixels of `cur` whose depth, moved into the keyframe by T_k_c, lands well in front of or
        behind the keyframe's surface: things that moved (a door swinging, an arm) rather than the
        camera. Both images are of the same static scene elsewhere, so a correct T_k_c leaves only
        noise there."""
        v, u, z, z_kf, _, _ = self.aligner.project(cur, kf, T_k_c)
        moved = (z_kf > 0) & (np.abs(z - z_kf) > self.tolerance(z))
        mask = np.zeros(cur.depth.shape, bool)
        mask[v[moved], u[moved]] = True
        return mask

    def without_moving(self, cur: View, exclude: np.ndarray, clean: tuple[View, np.ndarray] | None,
                       kf: View, T_w_k: np.ndarray, T_k_c: np.ndarray,
                       fitness: float) -> tuple[View, np.ndarray, float, np.ndarray | None]:
        """The check: `cur` (aligned to the keyframe `kf` at T_w_k) without the pixels that disagree with
        the clean keyframe (view, T_w_s), re-solved against `kf`, and those pixels — or everything
        unchanged (and None) when there is nothing to remove or the re-solve is not trusted."""
        if clean is None or clean[0] is kf:
            return cur, T_k_c, fitness, None  # the alignment itself was against the static scene
        clean_view, T_w_s = clean
        moving = self.moving(cur, clean_view, se3_inv(T_w_s) @ T_w_k @ T_k_c)
        near = cv2.dilate(self.aligner.reduced(np.asarray(exclude, np.uint8), cur.depth.shape),
                          np.ones((NEAR_EXCLUDED_PX, NEAR_EXCLUDED_PX), np.uint8)) > 0
        _, regions = cv2.connectedComponents(moving.astype(np.uint8), connectivity=8)
        touching = np.unique(regions[near & moving])
        moving = np.isin(regions, touching[touching > 0])
        n = int(moving.sum())
        if n <= self.min_fraction * cur.n:
            return cur, T_k_c, fitness, None
        depth = cur.depth.copy()
        depth[moving] = 0.0
        still = self.aligner.view_of(cur.gray, depth)
        if still.n < MIN_PIXELS:
            return cur, T_k_c, fitness, None
        T2, fit2 = self.aligner.align(still, kf, T_k_c, coarse=True)
        # A re-solve that jumps further than a part's step has lost its basin on the reduced view (seen
        # in some runs only: Open3D's multi-threaded sums are not always deterministic).
        t, r = motion(se3_inv(T_k_c) @ T2)
        if fit2 < self.min_fitness or t > self.jump_translation or r > self.jump_rotation:
            return cur, T_k_c, fitness, None
        return still, T2, fit2, moving

    def reference(self, frame: Frame, cur: View, exclude: np.ndarray | None, core: np.ndarray | None,
                  moved: np.ndarray | None, T_w_c: np.ndarray, clean: tuple[View, np.ndarray] | None) -> View:
        """The view of this frame that later frames align to (as the previous frame or a keyframe).

        What `exclude` adds to its core (the part's plane region) is mostly the part, but with it the
        static surfaces coplanar with a part barely opened, and a reference without them can lose what
        pins the view: later frames, which exclude other pixels, then align centimetres off. Nor can the
        reference simply keep the part: unexcluded pixels of it in later frames then match it a step
        away and drag them. So the added pixels go back into the reference where they agree with the
        clean keyframe (the static scene, `moving`'s test), i.e. where nothing has moved since; the rest
        stay out, as do the pixels the static-scene check removed (`moved`)."""
        if core is None or exclude is None or core is exclude or np.array_equal(core, exclude) \
                or clean is None:
            return cur
        ref = self.aligner.view(frame, core, cur.gray)
        added = self.aligner.reduced(exclude & ~core, ref.depth.shape) & (ref.depth > 0)
        clean_view, T_w_s = clean
        v, u, z, z_kf, _, _ = self.aligner.project(ref, clean_view, se3_inv(T_w_s) @ T_w_c)
        agree = np.zeros(ref.depth.shape, bool)
        ok = (z_kf > 0) & (np.abs(z - z_kf) <= self.tolerance(z))
        agree[v[ok], u[ok]] = True
        drop = added & ~agree if moved is None else (added & ~agree) | moved
        return self.aligner.view_of(ref.gray, np.where(drop, 0.0, ref.depth).astype(np.float32))
