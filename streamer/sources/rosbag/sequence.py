"""The ROS bag source: topics chosen by role, colour and depth paired by stamp, poses from /tf or a
topic, frames read on demand.

At open, one pass over the bag indexes the colour and depth messages (their bag times and header stamps;
their data is not kept) and reads /tf, /tf_static and the pose topics; `source[i]` then reads frame i's two
messages. Frames are read in increasing order (`Playback`), so one stream through the bag serves them
all and restarts only when asked for an earlier frame."""

from __future__ import annotations

import logging
import re
import threading
import weakref
from array import array
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from estimator.frame import Frame
from streamer.errors import FrameError, InputError
from streamer.formats import NS
from streamer.sources.base import GroundTruth
from streamer.sources.rosbag.messages import (
    COLOUR_ENCODINGS,
    COMPRESSED,
    DEPTH_ENCODINGS,
    IMAGE,
    decode_colour,
    decode_depth,
    header_stamp,
    stamp_ns,
)
from streamer.sources.rosbag.tf import Samples, TfTree

log = logging.getLogger(__name__)

PAIR_TOLERANCE_S = 0.02  # rgb ↔ depth by header stamp, as the folder reader
ROLES = ("rgb", "depth", "camera_info", "pose")

CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
ODOMETRY, POSE_STAMPED = "nav_msgs/msg/Odometry", "geometry_msgs/msg/PoseStamped"
TF_TYPES = ("tf2_msgs/msg/TFMessage", "tf/msg/tfMessage")
ROLE_TYPES = {"rgb": (IMAGE, COMPRESSED), "depth": (IMAGE, COMPRESSED), "camera_info": (CAMERA_INFO,),
              "pose": (ODOMETRY, POSE_STAMPED)}



def is_rosbag2_folder(path: Path) -> bool:
    """A folder whose `metadata.yaml` is a rosbag2 one (the Arti4D release has a `metadata.yaml` too)."""
    meta = path / "metadata.yaml"
    try:
        with meta.open("rb") as f:
            head = f.read(4096).decode("utf-8", "replace")
    except OSError:
        return False
    return re.search(r"^rosbag2_bagfile_information\s*:", head, re.MULTILINE) is not None


def parse_topics(topics) -> dict[str, str]:
    """`--topic role=NAME` values (or a dict) → {role: topic}; InputError for an unknown role."""
    if isinstance(topics, dict):
        items = list(topics.items())
    else:
        items = []
        for spec in topics or []:
            role, sep, name = str(spec).partition("=")
            if not sep or not name:
                raise InputError(f"--topic: expected ROLE=TOPIC (roles: {', '.join(ROLES)}), got {spec!r}")
            items.append((role, name))
    out = {}
    for role, name in items:
        if role not in ROLES:
            raise InputError(f"--topic {role}={name}: unknown role {role!r} (roles: {', '.join(ROLES)})")
        out[role] = name
    return out


def parse_tf_chain(spec: str | None) -> tuple[str | None, str | None]:
    """`--tf-chain PARENT:CHILD` → (PARENT, CHILD); either may be left empty (the tree's root, the
    camera frame)."""
    if spec is None:
        return None, None
    parent, sep, child = spec.partition(":")
    if not sep or ":" in child:
        raise InputError(f"--tf-chain: expected PARENT:CHILD (either may be empty), got {spec!r}")
    return parent.strip("/") or None, child.strip("/") or None


