"""Fixed sparse layout of the linearised MPC's quadratic program.

Decision vector (physical units; OSQP sees it scaled, see below)::

    z = (x_0, …, x_N, u_0, …, u_{N−1}, s_0, …, s_{N−1}[, e_0, …, e_N])
                                              x_k (nx,), u_k (n,), s_k scalar (soft), e_k (3,)

(e_k the path-frame pose error of pose tracking, at the kept nodes of
:mod:`~mecanum_mpc.controllers.lmpc.pose_grid` only, last so that the velocity-tracking QP is
the same with or without the pose mode.)

(nx = 3 + n states of the model, n wheels: 6 and 3 for the paper's robot.)

Constraint rows, in this order (l <= A·z <= u)::

    init      x_0 = x_measured                                                   nx
    dyn       A_d,k·x_k + B_d,k·u_k − x_{k+1} = −c_d,k                            nx·N
    voltage   −U_max <= u_k <= U_max  (row 0 also carries the rate limit to u_{−1})   n·N
    friction  g_k,end = D_k,end·x_{k+end} + E_u·u_k, end ∈ {0, 1}, for each wheel:
              soft: g⁺ − s_k <= β⁺ − const and g⁻ + s_k >= β⁻ − const (2 rows), hard: the
              same without s_k, or one two-sided row when g⁺ = g⁻ (constant loads)
    slack     s_k >= 0  (soft only)                                               N
    rate      −r·dt <= u_k − u_{k−1} <= r·dt,  k = 1..N−1  (optional)              n·(N−1)
    current   quasi-steady current at both ends within ±I_max (optional)           2n·N
    pose      e_0 = e_measured, then the pose-error dynamics of stage j (pose tracking
              only: :mod:`~mecanum_mpc.controllers.lmpc.pose_error`; M = N stages, or
              fewer on a coarser grid, :mod:`~mecanum_mpc.controllers.lmpc.pose_grid`)   3 + 3·M

(The friction rows g⁺, g⁻ and bounds β⁺, β⁻: :mod:`~mecanum_mpc.controllers.lmpc.structure`.)

Every entry that a linearisation can make non-zero has a slot, so the CSC pattern of A (and
of P, which is constant) is fixed at construction; a step writes new values into
``coo_values`` and hands OSQP the CSC data in pattern order through :meth:`QPLayout.a_data`.

Scaling. The motor speeds (~10² rad/s), currents (~1 A) and voltages (~10 V) differ by orders
of magnitude, and the electrical rows of A_d carry entries ~10² A/(rad/s). A fixed diagonal
scaling z = D_c·z̃ of the columns and a row scaling D_r (dynamics rows by the state scale, voltage
rows by the voltage scale) brings every block to O(1) before OSQP's own Ruiz equilibration.
The slack column is scaled by ``slack_scale`` (the controller passes 1/l1, the inverse exact-
penalty price, when OSQP's Ruiz equilibration is on; that column is ~1e-3 in A and needs it).
OSQP's relative dual tolerance is eps_rel·max(‖Pz‖∞, ‖Aᵀy‖∞, ‖q‖∞) computed on the data it
is given (Ruiz scaling does not change that), and an unscaled L1 price of 1e3 made ‖q‖∞ = 1e3,
a dual tolerance of ~1 against tracking gradients of ~2 and voltage gradients of ~1e-3: cold
solves stopped volts from the optimum. With the slack's price at 1 in the QP's units, ‖q‖∞ is
set by the tracking terms and eps_rel means what it says.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from mecanum_mpc.controllers.lmpc.pose_grid import cost_weights, pose_nodes, stage_nodes

IntArray = NDArray[np.int64]
FloatArray = NDArray[np.float64]

POSE_BLOCK_ROWS = np.array([0, 0, 0, 1, 1, 1, 2])
POSE_BLOCK_COLS = np.array([0, 1, 2, 0, 1, 2, 2])
"""The entries of the pose rows' blocks I ± h·A_e that can be non-zero (row, column): the
heading error's row depends on e_θ alone (:mod:`~mecanum_mpc.controllers.lmpc.pose_error`)."""


