"""The front-end scored against a generated sequence's ground truth (the tracking targets, at
test-sized bounds): detection, 2-D error of visible tracks, visibility F1, surviving tracks on the part."""

import numpy as np
import pytest

from streamer.bench.frontend import eval_frontend, summarize_frontend
from streamer.synth import generate


@pytest.fixture(scope="module")
def kitchen_easy(tmp_path_factory):
    root = tmp_path_factory.mktemp("fe_eval")
    return generate(root / "kitchen_easy", scene="kitchen", preset="easy", seed=5, frames=240, size=(320, 240),
                    progress=False)


@pytest.mark.slow
def test_front_end_against_ground_truth(kitchen_easy):
    run = eval_frontend(kitchen_easy, "oracle")
    s = summarize_frontend([run])
    print(s)
    assert s["detection"]["recall"] >= 0.95 and s["detection"]["precision"] >= 0.9
    assert s["median_err_px"] <= 1.0
    assert s["visibility"]["lifetime"]["f1"] >= 0.85
    assert s["dynamic_on_part"] >= 0.95
    assert s["segments_without_dynamic_tracks"] == 0
    # The pooled figures are the per-segment ones, weighted.
    seg = run["segments"]
    assert min(g["median_err_px"] for g in seg) <= s["median_err_px"] <= max(g["median_err_px"] for g in seg)
    assert all(np.isfinite(g["vis_prf_segment"][2]) for g in seg)


def test_summary_pools_counts_not_means():
    """Two segments with F1 1.0 (10 cells) and 0.0 (90 cells): pooled recall is 0.1, not 0.5."""
    def seg(tp, npred, ntrue, dyn, on):
        c = (tp, npred, ntrue)
        return {"vis_counts": {"segment": c, "lifetime": c}, "dynamic": dyn, "dynamic_on_part": on,
                "errors_px": np.array([0.5] * tp, np.float32)}
    runs = [{"detection": {"recall": 1.0, "precision": 1.0, "cues": [(0, 9)], "segments": [(0, 9)]},
             "segments": [seg(10, 10, 10, 30, 1.0), seg(0, 0, 90, 10, 0.5)]}]
    s = summarize_frontend(runs)
    assert s["visibility"]["segment"]["recall"] == pytest.approx(0.1)
    assert s["visibility"]["segment"]["precision"] == pytest.approx(1.0)
    assert s["dynamic_on_part"] == pytest.approx((30 + 5) / 40)
    assert s["median_err_px"] == pytest.approx(0.5)


@pytest.mark.slow
def test_eval_command_line(kitchen_easy):
    """`artistream bench frontend eval --hands oracle SEQ key=value` prints the pooled summary
    and the config it ran with as JSON; a bad key fails before any work."""
    import json
    import subprocess
    import sys

    cmd = [sys.executable, "-m", "streamer.cli", "bench", "frontend", "eval", "--hands", "oracle", str(kitchen_easy)]
    out = subprocess.run([*cmd, "tracking.lk_anchor_every=3"], check=True, capture_output=True, text=True).stdout
    d = json.loads(out)
    assert d["config"]["tracking"]["lk_anchor_every"] == 3
    assert d["summary"]["sequences"] == 1 and d["summary"]["detection"]["recall"] >= 0.95
    assert "errors_px" not in d["runs"][0]["segments"][0]
    bad = subprocess.run([*cmd, "tracking.no_such_key=1"], capture_output=True, text=True)
    assert bad.returncode != 0 and "no_such_key" in bad.stderr


@pytest.fixture(scope="module")
def kitchen_hard(tmp_path_factory):
    root = tmp_path_factory.mktemp("fe_eval_hard")
    return generate(root / "kitchen_hard", scene="kitchen", preset="hard", seed=6, frames=240, size=(640, 480),
                    progress=False)


@pytest.mark.slow
def test_motion_blur_overlay_against_ground_truth(kitchen_hard):
    """`configs/motion_blur.yaml` on a hard (blurred, noisy) sequence at full size: the tracks are
    re-aligned at equal blur with the exposure estimated online, and they are better than the default's
    where the default misses the 1 px and F1 0.9 targets."""
    from pathlib import Path

    from streamer.config import load_config

    overlay = Path(__file__).parents[1] / "configs" / "motion_blur.yaml"
    cfg = load_config([overlay])
    assert cfg.tracking.lk_anchor_radius > 0 and cfg.tracking.lk_blur_estimate
    base = summarize_frontend([eval_frontend(kitchen_hard, "oracle")])
    blur = summarize_frontend([eval_frontend(kitchen_hard, "oracle", cfg)])
    print(base, blur)
    assert blur["median_err_px"] <= 1.0 and blur["median_err_px"] < 0.8 * base["median_err_px"]
    assert blur["visibility"]["lifetime"]["f1"] >= 0.88
    assert blur["dynamic_on_part"] >= 0.95
