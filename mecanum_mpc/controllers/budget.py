"""The wall-clock budget of a controller step (:attr:`MPCTuning.step_budget`).

Each MPC hands the solver what is left of the budget when the solver starts (OSQP
``time_limit``, IPOPT ``max_wall_time``), less a reserve for what follows the solve (unpacking,
the model check of :mod:`~mecanum_mpc.controllers.fallback`, the result record). A solve the
budget stops is reported ``TIME_LIMIT`` and goes through the checked fallback.

A setting that cannot run in real time (a horizon of thousands of steps, a period of a
fraction of a millisecond) is not silent: when most of the warm-up steps after construction or
``reset`` (steps 1..``WARMUP_STEPS``; step 0 carries the cold start) overran the budget or were
stopped by it, the controller issues one :class:`RealTimeWarning`.

Preparation. A controller's ``prepare`` (the solve of step 0's problem before the clock
starts, after construction or ``reset``) runs inside :meth:`StepBudget.offline`: its solver
gets :data:`PREPARE_LIMIT_S` instead of the step's budget, and it is not counted as a step.
"""

from __future__ import annotations

import contextlib
import time
import warnings
from collections.abc import Iterator

WARMUP_STEPS = 5
"""Steps after step 0 that decide whether a setting runs in real time [-]."""

MIN_SOLVER_TIME_S = 1e-5
"""The smallest time limit handed to a solver [s]: a limit ≤ 0 would mean "no limit"."""


PREPARE_LIMIT_S = 10.0
"""The solver's time limit while a controller prepares step 0 before the clock starts [s]: no
step budget applies there, but a setting that cannot converge must not hang the caller."""


class RealTimeWarning(RuntimeWarning):
    """A controller's warm-up steps do not fit its step budget."""


class StepBudget:
    """Budget bookkeeping of one controller.

    Parameters
    ----------
    budget_s : the wall-clock budget of one step [s]
    reserve_s : time kept back from the solver for the work after it [s]
    label : the controller's name in the warning
    """

    def __init__(self, budget_s: float, reserve_s: float, label: str) -> None:
        if not (budget_s > 0.0 and 0.0 <= reserve_s < budget_s):
            raise ValueError(
                f"the step budget must be > 0 and exceed the reserve, got {budget_s!r} s "
                f"and {reserve_s!r} s"
            )
        self.budget_s = budget_s
        self.reserve_s = reserve_s
        self.label = label
        self.warned = False
        self._offline = False
        self._offline_limited = False
        self._offline_spent = 0.0
        self.reset()

    def reset(self) -> None:
        """Start a new warm-up (after construction or ``reset``)."""
        self._steps = 0
        self._overruns = 0

    def solver_limit(self, start: float, spent_s: float = 0.0) -> float:
        """What the solver may use when it starts now, for a step that began at ``start``
        (``time.perf_counter()``) [s]; ``spent_s``: time of the period already used before
        ``start`` (a preparation phase after the feedback step) [s]."""
        if self._offline and not self._offline_limited:
            return PREPARE_LIMIT_S
        spent = spent_s + self._offline_spent
        left = self.budget_s - spent - (time.perf_counter() - start) - self.reserve_s
        return max(left, MIN_SOLVER_TIME_S)

    @contextlib.contextmanager
    def offline(self, *, limited: bool = False, spent_s: float = 0.0) -> Iterator[None]:
        """Within it, :meth:`record` counts nothing and solves are not held to the step budget
        (:data:`PREPARE_LIMIT_S`): the preparation of step 0 before the clock starts.

        ``limited``: solves get what the step budget leaves after ``spent_s`` [s] (a
        preparation phase inside the period after a feedback step of ``spent_s``, such as
        ``LinearMPC.prepare_next``), still not counted as steps.
        """
        self._offline, self._offline_limited = True, limited
        self._offline_spent = spent_s if limited else 0.0
        try:
            yield
        finally:
            self._offline = self._offline_limited = False
            self._offline_spent = 0.0

    def record(self, step_time_s: float, *, stopped: bool) -> None:
        """Count one step; ``stopped``: the budget stopped its solver."""
        if self._offline:
            return
        k = self._steps
        self._steps += 1
        if k == 0 or k > WARMUP_STEPS:
            return
        if stopped or step_time_s > self.budget_s:
            self._overruns += 1
        if k == WARMUP_STEPS and 2 * self._overruns > WARMUP_STEPS and not self.warned:
            self.warned = True
            warnings.warn(
                f"{self.label}: {self._overruns} of the first {WARMUP_STEPS} warm steps overran "
                f"or were stopped by the step budget of {self.budget_s * 1e3:.3g} ms; this "
                "setting cannot run in real time (shorter horizon, longer period or a larger "
                "step_budget_s)",
                RealTimeWarning,
                stacklevel=3,
            )
