"""Nonlinear MPC: discretisation of the stiff model, solvers, constraints and failure handling."""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from mecanum_mpc.controllers.base import FallbackKind, SolverStatus
from mecanum_mpc.controllers.discretization import (
    Discretization,
    radau_collocation,
    radau_step,
    radau_steps_jacobian,
    reduced_rk4_step,
)
from mecanum_mpc.controllers.nmpc import (
    IpoptSettings,
    NMPCConfig,
    NMPCSolveError,
    NMPCSolver,
    NonlinearMPC,
    RTISettings,
)
from mecanum_mpc.controllers.tuning import (
    ConstraintMode,
    ConstraintSettings,
    MPCTuning,
    TrackingWeights,
)
from mecanum_mpc.model import PlatformModel
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.signals import Measurement, ReferencePreview

DT = 0.01
PARAMS = PlatformParams()


def untimed(**fields) -> NMPCConfig:
    """An NMPCConfig for the tests of the NLP's and the fallbacks' content: no step budget to
    speak of (60 s) unless the tuning sets one, so that a loaded machine cannot stop a solve
    these tests look at. The budget itself is tested with explicit values."""
    tuning = fields.get("tuning", MPCTuning())
    if isinstance(tuning, MPCTuning) and tuning.step_budget_s is None:
        fields["tuning"] = dataclasses.replace(tuning, step_budget_s=60.0)
    return NMPCConfig(**fields)


ZERO_W = np.zeros(3)


def _measurement(x: np.ndarray) -> Measurement:
    return Measurement(motor_speeds=x[:3], currents=x[3:])


def _constant_preview(velocity, n: int = 25, t0: float = 0.0) -> ReferencePreview:
    t = t0 + DT * np.arange(n + 1)
    v = np.tile(np.asarray(velocity, dtype=float), (n + 1, 1))
    return ReferencePreview(time_s=t, body_velocity=v, body_acceleration=np.zeros_like(v))


def _stiff_solution(model: PlatformModel, x0, u, t_end: float, dense: bool = False):
    def rhs(_t, x):
        return np.asarray(model.ode(x, u, ZERO_W)).ravel()

    return solve_ivp(
        rhs, (0.0, t_end), x0, method="Radau", rtol=1e-10, atol=1e-10, dense_output=dense
    )


@pytest.fixture(scope="module")
def model() -> PlatformModel:
    return PlatformModel(PARAMS)


@pytest.fixture(scope="module")
def ipopt_controller() -> NonlinearMPC:
    return NonlinearMPC(untimed())


@pytest.fixture(scope="module")
def rti_controller() -> NonlinearMPC:
    return NonlinearMPC(untimed(solver=NMPCSolver.RTI))


# Discretisation ----------------------------------------------------------------------------
def test_radau_collocation_differentiates_polynomials_exactly():
    # Derivative matrix of the Lagrange basis is exact for polynomials of degree <= d.
    for d in (1, 2, 3):
        tau, C, D = radau_collocation(d)
        assert tau[-1] == pytest.approx(1.0)  # Radau: the last point is the interval end
        np.testing.assert_allclose(D, np.eye(d + 1)[-1], atol=1e-12)
        for q in range(d + 1):
            values = tau**q
            derivative = q * tau ** max(q - 1, 0) if q else np.zeros_like(tau)
            np.testing.assert_allclose(values @ C, derivative, atol=1e-10)


def _radau_iia_stability(z: float) -> float:
    """R(z) = 1 + z·bᵀ(I − zA)⁻¹·1 for the 2-stage Radau IIA tableau (Hairer–Wanner IV.5)."""
    A = np.array([[5.0 / 12.0, -1.0 / 12.0], [3.0 / 4.0, 1.0 / 4.0]])
    b = np.array([3.0 / 4.0, 1.0 / 4.0])
    return float(1.0 + z * b @ np.linalg.solve(np.eye(2) - z * A, np.ones(2)))


