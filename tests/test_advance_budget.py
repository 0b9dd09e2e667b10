"""The feedback/preparation split under its budget (issue 11's worst steps).

What must hold:
- RTI: the preparation's QP starts from ADMM penalty ``PREPARE_RHO``; ρ is a solver setting,
  so the QP's optimum does not depend on it: solved tightly from ρ = 0.03, 1.0 or the one left
  by the solve before, the prepared iterate is the same (a refactorisation with a ρ the KKT
  matrix does not hold would break this);
- RTI on ``aggressive`` (slow): the prepared QPs fit their 4× cap with room (they took up to
  390 of 400 iterations from the ρ OSQP had adapted) and the feedback QPs stay far below the
  per-QP cap, with the constraints held;
- LMPC: an advance the budget starved (the feedback before it took the whole period) is kept
  as a warm start only: the next step keeps its rows (no re-linearisation in the feedback)
  and reaches the optimum a plain controller reaches (same QP, another start), and the plan
  a fallback would take is still the last step's.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from advance_cases import AGGRESSIVE, DT, held_preview, noisy

from mecanum_mpc.closed_loop import run_closed_loop
from mecanum_mpc.controllers.base import SolverStatus
from mecanum_mpc.controllers.lmpc import LinearMPC, LMPCConfig, OSQPSettings
from mecanum_mpc.controllers.nmpc import NMPCConfig, NMPCSolver, NonlinearMPC
from mecanum_mpc.controllers.nmpc.config import RTISettings
from mecanum_mpc.controllers.nmpc.rti import PREPARE_RHO
from mecanum_mpc.controllers.tuning import OFFLINE_STEP_BUDGET_S, MPCTuning
from mecanum_mpc.metrics import compute_metrics
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.reference import EnvelopePolicy, generate_reference
from mecanum_mpc.scenario import load_scenario
from mecanum_mpc.signals import ReferencePreview
from mecanum_mpc.simulator import PlantConfig, Simulator

N = 10
OFFLINE = MPCTuning(horizon=N, sample_time_s=DT, step_budget_s=OFFLINE_STEP_BUDGET_S)


def _preview(k: int, v: tuple[float, float, float] = AGGRESSIVE) -> ReferencePreview:
    return held_preview(k, N, v)


# RTI ----------------------------------------------------------------------------------------
def test_prepared_qp_optimum_does_not_depend_on_rho():
    tight = RTISettings(eps_abs=1e-9, eps_rel=1e-9, qp_max_iter=50000, initial_iterations=2)
    ctrl = NonlinearMPC(NMPCConfig(solver=NMPCSolver.RTI, tuning=OFFLINE, rti=tight))
    rti = ctrl._chain.rti
    ctrl.prepare(_preview(0))
    first = ctrl.step(0.0, np.zeros(6), _preview(0))
    channels = ctrl.model.measured_channels(first.predicted_states[1])
    _, p, guess = ctrl._problem(channels, _preview(1))
    lam = ctrl._chain.lam_g
    solutions = []
    for rho in (PREPARE_RHO, 1.0, None):
        if rho is None:
            rti._solver.set_rho(0.2)  # what "the solve before left" is here
        res = rti.prepare(guess, p, lam, rho=rho)
        assert res.status is SolverStatus.SOLVED
        solutions.append(ctrl.ocp.inputs(res.w))
    for plan in solutions[1:]:
        np.testing.assert_allclose(plan, solutions[0], atol=1e-5)  # [V]
    with pytest.raises(ValueError, match="rho"):
        rti.prepare(guess, p, lam, rho=0.0)


@pytest.mark.slow
def test_rti_preparation_fits_its_cap_on_aggressive():
    params = PlatformParams()
    reference = generate_reference(load_scenario("aggressive"), DT, params, EnvelopePolicy.PASS)
    tuning = MPCTuning(horizon=25, sample_time_s=DT, step_budget_s=OFFLINE_STEP_BUDGET_S)
    config = NMPCConfig(params=params, solver=NMPCSolver.RTI, tuning=tuning)
    ctrl = NonlinearMPC(config)
    iterations: list[int] = []
    inner = ctrl.prepare_next

    def prepare_next(result, preview):
        out = inner(result, preview)
        iterations.append(-1 if out is None else out.iterations)
        return out

    ctrl.prepare_next = prepare_next
    log = run_closed_loop(Simulator(PlantConfig(params=params)), ctrl, reference, advance=True)
    cap = config.rti.qp_max_iter
    assert min(iterations) >= 0  # every step was prepared
    assert max(iterations) <= 2 * cap  # half the preparation's 4x cap (it reached 390 of 400)
    assert log.iterations[1:].max() <= cap // 2
    m = compute_metrics(log, params)
    assert m.peak_friction_effort <= 1.02
    assert m.peak_planned_voltage_ratio <= 1.0 + 1e-3


# LMPC ---------------------------------------------------------------------------------------
def _lmpc() -> LinearMPC:
    tight = OSQPSettings(eps_abs=1e-9, eps_rel=1e-9, max_iter=20000)
    # No gyroscopic term: the rows do not depend on the speeds, so both controllers' QPs at the
    # second step are the same QP and only the starts differ.
    return LinearMPC(LMPCConfig(tuning=OFFLINE, gyroscopic=False, solver=tight))


def test_lmpc_advance_starved_by_the_budget_is_kept_as_warm_start():
    plain, split = _lmpc(), _lmpc()
    rest = np.zeros(6)
    plain.step(0.0, rest, _preview(0))
    first = split.step(0.0, rest, _preview(0))
    # The feedback step took the whole budget: the advance gets the least time limit.
    late = dataclasses.replace(first, step_time_s=2.0 * OFFLINE_STEP_BUDGET_S)
    advance = split.prepare_next(late, _preview(1))
    assert advance is not None
    assert advance.status is not SolverStatus.SOLVED
    chain = split._chain
    # The plan a fallback takes is the last step's, its next input (age 0 + 1).
    assert chain._plan is first.predicted_inputs
    assert chain._plan_age == 0
    assert split.fallback_count == 0  # the advance is no step
    count = split.linearization_count
    m = noisy(first.predicted_states[1], 2)
    second_p, second_s = plain.step(DT, m, _preview(1)), split.step(DT, m, _preview(1))
    assert split.linearization_count == count
    assert second_s.status is second_p.status is SolverStatus.SOLVED
    np.testing.assert_allclose(second_s.voltages, second_p.voltages, atol=1e-4)


# IPOPT ---------------------------------------------------------------------------------------
def test_ipopt_deadline_stops_before_an_iteration_that_would_not_fit():
    """Armed with a deadline already past, IPOPT stops at its first iteration check (0
    iterations, TIME_LIMIT); armed with none, the solve is the one without the callback, bit
    for bit (the callback only reads the clock)."""
    from mecanum_mpc.controllers.nmpc.solvers import build_ipopt, solve_ipopt

    ctrl = NonlinearMPC(NMPCConfig(solver=NMPCSolver.IPOPT, tuning=OFFLINE))
    ocp, deadline = ctrl.ocp, ctrl._chain.ipopt_deadline
    assert deadline is not None
    plain = build_ipopt(ocp, ctrl.config, 60.0, None)
    x0 = np.array([30.0, -20.0, 10.0, 0.5, -0.5, 0.2])  # away from the plan at rest
    _, p, guess = ctrl._problem(x0, _preview(0))
    free = solve_ipopt(ctrl._ipopt, ocp, guess, p, None, None, deadline, float("inf"))
    reference = solve_ipopt(plain, ocp, guess, p, None, None)
    assert free.iterations == reference.iterations > 0
    np.testing.assert_array_equal(free.w, reference.w)
    past = solve_ipopt(ctrl._ipopt, ocp, guess, p, None, None, deadline, 0.0)
    assert past.status is SolverStatus.TIME_LIMIT
    assert past.iterations == 0
    assert deadline.stopped


def test_ipopt_deadline_estimate_decays_and_takes_the_longest_iteration():
    from mecanum_mpc.controllers.nmpc.solvers import ITERATION_DECAY, IterationDeadline

    d = IterationDeadline(2, 1, 1)
    d.longest_s = 1.0
    d.arm(float("inf"))
    assert d.longest_s == pytest.approx(ITERATION_DECAY)  # decays per call
    assert d.eval([]) == [0]  # the first call of a solve times no iteration
    assert d.longest_s == pytest.approx(ITERATION_DECAY)
    assert d.eval([]) == [0]
    assert d.longest_s == pytest.approx(ITERATION_DECAY**2)  # a short iteration: decayed
    d.arm(0.0)
    assert d.eval([]) == [1]  # any deadline in the past stops
    # Calls stopped before their first iteration time none, yet the estimate comes down.
    d.longest_s = 1.0
    for _ in range(100):
        d.arm(0.0)
    assert d.longest_s < 1e-3
