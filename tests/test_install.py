"""Installed from a wheel into a fresh environment, `artistream` runs from any folder: the shipped configs
travel as package data, nothing is read from the repository."""

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


def _run(cmd, cwd, timeout=600):
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    env["RERUN_ANALYTICS"] = "0"
    res = subprocess.run([str(c) for c in cmd], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout,
                         stdin=subprocess.DEVNULL)
    assert res.returncode == 0, f"{cmd}\n{res.stdout[-2000:]}\n{res.stderr[-3000:]}"
    return res


@pytest.mark.slow
def test_a_wheel_installed_into_a_fresh_env_runs_the_demo_from_elsewhere(tmp_path):
    pytest.importorskip("setuptools")
    before = _build_outputs()
    # Build from a copy of the sources: an in-tree build would leave build/ and *.egg-info in the repository.
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(REPO / name, src / name)
    for name in ("streamer", "estimator", "configs"):
        shutil.copytree(REPO / name, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    dist = tmp_path / "dist"
    _run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "--no-index",
          "-w", dist, src], cwd=tmp_path)
    (wheel,) = dist.glob("artistream-*.whl")

    # Every module and every shipped config is in the wheel (the package list in pyproject.toml is explicit).
    names = set(zipfile.ZipFile(wheel).namelist())
    sources = {p.relative_to(REPO).as_posix() for d in ("streamer", "estimator") for p in (REPO / d).rglob("*.py")}
    assert sources - names == set()
    configs = {f"streamer/configs/{p.name}" for p in (REPO / "configs").glob("*.yaml")}
    assert {"streamer/configs/default.yaml", "streamer/configs/motion_blur.yaml"} <= configs <= names

    # A fresh environment that sees this one's dependencies through a .pth file (a venv made from a venv
    # with --system-site-packages would see the base interpreter's, not these), but not its artistream:
    # .pth files are processed only in site directories, so the editable install's finder stays out.
    env = tmp_path / "env"
    _run([sys.executable, "-m", "venv", "--without-pip", env], cwd=tmp_path)
    py = env / "bin" / "python"
    site = Path(_run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], tmp_path).stdout.strip())
    deps = dict.fromkeys([sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]])
    (site / "_artistream_test_deps.pth").write_text("".join(f"{p}\n" for p in deps))
    _run([py, "-m", "pip", "install", "-q", "--no-deps", "--no-index", "--ignore-installed", wheel], cwd=tmp_path)

    work = tmp_path / "elsewhere"
    work.mkdir()
    probe = _run([py, "-c", "import streamer.config as c; print(c.__file__); print(c.DEFAULT_CONFIG); "
                  "print(c.load_config(['motion_blur']).tracking.lk_blur_estimate)"], cwd=work).stdout.split("\n")
    assert Path(probe[0]).is_relative_to(site) and Path(probe[1]) == site / "streamer" / "configs" / "default.yaml"
    assert probe[2] == "True"  # a shipped config by name

    # 160 frames: the first interactions fit, so the back-end runs too (60 would only segment nothing).
    res = _run([env / "bin" / "artistream", "demo", "--out", work / "demo", "--frames", "160", "--size", "160x120",
                "--no-rerun"], cwd=work)
    assert "θ_err [deg]" in res.stdout and "yield:" in res.stdout and "estimated" in res.stdout, res.stdout
    results = json.loads((work / "demo" / "results.json").read_text())
    assert results["frames"] == 160 and results["articulations"]
    assert _build_outputs() == before  # nothing built in the repository (its own egg-info, if any, untouched)


def _build_outputs() -> set[tuple[str, int]]:
    """What an in-tree build would write: build/, dist/, *.egg-info (each file and its mtime)."""
    tops = [p for p in REPO.iterdir() if p.name in ("build", "dist") or p.name.endswith(".egg-info")]
    tops += [p for p in (REPO / "streamer" / "configs", REPO / "configs" / "__pycache__") if p.exists()]
    return {(str(f.relative_to(REPO)), f.stat().st_mtime_ns) for top in tops for f in [top, *top.rglob("*")]}
