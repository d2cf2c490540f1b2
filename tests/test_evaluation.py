"""The Arti4D evaluation protocol: segment matching by IoU, outcomes and their causes, the summary."""

import json
from dataclasses import asdict

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from estimator.geometry import se3_exp
from streamer.commands.evaluate import find_sequences
from streamer.evaluation import Interaction, Outcome, align_maps, align_world, iou_1d, match_segments, score_sequence
from streamer.evaluation.protocol import BOUNDARIES, DISCARDED_LONG, MERGED, NO_SEGMENT
from streamer.evaluation.report import compare, format_compare, summarize
from streamer.results import _finite
from streamer.sources.base import GroundTruth, GtAxis, GtSegment


def test_iou_inclusive_frames():
    assert iou_1d((0, 9), (0, 9)) == 1.0
    assert iou_1d((0, 9), (5, 14)) == pytest.approx(5 / 15)
    assert iou_1d((0, 4), (10, 14)) == 0.0


intervals = st.tuples(st.integers(0, 500), st.integers(1, 120)).map(lambda x: (x[0], x[0] + x[1]))


@given(st.lists(intervals, max_size=8), st.lists(intervals, max_size=8))
def test_matching_is_one_to_one_above_half(pred, gt):
    m = match_segments(pred, gt)
    assert len({i for i, _, _ in m}) == len(m) == len({j for _, j, _ in m})
    assert all(iou > 0.5 and iou == iou_1d(pred[i], gt[j]) for i, j, iou in m)


def _art(seg, kind, axis, origin, status="ok", failure=None, id=0):
    return {"id": id, "segment": list(seg), "type": kind, "axis": axis, "origin": origin, "status": status,
            "failure": failure}


def test_score_and_summary_against_hand_computed_errors():
    gt = GroundTruth(
        axes={"door": GtAxis("door", np.array([1.0, 0, 0]), np.array([0, 0, 1.0]), "revolute", "EASY"),
              "drawer": GtAxis("drawer", np.zeros(3), np.array([1.0, 0, 0]), "prismatic", "HARD")},
        segments=[GtSegment(10, 50, "door"), GtSegment(100, 150, "drawer"), GtSegment(300, 340, "door")])
    tilt = np.radians(10)
    results = {"sequence": "s", "articulations": [
        _art((12, 52), "revolute", [np.sin(tilt), 0, np.cos(tilt)], [1.0, 0.05, 0.0], id=0),  # 10°, d = 5 cm
        _art((100, 148), "revolute", [0, 1.0, 0], [0, 0, 0], id=1),  # 90° and the wrong type
        _art((200, 240), "prismatic", [1, 0, 0], [0, 0, 0], id=2),  # matches nothing: a false positive
    ]}
    rows, counts = score_sequence(results, gt, scene="lab")
    assert counts == {"predicted": 3, "ground_truth": 3, "matched": 2}
    door, drawer, door_again, spurious = rows
    assert door.outcome is Outcome.ESTIMATED and door.segment_id == 0
    assert door.theta_err_deg == pytest.approx(10.0) and door.d_m == pytest.approx(0.05)
    assert drawer.outcome is Outcome.WRONG_TYPE and drawer.pred_type == "revolute"
    assert drawer.theta_err_deg == pytest.approx(90.0) and np.isnan(drawer.d_m)
    assert door_again.outcome is Outcome.MISSED and door_again.cause == NO_SEGMENT
    assert spurious.outcome is Outcome.SPURIOUS and spurious.segment_id == 2
    s = summarize(rows)
    assert s["overall"]["revolute"]["type_accuracy"] == 1.0 and s["overall"]["revolute"]["n"] == 1
    assert s["overall"]["prismatic"]["type_accuracy"] == 0.0
    assert s["by_difficulty"]["EASY"]["revolute"]["n"] == 1 and s["by_scene"]["lab"]["prismatic"]["n"] == 1
    assert s["detection"]["precision"] == pytest.approx(2 / 3) and s["detection"]["recall"] == pytest.approx(2 / 3)
    assert s["yield"] == {"interactions": 3, "estimated": 2, "yield": pytest.approx(2 / 3)}
    assert s["failure_causes"]["difficulty"] == {"missed: no_segment": {"EASY": 1}, "wrong_type": {"HARD": 1}}


