"""SO(3)/SE(3) maps and Umeyama: known answers and round-trip properties."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from estimator.geometry import (
    hat,
    quat_to_R,
    se3_exp,
    se3_inv,
    se3_log,
    so3_exp,
    so3_log,
    umeyama,
    vee,
)

vec3 = st.lists(st.floats(-3.0, 3.0, allow_nan=False), min_size=3, max_size=3).map(np.array)


def test_so3_exp_known_answer():
    R = so3_exp(np.array([0.0, 0.0, np.pi / 2]))
    np.testing.assert_allclose(R @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(so3_exp(np.zeros(3)), np.eye(3))


def test_se3_exp_revolute_known_answer():
    # Rotation about the z-axis through q = (1, 0, 0): ξ = (ω, −ω×q).
    w = np.array([0.0, 0.0, 1.0])
    q = np.array([1.0, 0.0, 0.0])
    T = se3_exp(np.concatenate([w, -np.cross(w, q)]) * np.pi)
    # The point on the axis stays put; the origin goes to (2, 0, 0).
    np.testing.assert_allclose(T[:3, :3] @ q + T[:3, 3], q, atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], [2, 0, 0], atol=1e-12)


def test_se3_exp_prismatic_is_translation():
    T = se3_exp(np.array([0, 0, 0, 0.3, -0.2, 0.1]))
    np.testing.assert_allclose(T[:3, :3], np.eye(3))
    np.testing.assert_allclose(T[:3, 3], [0.3, -0.2, 0.1])


def test_hat_vee():
    w = np.array([0.1, -2.0, 3.0])
    x = np.array([1.0, 2.0, -0.5])
    np.testing.assert_allclose(hat(w) @ x, np.cross(w, x))
    np.testing.assert_allclose(vee(hat(w)), w)


@settings(max_examples=200, deadline=None)
@given(vec3)
def test_so3_log_exp_roundtrip(w):
    th = np.linalg.norm(w)
    if th > np.pi - 1e-6:
        w = w / th * (np.pi - 1e-6)
    R = so3_exp(w)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(so3_log(R), w, atol=1e-7)


@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-5, 1e-3, 0.5, np.pi - 1e-3, np.pi - 1e-6, np.pi])
def test_so3_log_near_singularities(angle):
    a = np.array([0.2, -0.5, 0.84])
    a /= np.linalg.norm(a)
    w = so3_log(so3_exp(a * angle))
    np.testing.assert_allclose(so3_exp(w), so3_exp(a * angle), atol=1e-9)
    assert np.linalg.norm(w) == pytest.approx(angle, abs=1e-7)


@settings(max_examples=200, deadline=None)
@given(vec3, vec3)
def test_se3_log_exp_roundtrip(w, v):
    th = np.linalg.norm(w)
    if th > np.pi - 1e-3:
        w = w / th * (np.pi - 1e-3)
    xi = np.concatenate([w, v])
    T = se3_exp(xi)
    np.testing.assert_allclose(se3_log(T), xi, atol=1e-6)
    np.testing.assert_allclose(se3_inv(T) @ T, np.eye(4), atol=1e-12)


def test_se3_exp_matches_gtsam():
    gtsam = pytest.importorskip("gtsam")
    rng = np.random.default_rng(3)
    for _ in range(20):
        xi = rng.normal(size=6)
        np.testing.assert_allclose(se3_exp(xi), gtsam.Pose3.Expmap(xi).matrix(), atol=1e-12)


def test_quat_to_R_matches_so3_exp():
    a = np.array([1.0, 2.0, 2.0]) / 3.0
    th = 0.7
    q = np.concatenate([a * np.sin(th / 2), [np.cos(th / 2)]])
    np.testing.assert_allclose(quat_to_R(q), so3_exp(a * th), atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(vec3, vec3, st.floats(0.2, 5.0), st.integers(0, 2**31 - 1))
def test_umeyama_recovers_similarity(w, t, s, seed):
    rng = np.random.default_rng(seed)
    src = rng.normal(size=(20, 3))
    R = so3_exp(w)
    dst = s * src @ R.T + t
    R_hat, t_hat, s_hat = umeyama(src, dst, with_scale=True)
    np.testing.assert_allclose(R_hat, R, atol=1e-8)
    np.testing.assert_allclose(t_hat, t, atol=1e-7)
    assert s_hat == pytest.approx(s, rel=1e-8)
    R_k, t_k, s_k = umeyama(src, src @ R.T + t)
    assert s_k == 1.0
    np.testing.assert_allclose(R_k, R, atol=1e-8)
    np.testing.assert_allclose(t_k, t, atol=1e-7)


def test_umeyama_never_returns_a_reflection():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(10, 3))
    dst = src * np.array([1, 1, -1])  # a mirror image: the best rotation, not the reflection
    R, _, _ = umeyama(src, dst)
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_umeyama_rejects_bad_shapes():
    with pytest.raises(ValueError):
        umeyama(np.zeros((4, 3)), np.zeros((5, 3)))
