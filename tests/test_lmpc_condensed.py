"""The condensed QP (:mod:`mecanum_mpc.controllers.lmpc.condensed`) against the sparse QP.

The truths used here, none of them the condensing's own code:

- the sparse QP OSQP gets, solved by OSQP itself to eps 1e-10 with polishing, has the optimum
  the condensed QP (solved by DAQP, an exact active-set method) maps back to (to 1e-6 in the
  scaled variables: the polished OSQP solution's own accuracy);
- the recovered states satisfy the sparse QP's equality rows (init and dynamics), checked with
  the sparse matrix Ã itself;
- the KKT conditions of the sparse QP hold at the recovered point, with the equality rows'
  multipliers found by least squares from stationarity (no second solver);
- T, the map from the voltages to the states, equals −E_x⁻¹·E_u of a dense solve of the sparse
  equality rows, on a uniform (block-Toeplitz path) and a stage-varying linearisation.
"""

from __future__ import annotations

import functools

import daqp
import numpy as np
import osqp
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from mecanum_mpc.controllers.lmpc import LinearMPC, LMPCConfig
from mecanum_mpc.controllers.lmpc.condensed import INFINITY, CondensedQP
from mecanum_mpc.controllers.tuning import (
    ConstraintMode,
    ConstraintSettings,
    MPCTuning,
    TrackingMode,
)
from mecanum_mpc.platform_file import resolve_platform

N = 12  # a shorter horizon keeps every solve here cheap; the structure is N's


@functools.cache
def _controller(kind: str) -> LinearMPC:
    cons = ConstraintSettings()
    params = None
    if kind == "hard_rate_current":
        cons = ConstraintSettings(
            friction_mode=ConstraintMode.HARD,
            voltage_rate_limit_v_per_s=400.0,
            current_limit_a=3.0,
        )
    if kind == "mecanum4":
        params = resolve_platform("mecanum4")
    tuning = MPCTuning(horizon=N, constraints=cons)
    config = LMPCConfig(tuning=tuning) if params is None else LMPCConfig(params, tuning=tuning)
    return LinearMPC(config)


def _problem(ctrl: LinearMPC, x0, v_ref, *, u_prev=None, spread=0.0, seed=0):
    """The scaled sparse QP (P̃, q̃, Ã, l̃, ũ) of one step, linearised at x0 (uniform) or along
    x0 + noise (stage-varying, ``spread`` > 0)."""
    data, lay = ctrl._data, ctrl.layout
    data.set_load(np.zeros(ctrl.nu))  # the controllers are shared: no load from another test
    rng = np.random.default_rng(seed)
    points = np.tile(x0, (N + 1, 1)) + spread * rng.normal(size=(N + 1, ctrl.nx))
    data.linearize(points, exact=False)
    u_prev = np.zeros(ctrl.nu) if u_prev is None else u_prev
    v = np.tile(v_ref, (N + 1, 1))
    q = data.cost_vector(v, np.zeros_like(v), u_prev).copy()
    lo, hi = (b.copy() for b in data.bounds(x0, u_prev))
    P = lay.scale_p(ctrl._cost_matrix())
    return P, q, lay.a_matrix(), lo, hi


def _solve_condensed(ctrl: LinearMPC, P, q, A, lo, hi):
    cqp = CondensedQP(ctrl.layout, P)
    cqp.relinearize(ctrl.layout.a_data())
    f, bu, bl = cqp.vectors(q, lo, hi)
    w, _, flag, info = daqp.solve(cqp.H, f, cqp.G, bu, bl)
    assert flag == 1, flag
    return cqp, cqp.primal(w, lo), cqp.inequality_duals(info["lam"])


def _solve_sparse(P, q, A, lo, hi):
    solver = osqp.OSQP()
    solver.setup(
        P, q, A, lo, hi, eps_abs=1e-10, eps_rel=1e-10, polishing=True, max_iter=200000,
        verbose=False,
    )  # fmt: skip
    res = solver.solve(raise_error=False)
    assert res.info.status_val == osqp.SolverStatus.OSQP_SOLVED
    return res.x


def _kkt_residuals(P, q, A, lo, hi, z, y_ineq, n_eq):
    """Stationarity (with least-squares equality multipliers), primal feasibility and
    complementarity of the sparse QP ½z'P'z + q'z, lo <= Az <= hi at (z, y)."""
    P_full = (P + P.T - sp.diags(P.diagonal())).toarray()
    A = A.toarray()
    grad = P_full @ z + q + A[n_eq:].T @ y_ineq[n_eq:]
    y_eq, *_ = np.linalg.lstsq(A[:n_eq].T, -grad, rcond=None)
    stationarity = np.abs(grad + A[:n_eq].T @ y_eq).max()
    Az = A @ z
    feasibility = max(np.max(lo - Az), np.max(Az - hi))
    y = y_ineq[n_eq:]
    lower_gap = np.where(y < 0, Az[n_eq:] - lo[n_eq:], 0.0)
    upper_gap = np.where(y > 0, hi[n_eq:] - Az[n_eq:], 0.0)
    complementarity = np.max(np.abs(y) * np.maximum(np.abs(lower_gap), np.abs(upper_gap)))
    return stationarity, feasibility, complementarity


