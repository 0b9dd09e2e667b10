"""The pose error on a coarser grid than the velocity: the fine rows with their nodes eliminated.

The pose-error rows of :mod:`~mecanum_mpc.controllers.lmpc.pose_error` are, per control
interval k (h = dt/2, L_k = I − h·A_e,k, R_k = I + h·A_e,k, A_e,k at the interval's mean
reference velocity ν̄_r,k)::

    L_k·e_{k+1} − R_k·e_k − h·(ν_k + ν_{k+1}) = −dt·ν̄_r,k,        ν_k = S·x_k.

With a stride s the QP keeps the pose error only at the nodes g_0 = 0 < g_1 < … < g_M = N,
counted back from N in steps of s (the first stage is the short one when s does not divide N:
the near future keeps the finer step). A stage j spans the m = g_{j+1} − g_j <= s intervals
k = g_j … g_j + m − 1. Eliminating the m − 1 inner nodes of the fine rows (each e_{k+1} =
L_k⁻¹·(R_k·e_k + h·(ν_k + ν_{k+1}) − dt·ν̄_r,k), L_k is invertible: det = 1 + (h·ω_r)²) gives
one row per stage, scaled so that its last interval's row is unchanged::

    L_{last}·e_{g+m} − G_0·R_0·e_g − h·Σ_{i=0}^{m} (G_{i−1} + G_i)·ν_{g+i} = −dt·Σ_i G_i·ν̄_r,g+i

with G_{m−1} = I, G_i = G_{i+1}·R_{i+1}·L_i⁻¹ and G_{−1} = G_m = 0. It is the very same
trapezoidal, linearised kinematics: e at the kept nodes is what the fine rows give, to
round-off (tests/test_lmpc_pose_grid.py checks it against the fine rows and against the exact
planar kinematics), only the inner nodes are no longer variables. s = 1 is the fine grid
itself (G_0 = I). A robot on the reference (e = 0, ν_k = ν_r,k) still satisfies every row
exactly, whatever the G: h·(ν_r,k + ν_r,k+1) = dt·ν̄_r,k term by term.

The structure of I ± h·A_e (third row e₃ᵀ: the heading error is driven by ω alone) is kept by
products and inverses, so the blocks on e keep the seven entries of
:data:`~mecanum_mpc.controllers.lmpc.qp_layout.POSE_BLOCK_ROWS`/``COLS``; the blocks on the
velocity nodes are G·S, full in the rows of the position error.

What it saves: the pose part of the QP shrinks from 3·(N+1) variables and rows to 3·(M+1)
(N = 25, s = 2: 78 → 42), and the KKT factor with it: OSQP's triangular solves, 60 % of an
ADMM iteration, cost +34 % over the velocity QP's on the fine grid and +23 % at s = 2
(callgrind; BENCHMARKS.md, issue 14). What it changes: the cost Σ_k e_kᵀ·W_p·e_k is summed
over the kept nodes with the weights of :func:`cost_weights`, the same sum on a coarser rule;
the first voltage moves by a median 0.10 V (max 0.63 V) against the fine grid's on random
turning cases where the pose error itself moves it by 5.8 V (s = 3: 0.22 V, s = 5: 0.89 V).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

__all__ = [
    "Affine",
    "StageGrid",
    "StageMaps",
    "cost_weights",
    "interpolation",
    "pose_nodes",
    "stage_maps",
    "stage_nodes",
]


def pose_nodes(horizon: int, stride: int) -> IntArray:
    """The kept nodes g_0 = 0 < … < g_M = N, every ``stride`` back from N (module docstring)."""
    if isinstance(stride, bool) or not isinstance(stride, int | np.integer) or stride < 1:
        raise ValueError(f"pose_node_stride must be an integer >= 1, got {stride!r}")
    back = np.arange(horizon, 0, -stride)
    return np.concatenate([[0], back[::-1]]).astype(np.int64)


def interpolation(at: FloatArray, nodes: FloatArray) -> FloatArray:
    """(len(at), len(nodes)): the values at the times ``at`` linearly interpolated between
    values at the (increasing) ``nodes``; constant beyond the last."""
    eye = np.eye(len(nodes))
    return np.column_stack([np.interp(at, nodes, eye[i]) for i in range(len(nodes))])


def cost_weights(nodes: IntArray) -> FloatArray:
    """(M+1,) w_j: the fine cost Σ_{k=1}^{N} e_kᵀ·W_p·e_k on the kept nodes, each fine node's
    weight shared between the two kept nodes around it as linear interpolation shares its
    value (the column sums of the interpolation; 0 at node 0, 1 elsewhere on the fine grid).

    Lumped, i.e. without the cross terms e_aᵀ·W_p·e_b of the interpolated errors: with them,
    P's off-diagonal blocks filled the KKT factor so much that a solve cost more than on the
    fine grid (callgrind, N = 25, stride 2: 55.2 M instructions for 10 solves of 20
    iterations against 54.2 M fine and 50.3 M lumped); lumped, the first voltage is as close
    to the fine grid's (median 0.10 V against 0.23 V with the right-endpoint weights
    g_j − g_{j−1}, over 12 random turning cases; the pose error moves it by 5.8 V).
    """
    fine = np.arange(1, int(nodes[-1]) + 1, dtype=float)
    b = interpolation(fine, nodes.astype(float))
    return b.sum(axis=0)


def stage_nodes(nodes: IntArray) -> tuple[IntArray, np.ndarray]:
    """The fine nodes of every stage, front-padded to the stride: (M, s+1) node indices (the
    padding clipped to the stage's first node) and which of them belong to the stage."""
    stride = int(np.max(np.diff(nodes)))
    index = nodes[1:, None] - stride + np.arange(stride + 1)[None, :]
    valid = index >= nodes[:-1, None]
    return np.maximum(index, nodes[:-1, None]), valid


class Affine:
    """A batch of 3×3 matrices [[B, c], [0, d]] with B = [[p, q], [−q, p]], held as complex
    numbers: z = p − i·q, c = c_0 + i·c_1 (B·w + c·θ is z·w + c·θ for w = w_0 + i·w_1) and d.

    Every matrix of the pose rows has this form (I ± h·A_e, their inverses, products and
    sums), so products are complex products, far cheaper in numpy than batched 3×3 matmuls.
    Products: (z₁, c₁, 1)·(z₂, c₂, d₂) = (z₁·z₂, z₁·c₂ + c₁·d₂, d₂).
    """

    def __init__(self, z: NDArray, c: NDArray, d: FloatArray | float) -> None:
        self.z, self.c, self.d = z, c, d

    def entries(self) -> FloatArray:
        """The seven entries of POSE_BLOCK_ROWS/COLS, shape (…, 7)."""
        z, c = self.z, self.c
        out = np.empty((*z.shape, 7))
        out[..., 0] = out[..., 4] = z.real
        out[..., 3] = z.imag
        out[..., 1] = -out[..., 3]
        out[..., 2], out[..., 5], out[..., 6] = c.real, c.imag, self.d
        return out

    def matrix(self) -> FloatArray:
        """The matrices, shape (…, 3, 3)."""
        out = np.zeros((*np.shape(self.z), 3, 3))
        out[..., 0, 0] = out[..., 1, 1] = self.z.real
        out[..., 0, 1], out[..., 1, 0] = -self.z.imag, self.z.imag
        out[..., 0, 2], out[..., 1, 2] = self.c.real, self.c.imag
        out[..., 2, 2] = self.d
        return out


class StageGrid:
    """The index maps of a grid of kept nodes (:func:`pose_nodes`), built once.

    Attributes
    ----------
    nodes : shape (M+1,)  the kept nodes
    stride : s, the longest stage  [intervals]
    steps : shape (M, s)  the fine interval of each stage's (front-padded) interval i; the
        padding points at interval N, the identity
    real : shape (M, s)  1.0 on the stage's own intervals, 0.0 on the padding
    last : shape (M,)  each stage's last interval
    """

    def __init__(self, nodes: IntArray) -> None:
        self.nodes = nodes
        self.horizon = int(nodes[-1])
        index, valid = stage_nodes(nodes)
        self.stride = index.shape[1] - 1
        self.steps = np.where(valid[:, :-1], index[:, :-1], self.horizon)
        self.real = valid[:, :-1].astype(float)
        self.last = index[:, -2]


class StageMaps:
    """The coefficients of the stage rows for one set of mean reference velocities.

    Attributes
    ----------
    now, next : shape (M,)  blocks on e_{g_j} and e_{g_{j+1}}
    gain : shape (M, s)  G_i of each (padded) interval (zero on the padding): the velocity
        nodes enter with −h·(G_{i−1} + G_i)·S, the reference's motion with −dt·G_i·ν̄_r
    inverse_next, right : shape (N+1,)  L_k⁻¹ and R_k of every fine interval (and the
        identity at N: the padding)
    """

    def __init__(self, now, nxt, gain, inverse_next, right) -> None:
        self.now, self.next, self.gain = now, nxt, gain
        self.inverse_next, self.right = inverse_next, right


def stage_maps(mean_reference: FloatArray, dt: float, grid: StageGrid) -> StageMaps:
    """The stage rows' coefficients (module docstring) for ``mean_reference`` (N, 3), ν̄_r,k
    per fine interval [m/s, m/s, rad/s], the control period ``dt`` [s] and the ``grid``."""
    h = 0.5 * dt
    n = mean_reference.shape[0]
    # R = I + h·A_e: B = [[1, a], [−a, 1]] (z = 1 − i·a), c = h·(−v_y, v_x) = i·h·(v_x + i·v_y);
    # L = 2·I − R = (1 + i·a, −c); L⁻¹ = (1/z_L, c/z_L). Index N: the identity (padding).
    zr, cr = np.ones(n + 1, dtype=complex), np.zeros(n + 1, dtype=complex)
    a = h * mean_reference[:, 2]
    zr[:n] = 1.0 - 1j * a
    cr[:n] = mean_reference[:, 0] + 1j * mean_reference[:, 1]
    cr[:n] *= 1j * h
    zi = 2.0 - zr  # z_L
    zl = zi[grid.last]
    np.divide(1.0, zi, out=zi)
    ci = cr * zi
    steps = grid.steps
    zr_s, cr_s, zi_s, ci_s = zr[steps], cr[steps], zi[steps], ci[steps]
    gz = np.ones(steps.shape, dtype=complex)
    gc = np.zeros(steps.shape, dtype=complex)
    for i in range(grid.stride - 2, -1, -1):
        # G_i = G_{i+1}·R_{i+1}·L_i⁻¹
        z1 = gz[:, i + 1] * zr_s[:, i + 1]
        c1 = gz[:, i + 1] * cr_s[:, i + 1] + gc[:, i + 1]
        gz[:, i], gc[:, i] = z1 * zi_s[:, i], z1 * ci_s[:, i] + c1
    now = Affine(-(gz[:, 0] * zr_s[:, 0]), -(gz[:, 0] * cr_s[:, 0] + gc[:, 0]), -1.0)
    nxt = Affine(zl, -cr[grid.last], 1.0)
    gain = Affine(gz * grid.real, gc * grid.real, grid.real)
    return StageMaps(now, nxt, gain, Affine(zi, ci, 1.0), Affine(zr, cr, 1.0))
