"""The articulation-regularised graph: factor Jacobians, gauge handling, iSAM2 vs batch."""

import numpy as np
import pytest

gtsam = pytest.importorskip("gtsam")

from estimator.geometry import se3_exp, se3_log  # noqa: E402
from estimator.graph import (  # noqa: E402
    GraphNoise,
    JointGraph,
    JointParams,
    _prismatic_factor,
    _revolute_factor,
    batch_log,
    motion,
    residuals,
)
from estimator.joint import fit_model, line_frame  # noqa: E402
from estimator.types import PRISMATIC, REVOLUTE  # noqa: E402


@pytest.mark.parametrize("kind", [REVOLUTE, PRISMATIC])
def test_factor_jacobians_match_numerical(kind):
    rng = np.random.default_rng(0)
    Zi = gtsam.Pose3.Expmap(rng.normal(size=6))
    nm = gtsam.noiseModel.Unit.Create(6)
    v = gtsam.Values()
    if kind == REVOLUTE:
        v.insert(1, gtsam.Pose3.Expmap(rng.normal(size=6)))
        f = _revolute_factor(Zi, nm, 1, 2, 3, 1, 3)
    else:
        v.insert(1, gtsam.Unit3(rng.normal(size=3)))
        f = _prismatic_factor(Zi, nm, 1, 2, 3, 1, 3)
    v.insert(2, gtsam.Pose3.Expmap(rng.normal(size=6)))
    v.insert(3, np.array([0.1, 0.7, -0.2]))
    A, _ = f.linearize(v).jacobian()
    e0 = f.unwhitenedError(v)
    num = []
    for key, dim in ((1, 6 if kind == REVOLUTE else 2), (2, 6), (3, 3)):
        for i in range(dim):
            d = np.zeros(dim)
            d[i] = 1e-6
            vv = gtsam.Values(v)
            if key == 3:
                vv.update(3, v.atVector(3) + d)
            elif key == 1 and kind == PRISMATIC:
                vv.update(1, v.atUnit3(1).retract(d))
            else:
                vv.update(key, v.atPose3(key).retract(d))
            num.append((f.unwhitenedError(vv) - e0) / 1e-6)
    np.testing.assert_allclose(np.array(num).T, A, atol=1e-5)


def test_motion_is_the_exponential_of_the_twist():
    a = np.array([0.0, 0.6, 0.8])
    q = np.array([0.3, -1.0, 2.0])
    th = np.array([-0.4, 0.0, 1.3])
    S = motion(REVOLUTE, a, q, th)
    xi = np.concatenate([a, -np.cross(a, q)])
    for k, t in enumerate(th):
        np.testing.assert_allclose(S[k], se3_exp(xi * t), atol=1e-12)
    S = motion(PRISMATIC, a, q, th)
    for k, t in enumerate(th):
        np.testing.assert_allclose(S[k], se3_exp(np.concatenate([np.zeros(3), a]) * t), atol=1e-12)


def test_batch_log_matches_se3_log():
    rng = np.random.default_rng(1)
    T = np.array([se3_exp(rng.normal(size=6) * 0.8) for _ in range(50)] + [np.eye(4)])
    L = batch_log(T)
    for k in range(len(T)):
        np.testing.assert_allclose(L[k], se3_log(T[k]), atol=1e-9)


def _poses(kind, M, rng, noise=0.0):
    a = rng.normal(size=3)
    a /= np.linalg.norm(a)
    q = rng.uniform(-1, 1, 3)
    th = np.linspace(0, 1.0 if kind == REVOLUTE else 0.3, M)
    B = se3_exp(rng.normal(size=6) * 0.3)
    Z = motion(kind, a, q, th) @ B
    if noise:
        Z = np.array([z @ se3_exp(rng.normal(size=6) * noise) for z in Z])
    return Z, a, q, th, B


