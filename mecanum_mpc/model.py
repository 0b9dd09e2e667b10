"""The symbolic platform model in CasADi: the single source of truth (eqs. 7–36, any n >= 3).

Paper robot (n = 3). State x = (ω_1, ω_2, ω_3, i_1, i_2, i_3) [rad/s ×3, A ×3], eq. (22): motor
speeds and armature currents. Input u = (u_n1, u_n2, u_n3) [V]: motor voltages. Disturbance
w = (M_w1, M_w2, M_w3) [N·m]: load torques at the wheels, eq. (21), entering the motor as M/n
(eq. 19). Uncertain parameters p = (m_R [kg], μ [-], J_R [kg·m²]) are symbolic inputs of every
``*_param`` function, so that robust or adaptive controllers can vary them.

Any n (a :class:`~mecanum_mpc.platform.Platform`). The generalised velocity q̇ is φ for n = 3
(the paper's choice; K is square) and the body velocity ν = (v_x, v_y, ω) for n >= 4, where the
n motor speeds are not independent (n − 3 rolling relations fix them). Two constant matrices
say what q̇ is: motor speeds φ = W·q̇ and body velocity ν = S·q̇, with (W, S) = (I, K⁻¹) for
n = 3 and (K, I) for n >= 4. The state is x = (q̇, i) of size 3 + n: (φ, i) for the paper's
robot, (ν, i) otherwise. Inputs u and disturbances w are per wheel (n each).

Dynamics (Lagrange, eq. 7). The kinetic energy eqs. (8)–(12),

    E_k = ½·φᵀ·J_u·φ + ½·νᵀ·M_b·ν,   J_u = diag(J_M + (J_w + J_g)/n_g²),  M_b = diag(m, m, J_R),

is a quadratic form in q̇ whose Hessian is the inertia matrix M_q = Wᵀ·J_u·W + Sᵀ·M_b·S (for
n = 3 the paper's J = J_u + K⁻ᵀ·M_b·K⁻¹, eqs. 14–17; derived with CasADi, not typed in). The
motor torques act through Wᵀ; in the rotating body frame Newton's law gains the gyroscopic
force c(ν) = (−m·ω·v_y, m·ω·v_x, 0), acting through Sᵀ. With the motor equations (18)–(19):

    M_q·q̈ = Wᵀ·τ − Sᵀ·c(ν),   τ = k_m·i − b·φ − M_w/n_g,   L_A·i̇ = u_n − R_A·i − φ/k_n.

Contact forces (eqs. 33–36). A free roller transmits force only along its own axis r_i, and
each wheel's own torque balance gives its contact force, for any n,

    J_u,i·φ̇_i = τ_i − a_i·F_i,   a_i = R_i·cos γ_i / n_g,i,

(the torque of a force along r_i is F·R·cos γ, not the paper's simplified F·R, eq. 36). For
n = 3 this equals the force from the body's equations M_b·ν̇ + c = Eᵀ·F (a test checks it); for
n >= 4 the body equations alone do not fix F.

Normal loads N(a) = m·(g·σ − h·Λ·a) from the moment balance with the CG at height h, at the
CG's inertial acceleration a = ν̇_xy + (−ω·v_y, ω·v_x) (:mod:`mecanum_mpc.load_transfer`);
m·g/n (eq. 33, the same expression) for h = 0 and wheels centred on the CG. Effort
u_m = F/(μ·N(a)); the bound is linear: F − μ·N(a) <= 0, −F − μ·N(a) <= 0, N(a) >= 0.

Redundancy (n >= 4). The n − 3 columns of :attr:`PlatformModel.internal_torques` span the null
space of Kᵀ: motor-torque combinations that the rolling constraints cancel, so they change no
acceleration (of the body or of any wheel) and only shift the contact forces by their own
value over a_i: the wheels push against each other. They cost current and traction, and they
can move traction from a wheel near its limit to one with margin (traction allocation).

Inverse dynamics (:attr:`PlatformModel.inverse_dynamics`): body velocity ν, acceleration ν̇ and
load torques → state, currents, voltages. For n = 3 the torques are unique,
τ = J·K·ν̇ + K⁻ᵀ·c; for n >= 4 the model picks the least-squares (minimum ‖τ‖) solution
τ = K·(KᵀK)⁻¹·(M·ν̇ + c), to which any combination of internal torques may be added.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from mecanum_mpc import kinematics
from mecanum_mpc.casadi_lock import builds_casadi
from mecanum_mpc.load_transfer import bound_expressions, effort_expression, turning_acceleration
from mecanum_mpc.motor import (
    MotorConstants,
    current_for_torque,
    current_rate,
    holding_voltage,
    motor_torque,
    quasi_steady_current,
)
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.platform import Platform

__all__ = [
    "BODY_VELOCITY_NAMES",
    "BODY_VELOCITY_UNITS",
    "N_DISTURBANCES",
    "N_INPUTS",
    "N_PARAMS",
    "N_STATES",
    "STATE_NAMES",
    "STATE_UNITS",
    "Coordinates",
    "ModelSymbols",
    "MotorConstants",
    "PlatformModel",
    "body_mass_matrix",
    "current_for_torque",
    "current_rate",
    "gyroscopic_force",
    "holding_voltage",
    "motor_torque",
    "quasi_steady_current",
]

# The paper robot's sizes (n = 3); a model's own sizes are its n_states, n_inputs, ... .
N_STATES = 6
N_INPUTS = 3
N_DISTURBANCES = 3
N_PARAMS = 3

STATE_NAMES = ("omega_1", "omega_2", "omega_3", "i_1", "i_2", "i_3")
STATE_UNITS = ("rad/s", "rad/s", "rad/s", "A", "A", "A")
BODY_VELOCITY_NAMES = ("v_x", "v_y", "omega_R")
BODY_VELOCITY_UNITS = ("m/s", "m/s", "rad/s")

Symbolic = ca.SX | ca.MX | ca.DM


class Coordinates(enum.Enum):
    """The generalised velocity q̇ in the state x = (q̇, i)."""

    MOTOR_SPEEDS = "motor_speeds"  # q̇ = φ (n = 3, the paper's choice)
    BODY_VELOCITY = "body_velocity"  # q̇ = ν = (v_x, v_y, ω) (n >= 4)


def body_mass_matrix(mass: Symbolic, yaw_inertia: Symbolic) -> Symbolic:
    """M_b = diag(m_R, m_R, J_R), eqs. (10)–(12) [kg, kg, kg·m²]."""
    return ca.diag(ca.vertcat(mass, mass, yaw_inertia))


def gyroscopic_force(mass: Symbolic, body_velocity: Symbolic) -> Symbolic:
    """c(u*) = m_R·(−ω_R·v_y, ω_R·v_x, 0) [N, N, N·m]: the body frame turns with the body."""
    vx, vy, wz = body_velocity[0], body_velocity[1], body_velocity[2]
    return ca.vertcat(-mass * wz * vy, mass * wz * vx, 0)


@dataclass(frozen=True)
class ModelSymbols:
    """The CasADi symbols the model's expressions are written in."""

    x: ca.SX
    u: ca.SX
    w: ca.SX
    p: ca.SX