def test_radau_step_is_accurate_against_a_stiff_reference(model):
    """Speeds to 0.2 % of their change; currents to the Radau damping of the fast mode."""
    rng = np.random.default_rng(7)
    lam_e = -PARAMS.resistance_ohm / PARAMS.inductance_h  # electrical pole, ≈ −5460 1/s
    damping = abs(_radau_iia_stability(lam_e * DT))
    assert damping < 0.05  # L-stable: |R| → 0, here ≈ 2/|z|
    step = radau_step(model, DT, degree=2)
    for _ in range(3):
        x0, _ = model.steady_state(rng.uniform(-1.0, 1.0, 3) * np.array([1.0, 1.0, 2.0]))
        u = rng.uniform(-24.0, 24.0, 3)
        exact = _stiff_solution(model, x0, u, DT).y[:, -1]
        approx = np.asarray(step(x0, u, ZERO_W)).ravel()
        change = np.abs(exact[:3] - x0[:3])
        assert np.all(np.abs(approx[:3] - exact[:3]) <= 2e-3 * change + 1e-6)
        # The fast current mode decays by exp(λ·dt) ≈ 1e-24 exactly, by R(λ·dt) numerically;
        # its initial size is the jump to the quasi-steady current.
        i_qs = (u - x0[:3] / PARAMS.speed_constant_rad_per_vs) / PARAMS.resistance_ohm
        bound = 1.5 * damping * np.abs(x0[3:] - i_qs) + 0.02
        assert np.all(np.abs(approx[3:] - exact[3:]) <= bound)


def test_batched_radau_steps_match_single_steps_and_their_finite_differences(model):
    """The batched step is ``radau_step`` per interval; its Jacobian is central differences of
    that step (a second method), interval by interval, at random states, voltages and loads."""
    rng = np.random.default_rng(5)
    n, h = 3, 1e-5
    x = np.vstack([rng.uniform(-250.0, 250.0, (3, n)), rng.uniform(-15.0, 15.0, (3, n))])
    u = rng.uniform(-24.0, 24.0, (3, n))
    w = rng.uniform(-1.0, 1.0, (3, n))
    x_next, jac, residual = (np.asarray(v) for v in radau_steps_jacobian(model, DT, 2, n)(x, u, w))
    assert residual.item() <= 1e-6  # the batched Newton solve converged
    step = radau_step(model, DT, degree=2)
    for k in range(n):
        z = np.concatenate([x[:, k], u[:, k]])
        single = np.asarray(step(z[:6], z[6:], w[:, k])).ravel()
        np.testing.assert_allclose(x_next[:, k], single, rtol=1e-10, atol=1e-9)
        fd = np.empty((6, 9))
        for j in range(9):
            e = np.zeros(9)
            e[j] = h * max(1.0, abs(z[j]))
            hi = np.asarray(step((z + e)[:6], (z + e)[6:], w[:, k])).ravel()
            lo = np.asarray(step((z - e)[:6], (z - e)[6:], w[:, k])).ravel()
            fd[:, j] = (hi - lo) / (2.0 * e[j])
        np.testing.assert_allclose(jac[6 * k : 6 * k + 6], fd, rtol=1e-5, atol=1e-6)


def test_compiled_function_is_cached_by_its_code(tmp_path):
    """Compiled once per distinct function: the same code loads the same library (no
    recompile), a changed function gets its own; both evaluate like the uncompiled one."""
    from mecanum_mpc.controllers.nmpc.rti import compiled_function

    x = ca.SX.sym("x", 3)
    first = ca.Function("cache_probe", [x], [ca.sin(x) * x[0]])
    lib = compiled_function(first, ("-O1",), str(tmp_path))
    files = sorted(tmp_path.glob("*.so"))
    assert len(files) == 1
    stamp = files[0].stat().st_mtime_ns
    again = compiled_function(first, ("-O1",), str(tmp_path))
    assert sorted(tmp_path.glob("*.so")) == files
    assert files[0].stat().st_mtime_ns == stamp
    other = compiled_function(ca.Function("cache_probe", [x], [ca.cos(x)]), ("-O1",), str(tmp_path))
    assert len(list(tmp_path.glob("*.so"))) == 2
    v = np.array([0.3, -1.2, 2.0])
    expected = np.sin(v) * v[0]
    for fn in (lib, again):
        np.testing.assert_allclose(np.asarray(fn(v)).ravel(), expected, rtol=1e-14)
    np.testing.assert_allclose(np.asarray(other(v)).ravel(), np.cos(v), rtol=1e-14)


