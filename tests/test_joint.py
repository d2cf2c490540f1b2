"""Pose-level articulation estimation (`fit_poses`): exact recovery, noise, model selection, real door."""

from pathlib import Path

import numpy as np
import pytest

from estimator import fit_poses
from estimator.geometry import make_T, se3_exp, so3_exp, so3_log
from estimator.graph import motion
from estimator.joint import closed_form, line_frame
from estimator.metrics import axis_angle_error, axis_distance
from estimator.types import PRISMATIC, REVOLUTE

DOOR = Path(__file__).resolve().parents[2] / "shared" / "data" / "sturm-articulation" / "door.txt"


def random_problem(rng, kind, M, rot_noise=0.0, t_noise=0.0):
    """Part poses T_wp = exp(ξθ_m)·B in a random world frame: axis anywhere within 2 m, random base
    orientation, openings from 15° / 8 cm up."""
    a = rng.normal(size=3)
    a /= np.linalg.norm(a)
    q = rng.uniform(-2, 2, 3)
    hi = np.deg2rad(rng.uniform(15, 90)) if kind == REVOLUTE else rng.uniform(0.08, 0.5)
    s = np.linspace(0, 1, M)
    th = hi * (0.5 - 0.5 * np.cos(np.pi * s))
    B = make_T(so3_exp(rng.normal(size=3)), q + rng.normal(size=3) * 0.4)
    T = motion(kind, a, q, th) @ B
    if rot_noise or t_noise:
        T = np.array([t @ se3_exp(np.concatenate([rng.normal(size=3) * rot_noise,
                                                  rng.normal(size=3) * t_noise])) for t in T])
    return T, a, q, th


def _errors(kind, j, a, q):
    ae = axis_angle_error(j.axis, a)
    d = axis_distance(j.origin, j.axis, q, a) if kind == REVOLUTE else 0.0
    return ae, d


def _sweep(n, rot_noise, t_noise, seed):
    rng = np.random.default_rng(seed)
    out = {REVOLUTE: [], PRISMATIC: []}
    for _ in range(n):
        for kind in out:
            T, a, q, _ = random_problem(rng, kind, int(rng.integers(10, 101)), rot_noise, t_noise)
            j = fit_poses(T)
            out[kind].append((j.type == kind, *_errors(kind, j, a, q)))
    return {k: np.array(v) for k, v in out.items()}


def test_noise_free_random_problems_exact():
    res = _sweep(6, 0.0, 0.0, seed=0)
    for kind, r in res.items():
        assert r[:, 0].all(), kind
        assert r[:, 1].max() < 1e-4, (kind, r[:, 1].max())
        assert r[:, 2].max() < 1e-4, (kind, r[:, 2].max())


@pytest.mark.slow
def test_noise_free_random_problems_exact_many():
    res = _sweep(50, 0.0, 0.0, seed=10)
    for kind, r in res.items():
        assert r[:, 0].all(), kind
        assert r[:, 1].max() < 1e-4 and r[:, 2].max() < 1e-4, kind


def test_pose_noise_small_sweep():
    res = _sweep(8, np.deg2rad(2.0), 0.005, seed=1)
    for kind, r in res.items():
        assert r[:, 0].mean() >= 0.85, kind
        assert np.degrees(np.median(r[:, 1])) < 3.0, kind
    assert np.median(res[REVOLUTE][:, 2]) < 0.02


@pytest.mark.slow
def test_pose_noise_type_accuracy_and_errors():
    """2° / 5 mm per pose: type accuracy ≥ 0.95 per type; median axis error and origin distance."""
    res = _sweep(100, np.deg2rad(2.0), 0.005, seed=2)
    for kind, r in res.items():
        assert r[:, 0].mean() >= 0.95, (kind, r[:, 0].mean())
        assert np.degrees(np.median(r[:, 1])) < 2.0, kind
    assert np.median(res[REVOLUTE][:, 2]) < 0.01


def test_thetas_are_relative_to_first_pose_and_signed_positive():
    rng = np.random.default_rng(5)
    T, a, q, th = random_problem(rng, REVOLUTE, 30)
    j = fit_poses(T)
    assert j.thetas[0] == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(j.thetas, th, atol=1e-6)  # the largest |θ| is made positive
    assert j.theta_range[1] == pytest.approx(th.max(), abs=1e-6)
    # twist (ω, v) describes the same axis: ω = axis, v = −ω × origin
    np.testing.assert_allclose(j.twist[:3], j.axis)
    np.testing.assert_allclose(j.twist[3:], -np.cross(j.axis, j.origin), atol=1e-12)
    assert np.isfinite(j.axis_sigma_deg) and j.axis_sigma_deg >= 0


def test_origin_is_nearest_the_first_pose():
    rng = np.random.default_rng(6)
    T, a, q, th = random_problem(rng, REVOLUTE, 20)
    j = fit_poses(T)
    assert abs(np.dot(j.origin - T[0, :3, 3], j.axis)) < 1e-6


