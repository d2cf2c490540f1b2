"""The hand cue: a joint from the hand's 3-D trajectory (reach, grasp, move with the part, leave)."""

import numpy as np
import pytest

from estimator.handcue import (
    _hinge_across,
    carried_by_hand,
    followed_by_hand,
    grasp_face,
    hand_joint_if_lost,
    hand_point,
    joint_from_hand,
    rest_plane,
)
from estimator.metrics import axis_angle_error
from estimator.types import PRISMATIC, REVOLUTE, JointEstimate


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


def _door_points(pivot, theta, n, rng):
    """(T, n, 3) points on a door turning by theta (T,) about the vertical axis through pivot, 2 mm noise."""
    p0 = pivot + np.column_stack([rng.uniform(0.05, 0.4, n), np.zeros(n), rng.uniform(-0.3, 0.3, n)])
    c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
    q = p0 - pivot
    p_w = pivot + np.stack([c * q[:, 0] - s * q[:, 1], s * q[:, 0] + c * q[:, 1],
                            np.broadcast_to(q[:, 2], (len(theta), n))], axis=2)
    return p_w + rng.normal(0, 0.002, p_w.shape)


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


@pytest.mark.parametrize("seed", range(4))
def test_a_drawer_pulled_the_moment_the_hand_takes_hold(seed):
    """A hand that reaches, pulls at once without resting on the handle, then stays on it: its first
    rest is the release, and the pull lies before it, from where the reach ends."""
    rng = np.random.default_rng(seed)
    d = np.array([0.0, -1.0, 0.05]) / np.linalg.norm([0.0, -1.0, 0.05])
    handle = np.array([0.3, 1.5, 0.6])
    reach = handle + np.linspace(1, 0, 10)[:, None] * np.array([0.25, -0.30, -0.35])
    pull = handle + np.linspace(0, 0.25, 12)[1:, None] * d
    path = np.concatenate([reach, pull, np.repeat(pull[-1:], 16, 0)])
    path = path + rng.normal(0, 0.003, path.shape)
    est = joint_from_hand(path, np.deg2rad(8))
    assert est is not None and est.type == PRISMATIC
    assert np.degrees(axis_angle_error(est.axis, d)) < 3.0
    assert est.theta_range[1] == pytest.approx(0.25, abs=0.02)
    # The face was looked for around the first rest, the release: some other surface, here 20° off the
    # pull. The joint is not held to it.
    n = np.array([np.sin(np.radians(20)), -np.cos(np.radians(20)), 0.0])
    held = joint_from_hand(path, np.deg2rad(8), plane=np.append(n, -n @ handle))
    assert np.degrees(axis_angle_error(held.axis, d)) < 3.0


@pytest.mark.parametrize("seed", range(4))
def test_a_door_swung_the_moment_the_hand_takes_hold_then_left_in_a_line(seed):
    """A hand that slows at the handle without resting, swings the door through 70° at once, rests at
    the release and leaves the view in a straight line: the line from its first rest (the release) to
    its last point is the hand leaving, and the swing lies before it, from where the reach slowed."""
    rng = np.random.default_rng(seed)
    axis, pivot = np.array([0.0, 0.0, 1.0]), np.array([0.4, 1.2, 0.9])
    th = np.deg2rad(70) * np.linspace(0, 1, 12)  # at once: 5.5 cm a frame from the first
    swing = pivot + 0.45 * np.column_stack([np.cos(th), np.sin(th), np.zeros_like(th)])
    handle = swing[0]
    reach = handle + np.linspace(1, 0, 10)[:, None] * np.array([0.25, -0.30, -0.35])
    slow = handle + [0.0, 0.0, 0.006]  # the grip settles, one frame
    leave = swing[-1] + np.linspace(0, 0.35, 9)[1:, None] * np.array([0.6, -0.8, 0.0])
    path = np.concatenate([reach, [slow], swing[1:], np.repeat(swing[-1:], 6, 0), leave])
    path = path + rng.normal(0, 0.002, path.shape)
    est = joint_from_hand(path, np.deg2rad(8))
    assert est is not None and est.type == REVOLUTE
    assert np.degrees(axis_angle_error(est.axis, axis)) < 5.0
    assert np.ptp(est.thetas) == pytest.approx(np.deg2rad(70), abs=np.deg2rad(8))


