"""The evaluation metrics (θ_err, axis distance): known answers and invariances."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from estimator.metrics import axis_angle_error, axis_distance


def test_angle_known_answers():
    assert axis_angle_error([1, 0, 0], [1, 0, 0]) == pytest.approx(0.0)
    assert axis_angle_error([1, 0, 0], [-2, 0, 0]) == pytest.approx(0.0)  # sign ignored
    assert axis_angle_error([1, 0, 0], [0, 1, 0]) == pytest.approx(np.pi / 2)
    assert axis_angle_error([1, 1, 0], [1, 0, 0]) == pytest.approx(np.pi / 4)


def test_distance_skew_lines():
    # x-axis through the origin and the y-axis through (0, 0, 2): 2 m apart.
    assert axis_distance([5, 0, 0], [1, 0, 0], [0, -3, 2], [0, 1, 0]) == pytest.approx(2.0)


def test_distance_parallel_lines_falls_back():
    # Parallel z-axes through (0,0,0) and (0.3, 0.4, 7): 0.5 m apart.
    assert axis_distance([0, 0, 0], [0, 0, 1], [0.3, 0.4, 7], [0, 0, -1]) == pytest.approx(0.5)


def test_bad_axis_raises():
    with pytest.raises(ValueError):
        axis_angle_error([0, 0, 0], [1, 0, 0])


vec = st.lists(st.floats(-5, 5, allow_nan=False), min_size=3, max_size=3).map(np.array)


@settings(max_examples=100, deadline=None)
@given(vec, vec, vec, st.floats(-3, 3))
def test_distance_invariant_to_point_choice_on_axes(p, a, dp, s):
    if np.linalg.norm(a) < 1e-3:
        a = np.array([0.0, 0.0, 1.0])
    q = p + dp
    d0 = axis_distance(q, a, p, a)
    # Sliding the points along their own axes leaves the distance unchanged.
    assert axis_distance(q + s * a, a, p - 2 * s * a, a) == pytest.approx(d0, abs=1e-6)
    assert d0 <= np.linalg.norm(dp) + 1e-9