@dataclass(frozen=True)
class VariableScaling:
    """Typical magnitudes used as the fixed diagonal scaling of the QP.

    Attributes
    ----------
    speed_rad_per_s : motor speeds (the paper robot's state)  [rad/s]
    current_a : currents  [A]
    voltage_v : voltages  [V]
    body_velocity : body velocity (the state of n >= 4 wheels)  [m/s, m/s, rad/s]
    """

    speed_rad_per_s: float = 100.0
    current_a: float = 2.0
    voltage_v: float = 10.0
    body_velocity: float = 1.0

    def __post_init__(self) -> None:
        for name in ("speed_rad_per_s", "current_a", "voltage_v", "body_velocity"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be finite and > 0, got {value!r}")

    @property
    def state(self) -> FloatArray:
        """Scale of the paper robot's x = (φ, i), shape (6,)."""
        return self.state_of(motor_speeds=True, n_wheels=3)

    def state_of(self, *, motor_speeds: bool, n_wheels: int) -> FloatArray:
        """Scale of x = (q̇, i), shape (3 + n,): q̇ = φ (``motor_speeds``) or ν."""
        speed = self.speed_rad_per_s if motor_speeds else self.body_velocity
        return np.r_[np.full(3, speed), np.full(n_wheels, self.current_a)]


class _Triplets:
    """COO entries with named slots (index ranges into the COO value vector)."""

    def __init__(self) -> None:
        self.rows: list[IntArray] = []
        self.cols: list[IntArray] = []
        self.vals: list[FloatArray] = []
        self.count = 0

    def add(self, rows: IntArray, cols: IntArray, vals: FloatArray | float) -> slice:
        rows, cols = np.broadcast_arrays(np.asarray(rows), np.asarray(cols))
        values = np.broadcast_to(np.asarray(vals, dtype=float), rows.shape)
        rows, cols = rows.ravel(), cols.ravel()
        self.rows.append(rows)
        self.cols.append(cols)
        self.vals.append(values.ravel())
        start = self.count
        self.count += rows.size
        return slice(start, self.count)

    def arrays(self) -> tuple[IntArray, IntArray, FloatArray]:
        return np.concatenate(self.rows), np.concatenate(self.cols), np.concatenate(self.vals)


class QPLayout:
    """Index maps and the fixed sparsity pattern of the MPC's QP (see module docstring).

    Parameters
    ----------
    horizon : N
    soft : friction-effort rows with slacks (True) or hard (False)
    rate_limit : add rate rows for k = 1..N−1
    current_limit : add quasi-steady current rows
    friction_ends : which ends of each interval carry friction rows: (0, 1) bounds the
        between-sample peak at both ends, (1,) only the effort at the sample instants
    effort_columns : state components the friction rows depend on (slots only for those)
    effort_input : E_u per sign, shape (S, n, n), ∂(friction row)/∂u (S = 1: one
        coefficient for both rows; written again through ``slot_friction_u``)
    current_coefficients : (∂i_qs/∂q̇ (n, 3), ∂i_qs/∂u (n,)) when ``current_limit``; only the
        non-zero entries of the first get slots
    scaling : fixed variable scaling
    slack_scale : column scale of the slacks (physical slack = slack_scale × OSQP's variable)
    n_states, n_inputs : nx = 3 + n and n (6 and 3: the paper's robot)
    motor_speeds : the state's q̇ is φ (the paper's robot) rather than ν (scaling)
    paired_rows : the friction rows' upper and lower coefficients differ (load transfer):
        two rows per wheel and end even when hard
    pose_velocity_map : pose tracking only: S (3, nx), the body velocity ν = S·x, which
        drives the pose error; None (default): no pose-error variables or rows
    pose_scale : column scale of the pose error [m, m, rad] (its rows are scaled by the
        inverse)
    pose_stride : the pose error is kept every this many nodes, counted back from N
        (:mod:`~mecanum_mpc.controllers.lmpc.pose_grid`); 1: at every node
    """

    def __init__(
        self,
        horizon: int,
        *,
        soft: bool,
        rate_limit: bool,
        current_limit: bool,
        friction_ends: tuple[int, ...],
        effort_columns: tuple[int, ...],
        effort_input: FloatArray,
        current_coefficients: tuple[FloatArray, FloatArray] | None,
        scaling: VariableScaling,
        slack_scale: float = 1.0,
        n_states: int = 6,
        n_inputs: int = 3,
        motor_speeds: bool = True,
        paired_rows: bool = False,
        pose_velocity_map: FloatArray | None = None,
        pose_scale: float = 0.01,
        pose_stride: int = 1,
    ) -> None:
        N = horizon
        NX, NU = n_states, n_inputs
        self.nx, self.nu = NX, NU
        self.horizon = N
        self.soft = soft
        n_sign = 2 if soft or paired_rows else 1
        self.n_sign = n_sign

        # Variables ----------------------------------------------------------------------
        self.x_cols = np.arange(NX * (N + 1)).reshape(N + 1, NX)
        off = NX * (N + 1)
        self.u_cols = off + np.arange(NU * N).reshape(N, NU)
        off += NU * N
        # One slack per stage: the exact L1 penalty then prices the stage's worst violation
        # (any wheel, either end) and the QP stays small.
        self.s_cols = off + np.arange(N) if soft else None
        off += N if soft else 0
        pose = pose_velocity_map is not None
        # The nodes that keep a pose error g_0 = 0 < … < g_M = N (pose_grid).
        self.pose_nodes = pose_nodes(N, pose_stride) if pose else None
        n_pose = len(self.pose_nodes) if pose else 0
        self.e_cols = off + np.arange(3 * n_pose).reshape(n_pose, 3) if pose else None
        off += 3 * n_pose
        self.n = off

        col_scale = np.ones(self.n)
        col_scale[self.x_cols] = scaling.state_of(motor_speeds=motor_speeds, n_wheels=NU)
        col_scale[self.u_cols] = scaling.voltage_v
        if self.s_cols is not None:
            col_scale[self.s_cols] = slack_scale
        if self.e_cols is not None:
            col_scale[self.e_cols] = pose_scale
        self.col_scale = col_scale

        # Rows ------------------------------------------------------------------------------
        row = 0

        def take(shape: tuple[int, ...]) -> IntArray:
            nonlocal row
            size = int(np.prod(shape))
            idx = row + np.arange(size).reshape(shape)
            row += size
            return idx

        self.rows_init = take((NX,))
        self.rows_dyn = take((N, NX))
        self.rows_voltage = take((N, NU))
        ends = np.asarray(friction_ends, dtype=int)
        if ends.size == 0 or not set(ends.tolist()) <= {0, 1}:
            raise ValueError(
                f"friction_ends must be a non-empty subset of (0, 1), got {friction_ends!r}"
            )
        self.friction_ends = tuple(int(e) for e in ends)
        n_end = ends.size
        self.rows_friction = take((N, n_end, n_sign, NU))  # stage, end, sign, wheel
        self.rows_slack = take((N,)) if soft else None
        self.rows_rate = take((N - 1, NU)) if rate_limit else None
        self.rows_current = take((N, 2, NU)) if current_limit else None
        self.rows_pose_init = take((3,)) if pose else None
        self.rows_pose_dyn = take((n_pose - 1, 3)) if pose else None
        self.m = row

        row_scale = np.ones(self.m)
        state_scale = scaling.state_of(motor_speeds=motor_speeds, n_wheels=NU)
        row_scale[self.rows_init] = 1.0 / state_scale
        row_scale[self.rows_dyn] = 1.0 / state_scale
        row_scale[self.rows_voltage] = 1.0 / scaling.voltage_v
        if self.rows_rate is not None:
            row_scale[self.rows_rate] = 1.0 / scaling.voltage_v
        if self.rows_current is not None:
            row_scale[self.rows_current] = 1.0 / scaling.current_a
        if pose:
            row_scale[self.rows_pose_init] = row_scale[self.rows_pose_dyn] = 1.0 / pose_scale
        self.row_scale = row_scale

        # Entries of A ---------------------------------------------------------------------
        t = _Triplets()
        eye_x = np.arange(NX)
        t.add(self.rows_init, self.x_cols[0], 1.0)
        k = np.arange(N)
        # dyn: Ad (k, r, c), Bd (k, r, c), then −I on x_{k+1}
        self.slot_ad = t.add(
            self.rows_dyn[:, :, None], self.x_cols[k][:, None, :], np.zeros((N, NX, NX))
        )
        self.slot_bd = t.add(
            self.rows_dyn[:, :, None], self.u_cols[k][:, None, :], np.zeros((N, NX, NU))
        )
        t.add(self.rows_dyn, self.x_cols[k + 1][:, eye_x], -1.0)
        t.add(self.rows_voltage, self.u_cols, 1.0)
        # friction: D on the state at the interval's start (end 0) or end (end 1)
        fr = self.rows_friction
        self.effort_columns = tuple(int(c) for c in effort_columns)
        n_col = len(self.effort_columns)
        x_at_end = np.stack([self.x_cols[k + e] for e in self.friction_ends], axis=1)
        x_at_end = x_at_end[:, :, list(self.effort_columns)]
        self.slot_friction = t.add(
            fr[..., None], x_at_end[:, :, None, None, :], np.zeros((N, n_end, n_sign, NU, n_col))
        )
        e_u = np.asarray(effort_input, dtype=float)
        self.slot_friction_u = t.add(
            fr[..., None],
            self.u_cols[:, None, None, None, :],
            np.broadcast_to(e_u[None, None] if e_u.ndim == 3 else e_u, (N, n_end, n_sign, NU, NU)),
        )
        if soft:
            sign = np.array([-1.0, 1.0])[None, None, :, None]
            t.add(fr, np.broadcast_to(self.s_cols[:, None, None, None], fr.shape), sign)
            t.add(self.rows_slack, self.s_cols, 1.0)
        if self.rows_rate is not None:
            t.add(self.rows_rate, self.u_cols[1:], 1.0)
            t.add(self.rows_rate, self.u_cols[:-1], -1.0)
        if self.rows_current is not None:
            assert current_coefficients is not None
            d_q, d_u = current_coefficients
            rc = self.rows_current  # (N, 2, n)
            x_both = np.stack([self.x_cols[k], self.x_cols[k + 1]], axis=1)  # (N, 2, nx)
            wheel, speed = np.nonzero(np.asarray(d_q))
            t.add(
                rc[:, :, wheel],
                x_both[:, :, speed],
                np.broadcast_to(np.asarray(d_q)[wheel, speed], (N, 2, wheel.size)),
            )
            t.add(
                rc,
                np.broadcast_to(self.u_cols[:, None, :], rc.shape),
                np.broadcast_to(d_u, rc.shape),
            )

        if pose:
            self._pose_entries(t, np.asarray(pose_velocity_map, dtype=float))

        rows, cols, vals = t.arrays()
        # Column-major order with sorted rows is CSC's data order; no duplicates by construction.
        self.perm = np.lexsort((rows, cols))
        self._factor = (row_scale[rows] * col_scale[cols])[self.perm]
        self.coo_values = vals.copy()
        csc_rows = rows[self.perm]
        csc_cols = cols[self.perm]
        indptr = np.searchsorted(csc_cols, np.arange(self.n + 1))
        self.a_indices = csc_rows.astype(np.int64)
        self.a_indptr = indptr.astype(np.int64)
        if np.any((np.diff(csc_cols) == 0) & (np.diff(csc_rows) == 0)):
            raise RuntimeError("duplicate entries in the QP pattern")

        self.z_shift = self._primal_shift()
        self.y_shift = self._dual_shift()

    def _pose_entries(self, t: _Triplets, velocity_map: FloatArray) -> None:
        """A's entries of the pose rows (:mod:`~mecanum_mpc.controllers.lmpc.pose_error`):
        e_0 = e_measured, and per stage j (nodes g_j, g_{j+1}, :mod:`.pose_grid`) the blocks on
        e_{g_j} (``slot_pose_now``) and e_{g_{j+1}} (``slot_pose_next``), their
        :data:`POSE_BLOCK_ROWS`/``COLS`` entries, and the blocks on the states x of the
        stage's fine nodes (``slot_pose_velocity``: (stage, node) pairs of
        ``pose_velocity_pairs``, 3 rows × the columns ν depends on), all written by the
        pose-error model (identity and zero until then)."""
        M = len(self.pose_nodes) - 1
        k = np.arange(M)
        t.add(self.rows_pose_init, self.e_cols[0], 1.0)
        r, c = POSE_BLOCK_ROWS, POSE_BLOCK_COLS
        eye = np.broadcast_to(np.eye(3)[r, c], (M, r.size))
        block_rows = self.rows_pose_dyn[:, r]
        self.slot_pose_now = t.add(block_rows, self.e_cols[k][:, c], -eye)
        self.slot_pose_next = t.add(block_rows, self.e_cols[k + 1][:, c], eye)
        # Only the state columns ν depends on get slots (the speeds q̇).
        used = np.flatnonzero(np.any(velocity_map != 0.0, axis=0))
        index, valid = stage_nodes(self.pose_nodes)
        stage, pos = np.nonzero(valid)  # row-major: the order of the values written
        self.pose_velocity_pairs = (stage, pos)
        rows = self.rows_pose_dyn[stage][:, :, None]  # (pairs, 3, 1)
        cols = self.x_cols[index[stage, pos]][:, None, used]  # (pairs, 1, used)
        self.slot_pose_velocity = t.add(rows, cols, np.zeros((stage.size, 3, used.size)))
        self.pose_velocity_columns = tuple(int(c) for c in used)

    @property
    def free_columns(self) -> IntArray:
        """Variables of the equality-constrained start: states, voltages (and pose errors)."""
        parts = [self.x_cols.ravel(), self.u_cols.ravel()]
        if self.e_cols is not None:
            parts.append(self.e_cols.ravel())
        return np.concatenate(parts)

    @property
    def equality_rows(self) -> IntArray:
        """The equality rows: initial state and dynamics (and the pose rows)."""
        parts = [self.rows_init.ravel(), self.rows_dyn.ravel()]
        if self.rows_pose_init is not None:
            parts += [self.rows_pose_init, self.rows_pose_dyn.ravel()]
        return np.concatenate(parts)

    # Matrices -----------------------------------------------------------------------------
    def a_data(self) -> FloatArray:
        """Scaled CSC data of A for the current ``coo_values``, in the fixed pattern order."""
        return self.coo_values[self.perm] * self._factor

    def a_matrix(self) -> sp.csc_matrix:
        """Scaled A as a CSC matrix with the fixed pattern."""
        return sp.csc_matrix((self.a_data(), self.a_indices, self.a_indptr), shape=(self.m, self.n))

    def cost_matrix(
        self,
        *,
        stage_state: FloatArray,
        terminal_state: FloatArray,
        voltage: float,
        voltage_rate: float,
        slack: float,
        pose: FloatArray | None = None,
    ) -> sp.csc_matrix:
        """Hessian P of ½·zᵀPz (physical units) for the cost of the module docstring.

        Σ_{k=1}^{N−1} x_kᵀ·W·x_k + x_Nᵀ·W_N·x_N + Σ_k [r·|u_k|² + ρ·|u_k − u_{k−1}|²] + l2·Σ s_k²;
        the terms linear in z (references, u_{−1}, the L1 penalty) go into q. ``pose``
        (3, 3), pose tracking only: + Σ_{k=1}^{N} e_kᵀ·W_p·e_k on the pose error (on a coarser
        grid with the eliminated nodes' errors interpolated between the kept ones,
        :func:`~mecanum_mpc.controllers.lmpc.pose_grid.cost_weights`).
        """
        N = self.horizon
        rows: list[IntArray] = []
        cols: list[IntArray] = []
        vals: list[FloatArray] = []

        def block(r_idx: IntArray, c_idx: IntArray, mat: FloatArray) -> None:
            rr, cc = np.meshgrid(r_idx, c_idx, indexing="ij")
            rows.append(rr.ravel())
            cols.append(cc.ravel())
            vals.append(2.0 * np.asarray(mat, dtype=float).ravel())

        for k in range(1, N):
            block(self.x_cols[k], self.x_cols[k], stage_state)
        block(self.x_cols[N], self.x_cols[N], terminal_state)
        eye = np.eye(self.nu)
        for k in range(N):
            # u_k appears in (u_k − u_{k−1})² and, except for the last, in (u_{k+1} − u_k)².
            diag = voltage + voltage_rate * (2.0 if k < N - 1 else 1.0)
            block(self.u_cols[k], self.u_cols[k], diag * eye)
            if k < N - 1:
                block(self.u_cols[k], self.u_cols[k + 1], -voltage_rate * eye)
                block(self.u_cols[k + 1], self.u_cols[k], -voltage_rate * eye)
        if self.s_cols is not None:
            rows.append(self.s_cols)
            cols.append(self.s_cols)
            vals.append(np.full(self.s_cols.size, 2.0 * slack))
        if self.e_cols is not None:
            if pose is None:
                raise ValueError("a layout with pose-error variables needs their weight")
            # The sum over every node, the eliminated ones interpolated (pose_grid).
            weights = cost_weights(self.pose_nodes)
            for a, w_a in enumerate(weights):
                if w_a > 0.0:
                    block(self.e_cols[a], self.e_cols[a], w_a * pose)
        return sp.csc_matrix(
            (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
            shape=(self.n, self.n),
        )

    def scale_p(self, P: sp.spmatrix) -> sp.csc_matrix:
        """Upper triangle of D_c·P·D_c in CSC (OSQP's form); every structural entry is kept."""
        d = sp.diags(self.col_scale)
        return sp.triu(d @ sp.csc_matrix(P) @ d, format="csc")

    # Shift maps for warm starts ---------------------------------------------------------------
    def _primal_shift(self) -> IntArray:
        """z_next = z[z_shift]: x_k ← x_{k+1}, u_k ← u_{k+1}, s_k ← s_{k+1}, last repeated."""
        N = self.horizon
        idx = np.arange(self.n)
        src = np.minimum(np.arange(N + 1) + 1, N)
        idx[self.x_cols] = self.x_cols[src]
        src_u = np.minimum(np.arange(N) + 1, N - 1)
        idx[self.u_cols] = self.u_cols[src_u]
        if self.s_cols is not None:
            idx[self.s_cols] = self.s_cols[src_u]
        if self.e_cols is not None:
            # The next node (the pose-error model interpolates on a coarser grid).
            n_pose = self.e_cols.shape[0]
            idx[self.e_cols] = self.e_cols[np.minimum(np.arange(n_pose) + 1, n_pose - 1)]
        return idx

    def _dual_shift(self) -> IntArray:
        """y_next = y[y_shift], the same stage shift for every per-stage row block."""
        idx = np.arange(self.m)
        N = self.horizon
        for block in (
            self.rows_dyn,
            self.rows_voltage,
            self.rows_friction,
            self.rows_slack,
            self.rows_rate,
            self.rows_current,
            self.rows_pose_dyn,
        ):
            if block is None or block.shape[0] == 0:
                continue
            stages = block.shape[0]
            src = np.minimum(np.arange(stages) + 1, stages - 1)
            idx[block] = block[src]
        del N
        return idx
