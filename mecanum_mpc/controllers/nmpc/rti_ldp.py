"""The RTI's condensed QP handed to DAQP as its least-distance problem, formed with its structure.

DAQP solves a strictly convex QP through its least-distance problem (LDP; Arnström, Bemporad
and Axehill, 2022): with H = RᵀR (R upper triangular), u = R·w + v and v = R⁻ᵀ·f,

    min ½·wᵀHw + fᵀw  s.t.  b_l <= [I; G]·w <= b_u
    ⇔  min ½·‖u‖²  s.t.  b_l + M·v <= M·u <= b_u + M·v,   M = [R⁻¹; G·R⁻¹],

w = R⁻¹·(u − v), with the same multipliers (row for row). DAQP forms R, R⁻¹ and M densely when
given H and G (O(m·n²): 3.4 M multiply-adds for the paper robot's 150 variables and 300
general rows at N = 25, 12 M for mecanum4's 200 and 600: most of a preparation). The RTI's
condensed QP has structure DAQP does not look for (:mod:`~.rti_condensing`): the slacks enter
neither the dynamics nor any cross cost, so H couples only the voltages ("dense" variables D,
those with a column of T or an off-diagonal cost entry) and is diagonal on the rest (S). Then R
is block diagonal: R_D, the Cholesky factor of H_DD (75 × 75 on the paper robot), and
sqrt(h_S), so

    M = [R⁻¹; G_D·R_D⁻¹ | G_S·diag(r_S)],   r_S = 1/sqrt(h_S),

with the LDP's variables u ordered (D, S) (a permutation of DAQP's columns: u is the LDP's
own variable), and, with x = H⁻¹·f (x_D = R_D⁻¹R_D⁻ᵀ·f_D, x_S = f_S/h_S), M·v = [x; G·x], so

    d = b + [x; G·x]   and   w = R⁻¹·u − x.

The LDP goes to DAQP as a QP with H = I (which DAQP recognises as diagonal: R⁻¹ = I), no f and
A = M, every row general (the simple bounds of w are the rows R⁻¹ of u; their order is the
condensed QP's, simple rows first, so the multipliers and the working set keep their indices);
DAQP normalises M's rows itself, as it does its own. The feedback phase of a prepared QP
(:meth:`RTILDPWorkspace.shift_x0`) moves x and the bounds affinely in δx0: X = H⁻¹·∂f/∂x0,
δd = [X; G·X − ∂(G's bounds)/∂x0]·δx0 (two products with nx columns, done at the
preparation), so DAQP's update of a feedback is a copy of the bounds.

The solution is the condensed QP's to DAQP's tolerance, and the LDP equals DAQP's own dense one
to rounding (tests/test_rti_ldp.py); the voltages differ from the dense form's by rounding
(BENCHMARKS.md). A Hessian block whose Cholesky factorisation fails (not numerically positive
definite: the RTI's is, its voltage and slack weights are > 0) leaves the workspace without a
model until the next re-linearisation: its solves report DAQP's non-convex flag
(NUMERICAL_ERROR) and the solve chain falls back; DAQP's own form would regularise H instead.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg.lapack as lapack
from numpy.typing import NDArray

from mecanum_mpc.controllers.daqp_ldp_base import LDPWorkspace
from mecanum_mpc.controllers.nmpc.rti_condensing import RTICondensing
from mecanum_mpc.controllers.osqp_workspace import SolveOutcome

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

__all__ = ["RTILDPWorkspace", "ldp_split"]


def ldp_split(condensing: RTICondensing) -> tuple[IntArray, IntArray]:
    """(D, S): the condensed variables H couples (a column of T, an off-diagonal entry of
    P_vv, an entry of P_vx) and the rest, on which H is diagonal (its P_vv diagonal); both
    ascending, together every condensed variable."""
    p_vv = np.array(condensing._p_vv, dtype=float)
    coupled = np.zeros(condensing.n_w, dtype=bool)
    coupled[condensing._v_dyn] = True
    off = p_vv - np.diag(np.diag(p_vv))
    coupled |= np.any(off != 0.0, axis=0) | np.any(off != 0.0, axis=1)
    coupled |= np.any(np.asarray(condensing._p_vx) != 0.0, axis=1)
    return np.flatnonzero(coupled), np.flatnonzero(~coupled)


class RTILDPWorkspace(LDPWorkspace):
    """:class:`~mecanum_mpc.controllers.daqp_ldp_base.LDPWorkspace` on the structured LDP of
    the RTI's condensed QP (module docstring); the calls of :class:`DAQPWorkspace`, plus
    :meth:`shift_x0` for the feedback phase.

    Parameters
    ----------
    condensing : the RTI's condensing (``relinearize`` is called here)
    q, lo, hi : the sparse QP's scaled vectors at construction, shapes (n,), (m,), (m,)
    a_data : the sparse QP's values of A at construction (CCS order)
    settings : the DAQP settings

    Raises
    ------
    ValueError : the condensed H is not positive definite, or DAQP's setup fails
    """

    def _allocate(self, n_w: int, m: int) -> None:
        """The split (D, S) of the variables, x = H⁻¹·f (n_w,) and the feedback's maps."""
        self._dense, self._diag = ldp_split(self.condensed)
        self._x = np.zeros(n_w)  # H⁻¹·f, in the condensed variables' order
        self._shift: tuple[FloatArray, FloatArray] | None = None

    # At a re-linearisation -------------------------------------------------------------------
    def _factorise(self) -> bool:
        """R_D⁻¹, r_S and M of the condensed H and G (and the feedback's maps); False when a
        block of H is not positive definite."""
        cqp, dense, diag = self.condensed, self._dense, self._diag
        lower, info = lapack.dpotrf(cqp.H[np.ix_(dense, dense)], lower=1, clean=1)
        h_s = cqp.H[diag, diag]
        if info != 0 or not np.all(h_s > 0.0):
            return False
        linv, info = lapack.dtrtri(lower, lower=1)
        if info != 0:
            return False
        rd_inv = linv.T  # R_D⁻¹ (upper triangular): R_D = Lᵀ
        r_s = 1.0 / np.sqrt(h_s)
        self._rd_inv, self._r_s, self._h_s = rd_inv, r_s, h_s
        n_w, nd = cqp.n_w, dense.size
        M = self._M
        M[:n_w] = 0.0
        M[dense, :nd] = rd_inv
        M[diag, nd + np.arange(diag.size)] = r_s
        np.matmul(cqp.G[:, dense], rd_inv, out=M[n_w:, :nd])
        np.multiply(cqp.G[:, diag], r_s, out=M[n_w:, nd:])
        if cqp.can_shift_x0:
            self._x0_maps()
        return True

    def _solve_h(self, rhs: FloatArray) -> FloatArray:
        """H⁻¹·rhs (rows in the condensed variables' order; a vector or nx columns)."""
        out = np.empty_like(rhs)
        rd_inv = self._rd_inv
        out[self._dense] = rd_inv @ (rd_inv.T @ rhs[self._dense])
        h_s = self._h_s if rhs.ndim == 1 else self._h_s[:, None]
        out[self._diag] = rhs[self._diag] / h_s
        return out

    def _x0_maps(self) -> None:
        """X = H⁻¹·∂f/∂x0 and the bounds' map K = [X; G·X − ∂(G's bounds)/∂x0] (m, nx)."""
        cqp = self.condensed
        x_map = self._solve_h(cqp._f_x0)
        k = np.empty((cqp.n_w + cqp.n_general, x_map.shape[1]))
        k[: cqp.n_w] = x_map
        np.matmul(cqp.G, x_map, out=k[cqp.n_w :])
        k[cqp.n_w :] -= cqp._g_x0
        self._shift = (x_map, k)

    def _ldp_vectors(self, f: FloatArray, upper: FloatArray, lower: FloatArray) -> None:
        """x = H⁻¹·f and the LDP's bounds b + [x; G·x], kept as the base of :meth:`shift_x0`."""
        n_w = self.condensed.n_w
        x = self._solve_h(f)
        shift = np.empty(upper.size)
        shift[:n_w] = x
        np.matmul(self.condensed.G, x, out=shift[n_w:])
        np.add(upper, shift, out=self._bu)
        np.add(lower, shift, out=self._bl)
        self._x[:] = x
        self._base = (x, self._bu.copy(), self._bl.copy())

    # The feedback phase of a prepared QP --------------------------------------------------------
    def shift_x0(self, dx0: FloatArray) -> None:
        """The last update's LDP with x0 moved by ``dx0`` (nx,) in the parameters: x and the
        bounds affinely (and the condensing's c, for the plan); equal to an update of the
        same data to rounding (``RTICondensing.shift_x0``)."""
        cqp = self.condensed
        cqp.shift_x0(dx0)
        if not self._factored:
            return
        if self._base is None or self._shift is None:
            raise RuntimeError("shift_x0 needs an update of this factorisation first")
        x0, bu0, bl0 = self._base
        x_map, k = self._shift
        db = k @ dx0
        np.add(bu0, db, out=self._bu)
        np.add(bl0, db, out=self._bl)
        np.add(x0, x_map @ dx0, out=self._x)

    # Solve -------------------------------------------------------------------------------------
    def _sparse_shape(self) -> tuple[int, int]:
        """The condensing's sparse QP's (variables, rows)."""
        return self.condensed.n, self.condensed.m

    def _outcome(
        self, u: FloatArray, flag: int, iterations: int, solve_time: float, lam: FloatArray
    ) -> SolveOutcome:
        """w = R⁻¹·u − x (R block diagonal), its plan z̃ and the sparse QP's duals."""
        cqp, nd = self.condensed, self._dense.size
        w = np.empty(cqp.n_w)
        w[self._dense] = self._rd_inv @ u[:nd]
        w[self._diag] = self._r_s * u[nd:]
        w -= self._x
        return SolveOutcome(flag, iterations, solve_time, cqp.primal(w), cqp.inequality_duals(lam))
