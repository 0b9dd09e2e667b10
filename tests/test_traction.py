"""Traction estimation against the plant's truth: slip found, μ measured, no false alarms."""

from __future__ import annotations

import numpy as np
import pytest

from mecanum_mpc.controllers.tuning import OFFLINE_STEP_BUDGET_S
from mecanum_mpc.imu import IMUConfig
from mecanum_mpc.kinematics import speed_matrix
from mecanum_mpc.model import PlatformModel
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.platform_file import resolve_platform
from mecanum_mpc.signals import IMUReading, Measurement
from mecanum_mpc.simulator import PlantConfig, Simulator
from mecanum_mpc.traction import TractionEstimator, TractionTuning
from mecanum_mpc.traction_bounds import FrictionBounds

DT = 0.01
PAPER = PlatformParams()
SLIPPING_M_S = 0.01  # the metrics' threshold: a step slips above 10 mm/s
NOISY = {"speed_noise_std_rad_s": 0.3, "speed_quantum_rad_s": 0.15, "current_noise_std_a": 0.02}


def _open_loop(mu, voltages, steps=30, **plant):
    """The plant at rest on a floor of μ, driven by constant voltages, and the estimator
    beside it: per step the estimate and the plant's report."""
    sim = Simulator(PlantConfig(params=PAPER.replace(friction_coefficient=mu), seed=0, **plant))
    estimator = TractionEstimator(PlatformModel(PAPER), DT)
    estimator.update(0.0, sim.reset(), np.zeros(3))
    out = []
    for k in range(steps):
        m = sim.step(voltages, DT)
        out.append((estimator.update((k + 1) * DT, m, voltages), sim.last_step))
    return estimator, out


@pytest.mark.parametrize("mu", [0.3, 0.45, 0.6])
def test_hand_built_slip_is_found_on_the_first_sample_and_mu_measured(mu):
    """8 V against −8 V on wheels 1 and 2 ask several times μN of them (the wheels spin, the
    robot barely moves): both slip from the first interval, wheel 3 carries nothing."""
    estimator, out = _open_loop(mu, np.array([8.0, -8.0, 0.0]), **NOISY)
    estimate, report = out[0]
    truly = np.abs(report.slip_velocity_peak) > SLIPPING_M_S
    np.testing.assert_array_equal(truly, [True, True, False])
    np.testing.assert_array_equal(estimate.slipping, truly)
    for estimate, report in out:  # never a wheel that does not slip (2 mm/s: creep at most)
        assert not (estimate.slipping & (np.abs(report.slip_velocity_peak) < 2e-3)).any()
    # The bound handed on: the measured μ less the 5 % margin, within 3 % of μ.
    margin = estimator.tuning.margin
    np.testing.assert_allclose(estimator.friction[:2], (1 - margin) * mu, rtol=0.03)
    assert estimator.friction[2] == PAPER.friction_coefficient  # never tested


def test_nominal_floor_gentle_motion_is_not_a_slip():
    """3 V on a μ = 0.8 floor: far inside the friction limit, noise on: no flag in 100 steps."""
    estimator, out = _open_loop(0.8, np.array([3.0, 0.0, -3.0]), steps=100, **NOISY)
    assert max(np.abs(r.slip_velocity_peak).max() for _, r in out) < 2e-3
    assert not any(e.slipping.any() for e, _ in out)
    np.testing.assert_array_equal(estimator.friction, 0.8)


def test_deficit_noise_is_what_the_docstring_says():
    """At rest with 0.3 rad/s of encoder noise the deficit's spread is about
    J_u·(√2·σ/dt)/a ≈ 0.1 N (the module docstring's figure), far below the 1 N threshold."""
    _, out = _open_loop(0.8, np.zeros(3), steps=300, speed_noise_std_rad_s=0.3)
    deficits = np.array([e.traction_deficit_n for e, _ in out])
    model = PlatformModel(PAPER)
    expected = model.motor_constants.drive_inertia_kgm2 * np.sqrt(2) * 0.3 / DT
    expected /= model.contact_levers[0]
    assert np.sqrt(np.mean(deficits**2)) == pytest.approx(expected, rel=0.25)