@pytest.mark.parametrize("seed", range(3))
def test_tracks_that_did_not_follow_the_hand_yield_to_its_joint(seed):
    """A door swung through 70° by its handle, 0.45 m from the hinge: tracks whose joint turns it by 4°
    over the frames they pose (points on the carcass, dragged by the door's edge) did not follow it,
    and the hand's joint replaces theirs; tracks that turn it by 60° did."""
    rng = np.random.default_rng(seed)
    axis, pivot = np.array([0.0, 0.0, 1.0]), np.array([0.4, 1.2, 0.9])
    move, th = _door(axis, pivot, 0.45, 70)
    hand_w = _reach_move_leave(move, rng)
    start = 19  # the move's first row (after the reach and the hold)
    rows = np.arange(len(hand_w))

    def tracks(swing_deg, posed=None):
        posed = len(th) if posed is None else posed
        thetas = np.interp(rows, start + np.arange(posed), th[:posed] * swing_deg / 70)
        return JointEstimate(REVOLUTE, axis, pivot, np.concatenate([axis, -np.cross(axis, pivot)]), thetas)

    hand = hand_joint_if_lost(tracks(4), hand_w, rows, np.deg2rad(8))
    assert hand is not None and hand.type == REVOLUTE
    assert np.degrees(axis_angle_error(hand.axis, axis)) < 4.0
    assert hand_joint_if_lost(tracks(60), hand_w, rows, np.deg2rad(8)) is None
    # Tracks lost a quarter into the swing, right until then: over the frames they pose, they followed.
    lost_early = tracks(70, posed=8)
    assert hand_joint_if_lost(lost_early, hand_w, rows[: start + 8], np.deg2rad(8)) is None
    assert hand_joint_if_lost(lost_early, hand_w, rows, np.deg2rad(8)) is not None  # all frames: it would not


def test_a_segment_whose_tracks_did_not_follow_the_hand_gets_the_hands_joint():
    """The hand swings a door through 70°, while its tracks turn by 5° only (points beside the door,
    dragged by its edge): the segment's result is the hand's joint, marked as from the hand."""
    from estimator.backend import SegmentEstimator
    from estimator.config import GraphConfig
    from estimator.types import Evidence, WorldTracks

    rng = np.random.default_rng(3)
    axis, pivot = np.array([0.0, 0.0, 1.0]), np.array([0.4, 1.2, 0.9])
    move, th = _door(axis, pivot, 0.45, 70)
    hand = _reach_move_leave(move, rng)
    T, N, start = len(hand), 24, 19
    theta = np.interp(np.arange(T), start + np.arange(len(th)), th) * 5 / 70
    p_w = _door_points(pivot, theta, N, rng)
    tracks = WorldTracks(0, np.arange(T), p_w, np.ones((T, N), bool), np.arange(N), np.ones(N, bool), hand)
    own = SegmentEstimator(GraphConfig(hand_cue=False), 0).finalize(tracks)
    assert own.evidence is Evidence.TRACKS and np.ptp(own.joint.thetas) < np.deg2rad(8)
    res = SegmentEstimator(GraphConfig(), 0).finalize(tracks)
    assert res.evidence is Evidence.HAND and res.joint.type == REVOLUTE and res.to_json()["num_tracks"] == 0
    assert np.degrees(axis_angle_error(res.joint.axis, axis)) < 4.0
    assert np.ptp(res.joint.thetas) == pytest.approx(np.deg2rad(70), abs=np.deg2rad(8))


