"""`artistream export`: the results JSON as URDF (read back with yourdfpy and Rerun) and as a scene graph."""

import json
import re
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from estimator.types import PRISMATIC, REVOLUTE, ArticulationResult, Failure, JointEstimate
from streamer.cli import main
from streamer.export import build, scene_graph_json, to_urdf, urdf_name

yourdfpy = pytest.importorskip("yourdfpy")

TILTED = np.array([0.01, 0.0, -1.0]) / np.linalg.norm([0.01, 0.0, -1.0])


def _rec(id, object_id, kind, axis, origin, theta_range, start, end, *, sigma=0.5, tracks=30, segment=None,
         map=0, evidence="tracks"):
    axis = list(map_float(axis))
    return {"id": id, "object_id": object_id, "segment": segment or [10 * id, 10 * id + 8], "type": kind,
            "axis": axis, "origin": list(map_float(origin)), "twist": [0.0] * 6, "theta_range": list(theta_range),
            "theta_start": start, "theta_end": end, "num_tracks": tracks, "axis_sigma_deg": sigma,
            "first_estimate_frame": 10 * id + 5, "status": "ok", "failure": None, "evidence": evidence, "map": map}


def map_float(v):
    return [float(x) for x in v]


def _failed(id, failure="too_few_tracks", status="failed: too few tracks (2 dynamic, need 4)"):
    return {"id": id, "object_id": -1, "segment": [10 * id, 10 * id + 8], "type": None, "axis": [None] * 3,
            "origin": [None] * 3, "twist": [None] * 6, "theta_range": [0.0, 0.0], "theta_start": 0.0,
            "theta_end": 0.0, "num_tracks": 2, "axis_sigma_deg": None, "first_estimate_frame": -1,
            "status": status, "failure": failure, "evidence": None, "map": 0}


@pytest.fixture
def results():
    """A door opened (0) and half closed again (3), a drawer (2), a failed segment (1), a door in another
    odometry map (4), a lid estimated from the hand alone (5)."""
    return {
        "sequence": "kitchen easy/0", "frames": 100, "poses": "kiss-icp",
        "articulations": [
            _rec(0, 0, REVOLUTE, [0, 0, 1], [1.0, 2.0, 0.0], [0.0, 1.2], 0.0, 1.2, sigma=0.5),
            _failed(1),
            _rec(2, 1, PRISMATIC, [0, -1, 0], [2.0, 3.0, 0.8], [-0.01, 0.29], -0.01, 0.28),
            # better supported than 0, its axis the other way (θ positive while closing)
            _rec(3, 0, REVOLUTE, TILTED, [1.01, 2.0, 0.5], [0.0, 0.8], 0.0, 0.8, sigma=0.3),
            _rec(4, 2, REVOLUTE, [1, 0, 0], [0.0, 0.0, 0.0], [0.0, 0.5], 0.0, 0.5, map=1),
            _rec(5, 3, REVOLUTE, [1, 0, 0], [0.5, 2.5, 0.9], [-0.02, 0.9], 0.05, 0.9, sigma=None, tracks=0,
                 evidence="hand"),
        ],
    }


# What the results above mean, worked out by hand: name → (type, axis, origin, lower, upper).
EXPECTED = {
    "object_0": (REVOLUTE, -TILTED, [1.01, 2.0, 0.5], 0.0, 1.2),  # axis, origin from 3; 0 opens, 3 closes to 0.4
    "object_1": (PRISMATIC, [0, -1, 0], [2.0, 3.0, 0.8], 0.0, 0.30),  # θ from its start, -0.01
    "object_3": (REVOLUTE, [1, 0, 0], [0.5, 2.5, 0.9], -0.07, 0.85),
}


def _load(tmp_path, text):
    path = tmp_path / "model.urdf"
    path.write_text(text)
    return path, yourdfpy.URDF.load(str(path), build_scene_graph=True, load_meshes=False)


def _comments(text):
    return re.findall(r"<!--(.*?)-->", text, re.S)


