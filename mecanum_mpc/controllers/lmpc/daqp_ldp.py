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

import daqp
import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from mecanum_mpc.controllers.daqp_workspace import DAQPSettings, DAQPWorkspace
from mecanum_mpc.controllers.lmpc.condensed import CondensedQP
from mecanum_mpc.controllers.lmpc.deferred_plan import DeferredOutcome
from mecanum_mpc.controllers.osqp_workspace import SolveOutcome

FloatArray = NDArray[np.float64]

__all__ = ["DAQPLDPWorkspace"]

_NONCONVEX = -5  # DAQP's EXIT_NONCONVEX: mapped to NUMERICAL_ERROR by the chain


class DAQPLDPWorkspace(DAQPWorkspace):
    """:class:`DAQPWorkspace` on the LDP of the condensed QP (module docstring); the same calls.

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

    def __init__(
        self,
        condensed: CondensedQP,
        q: FloatArray,
        lo: FloatArray,
        hi: FloatArray,
        a_data: FloatArray,
        settings: DAQPSettings,
    ) -> None:
        self.condensed = condensed
        self.settings = settings
        n_w, m = condensed.n_w, condensed.n_w + condensed.n_general
        self._M = np.zeros((m, n_w))
        self._v = np.zeros(n_w)
        self._mv = np.zeros(m)
        self._bu = np.zeros(m)
        self._bl = np.zeros(m)
        self._base: tuple[FloatArray, ...] | None = None
        condensed.relinearize(a_data)
        if not self._factor():
            raise ValueError("the condensed QP's Hessian is not positive definite")
        self._ldp_vectors(*condensed.vectors(q, lo, hi))
        self._model = daqp.Model()
        flag, _ = self._model.setup(np.eye(n_w), None, self._M, self._bu, self._bl)
        if flag < 0:
            raise ValueError(f"DAQP's setup of the condensed LDP failed (exit flag {flag})")
        self._configure(lo)

    # At a re-linearisation -------------------------------------------------------------------
    def _factor(self) -> bool:
        """R⁻¹ and M = [R⁻¹; G·R⁻¹] of the condensed H and G; False when H = RᵀR fails."""
        cqp = self.condensed
        try:
            lower = np.linalg.cholesky(cqp.H)
        except np.linalg.LinAlgError:
            self._rinv = None
            return False
        n_w = cqp.n_w
        rinv = scipy.linalg.solve_triangular(lower.T, np.eye(n_w), lower=False)
        self._rinv, self._rinv_t = rinv, rinv.T  # the transpose a view: BLAS takes it as is
        M = self._M
        M[:n_w] = rinv
        np.matmul(cqp.G, rinv, out=M[n_w:])
        self._base = None
        return True

    def update(self, q: FloatArray, l: FloatArray, u: FloatArray, ax: FloatArray | None) -> None:  # noqa: E741
        """The sparse QP's new vectors (and values of A, a re-linearisation: condensed and
        factorised here); DAQP gets them at :meth:`solve`."""
        cqp = self.condensed
        if ax is not None:
            cqp.relinearize(ax)
            self._matrices = self._factor()
        self._lo = l
        if self._rinv is not None:
            self._ldp_vectors(*cqp.vectors(q, l, u))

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
        if self._rinv is None:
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
    def solve(self) -> SolveOutcome | DeferredOutcome:
        """Hand DAQP the LDP's bounds of the last update (M after a re-linearisation, and the
        warm start) and solve; w = R⁻¹·(u − v). An initial working set DAQP cannot factor
        (exit −6) is dropped and the solve repeated cold."""
        cqp = self.condensed
        if self._rinv is None:  # no factorisation of this H: no QP to solve
            nan = np.full(cqp.layout.n, np.nan)
            return SolveOutcome(_NONCONVEX, 0, 0.0, nan, np.zeros(cqp.layout.m))
        data: dict[str, NDArray] = {"bupper": self._bu, "blower": self._bl}
        if self._matrices:
            data["A"] = self._M
        x, flag, iterations, solve_time, lam = self._solve_daqp(data)
        x -= self._v
        w = self._rinv @ x
        # z̃ and y computed when read (lmpc.deferred_plan): the feedback step needs w alone.
        return cqp.outcome(flag, iterations, solve_time, w, self._lo, lam)
