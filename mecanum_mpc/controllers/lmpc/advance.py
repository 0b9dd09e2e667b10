"""The next step prepared after the voltage is applied: a feedback/preparation split.

A step of the linearised MPC spends its time on work that needs the new measurement (the
initial-state rows, the solve from there) and on work that does not: the re-linearisation of
the prediction rows with OSQP's matrix update and refactorisation, and most of the ADMM
iterations, which move the plan to the new reference preview and the new linearisation.
:func:`prepare_next` does the second part in the idle time after ``step`` returned its
voltage, as the preparation phase of acados' real-time iteration does and as the
advanced-step MPC of Zavala and Biegler (2009) does for a full NLP: it solves the next
step's QP at the state the plan predicts for the next sample, x̂_1 (the model the QP itself
uses), with the next preview and the voltage just applied (the rate terms), and keeps that
solve as the next step's warm start. The next ``step`` then re-linearises nothing (the rows
are those written at x̂_1, whose trigger decided as a measurement would have) and only the
initial-state rows differ from the prepared QP: its solve starts from the prepared optimum,
unshifted, with x_0 the measurement, and needs the iterations of a prediction error, not of
a new reference and a new model.

The feedback phase (issue 15). When the next ``step`` finds everything the advance used but
the measurement unchanged (the preview rows bit for bit, the last voltage, the load torques and
the traction, no change of A, the held rows), it writes x_0 into the initial-state rows and
hands only that to the solver (``LinearMPC._feedback``,
:meth:`~mecanum_mpc.controllers.lmpc.solve_chain.SolveChain.run_prepared`): no cost vector, no
bounds and, with DAQP, no condensing of the vectors (f and the general rows' bounds are moved
affinely by δx_0, ``CondensedQP.shift_x0``). The same QP as the full step, so the same
voltages (OSQP bit for bit, DAQP to rounding); anything else takes the full step.

The preparation's solve gets what the step budget leaves after the feedback step that came
before it (:meth:`~mecanum_mpc.controllers.budget.StepBudget.offline` with ``limited``), so
feedback and preparation together stay within the budget, like one plain step.

Why the feedback phase is what the latency goal is judged on: the time from a measurement to
its voltage is the feedback ``step`` only; the preparation runs while the plant integrates the
applied voltage. Both have to fit in one period together; the benchmarks report both and their
sum (``benchmarks/bench_lmpc.py --advance``).

What changes against the plain step: the rows of a re-linearised step are linearised at x̂_1
instead of the measured x_0 (the operating-point mode's threshold is 0.05 on the body velocity;
x̂_1 − x_0 is the one-step prediction error, far smaller), and the solve starts from another
point, so it stops elsewhere within OSQP's tolerance. The default closed loop does not call
this (``run_closed_loop(..., advance=False)``): its voltages are those of the plain step.

Not prepared (the function returns None and the next step is a plain one): a step that fell
back or was braked by the supervisor (no accepted plan to predict from), pose tracking (the
pose of the next sample is not predicted here), and an advance whose solve is not accurate
(it is dropped and the warm start it replaced restored).

An advance the step budget stopped (no time left when it returned: the feedback step before
it was late, e.g. preempted, so the preparation got ≈ nothing) is kept as a warm start only
(:meth:`~mecanum_mpc.controllers.lmpc.solve_chain.SolveChain.end_advance` with
``keep_iterate``): the next step keeps the rows it wrote and solves anew from its iterate.
Dropping it made that next step a plain one, re-linearised and started from the shifted plan:
on ``aggressive`` 50–60 ADMM iterations, 1.3–2.2 ms of thread CPU, the feedback phase's worst
steps (issue 11, measured at load 2–4). A starved advance costs its re-linearisation and
matrix update in the preparation phase, which the feedback after it then does not pay.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

from mecanum_mpc.controllers.base import ControlResult, FallbackKind
from mecanum_mpc.controllers.budget import MIN_SOLVER_TIME_S
from mecanum_mpc.signals import ReferencePreview

if TYPE_CHECKING:
    from mecanum_mpc.controllers.lmpc.controller import LinearMPC

__all__ = ["prepare_next"]


def prepare_next(
    ctrl: LinearMPC, result: ControlResult, preview: ReferencePreview
) -> ControlResult | None:
    """Solve the next step's QP at the predicted state (module docstring).

    Parameters
    ----------
    ctrl : the controller, right after ``result = ctrl.step(...)`` was applied
    result : that step's result
    preview : the next step's reference rows 0..N

    Returns
    -------
    The advance's ControlResult (its status, iterations and ``step_time_s``, the time the
    preparation took), or None when nothing was prepared.
    """
    chain = ctrl._chain
    x_pred = result.predicted_states
    if (
        ctrl.tracks_pose
        or result.fallback is not FallbackKind.NONE
        or x_pred is None
        or x_pred is not chain.x_pred  # not the plan the chain holds: not the last QP step
    ):
        chain.cancel_advance()
        ctrl._linearizer.release()
        return None
    if not isinstance(preview, ReferencePreview):
        raise ValueError(f"preview must be a ReferencePreview, got {type(preview).__name__}")
    # The channels of the predicted state: read back by the step as a measurement (K⁺·K = I).
    channels = ctrl.model.measured_channels(x_pred[1])
    kept = chain.begin_advance()
    budget, began = ctrl.budget, time.perf_counter()
    try:
        with budget.offline(limited=True, spent_s=result.step_time_s):
            step = type(ctrl).step.__wrapped__  # the QP step, without the supervisor
            advance = step(ctrl, float(preview.time_s[0]), channels, preview)
            # No time left now: the budget, not the solver, ended this advance.
            stopped = budget.solver_limit(began) <= MIN_SOLVER_TIME_S
    except BaseException:
        chain.abort_advance(kept)
        raise
    if chain.end_advance(advance, kept, keep_iterate=stopped):
        ctrl._linearizer.hold()
        return advance
    return None
