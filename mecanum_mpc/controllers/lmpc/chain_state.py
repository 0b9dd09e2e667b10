"""The linearised MPC's solve chain, part two: the warm start it keeps, and prepared solves.

:class:`ChainState` is the base of :class:`~mecanum_mpc.controllers.lmpc.solve_chain.SolveChain`
that holds what one solve leaves for the next (the warm start z̃, y and the planned states,
computed when first read after a deferred solve, :mod:`~mecanum_mpc.controllers.lmpc.
deferred_plan`) and the bookkeeping of prepared solves: step 0 solved before the clock
(``LinearMPC.prepare``), the next step solved after the voltage is applied
(``LinearMPC.prepare_next``, :mod:`~mecanum_mpc.controllers.lmpc.advance`) and the feedback
phase that takes such a prepared solve (:meth:`ChainState.run_prepared`). The solve itself,
its checks and fallbacks are :class:`SolveChain`'s.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from mecanum_mpc.controllers.base import ControlResult, FallbackKind, SolverStatus
from mecanum_mpc.controllers.lmpc.deferred_plan import (
    DeferredOutcome,
    PlanStates,
    finite_solution,
)

if TYPE_CHECKING:
    pass

FloatArray = NDArray[np.float64]

__all__ = ["ChainState"]

# Statuses whose iterate is used after a model check: low accuracy, or stopped by a cap.
_CHECKED = (SolverStatus.SOLVED_INACCURATE, SolverStatus.MAX_ITER, SolverStatus.TIME_LIMIT)
# What an advance (prepare_next) replaces and a dropped one restores; u_prev and the fallback
# count (first) come back in any case: the advance applies no voltage and is no step.
_ADVANCE_KEPT = ("u_prev", "fallback_count", "z_ws", "y_ws", "_plan", "_plan_age", "x_pred")


class ChainState:
    """The solve chain's kept warm start and its prepared solves (module docstring); a base
    of :class:`~mecanum_mpc.controllers.lmpc.solve_chain.SolveChain`."""

    _lazy: tuple[DeferredOutcome, PlanStates] | None = None

    # The last solve's warm start and planned states, of a deferred solve when first read ---
    def _settle(self) -> None:
        """Compute the deferred solve's z̃, y and planned states (:meth:`_accept`)."""
        (res, states), self._lazy = self._lazy, None
        self._z_ws, self._y_ws, self._x_pred = res.x, res.y, states()

    @property
    def z_ws(self) -> FloatArray | None:
        """The scaled primal warm start (the last solve's z̃), or None."""
        if self._lazy is not None:
            self._settle()
        return self._z_ws

    @z_ws.setter
    def z_ws(self, value: FloatArray | None) -> None:
        if self._lazy is not None:
            self._settle()
        self._z_ws = value

    @property
    def y_ws(self) -> FloatArray | None:
        """The dual warm start (the last solve's y), or None."""
        if self._lazy is not None:
            self._settle()
        return self._y_ws

    @y_ws.setter
    def y_ws(self, value: FloatArray | None) -> None:
        if self._lazy is not None:
            self._settle()
        self._y_ws = value

    @property
    def x_pred(self) -> FloatArray | None:
        """The last plan's states (N+1, nx), shifted on a fallback; None before one."""
        if self._lazy is not None:
            self._settle()
        return self._x_pred

    @x_pred.setter
    def x_pred(self, value: FloatArray | None) -> None:
        if self._lazy is not None:
            self._settle()
        self._x_pred = value

    # Step 0 prepared before the clock -----------------------------------------------------------
    def begin_prepare(self) -> tuple[FloatArray, int]:
        """Start preparing step 0 from a cold start; returns what the preparation must not
        change (the last voltage and the fallback count) for :meth:`end_prepare`."""
        self.z_ws = self.y_ws = self._plan = self.x_pred = None
        self._plan_age, self._ws_current, self._prepared = 0, False, None
        self._preparing = True
        return self.u_prev, self.fallback_count

    def end_prepare(self, result: ControlResult, kept: tuple[FloatArray, int]) -> None:
        """Keep the prepared solve for step 0 if it is accurate, else drop it."""
        self._preparing = False
        self.u_prev, self.fallback_count = kept
        if result.status is SolverStatus.SOLVED and result.fallback is FallbackKind.NONE:
            # The plan starts at step 0: a fallback there takes its input 0 (age −1 + 1). No
            # stored trajectory for LTV: step 0 linearises at the measurement, as unprepared.
            self._ws_current, self._plan_age, self.x_pred = True, -1, None
        else:
            self.z_ws = self.y_ws = self._plan = self.x_pred = self._prepared = None
            self._plan_age = 0

    def abort_prepare(self) -> None:
        """The preparation raised: no longer preparing."""
        self._preparing = False

    # The next step prepared after the voltage is applied (LinearMPC.prepare_next) ------------
    def begin_advance(self) -> tuple:
        """Start solving the next step's QP at the predicted state, warm-started as a step
        would be; returns what must be restored if the advance is dropped (:meth:`end_advance`).
        """
        kept = tuple(getattr(self, name) for name in _ADVANCE_KEPT)
        self._prepared, self._preparing = None, True
        return kept

    def end_advance(
        self, result: ControlResult, kept: tuple, *, keep_iterate: bool = False
    ) -> bool:
        """Keep an accurate advance as the next step's own warm start (as a prepared step 0:
        unshifted, its x_0 the measurement); otherwise restore what it replaced. True if kept.

        ``keep_iterate`` (an advance the step budget stopped, ``LinearMPC.prepare_next``): a
        finite iterate of an inaccurate or capped advance is kept as the warm start only; the
        last step's plan, its age and trajectory come back (a fallback takes that plan's next
        input), and the next step solves anew from the iterate, on the rows the advance wrote.
        """
        self._preparing = False
        self.u_prev, self.fallback_count = kept[0], kept[1]
        if result.status is SolverStatus.SOLVED and result.fallback is FallbackKind.NONE:
            self._ws_current, self._plan_age, self.x_pred = True, -1, None
            return True
        solve = None if self._prepared is None else self._prepared[1]
        self.abort_advance(kept)
        usable = keep_iterate and solve is not None and result.status in _CHECKED
        if usable and finite_solution(solve):
            self.z_ws, self.y_ws, self._ws_current = solve.x, solve.y, True
            return True
        return False

    def abort_advance(self, kept: tuple) -> None:
        """Drop an advance: the warm start, plan and stored trajectory it replaced come back."""
        self._preparing, self._prepared, self._ws_current = False, None, False
        for name, value in zip(_ADVANCE_KEPT, kept, strict=True):
            setattr(self, name, value)

    def cancel_advance(self) -> None:
        """A prepared plan that no step used (the supervisor braked instead): it is now the
        last step's plan, shifted like any other."""
        if self._ws_current:
            self._ws_current, self._plan_age, self._prepared = False, 0, None

    @property
    def holds_prepared(self) -> bool:
        """Whether the solver holds an accurate advance's QP and solve that the next step may
        start from (``prepare_next`` kept its plan, :meth:`end_advance`)."""
        prepared = self._prepared
        return self._ws_current and prepared is not None and prepared[1] is not None

    def run_prepared(
        self,
        time_s: float,
        x0: FloatArray,
        load_torque: FloatArray,
        q: FloatArray,
        lo: FloatArray,
        hi: FloatArray,
        start: float,
    ) -> ControlResult:
        """:meth:`run` for the QP of the advance the solver holds (:attr:`holds_prepared`)
        with only the initial state's rows of ``lo``, ``hi`` new (the controller checked that
        ``q``, A and every other bound are the advance's, ``LinearMPC.step``): the solver gets
        the new initial state (``update_initial_state``), the solve starts from the advance's
        plan with x_0 the measurement (as :meth:`run` starts it), and an initial state equal
        to the advance's takes the advance's solve (as :meth:`run`, whose data are then
        identical). Raises ``RuntimeError`` when no advance is held."""
        if not self.holds_prepared:
            raise RuntimeError("run_prepared needs an advance the chain holds")
        (_, lo_prep, _, _), solve = self._prepared
        self._prepared = None
        solver = self.solver
        solver.set_time_limit(self._time_limit(self.budget.solver_limit(start)))
        solver.update_initial_state(q, lo, hi)
        nx = self.nx
        if lo[:nx].tobytes() == lo_prep[:nx].tobytes():
            res = solve._replace(iterations=0, solve_time_s=0.0)
        else:
            self._start_prepared(x0)
            res = solver.solve()
        return self._outcome(time_s, x0, load_torque, res, start)
