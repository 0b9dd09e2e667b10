"""The linearised MPC's solve-outcome chain: warm start, solve, accept or check, fall back.

:class:`SolveChain` owns the OSQP workspace of :class:`~mecanum_mpc.controllers.lmpc.LinearMPC`
and what one step's solve leaves for the next: the warm start, the stored plan, the last
applied voltage, the fallback count and the step budget. The controller writes the step's QP
data (:class:`~mecanum_mpc.controllers.lmpc.qp_data.LMPCQPData`) and hands the vectors to
:meth:`SolveChain.run`, which returns the step's
:class:`~mecanum_mpc.controllers.base.ControlResult`. What a solve leaves for the next and
the prepared solves' bookkeeping (step 0, advances, the feedback phase) are its base
:class:`~mecanum_mpc.controllers.lmpc.chain_state.ChainState`'s.

Accuracy. OSQP's relative tolerance is relative to the largest entry of q, A'y and Pz; the
slack's L1 price (1e3) used to be that entry, so eps_rel = 1e-3 allowed a dual residual ~1
against voltage gradients ~1e-3: cold solves stopped volts from the optimum and warm-started
ones under model mismatch up to ~0.6 V. The slack column is now scaled by 1/l1
(:mod:`~mecanum_mpc.controllers.lmpc.qp_layout`), and a solve without a warm start runs to
``OSQPSettings.cold_start_eps`` (first step after ``reset``; 1e-6, a few hundred iterations
once). The first input then equals the LQR law / the tightly solved QP to ~1e-4 V. That solve
starts from the optimum of the QP with its equality rows only (``ColdStart.EQUALITY_QP``,
:mod:`~mecanum_mpc.controllers.lmpc.eqp_start`, a sparse KKT solve factorised at construction): the
QP's optimum when no bound is active, else polished by OSQP; the 1e-6 phase only runs when
polishing fails.

Failures and the step budget (one implementation with the NMPC,
:mod:`~mecanum_mpc.controllers.fallback`). OSQP's time limit is what the budget
(:attr:`MPCTuning.step_budget`) leaves when the QP update starts, less 10 % for the check and
the result. A solved QP is applied; a *solved inaccurate* one, or one stopped by the iteration
cap or the time limit, only if its first input passes the model check from the measured state
(a capped one then counts as a fallback, ``CAPPED_SOLVE``, and is still the next warm start if
it fails); otherwise the next input of the previous plan if it passes the same check, else
:class:`~mecanum_mpc.controllers.fallback.SafeBrake`. The construction solves once at rest
(:meth:`SolveChain.solve_at_rest`), so that OSQP's setup time is not counted against the first
step's limit. Step 0 itself is prepared before the clock starts (``LinearMPC.prepare``, with
:meth:`SolveChain.begin_prepare` and :meth:`SolveChain.end_prepare`): its cold solve is done
there, and step 0 reuses it or warm-starts from its plan. ``reset`` also sets OSQP's adapted ρ
back, so a run does not depend on the one before.
"""

from __future__ import annotations

import time

import numpy as np
from numpy.typing import NDArray

from mecanum_mpc.controllers.base import (
    ControlResult,
    DeferredEffortResult,
    FallbackKind,
    SolverStatus,
)
from mecanum_mpc.controllers.budget import StepBudget
from mecanum_mpc.controllers.daqp_workspace import DAQP_STATUS, DAQPSettings, DAQPWorkspace
from mecanum_mpc.controllers.fallback import CheckedFallback
from mecanum_mpc.controllers.lmpc.chain_state import _CHECKED, ChainState
from mecanum_mpc.controllers.lmpc.config import LMPCSolveError
from mecanum_mpc.controllers.lmpc.deferred_plan import (
    DeferredOutcome,
    PlanStates,
    finite_solution,
)
from mecanum_mpc.controllers.lmpc.eqp_start import (
    EqualityStart,
    StartPoint,
    cold_solve,
    same_values,
)
from mecanum_mpc.controllers.lmpc.pose_error import PoseErrorRows
from mecanum_mpc.controllers.lmpc.qp_data import LMPCQPData
from mecanum_mpc.controllers.osqp_workspace import (
    STATUS_MAP,
    OSQPSettings,
    OSQPWorkspace,
    SolveOutcome,
)

