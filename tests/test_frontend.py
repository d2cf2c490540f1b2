"""The online front-end end to end on a small analytic scene (tests/frontend_scene.py)."""

import dataclasses

import numpy as np
import pytest
from frontend_scene import Scene

from estimator.backend import SegmentEstimator
from estimator.config import EstimatorConfig
from estimator.frontend import STAGES, FrontEnd
from estimator.hands import OracleHands, SkinHands
from estimator.tracking import make_tracker
from estimator.types import PRISMATIC


def run(scene, cfg=None, hands=None, drop_pose=()):
    cfg = cfg or EstimatorConfig()
    fe = FrontEnd(cfg, hands or OracleHands(), make_tracker(cfg.tracking))
    outs = []
    for t in range(scene.n):
        f = scene.frame(t)
        if t in drop_pose:
            f = f.with_pose(None)
        outs.append(fe.step(f))
    outs += fe.finish()
    return fe, outs


@pytest.fixture(scope="module")
def oracle_run():
    sc = Scene()
    return sc, run(sc, drop_pose=(40,))


def test_one_interaction_with_corrected_start(oracle_run):
    sc, (fe, outs) = oracle_run
    events = [e for o in outs for e in o.events]
    assert [e.kind for e in events] == ["opened", "closed"]
    start, end = events[1].start, events[1].end
    # Hand on 20..69, w_h = 6, τ = 0.5: opens at 22 → start 17; closes when d̄ drops at 73 → end 72.
    assert (start, end) == (17, 72)
    gt = sc.hand_on
    iou = (min(end, gt[1]) - max(start, gt[0]) + 1) / (max(end, gt[1]) - min(start, gt[0]) + 1)
    assert iou > 0.8
    assert outs[22].segment_id == 0 and outs[16].segment_id is None and outs[73].segment_id is None


def test_world_updates_every_step_and_closed_tracks(oracle_run):
    sc, (fe, outs) = oracle_run
    upd = [o.frame for o in outs if o.world is not None]
    # Chunks complete every tracking.step = 8 segment frames: segment frames 17.. → at 24, 32, ...
    assert upd == [24, 32, 40, 48, 56, 64, 72]
    w_open = outs[48].world
    assert w_open.frames[0] == 17 and w_open.frames[-1] == 48
    closed = [o.closed_tracks for o in outs if o.closed_tracks is not None]
    assert len(closed) == 1 and outs[73].closed_tracks is closed[0]
    w = closed[0]
    T, N = w.visible.shape
    assert w.frames.tolist() == list(range(17, 73)) and w.p_w.shape == (T, N, 3)
    assert w.dynamic.sum() >= 20
    # The face the drawer rests flush with, for the hand cue: fronto-parallel, facing the camera.
    assert w.face is not None and np.degrees(np.arccos(w.face[:3] @ [0.0, 0.0, -1.0])) < 2.0
    # The frame without a pose is tracked but not lifted.
    assert not outs[40].used_for_estimation and outs[41].used_for_estimation
    assert not w.visible[40 - 17].any() and w.visible[41 - 17].any()


def test_surviving_tracks_are_on_the_drawer_and_move_with_it(oracle_run):
    sc, (fe, outs) = oracle_run
    w = next(o.closed_tracks for o in outs if o.closed_tracks is not None)
    on, err = [], []
    for j in np.flatnonzero(w.dynamic):
        rows = np.flatnonzero(w.visible[:, j])
        r0 = rows[0]
        t0 = w.frames[r0]
        _, _, labels, P = sc.render(int(t0))
        # Which layer is the lifted point on? The world point nearest to it in the rendered frame.
        d = np.linalg.norm(P - w.p_w[r0, j], axis=2)
        on.append(labels.flat[np.argmin(d)] == 1)
        for r in rows[1:]:
            want = w.p_w[r0, j] + np.array([sc.slide(int(w.frames[r])) - sc.slide(int(t0)), 0, 0])
            err.append(np.linalg.norm(w.p_w[r, j] - want))
    assert np.mean(on) >= 0.95
    assert np.median(err) < 0.005  # smoothed 3-D tracks follow the drawer within 5 mm


def test_per_frame_output(oracle_run):
    sc, (fe, outs) = oracle_run
    o = outs[50]
    assert set(STAGES) <= set(o.timings_ms)
    assert o.hand_mask is not None and o.hand_raw == 1.0 and 0 <= o.hand_avg <= 1
    assert o.tracks_uv.shape[0] == o.tracks_visible.shape[0] == o.tracks_dynamic.shape[0] == len(o.track_ids)
    assert o.tracks_visible.sum() > 10
    assert outs[10].tracks_uv is None


def test_long_interaction_is_discarded_and_memory_bounded():
    sc = Scene(n=130, hand_on=(10, 120), move=(15, 110))
    cfg = EstimatorConfig()
    cfg.segments = dataclasses.replace(cfg.segments, max_frames=40)
    fe = FrontEnd(cfg, OracleHands(), make_tracker(cfg.tracking))
    kinds, most = [], 0
    for t in range(sc.n):
        o = fe.step(sc.frame(t))
        kinds += [e.kind for e in o.events]
        assert o.closed_tracks is None
        most = max(most, fe.tracker.num_frames)
    assert kinds == ["opened", "discarded"]
    assert most <= 40
    assert len(fe._ring) <= cfg.hands.window


