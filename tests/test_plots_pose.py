"""The world-path panel: reference path, robot path, and the error between them."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.collections import LineCollection

from mecanum_mpc.plots import _magnification, closed_loop_figure
from tests.test_plots import PARAMS, N, _log


@pytest.mark.parametrize(
    ("extent", "error", "scale"),
    [
        (2.0, 0.001, 200.0),
        (2.0, 0.003, 50.0),
        (1.0, 0.0004, 200.0),
        (1.0, 0.5, 1.0),
        (1.0, 0.0, 1.0),
    ],
)
def test_magnification_is_1_2_5_and_brings_the_error_to_a_tenth(extent, error, scale):
    assert _magnification(extent, error) == scale
    if error > 0.0 and scale > 1.0:
        assert 0.04 * extent <= scale * error <= 0.1 * extent


def test_world_path_panel_draws_both_paths_and_the_magnified_error():
    t = 0.01 * np.arange(N)
    ref = np.column_stack([0.5 * t, np.zeros(N), np.zeros(N)])
    true = np.zeros((N, 12))
    true[:, 9] = 0.5 * t
    true[20:, 10] = 0.002  # then 2 mm beside the path, on a path 0.6 m long
    fig = closed_loop_figure(_log(reference_pose=ref, true_state=true), PARAMS)
    (ax,) = [a for a in fig.axes if a.get_xlabel() == "world X [m]"]
    labels = {line.get_label() for line in ax.get_lines()}
    assert {"reference", "robot"} <= labels
    assert "position error ×20" in labels  # 2 mm × 20 = 40 mm, within a tenth of 0.6 m
    assert any(label.startswith("peak path error 2.0 mm") for label in labels)
    (links,) = [c for c in ax.collections if isinstance(c, LineCollection)]
    gaps = np.array([s[1] - s[0] for s in links.get_segments()])
    assert np.all(np.isclose(gaps, [0.0, 0.04], atol=1e-12) | np.isclose(gaps, 0.0, atol=1e-12))
    assert np.isclose(gaps[:, 1], 0.04).sum() >= 20
    (drift_ax,) = [a for a in fig.axes if a.get_ylabel() == "position drift [mm]"]
    (path_line,) = [
        line for line in drift_ax.get_lines() if line.get_label() == "distance from reference path"
    ]
    np.testing.assert_allclose(path_line.get_ydata()[20:], 2.0, atol=1e-9)
