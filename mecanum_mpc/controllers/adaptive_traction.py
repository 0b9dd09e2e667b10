"""Adaptive friction bounds: any controller that takes ``set_traction`` behind a traction estimator.

:class:`AdaptiveTractionController` is itself a :class:`~mecanum_mpc.controllers.base.Controller`
(composition, like :class:`~mecanum_mpc.controllers.offset_free.OffsetFreeController`). Each
step it

1. hands the raw measurement and the voltages held over the last period to a
   :class:`~mecanum_mpc.traction.TractionEstimator`, which finds the wheels that slipped and
   updates μ̂ under each wheel;
2. tells the load-torque filter of an offset-free inner controller which wheels slip, so that
   the filter stops reading slip as load (:meth:`LoadTorqueEstimator.set_slipping`), and takes
   that filter's load estimate off the wheels' measured contact forces;
3. calls the MPC's ``set_traction(μ̂)`` (effective for this step's solve) and steps the inner
   controller; the result carries the estimate (``ControlResult.traction``, its ``bound`` the
   one handed on), which the closed loop logs (μ̂, confidence, slip flags and the force
   bound per wheel).

The floor prior (``TractionTuning.floor_prior``). The estimate carries a ceiling per wheel
(``TractionEstimate.floor_prior``: what another wheel's slip measured, under a wheel that had
proven less); the bound handed on is the lower of it and the estimate's bound.

The cautious launch on demand (``TractionTuning.launch_on_demand``). The estimate carries a
cap per wheel (``TractionEstimate.launch_bound``, :mod:`mecanum_mpc.traction`). The wrapper
forecasts what each wheel is asked over the coming interval from the last plan (row 1 of its
``predicted_friction_effort`` times the bound it was solved under; at step 0 the prepared
plan's row 0, or for a plan without efforts, the RTI's prepared one, the model's quasi-steady
effort of its first voltages) and hands the cap on instead of the bound under a wheel asked
more than its cap. No forecast (no plan, a fallback, a plan riding its bound, or a bound
just changed, which moves the demand between the wheels) caps every wheel in its launch.
So a demand that rises by less than the cap's margin per sample meets the plain MPC's
problem (the same voltages, to the bit), and a sudden one is held to what the wheel has
proven plus that margin.

The inner controller is the MPC itself or an :class:`OffsetFreeController` around one (the
wrapper reaches the MPC through it). A controller without ``set_traction`` (the PI baseline
has no friction constraint) is refused at construction with a ``ValueError``.

Preparation (issue 11). :meth:`AdaptiveTractionController.prepare`, called after ``reset``
before the clock starts (``run_closed_loop``), hands on the bound step 0 will hand on, then
forwards the inner ``prepare``: the estimator's first update after ``reset`` has no interval
to evaluate and returns its held estimate (the platform's μ, or the cautious-launch bounds,
no wheel slipping), which is :attr:`TractionEstimator.last_estimate` already; so the bound is
set and the offset-free filter told that no wheel slips before the inner controller prepares,
and step 0 meets the prepared problem (the bound unchanged: no rows rewritten). Under the
on-demand launch the prepared plan is step 0's forecast: where it asks a wheel for more than
its cap, the cap is handed on and step 0 prepared again under it (before the clock), so that
step 0 meets that problem. Without ``prepare`` step 0 has no forecast and caps every wheel in
its launch (so a prepared and an unprepared closed loop differ there, by design).
``prepare_next`` is *not* forwarded: the next step's estimator update may change the bound
(a slip found, a μ̂ moved), and so the QP's friction rows, after the inner controller prepared
the next step with the old ones; and around an offset-free controller the load input changes
as well (:mod:`~mecanum_mpc.controllers.offset_free`). The wrapper has no ``prepare_next``;
with ``advance=True`` its steps are plain ones.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from mecanum_mpc.controllers.base import Controller, ControlResult
from mecanum_mpc.controllers.offset_free import OffsetFreeController
from mecanum_mpc.model import Coordinates
from mecanum_mpc.signals import Measurement, ReferencePreview
from mecanum_mpc.traction import TractionEstimate, TractionEstimator

_SATURATED = 0.98  # a planned friction effort this close to the bound rides it [-]


def traction_setter(controller: Controller) -> Callable[[np.ndarray], None]:
    """The ``set_traction`` of ``controller``, looking through an offset-free wrapper.

    Raises ValueError naming the controller when there is none.
    """
    inner = controller
    while True:
        setter = getattr(inner, "set_traction", None)
        if callable(setter):
            return setter
        if isinstance(inner, OffsetFreeController):
            inner = inner.controller
            continue
        name = getattr(inner, "name", type(inner).__name__)
        raise ValueError(
            f"adaptive traction needs a controller with set_traction (the MPCs); {name} has "
            "no friction bound to adapt"
        )


class AdaptiveTractionController:
    """``controller`` with its friction bound set each step from ``estimator`` (module doc).

    Parameters
    ----------
    controller : an MPC (``set_traction``), or an OffsetFreeController around one
    estimator : the traction estimator, with the controller's sample time

    Attributes
    ----------
    last_traction : the estimate used in the last step (None before the first)
    slip_steps : steps since ``reset`` in which the estimator found some wheel slipping
    """

    def __init__(self, controller: Controller, estimator: TractionEstimator) -> None:
        if not isinstance(estimator, TractionEstimator):
            raise ValueError(f"estimator must be a TractionEstimator, got {estimator!r}")
        if not np.isclose(estimator.sample_time_s, controller.sample_time_s):
            raise ValueError(
                f"estimator sample time {estimator.sample_time_s} s differs from the "
                f"controller's {controller.sample_time_s} s"
            )
        self._set_traction = traction_setter(controller)
        self.controller = controller
        self.estimator = estimator
        self.sample_time_s = controller.sample_time_s
        self.horizon = controller.horizon
        self.name = f"{getattr(controller, 'name', type(controller).__name__)}+traction"
        self._filter = (
            controller.estimator if isinstance(controller, OffsetFreeController) else None
        )
        self.reset()

    @property
    def fallback_count(self) -> int:
        """The inner controller's fallbacks since reset."""
        return int(getattr(self.controller, "fallback_count", 0))

    def reset(self) -> None:
        """Reset the inner controller and the estimator."""
        self.controller.reset()
        self.estimator.reset()
        self._held = np.zeros(self.estimator.n_wheels)
        self.last_traction: TractionEstimate | None = None
        self.slip_steps = 0
        self._handed: np.ndarray | None = None  # the bound last handed on (reset restores μ)
        # What the last plan asks of each wheel over the coming interval, |F|/N [-] (inf:
        # unknown), for the on-demand launch.
        self._forecast = np.full(self.estimator.n_wheels, np.inf)
        self._estimated: np.ndarray | None = None  # the estimator's bound at the last step

    def step(
        self, time_s: float, measurement: Measurement, preview: ReferencePreview
    ) -> ControlResult:
        """Estimate the traction, pass the bound on, then let the inner controller act."""
        start = time.perf_counter()
        loads = None if self._filter is None else self._filter.estimate[1]
        estimate = self.estimator.update(time_s, measurement, self._held, loads)
        self.slip_steps += int(estimate.slipping.any())
        if self._filter is not None:
            self._filter.set_slipping(estimate.slipping)
        estimate = self._hand_bound(estimate)
        self.last_traction = estimate
        result = self.controller.step(time_s, measurement, preview)
        self._held = np.asarray(result.voltages, dtype=float)
        self._forecast = self._asked(result, row=1, launching=estimate.launch_bound)
        return _with_traction(result, time.perf_counter() - start, estimate)

    def prepare(
        self, preview: ReferencePreview, measurement: Measurement | NDArray | None = None
    ) -> ControlResult | None:
        """Prepare the inner controller's step 0 under the bound step 0 will set.

        For the step right after ``reset`` (module docstring): the estimator's held estimate
        (what its first update returns) gives the bound and the slip flags, handed on as
        :meth:`step` does; then the inner ``prepare`` runs, and under the on-demand launch a
        second time under the caps its plan calls for (module docstring). The estimator is
        not updated.

        Parameters
        ----------
        preview : the reference rows 0..N of step 0
        measurement : the expected step-0 sample, a :class:`Measurement` or its channels
            (φ, i), shape (2n,)  [rad/s, A]; None: at rest

        Returns
        -------
        The inner ``prepare``'s result, or None when the inner controller has no ``prepare``
        """
        inner = getattr(self.controller, "prepare", None)
        if inner is None:
            return None
        estimate = self.estimator.last_estimate
        if self._filter is not None:
            self._filter.set_slipping(estimate.slipping)
        self._forecast = np.zeros(self.estimator.n_wheels)  # asks nothing: hand the bound
        estimate = self._hand_bound(estimate)
        result = inner(preview, measurement)
        if np.isfinite(estimate.launch_bound).any() and result is not None:
            # Step 0's plan under the bound: where it asks more than the launch cap, step 0
            # is to be solved under the cap, and so prepared under it.
            self._forecast = self._asked(result, row=0, launching=estimate.launch_bound)
            if result.predicted_friction_effort is None and result.predicted_inputs is not None:
                self._forecast = self._quasi_steady_asked(measurement, result.predicted_inputs[0])
            if np.any(self._forecast > estimate.launch_bound):
                self._hand_bound(self.estimator.last_estimate)
                result = inner(preview, measurement)
        return result

    def _hand_bound(self, estimate: TractionEstimate) -> TractionEstimate:
        """Set the bound on the MPC, only on a change (it rewrites the QP's rows); returns
        the estimate with the bound handed on.

        The bound is the lower of the estimate's and its floor prior
        (:meth:`~mecanum_mpc.traction_bounds.FrictionBounds.prior_bound`), except under a
        wheel in its on-demand launch whose
        coming interval the last plan asks more of than the launch cap
        (:meth:`~mecanum_mpc.traction_bounds.FrictionBounds.launch_bound`): the cap there.
        A smooth demand is not touched (each sample's rise stays within the cap's margin),
        a sudden one from rest is held to what the wheel has proven plus that margin.
        """
        bound = np.minimum(estimate.bound, estimate.floor_prior)
        if self._estimated is not None and not np.array_equal(bound, self._estimated):
            # A new bound moves the plan's demand between the wheels: the last plan no longer
            # forecasts this step's, so every wheel in its launch gets its cap.
            self._forecast = np.full(bound.shape, np.inf)
        self._estimated = bound
        capped = self._forecast > estimate.launch_bound
        if capped.any():
            bound = np.where(capped, np.minimum(bound, estimate.launch_bound), bound)
        if not np.array_equal(bound, estimate.bound):
            estimate = dataclasses.replace(estimate, bound=bound)
        if self._handed is None or not np.array_equal(bound, self._handed):
            self._set_traction(bound)
            self._handed = bound
        return estimate

    def _quasi_steady_asked(
        self, measurement: Measurement | NDArray | None, voltages: NDArray
    ) -> np.ndarray:
        """|F_i|/N_i that ``voltages`` ask at the step-0 sample, shape (n,) [-]: the model's
        quasi-steady effort (where it peaks after the voltage change) times its μ; for a plan
        that reports no efforts (the RTI's prepared one)."""
        model = self.estimator.model
        n = model.n_wheels
        if measurement is None:
            channels = np.zeros(2 * n)
        elif isinstance(measurement, Measurement):
            channels = np.concatenate([measurement.motor_speeds, measurement.currents])
        else:
            channels = np.asarray(measurement, dtype=float)
        speeds = channels[:n]
        if model.coordinates is not Coordinates.MOTOR_SPEEDS:
            speeds = np.linalg.pinv(model.speed_matrix) @ speeds
        x = np.concatenate([speeds, channels[n:]])
        effort = model.friction_effort_quasi_steady(x, np.asarray(voltages, float), np.zeros(n))
        return np.abs(np.asarray(effort, dtype=float).ravel()) * self.estimator.nominal_friction

    def _asked(self, result: ControlResult, row: int, launching: np.ndarray) -> np.ndarray:
        """|F_i|/N_i of ``result``'s plan over its interval ``row``, shape (n,) [-].

        inf when the plan gives none (a fallback) and where it rides the bound it was handed
        (effort >= ``_SATURATED``): held there, it would ask for more without it. Zeros while
        no wheel is launching (not read: the LMPC computes its efforts on first access).
        """
        n = self.estimator.n_wheels
        if not np.isfinite(launching).any():
            return np.zeros(n)
        effort = result.predicted_friction_effort
        if effort is None or len(effort) <= row or self._handed is None:
            return np.full(n, np.inf)
        share = np.abs(np.asarray(effort[row], dtype=float))
        return np.where(share >= _SATURATED, np.inf, share * self._handed)


def _with_traction(
    result: ControlResult, step_time_s: float, estimate: TractionEstimate
) -> ControlResult:
    """``result`` with the whole step's time and the estimate behind its bound (logged)."""
    return dataclasses.replace(result, step_time_s=step_time_s, traction=estimate)
