"""The LMPC's condensed QP handed to DAQP as its least-distance problem, formed here.

DAQP solves a strictly convex QP through its least-distance problem (LDP; Arnström,
Bemporad and Axehill, 2022): with H = RᵀR (R upper triangular) and u = R·w + v, v = R⁻ᵀ·f,

    min ½·wᵀHw + fᵀw  s.t.  b_l <= A·w <= b_u
    ⇔  min ½·‖u‖²  s.t.  b_l + M·v <= M·u <= b_u + M·v,

M = A·R⁻¹, w = R⁻¹·(u − v), and the same multipliers. Given H and f, DAQP forms v and d = b +
M·v itself at every update of f or of the bounds: scalar loops over M (400 × 100 at N = 25),
25–40 µs of the LMPC's step, the largest part of its DAQP update (issue 15). Given the LDP
instead (H = I, which DAQP recognises as diagonal, and no f), an update of the bounds is a
copy (≈ 4 µs), and this module forms v and M·v with BLAS: at a re-linearisation R (Cholesky),
R⁻¹ and M = [R⁻¹; G·R⁻¹] (the simple bounds of w become rows R⁻¹ of u, so DAQP gets no
simple bounds; its rows and multipliers keep the condensed QP's order, simple rows first), and
per step v = R⁻ᵀ·f and M·v (two products). The feedback phase of a prepared step
(``LinearMPC.prepare_next``) moves the bounds and v affinely in x̃_0 (one product with nx
columns each). The solution is the condensed QP's to DAQP's tolerance, as before; the
voltages differ from DAQP's own LDP by rounding (~1e-12 V, BENCHMARKS.md).

A Hessian whose Cholesky factorisation fails (not numerically positive definite; the
condensed H of the LMPC is, its input weights are > 0) leaves the workspace without a model
until the next re-linearisation: its solves report a numerical error (DAQP's non-convex flag)
and the solve chain falls back.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from mecanum_mpc.controllers.daqp_ldp_base import LDPWorkspace
from mecanum_mpc.controllers.lmpc.deferred_plan import DeferredOutcome

FloatArray = NDArray[np.float64]

__all__ = ["DAQPLDPWorkspace"]


class DAQPLDPWorkspace(LDPWorkspace):
    """:class:`~mecanum_mpc.controllers.daqp_ldp_base.LDPWorkspace` on the LDP of the condensed
    QP (module docstring); the calls of :class:`DAQPWorkspace`.

    Parameters
    ----------
    condensed : the condensing of the controller's layout (``relinearize`` is called here)
    q, lo, hi : the sparse QP's scaled vectors at construction
    a_data : the sparse QP's scaled values of A at construction (``layout.a_data()``)
    settings : the DAQP settings

    Raises
    ------
    ValueError : the condensed H is not positive definite, or DAQP's setup fails
    """

    def _allocate(self, n_w: int, m: int) -> None:
        """v = R⁻ᵀ·f (n_w,) and M·v (m,)."""
        self._v = np.zeros(n_w)
        self._mv = np.zeros(m)

    # At a re-linearisation -------------------------------------------------------------------
    def _factorise(self) -> bool:
        """R⁻¹ and M = [R⁻¹; G·R⁻¹] of the condensed H and G; False when H = RᵀR fails."""
        cqp = self.condensed
        try:
            lower = np.linalg.cholesky(cqp.H)
        except np.linalg.LinAlgError:
            return False
        n_w = cqp.n_w
        rinv = scipy.linalg.solve_triangular(lower.T, np.eye(n_w), lower=False)
        self._rinv, self._rinv_t = rinv, rinv.T  # the transpose a view: BLAS takes it as is
        M = self._M
        M[:n_w] = rinv
        np.matmul(cqp.G, rinv, out=M[n_w:])
        return True

    def _ldp_vectors(self, f: FloatArray, upper: FloatArray, lower: FloatArray) -> None:
        """v = R⁻ᵀ·f and the LDP's bounds b + M·v."""
        np.matmul(self._rinv_t, f, out=self._v)
        np.matmul(self._M, self._v, out=self._mv)
        np.add(upper, self._mv, out=self._bu)
        np.add(lower, self._mv, out=self._bl)

    # The feedback phase of a prepared step ----------------------------------------------------
    def keep_vectors(self) -> None:
        """Keep the last :meth:`update`'s LDP vectors (the QP ``LinearMPC.prepare_next``
        prepared) and their sensitivities to x̃_0 as the base of :meth:`update_initial_state`:
        δv = R⁻ᵀ·[(Q̃T)ᵀ·Φ; 0]·δ, δb = M·δv − [0; Ã_ix·Φ]·δ."""
        cqp = self.condensed
        if not self._factored:
            self._base = None
            return
        kv = self._rinv_t[:, : cqp.n_u] @ cqp._f_x0  # (n_w, nx)
        kb = self._M @ kv
        kb[cqp.n_w :] -= cqp._g_x0
        x0 = self._lo[: cqp.nx].copy()
        # v's and the bounds' sensitivities stacked: one product per shift, into a buffer.
        k = np.vstack([kv, kb])
        self._shift = np.empty(k.shape[0])
        self._base = (self._v.copy(), self._bu.copy(), self._bl.copy(), x0, k)

    def update_initial_state(self, q: FloatArray, l: FloatArray, u: FloatArray) -> None:  # noqa: E741
        """The kept vectors (:meth:`keep_vectors`) with only the initial state's rows of l
        (= u) new, q and every other row as kept: v and the LDP's bounds moved affinely by
        δ = x̃_0 − x̄_0 (equal to :meth:`update` of the same data to rounding)."""
        del q, u  # q is the kept one; the initial rows' l = u
        if self._base is None:
            raise RuntimeError("keep_vectors must be called before update_initial_state")
        v0, bu0, bl0, x0, k = self._base
        shift = self._shift
        np.matmul(k, l[: self.condensed.nx] - x0, out=shift)
        n_w = v0.size
        np.add(v0, shift[:n_w], out=self._v)
        np.add(bu0, shift[n_w:], out=self._bu)
        np.add(bl0, shift[n_w:], out=self._bl)
        self._lo = l

    # Solve -------------------------------------------------------------------------------------
    def _sparse_shape(self) -> tuple[int, int]:
        """The layout's (variables, rows)."""
        layout = self.condensed.layout
        return layout.n, layout.m

    def _outcome(
        self, u: FloatArray, flag: int, iterations: int, solve_time: float, lam: FloatArray
    ) -> DeferredOutcome:
        """w = R⁻¹·(u − v); z̃ and y computed when read (lmpc.deferred_plan): the feedback
        step needs w alone."""
        u -= self._v
        w = self._rinv @ u
        return self.condensed.outcome(flag, iterations, solve_time, w, self._lo, lam)