@pytest.mark.parametrize("seed", range(3))
def test_the_hand_carries_theta_on_after_the_tracks_are_lost(seed):
    """Tracks lost a quarter into a door's 70° swing, their joint right: θ is held at ~17° there. The
    hand carries it on to the end of the swing, and not through its reach away after letting go; tracks
    whose axis is 25° off cannot be followed by the hand far, and are carried no further than the swing."""
    rng = np.random.default_rng(seed)
    axis, pivot = np.array([0.0, 0.0, 1.0]), np.array([0.4, 1.2, 0.9])
    move, th = _door(axis, pivot, 0.45, 70)
    hand_w = _reach_move_leave(move, rng)
    start, posed = 19, 8  # the move's first row; frames of the move the tracks pose
    rows = np.arange(start + posed)
    thetas = np.interp(np.arange(len(hand_w)), start + np.arange(posed), th[:posed])
    joint = JointEstimate(REVOLUTE, axis, pivot, np.concatenate([axis, -np.cross(axis, pivot)]), thetas)
    carried = carried_by_hand(joint, hand_w, rows).thetas
    assert np.ptp(thetas) < np.deg2rad(20)
    assert np.ptp(carried) == pytest.approx(np.deg2rad(70), abs=np.deg2rad(5))
    assert np.allclose(carried[rows], thetas[rows])  # the frames the tracks pose keep their θ
    assert carried[-1] == pytest.approx(np.deg2rad(70), abs=np.deg2rad(5))  # held after the release
    tilted = np.array([np.sin(np.radians(25)), 0.0, np.cos(np.radians(25))])
    off = JointEstimate(REVOLUTE, tilted, pivot, np.concatenate([tilted, -np.cross(tilted, pivot)]), thetas)
    assert np.ptp(carried_by_hand(off, hand_w, rows).thetas) < np.deg2rad(70)


def test_a_drawer_left_along_its_pull_is_not_carried_past_the_release():
    """A drawer pulled 0.3 m, its tracks lost after 0.1 m; the hand lets go and goes back along the pull
    line: θ follows the pull to 0.3 m and stops at the release rest, not with the hand going back."""
    rng = np.random.default_rng(0)
    d = np.array([0.0, -1.0, 0.0])
    handle = np.array([0.3, 1.5, 0.6])
    move = handle + np.linspace(0, 0.3, 28)[:, None] * d
    reach = handle + np.linspace(1, 0, 15)[:, None] * np.array([0.25, -0.30, -0.35])
    back = move[-1] - np.linspace(0, 0.25, 12)[:, None] * d
    hand_w = np.concatenate([reach, np.repeat(handle[None], 4, 0), move, np.repeat(move[-1:], 6, 0), back])
    hand_w = hand_w + rng.normal(0, 0.003, hand_w.shape)
    start = 19
    rows = np.arange(start + 10)
    thetas = np.interp(np.arange(len(hand_w)), start + np.arange(10), np.linspace(0, 0.3, 28)[:10])
    joint = JointEstimate(PRISMATIC, d, handle, np.concatenate([np.zeros(3), d]), thetas)
    carried = carried_by_hand(joint, hand_w, rows).thetas
    assert np.ptp(carried) == pytest.approx(0.3, abs=0.02)
    assert carried[-1] == pytest.approx(0.3, abs=0.02)


@pytest.mark.parametrize("seed", range(3))
def test_tracks_found_once_the_slide_is_under_way_are_carried_back_to_the_grasp(seed):
    """A sliding panel pushed 0.4 m whose tracks are found only after 0.25 m (its anchor there): θ is
    carried back by the hand to where it took hold."""
    rng = np.random.default_rng(seed)
    d = np.array([1.0, 0.0, 0.0])
    handle = np.array([0.3, 1.5, 0.6])
    slide = np.linspace(0, 0.4, 28)
    hand_w = _reach_move_leave(handle + slide[:, None] * d, rng, noise=0.003)
    start, found = 19, 17  # the move's first row; its frame where the tracks are found
    rows = np.arange(start + found, start + len(slide))
    thetas = np.interp(np.arange(len(hand_w)), rows, slide[found:] - slide[found])
    joint = JointEstimate(PRISMATIC, d, handle, np.concatenate([np.zeros(3), d]), thetas)
    carried = carried_by_hand(joint, hand_w, rows)
    assert np.ptp(thetas) < 0.2
    assert np.ptp(carried.thetas) == pytest.approx(0.4, abs=0.02)
    # θ stays 0 where the tracks were found (the anchor), and opening positive: it was 0.25 m back.
    assert carried.axis @ d == pytest.approx(1.0) and carried.thetas[0] == pytest.approx(-0.25, abs=0.02)


