"""The linearised MPC with its QP condensed and solved by DAQP (``QPSolver.DAQP``).

The truths used here:

- the plant (the full simulator) judges the voltage and the friction bound between samples, with
  the tolerances of tests/test_lmpc_closed_loop.py (0.02 in effort: in-interval curvature,
  rolling slip; DAQP's own primal tolerance is 1e-6), and the twin without the friction rows
  shows that check failing;
- DAQP solves the QP exactly, OSQP to eps 1e-4/1e-3: on a reference within the envelope (no
  bound active) both give the same voltages to OSQP's tolerance (~1e-3 V);
- a solve stopped by the iteration cap or the time limit is never applied unchecked: the
  checked fallback chain (or, strict, an error) takes it;
- runs after ``reset`` are bit-for-bit the same (no state from the previous run).
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

from mecanum_mpc.closed_loop import run_closed_loop
from mecanum_mpc.controllers.base import FallbackKind, SolverStatus
from mecanum_mpc.controllers.lmpc import (
    DAQPSettings,
    DAQPWarmStart,
    LinearMPC,
    LMPCConfig,
    LMPCSolveError,
    QPSolver,
)
from mecanum_mpc.controllers.tuning import (
    OFFLINE_STEP_BUDGET_S,
    ConstraintMode,
    ConstraintSettings,
    MPCTuning,
    TrackingMode,
)
from mecanum_mpc.metrics import VOLTAGE_RATIO_TOLERANCE, compute_metrics
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.reference import EnvelopePolicy, generate_reference
from mecanum_mpc.scenario import load_scenario
from mecanum_mpc.signals import ReferencePreview
from mecanum_mpc.simulator import DEFAULT_SLIP_VELOCITY_SCALE_M_S, PlantConfig, Simulator

PARAMS = PlatformParams()
DT = 0.01
EFFORT_TOL = 0.02
NO_SLIP_M_S = 10 * DEFAULT_SLIP_VELOCITY_SCALE_M_S
# The aggressive reference's first seconds: its friction bound is active from ~0.3 s on.
AGGRESSIVE_S = 2.0


def daqp_lmpc(
    horizon: int = 25,
    constraints: ConstraintSettings | None = None,
    solver: QPSolver = QPSolver.DAQP,
    **daqp_changes,
) -> LinearMPC:
    tuning = MPCTuning(
        horizon=horizon,
        sample_time_s=DT,
        constraints=constraints or ConstraintSettings(),
        step_budget_s=OFFLINE_STEP_BUDGET_S,
    )
    config = LMPCConfig(
        params=PARAMS, tuning=tuning, qp_solver=solver, daqp=DAQPSettings(**daqp_changes)
    )
    return LinearMPC(config)


@functools.cache
def reference(name: str):
    return generate_reference(load_scenario(name), DT, PARAMS, EnvelopePolicy.PASS)


def constant_preview(velocity, horizon: int) -> ReferencePreview:
    t = DT * np.arange(horizon + 1)
    v = np.tile(np.asarray(velocity, dtype=float), (horizon + 1, 1))
    return ReferencePreview(t, v, np.zeros_like(v))


def _aggressive(ctrl: LinearMPC):
    plant = Simulator(PlantConfig(params=PARAMS))
    return run_closed_loop(plant, ctrl, reference("aggressive"), duration_s=AGGRESSIVE_S)


@pytest.mark.parametrize("mode", [DAQPWarmStart.KEPT, DAQPWarmStart.SHIFTED])
def test_daqp_closed_loop_holds_the_voltage_and_friction_bounds(mode):
    log = _aggressive(daqp_lmpc(warm_start_mode=mode))
    m = compute_metrics(log, PARAMS)
    assert m.steps_planned_voltage_above_1 == 0
    assert m.peak_planned_voltage_ratio <= VOLTAGE_RATIO_TOLERANCE
    assert m.steps_clipped == 0
    demanded = np.max(np.abs(log.demanded_friction_effort_peak))
    assert demanded <= 1.0 + EFFORT_TOL
    assert demanded >= 0.9  # the bound is active: it uses the traction there is
    assert np.max(np.abs(log.slip_velocity_peak)) <= NO_SLIP_M_S
    assert np.all(log.fallback == "none")
    assert np.all(log.status == "solved")


def test_without_the_friction_rows_the_daqp_closed_loop_exceeds_the_bound():
    """Twin of the test above: the friction rows unbounded, the same DAQP controller demands
    more traction than the floor gives and the wheels slip."""
    log = _aggressive(daqp_lmpc(constraints=ConstraintSettings(friction_limit=False)))
    m = compute_metrics(log, PARAMS)
    assert m.peak_friction_effort > 1.5
    assert m.steps_friction_effort_above_1 > 10
    assert m.peak_slip_m_s > NO_SLIP_M_S


def test_daqp_voltages_equal_osqps_where_no_bound_is_active():
    """paper_step lies within the envelope: both solvers solve the same QP, DAQP exactly and
    OSQP to its tolerance, so the voltages agree to that tolerance."""
    logs = {}
    for solver in (QPSolver.OSQP, QPSolver.DAQP):
        plant = Simulator(PlantConfig(params=PARAMS))
        ctrl = daqp_lmpc(solver=solver)
        logs[solver] = run_closed_loop(plant, ctrl, reference("paper_step"), duration_s=1.5)
    du = np.abs(logs[QPSolver.OSQP].commanded_voltages - logs[QPSolver.DAQP].commanded_voltages)
    assert du.max() < 0.01  # [V], OSQP's eps 1e-4/1e-3 on voltages ~10 V
    assert np.all(logs[QPSolver.DAQP].status == "solved")


def test_reset_makes_runs_identical():
    """The second run starts cold, as the first; the only trace of the first is the model
    DAQP holds at step 0 (the first run's last linearisation, replaced at step 0 by the one
    at rest, which in the first run was skipped as equal up to rounding to the exact ZOH at
    rest the controller was built with: ``eqp_start.same_values``), ~1e-13 V."""
    ctrl = daqp_lmpc(horizon=10)
    runs = [
        run_closed_loop(
            Simulator(PlantConfig(params=PARAMS)), ctrl, reference("aggressive"), duration_s=0.6
        )
        for _ in range(2)
    ]
    np.testing.assert_allclose(
        runs[0].commanded_voltages, runs[1].commanded_voltages, rtol=0, atol=1e-9
    )
    np.testing.assert_array_equal(runs[0].iterations, runs[1].iterations)


def _active_step(ctrl: LinearMPC):
    """A step from rest towards a fast spin: the friction bound is active in the plan."""
    return ctrl.step(0.0, np.zeros(6), constant_preview((1.5, 0.5, 6.0), ctrl.horizon))


def test_iteration_cap_takes_the_checked_fallback():
    ctrl = daqp_lmpc(horizon=10, iter_limit=1)
    r = _active_step(ctrl)
    assert r.status is SolverStatus.MAX_ITER
    assert r.iterations == 1
    assert r.fallback is not FallbackKind.NONE
    assert r.fallback_count == 1
    assert np.all(np.abs(r.voltages) <= ctrl.model.supply_voltage_v)
    # The same step uncapped is solved: the cap, not the problem, stopped it.
    assert _active_step(daqp_lmpc(horizon=10)).status is SolverStatus.SOLVED


def test_a_strict_controller_raises_on_a_capped_solve():
    tuning = MPCTuning(horizon=10, step_budget_s=OFFLINE_STEP_BUDGET_S)
    config = LMPCConfig(
        tuning=tuning, qp_solver=QPSolver.DAQP, daqp=DAQPSettings(iter_limit=1), strict=True
    )
    with pytest.raises(LMPCSolveError, match="DAQP returned max_iter"):
        _active_step(LinearMPC(config))


def test_time_limit_takes_the_checked_fallback():
    """DAQP checks its clock every few iterations; the cold active step takes dozens."""
    ctrl = daqp_lmpc(horizon=25)
    ctrl.update_solver_budget(time_limit_s=1e-9)
    r = _active_step(ctrl)
    assert r.status is SolverStatus.TIME_LIMIT
    assert r.fallback is not FallbackKind.NONE
    assert np.all(np.abs(r.voltages) <= ctrl.model.supply_voltage_v)


def test_solver_budget_changes_daqp_has_and_refuses_the_others():
    ctrl = daqp_lmpc(horizon=10)
    ctrl.update_solver_budget(max_iter=1)
    assert _active_step(ctrl).status is SolverStatus.MAX_ITER
    with pytest.raises(ValueError, match="no setting eps_abs"):
        ctrl.update_solver_budget(eps_abs=1e-3)


def test_prepared_step_zero_reuses_the_prepared_solve():
    ctrl = daqp_lmpc(horizon=10)
    preview = constant_preview((0.6, 0.2, 1.0), 10)
    plain = ctrl.step(0.0, np.zeros(6), preview)
    ctrl.reset()
    prepared = ctrl.prepare(preview)
    assert prepared.status is SolverStatus.SOLVED
    r = ctrl.step(0.0, np.zeros(6), preview)
    assert r.iterations == 0  # the prepared solve, reused
    np.testing.assert_array_equal(r.voltages, plain.voltages)


def test_prepare_next_closed_loop_holds_the_bounds():
    plant = Simulator(PlantConfig(params=PARAMS))
    log = run_closed_loop(
        plant, daqp_lmpc(), reference("aggressive"), duration_s=AGGRESSIVE_S, advance=True
    )
    assert np.max(np.abs(log.demanded_friction_effort_peak)) <= 1.0 + EFFORT_TOL
    assert compute_metrics(log, PARAMS).steps_planned_voltage_above_1 == 0
    assert np.all(log.fallback == "none")


def test_configuration_errors_name_the_field():
    with pytest.raises(ValueError, match="velocity tracking only"):
        LMPCConfig(qp_solver=QPSolver.DAQP, track=TrackingMode.POSE)
    with pytest.raises(ValueError, match="qp_solver must be a QPSolver"):
        LMPCConfig(qp_solver="daqp")
    with pytest.raises(ValueError, match="iter_limit"):
        DAQPSettings(iter_limit=0)
    with pytest.raises(ValueError, match="warm_start_mode"):
        DAQPSettings(warm_start_mode="kept")
    with pytest.raises(ValueError, match="time_limit_s"):
        DAQPSettings(time_limit_s=0.0)


def test_the_command_line_builds_the_daqp_lmpc():
    from mecanum_mpc.cli import build_parser
    from mecanum_mpc.commands.run import controller_options
    from mecanum_mpc.controllers.registry import make_controller

    args = build_parser().parse_args(["run", "--qp-solver", "daqp", "--horizon", "5"])
    ctrl = make_controller("lmpc", PARAMS, controller_options(args))
    assert ctrl.config.qp_solver is QPSolver.DAQP
    default = build_parser().parse_args(["run", "--horizon", "5"])
    assert controller_options(default).qp_solver is QPSolver.OSQP
    with pytest.raises(SystemExit):
        build_parser().parse_args(["run", "--qp-solver", "qpoases"])


@pytest.mark.slow  # two mecanum4 controllers built (~2 s); its QPs: test_lmpc_condensed.py
def test_daqp_on_four_mecanum_wheels_with_load_transfer_matches_osqp():
    """mecanum4 (n = 4, state (ν, i) of 7, load transfer: two friction rows per wheel and end):
    the same voltages as the OSQP controller to OSQP's tolerance on a reference that fits."""
    from mecanum_mpc.platform_file import resolve_platform

    platform = resolve_platform("mecanum4")
    ref = generate_reference(load_scenario("paper_step"), DT, platform, EnvelopePolicy.PASS)
    logs = []
    for solver in (QPSolver.OSQP, QPSolver.DAQP):
        tuning = MPCTuning(horizon=15, sample_time_s=DT, step_budget_s=OFFLINE_STEP_BUDGET_S)
        ctrl = LinearMPC(LMPCConfig(params=platform, tuning=tuning, qp_solver=solver))
        plant = Simulator(PlantConfig(params=platform))
        logs.append(run_closed_loop(plant, ctrl, ref, duration_s=0.6))
    du = np.abs(logs[0].commanded_voltages - logs[1].commanded_voltages)
    assert du.max() < 0.01  # [V]: OSQP's eps_rel 1e-3 of voltages ~10 V
    assert np.all(logs[1].status == "solved")


