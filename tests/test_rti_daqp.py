"""The RTI with its QP condensed and solved by DAQP (``RTISettings(qp_solver=QPSolver.DAQP)``).

The truths used here:

- the condensing is an elimination, not an approximation: on a random LTV multiple-shooting QP
  the eliminated states satisfy every equality row, the general rows and the cost are the
  sparse QP's (identities checked at random points), and an x0 moved in the parameters gives
  the same vectors through the affine feedback map as through a new condensing;
- DAQP solves the condensed QP exactly: on QPs recorded from a closed loop with the friction
  bound active, the sparse QP solved by a second method (OSQP at eps 1e-10 with polishing)
  has the same voltages to 1e-7 V;
- the feedback phase of a prepared QP (only f and the bounds moved by δx0, solved from the
  kept working set) is the from-scratch solve at the measured x0 (a cold DAQP on a new
  condensing), to 1e-9 V;
- the closed loop's voltages equal the OSQP RTI's to OSQP's tolerance; a QP stopped by DAQP's
  iteration cap never puts an out-of-limit voltage on the wheels.
"""

from __future__ import annotations

import functools

import numpy as np
import osqp
import pytest
import scipy.sparse as sp

from mecanum_mpc.closed_loop import run_closed_loop
from mecanum_mpc.controllers.base import SolverStatus
from mecanum_mpc.controllers.daqp_workspace import DAQPSettings
from mecanum_mpc.controllers.discretization import Discretization
from mecanum_mpc.controllers.nmpc import NonlinearMPC
from mecanum_mpc.controllers.nmpc.config import NMPCConfig, NMPCSolver, RTISettings
from mecanum_mpc.controllers.nmpc.rti import RealTimeIteration
from mecanum_mpc.controllers.nmpc.rti_condensed import CondensedRealTimeIteration
from mecanum_mpc.controllers.nmpc.rti_condensing import RTICondensing
from mecanum_mpc.controllers.qp_solver import QPSolver
from mecanum_mpc.controllers.tuning import OFFLINE_STEP_BUDGET_S, MPCTuning
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.reference import EnvelopePolicy, generate_reference
from mecanum_mpc.scenario import load_scenario
from mecanum_mpc.simulator import PlantConfig, Simulator

PARAMS = PlatformParams()
DT = 0.01
TUNING = MPCTuning(horizon=25, sample_time_s=DT, step_budget_s=OFFLINE_STEP_BUDGET_S)


def rti_controller(qp: QPSolver = QPSolver.DAQP, **daqp_changes) -> NonlinearMPC:
    rti = RTISettings(qp_solver=qp, daqp=DAQPSettings(**daqp_changes))
    return NonlinearMPC(NMPCConfig(params=PARAMS, tuning=TUNING, solver=NMPCSolver.RTI, rti=rti))


@functools.cache
def reference(name: str):
    return generate_reference(load_scenario(name), DT, PARAMS, EnvelopePolicy.PASS)


def record_iterates(ctrl: NonlinearMPC) -> list[tuple[np.ndarray, np.ndarray]]:
    """Every (w̄, p) the controller's RTI is asked to iterate or prepare from, in order."""
    rti, calls = ctrl._chain.rti, []
    original = rti.iterate

    def spy(w_lin, p, lam_g_warm, **kwargs):
        calls.append((w_lin.copy(), p.copy()))
        return original(w_lin, p, lam_g_warm, **kwargs)

    rti.iterate = spy
    return calls


