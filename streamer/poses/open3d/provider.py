"""Open3D RGB-D odometry as an online pose provider, frame to keyframe.

Per frame:

1. Align to the keyframe, from two starts (alignment.py), at half resolution; at full resolution when
   that fails or jumps. When the whole exclusion leaves too little to align on, its core alone is
   excluded: the part's drag is the lesser harm than losing track.
2. Accept, or recover. A result below `min_fitness`, or more than the jump bounds from the
   constant-velocity prediction, is distrusted: the frame is re-solved against the previous frame (from
   the prediction and from rest) and relocalised (relocalisation.py); the photometric disagreement picks
   among the candidates that stay within a handheld camera's step of the last pose, and the reference
   the winner was found against becomes the keyframe. With none, the frame has no pose — or, lost for
   `reset_after` frames, starts a new map (maps.py).
3. While a part is operated, drop what moved since the static scene was seen and re-solve; keep the
   frame's view for later frames to align to (static_scene.py).
4. Far enough from the keyframe: the alignment is refined at full resolution (every later pose builds
   on a keyframe's), then a kept keyframe is revisited, else this frame becomes the keyframe
   (keyframes.py).
5. In a map started after losing track, try to join an older one (maps.py).

After frames without a pose (a covered view, a transit too fast for the pyramid) only a keyframe-grade
overlap re-acquires tracking: the camera may have turned far meanwhile, and a weak match is then a wrong
basin. The 4-level pyramid lets fast transits converge: the synthetic camera moves up to 12 cm and 6°
per frame between interactions on easy sequences.

Poses are in the OpenCV camera frame; the world is anchored at the first frame's pose (its ground-truth
pose when it has one, else identity).
"""

from __future__ import annotations

import numpy as np

from estimator.frame import Frame
from estimator.geometry import se3_inv
from streamer.config import OdometryConfig
from streamer.poses.base import NO_EXCLUSION, Exclusion, PoseEstimate, untrusted
from streamer.poses.kiss_icp import anchor
from streamer.poses.open3d.alignment import MIN_PIXELS, Aligner, View, motion
from streamer.poses.open3d.config import Open3dOdometryConfig
from streamer.poses.open3d.keyframes import KeyframeStore
from streamer.poses.open3d.maps import Maps
from streamer.poses.open3d.relocalisation import Candidate, Relocaliser
from streamer.poses.open3d.static_scene import StaticScene