def test_every_daqp_step_is_the_sparse_qps_optimum():
    """A second method on every step of a closed loop with the friction bound active: the
    sparse QP the OSQP path would get (the same q̃, l̃, ũ, Ã), solved by OSQP to eps 1e-9 with
    polishing, has the first input DAQP applied."""
    import osqp

    ctrl = daqp_lmpc()
    ws, lay = ctrl._solver, ctrl.layout
    exact = osqp.OSQP()
    exact.setup(
        lay.scale_p(ctrl._cost_matrix()), ctrl._data.q, lay.a_matrix(), ctrl._data.lo,
        ctrl._data.hi, eps_abs=1e-9, eps_rel=1e-9, polishing=True, max_iter=100000,
        verbose=False,
    )  # fmt: skip
    update, solve = ws.update, ws.solve
    errors, active = [], []
    u0 = lay.u_cols[0]

    def recording_update(q, lo, hi, ax):
        exact.update(q=q, l=lo, u=hi, Ax=lay.a_data())
        update(q, lo, hi, ax)

    def checked_solve():
        out = solve()
        ref = exact.solve(raise_error=False)
        assert ref.info.status_val == osqp.SolverStatus.OSQP_SOLVED
        errors.append(np.abs((out.x[u0] - ref.x[u0]) * lay.col_scale[u0]).max())
        active.append(np.abs(ref.y[lay.rows_friction.ravel()]).max() > 1e-6)
        return out

    ws.update, ws.solve = recording_update, checked_solve
    plant = Simulator(PlantConfig(params=PARAMS))
    run_closed_loop(plant, ctrl, reference("aggressive"), duration_s=1.0)
    assert sum(active) > 10  # steps with a friction row active at the optimum
    assert max(errors) < 1e-7  # [V]


