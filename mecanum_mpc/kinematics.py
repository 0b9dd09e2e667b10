"""Kinematics of the three-wheel Mecanum platform: eqs. (3)–(6) and (13).

Body velocity u* = (v_x, v_y, ω_R) [m/s, m/s, rad/s] in the platform frame; motor speeds
φ = (ω_1, ω_2, ω_3) [rad/s] at the motor shafts, the wheel turning at φ/n.

Geometry (Fig. 3). Wheel i sits at p_i = L·(cos ϑ_i, sin ϑ_i). Its axle points along ξ_i, so
its hub rolls along d_i = (sin ξ_i, −cos ξ_i) (the axle turned by −90°). The roller touching the
ground has its axis r_i at the roller angle α to the wheel plane, r_i = d_i turned by −α. A free
roller carries no velocity along r_i of its own, so the contact point's velocity along r_i is
carried by the wheel:

    r_i · (v + ω_R × p_i) = (R/n)·φ_i·cos α.                                  (contact constraint)

Eq. (6), missing from the printed paper, is reconstructed from it: the third column of G in
eq. (4) is −√2·L in every row only when r_i is tangential to the wheel circle, r_i ⟂ p_i, which
for α = 45° means ξ_i = ϑ_i + 45°, i.e. ξ = (75°, 195°, 315°).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from mecanum_mpc.params import PlatformParams

FloatArray = NDArray[np.float64]


def wheel_axle_angles(params: PlatformParams) -> FloatArray:
    """ξ_i = ϑ_i + α: direction of each wheel axle in the body frame, eq. (6) rebuilt [rad]."""
    return np.asarray(params.wheel_angles_rad) + params.roller_angle_rad


def wheel_positions(params: PlatformParams) -> FloatArray:
    """p_i, shape (3, 2) [m]: contact points in the body frame."""
    theta = np.asarray(params.wheel_angles_rad)
    return params.platform_radius_m * np.column_stack([np.cos(theta), np.sin(theta)])


def rolling_directions(params: PlatformParams) -> FloatArray:
    """d_i, shape (3, 2) [-]: unit direction in which each hub rolls for positive φ_i."""
    xi = wheel_axle_angles(params)
    return np.column_stack([np.sin(xi), -np.cos(xi)])


def roller_axes(params: PlatformParams) -> FloatArray:
    """r_i, shape (3, 2) [-]: unit axis of the roller in ground contact (d_i turned by −α).

    A free roller transmits force only along this axis (DESIGN.md), so it is also the direction
    of the contact force F_i.
    """
    angle = wheel_axle_angles(params) - params.roller_angle_rad
    return np.column_stack([np.sin(angle), -np.cos(angle)])


def contact_matrix(params: PlatformParams) -> FloatArray:
    """E, shape (3, 3): row i maps u* to the contact velocity along the roller axis [m/s].

    Row i is (r_i, p_i × r_i). Its transpose maps the contact forces F (along r_i) to the body's
    generalised force (F_x, F_y, M_z): Q_body = Eᵀ·F.
    """
    r = roller_axes(params)
    p = wheel_positions(params)
    moment_arm = p[:, 0] * r[:, 1] - p[:, 1] * r[:, 0]
    return np.column_stack([r, moment_arm])


def g_matrix(params: PlatformParams) -> FloatArray:
    """G of eq. (4), shape (3, 3) [-, -, m]: φ_wheel = (1/R)·G·u*.

    For α = 45° each row is (sin ξ_i − cos ξ_i, −sin ξ_i − cos ξ_i, −√2·L), as printed; in
    general G = E / cos α.
    """
    return contact_matrix(params) / np.cos(params.roller_angle_rad)


def speed_matrix(params: PlatformParams) -> FloatArray:
    """K = (n/R)·G, shape (3, 3): motor speeds φ = K·u*, eq. (3) with the gear ratio."""
    return params.gear_ratio / params.wheel_radius_m * g_matrix(params)


def inverse_kinematics(params: PlatformParams, body_velocity: NDArray) -> FloatArray:
    """Motor speeds from body velocity, eq. (3): φ = (n/R)·G·u*.

    The printed eq. (3) gives the *wheel* speeds (1/R)·G·u*; the motor turns n times faster.

    Parameters
    ----------
    body_velocity : array, shape (3,) or (N, 3)  [m/s, m/s, rad/s]

    Returns
    -------
    ndarray, shape like ``body_velocity``  [rad/s]
    """
    u = np.asarray(body_velocity, dtype=float)
    return u @ speed_matrix(params).T


def forward_kinematics(params: PlatformParams, motor_speeds: NDArray) -> FloatArray:
    """Body velocity from motor speeds, eq. (13): u* = (R/n)·G⁻¹·φ.

    The printed factor R/n² is a misprint: the exact inverse of eq. (3) with φ the motor speeds
    has R/n, which is also what the R²/n² of the energy terms in eq. (15) requires.

    Parameters
    ----------
    motor_speeds : array, shape (3,) or (N, 3)  [rad/s]

    Returns
    -------
    ndarray, shape like ``motor_speeds``  [m/s, m/s, rad/s]
    """
    phi = np.asarray(motor_speeds, dtype=float)
    return phi @ np.linalg.inv(speed_matrix(params)).T


def body_to_world(heading_rad: float | NDArray, body_vector: NDArray) -> FloatArray:
    """Rotate body-frame (v_x, v_y, ...) into the world frame by the heading θ [rad].

    Only the first two components are rotated; a third (ω_R) is passed through.
    """
    v = np.asarray(body_vector, dtype=float)
    c, s = np.cos(heading_rad), np.sin(heading_rad)
    out = v.copy()
    out[..., 0] = c * v[..., 0] - s * v[..., 1]
    out[..., 1] = s * v[..., 0] + c * v[..., 1]
    return out


def world_to_body(heading_rad: float | NDArray, world_vector: NDArray) -> FloatArray:
    """Inverse of :func:`body_to_world`."""
    return body_to_world(-np.asarray(heading_rad), world_vector)
