"""The safe fallback shared by the MPCs: brake within the friction limit.

Used when a solver returns no acceptable plan and the previous plan is exhausted. It commands a
body deceleration a = −u*/τ, scaled down until the quasi-steady friction effort (the peak the
voltage will cause once the current settles, about 1 ms later) is at most ``effort_bound``, and
turns it into voltages through the inverse dynamics of the model:

    i = (J·K·a + b·φ + K⁻ᵀ·c(u*)) / k_m,     u_n = R_A·i + φ/k_n,

then clips to ±U_max. At rest it commands (almost) zero volts and the robot stays put.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from mecanum_mpc.model import PlatformModel


class SafeBrake:
    """Braking law within the friction limit (see module docstring).

    Parameters
    ----------
    model : the controller's model
    time_constant_s : τ of the commanded exponential deceleration  [s]
    effort_bound : target peak |u_m| while braking  [-], in (0, 1]
    """

    def __init__(
        self, model: PlatformModel, *, time_constant_s: float = 0.3, effort_bound: float = 0.8
    ) -> None:
        if not (np.isfinite(time_constant_s) and time_constant_s > 0.0):
            raise ValueError(f"time_constant_s must be > 0, got {time_constant_s!r}")
        if not (np.isfinite(effort_bound) and 0.0 < effort_bound <= 1.0):
            raise ValueError(f"effort_bound must lie in (0, 1], got {effort_bound!r}")
        self.model = model
        self.time_constant_s = time_constant_s
        self.effort_bound = effort_bound
        prm = model.params
        self._k = model.speed_matrix
        self._k_inv = np.linalg.inv(self._k)
        self._jk = model.inertia_matrix @ self._k
        self._prm = prm

    def voltages(self, state: NDArray, load_torque: NDArray | None = None) -> NDArray[np.float64]:
        """Braking voltages for the state x = (φ, i), shape (3,)  [V], within ±U_max."""
        prm = self._prm
        w = np.zeros(3) if load_torque is None else np.asarray(load_torque, dtype=float)
        phi = np.asarray(state, dtype=float)[:3]
        body_velocity = self._k_inv @ phi
        gyro = np.asarray(
            self.model.gyroscopic_force_param(np.r_[phi, 0, 0, 0], self.model.nominal_p)
        )
        hold = self._voltage(phi, np.zeros(3), gyro.ravel(), w)
        brake = self._voltage(phi, -body_velocity / self.time_constant_s, gyro.ravel(), w)
        # Quasi-steady effort is affine in the commanded acceleration: scale to the bound.
        x = np.r_[phi, np.zeros(3)]
        e_hold = np.asarray(self.model.friction_effort_quasi_steady(x, hold, w)).ravel()
        e_brake = np.asarray(self.model.friction_effort_quasi_steady(x, brake, w)).ravel()
        scale = _largest_scale(e_hold, e_brake - e_hold, self.effort_bound)
        u = hold + scale * (brake - hold)
        return np.clip(u, -prm.supply_voltage_v, prm.supply_voltage_v)

    def _voltage(self, phi: NDArray, accel: NDArray, gyro: NDArray, w: NDArray) -> NDArray:
        prm = self._prm
        torque = (
            self._jk @ accel + prm.damping_nms * phi + w / prm.gear_ratio + self._k_inv.T @ gyro
        )
        current = torque / prm.torque_constant_nm_per_a
        return prm.resistance_ohm * current + phi / prm.speed_constant_rad_per_vs


def _largest_scale(base: NDArray, delta: NDArray, bound: float) -> float:
    """Largest s in [0, 1] with |base + s·delta| <= bound (0 when base already exceeds it)."""
    scale = 1.0
    for b0, d in zip(base, delta, strict=True):
        if abs(b0 + d) <= bound:
            continue
        if abs(b0) >= bound or d == 0.0:
            return 0.0
        edge = bound if d > 0 else -bound
        scale = min(scale, (edge - b0) / d)
    return max(0.0, scale)
