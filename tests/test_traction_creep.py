"""Slips the motor dynamics cannot see on three wheels: the gyroscope against the wheels' yaw
rate, its bias, the creep test, and the cautious launch (issue 13)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from mecanum_mpc.imu import IMUConfig
from mecanum_mpc.kinematics import speed_matrix
from mecanum_mpc.model import PlatformModel
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.platform_file import resolve_platform
from mecanum_mpc.signals import IMUReading, Measurement
from mecanum_mpc.simulator import PlantConfig, Simulator
from mecanum_mpc.traction import TractionEstimator, TractionTuning
from mecanum_mpc.traction_bounds import FrictionBounds
from mecanum_mpc.traction_imu import ImuSlipTest

DT = 0.01
PAPER = PlatformParams()
NOISY = {"speed_noise_std_rad_s": 0.3, "speed_quantum_rad_s": 0.15, "current_noise_std_a": 0.02}
LAUNCH = np.array([2.5, 3.1, -6.6])  # the aggressive launch's first voltages: 0.77·N on wheel 3


def _imu_test(params=PAPER, tuning=None) -> tuple[ImuSlipTest, np.ndarray, np.ndarray]:
    model = PlatformModel(params)
    K = speed_matrix(params)
    levers = np.asarray(model.contact_levers, dtype=float)
    return (
        ImuSlipTest(np.linalg.pinv(K), levers, np.zeros(2), tuning or TractionTuning()),
        K,
        levers,
    )


def _sample(t, speeds, gyro):
    n = len(speeds)
    return Measurement(np.asarray(speeds, float), np.zeros(n), imu=IMUReading(gyro, np.zeros(2), t))


@pytest.mark.parametrize("platform", ["kubela2008", "mecanum4"])
@pytest.mark.parametrize("wheel", [0, 1, 2])
def test_a_steady_creep_shows_at_its_full_size_against_the_gyro(platform, wheel):
    """Wheels at K·ν plus a constant offset δ on one wheel (a slip of a·δ that neither grows
    nor shrinks), the gyroscope reading the body's ω plus its bias, the bias known: the
    single-wheel explanation of that wheel is the imposed slip, exactly."""
    params = PAPER if platform == "kubela2008" else resolve_platform(platform)
    test, K, levers = _imu_test(params)
    nu, bias = np.array([0.4, -0.2, 0.7]), 0.005
    test.gyro_bias = bias
    slip = 0.02  # [m/s]
    speeds = K @ nu
    speeds[wheel] += slip / levers[wheel]
    n = len(speeds)
    check = test.check(
        _sample(0, speeds, nu[2] + bias), _sample(DT, speeds, nu[2] + bias), np.zeros(n)
    )
    assert check.gyro_evidence
    assert test.gyro_slip_speeds(check)[wheel] == pytest.approx(slip, rel=1e-9)
    # A wheel that does not slip: the wheels and the gyro agree to rounding.
    still = K @ nu
    rolling = test.check(
        _sample(0, still, nu[2] + bias), _sample(DT, still, nu[2] + bias), 0 * still
    )
    assert abs(rolling.yaw_rate_residual_rad_s) < 1e-12
    assert not rolling.gyro_evidence


def test_the_threshold_is_the_documented_slip_on_the_paper_robot():
    """0.012 rad/s is about 8 mm/s of slip on one wheel: 5 mm/s is no evidence, 11 mm/s is."""
    test, K, levers = _imu_test()
    nu = np.array([0.3, 0.1, 0.0])
    for slip, expected in ((0.005, False), (0.011, True)):
        speeds = K @ nu
        speeds[1] += slip / levers[1]
        check = test.check(_sample(0.0, speeds, 0.0), _sample(DT, speeds, 0.0), np.zeros(3))
        assert check.gyro_evidence is expected


def test_gyro_bias_is_learnt_at_rest_and_never_flags_there():
    """The plant at rest, encoders and a consumer IMU noisy and biased (IMUConfig.typical):
    no slip and no IMU evidence in 3 s, and the bias estimate converges to the sensor's true
    bias (gain 0.1 at rest: τ = 10 samples, its noise ≈ √(g/2)·1.7 mrad/s ≈ 0.4 mrad/s)."""
    sim = Simulator(PlantConfig(seed=3, imu=IMUConfig.typical(), **NOISY))
    estimator = TractionEstimator(PlatformModel(PAPER), DT)
    zero = np.zeros(3)
    estimator.update(0.0, sim.reset(), zero)
    for k in range(300):
        estimate = estimator.update((k + 1) * DT, sim.step(zero, DT), zero)
        assert not estimate.slipping.any()
        assert not estimate.imu_evidence
    true_gyro_bias, _ = sim._imu.biases
    assert abs(estimator._imu.gyro_bias - true_gyro_bias) < 1.5e-3
    assert abs(true_gyro_bias) > 3e-3  # the turn-on bias was there to learn


def _accelerating(steps: int, imu: bool = True):
    """The plant on the nominal floor, noise off, from rest under the launch voltages (no
    slip beyond the contact's few mm/s of creep at 0.77·μN): its samples."""
    config = IMUConfig() if imu else None
    sim = Simulator(PlantConfig(params=PAPER, seed=0, imu=config))
    samples = [sim.reset()]
    for _ in range(steps):
        samples.append(sim.step(LAUNCH, DT))
        assert np.abs(sim.last_step.slip_velocity_peak).max() < 5e-3
    return samples


def _with_creep(samples, wheel, ramp_steps, slip_m_s, levers, start=5):
    """The encoders of ``wheel`` read a slip that ramps to ``slip_m_s`` over ``ramp_steps``
    from sample ``start``, then holds (along the wheel's force: negative for wheel 3)."""
    out = []
    for k, m in enumerate(samples):
        share = min(max(k - start, 0) / ramp_steps, 1.0)
        speeds = m.motor_speeds.copy()
        speeds[wheel] -= share * slip_m_s / levers[wheel]
        out.append(dataclasses.replace(m, motor_speeds=speeds))
    return out


def _flags(samples, tuning):
    estimator = TractionEstimator(PlatformModel(PAPER), DT, tuning)
    flags = []
    for k, m in enumerate(samples):
        flags.append(estimator.update(k * DT, m, LAUNCH if k else np.zeros(3)).slipping.copy())
    return np.array(flags)


def test_a_creep_below_the_dead_band_is_found_by_the_gyro_not_the_motor_dynamics():
    """A creep of 0.1 m/s² (under the 0.25 m/s² dead band) on the loaded wheel 3 up to
    30 mm/s, during a launch that rolls: without the IMU (creep test off) nothing is
    flagged; with the gyroscope the creeping wheel, and only it, is accused once the slip
    passes the threshold's 8 mm/s."""
    levers = np.asarray(PlatformModel(PAPER).contact_levers)
    tuning = TractionTuning(creep_speed_threshold_m_s=0.0, launch_slip_m_s=0.0, probe_usage=0.3)
    samples = _with_creep(_accelerating(40), 2, 30, 0.03, levers)
    blind = [dataclasses.replace(m, imu=None) for m in samples]
    assert not _flags(blind, tuning).any()
    flags = _flags(samples, tuning)
    assert flags.any()
    assert not flags[:, :2].any()
    first = int(np.flatnonzero(flags[:, 2])[0])
    slip_then = 0.03 * (first - 5) / 30
    assert 0.006 <= slip_then <= 0.012


def test_the_creep_test_sees_a_creep_without_the_imu():
    """The same creep, no IMU, the creep test on: the slip speed without the dead band adds
    up to its 12 mm/s threshold on the wheel that rides its bound; the dead-banded one alone
    (creep test off) stays silent."""
    levers = np.asarray(PlatformModel(PAPER).contact_levers)
    samples = [dataclasses.replace(m, imu=None) for m in _accelerating(40, imu=False)]
    samples = _with_creep(samples, 2, 30, 0.03, levers)
    on = TractionTuning(launch_slip_m_s=0.0, probe_usage=0.3)
    flags = _flags(samples, on)
    assert flags[:, 2].any()
    assert not flags[:, :2].any()
    assert not _flags(samples, dataclasses.replace(on, creep_speed_threshold_m_s=0.0)).any()


def test_launch_bound_is_the_first_intervals_slip_physics():
    """μ_0 = μ_floor + s/(slip per newton·N at rest), the slip per newton from a free wheel's
    first-order response a²/c·(1 − e^(−dt/τ)), c = k_m/(k_n·R_A) + b, τ = J_u/c, written
    here from the motor constants; and the simulator's first interval at μ = 0.3 under a
    voltage that asks 20 N beyond μN on one wheel slips by that much within 20 %."""
    model = PlatformModel(PAPER)
    c = model.motor_constants
    damping = c.torque_constant_nm_per_a / (c.speed_constant_rad_per_vs * c.resistance_ohm)
    damping += c.damping_nms
    tau = c.drive_inertia_kgm2 / damping
    a = model.contact_levers[0]
    per_newton = a**2 / damping * (1 - math.exp(-DT / tau))
    load = PAPER.mass_kg * 9.81 / 3
    t = TractionTuning(launch_slip_m_s=0.1, launch_on_demand=False)
    expected = t.launch_floor_friction + t.launch_slip_m_s / (per_newton * load)
    estimator = TractionEstimator(model, DT, t)
    np.testing.assert_allclose(estimator.last_estimate.bound, expected, rtol=1e-6)
    assert 0.45 < expected < 0.6
    # On demand (the default) the same μ_0 is the cap, and the bound is the platform's μ.
    on_demand = TractionEstimator(model, DT, TractionTuning(launch_slip_m_s=0.1)).last_estimate
    np.testing.assert_allclose(on_demand.launch_bound, expected, rtol=1e-6)
    np.testing.assert_array_equal(on_demand.bound, PAPER.friction_coefficient)
    # The physics itself, on the plant: a step of u on wheel 1 alone from rest; its stall
    # force u·k_m/(R_A·a) minus μN is the ask beyond μN.
    mu = 0.3
    excess = 20.0
    stall_per_volt = c.torque_constant_nm_per_a / (c.resistance_ohm * a)
    u = (mu * load + excess) / stall_per_volt
    sim = Simulator(PlantConfig(params=PAPER.replace(friction_coefficient=mu), seed=0))
    sim.reset()
    sim.step(np.array([u, 0.0, 0.0]), DT)
    slip = abs(sim.last_step.slip_velocity_end[0])
    assert slip == pytest.approx(per_newton * excess, rel=0.2)


def test_mecanum4_needs_no_cautious_launch():
    """Its wheels spin up four times slower per newton (1.9 mm/s): from μ = 0.8 on a floor of
    0.3 the first interval's slip stays under 0.1 m/s, so μ_0 >= μ and the bound starts at μ."""
    model = PlatformModel(resolve_platform("mecanum4"))
    estimator = TractionEstimator(model, DT, TractionTuning(launch_slip_m_s=0.1))
    np.testing.assert_array_equal(estimator.last_estimate.bound, 0.8)
    assert np.isinf(estimator.last_estimate.launch_bound).all()


def test_the_default_launch_caps_on_demand_and_off_hands_the_platforms_mu():
    """By default the bound starts at the platform's μ and the launch is a cap beside it
    (handed on only where a plan asks for more); with launch_slip_m_s 0 there is no cap."""
    default = TractionEstimator(PlatformModel(PAPER), DT).last_estimate
    np.testing.assert_array_equal(default.bound, PAPER.friction_coefficient)
    assert np.all(default.launch_bound < PAPER.friction_coefficient)
    off = TractionEstimator(PlatformModel(PAPER), DT, TractionTuning(launch_slip_m_s=0.0))
    np.testing.assert_array_equal(off.last_estimate.bound, PAPER.friction_coefficient)
    assert np.isinf(off.last_estimate.launch_bound).all()


def test_launch_bound_probes_up_while_tested_and_a_slip_ends_it():
    tuning = TractionTuning(launch_on_demand=False)
    start = np.array([0.52, 0.52])
    bounds = FrictionBounds(2, 0.8, tuning, start)
    np.testing.assert_array_equal(bounds.bound(), start)
    roll = np.array([False, False])
    # Wheel 0 carries its bound (tested), wheel 1 nothing: only wheel 0 is raised, by 20 %.
    bounds.update(roll, np.array([0.52, 0.0]), DT)
    assert bounds.bound()[0] == pytest.approx(0.52 * 1.2)
    assert bounds.bound()[1] == pytest.approx(0.52)
    for _ in range(2):
        bounds.update(roll, np.array([bounds.bound()[0], 0.0]), DT)
    assert bounds.bound()[0] == 0.8  # 0.52·1.2³ = 0.90, capped at the platform's μ
    # Wheel 1 slips on its launch bound: the measured μ less the margin, launch over.
    bounds.update(np.array([False, True]), np.array([0.0, 0.3]), DT)
    assert bounds.friction[1] == pytest.approx((1 - tuning.margin) * 0.3)
    bounds.update(roll, np.array([0.0, bounds.bound()[1]]), DT)
    assert bounds.bound()[1] == pytest.approx((1 - tuning.margin) * 0.3)  # held, not launched


@pytest.mark.parametrize("launch", [True, False])
def test_launch_slip_on_an_unknown_floor(launch):
    """The LMPC believing μ = 0.8 launches ``aggressive`` on a floor of 0.3 (0.1 s): with the
    cautious launch the first slip stays under the goal's 0.15 m/s; without it (the bound
    at μ = 0.8) it exceeds it, as the physics says (about 0.5·N = 33 N asked beyond μN)."""
    from mecanum_mpc.closed_loop import run_closed_loop
    from mecanum_mpc.controllers.adaptive_traction import AdaptiveTractionController
    from mecanum_mpc.controllers.registry import ControllerOptions, make_controller
    from mecanum_mpc.controllers.tuning import OFFLINE_STEP_BUDGET_S
    from mecanum_mpc.reference import EnvelopePolicy, generate_reference
    from mecanum_mpc.scenario import load_scenario

    ref = generate_reference(load_scenario("aggressive"), DT, PAPER, policy=EnvelopePolicy.PASS)
    plant = Simulator(PlantConfig(params=PAPER.replace(friction_coefficient=0.3), seed=0))
    inner = make_controller("lmpc", PAPER, ControllerOptions(step_budget_s=OFFLINE_STEP_BUDGET_S))
    tuning = TractionTuning(launch_slip_m_s=0.1 if launch else 0.0)
    controller = AdaptiveTractionController(
        inner, TractionEstimator(PlatformModel(PAPER), DT, tuning)
    )
    log = run_closed_loop(plant, controller, ref, duration_s=0.1)
    peak = np.abs(log.slip_velocity_peak).max()
    assert bool(peak <= 0.15) == launch


def test_the_rigid_residual_accuses_the_wheel_at_the_floors_measured_limit():
    """mecanum4's residual has one direction, so two wheels can explain it equally (the
    tie). Wheels 0 and 2 slipped on a floor measuring 0.30 (wheel 0's bound is cut to 0.285);
    wheel 1 was never cut (bound 0.8). Now wheels 0 and 1 both fit the residual along their
    forces: wheel 0 carries 0.27 (below what its own slip measured: it rolls), wheel 1 0.30,
    the floor's measured μ, under a bound it has not tested. Only wheel 1 is at a friction
    limit the floor is known to have; the bound alone (0.27/0.285 against 0.30/0.8) points
    at wheel 0."""
    model = PlatformModel(resolve_platform("mecanum4"))
    estimator = TractionEstimator(model, DT)
    bounds = estimator._bounds
    assert bounds.floor_friction() == math.inf  # no slip yet: nothing known of the floor
    bounds.update(np.array([True, False, True, False]), np.array([0.30, 0.1, 0.31, 0.1]), DT)
    assert bounds.floor_friction() == pytest.approx(0.30)
    assert bounds.friction[1] == 0.8
    speed = np.array([0.01, 0.01, -0.01, -0.01])  # [m/s] along each wheel's force
    used = np.array([0.27, 0.30, 0.1, 0.1])
    eligible = np.ones(4, dtype=bool)
    assert estimator._accused(speed, used, eligible, floor=True) == 1
    assert estimator._accused(speed, used, eligible) == 0  # the bound alone: the tie lost