def test_explicit_rk4_at_the_control_period_diverges(model):
    """Limit case: RK4's stability polynomial at λ·dt ≈ −54.6 is ≈ 3.4e5, Radau stays bounded."""
    x0, _ = model.steady_state(np.array([0.5, 0.0, 0.0]))
    u = np.array([5.0, -3.0, 2.0])

    def f(x):
        return np.asarray(model.ode(x, u, ZERO_W)).ravel()

    x_rk, x_radau = x0.copy(), x0.copy()
    step = radau_step(model, DT, degree=2)
    with np.errstate(all="ignore"):
        for _ in range(4):
            k1 = f(x_rk)
            k2 = f(x_rk + 0.5 * DT * k1)
            k3 = f(x_rk + 0.5 * DT * k2)
            k4 = f(x_rk + DT * k3)
            x_rk = x_rk + DT / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
            x_radau = np.asarray(step(x_radau, u, ZERO_W)).ravel()
    z = -PARAMS.resistance_ohm / PARAMS.inductance_h * DT
    assert abs(1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24) > 1e5
    assert not np.all(np.isfinite(x_rk)) or np.max(np.abs(x_rk[3:])) > 1e10
    exact = _stiff_solution(model, x0, u, 4 * DT).y[:, -1]
    np.testing.assert_allclose(x_radau, exact, atol=0.05, rtol=2e-3)


def test_predicted_trajectory_follows_the_stiff_model(ipopt_controller, model):
    """The NLP's collocation equations reproduce the stiff solution of its own plan."""
    ctl = ipopt_controller
    ctl.reset()
    x0, _ = model.steady_state(np.array([0.3, 0.1, 0.2]))
    res = ctl.step(0.0, _measurement(x0), _constant_preview([0.6, -0.2, 0.5]))
    assert res.status is SolverStatus.SOLVED
    x = res.predicted_states[0].copy()
    np.testing.assert_allclose(x, x0, atol=1e-8)
    for k in range(5):
        sol = _stiff_solution(model, x, res.predicted_inputs[k], DT)
        x = sol.y[:, -1]
        change = np.abs(res.predicted_states[k + 1][:3] - res.predicted_states[k][:3])
        err = np.abs(res.predicted_states[k + 1][:3] - x[:3])
        assert np.all(err <= 3e-3 * change + 1e-3)
        x = res.predicted_states[k + 1]  # next interval from the predicted node


# Solvers -----------------------------------------------------------------------------------
@pytest.mark.parametrize("which", ["ipopt_controller", "rti_controller"])
def test_holds_the_steady_state_of_a_constant_reference(which, request, model):
    """At the steady state of a feasible constant reference the plan is to stay there."""
    ctl = request.getfixturevalue(which)
    ctl.reset()
    v = np.array([0.4, -0.2, 0.3])
    x_ss, u_ss = model.steady_state(v)
    res = None
    # Repeated steps at the same state: the rate cost's pull towards the previous voltages
    # (zero after reset) fades and the plan settles at the steady state.
    for k in range(40):
        res = ctl.step(k * DT, _measurement(x_ss), _constant_preview(v, t0=k * DT))
    assert res.status in (SolverStatus.SOLVED, SolverStatus.SOLVED_INACCURATE)
    assert res.fallback is FallbackKind.NONE
    np.testing.assert_allclose(res.voltages, u_ss, atol=5e-3)
    np.testing.assert_allclose(res.predicted_states[-1], x_ss, atol=1e-2)


def test_warm_start_cuts_ipopt_iterations(ipopt_controller, model):
    ctl = ipopt_controller
    ctl.reset()
    x_ss, _ = model.steady_state(np.array([0.2, 0.0, 0.0]))
    target = [0.5, 0.2, 0.4]
    cold = ctl.step(0.0, _measurement(x_ss), _constant_preview(target))
    # Next sample: the plant did what was predicted, so the shifted plan is nearly optimal.
    warm = ctl.step(DT, _measurement(cold.predicted_states[1]), _constant_preview(target, t0=DT))
    assert cold.status is SolverStatus.SOLVED
    assert warm.status is SolverStatus.SOLVED
    assert 2 * warm.iterations <= cold.iterations


def test_rti_agrees_with_ipopt_after_converging(ipopt_controller, rti_controller, model):
    """Cross-method: the RTI fixed point is the NLP optimum (same NLP, Gauss–Newton)."""
    x_ss, _ = model.steady_state(np.array([0.3, 0.0, -0.2]))
    target = [0.5, 0.3, 0.2]
    out = {}
    for name, ctl in (("ipopt", ipopt_controller), ("rti", rti_controller)):
        ctl.reset()
        res = None
        for _ in range(4):  # same measurement each time: RTI iterates towards the optimum
            res = ctl.step(0.0, _measurement(x_ss), _constant_preview(target))
        out[name] = res
    np.testing.assert_allclose(out["rti"].voltages, out["ipopt"].voltages, atol=0.05)


