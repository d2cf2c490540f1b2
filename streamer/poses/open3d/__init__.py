"""Open3D RGB-D odometry (`--poses open3d`): dense frame-to-keyframe alignment with revisits of kept
keyframes, sparse relocalisation and maps that restart and join (docs/odometry.md).

    provider.py        the per-frame algorithm, `Open3dPoses`
    config.py          its settings, `Open3dOdometryConfig` (the `odometry.open3d_*` config keys)
    alignment.py       views of frames and Open3D's dense alignment
    static_scene.py    what moved since the static scene was seen
    keyframes.py       keyframe changes, the kept keyframes, revisits
    relocalisation.py  sparse ORB + PnP poses without an initial guess
    maps.py            new maps after losing track, and joins
"""

from streamer.poses.open3d.config import Open3dOdometryConfig
from streamer.poses.open3d.provider import Open3dPoses

__all__ = ["Open3dOdometryConfig", "Open3dPoses"]
