"""The Open3D odometry's settings, one typed object: `Open3dOdometryConfig`.

The few settings a user tunes are keys of the `odometry` config section (`min_range`, `max_range`,
shared with KISS-ICP, and `open3d_<field>` for `moving_threshold`, `relocalise`, `reset_after`);
`from_config` builds the object from that section. The rest are the algorithm's settings, changed
in code (`dataclasses.replace`) by whoever experiments with them; `Open3dOdometryConfig()` is the
shipped configuration.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from streamer.config import OdometryConfig


@dataclass(frozen=True)
class Open3dOdometryConfig:
    # Depth used: the `odometry` section's range.
    min_range: float = 0.25  # m
    max_range: float = 3.0  # m
    # Alignment (alignment.py).
    downscale: int = 2  # integer image reduction before alignment
    # Iterations per pyramid level, coarse to fine: 4 levels, the coarsest 40×30 for 640×480 input at
    # downscale 2. Not a config key: the loader takes scalars.
    iterations: tuple[int, ...] = (20, 20, 10, 5)
    # Tracking first aligns on the coarsest levels of the same pyramid, as many as given here (3: 160×120
    # to 40×30 for 640×480 input): a frame falls back to the full alignment when that fails or jumps, and
    # a frame that becomes a keyframe is refined by it. Empty: every alignment at full resolution.
    coarse_iterations: tuple[int, ...] = (20, 10, 5)
    depth_outlier: float = 0.03  # m: depth difference beyond which a pixel pair is no correspondence
    two_starts: bool = True  # also start from "no motion", not only from the constant-velocity prediction
    min_fitness: float = 0.2  # fitness (fraction of the reference's pixels matched) a tracked frame needs
    # A result this far from the constant-velocity prediction is distrusted (re-solved, relocalised).
    jump_translation: float = 0.03  # m
    jump_rotation_deg: float = 3.0
    # Keyframes (keyframes.py): a new one when the camera is this far from the current one, or its
    # fitness drops below `kf_min_fitness` (also what re-acquiring, relocalising and joining need).
    kf_translation: float = 0.10  # m
    kf_rotation_deg: float = 8.0
    kf_min_fitness: float = 0.6
    # Keyframes kept for revisits, relocalisation and joins (0: none; ~1.2 MB each, 640×480 at downscale 2).
    max_keyframes: int = 100
    # A revisit may correct the running pose by at most this much.
    revisit_translation: float = 0.02  # m
    revisit_rotation_deg: float = 1.0
    # Static-scene check (static_scene.py), while more than `clean_max_excluded` of a frame is excluded.
    moving_threshold: float = 0.02  # m beyond the sensor noise (0: off)
    moving_min_fraction: float = 0.02  # of the frame's valid pixels: fewer moved ones are not removed
    clean_max_excluded: float = 0.1
    # Relocalisation (relocalisation.py).
    relocalise: bool = True  # sparse ORB + PnP poses when the dense alignment fails or jumps
    relocalise_keyframes: int = 8  # kept keyframes tried a frame while lost
    sparse_min_inliers: int = 30  # PnP RANSAC inliers a sparse pose needs
    # Any recovered pose more than this a frame from the last one is a wrong basin.
    max_step_translation: float = 0.3  # m
    max_step_rotation_deg: float = 30.0
    # Maps (maps.py).
    reset_after: int = 5  # frames without a pose before a new map starts (0: never)
    join_keyframes: int = 2  # kept keyframes of older maps tried a frame for a join

    @classmethod
    def from_config(cls, odo: OdometryConfig) -> Open3dOdometryConfig:
        """From the `odometry` section: its range and every `open3d_*` key (a key without a field here
        is a TypeError, not a setting silently ignored); the other fields keep their defaults."""
        keys = {f.name.removeprefix("open3d_"): getattr(odo, f.name)
                for f in dataclasses.fields(odo) if f.name.startswith("open3d_")}
        return cls(min_range=odo.min_range, max_range=odo.max_range, **keys)