@pytest.mark.parametrize(
    "constraints",
    [
        ConstraintSettings(friction_mode=ConstraintMode.HARD),
        ConstraintSettings(voltage_rate_limit_v_per_s=500.0, current_limit_a=2.5),
    ],
    ids=["hard", "rate_current"],
)
def test_hard_rows_and_the_rate_and_current_limits_on_daqp(constraints):
    """The hard friction rows (one two-sided row per wheel and end) and the rate and current
    rows as general rows of the condensed QP: the bounds hold on the plant."""
    log = _aggressive(daqp_lmpc(constraints=constraints))
    assert np.all(log.status == "solved")
    assert np.max(np.abs(log.demanded_friction_effort_peak)) <= 1.0 + EFFORT_TOL
    if constraints.voltage_rate_limit_v_per_s is not None:
        step = constraints.voltage_rate_limit_v_per_s * DT
        assert np.max(np.abs(np.diff(log.commanded_voltages, axis=0))) <= step * (1 + 1e-6)
        # The current bound binds on this reference; the plant's current within it up to the
        # lag behind the quasi-steady value (0.02 A, as tests/test_lmpc.py allows).
        peak = np.max(np.abs(log.measured_currents))
        assert constraints.current_limit_a - 0.1 <= peak <= constraints.current_limit_a + 0.02


