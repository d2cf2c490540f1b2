"""The hand cue: a joint from the hand's 3-D trajectory (reach, grasp, move with the part, leave)."""

import numpy as np
import pytest

from estimator.handcue import hand_point, joint_from_hand
from estimator.metrics import axis_angle_error
from estimator.types import PRISMATIC, REVOLUTE


def _reach_move_leave(move: np.ndarray, rng, noise=0.004) -> np.ndarray:
    """A hand that reaches from the camera's side in a straight line, holds, follows `move`, holds,
    leaves sideways; with noise on every frame."""
    start, end = move[0], move[-1]
    reach = start + np.linspace(1, 0, 15)[:, None] * np.array([0.25, -0.30, -0.35])
    leave = end + np.linspace(0, 1, 12)[:, None] * np.array([-0.35, 0.1, -0.3])
    path = np.concatenate([reach, np.repeat(start[None], 4, 0), move, np.repeat(end[None], 4, 0), leave])
    return path + rng.normal(0, noise, path.shape)


def _door(axis, pivot, radius, swing_deg, n=30):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    e1 = np.cross(axis, [0.0, 0.0, 1.0] if abs(axis[2]) < 0.9 else [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    th = np.deg2rad(swing_deg) * np.linspace(0, 1, n) ** 2 * (3 - 2 * np.linspace(0, 1, n))
    return pivot + radius * (np.cos(th)[:, None] * e1 + np.sin(th)[:, None] * e2), th


@pytest.mark.parametrize("seed", range(5))
def test_door_from_the_hand_alone(seed):
    rng = np.random.default_rng(seed)
    axis = np.array([0.1, 0.05, 1.0]) / np.linalg.norm([0.1, 0.05, 1.0])
    pivot = np.array([0.4, 1.2, 0.9])
    move, th = _door(axis, pivot, 0.45, 70)
    est = joint_from_hand(_reach_move_leave(move, rng), tol=0.015, min_travel=0.05, min_swing=np.deg2rad(8))
    assert est is not None and est.type == REVOLUTE
    assert np.degrees(axis_angle_error(est.axis, axis)) < 4.0
    # the origin lies on the true axis line
    r = est.origin - pivot
    assert np.linalg.norm(r - (r @ axis) * axis) < 0.03
    assert est.theta_range[1] == pytest.approx(np.deg2rad(70), abs=np.deg2rad(6))


@pytest.mark.parametrize("seed", range(5))
def test_drawer_from_the_hand_alone(seed):
    rng = np.random.default_rng(seed)
    d = np.array([0.0, -1.0, 0.05]) / np.linalg.norm([0.0, -1.0, 0.05])
    move = np.array([0.3, 1.5, 0.6]) + np.linspace(0, 0.3, 28)[:, None] * d
    est = joint_from_hand(_reach_move_leave(move, rng), tol=0.015, min_travel=0.05, min_swing=np.deg2rad(8))
    assert est is not None and est.type == PRISMATIC
    assert np.degrees(axis_angle_error(est.axis, d)) < 4.0
    assert est.axis @ d > 0  # opening is positive θ
    assert est.theta_range[1] == pytest.approx(0.3, abs=0.03)


def test_a_hand_that_does_not_move_a_part_gives_nothing():
    rng = np.random.default_rng(0)
    still = np.array([0.3, 1.5, 0.6]) + rng.normal(0, 0.004, (60, 3))
    assert joint_from_hand(still, tol=0.015, min_travel=0.05, min_swing=np.deg2rad(8)) is None
    assert joint_from_hand(np.full((40, 3), np.nan), tol=0.015, min_travel=0.05, min_swing=0.1) is None


def test_hand_point_is_the_median_of_the_hand_in_the_world():
    K = np.array([[500.0, 0, 80], [0, 500.0, 60], [0, 0, 1]])
    mask = np.zeros((120, 160), bool)
    mask[40:80, 60:100] = True
    depth = np.zeros((120, 160), np.uint16)
    depth[mask] = 1000
    depth[40:42, 60:100] = 3000  # a few background pixels at the mask's edge do not move the median
    T_wc = np.eye(4)
    T_wc[:3, 3] = [1.0, 2.0, 3.0]
    p = hand_point(mask, depth, K, T_wc, 0.25, 4.0)
    assert np.allclose(p, [1.0 + (79.5 - 80) / 500, 2.0 + (59.5 - 60) / 500, 4.0], atol=2e-3)
    depth[:] = 0
    assert np.isnan(hand_point(mask, depth, K, T_wc, 0.25, 4.0)).all()


def test_a_segment_without_depth_on_its_part_gets_the_hands_joint():
    """The part's tracks have no 3-D point (a dark front): the segment's result is the joint the hand
    traces, marked as from the hand; with the hand cue off it fails and says why."""
    from estimator.backend import SegmentEstimator
    from estimator.config import GraphConfig
    from estimator.types import Evidence, Failure, WorldTracks

    rng = np.random.default_rng(7)
    d = np.array([0.0, -1.0, 0.0])
    hand = _reach_move_leave(np.array([0.3, 1.5, 0.6]) + np.linspace(0, 0.3, 28)[:, None] * d, rng)
    T, N = len(hand), 20
    tracks = WorldTracks(0, np.arange(T), np.full((T, N, 3), np.nan), np.zeros((T, N), bool), np.arange(N),
                         np.ones(N, bool), hand)
    res = SegmentEstimator(GraphConfig(), 0).finalize(tracks)
    assert res.status == "ok" and res.evidence is Evidence.HAND and res.to_json()["evidence"] == "hand"
    assert res.joint.type == PRISMATIC and np.degrees(axis_angle_error(res.joint.axis, d)) < 4.0
    off = SegmentEstimator(GraphConfig(hand_cue=False), 0).finalize(tracks)
    assert off.joint is None and off.failure is Failure.NO_DEPTH and off.to_json()["failure"] == "no_depth"
    still = SegmentEstimator(GraphConfig(), 0).finalize(
        WorldTracks(0, np.arange(T), tracks.p_w, tracks.visible, np.arange(N), np.ones(N, bool),
                    np.full((T, 3), 0.5) + rng.normal(0, 0.003, (T, 3))))
    assert still.joint is None and still.failure is Failure.NO_DEPTH
    assert "the hand's trajectory traces no joint either" in still.status