# The condensing alone, on a random LTV multiple-shooting QP ------------------------------------
def random_shooting_qp(seed: int, horizon: int = 4, nx: int = 3, nu: int = 2, ns: int = 1):
    """A random QP of the RTI's shape: stage-major w = (x_k, u_k, s_k)..., x_N; rows: the
    initial block, per stage continuity (A_k, B_k, −I) and two general rows, then the bounds."""
    rng = np.random.default_rng(seed)
    stage = nx + nu + ns
    n = horizon * stage + nx
    x_index = np.array([[k * stage + i for i in range(nx)] for k in range(horizon + 1)])
    u_cols = [k * stage + nx + np.arange(nu) for k in range(horizon)]
    s_cols = [k * stage + nx + nu + np.arange(ns) for k in range(horizon)]
    rows, lo, hi = [], [], []
    e = rng.standard_normal(nx)
    for i in range(nx):
        r = np.zeros(n)
        r[x_index[0, i]] = 1.0
        rows.append(r)
    lo += list(e)
    hi += list(e)
    for k in range(horizon):
        A, B = rng.standard_normal((nx, nx)) * 0.5, rng.standard_normal((nx, nu))
        gap = rng.standard_normal(nx) * 0.1
        for i in range(nx):
            r = np.zeros(n)
            r[x_index[k]] = A[i]
            r[u_cols[k]] = B[i]
            r[x_index[k + 1, i]] = -1.0
            rows.append(r)
        lo += list(gap)
        hi += list(gap)
        for _ in range(2):
            r = np.zeros(n)
            r[x_index[k + 1]] = rng.standard_normal(nx)
            r[u_cols[k]] = rng.standard_normal(nu)
            r[s_cols[k]] = -1.0
            rows.append(r)
            lo.append(-np.inf)
            hi.append(rng.uniform(0.5, 1.0))
    for c in np.concatenate(u_cols + s_cols):
        r = np.zeros(n)
        r[c] = 1.0
        rows.append(r)
    bounded = np.concatenate(u_cols + s_cols)
    lo += [-1.0 if c in np.concatenate(u_cols) else 0.0 for c in bounded]
    hi += [1.0 if c in np.concatenate(u_cols) else np.inf for c in bounded]
    A = sp.csc_matrix(np.array(rows))
    L = rng.standard_normal((n, n)) * 0.3
    P = L @ L.T + np.eye(n)
    for k in range(horizon + 1):  # no state cost across nodes: the RTI's has none either
        for j in range(horizon + 1):
            if j != k:
                P[np.ix_(x_index[k], x_index[j])] = 0.0
    lo_a = np.clip(np.array(lo), -1e30, 1e30)
    hi_a = np.clip(np.array(hi), -1e30, 1e30)
    return A, sp.csc_matrix(np.triu(P)), P, rng.standard_normal(n), lo_a, hi_a, x_index


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_condensing_is_an_exact_elimination(seed: int) -> None:
    A, P_upper, P, q, lo, hi, x_index = random_shooting_qp(seed)
    nx = x_index.shape[1]
    x0_rows = np.arange(nx)
    x0_map = -np.eye(nx)  # the OCP's g_init = x̄_0 − x0: residual rows move by −δx0
    cq = RTICondensing(A.indices, A.indptr, A.shape, P_upper, x_index, lo == hi, x0_rows, x0_map)
    cq.relinearize(A.data)
    f, upper, _ = (a.copy() for a in cq.vectors(q, lo, hi))
    rng = np.random.default_rng(100 + seed)
    eq = cq.equality_rows.ravel()
    zs, vs = [], []
    for _ in range(2):
        v = rng.standard_normal(cq.n_w)
        z = cq.primal(v)
        assert np.allclose(A[eq] @ z, lo[eq], atol=1e-12)  # every state satisfies its row
        assert np.array_equal(z[cq.v_cols], v)
        gen = cq.general_rows
        # G·v and the bounds are the general rows' A·z and bounds, moved by the same amount.
        assert np.allclose(A[gen] @ z - cq.G @ v, hi[gen] - upper[cq.n_w :], atol=1e-12)
        zs.append(z)
        vs.append(v)
    # The cost of z(v) is the condensed cost up to a constant.
    sparse_cost = [0.5 * z @ P @ z + q @ z for z in zs]
    condensed_cost = [0.5 * v @ cq.H @ v + f @ v for v in vs]
    assert sparse_cost[0] - condensed_cost[0] == pytest.approx(
        sparse_cost[1] - condensed_cost[1], abs=1e-10
    )
    # x0 moved in the residual (e_0 = l on the initial rows) against the affine feedback map.
    dx0 = rng.standard_normal(nx)
    lo2, hi2 = lo.copy(), hi.copy()
    lo2[x0_rows] -= x0_map @ dx0
    hi2[x0_rows] -= x0_map @ dx0
    cq.shift_x0(dx0)
    shifted = (cq.f.copy(), cq.upper.copy(), cq.lower.copy(), cq.primal(vs[0]))
    cq.vectors(q, lo2, hi2)
    fresh = (cq.f, cq.upper, cq.lower, cq.primal(vs[0]))
    for a, b in zip(shifted, fresh, strict=True):
        assert np.allclose(a, b, rtol=1e-12, atol=1e-12)


