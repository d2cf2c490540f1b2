"""Pose providers: where T_wc comes from, one frame at a time (ground truth, a file, odometry).

    from streamer.poses import make_pose_provider
    poses = make_pose_provider("kiss-icp", source, cfg)   # gt | kiss-icp | open3d | PATH
    estimate = poses(frame, Exclusion(mask))              # PoseEstimate(T_wc or None, reason, map)

With odometry (`kiss-icp`, `open3d`) the world is the odometry's own, anchored at the first processed
frame's ground-truth pose when the sequence has one (else identity); results computed on such poses
are scored after aligning that world to the ground truth over the whole trajectory
(`streamer.poses.metrics.align_poses`, `axis_to_gt`).
"""

from __future__ import annotations

from pathlib import Path

from streamer.errors import InputError
from streamer.poses.base import NO_EXCLUSION, Exclusion, PoseEstimate, PoseProvider

METHODS = ("gt", "droid", "kiss-icp", "open3d")


def _odometry_config(cfg):
    from streamer.config import OdometryConfig

    if cfg is None:
        return OdometryConfig()
    return cfg if isinstance(cfg, OdometryConfig) else cfg.odometry


def make_pose_provider(spec: str, source=None, cfg=None) -> PoseProvider:
    """A provider for `spec`: 'gt', 'droid' (the sequence's own DROID-SLAM `cam_trajectory.csv`, as the
    Arti4D release ships it), 'kiss-icp', 'open3d' or the path of a trajectory file (TUM, Arti4D odom
    CSV, DROID-SLAM cam_trajectory.csv). cfg: the whole `Config` or its `odometry` section.
    Raises InputError (exit 2) for an unknown spec, a missing file or ground truth the source lacks."""
    spec = str(spec)
    if spec == "gt":
        from streamer.poses.gt import GroundTruthPoses

        gt = getattr(source, "gt", None)
        if source is not None and gt is not None and gt.T_wc is None:
            name = getattr(source, "name", "the sequence")
            raise InputError(f"{name}: --poses gt, but the sequence has no ground-truth poses; "
                             "use --poses kiss-icp, open3d or a trajectory file")
        return GroundTruthPoses(source)
    if spec in ("kiss-icp", "kiss_icp", "kissicp"):
        from streamer.poses.kiss_icp import KissIcpPoses

        return KissIcpPoses(_odometry_config(cfg))
    if spec == "open3d":
        from streamer.poses.open3d import Open3dOdometryConfig, Open3dPoses

        return Open3dPoses(Open3dOdometryConfig.from_config(_odometry_config(cfg)))
    path = Path(spec)
    if spec == "droid":
        path = Path(getattr(source, "path", ".")) / "cam_trajectory.csv"
        if not path.is_file():
            raise InputError(f"{path}: --poses droid needs the sequence's DROID-SLAM trajectory (cam_trajectory.csv, "
                             "with registration_matrix.json beside it)")
    if spec == "droid" or path.suffix or path.exists() or "/" in spec:
        from streamer.poses.file import TrajectoryFilePoses

        if source is None:
            raise InputError(f"{spec}: a trajectory file needs the sequence's frame timestamps")
        calib = getattr(source, "calibration", None)
        return TrajectoryFilePoses(path, source.timestamps, base_T_cam=getattr(calib, "base_T_cam", None),
                                   flipped=getattr(calib, "flipped", False))
    raise InputError(f"--poses {spec!r}: expected one of {', '.join(METHODS)} or a trajectory file path")


__all__ = ["METHODS", "NO_EXCLUSION", "Exclusion", "PoseEstimate", "PoseProvider", "make_pose_provider"]