def _both_models(pivot, radius, d, handle, posed_rows, thetas_arc):
    """A revolute joint about the vertical axis through `pivot` and a prismatic one along `d` from
    `handle`, both posed on `posed_rows` and moving the handle alike there: the two readings of a short
    pull with a few degrees of rotation in it."""
    axis = np.array([0.0, 0.0, 1.0])
    rev = JointEstimate(REVOLUTE, axis, pivot, np.concatenate([axis, -np.cross(axis, pivot)]), thetas_arc,
                        posed=posed_rows)
    pri = JointEstimate(PRISMATIC, d, handle, np.concatenate([np.zeros(3), d]), thetas_arc * radius,
                        posed=posed_rows)
    return {REVOLUTE: rev, PRISMATIC: pri}


@pytest.mark.parametrize("seed", range(3))
def test_the_hand_tells_a_drawers_short_pull_from_a_doors_small_swing(seed):
    """Tracks lost after the first 7° of a door's swing about a hinge 0.5 m away, or after as far along a
    drawer's pull (5.8 cm): either reads as both. A hand that pulls on 0.5 m in a line keeps to the
    line and leaves the circle; one that swings on through 60° keeps to the circle; one that stops
    where the tracks did tells neither."""
    rng = np.random.default_rng(seed)
    radius, start, posed = 0.5, 19, 7
    axis, pivot = np.array([0.0, 0.0, 1.0]), np.array([0.4, 1.2, 0.9])
    move, th = _door(axis, pivot, radius, 60)
    d = (move[1] - move[0]) / np.linalg.norm(move[1] - move[0])  # the swing's tangent at the handle
    rows = start + np.arange(posed)
    swing = _reach_move_leave(move, rng, noise=0.003)
    pull = _reach_move_leave(move[0] + radius * th[:, None] * d, rng, noise=0.003)
    stop = _reach_move_leave(move[:posed], rng, noise=0.003)
    for hand_w, kind in ((pull, PRISMATIC), (swing, REVOLUTE), (stop, None)):
        thetas = np.interp(np.arange(len(hand_w)), rows, th[:posed])
        joints = {REVOLUTE: JointEstimate(REVOLUTE, axis, pivot, np.concatenate([axis, -np.cross(axis, pivot)]),
                                          thetas, posed=rows),
                  PRISMATIC: JointEstimate(PRISMATIC, d, move[0], np.concatenate([np.zeros(3), d]),
                                           radius * thetas, posed=rows)}
        assert np.degrees(np.ptp(thetas)) < 8.0
        assert followed_by_hand(joints, hand_w) == kind


def test_a_segment_whose_tracks_are_lost_mid_swing_gets_its_range_from_the_hand():
    """A door swung through 70° whose tracks are lost after 25° (its face turned from the camera): the
    axis stays the tracks', the result's θ range is the whole swing."""
    from estimator.backend import SegmentEstimator
    from estimator.config import GraphConfig
    from estimator.types import Evidence, WorldTracks

    rng = np.random.default_rng(5)
    axis, pivot = np.array([0.0, 0.0, 1.0]), np.array([0.4, 1.2, 0.9])
    move, th = _door(axis, pivot, 0.45, 70)
    hand = _reach_move_leave(move, rng)
    T, N, start = len(hand), 24, 19
    theta = np.interp(np.arange(T), start + np.arange(len(th)), th)
    p_w = _door_points(pivot, theta, N, rng)
    visible = np.ones((T, N), bool)
    visible[theta > np.deg2rad(25)] = False
    p_w[~visible] = np.nan
    tracks = WorldTracks(0, np.arange(T), p_w, visible, np.arange(N), np.ones(N, bool), hand)
    own = SegmentEstimator(GraphConfig(hand_cue=False), 0).finalize(tracks)
    assert np.ptp(own.joint.thetas) < np.deg2rad(30)
    assert own.joint.posed.max() < start + len(th)
    res = SegmentEstimator(GraphConfig(), 0).finalize(tracks)
    assert res.evidence is Evidence.TRACKS and res.joint.type == REVOLUTE
    assert np.degrees(axis_angle_error(res.joint.axis, own.joint.axis)) < 1e-6
    assert np.ptp(res.joint.thetas) == pytest.approx(np.deg2rad(70), abs=np.deg2rad(6))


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