def test_condensing_refuses_a_qp_that_is_not_multiple_shooting() -> None:
    A, P_upper, _, _, lo, hi, x_index = random_shooting_qp(0)
    equal = lo == hi
    equal[-1] = True  # a bound row declared an equality: not an initial or continuity row
    with pytest.raises(ValueError, match="equality row"):
        RTICondensing(A.indices, A.indptr, A.shape, P_upper, x_index, equal)


# Configuration ----------------------------------------------------------------------------
def test_osqp_stays_the_default_and_bad_settings_are_refused() -> None:
    assert RTISettings().qp_solver is QPSolver.OSQP
    ctrl = NonlinearMPC(NMPCConfig(params=PARAMS, tuning=TUNING, solver=NMPCSolver.RTI))
    assert type(ctrl._chain.rti) is RealTimeIteration
    with pytest.raises(ValueError, match="qp_solver"):
        RTISettings(qp_solver="daqp")
    with pytest.raises(ValueError, match="daqp"):
        RTISettings(daqp={"iter_limit": 10})
    with pytest.raises(ValueError, match="shooting"):
        NMPCConfig(
            solver=NMPCSolver.RTI,
            discretization=Discretization.COLLOCATION,
            rti=RTISettings(qp_solver=QPSolver.DAQP),
        )


# Against a second method and from scratch ---------------------------------------------------
def sparse_reference(rti: CondensedRealTimeIteration, w_lin: np.ndarray, p: np.ndarray):
    """The sparse QP at (w̄, p), as the OSQP RTI builds it, solved by OSQP to 1e-10 + polish."""
    rti.exact_solve(w_lin, p)  # fills the QP-data buffers at (w̄, p)
    A = rti._A_template.copy()
    A.data = rti._a_nz.copy()
    solver = osqp.OSQP()
    solver.setup(
        P=rti._P,
        q=rti._grad.copy(),
        A=A,
        l=rti._l_qp.copy(),
        u=rti._u_qp.copy(),
        eps_abs=1e-10,
        eps_rel=1e-10,
        max_iter=200000,
        polishing=True,
        verbose=False,
    )
    out = solver.solve()
    assert out.info.status_val == 1
    return w_lin + out.x


def test_condensed_daqp_solution_equals_the_sparse_qp_solved_by_osqp() -> None:
    ctrl = rti_controller()
    calls = record_iterates(ctrl)
    plant = Simulator(PlantConfig(params=PARAMS))
    run_closed_loop(plant, ctrl, reference("aggressive"), duration_s=0.6)
    rti, ocp = ctrl._chain.rti, ctrl.ocp
    worst = 0.0
    active = 0
    for w_lin, p in calls[5::9]:
        exact = rti.exact_solve(w_lin, p)
        assert exact.status is SolverStatus.SOLVED
        active += int(np.any(exact.lam_g != 0.0))
        u_ref = ocp.inputs(sparse_reference(rti, w_lin, p))
        worst = max(worst, float(np.abs(ocp.inputs(exact.w) - u_ref).max()))
    assert active >= 3  # constrained QPs among them (the friction bound of aggressive)
    assert worst < 1e-7


