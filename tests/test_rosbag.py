"""ROS bags as a source: bags written with rosbags' writers from a generated sequence run exactly like the
folder they came from; bad bags exit 2 naming the topic; tf composition and interpolation; memory flat."""

from __future__ import annotations

import json
import struct
import tracemalloc
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from streamer.cli import main
from streamer.errors import FrameError, InputError
from streamer.sources import open_source
from streamer.sources.arti4d import Arti4DSequence
from streamer.sources.rosbag import RosbagSequence, TfTree, decode_depth, interpolate

CAMERA, BASE, WORLD = "camera_color_optical_frame", "base_link", "world"
RGB_TOPIC, DEPTH_TOPIC = "/camera/color/image_raw", "/camera/aligned_depth_to_color/image_raw"
INFO_TOPIC = "/camera/color/camera_info"


@pytest.fixture(scope="module")
def seq(tmp_path_factory):
    from streamer.synth import generate

    return generate(tmp_path_factory.mktemp("synth") / "small", scene="kitchen", preset="easy", seed=3,
                    frames=150, size=(320, 240), progress=False)


@pytest.fixture(scope="module")
def folder_results(seq, tmp_path_factory):
    out = tmp_path_factory.mktemp("folder") / "r.json"
    assert main(["--quiet", "run", str(seq), "--hands", "skin", "--results", str(out)]) == 0
    return json.loads(out.read_text())


# --- writing bags ----------------------------------------------------------------------------------

def _typestore(ros1: bool):
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    if ros1 and "tf2_msgs/msg/TFMessage" not in ts.fielddefs:  # the Noetic store lacks it
        ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
    return ts


