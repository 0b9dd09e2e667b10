"""The numbers of the linearised MPC's QP: written into persistent buffers, step by step.

:class:`LMPCQPData` owns what changes between steps in the fixed QP of
:class:`~mecanum_mpc.controllers.lmpc.LinearMPC` (layout in
:mod:`~mecanum_mpc.controllers.lmpc.qp_layout`): the values of A that a linearisation writes
(A_d, B_d and the friction rows, in their fixed slots), the vectors q, l and u in OSQP's scaled
variables, the load torque's and the assumed traction's share of them, the shifted warm start
and the predicted friction effort of a solution. The controller decides when to linearise,
solves, and falls back; this class only computes and writes, so the per-step path is plain
numpy slicing into views.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from mecanum_mpc.controllers.lmpc.prediction import PredictionModel
from mecanum_mpc.controllers.lmpc.qp_layout import QPLayout
from mecanum_mpc.controllers.lmpc.structure import FrictionRows
from mecanum_mpc.controllers.tuning import (
    VOLTAGE_BOUND_BACKOFF,
    ConstraintSettings,
    TrackingWeights,
)

FloatArray = NDArray[np.float64]

__all__ = ["LMPCQPData"]


def _larger(a: FloatArray, b: FloatArray) -> FloatArray:
    """Elementwise the one of a, b with the larger magnitude (a on ties)."""
    return np.where(np.abs(b) > np.abs(a), b, a)


class LMPCQPData:
    """Per-step data of the linearised MPC's QP, in persistent buffers.

    Parameters
    ----------
    layout : the fixed QP layout (its ``coo_values`` are written by :meth:`linearize`)
    prediction : the identified prediction model (discretisations, feed-forward map)
    rows : the constrained friction rows (quasi-steady or at the samples, :mod:`.structure`)
    weights, constraints : from the controller's tuning
    terminal : shape (nx, nx)  terminal weight on the SI state deviation
    sample_time_s : dt  [s]
    u_max : U_max  [V]

    Attributes
    ----------
    q, lo, hi : shape (n,), (m,), (m,)  the scaled q, l, u handed to OSQP (which copies them)
    ix_ends : shape (N, n_end)  node index of each constrained end of each interval
    load_torque : shape (n,)  [N·m]  the load torques M_w currently in the vectors
    traction_ratio : shape (n,)  [-]  μ_assumed/μ_model per wheel currently in the rows
    a_dirty : A's values changed outside a linearisation (a traction change with load
        transfer); the controller hands them to OSQP and clears it
    vector_total : sum of the rows refreshed at a linearisation (non-finite if any entry is)
    """

    def __init__(
        self,
        layout: QPLayout,
        prediction: PredictionModel,
        rows: FrictionRows,
        weights: TrackingWeights,
        constraints: ConstraintSettings,
        terminal: FloatArray,
        sample_time_s: float,
        u_max: float,
    ) -> None:
        self.layout = layout
        self.prediction = prediction
        self.rows = rows
        self.horizon = layout.horizon
        self.nx, self.nu = layout.nx, layout.nu
        self._weights, self._cons = weights, constraints
        self._terminal = terminal
        self._dt = sample_time_s
        # Without the voltage limit (a counterfactual) the voltage rows stay, unbounded.
        self._u_max = (1.0 - VOLTAGE_BOUND_BACKOFF) * u_max if constraints.voltage_limit else 1e30
        self._build_bounds()
        self._build_index_maps()
        self.load_torque = np.zeros(self.nu)
        self.traction_ratio = np.ones(self.nu)
        self._scaled_traction = False
        self._effort_w = np.zeros((rows.n_sign, self.nu))
        self.a_dirty = False

    # Construction ---------------------------------------------------------------------------
    def _build_bounds(self) -> None:
        lay, cons = self.layout, self._cons
        inf = 1e30  # OSQP_INFTY: larger bounds are treated as absent
        lo, hi = np.full(lay.m, -inf), np.full(lay.m, inf)
        lo[lay.rows_voltage], hi[lay.rows_voltage] = -self._u_max, self._u_max
        if lay.rows_slack is not None:
            lo[lay.rows_slack] = 0.0
        if lay.rows_rate is not None:
            step = cons.voltage_rate_limit_v_per_s * self._dt
            lo[lay.rows_rate], hi[lay.rows_rate] = -step, step
        if lay.rows_current is not None:
            lo[lay.rows_current] = -cons.current_limit_a
            hi[lay.rows_current] = cons.current_limit_a
        # The rows that change with the linearisation, the load torque or the traction are
        # rewritten in refresh, the initial state, the rate rows of u_0 and q every step; the
        # others never change.
        self.lo, self.hi = lo * lay.row_scale, hi * lay.row_scale
        self.q = np.zeros(lay.n)
        if lay.s_cols is not None:
            self.q[lay.s_cols] = cons.friction_l1_penalty * lay.col_scale[lay.s_cols]
        self._rate_step = (
            None
            if cons.voltage_rate_limit_v_per_s is None
            else cons.voltage_rate_limit_v_per_s * self._dt
        )

    def _build_index_maps(self) -> None:
        """Flat index arrays, so that the per-step path is plain numpy slicing."""
        lay, N, w = self.layout, self.horizon, self._weights
        nx, nu = self.nx, self.nu
        # The layout stores x_0..x_N, then u_0..u_{N−1}, init rows then dynamics rows, each
        # block contiguous: the per-step writes are slices.
        assert np.array_equal(lay.x_cols.ravel(), np.arange(nx * (N + 1)))
        assert np.array_equal(lay.u_cols.ravel(), lay.u_cols[0, 0] + np.arange(nu * N))
        assert np.array_equal(lay.rows_dyn.ravel(), nx + np.arange(nx * N))
        u0 = int(lay.u_cols[0, 0])
        self._sl_x_mid = slice(nx, nx * N)
        self._sl_x_last = slice(nx * N, nx * (N + 1))
        self._sl_u = slice(u0, u0 + nu * N)
        self._sl_dyn = slice(nx, nx * (N + 1))
        self._ir_u0 = lay.rows_voltage[0]
        fr = lay.rows_friction  # (N, n_end, sign, wheel)
        self._ir_fric_upper = fr[:, :, 0].ravel()
        self._ir_fric_lower = fr[:, :, -1].ravel()
        self.ix_ends = np.arange(N)[:, None] + np.asarray(lay.friction_ends)[None, :]
        cv = self.prediction.velocity_map  # ν = S·x
        self._x_scale = lay.col_scale[lay.x_cols[0]].copy()
        self._u_scale = lay.col_scale[lay.u_cols[0]].copy()
        rs = lay.row_scale
        self._rs_init = rs[lay.rows_init]
        self._rs_dyn = rs[lay.rows_dyn.ravel()]
        self._rs_u0 = rs[self._ir_u0]
        self._rs_fric_upper = rs[self._ir_fric_upper]
        self._rs_fric_lower = rs[self._ir_fric_lower]
        # q in OSQP's (scaled) variables: v_ref (3,) -> q_x (nx,); feed-forward -> q_u; x_ss -> q_N.
        self._q_velocity = (-2.0 * w.velocity_matrix @ cv) * self._x_scale
        self._q_voltage = -2.0 * w.voltage * self._u_scale
        self._q_rate = -2.0 * w.voltage_rate * self._u_scale
        # (x, i, u) = (v, a, v⊗v) @ G + g0 + w @ Gw, see PredictionModel.feedforward_map.
        self._ff_G, self._ff_g0, self._ff_gw = self.prediction.feedforward_map()
        self._cols_u = slice(nx + nu, nx + 2 * nu)
        self._q_ff_map = self._ff_G[:, self._cols_u] * self._q_voltage
        # Terminal: q_N = Q_t·x_ss, x_ss the state of v_N at a = 0 (the acceleration rows of
        # the map zeroed: steady state).
        self._q_t = -2.0 * self._terminal * self._x_scale[:, None]
        x_rows = self._ff_G[:, :nx].copy()
        x_rows[3:6] = 0.0
        self._q_terminal_map = x_rows @ self._q_t.T
        self._feats = np.zeros((N + 1, 15))
        # Views the per-step writes go through (np.matmul/np.multiply with out=, no temporaries).
        self._feats_outer = self._feats[:, 6:].reshape(N + 1, 3, 3)
        self._q_mid = self.q[self._sl_x_mid].reshape(N - 1, nx)
        self._q_u = self.q[self._sl_u].reshape(N, nu)
        self._q_last = self.q[self._sl_x_last]
        for view, base in ((self._feats_outer, self._feats), (self._q_mid, self.q)):
            assert view.size == 0 or np.shares_memory(view, base)
        assert np.shares_memory(self._q_u, self.q)
        self._x_cols_prev = slice(nx * (N - 1), nx * N)
        self._u_cols_last = slice(u0 + nu * (N - 1), u0 + nu * N)
        self._cd = np.zeros((N, nx))
        self._bwd = np.zeros((N * nx, nu))
        n_end = len(lay.friction_ends)
        self._fric_const = np.zeros((N, n_end, self.rows.n_sign, nu))
        self._fric_parts: list[tuple[FloatArray, FloatArray]] = []
        self._effort_cols = list(lay.effort_columns)

    # Model-, load- and traction-dependent data ------------------------------------------------
    def linearize(self, points: FloatArray, *, exact: bool, uniform: bool | None = None) -> None:
        """Write A_d, B_d, c_d and the friction rows linearised at ``points`` (N+1, nx);
        ``uniform``: all rows equal (checked when None)."""
        lay, N, nx, nu = self.layout, self.horizon, self.nx, self.nu
        if uniform is None:
            uniform = bool(np.all(points == points[0]))
        # A uniform linearisation is computed once and broadcast over the stages.
        stage_points = points[:1] if uniform else points[:N]
        if exact:
            discs = [self.prediction.discretize_exact(p) for p in stage_points]
            Ad = np.stack([d.Ad for d in discs])
            Bd = np.stack([d.Bd for d in discs])
            Bwd = np.stack([d.Bwd for d in discs])
            cd = np.stack([d.cd for d in discs])
        else:
            Ad, Bd, Bwd, cd = self.prediction.discretize_series_with_load(stage_points)
        n_end = len(lay.friction_ends)
        if uniform:
            # (1, 1, n, nx), (1, 1, n): broadcast over stages and ends below
            parts = [(D[:, None], c[:, None]) for D, c in self.rows.linearize(points[:1])]
        else:
            at_end = points[self.ix_ends].reshape(-1, nx)  # (N·n_end, nx)
            parts = [
                (D.reshape(N, n_end, nu, nx), c.reshape(N, n_end, nu))
                for D, c in self.rows.linearize(at_end)
            ]
        self._fric_parts = parts
        self._uniform = uniform
        # The slots are contiguous slices of the COO values, so these are broadcasting writes
        # into views (np.broadcast_to + ravel cost ~7 µs each here).
        vals = lay.coo_values
        vals[lay.slot_ad].reshape(-1, nx * nx)[:] = Ad.reshape(-1, nx * nx)
        vals[lay.slot_bd].reshape(-1, nx * nu)[:] = Bd.reshape(-1, nx * nu)
        self._write_friction()
        # Last stage's model, for the warm start's tail (see shifted_primal).
        self._ad_last, self._bd_last = Ad[-1], Bd[-1]
        self._cd[:] = cd
        # (nx·N, n): w -> the load's share of the affine terms.
        self._bwd.reshape(N, nx, nu)[:] = Bwd
        self.refresh()

    def _write_friction(self) -> None:
        """The friction rows' values in A and their constants, from the parts' linearisation
        and the assumed traction."""
        lay, N, nu = self.layout, self.horizon, self.nu
        n_end = len(lay.friction_ends)
        D, const = self.rows.combine(self._fric_parts, self.traction_ratio)
        self._fric_const[:] = const
        vals = lay.coo_values
        shape = (N, n_end, lay.n_sign, nu, len(lay.effort_columns))
        vals[lay.slot_friction].reshape(shape)[:] = D[..., self._effort_cols]

    def set_load(self, w: FloatArray) -> None:
        """Put validated load torques w (n,) [N·m] into the affine terms, efforts and q."""
        self.load_torque = w
        self._effort_w = self.rows.load_matrix(self.traction_ratio) @ w
        self._part_w = [part.Ew @ w for part in self.rows.parts]
        ff_const = self._ff_g0 + w @ self._ff_gw
        self._q_ff_const = ff_const[self._cols_u] * self._q_voltage
        self._q_terminal_const = ff_const[: self.nx] @ self._q_t.T
        self.refresh()

    def set_traction(self, ratio: FloatArray) -> None:
        """μ_assumed/μ_model per wheel, shape (n,) [-]: the friction rows follow (their bounds;
        with load transfer their coefficients in A too, flagged by ``a_dirty``)."""
        changed = not np.array_equal(ratio, self.traction_ratio)
        self.traction_ratio = ratio
        self._scaled_traction = bool(np.any(ratio != 1.0))
        if self.rows.load_transfer and changed:
            lay, N, nu = self.layout, self.horizon, self.nu
            n_end = len(lay.friction_ends)
            lay.coo_values[lay.slot_friction_u].reshape(N, n_end, lay.n_sign, nu, nu)[:] = (
                self.rows.input_matrix(ratio)
            )
            if self._fric_parts:
                self._write_friction()
            self.a_dirty = True
            self._effort_w = self.rows.load_matrix(ratio) @ self.load_torque
        self.refresh()

    def refresh(self) -> None:
        """Rewrite the bounds that depend on the linearisation, load torque and traction."""
        lo, hi, nx = self.lo, self.hi, self.nx
        rhs = -(self._cd.ravel() + self._bwd @ self.load_torque)
        self._dyn_rhs_last = rhs[-nx:]
        lo[self._sl_dyn] = hi[self._sl_dyn] = rhs * self._rs_dyn
        const = self._fric_const + self._effort_w  # (N, n_end, S, n)
        if self._cons.friction_limit:
            upper, lower = self.rows.bounds(self.traction_ratio)
        else:  # a counterfactual: the rows stay, unbounded
            upper, lower = 1e30, -1e30
        hi[self._ir_fric_upper] = (upper - const[..., 0, :]).ravel() * self._rs_fric_upper
        lo[self._ir_fric_lower] = (lower - const[..., -1, :]).ravel() * self._rs_fric_lower
        with np.errstate(all="ignore"):
            self.vector_total = float(rhs.sum() + const.sum())

    # Per step ---------------------------------------------------------------------------------
    def cost_vector(self, v_ref: FloatArray, a_ref: FloatArray, u_prev: FloatArray) -> FloatArray:
        """Linear cost term q in OSQP's variables (½·zᵀPz + qᵀz convention).

        Stages 1..N−1 track v_ref; the voltages of stages 0..N−1 are pulled to the preview's
        feed-forward; x_N to the steady state of the last preview velocity (terminal cost).
        Both are affine in the monomials f = (v, a, v⊗v) of the preview rows (see
        :meth:`PredictionModel.feedforward_map`), so each block is one product.

        Parameters
        ----------
        v_ref, a_ref : shape (N+1, 3)  preview rows 0..N  [m/s, m/s, rad/s] and per second
        u_prev : shape (n,)  the last applied voltages u_{−1}  [V]
        """
        N, f = self.horizon, self._feats
        f[:, :3] = v_ref
        f[:, 3:6] = a_ref
        np.multiply(v_ref[:, :, None], v_ref[:, None, :], out=self._feats_outer)
        np.matmul(v_ref[1:N], self._q_velocity, out=self._q_mid)
        q_u = self._q_u
        np.matmul(f[:N], self._q_ff_map, out=q_u)
        q_u += self._q_ff_const
        q_u[0] += self._q_rate * u_prev
        q_last = self._q_last
        np.matmul(f[N], self._q_terminal_map, out=q_last)
        q_last += self._q_terminal_const
        return self.q

    def bounds(self, x0: FloatArray, u_prev: FloatArray) -> tuple[FloatArray, FloatArray]:
        """l, u in OSQP's rows; only the initial state and the rate rows of u_0 change here."""
        lo, hi = self.lo, self.hi
        lo[: self.nx] = hi[: self.nx] = x0 * self._rs_init
        if self._rate_step is not None:
            lo[self._ir_u0] = np.maximum(-self._u_max, u_prev - self._rate_step) * self._rs_u0
            hi[self._ir_u0] = np.minimum(self._u_max, u_prev + self._rate_step) * self._rs_u0
        return lo, hi

    def initial_state(self, x0: FloatArray) -> tuple[FloatArray, FloatArray]:
        """l, u with the initial state's rows (x_0 = x0) written and the others as they are
        (:meth:`bounds` of the same u_prev, whose rate rows are already written)."""
        lo, hi = self.lo, self.hi
        lo[: self.nx] = hi[: self.nx] = x0 * self._rs_init
        return lo, hi

    def initial_primal(self, x0: FloatArray, u_prev: FloatArray) -> FloatArray:
        """Scaled primal warm start without a previous plan: x0 and u_prev held, no slack."""
        lay = self.layout
        z = np.zeros(lay.n)
        z[lay.x_cols] = x0
        z[lay.u_cols] = u_prev
        return z / lay.col_scale

    def shifted_primal(self, z_prev: FloatArray, x0: FloatArray) -> FloatArray:
        """The previous scaled solution shifted one stage, consistent with this step's data.

        x_0 is the measurement (the init row), x_N the last stage's model applied to
        (x_{N−1}, u_{N−1}) instead of a repeated x_N, so the dynamics rows start with no
        residual at the tail. Measured on the figure-eight and aggressive closed loops
        (N = 25): mean 8.7 -> 5.1 ADMM iterations to convergence, median step iterations
        10 -> 5 (termination checked every 5).
        """
        # The columns of x_{N-1}, u_{N-1} and x_N are contiguous (asserted in
        # _build_index_maps): slices, not index arrays. (np.take into a buffer: slower.)
        z = z_prev[self.layout.z_shift]
        sx, su = self._x_scale, self._u_scale
        z[: self.nx] = x0 / sx
        x_prev = z[self._x_cols_prev] * sx
        u_last = z[self._u_cols_last] * su
        x_n = self._ad_last @ x_prev + self._bd_last @ u_last - self._dyn_rhs_last
        z[self._sl_x_last] = x_n / sx
        return z

    def unpack(self, z_scaled: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Predicted states (N+1, nx) [rad/s or m/s, rad/s; A] and inputs (N, n) [V] of a
        scaled solution."""
        N, nx = self.horizon, self.nx
        z = z_scaled * self.layout.col_scale
        return z[: nx * (N + 1)].reshape(N + 1, nx), z[self._sl_u].reshape(N, self.nu)

    def condensed_inputs(self, w_scaled: FloatArray) -> FloatArray:
        """The predicted inputs (N, n) [V] of a condensed solution w (the scaled voltages
        first, ``lmpc.condensed``): :meth:`unpack`'s, the same products on the inputs alone."""
        sl, n_x = self._sl_u, self.nx * (self.horizon + 1)
        u = w_scaled[sl.start - n_x : sl.stop - n_x] * self.layout.col_scale[sl]
        return u.reshape(self.horizon, self.nu)

    def predicted_effort(self, x_pred: FloatArray, u_pred: FloatArray) -> FloatArray:
        """The constrained effort of each stage, F/(μ_i·N_i) against the assumed μ_i of each
        wheel on the linearised rows: the end with the larger magnitude, (N, n)."""
        return self.deferred_effort(x_pred, u_pred)()

    def deferred_effort(
        self, x_pred: FloatArray | Callable[[], FloatArray], u_pred: FloatArray
    ) -> Callable[[], FloatArray]:
        """:meth:`predicted_effort` of a plan, evaluated when called, on the rows, load and
        traction of now (later linearisations and setters replace those objects, they never
        write into them), so that the result record can compute it only when it is read;
        ``x_pred`` may itself be deferred (a callable, ``lmpc.deferred_plan.PlanStates``)."""
        snapshot = (self._fric_parts, self._part_w, self.traction_ratio, self._scaled_traction)
        if callable(x_pred):
            return lambda: self._effort(snapshot, x_pred(), u_pred)
        return lambda: self._effort(snapshot, x_pred, u_pred)

    def _effort(self, snapshot: tuple, x_pred: FloatArray, u_pred: FloatArray) -> FloatArray:
        fric_parts, part_w, ratio, scaled = snapshot
        parts = [
            self._part_values(D, const, part, w, x_pred, u_pred)
            for (D, const), part, w in zip(fric_parts, self.rows.parts, part_w, strict=True)
        ]
        # With the model's own μ (and constant loads) the effort rows are the efforts.
        e = self.rows.efforts(parts, ratio) if self.rows.load_transfer or scaled else parts[0]
        return e[0] if len(e) == 1 else _larger(e[0], e[1])

    def _part_values(
        self,
        D: FloatArray,
        const: FloatArray,
        part: object,
        w_share: FloatArray,
        x_pred: FloatArray,
        u_pred: FloatArray,
    ) -> list[FloatArray]:
        """A part's linearised value at each constrained end of every stage: [(N, n)] per end."""
        N, ends = self.horizon, self.layout.friction_ends
        base = u_pred @ part.Eu.T + w_share  # (N, n)
        if D.shape[0] == 1 and D.shape[1] == 1:  # uniform: one product for all nodes
            xd = x_pred @ D[0, 0].T  # (N+1, n)
            base += const[0, 0]
            return [xd[e : e + N] + base for e in ends]
        v = np.einsum("kenj,kej->ken", D, x_pred[self.ix_ends]) + const
        return [v[:, j] + base for j in range(len(ends))]
