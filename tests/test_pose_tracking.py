"""Pose tracking in the NMPC (issue 14): the pose-augmented prediction, the path-frame error,
the set_pose interface and the PoseTrackingController wrapper.

Expected values come from the closed-form planar arc (kinematics.planar_pose_step), from
geometry (a displacement along/across the path direction) and from symmetry (a rotated world).
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mecanum_mpc.controllers.discretization import Discretization, radau_step
from mecanum_mpc.controllers.nmpc import NMPCConfig, NMPCSolver, NonlinearMPC
from mecanum_mpc.controllers.nmpc.pose_state import (
    PoseAugmentedDynamics,
    path_frame_error,
    unwrap_onto,
)
from mecanum_mpc.controllers.pose_tracking import PoseTrackingController
from mecanum_mpc.controllers.tuning import (
    OFFLINE_STEP_BUDGET_S,
    MPCTuning,
    TrackingMode,
    TrackingWeights,
)
from mecanum_mpc.kinematics import planar_pose_step
from mecanum_mpc.model import PlatformModel
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.platform_file import resolve_platform
from mecanum_mpc.pose_estimator import PoseEstimator
from mecanum_mpc.signals import Measurement, ReferencePreview


def _steady(model: PlatformModel, nu: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    x, _, u = model.inverse_dynamics(nu, np.zeros(3), np.zeros(model.n_disturbances))
    return np.ravel(np.asarray(x, dtype=float)), np.ravel(np.asarray(u, dtype=float))


@pytest.mark.parametrize("platform", ["paper", "mecanum4"])
def test_augmented_radau_step_follows_the_planar_arc(platform):
    """At constant body velocity (the model's steady state) the pose part of the Radau steps
    follows the exact arc of planar_pose_step, and the model part stays at rest in its state."""
    params = PlatformParams() if platform == "paper" else resolve_platform("mecanum4")
    model = PlatformModel(params)
    dyn = PoseAugmentedDynamics(model)
    nu = np.array([0.3, -0.2, 1.2])
    x_ss, u_ss = _steady(model, nu)
    step = radau_step(dyn, 0.01, 2)
    start = np.array([0.4, -1.1, 2.5])
    x = np.r_[x_ss, start]
    load = np.zeros(model.n_disturbances)
    for _ in range(100):
        x = np.ravel(np.asarray(step(x, u_ss, load), dtype=float))
    expected = planar_pose_step(start, nu, 1.0)
    np.testing.assert_allclose(x[: model.n_states], x_ss, rtol=1e-7, atol=1e-7)
    # Radau IIA (2 stages, order 3): local error ~ (ω·dt)⁴·|v|·dt, far below 1e-7 m.
    np.testing.assert_allclose(x[-3:], expected, atol=1e-7)


def test_path_frame_error_along_and_across():
    """A displacement d along the reference heading is (d, 0, 0); across it (0, d, 0)."""
    theta = 0.7
    ref = np.array([1.0, 2.0, theta])
    along = ref + np.array([0.05 * math.cos(theta), 0.05 * math.sin(theta), 0.0])
    across = ref + np.array([-0.02 * math.sin(theta), 0.02 * math.cos(theta), 0.0])
    e_on = np.ravel(ca.DM(path_frame_error(ref, ref)).full())
    e_along = np.ravel(ca.DM(path_frame_error(along, ref)).full())
    e_across = np.ravel(ca.DM(path_frame_error(across, ref)).full())
    np.testing.assert_allclose(e_on, 0.0, atol=1e-15)
    np.testing.assert_allclose(e_along, [0.05, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(e_across, [0.0, 0.02, 0.0], atol=1e-12)


@settings(max_examples=50, deadline=None)
@given(
    st.floats(-10, 10),
    st.floats(-10, 10),
    st.floats(-20, 20),
    st.floats(-1, 1),
    st.floats(-1, 1),
    st.integers(-3, 3),
)
def test_path_frame_error_keeps_distance_and_wraps_heading(x, y, theta, dx, dy, turns):
    """The rotation keeps the distance; a heading 2π·k away, unwrapped, is no error."""
    ref = np.array([x, y, theta])
    pose = np.array([x + dx, y + dy, theta + 2.0 * math.pi * turns + 0.1])
    pose[2] = unwrap_onto(pose[2], theta)
    e = np.ravel(ca.DM(path_frame_error(pose, ref)).full())
    assert math.hypot(e[0], e[1]) == pytest.approx(math.hypot(dx, dy), abs=1e-9)
    assert e[2] == pytest.approx(0.1, abs=1e-9)


def test_set_pose_validates_and_needs_pose_mode():
    ctl = NonlinearMPC(NMPCConfig(solver=NMPCSolver.RTI, track=TrackingMode.POSE))
    for bad in ([0.0, 0.0], [0.0, np.nan, 0.0], "abc", [1.0, 2.0, np.inf]):
        with pytest.raises(ValueError, match="pose must be 3 finite"):
            ctl.set_pose(bad)
    velocity = NonlinearMPC(NMPCConfig(solver=NMPCSolver.RTI))
    with pytest.raises(ValueError, match="tracks the velocity"):
        velocity.set_pose([0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="does not track the pose"):
        PoseTrackingController(velocity, PoseEstimator(PlatformParams()))
    # A pose-mode step without a pose (or without a reference pose) is refused.
    n = ctl.horizon
    preview = ReferencePreview(
        time_s=np.arange(n + 1) * 0.01,
        body_velocity=np.zeros((n + 1, 3)),
        body_acceleration=np.zeros((n + 1, 3)),
    )
    with pytest.raises(ValueError, match="set_pose"):
        ctl.step(0.0, Measurement.from_readings(np.zeros(3), np.zeros(3)), preview)
    ctl.set_pose([0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="reference with poses"):
        ctl.step(0.0, Measurement.from_readings(np.zeros(3), np.zeros(3)), preview)


def test_pose_mode_config_errors():
    with pytest.raises(ValueError, match="REDUCED_RK4"):
        NMPCConfig(track=TrackingMode.POSE, discretization=Discretization.REDUCED_RK4)
    weights = TrackingWeights(position=(1e4, 1e3))
    with pytest.raises(ValueError, match="equal along/cross"):
        NMPCConfig(
            solver=NMPCSolver.RTI, track=TrackingMode.POSE, tuning=MPCTuning(weights=weights)
        )
    with pytest.raises(ValueError, match="track must be a TrackingMode"):
        NMPCConfig(track="pose")
    with pytest.raises(ValueError, match="position"):
        TrackingWeights(position=(1.0, -1.0))
    with pytest.raises(ValueError, match="heading"):
        TrackingWeights(heading=math.nan)


@pytest.mark.parametrize("solver", [NMPCSolver.RTI, NMPCSolver.IPOPT])
def test_heading_branch_does_not_matter(solver):
    """A pose given with θ + 2π·k (e.g. wrapped by a localisation system) is the same pose:
    the same voltages, and a robot 0.02 m off the reference is pushed back (not the same
    voltages as on it)."""
    # The offline budget: a wall-clock one cuts the initial sweeps wherever the load says.
    tuning = MPCTuning(step_budget_s=OFFLINE_STEP_BUDGET_S)
    config = NMPCConfig(solver=solver, track=TrackingMode.POSE, tuning=tuning)
    n = config.tuning.horizon
    theta = 3.1 + 0.5 * 0.01 * np.arange(n + 1)  # turning at 0.5 rad/s through π
    pose = np.column_stack([np.zeros(n + 1), np.zeros(n + 1), theta])
    preview = ReferencePreview(
        time_s=np.arange(n + 1) * 0.01,
        body_velocity=np.tile([0.0, 0.0, 0.5], (n + 1, 1)),
        body_acceleration=np.zeros((n + 1, 3)),
        pose=pose,
    )
    model = PlatformModel(PlatformParams())
    x_ss, _ = _steady(model, np.array([0.0, 0.0, 0.5]))
    measurement = Measurement.from_readings(x_ss[:3], x_ss[3:])
    volts = []
    for start in ([0.0, 0.0, 3.1], [0.0, 0.0, 3.1 - 2 * math.pi], [0.02, 0.0, 3.1]):
        ctl = NonlinearMPC(config)
        ctl.set_pose(start)
        volts.append(ctl.step(0.0, measurement, preview).voltages)
    np.testing.assert_allclose(volts[1], volts[0], atol=1e-6)
    assert np.max(np.abs(volts[2] - volts[0])) > 0.05
