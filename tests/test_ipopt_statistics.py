"""What follows IPOPT's call on the solver thread is small and known (issue 11).

What must hold:
- the status and iterations the solver thread hands back are IPOPT's own (those of the call's
  ``stats()``, read independently after it) for a solved, an iteration-capped, a
  wall-time-capped, a stopped, an aborted and a failed call; a call the iteration callback
  stopped is reported without reading ``stats()`` at all;
- what the solver thread concludes from a returned iterate (the model check of its first
  input, the shifted warm start) equals the same computation made on the step's thread;
- the checked fallback of a step whose call is abandoned is computed while the call runs, not
  after the wait, and is the one the fallback chain gives for that state and plan;
- with iteration-capped solves (every iterate checked) the threaded controller's voltages are
  the synchronous chain's, bit for bit.
"""

from __future__ import annotations

import functools
import math
import threading
import time

import numpy as np
import pytest
from advance_cases import DT, held_preview

from mecanum_mpc.controllers.base import FallbackKind, SolverStatus
from mecanum_mpc.controllers.nmpc import NMPCConfig, NMPCSolver, NonlinearMPC, solvers
from mecanum_mpc.controllers.nmpc.config import IpoptSettings
from mecanum_mpc.controllers.tuning import OFFLINE_STEP_BUDGET_S, MPCTuning
from mecanum_mpc.reference import SampledReference

N = 10
X0 = np.array([30.0, -20.0, 10.0, 0.5, -0.5, 0.2])
"""A state far from the reference's: IPOPT needs some 20 iterations from the initial guess."""


def _ipopt(
    budget_s: float = OFFLINE_STEP_BUDGET_S, ipopt: IpoptSettings | None = None
) -> NonlinearMPC:
    tuning = MPCTuning(horizon=N, sample_time_s=DT, step_budget_s=budget_s)
    config = NMPCConfig(solver=NMPCSolver.IPOPT, tuning=tuning, ipopt=ipopt or IpoptSettings())
    return NonlinearMPC(config)


class _CountingStats:
    """Stands in for the solver's buffer and counts the ``stats()`` reads."""

    def __init__(self, buffer) -> None:
        self.buffer, self.reads = buffer, 0

    def stats(self) -> dict:
        self.reads += 1
        return self.buffer.stats()


def _call(ctrl: NonlinearMPC, guess, p, **kwargs):
    """One call on the thread, waited for; then IPOPT's own statistics of it."""
    thread = ctrl._chain.thread
    counter = _CountingStats(thread._buffer)
    thread._buffer = counter
    try:
        sol = thread.solve(guess, p, None, None, **kwargs)
        if sol is None:  # abandoned at once: collect it once it has returned
            assert thread.wait(time.perf_counter() + 30.0)
            sol = thread.collect()
        reads = counter.reads
        truth = counter.buffer.stats()
    finally:
        thread._buffer = counter.buffer
    return sol, reads, truth


@pytest.mark.filterwarnings("ignore::mecanum_mpc.controllers.budget.RealTimeWarning")
def test_status_and_iterations_are_ipopts_own_for_every_kind_of_end():
    seen = set()
    for ipopt in (IpoptSettings(), IpoptSettings(max_iter=3), IpoptSettings(max_wall_time_s=2e-3)):
        with _ipopt(ipopt=ipopt) as ctrl:
            _, p, guess = ctrl._problem(X0, held_preview(0, N))
            nan_p = p.copy()
            nan_p[0] = np.nan
            cases = {
                "plain": ({}, p),
                "stopped before its first iteration": ({"stop_before": -math.inf}, p),
                "stopped after a few": ({"stop_before": time.perf_counter() + 4e-3}, p),
                "aborted at once": ({"wait_until": 0.0}, p),
                "failed (NaN parameter)": ({}, nan_p),
            }
            for name, (kwargs, params) in cases.items():
                sol, reads, truth = _call(ctrl, guess, params, **kwargs)
                expected = solvers.ipopt_status(truth["return_status"])
                assert sol.status is expected, name
                assert sol.iterations == truth["iter_count"], name
                stopped = truth["return_status"] == "User_Requested_Stop"
                assert reads == (0 if stopped else 1), name  # no stats() for a stopped call
                seen.add(truth["return_status"])
    assert {
        "Solve_Succeeded",
        "Maximum_Iterations_Exceeded",
        "Maximum_WallTime_Exceeded",
        "User_Requested_Stop",
        "Invalid_Number_Detected",
    } <= seen


