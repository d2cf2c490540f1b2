"""Every text parser, fed arbitrary bytes, random lines of fields and mutations of a valid file: it
returns a result or raises InputError (ConfigError for configuration), never another exception."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
import yaml
from conftest import camera_info_text, write_arti4d, write_tum
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from streamer.commands.fit_poses import read_sturm
from streamer.config import ConfigError, all_keys, load_config
from streamer.errors import InputError
from streamer.formats import read_calibration, read_camera_info, read_registration
from streamer.poses.file import TrajectoryFilePoses
from streamer.sources.arti4d import Arti4DSequence
from streamer.sources.tum import TumSequence

FUZZ = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])

# Tokens that parsers trip over: non-finite and huge numbers, separators, YAML/JSON syntax, odd characters.
TRICKY = ["", "0", "-0", "1", "-1", "1e400", "-1e400", "1e-320", "nan", "NaN", "inf", "-inf", "9" * 25,
          "9" * 5000, "0x10", "1_000", "1.5", "abc", ",", ",,", ";", ":", ": ", "#", "# map 1", "# map " + "9" * 30,
          " ", "\t", "\n", "\r\n", "\r", "\x0b", "\x1c", "\u2028", '"', "'", "[", "]", "{", "}", "(", ")", "- ",
          "&a", "*a", "&a [*a]", "&x {b: *x}", "!!int x", "!!float", "2001-13-01", "null", "true", "~", "é", "\x00",
          "\ufeff", "\x85", "VERIFIED", "REJECTED", "door_1", "revolute", "prismatic", "timestamp", "CUE_START",
          "OBJECT"]
fields = st.one_of(st.sampled_from(TRICKY), st.floats().map(repr), st.integers().map(str), st.text(max_size=6))
separators = st.sampled_from([" ", ",", "\t", ", ", ": ", ""])


@st.composite
def lines_of_fields(draw, header: str = "") -> str:
    sep = draw(separators)
    rows = draw(st.lists(st.lists(fields, max_size=10).map(sep.join), max_size=12))
    return "\n".join([header, *rows] if header and draw(st.booleans()) else rows)


@st.composite
def mutated(draw, valid: str) -> str:
    """`valid` with a few tokens replaced, lines dropped or repeated, and perhaps cut short."""
    parts = re.split(r"([\s,:;()\[\]{}\"]+)", valid)
    for _ in range(draw(st.integers(1, 6))):
        parts[draw(st.integers(0, len(parts) - 1))] = draw(fields)
    lines = "".join(parts).split("\n")
    if draw(st.booleans()):
        i = draw(st.integers(0, len(lines) - 1))
        lines[i:i + 1] = draw(st.sampled_from([[], [lines[i]] * 2, [lines[i][: len(lines[i]) // 2]]]))
    text = "\n".join(lines)
    return text[: draw(st.integers(0, len(text)))] if draw(st.integers(0, 4)) == 0 else text


json_values = st.recursive(
    st.one_of(st.none(), st.booleans(), st.floats(), st.integers(), st.text(max_size=5), st.sampled_from(TRICKY)),
    lambda inner: st.one_of(st.lists(inner, max_size=5),
                            st.dictionaries(st.one_of(st.sampled_from(["position", "axis", "type", "rotation",
                                                                       "translation", "x", "y", "z", "w"]),
                                                      st.text(max_size=4)), inner, max_size=5)),
    max_leaves=20)


def contents(valid: str, header: str = "", structured=None) -> st.SearchStrategy[bytes]:
    """Arbitrary bytes, lines of random fields, mutations of `valid` and (optionally) `structured`."""
    options = [st.binary(max_size=400), lines_of_fields(header), mutated(valid), mutated(valid), mutated(valid)]
    if structured is not None:
        options.append(structured)
    return st.one_of(*options).map(lambda x: x if isinstance(x, bytes) else x.encode("utf-8", "surrogatepass"))


def _rows(n: int, row) -> str:
    return "\n".join(row(i) for i in range(n))


def _assert_finite_poses(poses: TrajectoryFilePoses) -> None:
    known = np.isfinite(poses.T_wc).all(axis=(1, 2))
    assert known.any() and np.allclose(poses.T_wc[known][:, 3], [0, 0, 0, 1])


# --- trajectories ----------------------------------------------------------------------------------

TIMES = np.arange(20) / 10.0
TUM = "# timestamp tx ty tz qx qy qz qw\n" + _rows(20, lambda i: f"{i / 10:.4f} {i * 0.1} 0.2 1.0 0 0 0.6 0.8")
ODOM = "timestamp,x,y,z,qx,qy,qz,qw\n" + _rows(20, lambda i: f"{int(i * 1e8)},{i * 0.1},0.2,1.0,0,0,0.6,0.8")


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz")


@FUZZ
@given(data=contents(TUM))
def test_tum_trajectory(folder, data):
    (folder / "traj.txt").write_bytes(data)
    try:
        _assert_finite_poses(TrajectoryFilePoses(folder / "traj.txt", TIMES))
    except InputError:
        pass


@FUZZ
@given(data=contents(ODOM, header="timestamp,x,y,z,qx,qy,qz,qw"))
def test_arti4d_odometry_csv(folder, data):
    (folder / "odom.csv").write_bytes(data)
    try:
        _assert_finite_poses(TrajectoryFilePoses(folder / "odom.csv", TIMES, base_T_cam=np.eye(4)))
    except InputError:
        pass


REGISTRATION = json.dumps({"transformation_matrix": np.eye(4).tolist()})


@FUZZ
@given(data=contents(ODOM, header="timestamp,x,y,z,qx,qy,qz,qw"),
       registration=st.one_of(st.none(), contents(REGISTRATION, structured=json_values.map(json.dumps))))
def test_droid_slam_csv_and_its_registration(folder, data, registration):
    (folder / "droid").mkdir(exist_ok=True)
    (folder / "droid" / "cam_trajectory.csv").write_bytes(data)
    reg = folder / "droid" / "registration_matrix.json"
    reg.write_bytes(registration) if registration is not None else reg.unlink(missing_ok=True)
    try:
        _assert_finite_poses(TrajectoryFilePoses(folder / "droid" / "cam_trajectory.csv", TIMES))
    except InputError:
        pass


@FUZZ
@given(data=contents(REGISTRATION, structured=json_values.map(json.dumps)))
def test_registration_matrix(folder, data):
    (folder / "registration_matrix.json").write_bytes(data)
    try:
        M = read_registration(folder / "registration_matrix.json")
        assert M.shape == (4, 4) and np.isfinite(M).all()
    except InputError:
        pass


STURM = _rows(12, lambda i: f"{i * 0.1} 0.2 1.0 0 0 {np.sin(i / 10):.6f} {np.cos(i / 10):.6f}")


@FUZZ
@given(data=contents(STURM))
def test_sturm_log(folder, data):
    (folder / "door.txt").write_bytes(data)
    try:
        T = read_sturm(folder / "door.txt")
        assert T.shape[1:] == (4, 4) and np.isfinite(T).all()
    except InputError:
        pass


# --- calibration -----------------------------------------------------------------------------------

@FUZZ
@given(data=contents(camera_info_text()))
def test_camera_info(folder, data):
    (folder / "camera_info.txt").write_bytes(data)
    try:
        info = read_camera_info(folder / "camera_info.txt")
        assert info.width > 0 and info.height > 0 and np.isfinite(info.K).all() and info.K[0, 0] > 0
    except InputError:
        pass


CALIBRATION = json.dumps({k: {"rotation": {"x": 0, "y": 0, "z": 0.6, "w": 0.8}, "translation": {"x": 1, "y": 2, "z": 3}}
                          for k in ("base_T_depth", "depth_T_rgb")} | {"flipped": True}, indent=1)


@FUZZ
@given(data=contents(CALIBRATION, structured=json_values.map(json.dumps)))
def test_calibration(folder, data):
    (folder / "azure_tf.json").write_bytes(data)
    try:
        calib = read_calibration(folder / "azure_tf.json")
        assert np.isfinite(calib.base_T_cam).all()
    except InputError:
        pass


# --- ground truth of an Arti4D sequence --------------------------------------------------------------

@pytest.fixture(scope="module")
def arti4d(tmp_path_factory):
    return write_arti4d(tmp_path_factory.mktemp("release"), n=8)


def _sequence_with(seq, path, data):
    """Arti4DSequence with `path` holding `data`; the valid file is put back afterwards."""
    valid = path.read_bytes()
    path.write_bytes(data)
    try:
        return Arti4DSequence(seq)
    except InputError:
        return None
    finally:
        path.write_bytes(valid)


@FUZZ
@given(data=contents("CUE_START,CUE_END,VERIFICATION,OBJECT\n1,5,VERIFIED,door_1\n6,7,REJECTED,drawer_1\n"
                     "2,3,VERIFIED,drawer_1\n", header="CUE_START,CUE_END,VERIFICATION,OBJECT"))
def test_matched_cues(arti4d, data):
    seq = _sequence_with(arti4d, arti4d / "matched_cues.csv", data)
    if seq is not None:
        assert all(0 <= s.start <= s.end < len(seq) for s in seq.gt.segments)
        assert all(s.object is None or s.object in seq.gt.axes for s in seq.gt.segments)


AXES = json.dumps({"door_1": {"position": [0.5, 2.0, 0.0], "axis": [0, 0, 2.0], "type": "revolute"},
                   "drawer_1": {"position": [0.0, 2.0, 0.5], "axis": [0, -1, 0]}}, indent=1)


@FUZZ
@given(data=contents(AXES, structured=json_values.map(json.dumps)))
def test_axes_json(arti4d, data):
    seq = _sequence_with(arti4d, arti4d / "seq_a.json", data)
    if seq is not None:
        for axis in seq.gt.axes.values():
            assert np.isfinite(axis.position).all() and np.linalg.norm(axis.axis) == pytest.approx(1.0)
            assert axis.type is None or isinstance(axis.type, str)


METADATA = ("SCENE:\n  seq_a:\n    door_1: {type: revolute, difficulty: easy}\n"
            "    drawer_1: {joint_type: PRISMATIC, difficulty: HARD}\n")


@FUZZ
@given(data=contents(METADATA, structured=json_values.map(yaml.safe_dump)))
def test_metadata_yaml(arti4d, data):
    _sequence_with(arti4d, arti4d.parents[1] / "metadata.yaml", data)


@pytest.fixture(scope="module")
def tum(tmp_path_factory):
    return write_tum(tmp_path_factory.mktemp("tum"), n=3)


TUM_RGB = "# rgb\n" + _rows(3, lambda i: f"{1305031102.0 + i / 30:.6f} rgb/{1305031102.0 + i / 30:.6f}.png")


@FUZZ
@given(data=contents(TUM_RGB), name=st.sampled_from(["rgb.txt", "depth.txt"]))
def test_tum_image_lists(tum, data, name):
    valid = (tum / name).read_bytes()
    (tum / name).write_bytes(data)
    try:
        assert len(TumSequence(tum)) >= 1
    except InputError:
        pass
    finally:
        (tum / name).write_bytes(valid)


# --- configuration ---------------------------------------------------------------------------------

KEYS = all_keys()


@pytest.fixture(scope="module")
def empty_defaults(tmp_path_factory):
    """configs/default.yaml only repeats the schema's defaults: skipping it makes a load_config 1 ms, not 25."""
    import streamer.config

    empty = tmp_path_factory.mktemp("configs") / "default.yaml"
    empty.write_text("{}\n")
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(streamer.config, "DEFAULT_CONFIG", empty)
        yield