def test_the_range_of_motion_against_the_true_joint_values():
    """Where the truth has joint values per frame, an estimate of the right type is scored by its θ span
    over the true span during the interaction; a wrong type, or truth without them, is not."""
    gt = GroundTruth(
        axes={"door": GtAxis("door", np.array([1.0, 0, 0]), np.array([0, 0, 1.0]), "revolute", "EASY"),
              "drawer": GtAxis("drawer", np.zeros(3), np.array([1.0, 0, 0]), "prismatic", "HARD")},
        segments=[GtSegment(10, 50, "door"), GtSegment(100, 150, "drawer")])
    theta = {"door": np.zeros(200), "drawer": np.zeros(200)}
    theta["door"][10:51] = np.linspace(0.2, 1.2, 41)  # opened from 0.2 rad to 1.2
    theta["door"][51:] = 1.2
    theta["drawer"][100:151] = np.linspace(0, 0.4, 51)
    results = {"sequence": "s", "articulations": [
        {**_art((12, 52), "revolute", [0, 0, 1.0], [1.0, 0, 0], id=0), "theta_range": [-0.1, 0.3]},
        {**_art((100, 150), "revolute", [0, 1.0, 0], [0, 0, 0], id=1), "theta_range": [0.0, 0.4]},
    ]}
    (door, drawer), _ = score_sequence(results, gt, joint_states=theta)
    assert door.range_ratio == pytest.approx(0.4) and np.isnan(drawer.range_ratio)
    s = summarize([door, drawer])
    assert s["overall"]["revolute"]["range_ratio_median"] == pytest.approx(0.4)
    assert s["overall"]["revolute"]["range_under_half"] == 1.0 and s["overall"]["prismatic"]["range_n"] == 0
    (door, _), _ = score_sequence(results, gt)
    assert np.isnan(door.range_ratio)


def test_estimates_are_grouped_by_what_they_came_from():
    """The report splits the estimates into those from the part's tracks and those from the hand cue."""
    gt = _one_door((10, 50), (100, 150))
    results = {"sequence": "s", "articulations": [
        {**_art((12, 52), "revolute", [0, 0, 1.0], [1.0, 0, 0], id=0), "evidence": "tracks"},
        {**_art((100, 150), "revolute", [0, np.sin(0.1), np.cos(0.1)], [1.0, 0, 0], id=1), "evidence": "hand"},
    ]}
    rows, _ = score_sequence(results, gt)
    assert [r.evidence for r in rows] == ["tracks", "hand"]
    s = summarize(rows)
    assert s["by_evidence"]["tracks"]["revolute"]["theta_err_deg"] == pytest.approx(0.0, abs=1e-6)
    assert s["by_evidence"]["hand"]["revolute"]["theta_err_deg"] == pytest.approx(np.degrees(0.1))


def _one_door(*segments):
    door = GtAxis("door", np.array([1.0, 0, 0]), np.array([0, 0, 1.0]), "revolute", "EASY")
    return GroundTruth(axes={"door": door}, segments=[GtSegment(a, b, "door") for a, b in segments])


def test_parallel_and_flipped_axes_have_no_angle_error_and_their_distance():
    """θ_err = arccos |â·a|: the axis with its sign flipped is the same line; d is the lines' distance."""
    gt = _one_door((0, 40), (100, 140))
    results = {"sequence": "s", "articulations": [
        _art((0, 40), "revolute", [0, 0, 1.0], [1.0, 0.3, 5.0], id=0),  # parallel, 30 cm beside it
        _art((100, 140), "revolute", [0, 0, -1.0], [1.0, 0.0, -2.0], id=1),  # flipped, on the line
    ]}
    (parallel, flipped), _ = score_sequence(results, gt)
    assert parallel.theta_err_deg == pytest.approx(0.0, abs=1e-6) and parallel.d_m == pytest.approx(0.3)
    assert flipped.theta_err_deg == pytest.approx(0.0, abs=1e-6) and flipped.d_m == pytest.approx(0.0, abs=1e-9)


def test_a_prismatic_joint_typed_revolute_is_an_estimate_of_the_wrong_type():
    gt = GroundTruth(axes={"drawer": GtAxis("drawer", np.zeros(3), np.array([0, 1.0, 0]), "prismatic", "EASY")},
                     segments=[GtSegment(0, 30, "drawer")])
    rows, _ = score_sequence({"sequence": "s", "articulations": [
        _art((0, 30), "revolute", [0, np.sin(0.1), np.cos(0.1)], [0, 0, 0])]}, gt)
    (row,) = rows
    assert row.outcome is Outcome.WRONG_TYPE and row.has_estimate
    assert row.theta_err_deg == pytest.approx(90 - np.degrees(0.1))
    s = summarize(rows)
    assert s["overall"]["prismatic"]["type_accuracy"] == 0.0 and s["yield"]["yield"] == 1.0