def test_what_the_solver_thread_concludes_equals_the_step_threads_computation():
    with _ipopt(ipopt=IpoptSettings(max_iter=2)) as ctrl:
        chain = ctrl._chain
        w = np.zeros(3)
        _, p, guess = ctrl._problem(X0, held_preview(0, N))
        for kwargs in ({}, {"stop_before": -math.inf}):  # capped by max_iter; stopped at once
            after = functools.partial(chain._digest, X0, w)
            sol = chain.thread.solve(guess, p, None, None, after=after, **kwargs)
            assert sol.status in (SolverStatus.MAX_ITER, SolverStatus.TIME_LIMIT)
            assert sol.checked is not None
            assert sol.warm is not None
            u0 = ctrl.ocp.inputs(sol.w)[0]
            assert sol.checked == ctrl._fallback.check(X0, u0, w)
            plain = solvers._Solution(
                sol.w, sol.lam_w, sol.lam_g, sol.status, sol.iterations, sol.solve_time_s
            )
            for mine, theirs in zip(sol.warm, chain._shifted_iterate(plain), strict=True):
                np.testing.assert_array_equal(mine, theirs)
            np.testing.assert_array_equal(sol.warm[0], ctrl.ocp.shift_primal(sol.w))


class _Hold:
    """Hold the first iteration callback after :meth:`arm` until released (the GIL free, as
    inside a long IPOPT iteration); record when the fallback chain chose."""

    def __init__(self) -> None:
        self.armed = threading.Event()
        self.release = threading.Event()
        self.held = threading.Event()

    def install(self, monkeypatch: pytest.MonkeyPatch) -> None:
        original = solvers.IterationDeadline.eval

        def eval_(deadline: solvers.IterationDeadline, arg: list) -> list[int]:
            if self.armed.is_set():
                self.armed.clear()
                self.held.set()
                self.release.wait(10.0)
            return original(deadline, arg)

        monkeypatch.setattr(solvers.IterationDeadline, "eval", eval_)


BUDGET_S = 0.02
SLACK_S = 0.025
"""What a step may take beyond its budget on a loaded 2-core machine [s]."""


@pytest.mark.filterwarnings("ignore::mecanum_mpc.controllers.budget.RealTimeWarning")
def test_an_abandoned_steps_fallback_is_computed_while_the_call_runs(monkeypatch):
    hold = _Hold()
    hold.install(monkeypatch)
    with _ipopt(BUDGET_S) as ctrl:
        chain, fallback = ctrl._chain, ctrl._fallback
        ctrl.prepare(held_preview(0, N))
        first = ctrl.step(0.0, np.zeros(6), held_preview(0, N))
        assert first.fallback is FallbackKind.NONE
        x1 = first.predicted_states[1]
        choices = []
        choose = fallback.choose

        def spy(x0, w, candidate):
            choices.append((hold.held.is_set(), chain.thread.busy))
            return choose(x0, w, candidate)

        monkeypatch.setattr(fallback, "choose", spy)
        hold.armed.set()
        start = time.perf_counter()
        stalled = ctrl.step(DT, x1, held_preview(1, N))
        elapsed = time.perf_counter() - start
        hold.release.set()
        assert stalled.status is SolverStatus.TIME_LIMIT
        assert chain.abandoned_steps == 1
        assert elapsed < BUDGET_S + SLACK_S
        # Chosen once, while the call ran (the thread busy), never after the wait.
        assert len(choices) == 1
        assert choices[0][1]
        # It is the chain's choice for that state and plan, computed again here.
        monkeypatch.setattr(fallback, "choose", choose)
        expected = choose(x1, np.zeros(3), first.predicted_inputs[1])
        assert stalled.fallback is expected.kind
        np.testing.assert_array_equal(stalled.planned_voltages, expected.planned)
        assert stalled.fallback_count == first.fallback_count + 1


@pytest.mark.filterwarnings("ignore::mecanum_mpc.controllers.budget.RealTimeWarning")
def test_checked_capped_solves_give_the_synchronous_voltages_bit_for_bit():
    """Every solve stopped after one iteration, so every iterate is model-checked; with the
    check's friction limit lowered some fail it, and the step takes the fallback prepared
    during the call (with its shifted warm start) or the brake."""
    ref = SampledReference.step((1.0, 0.2, 0.0), DT, 0.1)  # the raw step: friction active
    settings = IpoptSettings(max_iter=1)
    threaded, synchronous = _ipopt(ipopt=settings), _ipopt(ipopt=settings)
    synchronous.close()
    synchronous._chain.thread = None  # the chain calls IPOPT itself, concludes on this thread
    for ctrl in (threaded, synchronous):
        ctrl._fallback.check.limit = 0.6
    threaded._chain.thread_check.limit = 0.6
    kinds = set()
    # The measurements: the threaded controller's own one-step predictions, fed to both.
    x = np.zeros(6)
    for k in range(12):
        preview = ref.preview(k, N)
        ours, theirs = (ctrl.step(k * DT, x, preview) for ctrl in (threaded, synchronous))
        assert ours.status is theirs.status is SolverStatus.MAX_ITER
        assert ours.fallback is theirs.fallback
        assert ours.iterations == theirs.iterations
        np.testing.assert_array_equal(ours.voltages, theirs.voltages)
        kinds.add(ours.fallback)
        if ours.predicted_states is not None:
            x = ours.predicted_states[1]
    threaded.close()
    assert {FallbackKind.CAPPED_SOLVE, FallbackKind.SHIFTED_PLAN} <= kinds, kinds
