"""Trajectory, camera_info and calibration parsing and their bad-input handling."""

import json
import logging

import numpy as np
import pytest
from conftest import camera_info_text
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from streamer.errors import InputError
from streamer.formats import (
    MaskRecording,
    Trajectory,
    read_calibration,
    read_camera_info,
    read_droid_csv,
    read_masks,
    read_odom_csv,
    read_trajectory,
    read_tum,
    write_tum,
)


def test_camera_info_parses_ros_dump(tmp_path):
    K = np.array([[612.5, 0, 320.25], [0, 611.75, 238.5], [0, 0, 1]])
    p = tmp_path / "camera_info.txt"
    p.write_text(camera_info_text(K, 640, 480))
    info = read_camera_info(p)
    assert (info.width, info.height) == (640, 480)
    np.testing.assert_allclose(info.K, K, atol=1e-6)
    assert info.D.shape == (5,) and info.P.shape == (3, 4)


@pytest.mark.parametrize("edit, field", [
    (lambda s: s.replace("K: (", "K: (oops, "), "'K'"),
    (lambda s: s.replace("K: (", "K: (1.0, "), "'K' must have 9"),
    (lambda s: "\n".join(line for line in s.splitlines() if not line.startswith("K:")), "missing field 'K'"),
    (lambda s: s.replace("width: 80", "width: eighty"), "'width'"),
    (lambda s: s.replace("height: 60", "height: -60"), "'height' must be positive"),
    (lambda s: s.replace("K: (60.000000", "K: (-60.000000"), "not a pinhole"),
    (lambda s: s.replace("K: (60.000000", "K: (nan"), "non-finite"),
])
def test_camera_info_malformed_names_file_and_field(tmp_path, edit, field):
    p = tmp_path / "camera_info.txt"
    p.write_text(edit(camera_info_text()))
    with pytest.raises(InputError) as e:
        read_camera_info(p)
    assert str(p) in str(e.value) and field in str(e.value)


@settings(max_examples=40, deadline=None)
@given(fx=st.floats(1, 5000), fy=st.floats(1, 5000), cx=st.floats(-100, 2000), cy=st.floats(-100, 2000),
       w=st.integers(1, 8192), h=st.integers(1, 8192))
def test_camera_info_roundtrip_property(tmp_path_factory, fx, fy, cx, cy, w, h):
    K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    p = tmp_path_factory.mktemp("ci") / "camera_info.txt"
    p.write_text(camera_info_text(K, w, h))
    info = read_camera_info(p)
    np.testing.assert_allclose(info.K, K, rtol=1e-6, atol=1e-5)
    assert (info.width, info.height) == (w, h)


poses = st.tuples(
    st.lists(st.floats(-100, 100), min_size=3, max_size=3),
    st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(lambda q: np.linalg.norm(q) > 0.1),
)


@settings(max_examples=30, deadline=None)
@given(st.lists(poses, min_size=1, max_size=20))
def test_tum_roundtrip_property(tmp_path_factory, rows):
    T = np.stack([np.block([[Rotation.from_quat(q).as_matrix(), np.c_[xyz]], [np.zeros((1, 3)), 1]])
                  for xyz, q in rows])
    t = 1000.0 + np.arange(len(rows)) * 0.1
    p = tmp_path_factory.mktemp("tum") / "traj.txt"
    write_tum(p, t, T)
    back = read_tum(p)
    np.testing.assert_allclose(back.timestamps, t)
    np.testing.assert_allclose(back.T, T, atol=1e-5)
    assert back.maps is None  # one map: no map comments, a plain TUM file


