"""Sequence readers. `open_source` picks the reader by the path: a ROS 1 `.bag` file or a ROS 2 bag folder
(or its `.mcap` / `.db3` file), else by the directory's layout."""

from __future__ import annotations

from pathlib import Path

from streamer.errors import InputError
from streamer.sources.base import GroundTruth, GtAxis, GtSegment, Source

BAG_SUFFIXES = (".bag", ".mcap", ".db3")


def bag_path(path: str | Path) -> Path | None:
    """The bag at `path`, or None when it is not one: a `.bag` file (ROS 1), a folder whose
    `metadata.yaml` is a rosbag2 one, or a `.mcap` / `.db3` file (its folder, when that is a ROS 2 bag)."""
    from streamer.sources.rosbag import is_rosbag2_folder

    path = Path(path)
    if path.is_dir():
        return path if is_rosbag2_folder(path) else None
    if path.suffix in (".mcap", ".db3") and is_rosbag2_folder(path.parent):
        return path.parent
    return path if path.suffix in BAG_SUFFIXES else None


def open_source(path: str | Path, topics=None, tf_chain: str | None = None) -> Source:
    """The source at `path`. `topics` (`--topic role=NAME` values or {role: topic}) and `tf_chain`
    (`PARENT:CHILD`) apply to ROS bags only."""
    path = Path(path)
    bag = bag_path(path)
    if bag is not None:
        if not bag.exists():
            raise InputError(f"{path}: bag not found")
        from streamer.sources.rosbag import RosbagSequence

        return RosbagSequence(bag, topics=topics, tf_chain=tf_chain)
    if topics or tf_chain:
        flag = "--topic" if topics else "--tf-chain"
        raise InputError(f"{path}: {flag} applies to ROS bags only (a .bag file or a ROS 2 bag folder)")
    if not path.is_dir():
        raise InputError(f"{path}: sequence directory not found")
    if (path / "rgb.txt").is_file():
        from streamer.sources.tum import TumSequence

        return TumSequence(path)
    from streamer.sources.arti4d import Arti4DSequence

    return Arti4DSequence(path)


def add_bag_arguments(p) -> None:
    """`--topic` and `--tf-chain`, for the commands that open a source."""
    p.add_argument("--topic", action="append", metavar="ROLE=TOPIC",
                   help="ROS bag: the topic of a role (rgb, depth, camera_info, pose), when the choice by type "
                   "is ambiguous or wrong (repeatable)")
    p.add_argument("--tf-chain", metavar="PARENT:CHILD",
                   help="ROS bag: camera poses from /tf as CHILD in PARENT (default: the tree's root and the "
                   "camera frame; either may be left empty)")


__all__ = ["GroundTruth", "GtAxis", "GtSegment", "Source", "add_bag_arguments", "bag_path", "open_source"]