# Constraints -------------------------------------------------------------------------------
def _effort_over_interval(model, x0, u) -> float:
    """Peak |u_m| on the continuous stiff trajectory over one interval (dense in time)."""
    sol = _stiff_solution(model, x0, u, DT, dense=True)
    times = np.linspace(0.0, DT, 401)
    states = sol.sol(times).T
    effort = np.asarray(model.friction_effort.map(len(times))(states.T, np.zeros((3, len(times)))))
    return float(np.max(np.abs(effort)))


@pytest.mark.parametrize("which", ["ipopt_controller", "rti_controller"])
def test_paper_step_respects_traction_between_samples(which, request, model):
    """From rest towards (1, 0.2, 0) m/s the unconstrained voltages would ask for u_m ≈ 2."""
    ctl = request.getfixturevalue(which)
    ctl.reset()
    x = np.zeros(6)
    peaks = []
    for k in range(3):
        res = ctl.step(k * DT, _measurement(x), _constant_preview([1.0, 0.2, 0.0], t0=k * DT))
        assert res.fallback is FallbackKind.NONE
        assert np.all(np.abs(res.voltages) <= PARAMS.supply_voltage_v)
        peaks.append(_effort_over_interval(model, x, res.voltages))
        x = _stiff_solution(model, x, res.voltages, DT).y[:, -1]
        assert np.max(np.abs(res.predicted_friction_effort)) <= 1.0 + 1e-3
    assert max(peaks) <= 1.0 + 0.01
    assert max(peaks) >= 0.9  # the bound is active: the controller uses the traction it has


def test_node_only_constraint_misses_the_peak(model):
    """Without ``between_samples`` the effort at the nodes holds but the peak exceeds 1."""
    tuning = MPCTuning(constraints=ConstraintSettings(between_samples=False))
    ctl = NonlinearMPC(untimed(tuning=tuning))
    res = ctl.step(0.0, _measurement(np.zeros(6)), _constant_preview([1.0, 0.2, 0.0]))
    assert res.status is SolverStatus.SOLVED
    assert _effort_over_interval(model, np.zeros(6), res.voltages) > 1.05


def test_hard_friction_constraint_and_limits(model):
    tuning = MPCTuning(
        constraints=ConstraintSettings(
            friction_mode=ConstraintMode.HARD,
            friction_margin=0.1,
            current_limit_a=6.0,
            voltage_rate_limit_v_per_s=800.0,
        )
    )
    ctl = NonlinearMPC(untimed(tuning=tuning))
    x = np.zeros(6)
    u_prev = np.zeros(3)
    for k in range(4):
        res = ctl.step(k * DT, _measurement(x), _constant_preview([1.0, 0.2, 0.5], t0=k * DT))
        assert res.status is SolverStatus.SOLVED
        u = res.voltages
        assert np.all(np.abs(u - u_prev) <= 800.0 * DT + 1e-6)
        assert _effort_over_interval(model, x, u) <= 0.9 + 0.01
        i_qs = (u - x[:3] / PARAMS.speed_constant_rad_per_vs) / PARAMS.resistance_ohm
        assert np.all(np.abs(i_qs) <= 6.0 + 1e-4)
        x = _stiff_solution(model, x, u, DT).y[:, -1]
        u_prev = u


# Failure handling --------------------------------------------------------------------------
def test_forced_max_iter_uses_safe_brake_within_limits(model):
    ctl = NonlinearMPC(untimed(ipopt=IpoptSettings(max_iter=0)))
    x, _ = model.steady_state(np.array([1.0, 0.5, 0.0]))
    res = ctl.step(0.0, _measurement(x), _constant_preview([1.5, 0.5, 0.5]))
    assert res.status is SolverStatus.MAX_ITER
    assert res.fallback is FallbackKind.SAFE_BRAKE
    assert res.fallback_count == 1 == ctl.fallback_count
    assert ctl.status_counts[SolverStatus.MAX_ITER] == 1
    assert np.all(np.abs(res.voltages) <= PARAMS.supply_voltage_v)
    # The brake decelerates: the body speed falls over the interval.
    x1 = _stiff_solution(model, x, res.voltages, DT).y[:, -1]
    v0, v1 = (np.asarray(model.body_velocity(z)).ravel() for z in (x, x1))
    assert np.linalg.norm(v1) < np.linalg.norm(v0)
    with pytest.raises(NMPCSolveError):
        NonlinearMPC(untimed(ipopt=IpoptSettings(max_iter=0), strict=True)).step(
            0.0, _measurement(x), _constant_preview([1.5, 0.5, 0.5])
        )


