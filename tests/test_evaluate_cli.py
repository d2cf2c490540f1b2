"""`artistream evaluate` end to end on a generated sequence: metrics.json against the sequence's own
ground truth, with ground-truth poses, with a trajectory file in two maps (each registered on its own),
and with Open3D odometry."""

from __future__ import annotations

import json

import numpy as np
import pytest

from streamer.cli import main


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    from streamer.synth import generate

    root = tmp_path_factory.mktemp("evaluate") / "kitchen"
    generate(root / "door", scene="kitchen", preset="easy", seed=3, frames=150, size=(320, 240), progress=False)
    return root.parent


def _metrics(root, out, *extra):
    assert main(["--quiet", "evaluate", str(root), "--out", str(out), *extra]) == 0
    return json.loads((out / "metrics.json").read_text())


def test_evaluate_scores_a_generated_sequence(root, tmp_path):
    m = _metrics(root, tmp_path / "gt")
    assert m["detection"]["recall"] == 1.0 and m["detection"]["precision"] == 1.0
    rev = m["overall"]["revolute"]
    assert rev["n"] == 1 and rev["type_accuracy"] == 1.0 and rev["theta_err_deg"] < 3.0
    record = json.loads((tmp_path / "gt" / "runs" / "kitchen" / "door.json").read_text())
    assert record["results"]["articulations"] and record["convergence"]
    for name in ("report.md", "sequences.csv", "plots/theta_err_cdf.png", "plots/scenes.png",
                 "plots/sequences/kitchen__door.png"):
        assert (tmp_path / "gt" / name).stat().st_size > 0, name


def test_evaluate_runs_sequences_in_worker_processes(root, tmp_path):
    """--workers > 1 ships the options to a process pool (the parsed namespace once held the command's
    module, which cannot be pickled); the metrics are the serial run's."""
    serial = _metrics(root, tmp_path / "serial")
    pooled = _metrics(root, tmp_path / "pooled", "--workers", "2")
    assert pooled["overall"] == serial["overall"] and pooled["detection"] == serial["detection"]


def test_evaluate_registers_each_map_of_a_trajectory_on_its_own(root, tmp_path):
    """Ground-truth poses written as a two-map trajectory whose map 1 (from frame 80, after the door's
    segment) is the world turned 34°: scored map by map, the door's error is the ground-truth run's
    (measured 0.42°); one alignment over both maps gives 15.6°."""
    from estimator.geometry import se3_exp
    from streamer.formats import write_tum
    from streamer.sources import open_source

    src = open_source(root / "kitchen" / "door")
    T, t = np.asarray(src.gt.T_wc), np.asarray(src.timestamps)
    maps = (np.arange(len(T)) >= 80).astype(int)
    W = se3_exp(np.r_[0.0, 0.0, 0.6, 0.3, -0.2, 0.1])
    write_tum(tmp_path / "traj.txt", t, np.where(maps[:, None, None] == 1, W @ T, T), maps)
    gt = _metrics(root, tmp_path / "gt")["overall"]["revolute"]["theta_err_deg"]
    m = _metrics(root, tmp_path / "file", "--poses", str(tmp_path / "traj.txt"))
    (art,) = json.loads((tmp_path / "file" / "runs" / "kitchen" / "door.json").read_text())["results"]["articulations"]
    assert art["map"] == 0 and art["segment"][1] < 80
    assert m["overall"]["revolute"]["theta_err_deg"] == pytest.approx(gt, abs=0.05)
    # The trajectory's ATE, each map aligned on its own: both are the ground truth up to the file's
    # rounding, where one alignment over both maps would be off by the 34° turn.
    odo = m["odometry"]["kitchen/door"]
    assert odo["no_pose"] == 0 and [(r["map"], r["frames"]) for r in odo["maps"]] == [(0, 80), (1, len(T) - 80)]
    assert all(r["ate_m"] < 1e-4 and r["ate_rot_deg"] < 0.01 for r in odo["maps"])
    from streamer.formats import read_tum
    back = read_tum(tmp_path / "file" / "runs" / "kitchen" / "door.tum").associate(t, 0.02)
    assert np.allclose(back[:80], T[:80], atol=1e-5)