FloatArray = NDArray[np.float64]

__all__ = ["SolveChain"]

_CAPPED = (SolverStatus.MAX_ITER, SolverStatus.TIME_LIMIT)


def _same_data(a: tuple[FloatArray, ...], b: tuple[FloatArray, ...]) -> bool:
    """Whether two steps' QP data (q, l, u, A's values) are identical, bit for bit."""
    return all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))


class SolveChain(ChainState):
    """Warm start → solve → accept / check → fallback → result, and what it keeps between steps.

    Parameters
    ----------
    solver : the OSQP workspace, set up once with the QP at rest (or the DAQP workspace of
        the condensed QP, ``LMPCConfig.qp_solver``: the same calls)
    eqp : the equality-constrained start (``ColdStart.EQUALITY_QP``) or None
    data : the QP's per-step numbers (unpacking, shifted warm start, predicted effort)
    pose_rows : the pose-error rows (pose tracking) or None
    fallback : the checked fallback chain (model check, shifted plan, :class:`SafeBrake`)
    budget : the step budget; OSQP gets what it leaves when the update starts
    settings : the OSQP settings (warm start, cold start, time limit)
    strict : raise :class:`LMPCSolveError` instead of falling back
    u_max : U_max  [V]

    Attributes
    ----------
    fallback_count : steps since ``reset`` that fell back (or applied a capped solve)
    u_prev : shape (n,)  [V]  the last applied voltages
    x_pred : shape (N+1, nx)  the last plan's states, shifted on a fallback; None before one
    z_ws, y_ws : the scaled primal and dual warm start (the last solve's), or None
    a_sent : A's values OSQP holds
    """

    def __init__(
        self,
        solver: OSQPWorkspace | DAQPWorkspace,
        eqp: EqualityStart | None,
        data: LMPCQPData,
        pose_rows: PoseErrorRows | None,
        fallback: CheckedFallback,
        budget: StepBudget,
        settings: OSQPSettings | DAQPSettings,
        *,
        strict: bool,
        u_max: float,
    ) -> None:
        self.solver, self.eqp, self.data, self.pose_rows = solver, eqp, data, pose_rows
        self.layout = data.layout
        self.fallback, self.budget, self.settings = fallback, budget, settings
        self.horizon, self.nx, self.nu = data.horizon, data.nx, data.nu
        self._strict = strict
        self._u_max = u_max
        self.a_sent = self.layout.a_data()
        self._time_cap = settings.time_limit_s  # [s] or None: only the step budget
        # The condensed QP on DAQP (LMPCConfig.qp_solver) reports DAQP's exit flags.
        self._active_set = isinstance(solver, DAQPWorkspace)
        self._status_map = DAQP_STATUS if self._active_set else STATUS_MAP
        self.reset()

    def reset(self) -> None:
        """Forget warm starts, the stored plan, the fallback count and the last voltage; set
        OSQP's adapted ρ back (a run does not depend on the one before)."""
        self._lazy: tuple[DeferredOutcome, PlanStates] | None = None
        self.fallback_count = 0
        self.u_prev = np.zeros(self.nu)
        self._plan: FloatArray | None = None
        self._plan_age = 0
        self.x_pred: FloatArray | None = None
        self.z_ws: FloatArray | None = None
        self._cold_start: StartPoint | None = None
        self.y_ws: FloatArray | None = None
        # The warm start is step 0's own prepared plan (prepare), not last step's to shift.
        self._ws_current = False
        self._preparing = False
        # prepare's QP data (q, l, u, A's values) and solve, and the solve step 0 reuses.
        self._prepared: tuple[tuple[FloatArray, ...], SolveOutcome] | None = None
        self._reuse: SolveOutcome | None = None
        self.solver.reset_rho()

    def solve_at_rest(self, q: FloatArray, lo: FloatArray, hi: FloatArray) -> None:
        """One solve of the QP at rest, at construction, so that no step pays first-use costs.

        OSQP counts its setup time against the time limit of the first solve after ``setup``
        (a limit of a few ms would stop the first real step at 0 iterations), and the first
        pass through the per-step code (numpy, OSQP's workspace) is slower than the later ones.
        """
        self.solver.update(q, lo, hi, None)
        if self.eqp is not None:
            # Factorises the KKT matrix at rest (the A of a start at rest) and runs its path.
            self.eqp.start(self.layout.a_data(), q, lo, hi)
        self.solver.solve()

    # One step -----------------------------------------------------------------------------------
    def run(
        self,
        time_s: float,
        x0: FloatArray,
        load_torque: FloatArray,
        qp: tuple[FloatArray, FloatArray, FloatArray, FloatArray | None] | None,
        start: float,
    ) -> ControlResult:
        """Solve this step's QP and conclude; the step budget records the step.

        Parameters
        ----------
        time_s : current time  [s] (for the error message of a strict controller)
        x0 : shape (nx,)  the measured state
        load_torque : shape (n,)  [N·m]  the load torques of the model check
        qp : (q, l, u, A's values or None when unchanged), all finite; None when the step's
            data were not finite (a numerical error, straight to the fallback)
        start : ``time.perf_counter()`` at the start of the step  [s]
        """
        res = None
        if qp is not None:
            q, lo, hi, a_data = qp
            # OSQP counts the matrix update and the solve against what the budget has left
            # now that the linearisation is done (its own time is already spent).
            self.solver.set_time_limit(self._time_limit(self.budget.solver_limit(start)))
            if self.z_ws is None and a_data is not None and same_values(a_data, self.a_sent):
                # The first step after reset, at rest, re-linearises to the model OSQP already
                # holds (up to rounding): its refactorisation (~120 µs) would change nothing.
                a_data = None
            self.solver.update(q, lo, hi, a_data)
            if a_data is not None:
                self.a_sent = a_data
            self._warm_start(x0, q, lo, hi)
            res = self._solve(cold=self.z_ws is None, start=start)
        return self._outcome(time_s, x0, load_torque, res, start)

    def _outcome(
        self,
        time_s: float,
        x0: FloatArray,
        load_torque: FloatArray,
        res: SolveOutcome | None,
        start: float,
    ) -> ControlResult:
        """Conclude a step from its solve (None: no solve, the data were not finite); the step
        budget records the step."""
        if res is not None:
            status = self._status_map.get(res.status, SolverStatus.NUMERICAL_ERROR)
            solve_time, iterations = res.solve_time_s, res.iterations
            if not finite_solution(res):
                status, res = SolverStatus.NUMERICAL_ERROR, None
        else:
            status, solve_time, iterations = SolverStatus.NUMERICAL_ERROR, 0.0, 0
        result = self._conclude(time_s, x0, load_torque, res, status, solve_time, iterations, start)
        self.budget.record(result.step_time_s, stopped=status is SolverStatus.TIME_LIMIT)
        return result

    def update_budget(
        self,
        *,
        max_iter: int | None = None,
        eps_abs: float | None = None,
        eps_rel: float | None = None,
        time_limit_s: float | None = None,
    ) -> None:
        """Change OSQP's settings between steps (``LinearMPC.update_solver_budget``): all are
        checked before any is set. ``time_limit_s`` caps OSQP's time below what the step
        budget leaves. Raises ``ValueError`` for a non-positive value."""
        changes: dict[str, float | int] = {}
        for name, value in (
            ("max_iter", max_iter),
            ("eps_abs", eps_abs),
            ("eps_rel", eps_rel),
            ("time_limit", time_limit_s),
        ):
            if value is None:
                continue
            if isinstance(value, bool) or not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be > 0, got {value!r}")
            changes[name] = int(value) if name == "max_iter" else float(value)
        cap = changes.pop("time_limit", self._time_cap)
        self.solver.update_settings(**changes)  # DAQP: ValueError for OSQP's tolerances
        self._time_cap = cap

    def _time_limit(self, budget_left: float) -> float:
        """OSQP's time limit: what the budget has left, or the configured one if tighter."""
        return budget_left if self._time_cap is None else min(self._time_cap, budget_left)

    def _warm_start(self, x0: FloatArray, q: FloatArray, lo: FloatArray, hi: FloatArray) -> None:
        """Shifted previous plan; without one, the equality-constrained QP's optimum
        (:mod:`.eqp_start`) or, with ``ColdStart.PLAIN``, x0 and u_prev held."""
        self._cold_start = None
        if self._preparing:
            self._prepared = ((q.copy(), lo.copy(), hi.copy(), self.a_sent.copy()), None)
        if not self.settings.warm_start:
            return
        lay = self.layout
        if self._ws_current:
            prepared, self._prepared = self._prepared, None
            if prepared is not None and _same_data(prepared[0], (q, lo, hi, self.a_sent)):
                # Step 0 with prepare's very QP: its solve, which OSQP still holds, is reused.
                self._reuse = prepared[1]
                return
            self._start_prepared(x0)
            return
        if self.z_ws is None:
            start = None if self.eqp is None else self.eqp.start(lay.a_data(), q, lo, hi)
            self._cold_start = start
            if start is None:
                self.solver.warm_start(self.data.initial_primal(x0, self.u_prev), np.zeros(lay.m))
            else:
                self.solver.warm_start(start.z, start.y)
            return
        # Shifted plan made consistent with this step's data (LMPCQPData.shifted_primal); an
        # active-set solver (DAQP) starts from the duals' active set alone.
        y = self.y_ws[lay.y_shift]
        if isinstance(self.solver, DAQPWorkspace):
            self.solver.warm_start(None, y)
            return
        z = self.data.shifted_primal(self.z_ws, x0)
        if self.pose_rows is not None:
            self.pose_rows.warm_start(z, y, self.z_ws, self.y_ws)
        self.solver.warm_start(z, y)

    def _start_prepared(self, x0: FloatArray) -> None:
        """Start from a prepared plan (step 0's or an advance's): this step's own, unshifted;
        x_0 the measurement."""
        if self._active_set:  # DAQP starts from a working set, not a point
            self.solver.warm_start(None, self.y_ws)
            return
        z = self.z_ws.copy()
        z[: self.nx] = x0 / self.layout.col_scale[: self.nx]
        self.solver.warm_start(z, self.y_ws)

    def _solve(self, *, cold: bool, start: float) -> SolveOutcome:
        """Solve; without a warm start, on to the accuracy of ``cold_start_eps`` from the
        equality-constrained QP's optimum (:func:`.eqp_start.cold_solve`), within what the step
        budget has left. The cold-start budget is spent once per ``reset``. Step 0 after
        ``prepare`` with the prepared QP's very data takes the prepared solve (0 iterations, no
        solve time: it is the same deterministic computation, done before)."""
        if self._reuse is not None:
            res, self._reuse = self._reuse, None
            return res._replace(iterations=0, solve_time_s=0.0)
        cfg = self.settings
        if not cold or cfg.cold_start_eps is None:
            res = self.solver.solve()
        else:
            res = cold_solve(
                self.solver,
                cfg,
                self._cold_start,
                lambda: self._time_limit(self.budget.solver_limit(start)),
            )
        if self._preparing:
            self._prepared = (self._prepared[0], res) if self._prepared is not None else None
        return res

    def _conclude(
        self,
        time_s: float,
        x0: FloatArray,
        w: FloatArray,
        res: SolveOutcome | None,
        status: SolverStatus,
        solve_time: float,
        iterations: int,
        start: float,
    ) -> ControlResult:
        """Accept an accurate solve; use an inaccurate or capped one only after the model check
        from the measured state; otherwise the checked fallback chain."""
        kind = FallbackKind.NONE
        if res is not None and status in _CHECKED:
            u0 = self.data.unpack(res.x)[1][0]
            if not self.fallback.check(x0, u0, w):
                if status in _CAPPED:
                    # Not safe to apply, but the best start there is: the next solve goes on
                    # from here (else a cold start stopped by the budget would repeat forever).
                    self.z_ws, self.y_ws = res.x, res.y
                res = None
            elif status in _CAPPED:
                kind = FallbackKind.CAPPED_SOLVE
        elif status is not SolverStatus.SOLVED:
            res = None
        strict_fail = res is None or kind is not FallbackKind.NONE
        if strict_fail and self._strict:
            name = "DAQP" if self._status_map is DAQP_STATUS else "OSQP"
            raise LMPCSolveError(f"{name} returned {status.value} at t = {time_s} s")
        if res is None:
            return self._fall_back(x0, w, status, solve_time, iterations, start)
        return self._accept(res, status, kind, solve_time, iterations, start)

    def _accept(
        self,
        res: SolveOutcome,
        status: SolverStatus,
        kind: FallbackKind,
        solve_time: float,
        iterations: int,
        start: float,
    ) -> ControlResult:
        """Apply the first input of a solve (accurate, or checked: ``kind`` CAPPED_SOLVE for
        an iterate stopped by a cap, which counts as a fallback)."""
        if type(res) is DeferredOutcome:
            # The plan's states and the duals are computed when read (lmpc.deferred_plan):
            # by the next step's warm start, a fallback, prepare_next or the result's reader.
            u_pred = self.data.condensed_inputs(res.w)
            x_pred = states = PlanStates(self.data, res)
            self._lazy = (res, states)
        else:
            x_pred, u_pred = self.data.unpack(res.x)
            self.z_ws, self.y_ws, self.x_pred = res.x, res.y, x_pred
            states = None
        self._ws_current = False
        self._plan, self._plan_age = u_pred, 0
        if kind is not FallbackKind.NONE:
            self.fallback_count += 1
        # np.clip's Python wrappers cost ~5 µs here; the same values (NaN passes both).
        voltages = np.minimum(np.maximum(u_pred[0], -self._u_max), self._u_max)
        self.u_prev = voltages
        # The plan's friction effort is a diagnostic: computed when the record's field is read.
        return DeferredEffortResult.deferred(
            self.data.deferred_effort(x_pred, u_pred),
            states=states,
            voltages=voltages,
            status=status,
            solve_time_s=solve_time,
            step_time_s=time.perf_counter() - start,
            iterations=iterations,
            fallback=kind,
            fallback_count=self.fallback_count,
            predicted_states=None if states is not None else x_pred,
            predicted_inputs=u_pred,
            planned_voltages=u_pred[0].copy(),
        )

    def _fall_back(
        self,
        x0: FloatArray,
        w: FloatArray,
        status: SolverStatus,
        solve_time: float,
        iterations: int,
        start: float,
    ) -> ControlResult:
        """The next input of the stored plan if it passes the model check from the measured
        state, else :class:`SafeBrake` (which also drops the plan)."""
        self.fallback_count += 1
        self._plan_age += 1
        lay = self.layout
        candidate = None
        if self._plan is not None and self._plan_age < self.horizon:
            candidate = self._plan[self._plan_age]
        choice = self.fallback.choose(x0, w, candidate)
        if choice.kind is FallbackKind.SAFE_BRAKE:
            self._plan = None  # a plan that failed its check is not tried again
        if self.z_ws is not None and not self._ws_current:
            # Keep the warm start moving with time so a later solve starts from the plan.
            self.z_ws, self.y_ws = self.z_ws[lay.z_shift], self.y_ws[lay.y_shift]
        self._ws_current = False  # a prepared plan is now the last step's
        if self.x_pred is not None:
            self.x_pred = np.vstack([self.x_pred[1:], self.x_pred[-1:]])
        voltages = np.clip(np.nan_to_num(choice.planned), -self._u_max, self._u_max)
        self.u_prev = voltages
        return ControlResult(
            voltages=voltages,
            status=status,
            solve_time_s=solve_time,
            step_time_s=time.perf_counter() - start,
            iterations=iterations,
            fallback=choice.kind,
            fallback_count=self.fallback_count,
            planned_voltages=choice.planned,
        )