def test_rti_qp_iteration_cap_falls_back(model):
    ctl = NonlinearMPC(
        untimed(
            solver=NMPCSolver.RTI,
            rti=RTISettings(qp_max_iter=1, initial_iterations=1, accept_capped_qp=False),
        )
    )
    res = ctl.step(0.0, _measurement(np.zeros(6)), _constant_preview([1.0, 0.2, 0.0]))
    assert res.status is SolverStatus.MAX_ITER
    assert res.fallback is FallbackKind.SAFE_BRAKE
    np.testing.assert_allclose(res.voltages, 0.0, atol=1e-9)  # at rest the brake holds still


def test_failure_replays_the_shifted_plan_then_brakes(model, monkeypatch):
    ctl = NonlinearMPC(untimed(tuning=MPCTuning(horizon=5)))
    x, _ = model.steady_state(np.array([0.3, 0.0, 0.0]))
    first = ctl.step(0.0, _measurement(x), _constant_preview([0.35, 0.0, 0.0], n=5))
    assert first.status is SolverStatus.SOLVED
    plan, states = first.predicted_inputs, first.predicted_states

    def fail(guess, p, *_):
        return dataclasses.replace(_failed_solution(guess), status=SolverStatus.INFEASIBLE)

    monkeypatch.setattr(ctl, "_solve", fail)
    kinds = []
    for k in range(1, 6):
        # The plant does what the plan predicted, so replaying the plan stays within traction.
        res = ctl.step(k * DT, _measurement(states[k]), _constant_preview([0.35, 0, 0], n=5))
        kinds.append(res.fallback)
        if res.fallback is FallbackKind.SHIFTED_PLAN:
            np.testing.assert_allclose(res.voltages, plan[k])
    assert kinds == [FallbackKind.SHIFTED_PLAN] * 4 + [FallbackKind.SAFE_BRAKE]
    assert ctl.fallback_count == 5


def _failed_solution(guess):
    from mecanum_mpc.controllers.nmpc import _Solution

    return _Solution(guess, None, None, SolverStatus.NUMERICAL_ERROR, 0, 0.0)


@pytest.mark.parametrize("bad", [3.0, np.nan])
def test_final_guard_never_emits_out_of_limit_voltages(model, monkeypatch, bad):
    ctl = NonlinearMPC(untimed(tuning=MPCTuning(horizon=5)))
    ocp = ctl.ocp

    def corrupt(guess, p, *_):
        w = guess.copy()
        w[ocp.layout.u_index[0]] = bad  # 3·U_max in scaled units, or NaN
        return dataclasses.replace(_failed_solution(w), status=SolverStatus.SOLVED)

    monkeypatch.setattr(ctl, "_solve", corrupt)
    res = ctl.step(0.0, _measurement(np.zeros(6)), _constant_preview([0.5, 0.0, 0.0], n=5))
    assert np.all(np.isfinite(res.voltages))
    assert np.all(np.abs(res.voltages) <= PARAMS.supply_voltage_v)
    if np.isnan(bad):
        assert res.fallback is FallbackKind.SAFE_BRAKE


# Validation --------------------------------------------------------------------------------
def test_bad_input_raises_value_error(ipopt_controller):
    with pytest.raises(ValueError, match="solver"):
        NMPCConfig(solver="ipopt")
    with pytest.raises(ValueError, match="collocation_degree"):
        NMPCConfig(collocation_degree=0)
    with pytest.raises(ValueError, match="max_iter"):
        IpoptSettings(max_iter=-1)
    with pytest.raises(ValueError, match="qp_max_iter"):
        RTISettings(qp_max_iter=0)
    with pytest.raises(ValueError, match="config"):
        NonlinearMPC({"solver": "ipopt"})
    x = _measurement(np.zeros(6))
    ipopt_controller.reset()  # time_s may not go backwards between steps (issue 11)
    with pytest.raises(ValueError, match="rows"):
        ipopt_controller.step(0.0, x, _constant_preview([0.1, 0, 0], n=10))
    short_dt = ReferencePreview(
        time_s=0.005 * np.arange(26),
        body_velocity=np.zeros((26, 3)),
        body_acceleration=np.zeros((26, 3)),
    )
    with pytest.raises(ValueError, match="sample time"):
        ipopt_controller.step(0.0, x, short_dt)