def test_the_workspace_module_imports_first():
    """daqp_workspace is imported by the LMPC package's config: importing it first must not
    run into the package's own import of it."""
    import subprocess
    import sys

    code = "import mecanum_mpc.controllers.daqp_workspace"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_a_sweep_grid_carries_the_qp_solver_to_its_lmpc_runs():
    from mecanum_mpc.cli import build_parser
    from mecanum_mpc.controllers.registry import ControllerKind
    from mecanum_mpc.sweep import SweepGrid, controller_label

    assert build_parser().parse_args(["sweep", "--qp-solver", "daqp"]).qp_solver is QPSolver.DAQP
    kinds = (ControllerKind.PI, ControllerKind.LMPC)
    cases = SweepGrid(controllers=kinds, qp_solver=QPSolver.DAQP).cases()
    assert {case.options.qp_solver for case in cases} == {QPSolver.DAQP}
    assert sorted(controller_label(case) for case in cases) == ["lmpc+daqp", "pi"]


def test_the_benchmark_tables_name_the_qp_solver_of_the_lmpc():
    """A table with the OSQP and the DAQP LMPC side by side must tell their rows apart."""
    from mecanum_mpc.benchmark import RunSpec, csv_table, markdown_table, run_one
    from mecanum_mpc.controllers.registry import ControllerKind, ControllerOptions

    specs = [
        RunSpec(
            "paper_step",
            ControllerKind.LMPC,
            options=ControllerOptions(qp_solver=solver),
            duration_s=0.05,
        )
        for solver in (QPSolver.OSQP, QPSolver.DAQP)
    ]
    outcomes = [run_one(spec) for spec in specs]
    md_rows = [line.split("|")[2].strip() for line in markdown_table(outcomes).splitlines()[-2:]]
    csv_rows = [line.split(",") for line in csv_table(outcomes).splitlines()]
    column = csv_rows[0].index("controller")
    assert md_rows == ["lmpc", "lmpc+daqp"]
    assert [row[column] for row in csv_rows[1:]] == ["lmpc", "lmpc+daqp"]