@settings(max_examples=30, deadline=None)
@given(st.lists(st.tuples(poses, st.integers(0, 3), st.booleans()), min_size=1, max_size=20))
def test_tum_roundtrip_keeps_the_map_of_each_pose_property(tmp_path_factory, rows):
    """Odometry that restarted writes `# map M` comments; reading them back gives each pose its map, and
    unknown poses (NaN rows, left out of the file) do not shift the maps of the others."""
    T = np.stack([np.block([[Rotation.from_quat(q).as_matrix(), np.c_[xyz]], [np.zeros((1, 3)), 1]])
                  for (xyz, q), _, _ in rows])
    maps = np.array([m for _, m, _ in rows])
    known = np.array([k for _, _, k in rows])
    T[~known] = np.nan
    t = 1000.0 + np.arange(len(rows)) * 0.1
    p = tmp_path_factory.mktemp("tum") / "traj.txt"
    write_tum(p, t, T, maps)
    if not known.any():
        with pytest.raises(InputError, match="no valid pose"):
            read_tum(p)
        return
    back = read_tum(p)
    np.testing.assert_allclose(back.timestamps, t[known])
    np.testing.assert_allclose(back.T, T[known], atol=1e-5)
    if (maps[known] == 0).all():
        assert back.maps is None and "# map" not in p.read_text()
    else:
        np.testing.assert_array_equal(back.maps, maps[known])


@settings(max_examples=20, deadline=None)
@given(st.integers(1, 13), st.integers(1, 11), st.lists(st.integers(0, 500), max_size=6, unique=True),
       st.integers(0, 2**32 - 1))
def test_mask_recording_roundtrip_property(tmp_path_factory, h, w, frames, seed):
    """Bit-packed masks come back exactly, by frame, whatever H·W is modulo 8."""
    rng = np.random.default_rng(seed)
    masks = {i: rng.random((h, w)) < 0.3 for i in frames}
    cores = {i: m & (rng.random((h, w)) < 0.5) for i, m in masks.items()}
    rec = MaskRecording()
    for i, m in masks.items():
        rec.add(i, m, cores[i] if i % 2 else None)  # a frame without a core has its mask as core
    p = tmp_path_factory.mktemp("masks") / "m.npz"
    rec.save(p)
    back, back_core = read_masks(p), read_masks(p, core=True)
    assert set(back) == set(back_core) == set(masks)
    for i, m in masks.items():
        np.testing.assert_array_equal(back[i], m)
        np.testing.assert_array_equal(back_core[i], cores[i] if i % 2 else m)


def test_a_recording_without_cores_reads_its_masks_as_cores(tmp_path):
    m = np.eye(4, 6, dtype=bool)
    np.savez_compressed(tmp_path / "old.npz", frames=np.array([3]), shape=np.array([4, 6]),
                        packed=np.packbits(m.ravel())[None])
    np.testing.assert_array_equal(read_masks(tmp_path / "old.npz", core=True)[3], m)


def test_mask_recording_rejects_mixed_sizes_and_bad_files(tmp_path):
    rec = MaskRecording()
    rec.add(0, np.zeros((4, 5), bool))
    with pytest.raises(ValueError, match="frame 1"):
        rec.add(1, np.zeros((5, 4), bool))
    (tmp_path / "x.npz").write_bytes(b"not a zip")
    with pytest.raises(InputError, match="mask recording"):
        read_masks(tmp_path / "x.npz")


def test_nearest_association_and_tolerance(caplog):
    T = np.repeat(np.eye(4)[None], 4, 0)
    T[:, 0, 3] = [0, 1, 2, 3]
    traj = Trajectory(np.array([0.0, 0.1, 0.2, 0.5]), T, "traj")
    idx, dt = traj.nearest([0.04, 0.06, 0.19, 0.35, 0.9])
    np.testing.assert_array_equal(idx, [0, 1, 2, 2, 3])
    with caplog.at_level(logging.WARNING):
        out = traj.associate(np.array([0.04, 0.19, 0.35, 0.52]), tolerance=0.05)
    np.testing.assert_allclose(out[[0, 1, 3], 0, 3], [0, 2, 3])
    assert np.isnan(out[2]).all()  # 0.35 s is 0.15 s from any pose: beyond the tolerance
    assert "no pose within 50 ms" in caplog.text


def _odom(path, rows):
    path.write_text("timestamp,x,y,z,qx,qy,qz,qw\n" + "\n".join(",".join(map(str, r)) for r in rows) + "\n")


