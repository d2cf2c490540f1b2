"""Lifting: depth sampling at edges, invalid depth, back-projection and the world transform."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from estimator.lifting import backproject, lift, project, sample_depth, transform

K = np.array([[500.0, 0, 320], [0, 510.0, 240], [0, 0, 1]])


@settings(max_examples=50, deadline=None)
@given(st.floats(0, 639), st.floats(0, 479), st.floats(0.3, 5.0), st.integers(0, 1000))
def test_backproject_project_roundtrip(u, v, z, seed):
    p = backproject(np.array([[u, v]]), np.array([z]), K)
    uv, zz = project(K, p)
    np.testing.assert_allclose(uv[0], [u, v], atol=1e-9)
    np.testing.assert_allclose(zz[0], z)
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=seed).as_matrix()
    T[:3, 3] = [0.3, -1, 2]
    np.testing.assert_allclose(transform(np.linalg.inv(T), transform(T, p)), p, atol=1e-9)


def test_depth_edge_and_holes():
    d = np.full((60, 80), 2.0, np.float32)
    d[:, 40:] = 1.0  # a step edge between columns 39 and 40
    d[10:13, 10:13] = 0.0  # a hole
    d[50, 5] = np.nan
    uv = np.array([[20.0, 30], [39.4, 30], [40.2, 30], [11.0, 11], [5, 50], [70, 30]])
    z, ok = sample_depth(d, uv, 0.25, 3.0, radius=2)
    assert ok[0] and z[0] == 2.0
    assert z[1] == 2.0 and z[2] == 1.0  # the nearest valid pixel decides the side of the edge
    assert ok[3] and z[3] == 2.0  # inside a small hole: nearest valid neighbour
    assert ok[4] and z[4] == 2.0
    assert ok[5] and z[5] == 1.0


def test_sliver_and_out_of_range_are_invalid():
    d = np.full((60, 80), 2.0, np.float32)
    d[:, 30] = 0.9  # a one-pixel sliver in front of the wall
    d[:, 60:] = 3.5  # beyond depth.max
    d[0:5, 0:5] = 0.1  # nearer than depth.min
    z, ok = sample_depth(d, np.array([[30.0, 20], [70, 20], [2, 2]]), 0.25, 3.0, radius=2)
    assert not ok[0]  # 1 of 5 columns agree with the sliver's depth: ambiguous
    assert not ok[1] and not ok[2]


def test_lift_world_and_visibility():
    T_wc = np.eye(4)
    T_wc[:3, :3] = Rotation.from_euler("z", 30, degrees=True).as_matrix()
    T_wc[:3, 3] = [1, 2, 3]
    d = np.full((480, 640), 1.5, np.float32)
    uv = np.array([[320.0, 240], [100, 100], [np.nan, np.nan], [-50, 10]])
    p_w, vis = lift(uv, np.array([True, False, True, True]), d, K, T_wc)
    assert vis.tolist() == [True, False, False, False]
    np.testing.assert_allclose(p_w[0], T_wc[:3, :3] @ [0, 0, 1.5] + T_wc[:3, 3])
    assert np.all(np.isnan(p_w[1:]))
    p_w, vis = lift(uv, np.ones(4, bool), d, K, None)  # no pose: nothing is lifted
    assert not vis.any()
    # A uint16 millimetre image gives the same points.
    mm = np.full((480, 640), 1500, np.uint16)
    p2, v2 = lift(uv[:1], np.ones(1, bool), mm, K, T_wc, depth_scale=1e-3)
    np.testing.assert_allclose(p2[0], T_wc[:3, :3] @ [0, 0, 1.5] + T_wc[:3, 3])
