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