def _face_depth(n_c, p0_c, K, shape, hole=None):
    """Depth (mm) of the plane n·p = n·p0 in the camera, with no depth inside `hole` (v0, v1, u0, u1)."""
    H, W = shape
    v, u = np.mgrid[0:H, 0:W]
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones((H, W))], axis=-1)
    z = (n_c @ p0_c) / (rays @ n_c)
    depth = np.round(z * 1000).astype(np.uint16)
    if hole is not None:
        depth[hole[0]:hole[1], hole[2]:hole[3]] = 0
    return depth


def test_the_face_is_found_around_a_front_without_depth():
    """A dark front returns no depth: the plane of the cabinet around it is the part's rest plane,
    in the world, its normal towards the camera."""
    K = np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]])
    n_c = np.array([0.2, -0.1, -1.0]) / np.linalg.norm([0.2, -0.1, -1.0])
    p0_c = np.array([0.0, 0.0, 1.2])
    depth = _face_depth(n_c, p0_c, K, (240, 320), hole=(70, 170, 100, 220))  # the front: 40 x 33 cm
    T_wc = np.eye(4)
    T_wc[:3, :3] = np.array([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]])  # a camera looking along +x
    T_wc[:3, 3] = [0.5, 1.0, 1.4]
    p_w = T_wc[:3, :3] @ p0_c + T_wc[:3, 3]
    plane = rest_plane(depth, K, T_wc, p_w, 0.1, 8.0)
    assert plane is not None
    n_w = T_wc[:3, :3] @ n_c
    assert np.degrees(np.arccos(plane[:3] @ n_w)) < 0.5  # the normal, towards the camera
    assert abs(plane[:3] @ p_w + plane[3]) < 0.005  # the grasp point lies on it
    # the face comes from the segment's first frame with a pose, around where the hand first rests
    hand = np.concatenate([p_w + np.linspace(1, 0, 10)[:, None] * [0.0, 0.2, -0.3], np.repeat(p_w[None], 8, 0),
                           p_w + np.linspace(0, 0.2, 10)[:, None] * n_w])
    frames = [(depth, K, None)] + [(depth, K, T_wc)] * (len(hand) - 1)
    face = grasp_face(hand, frames, 0.1, 8.0)
    assert face is not None and np.allclose(face, plane)
    assert rest_plane(np.zeros_like(depth), K, T_wc, p_w, 0.1, 8.0) is None
    assert rest_plane(depth, K, T_wc, p_w + T_wc[:3, :3] @ [3.0, 0, 0], 0.1, 8.0) is None  # out of view