def test_urdf_round_trip(results, tmp_path):
    text = to_urdf(build(results))
    _, urdf = _load(tmp_path, text)
    assert urdf.validate(), urdf.errors
    assert urdf.robot.name == "kitchen_easy_0" and urdf.base_link == "world"
    assert {j.name for j in urdf.robot.joints} == set(EXPECTED)
    assert {link.name for link in urdf.robot.links} == {"world"} | {f"{n}_part" for n in EXPECTED}
    for j in urdf.robot.joints:
        kind, axis, origin, lower, upper = EXPECTED[j.name]
        assert (j.type, j.parent, j.child) == (kind, "world", f"{j.name}_part")
        np.testing.assert_allclose(j.axis, axis, atol=1e-6)
        np.testing.assert_allclose(j.origin[:3, 3], origin, atol=1e-6)
        np.testing.assert_allclose(j.origin[:3, :3], np.eye(3), atol=1e-12)  # rpy 0 0 0: world-aligned
        assert (j.limit.lower, j.limit.upper) == pytest.approx((lower, upper), abs=1e-6)
        assert (j.limit.effort, j.limit.velocity) == (0.0, 0.0)
        assert not urdf.link_map[j.child].visuals
    comments = _comments(text)
    failed = [c for c in comments if "segment 1 (frames 10-18)" in c]
    assert len(failed) == 1 and "too_few_tracks" in failed[0] and "2 dynamic, need 4" in failed[0]
    other_map = [c for c in comments if "segment 4 " in c]
    assert len(other_map) == 1 and "map 1" in other_map[0]
    assert any("kiss-icp" in c and "world" in c for c in comments)


def test_repeated_interactions_give_one_chained_joint(results):
    model = build(results)
    door = next(j for j in model.joints if j.name == "object_0")
    assert door.source == 3 and [i.segment for i in door.interactions] == [0, 3]
    # segment 3 starts where 0 ended (1.2) and closes 0.8 about an axis the other way
    assert door.interactions[0].position == pytest.approx((0.0, 1.2))
    assert door.interactions[1].position == pytest.approx((1.2, 0.4))
    assert door.position_at_end == pytest.approx(0.4)


def test_scene_graph_round_trip(results):
    model = build(results)
    text = scene_graph_json(model)
    graph = json.loads(text)
    assert "[0, -1, 0]" in text.replace(".0", "")  # vectors on one line
    assert (graph["sequence"], graph["poses"], graph["frame"], graph["map"]) == ("kitchen easy/0", "kiss-icp",
                                                                                 "world", 0)
    objects = {o["name"]: o for o in graph["objects"]}
    assert set(objects) == set(EXPECTED)
    for name, (kind, axis, origin, lower, upper) in EXPECTED.items():
        j = objects[name]["joint"]
        assert (j["type"], j["parent"], j["child"], j["unit"]) == (kind, "world", f"{name}_part",
                                                                   "rad" if kind == REVOLUTE else "m")
        np.testing.assert_allclose(j["axis"], axis, atol=1e-9)
        np.testing.assert_allclose(j["origin"], origin, atol=1e-9)
        assert (j["limits"]["lower"], j["limits"]["upper"]) == pytest.approx((lower, upper), abs=1e-9)
    door = objects["object_0"]
    assert [(i["segment"], i["frames"]) for i in door["interactions"]] == [(0, [0, 8]), (3, [30, 38])]
    assert door["interactions"][1]["position"] == pytest.approx([1.2, 0.4])
    assert door["position_at_end"] == pytest.approx(0.4)
    assert {o["segment"]: o["frames"] for o in graph["left_out"]} == {1: [10, 18], 4: [40, 48]}


def test_to_json_gives_theta_at_start_and_end():
    j = JointEstimate(REVOLUTE, np.array([0, 0, 1.0]), np.zeros(3), np.zeros(6), np.array([0.1, 0.5, 0.3]))
    rec = ArticulationResult(0, (4, 6), j).to_json()
    assert (rec["theta_start"], rec["theta_end"], rec["theta_range"]) == (0.1, 0.3, [0.1, 0.5])
    failed = ArticulationResult(1, (7, 9), None, "failed: no motion", Failure.NO_MOTION).to_json()
    assert (failed["theta_start"], failed["theta_end"], failed["theta_range"]) == (0.0, 0.0, [0.0, 0.0])


def test_older_results_without_theta_start_still_export(results, tmp_path):
    for rec in results["articulations"]:
        rec.pop("theta_start"), rec.pop("theta_end")
    model = build(results)
    door = next(j for j in model.joints if j.name == "object_0")
    assert door.note and door.position_at_end is None
    assert (door.lower, door.upper) == pytest.approx((-0.8, 1.2))  # each range from 0: 3's closing reaches -0.8
    _, urdf = _load(tmp_path, to_urdf(model))
    assert urdf.validate()


