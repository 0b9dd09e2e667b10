"""IPOPT on its solver thread: a step returns within its budget whatever IPOPT does (issue 11).

What must hold:
- with the offline budget the step waits for its call: the closed loop's voltages are those of
  the same chain calling IPOPT synchronously, bit for bit;
- a stalled call (its iteration callback held for far longer than the budget) does not hold
  the step: it returns within the budget plus a small bound, with the checked fallback, the
  ``TIME_LIMIT`` status and the count; a step while the call still runs waits for it only
  within its own budget (counted as busy if it is still running then); once the thread is free
  the controller solves again, warm from the abandoned call's iterate shifted by the samples
  since it was made, in the very next step if the call returns within that step's budget;
- the model check and the brake run in the step's thread while IPOPT runs on the solver
  thread, with the results of running them alone;
- no solver thread outlives ``close``, the context manager, ``reset`` leaves none running,
  and a collected controller takes its thread with it.
"""

from __future__ import annotations

import gc
import threading
import time

import numpy as np
import pytest
from advance_cases import AGGRESSIVE, DT, held_preview

from mecanum_mpc.closed_loop import run_closed_loop
from mecanum_mpc.controllers.base import FallbackKind, SolverStatus
from mecanum_mpc.controllers.nmpc import NMPCConfig, NMPCSolver, NonlinearMPC, solvers
from mecanum_mpc.controllers.tuning import OFFLINE_STEP_BUDGET_S, MPCTuning
from mecanum_mpc.reference import SampledReference
from mecanum_mpc.simulator import PlantConfig, Simulator

N = 10
BUDGET_S = 0.02
"""The step budget [s]: a warm N = 10 solve takes 2–3 ms, so the steps after recovery solve."""
STALL_S = 0.3
"""How long the stalled call's iteration callback is held [s]: far beyond any step bound."""
SLACK_S = 0.025
"""What a step may take beyond its budget on a loaded 2-core machine [s] (preemption of the
step's thread; a step that waited for the stalled call would take ``STALL_S``)."""


def _ipopt(budget_s: float = BUDGET_S) -> NonlinearMPC:
    tuning = MPCTuning(horizon=N, sample_time_s=DT, step_budget_s=budget_s)
    return NonlinearMPC(NMPCConfig(solver=NMPCSolver.IPOPT, tuning=tuning))


def _at_rest() -> np.ndarray:
    return np.zeros(6)


def test_offline_budget_gives_the_synchronous_voltages_bit_for_bit():
    ref = SampledReference.step(AGGRESSIVE, DT, 0.1)
    threaded, synchronous = _ipopt(OFFLINE_STEP_BUDGET_S), _ipopt(OFFLINE_STEP_BUDGET_S)
    synchronous.close()
    synchronous._chain.thread = None  # the chain calls IPOPT itself, as before the thread
    logs = [
        run_closed_loop(Simulator(PlantConfig()), ctrl, ref) for ctrl in (threaded, synchronous)
    ]
    threaded.close()
    assert logs[0].iterations.sum() > 0
    np.testing.assert_array_equal(logs[0].applied_voltages, logs[1].applied_voltages)
    np.testing.assert_array_equal(logs[0].iterations, logs[1].iterations)
    assert threaded._chain.abandoned_steps == threaded._chain.busy_steps == 0


class _Stall:
    """Hold the first iteration callback after :meth:`arm` for ``seconds``, or until ``release``
    is set when one is given (the GIL released, as inside a long IPOPT iteration)."""

    def __init__(self, seconds: float = STALL_S, release: threading.Event | None = None) -> None:
        self.seconds = seconds
        self.release = release
        self.armed = threading.Event()
        self.done = threading.Event()

    def install(self, monkeypatch: pytest.MonkeyPatch) -> None:
        original = solvers.IterationDeadline.eval

        def eval_(deadline: solvers.IterationDeadline, arg: list) -> list[int]:
            if self.armed.is_set():
                self.armed.clear()
                if self.release is None:
                    time.sleep(self.seconds)
                else:
                    self.release.wait(self.seconds)
                self.done.set()
            return original(deadline, arg)

        monkeypatch.setattr(solvers.IterationDeadline, "eval", eval_)


