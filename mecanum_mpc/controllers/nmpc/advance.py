"""The RTI's next step prepared after the voltage is applied: a feedback/preparation split.

The real-time iteration linearises at the shifted previous solution w̄, which does not
depend on the new measurement; x0 enters the QP only through the residual of the initial-state
rows, affinely (checked once at construction, :func:`initial_rows`). So, as acados' RTI does,
everything but those rows can be done before the measurement arrives: :func:`prepare_next`,
called after ``step`` returned its voltage, evaluates the QP data at w̄ (the N Radau steps
and their sensitivities), updates and refactorises OSQP, and also solves that QP with the
state the plan predicts for the next sample, x̂_1 (as the advanced-step MPC of Zavala and
Biegler does for a whole NLP). The next ``step`` then writes the measured x0 into the initial
rows' bounds and solves from the prepared QP's solution: the QP it solves is the one the plain
step would build (the same w̄, the same data up to rounding), but its warm start differs from
a neighbouring QP's optimum only by the one-step prediction error, instead of starting from
Δ = 0 and the shifted duals. The RTI's worst steps (QPs that ran into the 100-iteration cap
on ``aggressive``) then need a few tens.

What changes against the plain step: nothing in the QP; the solve stops elsewhere within
OSQP's tolerance (where the plain step's QP hit the iteration cap, the split's is closer to the
QP's optimum). The default closed loop does not call this (``run_closed_loop(...,
advance=False)``). The latency from measurement to voltage is the feedback ``step``; the
benchmarks report the preparation and the sum per period beside it.

The prepared QP may run four times the per-QP iteration cap
(:data:`~mecanum_mpc.controllers.nmpc.rti.PREPARE_ITERATION_FACTOR`; with twice, 5 feedback
QPs on ``aggressive`` still hit the cap, with four none did), within what the step budget
leaves after the feedback step before it, so that both phases together stay within the budget.

Not prepared (returns None; the next step is the plain one): IPOPT, pose tracking, a step that
fell back or was braked by the supervisor, an OCP whose data depend on x0 elsewhere. A prepared
QP that failed (not finite, infeasible, a numerical error) is dropped; a capped or
time-limited one is kept, as only a warm start: the feedback QP is solved anew. A prepared QP
is used only by the very next iterate with the same w̄ and the same parameters but x0 (same
preview, last voltage, load and μ).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from mecanum_mpc.controllers.base import ControlResult, FallbackKind
from mecanum_mpc.signals import ReferencePreview

if TYPE_CHECKING:
    from mecanum_mpc.controllers.nmpc.controller import NonlinearMPC

__all__ = ["initial_rows", "prepare_next"]

FloatArray = NDArray[np.float64]


def initial_rows(
    data: Callable[[FloatArray], tuple[FloatArray, FloatArray, FloatArray]],
    nx: int,
    rng: np.random.Generator,
) -> tuple[bool, NDArray[np.intp], FloatArray]:
    """Where the measured state enters the RTI's QP data, identified and checked once.

    The initial-value embedding puts x0 only into the residual of the initial-state rows,
    affinely (g_init = x_0(w) − x0 in the OCP's scaling); the gradient, the constraint
    Jacobian and every other residual are those of w̄ alone. Identified from the data at
    x0 = 0 and at unit steps, then checked at a random x0.

    Parameters
    ----------
    data : x0 (nx,) -> (gradient, Jacobian values, residual g) of the QP at a fixed (w̄, p)
    nx : the size of x0
    rng : for the check's x0

    Returns
    -------
    (whether the structure holds, the rows x0 reaches (r,), ∂g_rows/∂x0 (r, nx))
    """
    grad0, a0, g0 = data(np.zeros(nx))
    cols = np.stack([data(np.eye(nx)[j])[2] - g0 for j in range(nx)], axis=1)
    rows = np.flatnonzero(np.any(cols != 0.0, axis=1))
    x_test = rng.standard_normal(nx) * 10.0
    grad1, a1, g1 = data(x_test)
    scale = 1.0 + float(np.abs(g1).max())
    holds = bool(
        np.array_equal(grad0, grad1)
        and np.array_equal(a0, a1)
        and np.allclose(g1, g0 + cols @ x_test, rtol=1e-12, atol=1e-12 * scale)
    )
    return holds, rows, cols[rows]


def prepare_next(
    ctrl: NonlinearMPC, result: ControlResult, preview: ReferencePreview
) -> ControlResult | None:
    """Prepare the next RTI step's QP at the predicted state (module docstring).

    Parameters
    ----------
    ctrl : the controller, right after ``result = ctrl.step(...)`` was applied
    result : that step's result
    preview : the next step's reference rows 0..N

    Returns
    -------
    The prepared QP's solve as a ControlResult (status, iterations, ``step_time_s`` the time
    the preparation took, the voltage its plan would apply), or None when nothing was prepared.
    """
    start = time.perf_counter()
    chain = ctrl._chain
    rti = chain.rti
    if rti is None:
        return None
    if (
        ctrl.ocp.pose
        or not rti.can_advance
        or result.fallback is not FallbackKind.NONE
        or result.predicted_states is None
        or result.predicted_inputs is not chain.plan  # not the plan the chain holds
        or chain.w_guess is None
    ):
        rti.drop_advance()
        return None
    if not isinstance(preview, ReferencePreview):
        raise ValueError(f"preview must be a ReferencePreview, got {type(preview).__name__}")
    # The channels of the predicted state: read back as a measurement (K⁺·K = I).
    channels = ctrl.model.measured_channels(result.predicted_states[1])
    _, p, guess = ctrl._problem(channels, preview)
    res = rti.prepare(
        guess,
        p,
        chain.lam_g,
        time_limit_s=ctrl.budget.solver_limit(start, spent_s=result.step_time_s),
    )
    planned = ctrl.ocp.inputs(res.w)[0]
    return ControlResult(
        voltages=chain.guard(planned),
        status=res.status,
        solve_time_s=res.solve_time_s,
        step_time_s=time.perf_counter() - start,
        iterations=res.iterations,
        planned_voltages=planned,
    )
