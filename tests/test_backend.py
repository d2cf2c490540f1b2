"""The online back-end on synthetic world tracks: accuracy, type selection, online vs final, sigma,
degenerate segments, per-object fusion."""

import numpy as np
import pytest

from estimator.backend import ObjectFusion, SegmentEstimator
from estimator.backend.rigid import _consensus_weights, point_information, robust_summaries
from estimator.config import GraphConfig
from estimator.geometry import make_T, se3_exp, so3_exp
from estimator.metrics import axis_angle_error, axis_distance
from estimator.types import PRISMATIC, REVOLUTE, ArticulationResult, Failure, JointEstimate, WorldTracks
from streamer.bench.backend import make_problem, stream


def run(problem, step=8):
    est = SegmentEstimator(GraphConfig(), segment_id=3)
    live = []
    for tracks, frame in stream(problem, step):
        e = est.update(tracks, frame)
        if e is not None:
            live.append(e)
    return est, live, est.finalize(problem.tracks)


def sweep(n, seed, **kw):
    rng = np.random.default_rng(seed)
    out = {}
    for kind in (REVOLUTE, PRISMATIC):
        rows = []
        for i in range(n):
            opening = None
            if i % 4 == 0:  # small openings: doors 15°, drawers 8 cm
                opening = np.deg2rad(15.0) if kind == REVOLUTE else 0.08
            prob = make_problem(rng, kind, frames=int(rng.integers(30, 91)), points=int(rng.integers(30, 61)),
                                sigma=rng.uniform(0.003, 0.010), outlier_frac=rng.uniform(0.1, 0.3),
                                opening=opening, **kw)
            est, live, res = run(prob)
            j = res.joint
            if j is None:
                rows.append((0.0, np.pi / 2, 1.0, np.pi / 2))
                continue
            ae = axis_angle_error(j.axis, prob.axis)
            d = axis_distance(j.origin, j.axis, prob.origin, prob.axis) if kind == REVOLUTE else 0.0
            on = axis_angle_error(live[-1].axis, j.axis) if live else np.pi / 2
            rows.append((float(j.type == kind), ae, d, on))
        out[kind] = np.array(rows)
    return out


def _check(out, type_acc):
    for kind, r in out.items():
        assert r[:, 0].mean() >= type_acc, (kind, r[:, 0].mean())
        assert np.degrees(np.median(r[:, 1])) <= 2.0, (kind, np.degrees(np.median(r[:, 1])))
        # the online estimate at close agrees with the final refinement
        assert np.degrees(np.median(r[:, 3])) <= 1.0, kind
    assert np.median(out[REVOLUTE][:, 2]) <= 0.02


def test_noisy_tracks_small_sweep():
    out = sweep(8, seed=0)
    _check(out, type_acc=0.85)


@pytest.mark.slow
def test_noisy_tracks_200_per_type():
    """Acceptance: σ 3–10 mm, 10–30 % outlier tracks, partial visibility, late tracks, a quarter of
    the problems small openings: median θ_err ≤ 2°, revolute d ≤ 2 cm, type accuracy ≥ 98 %."""
    out = sweep(200, seed=1)
    _check(out, type_acc=0.98)


def test_online_close_within_one_degree_of_final_and_fields():
    rng = np.random.default_rng(5)
    prob = make_problem(rng, REVOLUTE, frames=60, points=50, sigma=0.005, outlier_frac=0.2)
    est, live, res = run(prob)
    assert res.status == "ok"
    assert res.id == 3 and res.segment == (int(prob.tracks.frames[0]), int(prob.tracks.frames[-1]))
    assert res.first_estimate_frame == live[0].frame
    assert res.first_estimate_frame <= int(prob.tracks.frames[0]) + 24
    assert 0 < res.num_tracks <= prob.tracks.p_w.shape[1]
    assert np.degrees(axis_angle_error(live[-1].axis, res.joint.axis)) < 1.0
    assert len(res.joint.thetas) == len(prob.tracks.frames)
    assert np.isfinite(res.joint.axis_sigma_deg)
    js = res.to_json()
    assert js["status"] == "ok" and js["type"] == REVOLUTE and len(js["twist"]) == 6