def test_prismatic_twist_and_thetas_in_metres():
    rng = np.random.default_rng(7)
    T, a, q, th = random_problem(rng, PRISMATIC, 25)
    j = fit_poses(T)
    assert j.type == PRISMATIC
    np.testing.assert_allclose(j.twist[:3], 0.0)
    np.testing.assert_allclose(j.thetas, th, atol=1e-7)


def test_closed_form_is_exact_on_noise_free_revolute():
    rng = np.random.default_rng(8)
    T, a, q, th = random_problem(rng, REVOLUTE, 15)
    L, B, th0 = closed_form(REVOLUTE, T, 0, T[0, :3, 3])
    assert axis_angle_error(L[:3, 2], a) < 1e-8
    assert axis_distance(L[:3, 3], L[:3, 2], q, a) < 1e-8
    np.testing.assert_allclose(np.abs(th0), th, atol=1e-8)


def test_line_frame():
    L = line_frame(np.array([0, 0, 2.0]), np.array([1.0, 2, 3]))
    np.testing.assert_allclose(L[:3, 2], [0, 0, 1])
    np.testing.assert_allclose(L[:3, :3] @ L[:3, :3].T, np.eye(3), atol=1e-12)


def test_bad_input_raises_value_error():
    with pytest.raises(ValueError, match="at least"):
        fit_poses(np.tile(np.eye(4), (2, 1, 1)))
    with pytest.raises(ValueError, match="do not move"):
        fit_poses(np.tile(np.eye(4), (10, 1, 1)))
    with pytest.raises(ValueError, match=r"\(N,4,4\)"):
        fit_poses(np.zeros((5, 3, 3)))
    bad = np.tile(np.eye(4), (5, 1, 1))
    bad[2, 0, 3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        fit_poses(bad)


def _read_door():
    from streamer.commands.fit_poses import read_sturm

    return read_sturm(DOOR)


@pytest.mark.skipif(not DOOR.exists(), reason="shared Sturm door data not present")
def test_real_door_is_revolute_with_axis_of_its_rotations():
    T = _read_door()
    j = fit_poses(T)
    assert j.type == REVOLUTE
    # The orientations alone: the rotation axis of the relative rotations (largest-angle ones).
    r = np.array([so3_log(R @ T[0, :3, :3].T) for R in T[:, :3, :3]])
    big = np.linalg.norm(r, axis=1) > np.deg2rad(20)
    w = np.linalg.svd(r[big], full_matrices=False)[2][0]
    assert np.degrees(axis_angle_error(j.axis, w)) < 5.0
    assert np.degrees(j.theta_range[1] - j.theta_range[0]) > 45  # the door really opens


def test_a_revolute_fit_that_barely_swings_yields_to_the_prismatic_one():
    from estimator.graph import JointParams
    from estimator.joint import ModelFit, num_params, select

    M = 30
    frames = np.arange(M)

    def fits(swing_deg, rho2_rev, rho2_pri):
        rev = JointParams(REVOLUTE, np.eye(4), None, np.eye(4), frames, np.radians(np.linspace(0, swing_deg, M)))
        pri = JointParams(PRISMATIC, None, np.array([1.0, 0, 0]), np.eye(4), frames, np.linspace(0, 0.2, M))
        return {REVOLUTE: ModelFit(REVOLUTE, rev, rho2_rev, num_params(REVOLUTE, M)),
                PRISMATIC: ModelFit(PRISMATIC, pri, rho2_pri, num_params(PRISMATIC, M))}

    n = 3000.0
    assert select(fits(8.0, 100.0, 130.0), n) == REVOLUTE  # BIC alone: revolute by 30 − 2·ln n
    assert select(fits(8.0, 100.0, 130.0), n, np.radians(12.0)) == PRISMATIC  # a wide arc of 8°
    assert select(fits(40.0, 100.0, 130.0), n, np.radians(12.0)) == REVOLUTE  # a door's swing
    assert select(fits(8.0, 200.0, 130.0), n, np.radians(12.0)) == PRISMATIC  # BIC already prismatic
    one = fits(8.0, 100.0, 130.0)
    del one[PRISMATIC]
    assert select(one, n, np.radians(12.0)) == REVOLUTE  # nothing to yield to


def _arc_and_line(radius, swing_deg, rho2_line, M=30):
    """A revolute fit (χ² 100) swinging `swing_deg` about a vertical axis `radius` from the origin, and a
    prismatic one (χ² `rho2_line`), over M frames."""
    from estimator.graph import JointParams
    from estimator.joint import ModelFit, num_params

    frames = np.arange(M)
    L = line_frame(np.array([0.0, 0.0, 1.0]), np.array([radius, 0.0, 0.0]))
    rev = JointParams(REVOLUTE, L, None, np.eye(4), frames, np.radians(np.linspace(0, swing_deg, M)))
    pri = JointParams(PRISMATIC, None, np.array([1.0, 0, 0]), np.eye(4), frames, np.linspace(0, 0.2, M))
    return {REVOLUTE: ModelFit(REVOLUTE, rev, 100.0, num_params(REVOLUTE, M)),
            PRISMATIC: ModelFit(PRISMATIC, pri, rho2_line, num_params(PRISMATIC, M))}


def test_a_small_swing_about_a_near_axis_stays_revolute():
    """The swing prior is for wide arcs: a drawer's spurious rotation reads as an axis metres away (a
    26 cm pull at 6° puts it 2.5 m off), a flap's hinge lies on the flap (0.6 m from its tracked
    points). Under `swing_radius` 1 m the flap's 6° stays revolute, the drawer's becomes prismatic;
    without the exemption both yield."""
    from estimator.joint import select

    def fits(radius, swing_deg=6.0):
        return _arc_and_line(radius, swing_deg, rho2_line=130.0)

    n, centre, min_swing = 3000.0, np.zeros(3), np.radians(8.0)
    assert select(fits(0.6), n, min_swing, centre=centre, swing_radius=1.0) == REVOLUTE  # the flap
    assert select(fits(2.5), n, min_swing, centre=centre, swing_radius=1.0) == PRISMATIC  # the drawer
    assert select(fits(0.6), n, min_swing, centre=centre, swing_radius=0.0) == PRISMATIC  # no exemption
    assert select(fits(0.6), n, min_swing, centre=None, swing_radius=1.0) == PRISMATIC  # no centre to measure from
    assert select(fits(2.5, swing_deg=30.0), n, min_swing, centre=centre, swing_radius=1.0) == REVOLUTE  # a real swing


def test_revolute_radius_is_the_distance_from_the_axis_line():
    """The near-axis exemption measures the centre's distance from the axis line (not from the
    line's reference point): 1.75 m off a vertical axis, 0 anywhere along it."""
    from estimator.graph import JointParams
    from estimator.joint import revolute_radius

    M = 30
    L = line_frame(np.array([0.0, 0.0, 1.0]), np.array([1.75, 0.0, 0.7]))  # vertical axis
    rev = JointParams(REVOLUTE, L, None, np.eye(4), np.arange(M), np.radians(np.linspace(0, 30.0, M)))
    assert revolute_radius(rev, np.zeros(3)) == pytest.approx(1.75)
    assert revolute_radius(rev, np.array([1.75, 0.0, -3.0])) == pytest.approx(0.0)


def test_an_axis_further_than_any_furniture_part_is_wide_is_a_drawers_pull():
    """A drawer whose tracks drift sideways reads as a 10° arc about an axis 1.9 m away; a door's
    tracked points lie within its width of the hinge. Past `max_radius` the fit is prismatic whatever
    the swing; within it, and without the limit, the swing prior and BIC decide as before."""
    from estimator.joint import select

    def fits(radius, swing_deg):
        return _arc_and_line(radius, swing_deg, rho2_line=300.0)

    n, centre, min_swing = 3000.0, np.zeros(3), np.radians(8.0)
    kw = dict(centre=centre, swing_radius=1.0)
    assert select(fits(1.9, 10.9), n, min_swing, **kw, max_radius=1.5) == PRISMATIC  # the drifting drawer
    assert select(fits(1.9, 10.9), n, min_swing, **kw) == REVOLUTE  # no limit: BIC and the swing prior
    assert select(fits(0.9, 60.0), n, min_swing, **kw, max_radius=1.5) == REVOLUTE  # a wide door
    assert select(fits(1.9, 10.9), n, min_swing, max_radius=1.5) == REVOLUTE  # no centre: no radius known


def test_the_hand_decides_a_small_swing_where_it_tells():
    """Under the swing prior the hand's grasp point, where it tells (estimator.handcue.followed_by_hand),
    decides in place of the axis' distance: a drawer pulled on along its line yields, even with the axis
    0.6 m away; a door swung on stays revolute, even with the axis 2.5 m away. A real swing is not asked."""
    from estimator.joint import select

    def fits(radius, swing_deg=6.0):
        return _arc_and_line(radius, swing_deg, rho2_line=130.0)

    n, centre, min_swing = 3000.0, np.zeros(3), np.radians(8.0)
    assert select(fits(0.6), n, min_swing, centre=centre, swing_radius=1.0, hand=PRISMATIC) == PRISMATIC
    assert select(fits(2.5), n, min_swing, centre=centre, swing_radius=1.0, hand=REVOLUTE) == REVOLUTE
    assert select(fits(0.6), n, min_swing, centre=centre, swing_radius=1.0, hand=None) == REVOLUTE
    assert select(fits(0.6, swing_deg=30.0), n, min_swing, centre=centre, swing_radius=1.0,
                  hand=PRISMATIC) == REVOLUTE
