"""Helpers of `artistream bench`: the memory run's peak RSS is its own process's."""

import multiprocessing
import sys

import pytest

from streamer.bench.memory import peak_rss_mb, rss_mb


def _child_peak() -> float:
    return peak_rss_mb()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc")
def test_a_spawned_process_does_not_report_its_parents_peak():
    """The bench's memory run is spawned by a process that holds a sequence's frames: Linux's ru_maxrss
    would report that parent's peak in the child."""
    held = b"\x01" * (400 << 20)  # every byte written: resident
    assert peak_rss_mb() >= rss_mb() >= 400
    with multiprocessing.get_context("spawn").Pool(1) as pool:
        child = pool.apply(_child_peak)
    del held
    assert 0 < child < 300


# -- the README's table, from a bench JSON alone ------------------------------------------------------

FIG = {
    "machine": {"cpus": 2}, "sequence": "out/bench-data/bench_kitchen", "frames": 450,
    "frontend": {"size": [640, 480]},
    "realtime_factor": {"gt": 2.346, "gt_rerun": 1.5, "file": 2.3, "kiss_icp": 1.61, "open3d": 1.35},
    "pose_stage_ms": {"gt": {"median": 0.03, "p95": 0.05}, "file": {"median": 0.04, "p95": 0.06},
                      "kiss_icp": {"median": 14.21, "p95": 20.0}, "open3d": {"median": 30.04, "p95": 41.26}},
    "first_estimate_frames": [14, 12, 17], "close_latency_s": 0.0834,
    "backend": {"update_ms": {"median": 3.14, "p95": 6.0, "cpu_median": 2.71, "cpu_p95": 5.0}},
    "peak_rss_mb": 812.4, "rss_growth_mb": 12.34,
}


def _rows(markdown: str) -> list[list[str]]:
    lines = [ln for ln in markdown.splitlines() if ln.startswith("| ")]
    assert lines[0] == "| figure | measured | target |"
    return [[c.strip() for c in ln.strip("|").split("|")] for ln in lines[1:]]


def test_table_rows_carry_each_figure_with_its_target():
    from streamer.bench.report import readme_table

    md = readme_table(FIG, "out/bench.json")
    assert md.splitlines()[0] == ("<!-- generated from a run of artistream bench --out out/bench.json "
                                  "by artistream bench --table out/bench.json -->")
    assert "2 CPUs: 450 frames of `bench_kitchen` at 640×480." in md and "--quick" not in md
    assert _rows(md) == [
        ["real-time factor: ground-truth poses, no viewer / saving a recording", "2.35 / 1.50", "≥ 2 / ≥ 1.3"],
        ["real-time factor, other poses: TUM file / KISS-ICP / Open3D", "2.30 / 1.61 / 1.35", "≥ 2 / ≥ 1.5 / ≥ 1.3"],
        ["pose stage per frame, median (p95): TUM file / KISS-ICP / Open3D",
         "0.0 (0.1) / 14.2 (20.0) / 30.0 (41.3) ms", "open3d ≤ 35 ms median"],
        ["latency: first estimate after a segment opens / final result after it closes",
         "12–17 frames / 0.083 s", "≤ 15 frames / ≤ 0.25 s"],
        ["iSAM2 update, 60 points, median", "3.1 ms (CPU 2.7 ms)", "≤ 5 ms"],
        ["peak RSS over 3000 frames / growth from frame 1000 to 3000", "812 MB / 12.3 MB", "≤ 1.5 GB / ≤ 100 MB"],
    ]


def test_table_marks_what_a_quick_run_did_not_measure():
    from streamer.bench.report import readme_table

    fig = dict(FIG, peak_rss_mb=None, rss_growth_mb=None, first_estimate_frames=[13], close_latency_s=None)
    md = readme_table(fig)
    rows = {r[0]: r[1] for r in _rows(md)}
    assert rows["peak RSS over 3000 frames / growth from frame 1000 to 3000"] == "– MB / – MB"
    assert rows["latency: first estimate after a segment opens / final result after it closes"] == "13 frames / – s"
    assert "No memory run (`--quick`)" in md


