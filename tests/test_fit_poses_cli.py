"""`artistream fit-poses`: formats, JSON output, bad input → exit 2 naming file and line."""

import json
from pathlib import Path

import numpy as np
import pytest

from estimator.graph import motion
from estimator.types import PRISMATIC, REVOLUTE
from streamer.cli import main
from streamer.formats import xyz_quat_from_pose

DOOR = Path(__file__).resolve().parents[2] / "shared" / "data" / "sturm-articulation" / "door.txt"
FIELDS = {"type", "axis", "origin", "twist", "theta_range", "thetas", "axis_sigma_deg"}


def _trajectory(kind):
    th = np.linspace(0, 0.9 if kind == REVOLUTE else 0.3, 25)
    B = np.eye(4)
    B[:3, 3] = [0.5, 0.2, 1.5]
    return motion(kind, np.array([0.0, 1.0, 0.0]), np.array([0.2, 0.0, 1.4]), th) @ B


def _write(path, T, tum=False, extra=""):
    lines = ["# a comment"]
    for i, pose in enumerate(T):
        xyz, q = xyz_quat_from_pose(pose)
        vals = ([0.1 * i] if tum else []) + list(xyz) + list(q) + ([] if tum else [0.5, 0.6])
        lines.append(" ".join(f"{v:.9f}" for v in vals))
    path.write_text("\n".join(lines) + "\n" + extra)


def _run(capsys, *argv):
    rc = main(["fit-poses", *map(str, argv)])
    out = capsys.readouterr()
    return rc, out.out, out.err


@pytest.mark.parametrize("kind", [REVOLUTE, PRISMATIC])
def test_sturm_file(tmp_path, capsys, kind):
    p = tmp_path / "traj.txt"
    _write(p, _trajectory(kind))
    rc, out, _ = _run(capsys, p)
    assert rc == 0
    j = json.loads(out)
    assert FIELDS <= set(j)
    assert j["type"] == kind
    assert abs(abs(j["axis"][1]) - 1.0) < 1e-6
    if kind == REVOLUTE:
        np.testing.assert_allclose([j["origin"][0], j["origin"][2]], [0.2, 1.4], atol=1e-6)
    assert len(j["thetas"]) == 25 and len(j["twist"]) == 6


def test_tum_file(tmp_path, capsys):
    p = tmp_path / "traj.tum"
    _write(p, _trajectory(REVOLUTE), tum=True)
    rc, out, _ = _run(capsys, p, "--format", "tum")
    assert rc == 0 and json.loads(out)["type"] == REVOLUTE


def test_config_override_accepted(tmp_path, capsys):
    p = tmp_path / "traj.txt"
    _write(p, _trajectory(PRISMATIC))
    rc, out, _ = _run(capsys, p, "graph.huber_k=2.0")
    assert rc == 0 and json.loads(out)["type"] == PRISMATIC


@pytest.mark.parametrize(
    "extra, message",
    [("1 2 3 0 0 0\n", ":27: expected 7 or 9 values"), ("1 2 x 0 0 0 1\n", ":27: expected numbers")],
)
def test_bad_line_names_file_and_line(tmp_path, capsys, extra, message):
    p = tmp_path / "bad.txt"
    _write(p, _trajectory(REVOLUTE), extra=extra)
    rc, out, err = _run(capsys, p)
    assert rc == 2 and out == ""
    assert str(p) in err and message in err


def test_missing_file_and_too_few_poses(tmp_path, capsys):
    rc, _, err = _run(capsys, tmp_path / "nope.txt")
    assert rc == 2 and "nope.txt" in err
    p = tmp_path / "short.txt"
    _write(p, _trajectory(REVOLUTE)[:2])
    rc, _, err = _run(capsys, p)
    assert rc == 2 and "at least 3 poses" in err


@pytest.mark.skipif(not DOOR.exists(), reason="shared Sturm door data not present")
def test_real_door(capsys):
    rc, out, _ = _run(capsys, DOOR)
    assert rc == 0
    j = json.loads(out)
    assert j["type"] == REVOLUTE and j["num_poses"] == 413
