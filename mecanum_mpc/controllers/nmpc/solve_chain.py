"""The nonlinear MPC's solve-outcome chain: solve, accept or check, fall back, warm start.

:class:`NMPCSolveChain` owns what :class:`~mecanum_mpc.controllers.nmpc.NonlinearMPC` solves
with (IPOPT's function or the :class:`~mecanum_mpc.controllers.nmpc.rti.RealTimeIteration`)
and what one step's solve leaves for the next: the primal-dual warm start, the stored plan,
the last applied voltage, prepare's solution for step 0, the fallback and status counts. The
controller builds the step's NLP parameters and the primal start; :meth:`NMPCSolveChain.solve`
solves, :meth:`NMPCSolveChain.conclude` turns the solution into the step's result.

Failures and the step budget (one implementation with the LMPC,
:mod:`~mecanum_mpc.controllers.fallback`). An accurate solve is applied. An inaccurate one
(IPOPT's acceptable level), a capped one (iteration cap, or the step budget: IPOPT's
``max_wall_time`` and the RTI's QP time limit are what the budget
(:attr:`MPCTuning.step_budget`) leaves, less a reserve) is applied only if its first input
passes the model check from the measured state (|u| <= U_max, a converged Radau step, the
friction bound + 0.02 where the problem constrains it); a capped one then counts as a fallback
(``CAPPED_SOLVE``), except a capped RTI QP with ``accept_capped_qp`` (the RTI's own inexact
step). Otherwise the next input of the last accepted plan, if it passes the same check; else
:class:`~mecanum_mpc.controllers.fallback.SafeBrake`. A capped iterate that fails its check
is still the next warm start (so a budget that stops IPOPT's cold start does not stop every
step after it). The RTI's initial sweeps after ``reset`` stop when another would overrun the
budget. Step 0 is prepared before the clock starts (``NonlinearMPC.prepare``, called by
the closed loop after ``reset``): IPOPT's cold solve and the RTI's initial sweeps are done
there, and step 0 reuses them (the same parameters) or warm-starts from them. IPOPT checks its
wall time only between iterations, after each; its iteration callback
(:class:`~mecanum_mpc.controllers.nmpc.solvers.IterationDeadline`) stops it *before* an
iteration that would end past the budget less half the reserve (the longest recent iteration
predicts the next); a stopped solve is a counted fallback (``TIME_LIMIT``). The part of a call
before its first iteration check (CasADi's call, IPOPT's initialisation, the first evaluations
and factorisation with MUMPS's analysis), a long iteration and preemption cannot be stopped
that way, so IPOPT runs on the controller's solver thread: see
:mod:`~mecanum_mpc.controllers.nmpc.thread_steps`. ``reset`` also sets the RTI's OSQP ρ back, so
a run does not depend on the one before. The voltages are clipped to ±U_max as the last
guard; ``planned_voltages`` is the output before it. Fallbacks and statuses are counted;
with ``strict=True`` a failure raises :class:`NMPCSolveError` instead. A setting whose warm-up
steps overrun the budget warns (:class:`~mecanum_mpc.controllers.budget.RealTimeWarning`).
"""

from __future__ import annotations

import math
import time
from dataclasses import replace

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from mecanum_mpc.casadi_lock import builds_casadi
from mecanum_mpc.controllers.base import (
    ControlResult,
    DeferredEffortResult,
    FallbackKind,
    SolverStatus,
)
from mecanum_mpc.controllers.budget import PREPARE_LIMIT_S, StepBudget
from mecanum_mpc.controllers.fallback import CheckedFallback, InputCheck
from mecanum_mpc.controllers.nmpc.config import NMPCConfig
from mecanum_mpc.controllers.nmpc.rti import RealTimeIteration
from mecanum_mpc.controllers.nmpc.solver_thread import IpoptThread
from mecanum_mpc.controllers.nmpc.solvers import (
    IterationDeadline,
    _Solution,
    build_ipopt,
    solve_ipopt,
)
from mecanum_mpc.controllers.nmpc.thread_steps import (
    _CAPPED,
    _CHECKED,
    _IPOPT_RETURN_SHARE,
    ThreadedIpoptSteps,
    _ReadyFallback,
)
from mecanum_mpc.controllers.nmpc.transcription import TrackingOCP

FloatArray = NDArray[np.float64]

__all__ = ["NMPCSolveChain", "NMPCSolveError"]

# An SQP step this small (∞-norm in the scaled variables: voltages/U_max, states/scale) ends
# the initial sweeps after ``reset``: ≈ 24 mV. The sweeps contract by ≈ 3.5 each (their QPs
# are inexact ADMM solves warm-started at Δ = 0), so this is reached after ≈ 4 instead of 10,
# and every later RTI step refines the plan further anyway.
_SQP_CONVERGED_STEP = 1e-3