def test_bench_table_reads_the_json_and_runs_nothing(tmp_path, monkeypatch, capsys):
    import json

    import streamer.bench
    from streamer.cli import main

    def no_run(*a, **kw):
        raise AssertionError("--table ran the bench")

    monkeypatch.setattr(streamer.bench, "run_bench", no_run)
    path = tmp_path / "bench.json"
    path.write_text(json.dumps(FIG))
    assert main(["bench", "--table", str(path), "--data", str(tmp_path / "data")]) == 0
    assert len(_rows(capsys.readouterr().out)) == 6
    assert not (tmp_path / "data").exists()
    assert main(["bench", "--out", str(path), "--table"]) == 0  # no path: the JSON --out names
    assert len(_rows(capsys.readouterr().out)) == 6
    assert main(["bench", "--table", str(tmp_path / "missing.json")]) == 2


class _Ran(Exception):
    pass


def test_bench_options_may_follow_the_overrides(monkeypatch):
    """`artistream bench hands.window=12 --quick --frames 60`: the overrides go to the config, the options
    still count."""
    import streamer.bench
    from streamer.cli import main

    seen = {}

    def fake_run(cfg, data, **kw):
        seen.update(kw, window=cfg.hands.window)
        raise _Ran

    monkeypatch.setattr(streamer.bench, "run_bench", fake_run)
    with pytest.raises(_Ran):
        main(["-q", "bench", "hands.window=12", "--quick", "--frames", "60"])
    assert seen["quick"] and seen["frames"] == 60 and seen["window"] == 12
    assert seen["overrides"] == ["hands.window=12"]


def test_bench_frontend_eval_takes_sequences_options_and_overrides_in_any_order(monkeypatch, capsys):
    import json

    import streamer.bench.frontend as fe
    from streamer.cli import main

    calls = []
    monkeypatch.setattr(fe, "eval_frontend", lambda seq, hands, cfg: calls.append((seq, hands, cfg))
                        or {"sequence": seq, "segments": []})
    monkeypatch.setattr(fe, "summarize_frontend", lambda runs: {"sequences": len(runs)})
    assert main(["bench", "frontend", "eval", "A", "--hands", "skin", "tracking.lk_anchor_every=3", "B"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert [(s, h) for s, h, _ in calls] == [("A", "skin"), ("B", "skin")]
    assert all(cfg.tracking.lk_anchor_every == 3 for _, _, cfg in calls)
    assert out["summary"] == {"sequences": 2} and out["config"]["tracking"]["lk_anchor_every"] == 3


@pytest.mark.slow
def test_bench_models_times_each_model_or_says_why_not(capsys):
    """One timed call of the hand model at its paper size; a model whose package does not import here is
    reported as skipped; an unknown model or an absent device is exit 2."""
    import json

    from streamer.cli import main

    assert main(["bench", "models", "--only", "deeplab,cotracker3", "--repeats", "1", "models.device=cpu"]) == 0
    fig = json.loads(capsys.readouterr().out)
    assert fig["device"] == "cpu" and fig["half_precision"] is False
    assert fig["deeplab"]["input"] == [256, 256] and fig["deeplab"]["median_ms"] > 0
    cotracker = fig["cotracker3"]
    assert "skipped" in cotracker or cotracker["median_ms"] > 0
    with pytest.raises(SystemExit) as e:
        main(["bench", "models", "--only", "raft"])
    assert e.value.code == 2
    import torch

    if not torch.cuda.is_available():
        assert main(["bench", "models", "--only", "deeplab", "models.device=cuda"]) == 2
        assert "torch sees no CUDA device" in capsys.readouterr().err


def test_bench_fit_poses_times_generated_problems_and_saves_them(tmp_path, capsys):
    """`artistream bench fit-poses`: every generated problem fitted (with the right type, at this noise),
    and the same problems written for another estimator."""
    import json

    import numpy as np

    from streamer.bench.poses import make_problems
    from streamer.cli import main

    out = tmp_path / "problems.npz"
    assert main(["bench", "fit-poses", "--problems", "6", "--seed", "3", "--save", str(out)]) == 0
    fig = json.loads(capsys.readouterr().out)
    assert fig["problems"] == 6 and 0 < fig["median_ms"] <= fig["p95_ms"]
    assert fig["type_accuracy"] == 1.0 and fig["axis_err_deg_mean"] < 3.0
    saved, again = np.load(out), make_problems(6, 3)
    assert list(saved["kinds"]) == [p.kind for p in again]
    assert all(10 <= len(saved[f"T_wp_{i}"]) <= 60 for i in range(6))
    np.testing.assert_array_equal(saved["T_wp_5"], again[5].T_wp)
