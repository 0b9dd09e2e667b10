"""The pose estimator's arithmetic on Python floats (:mod:`mecanum_mpc.pose_estimator`).

A pose is a tuple (X, Y, θ) [m, m, rad], a covariance the tuple of its upper triangle (P_xx,
P_xy, P_xθ, P_yy, P_yθ, P_θθ), a 3 × 3 matrix otherwise a row-major 9-tuple: at this size the
construction of arrays and their small products cost more than the arithmetic, and the
estimator runs every control step. The equations are the estimator's module docstring's;
``tests/test_pose_estimator_equations.py`` checks them against the matrix form.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from mecanum_mpc.kinematics import planar_displacement_scalars

__all__ = [
    "UPPER",
    "BodyStep",
    "Sym3",
    "Vec3",
    "advance",
    "body_step",
    "full",
    "inverse",
    "inverse_sym",
    "product",
    "quadratic",
    "sym_upper",
]

FloatArray = NDArray[np.float64]
_DRIFT_TIME_S = 1.0  # the random walk's time unit (pose_estimator's module docstring)


Vec3 = tuple[float, float, float]
Sym3 = tuple[float, float, float, float, float, float]  # upper triangle: xx, xy, xθ, yy, yθ, θθ


def sym_upper(matrix: NDArray) -> Sym3:
    """The upper triangle of the symmetric part of a 3 × 3 matrix."""
    a = np.asarray(matrix, dtype=float)
    m = (0.5 * (a + a.T)).tolist()  # Python floats: the per-step arithmetic is on them
    return (m[0][0], m[0][1], m[0][2], m[1][1], m[1][2], m[2][2])


def full(c: Sym3) -> FloatArray:
    """The 3 × 3 array of a covariance stored as its upper triangle."""
    a, b, d, e, f, g = c
    return np.array((a, b, d, b, e, f, d, f, g)).reshape(3, 3)


BodyStep = tuple[float, float, float, float, float, float, float, float, float]


def advance(pose: Vec3, cov: Sym3, step: BodyStep) -> tuple[Vec3, Sym3]:
    """The pose and P ← F·P·Fᵀ + Rot(θ)·Q_body·Rot(θ)ᵀ after an interval whose body-frame
    step and noise are ``step`` (:func:`body_step`), from ``pose`` at heading θ;
    F = [[1, 0, −Δy], [0, 1, Δx], [0, 0, 1]] for the world step (Δx, Δy)."""
    x, y, th = pose
    bx, by, dth, q00, q01, q02, q11, q12, q22 = step
    c, s = math.cos(th), math.sin(th)
    dx, dy = c * bx - s * by, s * bx + c * by  # the body step rotated into the world
    a, b, d, e, f, g = cov
    r02, r12 = d - dy * g, f + dx * g
    w00, w01 = c * q00 - s * q01, c * q01 - s * q11  # Rot·Q_body, first two rows
    w10, w11 = s * q00 + c * q01, s * q01 + c * q11
    return (x + dx, y + dy, th + dth), (
        a - dy * d - dy * r02 + (w00 * c - w01 * s),
        b - dy * f + dx * r02 + (w00 * s + w01 * c),
        r02 + (c * q02 - s * q12),
        e + dx * f + dx * r12 + (w10 * s + w11 * c),
        r12 + (s * q02 + c * q12),
        g + q22,
    )


def body_step(v: Vec3, v_cov: Sym3, h: float, drift: float) -> BodyStep:
    """What an interval adds in the frame of its starting heading: the exact pose step
    (Δx, Δy, Δθ) and the process noise L·(Σ_ν + diag(r·ν)²·(1 s)/h)·Lᵀ, where
    G = Rot(θ)·L, L = h·[[1, −ω·h/2, −h·v_y/2], [ω·h/2, 1, h·v_x/2], [0, 0, 1]] (first
    order in ω·h). Independent of the pose, so a replay reuses it. ``drift`` is r [1/√s]."""
    vx, vy, w = v
    bx, by, dth = planar_displacement_scalars(vx, vy, w, h)
    turn = h * 0.5 * w * h
    l02, l12 = -h * 0.5 * h * vy, h * 0.5 * h * vx  # L = [[h, −turn, l02], [turn, h, l12], …]
    scale = _DRIFT_TIME_S / h
    m00, m01, m02, m11, m12, m22 = v_cov
    m00 += (drift * vx) ** 2 * scale
    m11 += (drift * vy) ** 2 * scale
    m22 += (drift * w) ** 2 * scale
    u00 = h * m00 - turn * m01 + l02 * m02  # rows of L·M
    u01 = h * m01 - turn * m11 + l02 * m12
    u02 = h * m02 - turn * m12 + l02 * m22
    u10 = turn * m00 + h * m01 + l12 * m02
    u11 = turn * m01 + h * m11 + l12 * m12
    u12 = turn * m02 + h * m12 + l12 * m22
    return (
        bx,
        by,
        dth,
        u00 * h - u01 * turn + u02 * l02,
        u00 * turn + u01 * h + u02 * l12,
        u02 * h,
        u10 * turn + u11 * h + u12 * l12,
        u12 * h,
        m22 * h * h,
    )


UPPER = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))  # the order of a Sym3
_WELL_CONDITIONED = 1e-6  # det S / (S_xx·S_yy·S_θθ) above which the cofactors invert S


def inverse_sym(a: float, b: float, c: float, e: float, f: float, g: float) -> tuple[float, ...]:
    """S⁻¹, row-major, of the symmetric 3 × 3 innovation covariance S = [[a, b, c], [b, e, f],
    [c, f, g]]: by cofactors where S is well conditioned (always, for fixes of nonzero noise),
    else by LAPACK (:func:`inverse`, with its pseudo-inverse of a singular S)."""
    ca, cb, cc = e * g - f * f, c * f - b * g, b * f - c * e
    det = a * ca + b * cb + c * cc
    if det > 0.0 and det > _WELL_CONDITIONED * a * e * g:
        ce, cf, cg = a * g - c * c, b * c - a * f, a * e - b * b
        return (
            ca / det,
            cb / det,
            cc / det,
            cb / det,
            ce / det,
            cf / det,
            cc / det,
            cf / det,
            cg / det,
        )
    return tuple(inverse(np.array([[a, b, c], [b, e, f], [c, f, g]])).ravel().tolist())


def product(x: tuple[float, ...], y: tuple[float, ...]) -> tuple[float, ...]:
    """x·y of two 3 × 3 matrices, row-major."""
    return tuple(
        x[i] * y[j] + x[i + 1] * y[j + 3] + x[i + 2] * y[j + 6]
        for i in (0, 3, 6)
        for j in (0, 1, 2)
    )


def quadratic(m: tuple[float, ...], d: Vec3) -> float:
    """dᵀ·M·d for a 3 × 3 M, row-major."""
    return (
        d[0] * (m[0] * d[0] + m[1] * d[1] + m[2] * d[2])
        + d[1] * (m[3] * d[0] + m[4] * d[1] + m[5] * d[2])
        + d[2] * (m[6] * d[0] + m[7] * d[1] + m[8] * d[2])
    )


def inverse(S: FloatArray) -> FloatArray:
    """S⁻¹ of the 3 × 3 innovation covariance; its pseudo-inverse where S is singular (an
    ideal fix, R = 0, on a covariance that is still 0)."""
    try:
        return np.linalg.inv(S)
    except np.linalg.LinAlgError:
        return np.linalg.pinv(S, hermitian=True)