def test_theta_tracks_the_truth():
    rng = np.random.default_rng(6)
    for kind in (REVOLUTE, PRISMATIC):
        prob = make_problem(rng, kind, frames=50, points=50, sigma=0.004, outlier_frac=0.1)
        _, _, res = run(prob)
        th = res.joint.thetas
        # θ is relative to the anchor (first) frame; the truth starts at 0 there too.
        err = np.abs(th - prob.thetas)
        assert np.median(err) < (np.deg2rad(1.0) if kind == REVOLUTE else 0.005), kind


def test_update_returns_none_until_the_part_moves():
    rng = np.random.default_rng(7)
    prob = make_problem(rng, PRISMATIC, frames=40, points=40, sigma=0.003, outlier_frac=0.0, partial=False)
    # Hold the part still for the first 24 frames.
    still = prob.tracks.p_w[:24] - (prob.tracks.p_w[:24] - prob.tracks.p_w[:1]) * 1.0
    prob.tracks.p_w[:24] = still + rng.normal(0, 0.003, still.shape)
    est = SegmentEstimator(GraphConfig(), 0)
    outs = [est.update(t, f) for t, f in stream(prob)]
    assert outs[0] is None and outs[1] is None
    assert any(o is not None for o in outs)


def test_sigma_shrinks_as_the_opening_grows():
    sig_by_opening = []
    for deg in (10, 30, 80):
        rng = np.random.default_rng(11)  # same geometry and noise, larger opening
        prob = make_problem(rng, REVOLUTE, frames=60, points=50, sigma=0.005, outlier_frac=0.0,
                            opening=np.deg2rad(deg), partial=False, late_frac=0.0)
        est, live, res = run(prob)
        sig_by_opening.append(res.joint.axis_sigma_deg)
        # online: the uncertainty falls as the door keeps opening
        s = [e.axis_sigma_deg for e in live]
        assert s[-1] < s[0]
    assert sig_by_opening[0] > sig_by_opening[1] > sig_by_opening[2]


def _tracks(p_w, visible, dynamic=None):
    T, N = visible.shape
    return WorldTracks(0, np.arange(T), p_w, visible, np.arange(N),
                       np.ones(N, bool) if dynamic is None else dynamic)


def test_degenerate_segments_fail_without_exception():
    rng = np.random.default_rng(8)
    est = SegmentEstimator(GraphConfig(), 1)
    # too few tracks
    r = est.finalize(_tracks(rng.normal(size=(20, 2, 3)), np.ones((20, 2), bool)))
    assert r.failure is Failure.TOO_FEW_TRACKS and r.status.startswith("failed: too few tracks") and r.joint is None
    # no depth: nothing visible
    r = est.finalize(_tracks(np.full((20, 30, 3), np.nan), np.zeros((20, 30), bool)))
    assert r.failure is Failure.NO_DEPTH and r.status.startswith("failed: no depth")
    # no motion
    P = rng.normal(size=(30, 3)) * 0.2 + 1.0
    p = np.tile(P, (20, 1, 1)) + rng.normal(0, 0.002, (20, 30, 3))
    r = est.finalize(_tracks(p, np.ones((20, 30), bool)))
    assert r.failure is Failure.NO_MOTION and r.status.startswith("failed: no motion")
    # empty
    r = est.finalize(WorldTracks(0, np.zeros(0, int), np.zeros((0, 0, 3)), np.zeros((0, 0), bool),
                                 np.zeros(0, int), np.zeros(0, bool)))
    assert r.failure is Failure.TOO_FEW_TRACKS and r.status.startswith("failed")
    # all tracks static/outlier per the front-end
    r = est.finalize(_tracks(p, np.ones((20, 30), bool), np.zeros(30, bool)))
    assert r.failure is Failure.TOO_FEW_TRACKS and r.status.startswith("failed: too few tracks")
    # update on empty input
    assert SegmentEstimator(GraphConfig(), 2).update(_tracks(p[:0], np.ones((0, 30), bool)), 0) is None


