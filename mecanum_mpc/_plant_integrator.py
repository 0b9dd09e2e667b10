"""Fixed-grid L-stable integrator of the (6 + 2n)-state plant, compiled into one CasADi Function.

Private helper of :mod:`mecanum_mpc.simulator`; see :class:`IntegratorSettings` for the scheme.

Why not CVODES: the regularised Coulomb contact makes the plant very stiff (rolling slip mode
≈ −μN/(s0·m_eff) ≈ −7·10⁴ 1/s with m_eff = J_u·(n/(R cos α))² ≈ 0.75 kg), and a CasADi
``integrator`` call costs far more than the 0.2 ms per control step the closed loop may spend.
A fixed graded grid with a stiffly accurate SDIRK scheme, solved in closed form except for a
n-dimensional friction equation, is accurate (tests compare it with scipy's Radau at rtol 1e-10)
and runs as a single compiled call per control interval.
"""

from __future__ import annotations

import math
import shutil
import tempfile
from dataclasses import dataclass

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from mecanum_mpc import kinematics
from mecanum_mpc._plant_contact import Traction
from mecanum_mpc.casadi_lock import builds_casadi
from mecanum_mpc.floor import FloorMap
from mecanum_mpc.model import (
    PlatformModel,
    body_mass_matrix,
    current_rate,
    gyroscopic_force,
    motor_torque,
)
from mecanum_mpc.motor import MotorConstants
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.platform import Platform

# SDIRK2 (Alexander 1977): two implicit-Euler-like stages of length γh, stiffly accurate,
# L-stable, second order. γ = 1 − 1/√2.
GAMMA = 1.0 - 1.0 / math.sqrt(2.0)

N_PLANT_STATES = 12  # the paper's robot; n wheels: plant_state_size(n) = 6 + 2n


def plant_state_size(n_wheels: int) -> int:
    """6 + 2n: φ (n), i (n), u* (3), pose (3)."""
    return 6 + 2 * n_wheels


