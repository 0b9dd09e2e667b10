"""The real-time iteration on the condensed QP, solved by DAQP (``RTISettings.qp_solver``).

The same Gauss–Newton RTI as :class:`~mecanum_mpc.controllers.nmpc.rti.RealTimeIteration`
(the same QP-data function, linearisation point, model checks, statuses and fallbacks, the
same ``iterate``/``prepare`` API for the solve chain and ``advance.prepare_next``), but its QP
is condensed (:mod:`~mecanum_mpc.controllers.nmpc.rti_condensing`: the node states'
increments eliminated by the LTV forward recursion; 150 variables, 300 general rows and 150
simple bounds for the paper's robot at N = 25) and solved by DAQP's exact dual active-set
method as its least-distance problem, formed with the QP's structure outside DAQP
(:class:`~mecanum_mpc.controllers.nmpc.rti_ldp.RTILDPWorkspace`: H's voltage block factorised
densely, the slacks' diagonal apart; the calls of
:class:`~mecanum_mpc.controllers.daqp_workspace.DAQPWorkspace`, DAQP's exit flags mapped by
``DAQP_STATUS``; a solve ends at the QP's optimum to DAQP's primal tolerance, so the voltages
differ from the OSQP RTI's by OSQP's inaccuracy).

Feedback/preparation split. :meth:`CondensedRealTimeIteration.prepare` does all the matrix
work at the predicted x0: the QP data, the condensing (T, H, G), the LDP's factorisation of
the new H and G and a solve, whose final working set DAQP keeps. The next
:meth:`~CondensedRealTimeIteration.iterate` with the prepared w̄ and parameters (all but x0)
only moves the LDP's bounds (and the condensing's c) affinely by δx0 = x0 − x̂0
(:meth:`RTILDPWorkspace.shift_x0`: products with nx columns) and solves from that working
set: no factorisation of H in the feedback phase. The result is the QP that ``iterate``
would build from scratch at the measured x0, to rounding.

Warm start without the split: DAQP's ``warm_start_mode`` (default KEPT: the working set the
last solve ended with; SHIFTED: the active set of the chain's shifted duals; COLD).
"""

from __future__ import annotations

import time

import numpy as np

from mecanum_mpc.casadi_lock import builds_casadi
from mecanum_mpc.controllers.base import SolverStatus
from mecanum_mpc.controllers.daqp_workspace import DAQP_STATUS, DAQPSettings
from mecanum_mpc.controllers.nmpc.rti import (
    PREPARE_ITERATION_FACTOR,
    RealTimeIteration,
    RTIResult,
    _Advance,
)
from mecanum_mpc.controllers.nmpc.rti_condensing import INFINITY, RTICondensing
from mecanum_mpc.controllers.nmpc.rti_ldp import RTILDPWorkspace
from mecanum_mpc.controllers.nmpc.transcription import TrackingOCP

__all__ = ["CondensedRealTimeIteration"]


