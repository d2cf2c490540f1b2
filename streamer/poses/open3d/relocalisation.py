"""Relocalisation: a pose for a frame without an initial guess, from sparse ORB matches lifted with the
reference's depth and solved by PnP RANSAC, then refined densely.

Why: beyond the dense pyramid's basin (a 10 cm, 5° step facing a wall 1.4 m away is already beyond it)
both dense starts converge to a wrong basin whose geometry still fits — a slide along the wall — and
nothing flags it. So whenever the keyframe alignment fails or jumps, the frame is matched to the last
tracked frame and to the keyframe; those poses join the dense candidates. They need no start, so they
also re-acquire a camera that moved on while frames were lost, as long as the view still overlaps the
last tracked frame or keyframe; while lost, `relocalise_keyframes` kept keyframes a frame are tried in
turn as well (a place seen before). A relocalisation needs more evidence than tracking does: a
keyframe-grade fitness after the dense refinement, and against a kept keyframe, which has no running
estimate to agree with, a refinement that leaves the sparse pose nearly unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from estimator.geometry import make_T, se3_inv
from estimator.lifting import backproject
from streamer.poses.open3d.alignment import Aligner, View, motion
from streamer.poses.open3d.config import Open3dOdometryConfig

# More and weaker corners than ORB's defaults (500, FAST threshold 20, 31 px patches), nearer the border:
# the reduced views are small, and often weakly textured or blurred when the dense alignment fails.
ORB = dict(nfeatures=1500, fastThreshold=7, edgeThreshold=19, patchSize=19)
RATIO = 0.8  # Lowe's ratio test between a descriptor's two nearest matches
PNP = dict(iterationsCount=200, reprojectionError=2.0, confidence=0.999)  # RANSAC, reprojection in reduced px
# How far the dense refinement may move the sparse pose of a kept keyframe (no running estimate checks it).
UNCHANGED_TRANSLATION, UNCHANGED_ROTATION = 0.05, np.radians(5.0)


@dataclass
class Candidate:
    """A pose for a frame the keyframe alignment failed on: T_ref_c against `ref` (view, T_w_ref), from
    a dense start (`dense`), sparse matches to the last frame or keyframe (`sparse`) or to a kept
    keyframe while lost (`stored`)."""

    ref: tuple
    T_ref_c: np.ndarray
    fitness: float
    kind: str
    map: int  # the map `ref` belongs to


def depth_at(view: View, uv: np.ndarray) -> np.ndarray:
    """The view's depth at the pixels nearest to `uv` (N, 2) (0: none)."""
    h, w = view.depth.shape
    u = np.clip(np.round(uv[:, 0]).astype(int), 0, w - 1)
    v = np.clip(np.round(uv[:, 1]).astype(int), 0, h - 1)
    return view.depth[v, u].astype(np.float64)


class Relocaliser:
    def __init__(self, cfg: Open3dOdometryConfig, aligner: Aligner):
        self.aligner = aligner
        self.kf_min_fitness = cfg.kf_min_fitness
        self.min_inliers = int(cfg.sparse_min_inliers)
        self.keyframes_a_frame = int(cfg.relocalise_keyframes)
        self.max_step_translation = cfg.max_step_translation
        self.max_step_rotation = np.radians(cfg.max_step_rotation_deg)
        self._orb = cv2.ORB_create(**ORB)
        self._matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
        self._cursor = 0  # the next kept keyframe to try while lost (round robin)

    def within_step(self, T_prev_c: np.ndarray, frames: int) -> bool:
        """Is T_prev_c within a handheld camera's step (`max_step_*`) times `frames`?"""
        t, r = motion(T_prev_c)
        return t <= self.max_step_translation * frames and r <= self.max_step_rotation * frames

    def features(self, view: View) -> tuple[np.ndarray, np.ndarray | None]:
        if view.features is None:
            keypoints, descriptors = self._orb.detectAndCompute(np.clip(view.gray, 0, 255).astype(np.uint8), None)
            view.features = (np.array([k.pt for k in keypoints], np.float32).reshape(-1, 2), descriptors)
        return view.features

    def sparse(self, cur: View, ref: View) -> np.ndarray | None:
        """T_ref_c from ORB matches, with no initial guess: `ref`'s keypoints lifted with its depth,
        PnP RANSAC on `cur`'s. Only keypoints with valid depth in both count, so the hand and the moving
        part (their depth is zeroed) take no part. None when too few matches agree."""
        uv_c, des_c = self.features(cur)
        uv_r, des_r = self.features(ref)
        if des_c is None or des_r is None or len(uv_c) < 2 or len(uv_r) < 2:
            return None
        pairs = [m[0] for m in self._matcher.knnMatch(des_r, des_c, k=2)
                 if len(m) == 2 and m[0].distance < RATIO * m[1].distance]
        if len(pairs) < self.min_inliers:
            return None
        uv_r = uv_r[[m.queryIdx for m in pairs]]
        uv_c = uv_c[[m.trainIdx for m in pairs]]
        z = depth_at(ref, uv_r)
        ok = (z > 0) & (depth_at(cur, uv_c) > 0)
        if ok.sum() < self.min_inliers:
            return None
        p_r = backproject(uv_r[ok], z[ok], self.aligner.Ks)
        found, rvec, tvec, inliers = cv2.solvePnPRansac(
            p_r, uv_c[ok].astype(np.float64), self.aligner.Ks, None, **PNP)
        if not found or inliers is None or len(inliers) < self.min_inliers:
            return None
        return se3_inv(make_T(cv2.Rodrigues(rvec)[0], np.ravel(tvec)))

    def relocalise_to(self, cur: View, ref: View, unchanged: bool) -> tuple[np.ndarray, float] | None:
        """(T_ref_c, fitness) from sparse matches refined densely, if the fitness is keyframe-grade and,
        with `unchanged`, the refinement leaves the sparse pose nearly where it was."""
        T0 = self.sparse(cur, ref)
        if T0 is None:
            return None
        T, fit = self.aligner.align(cur, ref, T0)
        t, r = motion(se3_inv(T0) @ T)
        if fit < self.kf_min_fitness or (unchanged and (t > UNCHANGED_TRANSLATION or r > UNCHANGED_ROTATION)):
            return None
        return T, fit

    def candidates(self, cur: View, prev: tuple, kf: tuple, lost: int,
                   kept: list[tuple[View, np.ndarray, int]], map_id: int) -> list[Candidate]:
        """Relocalisations against the last tracked frame `prev` and the keyframe `kf` (view, T_w) of
        map `map_id` — and, while lost, against `relocalise_keyframes` of the `kept` keyframes in turn."""
        refs = [prev] + ([kf] if kf[0] is not prev[0] else [])
        stored = []
        if lost > 0 and kept:
            n = len(kept)
            stored = [kept[(self._cursor + i) % n] for i in range(min(self.keyframes_a_frame, n))]
            self._cursor = (self._cursor + len(stored)) % n
            stored = [k for k in stored if all(k[0] is not ref[0] for ref in refs)]
        out = []
        for ref, kind, m in [(ref, "sparse", map_id) for ref in refs] + [(k[:2], "stored", k[2]) for k in stored]:
            found = self.relocalise_to(cur, ref[0], unchanged=kind == "stored")
            if found is not None:
                out.append(Candidate(ref, *found, kind, m))
        return out