def test_no_estimated_joint_gives_the_world_link_only(tmp_path):
    text = to_urdf(build({"sequence": "s", "poses": "gt", "articulations": [_failed(0, "no_motion", "failed: x")]}))
    _, urdf = _load(tmp_path, text)
    assert urdf.validate() and [link.name for link in urdf.robot.links] == ["world"] and not urdf.robot.joints
    assert any("no estimated joint" in c for c in _comments(text))
    assert any("segment 0" in c and "no_motion" in c for c in _comments(text))


def test_rerun_loads_the_urdf(results, tmp_path):
    """Rerun's own URDF parser reads the joints back, and its file importer (what `rerun OUT.urdf` uses)
    logs each part's frame under `world`, read back from a saved recording."""
    rr = pytest.importorskip("rerun")
    from rerun.chunk import RrdReader

    path, _ = _load(tmp_path, to_urdf(build(results)))
    tree = rr.urdf.UrdfTree.from_file_path(path)
    assert tree.root_link().name == "world"
    joints = {j.name: j for j in tree.joints()}
    assert set(joints) == set(EXPECTED)
    for name, (kind, axis, origin, lower, upper) in EXPECTED.items():
        j = joints[name]
        assert (j.joint_type, j.parent_link, j.child_link) == (kind, "world", f"{name}_part")
        np.testing.assert_allclose(j.axis, axis, atol=1e-6)
        np.testing.assert_allclose(j.origin_xyz, origin, atol=1e-6)
        assert (j.limit_lower, j.limit_upper) == pytest.approx((lower, upper), abs=1e-6)

    rec = rr.RecordingStream("artistream_export_test")
    rrd = tmp_path / "model.rrd"
    rec.save(rrd)
    rr.log_file_from_path(path, recording=rec)
    rec.flush()
    rec.disconnect()
    frames = {}
    for chunk in RrdReader(rrd).stream():
        batch = chunk.to_record_batch()
        if "Transform3D:child_frame" in batch.schema.names:
            for child, parent, t in zip(*(batch.column(f"Transform3D:{c}").to_pylist()
                                          for c in ("child_frame", "parent_frame", "translation")), strict=True):
                frames[child[0]] = (parent[0], t[0])
    assert set(frames) == {f"{n}_part" for n in EXPECTED}
    for name, (*_, origin, _lo, _hi) in EXPECTED.items():
        parent, t = frames[f"{name}_part"]
        assert parent == "world"
        np.testing.assert_allclose(t, origin, atol=1e-5)  # float32 in the recording


# -- property: whatever the numbers and names, the URDF is valid and holds them -----------------------

finite = st.floats(-50, 50, allow_nan=False)
direction = st.tuples(finite, finite, finite).filter(lambda v: np.linalg.norm(v) > 1e-3)
odd_text = st.text(max_size=30)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(kind=st.sampled_from([REVOLUTE, PRISMATIC]), axis=direction, origin=st.tuples(finite, finite, finite),
       a=st.floats(-3, 3), b=st.floats(-3, 3), name=odd_text, poses=odd_text, status=odd_text)
def test_property_round_trip(tmp_path, kind, axis, origin, a, b, name, poses, status):
    lo, hi = min(a, b, 0.0), max(a, b, 0.0)
    results = {"sequence": name, "poses": poses, "articulations": [
        _rec(0, 7, kind, axis, origin, [lo, hi], 0.0, hi),
        _failed(1, "numerical", status),
    ]}
    text = to_urdf(build(results))
    ET.fromstring(text.encode())  # well-formed XML, comments included
    _, urdf = _load(tmp_path, text)
    assert urdf.validate(), urdf.errors
    assert re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", urdf.robot.name)
    (j,) = urdf.robot.joints
    unit = np.asarray(axis) / np.linalg.norm(axis)
    sign = 1.0 if hi >= -lo else -1.0  # the largest |position| positive
    assert j.type == kind
    np.testing.assert_allclose(j.axis, sign * unit, atol=1e-6)
    np.testing.assert_allclose(j.origin[:3, 3], origin, atol=1e-6)
    expected = (lo, hi) if sign > 0 else (-hi, -lo)
    assert (j.limit.lower, j.limit.upper) == pytest.approx(expected, abs=1e-6)