@pytest.mark.slow
def test_evaluate_with_open3d_odometry(root, tmp_path):
    """Open3D's multi-threaded sums are not deterministic, and on a loaded machine they can cost the dense
    alignment its basin on this sequence: the evaluation runs in a process with one OpenMP thread, which
    gives the same poses every time."""
    import os
    import subprocess
    import sys

    out = tmp_path / "o3d"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "RERUN_ANALYTICS": "0"}
    subprocess.run([sys.executable, "-m", "streamer.cli", "--quiet", "evaluate", str(root), "--out", str(out),
                    "--poses", "open3d"], env=env, check=True)
    m = json.loads((out / "metrics.json").read_text())
    assert m["settings"]["poses"] == "open3d" and m["detection"]["recall"] == 1.0
    (odo,) = m["odometry"]["kitchen/door"]["maps"]
    assert odo["ate_percent"] < 2.0, odo
    rev = m["overall"]["revolute"]
    assert rev["type_accuracy"] == 1.0 and rev["theta_err_deg"] < 5.0


def test_evaluate_resumes_and_reports_a_broken_sequence(root, tmp_path, monkeypatch, capsys):
    """Finished sequences are kept (not run again) unless --force; a sequence that cannot be read is
    reported and the others are still scored; other settings in the same folder are refused."""
    import shutil

    import streamer.evaluation.task as task

    both = tmp_path / "root"
    shutil.copytree(root, both, symlinks=True)
    broken = both / "lab" / "broken"
    (broken / "rgb").mkdir(parents=True)
    (broken / "depth").mkdir()
    out = tmp_path / "out"
    assert main(["--quiet", "evaluate", str(both), "--out", str(out)]) == 1
    m = json.loads((out / "metrics.json").read_text())
    assert m["sequences"] == ["kitchen/door"] and list(m["broken"]) == ["lab/broken"]
    assert "lab/broken" in (out / "report.md").read_text()
    assert "could not be evaluated: lab/broken" in capsys.readouterr().out

    ran = []
    real = task.evaluate_sequence
    monkeypatch.setattr(task, "evaluate_sequence", lambda job: ran.append(job.key) or real(job))
    shutil.rmtree(broken)
    assert main(["--quiet", "evaluate", str(both), "--out", str(out)]) == 0
    assert ran == []  # kitchen/door was done
    assert json.loads((out / "metrics.json").read_text())["overall"] == m["overall"]
    assert main(["--quiet", "evaluate", str(both), "--out", str(out), "--force"]) == 0
    assert ran == ["kitchen/door"]
    assert main(["--quiet", "evaluate", str(both), "--out", str(out), "hands.window=12"]) == 2
    assert "other settings" in capsys.readouterr().err


def test_compare_prints_the_difference_of_two_folders(root, tmp_path, capsys):
    a = _metrics(root, tmp_path / "a")
    b = _metrics(root, tmp_path / "b", "queries.max_feat_points=10")  # fewer tracks: another estimate
    capsys.readouterr()
    assert main(["evaluate", "--compare", str(tmp_path / "a"), str(tmp_path / "b"), "--changed"]) == 0
    text = capsys.readouterr().out
    delta = b["overall"]["revolute"]["theta_err_deg"] - a["overall"]["revolute"]["theta_err_deg"]
    line = next(ln for ln in text.splitlines() if ln.startswith("overall.revolute.theta_err_deg "))
    assert float(line.split()[-1]) == pytest.approx(delta, rel=1e-3, abs=1e-4)
    assert "overall.revolute.n " not in text  # unchanged figures left out