def test_robust_summary_and_information():
    rng = np.random.default_rng(9)
    P = rng.normal(size=(40, 3)) * 0.2
    Tm = make_T(so3_exp(np.array([0.1, 0.5, -0.2])), np.array([0.3, 0.1, -0.2]))
    p = P @ Tm[:3, :3].T + Tm[:3, 3] + rng.normal(0, 0.001, P.shape)
    p[:8] += rng.normal(0, 0.2, (8, 3))  # gross outliers
    Z, W, r, s = robust_summaries(P, p[None], np.ones((1, 40), bool), 1.345, None)
    assert np.linalg.norm(Z[0] - Tm) < 5e-3
    assert W[0, :8].max() < 0.2  # gross outliers dropped (hard cutoff) or nearly so
    assert np.mean(W[0, 8:] > 0.5) > 0.9  # inliers kept (3.5σ cutoff: the odd one may fall off)
    assert s[0] == pytest.approx(0.001, rel=0.5)
    # Λ is the Gauss–Newton Hessian of the point cost in right-perturbation coordinates.
    Lam = point_information(P, np.ones((1, 40)), 1.0)[0]
    J = []
    for i in range(6):
        d = np.zeros(6)
        d[i] = 1e-6
        Tp = Tm @ se3_exp(d)
        J.append(((P @ Tp[:3, :3].T + Tp[:3, 3]) - (P @ Tm[:3, :3].T + Tm[:3, 3])).ravel() / 1e-6)
    J = np.array(J).T
    np.testing.assert_allclose(Lam, J.T @ J, rtol=1e-4, atol=1e-4)


def test_robust_summary_follows_the_majority_motion_beside_a_static_third():
    """A static object's tracks (a third) beside a pulled drawer: the least-squares start averages the
    two motions; the consensus start finds the drawer's, and its inliers are the drawer's tracks."""
    rng = np.random.default_rng(4)
    P = rng.normal(size=(45, 3)) * np.array([0.2, 0.1, 0.02])
    Tm = make_T(so3_exp(np.array([0.0, 0.05, 0.0])), np.array([0.0, 0.0, 0.35]))
    p = P @ Tm[:3, :3].T + Tm[:3, 3] + rng.normal(0, 0.002, P.shape)
    p[:15] = P[:15] + rng.normal(0, 0.002, (15, 3))  # static: they stay where they were
    M = np.ones((3, 45), bool)
    Z, W, _, s = robust_summaries(P, np.repeat(p[None], 3, 0), M, 1.345, 0.002)
    for k in range(3):
        assert np.linalg.norm(Z[k][:3, 3] - Tm[:3, 3]) < 0.005
        assert np.degrees(np.arccos(np.clip((np.trace(Z[k][:3, :3].T @ Tm[:3, :3]) - 1) / 2, -1, 1))) < 0.5
        assert W[k, :15].max() == 0.0 and (W[k, 15:] > 0).mean() > 0.9
    # A consistent row needs no consensus: its IRLS starts from all its tracks.
    M_clean = np.ones((1, 30), bool)
    W0 = _consensus_weights(P[15:], p[None, 15:], M_clean, 0.002)
    assert np.array_equal(W0, M_clean.astype(float))


def _result(i, kind, axis, origin, sigma=1.0):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    j = JointEstimate(kind, a, np.asarray(origin, float), np.zeros(6), np.zeros(3), axis_sigma_deg=sigma)
    return ArticulationResult(id=i, segment=(0, 1), joint=j)