def test_lost_samples_hold_the_estimate():
    estimator, _out = _open_loop(0.3, np.array([8.0, -8.0, 0.0]), steps=3)
    before = estimator.friction
    lost = Measurement.lost(3)
    estimate = estimator.update(0.04, lost, np.zeros(3))
    assert not estimate.evaluated
    np.testing.assert_array_equal(estimate.friction, before)
    assert np.isnan(estimate.traction_deficit_n).all()


def test_rigid_motion_residual_corroborates_on_four_wheels():
    platform = resolve_platform("mecanum4")
    estimator = TractionEstimator(PlatformModel(platform), DT)
    K = speed_matrix(platform)
    rolling = K @ np.array([0.5, 0.1, 0.2])
    zero = np.zeros(4)
    estimator.update(0.0, Measurement(rolling, zero), zero)
    assert not estimator.update(DT, Measurement(rolling, zero), zero).rigid_motion_evidence
    spinning = rolling + np.array([8.0, 0.0, 0.0, 0.0])  # one wheel 8 rad/s ahead
    assert estimator.update(2 * DT, Measurement(spinning, zero), zero).rigid_motion_evidence


def test_imu_disagreeing_with_the_wheels_corroborates():
    estimator = TractionEstimator(PlatformModel(PAPER), DT)
    K = speed_matrix(PAPER)
    zero = np.zeros(3)

    def sample(t, v, accel):
        return Measurement(K @ v, zero, imu=IMUReading(v[2], np.array(accel), t))

    # The wheels say 2 m/s² along x over each interval. The accelerometer agrees (mean of its
    # samples at both ends of an interval), then reads nothing: a body that does not follow.
    readings = [2.0, 2.0, 2.0, 0.0, 0.0]
    evidence = []
    for k, a in enumerate(readings):
        estimate = estimator.update(
            k * DT, sample(k * DT, np.array([0.02 * k, 0, 0]), [a, 0]), zero
        )
        evidence.append(estimate.imu_evidence)
    assert evidence == [None, False, False, False, True]
    no_imu = TractionEstimator(PlatformModel(PAPER), DT)
    no_imu.update(0.0, Measurement(zero, zero), zero)
    assert no_imu.update(DT, Measurement(zero, zero), zero).imu_evidence is None


@pytest.mark.parametrize(
    ("changes", "word"),
    [
        ({"slip_acceleration_threshold_m_s2": 0.0}, "slip_acceleration_threshold_m_s2"),
        ({"margin": 1.0}, "margin"),
        ({"probe_rate_per_s": -0.1}, "probe_rate_per_s"),
        ({"probe_usage": float("nan")}, "probe_usage"),
    ],
)
def test_tuning_errors_name_the_field(changes, word):
    with pytest.raises(ValueError, match=word):
        TractionTuning(**changes)


def test_update_errors_name_the_argument():
    estimator = TractionEstimator(PlatformModel(PAPER), DT)
    zero = np.zeros(3)
    with pytest.raises(ValueError, match="held_voltages"):
        estimator.update(0.0, Measurement(zero, zero), np.zeros(2))
    with pytest.raises(ValueError, match="measurement"):
        estimator.update(0.0, Measurement(np.zeros(4), np.zeros(4)), zero)
    with pytest.raises(ValueError, match="load_torque_nm"):
        estimator.update(0.0, Measurement(zero, zero), zero, load_torque_nm=[np.nan, 0, 0])
    with pytest.raises(ValueError, match="sample_time_s"):
        TractionEstimator(PlatformModel(PAPER), 0.0)
    with pytest.raises(ValueError, match="imu_mounting_point_m"):
        TractionEstimator(PlatformModel(PAPER), DT, imu_mounting_point_m=(0.0,))


def test_imu_config_mounting_point_is_used(monkeypatch):
    """With the IMU off-centre, the wheels' claim is taken at the same point: a pure turn
    at steady ω agrees with the centripetal reading −ω²·p."""
    point = (0.2, 0.0)
    estimator = TractionEstimator(PlatformModel(PAPER), DT, imu_mounting_point_m=point)
    K = speed_matrix(PAPER)
    v = np.array([0.0, 0.0, 2.0])
    zero = np.zeros(3)
    reading = IMUReading(2.0, np.array([-4.0 * 0.2, 0.0]), 0.0)
    estimator.update(0.0, Measurement(K @ v, zero, imu=reading), zero)
    reading = IMUReading(2.0, np.array([-4.0 * 0.2, 0.0]), DT)
    assert estimator.update(DT, Measurement(K @ v, zero, imu=reading), zero).imu_evidence is False
    assert IMUConfig(mounting_point_m=point).mounting_point_m == point


