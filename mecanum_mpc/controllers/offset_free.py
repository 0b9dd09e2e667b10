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
"""

from __future__ import annotations

import numpy as np

from mecanum_mpc.controllers.base import Controller, ControlResult
from mecanum_mpc.estimator import LoadTorqueEstimator, StateEstimate
from mecanum_mpc.signals import Measurement, ReferencePreview


class OffsetFreeController:
    """``controller`` driven by the estimates of ``estimator`` (see module docstring).

    Parameters
    ----------
    controller : any controller; it receives M̂_w if it has ``set_load_torque``
    estimator : the filter, with the controller's sample time

    Attributes
    ----------
    last_estimate : the estimate used in the last step (None before the first)
    """

    def __init__(self, controller: Controller, estimator: LoadTorqueEstimator) -> None:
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
        self.reset()

    def reset(self) -> None:
        """Reset the inner controller and the filter."""
        self.controller.reset()
        self.estimator.reset()
        self._held = np.zeros(3)
        self.last_estimate: StateEstimate | None = None

    def step(
        self, time_s: float, measurement: Measurement, preview: ReferencePreview
    ) -> ControlResult:
        """Filter, then let the inner controller act on the estimate."""
        estimate = self.estimator.update(measurement, self._held)
        if self._takes_load:
            self.controller.set_load_torque(estimate.load_torque)
        result = self.controller.step(time_s, estimate.measurement, preview)
        self._held = np.asarray(result.voltages, dtype=float)
        self.last_estimate = estimate
        return result
