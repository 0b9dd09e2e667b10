"""The controller interface every controller of the toolkit implements.

A controller is built once from an immutable configuration and then stepped:

    result = controller.step(t, measurement, preview)

It returns a :class:`ControlResult`. The closed loop never knows which controller it runs.
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from dataclasses import MISSING, dataclass, field, fields
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from mecanum_mpc.signals import Measurement, ReferencePreview

if TYPE_CHECKING:
    from mecanum_mpc.traction import TractionEstimate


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
    predicted_friction_effort : shape (N, 3) or None  [-]  the constrained (peak) values (the
        LMPC's is computed when first read: :class:`DeferredEffortResult`)
    planned_voltages : shape (3,) or None  [V]  the controller's own output before any guard or
        clip: the solver's first input, or the fallback's raw value. Checks of the voltage limit
        look here, since ``voltages`` is clipped by construction. ``None``: same as ``voltages``.
    measurement_status : what arrived of this step's measurement
    mode : how the controller operated this step
    detected_fault : the latched fault the supervisor detected (NONE if none)
    fault_wheel : its wheel, 0..2, or None
    traction : the traction estimate behind this step's friction bound (μ̂, confidence, slip
        flags; :class:`~mecanum_mpc.traction.TractionEstimate`), None without adaptive traction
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
    traction: TractionEstimate | None = None

    @classmethod
    def assemble(cls, **values: Any) -> ControlResult:
        """A result from fields already checked by the controller, every other field at its
        default: the same record as ``cls(**values)``, without the frozen ``__init__``'s
        per-field ``object.__setattr__`` (~5 µs per step). A per-step path only."""
        out = object.__new__(cls)
        out.__dict__.update(_RESULT_DEFAULTS)
        out.__dict__.update(values)
        return out


_RESULT_DEFAULTS = {f.name: f.default for f in fields(ControlResult) if f.default is not MISSING}
_UNSET = object()


class _OnFirstRead:
    """A field of :class:`DeferredEffortResult` computed on first read: its value is kept in
    the record's ``__dict__`` under ``key``, made by the callable stored under ``key + "_of"``
    (popped once used)."""

    def __init__(self, key: str) -> None:
        self.key, self.maker = key, key + "_of"

    def __get__(self, obj: Any, owner: type | None = None) -> Any:
        if obj is None:
            return self
        d = obj.__dict__
        value = d.get(self.key, _UNSET)
        if value is _UNSET:
            value = d[self.key] = d.pop(self.maker)()
        return value

    def __set__(self, obj: Any, value: NDArray[np.float64] | None) -> None:
        # Only the dataclass __init__ (dataclasses.replace) sets it, via object.__setattr__.
        obj.__dict__[self.key] = value


class DeferredEffortResult(ControlResult):
    """A :class:`ControlResult` whose ``predicted_friction_effort`` (and, if the controller
    defers them too, ``predicted_states``) is computed on first access.

    The effort of a plan is a diagnostic (~15–35 µs per step at N = 25), and the condensed
    LMPC's planned states are one product with its (nx·(N+1)) × (n·N) prediction matrix that
    only a later step or a reader needs: a caller that reads them gets exactly what the eager
    record holds, computed then from a snapshot the controller took at the step
    (:meth:`deferred`); a caller that does not never pays for it. Equality, ``repr``,
    ``dataclasses.replace``/``asdict`` and pickling see the computed values.
    """

    @classmethod
    def deferred(
        cls,
        effort: Callable[[], NDArray[np.float64]],
        *,
        states: Callable[[], NDArray[np.float64]] | None = None,
        **values: Any,
    ) -> ControlResult:
        """A result with ``values`` and the effort ``effort()`` (evaluated once, on access);
        with ``states``, ``predicted_states`` is ``states()`` (on access; the callable should
        return the same object on every call, as the controller's own copy of the plan)."""
        out = cls.assemble(**values)
        d = out.__dict__
        d.pop("predicted_friction_effort", None)
        d["_effort_of"] = effort
        if states is None:
            d["_states"] = d.pop("predicted_states", None)
        else:
            d.pop("predicted_states", None)
            d["_states_of"] = states
        return out

    predicted_friction_effort = _OnFirstRead("_effort")
    predicted_states = _OnFirstRead("_states")

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_effort"] = self.predicted_friction_effort
        state["_states"] = self.predicted_states
        state.pop("_effort_of", None)
        state.pop("_states_of", None)
        return state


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