def test_object_fusion():
    f = ObjectFusion()
    a = f.add(_result(0, REVOLUTE, [0, 0, 1], [1, 0, 0]))
    b = f.add(_result(1, REVOLUTE, [0.02, 0, 1], [1.02, 0.01, 0.5]))  # same hinge, another point on it
    c = f.add(_result(2, REVOLUTE, [0, 0, 1], [2, 0, 0]))  # another door
    d = f.add(_result(3, PRISMATIC, [0, 0, 1], [1, 0, 0]))  # a drawer there: another type
    e = f.add(_result(4, REVOLUTE, [0, 0, -1], [1, 0, 0.3]))  # the first hinge, axis sign flipped
    failed = _result(5, REVOLUTE, [0, 0, 1], [1, 0, 0])
    failed.status, failed.failure = "failed: no motion", Failure.NO_MOTION
    assert a == b == e and len({a, c, d}) == 3
    assert f.add(failed) == -1 and failed.object_id == -1
    assert f.objects[a].members == [0, 1, 4]
    assert abs(f.objects[a].axis[2]) > 0.999


def test_fusion_and_track_thresholds_come_from_the_config():
    from streamer.config import ConfigError, load_config

    cfg = load_config(overrides=["fusion.max_dist=0.2", "graph.min_tracks=6"])

    def objects(fusion):  # two hinges 15 cm apart
        return {fusion.add(_result(i, REVOLUTE, [0, 0, 1], [1.0 + 0.15 * i, 0, 0])) for i in range(2)}

    assert len(objects(ObjectFusion())) == 2 and len(objects(ObjectFusion(cfg.fusion))) == 1
    rng = np.random.default_rng(8)
    r = SegmentEstimator(cfg.graph, 0).finalize(_tracks(rng.normal(size=(20, 5, 3)), np.ones((20, 5), bool)))
    assert r.failure is Failure.TOO_FEW_TRACKS and "need 6" in r.status
    with pytest.raises(ConfigError, match="did you mean 'fusion.max_dist'"):
        load_config(overrides=["fusion.max_dst=0.2"])


def test_numerical_failure_in_update_is_not_raised(monkeypatch):
    from estimator import graph

    rng = np.random.default_rng(12)
    prob = make_problem(rng, REVOLUTE, frames=48, points=40, sigma=0.004, outlier_frac=0.0)
    est = SegmentEstimator(GraphConfig(), 0)
    chunks = list(stream(prob))
    for tracks, frame in chunks[:3]:
        est.update(tracks, frame)
    before = est.last_estimate
    calls = {"n": 0}
    real = graph.JointGraph.update

    def broken(self, *a, **k):
        calls["n"] += 1
        raise RuntimeError("Indeterminant linear system")

    monkeypatch.setattr(graph.JointGraph, "update", broken)
    tracks, frame = chunks[3]
    assert est.update(tracks, frame) is before  # logged, the last estimate stands
    assert calls["n"] >= 1
    monkeypatch.setattr(graph.JointGraph, "update", real)
    for tracks, frame in chunks[4:]:
        est.update(tracks, frame)
    res = est.finalize(prob.tracks)
    assert res.status == "ok" and res.joint.type == REVOLUTE


def test_final_refinement_starts_in_the_right_basin_of_a_wide_swing():
    """The final refinement starts each model from two initialisations of its own (the closed form of
    the whole segment, the fit of its first half): a door swinging 80° comes out revolute with its
    axis and hinge."""
    from estimator.backend.refine import refine_segment

    rng = np.random.default_rng(3)
    T, N = 40, 60
    axis, q = np.array([0.0, 0.0, 1.0]), np.array([0.5, 1.0, 0.0])
    P = q + rng.uniform([0.05, -0.02, -0.4], [0.6, 0.02, 0.4], (N, 3))  # a door leaf beside its hinge
    p = np.empty((T, N, 3))
    for t, th in enumerate(np.linspace(0, np.radians(80), T)):
        p[t] = (P - q) @ so3_exp(axis * th).T + q + rng.normal(0, 0.002, (N, 3))
    est, n, failure, reason = refine_segment(_tracks(p, np.ones((T, N), bool)), GraphConfig())
    assert est is not None, reason
    assert est.type == REVOLUTE
    assert np.degrees(axis_angle_error(est.axis, axis)) < 1.0
    assert axis_distance(est.origin, est.axis, q, axis) < 0.01