class Open3dPoses:
    """Online Open3D RGB-D odometry: `provider(frame, exclusion)` → the frame's `PoseEstimate`.

    cfg: the settings (`Open3dOdometryConfig`, or the `odometry` config section they are built from;
    None: the defaults); T_w_c0: the first frame's pose in the world (None: the first frame's own `T_wc`
    — its ground truth — when it has one, else identity). The intrinsics are the first frame's.
    Counters: `keyframes`, `revisits`, `recoveries` (of which `relocalisations` not dense), `full_resolution`
    (frames whose tracking fell back from the half-resolution alignment), `core_only`
    (frames aligned excluding only the exclusion's core), `moving_pixels` (removed by the static-scene
    check from the last frame it changed), and `maps.resets` / `maps.joins`.
    """

    name = "open3d"

    def __init__(self, cfg: Open3dOdometryConfig | OdometryConfig | None = None, T_w_c0: np.ndarray | None = None):
        if cfg is None:
            cfg = Open3dOdometryConfig()
        elif isinstance(cfg, OdometryConfig):
            cfg = Open3dOdometryConfig.from_config(cfg)
        self.cfg = cfg
        self.T_w_c0 = None if T_w_c0 is None else np.asarray(T_w_c0, dtype=float)
        self.aligner = Aligner(cfg)
        self.static = StaticScene(cfg, self.aligner)
        self.store = KeyframeStore(cfg, self.aligner)
        self.reloc = Relocaliser(cfg, self.aligner)
        self.maps = Maps(cfg, self.reloc, self.store)
        self.jump_translation, self.jump_rotation = cfg.jump_translation, np.radians(cfg.jump_rotation_deg)
        # Tracking state: references are (view, T_w) of the current map.
        self._kf: tuple[View, np.ndarray] | None = None  # the keyframe
        self._clean = None  # the last keyframe taken while at most `clean_max_excluded` was excluded
        self._prev = None  # the last tracked frame
        self._T_k_prev = np.eye(4)
        self._velocity = np.eye(4)  # T_prev_c of the last step: the constant-velocity prediction
        self._lost = 0  # frames without a pose since the last tracked one
        self.keyframes = 0
        self.revisits = 0
        self.recoveries = 0
        self.relocalisations = 0
        self.core_only = 0
        self.full_resolution = 0
        self.moving_pixels = 0

    def __call__(self, frame: Frame, exclusion: Exclusion = NO_EXCLUSION) -> PoseEstimate:
        exclude = untrusted(frame, exclusion.mask)
        core = None if exclusion.core is None else untrusted(frame, exclusion.core)
        cur = self.aligner.view(frame, exclude)
        if self._kf is None:
            return self._start_map(frame, cur) if cur.n >= MIN_PIXELS else self._lose(
                f"open3d: only {cur.n} valid depth pixels")
        # Re-acquiring after frames without a pose, the camera may have turned far: only a keyframe-grade
        # overlap is evidence enough, a weak one is a wrong basin that would put every later pose off by
        # the turn.
        min_fit = self.cfg.min_fitness if self._lost == 0 else self.cfg.kf_min_fitness
        cur, exclude, T_k_c, fitness = self._align_to_keyframe(frame, cur, exclude, core, min_fit)
        if cur.n < MIN_PIXELS:
            return self._lose(f"open3d: only {cur.n} valid depth pixels")
        T_w_k = self._kf[1]
        if fitness < min_fit or not self._plausible(se3_inv(self._T_k_prev) @ T_k_c):
            best = self._recover(cur, min_fit)
            if best is None:
                if self.maps.lost_for_good(self._lost):
                    return self._start_map(frame, cur)  # lost for good here: track on in a new map
                return self._lose("open3d: RGB-D odometry found no consistent alignment")
            T_w_k, T_k_c, fitness = best.ref[1], best.T_ref_c, best.fitness
        excluded = 0.0 if exclude is None else float(np.mean(exclude))
        moved = None
        if self.static.threshold > 0 and excluded > self.cfg.clean_max_excluded:
            cur, T_k_c, fitness, moved = self.static.without_moving(
                cur, exclude, self._clean, self._kf[0], T_w_k, T_k_c, fitness)
            if moved is not None:
                self.moving_pixels = int(moved.sum())
        if self.store.outgrown(T_k_c, fitness):
            T_k_c, fitness = self._refined(cur, T_k_c, fitness)
        T_w_c = T_w_k @ T_k_c
        ref = self.static.reference(frame, cur, exclude, core, moved, T_w_c, self._clean)
        self._velocity = se3_inv(self._prev[1]) @ T_w_c if self._lost == 0 else np.eye(4)
        self._lost = 0
        self._prev = (ref, T_w_c)
        self._T_k_prev = T_k_c
        if self.store.outgrown(T_k_c, fitness):
            T_w_c = self._change_keyframe(cur, ref, T_w_c, T_k_c, clean=excluded <= self.cfg.clean_max_excluded)
        if self.maps.current > 0 and self.cfg.relocalise:
            T_w_c = self._join(cur, T_w_c)
        return PoseEstimate(T_w_c, map=self.maps.current)

    def _align_to_keyframe(self, frame: Frame, cur: View, exclude: np.ndarray | None, core: np.ndarray | None,
                           min_fit: float) -> tuple[View, np.ndarray | None, np.ndarray, float]:
        """(view, exclusion, T_k_c, fitness) of this frame against the keyframe. What `exclude` adds to
        its core (the plane region of a part, with the static surfaces coplanar with it) may leave too
        little to align on: the core alone is excluded then."""
        kf_view = self._kf[0]
        T_k_c, fitness = self._track(cur, kf_view, min_fit) if cur.n >= MIN_PIXELS else (self._T_k_prev, 0.0)
        if fitness < min_fit and core is not None and self._lost == 0:
            cur2 = self.aligner.view(frame, core, cur.gray) if not np.array_equal(core, exclude) else None
            if cur2 is not None and cur2.n >= MIN_PIXELS:
                T2, fit2 = self._track(cur2, kf_view, min_fit)
                if fit2 > fitness:
                    cur, exclude, T_k_c, fitness = cur2, core, T2, fit2
                    self.core_only += 1
        return cur, exclude, T_k_c, fitness

    def _track(self, cur: View, ref: View, min_fit: float) -> tuple[np.ndarray, float]:
        """T_ref_cur from two starts at half resolution; at full resolution when that fails or jumps."""
        if self.aligner.coarse:
            T_r_c, fitness = self.aligner.align_two_starts(cur, ref, self._T_k_prev, self._velocity, min_fit,
                                                           coarse=True)
            if fitness >= min_fit and self._plausible(se3_inv(self._T_k_prev) @ T_r_c):
                return T_r_c, fitness
            self.full_resolution += 1
        return self.aligner.align_two_starts(cur, ref, self._T_k_prev, self._velocity, min_fit)

    def _refined(self, cur: View, T_k_c: np.ndarray, fitness: float) -> tuple[np.ndarray, float]:
        """T_k_c at full resolution, for a frame about to become the keyframe: its pose then carries
        every later one. Kept as it was if the full alignment fails or moves it by more than a jump."""
        if not self.aligner.coarse:
            return T_k_c, fitness
        T2, fit2 = self.aligner.align(cur, self._kf[0], T_k_c)
        t, r = motion(se3_inv(T_k_c) @ T2)
        if fit2 < self.cfg.min_fitness or t > self.jump_translation or r > self.jump_rotation:
            return T_k_c, fitness
        return T2, fit2

    def _plausible(self, step: np.ndarray) -> bool:
        """Is `step` (T_prev_c) within the jump bounds of the constant-velocity prediction?"""
        t, r = motion(se3_inv(self._velocity) @ step)
        return t <= self.jump_translation and r <= self.jump_rotation

    def _recover(self, cur: View, min_fit: float) -> Candidate | None:
        """Wrong basin or lost overlap with the keyframe: re-solve against the previous frame, from the
        prediction and from rest, and from sparse matches, which need no start (a turn faster than the
        pyramid's basin, or a camera that moved on while frames were lost, leaves both dense starts in a
        wrong basin whose geometry still fits, e.g. sliding along a wall). The photometric disagreement
        picks among them; the winner's reference becomes the keyframe. None: no candidate."""
        m = self.maps.current
        candidates = [Candidate(self._prev, T_p_c, fit, "dense", m) for T_p_c, fit in self.aligner.align_each(
            [(cur, self._prev[0], init) for init in (self._velocity, np.eye(4))]) if fit >= min_fit]
        if self.cfg.relocalise:
            candidates += self.reloc.candidates(cur, self._prev, self._kf, self._lost, self.store.kept, m)
        # A handheld camera does not move more than `max_step` between frames (30 cm, 30° at 15 Hz: the
        # fastest synthetic transits are 30 cm, 22°): a larger step is a wrong basin that happens to fit,
        # such as a plane matched to another plane. A kept keyframe matched while lost has no such bound:
        # the camera may be anywhere by then.
        candidates = [c for c in candidates if c.kind == "stored" or self.reloc.within_step(
            se3_inv(self._prev[1]) @ c.ref[1] @ c.T_ref_c, self._lost + 1)]
        if not candidates:
            return None
        best = min(candidates, key=lambda c: self.aligner.score(cur, c.ref[0], c.T_ref_c))
        self.recoveries += 1
        self.relocalisations += best.kind != "dense"
        self.maps.current = best.map  # a kept keyframe of an older map, matched while lost, resumes that map
        if best.ref[0] is not self._kf[0]:
            self._kf = best.ref
            self.keyframes += 1
            if best.kind != "stored":  # a stored one is kept already
                self.store.keep(self._kf[0], self._kf[1], self.maps.current)
        return best

    def _change_keyframe(self, cur: View, ref: View, T_w_c: np.ndarray, T_k_c: np.ndarray, clean: bool) -> np.ndarray:
        """The keyframe must change: to a kept keyframe that sees this place (a revisit), else to this
        frame's reference view `ref` (`clean`: also the new clean keyframe). Returns T_w_c, re-expressed
        through the revisited keyframe if there was one."""
        old = self.store.revisit(cur, T_w_c, self._kf[0], self.maps.current,
                                 self.aligner.score(cur, self._kf[0], T_k_c))
        if old is not None:
            # The frame's pose is re-expressed through the old keyframe: the drift since that keyframe
            # is dropped, not carried on.
            self._kf, self._T_k_prev = (old[0], old[1]), old[2]
            T_w_c = old[1] @ old[2]
            self._prev = (ref, T_w_c)
            self.revisits += 1
        else:
            # This frame, well registered, becomes the new reference.
            self._kf = (ref, T_w_c)
            self._T_k_prev = np.eye(4)
            self.keyframes += 1
            self.store.keep(ref, T_w_c, self.maps.current)
            if clean:
                self._clean = self._kf
        return T_w_c

    def _start_map(self, frame: Frame, cur: View) -> PoseEstimate:
        """Start a map at this frame: the first one at the world's anchor; later ones (maps.py) where the
        camera was last seen, which is only a guess."""
        if self._kf is None:
            if self.T_w_c0 is None:
                self.T_w_c0 = anchor(frame)
            T_w_c = self.T_w_c0.copy()
        else:
            T_w_c = self._prev[1].copy()
            self.maps.start_new()
        self._kf = (cur, T_w_c)
        self._prev = (cur, T_w_c.copy())
        self._clean = self._kf
        self._T_k_prev, self._velocity = np.eye(4), np.eye(4)
        self.keyframes += 1
        self._lost = 0
        self.store.keep(cur, T_w_c, self.maps.current)
        return PoseEstimate(T_w_c.copy(), map=self.maps.current)

    def _join(self, cur: View, T_w_c: np.ndarray) -> np.ndarray:
        """T_w_c in the map tracked after this frame: an older one if `cur` joins it (maps.py)."""
        C = self.maps.join(cur, T_w_c)
        if C is None:
            return T_w_c
        self._kf = (self._kf[0], C @ self._kf[1])
        self._prev = (self._prev[0], C @ self._prev[1])
        self._clean = (self._clean[0], C @ self._clean[1])
        return C @ T_w_c

    def _lose(self, reason: str) -> PoseEstimate:
        # The motion before the gap predicts nothing after it.
        self._lost += 1
        self._velocity = np.eye(4)
        return PoseEstimate(None, reason)