@given(st.text())
def test_urdf_name_is_always_valid(text):
    assert re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", urdf_name(text))


# -- the command ----------------------------------------------------------------------------------

def test_cli_on_a_generated_run(tmp_path, capsys):
    from streamer.synth import generate

    seq = generate(tmp_path / "door", scene="kitchen", preset="easy", seed=3, frames=120, size=(240, 180),
                   progress=False)
    results = tmp_path / "results.json"
    assert main(["--quiet", "run", str(seq), "--results", str(results)]) == 0
    capsys.readouterr()
    out_urdf, out_json = tmp_path / "out" / "door.urdf", tmp_path / "out" / "door.json"
    assert main(["export", str(results), "--urdf", str(out_urdf), "--json", str(out_json)]) == 0
    assert "object_0 (revolute)" in capsys.readouterr().err
    estimated = [a for a in json.loads(results.read_text())["articulations"] if a["type"]]
    urdf = yourdfpy.URDF.load(str(out_urdf), load_meshes=False)
    assert urdf.validate() and urdf.robot.name == "door"
    assert len(urdf.robot.joints) == len({a["object_id"] for a in estimated}) >= 1
    j, a = urdf.robot.joints[0], estimated[0]
    assert j.type == a["type"]
    np.testing.assert_allclose(abs(np.dot(j.axis, a["axis"])), 1.0, atol=1e-6)
    graph = json.loads(out_json.read_text())
    assert graph["sequence"] == "door" and graph["objects"][0]["joint"]["type"] == a["type"]
    assert not list(out_urdf.parent.glob(".door.*"))  # the temp files were renamed away


def test_cli_without_a_joint_still_writes(tmp_path, capsys):
    results = tmp_path / "r.json"
    results.write_text(json.dumps({"sequence": "s", "poses": "gt", "articulations": [_failed(0)]}))
    out = tmp_path / "m.urdf"
    assert main(["export", str(results), "--urdf", str(out)]) == 0
    assert "no estimated joint" in capsys.readouterr().err
    assert yourdfpy.URDF.load(str(out), load_meshes=False).validate()


def test_cli_bad_inputs_exit_2(tmp_path, capsys):
    out = tmp_path / "m.urdf"
    bad = tmp_path / "bad.json"
    bad.write_text('{"articulations": [')
    assert main(["export", str(bad), "--urdf", str(out)]) == 2
    assert str(bad) in capsys.readouterr().err
    other = tmp_path / "other.json"
    other.write_text('{"frames": 3}')
    assert main(["export", str(other), "--urdf", str(out)]) == 2
    assert "not a results file" in capsys.readouterr().err
    assert main(["export", str(other)]) == 2
    assert "--urdf" in capsys.readouterr().err
    # the output is checked before the input is read
    assert main(["export", str(tmp_path / "missing.json"), "--urdf", str(tmp_path)]) == 2
    assert "--urdf" in capsys.readouterr().err and not out.exists()


def test_the_runs_fused_object_gives_the_joint(results):
    """With the results' `objects` (the run's per-object fusion), the joint's axis and origin are the
    fused ones; the chaining follows the fused axis's direction. An entry of another type is ignored."""
    fused_axis = np.array([0.0, 0.02, 1.0]) / np.linalg.norm([0.0, 0.02, 1.0])
    results["objects"] = [
        {"object_id": 0, "type": REVOLUTE, "axis": fused_axis.tolist(), "origin": [1.005, 2.0, 0.3],
         "segments": [0, 3]},
        {"object_id": 1, "type": REVOLUTE, "axis": [1.0, 0, 0], "origin": [0.0, 0, 0], "segments": [2]},
    ]
    model = build(results)
    door = next(j for j in model.joints if j.name == "object_0")
    assert door.source is None
    np.testing.assert_allclose(door.axis, fused_axis, atol=1e-12)
    np.testing.assert_allclose(door.origin, [1.005, 2.0, 0.3], atol=1e-12)
    assert door.interactions[1].position == pytest.approx((1.2, 0.4))
    drawer = next(j for j in model.joints if j.name == "object_1")
    assert drawer.source == 2 and drawer.type == PRISMATIC
    assert "fused over its interactions" in to_urdf(model)