@pytest.mark.parametrize("recorded", ["kitchen_hard_drawer2_jitter.npz", "lab_easy_door1_fast_swing.npz"])
def test_the_final_result_is_a_function_of_the_tracks(recorded):
    """The same closed tracks give the same result (type, axis within 0.1°) whether or not the online
    estimator saw the segment first: its warm start and outlier list do not enter the refinement."""
    from pathlib import Path

    d = np.load(Path(__file__).parent / "data" / recorded)
    p, vis = d["p_w"].astype(float), d["visible"]
    T, N = vis.shape
    closed = WorldTracks(0, d["frames"], p, vis, np.arange(N), np.ones(N, bool))
    online = SegmentEstimator(GraphConfig(), 0)
    for t in range(8, T + 1, 8):
        online.update(WorldTracks(0, d["frames"][:t], p[:t], vis[:t], np.arange(N), np.ones(N, bool)),
                      int(d["frames"][t - 1]))
    seen, unseen = online.finalize(closed), SegmentEstimator(GraphConfig(), 0).finalize(closed)
    assert seen.status == unseen.status == "ok"
    assert seen.joint.type == unseen.joint.type
    assert np.degrees(axis_angle_error(seen.joint.axis, unseen.joint.axis)) < 0.1


def test_spread_and_well_posed_rows():
    from estimator.backend.rigid import MIN_SPREAD, spread, well_posed

    rng = np.random.default_rng(4)
    line = np.c_[np.linspace(-0.2, 0.2, 10), rng.normal(0, 0.001, 10), np.zeros(10)]
    plane = np.c_[rng.uniform(-0.2, 0.2, 10), rng.uniform(-0.1, 0.1, 10), np.zeros(10)]
    P = np.vstack([line, plane])
    M = np.zeros((3, 20), bool)
    M[0, :10] = True  # the line
    M[1, 10:] = True  # the plane: two extents fix all three rotations
    M[2, 10:12] = True  # two points
    sp = spread(P, M)
    assert sp[0] < 0.002 and sp[1] > 0.03 and sp[2] == 0.0
    assert well_posed(P, M.astype(float), GraphConfig().min_tracks).tolist() == [False, True, False]
    assert sp[1] == pytest.approx(np.linalg.svd(plane - plane.mean(0), compute_uv=False)[1] / np.sqrt(10))
    assert MIN_SPREAD > sp[0]


def test_collinear_early_rows_do_not_turn_a_drawer_revolute():
    """At a segment's start the hand hides most of a drawer front: the first rows see six tracks along
    its edge, which leave the rotation about that line to the noise. The anchor comes from a later row
    whose tracks fix all three rotations, and the drawer stays prismatic with its axis."""
    from estimator.backend.refine import refine_segment

    rng = np.random.default_rng(5)
    T, N = 40, 60
    axis = np.array([0.0, 0.0, 1.0])  # pulled towards the camera
    P = np.c_[rng.uniform(-0.2, 0.2, N), rng.uniform(-0.1, 0.1, N), np.zeros(N)] + np.array([0.3, 0.0, 1.2])
    edge = np.arange(6)
    P[edge, 1] = -0.1 + rng.normal(0, 0.001, 6)  # the front's lower edge: a line
    p = np.empty((T, N, 3))
    for t, s in enumerate(0.25 * (0.5 - 0.5 * np.cos(np.pi * np.linspace(0, 1, T)))):
        p[t] = P + s * axis + rng.normal(0, 0.003, (N, 3))
    vis = np.ones((T, N), bool)
    vis[:6, 6:] = False  # the first frames: the edge only
    est, n, failure, reason = refine_segment(_tracks(p, vis), GraphConfig())
    assert est is not None, reason
    assert est.type == PRISMATIC
    assert np.degrees(axis_angle_error(est.axis, axis)) < 1.0


