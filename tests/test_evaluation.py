"""The Arti4D evaluation protocol: segment matching by IoU and the per-type summary."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from estimator.geometry import se3_exp
from streamer.commands.evaluate import find_sequences
from streamer.evaluation import align_maps, align_world, iou_1d, match_segments, score_sequence, summarize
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


def _art(seg, kind, axis, origin, status="ok"):
    return {"segment": list(seg), "type": kind, "axis": axis, "origin": origin, "status": status}


def test_score_and_summary_against_hand_computed_errors():
    gt = GroundTruth(
        axes={"door": GtAxis("door", np.array([1.0, 0, 0]), np.array([0, 0, 1.0]), "revolute", "EASY"),
              "drawer": GtAxis("drawer", np.zeros(3), np.array([1.0, 0, 0]), "prismatic", "HARD")},
        segments=[GtSegment(10, 50, "door"), GtSegment(100, 150, "drawer"), GtSegment(300, 340, "door")])
    tilt = np.radians(10)
    results = {"sequence": "s", "articulations": [
        _art((12, 52), "revolute", [np.sin(tilt), 0, np.cos(tilt)], [1.0, 0.05, 0.0]),  # 10°, d = 5 cm
        _art((100, 148), "revolute", [0, 1.0, 0], [0, 0, 0]),  # 90° and the wrong type
        _art((200, 240), "prismatic", [1, 0, 0], [0, 0, 0]),  # matches nothing: a false positive
    ]}
    matches, counts = score_sequence(results, gt, scene="lab")
    assert counts == {"predicted": 3, "ground_truth": 3, "matched": 2}
    door, drawer = matches
    assert door.theta_err_deg == pytest.approx(10.0) and door.d_m == pytest.approx(0.05)
    assert drawer.theta_err_deg == pytest.approx(90.0) and np.isnan(drawer.d_m)
    s = summarize(matches, [counts])
    assert s["overall"]["revolute"]["type_accuracy"] == 1.0
    assert s["overall"]["prismatic"]["type_accuracy"] == 0.0
    assert s["by_difficulty"]["EASY"]["revolute"]["n"] == 1 and s["by_scene"]["lab"]["prismatic"]["n"] == 1
    assert s["detection"]["precision"] == pytest.approx(2 / 3) and s["detection"]["recall"] == pytest.approx(2 / 3)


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
    matches, _ = score_sequence({"sequence": "s", "articulations": arts}, gt, world_align=A)
    assert [m.theta_err_deg for m in matches[:2]] == pytest.approx([0.0, 0.0], abs=1e-6)
    assert [m.d_m for m in matches[:2]] == pytest.approx([0.0, 0.0], abs=1e-6)
    assert matches[2].pred_type is None and np.isnan(matches[2].theta_err_deg)  # map 2: no alignment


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