def test_closed_loop_first_flag_follows_the_first_true_slip():
    """LMPC believing μ = 0.8 on a floor of 0.3, noise on: the estimator flags within two
    samples of the plant's first slipping step, and only wheels that slip."""
    from mecanum_mpc.controllers.registry import ControllerOptions, make_controller
    from mecanum_mpc.reference import generate_reference
    from mecanum_mpc.scenario import load_scenario

    sim = Simulator(PlantConfig(params=PAPER.replace(friction_coefficient=0.3), seed=1, **NOISY))
    plain = make_controller("lmpc", PAPER, ControllerOptions(step_budget_s=OFFLINE_STEP_BUDGET_S))
    estimator = TractionEstimator(PlatformModel(PAPER), DT)
    ref = generate_reference(load_scenario("paper_step"), DT)
    # Observe only: the estimator runs beside the plain LMPC (the bound stays 0.8).
    m = sim.reset()
    held = np.zeros(3)
    first_true = first_flag = None
    for k in range(120):
        estimate = estimator.update(k * DT, m, held)
        if estimate.slipping.any() and first_flag is None:
            first_flag = k
            truly = np.abs(sim.last_step.slip_velocity_peak) > 2e-3
            assert not (estimate.slipping & ~truly).any()
        held = plain.step(k * DT, m, ref.preview(k, plain.horizon)).voltages
        m = sim.step(held, DT)
        if first_true is None and np.abs(sim.last_step.slip_velocity_peak).max() > SLIPPING_M_S:
            first_true = k + 1  # the sample at the end of this interval
    assert first_true is not None
    assert first_flag is not None
    assert first_true <= first_flag <= first_true + 2


def test_bounds_probe_at_the_documented_rate_and_hold_longer_on_the_same_floor():
    tuning = TractionTuning()
    bounds = FrictionBounds(1, 0.8, tuning)
    slip, roll = np.array([True]), np.array([False])
    bounds.update(slip, np.array([0.3]), DT)
    start = bounds.friction[0]
    assert start == pytest.approx((1 - tuning.margin) * 0.3)
    assert bounds.confidence()[0] == pytest.approx(1.0)
    # The wheel then carries its whole bound without slipping: a hold, then relative growth.
    held = round(tuning.probe_hold_s / DT)
    trace = []
    for _ in range(held + 100):
        bounds.update(roll, bounds.friction.copy(), DT)
        trace.append(bounds.friction[0])
    trace = np.array(trace)
    first = int(np.flatnonzero(trace > start)[0])
    assert abs(first - held) <= 1  # the hold, to a sample (time accumulates in floating point)
    np.testing.assert_allclose(
        trace[first + 1 :] / trace[first:-1], 1 + tuning.probe_rate_per_s * DT
    )
    assert bounds.confidence()[0] < 1.0  # the grown part is untested
    # A slip while probing that measures the same μ: the next hold is twice as long.
    bounds.update(slip, np.array([0.305]), DT)
    for _ in range(2 * held - 2):
        bounds.update(roll, bounds.friction.copy(), DT)
    assert bounds.friction[0] == pytest.approx((1 - tuning.margin) * 0.305)
    for _ in range(3):
        bounds.update(roll, bounds.friction.copy(), DT)
    assert bounds.friction[0] > (1 - tuning.margin) * 0.305
    # A slip on another μ (a new floor) resets the hold.
    bounds.update(slip, np.array([0.5]), DT)
    for _ in range(held + 2):
        bounds.update(roll, bounds.friction.copy(), DT)
    assert bounds.friction[0] > (1 - tuning.margin) * 0.5
    # Idle (the bound far from used) grows at the idle rate, never above the nominal μ.
    for _ in range(5000):
        bounds.update(roll, np.array([0.0]), DT)
    assert bounds.friction[0] == 0.8