def test_recorded_hard_drawer_with_pose_jitter_stays_prismatic():
    """World tracks recorded from a generated hard sequence (`artistream synth --scene kitchen --preset
    hard --seed 4`, the second drawer_2 interaction, frames 319–357; ground-truth poses with 1 mm and
    0.05° of white jitter per frame; the front-end's dynamic tracks, float32). Its first rows see a
    handful of tracks along the drawer's edge, and a few frames' pose summaries are off by more than
    their information says. Before the spread test and the robust frame kernel, the final refinement
    raised on this segment (no row left to alternate on) or typed it revolute at 89°."""
    from pathlib import Path

    d = np.load(Path(__file__).parent / "data" / "kitchen_hard_drawer2_jitter.npz")
    p, vis = d["p_w"].astype(float), d["visible"]
    T, N = vis.shape
    est = SegmentEstimator(GraphConfig(), 0)
    for t in range(8, T + 1, 8):  # the chunk updates the front-end would send
        est.update(WorldTracks(0, d["frames"][:t], p[:t], vis[:t], np.arange(N), np.ones(N, bool)),
                   int(d["frames"][t - 1]))
    res = est.finalize(WorldTracks(0, d["frames"], p, vis, np.arange(N), np.ones(N, bool)))
    assert res.status == "ok", res.status
    assert res.joint.type == PRISMATIC
    assert np.degrees(axis_angle_error(res.joint.axis, np.array([0.0, -1.0, 0.0]))) < 1.0


def test_posed_stretch_splits_at_long_gaps():
    from estimator.backend.refine import MAX_GAP, _posed_stretch

    rows = list(range(0, 22)) + list(range(22 + MAX_GAP + 1, 70))
    assert _posed_stretch(list(range(40)), 0, 5) is None  # no gap
    assert _posed_stretch(rows[:22] + [22 + MAX_GAP - 1], 0, 5) is None  # a gap the poses bridge
    assert _posed_stretch(rows, 0, 5) == (0, 21)  # the anchor's stretch
    assert _posed_stretch(rows, 50, 5) == (38, 69)
    assert _posed_stretch([0, 1, 2] + rows[22:], 0, 5) == (38, 69)  # the anchor's is too short: the longest


def test_recorded_fast_door_swing_is_fitted_before_the_tracks_are_lost():
    """World tracks recorded from a generated sequence (`artistream synth --scene lab --preset easy
    --seed 4`, door_1, frames 126–203, ground-truth poses; the front-end's dynamic tracks, float32). The
    door swings through 95° in 18 frames; every track is lost at the swing's peak for 32 frames, and the
    nine the tracker re-finds after it land elsewhere. Posing the frames after the gap on them turned
    the hinge horizontal (89° off); the frames before the gap alone give it within 5°."""
    from pathlib import Path

    d = np.load(Path(__file__).parent / "data" / "lab_easy_door1_fast_swing.npz")
    p, vis = d["p_w"].astype(float), d["visible"]
    N = vis.shape[1]
    res = SegmentEstimator(GraphConfig(), 0).finalize(WorldTracks(0, d["frames"], p, vis, np.arange(N),
                                                                  np.ones(N, bool)))
    assert res.status == "ok", res.status
    assert res.joint.type == REVOLUTE and len(res.joint.thetas) == len(d["frames"])
    assert np.degrees(axis_angle_error(res.joint.axis, np.array([0.0, 0.0, -1.0]))) < 5.0


