"""The simulated IMU against the plant's true motion (noise off: exact; noise on: statistics)."""

from __future__ import annotations

import numpy as np
import pytest

from mecanum_mpc.controllers.registry import ControllerOptions, make_controller
from mecanum_mpc.controllers.tuning import OFFLINE_STEP_BUDGET_S
from mecanum_mpc.faults import FaultKind, FaultSpec
from mecanum_mpc.imu import IMUConfig, IMUSensor, rigid_point_acceleration
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.reference import generate_reference
from mecanum_mpc.scenario import load_scenario
from mecanum_mpc.signals import IMUReading
from mecanum_mpc.simulator import PlantConfig, Simulator

DT = 0.01
VOLTAGES = np.array([12.0, -4.0, 7.0])  # accelerates, turns and slides at once


def test_rigid_point_acceleration_limit_cases():
    # Pure rotation at constant ω: the centripetal −ω²·p, pointing at the centre.
    p = np.array([0.2, -0.1])
    np.testing.assert_allclose(rigid_point_acceleration([0, 0, 3.0], [0, 0, 0], p), -9.0 * p)
    # Angular acceleration from rest: the tangential ω̇ × p = ω̇·(−p_y, p_x).
    np.testing.assert_allclose(rigid_point_acceleration([0, 0, 0], [0, 0, 2.0], p), [0.2, 0.4])
    # Steady turn at the origin: a = ω × v, e.g. v = (1, 0), ω = 2: (0, 2).
    np.testing.assert_allclose(rigid_point_acceleration([1, 0, 2], [0, 0, 0], [0, 0]), [0, 2])


def test_noise_off_equals_newtons_law_on_the_plant_forces():
    """At the CG the specific force is (Eᵀ·F)_xy/m (Newton), with the plant's contact forces."""
    point = (0.0, 0.0)
    sim = Simulator(PlantConfig(imu=IMUConfig(rate_hz=1000.0, mounting_point_m=point)))
    sim.reset()
    params = PlatformParams()
    for _ in range(30):
        measurement = sim.step(VOLTAGES, DT)
        y = sim.state_vector
        _, force = (np.array(v).ravel() for v in sim._eqs.contact(y))
        newton = (sim._eqs.E.T @ force)[:2] / params.mass_kg
        np.testing.assert_allclose(measurement.imu.specific_force_m_s2, newton, atol=1e-9)
        assert measurement.imu.yaw_rate_rad_s == pytest.approx(y[8], abs=1e-12)
        assert measurement.imu.new_sample


def test_noise_off_matches_finite_differences_of_the_true_motion():
    """At an off-centre mount: central differences of the true velocity, a second method."""
    point = np.array([0.15, -0.08])
    h = 2.0e-4
    sim = Simulator(PlantConfig(imu=IMUConfig(rate_hz=1.0 / h, mounting_point_m=tuple(point))))
    sim.reset()
    velocities, readings = [], []
    for _ in range(400):
        measurement = sim.step(0.5 * VOLTAGES, h)  # the wheels roll: a smooth motion
        velocities.append(sim.state.body_velocity.copy())
        readings.append(measurement.imu.specific_force_m_s2)
        assert np.abs(sim.last_step.slip_velocity_peak).max() < 5e-3
    v = np.array(velocities)
    for k in range(100, 398, 37):
        nu_dot = (v[k + 1] - v[k - 1]) / (2 * h)
        expected = rigid_point_acceleration(v[k], nu_dot, point)
        np.testing.assert_allclose(readings[k], expected, atol=1e-4 * np.abs(expected).max())


def test_samples_held_between_updates_at_the_sensor_rate():
    sim = Simulator(PlantConfig(imu=IMUConfig(rate_hz=25.0)))
    sim.reset()
    flags, values = [], []
    for _ in range(12):
        m = sim.step(VOLTAGES, DT)
        flags.append(m.imu.new_sample)
        values.append(m.imu.yaw_rate_rad_s)
    # Period 40 ms at a 10 ms loop: a new sample at t = 0.04, 0.08, 0.12 s, held otherwise.
    assert flags == [False, False, False, True] * 3
    for k in range(12):
        if not flags[k]:
            newest = max(j for j in range(-1, k) if j == -1 or flags[j])
            assert values[k] == (0.0 if newest == -1 else values[newest])


