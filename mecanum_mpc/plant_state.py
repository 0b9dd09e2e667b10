"""The true state of the plant of n wheels (:class:`PlantState`), with its steady rolling.

Layout (6 + 2n): motor speeds φ (n) [rad/s], currents i (n) [A], body velocity u* (3)
[m/s, m/s, rad/s] and world pose (X, Y, θ) [m, m, rad]; see :mod:`mecanum_mpc.simulator`.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from mecanum_mpc import kinematics
from mecanum_mpc.model import gyroscopic_force
from mecanum_mpc.motor import current_for_torque
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.platform import Platform

__all__ = ["DEFAULT_SLIP_VELOCITY_SCALE_M_S", "PlantState", "plant_state_size", "vector"]

DEFAULT_SLIP_VELOCITY_SCALE_M_S = 1.0e-3
FloatArray = NDArray[np.float64]


def plant_state_size(n_wheels: int) -> int:
    """6 + 2n: φ (n), i (n), u* (3), pose (3)."""
    return 6 + 2 * n_wheels


def vector(name: str, value: object, size: int = 3) -> FloatArray:
    """``value`` as a finite float array of shape (size,); ValueError naming ``name`` else."""
    arr = np.array(value, dtype=float)
    if arr.shape != (size,):
        raise ValueError(f"{name} must have shape ({size},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return arr


@dataclass(frozen=True, eq=False)
class PlantState:
    """True state of the plant of n wheels.

    Attributes
    ----------
    motor_speeds : shape (n,)  [rad/s]  φ
    currents : shape (n,)  [A]  i
    body_velocity : shape (3,)  [m/s, m/s, rad/s]  (v_x, v_y, ω_R) in the body frame
    pose : shape (3,)  [m, m, rad]  (X, Y, θ) in the world frame
    """

    motor_speeds: FloatArray
    currents: FloatArray
    body_velocity: FloatArray
    pose: FloatArray

    def __post_init__(self) -> None:
        speeds = np.array(self.motor_speeds, dtype=float)
        n = speeds.shape[0] if speeds.ndim == 1 and speeds.shape[0] >= 3 else 3
        sizes = {"motor_speeds": n, "currents": n, "body_velocity": 3, "pose": 3}
        for name, size in sizes.items():
            arr = vector(name, getattr(self, name), size)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @property
    def n_wheels(self) -> int:
        """n."""
        return self.motor_speeds.shape[0]

    def as_vector(self) -> FloatArray:
        """(φ, i, u*, pose), shape (6 + 2n,)."""
        return np.concatenate([self.motor_speeds, self.currents, self.body_velocity, self.pose])

    @classmethod
    def from_vector(cls, vector: NDArray, n_wheels: int | None = None) -> PlantState:
        """Inverse of :meth:`as_vector`; n from the length (6 + 2n) unless ``n_wheels`` is given.

        Raises ValueError for a wrong shape or a non-finite value.
        """
        v = np.asarray(vector, dtype=float)
        n = n_wheels
        if n is None and v.ndim == 1 and v.size % 2 == 0 and v.size >= 12:
            n = (v.size - 6) // 2
        if n is None or v.shape != (plant_state_size(n),):
            want = "(12,)" if n is None else f"({plant_state_size(n)},)"
            raise ValueError(
                f"plant state vector must have shape {want} (6 + 2n for n >= 3 wheels), "
                f"got {v.shape}"
            )
        return cls(v[0:n], v[n : 2 * n], v[2 * n : 2 * n + 3], v[2 * n + 3 : 2 * n + 6])

    @classmethod
    def at_rest(cls, pose: NDArray | None = None, n_wheels: int = 3) -> PlantState:
        """Standing still (no speed, no current) at ``pose`` (default the origin)."""
        zero = np.zeros(n_wheels)
        return cls(zero, zero, np.zeros(3), np.zeros(3) if pose is None else pose)

    @classmethod
    def rolling(
        cls,
        params: PlatformParams | Platform,
        body_velocity: NDArray,
        *,
        pose: NDArray | None = None,
        load_torque_nm: NDArray | None = None,
        slip_velocity_scale_m_s: float = DEFAULT_SLIP_VELOCITY_SCALE_M_S,
    ) -> PlantState:
        """Steady rolling at a constant body-frame velocity (an equilibrium of the plant ODE).

        The wheels supply the gyroscopic force, Eᵀ·F = c(u*), with the slip the contact law
        needs for it, s = s0·atanh(−F/(μN)); the motor speeds are φ = (E·u* − s)/(R cos α/n)
        and the currents hold the torque k_m·i = b·φ + M_w/n + (R cos α/n)·F. Held by the
        voltages R_A·i + φ/k_n (:meth:`Simulator.holding_voltages`). For n >= 4, Eᵀ·F = c
        does not fix F: the forces are those of the model's minimum-norm torques
        (τ = K·(KᵀK)⁻¹·c, F_i = τ_i/a_i, :attr:`PlatformModel.inverse_dynamics`), no
        internal forces. Uses the platform's uniform μ and loads at rest (h = 0 or not: the
        steady motion's inertial acceleration is the turning term, which the loads see).

        Raises ValueError if the motion needs more traction than μN_i at some wheel.
        """
        v = vector("body_velocity", body_velocity)
        if isinstance(params, PlatformParams):
            return cls._rolling_paper(params, v, pose, load_torque_nm, slip_velocity_scale_m_s)
        platform = params
        n = platform.n_wheels
        w = np.zeros(n) if load_torque_nm is None else vector("load_torque_nm", load_torque_nm, n)
        E = kinematics.contact_matrix(platform)
        a = kinematics.contact_levers(platform)
        gyro = np.array(gyroscopic_force(platform.mass_kg, ca.DM(v))).ravel()
        K = kinematics.speed_matrix(platform)
        force = (K @ np.linalg.solve(K.T @ K, gyro)) / a
        turning = np.array([-v[2] * v[1], v[2] * v[0]])
        traction = platform.friction_coefficient * platform.normal_loads_at(turning)
        return cls._from_force(platform, v, E, a, force, traction, w, pose, slip_velocity_scale_m_s)

    @classmethod
    def _rolling_paper(cls, params, v, pose, load_torque_nm, s0) -> PlantState:
        w = np.zeros(3) if load_torque_nm is None else vector("load_torque_nm", load_torque_nm)
        E = kinematics.contact_matrix(params)
        a = float(kinematics.contact_levers(params)[0])  # R·cos α/n, one for all three wheels
        gyro = np.array(gyroscopic_force(params.mass_kg, ca.DM(v))).ravel()
        force = np.linalg.solve(E.T, gyro)
        return cls._from_force(params, v, E, a, force, params.max_friction_force_n, w, pose, s0)

    @classmethod
    def _from_force(cls, geometry, v, E, a, force, traction, w, pose, s0) -> PlantState:
        effort = force / traction
        if np.any(np.abs(effort) >= 1.0):
            raise ValueError(
                f"body_velocity {v.tolist()} needs friction effort {effort.tolist()}: "
                "no steady rolling within μN"
            )
        slip = s0 * np.arctanh(-effort)
        phi = (E @ v - slip) / a
        current = current_for_torque(geometry, phi, a * force, w)  # eq. 19 at rest
        return cls(phi, current, v, np.zeros(3) if pose is None else pose)
