"""`artistream run` end to end on a generated sequence: results schema, bad frames, Ctrl-C."""

import fcntl
import json
import os
import pty
import re
import select
import shutil
import signal
import struct
import subprocess
import sys
import termios
import time

import pytest

from streamer.cli import main

ENV = {**os.environ, "RERUN_ANALYTICS": "0", "PYTHONUNBUFFERED": "1"}


@pytest.fixture(scope="module")
def small_seq(tmp_path_factory):
    from streamer.synth import generate

    return generate(tmp_path_factory.mktemp("synth") / "small", scene="kitchen", preset="easy", seed=3,
                    frames=150, size=(320, 240), progress=False)


def test_results_schema(small_seq, tmp_path):
    out = tmp_path / "results.json"
    assert main(["--quiet", "run", str(small_seq), "--results", str(out)]) == 0
    r = json.loads(out.read_text())
    assert set(r) >= {"sequence", "frames", "skipped_frames", "dropped_frames", "poses", "articulations", "timing"}
    assert r["sequence"] == "small" and r["frames"] == 150 and r["skipped_frames"] == 0 and r["poses"] == "gt"
    assert r["timing"]["fps"] > 0 and {"frame", "pose", "backend"} <= set(r["timing"]["per_stage_ms"])
    assert r["articulations"], "the generated interaction was not detected"
    members = {sid: o["object_id"] for o in r["objects"] for sid in o["segments"]}
    assert {a["id"]: a["object_id"] for a in r["articulations"] if a["object_id"] >= 0} == members
    for a in r["articulations"]:
        assert set(a) >= {"id", "object_id", "segment", "type", "axis", "origin", "twist", "theta_range",
                          "num_tracks", "axis_sigma_deg", "first_estimate_frame", "status", "map"}
        assert a["status"] == "ok" or a["status"].startswith("failed: ")
        assert len(a["segment"]) == 2 and a["segment"][0] <= a["segment"][1]
    assert not list(tmp_path.glob(".results.json.*"))  # the temp file was renamed away


def test_corrupt_frame_is_skipped_or_fatal_with_strict(small_seq, tmp_path, capsys):
    seq = tmp_path / "small"
    shutil.copytree(small_seq, seq)
    sorted((seq / "rgb").glob("*.jpg"))[40].write_bytes(b"\xff\xd8 truncated")
    out = tmp_path / "r.json"
    assert main(["--quiet", "run", str(seq), "--results", str(out), "--frames", "60"]) == 0
    r = json.loads(out.read_text())
    assert (r["frames"], r["skipped_frames"]) == (59, 1)
    assert main(["--quiet", "run", str(seq), "--strict", "--frames", "60"]) == 2
    assert "cannot decode image" in capsys.readouterr().err


def test_bad_inputs_exit_2(tmp_path, small_seq, capsys):
    assert main(["run", str(tmp_path / "nothing")]) == 2
    assert "sequence directory not found" in capsys.readouterr().err
    assert main(["run", str(small_seq), "--playback", "slowmo"]) == 2
    assert "--playback" in capsys.readouterr().err
    seq = tmp_path / "small"
    shutil.copytree(small_seq, seq)
    (seq / "azure_tf.json").write_text('{"base_T_depth": 1}')
    assert main(["run", str(seq)]) == 2
    assert "azure_tf.json: 'base_T_depth'" in capsys.readouterr().err
    no_masks = tmp_path / "no_masks"
    shutil.copytree(small_seq, no_masks)
    shutil.rmtree(no_masks / "hand_masks")
    assert main(["run", str(no_masks), "--hands", "oracle"]) == 2
    assert "--hands oracle needs ground-truth hand masks" in capsys.readouterr().err


