"""Measurement supervision shared by every controller: lost samples, sensor and driver faults.

Every controller's ``step`` is wrapped by :func:`supervised`, which hands the sample to the
controller's :class:`MeasurementSupervisor` first. The supervisor

1. refuses a bad ``time_s`` (not a finite number, or earlier than the previous step's) with a
   ``ValueError``: that is a caller's error, not sensor data;
2. judges each channel of the sample (ω_1..n, i_1..n): lost (marked so in
   :class:`~mecanum_mpc.signals.Measurement`, or non-finite in a raw array), implausible (beyond
   ten times what the motors can reach: |ω| > 10·U_max·k_n, |i| > 20·U_max/R_A), or known faulty
   (a stuck encoder); no sensor data makes a step raise;
3. predicts the unusable channels with the model from the last estimate and the voltages held
   since (one Radau IIA step of the 6-state model; for n >= 4 the exact ZOH step of the model
   linearised at the last estimate, see "Any n" below; a lost current is taken at its quasi-steady
   value (u − ω/k_n)/R_A at the estimated speed, which the electrical pole, ≈ −5450 1/s,
   makes exact to ~1e-3 A within each 10 ms period);
4. detects, from residuals against the model, a stuck encoder and a dead motor driver, and
5. chooses the :class:`~mecanum_mpc.controllers.base.OperatingMode`:

   - ``NORMAL``: the controller acts on the measured state;
   - ``PREDICTING``: some channels predicted, for at most ``max_prediction_steps`` samples in a
     row; the controller acts on the predicted state;
   - ``BRAKING``: a speed channel has been predicted for longer than that: the open-loop
     prediction is no longer trusted to track, so the robot brakes within the friction limit
     (:class:`~mecanum_mpc.controllers.fallback.SafeBrake` at the predicted state) until the
     channel returns, then goes back to normal control;
   - ``DEGRADED``: a current channel lost for longer than the bound: the quasi-steady model
     current replaces it for good (it is exact as long as the speeds are measured) and the
     controller goes on;
   - ``STOPPING``: a stuck encoder or a dead driver was detected (latched until ``reset``):
     the robot brakes to rest within the friction limit.

Why stop rather than go on with the other wheels. The robot has three wheels for three body
degrees of freedom (v_x, v_y, ω_R), with no redundancy. With one encoder stuck, the body
velocity follows from the two good encoders only through the model's dynamics (open loop in the
lost direction, biased by any payload, load or slip), so tracking would drift without bound;
with one driver dead, two wheel torques cannot produce an arbitrary body force, so the
reference cannot be followed at all. What is left is to stop, with the traction still in hand.

Detection: a stuck encoder and a dead driver, from residuals against the model, and for
n >= 4 the rigid-motion residual of the wheel speeds (:mod:`.supervision_detect`, where the
tests are argued).

Any n (n >= 4). The model's state is (ν, i), the sample's channels are (φ, i): the supervisor
keeps its estimate in channels and maps it to the model by least squares, ν = K⁺·φ
(:func:`~mecanum_mpc.kinematics.forward_kinematics`), and back by φ = K·ν (the channel-space
matrices of the stuck test are T·A_d·T⁺ and T·B_d, T = diag(K, I); exact, since responses to
voltages stay in range T). Prediction of lost channels is the exact zero-order-hold step of
the model linearised at the last estimate (the Radau step of :mod:`.discretization` is built
for the 6-state model); over one 10 ms period the only nonlinearity, the gyroscopic term,
changes by O(Δν²). A predicted speed is rigid by construction.

Braking. :class:`~mecanum_mpc.controllers.fallback.SafeBrake`, the MPCs' law, for any platform
(a = −ν/τ through the model's inverse dynamics, scaled until the quasi-steady effort is within
the bound, chosen among voltages within ±U_max), at the sample's estimate in the model's
coordinates: (φ, i) for the paper's robot, (ν, i) with ν = K⁺·φ for n >= 4.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

from mecanum_mpc.casadi_lock import builds_casadi
from mecanum_mpc.controllers.base import (
    ControlResult,
    FallbackKind,
    MeasurementStatus,
    OperatingMode,
    SensorFault,
    SolverStatus,
)
from mecanum_mpc.controllers.discretization import BufferedFunction, radau_step
from mecanum_mpc.controllers.fallback import SafeBrake
from mecanum_mpc.controllers.supervision_brake import read_channels
from mecanum_mpc.controllers.supervision_detect import FaultDetection
from mecanum_mpc.controllers.supervision_settings import SupervisionSettings
from mecanum_mpc.linear import Linearizer, discretize_zoh
from mecanum_mpc.model import Coordinates, PlatformModel
from mecanum_mpc.signals import Measurement, ReferencePreview

FloatArray = NDArray[np.float64]
_Step = TypeVar("_Step", bound=Callable[..., ControlResult])

# The rigid-motion residual of three wheels (always zero), one read-only array per process.
_NO_RESIDUAL = np.zeros(3)
_NO_RESIDUAL.setflags(write=False)

_RANK = {
    **{mode: rank for rank, mode in enumerate(OperatingMode)},
    **{status: rank for rank, status in enumerate(MeasurementStatus)},
}

__all__ = [
    "MeasurementSupervisor",
    "SupervisedSample",
    "SupervisionSettings",
    "supervised",
]


@dataclass(frozen=True, eq=False)
class SupervisedSample:
    """The supervisor's verdict on one sample.

    Attributes
    ----------
    measurement : the state the controller acts on, every channel valid (lost, implausible
        and faulty channels predicted)
    observed : what was usable of the sample (the other channels marked lost)
    status, mode, fault, fault_wheel : as reported in ControlResult
    rigid_motion_residual : φ − K·K⁺·φ of the usable measured speeds, shape (n,) [rad/s]:
        wheel speeds no rigid motion explains (slip or a faulty encoder); zeros for three
        wheels, NaN when a speed channel was unusable
    """

    measurement: Measurement
    observed: Measurement
    status: MeasurementStatus
    mode: OperatingMode
    fault: SensorFault
    fault_wheel: int | None
    rigid_motion_residual: FloatArray | None = None

    @property
    def brake(self) -> bool:
        """The controller must not act on this sample: brake instead."""
        return self.mode in (OperatingMode.BRAKING, OperatingMode.STOPPING)


class MeasurementSupervisor(FaultDetection):
    """Judges each sample, predicts what is missing, detects faults (module docstring).

    Parameters
    ----------
    model : the controller's model
    sample_time_s : control period [s]
    settings : bounds and thresholds

    Attributes
    ----------
    brake_steps : steps since ``reset`` in which it braked instead of the controller
    acting, acting_state : the sample the controller is to act on (the verdict's
        ``measurement``) and its channels (φ, i), shape (2n,), finite and read-only, from
        :meth:`begin` until :meth:`finish`: the supervised step reads the state from here
        instead of reading and checking the sample a second time
    """

    @builds_casadi
    def __init__(
        self,
        model: PlatformModel,
        sample_time_s: float,
        settings: SupervisionSettings | None = None,
    ) -> None:
        if not (math.isfinite(sample_time_s) and sample_time_s > 0.0):
            raise ValueError(f"sample_time_s must be a positive time in s, got {sample_time_s!r}")
        self.settings = SupervisionSettings() if settings is None else settings
        if not isinstance(self.settings, SupervisionSettings):
            raise ValueError(f"settings must be SupervisionSettings, got {settings!r}")
        self.model = model
        n = self.n_wheels = model.n_wheels
        self._n_channels = 2 * n
        c = model.motor_constants
        self._kn = np.broadcast_to(c.speed_constant_rad_per_vs, (n,)).astype(float)
        self._ra = np.broadcast_to(c.resistance_ohm, (n,)).astype(float)
        u_max = model.supply_voltage_v
        self._plausible = np.r_[10.0 * u_max * self._kn, 20.0 * u_max / self._ra]
        self._plausible_list = self._plausible.tolist()
        # Plain floats for the per-step dead-driver test (supervision_detect).
        self._dead_scales = (1.0 / (self._kn * self._ra)).tolist()
        self._ra_list = self._ra.tolist()
        self._dt = float(sample_time_s)
        self._linearizer = Linearizer(model)
        rest = discretize_zoh(
            self._linearizer(np.zeros(model.n_states), np.zeros(n)), sample_time_s
        )
        K = model.speed_matrix
        if model.coordinates is Coordinates.MOTOR_SPEEDS:
            self._to_model = self._to_channels = None
            self._step = BufferedFunction(radau_step(model, sample_time_s, 2))
            self._ad, self._bd = rest.Ad, rest.Bd
        else:  # channels (φ, i) = T·(ν, i), T = diag(K, I); back by least squares
            eye = np.eye(n)
            self._to_channels = np.block([[K, np.zeros((n, n))], [np.zeros((n, 3)), eye]])
            self._to_model = np.linalg.pinv(self._to_channels)
            self._step = None
            self._ad = self._to_channels @ rest.Ad @ self._to_model
            self._bd = self._to_channels @ rest.Bd
        # The residual's column j: what a unit error of wheel j alone leaves, (I − K·K⁺)·e_j.
        self._residual_map = np.eye(n) - K @ np.linalg.pinv(K)
        self._residual_norms = np.einsum("ij,ij->j", self._residual_map, self._residual_map)
        s = self.settings
        self._brake = SafeBrake(
            model, time_constant_s=s.brake_time_constant_s, effort_bound=s.brake_effort_bound
        )
        self.reset()

    def reset(self) -> None:
        """Forget the estimate, the held voltages, counters and latched faults."""
        s = self.settings
        self._time: float | None = None
        self._x: FloatArray | None = None  # last estimate
        n, nc = self.n_wheels, self._n_channels
        self._prev = [math.nan] * nc  # last readings, for the repeat tests
        self._dead_evidence = [0] * n
        self._u = np.zeros(n)  # voltages held since the last sample
        self._w = np.zeros(n)
        # No last good state after reset: a channel lost at once cannot be predicted.
        self._lost = np.full(nc, s.max_prediction_steps, dtype=np.int64)
        self._repeats = np.zeros(n, dtype=np.int64)
        # Whether _lost, _repeats may hold nonzero counts (the usual step then skips zeroing).
        self._any_lost = self._any_repeats = True
        # The last sample the controller acts on and its channels (finite, read-only).
        self.acting: Measurement | None = None
        self.acting_state: FloatArray | None = None
        self._response = np.zeros((n, nc))  # row j: model response during j's run
        self._u_run = np.zeros((n, n))  # row j: the voltages held when j's run began
        self._residual = np.zeros(n)
        self._fault = SensorFault.NONE
        self._fault_wheel: int | None = None
        self.brake_steps = 0

    # Per step ---------------------------------------------------------------------------
    def begin(
        self, time_s: float, measurement: Measurement | NDArray, load_torque: NDArray | None = None
    ) -> SupervisedSample:
        """Judge the sample at ``time_s`` [s] (see module docstring).

        Raises ``ValueError`` for a bad ``time_s`` or a measurement of the wrong type or shape,
        never for the values it carries.
        """
        advanced = self._check_time(time_s)
        n = self.n_wheels
        if type(measurement) is Measurement and measurement.n_wheels == n:
            # The usual sample: its channels once, its mask as a list (no copy needed).
            x, marked = measurement.state, measurement.valid.tolist()
        else:
            x, valid_array = read_channels(measurement, n)
            marked = valid_array.tolist()
        if load_torque is not None:
            self._w = np.asarray(load_torque, dtype=float)
        # 2n channels: plain floats are several times faster than numpy's small-array calls.
        xs = x.tolist()
        # Implausible channels count as lost; NaN compares False: lost as well.
        ok = [m and abs(a) <= b for m, a, b in zip(marked, xs, self._plausible_list, strict=True)]
        tol = self.settings.stuck_tolerance_rad_s
        same = [o and abs(a - b) <= tol for o, a, b in zip(ok, xs, self._prev, strict=True)]
        complete = all(ok)
        # A sample equal to the last in every channel (a held test input, a robot at rest)
        # is evidence of nothing: the detectors skip it.
        held = complete and all(same)
        fault = self._fault
        self._residual = self._rigid_residual(x, ok)
        if advanced and not held and fault is SensorFault.NONE:
            if any(same[:n]):
                self._detect_stuck(np.array(same[:n]), np.array(ok[:n]))
            elif self._any_repeats:
                self._repeats[:] = 0
                self._any_repeats = False
            self._detect_dead(xs, ok)
            fault = self._fault
        self._prev = xs
        if complete and fault is not SensorFault.STUCK_ENCODER:
            if self._any_lost:
                self._lost[:] = 0
                self._any_lost = False
            self._x = x
            if isinstance(measurement, Measurement):
                acting = measurement
            else:
                acting = Measurement(x[:n], x[n:])
            # The controller may take the checked channels from here (acting_state).
            x.setflags(write=False)
            self.acting, self.acting_state = acting, x
            mode = OperatingMode.NORMAL if fault is SensorFault.NONE else OperatingMode.STOPPING
            # The usual verdict, every step: without the frozen __init__'s setattr per field.
            sample = object.__new__(SupervisedSample)
            sample.__dict__.update(
                measurement=acting,
                observed=acting,
                status=MeasurementStatus.VALID,
                mode=mode,
                fault=fault,
                fault_wheel=self._fault_wheel,
                rigid_motion_residual=self._residual,
            )
            return sample
        return self._incomplete(x, np.array(ok))

    @property
    def rigid_motion_residual(self) -> FloatArray:
        """The last sample's rigid-motion residual, shape (n,) [rad/s]
        (:mod:`.supervision_detect`)."""
        return self._residual.copy()

    def _rigid_residual(self, x: FloatArray, valid: list[bool]) -> FloatArray:
        n = self.n_wheels
        if n == 3:
            return _NO_RESIDUAL  # three wheels: no rolling relation (read-only, shared)
        if not all(valid[:n]):
            return np.full(n, np.nan)
        return self._residual_map @ x[:n]

    def _incomplete(self, x: FloatArray, valid: NDArray[np.bool_]) -> SupervisedSample:
        """The verdict on a sample with unusable channels: predict them."""
        use = valid.copy()
        if self._fault is SensorFault.STUCK_ENCODER:
            use[self._fault_wheel] = False
        x_pred = self._predict() if self._x is not None else None
        estimate = self._estimate(x, use, x_pred)
        self._lost = np.where(use, 0, self._lost + 1)
        self._any_lost = True
        estimate.setflags(write=False)
        self._x = estimate
        complete = bool(use.all())
        n = self.n_wheels
        observed = Measurement(x[:n], x[n:], use)
        acting = Measurement(estimate[:n], estimate[n:])
        self.acting, self.acting_state = acting, estimate
        status = (
            MeasurementStatus.VALID
            if complete
            else MeasurementStatus.LOST
            if not use.any()
            else MeasurementStatus.PARTIAL
        )
        mode, fault, wheel = self._mode()
        return SupervisedSample(acting, observed, status, mode, fault, wheel, self._residual)

    def set_traction_scale(self, scale: NDArray) -> None:
        """μ_model/μ_assumed per wheel, shape (n,) [-]: the supervisor's brake bounds the effort
        against the traction the controller assumes (its ``set_traction``), as the
        controller's own fallback does."""
        self._brake.traction_scale = np.array(scale, dtype=float)

    def brake_voltages(self, sample: SupervisedSample) -> FloatArray:
        """Braking voltages within the friction limit at the sample's estimate [V], (n,).

        A dead driver's wheel is commanded 0 V, what it delivers anyway.
        """
        channels = sample.measurement.state
        state = channels if self._to_model is None else self._to_model @ channels
        u = self._brake.voltages(state, self._w)
        if self._fault is SensorFault.DEAD_MOTOR:
            u = u.copy()
            u[self._fault_wheel] = 0.0
        return u

    def finish(
        self, result: ControlResult, sample: SupervisedSample, start: float
    ) -> ControlResult:
        """Remember the voltages to be held and report the verdict in ``result``."""
        self._u = np.array(result.voltages, dtype=float)
        self.acting = None  # used up: a later direct call (prepare) reads its own channels
        # A wrapped controller (offset-free) may carry a verdict of its own: keep the worse.
        fault, wheel = sample.fault, sample.fault_wheel
        if fault is SensorFault.NONE:
            fault, wheel = result.detected_fault, result.fault_wheel
        # A shallow copy with six fields changed; dataclasses.replace costs ~20 µs per step.
        out = object.__new__(type(result))
        out.__dict__.update(result.__dict__)
        out.__dict__.update(
            fallback_count=result.fallback_count + self.brake_steps,
            measurement_status=_worse(sample.status, result.measurement_status),
            mode=_worse(sample.mode, result.mode),
            detected_fault=fault,
            fault_wheel=wheel,
            step_time_s=time.perf_counter() - start,
        )
        return out

    def braked(self, sample: SupervisedSample, fallback_count: int) -> ControlResult:
        """The result of a step in which the supervisor brakes instead of the controller."""
        self.brake_steps += 1
        u = self.brake_voltages(sample)
        return ControlResult(
            voltages=u,
            status=SolverStatus.SOLVED,
            fallback=FallbackKind.SAFE_BRAKE,
            fallback_count=fallback_count,
            planned_voltages=u,
        )

    # Pieces -----------------------------------------------------------------------------
    def _check_time(self, time_s: float) -> bool:
        """Validate ``time_s``; True when it is a new instant (later than the last step's)."""
        if type(time_s) is not float and (
            isinstance(time_s, bool)
            or not isinstance(time_s, int | float | np.floating | np.integer)
        ):
            raise ValueError(f"time_s must be a number of seconds, got {time_s!r}")
        t = float(time_s)
        if not math.isfinite(t):
            raise ValueError(f"time_s must be finite, got {t!r}")
        if self._time is not None and t < self._time:
            raise ValueError(
                f"time_s went backwards: {t!r} s after {self._time!r} s (reset() to start again)"
            )
        advanced = self._time is None or t > self._time
        self._time = t
        return advanced

    def _applied(self) -> FloatArray:
        """The voltages the model should assume were applied (0 on a dead driver's wheel)."""
        if self._fault is SensorFault.DEAD_MOTOR:
            u = self._u.copy()
            u[self._fault_wheel] = 0.0
            return u
        return self._u

    def _predict(self) -> FloatArray:
        if self._step is not None:
            x = self._step(self._x, self._applied(), self._w)[0]
        else:  # n >= 4: exact ZOH of the model linearised at the estimate, in model state
            x_model = self._to_model @ self._x
            u = self._applied()
            lin = discretize_zoh(self._linearizer(x_model, u, self._w), self._dt)
            x_next = lin.Ad @ x_model + lin.Bd @ u + lin.Bwd @ self._w + lin.cd
            x = self._to_channels @ x_next
        return x if np.isfinite(x).all() else self._x.copy()

    def _estimate(
        self, x: FloatArray, use: NDArray[np.bool_], x_pred: FloatArray | None
    ) -> FloatArray:
        if use.all():
            return x.copy()
        n = self.n_wheels
        if x_pred is None:  # nothing to predict from (just after reset): assume at rest
            x_pred = np.zeros(self._n_channels)
        est = np.where(use, x, x_pred)
        if n > 3 and not use[:n].all():
            # Lost speeds: the rigid motion that fits the usable ones and the prediction.
            est[:n] = self._rigid_fill(est[:n], use[:n])
        # Lost currents: their quasi-steady value at the estimated speed (module docstring).
        qs = (self._applied() - est[:n] / self._kn) / self._ra
        est[n:] = np.where(use[n:], x[n:], qs)
        return est

    def _rigid_fill(self, speeds: FloatArray, use: NDArray[np.bool_]) -> FloatArray:
        """Lost speeds of a redundant platform from the others by least squares, when the
        usable ones still fix ν (rank 3); the prediction otherwise."""
        K = self.model.speed_matrix
        if np.linalg.matrix_rank(K[use]) < 3:
            return speeds
        nu = np.linalg.lstsq(K[use], speeds[use], rcond=None)[0]
        return np.where(use, speeds, K @ nu)

    def _mode(self) -> tuple[OperatingMode, SensorFault, int | None]:
        bound = self.settings.max_prediction_steps
        if self._fault is not SensorFault.NONE:
            return OperatingMode.STOPPING, self._fault, self._fault_wheel
        n = self.n_wheels
        speeds, currents = self._lost[:n], self._lost[n:]
        if np.any(speeds > bound):
            return OperatingMode.BRAKING, SensorFault.NONE, None
        if np.any(currents > bound):
            wheel = int(np.argmax(currents > bound))
            mode = OperatingMode.PREDICTING if np.any(speeds > 0) else OperatingMode.DEGRADED
            return mode, SensorFault.CURRENT_SENSOR, wheel
        if np.any(self._lost > 0):
            return OperatingMode.PREDICTING, SensorFault.NONE, None
        return OperatingMode.NORMAL, SensorFault.NONE, None