def test_a_closing_takes_the_face_from_after_the_release():
    """A dark door closed by the hand: before the grasp it stands open, its handle in the air with only
    its edge returning depth; after the release the cabinet's face surrounds the handle. The face is
    the one seen after the release."""
    K = np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]])
    T_wc = np.eye(4)
    T_wc[:3, :3] = np.array([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]])
    T_wc[:3, 3] = [0.5, 1.0, 1.4]
    closed_c = np.array([0.0, 0.0, 1.2])  # the handle, flush with the face z = 1.2
    closed = _face_depth(np.array([0.0, 0, -1]), closed_c, K, (240, 320), hole=(70, 170, 100, 220))
    # open 60° about a hinge 0.4 m to the left: the door's edge, a strip, is all that returns depth
    open_c = np.array([-0.4 + 0.4 * np.cos(np.pi / 3), 0.0, 1.2 - 0.4 * np.sin(np.pi / 3)])
    door = _face_depth(np.array([np.sin(np.pi / 3), 0, np.cos(np.pi / 3)]), open_c, K, (240, 320))
    u = int(round(K[0, 0] * open_c[0] / open_c[2] + K[0, 2]))
    opened = np.full_like(closed, 3000)
    opened[60:180, u - 8:u + 8] = door[60:180, u - 8:u + 8]

    def to_w(p_c):
        return T_wc[:3, :3] @ p_c + T_wc[:3, 3]

    p_open, p_closed = to_w(open_c), to_w(closed_c)
    arc = [to_w(np.array([-0.4 + 0.4 * np.cos(a), 0.0, 1.2 - 0.4 * np.sin(a)]))
           for a in np.linspace(np.pi / 3, 0, 12)]
    hand = np.concatenate([p_open + np.linspace(1, 0, 10)[:, None] * [0.0, 0.3, 0.2], np.repeat(p_open[None], 8, 0),
                           arc, np.repeat(p_closed[None], 8, 0),
                           p_closed + np.linspace(0, 1, 10)[1:, None] * [0.0, 0.3, 0.2]])
    moved = 10 + 8 + 6  # the door is shut from halfway through the arc on
    frames = [(opened if m < moved else closed, K, T_wc) for m in range(len(hand))]
    before = rest_plane(opened, K, T_wc, p_open, 0.1, 8.0)
    assert before is not None  # the edge alone holds a plane, the door's
    face = grasp_face(hand, frames, 0.1, 8.0)
    assert face is not None and np.allclose(face, rest_plane(closed, K, T_wc, p_closed, 0.1, 8.0))
    assert np.degrees(np.arccos(face[:3] @ (T_wc[:3, :3] @ [0.0, 0, -1]))) < 0.5


@pytest.mark.parametrize("seed", range(3))
def test_the_face_holds_a_hand_joint_that_is_close_to_it(seed):
    """The hand's path tilts the joint (its grip slides and turns); the face the part rests flush with
    does not: a drawer slides along its normal, a sliding panel within it, a hinge lies in it. An axis far
    from both keeps its own direction."""
    rng = np.random.default_rng(seed)
    n = np.array([0.0, -1.0, 0.0])
    face = np.append(n, 1.5)  # the cabinet's front at y = 1.5, facing -y
    start = np.array([0.3, 1.5, 0.6])
    tilted = np.array([0.15, -1.0, 0.1]) / np.linalg.norm([0.15, -1.0, 0.1])  # 10 deg off the normal
    hand = _reach_move_leave(start + np.linspace(0, 0.3, 28)[:, None] * tilted, rng)
    free = joint_from_hand(hand, np.deg2rad(8))
    held = joint_from_hand(hand, np.deg2rad(8), plane=face)
    assert free.type == held.type == PRISMATIC
    assert np.degrees(axis_angle_error(free.axis, n)) > 7.0
    assert np.degrees(axis_angle_error(held.axis, n)) < 1e-6 and held.axis @ tilted > 0
    assert held.theta_range[1] == pytest.approx(0.3 * (tilted @ n), abs=0.03)
    slide = np.array([1.0, -0.15, 0.0]) / np.linalg.norm([1.0, -0.15, 0.0])  # 8.5 deg out of the face
    held = joint_from_hand(_reach_move_leave(start + np.linspace(0, 0.4, 28)[:, None] * slide,
                                             np.random.default_rng(seed + 10)), np.deg2rad(8), plane=face)
    assert held.type == PRISMATIC and abs(held.axis @ n) < 1e-9  # within the face
    assert np.degrees(axis_angle_error(held.axis, [1.0, 0, 0])) < 2.0
    pivot = np.array([0.4, 1.2, 0.9])
    move, _ = _door([0.0, 0, 1], pivot, 0.45, 70)  # a door whose leaf starts along +y: its face is x = 0.4
    door_face = np.array([-1.0, 0, 0, pivot[0]])
    hand = _reach_move_leave(move, np.random.default_rng(seed))
    free = joint_from_hand(hand, np.deg2rad(8))
    held = joint_from_hand(hand, np.deg2rad(8), plane=door_face)
    assert free.type == held.type == REVOLUTE and abs(held.axis @ door_face[:3]) < 1e-9  # in the face
    assert np.degrees(axis_angle_error(held.axis, [0, 0, 1.0])) < 1.0
    far = np.array([0.0, -1.0, 1.0]) / np.sqrt(2)  # 45 deg from the normal and from the face: kept
    held = joint_from_hand(_reach_move_leave(start + np.linspace(0, 0.3, 28)[:, None] * far,
                                             np.random.default_rng(seed + 30)), np.deg2rad(8), plane=face)
    assert np.degrees(axis_angle_error(held.axis, far)) < 4.0


