"""`artistream odometry`: TUM output one line per frame, ATE/RPE printed against ground truth, the
output readable back as `--poses PATH`, exit status 2 on bad input."""

from __future__ import annotations

import numpy as np
import pytest

from streamer.cli import main
from streamer.formats import read_tum
from streamer.poses.file import TrajectoryFilePoses

N = 20


@pytest.fixture(scope="module")
def seq(tmp_path_factory):
    from streamer.synth import generate

    return generate(tmp_path_factory.mktemp("odocli") / "odocli", scene="office", preset="easy", seed=2,
                    frames=N, size=(320, 240), progress=False)


@pytest.mark.parametrize("method", ["kiss-icp", "open3d"])
def test_odometry_writes_tum_and_prints_ate(seq, tmp_path, capsys, method):
    from streamer.sources.arti4d import Arti4DSequence

    out = tmp_path / "traj.txt"
    assert main(["--quiet", "odometry", str(seq), "--method", method, "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "ATE" in printed and "% of the" in printed and "RPE per frame" in printed
    assert "ATE-rot" in printed and "after full-pose alignment" in printed
    lines = [ln for ln in out.read_text().splitlines() if not ln.startswith("#")]
    assert len(lines) == N and all(len(ln.split()) == 8 for ln in lines)
    source = Arti4DSequence(seq)
    traj = read_tum(out)
    np.testing.assert_allclose(traj.timestamps, source.timestamps, atol=1e-6)
    np.testing.assert_allclose(traj.T[0], source.gt.T_wc[0], atol=1e-5)  # anchored at ground truth
    # The written trajectory is a valid --poses PATH for the same sequence: every frame gets its line.
    p = TrajectoryFilePoses(out, source.timestamps)
    assert p.unknown == 0
    np.testing.assert_allclose(p(source[7]).T_wc, traj.T[7], atol=1e-9)


def test_odometry_frames_option_and_quiet(seq, tmp_path, capsys):
    out = tmp_path / "t.txt"
    assert main(["--quiet", "odometry", str(seq), "--out", str(out), "--start", "5", "--frames", "10"]) == 0
    captured = capsys.readouterr()
    assert "frame/s" not in captured.err and "it/s" not in captured.err  # no progress bar
    assert len(read_tum(out)) == 10


def test_odometry_bad_input_exits_2(seq, tmp_path, capsys):
    assert main(["odometry", str(tmp_path / "nope"), "--out", str(tmp_path / "t.txt")]) == 2
    assert "not found" in capsys.readouterr().err
    assert main(["odometry", str(seq), "odometry.voxel_size=-1", "--out", str(tmp_path / "t.txt")]) == 2
    assert "odometry.voxel_size" in capsys.readouterr().err
    assert main(["odometry", str(seq), "--out", str(tmp_path / "t.txt"), "--start", "999"]) == 2


def test_odometry_reports_each_map_on_its_own(seq, tmp_path, capsys, monkeypatch):
    """A provider that restarted after losing track: frames 0–9 in map 0, 10–19 in map 1 whose world
    is map 0's turned and shifted. Each map is aligned on its own (both exact here), the TUM file marks
    the maps, and `--poses` reads them back."""
    import streamer.poses
    from estimator.geometry import se3_exp
    from streamer.poses.base import PoseEstimate
    from streamer.sources.arti4d import Arti4DSequence

    source = Arti4DSequence(seq)
    W = se3_exp(np.r_[0.2, 0.4, 0.0, 0.5, 0.0, -0.3])

    class Restarted:
        name = "restarted"

        def __call__(self, frame, exclusion):
            T = source.gt.T_wc[frame.index]
            return PoseEstimate(T, map=0) if frame.index < 10 else PoseEstimate(W @ T, map=1)

    monkeypatch.setattr(streamer.poses, "make_pose_provider", lambda *a, **k: Restarted())
    out = tmp_path / "traj.txt"
    assert main(["--quiet", "odometry", str(seq), "--method", "open3d", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "2 maps" in printed and "map 0 10 frames, map 1 10 frames" in printed
    for m in (0, 1):
        line = next(ln for ln in printed.splitlines() if ln.startswith(f"map {m}: ATE "))
        assert float(line.split()[3]) < 0.01  # cm: each map exact in its own world
    p = TrajectoryFilePoses(out, source.timestamps)
    assert [p(source[i]).map for i in range(N)] == [0] * 10 + [1] * 10


def test_odometry_rejects_a_mask_recording_of_another_size(seq, tmp_path, capsys):
    from streamer.formats import MaskRecording

    rec = MaskRecording()
    rec.add(0, np.zeros((10, 12), bool))
    rec.save(tmp_path / "m.npz")
    assert main(["odometry", str(seq), "--exclude", str(tmp_path / "m.npz"), "--out", str(tmp_path / "t.txt")]) == 2
    assert "(10, 12)" in capsys.readouterr().err