def test_an_anchor_that_leaves_no_well_posed_row_is_chosen_again():
    """Online, the anchor is chosen when the first tracks turn dynamic. If its tracks, as later rows see
    them, fix no rotation (here four of them along a line) and the other tracks have no landmark yet,
    no row can be summarised and the live estimate never comes; before the graph starts the anchor is
    chosen again among all rows."""
    rng = np.random.default_rng(6)
    T, N = 48, 60
    axis, q = np.array([0.0, 0.0, 1.0]), np.array([0.5, 1.0, 0.0])
    P = q + rng.uniform([0.05, -0.02, -0.4], [0.6, 0.02, 0.4], (N, 3))  # a door leaf beside its hinge
    P[:6] = q + np.array([0.3, 0.0, 0.0]) + rng.uniform(-0.02, 0.02, (6, 3))  # a small cluster: the anchor's
    P[:4, 1:] = (q + np.array([0.3, 0.0, 0.0]))[1:] + rng.normal(0, 0.0005, (4, 2))  # four of them on a line
    P[:4, 0] = q[0] + 0.3 + np.linspace(-0.02, 0.02, 4)
    p = np.empty((T, N, 3))
    for t, th in enumerate(np.linspace(0, np.radians(60), T)):
        p[t] = (P - q) @ so3_exp(axis * th).T + q + rng.normal(0, 0.001, (N, 3))
    vis = np.zeros((T, N), bool)
    vis[:, :4] = True
    vis[:10, 4:6] = True  # the cluster's off-line tracks die early
    vis[10:, 6:] = True  # the rest of the leaf, from row 10
    est = SegmentEstimator(GraphConfig(), 0)
    live = None
    for t in range(8, T + 1, 8):
        dyn = np.zeros(N, bool)
        dyn[:6] = True
        dyn[6:] = t > 16  # the front-end calls the leaf's tracks dynamic later
        live = est.update(_tracks(p[:t], vis[:t], dyn), t - 1) or live
    assert live is not None and live.type == REVOLUTE
    assert np.degrees(axis_angle_error(live.axis, axis)) < 3.0


def test_the_anchor_sees_the_part_not_a_static_neighbour(monkeypatch):
    """The first rows see only a static drawer's tracks (kept dynamic by a depth edge's jitter); the
    pulled drawer's own tracks start later. An anchor on the first rows rests the fit on the static
    ones; the anchor that sees half the most tracks is on the pulled drawer."""
    from estimator.backend import rigid
    from estimator.backend.refine import refine_segment

    rng = np.random.default_rng(3)
    T, n_static, n_part = 60, 16, 60
    axis = np.array([0.0, -1.0, 0.0])  # pulled towards the camera
    P_static = rng.uniform([-0.2, 0.0, 0.3], [0.2, 0.01, 0.45], (n_static, 3))
    P_part = rng.uniform([-0.2, 0.0, 0.5], [0.2, 0.01, 0.65], (n_part, 3))
    travel = np.clip(np.linspace(-0.1, 0.4, T), 0.0, None)
    p = np.empty((T, n_static + n_part, 3))
    p[:, :n_static] = P_static + rng.normal(0, 0.002, (T, n_static, 3))
    p[10:25, :n_static, 0] += 0.024  # the depth edge's excursion that made them "dynamic"
    p[:, n_static:] = P_part + travel[:, None, None] * axis + rng.normal(0, 0.002, (T, n_part, 3))
    vis = np.zeros((T, n_static + n_part), bool)
    vis[:, :n_static] = True
    vis[28:, n_static:] = True  # the drawer's tracks start after it began to move
    tracks = _tracks(p, vis, np.ones(n_static + n_part, bool))
    joint, *_ = refine_segment(tracks, GraphConfig())
    assert joint is not None and joint.type == PRISMATIC and joint.num_tracks > n_part // 2
    assert np.degrees(axis_angle_error(joint.axis, axis)) < 2.0
    monkeypatch.setattr(rigid, "ANCHOR_SHARE", 0.0)  # the first row with enough tracks
    first, *_ = refine_segment(tracks, GraphConfig())
    assert first is None or np.degrees(axis_angle_error(first.axis, axis)) > 10.0
