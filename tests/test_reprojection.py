"""Reprojection factors: the part's pose from pixels without depth (Jacobian, triangulation, the rest
plane), and a door whose face has no depth recovered from its pixels and its handle."""

import numpy as np
import pytest

from estimator.backend.refine import refine_segment
from estimator.backend.reprojection import jacobian, on_plane, project, solve_pose, triangulate
from estimator.config import GraphConfig
from estimator.geometry import make_T, se3_exp, so3_exp, so3_log
from estimator.metrics import axis_angle_error, axis_distance
from estimator.types import REVOLUTE, WorldTracks

K = np.array([[525.0, 0.0, 319.5], [0.0, 525.0, 239.5], [0.0, 0.0, 1.0]])


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """T_wc of a camera at `eye` looking at `target` (OpenCV axes: x right, y down, z forward)."""
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    return make_T(np.column_stack([x, np.cross(z, x), z]), np.asarray(eye, float))


def test_the_jacobian_matches_finite_differences():
    rng = np.random.default_rng(0)
    Z = se3_exp(rng.normal(0, 0.3, 6))
    P = rng.uniform(-0.3, 0.3, (5, 3))
    c = np.array([0.1, 0.2, 1.5])
    T_cw = np.linalg.inv(look_at(np.array([0.0, -1.0, 1.0]), c))
    uv, p_c = project(Z, P, c, T_cw, K)
    J = jacobian(Z, P, p_c, T_cw, K)
    eps = 1e-6
    for i in range(6):
        d = np.zeros(6)
        d[i] = eps
        D = np.eye(4)
        D[:3, :3], D[:3, 3] = so3_exp(d[:3]), d[3:]
        uv2, _ = project(Z @ D, P, c, T_cw, K)
        np.testing.assert_allclose((uv2 - uv) / eps, J[:, :, i], rtol=1e-4, atol=1e-3)


def test_a_landmark_is_triangulated_from_moving_part_poses_and_met_on_its_plane():
    rng = np.random.default_rng(1)
    c = np.array([0.0, 0.0, 0.8])
    P = np.array([0.05, -0.2, 0.1])
    Zs = np.array([se3_exp(np.concatenate([[0, 0, a], [0.0, 0.0, 0.0]])) for a in np.linspace(0, 1.0, 6)])
    T_wcs = np.array([look_at(np.array([-1.5, 0.1 * k, 1.0]), c) for k in range(6)])
    T_cws = np.linalg.inv(T_wcs)
    u = np.array([project(Z, P[None], c, T_cw, K)[0][0] for Z, T_cw in zip(Zs, T_cws, strict=True)])
    np.testing.assert_allclose(triangulate(Zs, T_cws, K, c, u), P, atol=1e-9)
    assert np.all(np.isnan(triangulate(Zs[:1], T_cws[:1], K, c, u[:1])))
    # the ray of a pixel meets the plane x = 0.3 (normal towards the camera at x = -1.5) on it
    p_w = on_plane(rng.uniform(100, 500, (4, 2)), T_wcs[0], K, np.array([-1.0, 0.0, 0.0, 0.3]))
    np.testing.assert_allclose(p_w[:, 0], 0.3)


def test_a_pose_is_recovered_from_pixels_alone():
    rng = np.random.default_rng(2)
    c = np.array([0.0, 0.0, 1.0])
    P = rng.uniform(-0.25, 0.25, (12, 3))
    Z_true = se3_exp(np.array([0.05, -0.1, 0.3, 0.04, -0.02, 0.03]))
    T_cw = np.linalg.inv(look_at(np.array([-1.4, -0.3, 1.3]), c))
    u = project(Z_true, P, c, T_cw, K)[0] + rng.normal(0, 0.3, (12, 2))
    Z, Lam, e, w = solve_pose(np.eye(4), c, T_cw, K, 0.5, P, u)
    assert np.degrees(np.linalg.norm(so3_log(Z[:3, :3] @ Z_true[:3, :3].T))) < 0.5
    assert np.linalg.norm(Z[:3, 3] - Z_true[:3, 3]) < 0.005
    assert np.all(e < 2.0) and np.all(np.linalg.eigvalsh(Lam) > 0)


def _door_without_depth_on_its_face(rng, frames=40, swing_deg=60.0):
    """A door hinged about the world's z at (0, 0.3), its leaf in the face x = 0 along −y, opening
    towards a camera at x ≈ −1.5 that drifts sideways. Its face (a 5 × 4 grid) is tracked in the image
    and has no depth anywhere; its handle, five points on a vertical bar 4 cm in front of the leaf's
    free edge, has depth in every frame."""
    hinge = np.array([0.0, 0.3, 0.0])
    ys, zs = np.meshgrid(np.linspace(0.05, 0.45, 5), np.linspace(0.55, 1.15, 4))
    face = np.column_stack([np.zeros(ys.size), -ys.ravel(), zs.ravel()])
    handle = np.column_stack([np.full(5, -0.04), np.full(5, -0.45), np.linspace(0.75, 0.95, 5)])
    P = np.vstack([face, handle])  # relative to the hinge
    n_face = len(face)
    th = np.radians(swing_deg) * np.linspace(0, 1, frames) ** 2 * (3 - 2 * np.linspace(0, 1, frames))
    T = frames
    p_w = np.full((T, len(P), 3), np.nan)
    uv = np.full((T, len(P), 2), np.nan)
    T_wc = np.zeros((T, 4, 4))
    for t in range(T):
        T_wc[t] = look_at(np.array([-1.5, 0.2 * t / T - 0.1, 1.1]), np.array([0.0, 0.0, 0.8]))
        R = so3_exp(np.array([0.0, 0.0, -th[t]]))  # the free edge (−y) swings towards −x
        X = P @ R.T + hinge
        uv[t] = project(np.eye(4), X, np.zeros(3), np.linalg.inv(T_wc[t]), K)[0] + rng.normal(0, 0.3, (len(P), 2))
        p_w[t, n_face:] = X[n_face:] + rng.normal(0, 0.003, (len(P) - n_face, 3))
    visible = np.zeros((T, len(P)), bool)
    visible[:, n_face:] = True
    tracks = WorldTracks(0, np.arange(T), p_w, visible, np.arange(len(P)), np.ones(len(P), bool),
                         face=np.array([-1.0, 0.0, 0.0, 0.0]), uv=uv, T_wc=T_wc, K=K)
    return tracks, hinge, np.array([0.0, 0.0, 1.0])


@pytest.mark.parametrize("seed", range(3))
def test_a_door_with_no_depth_on_its_face_is_recovered_from_its_pixels(seed):
    tracks, hinge, axis = _door_without_depth_on_its_face(np.random.default_rng(seed))
    joint, n_tracks, failure, reason = refine_segment(tracks, GraphConfig())
    assert failure is None and joint.type == REVOLUTE, reason
    assert np.degrees(axis_angle_error(joint.axis, axis)) < 2.0
    assert axis_distance(joint.origin, joint.axis, hinge, axis) < 0.03
    assert np.degrees(np.ptp(joint.thetas)) == pytest.approx(60.0, abs=4.0)
    # the handle alone, a line of points, leaves the door's turn unfixed: no estimate
    alone = WorldTracks(0, tracks.frames, tracks.p_w, tracks.visible, tracks.track_ids, tracks.dynamic,
                        face=tracks.face)
    assert refine_segment(alone, GraphConfig())[0] is None
