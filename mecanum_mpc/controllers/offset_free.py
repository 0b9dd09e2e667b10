"""Offset-free control: any controller behind the load-torque Kalman filter.

:class:`OffsetFreeController` is itself a :class:`~mecanum_mpc.controllers.base.Controller`.
Each step it feeds the new measurement and the voltages held over the last period to a
:class:`~mecanum_mpc.estimator.LoadTorqueEstimator`, hands the filtered state to the inner
controller, and, when the inner controller takes a disturbance (it has
``set_load_torque(M_w)``, as both MPCs do), the estimated load torques too. The MPCs then
predict with the load they are actually pushing against, and their steady-state target
(voltages and currents that hold the reference) includes it: under a constant unknown load or
payload they settle without offset, the classic disturbance-model argument (Muske & Badgwell
2002, Pannocchia & Rawlings 2003): at a steady state of the closed loop the estimator's
innovation is zero, so the model with M̂_w reproduces the plant's speeds, and the MPC's
steady state tracks the reference exactly in that model.

Lost samples and sensor faults. The wrapper runs its own
:class:`~mecanum_mpc.controllers.supervision.MeasurementSupervisor` on the raw sample: the
filter is corrected only with the channels that arrived (and not with a channel found faulty),
and while the supervisor brakes (prediction bound exceeded, or a stuck encoder or dead driver
detected) the inner controller is not asked; the filter still runs so that it stays in step.

Any n. The filter's per-wheel loads for n >= 4 are the minimum-norm ones of the observable
generalised load (:mod:`~mecanum_mpc.estimator`): the inner controller predicts the same body
motion with them as with the true loads. The state handed on is the estimate's channels
(φ̂ = K·ν̂, î), the shape of a measurement of that platform.

Preparation (issue 11). :meth:`OffsetFreeController.prepare` forwards the inner controller's
``prepare`` after handing it the load step 0 will hand it: the filter's update with the
expected sample is computed without changing the filter
(:meth:`~mecanum_mpc.estimator.LoadTorqueEstimator.peek_update`), its bounded M̂_w set with
``set_load_torque``, and its estimated channels are the expected measurement. Step 0 then meets
the prepared problem itself (for the LMPC: the same QP data, its solve reused).
``prepare_next`` (the feedback/preparation split, ``run_closed_loop(advance=True)``) is *not*
forwarded: the inner controller would prepare the next step with this step's M̂_w, but the
next step's filter update changes M̂_w, the QP's load input (the affine term, the feed-forward
and the terminal steady state), so the prepared problem is not the one the next step solves.
The wrapper has no ``prepare_next``; with ``advance=True`` its steps are plain ones.
"""

from __future__ import annotations

import time

import numpy as np
from numpy.typing import NDArray

from mecanum_mpc.controllers.base import Controller, ControlResult
from mecanum_mpc.controllers.supervision import MeasurementSupervisor
from mecanum_mpc.controllers.supervision_settings import SupervisionSettings
from mecanum_mpc.estimator import LoadTorqueEstimator, StateEstimate
from mecanum_mpc.signals import Measurement, ReferencePreview


