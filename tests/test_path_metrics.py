"""Pose and path-following errors: the distance to the reference path, in closed form and by
brute force."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from mecanum_mpc.metrics import compute_metrics, distance_to_path
from tests.test_metrics import DT, PARAMS, _log


def _brute_force(points: np.ndarray, path: np.ndarray, per_segment: int = 2000) -> np.ndarray:
    """Nearest of many points sampled densely along every segment (an upper bound that
    converges to the distance as the sampling gets finer)."""
    s = np.linspace(0.0, 1.0, per_segment)[:, None, None]
    samples = (path[:-1] + s * (path[1:] - path[:-1])).reshape(-1, 2)
    samples = np.vstack([samples, path])
    return np.min(np.linalg.norm(points[:, None, :] - samples[None], axis=2), axis=1)


coords = arrays(
    np.float64,
    st.tuples(st.integers(2, 12), st.just(2)),
    elements=st.floats(-5.0, 5.0, allow_nan=False),
)


@settings(max_examples=60, deadline=None)
@given(coords, coords)
def test_equals_a_brute_force_nearest_point_search(path, points):
    exact = distance_to_path(points, path)
    brute = _brute_force(points, path)
    longest = np.max(np.linalg.norm(np.diff(path, axis=0), axis=1))
    assert np.all(exact <= brute + 1e-12)  # never above any point of the path
    np.testing.assert_allclose(exact, brute, atol=longest / 1999 + 1e-12)


def test_straight_line_in_closed_form():
    path = np.column_stack([np.linspace(0.0, 2.0, 41), np.zeros(41)])  # y = 0, 0 <= x <= 2
    points = np.array([[0.73, 0.2], [1.5, -0.35], [-0.3, 0.4], [2.6, -0.8], [1.0, 0.0]])
    expected = [0.2, 0.35, 0.5, 1.0, 0.0]  # perpendicular inside, to the end point outside
    np.testing.assert_allclose(distance_to_path(points, path), expected, atol=1e-12)


def test_circle_in_closed_form():
    radius, m = 1.5, 2000
    a = np.linspace(0.0, 2 * np.pi, m + 1)
    path = radius * np.column_stack([np.cos(a), np.sin(a)])
    rng = np.random.default_rng(0)
    r = rng.uniform(0.2, 3.0, 200)
    b = rng.uniform(0.0, 2 * np.pi, 200)
    points = np.column_stack([r * np.cos(b), r * np.sin(b)])
    sag = radius * (1.0 - np.cos(np.pi / m))  # the polyline lies inside the circle by <= sag
    np.testing.assert_allclose(distance_to_path(points, path), np.abs(r - radius), atol=sag)


def test_a_single_point_path_and_bad_shapes():
    np.testing.assert_allclose(distance_to_path([[3.0, 4.0]], [[0.0, 0.0]]), [5.0])
    with pytest.raises(ValueError, match="path"):
        distance_to_path(np.zeros((3, 2)), np.zeros((0, 2)))


def test_late_on_the_path_is_a_position_error_not_a_path_error():
    n = 201
    t = DT * np.arange(n)
    ref = np.column_stack([0.5 * t, np.zeros(n), np.zeros(n)])  # along X at 0.5 m/s
    late = np.column_stack([0.5 * np.maximum(t - 0.2, 0.0), np.zeros(n), np.zeros(n)])
    late[:, 2] = 0.02 * np.sin(t)  # and turned a little
    late[150:, 1] = 0.03  # then 30 mm to the side
    state = np.zeros((n, 12))
    state[:, 9:12] = late
    m = compute_metrics(_log(n, true_state=state, reference_pose=ref), PARAMS)
    assert m.peak_path_error_m == pytest.approx(0.03, abs=1e-12)
    assert m.final_path_error_m == pytest.approx(0.03, abs=1e-12)
    assert m.rms_path_error_m == pytest.approx(0.03 * np.sqrt(51 / n), rel=1e-9)
    assert m.final_position_drift_m == pytest.approx(np.hypot(0.1, 0.03), abs=1e-12)
    assert m.peak_heading_drift_rad == pytest.approx(0.02 * np.sin(t).max(), rel=1e-12)