@pytest.mark.slow
def test_ctrl_c_writes_finished_segments_and_closes_the_recording(small_seq, tmp_path):
    out, rrd = tmp_path / "r.json", tmp_path / "rec.rrd"
    # A shell without job control starts background jobs with SIGINT ignored, and the child would inherit
    # that (a CI run started with `.ci/run &` failed so): the child gets the default disposition back.
    # stderr is a terminal (a pty): the progress bar shows only on one, and it tells how far the run is.
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 120, 0, 0))  # a new pty is 0 columns wide
    proc = subprocess.Popen([sys.executable, "-m", "streamer.cli", "run", str(small_seq), "--playback", "realtime",
                             "--results", str(out), "--rerun", f"save:{rrd}"], env=ENV,
                            stdout=subprocess.PIPE, stderr=slave, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    os.close(slave)

    def read_some() -> str:
        if not select.select([master], [], [], 1.0)[0]:
            return ""
        try:
            return os.read(master, 256).decode(errors="replace")
        except OSError:  # the child closed its end
            return "\0"

    # Interrupt once the progress bar reports frame 100 (past the first interaction): independent of how
    # long the start takes.
    err, deadline = "", time.monotonic() + 60
    while time.monotonic() < deadline and proc.poll() is None:
        err += read_some()
        if max((int(n) for n in re.findall(r"(\d+)/150", err)), default=0) >= 100:
            proc.send_signal(signal.SIGINT)
            break
    proc.communicate(timeout=60)
    while (chunk := read_some()) not in ("", "\0"):
        err += chunk
    os.close(master)
    assert proc.returncode == 130, err
    r = json.loads(out.read_text())
    assert r["interrupted"] is True and 0 < r["frames"] < 150
    rerun = shutil.which("rerun") or os.path.join(os.path.dirname(sys.executable), "rerun")
    verify = subprocess.run([rerun, "rrd", "verify", str(rrd)], capture_output=True, text=True, env=ENV)
    assert verify.returncode == 0, verify.stderr


def test_a_segment_stays_in_the_map_it_started_in(small_seq, tmp_path):
    """Poses of a restarted odometry come in maps whose worlds are not registered to each other (here map
    1's world is map 0's turned 34° and shifted). A segment lifted through both would mix two worlds: it
    keeps the map of its first posed frame, frames of another map are not used, and the result says its
    map. Measured: the door's axis 0.0° from map 1's truth when the switch comes before the segment,
    4.4° from the ground-truth run's when it comes halfway through (half of the swing is left)."""
    import numpy as np

    from estimator.geometry import se3_exp
    from streamer.formats import write_tum
    from streamer.sources import open_source

    src = open_source(small_seq)
    T, t = np.asarray(src.gt.T_wc), np.asarray(src.timestamps)
    W = se3_exp(np.r_[0.0, 0.0, 0.6, 0.3, -0.2, 0.1])
    assert main(["--quiet", "run", str(small_seq), "--results", str(tmp_path / "gt.json")]) == 0
    (gt,) = json.loads((tmp_path / "gt.json").read_text())["articulations"]
    assert gt["map"] == 0 and gt["segment"][0] < 40 < 60 < gt["segment"][1]
    for switch, expect_map, axis in ((10, 1, W[:3, :3] @ gt["axis"]), (50, 0, np.asarray(gt["axis"]))):
        maps = (np.arange(len(T)) >= switch).astype(int)
        write_tum(tmp_path / "t.txt", t, np.where(maps[:, None, None] == 1, W @ T, T), maps)
        out = tmp_path / f"r{switch}.json"
        assert main(["--quiet", "run", str(small_seq), "--poses", str(tmp_path / "t.txt"), "--results", str(out)]) == 0
        (a,) = json.loads(out.read_text())["articulations"]
        assert a["status"] == "ok" and a["map"] == expect_map and a["type"] == gt["type"]
        assert np.degrees(np.arccos(min(1.0, abs(np.dot(a["axis"], axis))))) < 8.0


def test_recorded_exclusion_replays_the_odometry_inputs_of_a_run(small_seq, tmp_path, capsys, monkeypatch):
    """`run --record-exclusion` saves what its odometry was told to ignore (the hand, the hull of the
    open segment's tracks); `odometry --exclude PATH.npz` gives the odometry exactly those masks again,
    frame by frame. A spy provider (ground-truth poses, so both runs are deterministic) records what it
    is given in each."""
    import numpy as np

    import streamer.poses
    from streamer.formats import read_masks
    from streamer.poses.base import PoseEstimate, untrusted
    from streamer.sources import open_source

    source = open_source(small_seq)
    spies = []

    class Spy:
        name = "spy"

        def __init__(self):
            self.seen, self.cores = {}, {}
            spies.append(self)

        def __call__(self, frame, exclusion):
            used = untrusted(frame, exclusion.mask)  # what a provider works with
            self.seen[frame.index] = None if used is None else used.copy()
            self.cores[frame.index] = exclusion.core
            return PoseEstimate(source.gt.T_wc[frame.index])

    monkeypatch.setattr(streamer.poses, "make_pose_provider", lambda *a, **k: Spy())
    masks = tmp_path / "exclude.npz"
    assert main(["--quiet", "run", str(small_seq), "--poses", "spy", "--record-exclusion", str(masks)]) == 0
    recorded = read_masks(masks)
    assert len(recorded) > 50 and max(m.mean() for m in recorded.values()) > 0.05  # a part was excluded
    out = tmp_path / "replay.txt"
    assert main(["--quiet", "odometry", str(small_seq), "--method", "open3d", "--exclude", str(masks),
                 "--out", str(out)]) == 0
    run, replay = spies
    assert set(run.seen) == set(replay.seen) == set(range(len(source)))
    for i, m in run.seen.items():
        r = replay.seen[i]
        assert (m is None and (r is None or not r.any())) or np.array_equal(m, r), i
        c, rc = run.cores[i], replay.cores[i]  # the cores replay too (None where empty)
        assert (c is None or not c.any()) and rc is None or np.array_equal(c, rc), i
        assert c is None or not (c & ~m).any(), i  # the core lies inside the mask
    assert main(["odometry", str(small_seq), "--exclude", str(tmp_path / "nope.npz"), "--out", str(out)]) == 2
    assert "no such file" in capsys.readouterr().err


def test_the_exclusion_masks_are_computed_only_for_a_provider_that_reads_them(small_seq, monkeypatch):
    """Every provider is called alike; the masks (a few ms a frame) are computed once a frame for
    odometry, which reads them, and never for ground truth, which does not."""
    import streamer.poses
    from estimator.pipeline import ArtiStream
    from streamer.poses.base import PoseEstimate
    from streamer.sources import open_source

    calls = []
    masks = ArtiStream.exclusion_masks
    monkeypatch.setattr(ArtiStream, "exclusion_masks", lambda self, grow=False: calls.append(1) or masks(self, grow))
    assert main(["--quiet", "run", str(small_seq), "--frames", "12"]) == 0
    assert calls == []
    source = open_source(small_seq)

    class Reads:
        name = "reads"

        def __call__(self, frame, exclusion):
            exclusion.mask, exclusion.core  # noqa: B018
            return PoseEstimate(source.gt.T_wc[frame.index])

    monkeypatch.setattr(streamer.poses, "make_pose_provider", lambda *a, **k: Reads())
    assert main(["--quiet", "run", str(small_seq), "--frames", "12"]) == 0
    assert len(calls) == 12


@pytest.mark.slow
def test_bench_quick_writes_every_figure(tmp_path, capsys):
    """`artistream bench --quick` on a short generated sequence: each benchmark figure is measured (the
    memory run, skipped, is null), the front-end's among them, and a config overlay reaches it."""
    out = tmp_path / "bench.json"
    assert main(["--quiet", "bench", "--quick", "--frames", "150", "--data", str(tmp_path / "data"),
                 "--out", str(out), "tracking.lk_anchor_radius=10"]) == 0
    fig = json.loads(out.read_text())
    assert fig["frames"] == 150 and fig["decode"]["fps"] > 0 and fig["config"]["tracking"]["lk_anchor_radius"] == 10
    assert set(fig["realtime_factor"]) == {"gt", "gt_rerun", "file", "kiss_icp", "open3d"}
    assert all(v > 0 for v in fig["realtime_factor"].values())
    assert set(fig["pose_stage_ms"]) == {"gt", "file", "kiss_icp", "open3d"}
    assert all(0 < p["median"] <= p["p95"] for p in fig["pose_stage_ms"].values())
    fe = fig["frontend"]
    assert fe["frames"] == 150 and fe["frames_in_segments"] > 0 and fe["tracks_median"] > 0 and fe["repeats"] > 1
    assert 0 < fe["per_stage_ms"]["frontend"]["median"] < fe["per_stage_ms"]["frontend"]["p95"] * 1.0001
    assert fig["peak_rss_mb"] is None and fig["backend"]
    assert "front-end per frame in interactions, 300 tracks: median" in capsys.readouterr().out


def test_the_sequences_scene_mesh_is_in_the_recording(small_seq, tmp_path):
    """A generated sequence has compressed_mesh.ply; the recording of its run holds it once, static."""
    import numpy as np
    import open3d as o3d
    from rerun.chunk import RrdReader

    from streamer.sinks import blueprint as bp

    rrd = tmp_path / "run.rrd"
    assert main(["--quiet", "run", str(small_seq), "--frames", "20", "--rerun", f"save:{rrd}"]) == 0
    chunks = [c for c in RrdReader(rrd).stream() if c.entity_path.lstrip("/") == bp.SCENE]
    assert len(chunks) == 1 and chunks[0].num_rows == 1
    batch = chunks[0].to_record_batch()
    assert "frame" not in batch.schema.names  # static
    vertices = np.array(batch.column("Mesh3D:vertex_positions").to_pylist()[0])
    mesh = o3d.io.read_triangle_mesh(str(small_seq / "compressed_mesh.ply"))
    assert vertices == pytest.approx(np.asarray(mesh.vertices), abs=1e-6)
