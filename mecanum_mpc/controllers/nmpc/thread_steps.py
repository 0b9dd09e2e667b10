"""IPOPT's steps on the controller's solver thread: the waits, the abandoned call, the fallback
prepared during the call, and what the solver thread concludes after it (issue 11).

IPOPT runs on the controller's solver thread
(:class:`~mecanum_mpc.controllers.nmpc.solver_thread.IpoptThread`) and the step waits for it at
most until the budget less :data:`IPOPT_AFTER_WAIT_S`. While the call runs the step prepares its
checked fallback (it does not depend on IPOPT's answer), and the call's status and iterations
are read on the solver thread, so that what follows the wait is small and known. A call not back
by then is *abandoned*: told to stop at its next iteration check, and the step selects the
prepared fallback (status ``TIME_LIMIT``, the time waited as its solve time, counted in
``fallback_count`` and :attr:`NMPCSolveChain.abandoned_steps`). A step that finds the abandoned
call still running waits for it only within its own budget (until the iteration deadline, budget
less half the reserve), so no overrun moves into it: if the call has not returned by then,
checked fallback, ``TIME_LIMIT`` with 0 iterations and the time waited as its solve time,
counted in :attr:`NMPCSolveChain.busy_steps`; if it has, the step solves with what its budget
has left. The step that finds the thread free collects the abandoned result and uses it for one
thing only, the warm start, and only if it is finite and not a failure (solved, acceptable, or
stopped by a cap) and less than N samples old: shifted by the samples since its call, as a
stopped iterate is in the synchronous chain, so that a solve that cannot finish within one
budget (a cold start after braking) still progresses from step to step. Its inputs are never
applied: they were planned from a measured state samples old, and that step has already been
answered. Otherwise the step solves warm from the last accepted solution (shifted with the plan)
or cold after a brake. With the offline budget a step waits for its call: the voltages are those
of a synchronous call.

The work after the wait is small and known: the step's checked fallback (the shifted plan's
next input if it passes the model check from the measured state, else the brake, and the warm
start shifted with it) is prepared on the step's thread *during* the call (CasADi releases the
GIL inside it; it depends on nothing IPOPT returns), and the solver thread, before it hands the
result back, reads the call's status and iterations (the iteration callback's own, for a call
it stopped; ``stats()`` only for the others), checks a returned capped iterate's first input
(with a model check of its own, :attr:`NMPCSolveChain.thread_check`) and shifts it as the next
warm start. An abandoned step only selects its prepared fallback; a step whose call returned
selects what the solver thread concluded. The wait ends :data:`IPOPT_AFTER_WAIT_S` before the
budget, derived from the measured distribution of that remaining work and of the wake-up.

:class:`ThreadedIpoptSteps` is a part of
:class:`~mecanum_mpc.controllers.nmpc.solve_chain.NMPCSolveChain` (its base class): it uses the
chain's state (warm start, plan, budget, fallback) and helpers (``_candidate``, ``_usable``,
``_shifted_iterate``, ``_shifted_warm_start``).
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from mecanum_mpc.controllers.base import FallbackKind, SolverStatus
from mecanum_mpc.controllers.fallback import FallbackChoice
from mecanum_mpc.controllers.nmpc.solvers import _Solution

FloatArray = NDArray[np.float64]

__all__ = ["IPOPT_AFTER_WAIT_S", "ThreadedIpoptSteps"]

# Statuses whose iterate is used only after the model check: low accuracy, or stopped by a cap.
_CHECKED = (SolverStatus.SOLVED_INACCURATE, SolverStatus.MAX_ITER, SolverStatus.TIME_LIMIT)
_CAPPED = (SolverStatus.MAX_ITER, SolverStatus.TIME_LIMIT)
# Share of IPOPT's reserve (30 % of the budget) kept after its last iteration for the return and
# the rest of the step: the last check to the return took 0.6 ms median under load 5 (≈ 0.25 of
# the 2.4 ms reserve), the model check and the result record ≈ 0.1 ms.
_IPOPT_RETURN_SHARE = 0.5
# How long the step waits for its call's first iteration callback before it prepares its
# fallback anyway [s] (from the call to IPOPT's first iteration check: median 1.8 ms, p99
# 6.7 ms under load 5), and the room kept for that preparation before the wait ends (the
# fallback took 0.05–0.3 ms, CPU p99 ≈ 0.3 ms under load).
_FIRST_ITERATE_WAIT_S = 3e-3
_FALLBACK_ROOM_S = 1e-3
IPOPT_AFTER_WAIT_S = 6e-4
"""What an IPOPT step keeps after its wait for the solver thread ends [s] (at most half the
reserve): the wake-up of the step's thread and the work after it. That work is bounded: the
checked fallback was prepared during the call and is only selected; the status, iterations,
model check and warm-start shift of a returned call were made on the solver thread; what is
left is the selection, the result record and the supervisor's and budget's bookkeeping.
Derived from their measured distributions (BENCHMARKS.md, issue 11; ``bench_nmpc.py --paced``
prints them per IPOPT run as "after the wait"), paced closed loops on 7 scenarios, 4699 steps
per run, load average 6–7 on 2 cores: the work after the wait 0.10–0.12 ms CPU median, p99.9
0.18–0.67 ms per scenario (main's tree: 0.37–0.45 ms median, p99.9 0.57–1.34 ms, max 4.8 ms);
the wake-up after a wait that timed out 0.12–0.4 ms median (its tail there, several ms, is the
run-queue wait of a preempted thread, which no margin bounds). 0.6 ms = that p99.9 plus the
wake-up's median, rounded up; the wait used to end at 0.4 of the reserve (0.96 ms)."""
# An abandoned call's statuses whose iterate may be the warm start (not a failed solve).
_WARM_USABLE = (SolverStatus.SOLVED, *_CHECKED)


@dataclass(frozen=True)
class _ReadyFallback:
    """A step's checked fallback prepared during its IPOPT call, and what it was made from."""

    x0: FloatArray
    w: FloatArray
    plan: FloatArray | None
    plan_age: int
    guess: tuple[FloatArray | None, FloatArray | None, FloatArray | None]
    choice: FallbackChoice
    shifted: tuple[FloatArray | None, FloatArray | None, FloatArray | None] | None
    """The stored warm start moved one stage on, as after the shifted plan (else None)."""

    def made_for(self, x0: FloatArray, w: FloatArray, chain: ThreadedIpoptSteps) -> bool:
        """Whether it was made from these very arrays (the step's own), plan position and
        warm start."""
        guess = (chain.w_guess, chain.lam_w, chain.lam_g)
        return (
            self.x0 is x0
            and self.w is w
            and self.plan is chain.plan
            and self.plan_age == chain.plan_age
            and all(a is b for a, b in zip(self.guess, guess, strict=True))
        )


class ThreadedIpoptSteps:
    """The solver-thread half of the NMPC's solve chain (module docstring)."""

    def _solve_on_thread(
        self,
        guess: FloatArray,
        p: FloatArray,
        start: float,
        at: tuple[FloatArray, FloatArray] | None,
    ) -> _Solution:
        """The step's IPOPT call on the solver thread, waited for until the budget less
        :meth:`after_wait_s`; meanwhile the checked fallback from ``at`` is prepared. None
        if an abandoned call still runs at the iteration deadline."""
        thread, budget = self.thread, self.budget
        end = start + budget.budget_s
        stop_before = end - _IPOPT_RETURN_SHARE * budget.reserve_s
        wait_until = end - self.after_wait_s()
        began = time.perf_counter()
        if self._late_age is not None:
            self._late_age += 1
            # The abandoned call is waited for within this step's own budget only, and this
            # step's solve gets what is left: no overrun moves into it.
            if not thread.wait(stop_before):
                self.busy_steps += 1
                return self._no_solution(time.perf_counter() - began)
            late = thread.collect()
            if late is not None and self._adopt_late(late, self._late_age):
                guess = self.w_guess
            self._late_age = None
        after = None
        if at is not None and self.thread_check is not None:
            # The thread's own check (its CasADi buffers are not shared with this thread's),
            # against the traction this step assumes.
            self.thread_check.traction_scale = self.fallback.check.traction_scale
            after = functools.partial(self._digest, *at)
        thread.submit(
            guess,
            p,
            self.lam_w,
            self.lam_g,
            stop_before=stop_before,
            after=after,
            start_by=wait_until - _FALLBACK_ROOM_S,  # room left to prepare the fallback
        )
        try:
            # CasADi releases the GIL inside the call: this runs beside it, so that a step
            # whose call is abandoned only has to select its fallback after the wait.
            if at is not None:
                limit = time.perf_counter() + _FIRST_ITERATE_WAIT_S
                thread.wait_first_iterate(min(limit, wait_until - _FALLBACK_ROOM_S))
                self._ready = self._prepare_fallback(*at)
        finally:
            sol = thread.result(wait_until)
        if sol is None:
            self._late_age = 0
            self.abandoned_steps += 1
            return self._no_solution(time.perf_counter() - began)
        return sol

    def after_wait_s(self) -> float:
        """What the step keeps after its wait for the solver thread ends [s]:
        :data:`IPOPT_AFTER_WAIT_S`, at most :data:`_IPOPT_RETURN_SHARE` of the reserve (so
        that the wait never ends before the iteration callback's deadline)."""
        return min(IPOPT_AFTER_WAIT_S, _IPOPT_RETURN_SHARE * self.budget.reserve_s)

    def _prepare_fallback(self, x0: FloatArray, w: FloatArray) -> _ReadyFallback:
        """The checked fallback of this step (the next input of the stored plan if it passes
        the model check from ``x0``, else the brake) and, for the shifted plan, the warm start
        moved on with it: computed before it is known to be needed, from nothing IPOPT
        returns."""
        choice = self.fallback.choose(x0, w, self._candidate())
        guess = (self.w_guess, self.lam_w, self.lam_g)
        shifted = None
        if choice.kind is FallbackKind.SHIFTED_PLAN:
            shifted = self._shifted_warm_start(*guess)
        return _ReadyFallback(x0, w, self.plan, self.plan_age, guess, choice, shifted)

    def _digest(self, x0: FloatArray, w: FloatArray, sol: _Solution) -> _Solution:
        """On IPOPT's solver thread, after the call: what :meth:`conclude` needs of the answer,
        made there so that the step only selects it (the model check of a checked status's
        first input, on the thread's own :attr:`thread_check`, and the shifted iterate as the
        next warm start). The same computations as in :meth:`conclude`, the same values."""
        if not math.isfinite(sol.w.sum()) or sol.status not in _WARM_USABLE:
            return sol
        checked = None
        check = self.thread_check
        if check is not None and sol.status in _CHECKED and self._usable(sol.status):
            checked = check(x0, self.ocp.inputs(sol.w)[0], w)
        return replace(sol, checked=checked, warm=self._shifted_iterate(sol))

    def _no_solution(self, waited_s: float) -> _Solution:
        """A step without an iterate (abandoned or busy): the checked fallback follows."""
        nan = self._no_iterate
        return _Solution(nan, None, None, SolverStatus.TIME_LIMIT, 0, waited_s)

    def _adopt_late(self, late: _Solution, age: int) -> bool:
        """An abandoned call's iterate as the warm start, shifted ``age`` samples on, if it is
        usable (module docstring); whether it was taken."""
        lam_w, lam_g = late.lam_w, late.lam_g
        if not (
            late.status in _WARM_USABLE
            and age < self.horizon
            and lam_w is not None
            and lam_g is not None
            and math.isfinite(late.w.sum() + lam_w.sum() + lam_g.sum())
        ):
            return False
        ocp, w = self.ocp, late.w
        for _ in range(age):
            w = ocp.shift_primal(w)
            lam_w = ocp.shift_variables_dual(lam_w)
            lam_g = ocp.shift_constraints_dual(lam_g)
        self.w_guess, self.lam_w, self.lam_g = w, lam_w, lam_g
        return True
