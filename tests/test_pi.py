"""The PI baseline: tuning from the mechanical pole, feed-forward, saturation, anti-windup."""

from __future__ import annotations

import control
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mecanum_mpc.closed_loop import run_closed_loop
from mecanum_mpc.controllers.base import Controller
from mecanum_mpc.controllers.pi import PIController, PITuning, slowest_mechanical_pole
from mecanum_mpc.linear import Linearizer, discretize_zoh, paper_poles, paper_statespace_system
from mecanum_mpc.metrics import compute_metrics
from mecanum_mpc.model import PlatformModel
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.reference import SampledReference
from mecanum_mpc.signals import Measurement, ReferencePreview
from mecanum_mpc.simulator import PlantConfig, Simulator

PARAMS = PlatformParams()


def constant_reference(velocity, dt=0.01, duration_s=1.0, ramp_s=0.0):
    """``velocity`` from t = 0 on, optionally reached by a linear ramp over ``ramp_s``."""
    time_s = np.arange(round(duration_s / dt) + 1) * dt
    ramp = np.ones_like(time_s) if ramp_s == 0 else np.minimum(time_s / ramp_s, 1)
    return SampledReference(dt, ramp[:, None] * np.asarray(velocity, dtype=float))


@pytest.fixture(scope="module")
def pi() -> PIController:
    return PIController(PARAMS)


def _preview(v_now, v_ahead=None) -> ReferencePreview:
    v_ahead = v_now if v_ahead is None else v_ahead
    return ReferencePreview(
        time_s=np.array([0.0, 0.01]),
        body_velocity=np.array([v_now, v_ahead], dtype=float),
        body_acceleration=np.zeros((2, 3)),
    )


def test_slowest_pole_agrees_with_the_full_linear_model():
    # Quasi-steady currents drop the electrical poles; the mechanical ones barely move.
    poles = paper_poles(PARAMS)
    slow = np.min(np.abs(poles.real))
    assert slowest_mechanical_pole(PARAMS) == pytest.approx(slow, rel=1e-2)
    assert slow == pytest.approx(8.1, abs=0.1)  # DESIGN.md


def test_tuning_puts_the_fastest_crossover_where_asked():
    # Independent check on the full 6-state linear model (electrical poles included): the
    # largest modal gain of C(jω_c)·G(jω_c) has magnitude ≈ 1.
    bandwidth = 50.0
    tuning = PITuning.from_model(PARAMS, bandwidth_rad_s=bandwidth)
    sys = paper_statespace_system(PlatformModel(PARAMS, gyroscopic=False))
    G = control.ss(sys.A, sys.B[:, 3:6], sys.C[0:3, :], np.zeros((3, 3)))(1j * bandwidth)
    kp, ki = tuning.proportional_gain_v_per_rad_s[0], tuning.integral_gain_v_per_rad[0]
    C = kp + ki / (1j * bandwidth)
    loop = np.abs(C * np.linalg.eigvals(G)).max()
    assert loop == pytest.approx(1.0, abs=0.05)


def test_discrete_closed_loop_is_stable_and_damped():
    # PI on the exactly ZOH-discretised 6-state linear model (gyroscopic terms at rest vanish).
    tuning = PITuning.from_model(PARAMS)
    dt = tuning.sample_time_s
    model = PlatformModel(PARAMS)
    d = discretize_zoh(Linearizer(model)(np.zeros(6), np.zeros(3)), dt)
    C = np.hstack([np.eye(3), np.zeros((3, 3))])
    kp = np.diag(tuning.proportional_gain_v_per_rad_s)
    ki = np.diag(tuning.integral_gain_v_per_rad)
    # x⁺ = Ad·x + Bd·(−Kp·C·x + z),  z⁺ = z − dt·Ki·C·x   (reference 0)
    closed = np.block([[d.Ad - d.Bd @ kp @ C, d.Bd], [-dt * ki @ C, np.eye(3)]])
    radius = np.abs(np.linalg.eigvals(closed)).max()
    assert radius < 0.97  # stable, and every mode decays by at least 3 % per step


def test_feed_forward_is_the_models_steady_state_voltage():
    model = PlatformModel(PARAMS)
    zero = PITuning(
        proportional_gain_v_per_rad_s=0.0, integral_gain_v_per_rad=0.0, anti_windup_gain_per_s=0.0
    )
    pi = PIController(PARAMS, zero)
    rng = np.random.default_rng(0)
    for v in rng.uniform([-1.0, -1.0, -2.0], [1.0, 1.0, 2.0], (10, 3)):
        expected = np.clip(model.steady_state(v)[1], -24.0, 24.0)
        y = Measurement(motor_speeds=rng.normal(size=3), currents=rng.normal(size=3))
        # feed-forward looks one row ahead
        u = pi.step(0.0, y, _preview(np.zeros(3), v)).voltages
        np.testing.assert_allclose(u, expected, rtol=1e-10, atol=1e-10)