def test_a_failed_estimate_counts_against_yield_and_type_accuracy_with_its_cause():
    gt = _one_door((0, 40), (100, 140))
    rows, counts = score_sequence({"sequence": "s", "articulations": [
        _art((0, 40), "revolute", [0, 0, 1.0], [1.0, 0, 0], id=0),
        _art((101, 139), None, [np.nan] * 3, [np.nan] * 3, status="failed: too few tracks",
             failure="too_few_tracks", id=1)]}, gt, scene="kitchen")
    ok, failed = rows
    assert counts["matched"] == 2 and ok.outcome is Outcome.ESTIMATED
    assert failed.outcome is Outcome.FAILED and failed.cause == "too_few_tracks" and not failed.has_estimate
    s = summarize(rows)
    assert s["yield"]["yield"] == 0.5 and s["detection"]["recall"] == 1.0
    assert s["overall"]["revolute"]["type_accuracy"] == 0.5 and s["overall"]["revolute"]["n"] == 2
    assert s["overall"]["revolute"]["theta_err_deg"] == pytest.approx(0.0, abs=1e-6)  # over the estimates
    assert s["failure_causes"]["scene"] == {"failed: too_few_tracks": {"kitchen": 1}}


def test_why_an_interaction_was_missed():
    """Nothing overlapping; one segment spanning two interactions (the hand stayed in view); a segment
    overlapping by IoU ≤ 0.5; a segment the segmenter discarded."""
    gt = _one_door((0, 40), (50, 90), (200, 240), (300, 340))
    results = {"sequence": "s", "articulations": [
        _art((0, 90), "revolute", [0, 0, 1.0], [1.0, 0, 0], id=0),  # spans the first two
        _art((230, 280), "revolute", [0, 0, 1.0], [1.0, 0, 0], id=1),  # IoU 11/81 with (200, 240)
    ]}
    rows, counts = score_sequence(results, gt, discarded=[(290, 345, "longer than T_max")])
    causes = [(r.outcome, r.cause) for r in rows]
    assert causes == [(Outcome.MISSED, MERGED), (Outcome.MISSED, MERGED), (Outcome.MISSED, BOUNDARIES),
                      (Outcome.MISSED, DISCARDED_LONG), (Outcome.SPURIOUS, "spurious"),
                      (Outcome.SPURIOUS, "spurious")]
    assert counts == {"predicted": 2, "ground_truth": 4, "matched": 0}
    rows, _ = score_sequence({"sequence": "s", "articulations": []}, _one_door((0, 40)))
    assert rows[0].cause == NO_SEGMENT


def test_rows_survive_json():
    gt = _one_door((0, 40))
    rows, _ = score_sequence({"sequence": "s", "articulations": [
        _art((0, 40), "revolute", [0, 0, 1.0], [1.0, 0, 0])]}, gt)
    back = Interaction.from_dict(json.loads(json.dumps(_finite(asdict(rows[0])))))
    assert back.outcome is Outcome.ESTIMATED and back.theta_err_deg == pytest.approx(rows[0].theta_err_deg)
    assert np.isnan(back.axis_sigma_deg)


def test_compare_lists_every_figure_with_its_difference():
    a = {"overall": {"revolute": {"theta_err_deg": 2.0, "n": 4}}, "yield": {"yield": 0.5}}
    b = {"overall": {"revolute": {"theta_err_deg": 1.5, "n": 4}}, "yield": {"yield": 0.75}, "detection": {"recall": 1}}
    diff = dict((k, (x, y)) for k, x, y in compare(a, b))
    assert diff["overall.revolute.theta_err_deg"] == (2.0, 1.5)
    assert diff["yield.yield"] == (0.5, 0.75) and diff["detection.recall"] == (None, 1.0)
    text = format_compare(compare(a, b), "A", "B", changed_only=True)
    assert "overall.revolute.n" not in text and "-0.5" in text and "+0.25" in text