class BagWriter:
    """A ROS 1 bag (`storage` "ros1") or ROS 2 bag ("sqlite3", "mcap") with messages built by type name."""

    def __init__(self, path: Path, storage: str):
        from rosbags.rosbag1 import Writer as Writer1
        from rosbags.rosbag2 import StoragePlugin
        from rosbags.rosbag2 import Writer as Writer2

        self.ros1 = storage == "ros1"
        self.ts = _typestore(self.ros1)
        plugin = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}.get(storage)
        self.writer = Writer1(path) if self.ros1 else Writer2(path, version=9, storage_plugin=plugin)
        self.writer.open()
        self.connections = {}

    def msg(self, msgtype: str, **fields):
        return self.ts.types[msgtype](**fields)

    def header(self, stamp: int, frame_id: str):
        time = self.msg("builtin_interfaces/msg/Time", sec=stamp // 10**9, nanosec=stamp % 10**9)
        extra = {"seq": 0} if self.ros1 else {}
        return self.msg("std_msgs/msg/Header", stamp=time, frame_id=frame_id, **extra)

    def write(self, topic: str, bag_time: int, message) -> None:
        msgtype = message.__msgtype__
        if topic not in self.connections:
            self.connections[topic] = self.writer.add_connection(topic, msgtype, typestore=self.ts)
        raw = self.ts.serialize_ros1(message, msgtype) if self.ros1 else self.ts.serialize_cdr(message, msgtype)
        self.writer.write(self.connections[topic], bag_time, raw)

    def close(self) -> None:
        self.writer.close()

    # message builders
    def image(self, stamp: int, pixels: np.ndarray, encoding: str):
        h, w = pixels.shape[:2]
        data = np.ascontiguousarray(pixels).view(np.uint8).ravel()
        return self.msg("sensor_msgs/msg/Image", header=self.header(stamp, CAMERA), height=h, width=w,
                        encoding=encoding, is_bigendian=0, step=data.size // h, data=data)

    def compressed(self, stamp: int, data: bytes, fmt: str):
        return self.msg("sensor_msgs/msg/CompressedImage", header=self.header(stamp, CAMERA), format=fmt,
                        data=np.frombuffer(data, np.uint8))

    def camera_info(self, stamp: int, K: np.ndarray, size: tuple[int, int]):
        P = np.hstack([K, np.zeros((3, 1))]).ravel()
        mats = {"D": np.zeros(5), "K": K.ravel(), "R": np.eye(3).ravel(), "P": P}
        if not self.ros1:
            mats = {k.lower(): v for k, v in mats.items()}
        roi = self.msg("sensor_msgs/msg/RegionOfInterest", x_offset=0, y_offset=0, height=0, width=0,
                       do_rectify=False)
        return self.msg("sensor_msgs/msg/CameraInfo", header=self.header(stamp, CAMERA), height=size[1],
                        width=size[0], distortion_model="plumb_bob", binning_x=0, binning_y=0, roi=roi, **mats)

    def _transform(self, T: np.ndarray):
        q = Rotation.from_matrix(T[:3, :3]).as_quat()
        return (self.msg("geometry_msgs/msg/Vector3", x=T[0, 3], y=T[1, 3], z=T[2, 3]),
                self.msg("geometry_msgs/msg/Quaternion", x=q[0], y=q[1], z=q[2], w=q[3]))

    def tf(self, stamp: int, parent: str, child: str, T: np.ndarray):
        v, r = self._transform(T)
        stamped = self.msg("geometry_msgs/msg/TransformStamped", header=self.header(stamp, parent),
                           child_frame_id=child, transform=self.msg("geometry_msgs/msg/Transform", translation=v,
                                                                    rotation=r))
        return self.msg("tf2_msgs/msg/TFMessage", transforms=[stamped])

    def pose_stamped(self, stamp: int, parent: str, T: np.ndarray):
        v, r = self._transform(T)
        pose = self.msg("geometry_msgs/msg/Pose", position=self.msg("geometry_msgs/msg/Point", x=v.x, y=v.y, z=v.z),
                        orientation=r)
        return self.msg("geometry_msgs/msg/PoseStamped", header=self.header(stamp, parent), pose=pose)

    def odometry(self, stamp: int, parent: str, child: str, T: np.ndarray):
        v, r = self._transform(T)
        pose = self.msg("geometry_msgs/msg/Pose", position=self.msg("geometry_msgs/msg/Point", x=v.x, y=v.y, z=v.z),
                        orientation=r)
        zero = self.msg("geometry_msgs/msg/Vector3", x=0.0, y=0.0, z=0.0)
        return self.msg("nav_msgs/msg/Odometry", header=self.header(stamp, parent), child_frame_id=child,
                        pose=self.msg("geometry_msgs/msg/PoseWithCovariance", pose=pose, covariance=np.zeros(36)),
                        twist=self.msg("geometry_msgs/msg/TwistWithCovariance",
                                       twist=self.msg("geometry_msgs/msg/Twist", linear=zero, angular=zero),
                                       covariance=np.zeros(36)))


def _colour_message(bag: BagWriter, colour: str, stamp: int, jpeg: bytes):
    if colour == "compressed":
        return bag.compressed(stamp, jpeg, "rgb8; jpeg compressed bgr8")
    rgb = cv2.cvtColor(cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    pixels = {"rgb8": rgb, "bgr8": rgb[..., ::-1], "rgba8": np.dstack([rgb, np.full(rgb.shape[:2], 7, np.uint8)])}
    return bag.image(stamp, pixels[colour], colour)


def _depth_message(bag: BagWriter, depth: str, stamp: int, png: bytes):
    if depth == "compressedDepth":  # compressed_depth_image_transport: a 12-byte header, then the PNG
        return bag.compressed(stamp, struct.pack("<iff", 0, 0, 0) + png, "16UC1; compressedDepth png")
    mm = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)
    if depth == "32FC1":
        return bag.image(stamp, mm.astype(np.float32) / np.float32(1000), "32FC1")
    if depth == "8UC3":
        return bag.image(stamp, np.dstack([mm.astype(np.uint8)] * 3), "8UC3")
    return bag.image(stamp, mm, "16UC1")


def write_bag(seq: Path, out: Path, storage: str = "ros1", colour: str = "rgb8", depth: str = "16UC1",
              poses: str | None = "tf", frames: int | None = None, depth_offset_ns: int = 3_000_000,
              drop_depth=(), extra_colour: bool = False, depth_topic: str = DEPTH_TOPIC) -> Path:
    """A bag of the folder `seq`'s frames (the same pixels, stamps and camera poses): colour as rgb8 / bgr8 /
    compressed (the JPEG file), depth as 16UC1 / 32FC1 / compressedDepth / 8UC3 (wrong), poses from
    "tf" (/tf world → base, /tf_static base → camera), "odom" (an Odometry topic of the base, plus that
    /tf_static), "odom-camera" (an Odometry topic of the camera itself), "pose-stamped" (a PoseStamped
    topic of the camera, every other frame), "static" (the /tf_static alone) or None."""
    src = Arti4DSequence(seq)
    n = len(src) if frames is None else frames
    base_T_cam = src.calibration.base_T_cam
    bag = BagWriter(out, storage)
    stamps = [int(s) for s in src._stamps[:n]]  # the file names' nanoseconds
    if poses in ("tf", "odom", "static"):
        bag.write("/tf_static", stamps[0], bag.tf(stamps[0], BASE, CAMERA, base_T_cam))
    for i, stamp in enumerate(stamps):
        T_wc = src.gt.T_wc[i]
        if poses == "tf":
            bag.write("/tf", stamp + 1_000_000, bag.tf(stamp, WORLD, BASE, T_wc @ np.linalg.inv(base_T_cam)))
        elif poses == "odom":
            bag.write("/odom", stamp + 1_000_000, bag.odometry(stamp, WORLD, BASE, T_wc @ np.linalg.inv(base_T_cam)))
        elif poses == "odom-camera":
            bag.write("/odom", stamp + 1_000_000, bag.odometry(stamp, WORLD, CAMERA, T_wc))
        elif poses == "pose-stamped" and i % 2 == 0:  # every other frame: the others interpolated
            bag.write("/camera_pose", stamp + 1_000_000, bag.pose_stamped(stamp, WORLD, T_wc))
        bag.write(INFO_TOPIC, stamp + 2_000_000, bag.camera_info(stamp, src.K, (src.camera.width, src.camera.height)))
        jpeg = src._rgb[i].read_bytes()
        topic = RGB_TOPIC + ("/compressed" if colour == "compressed" else "")
        bag.write(topic, stamp + 10_000_000, _colour_message(bag, colour, stamp, jpeg))
        if extra_colour:
            rgb = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_GRAYSCALE)
            bag.write("/camera/infra1/image_rect_raw", stamp + 10_000_000, bag.image(stamp, rgb, "mono8"))
        if i not in drop_depth:
            topic = depth_topic + ("/compressedDepth" if depth == "compressedDepth" else "")
            png = src._depth[i].read_bytes()
            bag.write(topic, stamp + 15_000_000, _depth_message(bag, depth, stamp + depth_offset_ns, png))
    bag.close()
    return out


# --- a bag runs like its folder ------------------------------------------------------------------------

VARIANTS = [
    ("ros1", "rgb8", "16UC1", "tf"),
    ("ros1", "compressed", "32FC1", "odom"),
    ("sqlite3", "bgr8", "compressedDepth", "tf"),
    ("mcap", "compressed", "16UC1", "odom-camera"),
    ("mcap", "rgba8", "32FC1", "tf"),
]


@pytest.mark.parametrize("storage,colour,depth,poses", VARIANTS, ids=["-".join(v) for v in VARIANTS])
def test_run_on_a_bag_gives_the_folders_results(seq, folder_results, tmp_path, capsys, storage, colour, depth, poses):
    name = f"{storage}_{colour}_{depth}_{poses}"
    bag = write_bag(seq, tmp_path / (name + (".bag" if storage == "ros1" else "")), storage, colour, depth, poses)
    out = tmp_path / "r.json"
    assert main(["--quiet", "run", str(bag), "--hands", "skin", "--results", str(out)]) == 0
    r, f = json.loads(out.read_text()), folder_results
    assert r["sequence"] == name
    assert r["frames"] == f["frames"] == 150
    assert r["skipped_by_kind"] == f["skipped_by_kind"] == {"corrupt": 0, "missing": 0}
    assert len(r["articulations"]) == len(f["articulations"]) >= 1
    for a, b in zip(r["articulations"], f["articulations"], strict=True):
        assert (a["type"], a["status"], a["segment"]) == (b["type"], b["status"], b["segment"])
        np.testing.assert_allclose(np.asarray(a["axis"], float), np.asarray(b["axis"], float), atol=1e-6)
        np.testing.assert_allclose(np.asarray(a["origin"], float), np.asarray(b["origin"], float), atol=1e-6)
    capsys.readouterr()
    assert main(["info", str(bag)]) == 0
    text = capsys.readouterr().out
    assert f"camera frame: {CAMERA} (320x240" in text and "150 paired with depth, 0 missing" in text
    assert "poses: 150 of 150 frames" in text and "rgb: the only colour image topic" in text
    assert ("tf world → base_link → " + CAMERA) in text if poses == "tf" else "/odom" in text


def test_realtime_playback_of_a_bag_drops_what_it_cannot_keep_up_with(seq, tmp_path):
    """At 30× the camera's rate the estimator cannot keep up: frames are dropped, every frame is either
    processed or dropped, and the stream reads on through the bag past the dropped ones."""
    bag = write_bag(seq, tmp_path / "fast.bag")
    out = tmp_path / "r.json"
    assert main(["--quiet", "run", str(bag), "--hands", "skin", "--playback", "realtime:30", "--results",
                 str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["dropped_frames"] > 0 and r["frames"] > 0
    assert r["frames"] + r["dropped_frames"] + r["skipped_frames"] == 150


def test_frames_equal_the_folders_in_any_order(seq, tmp_path):
    """Pixels, depth, K and poses as the folder reader gives them, read forwards, backwards and skipping
    (the stream through the bag restarts)."""
    folder = Arti4DSequence(seq)
    for storage in ("ros1", "sqlite3", "mcap"):
        bag = write_bag(seq, tmp_path / ("b.bag" if storage == "ros1" else storage), storage, frames=20)
        with open_source(bag) as src:
            assert len(src) == 20 and src.camera_frame == CAMERA
            np.testing.assert_array_equal(src.timestamps, folder.timestamps[:20])
            for i in (0, 1, 2, 19, 5, 5, 6, 3, 18):
                a, b = src[i], folder[i]
                np.testing.assert_array_equal(a.rgb, b.rgb)
                np.testing.assert_array_equal(a.depth, b.depth)
                np.testing.assert_array_equal(a.K, b.K)
                np.testing.assert_allclose(a.T_wc, b.T_wc, atol=1e-9)
                assert a.timestamp == b.timestamp and a.index == i


def test_info_on_a_folder(seq, capsys):
    assert main(["info", str(seq)]) == 0
    text = capsys.readouterr().out
    assert "Arti4D raw layout" in text and "150 frames" in text and "320x240" in text
    assert "poses: 150 of 150 frames" in text and "hand masks" in text


# --- bags that cannot be run -------------------------------------------------------------------------

def _exit_2(bag: Path, capsys, *flags) -> str:
    capsys.readouterr()
    assert main(["--quiet", "run", str(bag), *flags]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1, err
    return err


def test_bad_bags_exit_2_naming_the_topic(seq, tmp_path, capsys):
    no_depth = write_bag(seq, tmp_path / "no_depth.bag", frames=4, drop_depth=range(4))
    err = _exit_2(no_depth, capsys)
    assert "no depth image topic" in err and RGB_TOPIC in err

    wrong = write_bag(seq, tmp_path / "wrong.bag", frames=4, depth="8UC3")
    err = _exit_2(wrong, capsys)
    assert DEPTH_TOPIC in err and "8UC3" in err and "16UC1" in err

    late = write_bag(seq, tmp_path / "late", storage="mcap", frames=4, depth_offset_ns=100_000_000)
    err = _exit_2(late, capsys)
    assert RGB_TOPIC in err and DEPTH_TOPIC in err and "within 20 ms" in err

    two = write_bag(seq, tmp_path / "two.bag", frames=4, extra_colour=True)
    err = _exit_2(two, capsys)
    assert RGB_TOPIC in err and "/camera/infra1/image_rect_raw" in err and "--topic rgb=NAME" in err
    assert main(["info", str(two), "--topic", f"rgb={RGB_TOPIC}"]) == 0
    assert "rgb: --topic" in capsys.readouterr().out
    err = _exit_2(two, capsys, "--topic", "rgb=/nope")
    assert "/nope" in err and "no such topic" in err
    err = _exit_2(two, capsys, "--topic", f"colour={RGB_TOPIC}")
    assert "unknown role" in err

    broken = tmp_path / "broken.bag"
    broken.write_bytes(b"#ROSBAG V2.0\nnot really")
    assert "cannot read the bag" in _exit_2(broken, capsys)
    assert "bag not found" in _exit_2(tmp_path / "absent.bag", capsys)
    assert "applies to ROS bags only" in _exit_2(seq, capsys, "--tf-chain", "world:")


def test_unpaired_depth_frames_are_missing_frames(seq, tmp_path):
    bag = write_bag(seq, tmp_path / "gaps.bag", frames=8, drop_depth=(2, 3))
    with open_source(bag) as src:
        assert len(src) == 8 and src.missing_depth == 2
        for i in (2, 3):
            with pytest.raises(FrameError) as e:
                src[i]
            assert e.value.kind == "missing" and DEPTH_TOPIC in str(e.value)
        assert src[4].depth.shape == (240, 320)


def test_tf_chain_and_pose_choice(seq, tmp_path):
    bag = write_bag(seq, tmp_path / "tf.bag", frames=6)
    folder = Arti4DSequence(seq)
    with RosbagSequence(bag, tf_chain=f"{WORLD}:{BASE}") as src:  # the base's poses, not the camera's
        assert src.tf_path == [WORLD, BASE]
        base = folder.gt.T_wc[:6] @ np.linalg.inv(folder.calibration.base_T_cam)
        np.testing.assert_allclose(src.gt.T_wc, base, atol=1e-9)
    with RosbagSequence(bag, tf_chain=f"{BASE}:") as src:  # camera in the base: the fixed calibration
        np.testing.assert_allclose(src.gt.T_wc, np.broadcast_to(folder.calibration.base_T_cam, (6, 4, 4)), atol=1e-9)
    with pytest.raises(InputError, match="'map' is not in /tf"):
        RosbagSequence(bag, tf_chain="map:")
    stamped = write_bag(seq, tmp_path / "stamped.bag", frames=7, poses="pose-stamped")
    with open_source(stamped) as src:
        assert src.roles["pose"].topic == "/camera_pose"
        np.testing.assert_allclose(src.gt.T_wc[::2], folder.gt.T_wc[:7:2], atol=1e-9)
        mid = interpolate(np.array([0, 2]), src.gt.T_wc[[2, 4], :3, 3],
                          Rotation.from_matrix(src.gt.T_wc[[2, 4], :3, :3]).as_quat(), np.array([1]))[0]
        np.testing.assert_allclose(src.gt.T_wc[3], mid, atol=1e-6)  # the stamps are evenly spaced
    for poses in (None, "static"):  # /tf_static alone says nothing of the camera's motion
        none = write_bag(seq, tmp_path / f"{poses}.bag", frames=3, poses=poses)
        with open_source(none) as src:
            assert src.gt.T_wc is None and src.poses_from is None
        assert main(["--quiet", "run", str(none)]) == 2  # --poses gt without poses
    odom = write_bag(seq, tmp_path / "odom.bag", frames=3, poses="odom")
    with pytest.raises(InputError, match="give one source of poses"):
        RosbagSequence(odom, topics={"pose": "/odom"}, tf_chain="world:")


def test_open_source_recognises_bags(seq, tmp_path):
    folder = write_bag(seq, tmp_path / "ros2", storage="sqlite3", frames=3)
    (mcap,) = write_bag(seq, tmp_path / "ros2m", storage="mcap", frames=3).glob("*.mcap")
    (db3,) = folder.glob("*.db3")
    for path, name in ((folder, "ros2"), (db3, "ros2"), (mcap, "ros2m")):
        with open_source(path) as src:
            assert isinstance(src, RosbagSequence) and src.name == name and len(src) == 3
    assert (seq / "metadata.yaml").is_file()  # a synthetic sequence's metadata.yaml is not a bag's
    assert isinstance(open_source(seq), Arti4DSequence)


def test_the_source_keeps_no_image_data(seq, tmp_path):
    bag = write_bag(seq, tmp_path / "flat.bag", frames=40)
    with open_source(bag) as src:
        def held() -> int:
            arrays = [v for v in vars(src).values() if isinstance(v, np.ndarray)]
            assert all(a.size < 320 * 240 for a in arrays if a is not src.gt.T_wc)
            return sum(a.nbytes for a in arrays)

        before = held()
        tracemalloc.start()
        for i in range(10):
            src[i]
        after_10 = tracemalloc.get_traced_memory()[0]
        for i in range(10, 40):
            src[i]
        grown = tracemalloc.get_traced_memory()[0] - after_10
        tracemalloc.stop()
        assert held() == before
        # 30 frames hold 11 MB of pixels; what is held at any time (the reader's current chunk) does not grow
        assert grown < 1_000_000, grown


# --- decoding ------------------------------------------------------------------------------------

def test_compressed_depth_32fc1_is_inverse_depth():
    """compressed_depth_image_transport's 32FC1: v = A / d + B quantized to uint16, 0 for no depth."""
    depth = np.array([[0.5, 1.0], [2.5, np.nan]], np.float32)
    a, b = 100.0 * 101.0, 1.0 - 100.0 * 101.0 / 10.0  # quantization 100, max depth 10 m
    v = np.where(np.isfinite(depth), np.round(a / np.nan_to_num(depth, nan=1.0) + b), 0).astype(np.uint16)
    png = cv2.imencode(".png", v)[1].tobytes()
    msg = SimpleNamespace(format="32FC1; compressedDepth png", data=np.frombuffer(struct.pack("<iff", 1, a, b) + png,
                                                                                    np.uint8))
    out = decode_depth(msg, "sensor_msgs/msg/CompressedImage", "test")
    np.testing.assert_allclose(out[np.isfinite(depth)], depth[np.isfinite(depth)], rtol=2e-3)
    assert np.isnan(out[1, 1])


# --- tf ----------------------------------------------------------------------------------------------

def _T(rotvec=(0, 0, 0), xyz=(0, 0, 0)) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = xyz
    return T


def _add(tree: TfTree, parent, child, stamp, T, static=False):
    tree.add(parent, child, stamp, T[:3, 3], Rotation.from_matrix(T[:3, :3]).as_quat(), static)


def test_tf_chain_composes_along_the_tree():
    tree = TfTree()
    _add(tree, "/map", "odom", 0, _T((0, 0, np.pi / 2), (1, 0, 0)), static=True)
    _add(tree, "odom", "base", 0, _T(xyz=(0, 0, 0)))
    _add(tree, "odom", "base", 10, _T(xyz=(2, 0, 0)))
    _add(tree, "base", "camera", 0, _T((np.pi / 2, 0, 0), (0, 1, 0)), static=True)
    _add(tree, "map", "other", 0, _T(xyz=(0, 0, 5)), static=True)
    assert tree.root("camera") == "map" and tree.path("map", "camera") == ["map", "odom", "base", "camera"]
    T = tree.lookup("map", "camera", np.array([5, 11]))
    # at t = 5 the base is 1 m along odom's x, which is map's y; the camera 1 m along the base's y (map's -x)
    expected = _T((0, 0, np.pi / 2), (1, 0, 0)) @ _T(xyz=(1, 0, 0)) @ _T((np.pi / 2, 0, 0), (0, 1, 0))
    np.testing.assert_allclose(T[0], expected, atol=1e-12)
    np.testing.assert_allclose(T[0][:3, 3], [0, 1, 0], atol=1e-12)
    assert np.isnan(T[1]).all()  # after the last /tf sample
    # between branches: other → camera through their common ancestor
    np.testing.assert_allclose(tree.lookup("other", "camera", np.array([5]))[0],
                               np.linalg.inv(_T(xyz=(0, 0, 5))) @ expected, atol=1e-12)
    assert tree.path("camera", "nowhere") is None


def test_interpolation_known_answer():
    stamps = np.array([0, 100], np.int64)
    xyz = np.array([[0.0, 0, 0], [2, 4, 0]])
    q = Rotation.from_rotvec([[0, 0, 0], [0, 0, np.pi / 2]]).as_quat()
    T = interpolate(stamps, xyz, q, np.array([50, 25, -1, 101]))
    np.testing.assert_allclose(T[0][:3, 3], [1, 2, 0])
    np.testing.assert_allclose(T[0][:3, :3], Rotation.from_rotvec([0, 0, np.pi / 4]).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(T[1][:3, :3], Rotation.from_rotvec([0, 0, np.pi / 8]).as_matrix(), atol=1e-12)
    assert np.isnan(T[2:]).all()
    # q and -q are one rotation: slerp takes the short way
    T = interpolate(stamps, xyz, np.array([q[0], -q[1]]), np.array([50]))
    np.testing.assert_allclose(T[0][:3, :3], Rotation.from_rotvec([0, 0, np.pi / 4]).as_matrix(), atol=1e-12)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.integers(0, 10**12), min_size=1, max_size=8, unique=True), st.integers(0, 2**31), st.data())
def test_interpolation_at_a_stamp_is_that_stamps_transform(stamps, seed, data):
    stamps = np.sort(np.array(stamps, np.int64))
    rng = np.random.default_rng(seed)
    xyz = rng.normal(size=(len(stamps), 3))
    q = Rotation.random(len(stamps), random_state=seed).as_quat().reshape(-1, 4)
    k = data.draw(st.integers(0, len(stamps) - 1))
    T = interpolate(stamps, xyz, q, np.array([stamps[k]]))[0]
    np.testing.assert_allclose(T[:3, 3], xyz[k], atol=1e-12)
    np.testing.assert_allclose(T[:3, :3], Rotation.from_quat(q[k]).as_matrix(), atol=1e-12)
    # and between two stamps, the translation lies on the segment joining them
    if len(stamps) > 1 and k + 1 < len(stamps):
        t = data.draw(st.integers(int(stamps[k]), int(stamps[k + 1])))
        p = interpolate(stamps, xyz, q, np.array([t]))[0][:3, 3]
        f = (t - stamps[k]) / (stamps[k + 1] - stamps[k])
        np.testing.assert_allclose(p, xyz[k] + f * (xyz[k + 1] - xyz[k]), atol=1e-9)
