"""The pieces the MPC controllers own: the NMPC's pose input and the LMPC's re-linearisation
policy, checked against what they must do independently of the controllers around them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mecanum_mpc.controllers.lmpc.config import LinearizationMode
from mecanum_mpc.controllers.lmpc.linearization import Linearizer
from mecanum_mpc.controllers.nmpc.pose_input import PoseInput
from mecanum_mpc.signals import ReferencePreview

N = 4


def _preview(headings) -> ReferencePreview:
    headings = np.asarray(headings, dtype=float)
    pose = np.zeros((N + 1, 3))
    pose[:, 2] = headings
    zeros = np.zeros((N + 1, 3))
    return ReferencePreview(np.arange(N + 1) * 0.01, zeros, zeros, pose)


def test_pose_input_needs_a_pose_and_reference_poses():
    held = PoseInput(N, "NMPC-RTI")
    with pytest.raises(ValueError, match="set_pose"):
        held.augment(np.zeros(6), _preview(np.zeros(N + 1)))
    held.pose = np.zeros(3)
    zeros = np.zeros((N + 1, 3))
    no_pose = ReferencePreview(np.arange(N + 1) * 0.01, zeros, zeros)
    with pytest.raises(ValueError, match="poses"):
        held.augment(np.zeros(6), no_pose)


def test_pose_input_heading_error_is_the_wrapped_difference_across_the_branch_cut():
    """A reference crossing θ = π (stored wrapped to −π..π) and a robot heading given on
    another branch: the OCP sees a continuous reference and θ − θ_ref wrapped into [−π, π)."""
    wrapped = np.array([3.0, 3.1, -3.1, -3.0, -2.9])  # crosses +π between rows 1 and 2
    held = PoseInput(N, "NMPC-RTI")
    held.pose = np.array([1.0, 2.0, 3.05 - 4 * np.pi])
    x, ref = held.augment(np.arange(6.0), _preview(wrapped))
    np.testing.assert_array_equal(x[:6], np.arange(6.0))
    np.testing.assert_allclose(np.diff(ref[:, 2]), [0.1, 2 * np.pi - 6.2, 0.1, 0.1], atol=1e-12)
    assert x[8] - ref[0, 2] == pytest.approx(0.05, abs=1e-12)
    np.testing.assert_array_equal(x[6:8], [1.0, 2.0])


def test_pose_input_stays_on_the_last_steps_branch():
    """Next step's preview starts past the cut (−3.12 stored): its headings continue on the
    last step's branch (−3.12 + 2π ≈ π + 0.02), not from −3.12."""
    held = PoseInput(N, "NMPC-RTI")
    held.pose = np.array([0.0, 0.0, 3.1])
    held.augment(np.zeros(6), _preview([3.1, 3.12, 3.14, -3.12, -3.1]))
    _, ref = held.augment(np.zeros(6), _preview([-3.12, -3.1, -3.08, -3.06, -3.04]))
    assert ref[0, 2] == pytest.approx(-3.12 + 2 * np.pi, abs=1e-12)
    held.reset()
    assert held.pose is None
    assert held.ref_heading is None


class _Recorder:
    """Stands in for LMPCQPData: records where it was linearised."""

    horizon, nx = N, 6

    def __init__(self) -> None:
        self.calls: list[tuple[np.ndarray, bool | None]] = []

    def linearize(self, points, *, exact, uniform):
        self.calls.append((points.copy(), uniform))


def test_operating_point_relinearises_only_past_the_threshold():
    data = _Recorder()
    lin = Linearizer(
        data, LinearizationMode.OPERATING_POINT, np.eye(3), 0.05, exact=False, varying=True
    )
    x = np.zeros(6)
    assert lin.update(x, None)  # no operating point yet
    x[0] = 0.04
    assert not lin.update(x, None)  # moved 0.04 <= 0.05
    x[0] = 0.06
    assert lin.update(x, None)  # moved 0.06 from the last point (0)
    x[0] = 0.1
    assert not lin.update(x, None)  # 0.04 from the new point
    assert lin.count == 2 == len(data.calls)
    points, uniform = data.calls[-1]
    assert uniform is True
    np.testing.assert_array_equal(points[:, 0], np.full(N + 1, 0.06))
    lin.invalidate()
    assert lin.update(x, None)
    lin.reset()
    assert lin.count == 0


def test_ltv_linearises_along_the_shifted_plan():
    data = _Recorder()
    lin = Linearizer(data, LinearizationMode.LTV, np.eye(3), 0.05, exact=False, varying=True)
    plan = np.arange((N + 1) * 6, dtype=float).reshape(N + 1, 6)
    x0 = -np.ones(6)
    assert lin.update(x0, plan)
    points, uniform = data.calls[-1]
    assert uniform is None
    np.testing.assert_array_equal(points[0], x0)
    np.testing.assert_array_equal(points[1:N], plan[2:])
    np.testing.assert_array_equal(points[N], plan[N])


def test_speed_independent_model_is_never_relinearised():
    data = _Recorder()
    lin = Linearizer(data, LinearizationMode.LTV, np.eye(3), 0.0, exact=False, varying=False)
    assert not lin.update(np.full(6, math.pi), np.ones((N + 1, 6)))
    assert data.calls == []
    assert lin.count == 0