@pytest.mark.parametrize("seed", range(3))
def test_a_face_measured_far_off_the_pull_does_not_hold_it(seed):
    """A dark or glass front returns depth on its handle and in patches, and the plane through those can
    tilt 20° off the front, while the hand's own line keeps within a few degrees of the pull: the face
    holds only a line close to it."""
    rng = np.random.default_rng(seed)
    pull = np.array([0.0, -1.0, 0.0])
    n = np.array([0.0, -np.cos(np.radians(20)), np.sin(np.radians(20))])  # tilted 20° up
    start = np.array([0.3, 1.5, 0.6])
    face = np.append(n, 0.05 - n @ start)  # 5 cm behind the grasp point
    held = joint_from_hand(_reach_move_leave(start + np.linspace(0, 0.3, 28)[:, None] * pull, rng),
                           np.deg2rad(8), plane=face)
    assert held.type == PRISMATIC
    assert np.degrees(axis_angle_error(held.axis, pull)) < 3.0
    assert held.theta_range[1] == pytest.approx(0.3, abs=0.03)


@pytest.mark.parametrize("seed", range(3))
def test_a_hinge_is_the_direction_in_its_face_that_the_grasp_moves_across(seed):
    """A flap's hinge lies in the cabinet's face; a circle fitted freely to its handle's short, noisy
    arc can tilt far out of it. Every displacement of the grasp is perpendicular to the hinge: within
    the face, that leaves one direction, whatever the circle's tilt — also when the arc is short and
    the hand's tip slides on the handle as it turns."""
    rng = np.random.default_rng(seed)
    n = np.array([0.0, -1.0, 0.0])  # the face's normal
    move, _ = _door([1.0, 0.0, 0.0], np.array([0.3, 1.5, 0.4]), 0.4, 40)
    grasp = move + rng.normal(0, 0.003, move.shape)
    tilted = np.array([1.0, -1.3, 0.4]) / np.linalg.norm([1.0, -1.3, 0.4])  # 51 deg out of the face
    axis = _hinge_across(grasp, n, tilted)
    assert abs(axis @ n) < 1e-9 and axis @ tilted > 0
    assert np.degrees(axis_angle_error(axis, [1.0, 0.0, 0.0])) < 2.0
    assert np.degrees(axis_angle_error(axis, tilted)) > 45.0
    short, _ = _door([1.0, 0.0, 0.0], np.array([0.3, 1.5, 0.4]), 0.4, 15)  # 15 deg: nearly straight
    slide = np.linspace(0, 0.01, len(short))[:, None] * [1.0, 0.0, 0.0]  # the tip slides 1 cm along the bar
    grasp = short + slide + rng.normal(0, 0.002, short.shape)
    axis = _hinge_across(grasp, n, -tilted)
    # The slide along the hinge tilts it by at most atan(1 cm / 10 cm chord) ≈ 6° (a free circle's normal
    # on this arc is anywhere from 6° to 86° off over these seeds).
    assert axis @ tilted < 0 and np.degrees(axis_angle_error(axis, [1.0, 0.0, 0.0])) < 7.0