def test_skin_hands_detect_the_same_interaction():
    sc = Scene(n=90)
    fe, outs = run(sc, hands=SkinHands())
    ev = [e for o in outs for e in o.events if e.kind == "closed"]
    assert len(ev) == 1 and abs(ev[0].start - 17) <= 2 and abs(ev[0].end - 72) <= 2


def test_segment_open_at_end_of_stream_is_closed_by_finish():
    sc = Scene(n=60, hand_on=(10, 80), move=(15, 50))
    fe, outs = run(sc)
    last = outs[-1]
    assert [e.kind for e in last.events] == ["closed"] and last.closed_tracks is not None
    assert last.closed_tracks.frames[-1] == 59


@pytest.mark.slow
@pytest.mark.parametrize("scene,preset,seed,hands", [
    ("kitchen", "easy", 11, "oracle"),
    ("office", "hard", 12, "oracle"),
    ("kitchen", "easy", 11, "skin"),
    ("office", "hard", 12, "skin"),
    ("storage", "easy", 13, "skin"),
    ("lab", "hard", 14, "skin"),
])
def test_detection_through_the_cli(tmp_path_factory, scene, preset, seed, hands):
    """`artistream synth` then `artistream run`: the segments in the results match the cues (IoU > 0.5)."""
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = tmp_path_factory.getbasetemp() / "cli_seqs"
    seq = root / f"{scene}_{preset}_{seed}"
    exe = Path(sys.executable).with_name("artistream")
    env = {**os.environ, "RERUN_ANALYTICS": "0"}
    if not (seq / "matched_cues.csv").exists():
        subprocess.run([str(exe), "--quiet", "synth", str(seq), "--scene", scene, "--preset", preset,
                        "--seed", str(seed), "--frames", "420", "--size", "320x240"], check=True, env=env)
    out = tmp_path_factory.mktemp("res") / "results.json"
    subprocess.run([str(exe), "--quiet", "run", str(seq), "--hands", hands, "--rerun", "none", "--results",
                    str(out)], check=True, env=env)
    pred = [tuple(a["segment"]) for a in json.loads(out.read_text())["articulations"]]
    rows = [r.split(",") for r in (seq / "matched_cues.csv").read_text().splitlines()[1:] if r]
    gt = [(int(r[0]), int(r[1])) for r in rows if r[2] == "VERIFIED"]

    def iou(a, b):
        return max(0, min(a[1], b[1]) - max(a[0], b[0]) + 1) / (max(a[1], b[1]) - min(a[0], b[0]) + 1)

    recall = np.mean([any(iou(p, g) > 0.5 for p in pred) for g in gt])
    precision = np.mean([any(iou(p, g) > 0.5 for g in gt) for p in pred]) if pred else 0.0
    print(scene, preset, hands, "recall", recall, "precision", precision, gt, pred)
    assert recall >= 0.95 and precision >= 0.9


def test_the_tracker_is_handed_the_camera_motion_and_outputs_are_frozen(oracle_run):
    """The front-end gives its tracker the motion prior explicitly (`set_motion_prior`), and what it
    hands on cannot be changed by a consumer: the back-end's part comes in its own output."""
    from estimator.types import BackEndOutput, StepOutput

    sc, (fe, outs) = oracle_run
    assert fe.tracker.motion_prior == fe._camera_flow
    with pytest.raises(dataclasses.FrozenInstanceError):
        outs[50].world = None
    step = StepOutput(outs[50], BackEndOutput(ms=1.5))
    assert step.world is outs[50].world and step.estimate is None and step.results == ()
    assert list(step.timings_ms) == [*STAGES, "backend"] and step.timings_ms["backend"] == 1.5


@pytest.mark.parametrize("mode", ["contact", "paper"])
def test_two_interactions_with_the_hand_in_view_throughout(mode):
    # The hand opens the drawer, lets go and hangs in view (in free space) for 46 frames, then closes
    # the drawer: 170 frames in view. The paper's rule drops them past T_max; contact splits them, 20
    # frames (segments.release) after c̄ drops at 78.
    sc = Scene(n=200, hand_on=(20, 189), move=(26, 64), rest=(75, 120), move_back=(135, 170))
    cfg = EstimatorConfig()
    cfg.segments = dataclasses.replace(cfg.segments, mode=mode)
    fe, outs = run(sc, cfg)
    events = [e for o in outs for e in o.events]
    closed = [o.closed_tracks for o in outs if o.closed_tracks is not None]
    if mode == "paper":
        assert [e.kind for e in events] == ["opened", "discarded"] and not closed
        return
    assert [e.kind for e in events] == ["opened", "closed", "opened", "closed"]
    assert [(e.start, e.end) for e in events if e.kind == "closed"] == [(17, 96), (118, 192)]
    for w, travel in zip(closed, (sc.travel, -sc.travel), strict=True):
        joint = SegmentEstimator(cfg.graph).finalize(w).joint
        assert joint is not None and joint.type == PRISMATIC
        assert np.degrees(np.arccos(min(1.0, abs(joint.axis[0])))) < 3.0  # the drawer slides along x
        moved = w.p_w[-1, w.dynamic, 0] - w.p_w[0, w.dynamic, 0]
        assert np.nanmedian(moved) == pytest.approx(travel, abs=0.03)