def test_optimum_equals_the_sparse_qp_with_the_friction_bound_active():
    ctrl = _controller("soft")
    x0 = np.r_[20.0, -35.0, 10.0, 0.5, -0.8, 0.2]
    P, q, A, lo, hi = _problem(ctrl, x0, [0.9, 0.5, 2.5])
    _, z, y = _solve_condensed(ctrl, P, q, A, lo, hi)
    z_ref = _solve_sparse(P, q, A, lo, hi)
    assert np.any(np.abs(y[ctrl.layout.rows_friction.ravel()]) > 1e-6), "no friction row active"
    np.testing.assert_allclose(z, z_ref, rtol=0, atol=1e-6)
    # u_0 in volts (the voltage columns' scale)
    u0 = ctrl.layout.u_cols[0]
    scale = ctrl.layout.col_scale[u0]
    assert np.abs((z[u0] - z_ref[u0]) * scale).max() < 1e-5


def test_recovered_states_satisfy_the_dynamics_rows():
    ctrl = _controller("soft")
    x0 = np.r_[-15.0, 5.0, 30.0, -0.3, 0.1, 0.6]
    P, q, A, lo, hi = _problem(ctrl, x0, [-0.4, 0.7, -1.0], spread=5.0)
    _, z, _ = _solve_condensed(ctrl, P, q, A, lo, hi)
    n_eq = ctrl.layout.equality_rows.size
    residual = (A @ z)[:n_eq] - lo[:n_eq]
    assert np.abs(residual).max() < 1e-10
    assert np.array_equal(lo[:n_eq], hi[:n_eq])  # they are equalities


def _assert_kkt_of_the_condensed_solve(ctrl, P, q, A, lo, hi) -> None:
    """The condensed QP's solution, mapped back, satisfies the sparse QP's KKT conditions."""
    _, z, y = _solve_condensed(ctrl, P, q, A, lo, hi)
    n_eq = ctrl.layout.equality_rows.size
    stat, feas, comp = _kkt_residuals(P, q, A, lo, hi, z, y, n_eq)
    scale = max(1.0, np.abs(q).max())
    assert stat < 1e-7 * scale
    assert feas < 1e-8
    assert comp < 1e-7 * scale


@pytest.mark.parametrize("kind", ["soft", "hard_rate_current", "mecanum4"])
def test_kkt_conditions_of_the_sparse_qp_hold_at_the_recovered_point(kind):
    ctrl = _controller(kind)
    nx, nu = ctrl.nx, ctrl.nu
    x0 = np.r_[np.full(3, 0.3 if nx > 6 else 25.0) * [1, -1, 0.5], np.linspace(-0.5, 0.5, nu)]
    P, q, A, lo, hi = _problem(ctrl, x0, [0.8, -0.6, 2.0], u_prev=np.full(nu, 1.5))
    _assert_kkt_of_the_condensed_solve(ctrl, P, q, A, lo, hi)


@settings(max_examples=12, deadline=None)
@given(
    speeds=st.lists(st.floats(-40.0, 40.0), min_size=3, max_size=3),
    currents=st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3),
    v_ref=st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3),
    spin=st.floats(-3.0, 3.0),
    spread=st.sampled_from([0.0, 3.0]),
)
def test_condensed_equals_sparse_over_random_states_and_references(
    speeds, currents, v_ref, spin, spread
):
    ctrl = _controller("soft")
    x0 = np.r_[speeds, currents]
    P, q, A, lo, hi = _problem(ctrl, x0, [v_ref[0], v_ref[1], spin], spread=spread)
    _assert_kkt_of_the_condensed_solve(ctrl, P, q, A, lo, hi)


@pytest.mark.parametrize("spread", [0.0, 4.0])
def test_state_map_equals_a_dense_solve_of_the_equality_rows(spread):
    ctrl = _controller("soft")
    P, q, A, lo, hi = _problem(
        ctrl, np.r_[10.0, 20.0, -5.0, 0.1, 0.2, 0.3], [0.3, 0, 0], spread=spread
    )
    cqp = CondensedQP(ctrl.layout, P)
    cqp.relinearize(ctrl.layout.a_data())
    n_eq, n_u = ctrl.layout.equality_rows.size, cqp.n_u
    E = A.toarray()[:n_eq]
    E_x, E_u = E[:, :n_eq], E[:, n_eq : n_eq + n_u]
    T_dense = -np.linalg.solve(E_x, E_u)
    np.testing.assert_allclose(cqp._Tf, T_dense, rtol=0, atol=1e-9 * np.abs(T_dense).max())
    # And Φ·x̃_0 + t_b is the states' response to e with the voltages at zero.
    cqp.vectors(q, lo, hi)
    x_free = np.linalg.solve(E_x, lo[:n_eq])
    np.testing.assert_allclose(cqp.primal(np.zeros(cqp.n_w), lo)[:n_eq], x_free, rtol=0, atol=1e-9)


