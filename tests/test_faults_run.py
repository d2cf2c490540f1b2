"""How `run`, `synth` and their outputs behave when something goes wrong: a command overwrites only what
it wrote, outputs that cannot be written and viewers that are not there are found before the first
frame, a served viewer does not outlive the run, and SIGTERM ends a run like Ctrl-C."""

from __future__ import annotations

import json
import os
import select
import shutil
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from streamer.cli import main
from streamer.errors import FrameError, InputError
from streamer.outputs import MANIFEST

ENV = {**os.environ, "RERUN_ANALYTICS": "0", "PYTHONUNBUFFERED": "1"}
CLI = [sys.executable, "-m", "streamer.cli"]
TINY = ["--quiet", "synth", "--size", "64x48"]


@pytest.fixture(scope="module")
def seq(tmp_path_factory) -> Path:
    """120 frames (8 s at 15 fps) at 96x72: a second of fast playback."""
    from streamer.synth import generate

    return generate(tmp_path_factory.mktemp("faults") / "faults", frames=120, size=(96, 72), seed=2, progress=False)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _listening(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.5):
            return True
    except OSError:
        return False


def _processes_with(arg: str) -> list[int]:
    """Processes whose command line holds `arg` as a whole argument."""
    found = []
    for d in Path("/proc").iterdir():
        try:
            if d.name.isdigit() and arg.encode() in (d / "cmdline").read_bytes().split(b"\0"):
                found.append(int(d.name))
        except OSError:
            pass
    return found


def _read_until(proc: subprocess.Popen, text: str, timeout: float) -> str:
    """The child's stderr up to the first line holding `text` (or all of it when it ends first)."""
    seen, deadline = "", time.monotonic() + timeout
    while text not in seen and time.monotonic() < deadline:
        if select.select([proc.stderr], [], [], 0.2)[0]:
            chunk = os.read(proc.stderr.fileno(), 4096).decode(errors="replace")
            if not chunk:
                break
            seen += chunk
    return seen


def _manifest(out: Path) -> list[str]:
    return sorted(x for x in (out / MANIFEST).read_text().splitlines() if not x.startswith("#"))


def _present(out: Path) -> list[str]:
    return sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file() and p.name != MANIFEST)


# -- synth overwrites only what it wrote -----------------------------------------------------------


def test_synth_never_removes_a_file_it_did_not_write(tmp_path, capsys):
    ours = tmp_path / "ours"
    assert main([*TINY, str(ours), "--frames", "6"]) == 0
    assert (ours / MANIFEST).is_file()
    # a copied metadata.yaml, or even a copied manifest, does not make a user's folder ours
    for copied in ("metadata.yaml", MANIFEST):
        d = tmp_path / f"with_{copied}"
        d.mkdir()
        (d / "thesis.tex").write_text("precious")
        shutil.copy(ours / copied, d / copied)
        assert main([*TINY, str(d), "--frames", "2"]) == 2
        assert (d / "thesis.tex").read_text() == "precious"
    # nor does a link to a sequence of ours, which stays as it was
    link = tmp_path / "link"
    link.symlink_to(ours)
    before = sorted(p.name for p in (ours / "rgb").iterdir())
    assert main([*TINY, str(link), "--frames", "2"]) == 2
    assert "symbolic link" in capsys.readouterr().err
    assert sorted(p.name for p in (ours / "rgb").iterdir()) == before
    # a file added to a sequence of ours makes it not ours
    (ours / "rgb" / "notes.txt").write_text("mine")
    assert main([*TINY, str(ours), "--frames", "3"]) == 2
    assert (ours / "rgb" / "notes.txt").read_text() == "mine"
    (ours / "rgb" / "notes.txt").unlink()
    # its own output it overwrites, leaving no file of the earlier one
    assert main([*TINY, str(ours), "--frames", "3"]) == 0
    assert len(list((ours / "rgb").glob("*.jpg"))) == 3
    assert _manifest(ours) == _present(ours)