def test_noise_and_bias_statistics_at_rest():
    config = IMUConfig(
        gyro_noise_std=0.01,
        accel_noise_std=0.05,
        gyro_bias_rad_s=0.02,
        accel_bias_m_s2=(0.1, -0.2),
    )
    sim = Simulator(PlantConfig(imu=config, seed=4))
    sim.reset()
    n = 3000
    gyro = np.empty(n)
    accel = np.empty((n, 2))
    for k in range(n):
        m = sim.step(np.zeros(3), DT)
        gyro[k], accel[k] = m.imu.yaw_rate_rad_s, m.imu.specific_force_m_s2
    # At rest the truth is 0: the mean is the bias (within 5 standard errors), the spread the
    # white noise (within 6 %: the standard error of a std over 3000 samples is 1.3 %).
    assert abs(gyro.mean() - 0.02) < 5 * 0.01 / np.sqrt(n)
    np.testing.assert_allclose(accel.mean(axis=0), [0.1, -0.2], atol=5 * 0.05 / np.sqrt(n))
    assert gyro.std() == pytest.approx(0.01, rel=0.06)
    np.testing.assert_allclose(accel.std(axis=0), 0.05, rtol=0.06)


def test_bias_random_walk_increments():
    walk = 0.003
    sensor = IMUSensor(IMUConfig(gyro_bias_walk_std=walk, accel_bias_walk_std=2 * walk), seed=1)
    biases = []
    for k in range(4001):
        sensor.sample(k * DT, np.zeros(3), np.zeros(3))
        biases.append(sensor.biases[0])
    steps = np.diff(biases)
    # A Wiener process: increments of std walk·√Δt, uncorrelated.
    assert steps.std() == pytest.approx(walk * np.sqrt(DT), rel=0.06)
    assert abs(np.corrcoef(steps[:-1], steps[1:])[0, 1]) < 0.06


def test_seeded_and_separate_from_encoder_noise():
    base = {"speed_noise_std_rad_s": 0.3, "current_noise_std_a": 0.02, "seed": 9}
    plain = Simulator(PlantConfig(**base))
    with_imu = Simulator(PlantConfig(**base, imu=IMUConfig.typical()))
    again = Simulator(PlantConfig(**base, imu=IMUConfig.typical()))
    for sim in (plain, with_imu, again):
        sim.reset()
    for _ in range(20):
        a, b, c = (s.step(VOLTAGES, DT) for s in (plain, with_imu, again))
        np.testing.assert_array_equal(a.motor_speeds, b.motor_speeds)  # stream untouched
        np.testing.assert_array_equal(a.currents, b.currents)
        assert a.imu is None
        assert b.imu.yaw_rate_rad_s == c.imu.yaw_rate_rad_s  # seeded: reproducible
        np.testing.assert_array_equal(b.imu.specific_force_m_s2, c.imu.specific_force_m_s2)


@pytest.mark.parametrize(
    ("changes", "word"),
    [
        ({"rate_hz": 0.0}, "rate_hz"),
        ({"gyro_noise_std": -1.0}, "gyro_noise_std"),
        ({"accel_bias_walk_std": float("nan")}, "accel_bias_walk_std"),
        ({"mounting_point_m": (0.1,)}, "mounting_point_m"),
        ({"seed_offset": -3}, "seed_offset"),
    ],
)
def test_config_errors_name_the_field(changes, word):
    with pytest.raises(ValueError, match=word):
        IMUConfig(**changes)


def test_reading_and_plant_config_validation():
    with pytest.raises(ValueError, match="specific_force_m_s2"):
        IMUReading(0.0, np.array([np.nan, 0.0]), 0.0)
    with pytest.raises(ValueError, match="imu"):
        PlantConfig(imu="yes")


@pytest.mark.parametrize("kind", ["pi", "lmpc", "lmpc+ekf"])
def test_controllers_and_supervision_ignore_the_imu(kind):
    """The same voltages with and without an IMU, a dropout fault keeping the supervisor busy."""
    name, _, ekf = kind.partition("+")
    faults = (FaultSpec(FaultKind.DROPOUT, wheel=0, probability=0.2),)
    runs = []
    for imu in (None, IMUConfig.typical()):
        sim = Simulator(PlantConfig(imu=imu, faults=faults, seed=2))
        # The offline budget: a wall-clock one stops solves wherever the machine's load says.
        options = ControllerOptions(offset_free=bool(ekf), step_budget_s=OFFLINE_STEP_BUDGET_S)
        controller = make_controller(name, PlatformParams(), options)
        controller.reset()
        ref = generate_reference(load_scenario("paper_step"), DT)
        m = sim.reset()
        volts = []
        for k in range(60):
            result = controller.step(k * DT, m, ref.preview(k, controller.horizon))
            volts.append(result.voltages)
            m = sim.step(result.voltages, DT)
        runs.append(np.array(volts))
    np.testing.assert_array_equal(runs[0], runs[1])