def test_odom_csv_nanoseconds_and_bad_rows(tmp_path, caplog):
    p = tmp_path / "odom.csv"
    _odom(p, [
        (1_700_000_000_200_000_000, 1, 0, 0, 0, 0, 0, 1),
        (1_700_000_000_000_000_000, 0, 0, 0, 0, 0, 0, 1),  # out of order
        (1_700_000_000_100_000_000, 0, 0, 0, 0, 0, 0, 0),  # zero-norm quaternion
        (1_700_000_000_150_000_000, "nan", 0, 0, 0, 0, 0, 1),  # NaN
        (1_700_000_000_000_000_000, 5, 0, 0, 0, 0, 0, 1),  # duplicate timestamp
    ])
    with caplog.at_level(logging.WARNING):
        traj = read_odom_csv(p)
    np.testing.assert_allclose(traj.timestamps, [1_700_000_000.0, 1_700_000_000.2])
    np.testing.assert_allclose(traj.T[:, 0, 3], [0, 1])
    for words in ("zero norm", "non-finite", "not monotonic", "duplicate"):
        assert words in caplog.text


def test_odom_csv_bad_header_and_no_valid_pose(tmp_path):
    p = tmp_path / "odom.csv"
    p.write_text("time,x,y,z\n1,2,3,4\n")
    with pytest.raises(InputError, match="header lacks column.*timestamp"):
        read_odom_csv(p)
    _odom(p, [(1, 0, 0, 0, 0, 0, 0, 0)])
    with pytest.raises(InputError, match="no valid pose"):
        read_odom_csv(p)
    _odom(p, [(1, 0, 0, "x", 0, 0, 0, 1)])
    with pytest.raises(InputError, match=r"odom.csv:2: expected numbers"):
        read_odom_csv(p)


def test_droid_csv_is_scalar_first_and_registered(tmp_path):
    R = Rotation.from_euler("z", 30, degrees=True)
    x, y, z, w = R.as_quat()
    p = tmp_path / "cam_trajectory.csv"
    _odom(p, [(0.0, 1, 2, 3, w, x, y, z)])  # header says qx..qw, values are w, x, y, z
    M = np.eye(4)
    M[:3, 3] = [10, 0, 0]
    (tmp_path / "registration_matrix.json").write_text(json.dumps({"transformation_matrix": M.ravel().tolist()}))
    traj = read_trajectory(p)
    np.testing.assert_allclose(traj.T[0, :3, :3], R.as_matrix(), atol=1e-9)
    np.testing.assert_allclose(traj.T[0, :3, 3], [11, 2, 3])
    np.testing.assert_allclose(read_droid_csv(p).T[0, :3, 3], [1, 2, 3])
    (tmp_path / "registration_matrix.json").write_text(json.dumps({"transformation_matrix": [1, 2]}))
    with pytest.raises(InputError, match="transformation_matrix"):
        read_trajectory(p)


@pytest.mark.parametrize("content, words", [
    ("{", "not valid JSON"),
    (json.dumps({"depth_T_rgb": {}}), "'base_T_depth'"),
    (json.dumps({"base_T_depth": {"rotation": {"x": 0, "y": 0, "z": 0, "w": 1}, "translation": {"x": 0, "y": 0}},
                 "depth_T_rgb": {}}), "'base_T_depth'"),
    (json.dumps({"base_T_depth": {"rotation": {"x": 0, "y": 0, "z": 0, "w": 0},
                                  "translation": {"x": 0, "y": 0, "z": 0}}}), "zero norm"),
    (json.dumps({"base_T_depth": {"rotation": {"x": 0, "y": 0, "z": 0, "w": 1},
                                  "translation": {"x": 0, "y": 0, "z": 0}},
                 "depth_T_rgb": {"rotation": {"x": 0, "y": 0, "z": 0, "w": 1},
                                 "translation": {"x": 0, "y": 0, "z": 0}}, "flipped": "yes"}), "'flipped'"),
])
def test_malformed_calibration_names_file_and_field(tmp_path, content, words):
    p = tmp_path / "azure_tf.json"
    p.write_text(content)
    with pytest.raises(InputError) as e:
        read_calibration(p)
    assert str(p) in str(e.value) and words in str(e.value)