def test_an_interrupted_synth_can_be_written_again(tmp_path, monkeypatch):
    import streamer.synth.pipeline as pipeline
    import streamer.synth.writer as writer

    out = tmp_path / "cut"
    real_frame, real_imwrite = pipeline.SequenceWriter.frame, writer._imwrite

    def frame(self, i, *a):
        if i == 3:
            raise KeyboardInterrupt
        real_frame(self, i, *a)

    def slow_imwrite(*a):  # images still being written when the interrupt comes
        time.sleep(0.1)
        real_imwrite(*a)

    monkeypatch.setattr(pipeline.SequenceWriter, "frame", frame)
    monkeypatch.setattr(writer, "_imwrite", slow_imwrite)
    assert main([*TINY, str(out), "--frames", "6"]) == 130
    monkeypatch.undo()
    time.sleep(1.0)  # no image lands after the run has ended: the manifest lists them all
    assert _manifest(out) == _present(out)
    assert main([*TINY, str(out), "--frames", "6"]) == 0  # what the cut run wrote is listed as its own
    assert len(list((out / "rgb").glob("*.jpg"))) == 6


def test_the_bench_long_sequence_overwrites_only_its_own(seq, tmp_path):
    from streamer.bench.memory import loop_sequence

    long = loop_sequence(seq, tmp_path / "long", 5)
    assert len(list((long / "rgb").glob("*.jpg"))) == 5
    assert len(list(loop_sequence(seq, long, 3).joinpath("rgb").glob("*.jpg"))) == 3
    user = tmp_path / "user"
    user.mkdir()
    (user / "data.csv").write_text("1,2")
    with pytest.raises(InputError):
        loop_sequence(seq, user, 3)
    assert (user / "data.csv").read_text() == "1,2"


# -- outputs checked before the first frame --------------------------------------------------------


def test_outputs_that_cannot_be_written_fail_before_any_frame(tmp_path, monkeypatch, capsys):
    import streamer.bench
    import streamer.evaluation.engines
    import streamer.sources

    def never(*a, **k):
        raise AssertionError("the work started before the output path was checked")

    monkeypatch.setattr(streamer.sources, "open_source", never)
    monkeypatch.setattr(streamer.evaluation.engines, "run_tasks", never)
    monkeypatch.setattr(streamer.bench, "run_bench", never)
    blocker = tmp_path / "a_file"  # a path under a regular file: not writable even for root
    blocker.write_text("")
    root = str(tmp_path)
    for argv, flag in (
        (["run", root, "--results", f"{blocker}/r.json"], "--results"),
        (["run", root, "--rerun", f"save:{blocker}/sub/run.rrd"], "--rerun save:"),
        (["run", root, "--record-exclusion", f"{blocker}/x.npz"], "--record-exclusion"),
        (["evaluate", root, "--out", f"{blocker}/eval"], "--out"),
        (["bench", "--quick", "--out", f"{blocker}/bench.json"], "--out"),
    ):
        assert main(["--quiet", *argv]) == 2, argv
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and flag in err and str(blocker) in err, err