OVERLAY = "hands:\n  window: 8\n  detector: skin\ntracking:\n  step: 4\ndepth:\n  max: 2.5\n"
config_trees = st.dictionaries(
    st.one_of(st.sampled_from(sorted({k.split(".")[0] for k in KEYS})), st.text(max_size=4)),
    st.one_of(st.dictionaries(st.one_of(st.sampled_from(sorted({k.split(".")[1] for k in KEYS})), st.text(max_size=4)),
                              json_values, max_size=4), json_values), max_size=4)


@FUZZ
@given(data=contents(OVERLAY, structured=config_trees.map(yaml.safe_dump)))
def test_config_overlay(folder, empty_defaults, data):
    (folder / "overlay.yaml").write_bytes(data)
    try:
        load_config([folder / "overlay.yaml"])
    except ConfigError:
        pass


overrides = st.one_of(
    st.tuples(st.one_of(st.sampled_from(KEYS), st.text(max_size=8)), st.one_of(fields, st.text(max_size=12)))
    .map("=".join),
    st.text(max_size=20), st.sampled_from(TRICKY))


@FUZZ
@given(items=st.lists(overrides, min_size=1, max_size=4))
def test_config_overrides(empty_defaults, items):
    try:
        load_config([], items)
    except ConfigError:
        pass
