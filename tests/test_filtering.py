"""Track filters: reliability, the two static tests, DBSCAN (against a brute-force reference)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from estimator.config import FilterConfig
from estimator.filtering import (
    dbscan,
    filter_tracks,
    nanpercentile_columns,
    reliable_tracks,
    variance_2d,
    world_motion,
)


def dbscan_reference(X, eps, min_samples):
    """Textbook DBSCAN with an O(N²) distance matrix, same conventions (self in neighbourhood)."""
    N = len(X)
    D = np.linalg.norm(X[:, None] - X[None], axis=2)
    nb = [np.flatnonzero(D[i] <= eps) for i in range(N)]
    core = np.array([len(n) >= min_samples for n in nb])
    labels = -np.ones(N, int)
    c = 0
    for i in range(N):
        if labels[i] >= 0 or not core[i]:
            continue
        queue = [i]
        labels[i] = c
        while queue:
            j = queue.pop(0)
            if core[j]:
                for k in nb[j]:
                    if labels[k] < 0:
                        labels[k] = c
                        queue.append(k)
        c += 1
    return labels


def _same_core_partition(a, b, core):
    """Cluster ids may differ and border points may go either way; the core partition may not."""
    idx = np.flatnonzero(core)
    for i in idx:
        for j in idx:
            assert (a[i] == a[j]) == (b[i] == b[j])
    assert np.array_equal(a == -1, b == -1)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 60), st.floats(0.05, 0.5), st.integers(1, 6))
def test_dbscan_matches_reference(seed, n, eps, ms):
    rng = np.random.default_rng(seed)
    X = np.concatenate([rng.normal(0, 0.1, (n, 3)), rng.normal(1, 0.1, (n // 2, 3)),
                        rng.uniform(-2, 3, (5, 3))])
    got, want = dbscan(X, eps, ms), dbscan_reference(X, eps, ms)
    D = np.linalg.norm(X[:, None] - X[None], axis=2)
    core = (D <= eps).sum(1) >= ms
    _same_core_partition(got, want, core)


def test_dbscan_two_blobs_and_noise():
    rng = np.random.default_rng(0)
    X = np.concatenate([rng.normal(0, 0.02, (30, 3)), rng.normal(1, 0.02, (20, 3)), [[5, 5, 5]]])
    lab = dbscan(X, 0.1, 5)
    assert len(set(lab[:30])) == 1 and len(set(lab[30:50])) == 1 and lab[0] != lab[30]
    assert lab[50] == -1


def test_reliability():
    vis = np.ones((10, 4), bool)
    vis[:5, 1] = False  # occluded half the time: kept at σ = 0.5
    vis[:6, 2] = False  # 60 %: dropped
    vis[:, 3] = False
    assert reliable_tracks(vis, 0.5).tolist() == [True, True, False, False]


def _scene(seed=0, T=40, n_static=60, n_moving=30, noise=0.003):
    """Static points on a wall, moving points on a drawer sliding 0.2 m along x; a camera translating."""
    rng = np.random.default_rng(seed)
    static = rng.uniform([-0.5, -0.3, 1.5], [0.5, 0.3, 1.5], (n_static, 3))
    moving0 = rng.uniform([-0.1, -0.1, 1.3], [0.1, 0.1, 1.3], (n_moving, 3))
    s = np.linspace(0, 0.2, T)
    p = np.empty((T, n_static + n_moving, 3))
    p[:, :n_static] = static
    p[:, n_static:] = moving0[None] + s[:, None, None] * np.array([1.0, 0, 0])
    p += rng.normal(0, noise, p.shape)
    cam = np.linspace(0, 0.3, T)[:, None] * np.array([1.0, 0.3, 0])  # camera translation in the world
    pc = p - cam[:, None]
    uv = 500 * pc[..., :2] / pc[..., 2:3] + 320
    vis = rng.random((T, p.shape[1])) > 0.1
    return p, vis, uv, n_static


def test_metric_static_keeps_moving_part():
    p, vis, uv, ns = _scene()
    res = filter_tracks(p, vis, uv, FilterConfig(static_method="metric"))
    keep = res.keep
    assert keep[ns:].mean() > 0.9 and keep[:ns].sum() == 0
    mot = world_motion(p, vis)
    assert np.all(mot[:ns] < 0.02) and np.all(mot[ns:] > 0.05)


def test_variance2d_is_relative():
    p, vis, uv, ns = _scene()
    cfg = FilterConfig(static_method="variance2d", static_percentile=80)
    res = filter_tracks(p, vis, uv, cfg)
    # 80th percentile: about a fifth of the reliable tracks survive the static test, whatever they are.
    assert abs(res.moving.sum() - 0.2 * res.reliable.sum()) <= 2
    v = variance_2d(uv, vis)
    assert v.shape == (p.shape[1],) and np.all(v >= 0)


def test_dbscan_removes_isolated_tracks():
    p, vis, uv, ns = _scene()
    p[:, -1] += np.array([2.0, 0, 0])  # one moving track far from the others (a mis-lifted point)
    res = filter_tracks(p, vis, uv, FilterConfig(static_method="metric"))
    assert not res.keep[-1] and res.keep[ns:-1].mean() > 0.9


def test_reliability_over_the_lifetime():
    """A track seen for the first half only is occluded 50 % of the segment but 0 % of its lifetime;
    one with a gap inside its lifetime counts that gap; too few sightings are never reliable."""
    vis = np.zeros((20, 4), bool)
    vis[:8, 0] = True  # first 8 frames: lifetime 8, all seen
    vis[[2, 3, 9, 10, 11, 12, 13, 14, 15, 16], 1] = True  # lifetime 2..16 (15 frames), seen 10: 33 % occluded
    vis[[0, 5, 19], 2] = True  # lifetime 20, seen 3: 85 % occluded
    vis[4:7, 3] = True  # 3 frames only
    assert reliable_tracks(vis, 0.5, "segment").tolist() == [False, True, False, False]
    assert reliable_tracks(vis, 0.5, "lifetime").tolist() == [True, True, False, True]
    assert reliable_tracks(vis, 0.5, "lifetime", min_visible=8).tolist() == [True, True, False, False]
    with pytest.raises(ValueError, match="reliable_over"):
        reliable_tracks(vis, 0.5, "frames")


@settings(max_examples=200, deadline=None)
@given(T=st.integers(0, 40), N=st.integers(1, 12), q=st.sampled_from([0.0, 10.0, 50.0, 90.0, 99.0, 100.0]),
       nan_share=st.floats(0.0, 1.0), seed=st.integers(0, 2**31 - 1))
def test_column_percentile_is_numpys_nanpercentile(T, N, q, nan_share, seed):
    """The vectorised percentile gives np.nanpercentile's values bit for bit, all-NaN columns included."""
    import warnings

    rng = np.random.default_rng(seed)
    X = rng.normal(size=(T, N)) * rng.choice([1e-3, 1.0, 1e3])
    X[rng.random((T, N)) < nan_share] = np.nan
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        want = np.nanpercentile(X, q, axis=0) if T else np.full(N, np.nan)
    np.testing.assert_array_equal(nanpercentile_columns(X, q), want)