@settings(max_examples=50, deadline=None)
@given(
    speeds=st.lists(st.floats(-1e4, 1e4), min_size=3, max_size=3),
    velocity=st.lists(st.floats(-50.0, 50.0), min_size=3, max_size=3),
)
def test_voltages_stay_within_the_supply(pi, speeds, velocity):
    y = Measurement(motor_speeds=speeds, currents=np.zeros(3))
    for _ in range(3):
        u = pi.step(0.0, y, _preview(velocity)).voltages
        assert np.all(np.abs(u) <= PARAMS.supply_voltage_v)
        assert np.all(np.isfinite(u))


def test_anti_windup_bounds_the_integrator_while_saturated():
    # Held at zero speed against a reference far beyond reach, the output saturates. With
    # back-calculation the integral settles where K_i·e = K_t·(raw − u_sat); without it, it
    # grows like K_i·e·t.
    tuned = PITuning.from_model(PARAMS)
    no_aw = PITuning(
        proportional_gain_v_per_rad_s=tuned.proportional_gain_v_per_rad_s,
        integral_gain_v_per_rad=tuned.integral_gain_v_per_rad,
        anti_windup_gain_per_s=0.0,
    )
    y = Measurement(motor_speeds=np.zeros(3), currents=np.zeros(3))
    preview = _preview([2.0, 0.0, 0.0])
    results = {}
    for name, tuning in (("aw", tuned), ("none", no_aw)):
        pi = PIController(PARAMS, tuning)
        for _ in range(300):
            u = pi.step(0.0, y, preview).voltages
        results[name] = np.abs(pi._integral).max()
        assert np.all(np.abs(u) <= PARAMS.supply_voltage_v)
    e = np.abs(PlatformModel(PARAMS).speed_matrix @ np.array([2.0, 0.0, 0.0])).max()
    kp, ki, kt = (
        tuned.proportional_gain_v_per_rad_s[0],
        tuned.integral_gain_v_per_rad[0],
        tuned.anti_windup_gain_per_s,
    )
    # |z| <= U_max + |FF| + K_p·e + K_i·e/K_t (the fixed point) with |FF| <= U_max·3
    assert results["aw"] < 4 * PARAMS.supply_voltage_v + kp * e + ki * e / kt
    assert results["none"] > 10 * results["aw"]


def test_integral_action_removes_the_error_of_an_unknown_load():
    # The feed-forward knows nothing of the load torque; the integrators must take it up.
    plant = Simulator(PlantConfig(load_torque_nm=(0.3, -0.2, 0.25)))
    reference = constant_reference([0.3, 0.1, 0.2], duration_s=2.0, ramp_s=0.3)
    log = run_closed_loop(plant, PIController(PARAMS), reference)
    np.testing.assert_allclose(log.final_state[6:9], [0.3, 0.1, 0.2], atol=2e-3)


def test_gentle_ramp_rolls_but_a_step_makes_the_pi_slip():
    gentle = run_closed_loop(
        Simulator(), PIController(PARAMS), constant_reference([1.0, 0.2, 0.0], ramp_s=1.0)
    )
    m = compute_metrics(gentle, PARAMS)
    assert m.steps_friction_effort_above_1 == 0
    assert m.steps_slipping == 0
    step = run_closed_loop(
        Simulator(), PIController(PARAMS), constant_reference([1.0, 0.2, 0.0], duration_s=0.5)
    )
    m = compute_metrics(step, PARAMS)
    assert m.steps_friction_effort_above_1 >= 1
    assert m.steps_slipping >= 1
    assert m.friction_dissipation_j > 0.0
    # The PI's own quasi-steady prediction also saw it coming (it just cannot act on it).
    assert np.abs(step.predicted_friction_effort[0]).max() > 1.0


def test_protocol_and_validation():
    assert isinstance(PIController(PARAMS), Controller)
    with pytest.raises(ValueError, match="proportional_gain"):
        PITuning(
            proportional_gain_v_per_rad_s=-1.0,
            integral_gain_v_per_rad=1.0,
            anti_windup_gain_per_s=1.0,
        )
    with pytest.raises(ValueError, match="bandwidth"):
        PITuning.from_model(PARAMS, bandwidth_rad_s=200.0, sample_time_s=0.01)
    slow = PITuning.from_model(PARAMS, sample_time_s=0.05)  # default ω_c shrinks with dt
    assert (
        slow.proportional_gain_v_per_rad_s[0]
        < PITuning.from_model(PARAMS).proportional_gain_v_per_rad_s[0]
    )
    with pytest.raises(ValueError, match="anti_windup"):
        PITuning(
            proportional_gain_v_per_rad_s=1.0,
            integral_gain_v_per_rad=1.0,
            anti_windup_gain_per_s=300.0,
        )