def _worse(a: Any, b: Any) -> Any:
    """The worse of two modes (or two measurement statuses): the later in its enum."""
    if a is b:  # the usual case (NORMAL, VALID), without the enums' Python-level __hash__
        return a
    return a if _RANK[a] >= _RANK[b] else b


def supervised(step: _Step) -> _Step:
    """Wrap a controller's ``step(time_s, measurement, preview)`` with its ``supervisor``.

    The wrapped step receives a complete, finite :class:`Measurement` (lost channels
    predicted); in BRAKING and STOPPING it is not called and the supervisor brakes instead.
    The result carries the verdict (measurement status, mode, detected fault) and the wall
    time of the whole call. The controller needs a ``supervisor`` attribute and should call
    ``supervisor.reset()`` in its ``reset``; its ``load_torque`` (if any) is used to predict.
    """

    @functools.wraps(step)
    def wrapper(self: Any, time_s: float, measurement: Any, preview: Any) -> ControlResult:
        start = time.perf_counter()
        supervisor: MeasurementSupervisor = self.supervisor
        sample = supervisor.begin(time_s, measurement, getattr(self, "load_torque", None))
        if sample.brake:
            if not isinstance(preview, ReferencePreview):
                raise ValueError(
                    f"preview must be a ReferencePreview, got {type(preview).__name__}"
                )
            result = supervisor.braked(sample, getattr(self, "fallback_count", 0))
        else:
            result = step(self, time_s, sample.measurement, preview)
        return supervisor.finish(result, sample, start)

    return wrapper  # type: ignore[return-value]
