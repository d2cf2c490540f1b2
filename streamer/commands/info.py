"""`artistream info PATH`: what the source at PATH holds, as `run` would read it.

A ROS bag: its topics with types and message counts, the role each chosen topic plays and why, the camera
frame, where the poses come from, frames paired with depth or missing it, the duration. A sequence folder:
its frames, image size, poses and ground truth."""

from __future__ import annotations

import numpy as np

from streamer.sources import add_bag_arguments


def add_arguments(p) -> None:
    p.add_argument("path", metavar="PATH", help="sequence directory, ROS 1 .bag file or ROS 2 bag folder")
    add_bag_arguments(p)


def _count(n: int, one: str, many: str | None = None) -> str:
    return f"{n} {one if n == 1 else many or one + 's'}"


def _frames_line(source) -> str:
    t = np.asarray(source.timestamps, float)
    span = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    rate = f" at {(len(t) - 1) / span:.1f} fps" if span > 0 else ""
    return f"{len(t)} frames over {span:.1f} s{rate}"


def _poses_line(source, origin: str | None) -> str:
    T = source.gt.T_wc
    if T is None:
        return "none (use --poses kiss-icp, open3d or a trajectory file)"
    known = int(np.isfinite(T.reshape(len(T), -1)).all(axis=1).sum())
    return f"{known} of {len(T)} frames" + (f", from {origin}" if origin else "")


def _size(source) -> str:
    size = getattr(source, "size", None)
    camera = getattr(source, "camera", None)
    if size is None and camera is not None:
        size = (camera.width, camera.height)
    if size is None:
        for i in range(min(len(source), 10)):  # the first frame that decodes
            try:
                size = source[i].size
                break
            except ValueError:
                continue
    return f"{size[0]}x{size[1]}" if size else "?"


def bag_lines(source) -> list[str]:
    roles = {c.topic: f"{role}: {c.why}" for role, c in source.roles.items()}
    width = max(len(t) for t in source.topics)
    type_width = max(len(ty) for ty, _ in source.topics.values())
    lines = [f"{source.path}: {source.storage} bag, {source.duration:.1f} s, {len(source.topics)} topics"]
    for topic, (msgtype, count) in sorted(source.topics.items()):
        role = roles.get(topic) or ("poses (tf)" if source.tf_path and topic.strip("/") in ("tf", "tf_static") else "")
        lines.append(f"  {topic:<{width}}  {msgtype:<{type_width}}  {count:>7}  {role}".rstrip())
    K = source.K
    lines += [
        f"camera frame: {source.camera_frame or '?'} ({_size(source)}, fx {K[0, 0]:.1f} fy {K[1, 1]:.1f} "
        f"cx {K[0, 2]:.1f} cy {K[1, 2]:.1f})",
        f"frames: {_frames_line(source)}; {len(source) - source.missing_depth} paired with depth, "
        f"{source.missing_depth} missing it",
        f"poses: {_poses_line(source, source.poses_from)}",
    ]
    return lines


def folder_lines(source) -> list[str]:
    layout = {"Arti4DSequence": "Arti4D raw layout", "TumSequence": "TUM RGB-D layout"}
    gt = source.gt
    axes = ", ".join(f"{a.name} {a.type or '?'}" for a in gt.axes.values())
    truth = [f"{_count(len(gt.axes), 'axis', 'axes')} ({axes})" if gt.axes else "no axes",
             _count(len(gt.segments), "interaction segment"), "hand masks" if gt.has_hand_masks else "no hand masks"]
    return [f"{source.path}: {layout.get(type(source).__name__, type(source).__name__)}",
            f"frames: {_frames_line(source)}, {_size(source)}",
            f"poses: {_poses_line(source, None)}",
            f"ground truth: {', '.join(truth)}"]


def main(args) -> int:
    from streamer.sources import open_source
    from streamer.sources.rosbag import RosbagSequence

    source = open_source(args.path, topics=args.topic, tf_chain=args.tf_chain)
    try:
        lines = bag_lines(source) if isinstance(source, RosbagSequence) else folder_lines(source)
    finally:
        getattr(source, "close", lambda: None)()
    print("\n".join(lines))
    return 0