def test_connect_without_a_viewer_fails_before_the_run(seq, tmp_path, capsys):
    port = _free_port()
    out = tmp_path / "r.json"
    assert main(["--quiet", "run", str(seq), "--rerun", f"connect:{port}", "--results", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"no Rerun viewer listening at 127.0.0.1:{port}" in err and "start one with `rerun`" in err
    assert not out.exists()


def test_a_negative_start_or_no_frames_exits_2_at_once(seq):
    for bad in (["--start", "-5"], ["--frames", "0"]):
        res = subprocess.run([*CLI, "run", str(seq), *bad], capture_output=True, text=True, timeout=30,
                             env=ENV, stdin=subprocess.DEVNULL)
        assert res.returncode == 2 and bad[0] in res.stderr, res.stderr


def test_results_files_honour_the_umask(tmp_path):
    from streamer.results import write_json_atomic

    old = os.umask(0o022)
    try:
        write_json_atomic(tmp_path / "a.json", {"x": 1})
        os.umask(0o077)
        write_json_atomic(tmp_path / "b.json", {"x": 1})
    finally:
        os.umask(old)
    assert (tmp_path / "a.json").stat().st_mode & 0o777 == 0o644
    assert (tmp_path / "b.json").stat().st_mode & 0o777 == 0o600


def test_skipped_frames_are_counted_by_kind(seq, tmp_path, monkeypatch):
    from streamer.sources.arti4d import Arti4DSequence

    real = Arti4DSequence.__getitem__

    def getitem(self, i):
        if i in (4, 9):
            raise FrameError(f"frame {i}: no depth image", kind="missing")
        return real(self, i)

    monkeypatch.setattr(Arti4DSequence, "__getitem__", getitem)
    copy = tmp_path / "faults"
    shutil.copytree(seq, copy)
    sorted((copy / "rgb").glob("*.jpg"))[6].write_bytes(b"\xff\xd8 truncated")
    out = tmp_path / "r.json"
    assert main(["--quiet", "run", str(copy), "--frames", "20", "--results", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["skipped_frames"] == 3 and r["skipped_by_kind"] == {"corrupt": 1, "missing": 2}
    assert main(["--quiet", "run", str(copy), "--frames", "20", "--strict"]) == 2


# -- processes and signals -------------------------------------------------------------------------


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads /proc")
@pytest.mark.parametrize("stop", ["end", "sigterm"])
def test_a_served_viewer_does_not_outlive_the_run(seq, stop):
    if _listening(9876):
        pytest.skip("port 9876 (the served viewer's gRPC port) is taken")
    web = _free_port()
    playback = "realtime" if stop == "sigterm" else "fast"
    # stdin is not a terminal: the run does not wait for the user before closing the viewer
    proc = subprocess.Popen([*CLI, "-q", "run", str(seq), "--rerun", f"serve:{web}", "--playback", playback],
                            env=ENV, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        err = _read_until(proc, f"127.0.0.1:{web}", timeout=60)
        assert f"127.0.0.1:{web}" in err, err
        if stop == "sigterm":
            time.sleep(1.0)
            proc.send_signal(signal.SIGTERM)
        err += proc.communicate(timeout=60)[1].decode(errors="replace")
        assert proc.returncode == (143 if stop == "sigterm" else 0), err
        assert _processes_with(str(web)) == []
        assert not _listening(web) and not _listening(9876)
    finally:
        proc.kill()
        for pid in _processes_with(str(web)):
            os.kill(pid, signal.SIGKILL)


def test_sigterm_ends_a_run_like_ctrl_c(seq, tmp_path):
    copy = tmp_path / "faults"
    shutil.copytree(seq, copy)
    sorted((copy / "rgb").glob("*.jpg"))[2].write_bytes(b"\xff\xd8 truncated")  # a warning: the loop runs
    out = tmp_path / "r.json"
    proc = subprocess.Popen([*CLI, "-q", "run", str(copy), "--playback", "realtime", "--results", str(out)],
                            env=ENV, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        err = _read_until(proc, "skipped", timeout=60)
        assert "skipped" in err, err
        time.sleep(1.0)
        proc.send_signal(signal.SIGTERM)
        err += proc.communicate(timeout=30)[1].decode(errors="replace")
    finally:
        proc.kill()
    assert proc.returncode == 143, err
    assert err.strip().splitlines()[-1] == "artistream run: terminated", err
    r = json.loads(out.read_text())
    assert r["interrupted"] is True and 0 < r["frames"] < 120 and r["skipped_by_kind"]["corrupt"] == 1
    assert not list(tmp_path.glob(".r.json.*"))


def test_sigterm_stops_evaluates_workers_at_once(tmp_path):
    """SIGTERM during `evaluate --workers 2` ends it within seconds, not when the running sequences
    finish: the pool's workers are stopped, and none outlives the command."""
    from streamer.synth import generate

    root = tmp_path / "root"
    long = generate(root / "a" / "long", frames=600, size=(96, 72), seed=2, progress=False)  # ~30 s with KISS-ICP
    shutil.copytree(long, root / "b" / "long")
    out = tmp_path / "eval"
    proc = subprocess.Popen([*CLI, "evaluate", str(root), "--out", str(out), "--workers", "2", "--poses", "kiss-icp"],
                            env=ENV, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 60
        while len(_children(proc.pid)) < 2 and time.monotonic() < deadline:
            time.sleep(0.2)
        workers = _children(proc.pid)
        assert workers, "no pool worker started"
        time.sleep(1.0)
        proc.send_signal(signal.SIGTERM)
        err = proc.communicate(timeout=30)[1].decode(errors="replace")
    finally:
        proc.kill()
    assert proc.returncode == 143, err
    # Stopped, not finished: no sequence got its record (a run that waited for the workers wrote both).
    assert not list(out.glob("runs/**/long.json"))
    time.sleep(0.5)
    assert not [p for p in workers if Path(f"/proc/{p}").exists() and _state(p) != "Z"]


def _children(pid: int) -> list[int]:
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def _state(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return "gone"


def test_a_signal_during_an_extensions_import_ends_the_run_as_that_signal(seq, tmp_path, monkeypatch, capsys):
    """SIGTERM while the viewer sink imports Open3D for the scene mesh: pybind11 turns it into
    "ImportError: initialization failed" caused by the signal's exception. The run still ends as
    terminated (exit 143, the results file marked interrupted), not with a traceback."""
    from streamer.cli import Terminated
    from streamer.sinks.rerun_sink import RerunSink

    def importing_open3d(self, path):
        try:
            raise Terminated
        except Terminated as e:
            raise ImportError("initialization failed") from e

    monkeypatch.setattr(RerunSink, "_scene_model", importing_open3d)
    out = tmp_path / "r.json"
    assert main(["-q", "run", str(seq), "--rerun", f"save:{tmp_path / 'r.rrd'}", "--results", str(out)]) == 143
    assert capsys.readouterr().err.strip().splitlines()[-1] == "artistream run: terminated"
    assert json.loads(out.read_text())["interrupted"] is True


def test_an_import_error_of_its_own_is_not_taken_for_a_signal(seq, tmp_path, monkeypatch):
    from streamer.sinks.rerun_sink import RerunSink

    def broken(self, path):
        raise ImportError("no module named open3d")

    monkeypatch.setattr(RerunSink, "_scene_model", broken)
    with pytest.raises(ImportError, match="no module named open3d"):
        main(["-q", "run", str(seq), "--rerun", f"save:{tmp_path / 'r.rrd'}"])


def test_an_interrupted_run_exits_with_the_signal_status_whatever_native_teardown_says():
    """After SIGTERM the executable ends with 143 even when a native library would fail its exit-time
    checks: Open3D's memory statistics exit with 1 when a tensor is still allocated at exit, as one of an
    interrupted `import open3d` is."""
    script = textwrap.dedent("""
        import ctypes, sys
        import open3d
        leaked = open3d.core.Tensor([1.0])
        ctypes.pythonapi.Py_IncRef(ctypes.py_object(leaked))  # never released: alive at exit
        import streamer.commands.info as info
        from streamer import cli

        def interrupted(args):
            raise cli.Terminated

        info.main = interrupted
        sys.argv = ["artistream", "-q", "info", "."]
        cli.console()
    """)
    proc = subprocess.run([sys.executable, "-c", script], env=ENV, capture_output=True, timeout=120)
    assert proc.returncode == 143, proc.stderr.decode(errors="replace")[-2000:]
    assert b"terminated" in proc.stderr
