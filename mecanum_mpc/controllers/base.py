"""The controller interface every controller of the toolkit implements.

A controller is built once from an immutable configuration and then stepped:

    result = controller.step(t, measurement, preview)

It returns a :class:`ControlResult`. The closed loop never knows which controller it runs.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from mecanum_mpc.signals import Measurement, ReferencePreview


class SolverStatus(enum.Enum):
    """Outcome of one controller step."""

    SOLVED = "solved"  # optimal (or, for non-optimising controllers, computed normally)
    SOLVED_INACCURATE = "solved_inaccurate"  # solver accepted a low-accuracy solution
    MAX_ITER = "max_iter"  # iteration cap hit; fallback used
    INFEASIBLE = "infeasible"  # primal/dual infeasible; fallback used
    NUMERICAL_ERROR = "numerical_error"  # non-finite data or solver error; fallback used
    TIME_LIMIT = "time_limit"  # solver time budget exceeded; fallback used


class FallbackKind(enum.Enum):
    """What produced the voltages when the solver did not."""

    NONE = "none"  # the solver's own first input
    SHIFTED_PLAN = "shifted_plan"  # next input of the previous accepted plan, model-checked
    CAPPED_SOLVE = "capped_solve"  # first input of a solve stopped by its iteration or time
    # cap, model-checked (see controllers.fallback)
    SAFE_BRAKE = "safe_brake"  # documented braking law within the friction limit


class MeasurementStatus(enum.Enum):
    """What arrived of this step's measurement (as the supervisor judged it)."""

    VALID = "valid"  # every channel read and plausible
    PARTIAL = "partial"  # some channels lost, implausible or known faulty: predicted
    LOST = "lost"  # nothing usable arrived: the whole state predicted


class OperatingMode(enum.Enum):
    """How the controller is operating (see :mod:`~mecanum_mpc.controllers.supervision`)."""

    NORMAL = "normal"  # on the measured state
    PREDICTING = "predicting"  # some channels predicted by the model, within the bound
    DEGRADED = "degraded"  # a lost current sensor replaced by the model for good: goes on
    BRAKING = "braking"  # prediction bound exceeded: braking until measurements return
    STOPPING = "stopping"  # an unrecoverable fault detected: braking to rest, until reset


class SensorFault(enum.Enum):
    """A fault the supervisor detected from residuals against the model (latched)."""

    NONE = "none"
    STUCK_ENCODER = "stuck_encoder"
    DEAD_MOTOR = "dead_motor"
    CURRENT_SENSOR = "current_sensor"  # a current channel lost beyond the prediction bound


@dataclass(frozen=True)
class ControlResult:
    """What a controller returns each step.

    Attributes
    ----------
    voltages : ndarray, shape (3,)  [V]  commanded motor voltages, always within ±U_max
    status : solver outcome of this step
    solve_time_s : time inside the solver (the solver's own figure where it reports one) [s]
    step_time_s : wall time of the whole ``step`` call [s]
    iterations : solver iterations (0 for non-iterative controllers)
    fallback : what produced ``voltages``
    fallback_count : fallbacks since ``reset`` (cumulative)
    predicted_states : shape (N+1, 6) or None  [rad/s, A]
    predicted_inputs : shape (N, 3) or None  [V]
    predicted_friction_effort : shape (N, 3) or None  [-]  the constrained (peak) values
    planned_voltages : shape (3,) or None  [V]  the controller's own output before any guard or
        clip: the solver's first input, or the fallback's raw value. Checks of the voltage limit
        look here, since ``voltages`` is clipped by construction. ``None``: same as ``voltages``.
    measurement_status : what arrived of this step's measurement
    mode : how the controller operated this step
    detected_fault : the latched fault the supervisor detected (NONE if none)
    fault_wheel : its wheel, 0..2, or None
    """

    voltages: NDArray[np.float64]
    status: SolverStatus = SolverStatus.SOLVED
    solve_time_s: float = 0.0
    step_time_s: float = 0.0
    iterations: int = 0
    fallback: FallbackKind = FallbackKind.NONE
    fallback_count: int = 0
    predicted_states: NDArray[np.float64] | None = None
    predicted_inputs: NDArray[np.float64] | None = None
    predicted_friction_effort: NDArray[np.float64] | None = field(default=None)
    planned_voltages: NDArray[np.float64] | None = None
    measurement_status: MeasurementStatus = MeasurementStatus.VALID
    mode: OperatingMode = OperatingMode.NORMAL
    detected_fault: SensorFault = SensorFault.NONE
    fault_wheel: int | None = None


@runtime_checkable
class Controller(Protocol):
    """Interface of every controller.

    Optional methods, which wrappers and the closed loop look up with ``getattr``:
    ``set_load_torque(M_w)``, shape (n,) [N·m], the load torques the prediction uses (both
    MPCs; see :mod:`~mecanum_mpc.controllers.disturbance`), and :meth:`TractionAware.set_traction`.

    Attributes
    ----------
    sample_time_s : control period dt [s]
    horizon : N, the number of preview steps the controller wants (the preview has N+1 rows)
    """

    sample_time_s: float
    horizon: int

    def reset(self) -> None:
        """Forget all internal state (integrators, warm starts, counters)."""
        ...

    def step(
        self, time_s: float, measurement: Measurement, preview: ReferencePreview
    ) -> ControlResult:
        """Compute the voltages to hold over the next control period."""
        ...


@runtime_checkable
class TractionAware(Protocol):
    """A controller that takes the friction coefficient it assumes under each wheel (optional;
    the linearised MPC implements it, a traction estimator calls it)."""

    def set_traction(self, mu: NDArray[np.float64] | None) -> None:
        """μ_i assumed under each wheel, shape (n,) [-], finite and > 0 (``ValueError``
        otherwise), effective from the next step; ``None`` and ``reset()`` restore the
        platform's μ."""
        ...
