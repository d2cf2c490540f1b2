"""Keyframes: when the reference changes, which keyframes are kept, and revisits of kept ones.

Why keyframes: chaining frame-to-frame estimates integrates every frame's error. Each frame is instead
aligned to the current keyframe, so error grows only when the keyframe changes — when the camera has
moved or turned far enough from it (the keyframe radius, `kf_translation` / `kf_rotation_deg`), or
when the overlap with it drops (`kf_min_fitness`).

Why revisits: a handheld camera in a room keeps coming back to views it has seen (it turns from one
cabinet to the next and back). Keyframes are kept (the first `max_keyframes`, at the reduced
resolution, with their poses and maps); when the keyframe must change and a kept keyframe of the same
map lies within the keyframe radius of the current pose, the frame is aligned to that old keyframe and,
if it overlaps well, moves less than the revisit bounds from the running estimate and agrees
photometrically at least as well as with the current keyframe, the old keyframe becomes the reference
and the frame's pose is re-expressed through it. Drift then stops growing in places already mapped,
instead of accumulating with every new keyframe (a frame-to-model scheme without the model's cost: one
extra alignment per keyframe change). The same store serves relocalisation and joins.
"""

from __future__ import annotations

import numpy as np

from estimator.geometry import se3_inv
from streamer.poses.open3d.alignment import Aligner, View, motion
from streamer.poses.open3d.config import Open3dOdometryConfig


class KeyframeStore:
    """The kept keyframes, `kept`: (view, T_w_k, map) in the order they were kept."""

    def __init__(self, cfg: Open3dOdometryConfig, aligner: Aligner):
        self.aligner = aligner
        self.capacity = int(cfg.max_keyframes)
        self.kf_translation, self.kf_rotation = cfg.kf_translation, np.radians(cfg.kf_rotation_deg)
        self.kf_min_fitness = cfg.kf_min_fitness
        self.revisit_translation = cfg.revisit_translation
        self.revisit_rotation = np.radians(cfg.revisit_rotation_deg)
        self.kept: list[tuple[View, np.ndarray, int]] = []

    def outgrown(self, T_k_c: np.ndarray, fitness: float) -> bool:
        """Must the keyframe change, for a frame at T_k_c from it with this fitness?"""
        t, r = motion(T_k_c)
        return t > self.kf_translation or r > self.kf_rotation or fitness < self.kf_min_fitness

    def radii(self, T: np.ndarray) -> float:
        """How far a relative pose moves, in keyframe radii (the larger of its translation and rotation,
        each over the keyframe threshold)."""
        t, r = motion(T)
        return max(t / self.kf_translation, r / self.kf_rotation)

    def keep(self, view: View, T_w_k: np.ndarray, map_id: int) -> None:
        """Keep a keyframe of map `map_id`. The first keyframes of a place are the least drifted, so a
        full store keeps what it has, except that maps share it: a map started after losing track
        would otherwise keep nothing once the first map had filled the store, and could neither revisit
        nor be joined. So while `map_id` holds fewer than the largest map, that map gives up the
        keyframe that covers least: the one nearest to another of its own."""
        if self.capacity <= 0:
            return
        if len(self.kept) >= self.capacity:
            counts = np.bincount([m for _, _, m in self.kept])
            big = int(np.argmax(counts))
            if counts[big] <= (counts[map_id] if map_id < len(counts) else 0) + 1:
                return
            mine = [i for i, k in enumerate(self.kept) if k[2] == big][::-1]  # ties: the newest goes
            self.kept.pop(mine[int(np.argmin([self._nearest(self.kept[i][1], mine, i) for i in mine]))])
        self.kept.append((view, T_w_k, map_id))

    def _nearest(self, T_w_k: np.ndarray, among: list[int], skip: int) -> float:
        """Distance from T_w_k to the nearest kept keyframe in `among` (indices, not `skip`), in keyframe
        radii (as `revisit` measures it)."""
        d = np.inf
        for j in among:
            if j != skip:
                d = min(d, self.radii(se3_inv(self.kept[j][1]) @ T_w_k))
        return d

    def revisit(self, cur: View, T_w_c: np.ndarray, current: View, map_id: int,
                score: float) -> tuple[View, np.ndarray, np.ndarray] | None:
        """(view, T_w_k, T_k_c) of the kept keyframe of map `map_id` nearest to `T_w_c` (within the
        keyframe radius, not the `current` keyframe) if `cur` aligns to it with keyframe-grade fitness,
        moves less than the revisit bounds from the running estimate (drift between visits is small: a
        larger correction is a wrong basin) and agrees with it photometrically at least as well as with
        the current keyframe (`score`); else None."""
        best, best_d = None, 1.0
        for view, T_w_k, m in self.kept:
            if view is current or m != map_id:
                continue
            d = self.radii(se3_inv(T_w_k) @ T_w_c)  # < 1: inside the keyframe radius
            if d < best_d:
                best, best_d = (view, T_w_k), d
        if best is None:
            return None
        view, T_w_k = best
        T_k_c0 = se3_inv(T_w_k) @ T_w_c
        T_k_c, fitness = self.aligner.align(cur, view, T_k_c0)
        t, r = motion(se3_inv(T_k_c0) @ T_k_c)
        if fitness < self.kf_min_fitness or t > self.revisit_translation or r > self.revisit_rotation:
            return None
        if self.aligner.score(cur, view, T_k_c) > score:
            return None
        return view, T_w_k, T_k_c

    def reexpress(self, map_id: int, C: np.ndarray, into: int) -> None:
        """Map `map_id` joined map `into` by C (map_id's frame → into's): its keyframes move over."""
        self.kept = [(v, C @ T, into) if m == map_id else (v, T, m) for v, T, m in self.kept]