@pytest.mark.parametrize("seed", range(3))
def test_a_sliding_panels_grasp_bent_out_of_its_face_still_slides(seed):
    """The hand's path along a sliding panel bows out of the face (its grip rolls as it pushes), and a
    circle explains the bow better than a line; but a hinge would swing the grasp out of the face at
    least as far as along it. A lid measured on its box's front leaves that face by tan(θ/2) of its
    travel along it, and stays revolute."""
    rng = np.random.default_rng(seed)
    face = np.array([0.0, -1.0, 0.0, 1.5])  # the cabinet's front at y = 1.5, facing -y
    s = np.linspace(0, 0.4, 28)
    bow = 0.04 * (1 - ((s - 0.2) / 0.2) ** 2)  # 4 cm out of the face at mid-travel
    hand = _reach_move_leave(np.column_stack([0.3 + s, 1.5 - bow, np.full_like(s, 0.6)]), rng)
    free = joint_from_hand(hand, np.deg2rad(8))
    held = joint_from_hand(hand, np.deg2rad(8), plane=face)
    assert free.type == REVOLUTE
    assert held.type == PRISMATIC and abs(held.axis @ face[:3]) < 1e-9
    assert np.degrees(axis_angle_error(held.axis, [1.0, 0, 0])) < 2.0
    assert held.theta_range[1] == pytest.approx(0.4, abs=0.03)
    # A lid hinged along x at its box's back top edge, 0.45 m behind the front, opened by 60 deg.
    move, _ = _door([1.0, 0, 0], np.array([0.3, 1.95, 0.8]), 0.45, -60)  # its front edge rises from y = 1.5
    lid = joint_from_hand(_reach_move_leave(move, np.random.default_rng(seed + 30)), np.deg2rad(8), plane=face)
    assert lid.type == REVOLUTE
    assert np.degrees(axis_angle_error(lid.axis, [1.0, 0, 0])) < 4.0


@pytest.mark.parametrize("seed", range(3))
def test_a_drawers_grasp_bowed_across_its_pull_is_pulled_out(seed):
    """The hand's path along a drawer's pull bows sideways (its grip rolls as it pulls), and a circle
    explains the bow better than a line; but a hinge in the face would turn the grasp off the face's
    normal by half its swing. A door swung as far, measured on its face, stays revolute."""
    rng = np.random.default_rng(seed)
    face = np.array([0.0, -1.0, 0.0, 1.5])  # the cabinet's front at y = 1.5, facing -y
    s = np.linspace(0, 0.35, 28)
    bow = 0.025 * (1 - ((s - 0.175) / 0.175) ** 2)  # 2.5 cm across the pull at mid-travel
    hand = _reach_move_leave(np.column_stack([0.3 + bow, 1.5 - s, np.full_like(s, 0.6)]), rng, noise=0.002)
    free = joint_from_hand(hand, np.deg2rad(8))
    held = joint_from_hand(hand, np.deg2rad(8), plane=face)
    assert free.type == REVOLUTE
    assert held.type == PRISMATIC and np.degrees(axis_angle_error(held.axis, face[:3])) < 1e-6
    assert held.axis @ face[:3] > 0 and held.theta_range[1] == pytest.approx(0.35, abs=0.03)
    pivot = np.array([0.4, 1.2, 0.9])
    move, _ = _door([0.0, 0, 1], pivot, 0.45, 40)  # its leaf starts along +y, in the face x = 0.4
    door = joint_from_hand(_reach_move_leave(move, np.random.default_rng(seed + 30)), np.deg2rad(8),
                           plane=np.array([-1.0, 0, 0, pivot[0]]))
    assert door.type == REVOLUTE and np.degrees(axis_angle_error(door.axis, [0, 0, 1.0])) < 4.0
