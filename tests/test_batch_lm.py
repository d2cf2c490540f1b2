"""The vectorised batch solver of the part-pose graph (`estimator.batch_lm`, behind the final
refinement and `fit_poses`): its Jacobians against finite differences, and its optimum against GTSAM's
Levenberg–Marquardt on the same graph (graph.py)."""

import numpy as np
import pytest

from estimator import batch_lm
from estimator.geometry import se3_exp
from estimator.graph import GraphNoise, JointGraph, residuals
from estimator.joint import closed_form, fit_model
from estimator.types import PRISMATIC, REVOLUTE
from tests.test_joint import random_problem


def _information(M, sig_r=0.035, sig_t=0.005):
    """2° and 5 mm of pose noise."""
    return np.tile(np.diag([sig_r**-2] * 3 + [sig_t**-2] * 3), (M, 1, 1))


@pytest.mark.parametrize("kind", [REVOLUTE, PRISMATIC])
def test_jacobians_match_finite_differences(kind):
    rng = np.random.default_rng(3)
    T, *_ = random_problem(rng, kind, 12, rot_noise=0.02, t_noise=0.005)
    J, B, th = closed_form(kind, T, 0, T[0, :3, 3])
    pb = batch_lm._Problem(kind, T, _information(12), th, 0, None, None)
    e = pb.residuals(J, B, th)
    Hg, Ht = pb.jacobians(J, B, th, e)
    eps = 1e-6
    for k in range(pb.ng):
        dx = np.zeros(pb.ng + 11)
        dx[k] = eps
        num = (pb.residuals(*pb.retract(J, B, th, dx)) - pb.residuals(*pb.retract(J, B, th, -dx))) / (2 * eps)
        np.testing.assert_allclose(Hg[:, :, k], num, atol=2e-4 * max(1.0, np.abs(num).max()))
    dx = np.concatenate([np.zeros(pb.ng), np.full(11, eps)])  # θ_m moves e_m alone
    num = (pb.residuals(*pb.retract(J, B, th, dx)) - pb.residuals(*pb.retract(J, B, th, -dx))) / (2 * eps)
    np.testing.assert_allclose(Ht[1:], num[1:], atol=2e-4 * max(1.0, np.abs(num).max()))


def _gtsam_fit(kind, T, Lam, noise, a=0):
    """GTSAM's Levenberg–Marquardt on graph.py's JointGraph from the closed form: the reference."""
    J0, B0, th0 = closed_form(kind, T, a, T[a, :3, 3])
    g = JointGraph(kind, J0, B0, anchor_frame=a, noise=noise)
    g.add(np.arange(len(T)), T, Lam, th0)
    g.solve_batch(100, 1e-12)
    return g.params(with_covariance=True, batch=True)


@pytest.mark.parametrize("kind", [REVOLUTE, PRISMATIC])
@pytest.mark.parametrize(("huber_k", "twist_sigma"), [(None, None), (1.345, None), (1.345, 0.1), (None, 0.02)])
def test_the_optimum_is_gtsams(kind, huber_k, twist_sigma):
    """Same poses, information, θ prior, twist prior and kernel: the axis agrees to 1e-3°, θ to 1e-5
    rad, and the axis covariance to a few percent (GTSAM pins the gauge by tight priors, batch_lm
    removes it). The anchor is not the first frame, as in the final refinement."""
    rng = np.random.default_rng(11 if kind == REVOLUTE else 12)
    T, *_ = random_problem(rng, kind, 40, rot_noise=np.radians(2.0), t_noise=0.005)
    T[17] = T[17] @ se3_exp(np.array([0.2, 0.0, 0.0, 0.05, 0.0, 0.0]))  # one outlier pose
    M, a = len(T), 3
    Lam = _information(M)
    noise = GraphNoise(twist_sigma=twist_sigma, theta_sigma=np.radians(25.0), huber_k=huber_k)
    ref = _gtsam_fit(kind, T, Lam, noise, a)
    p = fit_model(kind, np.arange(M), T, Lam, a, T[a, :3, 3], noise, max_iterations=100, rel_tol=1e-12).params
    assert p.thetas[a] == 0.0
    angle = np.degrees(np.arccos(min(1.0, abs(float(p.axis @ ref.axis)))))
    assert angle < 1e-3
    np.testing.assert_allclose(p.thetas, ref.thetas, atol=1e-5)
    if kind == REVOLUTE:  # the same line: ref's point lies on it
        r = ref.point - p.point
        assert np.linalg.norm(r - (r @ p.axis) * p.axis) < 1e-5
    np.testing.assert_allclose(np.linalg.eigvalsh(p.dir_cov), np.linalg.eigvalsh(ref.dir_cov), rtol=0.05)
    chi2 = [float(np.einsum("mi,mij,mj->", residuals(q, T), Lam, residuals(q, T))) for q in (p, ref)]
    assert chi2[0] == pytest.approx(chi2[1], rel=1e-6)


def test_noise_free_poses_are_fitted_exactly():
    rng = np.random.default_rng(5)
    for kind in (REVOLUTE, PRISMATIC):
        T, a, q, th = random_problem(rng, kind, 20)
        J0, B0, _ = closed_form(kind, T, 0, T[0, :3, 3])
        # Start away from the answer: θ all zero.
        p = batch_lm.solve(kind, T, _information(20), np.zeros(20), J0, B0, 0, None, None, max_iterations=100)
        assert np.abs(residuals(p, T)).max() < 1e-7
        assert abs(abs(float(p.axis @ a)) - 1.0) < 1e-9