def _look_at(eye, target):
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = np.column_stack([x, np.cross(z, x), z]), eye
    return T


def test_pixel_tracks_are_the_parts_pixels_without_depth():
    """Static points fit one world point whatever the camera does; a part's point does not. Of the
    part's tracks without depth, those next to its kept tracks are taken, through each other too."""
    from estimator.filtering import STATIC_PX, pixel_tracks, static_residual

    rng = np.random.default_rng(0)
    K = np.array([[525.0, 0, 319.5], [0, 525.0, 239.5], [0, 0, 1]])
    T = 30
    T_wc = np.array([_look_at(np.array([-1.5, -0.2 + 0.4 * t / T, 1.0]), np.array([0.0, 0.0, 0.8])) for t in range(T)])
    slide = np.linspace(0, 0.3, T)  # a drawer pulled towards the camera (−x)
    kept = np.array([[0.0, 0.0, 0.8], [0.0, 0.1, 0.8], [0.0, 0.0, 0.9], [0.0, 0.1, 0.9]])
    dark = np.array([[0.0, 0.15, 0.85], [0.0, 0.2, 0.85], [0.0, 0.25, 0.85]])  # a chain off the kept tracks
    static = np.array([[0.3, -0.1, 0.7]])  # the carcass behind, no depth either
    far = np.array([[0.0, 1.2, 0.85]])  # moves like the part, a metre away in the image
    X = np.vstack([kept, dark, static, far])
    moves = np.array([1, 1, 1, 1, 1, 1, 1, 0, 1], bool)
    p_w = np.full((T, len(X), 3), np.nan)
    uv = np.zeros((T, len(X), 2))
    for t in range(T):
        Xt = X - np.outer(moves, [slide[t], 0, 0])
        p_c = (Xt - T_wc[t][:3, 3]) @ T_wc[t][:3, :3]
        uv[t] = (p_c @ K.T)[:, :2] / p_c[:, 2:3] + rng.normal(0, 0.3, (len(X), 2))
        p_w[t, :4] = Xt[:4]
    visible = np.zeros((T, len(X)), bool)
    visible[:, :4] = True
    assert static_residual(uv[:, 7], T_wc, K) < 1.0
    assert static_residual(uv[:, 4], T_wc, K) > STATIC_PX  # pulled towards the camera: the hardest case
    keep = np.zeros(len(X), bool)
    keep[:4] = True
    got = pixel_tracks(p_w, uv, visible, keep, T_wc, K, FilterConfig())
    assert got.tolist() == [False] * 4 + [True] * 3 + [False, False]