def test_sx_collocation_and_mx_shooting_give_the_same_plan(model):
    """Two transcriptions of the same Radau IIA scheme converge to the same optimum."""
    tuning = MPCTuning(horizon=10, weights=TrackingWeights(terminal_riccati=False))
    x0, _ = model.steady_state(np.array([0.2, 0.1, 0.0]))
    preview = _constant_preview([0.6, 0.0, 0.4], n=10)
    plans = []
    for disc in (Discretization.COLLOCATION, Discretization.RADAU_SHOOTING):
        ctl = NonlinearMPC(untimed(tuning=tuning, discretization=disc))
        res = ctl.step(0.0, _measurement(x0), preview)
        assert res.status is SolverStatus.SOLVED
        plans.append(res.predicted_inputs)
    # IPOPT stops at a scaled KKT error of 1e-6; with the voltage weight 1e-4 1/V² the cost is
    # flat to ~1e-2 V, so that is the agreement to expect, not the scheme's.
    np.testing.assert_allclose(plans[0], plans[1], atol=1e-2)


# Cross-method checks -----------------------------------------------------------------------
def _closed_form_first_plan(model, tuning, x0, v_ref, u_ff, x_ss, u_prev):
    """Unconstrained tracking OCP on the exact-ZOH linear model, by linear least squares.

    Independent of the NMPC's transcription: the prediction is built from powers of the
    matrix exponential and the cost is written out term by term (module docstring of nmpc).
    """
    from mecanum_mpc.controllers.nmpc import terminal_riccati_weight
    from mecanum_mpc.linear import Linearizer, discretize_zoh

    n, w = tuning.horizon, tuning.weights
    disc = discretize_zoh(Linearizer(model)(np.zeros(6), np.zeros(3)), tuning.sample_time_s)
    powers = [np.linalg.matrix_power(disc.Ad, k) for k in range(n + 1)]

    def gamma(k):
        g = np.zeros((6, 3 * n))
        for j in range(k):
            g[:, 3 * j : 3 * j + 3] = powers[k - 1 - j] @ disc.Bd
        return g

    cv = np.linalg.inv(model.speed_matrix) @ np.eye(3, 6)
    sq = np.sqrt(np.asarray(w.velocity))[:, None]
    rows, rhs = [], []
    for k in range(1, n):
        rows.append(sq * (cv @ gamma(k)))
        rhs.append(sq[:, 0] * (v_ref - cv @ powers[k] @ x0))
    for k in range(n):
        sel = np.zeros((3, 3 * n))
        sel[:, 3 * k : 3 * k + 3] = np.eye(3)
        rows.append(np.sqrt(w.voltage) * sel)
        rhs.append(np.sqrt(w.voltage) * u_ff)
        diff = sel.copy()
        if k > 0:
            diff[:, 3 * k - 3 : 3 * k] -= np.eye(3)
        rows.append(np.sqrt(w.voltage_rate) * diff)
        rhs.append(np.sqrt(w.voltage_rate) * (u_prev if k == 0 else np.zeros(3)))
    root = np.linalg.cholesky(terminal_riccati_weight(model, tuning)).T
    rows.append(root @ gamma(n))
    rhs.append(root @ (x_ss - powers[n] @ x0))
    return np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=None)[0].reshape(n, 3)


def test_linear_model_limit_matches_closed_form_least_squares():
    """Without gyroscopic terms and with inactive constraints the OCP is a least-squares QP."""
    ctl = NonlinearMPC(untimed(gyroscopic=False))
    model = ctl.model
    v0, v1 = np.array([0.5, 0.2, 0.4]), np.array([0.55, 0.17, 0.45])
    x0, u0 = model.steady_state(v0)
    x1, u1 = model.steady_state(v1)
    res = ctl.step(0.0, _measurement(x0), _constant_preview(v1))
    assert np.max(np.abs(res.predicted_friction_effort)) < 0.95  # constraints inactive
    plan = _closed_form_first_plan(model, ctl.config.tuning, x0, v1, u1, x1, np.zeros(3))
    # Radau IIA vs the exact exponential: ~0.1 % of each step's change (see the step test).
    scale = np.max(np.abs(plan[0] - u0))
    np.testing.assert_allclose(res.predicted_inputs[:5], plan[:5], atol=2e-3 * scale + 1e-3)


