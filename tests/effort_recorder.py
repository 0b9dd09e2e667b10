"""A closed-loop pass-through that records an MPC's results, for the deferred-effort tests.

The effort of an accepted step is computed when it is read; these tests compare reading it at
once with reading it after the run, so the recorder changes the traction (part of what the
effort is evaluated at) partway and, if asked, reads each effort as soon as the step returns.
"""

from __future__ import annotations

import numpy as np

from mecanum_mpc.controllers.base import ControlResult

TRACTION_AFTER_CHANGE = np.array([0.3, 0.25, 0.35])


class EffortRecorder:
    """Passes the closed loop's steps to ``ctrl``, keeps its results, and sets the traction
    to :data:`TRACTION_AFTER_CHANGE` before step ``change_at``; reads each effort at once if
    ``read_at_once``."""

    def __init__(self, ctrl, read_at_once: bool, change_at: int) -> None:
        self.inner, self.read_at_once, self.change_at = ctrl, read_at_once, change_at
        self.sample_time_s, self.horizon = ctrl.sample_time_s, ctrl.horizon
        self.results: list[ControlResult] = []
        self.efforts: list[np.ndarray] = []

    def reset(self) -> None:
        self.inner.reset()

    def step(self, time_s, measurement, preview):
        if len(self.results) == self.change_at:
            self.inner.set_traction(TRACTION_AFTER_CHANGE.copy())
        r = self.inner.step(time_s, measurement, preview)
        self.results.append(r)
        if self.read_at_once:
            self.efforts.append(r.predicted_friction_effort)
        return r