def test_simple_bounds_are_the_voltage_and_slack_rows():
    ctrl = _controller("soft")
    lay = ctrl.layout
    P, q, _, lo, hi = _problem(ctrl, np.zeros(6), [0.2, 0.0, 0.0])
    cqp = CondensedQP(lay, P)
    cqp.relinearize(lay.a_data())
    assert np.array_equal(cqp.simple_rows, np.r_[lay.rows_voltage.ravel(), lay.rows_slack])
    rows = set(range(lay.m)) - set(range(lay.equality_rows.size)) - set(cqp.simple_rows)
    assert sorted(rows) == cqp.general_rows.tolist()
    _, bu, bl = cqp.vectors(q, lo, hi)
    # The voltages within ±U_max (backed off) in volts, the slacks >= 0 and unbounded above.
    u_scale = lay.col_scale[lay.u_cols[0, 0]]
    n_u = cqp.n_u
    np.testing.assert_allclose(bu[:n_u] * u_scale, ctrl._data._u_max)
    np.testing.assert_allclose(bl[:n_u] * u_scale, -ctrl._data._u_max)
    assert np.all(bl[n_u : cqp.n_w] == 0.0)
    assert np.all(bu[n_u : cqp.n_w] == INFINITY)


def test_refresh_follows_the_load_torque():
    """A load torque changes only e_1..e_N and q (a refresh): the condensed optimum follows."""
    ctrl = _controller("soft")
    x0 = np.r_[10.0, 0.0, -10.0, 0.1, 0.0, -0.1]
    P, q, A, lo, hi = _problem(ctrl, x0, [0.5, 0.2, 0.5])
    cqp = CondensedQP(ctrl.layout, P)
    cqp.relinearize(ctrl.layout.a_data())
    cqp.vectors(q, lo, hi)
    ctrl._data.set_load(np.array([0.4, -0.2, 0.3]))
    v = np.tile([0.5, 0.2, 0.5], (N + 1, 1))
    q2 = ctrl._data.cost_vector(v, np.zeros_like(v), np.zeros(3)).copy()
    lo2, hi2 = (b.copy() for b in ctrl._data.bounds(x0, np.zeros(3)))
    assert not np.array_equal(lo2[6 : N * 6 + 6], lo[6 : N * 6 + 6])
    f, bu, bl = cqp.vectors(q2, lo2, hi2)
    w, _, flag, _ = daqp.solve(cqp.H, f, cqp.G, bu, bl)
    assert flag == 1
    np.testing.assert_allclose(cqp.primal(w, lo2), _solve_sparse(P, q2, A, lo2, hi2), atol=1e-6)


def test_the_optimal_active_set_as_a_warm_start_needs_no_change():
    """DAQP started from the optimum's own active set (``active_set`` of the sparse QP's duals)
    has nothing to add or remove: at most one iteration, against many from a cold start."""
    ctrl = _controller("soft")
    x0 = np.r_[20.0, -35.0, 10.0, 0.5, -0.8, 0.2]
    P, q, A, lo, hi = _problem(ctrl, x0, [0.9, 0.5, 2.5])
    cqp, _, y = _solve_condensed(ctrl, P, q, A, lo, hi)
    f, bu, bl = cqp.vectors(q, lo, hi)
    sense = cqp.active_set(y)
    assert np.count_nonzero(sense) > 10
    w_cold, _, _, cold = daqp.solve(cqp.H, f, cqp.G, bu, bl)
    w_warm, _, flag, warm = daqp.solve(cqp.H, f, cqp.G, bu, bl, sense)
    assert flag == 1
    assert warm["iterations"] <= 1 < cold["iterations"]
    np.testing.assert_allclose(w_warm, w_cold, rtol=0, atol=1e-9)


def test_pose_layout_is_refused():
    ctrl = LinearMPC(LMPCConfig(tuning=MPCTuning(horizon=4), track=TrackingMode.POSE))
    P = ctrl.layout.scale_p(ctrl._cost_matrix())
    with pytest.raises(ValueError, match="velocity tracking only"):
        CondensedQP(ctrl.layout, P)


def test_vectors_before_relinearize_raise():
    ctrl = _controller("soft")
    cqp = CondensedQP(ctrl.layout, ctrl.layout.scale_p(ctrl._cost_matrix()))
    with pytest.raises(RuntimeError, match="relinearize"):
        cqp.vectors(ctrl._data.q, ctrl._data.lo, ctrl._data.hi)
