"""What the DAQP workspaces on a least-distance problem formed here have in common.

DAQP solves a strictly convex QP through its least-distance problem (LDP; Arnström, Bemporad
and Axehill, 2022): with H = RᵀR (R upper triangular), u = R·w + v and v = R⁻ᵀ·f,

    min ½·wᵀHw + fᵀw  s.t.  b_l <= [I; G]·w <= b_u
    ⇔  min ½·‖u‖²  s.t.  b_l + M·v <= M·u <= b_u + M·v,   M = [R⁻¹; G·R⁻¹],

w = R⁻¹·(u − v), with the same multipliers (row for row). :class:`LDPWorkspace` hands DAQP
the LDP as a QP with H = I (which DAQP recognises as diagonal), no f and A = M, every row
general (the simple bounds of w are the rows R⁻¹ of u, in the condensed QP's order, so the
multipliers and the working set keep their indices): the setup, the per-step update (the
condensing's vectors, M after a re-linearisation), the solve with M and the bounds, and the
solve without a factorisation are here. Each subclass forms its own R⁻¹ and M
(:meth:`LDPWorkspace._factorise`), the LDP's vectors (:meth:`LDPWorkspace._ldp_vectors`), its
shift of the initial state and the recovery of w and the plan (:meth:`LDPWorkspace._outcome`):
:class:`~mecanum_mpc.controllers.lmpc.daqp_ldp.DAQPLDPWorkspace` (the LMPC, dense Cholesky) and
:class:`~mecanum_mpc.controllers.nmpc.rti_ldp.RTILDPWorkspace` (the RTI, structured blocks).

A Hessian whose factorisation fails leaves the workspace without a model until the next
re-linearisation: its solves report DAQP's non-convex flag (NUMERICAL_ERROR) and the solve
chain falls back.
"""

from __future__ import annotations

import abc
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from mecanum_mpc.controllers.daqp_workspace import DAQPWorkspace
from mecanum_mpc.controllers.osqp_workspace import SolveOutcome

if TYPE_CHECKING:  # the LMPC's plan, deferred (its workspace subclasses this one)
    from mecanum_mpc.controllers.lmpc.deferred_plan import DeferredOutcome

FloatArray = NDArray[np.float64]

__all__ = ["LDPWorkspace"]

_NONCONVEX = -5  # DAQP's EXIT_NONCONVEX: mapped to NUMERICAL_ERROR by the chain


class LDPWorkspace(DAQPWorkspace, abc.ABC):
    """:class:`DAQPWorkspace` on an LDP formed here (module docstring); the same calls.

    Subclasses implement :meth:`_allocate`, :meth:`_factorise`, :meth:`_ldp_vectors`,
    :meth:`_sparse_shape` and :meth:`_outcome` (and their shift of the initial state).

    Raises
    ------
    ValueError : the condensed H is not positive definite, or DAQP's setup fails
    """

    def _setup(self, f: FloatArray, upper: FloatArray, lower: FloatArray) -> None:
        """The LDP's buffers, its first factorisation and vectors, and DAQP's setup on it."""
        cqp = self.condensed
        n_w, m = cqp.n_w, cqp.n_w + cqp.n_general
        self._M = np.zeros((m, n_w))
        self._bu, self._bl = np.zeros(m), np.zeros(m)
        self._base: tuple[FloatArray, ...] | None = None  # what the x0 shift starts from
        self._allocate(n_w, m)
        if not self._factor():
            raise ValueError("the condensed QP's Hessian is not positive definite")
        self._ldp_vectors(f, upper, lower)
        flag, _ = self._model.setup(np.eye(n_w), None, self._M, self._bu, self._bl)
        if flag < 0:
            raise ValueError(f"DAQP's setup of the condensed LDP failed (exit flag {flag})")

    @abc.abstractmethod
    def _allocate(self, n_w: int, m: int) -> None:
        """The subclass's own buffers (n_w variables, m rows), before the first factorisation."""

    # At a re-linearisation -------------------------------------------------------------------
    def _factor(self) -> bool:
        """R⁻¹ and M of the condensed H and G (:meth:`_factorise`); False (no model until the
        next re-linearisation) when H is not numerically positive definite."""
        self._factored = self._factorise()
        if self._factored:
            self._base = None  # a base of the old model does not shift to the new one
        return self._factored

    @abc.abstractmethod
    def _factorise(self) -> bool:
        """The subclass's R⁻¹ and M; False when a factorisation of H fails."""

    def update(self, q: FloatArray, l: FloatArray, u: FloatArray, ax: FloatArray | None) -> None:  # noqa: E741
        """The sparse QP's new vectors (and values of A, a re-linearisation: condensed and
        factorised here); DAQP gets them at :meth:`solve`."""
        cqp = self.condensed
        if ax is not None:
            cqp.relinearize(ax)
            self._matrices = self._factor()
        self._lo = l
        if self._factored:
            self._ldp_vectors(*cqp.vectors(q, l, u))

    @abc.abstractmethod
    def _ldp_vectors(self, f: FloatArray, upper: FloatArray, lower: FloatArray) -> None:
        """The LDP's bounds b + M·v (and the subclass's v) from the condensed f and bounds."""

    # Solve -------------------------------------------------------------------------------------
    def solve(self) -> SolveOutcome | DeferredOutcome:
        """Hand DAQP the LDP's bounds of the last update or shift (M after a
        re-linearisation, and the warm start) and solve; the plan from u (:meth:`_outcome`).
        An initial working set DAQP cannot factor (exit −6) is dropped and the solve repeated
        cold."""
        if not self._factored:  # no factorisation of this H: no QP to solve
            n, m = self._sparse_shape()
            return SolveOutcome(_NONCONVEX, 0, 0.0, np.full(n, np.nan), np.zeros(m))
        data: dict[str, NDArray] = {"bupper": self._bu, "blower": self._bl}
        if self._matrices:
            data["A"] = self._M
        u, flag, iterations, solve_time, lam = self._solve_daqp(data)
        return self._outcome(u, flag, iterations, solve_time, lam)

    @abc.abstractmethod
    def _sparse_shape(self) -> tuple[int, int]:
        """The sparse QP's (variables, rows): the sizes of a solve's z̃ and y."""

    @abc.abstractmethod
    def _outcome(
        self, u: FloatArray, flag: int, iterations: int, solve_time: float, lam: FloatArray
    ) -> SolveOutcome | DeferredOutcome:
        """The solve's outcome from DAQP's u, exit flag, iterations, solve time [s] and λ:
        w = R⁻¹·(u − v), the plan z̃ and the sparse QP's duals."""