def test_first_input_agrees_with_the_linearised_mpc_near_an_operating_point():
    """NMPC ≈ LMPC for a small step around (0.5, 0.2, 0.4) with inactive constraints.

    Tolerance: the LMPC linearises the gyroscopic force m·(−ω_R·v_y, ω_R·v_x) at the operating
    point; the neglected second-order term m·δω_R·δv is ≈ 20·0.05·0.03 ≈ 0.03 N, about 2 % of
    the first-order change m·(ω_R·δv + v·δω_R) ≈ 1.5 N, and the gyroscopic part is itself only
    a fraction of the input change. Discretisation (Radau IIA vs exact ZOH) adds ~0.1 %. So
    1 % of the first input's change from the operating-point voltage, plus 0.01 V for the
    solver tolerances. Both solvers are run tight, so the comparison is of the formulations.
    """
    from mecanum_mpc.controllers.lmpc import LinearMPC, LMPCConfig, OSQPSettings

    nmpc = NonlinearMPC(untimed())
    tight = OSQPSettings(eps_abs=1e-7, eps_rel=1e-7, max_iter=100_000)
    lmpc = LinearMPC(LMPCConfig(solver=tight, tuning=MPCTuning(step_budget_s=60.0)))
    v0 = np.array([0.5, 0.2, 0.4])
    x0, u0 = nmpc.model.steady_state(v0)
    preview = _constant_preview(v0 + np.array([0.05, -0.03, 0.05]))
    rn = nmpc.step(0.0, _measurement(x0), preview)
    rl = lmpc.step(0.0, _measurement(x0), preview)
    assert rn.status is SolverStatus.SOLVED
    assert rl.status is SolverStatus.SOLVED
    assert np.max(np.abs(rn.predicted_friction_effort)) < 0.95
    change = np.max(np.abs(rn.voltages - u0))
    assert change > 0.5  # a real step, not a trivially equal pair of zeros
    np.testing.assert_allclose(rn.voltages, rl.voltages, atol=0.01 * change + 0.01)


@pytest.mark.parametrize("cap", [10, 40])
def test_capped_rti_qp_is_used_only_when_its_first_step_is_safe(model, cap):
    """A QP stopped early is accepted only if the step it applies keeps the bounds.

    From rest towards the paper's step the traction bound is active. After 10 ADMM iterations
    the iterate is not yet safe (rejected, brake); after 40 it is (accepted as inaccurate).
    Either way every applied step stays within the friction bound on the stiff trajectory.
    """
    ctl = NonlinearMPC(
        untimed(solver=NMPCSolver.RTI, rti=RTISettings(qp_max_iter=cap, initial_iterations=1))
    )
    x = np.zeros(6)
    statuses = []
    for k in range(6):
        res = ctl.step(k * DT, _measurement(x), _constant_preview([1.0, 0.2, 0.0], t0=k * DT))
        statuses.append(res.status)
        assert np.all(np.abs(res.voltages) <= PARAMS.supply_voltage_v)
        assert _effort_over_interval(model, x, res.voltages) <= 1.0 + 0.02 + 0.01
        x = _stiff_solution(model, x, res.voltages, DT).y[:, -1]
    if cap == 10:
        assert SolverStatus.MAX_ITER in statuses
        assert ctl.fallback_count > 0
    else:
        assert statuses == [SolverStatus.SOLVED_INACCURATE] * 6