class OffsetFreeController:
    """``controller`` driven by the estimates of ``estimator`` (see module docstring).

    Parameters
    ----------
    controller : any controller; it receives M̂_w if it has ``set_load_torque``
    estimator : the filter, with the controller's sample time
    max_load_torque_nm : bound on each |M̂_w| handed to the controller [N·m], None = none.
        The filter explains every mismatch as a load torque, wheel slip included: on a floor
        far more slippery than the controller believes, the estimate ran to ±16 N·m (more
        than the 8.7 N·m stall torque at the wheel) within three steps, and the MPC then
        demanded ten times the available traction to overcome a load that was not there.
        The default 1 N·m is twice the largest load the offset-free tests use, about 11 % of
        the wheel stall torque; with it the same run peaked at 1.7 instead of 10, and runs
        without slip do not reach the bound.
    supervision : lost samples and sensor faults (module docstring)

    Attributes
    ----------
    last_estimate : the estimate used in the last step (None before the first)
    clamped_steps : steps since ``reset`` in which the bound cut the estimate
    """

    def __init__(
        self,
        controller: Controller,
        estimator: LoadTorqueEstimator,
        *,
        max_load_torque_nm: float | None = 1.0,
        supervision: SupervisionSettings | None = None,
    ) -> None:
        if max_load_torque_nm is not None and not (
            np.isfinite(max_load_torque_nm) and max_load_torque_nm > 0.0
        ):
            raise ValueError(f"max_load_torque_nm must be > 0 or None, got {max_load_torque_nm!r}")
        self.max_load_torque_nm = max_load_torque_nm
        if not np.isclose(estimator.sample_time_s, controller.sample_time_s):
            raise ValueError(
                f"estimator sample time {estimator.sample_time_s} s differs from the "
                f"controller's {controller.sample_time_s} s"
            )
        self.controller = controller
        self.estimator = estimator
        self.sample_time_s = controller.sample_time_s
        self.horizon = controller.horizon
        self.name = f"{getattr(controller, 'name', type(controller).__name__)}+ekf"
        self._takes_load = callable(getattr(controller, "set_load_torque", None))
        self.supervisor = MeasurementSupervisor(estimator.model, self.sample_time_s, supervision)
        self.reset()

    def reset(self) -> None:
        """Reset the inner controller and the filter."""
        self.controller.reset()
        self.estimator.reset()
        self._held = np.zeros(self.estimator.model.n_wheels)
        self.last_estimate: StateEstimate | None = None
        self.clamped_steps = 0
        self.supervisor.reset()

    def step(
        self, time_s: float, measurement: Measurement, preview: ReferencePreview
    ) -> ControlResult:
        """Supervise, filter, then let the inner controller act on the estimate."""
        start = time.perf_counter()
        sample = self.supervisor.begin(time_s, measurement, self.estimator.estimate[1])
        estimate = self.estimator.update(sample.observed, self._held)
        self.last_estimate = estimate
        if sample.brake:
            inner = getattr(self.controller, "fallback_count", 0)
            result = self.supervisor.braked(sample, inner)
            self._held = np.asarray(result.voltages, dtype=float)
            return self.supervisor.finish(result, sample, start)
        if self._takes_load:
            self.clamped_steps += int(self._hand_load(estimate.load_torque))
        result = self.controller.step(time_s, estimate.measurement, preview)
        self._held = np.asarray(result.voltages, dtype=float)
        return self.supervisor.finish(result, sample, start)

    def prepare(
        self, preview: ReferencePreview, measurement: Measurement | NDArray | None = None
    ) -> ControlResult | None:
        """Prepare the inner controller's step 0 for the estimate step 0 will hand it.

        Called after ``reset`` before the clock starts (``run_closed_loop``). The filter's
        update with ``measurement`` and the voltages held so far is computed without changing
        the filter; its bounded load torques are set on the inner controller and its estimated
        channels passed to the inner ``prepare`` as the expected measurement (module
        docstring). Nothing else changes: the filter, the supervisor and the counters stay as
        they were, and step 0 repeats the same update.

        Parameters
        ----------
        preview : the reference rows 0..N of step 0
        measurement : the expected step-0 sample, a :class:`Measurement` or its channels
            (φ, i), shape (2n,)  [rad/s, A]; None: at rest

        Returns
        -------
        The inner ``prepare``'s result, or None when the inner controller has no ``prepare``

        Raises
        ------
        ValueError : a measurement of the wrong type or shape
        """
        inner = getattr(self.controller, "prepare", None)
        if inner is None:
            return None
        sample = self._expected_sample(measurement)
        estimate = self.estimator.peek_update(sample, self._held)
        if self._takes_load:
            self._hand_load(estimate.load_torque)
        return inner(preview, estimate.measurement)

    def _hand_load(self, load: NDArray) -> bool:
        """Set the load torques on the inner controller, bounded; True if the bound cut them."""
        clamped = False
        if self.max_load_torque_nm is not None:
            bound = self.max_load_torque_nm
            clamped = bool(np.any(np.abs(load) > bound))
            load = np.clip(load, -bound, bound)
        self.controller.set_load_torque(load)
        return clamped

    def _expected_sample(self, measurement: Measurement | NDArray | None) -> Measurement:
        """``measurement`` as a Measurement of the filter's platform (None: at rest)."""
        n = self.estimator.model.n_wheels
        if isinstance(measurement, Measurement):
            return measurement
        x = np.zeros(2 * n) if measurement is None else np.asarray(measurement, dtype=float)
        if x.shape != (2 * n,):
            raise ValueError(
                f"measurement must be a Measurement or {2 * n} channels (φ, i), got shape {x.shape}"
            )
        return Measurement(motor_speeds=x[:n], currents=x[n:])
