"""The full plant: physics identities, limits of the 6-state model, integrator accuracy, I/O."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from mecanum_mpc import kinematics
from mecanum_mpc.model import PlatformModel
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.simulator import (
    IntegratorSettings,
    PlantConfig,
    PlantState,
    Simulator,
)

PARAMS = PlatformParams()
PAPER_STEP_V = np.array([4.4, 9.1, -13.5])  # steady voltages of (1, 0.2, 0) m/s (DESIGN.md)


@pytest.fixture(scope="module")
def sim() -> Simulator:
    return Simulator()


def _radau(ode: ca.Function, y0: np.ndarray, voltages: np.ndarray, dt: float, w=None):
    """Tight-tolerance reference: scipy Radau (rtol 1e-10) with the exact Jacobian, ZOH per row."""
    n = y0.size
    ys, us, ws = ca.SX.sym("y", n), ca.SX.sym("u", 3), ca.SX.sym("w", 3)
    jac = ca.Function("reference_jacobian", [ys, us, ws], [ca.jacobian(ode(ys, us, ws), ys)])
    w = np.zeros(3) if w is None else np.asarray(w)
    out, y = [y0], y0
    for u in voltages:
        sol = solve_ivp(
            lambda _t, yy, u=u: np.array(ode(yy, u, w)).ravel(),
            (0.0, dt),
            y,
            method="Radau",
            rtol=1e-10,
            atol=1e-12,
            jac=lambda _t, yy, u=u: np.array(jac(yy, u, w)),
        )
        assert sol.success
        y = sol.y[:, -1]
        out.append(y)
    return np.array(out)


def _run(simulator: Simulator, voltages: np.ndarray, dt: float, initial=None) -> np.ndarray:
    simulator.reset(initial)
    states = [simulator.state_vector]
    for u in voltages:
        simulator.step(u, dt)
        states.append(simulator.state_vector)
    return np.array(states)


def _stored_energy(params: PlatformParams, y: np.ndarray) -> float:
    """Kinetic energy of drives and body (eqs. 8–12 with u* its own state) + magnetic energy."""
    phi, cur, vel = y[0:3], y[3:6], y[6:9]
    return (
        0.5 * params.drive_inertia_kgm2 * phi @ phi
        + 0.5 * params.mass_kg * (vel[0] ** 2 + vel[1] ** 2)
        + 0.5 * params.yaw_inertia * vel[2] ** 2
        + 0.5 * params.inductance_h * cur @ cur
    )


# Integrator accuracy ----------------------------------------------------------------------
def test_integrator_matches_tight_radau_reference_through_slip_and_rolling(sim):
    # The paper's step from rest: the wheels slip for tens of ms, then roll. A second-order
    # scheme on 1 ms substeps is ~1e-5 accurate on smooth stretches; the stick–slip
    # transitions (tanh switching within ~40 µs) are first order, hence 1e-3.
    voltages = np.tile(PAPER_STEP_V, (12, 1))
    reference = _radau(sim.ode, np.zeros(12), voltages, 0.01)
    ours = _run(sim, voltages, 0.01)
    scale = np.abs(reference).max(axis=0) + 1e-9
    assert np.max(np.abs(ours - reference) / scale) < 1e-3
    assert max(r.slip_velocity_peak.max() for r in sim.history) > 0.05  # it did slip


@pytest.mark.slow
def test_integrator_accuracy_in_violent_stick_slip():
    # Random ±24 V every 10 ms: the wheels slip, stick and reverse many times per second.
    # At each transition the fixed grid is first order, so the error is a few per cent of
    # the state's range at the default grid and must fall when the grid is refined.
    voltages = np.random.default_rng(0).uniform(-24.0, 24.0, (15, 3))
    default = Simulator()
    reference = _radau(default.ode, np.zeros(12), voltages, 0.01)
    scale = np.abs(reference).max(axis=0) + 1e-9

    def error(simulator: Simulator) -> float:
        return float(np.max(np.abs(_run(simulator, voltages, 0.01) - reference) / scale))

    fine = Simulator(
        PlantConfig(
            integrator=IntegratorSettings(
                max_substep_s=2.5e-4, initial_substep_s=6.25e-6, compile_c=False
            )
        )
    )
    coarse_error, fine_error = error(default), error(fine)
    assert coarse_error < 0.08
    assert fine_error < 0.5 * coarse_error


def test_integrator_is_second_order_in_rolling_motion():
    # Gentle staircase of voltages (rolling throughout): halving the substeps must cut the
    # error against the reference by about 4 (we require 3).
    voltages = np.linspace(0.1, 1.0, 10)[:, None] * np.array([1.0, 2.0, -3.0])
    coarse = Simulator(PlantConfig(integrator=IntegratorSettings(max_substep_s=2e-3)))
    fine = Simulator(
        PlantConfig(integrator=IntegratorSettings(max_substep_s=1e-3, compile_c=False))
    )
    reference = _radau(coarse.ode, np.zeros(12), voltages, 0.01)
    err_coarse = np.abs(_run(coarse, voltages, 0.01) - reference)[:, 0:6].max()
    err_fine = np.abs(_run(fine, voltages, 0.01) - reference)[:, 0:6].max()
    assert err_fine < err_coarse / 3.0
    assert err_fine < 1e-3 * np.abs(reference[:, 0:6]).max()


def test_compiled_and_virtual_machine_agree():
    pytest.importorskip("shutil").which("cc") or pytest.skip("no C compiler")
    voltages = np.tile(PAPER_STEP_V, (3, 1))
    vm = _run(
        Simulator(PlantConfig(integrator=IntegratorSettings(compile_c=False))), voltages, 0.01
    )
    jit = _run(
        Simulator(PlantConfig(integrator=IntegratorSettings(compile_c=True))), voltages, 0.01
    )
    np.testing.assert_allclose(jit, vm, rtol=1e-10, atol=1e-10)


# Physics ----------------------------------------------------------------------------------
def test_gentle_motion_matches_the_six_state_model(sim):
    # Voltages ramp to the steady state of a translating-and-turning motion, so the
    # gyroscopic terms take part. The 6-state model is the s0 → 0 limit of the plant: while
    # rolling the slip is s = s0·atanh(|u_m|), which bounds the body-velocity difference by
    # ‖E⁻¹‖∞·s0·atanh(max |u_m|) (plus the integrator's ~1e-6).
    model = PlatformModel(PARAMS)
    _, u_ss = model.steady_state(np.array([0.4, 0.1, 0.5]))
    ramp = np.minimum(np.arange(1, 41) / 20.0, 1.0)[:, None] * u_ss
    plant = _run(sim, ramp, 0.01)
    x6 = _radau(model.ode, np.zeros(6), ramp, 0.01)
    v_model = kinematics.forward_kinematics(PARAMS, x6[:, 0:3])
    effort = max(r.demanded_friction_effort_peak.max() for r in sim.history)
    assert effort < 0.9  # gentle indeed
    e_inv = np.linalg.inv(kinematics.contact_matrix(PARAMS))
    bound = (
        np.abs(e_inv).sum(axis=1).max() * sim.config.slip_velocity_scale_m_s * np.arctanh(effort)
    )
    assert np.abs(plant[:, 6:9] - v_model).max() < bound + 1e-5
    np.testing.assert_allclose(plant[:, 3:6], x6[:, 3:6], atol=0.02 * np.abs(x6[:, 3:6]).max())
    # Rolling: the traction the plant transmits is what the rolling model says it needs.
    for r in sim.history:
        np.testing.assert_allclose(r.friction_effort_end, r.demanded_friction_effort_end, atol=1e-3)


def test_step_demanding_friction_effort_above_one_makes_the_wheels_slip(sim):
    model = PlatformModel(PARAMS)
    quasi_steady = np.abs(
        np.array(model.friction_effort_quasi_steady(np.zeros(6), PAPER_STEP_V, 0))
    )
    assert quasi_steady.max() > 1.5  # the paper's step asks for ~2 (independent of the plant)
    sim.reset()
    sim.step(PAPER_STEP_V, 0.01)
    r = sim.last_step
    s0 = sim.config.slip_velocity_scale_m_s
    assert r.demanded_friction_effort_peak.max() > 1.0
    assert r.slip_velocity_peak.max() > 20 * s0
    assert r.friction_effort_peak.max() > 0.999  # traction saturated at μN...
    assert np.all(r.friction_effort_peak <= 1.0)  # ...and never beyond it
    assert r.friction_dissipation_j > 0.0

    # A quarter of the step asks for ~0.5: the wheels roll (slip within s0·atanh(0.6)).
    sim.reset()
    sim.step(PAPER_STEP_V / 4, 0.01)
    r = sim.last_step
    assert r.demanded_friction_effort_peak.max() < 0.6
    assert r.slip_velocity_peak.max() < s0 * np.arctanh(0.6)


def test_peaks_capture_the_between_sample_maximum(sim):
    # After a voltage step the current settles within ~1 ms, so the friction effort peaks
    # long before the sample instant. Reference: the plant ODE by Radau (rtol 1e-10) with
    # dense output, evaluated every 0.5 µs.
    u = PAPER_STEP_V / 4  # rolling (quasi-steady effort ≈ 0.5)
    ys, us, ws = ca.SX.sym("y", 12), ca.SX.sym("u", 3), ca.SX.sym("w", 3)
    jac = ca.Function("reference_jacobian", [ys, us, ws], [ca.jacobian(sim.ode(ys, us, ws), ys)])
    sol = solve_ivp(
        lambda _t, y: np.array(sim.ode(y, u, np.zeros(3))).ravel(),
        (0.0, 0.01),
        np.zeros(12),
        method="Radau",
        rtol=1e-10,
        atol=1e-12,
        jac=lambda _t, y: np.array(jac(y, u, np.zeros(3))),
        dense_output=True,
    )
    dense = sol.sol(np.linspace(0.0, 0.01, 20001)).T
    model = PlatformModel(PARAMS)
    demanded = np.abs(np.array(model.friction_effort.map(dense.shape[0])(dense[:, 0:6].T, 0)))
    slip = np.abs(np.array(sim._eqs.contact.map(dense.shape[0])(dense.T)[0]))
    sim.reset()
    sim.step(u, 0.01)
    r = sim.last_step
    np.testing.assert_allclose(r.demanded_friction_effort_peak, demanded.max(axis=1), rtol=0.02)
    np.testing.assert_allclose(r.slip_velocity_peak, slip.max(axis=1), rtol=0.02)
    # ...which neither sample instant shows: 0 at t_k (no current yet) and, at t_k + dt, the
    # value after 10 ms of decay on the 8.1 1/s mechanical pole (≈ e^{-0.081} ≈ 0.92 of it).
    assert np.all(np.abs(r.demanded_friction_effort_end) < 0.95 * demanded.max(axis=1))
    assert np.all(demanded[:, 0] == 0.0)


def test_lower_friction_coefficient_makes_the_same_step_slip():
    slippery = Simulator(PlantConfig().with_friction_coefficient(0.2))
    slippery.step(PAPER_STEP_V / 4, 0.01)
    s0 = slippery.config.slip_velocity_scale_m_s
    assert slippery.last_step.slip_velocity_peak.max() > 10 * s0


@pytest.mark.parametrize("violent", [False, True])
def test_energy_balance(violent):
    # With an ideal motor (k_m = 1/k_n; Tab. 2's rounded constants differ by 0.03 % and
    # would create (k_m − 1/k_n)·i·φ of power) the supply's energy goes into copper, damping,
    # slip, load work and stored (kinetic + magnetic) energy. The imbalance is the scheme's
    # quadrature error: ~1e-6 of the throughput when rolling; first order in the substep
    # across stick–slip transitions (~1e-3 at 1 ms), so it must also shrink on a finer grid.
    ideal = PARAMS.replace(torque_constant_nm_per_a=1.0 / PARAMS.speed_constant_rad_per_vs)
    rng = np.random.default_rng(7)
    if violent:
        voltages = rng.uniform(-24.0, 24.0, (40, 3))
    else:
        voltages = np.linspace(0.2, 1.0, 40)[:, None] * np.array([2.0, 4.0, -6.0])

    def imbalance(max_substep: float, initial_substep: float) -> tuple[float, float, float]:
        settings = IntegratorSettings(
            max_substep_s=max_substep, initial_substep_s=initial_substep, compile_c=False
        )
        s = Simulator(
            PlantConfig(params=ideal, load_torque_nm=(0.1, -0.2, 0.05), integrator=settings)
        )
        y0 = s.state_vector
        for u in voltages:
            s.step(u, 0.01)
        h = s.history
        supplied = sum(r.electrical_energy_j for r in h)
        lost = sum(
            r.copper_loss_j + r.damping_loss_j + r.friction_dissipation_j + r.load_work_j for r in h
        )
        stored = _stored_energy(ideal, s.state_vector) - _stored_energy(ideal, y0)
        throughput = sum(abs(r.electrical_energy_j) for r in h)
        return supplied - lost - stored, throughput, sum(r.friction_dissipation_j for r in h)

    err, throughput, slip_loss = imbalance(1e-3, 2.5e-5)
    if violent:
        assert slip_loss > 0.05 * throughput  # slip really dissipates here
        assert abs(err) < 3e-3 * throughput
        err_fine, _, _ = imbalance(2.5e-4, 6.25e-6)
        assert abs(err_fine) < 0.6 * abs(err)
    else:
        assert slip_loss < 1e-3 * throughput
        assert abs(err) < 2e-5 * throughput


def test_steady_rolling_state_turns_on_the_analytic_circle(sim):
    # Constant body-frame velocity (1, 0.2) m/s at ω = 0.5 rad/s: the world path is a circle,
    # X + iY = (v_x + i·v_y)·(e^{iωt} − 1)/(iω).
    v = np.array([1.0, 0.2, 0.5])
    sim.reset(PlantState.rolling(sim.params, v))
    u = sim.holding_voltages()
    for _ in range(100):
        sim.step(u, 0.01)
    np.testing.assert_allclose(sim.state.body_velocity, v, atol=1e-9)
    t = sim.time_s
    z = complex(v[0], v[1]) * (np.exp(1j * v[2] * t) - 1.0) / (1j * v[2])
    np.testing.assert_allclose(sim.state.pose, [z.real, z.imag, v[2] * t], atol=1e-6)


def test_rolling_state_is_an_equilibrium_of_the_ode(sim):
    state = PlantState.rolling(sim.params, [0.7, -0.3, 1.2], load_torque_nm=[0.1, 0.0, -0.1])
    u = sim.holding_voltages(state)
    ydot = np.array(sim.ode(state.as_vector(), u, [0.1, 0.0, -0.1])).ravel()
    np.testing.assert_allclose(ydot[0:9], 0.0, atol=1e-9)
    with pytest.raises(ValueError, match="friction effort"):
        PlantState.rolling(sim.params, [3.0, 0.0, 3.0])  # centripetal demand beyond μg


# Driver, delay, noise ---------------------------------------------------------------------
@settings(max_examples=60, deadline=None)
@given(
    voltages=st.lists(
        st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False), min_size=3, max_size=3
    ),
    dt=st.sampled_from([0.005, 0.01, 0.02]),
)
def test_applied_voltage_never_exceeds_the_supply(sim, voltages, dt):
    sim.step(voltages, dt)
    r = sim.last_step
    u_max = sim.params.supply_voltage_v
    assert np.all(np.abs(r.applied_voltages) <= u_max)
    np.testing.assert_array_equal(r.clipped, np.abs(np.asarray(voltages)) > u_max)
    inside = ~r.clipped
    np.testing.assert_array_equal(r.applied_voltages[inside], np.asarray(voltages)[inside])
    assert np.all(np.isfinite(sim.state_vector))
    assert np.all(r.friction_effort_peak <= 1.0)


@pytest.mark.parametrize(
    "bad",
    [
        {"voltages": [1.0, np.nan, 0.0]},
        {"voltages": [np.inf, 0.0, 0.0]},
        {"voltages": [1.0, 2.0]},
        {"voltages": [[1.0, 2.0, 3.0]]},
        {"dt": 0.0},
        {"dt": -0.01},
        {"dt": float("nan")},
        {"dt": float("inf")},
        {"dt": True},
    ],
)
def test_bad_input_raises_and_leaves_the_history_intact(sim, bad):
    sim.reset()
    sim.step([1.0, 2.0, 3.0], 0.01)
    before = (sim.state_vector, sim.time_s, sim.history)
    args = {"voltages": [1.0, 2.0, 3.0], "dt": 0.01, **bad}
    with pytest.raises(ValueError, match=r"voltages|dt"):
        sim.step(args["voltages"], args["dt"])
    np.testing.assert_array_equal(sim.state_vector, before[0])
    assert sim.time_s == before[1]
    assert sim.history == before[2]


def test_one_sample_actuation_delay_shifts_the_response():
    commands = np.array([[10.0, -5.0, 3.0], [2.0, 2.0, 2.0], [-8.0, 0.0, 4.0]])
    direct = _run(Simulator(), commands, 0.01)
    delayed_sim = Simulator(PlantConfig(actuation_delay_steps=1))
    delayed = _run(delayed_sim, np.vstack([commands, np.zeros(3)]), 0.01)
    np.testing.assert_array_equal(delayed[1], np.zeros(12))  # first period applies 0 V
    np.testing.assert_allclose(delayed[2:], direct[1:], rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(delayed_sim.history[1].applied_voltages, commands[0])


def test_current_limiter_holds_the_current():
    limited = Simulator(PlantConfig(current_limit_a=2.0))
    for _ in range(20):
        limited.step(PAPER_STEP_V * 2, 0.01)
        assert np.all(np.abs(limited.state.currents) <= 2.0 * 1.02)
    assert any(r.current_limited.any() for r in limited.history)


def test_measurement_noise_is_seeded_and_quantised():
    cfg = PlantConfig(
        speed_noise_std_rad_s=0.5, speed_quantum_rad_s=0.25, current_noise_std_a=0.1, seed=3
    )
    a, b = Simulator(cfg), Simulator(cfg)
    ya, true_currents = [], []
    for _ in range(200):
        ya.append(a.step([5.0, 5.0, 5.0], 0.01))
        true_currents.append(a.state.currents)
    yb = [b.step([5.0, 5.0, 5.0], 0.01) for _ in range(200)]
    speeds = np.array([y.motor_speeds for y in ya])
    np.testing.assert_array_equal(speeds, [y.motor_speeds for y in yb])
    np.testing.assert_allclose(speeds / 0.25, np.round(speeds / 0.25), atol=1e-9)
    current_error = np.array([y.currents for y in ya]) - np.array(true_currents)
    assert 0.08 < current_error.std() < 0.12  # 600 samples: std within ±20 % of 0.1 A
    a.reset()
    np.testing.assert_array_equal(a.step([5.0, 5.0, 5.0], 0.01).motor_speeds, speeds[0])


# Records and configuration ----------------------------------------------------------------
def test_plant_state_vector_round_trip_and_validation():
    state = PlantState(
        motor_speeds=[1.0, 2.0, 3.0],
        currents=[4.0, 5.0, 6.0],
        body_velocity=[7.0, 8.0, 9.0],
        pose=[10.0, 11.0, 12.0],
    )
    np.testing.assert_array_equal(state.as_vector(), np.arange(1.0, 13.0))
    np.testing.assert_array_equal(PlantState.from_vector(state.as_vector()).pose, state.pose)
    with pytest.raises(ValueError, match="shape"):
        PlantState.from_vector(np.zeros(11))
    with pytest.raises(ValueError, match="pose"):
        PlantState(np.zeros(3), np.zeros(3), np.zeros(3), [0.0, np.nan, 0.0])


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("slip_velocity_scale_m_s", 0.0),
        ("current_limit_a", -1.0),
        ("load_torque_nm", (0.0, 1.0)),
        ("speed_noise_std_rad_s", -0.1),
        ("current_noise_std_a", float("nan")),
        ("actuation_delay_steps", 2),
        ("seed", 1.5),
    ],
)
def test_plant_config_rejects_bad_fields_by_name(field, value):
    with pytest.raises(ValueError, match=field):
        PlantConfig(**{field: value})


def test_payload_helper_changes_the_true_mass_only():
    cfg = PlantConfig().with_payload(5.0)
    assert cfg.params.mass_kg == pytest.approx(25.0)
    assert cfg.params.yaw_inertia == pytest.approx(PARAMS.yaw_inertia)
    assert PlantConfig().params.mass_kg == pytest.approx(20.0)
