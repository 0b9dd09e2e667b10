"""The linearised MPC's prepared steps: step 0 before the clock, and the feedback phase.

:class:`PreparedSteps` is the part of :class:`~mecanum_mpc.controllers.lmpc.LinearMPC` that
solves a step's QP before its measurement arrives (:meth:`PreparedSteps.prepare`, step 0;
:meth:`PreparedSteps.prepare_next`, the next step at the predicted state,
:mod:`~mecanum_mpc.controllers.lmpc.advance`) and the feedback phase that a prepared step
then takes when nothing but the measurement changed (:meth:`PreparedSteps._prepared_for`,
:meth:`PreparedSteps._feedback`, :meth:`SolveChain.run_prepared
<mecanum_mpc.controllers.lmpc.solve_chain.SolveChain.run_prepared>`). The controller's state
and solve chain are the controller's; this class only groups the methods.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from numpy.typing import NDArray

from mecanum_mpc.controllers.base import ControlResult
from mecanum_mpc.controllers.lmpc.advance import prepare_next
from mecanum_mpc.signals import Measurement, ReferencePreview

if TYPE_CHECKING:
    from mecanum_mpc.controllers.lmpc.controller import LinearMPC

FloatArray = NDArray[np.float64]

__all__ = ["PreparedSteps"]


class _Prepared(NamedTuple):
    """What ``prepare_next`` prepared the next step's QP with, besides the state x̂_1: the
    preview rows (velocity, acceleration: all q depends on), the load torques and the traction
    ratio, as bytes (a setter called again with the same values changes no number of the QP),
    and the last voltage (the chain's object, replaced by every step)."""

    velocity: bytes
    acceleration: bytes
    u_prev: FloatArray
    load_torque: bytes
    traction_ratio: bytes


class PreparedSteps:
    """Step 0 prepared before the clock and the feedback phase of a prepared step (module
    docstring); a base of :class:`~mecanum_mpc.controllers.lmpc.LinearMPC`."""

    def prepare(
        self: LinearMPC, preview: ReferencePreview, measurement: Measurement | NDArray | None = None
    ) -> ControlResult:
        """Solve step 0's QP before the clock starts, so that step 0 is a warm step.

        For a caller that knows the reference before the first step (the closed loop calls it
        after ``reset``): the QP of step 0 for the expected measurement (default: at rest, no
        current) and ``preview``, solved as step 0 would be without preparation (the cold
        start to ``cold_start_eps``), but not held to the step budget
        (:meth:`~mecanum_mpc.controllers.budget.StepBudget.offline`). When step 0 then meets
        the very same QP data (the expected measurement), it takes this solve (the same
        deterministic computation: the same voltages as without preparation, to the bit);
        otherwise the plan, unshifted, is its warm start, and step 0 costs a warm solve.
        Nothing is applied: the last voltage, the
        fallback count and the budget's warm-up stay as they were; the load torques and the
        traction set before are used. A solve that is not accurate (any status but SOLVED) is
        dropped, and step 0 then starts cold as without preparation.

        Parameters
        ----------
        preview : the reference rows 0..N of step 0
        measurement : the expected step-0 measurement, a :class:`Measurement` or its channels
            (φ, i), shape (2n,)  [rad/s, A]; None: at rest

        Returns
        -------
        The prepared step's ControlResult (its status, iterations and solve time)

        Raises
        ------
        ValueError : as :meth:`step`, for a malformed preview or measurement
        """
        x = np.zeros(2 * self.nu) if measurement is None else measurement
        # Always from a cold start: the accuracy of step 0 without preparation.
        kept = self._chain.begin_prepare()
        try:
            with self.budget.offline():
                t0 = float(preview.time_s[0]) if isinstance(preview, ReferencePreview) else 0.0
                result = type(self).step.__wrapped__(self, t0, x, preview)
        except BaseException:
            self._chain.abort_prepare()
            raise
        self._chain.end_prepare(result, kept)
        return result

    def prepare_next(
        self: LinearMPC, result: ControlResult, preview: ReferencePreview
    ) -> ControlResult | None:
        """After ``result`` was applied, solve the next step's QP at the state it predicts, so
        that the next ``step`` only corrects for the measurement (feedback/preparation split,
        :mod:`~mecanum_mpc.controllers.lmpc.advance`; ``run_closed_loop(advance=True)``).

        Returns the preparation's ControlResult (its time in ``step_time_s``), or None when
        nothing was prepared (after a fallback, with pose tracking, or an inaccurate solve).
        """
        self._fast = None
        advance = prepare_next(self, result, preview)
        if advance is not None and self._chain.holds_prepared:
            # What the next step's QP was prepared with besides the measurement: that step
            # takes the feedback path when they are all still the same (step).
            n = self.horizon + 1
            self._fast = _Prepared(
                preview.body_velocity[:n].tobytes(),
                preview.body_acceleration[:n].tobytes(),
                self._chain.u_prev,
                self._w.tobytes(),
                self._data.traction_ratio.tobytes(),
            )
            self._chain.solver.keep_vectors()
        return advance

    def _prepared_for(
        self: LinearMPC, fast: _Prepared, v_ref: FloatArray, a_ref: FloatArray
    ) -> bool:
        """Whether the QP ``prepare_next`` left in the solver is this step's but for x_0: the
        same preview rows, load torques and traction (bit for bit), the same last voltage, no
        change of A since, and the rows it wrote held for this step (no re-linearisation:
        :meth:`Linearizer.hold`)."""
        data = self._data
        return (
            self._linearizer.held
            and not data.a_dirty
            and fast.u_prev is self._chain.u_prev
            and self._w.tobytes() == fast.load_torque
            and data.traction_ratio.tobytes() == fast.traction_ratio
            and v_ref.tobytes() == fast.velocity
            and a_ref.tobytes() == fast.acceleration
            and self._chain.holds_prepared
        )

    def _feedback(self: LinearMPC, time_s: float, x0: FloatArray, start: float) -> ControlResult:
        """The feedback phase of a prepared step (:meth:`_prepared_for`): q, A and every bound
        but the initial state's are the prepared QP's, which the solver holds; only x_0 is
        written and handed over (:meth:`SolveChain.run_prepared`). The same QP as the full
        step builds, so the same checks, fallbacks and result follow."""
        self._linearizer.release()  # the held rows are this step's (update would keep them)
        lo, hi = self._data.initial_state(x0)
        return self._chain.run_prepared(time_s, x0, self._w, self._data.q, lo, hi, start)