def release_from(seq, root):
    """`seq` (generated, unflipped) rewritten as the Arti4D release ships it: ROOT/raw/SCENE/SEQUENCE with
    the images rotated by 180°, the calibration in ROOT/meta/calibration/ (no `flipped` key),
    ROOT/raw/metadata.yaml, and DROID-SLAM's cam_trajectory.csv (scalar-first quaternions, in its own map)
    with registration_matrix.json. The authors' loader takes M · T_droid · Rz(180°) as the camera pose."""
    import shutil

    import cv2
    from scipy.spatial.transform import Rotation

    from estimator.geometry import se3_exp
    from streamer.formats import read_camera_info
    from streamer.sources import open_source

    src = open_source(seq)
    out = root / "raw" / seq.parent.name / seq.name
    shutil.copytree(seq, out, ignore=shutil.ignore_patterns("labels", ".artistream-manifest", "azure_tf.json",
                                                            "metadata.yaml"))
    for sub in ("rgb", "depth", "hand_masks"):
        for png in (out / sub).glob("*.*g"):
            cv2.imwrite(str(png), cv2.imread(str(png), cv2.IMREAD_UNCHANGED)[::-1, ::-1])
    cam = read_camera_info(seq / "rgb" / "camera_info.txt")
    text = (seq / "rgb" / "camera_info.txt").read_text()
    K = cam.K.copy()
    K[0, 2], K[1, 2] = cam.width - 1 - K[0, 2], cam.height - 1 - K[1, 2]
    line = next(x for x in text.splitlines() if x.startswith("K:"))
    text = text.replace(line, "K: (" + ", ".join(repr(float(v)) for v in K.ravel()) + ")")
    for sub in ("rgb", "depth"):
        (out / sub / "camera_info.txt").write_text(text)
    calib = json.loads((seq / "azure_tf.json").read_text())
    del calib["flipped"]
    (root / "meta" / "calibration").mkdir(parents=True)
    (root / "meta" / "calibration" / "azure_tf.json").write_text(json.dumps(calib))
    shutil.copy(seq / "metadata.yaml", root / "raw" / "metadata.yaml")
    M = se3_exp(np.r_[0.1, -0.2, 0.7, 1.0, -0.5, 0.2])  # DROID-SLAM's map → the world
    rows = ["timestamp,x,y,z,qx,qy,qz,qw"]  # the header DROID-SLAM writes; the columns hold w, x, y, z
    for stamp, T_wc in zip(src._stamps, src.gt.T_wc, strict=True):
        T = np.linalg.inv(M) @ T_wc  # the unflipped camera: · Rz(180°) gives the flipped images' camera
        x, y, z, w = Rotation.from_matrix(T[:3, :3]).as_quat()
        rows.append(f"{stamp},{T[0, 3]},{T[1, 3]},{T[2, 3]},{w},{x},{y},{z}")
    (out / "cam_trajectory.csv").write_text("\n".join(rows) + "\n")
    (out / "registration_matrix.json").write_text(json.dumps({"transformation_matrix": M.ravel().tolist()}))
    return out


@pytest.mark.slow
@pytest.mark.parametrize("poses", ["gt", "droid"])
def test_evaluate_the_release_layout_from_its_root(root, tmp_path, poses):
    """Pointing at the release's root finds the sequence under raw/, its calibration in meta/, its object
    types in raw/metadata.yaml, and reads its flipped images; the DROID-SLAM poses are the ground truth
    written in DROID-SLAM's own map, so both score as the unflipped sequence does (< 3°)."""
    release = tmp_path / "arti4d"
    release_from(root / "kitchen" / "door", release)
    m = _metrics(release, tmp_path / poses, "--poses", poses)
    assert m["detection"]["recall"] == 1.0
    rev = m["overall"]["revolute"]
    assert rev["n"] == 1 and rev["type_accuracy"] == 1.0 and rev["theta_err_deg"] < 3.0