class PlatformModel:
    """The CasADi model (eqs. 18–36 for n = 3; any n, see the module docstring).

    Built once; every attribute below is a compiled-graph :class:`casadi.Function` that accepts
    numbers (DM/ndarray), SX or MX, so controllers and the simulator use the same equations.
    Shapes below use n = ``n_wheels`` and nx = ``n_states`` = 3 + n.

    Parameters
    ----------
    platform : the paper's :class:`PlatformParams`, or any :class:`Platform` (nominal values of
        the uncertain parameters p).
    gyroscopic : include the body-frame terms c(u*) (default). ``False`` gives the paper's
        linear model.

    Attributes
    ----------
    ode(x, u, w) -> ẋ, shape (nx,)  [rad/s² or m/s², rad/s²; A/s]
    body_velocity(x) -> u*, shape (3,)  [m/s, m/s, rad/s]
    motor_speeds(x) -> φ, shape (n,)  [rad/s]
    contact_force(x, w) -> F, shape (n,)  [N], along each roller axis
    friction_effort(x, w) -> u_m = F/(μ·N(a)), shape (n,)  [-], eq. (35) on the true loads
    inertial_acceleration(x, w) -> a, shape (2,) [m/s²]: the CG's, in body axes
    normal_loads_of_state(x, w) -> N, shape (n,) [N], at that acceleration (< 0: lifts)
    normal_loads_of_acceleration(a) -> N, shape (n,) [N], for a given a, shape (2,) [m/s²]
    friction_bound(x, w) -> (upper, lower, lift) = (F − μ·N, −F − μ·N, −N), shape (n,) each [N],
        all <= 0 when no wheel slips or lifts; friction_bound_quasi_steady(x, u, w): the same
        with the quasi-steady current of u
    friction_effort_quasi_steady(x, u, w) -> u_m with i replaced by the quasi-steady current
        of voltage u at speed φ: where u_m peaks just after a voltage change
    voltage_ratio(u) -> u/U_max  [-]; |.| <= 1 is the constraint
    output(x, u, w) -> y = (u*, i, u_m), shape (3 + 2n,)
    inverse_dynamics(v, a, w) -> (x, i, u): the state, currents [A] and voltages [V] that give
        body velocity v and acceleration a [m/s², rad/s²] under load w (currents settled)
    quasi_steady_current(φ, u) -> i, shape (n,) [A]; motor_torque(x, w) -> τ, shape (n,) [N·m]
    current_for_force(φ, φ̇, F, w) -> i [A]: each wheel's torque balance solved for the current
        that transmits contact force F [N] (traction allocation, the plant's steady rolling)
    holding_voltage(φ, i) -> u = R_A·i + φ/k_n [V], eq. (18) with i̇ = 0
    motion_forces(v, a, w) -> (F [N], u_m [-]), shape (n,) each: the contact forces and efforts
        of the motion of inverse_dynamics (what a reference asks of the floor)
    motion_normal_loads(v, a) -> N [N]; motion_friction_bound(v, a, w) -> (upper, lower, lift)
        [N]: the loads and the linear bound of that motion
    effort_of_force(F) -> F/(μ·N) at rest, shape (n,) [-]; normal_loads_param(p) -> N at rest
    ode_param, contact_force_param, friction_effort_param, friction_effort_quasi_steady_param,
    inverse_dynamics_param, motion_forces_param, effort_of_force_param and the ``*_param`` of
        every load and bound function: the same with a trailing p = (m_R, μ, J_R).
    load_distribution : :class:`~mecanum_mpc.load_transfer.LoadDistribution` (σ, Λ, h).
    speed_matrix : K, shape (n, 3); contact_matrix : E, shape (n, 3);
    contact_levers : a_i, shape (n,) [m]; internal_torques : shape (n, n − 3), orthonormal.
    n_wheels, n_states, n_inputs, n_disturbances, n_params, coordinates : sizes and the meaning
        of the first three states (:class:`Coordinates`).
    """

    @builds_casadi
    def __init__(self, platform: PlatformParams | Platform, *, gyroscopic: bool = True) -> None:
        if isinstance(platform, PlatformParams):
            self._params: PlatformParams | None = platform
            self._params_problem = ""
            self.platform = Platform.from_params(platform)
        elif isinstance(platform, Platform):
            self.platform = platform
            try:
                self._params = platform.to_params()
                self._params_problem = ""
            except ValueError as exc:
                self._params, self._params_problem = None, str(exc)
        else:
            raise TypeError(f"platform must be PlatformParams or Platform, got {platform!r}")
        self.load_distribution = self.platform.load_distribution
        # The paper's PlatformParams keep their own kinematics and scalar motor constants, so its
        # expressions stay exactly as they were.
        geometry = self._source = platform
        self.gyroscopic = gyroscopic
        self.n_wheels = self.platform.n_wheels
        n = self.n_wheels
        self.n_states, self.n_inputs, self.n_disturbances, self.n_params = 3 + n, n, n, N_PARAMS
        self.coordinates = Coordinates.MOTOR_SPEEDS if n == 3 else Coordinates.BODY_VELOCITY
        self.speed_matrix = kinematics.speed_matrix(geometry)
        self.contact_matrix = kinematics.contact_matrix(geometry)
        self.contact_levers = kinematics.contact_levers(geometry)
        self.internal_torques = kinematics.internal_speed_relations(geometry)
        # Scalars for PlatformParams: the paper's expressions stay exactly as they were.
        self.motor_constants = MotorConstants.of(platform)
        self.supply_voltage_v = self.platform.supply_voltage_v
        body = self.platform
        self.nominal_p = np.array([body.mass_kg, body.friction_coefficient, body.yaw_inertia_kgm2])
        sym = ModelSymbols(
            x=ca.SX.sym("x", self.n_states),
            u=ca.SX.sym("u", n),
            w=ca.SX.sym("w", n),
            p=ca.SX.sym("p", N_PARAMS),
        )
        self.symbols = sym
        self._build(sym)

    @property
    def params(self) -> PlatformParams:
        """The paper robot's :class:`PlatformParams` (the paper's kind of platform only).

        Raises ``ValueError`` for other platforms: use :attr:`platform` and the model's
        functions there.
        """
        if self._params is None:
            raise ValueError(f"PlatformModel.params: {self._params_problem}")
        return self._params

    # Construction ------------------------------------------------------------------------
    def _velocity_maps(self) -> tuple[ca.DM | None, ca.DM | None, ca.DM]:
        """(W, S, Q): φ = W·q̇, ν = S·q̇, q̇ = Q·ν; ``None`` stands for the identity."""
        K = ca.DM(self.speed_matrix)
        if self.coordinates is Coordinates.MOTOR_SPEEDS:
            return None, ca.DM(np.linalg.inv(self.speed_matrix)), K
        return K, None, ca.DM.eye(3)

    def _with_nominal(self, name, inputs, in_names, outputs, out_names) -> None:
        """Set ``<name>_param(*inputs, p)`` and ``<name>(*inputs)`` at the nominal p."""
        p, p0 = self.symbols.p, ca.DM(self.nominal_p)
        setattr(
            self,
            f"{name}_param",
            ca.Function(name, [*inputs, p], outputs, [*in_names, "p"], out_names),
        )
        nominal = [ca.substitute(out, p, p0) for out in outputs]
        setattr(self, name, ca.Function(name, list(inputs), nominal, in_names, out_names))

    def _build(self, s: ModelSymbols) -> None:
        n = self.n_wheels
        c = self.motor_constants.cast(s.x)
        W, S, Q = self._velocity_maps()
        qdot, i = s.x[0:3], s.x[3 : 3 + n]
        mass, mu, yaw_inertia = s.p[0], s.p[1], s.p[2]
        phi = qdot if W is None else W @ qdot
        body_velocity = qdot if S is None else S @ qdot
        m_b = body_mass_matrix(mass, yaw_inertia)

        j_u = c.drive_inertia_kgm2
        drive_energy = 0.5 * (
            j_u * ca.dot(phi, phi) if np.isscalar(j_u) else ca.dot(j_u * phi, phi)
        )
        energy = drive_energy + 0.5 * ca.bilin(m_b, body_velocity, body_velocity)
        inertia = ca.hessian(energy, qdot)[0]
        self.inertia_matrix_param = ca.Function("inertia_matrix", [s.p], [inertia])
        gyro = gyroscopic_force(mass, body_velocity) if self.gyroscopic else ca.SX.zeros(3)
        self.gyroscopic_force_param = ca.Function("gyroscopic_force", [s.x, s.p], [gyro])

        torque = motor_torque(self._source, phi, i, s.w)
        drive = torque if W is None else W.T @ torque
        body = gyro if S is None else S.T @ gyro
        q_ddot = ca.solve(inertia, drive - body)
        i_dot = current_rate(self._source, phi, i, s.u)
        x_dot = ca.vertcat(q_ddot, i_dot)

        # Each wheel's torque balance J_u,i·φ̇_i = τ_i − a_i·F_i (valid for any n).
        phi_dot = q_ddot if W is None else W @ q_ddot
        levers = ca.DM(self.contact_levers)
        force = (torque - c.drive_inertia_kgm2 * phi_dot) / levers
        # Normal loads from the moment balance at the CG's inertial acceleration (load_transfer).
        nu_dot = q_ddot if S is None else S @ q_ddot
        accel = nu_dot[0:2] + turning_acceleration(body_velocity, gyroscopic=self.gyroscopic)
        loads = self.load_distribution.expression(mass, accel)
        effort = effort_expression(force, mu, loads, self.load_distribution, mass)
        i_qs = quasi_steady_current(self._source, phi, s.u)
        effort_qs = ca.substitute(effort, i, i_qs)
        bound = bound_expressions(force, mu, loads)

        args = [s.x, s.u, s.w, s.p]
        self.ode_param = ca.Function("ode", args, [x_dot], ["x", "u", "w", "p"], ["xdot"])
        self.contact_force_param = ca.Function("contact_force", [s.x, s.w, s.p], [force])
        self.friction_effort_param = ca.Function("friction_effort", [s.x, s.w, s.p], [effort])
        self.friction_effort_quasi_steady_param = ca.Function(
            "friction_effort_quasi_steady", args, [effort_qs]
        )
        self.kinetic_energy_param = ca.Function("kinetic_energy", [s.x, s.p], [energy])
        static = self.load_distribution.expression(mass, ca.DM.zeros(2))
        self.normal_loads_param = ca.Function("normal_loads", [s.p], [static])
        f_sym = ca.SX.sym("F", n)
        self.effort_of_force_param = ca.Function(
            "effort_of_force",
            [f_sym, s.p],
            [effort_expression(f_sym, mu, static, self.load_distribution, mass)],
            ["F", "p"],
            ["u_m"],
        )
        xw, bound_names = (s.x, s.w), ["upper", "lower", "lift"]
        self._with_nominal("inertial_acceleration", xw, ["x", "w"], [accel], ["a"])
        self._with_nominal("normal_loads_of_state", xw, ["x", "w"], [loads], ["N"])
        self._with_nominal("friction_bound", xw, ["x", "w"], bound, bound_names)
        qs_bound = [ca.substitute(g, i, i_qs) for g in bound]
        self._with_nominal(
            "friction_bound_quasi_steady", (s.x, s.u, s.w), ["x", "u", "w"], qs_bound, bound_names
        )
        a_sym = ca.SX.sym("a", 2)
        self._with_nominal(
            "normal_loads_of_acceleration",
            (a_sym,),
            ["a"],
            [self.load_distribution.expression(mass, a_sym)],
            ["N"],
        )
        self._build_inverse_dynamics(s, inertia, Q, W, S)
        self._build_nominal(s, x_dot, force, effort, effort_qs, body_velocity, phi, torque)

    def _build_inverse_dynamics(self, s: ModelSymbols, inertia, Q, W, S) -> None:
        """(v, a, w, p) -> (x, i, u): minimum-norm torques for n >= 4 (module docstring)."""
        v, a = ca.SX.sym("v", 3), ca.SX.sym("a", 3)
        qdot, qddot = Q @ v, Q @ a
        phi = qdot if W is None else W @ qdot
        inertia_v = ca.substitute(inertia, s.x, ca.DM.zeros(self.n_states))
        gyro = gyroscopic_force(s.p[0], v) if self.gyroscopic else ca.SX.zeros(3)
        generalised = inertia_v @ qddot + (gyro if S is None else S.T @ gyro)
        if W is None:
            torque = generalised
        else:  # least squares: τ = K·(KᵀK)⁻¹·Q_gen, the minimum-norm solution of Kᵀ·τ = Q_gen
            K = self.speed_matrix
            torque = ca.DM(K @ np.linalg.inv(K.T @ K)) @ generalised
        current = current_for_torque(self._source, phi, torque, s.w)
        voltage = holding_voltage(self._source, phi, current)
        self.inverse_dynamics_param = ca.Function(
            "inverse_dynamics",
            [v, a, s.w, s.p],
            [ca.vertcat(qdot, current), current, voltage],
            ["v", "a", "w", "p"],
            ["x", "i", "u"],
        )

    def _build_nominal(self, s, x_dot, force, effort, effort_qs, body_velocity, phi, torque):
        p0 = ca.DM(self.nominal_p)
        n = self.n_wheels

        def nominal(expr: ca.SX) -> ca.SX:
            return ca.substitute(expr, s.p, p0)

        self.ode = ca.Function("ode", [s.x, s.u, s.w], [nominal(x_dot)], ["x", "u", "w"], ["xdot"])
        self.body_velocity = ca.Function("body_velocity", [s.x], [body_velocity])
        self.motor_speeds = ca.Function("motor_speeds", [s.x], [phi])
        self.motor_torque = ca.Function("motor_torque", [s.x, s.w], [torque])
        self.contact_force = ca.Function("contact_force", [s.x, s.w], [nominal(force)])
        self.friction_effort = ca.Function("friction_effort", [s.x, s.w], [nominal(effort)])
        self.friction_effort_quasi_steady = ca.Function(
            "friction_effort_quasi_steady", [s.x, s.u, s.w], [nominal(effort_qs)]
        )
        self.voltage_ratio = ca.Function(
            "voltage_ratio", [s.u], [s.u / self.platform.supply_voltage_v]
        )
        y = ca.vertcat(body_velocity, s.x[3 : 3 + n], nominal(effort))
        self.output = ca.Function("output", [s.x, s.u, s.w], [y], ["x", "u", "w"], ["y"])
        self.kinetic_energy = ca.Function(
            "kinetic_energy", [s.x], [nominal(self.kinetic_energy_param(s.x, s.p))]
        )
        phi_sym = ca.SX.sym("phi", n)
        self.quasi_steady_current = ca.Function(
            "quasi_steady_current",
            [phi_sym, s.u],
            [quasi_steady_current(self._source, phi_sym, s.u)],
            ["phi", "u"],
            ["i"],
        )
        f_sym = ca.SX.sym("F", n)
        self.effort_of_force = ca.Function(
            "effort_of_force", [f_sym], [self.effort_of_force_param(f_sym, p0)], ["F"], ["u_m"]
        )
        phi_dot_sym, i_sym = ca.SX.sym("phi_dot", n), ca.SX.sym("i", n)
        # Each wheel's torque balance solved for the current: the force F_i it must transmit.
        wheel_torque = (
            self.motor_constants.cast(phi_sym).drive_inertia_kgm2 * phi_dot_sym
            + ca.DM(self.contact_levers) * f_sym
        )
        self.current_for_force = ca.Function(
            "current_for_force",
            [phi_sym, phi_dot_sym, f_sym, s.w],
            [current_for_torque(self._source, phi_sym, wheel_torque, s.w)],
            ["phi", "phi_dot", "F", "w"],
            ["i"],
        )
        self.holding_voltage = ca.Function(
            "holding_voltage",
            [phi_sym, i_sym],
            [holding_voltage(self._source, phi_sym, i_sym)],
            ["phi", "i"],
            ["u"],
        )
        v, a = ca.SX.sym("v", 3), ca.SX.sym("a", 3)
        self.inverse_dynamics = ca.Function(
            "inverse_dynamics",
            [v, a, s.w],
            self.inverse_dynamics_param(v, a, s.w, p0),
            ["v", "a", "w"],
            ["x", "i", "u"],
        )
        # The contact forces, loads and efforts of that motion (currents settled): what a
        # reference asks of the floor. For n = 3 exactly F = E⁻ᵀ·(M_b·a + c(v)); for n >= 4 the
        # least-squares torques of inverse_dynamics (no internal forces).
        x_motion = self.inverse_dynamics_param(v, a, s.w, s.p)[0]
        force_motion = self.contact_force_param(x_motion, s.w, s.p)
        loads = self.load_distribution.expression(
            s.p[0], a[0:2] + turning_acceleration(v, gyroscopic=self.gyroscopic)
        )
        effort = effort_expression(force_motion, s.p[1], loads, self.load_distribution, s.p[0])
        vaw, names = (v, a, s.w), ["v", "a", "w"]
        self._with_nominal("motion_forces", vaw, names, [force_motion, effort], ["F", "u_m"])
        self._with_nominal("motion_normal_loads", (v, a), ["v", "a"], [loads], ["N"])
        self._with_nominal(
            "motion_friction_bound",
            vaw,
            names,
            bound_expressions(force_motion, s.p[1], loads),
            ["upper", "lower", "lift"],
        )

    # Numeric conveniences ---------------------------------------------------------------
    @property
    def state_names(self) -> tuple[str, ...]:
        """Names of the n_states states: (ω_1.., i_1..) for n = 3, (v_x, v_y, ω_R, i_1..) else."""
        n = self.n_wheels
        speeds = (
            tuple(f"omega_{k + 1}" for k in range(3))
            if self.coordinates is Coordinates.MOTOR_SPEEDS
            else BODY_VELOCITY_NAMES
        )
        return speeds + tuple(f"i_{k + 1}" for k in range(n))

    @property
    def state_units(self) -> tuple[str, ...]:
        """Units of the states, as :attr:`state_names`."""
        speeds = (
            ("rad/s",) * 3 if self.coordinates is Coordinates.MOTOR_SPEEDS else BODY_VELOCITY_UNITS
        )
        return speeds + ("A",) * self.n_wheels

    @property
    def inertia_matrix(self) -> NDArray[np.float64]:
        """M_q at the nominal parameters, shape (3, 3): J of eq. (14) on φ [kg·m²] for n = 3,
        M_b + Kᵀ·J_u·K on ν [kg, kg·m, kg·m²] for n >= 4."""
        return np.array(self.inertia_matrix_param(self.nominal_p))

    @property
    def internal_currents(self) -> NDArray[np.float64]:
        """internal_torques / k_m per wheel, shape (n, n − 3) [A per unit]: current combinations
        that move nothing."""
        k_m = np.broadcast_to(self.motor_constants.torque_constant_nm_per_a, (self.n_wheels,))
        return self.internal_torques / k_m[:, None]

    def measured_channels(self, state: NDArray) -> NDArray[np.float64]:
        """The sensor channels (φ, i) that a model state shows, shape (2n,) [rad/s; A]: the
        state itself for n = 3 (its coordinates are φ), (K·ν, i) for n >= 4 (eq. (3))."""
        x = np.asarray(state, dtype=float)
        if self.coordinates is Coordinates.MOTOR_SPEEDS:
            return x
        return np.concatenate([self.speed_matrix @ x[:3], x[3:]])

    @property
    def normal_loads(self) -> NDArray[np.float64]:
        """N_i at rest at the nominal parameters, shape (n,) [N]."""
        return np.array(self.normal_loads_param(self.nominal_p)).ravel()

    def steady_state(
        self, body_velocity: NDArray, load_torque: NDArray | None = None
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """State and voltages that hold a constant body-frame velocity (ẋ = 0).

        :attr:`inverse_dynamics` at zero acceleration: motor speeds from eq. (3); currents from
        eq. (19) with φ̇ = 0 (gyroscopic force included when enabled; minimum-norm torques for
        n >= 4); voltages from eq. (18) with i̇ = 0.

        Parameters
        ----------
        body_velocity : shape (3,)  [m/s, m/s, rad/s]
        load_torque : shape (n,)  [N·m], default zero

        Returns
        -------
        x : shape (3 + n,)  [rad/s or m/s, rad/s; A];  u : shape (n,)  [V]
        """
        n = self.n_wheels
        w = np.zeros(n) if load_torque is None else np.asarray(load_torque, dtype=float)
        x, _, u = self.inverse_dynamics(np.asarray(body_velocity, dtype=float), np.zeros(3), w)
        return np.array(x).ravel(), np.array(u).ravel()
