"""Start of a cold LMPC solve: the QP with its equality rows only, solved directly.

The first solve after ``reset`` has no shifted plan to start from. Keeping only the QP's
equality rows (initial state and dynamics) and fixing the slacks at zero leaves an equality-
constrained QP whose optimum is one sparse KKT solve::

    [ P_ff  A_eᵀ ] [ z_f ]   [ −q_f ]
    [ A_e    0   ] [ ν   ] = [  b_e ],

z_f the states and voltages, A_e the initial-state and dynamics rows, b_e their bounds
(l = u there). It is the QP's optimum whenever no inequality is active (OSQP then stops at its
first termination check) and otherwise a start with exact dynamics and the right unconstrained
trajectory, which OSQP only has to bend onto the active bounds. Everything is in OSQP's scaled
variables, so the dual ν is OSQP's y on those rows (OSQP's Lagrangian is ½zᵀPz + qᵀz + yᵀAz);
the inequality rows get y = 0, except the slack rows s ≥ 0, whose bound is active at s = 0 with
the dual that cancels the slack's L1 price (y = −q_s / a_ss, negative for an active lower bound).

The KKT matrix depends on A only through the dynamics values, so it is factorised (SuperLU) at
construction for the model at rest and again only when the linearisation at step 0 differs
(a start away from rest with the gyroscopic term); the per-start work is then one pair of
triangular solves. Costs: BENCHMARKS.md (``python benchmarks/bench_nmpc.py``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import NDArray

from mecanum_mpc.controllers.base import SolverStatus
from mecanum_mpc.controllers.lmpc.qp_layout import QPLayout
from mecanum_mpc.controllers.osqp_workspace import (
    STATUS_MAP,
    OSQPSettings,
    OSQPWorkspace,
    SolveOutcome,
)

FloatArray = NDArray[np.float64]

__all__ = ["EqualityStart", "StartPoint", "cold_solve", "same_values"]

# Refinement of a start whose A differs from the factorised one: steps, relative residual.
_REFINE_STEPS = 8
_REFINE_TOL = 1e-10
# Relative violation of an inequality row below which the start counts as feasible [-].
_FEASIBLE_TOL = 1e-9
# Relative difference of two sets of A's values that is rounding, not a different model [-].
_ROUNDING = 1e-12


def same_values(a: FloatArray, b: FloatArray | None) -> bool:
    """Whether A's values ``a`` equal ``b`` up to rounding (``_ROUNDING`` relative to the
    largest entry): the model at rest from the series and from the exact ZOH differ by ~1e-15."""
    if b is None or a.shape != b.shape:
        return False
    return float(np.max(np.abs(a - b))) <= _ROUNDING * max(float(np.max(np.abs(b))), 1.0)


@dataclass(frozen=True)
class StartPoint:
    """A primal-dual start in OSQP's scaled variables.

    Attributes
    ----------
    z : shape (n,)  primal
    y : shape (m,)  dual
    optimal : z satisfies every inequality row too (within ``_FEASIBLE_TOL``), so (z, y)
        satisfies the whole QP's optimality conditions: it is the QP's optimum
    """

    z: FloatArray
    y: FloatArray
    optimal: bool


class EqualityStart:
    """Primal-dual start (z, y) from the equality-constrained QP (see module docstring).

    Parameters
    ----------
    layout : the fixed QP layout (index maps, A's pattern and scaling)
    p_upper : shape (n, n)  the scaled cost Hessian as handed to OSQP (upper triangle, CSC)

    Attributes
    ----------
    factorization_count : KKT factorisations so far (one at construction, then one per start
        whose A differs from the last factorised one)
    """

    def __init__(self, layout: QPLayout, p_upper: sp.spmatrix) -> None:
        self.layout = layout
        lay = layout
        p = sp.csc_matrix(p_upper)
        p_full = (p + sp.triu(p, k=1).T).tocsc()
        # Free columns: states and voltages (and pose errors); slacks are fixed at zero.
        self._free = lay.free_columns
        self._eq = lay.equality_rows
        self._p_ff = p_full[self._free][:, self._free].tocsc()
        self._nf = self._free.size
        self._a_key: FloatArray | None = None
        self._lu: spla.SuperLU | None = None
        self.factorization_count = 0
        self._a_work = self._a_matrix(lay.a_data())
        if lay.s_cols is not None:
            # Coefficient of s_k in its row s_k >= 0 (scaled), constant.
            a = self._a_matrix(lay.a_data())
            self._slack_coef = np.asarray(a[lay.rows_slack, lay.s_cols]).ravel()
        else:
            self._slack_coef = None

    def _a_matrix(self, a_data: FloatArray) -> sp.csc_matrix:
        lay = self.layout
        return sp.csc_matrix((a_data, lay.a_indices, lay.a_indptr), shape=(lay.m, lay.n))

    def factorize(self, a_data: FloatArray) -> bool:
        """Factorise the KKT matrix for A's scaled CSC values ``a_data`` unless already done;
        False when it is singular (no curvature on some direction of the voltages)."""
        if same_values(a_data, self._a_key):
            return self._lu is not None
        a_eq = self._a_matrix(a_data)[self._eq][:, self._free]
        kkt = sp.bmat([[self._p_ff, a_eq.T], [a_eq, None]], format="csc")
        self._a_key = a_data.copy()
        self.factorization_count += 1
        try:
            self._lu = spla.splu(kkt)
        except RuntimeError:  # exactly singular
            self._lu = None
        return self._lu is not None

    def start(
        self, a_data: FloatArray, q: FloatArray, lo: FloatArray, hi: FloatArray
    ) -> StartPoint | None:
        """The scaled primal z (n,) and dual y (m,) of the equality-constrained QP for this
        step's data (OSQP's scaled A values, q, l and u); None if the KKT matrix is singular or
        the solution is not finite (the caller then uses its plain start).

        When A differs from the factorised one (a linearisation away from rest), the stored
        factors precondition an iterative refinement on the KKT system of this A instead of a
        new factorisation (~1 ms at N = 25): the difference is the gyroscopic part of the
        dynamics, small against the identity of x_{k+1}, so a few refinement steps (~40 µs
        each) reach the solution to ``_REFINE_TOL``; if they do not, it is refactorised.
        """
        if self._lu is None and not self.factorize(a_data):
            return None
        rhs = np.concatenate([-q[self._free], lo[self._eq]])
        sol = self._lu.solve(rhs)
        if not same_values(a_data, self._a_key):
            sol = self._refine(a_data, rhs, sol)
            if sol is None:
                if not self.factorize(a_data):
                    return None
                sol = self._lu.solve(rhs)
        if not np.all(np.isfinite(sol)):
            return None
        z, y = self._unpack(sol, q)
        self._a_work.data[:] = a_data
        az = self._a_work @ z
        tol = _FEASIBLE_TOL * max(float(np.max(np.abs(az))), 1.0)
        optimal = bool(np.all(az >= lo - tol) and np.all(az <= hi + tol))
        return StartPoint(z, y, optimal)

    def _refine(self, a_data: FloatArray, rhs: FloatArray, sol: FloatArray) -> FloatArray | None:
        """Iterative refinement of ``sol`` on the KKT system of ``a_data`` with the stored
        factors; None when it has not converged within ``_REFINE_STEPS``."""
        a = self._a_work
        a.data[:] = a_data  # the fixed pattern: no new matrix on the per-start path
        nf = self._nf
        z, y = np.zeros(self.layout.n), np.zeros(self.layout.m)
        res = np.empty_like(rhs)
        scale = max(float(np.max(np.abs(rhs))), 1.0)
        for _ in range(_REFINE_STEPS):
            z[self._free], y[self._eq] = sol[:nf], sol[nf:]
            res[:nf] = rhs[:nf] - self._p_ff @ sol[:nf] - (a.T @ y)[self._free]
            res[nf:] = rhs[nf:] - (a @ z)[self._eq]
            if not np.all(np.isfinite(res)):
                return None
            if np.max(np.abs(res)) <= _REFINE_TOL * scale:
                return sol
            sol = sol + self._lu.solve(res)
        return None

    def _unpack(self, sol: FloatArray, q: FloatArray) -> tuple[FloatArray, FloatArray]:
        lay = self.layout
        z = np.zeros(lay.n)
        z[self._free] = sol[: self._nf]
        y = np.zeros(lay.m)
        y[self._eq] = sol[self._nf :]
        if self._slack_coef is not None:
            y[lay.rows_slack] = -q[lay.s_cols] / self._slack_coef
        return z, y


def cold_solve(
    solver: OSQPWorkspace,
    cfg: OSQPSettings,
    start: StartPoint | None,
    time_limit: Callable[[], float],
) -> SolveOutcome:
    """The LMPC's solve without a shifted plan, on to the accuracy of ``cold_start_eps``.

    From a cold start the default tolerance stops far from the optimum (the first voltages were
    measured a volt and more off); the shifted warm starts of the later steps start near it. A
    cold solve from the equality-constrained QP's optimum (``start``, this module) needs
    nothing more when that start satisfies every inequality (it is the QP's optimum; OSQP
    stops at its first termination check); otherwise it runs to the default tolerance with
    OSQP's polishing (the KKT system of the active set, solved directly: exact when the active
    set is right). Without that start, or when polishing fails, the solve goes on (OSQP
    continues from its last iterate) to ``cold_start_eps`` within ``time_limit()`` [s] (what
    the step budget has left then); when that stops the phase, the first one's solution is
    used. The settings are restored to ``cfg`` afterwards.
    """
    if start is not None and start.optimal:
        return solver.solve()
    solver.update_settings(
        max_iter=max(cfg.cold_start_max_iter, cfg.max_iter), polishing=start is not None
    )
    try:
        first = solver.solve()
        if first.polished or STATUS_MAP.get(first.status) is not SolverStatus.SOLVED:
            return first
        solver.update_settings(
            eps_abs=min(cfg.cold_start_eps, cfg.eps_abs),
            eps_rel=min(cfg.cold_start_eps, cfg.eps_rel),
            polishing=False,
        )
        solver.set_time_limit(time_limit())
        tight = solver.solve()
    finally:
        solver.update_settings(
            eps_abs=cfg.eps_abs, eps_rel=cfg.eps_rel, max_iter=cfg.max_iter, polishing=cfg.polishing
        )
    if STATUS_MAP.get(tight.status) is SolverStatus.SOLVED and math.isfinite(tight.x.sum()):
        return SolveOutcome(
            tight.status,
            first.iterations + tight.iterations,
            first.solve_time_s + tight.solve_time_s,
            tight.x,
            tight.y,
        )
    return first
