"""Linearised MPC on OSQP: prediction structure, LQR cross-check, fixed sparsity, constraints,
failure paths and random invariants. Closed loop against the simulator: test_lmpc_closed_loop.py.
"""

from __future__ import annotations

import control
import numpy as np
import pytest

from mecanum_mpc.controllers.base import Controller, FallbackKind, SolverStatus
from mecanum_mpc.controllers.lmpc import (
    LinearizationMode,
    LinearMPC,
    LMPCConfig,
    LMPCSolveError,
    OSQPSettings,
)
from mecanum_mpc.controllers.lmpc.prediction import PredictionModel, monomials
from mecanum_mpc.controllers.osqp_workspace import SolveOutcome
from mecanum_mpc.controllers.tuning import (
    ConstraintMode,
    ConstraintSettings,
    MPCTuning,
    TrackingWeights,
)
from mecanum_mpc.linear import Linearizer, discretize_zoh
from mecanum_mpc.model import PlatformModel, quasi_steady_current
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.signals import Measurement, ReferencePreview

PARAMS = PlatformParams()
U_MAX = PARAMS.supply_voltage_v
DT = 0.01


@pytest.fixture(scope="module")
def model() -> PlatformModel:
    return PlatformModel(PARAMS)


@pytest.fixture(scope="module")
def prediction(model: PlatformModel) -> PredictionModel:
    return PredictionModel(model, DT)


def constant_preview(velocity, horizon: int, t0: float = 0.0) -> ReferencePreview:
    t = t0 + DT * np.arange(horizon + 1)
    v = np.tile(np.asarray(velocity, dtype=float), (horizon + 1, 1))
    return ReferencePreview(t, v, np.zeros_like(v))


def make(horizon: int = 15, **changes) -> LinearMPC:
    """A controller for the tests of the QP's content: without a step budget to speak of
    (60 s) unless one is given, so that a loaded machine cannot stop a solve these tests
    look at. The budget itself is tested with explicit values (and in the closed loops)."""
    changes.setdefault("step_budget_s", 60.0)
    tuning_kw = {
        k: changes.pop(k)
        for k in ("weights", "constraints", "sample_time_s", "step_budget_s")
        if k in changes
    }
    tuning = MPCTuning(horizon=horizon, **tuning_kw)
    return LinearMPC(LMPCConfig(params=PARAMS, tuning=tuning, **changes))


def body_state(model: PlatformModel, velocity, currents=(0.0, 0.0, 0.0)) -> np.ndarray:
    return np.r_[model.speed_matrix @ np.asarray(velocity, dtype=float), currents]


