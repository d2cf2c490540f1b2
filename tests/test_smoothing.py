"""The smoothing energy (paper eq. 1): banded solve vs a dense solve, and its effect on noisy tracks."""

import numpy as np
import pytest

from estimator.smoothing import smooth_track, smooth_tracks, smoothing_energy


def dense_solve(p_hat, v, lv, lj):
    """Minimise E as a dense linear least-squares problem built term by term from its definition."""
    T = len(p_hat)
    rows, rhs = [], []
    for t in range(T):
        if v[t] > 0:
            r = np.zeros(T)
            r[t] = np.sqrt(v[t])
            rows.append(r)
            rhs.append(np.sqrt(v[t]) * p_hat[t])
    for t in range(1, T):
        r = np.zeros(T)
        r[t], r[t - 1] = np.sqrt(lv), -np.sqrt(lv)
        rows.append(r)
        rhs.append(np.zeros(p_hat.shape[1]))
    for t in range(3, T):
        r = np.zeros(T)
        r[t], r[t - 1], r[t - 2], r[t - 3] = (np.sqrt(lj) * c for c in (1, -3, 3, -1))
        rows.append(r)
        rhs.append(np.zeros(p_hat.shape[1]))
    A, b = np.array(rows), np.array(rhs)
    return np.linalg.lstsq(A, b, rcond=None)[0]


@pytest.mark.parametrize("T", [1, 2, 3, 4, 5, 17, 90])
def test_matches_dense_solve(T):
    rng = np.random.default_rng(T)
    p_hat = rng.normal(size=(T, 3))
    v = (rng.random(T) > 0.3).astype(float)
    v[0] = 1.0
    p_hat[v == 0] = np.nan  # unobserved frames carry no value
    got = smooth_track(p_hat, v, 0.5, 5.0)
    want = dense_solve(np.nan_to_num(p_hat), v, 0.5, 5.0)
    np.testing.assert_allclose(got, want, atol=1e-9)
    # And it is the minimiser: any perturbation raises E.
    e0 = smoothing_energy(got, p_hat, v, 0.5, 5.0)
    for _ in range(5):
        assert smoothing_energy(got + 1e-3 * rng.normal(size=got.shape), p_hat, v, 0.5, 5.0) > e0


def test_weights_and_many_tracks():
    rng = np.random.default_rng(0)
    T, N = 40, 7
    p_hat = rng.normal(size=(T, N, 3))
    vis = rng.random((T, N)) > 0.2
    vis[:, 3] = False  # never seen: no minimiser, NaN
    out = smooth_tracks(p_hat, vis, 0.3, 2.0)
    assert np.all(np.isnan(out[:, 3]))
    for j in (0, 1, 6):
        want = dense_solve(np.where(vis[:, j, None], p_hat[:, j], 0), vis[:, j].astype(float), 0.3, 2.0)
        np.testing.assert_allclose(out[:, j], want, atol=1e-9)


def test_polynomial_of_degree_zero_is_kept_exactly():
    p = np.tile([0.1, -0.2, 1.5], (30, 1))
    np.testing.assert_allclose(smooth_track(p, np.ones(30)), p, atol=1e-12)


def test_halves_acceleration_without_lag():
    # A drawer-like trajectory: smooth ease-in/ease-out opening of 0.3 m over 60 frames, with 3 mm noise.
    rng = np.random.default_rng(1)
    T = 90
    s = np.clip((np.arange(T) - 15) / 60, 0, 1)
    x = 0.3 * (3 * s**2 - 2 * s**3)
    truth = np.stack([x, 0.2 * x, np.zeros(T)], axis=1)
    noisy = truth + rng.normal(scale=0.003, size=truth.shape)
    sm = smooth_track(noisy, np.ones(T), 0.5, 5.0)

    def rms_acc(p):
        return np.sqrt(np.mean(np.sum((p[2:] - 2 * p[1:-1] + p[:-2]) ** 2, axis=1)))

    assert rms_acc(sm) <= 0.5 * rms_acc(noisy)
    # Lag: the shift that best aligns the smoothed track with the truth is within one frame.
    err = {k: np.mean(np.sum((sm[10 + k : T - 10 + k] - truth[10 : T - 10]) ** 2, axis=1))
           for k in range(-4, 5)}
    assert abs(min(err, key=err.get)) <= 1
    # And it is closer to the truth than the raw observations.
    assert np.sqrt(np.mean((sm - truth) ** 2)) < np.sqrt(np.mean((noisy - truth) ** 2))


def test_the_velocity_term_holds_back_a_track_that_speeds_up_as_it_is_lost():
    """A door's point that accelerates in its last frames (the tracker loses the leaf mid-swing): the
    velocity term (the paper's 0.5) pulls its last point 16 mm back towards standing still; the jerk
    term alone follows it within the noise."""
    T = 20
    x = 0.004 * np.clip(np.arange(T) - 12, 0, None) ** 2
    truth = np.stack([x, np.zeros(T), np.zeros(T)], axis=1)
    noisy = truth + np.random.default_rng(0).normal(0, 0.002, truth.shape)
    paper = smooth_track(noisy, np.ones(T), 0.5, 5.0)
    jerk_only = smooth_track(noisy, np.ones(T), 0.0, 5.0)
    assert truth[-1, 0] - paper[-1, 0] > 0.01
    assert np.abs(jerk_only - truth).max() < 0.004


def test_degenerate_weights_still_give_a_trajectory():
    p = np.array([[0.0, 0, 1], [0.1, 0, 1], [np.nan] * 3, [0.3, 0, 1]])
    v = np.array([1.0, 1.0, 0.0, 0.0])
    none = smooth_track(p, v, 0.0, 0.0)  # nothing to smooth: the observations, NaN where unseen
    np.testing.assert_allclose(none[:2], p[:2])
    assert np.all(np.isnan(none[2:]))
    two = smooth_track(p, v, 0.0, 5.0)  # two frames do not fix a quadratic: the nearest constant one
    assert np.all(np.isfinite(two))
    both = smooth_tracks(p[:, None], v[:, None], 0.0, 5.0)
    np.testing.assert_allclose(both[:, 0], two)
