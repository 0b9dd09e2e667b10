"""Kinematics of Mecanum and omni-wheel platforms: eqs. (3)–(6) and (13), and any n >= 3.

Body velocity u* = ν = (v_x, v_y, ω_R) [m/s, m/s, rad/s] in the platform frame; motor speeds
φ = (ω_1, …, ω_n) [rad/s] at the motor shafts, the wheel turning at φ/n_g.

Every function takes either the paper's :class:`~mecanum_mpc.params.PlatformParams` (three
wheels; the formulas below, unchanged) or a :class:`~mecanum_mpc.platform.Platform` (n wheels;
the general contact constraint of DESIGN.md section 5, see :mod:`mecanum_mpc.platform`):

    φ = K·ν,   K (n × 3) with rows (n_g,i/(R_i·cos γ_i))·(r_x, r_y, x_i·r_y − y_i·r_x).

For n = 3 K is square and forward kinematics is its inverse; for n >= 4 it is the
least-squares map ν = K⁺·φ, and the part of φ that no rigid motion explains,
φ − K·K⁺·φ, is a slip signal (:func:`rigid_motion_residual`).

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

import math
from typing import TYPE_CHECKING, TypeAlias

import numpy as np
from numpy.typing import NDArray

from mecanum_mpc.params import PlatformParams

if TYPE_CHECKING:
    from mecanum_mpc.platform import Platform

FloatArray = NDArray[np.float64]
Geometry: TypeAlias = "PlatformParams | Platform"


def _is_paper(geometry: Geometry) -> bool:
    return isinstance(geometry, PlatformParams)


def wheel_axle_angles(params: Geometry) -> FloatArray:
    """ξ_i = ϑ_i + α: direction of each wheel axle in the body frame, eq. (6) rebuilt [rad].

    For a :class:`Platform`: ξ_i = δ_i + 90° (the axle is the rolling direction turned by +90°).
    """
    if not _is_paper(params):
        return np.array([w.drive_angle_rad + np.pi / 2 for w in params.wheels])
    return np.asarray(params.wheel_angles_rad) + params.roller_angle_rad


def wheel_positions(params: Geometry) -> FloatArray:
    """p_i, shape (n, 2) [m]: contact points in the body frame."""
    if not _is_paper(params):
        return np.array([w.position for w in params.wheels])
    theta = np.asarray(params.wheel_angles_rad)
    return params.platform_radius_m * np.column_stack([np.cos(theta), np.sin(theta)])


def rolling_directions(params: Geometry) -> FloatArray:
    """d_i, shape (n, 2) [-]: unit direction in which each hub rolls for positive φ_i."""
    if not _is_paper(params):
        return np.array([w.rolling_direction for w in params.wheels])
    xi = wheel_axle_angles(params)
    return np.column_stack([np.sin(xi), -np.cos(xi)])


def roller_axes(params: Geometry) -> FloatArray:
    """r_i, shape (n, 2) [-]: unit axis of the roller in ground contact (d_i turned by −α,
    or by γ_i counter-clockwise for a :class:`Platform`).

    A free roller transmits force only along this axis (DESIGN.md), so it is also the direction
    of the contact force F_i.
    """
    if not _is_paper(params):
        return np.array([w.roller_axis for w in params.wheels])
    angle = wheel_axle_angles(params) - params.roller_angle_rad
    return np.column_stack([np.sin(angle), -np.cos(angle)])


def contact_levers(params: Geometry) -> FloatArray:
    """a_i = R_i·cos γ_i / n_g,i, shape (n,) [m]: contact velocity along r_i per motor speed,
    and the motor torque per unit contact force (the wheel's torque balance)."""
    if not _is_paper(params):
        return np.array([w.contact_lever_m for w in params.wheels])
    lever = params.wheel_radius_m * np.cos(params.roller_angle_rad) / params.gear_ratio
    return np.full(3, lever)


def contact_matrix(params: Geometry) -> FloatArray:
    """E, shape (n, 3): row i maps u* to the contact velocity along the roller axis [m/s].

    Row i is (r_i, p_i × r_i). Its transpose maps the contact forces F (along r_i) to the body's
    generalised force (F_x, F_y, M_z): Q_body = Eᵀ·F.
    """
    r = roller_axes(params)
    p = wheel_positions(params)
    moment_arm = p[:, 0] * r[:, 1] - p[:, 1] * r[:, 0]
    return np.column_stack([r, moment_arm])


def g_matrix(params: Geometry) -> FloatArray:
    """G of eq. (4), shape (n, 3) [-, -, m]: wheel speeds φ_wheel = diag(1/R_i)·G·u*.

    For α = 45° each row is (sin ξ_i − cos ξ_i, −sin ξ_i − cos ξ_i, −√2·L), as printed; in
    general row i is E_i / cos γ_i.
    """
    if not _is_paper(params):
        cos_gamma = np.array([np.cos(w.roller_angle_rad) for w in params.wheels])
        return contact_matrix(params) / cos_gamma[:, None]
    return contact_matrix(params) / np.cos(params.roller_angle_rad)


def speed_matrix(params: Geometry) -> FloatArray:
    """K = (n/R)·G, shape (n, 3): motor speeds φ = K·u*, eq. (3) with the gear ratio.

    For a :class:`Platform` row i is E_i / a_i, a_i from :func:`contact_levers`.
    """
    if not _is_paper(params):
        return contact_matrix(params) / contact_levers(params)[:, None]
    return params.gear_ratio / params.wheel_radius_m * g_matrix(params)


def inverse_kinematics(params: Geometry, body_velocity: NDArray) -> FloatArray:
    """Motor speeds from body velocity, eq. (3): φ = (n/R)·G·u*.

    The printed eq. (3) gives the *wheel* speeds (1/R)·G·u*; the motor turns n times faster.

    Parameters
    ----------
    body_velocity : array, shape (3,) or (N, 3)  [m/s, m/s, rad/s]

    Returns
    -------
    ndarray, shape (n,) or (N, n)  [rad/s]
    """
    u = np.asarray(body_velocity, dtype=float)
    return u @ speed_matrix(params).T


def forward_kinematics(params: Geometry, motor_speeds: NDArray) -> FloatArray:
    """Body velocity from motor speeds, eq. (13): u* = (R/n)·G⁻¹·φ.

    The printed factor R/n² is a misprint: the exact inverse of eq. (3) with φ the motor speeds
    has R/n, which is also what the R²/n² of the energy terms in eq. (15) requires.

    For a :class:`Platform` this is the least-squares map ν = K⁺·φ (the inverse for n = 3):
    the rigid motion whose wheel speeds are nearest to φ.

    Parameters
    ----------
    motor_speeds : array, shape (n,) or (N, n)  [rad/s]

    Returns
    -------
    ndarray, shape (3,) or (N, 3)  [m/s, m/s, rad/s]
    """
    phi = np.asarray(motor_speeds, dtype=float)
    if not _is_paper(params):
        return phi @ np.linalg.pinv(speed_matrix(params)).T
    return phi @ np.linalg.inv(speed_matrix(params)).T


def rigid_motion_residual(params: Geometry, motor_speeds: NDArray) -> FloatArray:
    """φ − K·K⁺·φ, shape like ``motor_speeds`` [rad/s]: wheel speeds no rigid motion explains.

    Zero (to rounding) for three wheels, which any φ fits; for n >= 4 rolling wheels satisfy
    n − 3 linear relations, and a wheel that slips or spins breaks them: a slip signal.
    """
    phi = np.asarray(motor_speeds, dtype=float)
    K = speed_matrix(params)
    return phi - (phi @ np.linalg.pinv(K).T) @ K.T


def internal_speed_relations(params: Geometry) -> FloatArray:
    """Orthonormal basis of the null space of Kᵀ, shape (n, n − 3) [-].

    Its columns z satisfy zᵀ·K = 0: the n − 3 relations zᵀ·φ = 0 that rolling wheel speeds obey,
    and (the same matrix) the motor-torque combinations that push the wheels against each other
    without moving the body (``PlatformModel.internal_torques``). Empty (n × 0) for n = 3.
    """
    K = speed_matrix(params)
    u, _, _ = np.linalg.svd(K, full_matrices=True)
    return u[:, 3:]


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


def planar_displacement(body_velocity: NDArray, duration_s: float | NDArray) -> FloatArray:
    """Exact body-frame displacement after ``duration_s`` at constant body velocity.

    The planar rigid motion (Ẋ, Ẏ) = Rot(θ)·(v_x, v_y), θ̇ = ω integrates in closed form (the
    SE(2) exponential): with φ = ω·h,

        Δ_body = (sin φ·v_x − (1 − cos φ)·v_y,  (1 − cos φ)·v_x + sin φ·v_y) / ω,   Δθ = φ,

    a chord of the circular arc of radius |v|/|ω| (the straight line h·v for ω → 0, taken by a
    series where |φ| is small so that no 0/0 appears).

    Parameters
    ----------
    body_velocity : array, shape (3,) or (N, 3)  [m/s, m/s, rad/s]  (v_x, v_y, ω)
    duration_s : h [s], scalar or shape (N,)

    Returns
    -------
    ndarray, shape like ``body_velocity``  [m, m, rad]  (Δx, Δy) in the body frame at the start,
    then Δθ
    """
    v = np.asarray(body_velocity, dtype=float)
    if v.shape == (3,) and isinstance(duration_s, float | int):
        return _planar_displacement_one(v, float(duration_s))  # the per-step path, in scalars
    h = np.asarray(duration_s, dtype=float)
    phi = v[..., 2] * h
    small = np.abs(phi) < 1e-4
    safe = np.where(small, 1.0, phi)
    # sin φ/φ and (1 − cos φ)/φ, by their series below 1e-4 (error < 1e-17)
    s = np.where(small, 1.0 - phi**2 / 6.0, np.sin(safe) / safe)
    c = np.where(small, 0.5 * phi - phi**3 / 24.0, (1.0 - np.cos(safe)) / safe)
    out = np.empty(np.broadcast_shapes(v.shape, (*h.shape, 3)))
    out[..., 0] = h * (s * v[..., 0] - c * v[..., 1])
    out[..., 1] = h * (c * v[..., 0] + s * v[..., 1])
    out[..., 2] = phi
    return out


def _planar_displacement_one(v: FloatArray, h: float) -> FloatArray:
    """:func:`planar_displacement` for one velocity and one duration (same formulas)."""
    return np.array(planar_displacement_scalars(float(v[0]), float(v[1]), float(v[2]), h))


def planar_displacement_scalars(
    vx: float, vy: float, w: float, h: float
) -> tuple[float, float, float]:
    """:func:`planar_displacement` of one body velocity (v_x, v_y, ω) [m/s, m/s, rad/s] over
    ``h`` [s], in Python floats: (Δx, Δy, Δθ) [m, m, rad] (for per-step paths such as the pose
    estimator's, where a small array costs more than the arithmetic)."""
    phi = w * h
    if abs(phi) < 1e-4:
        s, c = 1.0 - phi * phi / 6.0, 0.5 * phi - phi**3 / 24.0
    else:
        s, c = math.sin(phi) / phi, (1.0 - math.cos(phi)) / phi
    return h * (s * vx - c * vy), h * (c * vx + s * vy), phi


def planar_pose_step(pose: NDArray, body_velocity: NDArray, duration_s: float) -> FloatArray:
    """World pose (X, Y, θ) after ``duration_s`` [s] at constant body velocity from ``pose``.

    Exact (:func:`planar_displacement` rotated into the world by the starting heading); shapes
    (3,) or (N, 3) for ``pose`` and ``body_velocity`` alike [m, m, rad], [m/s, m/s, rad/s].
    """
    p = np.asarray(pose, dtype=float)
    step = planar_displacement(body_velocity, duration_s)
    return p + body_to_world(p[..., 2], step)