class NMPCSolveError(RuntimeError):
    """Raised by a ``strict`` controller when the solver returns no acceptable plan."""


class NMPCSolveChain(ThreadedIpoptSteps):
    """Solve → accept / check → fallback → result, and the warm start it keeps between steps.

    Parameters
    ----------
    ocp : the transcribed NLP
    config : the controller's description (solver settings, ``strict``, ``jit``)
    ipopt : IPOPT's function (``NMPCSolver.IPOPT``) or None
    rti : the real-time iteration (``NMPCSolver.RTI``) or None
    fallback : the checked fallback chain (model check, shifted plan, :class:`SafeBrake`)
    budget : the step budget (the RTI's QPs get what it leaves)
    u_max : U_max  [V]
    jit_dir : the compiler's scratch directory (IPOPT with ``jit``) or None

    Attributes
    ----------
    w_guess, lam_w, lam_g : the next solve's primal start and duals (None: cold)
    plan : shape (N, n)  [V]  the last accepted plan's inputs; plan_age its age in steps
    u_prev : shape (n,)  [V]  the last applied voltages
    prepared : prepare's NLP parameters and solution, for step 0 if its parameters match
    fallback_count : steps since ``reset`` that fell back (or applied a capped solve)
    status_counts : solver statuses since ``reset``
    thread : IPOPT's solver thread (NonlinearMPC sets it with the solver it built) or None
    abandoned_steps : steps since ``reset`` that stopped waiting for IPOPT's call at the budget
    busy_steps : steps since ``reset`` whose abandoned call was still running at their own
        iteration deadline (they fell back without a solve)
    """

    def __init__(
        self,
        ocp: TrackingOCP,
        config: NMPCConfig,
        ipopt: ca.Function | None,
        rti: RealTimeIteration | None,
        fallback: CheckedFallback,
        budget: StepBudget,
        *,
        u_max: float,
        jit_dir: str | None,
    ) -> None:
        self.ocp, self.config, self.ipopt, self.rti = ocp, config, ipopt, rti
        self.fallback, self.budget = fallback, budget
        self._ipopt_prepare: ca.Function | None = None  # prepare's, without the step's cap
        # IPOPT's iteration callback (NonlinearMPC sets it with the solver it built) or None.
        self.ipopt_deadline: IterationDeadline | None = None
        self.thread: IpoptThread | None = None
        # The solver thread's own model check (NonlinearMPC sets it with the thread).
        self.thread_check: InputCheck | None = None
        self._no_iterate = np.full(ocp.layout.n_w, np.nan)
        self.horizon = config.tuning.horizon
        self.n_wheels = ocp.model.n_wheels
        self.n_states = ocp.model.n_states
        self._u_max = u_max
        self._jit_dir = jit_dir
        self.reset()

    def reset(self) -> None:
        """Forget the warm start, the plan, the last voltage, prepare's solution and the
        counts; set the RTI's OSQP ρ back (a run does not depend on the one before)."""
        self.w_guess: FloatArray | None = None
        self.lam_w: FloatArray | None = None
        self.lam_g: FloatArray | None = None
        self.plan: FloatArray | None = None
        self.plan_age = 0
        self.u_prev = np.zeros(self.n_wheels)
        self.fallback_count = 0
        self.abandoned_steps = self.busy_steps = 0
        self.status_counts: dict[SolverStatus, int] = dict.fromkeys(SolverStatus, 0)
        if self.rti is not None:
            self.rti.reset()
        self.prepared: tuple[FloatArray, _Solution] | None = None
        self._settle()

    def _settle(self) -> None:
        """Outside the clock: stop and forget an abandoned IPOPT call."""
        self._late_age: int | None = None  # samples since the abandoned call was made
        self._ready: _ReadyFallback | None = None  # this step's prepared fallback
        if self.thread is not None:
            self.thread.settle()

    def close(self) -> None:
        """Stop IPOPT's solver thread (idempotent); a later IPOPT step raises."""
        if self.thread is not None:
            self.thread.close()

    def begin_prepare(self) -> None:
        """Step 0 is prepared from a cold start."""
        self._settle()
        self.w_guess = self.lam_w = self.lam_g = self.plan = self.prepared = None
        self.plan_age = 0

    def keep_prepared(self, sol: _Solution, plan: FloatArray, p: FloatArray) -> None:
        """Keep a usable prepared iterate as step 0's warm start, unshifted; a fallback at
        step 0 takes input 0 of its plan (age −1 + 1), after the model check."""
        if (sol.status is SolverStatus.SOLVED or sol.status in _CHECKED) and math.isfinite(
            sol.w.sum()
        ):
            self.w_guess, self.lam_w, self.lam_g = sol.w, sol.lam_w, sol.lam_g
            self.plan, self.plan_age = plan, -1
            self.prepared = (p.copy(), sol)

    # Solving -----------------------------------------------------------------------------
    def solve(
        self,
        guess: FloatArray,
        p: FloatArray,
        start: float,
        at: tuple[FloatArray, FloatArray] | None = None,
    ) -> _Solution:
        """The step's solve; step 0 after ``NonlinearMPC.prepare`` with the prepared parameters
        takes the prepared solution (0 iterations, no solve time: the same computation, done
        before the clock started). ``at``: the step's measured state x0, shape (3 + n,), and
        load torques, shape (n,) [N·m]: on IPOPT's solver thread the checked fallback from
        them is prepared while the call runs (:meth:`conclude` then only selects it)."""
        prepared, self.prepared = self.prepared, None
        self._ready = None
        if prepared is not None and np.array_equal(prepared[0], p):
            return replace(prepared[1], iterations=0, solve_time_s=0.0)
        if self.thread is not None:
            return self._solve_on_thread(guess, p, start, at)
        if self.ipopt is not None:
            return self.solve_ipopt(guess, p, start)
        return self._solve_rti(guess, p, start)

    def _candidate(self) -> FloatArray | None:
        """The stored plan's next input, shape (n,) [V], or None (no plan, or used up)."""
        if self.plan is not None and self.plan_age + 1 < self.horizon:
            return self.plan[self.plan_age + 1]
        return None

    def solve_ipopt(
        self, guess: FloatArray, p: FloatArray, start: float | None = None
    ) -> _Solution:
        """One IPOPT solve from ``guess``, warm-started with the stored duals; for a step that
        began at ``start`` (``time.perf_counter()``; None: no deadline) it stops before an
        iteration that would end past the budget less :data:`_IPOPT_RETURN_SHARE` of the
        reserve (:class:`~mecanum_mpc.controllers.nmpc.solvers.IterationDeadline`)."""
        until = math.inf
        if start is not None:
            budget = self.budget
            until = start + budget.budget_s - _IPOPT_RETURN_SHARE * budget.reserve_s
        return self._call(guess, p, self.lam_w, self.lam_g, until)

    def _call(
        self,
        guess: FloatArray,
        p: FloatArray,
        lam_w: FloatArray | None,
        lam_g: FloatArray | None,
        until: float,
    ) -> _Solution:
        """The capped IPOPT, waited for to the end (on its thread if it has one)."""
        if self.thread is not None:
            sol = self.thread.solve(guess, p, lam_w, lam_g, stop_before=until)
            if sol is not None:  # always: no wait deadline
                return sol
        return solve_ipopt(self.ipopt, self.ocp, guess, p, lam_w, lam_g, self.ipopt_deadline, until)

    def _solve_rti(self, guess: FloatArray, p: FloatArray, start: float) -> _Solution:
        """One SQP sweep, or after ``reset`` up to ``initial_iterations`` of them while the
        step budget lasts (each QP gets what is left as its time limit). A capped QP ends the
        sweeps with status MAX_ITER or TIME_LIMIT; the caller checks its iterate."""
        rti = self.rti
        cold = self.w_guess is None
        sweeps = self.config.rti.initial_iterations if cold else 1
        w, y = guess, self.lam_g
        iterations, solve_time, longest = 0, 0.0, 0.0
        status = SolverStatus.SOLVED
        usable = [SolverStatus.SOLVED, SolverStatus.SOLVED_INACCURATE]
        if self.config.rti.accept_capped_qp:
            usable.append(SolverStatus.MAX_ITER)  # its iterate is checked by the caller
        for sweep in range(sweeps):
            left = self.budget.solver_limit(start)
            if sweep > 0 and left < longest:
                break  # another sweep would overrun: the iterate so far is an RTI iterate
            res = rti.iterate(w, p, y, time_limit_s=left)
            iterations += res.iterations
            solve_time += res.solve_time_s
            longest = max(longest, res.solve_time_s)
            if res.status not in usable:
                # A QP stopped by the budget ends the sweeps, its iterate goes on to the
                # check; a failed one is not used.
                lam = res.lam_g if res.status in _CAPPED else None
                return _Solution(res.w, None, lam, res.status, iterations, solve_time)
            if res.status is not SolverStatus.SOLVED and status is not SolverStatus.MAX_ITER:
                status = res.status  # MAX_ITER (to be checked) over SOLVED_INACCURATE
            converged = sweep > 0 and np.max(np.abs(res.w - w)) <= _SQP_CONVERGED_STEP
            w, y = res.w, res.lam_g
            if converged:
                break  # the SQP has converged: more sweeps would not change the plan
        return _Solution(w, None, y, status, iterations, solve_time)

    def prepare_ipopt(self, guess: FloatArray, p: FloatArray, start: float) -> _Solution:
        """IPOPT's solve in ``NonlinearMPC.prepare``. Its ``max_wall_time`` is fixed when it is
        built (the step budget), so prepare uses a second IPOPT on the same NLP capped at
        :data:`~mecanum_mpc.controllers.budget.PREPARE_LIMIT_S` only (built at the first
        prepare, ≈ 0.3 s, then kept; the same iterates as the capped one until its cap). With
        ``jit`` (a second compilation would take 10–60 s) the capped solver is called again
        from its iterate until it converges, a call makes no iteration, or the limit passes;
        iterations and solve times then add up."""
        if not self.config.jit:
            if self._ipopt_prepare is None:
                self._ipopt_prepare = self._build_prepare_ipopt()
            return solve_ipopt(self._ipopt_prepare, self.ocp, guess, p, None, None)
        sol = self.solve_ipopt(guess, p)
        iterations, solve_time = sol.iterations, sol.solve_time_s
        while (
            sol.status is SolverStatus.TIME_LIMIT
            and math.isfinite(sol.w.sum())
            and time.perf_counter() - start < PREPARE_LIMIT_S
        ):
            sol = self._call(sol.w, p, sol.lam_w, sol.lam_g, math.inf)
            iterations += sol.iterations
            solve_time += sol.solve_time_s
            if sol.iterations == 0:
                break  # a cap below IPOPT's cost per call: no progress to go on with
        return replace(sol, iterations=iterations, solve_time_s=solve_time)

    @builds_casadi
    def _build_prepare_ipopt(self) -> ca.Function:
        config = replace(self.config, ipopt=replace(self.config.ipopt, max_wall_time_s=None))
        return build_ipopt(self.ocp, config, PREPARE_LIMIT_S, self._jit_dir)

    def conclude(
        self,
        time_s: float,
        sol: _Solution,
        x0: FloatArray,
        w: FloatArray,
        p: FloatArray,
        start: float,
    ) -> ControlResult:
        """Accept an accurate solve; an inaccurate or capped one only after the model check
        from the measured state (a capped one then counts as a fallback, except a capped RTI
        QP with ``accept_capped_qp``, the RTI's own inexact step); otherwise the fallback
        chain. A capped iterate that fails the check is still the next warm start."""
        # A NaN or ±inf anywhere in w makes its sum non-finite (one reduction, no temporary).
        finite = math.isfinite(sol.w.sum())
        status, kind, accept = sol.status, FallbackKind.NONE, False
        if finite and status is SolverStatus.SOLVED:
            accept = True
        elif finite and status in _CHECKED and self._usable(status):
            accept = sol.checked
            if accept is None:  # not made on the solver thread
                accept = self.fallback.check(x0, self.ocp.inputs(sol.w)[0], w)
            if accept and status is SolverStatus.MAX_ITER and self.rti is not None:
                status = SolverStatus.SOLVED_INACCURATE
            elif accept and status in _CAPPED:
                kind = FallbackKind.CAPPED_SOLVE
        if self.config.strict and not (accept and kind is FallbackKind.NONE):
            raise NMPCSolveError(f"NMPC solve failed at t = {time_s:.4f} s: {sol.status.value}")
        if accept:
            return self._accept(sol, status, kind, p, start)
        keep = finite and status in _CAPPED
        return self._fall_back(sol, x0, w, start, keep_iterate=keep)

    def _usable(self, status: SolverStatus) -> bool:
        """Whether an iterate with this status may be applied after a passing check."""
        if status is SolverStatus.MAX_ITER and self.rti is not None:
            return self.config.rti.accept_capped_qp
        return True

    def _accept(
        self, sol: _Solution, status: SolverStatus, kind: FallbackKind, p: FloatArray, start: float
    ) -> ControlResult:
        ocp = self.ocp
        plan = ocp.inputs(sol.w)
        voltages = self.guard(plan[0])
        self.plan, self.plan_age = plan, 0
        self._keep_warm_start(sol)
        if kind is not FallbackKind.NONE:
            self.fallback_count += 1
        self.u_prev = voltages
        w_sol = sol.w
        # The plan's friction effort is a diagnostic (a CasADi call, ~50 µs): computed when
        # the record's field is read, not between the measurement and the voltage.
        return DeferredEffortResult.deferred(
            lambda: ocp.peak_efforts(w_sol, p),
            voltages=voltages,
            status=status,
            solve_time_s=sol.solve_time_s,
            step_time_s=time.perf_counter() - start,
            iterations=sol.iterations,
            fallback=kind,
            fallback_count=self.fallback_count,
            predicted_states=ocp.states(sol.w, p[: self.n_states])[:, : self.n_states],
            predicted_inputs=plan,
            planned_voltages=plan[0].copy(),
        )

    def _keep_warm_start(self, sol: _Solution) -> None:
        """The shifted primal-dual iterate of ``sol`` is the next step's warm start (shifted
        on IPOPT's solver thread already, if it was)."""
        if sol.warm is not None:
            self.w_guess, self.lam_w, self.lam_g = sol.warm
            return
        if self.rti is not None:
            self.w_guess = self.ocp.shift_primal(sol.w)
            self.lam_g = None if sol.lam_g is None else self.rti.shift_duals(sol.lam_g)
            return
        self.w_guess, self.lam_w, self.lam_g = self._shifted_iterate(sol)

    def _shifted_iterate(
        self, sol: _Solution
    ) -> tuple[FloatArray, FloatArray | None, FloatArray | None]:
        """IPOPT's iterate moved one stage on (the duals None if it has none)."""
        ocp = self.ocp
        w = ocp.shift_primal(sol.w)
        if sol.lam_w is None or sol.lam_g is None:
            return w, None, None
        return w, ocp.shift_variables_dual(sol.lam_w), ocp.shift_constraints_dual(sol.lam_g)

    def _fall_back(
        self, sol: _Solution, x0: FloatArray, w: FloatArray, start: float, *, keep_iterate: bool
    ) -> ControlResult:
        """The next input of the stored plan if it passes the model check, else the brake.

        ``keep_iterate``: a capped solve's iterate (finite, failed its check) is the next warm
        start; otherwise braking leaves the old plan behind and the solver restarts cold from
        the measured state (the RTI then runs its initial iterations again).
        """
        self.fallback_count += 1
        ready, self._ready = self._ready, None
        if ready is not None and not ready.made_for(x0, w, self):
            ready = None
        if ready is not None:  # prepared while IPOPT ran: the same inputs, choice and shift
            choice = ready.choice
        else:
            choice = self.fallback.choose(x0, w, self._candidate())
        if choice.kind is FallbackKind.SHIFTED_PLAN:
            self.plan_age += 1
        else:
            self.plan = None
        if keep_iterate:
            self._keep_warm_start(sol)
        elif choice.kind is FallbackKind.SHIFTED_PLAN and ready is not None:
            self.w_guess, self.lam_w, self.lam_g = ready.shifted
        elif choice.kind is FallbackKind.SHIFTED_PLAN:
            self._shift_warm_start()
        else:
            self.w_guess = self.lam_w = self.lam_g = None
        voltages = self.guard(choice.planned)
        self.u_prev = voltages
        return ControlResult(
            voltages=voltages,
            status=sol.status,
            solve_time_s=sol.solve_time_s,
            step_time_s=time.perf_counter() - start,
            iterations=sol.iterations,
            fallback=choice.kind,
            fallback_count=self.fallback_count,
            planned_voltages=choice.planned,
        )

    def _shift_warm_start(self) -> None:
        """Move the stored primal-dual guess one stage on, as after an accepted solve."""
        self.w_guess, self.lam_w, self.lam_g = self._shifted_warm_start(
            self.w_guess, self.lam_w, self.lam_g
        )

    def _shifted_warm_start(
        self, w: FloatArray | None, lam_w: FloatArray | None, lam_g: FloatArray | None
    ) -> tuple[FloatArray | None, FloatArray | None, FloatArray | None]:
        """A primal-dual guess moved one stage on (None stays None)."""
        ocp = self.ocp
        shift = self.rti.shift_duals if self.rti is not None else ocp.shift_constraints_dual
        return (
            None if w is None else ocp.shift_primal(w),
            None if lam_w is None else ocp.shift_variables_dual(lam_w),
            None if lam_g is None else shift(lam_g),
        )

    def guard(self, voltages: FloatArray) -> FloatArray:
        """Last line of defence: finite and within ±U_max, whatever produced it."""
        u = np.asarray(voltages, dtype=float).ravel()
        if u.shape != (self.n_wheels,) or not np.isfinite(u).all():
            u = np.zeros(self.n_wheels)
        return np.minimum(np.maximum(u, -self._u_max), self._u_max)
