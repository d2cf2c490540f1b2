"""The evaluation suite: its rule, deterministic and resumable generation, and a reduced suite evaluated
end to end, in the local process pool and on a local Ray instance, with the same outputs."""

from __future__ import annotations

import csv
import hashlib
import json
import os
import sys
from pathlib import Path

import pytest

from streamer.cli import main
from streamer.synth.scene import STYLES
from streamer.synth.suite import SUITE_SEEDS, suite_sequences


def _digest(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def test_the_rule_every_scene_and_preset_with_three_held_out_seeds():
    seqs = suite_sequences()
    assert len(seqs) == 24 == len({s.name for s in seqs})
    assert {s.scene for s in seqs} == set(STYLES) and {s.preset for s in seqs} == {"easy", "hard"}
    assert {s.seed for s in seqs} == set(SUITE_SEEDS) and min(SUITE_SEEDS) >= 100  # never a development seed
    assert [s.seed for s in suite_sequences(seeds=1)] == [SUITE_SEEDS[0]] * 8


def test_the_suite_is_the_same_data_everywhere_and_kept_when_written(tmp_path):
    args = ["--quiet", "synth", "--size", "64x48", "--frames", "20", "--seeds", "1"]
    assert main([*args, "--suite", str(tmp_path / "a")]) == 0
    assert main([*args, "--suite", str(tmp_path / "b"), "--workers", "2"]) == 0
    a = _digest(tmp_path / "a")
    assert a == _digest(tmp_path / "b")
    assert len([k for k in a if k.endswith("metadata.yaml")]) == 8
    manifest = json.loads((tmp_path / "a" / "suite.json").read_text())
    assert [s["path"] for s in manifest["sequences"]][:2] == ["kitchen/kitchen_easy_100", "kitchen/kitchen_hard_100"]
    meta = tmp_path / "a" / "lab" / "lab_hard_100" / "metadata.yaml"
    before = meta.stat().st_mtime_ns
    assert main([*args, "--suite", str(tmp_path / "a")]) == 0  # already there: kept
    assert meta.stat().st_mtime_ns == before
    assert main([*args[:-2], "--seeds", "1", "--suite", str(tmp_path / "a"), "--scene", "lab"]) == 2


@pytest.mark.slow
def test_a_reduced_suite_evaluates_the_same_in_the_pool_and_on_ray(tmp_path, monkeypatch):
    """One seed per scene and preset, 150 frames at 320×240; every output of the pool's run and of a
    local Ray instance's (2 CPUs) is the same, and the estimates are accurate on the easy sequences."""
    pytest.importorskip("ray")  # the README's setup installs it; this only guards a bare environment
    suite = tmp_path / "suite"
    assert main(["--quiet", "synth", "--suite", str(suite), "--size", "320x240", "--frames", "150",
                 "--seeds", "1", "--workers", "2"]) == 0
    # Ray's local workers import the project from the driver's path.
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(Path(__file__).parents[1]), *sys.path]))
    assert main(["--quiet", "evaluate", str(suite), "--out", str(tmp_path / "pool"), "--workers", "2"]) == 0
    assert main(["--quiet", "evaluate", str(suite), "--out", str(tmp_path / "ray"), "--engine", "ray",
                 "--workers", "2"]) == 0
    pool, ray = (json.loads((tmp_path / d / "metrics.json").read_text()) for d in ("pool", "ray"))
    assert pool == ray
    assert (tmp_path / "pool" / "sequences.csv").read_text() == (tmp_path / "ray" / "sequences.csv").read_text()
    assert len(pool["sequences"]) == 8 and not pool["broken"]
    for d in ("pool", "ray"):
        assert len(list((tmp_path / d / "plots" / "sequences").glob("*.png"))) == 8
    with open(tmp_path / "pool" / "sequences.csv") as f:
        rows = list(csv.DictReader(f))
    assert {r["scene"] for r in rows} == set(STYLES)
    easy = pool["by_difficulty"]["EASY"]
    assert easy["yield"]["yield"] >= 0.6, easy["yield"]
    for kind in ("prismatic", "revolute"):
        if easy[kind]["n"]:
            assert easy[kind]["theta_err_median_deg"] < 5.0, (kind, easy[kind])