@pytest.mark.filterwarnings("ignore::mecanum_mpc.controllers.budget.RealTimeWarning")
def test_a_stalled_call_does_not_hold_the_step_then_the_controller_recovers(monkeypatch):
    stall = _Stall()
    stall.install(monkeypatch)
    with _ipopt() as ctrl:
        chain, check = ctrl._chain, ctrl._fallback.check
        ctrl.prepare(held_preview(0, N))
        first = ctrl.step(0.0, _at_rest(), held_preview(0, N))
        assert first.fallback is FallbackKind.NONE  # the prepared solve, a plan to fall back on
        x1 = first.predicted_states[1]
        stall.armed.set()
        start = time.perf_counter()
        stalled = ctrl.step(DT, x1, held_preview(1, N))
        elapsed = time.perf_counter() - start
        assert elapsed < BUDGET_S + SLACK_S
        assert stalled.step_time_s < BUDGET_S + SLACK_S
        assert stalled.status is SolverStatus.TIME_LIMIT
        assert stalled.fallback in (FallbackKind.SHIFTED_PLAN, FallbackKind.SAFE_BRAKE)
        if stalled.fallback is FallbackKind.SHIFTED_PLAN:
            # The shifted plan was applied only because it passed the model check from x1.
            np.testing.assert_array_equal(stalled.planned_voltages, first.predicted_inputs[1])
            assert check(x1, stalled.planned_voltages, np.zeros(3))
        assert stalled.fallback_count == first.fallback_count + 1
        assert chain.abandoned_steps == 1
        assert chain.status_counts[SolverStatus.TIME_LIMIT] == 1
        assert chain.thread.busy  # the call is still held in its callback

        # The next step finds the call still running and waits only within its own budget.
        start = time.perf_counter()
        busy = ctrl.step(2 * DT, x1, held_preview(2, N))
        assert time.perf_counter() - start < BUDGET_S + SLACK_S
        assert busy.status is SolverStatus.TIME_LIMIT
        assert busy.iterations == 0
        assert busy.solve_time_s < BUDGET_S + SLACK_S  # the time it waited
        assert busy.fallback is not FallbackKind.NONE
        assert chain.busy_steps == 1
        assert busy.fallback_count == stalled.fallback_count + 1

        # Once the call has returned, the next step collects it and solves again.
        assert stall.done.wait(5.0)
        deadline = time.perf_counter() + 5.0
        while chain.thread.busy and time.perf_counter() < deadline:
            time.sleep(1e-3)
        recovered = [ctrl.step((3 + k) * DT, x1, held_preview(3 + k, N)) for k in range(5)]
        assert chain.busy_steps == 1
        assert any(r.iterations > 0 for r in recovered)


@pytest.mark.filterwarnings("ignore::mecanum_mpc.controllers.budget.RealTimeWarning")
def test_a_call_that_returns_within_the_next_budget_lets_that_step_solve(monkeypatch):
    """Stalled past the first budget: abandoned there, released a quarter into the next step's
    budget (called at once, as an unpaced closed loop does), which then solves with what is left.
    The release is timed from the next step's start, not from the stalled callback, so that the
    machine's load cannot move it out of that step's budget."""
    release = threading.Event()
    stall = _Stall(STALL_S, release)
    stall.install(monkeypatch)
    with _ipopt() as ctrl:
        chain = ctrl._chain
        ctrl.prepare(held_preview(0, N))
        first = ctrl.step(0.0, _at_rest(), held_preview(0, N))
        x1 = first.predicted_states[1]
        stall.armed.set()
        stalled = ctrl.step(DT, x1, held_preview(1, N))
        assert stalled.status is SolverStatus.TIME_LIMIT
        assert chain.abandoned_steps == 1
        timer = threading.Timer(0.25 * BUDGET_S, release.set)
        start = time.perf_counter()
        timer.start()
        after = ctrl.step(2 * DT, x1, held_preview(2, N))
        timer.join()
        assert time.perf_counter() - start < BUDGET_S + SLACK_S
        assert stall.done.is_set()
        assert chain.busy_steps == 0  # it waited for the call instead of falling back at once
        # It collected the call and made its own (finished, or abandoned in turn when the
        # machine left it too little of its budget).
        assert chain._late_age is None or chain.abandoned_steps == 2
        assert np.all(np.abs(after.voltages) <= ctrl.model.supply_voltage_v)


def test_an_exception_inside_the_call_is_a_failed_solve_not_a_crash():
    ctrl = _ipopt(OFFLINE_STEP_BUDGET_S)
    ctrl.prepare(held_preview(0, N))
    first = ctrl.step(0.0, _at_rest(), held_preview(0, N))

    def broken() -> None:
        raise RuntimeError("inside IPOPT")

    ctrl._chain.thread._eval = broken
    result = ctrl.step(DT, first.predicted_states[1], held_preview(1, N))
    assert result.status is SolverStatus.NUMERICAL_ERROR
    assert result.fallback in (FallbackKind.SHIFTED_PLAN, FallbackKind.SAFE_BRAKE)
    assert np.all(np.abs(result.voltages) <= ctrl.model.supply_voltage_v)
    assert ctrl._chain.thread.alive  # the thread goes on
    ctrl.close()