# Prediction structure --------------------------------------------------------------------------
def test_identified_structure_matches_casadi_at_random_points(model, prediction):
    lin = Linearizer(model)
    rng = np.random.default_rng(3)
    for _ in range(20):
        x = np.r_[rng.uniform(-600, 600, 3), rng.uniform(-10, 10, 3)]
        u = rng.uniform(-U_MAX, U_MAX, 3)
        ref = lin(x, u)
        got = prediction.affine_model(x)
        np.testing.assert_allclose(got.A, ref.A, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(got.c, ref.c, rtol=1e-9, atol=1e-7)
        # the affine model reproduces the nonlinear ODE at the linearisation point
        xdot = np.array(model.ode(x, u, np.zeros(3))).ravel()
        np.testing.assert_allclose(got.A @ x + got.B @ u + got.c, xdot, rtol=1e-9, atol=1e-6)
        e_qs = np.array(model.friction_effort_quasi_steady(x, u, np.zeros(3))).ravel()
        np.testing.assert_allclose(
            prediction.effort_qs.value(x[None], u[None])[0], e_qs, atol=1e-10
        )
        e_s = np.array(model.friction_effort(x, np.zeros(3))).ravel()
        np.testing.assert_allclose(
            prediction.effort_sample.value(x[None], u[None])[0], e_s, atol=1e-10
        )


def test_effort_linearisation_is_a_first_order_taylor_expansion(prediction):
    # Finite differences of the exact effort must equal the linearised slope at the point.
    rng = np.random.default_rng(4)
    x0 = np.r_[rng.uniform(-400, 400, 3), 0, 0, 0]
    u0 = rng.uniform(-10, 10, 3)
    D, const = prediction.effort_qs.linearize(x0[None])
    e0 = prediction.effort_qs.value(x0[None], u0[None])[0]
    np.testing.assert_allclose(D[0] @ x0 + prediction.effort_qs.Eu @ u0 + const[0], e0, atol=1e-12)
    h = 1e-3
    for j in range(3):
        dx = np.zeros(6)
        dx[j] = h
        fd = (
            prediction.effort_qs.value((x0 + dx)[None], u0[None])[0]
            - prediction.effort_qs.value((x0 - dx)[None], u0[None])[0]
        ) / (2 * h)
        np.testing.assert_allclose(D[0][:, j], fd, rtol=1e-6, atol=1e-12)


@pytest.mark.parametrize("velocity", [(1.5, -0.5, 3.0), (2.0, 1.0, -4.0), (0.0, 0.0, 0.0)])
def test_series_zoh_matches_the_matrix_exponential(model, velocity):
    """The series has no error without the gyroscopic term; with it the error is third order in
    dt·ω_R (≈ (0.03..0.04)³/6 ≈ 1e-5 relative), far below the solver tolerance."""
    x = body_state(model, velocity, (1.0, -2.0, 0.5))
    for gyroscopic, rtol in ((False, 1e-12), (True, 3e-5)):
        pm = PredictionModel(PlatformModel(PARAMS, gyroscopic=gyroscopic), DT)
        exact = pm.discretize_exact(x)
        Ad, Bd, cd = pm.discretize_series(x[None])
        assert np.max(np.abs(Ad[0] - exact.Ad)) <= rtol * np.max(np.abs(exact.Ad))
        assert np.max(np.abs(Bd[0] - exact.Bd)) <= rtol * np.max(np.abs(exact.Bd))
        assert np.max(np.abs(cd[0] - exact.cd)) <= rtol * max(1.0, np.max(np.abs(exact.Ad @ x)))


def test_feedforward_map_reproduces_the_commanded_acceleration(model, prediction):
    """The feed-forward (x, i, u) of random body velocities and accelerations, put through the
    model's own ODE, accelerates the motors at K·a with the current at rest (i̇ = 0)."""
    rng = np.random.default_rng(5)
    K = model.speed_matrix
    v, a = rng.uniform(-2, 2, (6, 3)), rng.uniform(-10, 10, (6, 3))
    w = rng.normal(size=3)
    G, g0, gw = prediction.feedforward_map()
    out = monomials(v, a) @ G + g0 + w @ gw  # columns (x (6), i (3), u (3))
    for k in range(6):
        x, i, u = out[k, :6], out[k, 6:9], out[k, 9:]
        np.testing.assert_allclose(x[:3], K @ v[k], rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(i, x[3:], rtol=1e-12, atol=1e-12)
        xdot = np.array(model.ode(x, u, w)).ravel()
        np.testing.assert_allclose(xdot[:3], K @ a[k], rtol=1e-9, atol=1e-6)
        np.testing.assert_allclose(xdot[3:], 0.0, atol=1e-6)  # current at rest
    x_ss, u_ss = model.steady_state(np.array([1.0, 0.2, 0.5]))
    ss = monomials(np.array([[1.0, 0.2, 0.5]]), np.zeros((1, 3))) @ G + g0
    np.testing.assert_allclose(ss[0, :6], x_ss, atol=1e-10)
    np.testing.assert_allclose(ss[0, 9:], u_ss, atol=1e-10)


def test_feedforward_map_is_the_models_inverse_dynamics(model, prediction):
    """The per-step feed-forward (one affine map of (v, a, v⊗v) and w) against the model's
    inverse dynamics evaluated by CasADi, at random rows and a random load."""
    rng = np.random.default_rng(6)
    v, a, w = rng.normal(size=(9, 3)), rng.normal(size=(9, 3)), rng.normal(size=3)
    G, g0, gw = prediction.feedforward_map()
    got = monomials(v, a) @ G + g0 + w @ gw
    for k in range(9):
        want = np.concatenate([np.array(o).ravel() for o in model.inverse_dynamics(v[k], a[k], w)])
        np.testing.assert_allclose(got[k], want, rtol=1e-12, atol=1e-10)


# LQR cross-check ----------------------------------------------------------------------------
@pytest.mark.parametrize(("gyroscopic", "horizon"), [(False, 40), (True, 40), (False, 3)])
def test_unconstrained_first_input_equals_lqr(gyroscopic, horizon):
    """MPC with the Riccati terminal cost and inactive constraints is the LQR law for any N;
    N = 3 is only equal if the terminal cost is the Riccati solution of the same model."""
    weights = TrackingWeights(voltage=0.1, voltage_rate=0.0)
    ctrl = make(
        horizon=horizon,
        weights=weights,
        gyroscopic=gyroscopic,
        solver=OSQPSettings(eps_abs=1e-9, eps_rel=1e-9, max_iter=20000, check_termination=10),
    )
    mdl = ctrl.model
    # At rest the gyroscopic Jacobian vanishes, so with gyroscopic=True the model linearised at
    # x0 is the model at rest; a reference without yaw keeps the steady state on that model.
    x0 = np.zeros(6) if gyroscopic else body_state(mdl, (0.1, 0.05, 0.1), (0.05, 0.0, -0.05))
    v_ref = np.array([0.02, -0.01, 0.0]) if gyroscopic else np.array([0.12, 0.03, 0.15])
    x_ss, u_ss = mdl.steady_state(v_ref)
    disc = discretize_zoh(Linearizer(mdl)(x0, np.zeros(3)), DT)
    cv = np.linalg.inv(mdl.speed_matrix) @ np.eye(3, 6)
    Q = cv.T @ weights.velocity_matrix @ cv
    K, _, _ = control.dlqr(disc.Ad, disc.Bd, Q, weights.voltage * np.eye(3))
    expected = u_ss - K @ (x0 - x_ss)
    result = ctrl.step(0.0, Measurement(x0[:3], x0[3:]), constant_preview(v_ref, horizon))
    assert result.status is SolverStatus.SOLVED
    assert np.max(np.abs(result.predicted_friction_effort)) < 0.9  # constraints inactive
    assert np.max(np.abs(result.predicted_inputs)) < U_MAX
    np.testing.assert_allclose(result.voltages, expected, rtol=1e-3, atol=2e-3)


@pytest.mark.parametrize("v_ref", [(0.02, -0.01, 0.0), (-0.01, 0.02, 0.05)])
def test_cold_start_at_default_tolerance_is_the_lqr_law(v_ref):
    """Default solver settings, first step after construction (no warm start). LQR (python-
    control) is the independent method. Tolerance 2e-3 V: the cold solve stops at a scaled dual
    residual ~1e-6 (gradient entries are O(1) after the slack's column scaling), measured
    ~1e-4 V off; before that scaling the L1 price (1e3) set OSQP's relative tolerance and the
    first voltage was volts off."""
    N = 25
    weights = TrackingWeights(voltage_rate=0.0)  # no rate term: the MPC law is the LQR law
    ctrl = make(horizon=N, weights=weights)
    mdl = ctrl.model
    x0 = np.zeros(6)
    x_ss, u_ss = mdl.steady_state(np.asarray(v_ref))
    disc = discretize_zoh(Linearizer(mdl)(x0, np.zeros(3)), DT)
    cv = np.linalg.inv(mdl.speed_matrix) @ np.eye(3, 6)
    K, _, _ = control.dlqr(
        disc.Ad, disc.Bd, cv.T @ weights.velocity_matrix @ cv, weights.voltage * np.eye(3)
    )
    expected = u_ss - K @ (x0 - x_ss)
    result = ctrl.step(0.0, Measurement(x0[:3], x0[3:]), constant_preview(v_ref, N))
    assert result.status is SolverStatus.SOLVED
    assert np.max(np.abs(result.predicted_friction_effort)) < 0.9  # constraints inactive
    assert np.max(np.abs(result.predicted_inputs)) < U_MAX
    assert np.max(np.abs(expected)) > 1.0  # a real step, not a trivially small input
    np.testing.assert_allclose(result.voltages, expected, atol=2e-3)


def test_cold_start_with_active_friction_bound_matches_the_tight_qp():
    """A step that saturates the friction bound, default weights and solver: the cold first
    input equals the same QP solved to 1e-9 (a second controller) within 5e-3 V, ~0.02 % of
    U_max; the plain default tolerance from a cold start was several volts off here."""
    N = 25
    preview = constant_preview((0.1, 0.05, 0.2), N)
    tight = make(horizon=N, solver=OSQPSettings(eps_abs=1e-9, eps_rel=1e-9, max_iter=100_000)).step(
        0.0, np.zeros(6), preview
    )
    # The budget may stop the tight phase of a cold solve on a loaded machine (then the
    # default-tolerance phase is used, measured ~0.04 V off here); this checks its accuracy.
    cold = make(horizon=N).step(0.0, np.zeros(6), preview)
    assert tight.status is cold.status is SolverStatus.SOLVED
    assert np.max(np.abs(tight.predicted_friction_effort)) > 0.99  # the bound is active
    np.testing.assert_allclose(cold.voltages, tight.voltages, atol=5e-3)


def test_warm_started_solves_under_model_mismatch_stay_at_the_qp_optimum():
    """Plant with an 8 kg payload the controller does not know, constant reference: every
    warm-started solve at the default tolerance is compared with the same QP (same OSQP data)
    continued to 1e-9. Near steady state the cost is flat in the voltages, and with the L1
    price dominating OSQP's relative criterion the solves stopped ~0.2–0.6 V off; bound 0.03 V
    (~10× the residual measured with the slack scaled)."""
    from mecanum_mpc.simulator import PlantConfig, Simulator

    N = 25
    ctrl = make(horizon=N)
    solver, defaults = ctrl._solver, ctrl.config.solver
    sim = Simulator(PlantConfig(params=PARAMS).with_payload(8.0))
    y = sim.reset()
    worst = 0.0
    for k in range(120):
        r = ctrl.step(k * DT, y, constant_preview((0.5, 0.2, 0.3), N, k * DT))
        assert r.fallback is FallbackKind.NONE
        if k >= 60:
            solver.update_settings(eps_abs=1e-9, eps_rel=1e-9, max_iter=50_000)
            solver.set_time_limit(60.0)  # the reference solve is not bound by the step budget
            exact = solver.solve()
            solver.update_settings(
                eps_abs=defaults.eps_abs, eps_rel=defaults.eps_rel, max_iter=defaults.max_iter
            )
            u0 = (exact.x * ctrl.layout.col_scale)[ctrl.layout.u_cols[0]]
            worst = max(worst, float(np.max(np.abs(u0 - r.voltages))))
        y = sim.step(r.voltages, DT)
    assert worst < 0.03


# Fixed sparsity ------------------------------------------------------------------------------
@pytest.mark.parametrize("mode", list(LinearizationMode))
def test_pattern_never_changes_and_values_match_the_discretised_model(model, prediction, mode):
    tight = OSQPSettings(eps_abs=1e-8, eps_rel=1e-8, max_iter=20000)
    ctrl = make(horizon=12, linearization=mode, solver=tight)
    indices, indptr = ctrl.layout.a_indices.copy(), ctrl.layout.a_indptr.copy()
    workspace = ctrl._solver
    nnz = indices.size
    sizes: list[int] = []
    original = workspace.update

    def spy(q, lo, hi, ax):
        if ax is not None:
            sizes.append(ax.size)
        return original(q, lo, hi, ax)

    workspace.update = spy
    lin = Linearizer(model)
    x = np.zeros(6)
    previous = None
    for k in range(40):
        s = min(1.0, k / 20)
        r = ctrl.step(
            k * DT, Measurement(x[:3], x[3:]), constant_preview((s, 0.3 * s, 1.5 * s), 12)
        )
        assert r.status is SolverStatus.SOLVED
        disc = discretize_zoh(lin(x, r.voltages), DT)
        x = disc.Ad @ x + disc.Bd @ r.voltages + disc.cd
        xp, up = r.predicted_states, r.predicted_inputs
        points = ctrl.linearization_points
        if mode is LinearizationMode.OPERATING_POINT:
            # The plan obeys the exact ZOH of the CasADi model linearised at the point used
            # (the series ZOH differs from it by < 3e-5 relative, within the bound below).
            np.testing.assert_array_equal(points, np.broadcast_to(points[0], points.shape))
            ref = discretize_zoh(lin(points[0], np.zeros(3)), DT)
            resid = xp[1:] - (xp[:-1] @ ref.Ad.T + up @ ref.Bd.T + ref.cd)
        else:
            # Stage k obeys the model linearised at the shifted previous plan's state k (the
            # series ZOH, itself checked against the matrix exponential above).
            if previous is not None:
                np.testing.assert_allclose(points[1:-1], previous[2:], atol=1e-9)
            Ad, Bd, cd = prediction.discretize_series(points[:-1])
            pred = np.einsum("kij,kj->ki", Ad, xp[:-1]) + np.einsum("kij,kj->ki", Bd, up) + cd
            resid = xp[1:] - pred
        previous = xp
        # Tight solver tolerances: residual ~1e-6 scaled (×100 rad/s, ×2 A).
        assert np.max(np.abs(resid[:, :3])) < 1e-3
        assert np.max(np.abs(resid[:, 3:])) < 1e-4
    assert ctrl.setup_count == 1
    assert ctrl._solver is workspace
    np.testing.assert_array_equal(ctrl.layout.a_indices, indices)
    np.testing.assert_array_equal(ctrl.layout.a_indptr, indptr)
    assert sizes
    assert all(n == nnz for n in sizes)
    if mode is LinearizationMode.LTV:
        assert len(sizes) >= 39  # LTV updates A every step after the first
    else:
        assert ctrl.linearization_count < 40  # re-linearised only when the speed moved


# Constraints -----------------------------------------------------------------------------------
def test_friction_effort_is_bounded_where_it_peaks_not_only_at_samples(model):
    """A step from rest to 1 m/s: the between-sample formulation keeps the quasi-steady effort
    (the peak ~1 ms after the voltage change) at the bound; the sample-instant one does not."""
    preview = constant_preview((1.0, 0.2, 0.0), 15)
    x0 = np.zeros(6)
    peak = make().step(0.0, x0, preview)
    naive = make(constraints=ConstraintSettings(between_samples=False)).step(0.0, x0, preview)
    for r in (peak, naive):
        assert r.status in (SolverStatus.SOLVED, SolverStatus.SOLVED_INACCURATE)
    e_peak = np.array(model.friction_effort_quasi_steady(x0, peak.voltages, np.zeros(3))).ravel()
    e_naive = np.array(model.friction_effort_quasi_steady(x0, naive.voltages, np.zeros(3))).ravel()
    assert np.max(np.abs(e_peak)) <= 1.0 + 0.02
    assert np.max(np.abs(e_peak)) >= 0.9  # the bound is active: it accelerates as hard as allowed
    assert np.max(np.abs(e_naive)) > 1.05


def test_voltage_rate_and_current_limits_hold_on_the_plan(model):
    rate, i_max = 200.0, 4.0
    cons = ConstraintSettings(voltage_rate_limit_v_per_s=rate, current_limit_a=i_max)
    ctrl = make(constraints=cons)
    x = np.zeros(6)
    last = np.zeros(3)
    for k in range(5):
        r = ctrl.step(k * DT, x, constant_preview((1.0, 0.2, 0.5), 15))
        assert r.status in (SolverStatus.SOLVED, SolverStatus.SOLVED_INACCURATE)
        # OSQP stops at eps_abs + eps_rel·max|row| ≈ 1e-4 + 1e-3·5 in the scaled rows (voltage
        # scale 10 V): a residual up to ~0.05 V; currents (scale 2 A) ~0.01 A.
        tol = 0.05
        assert np.max(np.abs(r.voltages - last)) <= rate * DT + tol
        du = np.diff(r.predicted_inputs, axis=0)
        assert np.max(np.abs(du)) <= rate * DT + tol
        xp, up = r.predicted_states, r.predicted_inputs
        for end in (xp[:-1], xp[1:]):
            i_qs = quasi_steady_current(PARAMS, end[:, :3], up)
            assert np.max(np.abs(i_qs)) <= i_max + 0.02
        last = r.voltages
        disc = discretize_zoh(Linearizer(model)(x, r.voltages), DT)
        x = disc.Ad @ x + disc.Bd @ r.voltages + disc.cd


def test_clip_is_the_last_guard_against_an_out_of_limit_solution():
    """OSQP meets its bounds only to eps; a solution beyond ±U_max must never reach the motors.

    The solver is wrapped so that it reports 'solved' with u_0 = (30, −31, 5) V.
    """
    ctrl = make()
    real_solve = ctrl._solver.solve
    cols = ctrl.layout.u_cols[0]
    scale = ctrl.layout.col_scale[cols]

    def solve_beyond_limits():
        out = real_solve()
        x = out.x.copy()
        x[cols] = np.array([30.0, -31.0, 5.0]) / scale
        return SolveOutcome(out.status, out.iterations, out.solve_time_s, x, out.y)

    ctrl._solver.solve = solve_beyond_limits
    r = ctrl.step(0.0, np.zeros(6), constant_preview((0.5, 0.0, 0.0), 15))
    assert r.status is SolverStatus.SOLVED
    np.testing.assert_allclose(r.predicted_inputs[0], [30.0, -31.0, 5.0])
    np.testing.assert_allclose(r.voltages, [U_MAX, -U_MAX, 5.0])


# Failure paths -----------------------------------------------------------------------------
def _infeasible_solver(ctrl: LinearMPC):
    """Replace OSQP's solve by one that reports primal infeasibility (a failed solve)."""
    import osqp

    real = ctrl._solver.solve

    def fail():
        out = real()
        status = osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE
        return SolveOutcome(status, out.iterations, out.solve_time_s, out.x, out.y)

    ctrl._solver.solve = fail
    return real


def test_failed_solve_far_from_the_plan_brakes_instead_of_replaying_it():
    """The plan was made at v = (0.2, 0, 0); the measured state is (−1, 0.5, 0). Replaying it
    from there would ask the wheels for far more traction than they have (quasi-steady effort
    of its inputs at the measured state, from the model: > 1), so the checked fallback brakes
    (effort ≤ the brake's 0.8) from the first failed step on."""
    N = 6
    ctrl = make(horizon=N)
    preview = constant_preview((0.8, 0.0, 0.3), N)
    good = ctrl.step(0.0, body_state(ctrl.model, (0.2, 0.0, 0.0)), preview)
    assert good.fallback is FallbackKind.NONE
    real = _infeasible_solver(ctrl)
    far = body_state(ctrl.model, (-1.0, 0.5, 0.0))
    w = np.zeros(3)
    replayed = [
        np.max(np.abs(np.asarray(ctrl.model.friction_effort_quasi_steady(far, u, w))))
        for u in good.predicted_inputs[1:]
    ]
    assert min(replayed) > 1.5  # what the unchecked replay would have demanded
    for j in range(1, N + 1):
        r = ctrl.step(j * DT, far, preview)
        assert r.status is SolverStatus.INFEASIBLE
        assert r.fallback is FallbackKind.SAFE_BRAKE
        assert r.fallback_count == j
        np.testing.assert_allclose(r.voltages, ctrl.brake.voltages(far))
        effort = np.asarray(ctrl.model.friction_effort_quasi_steady(far, r.voltages, w))
        assert np.max(np.abs(effort)) <= ctrl.brake.effort_bound + 1e-9
    ctrl._solver.solve = real
    r = ctrl.step((N + 1) * DT, far, preview)
    assert r.fallback is FallbackKind.NONE
    assert r.fallback_count == N


def test_failed_solve_on_the_predicted_path_replays_the_plan_then_brakes():
    """When the plant does what the plan predicted, its next inputs pass the model check and
    are replayed until the plan is used up; then the brake takes over."""
    N = 6
    ctrl = make(horizon=N)
    preview = constant_preview((0.3, 0.0, 0.1), N)
    x = body_state(ctrl.model, (0.25, 0.0, 0.08))
    good = ctrl.step(0.0, x, preview)
    assert good.fallback is FallbackKind.NONE
    _infeasible_solver(ctrl)
    for j in range(1, N):
        r = ctrl.step(j * DT, good.predicted_states[j], preview)
        assert r.fallback is FallbackKind.SHIFTED_PLAN
        assert r.fallback_count == j
        np.testing.assert_allclose(r.voltages, good.predicted_inputs[j])
        np.testing.assert_allclose(r.planned_voltages, good.predicted_inputs[j])
    r = ctrl.step(N * DT, good.predicted_states[N], preview)
    assert r.fallback is FallbackKind.SAFE_BRAKE
    ctrl.reset()
    assert ctrl.fallback_count == 0


def test_capped_solve_is_applied_only_after_the_model_check():
    """One ADMM iteration per solve from a state far from the warm start: every step either
    applies the capped iterate (it passed the check) or falls back; whatever is applied keeps
    |u| <= U_max and, on the model from the measured state, the friction bound + 0.02."""
    N = 6
    ctrl = make(horizon=N, solver=OSQPSettings(check_termination=1))
    preview = constant_preview((0.8, 0.0, 0.3), N)
    ctrl.step(0.0, body_state(ctrl.model, (0.2, 0.0, 0.0)), preview)
    ctrl.update_solver_budget(max_iter=1)
    far = body_state(ctrl.model, (-1.0, 0.5, 0.0))
    kinds = set()
    for j in range(1, 8):
        r = ctrl.step(j * DT, far, preview)
        assert r.status is SolverStatus.MAX_ITER
        assert r.fallback is not FallbackKind.NONE
        kinds.add(r.fallback)
        assert np.all(np.abs(r.voltages) <= U_MAX)
        effort = ctrl.model.friction_effort_quasi_steady(far, r.voltages, np.zeros(3))
        assert np.max(np.abs(np.asarray(effort))) <= 1.0 + 0.02
    assert ctrl.fallback_count == 7
    assert kinds <= {FallbackKind.CAPPED_SOLVE, FallbackKind.SAFE_BRAKE}


def test_first_step_failure_without_plan_brakes():
    ctrl = make(solver=OSQPSettings(max_iter=1, cold_start_eps=None))
    x = body_state(ctrl.model, (0.5, 0.0, 0.0))
    r = ctrl.step(0.0, x, constant_preview((1.0, 0.0, 0.0), 15))
    assert r.status is SolverStatus.MAX_ITER
    assert r.fallback is FallbackKind.SAFE_BRAKE
    np.testing.assert_allclose(r.voltages, ctrl.brake.voltages(x))
    strict = LinearMPC(
        LMPCConfig(tuning=ctrl.config.tuning, solver=ctrl.config.solver, strict=True)
    )
    with pytest.raises(LMPCSolveError):
        strict.step(0.0, x, constant_preview((1.0, 0.0, 0.0), 15))


def test_non_finite_linearisation_is_a_numerical_error_not_a_crash():
    ctrl = make()
    preview = constant_preview((0.5, 0.0, 0.5), 15)
    good = ctrl.step(0.0, np.zeros(6), preview)
    # Finite but absurd speeds overflow the quadratic gyroscopic terms to inf.
    huge = np.r_[1e200, -1e200, 1e200, 0.0, 0.0, 0.0]
    # The measurement supervisor would reject these speeds as implausible (tests/test_faults.py);
    # call the QP step behind it to reach the controller's own guard.
    r = LinearMPC.step.__wrapped__(ctrl, DT, huge, preview)
    assert r.status is SolverStatus.NUMERICAL_ERROR
    # The stored plan is not replayed from a state where the model check cannot pass.
    assert r.fallback is FallbackKind.SAFE_BRAKE
    assert np.all(np.isfinite(r.voltages))
    assert np.all(np.abs(r.voltages) <= U_MAX)
    assert good.fallback is FallbackKind.NONE
    again = ctrl.step(2 * DT, np.zeros(6), preview)  # recovers with a fresh linearisation
    assert again.status is SolverStatus.SOLVED
    assert again.fallback is FallbackKind.NONE


def test_hard_friction_constraint_reports_infeasible_and_soft_stays_feasible():
    # Spinning far beyond the no-load speed (24 V·k_n ≈ 603 rad/s): even +24 V leaves a braking
    # current ≈ (24 − 1500/k_n)/R_A ≈ −23 A, a quasi-steady effort ≈ 5: no feasible plan.
    x = np.r_[1500.0, 1500.0, 1500.0, 0.0, 0.0, 0.0]
    preview = constant_preview((0.0, 0.0, 0.0), 15)
    hard = make(constraints=ConstraintSettings(friction_mode=ConstraintMode.HARD))
    r = hard.step(0.0, x, preview)
    assert r.status is SolverStatus.INFEASIBLE
    assert r.fallback is FallbackKind.SAFE_BRAKE
    assert np.all(np.abs(r.voltages) <= U_MAX)
    soft = make().step(0.0, x, preview)
    assert soft.status in (SolverStatus.SOLVED, SolverStatus.SOLVED_INACCURATE)
    assert np.max(np.abs(soft.predicted_friction_effort[0])) > 1.0
    assert np.all(np.abs(soft.voltages) <= U_MAX)


# Random invariants ---------------------------------------------------------------------------
@pytest.mark.parametrize("mode", list(LinearizationMode))
def test_random_states_and_references_never_nan_or_out_of_limit(mode):
    rng = np.random.default_rng(11)
    ctrl = make(horizon=10, linearization=mode)
    for k in range(40):
        if k % 8 == 0:
            ctrl.reset()
        x = np.r_[rng.uniform(-700, 700, 3), rng.uniform(-15, 15, 3)]
        t = DT * np.arange(11)
        v = rng.uniform(-2, 2, 3) + np.outer(t, rng.uniform(-3, 3, 3))
        a = np.tile(rng.uniform(-3, 3, 3), (11, 1))
        r = ctrl.step(k * DT, Measurement(x[:3], x[3:]), ReferencePreview(t, v, a))
        assert np.all(np.isfinite(r.voltages))
        assert np.all(np.abs(r.voltages) <= U_MAX)
        assert r.step_time_s > 0.0
        if r.fallback is FallbackKind.NONE:
            assert np.all(np.isfinite(r.predicted_states))


# Interface and validation -------------------------------------------------------------------
def test_implements_the_controller_protocol():
    ctrl = make()
    assert isinstance(ctrl, Controller)
    assert ctrl.horizon == 15
    assert ctrl.sample_time_s == DT


def test_bad_inputs_raise_value_errors():
    ctrl = make()
    preview = constant_preview((0.1, 0, 0), 15)
    # A NaN in the measurement is a lost channel, not an error (issue 11; tests/test_faults.py).
    with pytest.raises(ValueError, match="shape"):
        ctrl.step(0.0, np.zeros(5), preview)
    with pytest.raises(ValueError, match="preview"):
        ctrl.step(0.0, np.zeros(6), constant_preview((0.1, 0, 0), 5))
    with pytest.raises(ValueError, match="linearization"):
        LMPCConfig(linearization="ltv")
    with pytest.raises(ValueError, match="max_iter"):
        OSQPSettings(max_iter=0)
    with pytest.raises(ValueError, match="eps_abs"):
        OSQPSettings(eps_abs=-1.0)
    with pytest.raises(ValueError, match="max_iter"):
        ctrl.update_solver_budget(max_iter=0)
    with pytest.raises(ValueError, match="config"):
        LinearMPC(MPCTuning())
    for name in ("voltage_limit", "friction_limit", "between_samples"):
        with pytest.raises(ValueError, match=name):
            ConstraintSettings(**{name: 1})


def test_time_limit_is_reported_and_falls_back():
    ctrl = make(solver=OSQPSettings(time_limit_s=1e-9, check_termination=1))
    x = body_state(ctrl.model, (0.5, 0.0, 0.0))
    r = ctrl.step(0.0, x, constant_preview((1.0, 0.0, 0.0), 15))
    assert r.status is SolverStatus.TIME_LIMIT
    assert r.fallback is FallbackKind.SAFE_BRAKE
    assert r.fallback_count == 1
    # The same cap set between steps, on a controller that has solved before.
    ctrl = make()
    assert ctrl.step(0.0, x, constant_preview((1.0, 0.0, 0.0), 15)).status is SolverStatus.SOLVED
    ctrl.update_solver_budget(time_limit_s=1e-9)
    r = ctrl.step(DT, x, constant_preview((1.0, 0.0, 0.0), 15, DT))
    assert r.status is SolverStatus.TIME_LIMIT
    assert r.fallback is not FallbackKind.NONE


def test_exact_and_series_discretisation_give_the_same_plan(model):
    """The series ZOH is within ~1e-5 of the matrix exponential, so the plans agree to the
    solver's tolerance (tight here)."""
    tight = OSQPSettings(eps_abs=1e-8, eps_rel=1e-8, max_iter=20000)
    x = body_state(model, (1.0, 0.3, 2.0), (1.0, 0.5, -1.0))
    preview = constant_preview((1.2, 0.2, 2.5), 15)
    plans = [
        make(solver=tight, exact_discretization=exact).step(0.0, x, preview)
        for exact in (False, True)
    ]
    np.testing.assert_allclose(plans[0].voltages, plans[1].voltages, atol=1e-3)
    np.testing.assert_allclose(plans[0].predicted_states, plans[1].predicted_states, atol=1e-2)