def test_feedback_phase_equals_a_from_scratch_solve_at_the_measured_state() -> None:
    ctrl = rti_controller()
    calls = record_iterates(ctrl)
    run_closed_loop(
        Simulator(PlantConfig(params=PARAMS)),
        ctrl,
        reference("aggressive"),
        duration_s=0.5,
        advance=True,
    )
    rti, chain, ocp, nx = ctrl._chain.rti, ctrl._chain, ctrl.ocp, ctrl.ocp.n_full
    w_lin, p_pred = calls[-1]
    used = []
    original = rti._feedback

    def feedback(adv, w, p):
        used.append(True)
        return original(adv, w, p)

    rti._feedback = feedback
    rng = np.random.default_rng(3)
    moved = 0
    for _ in range(4):
        prepared = rti.prepare(w_lin, p_pred, chain.lam_g)
        assert prepared.status is SolverStatus.SOLVED
        p_meas = p_pred.copy()
        p_meas[:nx] += rng.standard_normal(nx) * (0.05 * np.abs(p_pred[:nx]) + 0.2)
        fed = rti.iterate(w_lin, p_meas, chain.lam_g)
        assert used.pop()
        scratch = rti.exact_solve(w_lin, p_meas)
        assert fed.status is scratch.status is SolverStatus.SOLVED
        moved += int(np.abs(ocp.inputs(fed.w) - ocp.inputs(prepared.w)).max() > 1e-3)
        assert np.abs(ocp.inputs(fed.w) - ocp.inputs(scratch.w)).max() < 1e-9
        assert np.abs(fed.w - scratch.w).max() < 1e-9
    assert moved == 4  # the measured x0 did change the solutions


# Closed loop -------------------------------------------------------------------------------
def test_closed_loop_equals_the_osqp_rti_to_its_tolerance() -> None:
    ref = reference("spin_translate")
    logs = {}
    for qp in (QPSolver.OSQP, QPSolver.DAQP):
        ctrl = rti_controller(qp)
        plant = Simulator(PlantConfig(params=PARAMS))
        logs[qp] = run_closed_loop(plant, ctrl, ref, duration_s=0.5)
    du = np.abs(logs[QPSolver.DAQP].applied_voltages - logs[QPSolver.OSQP].applied_voltages)
    assert du.max() < 1e-3  # OSQP's eps 1e-4 on voltages / U_max
    assert set(logs[QPSolver.DAQP].status) == {SolverStatus.SOLVED.value}


def test_a_capped_daqp_qp_is_checked_and_the_voltages_stay_in_limits() -> None:
    ctrl = rti_controller(iter_limit=1)
    log = run_closed_loop(
        Simulator(PlantConfig(params=PARAMS)), ctrl, reference("aggressive"), duration_s=0.6
    )
    assert np.all(np.abs(log.commanded_voltages) <= ctrl.model.supply_voltage_v)
    # DAQP's iteration cap (exit −4) reaches the chain as MAX_ITER: accepted only after the
    # model check (SOLVED_INACCURATE) or replaced by the fallback.
    statuses = set(log.status)
    assert statuses <= {"solved", "solved_inaccurate", "max_iter"}
    assert "solved_inaccurate" in statuses or "max_iter" in statuses
    capped = log.status == "max_iter"
    assert np.all(log.fallback[capped] != "none")


def test_non_finite_qp_data_are_a_numerical_error() -> None:
    ctrl = rti_controller()
    rti, ocp, n = ctrl._chain.rti, ctrl.ocp, TUNING.horizon
    zero = np.zeros(ocp.n_full)
    p = ocp.parameters(zero, np.zeros((n + 1, 3)), np.zeros((n, 3)), np.zeros(3), np.zeros(3))
    p[ocp.load_slice] = np.nan
    res = rti.iterate(ocp.initial_guess(zero, np.zeros(3)), p, None)
    assert res.status is SolverStatus.NUMERICAL_ERROR


