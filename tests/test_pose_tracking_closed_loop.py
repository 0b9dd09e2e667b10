"""Pose tracking in closed loop (issue 14): drift removed under payload and load, any platform,
and the same voltages in a rotated and shifted world (the cost is in the path frame)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pose_cases import loaded_case, moved_reference

from mecanum_mpc.benchmark import PlantOptions
from mecanum_mpc.closed_loop import run_closed_loop
from mecanum_mpc.controllers.nmpc import NMPCConfig, NMPCSolver, NonlinearMPC
from mecanum_mpc.controllers.pose_tracking import PoseTrackingController
from mecanum_mpc.controllers.tuning import OFFLINE_STEP_BUDGET_S, MPCTuning, TrackingMode
from mecanum_mpc.metrics import compute_metrics
from mecanum_mpc.plant_state import PlantState
from mecanum_mpc.platform_file import resolve_platform
from mecanum_mpc.pose_estimator import PoseEstimator
from mecanum_mpc.reference import EnvelopePolicy, generate_reference
from mecanum_mpc.reference_profile import SampledReference
from mecanum_mpc.scenario import load_scenario
from mecanum_mpc.simulator import Simulator

# Offline budget: the outcome must not depend on how loaded the test machine is.
OFFLINE = MPCTuning(step_budget_s=OFFLINE_STEP_BUDGET_S)


def _controller(params, solver, track):
    ctl = NonlinearMPC(NMPCConfig(params=params, solver=solver, track=track, tuning=OFFLINE))
    if track is TrackingMode.POSE:
        return PoseTrackingController(ctl, PoseEstimator(params))
    return ctl


@pytest.mark.parametrize(
    "solver", [NMPCSolver.RTI, pytest.param(NMPCSolver.IPOPT, marks=pytest.mark.slow)]
)
def test_pose_tracking_removes_the_drift_of_velocity_tracking(solver):
    """paper_step, 5 kg payload, 0.3 N·m per wheel, odometry only (no localisation sensor).

    Velocity tracking drifts by ~0.8 m (issue 14: 0.81 m); pose tracking ends within 5 mm
    and 0.01 rad of the reference pose (measured: 0.3 mm, 2.7 mrad), and keeps the voltage
    and friction limits.
    """
    params, ref, plant = loaded_case("paper_step")
    metrics = {}
    for track in (TrackingMode.VELOCITY, TrackingMode.POSE):
        log = run_closed_loop(Simulator(plant), _controller(params, solver, track), ref)
        metrics[track] = compute_metrics(log, plant.params)
    velocity, pose = metrics[TrackingMode.VELOCITY], metrics[TrackingMode.POSE]
    assert velocity.final_position_drift_m > 0.5
    assert pose.final_position_drift_m < 5e-3
    assert abs(pose.final_heading_drift_rad) < 0.01
    assert pose.peak_position_drift_m < 0.03
    assert pose.peak_voltage_ratio <= 1.0 + 1e-9
    assert pose.peak_friction_effort <= 1.0 + 0.02


@pytest.mark.filterwarnings("ignore:scenario .paper_step. .* clipped")
def test_pose_tracking_on_four_wheels():
    """mecanum4 (n = 4, state ν), paper_step (clipped to its envelope) with 5 kg and 0.3 N·m
    per wheel."""
    params = resolve_platform("mecanum4")
    ref = generate_reference(load_scenario("paper_step"), 0.01, params, policy=EnvelopePolicy.CLIP)
    plant = PlantOptions(payload_kg=5.0, load_torque_nm=(0.3,) * 4).plant_config(
        params, ref.duration_s
    )
    log = run_closed_loop(
        Simulator(plant), _controller(params, NMPCSolver.RTI, TrackingMode.POSE), ref
    )
    m = compute_metrics(log, plant.params)
    assert m.final_position_drift_m < 5e-3
    assert abs(m.final_heading_drift_rad) < 0.01
    assert m.fallback_count == 0


@pytest.mark.parametrize(
    "solver", [NMPCSolver.RTI, pytest.param(NMPCSolver.IPOPT, marks=pytest.mark.slow)]
)
def test_rotated_world_gives_the_same_voltages(solver):
    """Planar motion is invariant under rigid motions of the world: the robot started at a
    turned and shifted pose on the same turned and shifted task applies the same voltages
    (spin_translate, 5 kg, 0.3 N·m per wheel)."""
    params, ref, plant = loaded_case("spin_translate")
    base = SampledReference(ref.dt, ref.body_velocity, ref.body_acceleration, ref.pose)
    # The reference turns by 0.79 rad in the first second: from θ = 2.9 it passes π, so the
    # estimator's wrapped heading and the reference's unwrapped one part by 2π.
    start = np.array([3.0, -2.0, 2.9])
    runs = []
    for reference, pose in ((base, np.zeros(3)), (moved_reference(base, start), start)):
        ctl = _controller(params, solver, TrackingMode.POSE)
        log = run_closed_loop(
            Simulator(plant),
            ctl,
            reference,
            duration_s=1.0,
            initial_state=PlantState.at_rest(pose),
        )
        runs.append(log.commanded_voltages)
    # Equal up to the solvers' tolerances (the problems differ in their numbers: cos θ, sin θ
    # in the Jacobians, |X| ~ 3 m): IPOPT converges to 1e-6, OSQP stops at eps_abs = 1e-4 on
    # the voltages scaled by U_max = 24 V (measured: ≤ 0.74 mV, decaying after the first steps).
    tolerance = 1e-4 if solver is NMPCSolver.IPOPT else 1e-4 * 24.0
    np.testing.assert_allclose(runs[1], runs[0], rtol=0.0, atol=tolerance)
    assert math.isfinite(float(np.sum(runs[0])))