# Reduced model -----------------------------------------------------------------------------
def _reduced_errors(params: PlatformParams, seed: int = 7):
    """Relative speed errors of the reduced RK4 step: jump interval, and the one after it."""
    model = PlatformModel(params)
    step = reduced_rk4_step(model, DT)
    rng = np.random.default_rng(seed)
    errors = []
    for _ in range(3):
        x0, _ = model.steady_state(rng.uniform(-1.0, 1.0, 3) * np.array([1.0, 1.0, 2.0]))
        u = rng.uniform(-24.0, 24.0, 3)
        x1, x2 = _stiff_solution(model, x0, u, 2 * DT, dense=True).sol([DT, 2 * DT]).T
        r1 = np.asarray(step(x0[:3], u, ZERO_W)).ravel()
        r2 = np.asarray(step(x1[:3], u, ZERO_W)).ravel()
        e1 = np.max(np.abs(r1 - x1[:3])) / np.max(np.abs(x1[:3] - x0[:3]))
        e2 = np.max(np.abs(r2 - x2[:3])) / np.max(np.abs(x2[:3] - x1[:3]))
        errors.append((e1, e2))
    return np.array(errors)


def test_reduced_model_error_is_the_neglected_current_lag():
    """Singular perturbation: the error after a voltage jump is ≈ (L_A/R_A)/dt, ∝ L_A."""
    lag = PARAMS.inductance_h / PARAMS.resistance_ohm / DT  # ≈ 0.018
    nominal = _reduced_errors(PARAMS)
    assert np.all(nominal[:, 0] <= lag)
    assert np.all(nominal[:, 0] >= 0.5 * lag)
    assert np.all(nominal[:, 1] <= 0.25 * lag)  # no jump: the current is already settled
    small = _reduced_errors(PARAMS.replace(inductance_h=PARAMS.inductance_h / 10.0))
    ratio = nominal[:, 0] / small[:, 0]
    assert np.all((ratio > 7.0) & (ratio < 13.0))


def test_reduced_model_rti_keeps_traction_and_reports_full_states(model):
    ctl = NonlinearMPC(untimed(solver=NMPCSolver.RTI, discretization=Discretization.REDUCED_RK4))
    assert ctl.ocp.layout.n_states == 3
    x = np.zeros(6)
    for k in range(3):
        res = ctl.step(k * DT, _measurement(x), _constant_preview([1.0, 0.2, 0.0], t0=k * DT))
        assert res.fallback is FallbackKind.NONE
        assert res.predicted_states.shape == (ctl.horizon + 1, 6)
        np.testing.assert_allclose(res.predicted_states[0], x)
        assert _effort_over_interval(model, x, res.voltages) <= 1.0 + 0.01
        x = _stiff_solution(model, x, res.voltages, DT).y[:, -1]


@pytest.mark.parametrize(
    "disc", [Discretization.RADAU_SHOOTING, Discretization.REDUCED_RK4, Discretization.COLLOCATION]
)
def test_rti_qp_matrix_matches_finite_differences_in_its_fixed_pattern(disc):
    """The constraint Jacobian the RTI hands OSQP, in the pattern fixed at construction, equals
    central finite differences of g at a random point (no entry outside the pattern)."""
    tuning = MPCTuning(horizon=4)
    ctl = NonlinearMPC(untimed(solver=NMPCSolver.RTI, tuning=tuning, discretization=disc))
    ocp, rti = ctl.ocp, ctl._rti
    rng = np.random.default_rng(11)
    x0, _ = ctl.model.steady_state(np.array([0.5, -0.3, 0.8]))
    w = ocp.initial_guess(x0, np.array([3.0, -2.0, 1.0])) + rng.normal(0.0, 0.02, ocp.layout.n_w)
    v = np.tile([0.6, -0.2, 0.9], (5, 1))
    p = ocp.parameters(x0, v, np.zeros((4, 3)), np.zeros(3))
    g_fn = ca.Function("g", [ocp.w, ocp.p], [ocp.g])
    h = 1e-6
    fd = np.empty((ocp.layout.n_g, ocp.layout.n_w))
    for j in range(ocp.layout.n_w):
        e = np.zeros(ocp.layout.n_w)
        e[j] = h
        fd[:, j] = (np.asarray(g_fn(w + e, p)) - np.asarray(g_fn(w - e, p))).ravel() / (2 * h)
    _, a_nz, _, newton = (np.asarray(v).ravel() for v in rti._data(w, p))
    assert newton.item() <= 1e-6  # the Radau steps' Newton solves converged (0 without one)
    spy = rti._a_sparsity
    a = np.zeros((spy.size1(), spy.size2()))
    cols = np.repeat(np.arange(spy.size2()), np.diff(spy.colind()))
    a[np.asarray(spy.row()), cols] = a_nz
    np.testing.assert_allclose(a[: ocp.layout.n_g], fd, atol=1e-6 * max(1.0, np.abs(fd).max()))
