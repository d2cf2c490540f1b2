"""Camera poses from a trajectory file (`--poses PATH`): TUM, Arti4D odometry CSV, DROID-SLAM CSV.

Each frame takes the pose nearest in time, but only within a tolerance: a frame that falls in a gap of
the file (rows missing, or dropped because they were NaN) is *unknown*, with the reason, and is shown
but not used for estimation: a neighbour's pose would put its points in the wrong place. Duplicate and
out-of-order timestamps are repaired with a warning by the reader (`streamer.formats`); a file that
cannot be parsed, or whose times do not overlap the sequence at all (wrong file, or seconds against
nanoseconds), stops with exit status 2.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from estimator.frame import Frame
from streamer.errors import InputError
from streamer.formats import Trajectory, read_trajectory, rot_z_180
from streamer.poses.base import NO_EXCLUSION, Exclusion, PoseEstimate

log = logging.getLogger(__name__)


def trajectory_kind(path: Path) -> str:
    """'droid' | 'odom' | 'tum', the rule `streamer.formats.read_trajectory` dispatches on."""
    if path.suffix == ".csv":
        return "droid" if path.name == "cam_trajectory.csv" else "odom"
    return "tum"


def default_tolerance(traj: Trajectory) -> float:
    """Three quarters of the file's median pose period: every frame of a gap-free file finds a pose
    (nearest is at most half a period away, plus jitter), while one missing row at the file's rate
    already leaves the frame at its time unknown rather than borrowing a neighbour's pose."""
    if len(traj) < 2:
        return 0.05
    return 0.75 * float(np.median(np.diff(traj.timestamps)))


class TrajectoryFilePoses:
    """T_wc for each frame from a trajectory file.

    path: TUM (`t x y z qx qy qz qw`, camera poses), Arti4D `odom/<SEQ>.csv` (tracker base in the
    world: composed with `base_T_cam`, the calibration's base → colour camera, flip included) or
    DROID-SLAM `cam_trajectory.csv` (its `registration_matrix.json` beside it is applied on the left;
    `flipped`: the images are stored rotated by 180°, so the pose is composed with Rz(180°) as the
    authors' loader does).
    timestamps: (N,) seconds of the sequence's frames; `frame.index` looks its pose up.
    tolerance: s, the largest time difference accepted (default: `default_tolerance`).
    """

    name = "file"

    def __init__(
        self,
        path: str | Path,
        timestamps: np.ndarray,
        tolerance: float | None = None,
        base_T_cam: np.ndarray | None = None,
        flipped: bool = False,
    ):
        self.path = Path(path)
        self.name = f"file:{self.path}"
        if not self.path.is_file():
            raise InputError(f"{self.path}: trajectory file not found")
        self.kind = trajectory_kind(self.path)
        traj = read_trajectory(self.path)
        if self.kind == "odom":
            if base_T_cam is None:
                log.warning("%s: an Arti4D odometry CSV holds the tracker base, and no calibration "
                            "(azure_tf.json) was given; using the base pose as the camera pose", self.path)
            else:
                traj.T = traj.T @ np.asarray(base_T_cam, dtype=float)
        elif self.kind == "droid" and flipped:
            traj.T = traj.T @ rot_z_180()
        self.tolerance = default_tolerance(traj) if tolerance is None else float(tolerance)
        self.timestamps = np.asarray(timestamps, dtype=float)
        idx, dt = traj.nearest(self.timestamps)
        self._dt = dt
        self._T_wc = np.full((len(self.timestamps), 4, 4), np.nan)
        ok = dt <= self.tolerance
        self._T_wc[ok] = traj.T[idx[ok]]
        self._maps = np.zeros(len(self.timestamps), int)  # `# map M` comments of a restarted odometry's TUM
        if traj.maps is not None:
            self._maps[ok] = traj.maps[idx[ok]]
        if len(self.timestamps) and not ok.any():
            raise InputError(
                f"{self.path}: no pose within {self.tolerance * 1e3:.0f} ms of any frame: the file covers "
                f"t = {traj.timestamps[0]:.3f}–{traj.timestamps[-1]:.3f} s, the sequence "
                f"t = {self.timestamps.min():.3f}–{self.timestamps.max():.3f} s (wrong file?)"
            )
        if (~ok).any():
            log.warning("%s: %d of %d frames have no pose within %.0f ms (gaps); they are shown but not "
                        "used for estimation", self.path, int((~ok).sum()), len(ok), self.tolerance * 1e3)
        self.unknown = int((~ok).sum())

    @property
    def T_wc(self) -> np.ndarray:
        """(N, 4, 4) the associated poses, NaN where unknown."""
        return self._T_wc

    def __call__(self, frame: Frame, exclusion: Exclusion = NO_EXCLUSION) -> PoseEstimate:
        i = frame.index
        if not 0 <= i < len(self._T_wc):
            return PoseEstimate(None, f"frame {i} is outside the {len(self._T_wc)} frames associated")
        if not np.isfinite(self._T_wc[i]).all():
            return PoseEstimate(
                None, f"{self.path.name}: no pose within {self.tolerance * 1e3:.0f} ms "
                      f"(nearest {self._dt[i] * 1e3:.0f} ms away)")
        return PoseEstimate(self._T_wc[i].copy(), map=int(self._maps[i]))
