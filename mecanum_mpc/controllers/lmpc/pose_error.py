"""Pose tracking in the linearised MPC: the path-frame pose error, linearised along the reference.

Error coordinates. With the robot's world pose (p, θ), p = (X, Y), and the reference's
(p_r, θ_r), the error is expressed in the reference's path frame (as the NMPC's cost,
:func:`~mecanum_mpc.controllers.nmpc.pose_state.path_frame_error`)::

    e_p = R(−θ_r)·(p − p_r)        (along-track, cross-track)  [m]
    e_θ = θ − θ_r                   (wrapped to [−π, π))         [rad]

Exact error dynamics. The planar kinematics ṗ = R(θ)·v, θ̇ = ω of the body velocity
ν = (v, ω) = S·x (the model's ``body_velocity``, linear in the state) and the same for the
reference, ν_r = (v_r, ω_r), give, with J = [[0, −1], [1, 0]] (d/dθ R(θ) = J·R(θ)) and
d/dt R(−θ_r) = −ω_r·J·R(−θ_r)::

    ė_p = −ω_r·J·e_p + R(e_θ)·v − v_r,     ė_θ = ω − ω_r.

θ_r itself has dropped out: the error dynamics are invariant under rigid motions of the world,
so the controller applies the same voltages on a turned and shifted task.

Linearisation along the reference (about e = 0, v = v_r): R(e_θ)·v ≈ v + e_θ·J·v_r, so

    ė = A_e(ν_r)·e + S·x − ν_r,    A_e = [[0, ω_r, −v_r,y], [−ω_r, 0, v_r,x], [0, 0, 0]].

The terms dropped are second order in the errors: e_θ·J·(v − v_r) and (R(e_θ) − I − e_θ·J)·v
≈ −½·e_θ²·v, i.e. |Δe| ≲ dt·(|e_θ|·|v − v_r| + ½·e_θ²·|v|) per step.

Discretisation. The velocity state x_k is the exact ZOH sample of the model at the nodes; the
pose error integrates S·x over the interval. The trapezoidal rule on the nodes (both are QP
variables) with A_e at the interval's mean reference velocity ν̄_r,k = ½·(ν_r,k + ν_r,k+1)::

    (I − h·A_e,k)·e_{k+1} − (I + h·A_e,k)·e_k − h·S·(x_k + x_{k+1}) = −dt·ν̄_r,k,    h = dt/2,

is second-order accurate: local error dt³/12·|d²ν/dt²| from the velocity's curvature within
the interval (after a voltage step the current settles in ~0.2 ms and the velocity then moves
nearly linearly) and the Cayley approximation of exp(A_e·dt), O((dt·|A_e|)³) with
dt·|A_e| <= 0.03 at 3 rad/s. Measured on the exact motion of a robot δ off a reference that
accelerates while it turns (tests/test_lmpc_pose.py), the largest row defect is 1.0e-5 m at
δ = 20 mm (and 20 mrad, and velocity offsets of the same order), 2.5e-6 m at δ/2, 6.4e-7 m at
δ/4: second order, 1.3 % of the error's own change per step. A robot on the reference (e = 0,
S·x_k = ν_r,k) satisfies the rows exactly: they carry the preview's own motion, whatever
integrator produced its poses (only the first preview pose enters, through e_0).

QP. The errors are extra variables after the velocity-tracking QP's (the layout of
:mod:`~mecanum_mpc.controllers.lmpc.qp_layout`), with the rows e_0 = e_measured and the stage
rows above; the cost adds Σ_{k=1}^{N} e_kᵀ·W_p·e_k, W_p = diag(position, heading) of
:class:`~mecanum_mpc.controllers.tuning.TrackingWeights`. By default the QP keeps e only at
every second node (``LMPCConfig.pose_node_stride``): the rows of the nodes in between are
eliminated exactly, so a stage row gives e_{k+2} from e_k and ν_k, ν_{k+1}, ν_{k+2} by the same
trapezoidal kinematics (:mod:`~mecanum_mpc.controllers.lmpc.pose_grid`, which also weighs the
cost on the kept nodes); the plan's errors at every node are rebuilt from those rows
(:meth:`PoseErrorRows.unpack`). The blocks are values in a fixed pattern; they are rewritten
(an OSQP refactorisation) when a stage's mean reference velocity has moved more than
``threshold`` since they were last written, or when A goes to OSQP anyway (a re-linearisation
of the velocity model: measured on issue 14's figure-eight, dropping that shared rewrite
raised the refactorisations from 224 to 306 of 1004 steps). A stale A_e multiplies the errors
only: its effect is dt·|Δν̄_r|·|e| per step (0.05 m/s on 5 mm: 2.5 µm per 10 ms step), while
the reference's motion is exact in the right-hand side every step (a robot on the reference
satisfies the rows with any blocks, :mod:`~mecanum_mpc.controllers.lmpc.pose_grid`).

Large errors. The e_0 handed to the QP is limited (``LMPCConfig.pose_error_limit``, default
50 mm and 0.1 rad: the position error shortened along its direction, the heading clipped).
The pose cost's gradient grows with the error, 2·W_p·e (2·10⁴·0.2 m = 4·10³ per stage), and
outgrows the friction slack's L1 price (10³, exact only while it exceeds the constraint's
multiplier): the QP then plans beyond the friction bound. Measured on ``aggressive`` with 5
kg at a true μ = 0.6 without the limit: planned effort 1.013 at 0.18 m of slip-induced error,
then OSQP stopped at its iteration cap (solved inaccurate), the plans failed the model check
and the SafeBrake fallback took 187 of 475 steps (final error 625 mm); with the limit, 0
fallbacks and 1.8 mm. The limit also keeps e_θ where R(e_θ) ≈ I + e_θ·J holds. Beyond it the
robot is brought back as from the limit: at a bounded pace, on the same path.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from mecanum_mpc.controllers.lmpc.pose_grid import StageGrid, interpolation, stage_maps, stage_nodes
from mecanum_mpc.controllers.lmpc.qp_layout import POSE_BLOCK_COLS, POSE_BLOCK_ROWS, QPLayout

if TYPE_CHECKING:
    from mecanum_mpc.signals import ReferencePreview

FloatArray = NDArray[np.float64]

__all__ = ["PoseErrorRows", "error_blocks", "measured_error"]


def measured_error(pose: FloatArray, reference_pose: FloatArray) -> FloatArray:
    """e_0 = (R(−θ_r)·(p − p_r), wrap(θ − θ_r)) of a pose (3,) against a reference pose (3,)
    [m, m, rad]; the heading error in [−π, π)."""
    x, y, theta = (float(v) for v in pose)
    xr, yr, theta_r = (float(v) for v in reference_pose)
    c, s = math.cos(theta_r), math.sin(theta_r)
    dx, dy = x - xr, y - yr
    heading = (theta - theta_r + math.pi) % (2.0 * math.pi) - math.pi
    return np.array([c * dx + s * dy, -s * dx + c * dy, heading])


def limited(error: FloatArray, limit: tuple[float, float] | None) -> FloatArray:
    """``error`` (3,) with its position part shortened to at most ``limit[0]`` [m] (direction
    kept) and its heading clipped to ±``limit[1]`` [rad]; unchanged when ``limit`` is None."""
    if limit is None:
        return error
    ex, ey, et = (float(v) for v in error)
    distance = math.hypot(ex, ey)
    if distance > limit[0]:
        ex, ey = ex * limit[0] / distance, ey * limit[0] / distance
    return np.array([ex, ey, min(max(et, -limit[1]), limit[1])])


def error_blocks(mean_reference: FloatArray, dt: float) -> tuple[FloatArray, FloatArray]:
    """The stage blocks (−(I + h·A_e,k), I − h·A_e,k) on (e_k, e_{k+1}) of the module's rows.

    Parameters
    ----------
    mean_reference : shape (N, 3)  ν̄_r,k = (v_x, v_y, ω) per stage  [m/s, m/s, rad/s]
    dt : control period  [s]

    Returns
    -------
    now, next : shape (N, 3, 3) each
    """
    h = 0.5 * dt
    n = mean_reference.shape[0]
    a = np.zeros((n, 3, 3))
    a[:, 0, 1] = mean_reference[:, 2]
    a[:, 1, 0] = -mean_reference[:, 2]
    a[:, 0, 2] = -mean_reference[:, 1]
    a[:, 1, 2] = mean_reference[:, 0]
    eye = np.eye(3)
    return -(eye + h * a), eye - h * a


class PoseErrorRows:
    """The pose rows of the LMPC's QP and their per-step numbers (module docstring).

    Parameters
    ----------
    layout : a layout built with ``pose_velocity_map`` (its pose slots are written here); its
        ``pose_nodes`` are the nodes that keep a pose error (:mod:`.pose_grid`)
    velocity_map : S, shape (3, nx): ν = S·x
    dt : control period  [s]
    threshold : rewrite the blocks when a stage's mean reference velocity moved more than this
        [m/s, m/s, rad/s] since they were written; 0: every time it changes
    error_limit : (position [m], heading [rad]) largest error the QP is given (module
        docstring, "Large errors"); None: no limit

    Attributes
    ----------
    write_count : times the blocks were written into A (construction included)
    pose : shape (3,)  the robot's world pose (X, Y, θ) for the next step  [m, m, rad], set
        by ``LinearMPC.set_pose``; None before one (a step then raises)
    """

    def __init__(
        self,
        layout: QPLayout,
        velocity_map: FloatArray,
        dt: float,
        threshold: float,
        error_limit: tuple[float, float] | None = None,
    ) -> None:
        if layout.e_cols is None:
            raise ValueError("the QP layout has no pose-error variables (pose_velocity_map)")
        self.layout = layout
        self.dt = float(dt)
        self.threshold = float(threshold)
        self.error_limit = error_limit
        self._limit = (math.inf, math.inf) if error_limit is None else error_limit
        N = layout.horizon
        self.nodes = layout.pose_nodes
        self._fine = len(self.nodes) == N + 1  # every node kept: no elimination
        M = len(self.nodes) - 1
        self._velocity_map = velocity_map
        self._s_used = np.ascontiguousarray(velocity_map[:, list(layout.pose_velocity_columns)])
        self._pairs = layout.pose_velocity_pairs
        self._rs_init = layout.row_scale[layout.rows_pose_init]
        rs_dyn = layout.row_scale[layout.rows_pose_dyn.ravel()]
        self._scale = layout.col_scale[layout.e_cols[0]].copy()
        self._sl_init = slice(int(layout.rows_pose_init[0]), int(layout.rows_pose_init[-1]) + 1)
        self._sl_dyn = slice(int(layout.rows_pose_dyn[0, 0]), int(layout.rows_pose_dyn[-1, -1]) + 1)
        self._sl_e = slice(int(layout.e_cols[0, 0]), int(layout.e_cols[-1, -1]) + 1)
        # The per-step writes are slices: the rows and columns are contiguous blocks.
        assert np.array_equal(layout.rows_pose_dyn.ravel(), np.arange(M * 3) + self._sl_dyn.start)
        assert np.array_equal(layout.e_cols.ravel(), np.arange((M + 1) * 3) + self._sl_e.start)
        assert np.array_equal(layout.rows_pose_init, np.arange(3) + self._sl_init.start)
        self._e0 = np.zeros(3)
        # The right-hand sides: (3M, 3N) of ν̄_r, −dt·G_i of stage j's interval i in its
        # POSE_BLOCK entries (flat indices and row scales of the valid ones, row-major).
        index, valid = stage_nodes(self.nodes)
        self._valid = valid[:, :-1]
        stage_of, interval = np.nonzero(self._valid)
        rows = 3 * stage_of[:, None] + POSE_BLOCK_ROWS[None, :]
        cols = 3 * index[stage_of, interval][:, None] + POSE_BLOCK_COLS[None, :]
        self._rhs_index = (rows * 3 * N + cols).ravel()
        self._rhs_scale = -self.dt * rs_dyn[rows].ravel()
        self._rhs_map = np.zeros((3 * M, 3 * N))
        self._grid = StageGrid(self.nodes)
        stage, pos = self._pairs
        self._pair_flat = stage * (self._grid.stride + 1) + pos
        self._gain_ext = np.zeros((2, M, self._grid.stride + 2), dtype=complex)
        h = 0.5 * self.dt
        self._s_top = -h * (self._s_used[0] + 1j * self._s_used[1])
        self._s_heading = -h * self._s_used[2]
        self._coupling = np.zeros((stage.size, 3, self._s_used.shape[1]))
        # The heading rows' coupling, −h·(d_{i−1} + d_i)·S_ω, d the stage's intervals: constant.
        real = np.zeros((M, self._grid.stride + 2))
        real[:, 1:-1] = self._grid.real
        count = (real[:, :-1] + real[:, 1:]).ravel()[self._pair_flat]
        self._coupling[:, 2] = count[:, None] * self._s_heading
        self._valid_flat = np.flatnonzero(self._valid)
        self._rhs_entries = np.empty((self._valid_flat.size, 7))
        self._rhs_entries[:, 6] = 1.0  # d of G_i on the stage's own intervals
        # Warm start on the grid: node g_j of the next step is time g_j + 1 of this one, a stage
        # row's dual sits at its stage's end node (linear interpolation; the shift for s = 1).
        nodes = self.nodes.astype(float)
        self._shift_e = interpolation(np.minimum(nodes + 1, N), nodes)[1:]
        self._shift_y = interpolation(np.minimum(nodes[1:] + 1, N), nodes[1:])
        self._mean = np.zeros((N, 3))
        self._diff = np.zeros((N, 3))
        self.write_count = 0
        self.pose: FloatArray | None = None
        self._written: FloatArray | None = None
        self._write_blocks(np.zeros((N, 3)))

    def _write_blocks(self, mean_reference: FloatArray) -> None:
        """The stage rows' values in A for ``mean_reference`` (N, 3), and the matrix that maps
        this mean to the rows' right-hand sides through the same blocks (:mod:`.pose_grid`)."""
        maps = stage_maps(mean_reference, self.dt, self._grid)
        lay, vals = self.layout, self.layout.coo_values
        vals[lay.slot_pose_now] = maps.now.entries().ravel()
        vals[lay.slot_pose_next] = maps.next.entries().ravel()
        # The velocity nodes: −h·(G_{i−1} + G_i)·S at the stage's fine nodes i = 0..s.
        gain, ext, coupling = maps.gain, self._gain_ext, self._coupling
        ext[0, :, 1:-1], ext[1, :, 1:-1] = gain.z, gain.c
        both = (ext[:, :, :-1] + ext[:, :, 1:]).reshape(2, -1)[:, self._pair_flat]
        top = both[0][:, None] * self._s_top + both[1][:, None] * self._s_heading
        coupling[:, 0], coupling[:, 1] = top.real, top.imag
        vals[lay.slot_pose_velocity] = coupling.ravel()
        # rhs_j = −dt·Σ_i G_i·ν̄_r at the stage's intervals, in the rows' scale.
        gz, gc = gain.z.ravel()[self._valid_flat], gain.c.ravel()[self._valid_flat]
        entries = self._rhs_entries
        entries[:, 0] = entries[:, 4] = gz.real
        entries[:, 3] = gz.imag
        entries[:, 1] = -gz.imag
        entries[:, 2], entries[:, 5] = gc.real, gc.imag
        self._rhs_map.flat[self._rhs_index] = entries.ravel() * self._rhs_scale
        self._maps = maps
        self._written = mean_reference.copy()
        self.write_count += 1

    def update(
        self,
        reference_velocity: FloatArray,
        pose: FloatArray,
        reference_pose: FloatArray,
        lo: FloatArray,
        hi: FloatArray,
        *,
        a_changed: bool = False,
    ) -> bool:
        """Write this step's pose rows: e_0 and the reference's motion into ``lo``/``hi`` (in
        place, OSQP's scaled rows), the blocks into A when the reference moved past the
        threshold, or whenever ``a_changed`` (A goes to OSQP anyway: a re-linearisation).

        Parameters
        ----------
        reference_velocity : shape (N+1, 3)  preview body velocity, rows 0..N
        pose : shape (3,)  the robot's world pose (X, Y, θ)  [m, m, rad]
        reference_pose : shape (3,)  the reference's world pose now (preview row 0)
        lo, hi : the QP's bound vectors (written in place)
        a_changed : A's values change this step anyway

        Returns
        -------
        True when A's values changed (OSQP must be given them)
        """
        mean, diff = self._mean, self._diff
        np.add(reference_velocity[:-1], reference_velocity[1:], out=mean)
        mean *= 0.5
        e0 = self._initial_error(pose, reference_pose)
        lo[self._sl_init] = hi[self._sl_init] = e0 * self._rs_init
        self._e0 = e0
        np.subtract(mean, self._written, out=diff)
        moved = float(np.abs(diff, out=diff).max())
        changed = a_changed
        if moved > self.threshold or (a_changed and moved > 0.0):
            self._write_blocks(mean)
            changed = True
        # The reference's motion through the blocks A holds (stale or not: on the reference
        # the rows hold exactly with any blocks, pose_grid).
        lo[self._sl_dyn] = hi[self._sl_dyn] = self._rhs_map @ mean.ravel()
        return changed

    def _initial_error(self, pose: FloatArray, reference_pose: FloatArray) -> FloatArray:
        """:func:`limited` (:func:`measured_error` (pose, reference_pose), the error limit),
        in Python floats (the per-step path: a tenth of the numpy version's time)."""
        x, y, theta = pose.tolist()
        xr, yr, theta_r = reference_pose.tolist()
        c, s = math.cos(theta_r), math.sin(theta_r)
        dx, dy = x - xr, y - yr
        ex, ey = c * dx + s * dy, -s * dx + c * dy
        heading = (theta - theta_r + math.pi) % (2.0 * math.pi) - math.pi
        limit_p, limit_h = self._limit
        distance = math.hypot(ex, ey)
        if distance > limit_p:
            ex, ey = ex * limit_p / distance, ey * limit_p / distance
        return np.array([ex, ey, min(max(heading, -limit_h), limit_h)])

    def update_step(
        self,
        preview: ReferencePreview,
        reference_velocity: FloatArray,
        lo: FloatArray,
        hi: FloatArray,
        a_changed: bool,
    ) -> bool:
        """:meth:`update` with the held :attr:`pose` and the preview's pose now; True when A
        changed. Raises ``ValueError`` without a pose or without the reference's poses."""
        if self.pose is None:
            raise ValueError("LinearMPC tracks the pose: call set_pose before every step")
        if preview.pose is None:
            raise ValueError("pose tracking needs a reference with poses (ReferencePreview.pose)")
        return self.update(
            reference_velocity, self.pose, preview.pose[0], lo, hi, a_changed=a_changed
        )

    def warm_start(
        self,
        z_scaled: FloatArray,
        y_scaled: FloatArray | None = None,
        z_prev: FloatArray | None = None,
        y_prev: FloatArray | None = None,
    ) -> None:
        """Put this step's e_0 into a shifted scaled primal (in place), as x_0 is; on a coarser
        grid also the previous plan's errors and the pose rows' duals, shifted by one interval
        (linear interpolation between the kept nodes), when ``z_prev``/``y_prev`` are given."""
        e = self._sl_e
        if not self._fine and z_prev is not None:
            old = z_prev[e].reshape(-1, 3)
            z_scaled[e.start + 3 : e.stop] = (self._shift_e @ old).ravel()
        if not self._fine and y_scaled is not None and y_prev is not None:
            d = self._sl_dyn
            y_scaled[d] = (self._shift_y @ y_prev[d].reshape(-1, 3)).ravel()
        z_scaled[e.start : e.start + 3] = self._e0 / self._scale

    def rest(self, lo: FloatArray, hi: FloatArray) -> None:
        """The rows of a robot at rest on a reference at rest (e = 0): zero bounds."""
        lo[self._sl_init] = hi[self._sl_init] = 0.0
        lo[self._sl_dyn] = hi[self._sl_dyn] = 0.0

    def unpack(self, z_scaled: FloatArray) -> FloatArray:
        """The planned pose errors e_0..e_N, shape (N+1, 3)  [m, m, rad], of a scaled solution
        of this step's QP: on a coarser grid the eliminated nodes are rebuilt from their fine
        rows (the plan's velocities, the blocks and reference of this step; :mod:`.pose_grid`)."""
        coarse = z_scaled[self._sl_e].reshape(-1, 3) * self._scale
        if self._fine:
            return coarse
        lay = self.layout
        x = z_scaled[: lay.x_cols.size].reshape(lay.x_cols.shape) * lay.col_scale[lay.x_cols]
        nu = x @ self._velocity_map.T  # (N+1, 3)
        h, maps = 0.5 * self.dt, self._maps
        e = np.zeros((lay.horizon + 1, 3))
        e[self.nodes] = coarse
        kept = set(self.nodes.tolist())
        right, inverse = maps.right, maps.inverse_next
        for k in range(lay.horizon):
            if k + 1 in kept:
                continue
            # L_k·e_{k+1} = R_k·e_k + h·(ν_k + ν_{k+1}) − dt·ν̄_r,k, with the Affine algebra.
            u = h * (nu[k] + nu[k + 1]) - self.dt * self._mean[k]
            theta = e[k, 2] + u[2]
            w = right.z[k] * (e[k, 0] + 1j * e[k, 1]) + right.c[k] * e[k, 2] + (u[0] + 1j * u[1])
            w = inverse.z[k] * w + inverse.c[k] * theta
            e[k + 1] = (w.real, w.imag, theta)
        return e