@pytest.mark.parametrize("kind", [REVOLUTE, PRISMATIC])
def test_batch_recovers_joint_from_perturbed_init_without_collapse(kind):
    rng = np.random.default_rng(2)
    Z, a, q, th, B = _poses(kind, 40, rng)
    Lam = np.tile(np.eye(6) * 1e4, (40, 1, 1))
    a0 = a + rng.normal(size=3) * 0.1
    J0 = line_frame(a0, q + 0.05) if kind == REVOLUTE else a0 / np.linalg.norm(a0)
    # θ initialised at zero: the naive formulation's ξ ≈ 0 collapse is not available here.
    g = JointGraph(kind, J0, np.eye(4), anchor_frame=0, noise=GraphNoise(twist_sigma=None, theta_sigma=None))
    g.add(range(40), Z, Lam, np.zeros(40) + 0.01)
    g.solve_batch(100)
    p = g.params(with_covariance=True, batch=True)
    assert abs(np.dot(p.axis, a)) == pytest.approx(1.0, abs=1e-8)
    assert np.max(np.abs(np.abs(p.thetas) - th)) < 1e-6  # ‖ω‖ = 1 / ‖v‖ = 1: θ keeps its scale
    if kind == REVOLUTE:
        assert np.linalg.norm(np.cross(p.point - q, a)) < 1e-6
    assert np.all(np.isfinite(p.dir_cov))
    np.testing.assert_allclose(residuals(p, Z), 0.0, atol=1e-6)


@pytest.mark.parametrize("kind", [REVOLUTE, PRISMATIC])
@pytest.mark.parametrize("seeded", [False, True])
def test_isam2_chunks_agree_with_batch(kind, seeded):
    """iSAM2 chunk by chunk ends where a batch solve of everything does, whether its first chunk was
    solved by GTSAM's LM or seeded with batch_lm's solution of it (as the online pass does)."""
    rng = np.random.default_rng(3)
    M = 96
    Z, a, q, th, B = _poses(kind, M, rng, noise=0.003)
    Lam = np.tile(np.eye(6) / 0.003**2, (M, 1, 1))
    J0 = line_frame(a, q) if kind == REVOLUTE else a
    inc = JointGraph(kind, J0, B, anchor_frame=0)
    inc.add(range(16), Z[:16], Lam[:16], th[:16])
    if seeded:
        seed = fit_model(kind, np.arange(16), Z[:16], Lam[:16], 0, np.zeros(3), inc.noise,
                         init=JointParams(kind, J0 if kind == REVOLUTE else None, None if kind == REVOLUTE else J0,
                                          B, np.arange(16), th[:16])).params
        inc.start(seed=seed)
    else:
        inc.start()
    for k in range(16, M, 8):
        inc.add(range(k, k + 8), Z[k : k + 8], Lam[k : k + 8], inc.params().thetas[-1] * np.ones(8))
        inc.update()
    bat = JointGraph(kind, J0, B, anchor_frame=0)
    bat.add(range(M), Z, Lam, th)
    bat.solve_batch()
    pi, pb = inc.params(with_covariance=True), bat.params(with_covariance=True, batch=True)
    assert np.degrees(np.arccos(min(1.0, abs(np.dot(pi.axis, pb.axis))))) < 0.05
    np.testing.assert_allclose(pi.thetas, pb.thetas, atol=2e-3)
    # The iSAM2 and batch marginals describe the same uncertainty.
    np.testing.assert_allclose(np.trace(pi.dir_cov), np.trace(pb.dir_cov), rtol=0.25)


def test_gauge_prior_pins_only_the_null_directions():
    """Spinning L about / sliding it along its own axis changes no residual: the prior fixes it."""
    rng = np.random.default_rng(4)
    Z, a, q, th, B = _poses(REVOLUTE, 20, rng)
    L = line_frame(a, q)
    spin = L @ se3_exp(np.array([0, 0, 0.7, 0, 0, 0.4]))

    r1 = residuals(JointParams(REVOLUTE, L, None, B, np.arange(20), th), Z)
    r2 = residuals(JointParams(REVOLUTE, spin, None, B, np.arange(20), th), Z)
    np.testing.assert_allclose(r1, r2, atol=1e-9)


def test_unknown_kind_rejected():
    with pytest.raises(ValueError):
        JointGraph("screw", np.eye(4), np.eye(4), 0)