class CondensedRealTimeIteration(RealTimeIteration):
    """Gauss–Newton RTI on a :class:`TrackingOCP`, its QP condensed and solved by DAQP.

    Parameters
    ----------
    ocp : the transcribed problem (a shooting discretisation: the condensing eliminates node
        states only; direct collocation raises ``ValueError``)
    settings : DAQP's settings (:class:`DAQPSettings`; ``iter_limit`` is the per-QP cap)
    jit, jit_flags, jit_directory, jit_cache_dir : as :class:`RealTimeIteration`
    """

    @builds_casadi
    def __init__(
        self,
        ocp: TrackingOCP,
        *,
        settings: DAQPSettings | None = None,
        jit: bool = False,
        jit_flags: tuple[str, ...] = ("-O2",),
        jit_directory: str | None = None,
        jit_cache_dir: str | None = None,
    ) -> None:
        settings = DAQPSettings() if settings is None else settings
        self._build_qp_data(ocp, jit, jit_flags, jit_directory, jit_cache_dir)
        self._status_map = DAQP_STATUS
        # The buffers and the initial-row check first (they evaluate the QP data), then the
        # condensing of that pattern and DAQP's model, set up at the check's probe point.
        self._solver = None
        self._finish_setup(INFINITY, settings.iter_limit)
        lay = ocp.layout
        spy = self._a_sparsity
        rows_x0 = self._x0_rows if self.can_advance else None
        map_x0 = self._x0_map if self.can_advance else None
        equal = self._l == self._u
        self.condensing = RTICondensing(
            np.asarray(spy.row()),
            np.asarray(spy.colind()),
            (spy.size1(), spy.size2()),
            self._P,
            lay.x_index,
            equal,
            rows_x0,
            map_x0,
        )
        self.can_advance = self.can_advance and self.condensing.can_shift_x0
        self._eval()  # the probe point of the check: any finite data set DAQP up
        np.take(self._w_in, self._bounded, out=self._residual[self._n_g :])
        np.subtract(self._l, self._residual, out=self._l_qp)
        np.subtract(self._u, self._residual, out=self._u_qp)
        self._solver = RTILDPWorkspace(
            self.condensing, self._grad, self._l_qp, self._u_qp, self._a_nz, settings
        )
        self._solver.reset_rho()

    def reset(self) -> None:
        """Forget DAQP's working set (the next solve starts cold) and a prepared QP."""
        self._solver.reset_rho()
        self._advanced = None

    @property
    def qp_size(self) -> tuple[int, int]:
        """(variables, constraint rows incl. simple bounds) of each condensed QP."""
        c = self.condensing
        return c.n_w, c.n_w + c.n_general

    def prepare(
        self,
        w_lin: np.ndarray,
        p: np.ndarray,
        lam_g_warm: np.ndarray | None,
        *,
        time_limit_s: float | None = None,
        iteration_factor: int = PREPARE_ITERATION_FACTOR,
        rho: float | None = None,
    ) -> RTIResult:
        """The preparation phase (:meth:`RealTimeIteration.prepare`): QP data, condensing,
        the LDP's factorisation and a solve at the predicted state, DAQP's working set kept.
        ``rho`` (an OSQP setting) must be None here."""
        if rho is not None:
            raise ValueError("rho is an OSQP setting; the DAQP RTI takes None")
        return super().prepare(
            w_lin,
            p,
            lam_g_warm,
            time_limit_s=time_limit_s,
            iteration_factor=iteration_factor,
            rho=None,
        )

    def _feedback(self, adv: _Advance, w_lin: np.ndarray, p: np.ndarray) -> RTIResult:
        """The feedback phase: the LDP's bounds moved by δx0, solved from the prepared QP's
        working set (DAQP keeps the LDP's M and the working set)."""
        start = time.perf_counter()
        nx = self._nx0
        self._solver.shift_x0(p[:nx] - adv.p[:nx])
        return self._result(w_lin, self._solver.solve(), start)

    def iterate(
        self,
        w_lin: np.ndarray,
        p: np.ndarray,
        lam_g_warm: np.ndarray | None,
        *,
        time_limit_s: float | None = None,
    ) -> RTIResult:
        """One SQP step from ``w_lin`` (see :meth:`RealTimeIteration.iterate`); a condensing
        that cannot be done (a zero diagonal) is a NUMERICAL_ERROR, as non-finite data are."""
        try:
            return super().iterate(w_lin, p, lam_g_warm, time_limit_s=time_limit_s)
        except ValueError:
            return RTIResult(w_lin, self._zero_y.copy(), SolverStatus.NUMERICAL_ERROR, 0, 0.0)

    def exact_solve(self, w_lin: np.ndarray, p: np.ndarray) -> RTIResult:
        """The QP at (w_lin, p) condensed and solved from scratch by a cold DAQP (a check of
        the feedback phase; the working set of the next step is left cold)."""
        self._advanced = None
        self._solver.reset_rho()
        res = super().iterate(w_lin, p, None)
        self._solver.reset_rho()
        return res
