"""The model's functions of a body motion: inverse dynamics, and what the motion asks of the floor.

A reference gives a body velocity ν and acceleration ν̇; the model turns them into the state,
currents and voltages that produce them (:attr:`~mecanum_mpc.model.PlatformModel.inverse_dynamics`),
and into the contact forces, normal loads, friction efforts and friction bound of that motion
(``motion_forces``, ``motion_normal_loads``, ``motion_friction_bound``), each also as a
``*_param`` function of p = (m_R, μ, J_R). Built here from the model's own expressions (its
inertia matrix, gyroscopic force, motor equations and contact forces), once, by
:class:`~mecanum_mpc.model.PlatformModel`'s constructor; read them there.

For n = 3 the torques are unique, τ = J·K·ν̇ + K⁻ᵀ·c; for n >= 4 the least-squares (minimum
‖τ‖) torques τ = K·(KᵀK)⁻¹·(M·ν̇ + c), to which any combination of internal torques may be
added (the module docstring of :mod:`mecanum_mpc.model`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from mecanum_mpc.load_transfer import bound_expressions, effort_expression, turning_acceleration
from mecanum_mpc.motor import current_for_torque, holding_voltage

if TYPE_CHECKING:
    from mecanum_mpc.model import ModelSymbols, PlatformModel

NominalSpec = tuple[str, tuple, list[str], list, list[str]]
"""(name, inputs, input names, outputs, output names) of a function the model builds both as
``<name>_param(*inputs, p)`` and at its nominal p (``PlatformModel._with_nominal``)."""


def inverse_dynamics_param(
    model: PlatformModel,
    s: ModelSymbols,
    inertia: ca.SX,
    Q: ca.DM,
    W: ca.DM | None,
    S: ca.DM | None,
) -> ca.Function:
    """(v, a, w, p) -> (x, i, u): the state, currents [A] and voltages [V] of a body motion.

    Parameters
    ----------
    model : the model being built (its geometry, sizes and motor constants)
    s : its symbols
    inertia : M_q(p), the inertia matrix on q̇ (eq. 14 for n = 3), shape (3, 3)
    Q, W, S : q̇ = Q·ν, φ = W·q̇, ν = S·q̇ (``None``: the identity)
    """
    v, a = ca.SX.sym("v", 3), ca.SX.sym("a", 3)
    qdot, qddot = Q @ v, Q @ a
    phi = qdot if W is None else W @ qdot
    inertia_v = ca.substitute(inertia, s.x, ca.DM.zeros(model.n_states))
    gyro = model._gyroscopic_term(s.p[0], v)
    generalised = inertia_v @ qddot + (gyro if S is None else S.T @ gyro)
    if W is None:
        torque = generalised
    else:  # least squares: τ = K·(KᵀK)⁻¹·Q_gen, the minimum-norm solution of Kᵀ·τ = Q_gen
        K = model.speed_matrix
        torque = ca.DM(K @ np.linalg.inv(K.T @ K)) @ generalised
    current = current_for_torque(model._source, phi, torque, s.w)
    voltage = holding_voltage(model._source, phi, current)
    return ca.Function(
        "inverse_dynamics",
        [v, a, s.w, s.p],
        [ca.vertcat(qdot, current), current, voltage],
        ["v", "a", "w", "p"],
        ["x", "i", "u"],
    )


def motion_functions(
    model: PlatformModel, s: ModelSymbols
) -> tuple[ca.Function, list[NominalSpec]]:
    """The nominal ``inverse_dynamics(v, a, w)`` and the specs of the motion's floor functions.

    The contact forces, loads and efforts of the motion of ``inverse_dynamics`` (currents
    settled): what a reference asks of the floor. For n = 3 exactly F = E⁻ᵀ·(M_b·a + c(v)); for
    n >= 4 the least-squares torques (no internal forces). Needs the model's
    ``inverse_dynamics_param`` and ``contact_force_param``.

    Returns
    -------
    inverse_dynamics : (v, a, w) -> (x, i, u) at the nominal p
    specs : ``motion_forces`` (F [N], u_m [-]), ``motion_normal_loads`` (N [N]) and
        ``motion_friction_bound`` (upper, lower, lift [N]), for ``PlatformModel._with_nominal``
    """
    p0 = ca.DM(model.nominal_p)
    v, a = ca.SX.sym("v", 3), ca.SX.sym("a", 3)
    inverse_dynamics = ca.Function(
        "inverse_dynamics",
        [v, a, s.w],
        model.inverse_dynamics_param(v, a, s.w, p0),
        ["v", "a", "w"],
        ["x", "i", "u"],
    )
    x_motion = model.inverse_dynamics_param(v, a, s.w, s.p)[0]
    force_motion = model.contact_force_param(x_motion, s.w, s.p)
    loads = model.load_distribution.expression(
        s.p[0], a[0:2] + turning_acceleration(v, gyroscopic=model.gyroscopic)
    )
    effort = effort_expression(force_motion, s.p[1], loads, model.load_distribution, s.p[0])
    vaw, names = (v, a, s.w), ["v", "a", "w"]
    return inverse_dynamics, [
        ("motion_forces", vaw, names, [force_motion, effort], ["F", "u_m"]),
        ("motion_normal_loads", (v, a), ["v", "a"], [loads], ["N"]),
        (
            "motion_friction_bound",
            vaw,
            names,
            bound_expressions(force_motion, s.p[1], loads),
            ["upper", "lower", "lift"],
        ),
    ]