def test_an_abandoned_iterate_becomes_the_warm_start_shifted_by_its_age():
    """The collected call's iterate is shifted once per sample since the call (two here),
    as a stopped iterate is once in the synchronous chain; a failed one is not taken."""
    ctrl = _ipopt(OFFLINE_STEP_BUDGET_S)
    chain, ocp = ctrl._chain, ctrl.ocp
    ctrl.prepare(held_preview(0, N))
    ctrl.step(0.0, _at_rest(), held_preview(0, N))
    _, p, guess = ctrl._problem(_at_rest(), held_preview(1, N))
    late = chain._call(guess, p, chain.lam_w, chain.lam_g, float("inf"))
    assert chain._adopt_late(late, 2)
    expected = ocp.shift_primal(ocp.shift_primal(late.w))
    np.testing.assert_array_equal(chain.w_guess, expected)
    np.testing.assert_array_equal(
        chain.lam_g, ocp.shift_constraints_dual(ocp.shift_constraints_dual(late.lam_g))
    )
    kept = chain.w_guess
    failed = solvers._Solution(late.w, late.lam_w, late.lam_g, SolverStatus.INFEASIBLE, 3, 0.0)
    assert not chain._adopt_late(failed, 1)
    assert not chain._adopt_late(late, N)  # as old as the horizon: nothing left of it
    nan = solvers._Solution(late.w * np.nan, late.lam_w, late.lam_g, SolverStatus.SOLVED, 3, 0.0)
    assert not chain._adopt_late(nan, 1)
    assert chain.w_guess is kept
    ctrl.close()


def test_model_check_and_brake_run_beside_the_solver_thread(monkeypatch):
    """Stress: the fallback's CasADi evaluations in this thread while IPOPT runs on its own
    give the values they give alone, and IPOPT the solution it gives alone."""
    ctrl = _ipopt(OFFLINE_STEP_BUDGET_S)
    monkeypatch.setattr(ctrl._chain.ipopt_deadline, "abort", lambda: None)  # let it run
    chain, fallback = ctrl._chain, ctrl._fallback
    rng = np.random.default_rng(3)
    states = [rng.normal(0.0, [20, 20, 20, 0.5, 0.5, 0.5]) for _ in range(40)]
    inputs = [rng.uniform(-24.0, 24.0, 3) for _ in range(40)]
    w = np.zeros(3)
    alone = [
        (fallback.check(x, u, w), fallback.brake.plan(x, w))
        for x, u in zip(states, inputs, strict=True)
    ]
    x0 = np.array([30.0, -20.0, 10.0, 0.5, -0.5, 0.2])
    _, p, guess = ctrl._problem(x0, held_preview(0, N))
    reference = chain._call(guess, p, None, None, float("inf"))
    for _ in range(3):
        thread = chain.thread
        assert thread.solve(guess, p, None, None, wait_until=0.0) is None  # runs on
        beside = []
        while thread.busy or not beside:
            beside += [
                (fallback.check(x, u, w), fallback.brake.plan(x, w))
                for x, u in zip(states, inputs, strict=True)
            ]
        late = thread.collect()
        assert late is not None
        assert late.status is reference.status is SolverStatus.SOLVED
        np.testing.assert_array_equal(late.w, reference.w)
        for (ok, brake), (ok0, brake0) in zip(
            beside, alone * (len(beside) // len(alone)), strict=True
        ):
            assert ok == ok0
            np.testing.assert_array_equal(brake, brake0)
    ctrl.close()


def test_no_solver_thread_outlives_close_reset_or_the_controller():
    def threads() -> set[threading.Thread]:
        return {t for t in threading.enumerate() if t.name.startswith("NMPC-IPOPT")}

    before = threads()
    with _ipopt() as ctrl:
        thread = ctrl._chain.thread
        assert thread.alive
        x0 = np.array([30.0, -20.0, 10.0, 0.5, -0.5, 0.2])
        _, p, guess = ctrl._problem(x0, held_preview(0, N))
        assert thread.solve(guess, p, None, None, wait_until=0.0) is None  # abandoned
        ctrl.reset()  # waits for it, outside the clock, and forgets it
        assert not thread.busy
        assert thread.collect() is None
    assert not thread.alive
    ctrl.close()  # idempotent
    with pytest.raises(RuntimeError, match="closed"):
        ctrl.step(0.0, _at_rest(), held_preview(0, N))

    dropped = _ipopt()
    thread = dropped._chain.thread
    del dropped
    gc.collect()
    thread._thread.join(5.0)
    assert not thread.alive
    assert threads() <= before
