"""The NMPC's state with the world pose appended: (x, X, Y, θ) and its pose-error residual.

Pose tracking (:attr:`~mecanum_mpc.controllers.tuning.TrackingMode.POSE`) predicts the pose
with the exact planar kinematics of the model's body velocity ν = ``model.body_velocity(x)``,

    Ẋ = cos θ·v_x − sin θ·v_y,   Ẏ = sin θ·v_x + cos θ·v_y,   θ̇ = ω,

appended to the model's ODE (:class:`PoseAugmentedDynamics`), so that the pose is integrated by
the same discretisation as the rest of the state (the Radau IIA collocation or shooting step).
The pose does not feed back into (q̇, i): the model's part of every step is unchanged.

The cost's pose error is expressed in the reference's path frame: the world position error
rotated by −θ_ref (along-track, cross-track), and the heading error θ − θ_ref. The heading is
unwrapped onto the reference's branch before it enters the NLP (:func:`unwrap_onto`), so the
heading error is the wrapped difference and the residual stays linear in the NLP's variables
(θ_ref is a parameter): the Gauss–Newton Hessian the RTI builds once stays exact.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from mecanum_mpc.model import PlatformModel

FloatArray = NDArray[np.float64]

POSE_SIZE = 3
POSE_SCALE = np.ones(POSE_SIZE)
"""Scales of (X, Y, θ) in the NLP's variables [m, m, rad]: the errors that matter are O(1 m)."""

__all__ = [
    "POSE_SCALE",
    "POSE_SIZE",
    "PoseAugmentedDynamics",
    "path_frame_error",
    "unwrap_onto",
    "validate_pose",
]


class PoseAugmentedDynamics:
    """``model.ode`` with the planar pose kinematics appended (module docstring).

    Has what the discretisations use of a model (``n_states``, ``n_inputs``,
    ``n_disturbances``, ``ode``): x_aug = (x, X, Y, θ) of size 3 + n + 3.

    Parameters
    ----------
    model : the controller's model (any n)
    """

    def __init__(self, model: PlatformModel) -> None:
        self.model = model
        self.n_model = model.n_states
        self.n_states = model.n_states + POSE_SIZE
        self.n_inputs = model.n_inputs
        self.n_disturbances = model.n_disturbances

    def ode(self, x: ca.SX | ca.MX, u: ca.SX | ca.MX, w: ca.SX | ca.MX) -> ca.SX | ca.MX:
        """d/dt (x, X, Y, θ): the model's ẋ, then R(θ)·(v_x, v_y) and ω."""
        m = self.n_model
        nu = self.model.body_velocity(x[:m])
        theta = x[m + 2]
        c, s = ca.cos(theta), ca.sin(theta)
        pose_rate = ca.vertcat(c * nu[0] - s * nu[1], s * nu[0] + c * nu[1], nu[2])
        return ca.vertcat(self.model.ode(x[:m], u, w), pose_rate)


def path_frame_error(pose: ca.SX | ca.MX, pose_ref: ca.SX | ca.MX) -> ca.SX | ca.MX:
    """(along-track, cross-track, heading) error of ``pose`` against ``pose_ref``.

    The world position error rotated by −θ_ref, and θ − θ_ref (both headings on one branch,
    :func:`unwrap_onto`). Works on CasADi and on NumPy values of shape (3,)  [m, m, rad].
    """
    c, s = ca.cos(pose_ref[2]), ca.sin(pose_ref[2])
    dx, dy = pose[0] - pose_ref[0], pose[1] - pose_ref[1]
    return ca.vertcat(c * dx + s * dy, -s * dx + c * dy, pose[2] - pose_ref[2])


def unwrap_onto(heading: float, reference_heading: float) -> float:
    """``heading`` moved by a multiple of 2π to within π of ``reference_heading``  [rad]."""
    return (
        reference_heading
        + float(np.remainder(heading - reference_heading + np.pi, 2 * np.pi))
        - np.pi
    )


def validate_pose(pose: object) -> FloatArray:
    """``pose`` as a (3,) float array; ValueError unless 3 finite numbers (X, Y, θ)."""
    try:
        p = np.array(pose, dtype=float)
    except (TypeError, ValueError) as err:
        message = f"pose must be 3 finite numbers (X [m], Y [m], θ [rad]), got {pose!r}"
        raise ValueError(message) from err
    if p.shape != (POSE_SIZE,) or not all(map(math.isfinite, p.tolist())):  # per step: no ufunc
        raise ValueError(f"pose must be 3 finite numbers (X [m], Y [m], θ [rad]), got {pose!r}")
    return p
