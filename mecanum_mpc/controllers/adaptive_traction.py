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
   controller; the result carries the estimate (``ControlResult.traction``), which the closed
   loop logs (μ̂, confidence, slip flags and the force bound μ̂·N per wheel).

The inner controller is the MPC itself or an :class:`OffsetFreeController` around one (the
wrapper reaches the MPC through it). A controller without ``set_traction`` (the PI baseline
has no friction constraint) is refused at construction with a ``ValueError``.

Preparation (issue 11). :meth:`AdaptiveTractionController.prepare`, called after ``reset``
before the clock starts (``run_closed_loop``), hands on the bound step 0 will hand on, then
forwards the inner ``prepare``: the estimator's first update after ``reset`` has no interval
to evaluate and returns its held estimate (the platform's μ, or the cautious-launch bounds,
no wheel slipping), which is :attr:`TractionEstimator.last_estimate` already; so the bound is
set and the offset-free filter told that no wheel slips before the inner controller prepares,
and step 0 meets the prepared problem (the bound unchanged: no rows rewritten).
``prepare_next`` is *not* forwarded: the next step's estimator update may change the bound
(a slip found, a μ̂ moved), and so the QP's friction rows, after the inner controller prepared
the next step with the old ones; and around an offset-free controller the load input changes
as well (:mod:`~mecanum_mpc.controllers.offset_free`). The wrapper has no ``prepare_next``;
with ``advance=True`` its steps are plain ones.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from mecanum_mpc.controllers.base import Controller, ControlResult
from mecanum_mpc.controllers.offset_free import OffsetFreeController
from mecanum_mpc.signals import Measurement, ReferencePreview
from mecanum_mpc.traction import TractionEstimate, TractionEstimator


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

    def step(
        self, time_s: float, measurement: Measurement, preview: ReferencePreview
    ) -> ControlResult:
        """Estimate the traction, pass the bound on, then let the inner controller act."""
        start = time.perf_counter()
        loads = None if self._filter is None else self._filter.estimate[1]
        estimate = self.estimator.update(time_s, measurement, self._held, loads)
        self.last_traction = estimate
        self.slip_steps += int(estimate.slipping.any())
        if self._filter is not None:
            self._filter.set_slipping(estimate.slipping)
        self._hand_bound(estimate)
        result = self.controller.step(time_s, measurement, preview)
        self._held = np.asarray(result.voltages, dtype=float)
        return _with_traction(result, time.perf_counter() - start, estimate)

    def prepare(
        self, preview: ReferencePreview, measurement: Measurement | NDArray | None = None
    ) -> ControlResult | None:
        """Prepare the inner controller's step 0 under the bound step 0 will set.

        For the step right after ``reset`` (module docstring): the estimator's held estimate
        (what its first update returns) gives the bound and the slip flags, handed on as
        :meth:`step` does; then the inner ``prepare`` runs. The estimator is not updated.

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
        self._hand_bound(estimate)
        return inner(preview, measurement)

    def _hand_bound(self, estimate: TractionEstimate) -> None:
        """Set the estimate's bound on the MPC, only on a change: it rewrites the QP's rows."""
        if self._handed is None or not np.array_equal(estimate.bound, self._handed):
            self._set_traction(estimate.bound)
            self._handed = estimate.bound


def _with_traction(
    result: ControlResult, step_time_s: float, estimate: TractionEstimate
) -> ControlResult:
    """``result`` with the whole step's time and the estimate behind its bound (logged)."""
    import dataclasses

    return dataclasses.replace(result, step_time_s=step_time_s, traction=estimate)
