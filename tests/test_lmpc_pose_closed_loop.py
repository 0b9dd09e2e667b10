"""The pose-tracking LMPC in closed loop (issue 14): the drift of velocity tracking removed
under payload and load, four wheels within their limits, and the same voltages in a turned and
shifted world."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pose_cases import loaded_case, moved_reference

from mecanum_mpc.benchmark import PlantOptions
from mecanum_mpc.closed_loop import run_closed_loop
from mecanum_mpc.controllers.lmpc import LinearMPC, LMPCConfig
from mecanum_mpc.controllers.pose_tracking import PoseTrackingController
from mecanum_mpc.controllers.tuning import OFFLINE_STEP_BUDGET_S, MPCTuning, TrackingMode
from mecanum_mpc.metrics import compute_metrics
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.plant_state import PlantState
from mecanum_mpc.platform_file import resolve_platform
from mecanum_mpc.pose_estimator import PoseEstimator
from mecanum_mpc.reference import EnvelopePolicy, generate_reference
from mecanum_mpc.reference_profile import SampledReference
from mecanum_mpc.scenario import load_scenario
from mecanum_mpc.simulator import Simulator

# Offline budget: the outcome must not depend on how loaded the test machine is.
OFFLINE = MPCTuning(step_budget_s=OFFLINE_STEP_BUDGET_S)


def _controller(params, track):
    ctl = LinearMPC(LMPCConfig(params=params, track=track, tuning=OFFLINE))
    if track is TrackingMode.POSE:
        return PoseTrackingController(ctl, PoseEstimator(params))
    return ctl


def _check_pose_run(m) -> None:
    assert m.final_position_drift_m < 5e-3
    assert abs(m.final_heading_drift_rad) < 0.01
    assert m.peak_position_drift_m < 0.03
    assert m.peak_voltage_ratio <= 1.0 + 1e-9
    assert m.peak_friction_effort <= 1.0 + 0.02
    assert m.fallback_count == 0


def test_pose_lmpc_ends_on_the_loaded_paper_step():
    """paper_step, 5 kg payload, 0.3 N·m per wheel, odometry only: the pose-tracking LMPC
    ends within 5 mm and 0.01 rad of the reference pose (measured: 0.25 mm, 2.6 mrad; the
    heading offset is the unknown load's yaw torque over the heading weight, no integral
    action) and keeps the voltage and friction limits."""
    params, ref, plant = loaded_case("paper_step")
    log = run_closed_loop(Simulator(plant), _controller(params, TrackingMode.POSE), ref)
    _check_pose_run(compute_metrics(log, plant.params))


def test_velocity_lmpc_drifts_where_the_pose_lmpc_does_not():
    """The same run with velocity tracking drifts by ~0.8 m (issue 14: 0.81 m)."""
    params, ref, plant = loaded_case("paper_step")
    log = run_closed_loop(Simulator(plant), _controller(params, TrackingMode.VELOCITY), ref)
    assert compute_metrics(log, plant.params).final_position_drift_m > 0.5


@pytest.mark.filterwarnings("ignore:scenario .paper_step. .* clipped")
def test_pose_lmpc_on_four_wheels_within_limits():
    """mecanum4 (n = 4, state ν), paper_step clipped to its envelope, 5 kg and 0.3 N·m per
    wheel: within the voltage and friction limits, ends on the reference pose."""
    params = resolve_platform("mecanum4")
    ref = generate_reference(load_scenario("paper_step"), 0.01, params, policy=EnvelopePolicy.CLIP)
    plant = PlantOptions(payload_kg=5.0, load_torque_nm=(0.3,) * 4).plant_config(
        params, ref.duration_s
    )
    log = run_closed_loop(Simulator(plant), _controller(params, TrackingMode.POSE), ref)
    m = compute_metrics(log, plant.params)
    _check_pose_run(m)
    assert np.abs(log.applied_voltages).max() <= params.supply_voltage_v + 1e-12


@pytest.mark.slow
def test_aggressive_is_recovered_after_the_stop():
    """``aggressive`` (beyond the envelope) with issue 14's plant: 5 kg, 0.3 N·m per wheel,
    true μ = 0.6, noise and the 20 Hz localisation (odometry alone drifts when the wheels
    slip). The slip makes the error large on the way (bounded: under 0.3 m); the robot is back
    within 20 mm at the end, without a fallback and within the voltage limit."""
    from mecanum_mpc.controllers.registry import ControllerKind, ControllerOptions, make_controller
    from mecanum_mpc.localisation import LocalisationConfig

    params = PlatformParams()
    ref = generate_reference(load_scenario("aggressive"), 0.01, params, EnvelopePolicy.PASS)
    plant = PlantOptions(
        payload_kg=5.0,
        friction_coefficient=0.6,
        load_torque_nm=(0.3, 0.3, 0.3),
        noise=True,
        localisation=LocalisationConfig.typical(),
    ).plant_config(params, ref.duration_s)
    options = ControllerOptions(track=TrackingMode.POSE, step_budget_s=OFFLINE_STEP_BUDGET_S)
    ctl = make_controller(ControllerKind.LMPC, params, options)
    log = run_closed_loop(Simulator(plant), ctl, ref, scenario="aggressive")
    m = compute_metrics(log, plant.params)
    assert m.peak_position_drift_m < 0.3
    assert m.final_position_drift_m < 0.02
    assert m.fallback_count == 0
    assert m.peak_voltage_ratio <= 1.0 + 1e-9


def test_rotated_world_gives_the_same_voltages():
    """Planar motion is invariant under rigid motions of the world: started at a turned and
    shifted pose on the same turned and shifted task (spin_translate through θ = π, 5 kg,
    0.3 N·m per wheel, 1 s), the pose LMPC applies the same voltages."""
    params, ref, plant = loaded_case("spin_translate")
    base = SampledReference(ref.dt, ref.body_velocity, ref.body_acceleration, ref.pose)
    start = np.array([3.0, -2.0, 2.9])
    runs = []
    for reference, pose in ((base, np.zeros(3)), (moved_reference(base, start), start)):
        log = run_closed_loop(
            Simulator(plant),
            _controller(params, TrackingMode.POSE),
            reference,
            duration_s=1.0,
            initial_state=PlantState.at_rest(pose),
        )
        runs.append(log.commanded_voltages)
    # The problems differ only in round-off (cos θ, sin θ of other angles in the estimator
    # and in e_0); OSQP's iterates follow them to far below its tolerance (eps_abs 1e-4 of the
    # scaled voltages, 2.4 mV).
    np.testing.assert_allclose(runs[1], runs[0], rtol=0.0, atol=2.4e-3)
    assert math.isfinite(float(np.sum(runs[0])))