def _nearest(sorted_stamps: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index of the nearest of `sorted_stamps` to each t (the earlier on a tie), and the distance;
    distance of an empty list: the largest int64."""
    if not len(sorted_stamps):
        return np.zeros(len(t), int), np.full(len(t), np.iinfo(np.int64).max)
    hi = np.clip(np.searchsorted(sorted_stamps, t), 0, len(sorted_stamps) - 1)
    lo = np.maximum(hi - 1, 0)
    pick = np.where(np.abs(sorted_stamps[lo] - t) <= np.abs(sorted_stamps[hi] - t), lo, hi)
    return pick, np.abs(sorted_stamps[pick] - t)


def _is_depth(topic: str, msgtype: str, first) -> bool:
    """The rule that tells depth from colour among image topics: a depth encoding (16UC1, mono16,
    32FC1), a `compressedDepth` format, or 'depth' in the topic name."""
    if "depth" in topic.lower():
        return True
    if msgtype == IMAGE:
        return first is not None and first.encoding in DEPTH_ENCODINGS
    return first is not None and "compresseddepth" in first.format.lower()


def _namespace(topic: str) -> str:
    """`/camera/color/image_raw/compressed` → `/camera/color`."""
    base = re.sub(r"/(compressed|compressedDepth)$", "", topic)
    return base.rsplit("/", 1)[0]


@dataclass
class Choice:
    """The topic a role reads, and why it was chosen (`artistream info`)."""

    topic: str
    why: str


# --- the source ----------------------------------------------------------------------------------

class RosbagSequence:
    """A ROS 1 bag or ROS 2 bag folder: colour, registered depth and CameraInfo topics, poses from /tf or an
    Odometry / PoseStamped topic (`gt.T_wc`). Frames decode on demand; nothing per frame but stamps is
    kept. `topics` {role: topic} overrides the choice by type; `tf_chain` is `PARENT:CHILD`. Reads take
    a lock, so frames may be read from another thread (Playback's decode thread); `close()` closes the bag."""

    def __init__(self, path: str | Path, topics=None, tf_chain: str | None = None):
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        self.path = Path(path)
        requested, chain = parse_topics(topics), parse_tf_chain(tf_chain)
        self.ros2 = self.path.suffix != ".bag"
        self.name = self.path.name if self.path.is_dir() else self.path.stem
        store = get_typestore(Stores.ROS2_HUMBLE if self.ros2 else Stores.ROS1_NOETIC)
        try:
            self._reader = AnyReader([self.path], default_typestore=store)
            self._reader.open()
        except Exception as e:  # rosbags raises its own errors, and others on a damaged file
            raise InputError(f"{self.path}: cannot read the bag ({e})") from None
        self._finalizer = weakref.finalize(self, _close_reader, self._reader)
        self._lock = threading.Lock()
        self._stream, self._last = None, None
        try:
            self._open(requested, chain)
        except BaseException:
            self.close()
            raise

    def _open(self, requested: dict[str, str], chain: tuple[str | None, str | None]) -> None:
        reader = self._reader
        self.storage = "ROS 1" if not self.ros2 else f"ROS 2 ({_storage(self.path)})"
        self.duration = reader.duration * NS if reader.message_count else 0.0
        self.topics = {name: (info.msgtype or "?", info.msgcount) for name, info in reader.topics.items()}
        self._conns = {name: info.connections for name, info in reader.topics.items()}
        self._first: dict[str, object] = {}
        self.roles = self._choose(requested)
        rgb, depth = self.roles["rgb"].topic, self.roles["depth"].topic
        self._check_images(rgb, depth)
        info = self._first_message(self.roles["camera_info"].topic)
        self.K = np.asarray(getattr(info, "k", getattr(info, "K", None)), float).reshape(3, 3)
        if not (np.isfinite(self.K).all() and self.K[0, 0] > 0 and self.K[1, 1] > 0):
            raise InputError(f"{self.path}: {self.roles['camera_info'].topic}: K is not a pinhole matrix (fx, fy > 0)")
        self.size = (int(info.width), int(info.height)) if info.width and info.height else None
        frame_id = info.header.frame_id or self._first[rgb].header.frame_id
        self.camera_frame = frame_id.strip("/")
        del self._first  # whole images: nothing of a frame is kept
        tree, series = self._index(requested.get("pose"))
        self._pair()
        self.gt = GroundTruth(T_wc=self._poses(tree, series, chain))

    # --- topics --------------------------------------------------------------------------------

    def _first_message(self, topic: str):
        """The first message of `topic`, deserialized; kept until the end of `_open` (some are images)."""
        if topic not in self._first:
            conns = self._conns[topic]
            messages = self._reader.messages(conns)
            try:
                _, _, raw = next(messages, (None, None, None))
                self._first[topic] = None if raw is None else self._reader.deserialize(raw, conns[0].msgtype)
            except Exception as e:
                raise InputError(f"{self.path}: {topic}: cannot read its first message ({e})") from None
            finally:
                messages.close()
        return self._first[topic]

    def _choose(self, requested: dict[str, str]) -> dict[str, Choice]:
        """The topic of each role: the one named with --topic, else the only candidate by type."""
        for role, topic in requested.items():
            if topic not in self.topics:
                raise InputError(f"{self.path}: --topic {role}={topic}: no such topic; the bag has "
                                 f"{_listing(self.topics)}")
            if self.topics[topic][0] not in ROLE_TYPES[role]:
                raise InputError(f"{self.path}: --topic {role}={topic}: a {self.topics[topic][0]} topic; the "
                                 f"{role} role takes {' or '.join(ROLE_TYPES[role])}")
            if not self.topics[topic][1]:
                raise InputError(f"{self.path}: --topic {role}={topic}: the topic has no messages")
        chosen = {role: Choice(topic, "--topic") for role, topic in requested.items()}
        taken = set(requested.values())
        images = [t for t, (ty, n) in self.topics.items() if ty in (IMAGE, COMPRESSED) and n and t not in taken]
        depth = [t for t in images if _is_depth(t, self.topics[t][0], self._first_message(t))]
        colour = [t for t in images if t not in depth]
        rule = {"rgb": "the only colour image topic",
                "depth": "the only depth image topic (a depth encoding or 'depth' in its name)"}
        for role, candidates in (("rgb", colour), ("depth", depth)):
            if role not in chosen:
                chosen[role] = Choice(self._one(role, candidates, images), rule[role])
        if chosen["rgb"].topic == chosen["depth"].topic:
            raise InputError(f"{self.path}: {chosen['rgb'].topic} cannot be both the rgb and the depth topic")
        if "camera_info" not in chosen:
            infos = [t for t, (ty, n) in self.topics.items() if ty == CAMERA_INFO and n]
            beside = [t for t in infos if _namespace(t) == _namespace(chosen["rgb"].topic)]
            if len(infos) > 1 and len(beside) == 1:
                chosen["camera_info"] = Choice(beside[0], f"beside {chosen['rgb'].topic}")
            else:
                chosen["camera_info"] = Choice(self._one("camera_info", infos, infos), "the only CameraInfo topic")
        return chosen

    def _one(self, role: str, candidates: list[str], pool: list[str]) -> str:
        what = {"rgb": "colour image", "depth": "depth image", "camera_info": "sensor_msgs/CameraInfo",
                "pose": "Odometry or PoseStamped"}[role]
        if len(candidates) == 1:
            return candidates[0]
        if not candidates:
            found = f"; the image topics are {_listing({t: self.topics[t] for t in pool})}" if pool else ""
            raise InputError(f"{self.path}: no {what} topic{found} (name one with --topic {role}=NAME)")
        raise InputError(f"{self.path}: {len(candidates)} {what} topics, "
                         f"{_listing({t: self.topics[t] for t in candidates})}; pick one with --topic {role}=NAME")

    def _check_images(self, rgb: str, depth: str) -> None:
        """Encodings (and sizes, for raw images) of the first messages: a wrong one stops here."""
        first_rgb, first_depth = self._first_message(rgb), self._first_message(depth)
        if self.topics[rgb][0] == IMAGE and first_rgb.encoding not in COLOUR_ENCODINGS:
            raise InputError(f"{self.path}: {rgb}: colour encoding {first_rgb.encoding!r}, expected one of "
                             f"{', '.join(COLOUR_ENCODINGS)}")
        if self.topics[rgb][0] == COMPRESSED and "compresseddepth" in first_rgb.format.lower():
            raise InputError(f"{self.path}: {rgb}: compressed depth ({first_rgb.format!r}) on the rgb role")
        if self.topics[depth][0] == IMAGE:
            if first_depth.encoding not in DEPTH_ENCODINGS:
                raise InputError(f"{self.path}: {depth}: depth encoding {first_depth.encoding!r}, expected 16UC1 "
                                 "(millimetres) or 32FC1 (metres)")
            if self.topics[rgb][0] == IMAGE and (first_depth.width, first_depth.height) != (
                    first_rgb.width, first_rgb.height):
                raise InputError(f"{self.path}: {depth}: depth is {first_depth.width}x{first_depth.height}, the "
                                 f"colour {rgb} {first_rgb.width}x{first_rgb.height}; depth must be registered "
                                 "to the colour camera")
        else:
            fmt = first_depth.format.lower()
            if "rvl" in fmt or not ("compresseddepth" in fmt or "png" in fmt):
                raise InputError(f"{self.path}: {depth}: compressed depth format {first_depth.format!r}, expected "
                                 "compressedDepth PNG or a 16-bit PNG")

    # --- the index pass ------------------------------------------------------------------------

    def _index(self, pose_topic: str | None) -> tuple[TfTree, dict[str, tuple[Samples, str, str]]]:
        """Bag times and header stamps of every colour and depth message; /tf, /tf_static and the pose
        topics (the one asked for, else every Odometry / PoseStamped topic) read whole."""
        rgb, depth = self.roles["rgb"].topic, self.roles["depth"].topic
        tf = {t: t.strip("/") == "tf_static" for t, (ty, _) in self.topics.items()
              if ty in TF_TYPES and t.strip("/") in ("tf", "tf_static")}
        poses = [pose_topic] if pose_topic else [t for t, (ty, n) in self.topics.items()
                                                 if ty in ROLE_TYPES["pose"] and n]
        stamps = {rgb: (array("q"), array("q")), depth: (array("q"), array("q"))}  # bag time, header stamp
        tree, series = TfTree(), {t: (Samples(), "", "") for t in poses}
        conns = [c for t in (rgb, depth, *tf, *poses) for c in self._conns[t]]
        topic = rgb
        try:
            for conn, t, raw in self._reader.messages(conns):
                topic = conn.topic
                if topic in stamps:
                    stamps[topic][0].append(t)
                    stamps[topic][1].append(header_stamp(raw, self.ros2))
                elif topic in tf:
                    for tr in self._reader.deserialize(raw, conn.msgtype).transforms:
                        v, r = tr.transform.translation, tr.transform.rotation
                        tree.add(tr.header.frame_id, tr.child_frame_id, stamp_ns(tr.header), (v.x, v.y, v.z),
                                 (r.x, r.y, r.z, r.w), static=tf[topic])
                else:
                    msg = self._reader.deserialize(raw, conn.msgtype)
                    pose = msg.pose.pose if conn.msgtype == ODOMETRY else msg.pose
                    p, r = pose.position, pose.orientation
                    samples, _, _ = series[topic]
                    samples.add(stamp_ns(msg.header) or t, (p.x, p.y, p.z), (r.x, r.y, r.z, r.w))
                    series[topic] = samples, msg.header.frame_id.strip("/"), getattr(msg, "child_frame_id", "")
        except Exception as e:  # rosbags' reader and deserializer errors, a message cut short
            raise InputError(f"{self.path}: {topic}: cannot read a message ({e})") from None
        self._bag_times, self._stamps_of, self._by_bag_time = {}, {}, set()
        for topic, (bag, header) in stamps.items():
            bag, header = np.frombuffer(bag, np.int64).copy(), np.frombuffer(header, np.int64).copy()
            if len(bag) and not header.any():
                log.warning("%s: %s: every header stamp is zero; using the bag (receive) times", self.path, topic)
                self._by_bag_time.add(topic)
            self._bag_times[topic], self._stamps_of[topic] = bag, bag if topic in self._by_bag_time else header
        return tree, series

    def _pair(self) -> None:
        """Every colour message is a frame, in stamp order; one without a depth message within
        PAIR_TOLERANCE_S (the same stamp, else the nearest) raises FrameError "missing" when read."""
        rgb, depth = self.roles["rgb"].topic, self.roles["depth"].topic
        order = np.argsort(self._stamps_of[rgb], kind="stable")
        stamps = self._stamps_of[rgb][order]
        keep = np.concatenate([[True], np.diff(stamps) > 0])
        if (~keep).any():
            log.warning("%s: %s: %d messages with a duplicate stamp ignored", self.path, rgb, (~keep).sum())
        self._stamps, self._rgb_bag = stamps[keep], self._bag_times[rgb][order[keep]]
        order = np.argsort(self._stamps_of[depth], kind="stable")
        self._depth_stamps, self._depth_bag = self._stamps_of[depth][order], self._bag_times[depth][order]
        nearest, dt = _nearest(self._depth_stamps, self._stamps)
        ok = dt * NS <= PAIR_TOLERANCE_S
        self._depth = np.where(ok, nearest, -1)
        self.timestamps = self._stamps * NS
        self.missing_depth = int((~ok).sum())
        if not ok.any():
            raise InputError(f"{self.path}: no message of {rgb} has a message of {depth} within "
                             f"{PAIR_TOLERANCE_S * 1e3:.0f} ms of its header stamp ({len(self._stamps)} colour, "
                             f"{len(self._depth_stamps)} depth messages)")
        if self.missing_depth:
            log.warning("%s: %d of %d colour frames have no %s message within %.0f ms (skipped as missing)",
                        self.path, self.missing_depth, len(self), depth, PAIR_TOLERANCE_S * 1e3)

    # --- poses ---------------------------------------------------------------------------------

    def _poses(self, tree: TfTree, series: dict, chain: tuple[str | None, str | None]) -> np.ndarray | None:
        """T_wc of every frame (NaN where unknown), or None without poses; `poses_from` says whence: the
        pose topic or --tf-chain asked for, else /tf when the camera's chain there moves, else the one pose
        topic. A chain of /tf_static transforms alone says nothing of the camera's motion."""
        self.poses_from, self.tf_path = None, None
        pose = self.roles.get("pose")
        if pose is not None and chain != (None, None):
            raise InputError(f"{self.path}: --topic pose={pose.topic} and --tf-chain: give one source of poses")
        if pose is None and chain == (None, None) and not tree.moving(tree.ancestors(self.camera_frame)[::-1]):
            topics = [t for t, (samples, _, _) in series.items() if len(samples)]
            if len(topics) > 1:
                self._one("pose", topics, topics)  # raises: several candidates
            if not topics:
                log.info("%s: no poses: no /tf transform moves the camera frame %r and there is no pose topic",
                         self.path, self.camera_frame)
                return None
            pose = self.roles["pose"] = Choice(topics[0], "the only Odometry or PoseStamped topic")
        T_wc = self._from_topic(tree, series, pose.topic) if pose else self._from_tf(tree, chain)
        known = np.isfinite(T_wc).all(axis=(1, 2))
        if not known.all():
            log.warning("%s: %d of %d frames are outside the time span of the poses (%s); they are shown but "
                        "not used for estimation", self.path, (~known).sum(), len(known), self.poses_from)
        return T_wc

    def _from_tf(self, tree: TfTree, chain: tuple[str | None, str | None]) -> np.ndarray:
        child = chain[1] or self.camera_frame
        parent = chain[0] or tree.root(child)
        for frame in (parent, child):
            if frame not in tree.frames:
                raise InputError(f"{self.path}: --tf-chain: frame {frame!r} is not in /tf or /tf_static "
                                 f"(frames: {', '.join(sorted(tree.frames)) or 'none'})")
        path = tree.path(parent, child)
        if parent == child:
            raise InputError(f"{self.path}: --tf-chain: {child} has no parent frame in /tf")
        if path is None:
            raise InputError(f"{self.path}: --tf-chain: {parent} and {child} are not connected in /tf")
        self.tf_path = path
        moving = tree.moving(path)
        self.poses_from = "tf " + " → ".join(path) + (
            f" (moving: {', '.join(f'{a} → {b}' for a, b in moving)})" if moving else " (static)")
        return tree.lookup(parent, child, self._stamps)

    def _from_topic(self, tree: TfTree, series: dict, topic: str) -> np.ndarray:
        """The topic's poses of its child frame (Odometry) or of the camera (PoseStamped), interpolated at
        the frames; composed with tf child → camera when the child is another frame connected to it."""
        samples, world, child = series[topic]
        child = child.strip("/")
        T = samples.at(self._stamps)
        self.poses_from = f"{topic} ({self.topics[topic][0]}, {world or '?'} → {child or self.camera_frame})"
        if child and child != self.camera_frame:
            if tree.path(child, self.camera_frame) is not None:
                T = T @ tree.lookup(child, self.camera_frame, self._stamps)
                self.poses_from += f", then tf {child} → {self.camera_frame}"
            else:
                log.warning("%s: %s gives the poses of %r, which /tf_static does not connect to the camera frame "
                            "%r; they are taken as the camera's", self.path, topic, child, self.camera_frame)
        return T

    # --- frames --------------------------------------------------------------------------------

    def __len__(self) -> int:
        return len(self._stamps)

    def __getitem__(self, i: int) -> Frame:
        if not 0 <= i < len(self):
            raise IndexError(i)
        rgb, depth = self.roles["rgb"].topic, self.roles["depth"].topic
        j = int(self._depth[i])
        if j < 0:
            raise FrameError(f"{self.path}: {rgb} at {self.timestamps[i]:.6f} s: no {depth} message within "
                             f"{PAIR_TOLERANCE_S * 1e3:.0f} ms", kind="missing")
        wanted = {rgb: (int(self._rgb_bag[i]), int(self._stamps[i])),
                  depth: (int(self._depth_bag[j]), int(self._depth_stamps[j]))}
        messages = self._read(wanted)
        where = f"{self.path}: {rgb} at {self.timestamps[i]:.6f} s"
        colour = decode_colour(messages[rgb], self.topics[rgb][0], where)
        d = decode_depth(messages[depth], self.topics[depth][0], f"{self.path}: {depth} at {self.timestamps[i]:.6f} s")
        if colour.shape[:2] != d.shape:
            raise FrameError(f"{where}: depth is {d.shape[1]}x{d.shape[0]}, the colour image "
                             f"{colour.shape[1]}x{colour.shape[0]}")
        if self.size is not None and (colour.shape[1], colour.shape[0]) != self.size:
            raise FrameError(f"{where}: image is {colour.shape[1]}x{colour.shape[0]}, camera_info says "
                             f"{self.size[0]}x{self.size[1]}")
        T_wc = self.gt.T_wc[i] if self.gt.T_wc is not None and np.isfinite(self.gt.T_wc[i]).all() else None
        return Frame(i, float(self.timestamps[i]), colour, d, self.K, T_wc)

    def _read(self, wanted: dict[str, tuple[int, int]]) -> dict[str, object]:
        """The messages {topic: (bag time, stamp)}, deserialized, from the stream through the bag's colour
        and depth messages, restarted at the earliest one when the stream is already past it."""
        start, stop = min(t for t, _ in wanted.values()), max(t for t, _ in wanted.values())
        found: dict[str, object] = {}
        with self._lock:
            if self._reader is None:
                raise FrameError(f"{self.path}: the bag is closed")
            if self._stream is None or start <= self._last:
                if self._stream is not None:
                    self._stream.close()
                conns = [c for t in wanted for c in self._conns[t]]
                self._stream = self._reader.messages(conns, start=start)
                self._last = start - 1
            try:
                for conn, t, raw in self._stream:
                    self._last = t
                    key = wanted.get(conn.topic)
                    if (key is not None and conn.topic not in found and t == key[0]
                            and self._stamp(conn.topic, t, raw) == key[1]):
                        found[conn.topic] = self._reader.deserialize(raw, conn.msgtype)
                        if len(found) == len(wanted):
                            break
                    if t > stop:
                        break
            except Exception as e:  # a damaged chunk or message
                self._stream = None
                raise FrameError(f"{self.path}: cannot read the frame's messages ({e})") from None
            if missing := [topic for topic in wanted if topic not in found]:
                self._stream = None
                raise FrameError(f"{self.path}: {missing[0]}: no message at bag time {wanted[missing[0]][0]} ns")
        return found

    def _stamp(self, topic: str, bag_time: int, raw) -> int:
        return bag_time if topic in self._by_bag_time else header_stamp(raw, self.ros2)

    def close(self) -> None:
        """Close the bag (also done when the source is garbage-collected)."""
        with self._lock:
            if self._stream is not None:
                self._stream.close()
            self._stream = None
            self._finalizer()
            self._reader = None

    def __enter__(self) -> RosbagSequence:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _close_reader(reader) -> None:
    try:
        reader.close()
    except Exception:  # already closed, or closing a damaged file
        pass


def _storage(path: Path) -> str:
    files = [path] if path.is_file() else [*path.glob("*.mcap"), *path.glob("*.db3")]
    kinds = sorted({"MCAP" if f.suffix == ".mcap" else "sqlite3" for f in files})
    return ", ".join(kinds) or "?"


def _listing(topics: dict[str, tuple[str, int]]) -> str:
    return ", ".join(f"{t} ({ty})" for t, (ty, _) in sorted(topics.items())) or "no topics"
