"""Transcription of the tracking OCP into a parametric NLP (stiff full model or reduced).

Any platform: the state per node is the model's x = (q̇, i) of size 3 + n (φ for the paper's
robot, ν for n >= 4, :class:`~mecanum_mpc.model.Coordinates`), n voltages, n load torques.
The feed-forward and terminal steady state come from ``model.inverse_dynamics``, the
quasi-steady currents from ``model.quasi_steady_current``, the friction rows (per wheel, with
the load-transfer bound when the CG is above the floor) and the light price on internal
voltages (n >= 4) from :mod:`~mecanum_mpc.controllers.nmpc.friction`.

The discretisation of each control interval is chosen by
:class:`~mecanum_mpc.controllers.discretization.Discretization` (see that module for the
stiffness, the schemes and their measured accuracy).

Friction effort between samples. After a voltage change the current settles to its
quasi-steady value i_qs = (u − φ/k_n)/R_A within a few L_A/R_A ≈ 0.18 ms, so over almost the
whole interval the effort is u_m,qs(φ(t), u_k) (``model.friction_effort_quasi_steady``). That
expression is affine in u and, but for the small gyroscopic term, affine in φ; φ(t) itself
moves almost on a straight line within one interval (mechanical time constants 36–120 ms ≫ dt).
An affine function on a segment takes its extreme values at the end points, so bounding
u_m,qs(φ_k, u_k) and u_m,qs(φ_{k+1}, u_k) bounds the whole interval. During the first
≈ 1 ms the current moves monotonically (first-order lag) from i_k to i_qs, so the effort moves
between u_m(x_k) — itself bounded by the previous interval's end constraint — and
u_m,qs(φ_k, u_k). The collocation points alone would miss this peak, since the current at the
collocation points is already the smooth, settled one. The residual error (curvature of φ(t),
gyroscopic term) is what the closed-loop tests measure against the simulator.

Decision variables are scaled (motor speeds by the no-load speed U_max·k_n, a body velocity
component by the speed at which its first wheel reaches that, currents by the stall current
U_max/R_A, voltages by U_max) so that IPOPT and OSQP see O(1) numbers.

The variable vector is stage-major: stage k = (x_k, u_k, s_k[, collocation states]), then x_N;
the constraint vector is the initial condition followed by uniform stage blocks. That layout
(:class:`~mecanum_mpc.controllers.nmpc.ocp_layout.OCPLayout`) makes the shift of a previous solution
(warm start) a slice. The per-step numeric side (packing p, the initial guess, the shifts, the
plan's states, voltages and efforts) is :mod:`~mecanum_mpc.controllers.nmpc.ocp_vectors`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from mecanum_mpc.casadi_lock import builds_casadi
from mecanum_mpc.controllers.discretization import (
    BufferedFunction,
    Discretization,
    radau_collocation,
    radau_step,
    reduced_rk4_step,
)
from mecanum_mpc.controllers.nmpc.friction import FrictionRows, voltage_weight_root
from mecanum_mpc.controllers.nmpc.ocp_layout import (
    OCPLayout,
    stage_major_layout,
    variable_scales,
)
from mecanum_mpc.controllers.nmpc.ocp_vectors import OCPVectors
from mecanum_mpc.controllers.nmpc.pose_state import (
    POSE_SCALE,
    POSE_SIZE,
    PoseAugmentedDynamics,
    path_frame_error,
)
from mecanum_mpc.controllers.tuning import VOLTAGE_BOUND_BACKOFF, ConstraintMode, MPCTuning
from mecanum_mpc.model import Coordinates, PlatformModel

FloatArray = NDArray[np.float64]

N_LOAD = 3  # the paper robot's load torques M_w at the wheels, eq. (21); any n: n_wheels

# Share of the voltage weight r that prices the internal voltage components (n >= 4), see
# :mod:`~mecanum_mpc.controllers.nmpc.friction`.
INTERNAL_VOLTAGE_WEIGHT = 0.01

# OCPLayout moved to ocp_layout; re-exported so that imports from here keep working.
__all__ = ["N_LOAD", "OCPLayout", "ShootingLinearization", "TrackingOCP"]


@dataclass(frozen=True)
class ShootingLinearization:
    """The shooting NLP with its end states linearised at w̄, in SX (for the RTI's QP data).

    The end state of interval k is replaced by its first-order expansion about w̄,

        x_end,k(w) = e_k + J_k·((x_k, u_k)(w) − (x_k, u_k)(w̄))     (SI units),

    with e_k and J_k = ∂x_end,k/∂(x_k, u_k) inputs. At w = w̄ with e_k and J_k of the step at
    w̄, ``g`` and ∂g/∂w equal the shooting NLP's g and its Jacobian exactly (chain rule),
    and everything but the step is plain SX.

    Attributes
    ----------
    w, w_bar : shape (n_w,)  variables and expansion point (scaled)
    p : shape (n_p,)  parameters, as :meth:`TrackingOCP.parameters` packs them
    x_end : shape (nx, N)  e_k, column k
    jac : shape (nx·N, nx + n)  [J_0; J_1; …], J_k = [∂/∂x_k ∂/∂u_k] in SI units
    f, g : cost and constraints (g's rows in the NLP's order)
    """

    w: ca.SX
    w_bar: ca.SX
    p: ca.SX
    x_end: ca.SX
    jac: ca.SX
    f: ca.SX
    g: ca.SX


class TrackingOCP(OCPVectors):
    """The parametric tracking NLP, built once (symbolic), shared by IPOPT and the RTI.

    min_w  |r(w, p)|² + ρ₁·Σ s + ρ₂·Σ s²   s.t.  lbg <= g(w, p) <= ubg,  lbw <= w <= ubw

    with the residual r linear in w: √Q_v·(v_k − v_ref,k) for k = 1..N−1 (v = K⁻¹·φ, eq. 13,
    for the paper's robot; the state's ν for n >= 4), √r·M·(u_k − u_ff,k) and
    √ρ·(u_k − u_{k−1}) for k = 0..N−1 (u_{−1} the previously applied voltages, u_ff,k the
    feed-forward voltage of the reference's velocity and acceleration, M the identity for
    n = 3 and the light price on internal voltages for n >= 4, see
    :func:`~mecanum_mpc.controllers.nmpc.friction.voltage_weight_root`),
    and the terminal term R_P·(x_N − x_ss,N) with R_PᵀR_P = P the terminal weight and x_ss,N
    the steady state of v_ref,N (or √Q_v·(v_N − v_ref,N) without P). The cost is the
    linearised MPC's term by term. Because r is linear, its Gauss–Newton Hessian is the exact
    Hessian of the cost.

    Parameters p = (x_0 [nx], v_ref,0..N [3(N+1)], a_ref,0..N−1 [3N], u_{−1} [n], M_w [n],
    μ_1..μ_n [n]), SI units, packed by :meth:`parameters` (nx = 3 + n; the paper's robot:
    6 and 3). The load torque M_w (eq. 21) is held over the horizon and enters the dynamics,
    the friction efforts, the feed-forward u_ff,k and x_ss,N; μ_i is the friction coefficient
    assumed under wheel i (the friction rows).

    Parameters
    ----------
    model : the controller's model
    tuning : horizon, sample time, weights, constraints
    discretization : see :class:`Discretization`
    degree : Radau IIA stages per interval
    terminal_weight : shape (nx, nx), P on the SI state deviation; ``None`` uses √W on v_N
    internal_voltage_weight : ε, the share of r on the internal voltage components (n >= 4)
    pose : pose tracking (:mod:`~mecanum_mpc.controllers.nmpc.pose_state`): every node's state
        is (x, X, Y, θ), x_0 in p includes the measured pose, p ends with the reference poses
        of rows 0..N [3(N+1)], and the residual gains √W_p·(path-frame pose error) for
        k = 1..N. Full-model discretisations only.
    """

    @builds_casadi
    def __init__(
        self,
        model: PlatformModel,
        tuning: MPCTuning,
        discretization: Discretization,
        degree: int,
        terminal_weight: FloatArray | None,
        internal_voltage_weight: float = INTERNAL_VOLTAGE_WEIGHT,
        pose: bool = False,
    ) -> None:
        if not isinstance(discretization, Discretization):
            raise ValueError(f"discretization must be a Discretization, got {discretization!r}")
        if pose and discretization is Discretization.REDUCED_RK4:
            raise ValueError("pose tracking needs a full-model discretisation, not REDUCED_RK4")
        self.model = model
        self.tuning = tuning
        self.discretization = discretization
        self.degree = degree
        n = self.n_inputs = model.n_inputs
        self.pose = bool(pose)
        # What the discretisation integrates: the model, or the model with the pose appended.
        self.dynamics = PoseAugmentedDynamics(model) if self.pose else model
        self.n_model = model.n_states
        self.n_full = self.dynamics.n_states
        self.x_scale, self.u_scale = variable_scales(model)
        if self.pose:
            self.x_scale = np.r_[self.x_scale, POSE_SCALE]
        # States per node: the model's 3 + n (+ 3 with the pose), or q̇ alone (reduced).
        reduced = discretization is Discretization.REDUCED_RK4
        self.nx = 3 if reduced else self.n_full
        self.friction = FrictionRows(model, tuning.constraints)
        self._voltage_root = voltage_weight_root(model, internal_voltage_weight)
        # Body velocity of a node's q̇: K⁻¹·φ for the paper's robot, ν itself for n >= 4.
        motor = model.coordinates is Coordinates.MOTOR_SPEEDS
        self._k_inv = ca.DM(np.linalg.inv(model.speed_matrix)) if motor else None
        self._k = None if motor else ca.DM(model.speed_matrix)
        # Where the blocks of p start (see the class docstring).
        off = self.n_full + 3 * (2 * tuning.horizon + 1)
        self.u_prev_slice = slice(off, off + n)
        self.load_slice = slice(off + n, off + 2 * n)
        self.traction_slice = slice(off + 2 * n, off + 3 * n)
        end = self.traction_slice.stop
        self.pose_ref_slice = slice(end, end + (POSE_SIZE * (tuning.horizon + 1) if pose else 0))
        self._build(terminal_weight)

    # Construction ------------------------------------------------------------------------
    def _stage_sizes(self) -> tuple[int, int, int]:
        """(stage size, slacks per stage, collocation states per stage)."""
        soft = self.tuning.constraints.friction_mode is ConstraintMode.SOFT
        n_s = self.n_inputs if soft else 0
        collocation = self.discretization is Discretization.COLLOCATION
        n_k = self.n_full * self.degree if collocation else 0
        return self.nx + self.n_inputs + n_s + n_k, n_s, n_k

    def _symbols(self, sym: type) -> tuple:
        n = self.tuning.horizon
        stage_size = self._stage_sizes()[0]
        w = sym.sym("w", n * stage_size + self.nx)
        p = sym.sym("p", self.pose_ref_slice.stop)
        return w, p

    def _nodes(self, w: ca.SX | ca.MX) -> tuple[list, list, list]:
        """SI states x_0..x_N, voltages u_0..u_{N−1} and slacks s_0..s_{N−1} of w."""
        n, nx = self.tuning.horizon, self.nx
        stage_size, n_s, _ = self._stage_sizes()
        xs, us = ca.DM(self.x_scale[:nx]), ca.DM(self.u_scale)

        def block(k: int, start: int, size: int) -> ca.SX | ca.MX:
            return w[k * stage_size + start : k * stage_size + start + size]

        nu = self.n_inputs
        X = [xs * block(k, 0, nx) for k in range(n + 1)]
        U = [us * block(k, nx, nu) for k in range(n)]
        S = [block(k, nx + nu, n_s) for k in range(n)] if n_s else []
        return X, U, S

    def _build(self, terminal_weight: FloatArray | None) -> None:
        n, dt, d = self.tuning.horizon, self.tuning.sample_time_s, self.degree
        reduced = self.discretization is Discretization.REDUCED_RK4
        sym = ca.MX if self.discretization is Discretization.RADAU_SHOOTING else ca.SX
        w, p = self._symbols(sym)
        ends = None
        if self.discretization is not Discretization.COLLOCATION:
            # One mapped call for all intervals: a compact graph (and one derivative of it)
            # instead of N copies of the step.
            step_fn = (
                reduced_rk4_step(self.model, dt) if reduced else radau_step(self.dynamics, dt, d)
            )

            def ends(X: list, U: list, load: ca.SX | ca.MX) -> list:
                x_ends = step_fn.map(n)(ca.horzcat(*X[:n]), ca.horzcat(*U), ca.repmat(load, 1, n))
                return [x_ends[:, k] for k in range(n)]

        f, g, lbg, ubg, efforts, r = self._assemble(w, p, ends, terminal_weight)
        stage_size, n_s, n_k = self._stage_sizes()
        self._terminal_weight = terminal_weight
        self.w, self.p, self.f, self.g, self.residual = w, p, f, g, r
        self.lbg, self.ubg = lbg, ubg
        n_g_stage = (self.g.shape[0] - self.nx) // n
        self.layout: OCPLayout = stage_major_layout(
            n, self.nx, stage_size, n_g_stage, n_s, self.n_inputs
        )
        self.lbw, self.ubw = self._variable_bounds(n_s, n_k)
        e_all = ca.horzcat(*[ca.vertcat(*pair) for pair in efforts]).T  # (N, 2n)
        effort_fn = ca.Function("predicted_efforts", [w, p], [e_all])
        self.effort_function = effort_fn.expand() if sym is ca.MX else effort_fn
        self._effort_eval = BufferedFunction(self.effort_function)
        self.symbolic = sym

    def shooting_linearization(self) -> ShootingLinearization:
        """The shooting NLP in SX with the interval end states linearised at a second point w̄.

        Only for ``RADAU_SHOOTING``, whose step (an implicit Newton solve) keeps the NLP in MX.
        See :class:`ShootingLinearization`; the RTI evaluates it at w̄ = w with the end states
        and Jacobians of :func:`~mecanum_mpc.controllers.discretization.radau_steps_jacobian`.
        """
        if self.discretization is not Discretization.RADAU_SHOOTING:
            raise ValueError(
                f"shooting_linearization needs RADAU_SHOOTING, not {self.discretization.name}"
            )
        n, nx = self.tuning.horizon, self.nx
        w, p = self._symbols(ca.SX)
        w_bar = ca.SX.sym("w_bar", w.shape[0])
        x_end = ca.SX.sym("x_end", nx, n)
        jac = ca.SX.sym("jac_xu", nx * n, nx + self.n_inputs)
        X_bar, U_bar, _ = self._nodes(w_bar)

        def ends(X: list, U: list, load: ca.SX) -> list:
            out = []
            for k in range(n):
                j = jac[nx * k : nx * (k + 1), :]
                dz = ca.vertcat(X[k] - X_bar[k], U[k] - U_bar[k])
                out.append(x_end[:, k] + j @ dz)
            return out

        f, g, _, _, _, _ = self._assemble(w, p, ends, self._terminal_weight)
        return ShootingLinearization(w, w_bar, p, x_end, jac, f, g)

    def _assemble(
        self,
        w: ca.SX | ca.MX,
        p: ca.SX | ca.MX,
        ends: Callable[[list, list, ca.SX | ca.MX], list] | None,
        terminal_weight: FloatArray | None,
    ) -> tuple:
        """Cost, constraints (with bounds), constrained efforts and residual of the OCP.

        ``ends(X, U, M_w)`` gives the end states of the N shooting intervals; ``None`` means
        direct collocation (the collocation states of w and their equations).
        """
        tun, con = self.tuning, self.tuning.constraints
        n, dt, d = tun.horizon, tun.sample_time_s, self.degree
        collocation = ends is None
        nx, nf = self.nx, self.n_full
        soft = con.friction_mode is ConstraintMode.SOFT
        stage_size, n_s, _ = self._stage_sizes()
        x0 = p[:nf]
        vref = ca.reshape(p[nf : nf + 3 * (n + 1)], 3, n + 1)
        aref = ca.reshape(p[nf + 3 * (n + 1) : nf + 3 * (2 * n + 1)], 3, n)
        u_prev = p[self.u_prev_slice]
        load = p[self.load_slice]
        traction = p[self.traction_slice]
        xs = ca.DM(self.x_scale[:nx])
        u_ff = [self._inverse_dynamics(vref[:, k], aref[:, k], load)[1] for k in range(n)]
        x_ss_n = self._inverse_dynamics(vref[:, n], ca.DM.zeros(3), load)[0]

        def block(k: int, start: int, size: int) -> ca.SX | ca.MX:
            return w[k * stage_size + start : k * stage_size + start + size]

        X, U, S = self._nodes(w)
        x_ends = None if collocation else ends(X, U, load)
        # Full nodes (q̇, i) for the constraint and cost expressions; the reduced model's
        # current is the quasi-steady one of the voltage applied from (or up to) that node.
        F = [self._full_state(X[k], U[min(k, n - 1)]) for k in range(n + 1)]
        _, C, D = radau_collocation(d)

        sqrt_w = ca.DM(np.sqrt(np.asarray(tun.weights.velocity, dtype=float)))
        residuals, g = [], [(X[0] - x0[:nx]) / xs]
        lbg, ubg = [np.zeros(nx)], [np.zeros(nx)]
        efforts = []
        for k in range(n):
            if k > 0:
                residuals.append(sqrt_w * (self._body_velocity(X[k]) - vref[:, k]))
            residuals.append(np.sqrt(tun.weights.voltage) * self._weigh_voltage(U[k] - u_ff[k]))
            previous = u_prev if k == 0 else U[k - 1]
            residuals.append(np.sqrt(tun.weights.voltage_rate) * (U[k] - previous))
            rows, lo, hi = [], [], []
            if collocation:
                pts = [X[k]] + [
                    xs * block(k, nx + self.n_inputs + n_s + nf * r, nf) for r in range(d)
                ]
                for r in range(1, d + 1):
                    slope = sum(C[j, r] * pts[j] for j in range(d + 1))
                    rows.append((slope - dt * self.dynamics.ode(pts[r], U[k], load)) / xs)
                x_end = sum(D[j] * pts[j] for j in range(d + 1))
            else:
                x_end = x_ends[k]
            rows.append((x_end - X[k + 1]) / xs)
            n_dyn = sum(row.shape[0] for row in rows)
            lo += [np.zeros(n_dyn)]
            hi += [np.zeros(n_dyn)]
            ends_k = (F[k], self._full_state(X[k + 1], U[k]))
            stage = self._friction_rows(ends_k, U[k], load, traction, S[k] if soft else None)
            efforts.append(stage[0])
            rows += stage[1]
            lo += stage[2]
            hi += stage[3]
            if con.current_limit_a is not None:
                self._current_rows(X, U, k, rows, lo, hi)
            if con.voltage_rate_limit_v_per_s is not None:
                rate = con.voltage_rate_limit_v_per_s * dt
                rows.append((U[k] - previous) / rate)
                lo.append(np.full(self.n_inputs, -1.0))
                hi.append(np.full(self.n_inputs, 1.0))
            g.append(ca.vertcat(*rows))
            lbg += lo
            ubg += hi
        if terminal_weight is None:
            residuals.append(sqrt_w * (self._body_velocity(X[n]) - vref[:, n]))
        else:
            residuals.append(ca.DM(_square_root(terminal_weight)) @ (F[n] - x_ss_n))
        if self.pose:
            residuals += self._pose_residuals(X, p)
        r = ca.vertcat(*residuals)
        f = ca.sumsqr(r)
        if soft:
            s_all = ca.vertcat(*S)
            f += con.friction_l1_penalty * ca.sum1(s_all) + con.friction_l2_penalty * ca.sumsqr(
                s_all
            )
        return f, ca.vertcat(*g), np.concatenate(lbg), np.concatenate(ubg), efforts, r

    def _pose_residuals(self, X: list, p: ca.SX | ca.MX) -> list:
        """√W_p·(along, cross, heading error) of nodes 1..N against the reference poses in p."""
        wts = self.tuning.weights
        root = ca.DM(np.sqrt(np.r_[np.asarray(wts.position, dtype=float), wts.heading]))
        ref = ca.reshape(p[self.pose_ref_slice], POSE_SIZE, self.tuning.horizon + 1)
        m = self.n_model
        return [
            root * path_frame_error(X[k][m : m + POSE_SIZE], ref[:, k])
            for k in range(1, self.tuning.horizon + 1)
        ]

    def _friction_rows(self, ends: tuple, u, load, traction, slack) -> tuple:
        """(efforts, rows, lower, upper) of one interval: at both ends at the quasi-steady
        current of u (``between_samples``, module docstring), else at the end state."""
        fr = self.friction
        if self.tuning.constraints.between_samples:
            points, qs = ends, True
        else:
            points, qs = ends[1:], False
        efforts, rows, lo, hi = [], [], [], []
        for x in points:
            efforts.append(fr.effort(x, u, load, traction, quasi_steady=qs))
            r, low, high = fr.rows(x, u, load, traction, slack, quasi_steady=qs)
            rows += r
            lo += low
            hi += high
        return efforts, rows, lo, hi

    def _current_rows(self, X: list, U: list, k: int, rows: list, lo: list, hi: list) -> None:
        """|i| <= I_max at the node and at the quasi-steady current of u_k at both ends."""
        model, lim = self.model, self.tuning.constraints.current_limit_a
        i_qs = [model.quasi_steady_current(self._motor_speeds(X[j][:3]), U[k]) for j in (k, k + 1)]
        # The reduced model's node current is i_qs itself.
        node = [] if self.nx != self.n_full else [X[k + 1][3 : self.n_model]]
        for i_val in (*node, *i_qs):
            rows.append(i_val / lim)
            lo.append(np.full(self.n_inputs, -1.0))
            hi.append(np.full(self.n_inputs, 1.0))

    def _body_velocity(self, x: ca.SX | ca.MX) -> ca.SX | ca.MX:
        """ν of a node: K⁻¹·φ (paper's robot, eq. 13) or the state's own ν (n >= 4)."""
        return x[:3] if self._k_inv is None else self._k_inv @ x[:3]

    def _motor_speeds(self, qdot: ca.SX | ca.MX) -> ca.SX | ca.MX:
        """φ of q̇: itself (paper's robot) or K·ν (n >= 4)."""
        return qdot if self._k is None else self._k @ qdot

    def _weigh_voltage(self, du: ca.SX | ca.MX) -> ca.SX | ca.MX:
        """M·(u − u_ff): the internal part lightly priced for n >= 4 (friction module)."""
        return du if self._voltage_root is None else ca.DM(self._voltage_root) @ du

    def _inverse_dynamics(self, velocity: ca.SX, acceleration: ca.SX, load: ca.SX) -> tuple:
        """State and voltage that produce a body velocity and acceleration (eqs. 3, 14, 18, 19).

        ``model.inverse_dynamics`` (currents settled; minimum-norm torques for n >= 4): the
        quasi-static feed-forward the voltage cost is measured from, and with a = 0 the
        steady state the terminal cost is measured from (``model.steady_state(v, M_w)``).
        """
        x, _, voltage = self.model.inverse_dynamics(velocity, acceleration, load)
        return x, voltage

    def _full_state(self, x: ca.SX | ca.MX, u: ca.SX | ca.MX) -> ca.SX | ca.MX:
        """(q̇, i) from a node: itself (without the pose), or for the reduced model q̇ with
        i = i_qs(φ, u) (eq. 18 has no load torque, so neither has i_qs)."""
        if self.nx == self.n_full:
            return x[: self.n_model] if self.pose else x
        return ca.vertcat(x, self.model.quasi_steady_current(self._motor_speeds(x), u))

    def _variable_bounds(self, n_s: int, n_k: int) -> tuple[FloatArray, FloatArray]:
        lay = self.layout
        lbw = np.full(lay.n_w, -np.inf)
        ubw = np.full(lay.n_w, np.inf)
        if self.tuning.constraints.voltage_limit:
            # The voltage bound is hard, |u| <= U_max, held with the solvers' back-off.
            lbw[lay.u_index.ravel()] = -(1.0 - VOLTAGE_BOUND_BACKOFF)
            ubw[lay.u_index.ravel()] = 1.0 - VOLTAGE_BOUND_BACKOFF
        if n_s:
            lbw[lay.s_index.ravel()] = 0.0
        return lbw, ubw


def _square_root(matrix: FloatArray) -> FloatArray:
    """R with RᵀR = M for a symmetric positive semidefinite M (eigen-decomposition)."""
    m = np.asarray(matrix, dtype=float)
    if m.ndim != 2 or m.shape[0] != m.shape[1] or not np.all(np.isfinite(m)):
        raise ValueError(f"terminal_weight must be a finite square matrix, got shape {m.shape}")
    vals, vecs = np.linalg.eigh(0.5 * (m + m.T))
    if vals.min() < -1e-9 * max(1.0, vals.max()):
        raise ValueError("terminal_weight must be positive semidefinite")
    return np.sqrt(np.clip(vals, 0.0, None))[:, None] * vecs.T
