"""The linearised MPC on platforms other than the paper's: any n, Mecanum or omni, CG height.

The truths used here:

- the plant (the full simulator, with load transfer, slip and the true normal loads) judges
  every wheel's friction effort between the samples; tolerances as in
  tests/test_lmpc_closed_loop.py (0.02: OSQP's tolerance, in-interval curvature, rolling slip);
- a platform symmetric under the mirror y -> −y runs the mirrored reference with the mirrored
  voltages (the wheel permutation comes from the kinematics alone);
- the paper's robot given as a :class:`Platform` is the same controller as ``PlatformParams()``;
- traction allocation: for an acceleration where the minimum-norm allocation (no internal
  forces, the model's ``motion_forces``) asks one wheel for more than μ·N(a) while the LP over
  forces (:mod:`mecanum_mpc.allocation`) finds an allocation within the bound, the LMPC must keep
  every wheel within the bound on the plant and track, which it can only do with internal
  torques.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

from mecanum_mpc.allocation import ForceAllocation
from mecanum_mpc.closed_loop import ClosedLoopLog, run_closed_loop
from mecanum_mpc.controllers.lmpc import LinearMPC, LMPCConfig
from mecanum_mpc.controllers.lmpc.prediction import PredictionModel
from mecanum_mpc.controllers.registry import make_controller
from mecanum_mpc.controllers.tuning import ConstraintMode, ConstraintSettings, MPCTuning
from mecanum_mpc.envelope import capability_envelope
from mecanum_mpc.metrics import VOLTAGE_RATIO_TOLERANCE
from mecanum_mpc.model import PlatformModel
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.platform_file import resolve_platform
from mecanum_mpc.reference import EnvelopePolicy, SampledReference, generate_reference
from mecanum_mpc.scenario import list_scenarios, load_scenario
from mecanum_mpc.signals import Measurement
from mecanum_mpc.simulator import PlantConfig, Simulator

DT = 0.01
EFFORT_TOL = 0.02
MIRROR = np.array([1.0, -1.0, -1.0])  # (v_x, v_y, ω) under y -> −y


@functools.cache
def platform(name: str):
    return resolve_platform(name)


def lmpc(plat, constraints: ConstraintSettings | None = None) -> LinearMPC:
    tuning = MPCTuning(
        horizon=25,
        sample_time_s=DT,
        constraints=constraints or ConstraintSettings(),
        step_budget_s=60.0,
    )
    return LinearMPC(LMPCConfig(params=plat, tuning=tuning))


@functools.cache
def reference(plat_name: str, scenario: str):
    plat = platform(plat_name)
    return generate_reference(load_scenario(scenario), DT, plat, EnvelopePolicy.PASS)


@functools.cache
def closed_loop(plat_name: str, scenario: str) -> ClosedLoopLog:
    plat = platform(plat_name)
    ref = reference(plat_name, scenario)
    return run_closed_loop(Simulator(PlantConfig(params=plat)), lmpc(plat), ref)


def fitting(plat_name: str) -> list[str]:
    env = capability_envelope(platform(plat_name))
    return [s for s in list_scenarios() if env.fits(load_scenario(s))]


CASES = [("mecanum4", s) for s in fitting("mecanum4")] + [("omni3", s) for s in fitting("omni3")]


def test_each_platform_has_fitting_scenarios_and_a_raised_cg():
    assert len(fitting("mecanum4")) >= 2
    assert len(fitting("omni3")) >= 4
    for name in ("mecanum4", "omni3"):
        assert platform(name).cg_height_m > 0.0  # the load-transfer rows are exercised


def test_load_transfer_rows_are_the_models_friction_bound():
    """The identified rows f ∓ b·ρ·ℓ against the model's own bound evaluated by CasADi at
    random states, voltages, loads and traction: F − b·μ_i·N and F + b·μ_i·N over μ·N_0; and
    their linearisation is exact at its point, with the finite-difference Jacobian."""
    plat = platform("mecanum4")
    model = PlatformModel(plat)
    rows = PredictionModel(model, DT, friction_bound=0.9).rows_qs
    assert rows.load_transfer
    mu = plat.friction_coefficient
    rng = np.random.default_rng(3)
    for _ in range(5):
        x = np.r_[rng.uniform(-1.5, 1.5, 3), rng.uniform(-3.0, 3.0, 4)]
        u, w, ratio = rng.uniform(-20, 20, 4), rng.uniform(-0.5, 0.5, 4), rng.uniform(0.2, 1.5, 4)
        upper, _, lift = (np.array(v).ravel() for v in model.friction_bound_quasi_steady(x, u, w))
        force, load = upper - mu * lift, -lift  # the model's F and N
        scale = mu * model.normal_loads
        parts = [p.value(x[None], u[None], w)[0] for p in rows.parts]
        k = 0.9 * ratio
        got_up = parts[0] - k * parts[1]
        got_lo = parts[0] + k * parts[1]
        np.testing.assert_allclose(got_up, (force - 0.9 * ratio * mu * load) / scale, atol=1e-9)
        np.testing.assert_allclose(got_lo, (force + 0.9 * ratio * mu * load) / scale, atol=1e-9)
        lin = rows.linearize(x[None])
        D, const = rows.combine(lin, ratio)
        e_u = rows.input_matrix(ratio)
        e_w = rows.load_matrix(ratio)
        at_point = D[0] @ x + e_u @ u + const[0] + e_w @ w  # (2, n): both rows
        np.testing.assert_allclose(at_point[0], got_up, atol=1e-9)
        np.testing.assert_allclose(at_point[1], got_lo, atol=1e-9)
        h = 1e-5
        for j in range(3):
            dx = np.zeros(7)
            dx[j] = h
            fd = [
                (p.value((x + dx)[None], u[None], w)[0] - p.value((x - dx)[None], u[None], w)[0])
                / (2 * h)
                for p in rows.parts
            ]
            np.testing.assert_allclose(D[0, 0, :, j], fd[0] - k * fd[1], rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("name", ["kubela2008", "mecanum4", "omni3"])
def test_the_registry_builds_the_lmpc_for_every_preset(name):
    plat = platform(name)
    n = plat.n_wheels
    ctrl = make_controller("lmpc", plat)
    ref = reference(name, "paper_step")
    result = ctrl.step(0.0, Measurement(np.zeros(n), np.zeros(n)), ref.preview(0, ctrl.horizon))
    assert result.voltages.shape == (n,)
    assert result.predicted_states.shape == (ctrl.horizon + 1, 3 + n)
    assert result.predicted_inputs.shape == (ctrl.horizon, n)
    assert result.predicted_friction_effort.shape == (ctrl.horizon, n)


@pytest.mark.parametrize(("plat_name", "scenario"), CASES)
def test_fitting_scenarios_stay_within_traction_and_voltage(plat_name, scenario):
    log = closed_loop(plat_name, scenario)
    u_max = platform(plat_name).supply_voltage_v
    assert np.all(log.fallback == "none")
    assert np.max(np.abs(log.demanded_friction_effort_peak)) <= 1.0 + EFFORT_TOL
    assert np.max(np.abs(log.planned_voltages)) <= u_max * VOLTAGE_RATIO_TOLERANCE
    assert not np.any(log.clipped)


def test_aggressive_on_mecanum4_stays_graceful():
    """Outside the envelope: the bound rides at 1 with load transfer, no fallback, no slip."""
    log = closed_loop("mecanum4", "aggressive")
    assert np.all(log.fallback == "none")
    assert np.max(np.abs(log.demanded_friction_effort_peak)) <= 1.0 + EFFORT_TOL
    assert np.max(np.abs(log.demanded_friction_effort_peak)) >= 0.9  # the bound is active
    assert np.max(np.abs(log.slip_velocity_peak)) <= 0.01


def _mirror_permutation(model: PlatformModel) -> np.ndarray:
    """P with K·diag(1, −1, −1) = P·K (rows of K matched), from the kinematics alone."""
    K = model.speed_matrix
    mirrored = K * MIRROR
    P = np.zeros((K.shape[0], K.shape[0]))
    for i, row in enumerate(mirrored):
        j = int(np.argmin(np.linalg.norm(K - row, axis=1)))
        assert np.allclose(K[j], row, atol=1e-12), "platform not mirror-symmetric"
        P[i, j] = 1.0
    return P


def test_mecanum4_runs_the_mirrored_reference_with_mirrored_voltages():
    plat = platform("mecanum4")
    P = _mirror_permutation(PlatformModel(plat))
    ref = reference("mecanum4", "warehouse_aisle")
    original = SampledReference(DT, ref.body_velocity, ref.body_acceleration)
    mirrored = SampledReference(DT, ref.body_velocity * MIRROR, ref.body_acceleration * MIRROR)
    logs = [
        run_closed_loop(Simulator(PlantConfig(params=plat)), lmpc(plat), r)
        for r in (original, mirrored)
    ]
    u, u_m = logs[0].commanded_voltages, logs[1].commanded_voltages
    assert np.max(np.abs(u)) > 5.0
    # OSQP stops at its tolerance (~1e-3 relative), not at the exact optimum of either run.
    np.testing.assert_allclose(u_m, u @ P.T, atol=0.05)


def test_the_paper_robot_as_a_platform_is_the_paper_controller():
    """resolve_platform("kubela2008") and PlatformParams(): the same QP, the same voltages
    (to OSQP's tolerance: the per-wheel arrays round differently from the scalars)."""
    params = PlatformParams()
    ref = generate_reference(load_scenario("paper_step"), DT, params, EnvelopePolicy.PASS)
    logs = [
        run_closed_loop(Simulator(PlantConfig(params=params)), lmpc(p), ref)
        for p in (params, platform("kubela2008"))
    ]
    np.testing.assert_allclose(
        logs[1].commanded_voltages, logs[0].commanded_voltages, rtol=0, atol=1e-3
    )
    a, b = lmpc(params), lmpc(platform("kubela2008"))
    np.testing.assert_allclose(b.layout.a_data(), a.layout.a_data(), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(b._data.hi, a._data.hi, rtol=1e-9, atol=1e-12)


def test_a_measurement_of_the_wrong_platform_is_refused():
    ctrl = lmpc(platform("mecanum4"))
    ref = reference("mecanum4", "paper_step")
    with pytest.raises(ValueError, match="measurement has 3 wheels"):
        ctrl.step(0.0, Measurement(np.zeros(3), np.zeros(3)), ref.preview(0, 25))
    with pytest.raises(ValueError, match=r"shape \(8,\)"):
        ctrl.step(0.0, np.zeros(6), ref.preview(0, 25))


def test_hard_friction_rows_with_load_transfer_solve():
    """Hard mode keeps two rows per wheel and end when the loads move (no slack)."""
    plat = platform("mecanum4")
    cons = ConstraintSettings(friction_mode=ConstraintMode.HARD)
    ctrl = lmpc(plat, cons)
    assert ctrl.layout.n_sign == 2
    assert ctrl.layout.s_cols is None
    log = run_closed_loop(
        Simulator(PlantConfig(params=plat)), ctrl, reference("mecanum4", "warehouse_aisle")
    )
    assert np.all(log.fallback == "none")
    assert np.max(np.abs(log.demanded_friction_effort_peak)) <= 1.0 + EFFORT_TOL


def test_margin_and_current_limit_hold_on_mecanum4():
    """The friction margin enters the load-transfer rows' coefficients (|F| <= b·μ·N(a),
    b = 0.9) and the current rows map the body velocity through K: on ``aggressive`` (both
    active) the plant stays within 0.9 and the measured currents within the limit (the
    currents settle within ~1 ms to the bounded quasi-steady value)."""
    plat = platform("mecanum4")
    ref = reference("mecanum4", "aggressive")
    cons = ConstraintSettings(friction_margin=0.1)
    log = run_closed_loop(Simulator(PlantConfig(params=plat)), lmpc(plat, cons), ref)
    assert np.all(log.fallback == "none")
    assert 0.85 <= np.max(np.abs(log.demanded_friction_effort_peak)) <= 0.9 + EFFORT_TOL
    cons = ConstraintSettings(current_limit_a=1.5)
    log = run_closed_loop(Simulator(PlantConfig(params=plat)), lmpc(plat, cons), ref)
    assert np.all(log.fallback == "none")
    assert 1.4 <= np.max(np.abs(log.measured_currents)) <= 1.5 * 1.01


# Traction allocation ------------------------------------------------------------------------
# A body acceleration from rest (lateral, forward and yaw) whose minimum-norm allocation loads
# one wheel beyond μ·N(a) with the CG's load transfer, found by a search over directions.
ALLOCATION_ACCEL = np.array([1.13773114, -3.08273243, 14.63565265])  # [m/s², m/s², rad/s²]
RAMP_S = 0.1


def _allocation_case():
    plat = platform("mecanum4")
    model = PlatformModel(plat)
    zero = np.zeros(3)
    forces, effort = (np.array(o).ravel() for o in model.motion_forces(zero, ALLOCATION_ACCEL, 0))
    loads = np.array(model.motion_normal_loads(zero, ALLOCATION_ACCEL)).ravel()
    lp = ForceAllocation.build(
        model.contact_matrix, plat.friction_coefficient * loads, np.ones(plat.n_wheels)
    )
    least = float(lp.least_peak_effort(model.contact_matrix.T @ forces))
    return plat, model, effort, least


def test_allocation_case_needs_internal_forces():
    _, _, min_norm, least = _allocation_case()
    assert np.max(np.abs(min_norm)) > 1.1  # no internal forces: a wheel slips
    assert least < 0.85  # the LP over forces: every wheel within the bound


def test_lmpc_allocates_traction_with_internal_torques():
    plat, model, _, _ = _allocation_case()
    n = plat.n_wheels
    time_s = DT * np.arange(61)
    on = time_s < RAMP_S - 1e-9
    velocity = np.clip(time_s, 0.0, RAMP_S)[:, None] * ALLOCATION_ACCEL
    ref = SampledReference(DT, velocity, on[:, None] * ALLOCATION_ACCEL)
    ctrl = lmpc(plat)
    # The plan from rest already carries internal torques (Zᵀ·τ of the planned currents).
    first = ctrl.step(0.0, Measurement(np.zeros(n), np.zeros(n)), ref.preview(0, 25))
    k_m = np.broadcast_to(model.motor_constants.torque_constant_nm_per_a, (n,))
    planned_torque = first.predicted_states[:, 3:] * k_m
    internal = np.abs(planned_torque @ model.internal_torques).max()
    assert internal > 0.2 * np.linalg.norm(planned_torque, axis=1).max()
    log = run_closed_loop(Simulator(PlantConfig(params=plat)), lmpc(plat), ref)
    assert np.all(log.fallback == "none")
    assert np.max(np.abs(log.demanded_friction_effort_peak)) <= 1.0 + EFFORT_TOL
    measured_torque = log.measured_currents * k_m
    assert np.abs(measured_torque @ model.internal_torques).max() > 0.02  # [N·m]
    # It tracks: within 2 % of the reference's velocity at the end of the ramp, where the
    # minimum-norm allocation could reach only ~1/1.17 of it without a wheel slipping.
    k = round(RAMP_S / DT)
    nu = log.measured_motor_speeds[k] @ np.linalg.pinv(model.speed_matrix).T
    assert np.linalg.norm(nu - velocity[k]) <= 0.02 * np.linalg.norm(velocity[k])


# set_traction with load transfer ------------------------------------------------------------
def test_set_traction_with_load_transfer_rewrites_a_in_its_pattern():
    plat = platform("mecanum4")
    ctrl = lmpc(plat)
    indices = ctrl.layout.a_indices.copy()
    before = ctrl.layout.a_data()
    ctrl.set_traction([0.4, 0.8, 0.8, 0.4])
    assert not np.array_equal(ctrl.layout.a_data(), before)
    ref = reference("mecanum4", "warehouse_aisle")
    ctrl.step(0.0, Measurement(np.zeros(4), np.zeros(4)), ref.preview(0, 25))
    assert ctrl.setup_count == 1
    np.testing.assert_array_equal(ctrl.layout.a_indices, indices)
    ctrl.reset()
    np.testing.assert_array_equal(ctrl.traction, np.full(4, plat.friction_coefficient))


@pytest.mark.slow  # two closed loops on aggressive (~5 s)
def test_told_a_low_floor_mecanum4_stays_within_it():
    plat = platform("mecanum4")
    plant = PlantConfig(params=plat).with_friction_coefficient(0.4)
    ref = reference("mecanum4", "aggressive")
    believing = run_closed_loop(Simulator(plant), lmpc(plat), ref)
    assert np.max(np.abs(believing.demanded_friction_effort_peak)) > 1.3
    ctrl = lmpc(plat)
    reset = ctrl.reset

    def reset_keeping():
        reset()
        ctrl.set_traction(np.full(4, 0.4))

    ctrl.reset = reset_keeping
    told = run_closed_loop(Simulator(plant), ctrl, ref)
    assert np.all(told.fallback == "none")
    assert np.max(np.abs(told.demanded_friction_effort_peak)) <= 1.0 + EFFORT_TOL