@dataclass(frozen=True)
class IntegratorSettings:
    """Grid and solver settings of the plant integrator (a fixed-step scheme: no tolerances).

    Each control interval of length dt is split into substeps that start at
    ``initial_substep_s`` and grow by ``substep_growth`` up to ``max_substep_s``: the first
    substeps resolve the current's answer to the voltage step (L_A/R_A ≈ 0.18 ms) and with it
    the between-sample peak of the friction effort; the later ones follow the mechanical
    transient (time constants 36–120 ms). Every substep is one SDIRK2 step; each stage is solved
    exactly for the linear electrical/mechanical part and by Newton for the friction law:
    ``gauss_seidel_sweeps`` nonlinear Gauss–Seidel sweeps over the wheels (each a monotone
    scalar Newton of ``scalar_newton_iterations`` iterations from a start left of the root),
    then ``newton_iterations`` guarded full 3×3 Newton steps.

    Attributes
    ----------
    initial_substep_s : first substep after each voltage change [s]
    substep_growth : ratio between consecutive substeps [-], >= 1
    max_substep_s : longest substep [s]
    gauss_seidel_sweeps, scalar_newton_iterations, newton_iterations : see above [-]
    compile_c : compile the substep to C with the system compiler (CasADi JIT, about 2.5×
        faster per step); ``False`` keeps CasADi's virtual machine; ``None`` (default)
        compiles when a C compiler (``cc``/``gcc``) is on the PATH.
    """

    initial_substep_s: float = 2.5e-5
    substep_growth: float = 2.0
    max_substep_s: float = 1.0e-3
    gauss_seidel_sweeps: int = 2
    scalar_newton_iterations: int = 4
    newton_iterations: int = 2
    compile_c: bool | None = None

    def __post_init__(self) -> None:
        for name in ("initial_substep_s", "max_substep_s"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be a positive time in s, got {value!r}")
        if self.max_substep_s < self.initial_substep_s:
            raise ValueError("max_substep_s must be >= initial_substep_s")
        if not (math.isfinite(self.substep_growth) and self.substep_growth >= 1.0):
            raise ValueError(f"substep_growth must be >= 1, got {self.substep_growth!r}")
        for name in ("gauss_seidel_sweeps", "scalar_newton_iterations", "newton_iterations"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"{name} must be an integer >= 0, got {value!r}")
        if self.gauss_seidel_sweeps + self.newton_iterations == 0:
            raise ValueError("gauss_seidel_sweeps and newton_iterations cannot both be 0")

    def substeps(self, dt: float) -> NDArray[np.float64]:
        """Substep lengths covering one interval of length ``dt`` [s] exactly, shape (M,)."""
        steps: list[float] = []
        h, t = self.initial_substep_s, 0.0
        while t + h < dt * (1.0 - 1e-9):
            steps.append(h)
            t += h
            h = min(h * self.substep_growth, self.max_substep_s)
        remaining = dt - t
        if steps and remaining < 0.25 * steps[-1]:
            # Merge a sliver into the last substep rather than take a tiny final one.
            steps[-1] += remaining
        else:
            steps.append(remaining)
        return np.asarray(steps)


@dataclass(frozen=True)
class ContactLaw:
    """Regularised Coulomb law F = −μN·tanh(s/s0) and the plant's driver limits."""

    slip_velocity_scale_m_s: float
    current_limit_a: float | None


class PlantEquations:
    """The plant's equations in CasADi, from the model's building blocks, for n wheels.

    y = (φ (n) [rad/s], i (n) [A], u* (3) [m/s, m/s, rad/s], pose (3) [m, m, rad]).

    Parameters
    ----------
    geometry : the paper's PlatformParams (its scalar expressions, bit-for-bit as before) or
        any Platform.
    law : contact law and driver limits.
    floor : floor map (μ per wheel from the pose), or None for the platform's uniform μ.

    Attributes
    ----------
    ode : Function (y, u, w) -> ẏ, the plant ODE (used for reference solutions)
    contact : Function (y) -> (s [m/s], F [N]): slip velocity along each roller axis and
        contact force on the body
    loads : Function (y) -> (N [N], μ [-]): the true normal loads and floor friction
    """

    @builds_casadi
    def __init__(
        self, geometry: PlatformParams | Platform, law: ContactLaw, floor: FloorMap | None = None
    ) -> None:
        paper = isinstance(geometry, PlatformParams)
        self.source = geometry
        self.platform = Platform.from_params(geometry) if paper else geometry
        self.law = law
        self.n = n = self.platform.n_wheels
        self.n_states = plant_state_size(n)
        self.constants = MotorConstants.of(geometry)
        levers = kinematics.contact_levers(geometry)
        if paper:
            # The paper's wheels share one lever: a scalar keeps its compiled expressions.
            self.a: float | np.ndarray = float(levers[0])
            mass, yaw = geometry.mass_kg, geometry.yaw_inertia
        else:
            self.a = levers
            mass, yaw = geometry.mass_kg, geometry.yaw_inertia_kgm2
        self.mass = mass
        self.u_max = self.platform.supply_voltage_v
        self.E = kinematics.contact_matrix(geometry)
        self.traction = Traction(
            self.platform, floor, self.E, geometry.max_friction_force_n if paper else None
        )
        self.mu_n = self.traction.constant  # None when the loads or μ depend on the state
        self.mass_matrix = np.array(body_mass_matrix(mass, yaw))
        self.model = PlatformModel(geometry)
        self._rigid_velocity = None if n == 3 else np.linalg.pinv(self.model.speed_matrix)
        vs = ca.SX.sym("v", 3)
        gyro = gyroscopic_force(mass, vs)
        self.gyro = ca.Function("gyro", [vs], [gyro, ca.jacobian(gyro, vs)])

        y, u, w = ca.SX.sym("y", self.n_states), ca.SX.sym("u", n), ca.SX.sym("w", n)
        phi, cur, vel = y[0:n], y[n : 2 * n], y[2 * n : 2 * n + 3]
        pose = y[2 * n + 3 : 2 * n + 6]
        mu_n = self.state_traction(y)
        slip, force = self.slip_and_force(phi, vel, mu_n)
        ju = self.constants.cast(y).drive_inertia_kgm2
        phi_dot = (motor_torque(geometry, phi, cur, w) - self.a * force) / ju
        i_dot = current_rate(geometry, phi, cur, u)
        v_dot = ca.solve(ca.DM(self.mass_matrix), ca.DM(self.E.T) @ force - self.gyro(vel)[0])
        pose_dot = ca.vertcat(self.rotate(pose[2], vel), vel[2])
        self.ode = ca.Function(
            "plant_ode", [y, u, w], [ca.vertcat(phi_dot, i_dot, v_dot, pose_dot)]
        )
        self.contact = ca.Function("contact", [y], [slip, force])
        loads, mu = self.traction.loads_and_friction(y, self._lam(phi, vel))
        self.loads = ca.Function("loads", [y], [loads, mu])

    def _lam(self, phi: ca.SX, vel: ca.SX) -> ca.SX:
        slip = ca.DM(self.E) @ vel - self.a * phi
        return ca.tanh(slip / self.law.slip_velocity_scale_m_s)

    def state_traction(self, y: ca.SX) -> ca.SX | float | np.ndarray:
        """μ_i·N_i [N] at state y (the constant when there is one)."""
        if self.mu_n is not None:
            return self.mu_n
        n = self.n
        return self.traction.traction(y, self._lam(y[0:n], y[2 * n : 2 * n + 3]))

    def slip_and_force(
        self, phi: ca.SX, vel: ca.SX, mu_n: ca.SX | float | np.ndarray
    ) -> tuple[ca.SX, ca.SX]:
        """s = E·u* − (R cos γ/n)·φ and F = −μN·tanh(s/s0)."""
        slip = ca.DM(self.E) @ vel - self.a * phi
        if not np.isscalar(mu_n) and not isinstance(mu_n, ca.SX):
            mu_n = ca.DM(mu_n)
        return slip, -mu_n * ca.tanh(slip / self.law.slip_velocity_scale_m_s)

    @staticmethod
    def rotate(theta: ca.SX, vel: ca.SX) -> ca.SX:
        """World-frame (Ẋ, Ẏ) of the body velocity, as kinematics.body_to_world."""
        c, s = ca.cos(theta), ca.sin(theta)
        return ca.vertcat(c * vel[0] - s * vel[1], s * vel[0] + c * vel[1])

    def demanded_effort(self, y: ca.SX, w: ca.SX) -> ca.SX:
        """The rigid model's friction effort at the plant's (φ, i): the traction the drive
        torques would need if every wheel rolled (eq. 35), on the floor's μ under each wheel.

        For n >= 4 the model's state is (ν, i) with ν = K⁺·φ, the rigid motion closest to the
        plant's wheel speeds (exact while the wheels roll).
        """
        n = self.n
        phi = y[0:n]
        qdot = phi if self._rigid_velocity is None else ca.DM(self._rigid_velocity) @ phi
        effort = self.model.friction_effort(ca.vertcat(qdot, y[n : 2 * n]), w)
        if self.traction.floor is None:
            return effort
        mu = self.traction.friction(y[2 * n + 3 : 2 * n + 6])
        return effort * (self.platform.friction_coefficient / mu)

    # One implicit stage ------------------------------------------------------------------
    def solve_stage(
        self,
        r: ca.SX,
        beta: ca.SX,
        u: ca.SX,
        w: ca.SX,
        v_lin: ca.SX,
        lam0: ca.SX,
        mu_n: ca.SX | float | np.ndarray,
        settings: IntegratorSettings,
    ) -> tuple[ca.SX, ca.SX, ca.SX]:
        """Solve y = r + β·f(y) for the 3 + 2n dynamic states; returns (y, λ = tanh(s/s0),
        residual), with the traction μN held at ``mu_n``.

        Eqs. (18)–(19) are linear in (φ, i) and the body equation is linear in u* once c(u*)
        is linearised at ``v_lin`` (error O(h²) in the force, so the scheme stays second
        order). Eliminating them leaves φ = φ_free − d·F, u* = v_free + P·Eᵀ·F, hence
        s = s_free + W·F with W = E·P·Eᵀ + diag(a·d) symmetric positive definite (up to the
        small gyroscopic skew part), and the friction law gives s + W·(μN∘tanh(s/s0)) = s_free.
        """
        n = self.n
        c = self.constants.cast(r)
        L, R, kn = c.inductance_h, c.resistance_ohm, c.speed_constant_rad_per_vs
        km, b, ju, ng = (
            c.torque_constant_nm_per_a,
            c.damping_nms,
            c.drive_inertia_kgm2,
            c.gear_ratio,
        )
        a = self.a if np.isscalar(self.a) else ca.DM(self.a)
        E, Mb = ca.DM(self.E), ca.DM(self.mass_matrix)
        r_phi, r_i, r_v = r[0:n], r[n : 2 * n], r[2 * n : 2 * n + 3]
        ai = 1.0 / (1.0 + beta * R / L)
        i_aff = ai * (r_i + beta * u / L)  # i = i_aff − ge·φ
        ge = ai * beta / (L * kn)
        D = 1.0 + beta * b / ju + beta * km * ge / ju
        phi_free = (r_phi + beta / ju * (km * i_aff - w / ng)) / D
        d_phi = beta * a / (ju * D)
        c_lin, C = self.gyro(v_lin)
        A_inv = ca.inv(Mb + beta * C)
        v_free = A_inv @ (Mb @ r_v - beta * (c_lin - C @ v_lin))
        P = beta * A_inv
        if np.isscalar(self.a):
            W = E @ P @ E.T + a * d_phi * ca.SX.eye(n)
        else:
            W = E @ P @ E.T + ca.diag(a * d_phi)
        s_free = E @ v_free - a * phi_free
        slip, residual = self._solve_friction(s_free, W, lam0, mu_n, settings)
        lam = ca.tanh(slip / self.law.slip_velocity_scale_m_s)
        force = -(mu_n if np.isscalar(mu_n) or isinstance(mu_n, ca.SX) else ca.DM(mu_n)) * lam
        phi = phi_free - d_phi * force
        cur = i_aff - ge * phi
        vel = v_free + P @ (E.T @ force)
        return ca.vertcat(phi, cur, vel), lam, residual

    def _solve_friction(
        self,
        s_free: ca.SX,
        W: ca.SX,
        lam0: ca.SX,
        mu_n: ca.SX | float | np.ndarray,
        settings: IntegratorSettings,
    ) -> tuple[ca.SX, ca.SX]:
        """Solve g(s) = s + W·(μN∘tanh(s/s0)) − s_free = 0 for s (n,) [m/s]."""
        n, s0 = self.n, self.law.slip_velocity_scale_m_s
        scalar = bool(np.isscalar(mu_n))
        mu = [mu_n] * n if scalar else [mu_n[j] for j in range(n)]
        lam = [lam0[j] for j in range(n)]
        slip = [ca.SX(0.0)] * n
        for _ in range(settings.gauss_seidel_sweeps):
            for j in range(n):
                k = mu[j] * W[j, j]
                if scalar:  # the paper's expression, kept so that its plant is bit-for-bit
                    rhs = s_free[j] - mu_n * sum(W[j, m] * lam[m] for m in range(n) if m != j)
                else:
                    rhs = s_free[j] - sum(W[j, m] * (mu[m] * lam[m]) for m in range(n) if m != j)
                # s + k·tanh(s/s0) = rhs is increasing and concave on the side of its root;
                # Newton from sign(rhs)·max(|rhs| − k, 0), which lies between 0 and the root,
                # therefore converges monotonically.
                s = ca.sign(rhs) * ca.fmax(ca.fabs(rhs) - k, 0.0)
                for _ in range(settings.scalar_newton_iterations):
                    t = ca.tanh(s / s0)
                    s = s - (s + k * t - rhs) / (1.0 + k * (1.0 - t * t) / s0)
                slip[j] = s
                lam[j] = ca.tanh(s / s0)
        s_vec = (
            ca.vertcat(*slip)
            if settings.gauss_seidel_sweeps
            else ca.vertcat(*[s0 * ca.atanh(ca.fmin(ca.fmax(x, -0.999999), 0.999999)) for x in lam])
        )
        mu_col = None if scalar else ca.vertcat(*mu)

        def residual(s: ca.SX) -> ca.SX:
            if scalar:
                return s + mu_n * (W @ ca.tanh(s / s0)) - s_free
            return s + W @ (mu_col * ca.tanh(s / s0)) - s_free

        g = residual(s_vec)
        for _ in range(settings.newton_iterations):
            t = ca.tanh(s_vec / s0)
            if scalar:
                jac = ca.SX.eye(n) + mu_n * W @ ca.diag((1.0 - t * t) / s0)
            else:
                jac = ca.SX.eye(n) + W @ ca.diag(mu_col * (1.0 - t * t) / s0)
            trial = s_vec - ca.solve(jac, g)
            g_trial = residual(trial)
            # Guard: keep the step only if it lowers the residual.
            better = ca.norm_inf(g_trial) < ca.norm_inf(g)
            s_vec = ca.if_else(better, trial, s_vec)
            g = ca.if_else(better, g_trial, g)
        return s_vec, ca.norm_inf(g)

    # One substep -------------------------------------------------------------------------
    @builds_casadi
    def build_substep(self, settings: IntegratorSettings) -> ca.Function:
        """Function (y (6 + 2n), u (n), w (n), h) -> (y_next, diagnostics (4n + 6,)); the rows
        of the diagnostics are :func:`mecanum_mpc._plant_interval.diag_layout`.

        μN is evaluated once at the substep's start state (module _plant_contact) and held.
        """
        n = self.n
        nd = 2 * n + 3
        y, u, w, h = (
            ca.SX.sym("y", self.n_states),
            ca.SX.sym("u", n),
            ca.SX.sym("w", n),
            ca.SX.sym("h"),
        )
        c = self.constants.cast(y)
        u_app, limited = self._driver(y[0:n], u)
        beta = GAMMA * h
        yd = y[0:nd]
        mu_n = self.state_traction(y)
        slip_n, _ = self.slip_and_force(y[0:n], y[2 * n : nd], mu_n)
        lam_n = ca.tanh(slip_n / self.law.slip_velocity_scale_m_s)
        y1, lam1, res1 = self.solve_stage(yd, beta, u_app, w, y[2 * n : nd], lam_n, mu_n, settings)
        # Stage 2: Y2 = y_n + h·((1 − γ)·f(Y1) + γ·f(Y2)), with f(Y1) = (Y1 − y_n)/(γh).
        r2 = yd + (1.0 - GAMMA) / GAMMA * (y1 - yd)
        y2, lam2, res2 = self.solve_stage(r2, beta, u_app, w, y1[2 * n : nd], lam1, mu_n, settings)

        theta_n = y[nd + 2]
        theta_1 = theta_n + GAMMA * h * y1[nd - 1]
        theta_2 = theta_n + h * ((1.0 - GAMMA) * y1[nd - 1] + GAMMA * y2[nd - 1])
        q1 = ca.vertcat(self.rotate(theta_1, y1[2 * n : nd]), y1[nd - 1])
        q2 = ca.vertcat(self.rotate(theta_2, y2[2 * n : nd]), y2[nd - 1])
        pose = y[nd : nd + 3] + h * ((1.0 - GAMMA) * q1 + GAMMA * q2)

        def power(yy: ca.SX, lam: ca.SX) -> ca.SX:
            phi, cur, vel = yy[0:n], yy[n : 2 * n], yy[2 * n : nd]
            slip, _ = self.slip_and_force(phi, vel, mu_n)
            if np.isscalar(mu_n):
                friction = mu_n * ca.dot(lam, slip)
                return ca.vertcat(
                    ca.dot(u_app, cur),
                    c.resistance_ohm * ca.dot(cur, cur),
                    c.damping_nms * ca.dot(phi, phi),
                    friction,
                    ca.dot(w / c.gear_ratio, phi),
                )
            mu_col = mu_n if isinstance(mu_n, ca.SX) else ca.DM(mu_n)
            return ca.vertcat(
                ca.dot(u_app, cur),
                ca.dot(c.resistance_ohm * cur, cur),
                ca.dot(c.damping_nms * phi, phi),
                ca.dot(mu_col * lam, slip),
                ca.dot(w / c.gear_ratio, phi),
            )

        energy = h * ((1.0 - GAMMA) * power(y1, lam1) + GAMMA * power(y2, lam2))

        def demanded(yy: ca.SX, pose_now: ca.SX) -> ca.SX:
            return ca.fabs(self.demanded_effort(ca.vertcat(yy, pose_now), w))

        slip1, _ = self.slip_and_force(y1[0:n], y1[2 * n : nd], mu_n)
        slip2, _ = self.slip_and_force(y2[0:n], y2[2 * n : nd], mu_n)
        # The floor under the stage points: the pose at the substep start (module docstring).
        pose_n = y[nd : nd + 3]
        diag = ca.vertcat(
            ca.fmax(ca.fabs(lam1), ca.fabs(lam2)),
            ca.fmax(ca.fabs(slip1), ca.fabs(slip2)),
            ca.fmax(demanded(y1, pose_n), demanded(y2, pose_n)),
            energy,
            ca.fmax(res1, res2),
            limited,
        )
        opts: dict = {}
        if compile_requested(settings):
            # Build in the temp dir so that nothing appears in the caller's working tree.
            jit_options = {"flags": ["-O2"], "directory": tempfile.gettempdir()}
            opts = {"jit": True, "compiler": "shell", "jit_options": jit_options}
        return ca.Function("plant_substep", [y, u, w, h], [ca.vertcat(y2, pose), diag], opts)

    def _driver(self, phi: ca.SX, u: ca.SX) -> tuple[ca.SX, ca.SX]:
        """Voltage after the optional current limiter (quasi-steady current at the substep's
        starting speed held within ±I_max), and a 0/1 flag per wheel where it acted."""
        limit = self.law.current_limit_a
        if limit is None:
            return u, ca.SX.zeros(self.n)
        c = self.constants.cast(phi)
        emf = phi / c.speed_constant_rad_per_vs
        band = c.resistance_ohm * limit
        u_lim = ca.fmin(ca.fmax(u, emf - band), emf + band)
        u_max = self.u_max
        u_lim = ca.fmin(ca.fmax(u_lim, -u_max), u_max)
        return u_lim, ca.fabs(u_lim - u) > 1e-12


def compile_requested(settings: IntegratorSettings) -> bool:
    """Whether to JIT-compile: the explicit setting, else whether a C compiler is on PATH."""
    if settings.compile_c is not None:
        return settings.compile_c
    return shutil.which("cc") is not None or shutil.which("gcc") is not None
