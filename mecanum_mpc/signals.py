"""Typed records of the signals that flow around the closed loop.

The closed loop reads ``u = controller.step(t, y, preview)`` then ``y = plant.step(u, dt)``;
``y`` is a :class:`Measurement` and ``preview`` a :class:`ReferencePreview`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


def _as_vector(name: str, value: NDArray, length: int) -> NDArray[np.float64]:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (length,):
        raise ValueError(f"{name} must have shape ({length},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return arr


@dataclass(frozen=True)
class Measurement:
    """What the robot measures at a sample instant.

    Attributes
    ----------
    motor_speeds : ndarray, shape (3,)  [rad/s]  encoder speeds ω_1..ω_3
    currents : ndarray, shape (3,)  [A]  armature currents i_1..i_3

    Construction raises ``ValueError`` for a wrong shape or a non-finite value.
    """

    motor_speeds: NDArray[np.float64]
    currents: NDArray[np.float64]

    def __post_init__(self) -> None:
        object.__setattr__(self, "motor_speeds", _as_vector("motor_speeds", self.motor_speeds, 3))
        object.__setattr__(self, "currents", _as_vector("currents", self.currents, 3))

    @property
    def state(self) -> NDArray[np.float64]:
        """The measured model state x = (ω, i), shape (6,)  [rad/s, A]."""
        return np.concatenate([self.motor_speeds, self.currents])


@dataclass(frozen=True)
class ReferencePreview:
    """The reference over a controller's horizon, sampled at its control period.

    Row k is the reference at ``time_s[k] = t + k·dt``, k = 0..N (row 0 is now).

    Attributes
    ----------
    time_s : ndarray, shape (N+1,)  [s]
    body_velocity : ndarray, shape (N+1, 3)  [m/s, m/s, rad/s]  (v_x, v_y, ω_R) in the body frame
    body_acceleration : ndarray, shape (N+1, 3)  [m/s², m/s², rad/s²]  its time derivative
    """

    time_s: NDArray[np.float64]
    body_velocity: NDArray[np.float64]
    body_acceleration: NDArray[np.float64]

    def __post_init__(self) -> None:
        t = np.asarray(self.time_s, dtype=float)
        v = np.asarray(self.body_velocity, dtype=float)
        a = np.asarray(self.body_acceleration, dtype=float)
        n = t.shape[0] if t.ndim == 1 else -1
        if n < 1 or v.shape != (n, 3) or a.shape != (n, 3):
            raise ValueError(
                "ReferencePreview needs time_s (N+1,), body_velocity and body_acceleration "
                f"(N+1, 3); got {t.shape}, {v.shape}, {a.shape}"
            )
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(v)) and np.all(np.isfinite(a))):
            raise ValueError("ReferencePreview must be finite")
        object.__setattr__(self, "time_s", t)
        object.__setattr__(self, "body_velocity", v)
        object.__setattr__(self, "body_acceleration", a)

    @property
    def horizon(self) -> int:
        """N, the number of steps ahead (rows − 1)."""
        return self.time_s.shape[0] - 1
