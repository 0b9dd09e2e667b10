"""Fault detection of the measurement supervisor: a stuck encoder and a dead motor driver.

Detection. *Stuck encoder*: a reading that repeats exactly (within ``stuck_tolerance_rad_s``)
for ``stuck_samples`` samples or more although the voltages changed since the run of repeats
began by enough to move that wheel by more than ``stuck_motion_rad_s`` (the model's response
e_{k+1} = A_d·e_k + B_d·(u_k − u_run) to the voltage changes, exact ZOH at rest). The response to
the *changes* is what counts, not the model's absolute prediction: a constant unknown load or
payload biases the latter (an unknown 0.3 N·m load shifts a steady speed by ~20 rad/s) but
cancels in the former, and a noise-free robot at a steady state repeats its readings
exactly under constant voltages. A wheel at rest or at a steady speed gives no evidence (nor
does it need any: the reading is right until the controller asks for a change). *Dead driver*:
the current answers a voltage within ~1 ms, so at each sample the measured current of wheel j
is its quasi-steady value under the voltage really applied. When it matches the 0-V value
−ω_j/(k_n·R_A) to within a quarter of the separation |u_j|/R_A of the two hypotheses, with
|u_j| >= ``dead_motor_min_voltage_v``, for ``dead_motor_samples`` samples in a row, the driver
is declared dead. (A one-sample actuation delay cannot imitate this on two samples in a row.)
A sample equal to the previous one in all six channels, or a step at the same ``time_s`` as
the previous one (a re-evaluation, not a new sample), is evidence of nothing (a robot at rest,
or a test that holds its measurement while the controller's voltages change): both detectors
skip it.

Four or more wheels also measure something three cannot: their speeds must satisfy the n − 3
rolling relations, so the rigid-motion residual r = φ − K·K⁺·φ
(:func:`~mecanum_mpc.kinematics.rigid_motion_residual`) of the usable speeds is zero while
every wheel rolls, and nonzero when a wheel slips or an encoder lies. It is reported with each
sample (:attr:`SupervisedSample.rigid_motion_residual`, the slip signal of the floor issue)
and gives a second route to a stuck encoder: a single wheel j in error by δ leaves
r = δ·c_j, c_j = (I − K·K⁺)·e_j, so δ_j = r·c_j/‖c_j‖² is the error that wheel j alone would
explain. A wheel whose reading repeats for ``residual_stuck_samples`` samples, while the
others move, with |δ_j| > ``stuck_motion_rad_s`` and r explained by wheel j (‖r − δ_j·c_j‖ <=
½‖r‖) is declared stuck. This route measures the inconsistency directly, so it needs no
voltage change (a robot pushed, or coasting, reveals it too) and fewer repeats than the
model-response route. The residual alone cannot name the wheel for n = 4 (one relation: every
c_j is a multiple of the same vector); the repeat does.

:class:`FaultDetection` is a part of
:class:`~mecanum_mpc.controllers.supervision.MeasurementSupervisor` (its base class): it reads
the supervisor's state (settings, held voltages ``_u``, estimate ``_x``, the run of repeats and
the model's response to the voltage changes, the rigid-motion residual and its map) and latches
the fault it finds.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from mecanum_mpc.controllers.base import SensorFault
from mecanum_mpc.controllers.supervision_brake import residual_stuck_evidence

__all__ = ["FaultDetection"]


class FaultDetection:
    """The supervisor's fault detectors (module docstring)."""

    def _detect_stuck(self, repeated: NDArray[np.bool_], valid: NDArray[np.bool_]) -> None:
        if self._fault is not SensorFault.NONE:
            return
        s = self.settings
        # The interval that ended with the first repeat is the run's baseline: its voltages
        # left the reading unchanged; the response to every later change is the evidence.
        first = repeated & (self._repeats == 0)
        going = repeated & ~first
        if going.any():
            step = self._ad @ self._response[going].T + self._bd @ (self._u - self._u_run[going]).T
            self._response[going] = step.T
        self._response[first] = 0.0
        self._u_run[first] = self._u
        self._repeats = np.where(repeated, self._repeats + 1, 0)
        self._any_repeats = True
        n = self.n_wheels
        moved = np.abs(self._response[np.arange(n), np.arange(n)])
        # Only while another encoder moves: all readings frozen together are what a robot at
        # rest (or a held test measurement) gives, and a stuck sensor bus is not this test's.
        moving = valid & ~repeated
        others = moving.sum() - moving > 0
        hit = repeated & others & (self._repeats >= s.stuck_samples)
        hit &= moved > s.stuck_motion_rad_s
        if n > 3:
            hit |= repeated & others & self._residual_evidence()
        if hit.any():
            self._latch(SensorFault.STUCK_ENCODER, int(np.argmax(hit)))

    def _residual_evidence(self) -> NDArray[np.bool_]:
        """Per wheel: the rigid-motion residual names it (module docstring, second route)."""
        s = self.settings
        return residual_stuck_evidence(
            self._residual_map,
            self._residual_norms,
            self._residual,
            self._repeats >= s.residual_stuck_samples,
            s.stuck_motion_rad_s,
        )

    def _detect_dead(self, x: list[float], ok: list[bool]) -> None:
        if self._x is None:
            return
        s = self.settings
        n = self.n_wheels
        scales, resistances = self._dead_scales, self._ra_list
        evidence = self._dead_evidence
        for j, u in enumerate(self._u.tolist()):
            if not ok[n + j] or abs(u) < s.dead_motor_min_voltage_v:
                continue  # no evidence either way
            speed = x[j] if ok[j] else float(self._x[j])
            # |i − i(0 V)| against the separation |u|/R_A of the two hypotheses.
            if abs(x[n + j] + speed * scales[j]) < 0.25 * abs(u) / resistances[j]:
                evidence[j] += 1
            else:
                evidence[j] = 0
            if evidence[j] >= s.dead_motor_samples:
                self._latch(SensorFault.DEAD_MOTOR, j)
                return

    def _latch(self, fault: SensorFault, wheel: int) -> None:
        self._fault, self._fault_wheel = fault, wheel