@pytest.mark.slow
def test_mecanum4_condensed_daqp_equals_the_sparse_qp_and_runs_the_split() -> None:
    """n = 4 (200 condensed variables, 600 general rows): the same second-method check on
    recorded QPs; the split's closed loop equals the plain one (the feedback is exact). The
    OSQP RTI differs from both by ~0.02 V here (its eps 1e-4, in the lightly priced internal
    voltage direction), so it is not the reference."""
    from mecanum_mpc.platform_file import resolve_platform

    params = resolve_platform("mecanum4")
    ref = generate_reference(load_scenario("spin_translate"), DT, params, EnvelopePolicy.PASS)
    rti_settings = RTISettings(qp_solver=QPSolver.DAQP)
    config = NMPCConfig(params=params, tuning=TUNING, solver=NMPCSolver.RTI, rti=rti_settings)
    ctrl = NonlinearMPC(config)
    calls = record_iterates(ctrl)
    plain = run_closed_loop(Simulator(PlantConfig(params=params)), ctrl, ref, duration_s=0.4)
    split = run_closed_loop(
        Simulator(PlantConfig(params=params)), ctrl, ref, duration_s=0.4, advance=True
    )
    assert np.abs(split.applied_voltages - plain.applied_voltages).max() < 1e-9
    assert set(plain.fallback) == set(split.fallback) == {"none"}
    rti, ocp = ctrl._chain.rti, ctrl.ocp
    for w_lin, p in calls[7:40:8]:
        exact = rti.exact_solve(w_lin, p)
        du = np.abs(ocp.inputs(exact.w) - ocp.inputs(sparse_reference(rti, w_lin, p)))
        # The applied voltage to 1e-7 V; the plan's tail to 1e-6 V (the difference grows
        # along the horizon, equal on all wheels: the flat internal-voltage direction).
        assert du[0].max() < 1e-7
        assert du.max() < 1e-6


def test_reduced_model_split_equals_plain_and_osqp() -> None:
    """REDUCED_RK4 (3 node states, x0 in p still has the currents: Φ has x0's 6 columns)."""
    from mecanum_mpc.controllers.discretization import Discretization

    ref = reference("spin_translate")
    logs = {}
    for qp, advance in ((QPSolver.OSQP, False), (QPSolver.DAQP, False), (QPSolver.DAQP, True)):
        config = NMPCConfig(
            params=PARAMS,
            tuning=TUNING,
            solver=NMPCSolver.RTI,
            discretization=Discretization.REDUCED_RK4,
            rti=RTISettings(qp_solver=qp),
        )
        plant = Simulator(PlantConfig(params=PARAMS))
        logs[qp, advance] = run_closed_loop(
            plant, NonlinearMPC(config), ref, duration_s=0.3, advance=advance
        )
    plain = logs[QPSolver.DAQP, False].applied_voltages
    assert np.abs(logs[QPSolver.DAQP, True].applied_voltages - plain).max() < 1e-9
    assert np.abs(logs[QPSolver.OSQP, False].applied_voltages - plain).max() < 1e-3


def test_the_qp_solver_option_reaches_the_rti_and_names_its_runs():
    """``--qp-solver daqp`` (ControllerOptions.qp_solver) builds the RTI on the condensed QP,
    leaves IPOPT alone, and the summaries tell the DAQP RTI's rows from the OSQP RTI's."""
    from mecanum_mpc.benchmark import RunSpec, controller_label
    from mecanum_mpc.cli import build_parser
    from mecanum_mpc.controllers.registry import ControllerKind, ControllerOptions, make_controller

    args = build_parser().parse_args(["run", "--controller", "nmpc-rti", "--qp-solver", "daqp"])
    assert args.qp_solver is QPSolver.DAQP
    daqp = ControllerOptions(qp_solver=QPSolver.DAQP)
    rti = make_controller(ControllerKind.NMPC_RTI, PlatformParams(), daqp)
    assert rti.config.rti.qp_solver is QPSolver.DAQP
    assert isinstance(rti._rti, CondensedRealTimeIteration)
    ipopt = make_controller(ControllerKind.NMPC, PlatformParams(), daqp)
    assert ipopt.config.solver is NMPCSolver.IPOPT
    assert ipopt.config.rti.qp_solver is QPSolver.OSQP
    labels = [
        controller_label(RunSpec("paper_step", kind, options=options))
        for kind in (ControllerKind.NMPC_RTI, ControllerKind.NMPC)
        for options in (ControllerOptions(), daqp)
    ]
    assert labels == ["nmpc-rti", "nmpc-rti+daqp", "nmpc", "nmpc"]