def test_world_alignment_recovers_the_frame_change():
    rng = np.random.default_rng(0)
    T_gt = np.repeat(np.eye(4)[None], 30, 0)
    T_gt[:, :3, 3] = rng.normal(size=(30, 3))
    M = np.eye(4)
    c, s = np.cos(0.7), np.sin(0.7)
    M[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    M[:3, 3] = [1, 2, 3]
    T_est = np.linalg.inv(M) @ T_gt
    T_est[4] = np.nan  # a frame without an estimated pose
    np.testing.assert_allclose(align_world(T_est, T_gt), M, atol=1e-9)


def test_world_alignment_uses_orientations_on_a_nearly_collinear_path():
    # Centres 2 mm from a straight line with 1 cm noise: positions-only Umeyama cannot see the rotation
    # about the line; the frames' orientations pin it (the axes' θ_err inherits this rotation).
    rng = np.random.default_rng(2)
    n = 50
    T_gt = np.repeat(np.eye(4)[None], n, 0)
    T_gt[:, 2, 3] = np.linspace(0, 1.5, n)
    T_gt[:, 0, 3] = 0.002 * rng.normal(size=n)
    c, s = np.cos(0.3), np.sin(0.3)
    M = np.eye(4)
    M[:3, :3] = [[1, 0, 0], [0, c, -s], [0, s, c]]  # a rotation partly about the path's line (z)
    M[:3, :3] = M[:3, :3] @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    M[:3, 3] = [0.5, -1.0, 2.0]
    T_est = np.linalg.inv(M) @ T_gt
    T_est[:, :3, 3] += rng.normal(scale=0.01, size=(n, 3))
    A = align_world(T_est, T_gt)
    np.testing.assert_allclose(A[:3, :3], M[:3, :3], atol=1e-9)
    np.testing.assert_allclose(A[:3, 3], M[:3, 3], atol=0.01)


def test_each_map_is_registered_on_its_own_frames_and_carries_its_results():
    """Odometry that restarted: frames 0–19 in map 0 (world turned 0.7 rad from the truth), 20–39 in
    map 1 (turned otherwise), one frame unknown. Each map's alignment is recovered from its own frames,
    each result is carried by its map's, and a result in a map that cannot be registered is a failure."""
    rng = np.random.default_rng(1)
    T_gt = np.repeat(np.eye(4)[None], 40, 0)
    T_gt[:, :3, 3] = rng.normal(size=(40, 3))
    M = [se3_exp(np.r_[0.0, 0.0, 0.7, 1.0, 2.0, 3.0]), se3_exp(np.r_[0.5, -0.2, 0.0, 0.0, 1.0, 0.0])]
    maps = np.repeat([0, 1], 20)
    maps[7] = -1
    T_est = np.stack([np.linalg.inv(M[m]) @ T for m, T in zip(np.maximum(maps, 0), T_gt, strict=True)])
    T_est[7] = np.nan
    A = align_maps(T_est, T_gt, maps)
    assert set(A) == {0, 1}
    for m in (0, 1):
        np.testing.assert_allclose(A[m], M[m], atol=1e-9)

    door = GtAxis("door", np.array([1.0, 0, 0]), np.array([0, 0, 1.0]), "revolute", "EASY")
    gt = GroundTruth(axes={"door": door},
                     segments=[GtSegment(0, 10, "door"), GtSegment(20, 30, "door"), GtSegment(40, 50, "door")])
    arts = []
    for seg, m in (((0, 10), 0), ((20, 30), 1), ((40, 50), 2)):  # each estimate exact in its own map's world
        Minv = np.linalg.inv(M[min(m, 1)])
        arts.append({**_art(seg, "revolute", list(Minv[:3, :3] @ door.axis),
                            list(Minv[:3, :3] @ door.position + Minv[:3, 3])), "map": m})
    rows, _ = score_sequence({"sequence": "s", "articulations": arts}, gt, world_align=A)
    assert [m.theta_err_deg for m in rows[:2]] == pytest.approx([0.0, 0.0], abs=1e-6)
    assert [m.d_m for m in rows[:2]] == pytest.approx([0.0, 0.0], abs=1e-6)
    assert rows[2].outcome is Outcome.UNREGISTERED and np.isnan(rows[2].theta_err_deg)  # map 2: no alignment


def test_find_sequences_follows_links_once_each(tmp_path):
    store, root = tmp_path / "store", tmp_path / "eval"
    for sub in ("a/rgb", "a/depth", "a/rgb/nested/rgb", "a/rgb/nested/depth", "b", "c/rgb"):
        (store / sub).mkdir(parents=True)
    (store / "b" / "rgb.txt").write_text("# timestamp filename\n")
    root.mkdir()
    for name, target in (("a", store / "a"), ("a_again", store / "a"), ("b", store / "b"),
                         ("c", store / "c"), ("loop", root)):
        (root / name).symlink_to(target, target_is_directory=True)
    # c has rgb/ but no depth/; a's nested folder is inside a sequence; loop leads back to eval/
    assert find_sequences(root) == [root / "a", root / "b"]


def test_odometry_summary_quotes_each_sequence_by_its_largest_map():
    from streamer.evaluation.report import odometry_summary

    def m(frames, pct, rot):
        return {"map": 0, "frames": frames, "ate_m": pct / 100, "ate_percent": pct, "ate_rot_deg": rot}

    odo = {"a": {"frames": 100, "no_pose": 3, "maps": [m(80, 1.0, 0.5), m(17, 9.0, 4.0)]},
           "b": {"frames": 100, "no_pose": 0, "maps": [m(100, 3.0, 1.5)]},
           "c": {"frames": 100, "no_pose": 100, "maps": None}}  # no ground truth
    s = odometry_summary(odo)
    assert s["ate_percent"] == {"median": 2.0, "mean": 2.0} and s["ate_rot_deg"]["median"] == 1.0
    assert (s["sequences"], s["with_ate"], s["frames_without_pose"], s["restarts"]) == (3, 2, 103, 1)
