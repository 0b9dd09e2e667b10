"""Real-time iteration (RTI): one Gauss–Newton SQP step per sample, QPs solved by OSQP.

At every sample the previous solution, shifted by one stage, is the linearisation point w̄.
One CasADi function, built once, returns everything the QP needs at w̄ in a fixed sparsity
pattern:

    min_Δ  ½·Δᵀ·H·Δ + ∇f(w̄)ᵀ·Δ
    s.t.   lbg − g(w̄) <= ∂g/∂w(w̄)·Δ <= ubg − g(w̄),    lbw − w̄ <= Δ <= ubw − w̄.

The tracking residual of :class:`~mecanum_mpc.controllers.nmpc.transcription.TrackingOCP` is
linear in w, so the Gauss–Newton Hessian H is constant (set once); only the gradient, the
constraint Jacobian values and the bounds are updated per step (OSQP ``update``), and the
solver is warm-started with Δ = 0 and the shifted duals. The new iterate w̄ + Δ is accepted
without a line search: that is the RTI scheme of Diehl et al. (2002), which relies on the
shifted solution being close to the optimum, as it is when the sample time is short compared
with the dynamics being controlled.

Everything that changes from step to step — measured state, reference preview, previous
voltages, the load torques M_w of ``NonlinearMPC.set_load_torque`` and the per-wheel μ of
``NonlinearMPC.set_traction`` — is in the parameter vector p of the QP-data function, so it is
built once and never rebuilt.

How the QP data are computed (Radau shooting,
:func:`~mecanum_mpc.controllers.nmpc.rti_qp_data.qp_data_function`): the N implicit steps and
their Jacobians by the implicit-function theorem as one block-diagonal Newton system
(:func:`~mecanum_mpc.controllers.discretization.radau_steps_jacobian`), everything else by one
SX function of the OCP with the end states linearised at w̄
(:meth:`~mecanum_mpc.controllers.nmpc.transcription.TrackingOCP.shooting_linearization`). Same
values as differentiating the MX NLP (to 1e-13), at about a quarter of the cost. The
function is evaluated through :meth:`casadi.Function.buffer` straight into the arrays handed
to OSQP (g into the head of the residual vector), and OSQP is called through its compiled
workspace (:class:`~mecanum_mpc.controllers.osqp_workspace.OSQPWorkspace`), so a step
allocates only its results. With ``jit`` the function is compiled (optionally once into a
cache, :func:`compiled_function`).

Feedback/preparation split (:mod:`~mecanum_mpc.controllers.nmpc.advance`, issue 11): x0
enters the QP only through the initial rows' residual (checked at construction,
:attr:`RealTimeIteration.can_advance`), so :meth:`RealTimeIteration.prepare` builds and solves
the next step's QP before the measurement (at the predicted state) and the next
:meth:`RealTimeIteration.iterate` only rewrites those rows' bounds and solves from the prepared
solution. Without a prepared QP ``iterate`` is unchanged.

``RTISettings(qp_solver=QPSolver.DAQP)`` builds
:class:`~mecanum_mpc.controllers.nmpc.rti_condensed.CondensedRealTimeIteration` instead: the
same QP data, condensed and solved by DAQP (this class's OSQP workspace is not built).

Cost per step, paper robot, N = 25, dt = 10 ms, 2 Radau stages (QP 306 variables, 606 rows,
3756 nonzeros; mecanum4 with load transfer: 382 variables, 982 rows, 6907 nonzeros), medians
over the spin_translate and aggressive closed loops on the 2-core test machine (noisy,
shared): QP data ≈ 240 µs (it was ≈ 900 µs differentiating the MX NLP: the
derivative of the mapped implicit step re-entered the Newton solve and factorised per
direction block, over ~5000 MX nodes), OSQP matrix update ≈ 130 µs (5 Ruiz passes; ≈ 200 µs
with OSQP's default 10), OSQP solve ≈ 280 µs (≈ 20 ADMM iterations of ≈ 14 µs; median
unchanged, but 59 instead of 127 of 1292 recorded QPs hit the 100-iteration cap without the
duality-gap test), the rest of the controller step ≈ 80 µs. Whole step ≈ 0.85 ms median
(1.7 ms before these changes, interleaved runs in one process), ≈ 0.65 ms with ``jit``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from mecanum_mpc.casadi_lock import builds_casadi
from mecanum_mpc.controllers.base import SolverStatus
from mecanum_mpc.controllers.discretization import NEWTON_RESIDUAL_TOLERANCE
from mecanum_mpc.controllers.nmpc.advance import initial_rows
from mecanum_mpc.controllers.nmpc.jit_cache import compiled_function
from mecanum_mpc.controllers.nmpc.rti_qp_data import jit_options
from mecanum_mpc.controllers.nmpc.rti_qp_data import qp_data_function as _qp_data_function
from mecanum_mpc.controllers.nmpc.transcription import TrackingOCP
from mecanum_mpc.controllers.osqp_workspace import STATUS_MAP, OSQPWorkspace, SolveOutcome

FloatArray = NDArray[np.float64]

PREPARE_ITERATION_FACTOR = 4
"""The preparation phase's QP may take this many times the per-QP iteration cap [-]."""

PREPARE_RHO = 0.03
"""The ADMM penalty ρ each preparation-phase QP starts from [-] (scaled QP; OSQP's own
default, and the plain RTI's, is 0.1, adapted by OSQP every 50 iterations).

Why. Started from the ρ the solves before it left, the preparation's QPs on ``aggressive``
took up to 390 ADMM iterations: OSQP's estimate after 50 iterations of one QP jumped between
≈ 0.1 and ≈ 1.2 (the primal residual dominates early), and the next QP started there. Replayed
from their recorded data and warm starts, the 474 prepared QPs of that run needed (mean / max
iterations, ρ fixed): 0.01: 31 / 250, 0.02: 24 / 130, 0.03: 22 / 90, 0.05: 22 / 120, 0.1:
27 / 230, 0.2: 38 / 400; started at 0.03 with the adaptation on: 21 / 80. In the closed loop
(paper robot, 7 scenarios, offline budget) the preparation's max fell 390 → 80 and the
feedback's 50 → 20 on ``aggressive`` (raw step: 200 → 80 and 30 → 50), and the voltages came
closer to those of the RTI with every QP solved to 1e-8 (max |Δu| 0.46 → 0.12 V on
``aggressive``, 0.041 → 0.027 V on the raw step, ≤ 1 mV elsewhere as before). Setting it costs
one refactorisation, in the preparation phase, and only when ρ differs."""


@dataclass(frozen=True)
class RTIResult:
    """One RTI step: new iterate, its duals, status and effort."""

    w: FloatArray
    lam_g: FloatArray
    status: SolverStatus
    iterations: int
    solve_time_s: float
    qp_time_s: float = 0.0


@dataclass(frozen=True)
class _Advance:
    """A QP prepared by :meth:`RealTimeIteration.prepare`: its linearisation point and
    parameters, its solution Δ and duals, and its data (gradient, residual g(w̄, p))."""

    w_lin: FloatArray
    p: FloatArray
    dw: FloatArray
    lam_g: FloatArray
    grad: FloatArray
    g: FloatArray


class RealTimeIteration:
    """Gauss–Newton RTI on a :class:`TrackingOCP`, OSQP workspace built once.

    Parameters
    ----------
    ocp : the transcribed problem
    eps_abs, eps_rel : OSQP tolerances (scaled variables, so efforts and voltages/U_max are
        O(1))  [-]
    max_iter : OSQP iteration cap per QP
    jit : compile the QP-data function with the system C compiler
    jit_flags : compiler flags for ``jit``
    jit_directory : where the compiler's temporary files go (default: the system temp dir)
    jit_cache_dir : with ``jit``, compile the QP-data function once into this folder (see
        :func:`compiled_function`) instead of at every construction; ``None``: no cache
    scaling, adaptive_rho_interval, check_termination, check_dualgap : OSQP settings (see
        :class:`~mecanum_mpc.controllers.nmpc.config.RTISettings` for the measurements)
    """

    @builds_casadi
    def __init__(
        self,
        ocp: TrackingOCP,
        *,
        eps_abs: float = 1e-5,
        eps_rel: float = 1e-5,
        max_iter: int = 4000,
        jit: bool = False,
        jit_flags: tuple[str, ...] = ("-O2",),
        jit_directory: str | None = None,
        jit_cache_dir: str | None = None,
        scaling: int = 5,
        adaptive_rho_interval: int = 50,
        check_termination: int = 10,
        check_dualgap: bool = False,
    ) -> None:
        self._build_qp_data(ocp, jit, jit_flags, jit_directory, jit_cache_dir)
        self._solver = OSQPWorkspace(
            self._P,
            np.zeros(ocp.layout.n_w),
            self._A_template,
            -np.ones(self._l.shape[0]),
            np.ones(self._l.shape[0]),
            {
                "eps_abs": eps_abs,
                "eps_rel": eps_rel,
                "max_iter": max_iter,
                "polishing": False,
                "warm_starting": True,
                "verbose": False,
                "check_termination": check_termination,
                "adaptive_rho": True,
                "adaptive_rho_interval": adaptive_rho_interval,
                "scaling": scaling,
                "check_dualgap": check_dualgap,
            },
        )
        self._status_map = STATUS_MAP
        self._finish_setup(self._solver.infinity, max_iter)

    def _build_qp_data(
        self,
        ocp: TrackingOCP,
        jit: bool,
        jit_flags: tuple[str, ...],
        jit_directory: str | None,
        jit_cache_dir: str | None,
    ) -> None:
        """The QP-data function, the constant Hessian P, the rows' bounds and A's pattern
        (shared by the OSQP and the condensed DAQP iteration)."""
        self.ocp = ocp
        w, p = ocp.w, ocp.p
        n_w = ocp.layout.n_w
        # Only variables with a finite bound get a QP row (voltages, slacks).
        self._bounded = np.flatnonzero(np.isfinite(ocp.lbw) | np.isfinite(ocp.ubw))
        select = ca.DM.eye(n_w)[self._bounded.tolist(), :]
        hess = ca.triu(ca.hessian(ocp.f, w)[0])
        cached = jit and jit_cache_dir is not None
        opts = jit_options(jit_flags, jit_directory) if jit and not cached else {}
        self._data, self._a_sparsity = _qp_data_function(ocp, select, opts)
        if cached:
            self._data = compiled_function(self._data, jit_flags, jit_cache_dir)
        hess_fn = ca.Function("rti_hessian", [w, p], [hess])
        h_dm = hess_fn(np.zeros(n_w), np.zeros(p.shape[0]))
        self._P = _to_csc(h_dm)
        self._n_g = ocp.layout.n_g
        self._l = np.concatenate([ocp.lbg, ocp.lbw[self._bounded]])
        self._u = np.concatenate([ocp.ubg, ocp.ubw[self._bounded]])
        a_data = np.ones(self._a_sparsity.nnz())
        self._A_template = sp.csc_matrix(
            (a_data, self._a_sparsity.row(), self._a_sparsity.colind()),
            shape=(self._a_sparsity.size1(), self._a_sparsity.size2()),
        )

    def _finish_setup(self, big: float, max_iter: int) -> None:
        """Bounds clipped to the solver's infinity, the step's buffers, the dual shift and
        the initial rows (after the QP solver is built)."""
        ocp, n_w, p = self.ocp, self.ocp.layout.n_w, self.ocp.p
        # The raw solver calls take bounds within ±infinity (what OSQP's wrapper clips to).
        self._l = np.clip(self._l, -big, big)
        self._u = np.clip(self._u, -big, big)
        self._residual = np.zeros(self._l.shape[0])
        self._l_qp = np.zeros(self._l.shape[0])
        self._u_qp = np.zeros(self._l.shape[0])
        self._zero_w = np.zeros(n_w)
        self._zero_y = np.zeros(self._l.shape[0])
        self._buffers(n_w, p.shape[0])
        self._dual_shift_map()
        self._advanced: _Advance | None = None
        self._max_iter = max_iter
        self._identify_initial_rows(ocp.n_full)

    def reset(self) -> None:
        """Forget the QP solver's adapted ρ (:meth:`OSQPWorkspace.reset_rho`): the controller's
        ``reset`` calls it, so that a run does not depend on the one before. A prepared QP
        (:meth:`prepare`) is dropped."""
        self._solver.reset_rho()
        self._advanced = None

    # Feedback/preparation split ------------------------------------------------------------
    def _identify_initial_rows(self, nx: int) -> None:
        """Where x0 = p[:nx] enters the QP data (:func:`.advance.initial_rows`), checked once
        at a random (w, p); :attr:`can_advance` False if only there, affinely, is not so."""
        rng = np.random.default_rng(0)
        w = rng.standard_normal(self._w_in.size) * 0.1
        p = rng.standard_normal(self._p_in.size) * 0.1

        def data(x0: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
            self._w_in[:] = w
            self._p_in[:] = p
            self._p_in[:nx] = x0
            self._eval()
            return self._grad.copy(), self._a_nz.copy(), self._g.copy()

        self.can_advance, self._x0_rows, self._x0_map = initial_rows(data, nx, rng)
        self._nx0 = nx

    def prepare(
        self,
        w_lin: FloatArray,
        p: FloatArray,
        lam_g_warm: FloatArray | None,
        *,
        time_limit_s: float | None = None,
        iteration_factor: int = PREPARE_ITERATION_FACTOR,
        rho: float | None = PREPARE_RHO,
    ) -> RTIResult:
        """The preparation phase: the next step's QP at ``w_lin`` with the predicted state in
        ``p`` (linearisation, matrix update, refactorisation, and its solve), kept for
        :meth:`iterate`. When the next :meth:`iterate` has the same ``w_lin`` and the same
        ``p`` but for the measured x0 (p[:nx]), it only rewrites the initial-state rows'
        bounds (the QP then is the one :meth:`iterate` would build, up to rounding) and solves
        from this QP's solution instead of Δ = 0 and the shifted duals.

        The solve may run ``iteration_factor`` times the per-QP cap (the preparation has the
        period's idle time; a QP the cap stops in the feedback phase is what it is there to
        avoid). Its iterate is only a warm start (the feedback QP is solved to tolerance), so
        a capped one is kept too; a failed or non-finite one is not. Raises ``ValueError``
        when :attr:`can_advance` is False.

        The QP starts from ADMM penalty ``rho`` (:data:`PREPARE_RHO`; None: the ρ the last
        solve left), which the feedback solve after it then keeps: the plain :meth:`iterate`
        (no preparation) never changes ρ but by OSQP's own adaptation.
        """
        if not self.can_advance:
            raise ValueError("this OCP's QP data depend on x0 beyond the initial rows")
        if rho is not None and not (math.isfinite(rho) and rho > 0.0):
            raise ValueError(f"rho must be None or finite and > 0, got {rho!r}")
        self._advanced = None
        solver = self._solver
        if rho is not None and solver.rho != rho:
            solver.set_rho(rho)  # before the matrix update, which refactorises anyway
        solver.update_settings(max_iter=self._max_iter * iteration_factor)
        try:
            res = self.iterate(w_lin, p, lam_g_warm, time_limit_s=time_limit_s)
        finally:
            solver.update_settings(max_iter=self._max_iter)
        usable = (
            SolverStatus.SOLVED,
            SolverStatus.SOLVED_INACCURATE,
            SolverStatus.MAX_ITER,
            SolverStatus.TIME_LIMIT,
        )
        if res.status in usable and math.isfinite(res.w.sum() + res.lam_g.sum()):
            self._advanced = _Advance(
                w_lin.copy(), p.copy(), res.w - w_lin, res.lam_g, self._grad.copy(), self._g.copy()
            )
        return res

    def drop_advance(self) -> None:
        """Forget a prepared QP (the step it was for did not come)."""
        self._advanced = None

    def _feedback(self, adv: _Advance, w_lin: FloatArray, p: FloatArray) -> RTIResult:
        """The feedback phase of a prepared QP: the measured x0 into the initial rows' bounds,
        then the solve warm-started from the prepared solution (OSQP holds the rest)."""
        start = time.perf_counter()
        nx = self._nx0
        rows, n_g = self._x0_rows, self._n_g
        self._residual[:n_g] = adv.g
        self._residual[rows] += self._x0_map @ (p[:nx] - adv.p[:nx])
        np.take(w_lin, self._bounded, out=self._residual[n_g:])
        np.subtract(self._l, self._residual, out=self._l_qp)
        np.subtract(self._u, self._residual, out=self._u_qp)
        solver = self._solver
        solver.update(adv.grad, self._l_qp, self._u_qp, None)
        solver.warm_start(adv.dw, adv.lam_g)
        return self._result(w_lin, solver.solve(), start)

    def _uses_advance(self, w_lin: FloatArray, p: FloatArray) -> _Advance | None:
        """The prepared QP if this iterate is the one it was prepared for (else dropped)."""
        adv, self._advanced = self._advanced, None
        nx = self._nx0
        if adv is None or not np.array_equal(adv.w_lin, w_lin):
            return None
        if not np.array_equal(adv.p[nx:], p[nx:]):
            return None
        return adv

    @property
    def nnz_constraint_jacobian(self) -> int:
        """Nonzeros of the QP constraint matrix (fixed at construction)."""
        return int(self._a_sparsity.nnz())

    @property
    def qp_size(self) -> tuple[int, int]:
        """(variables, constraint rows incl. variable bounds) of each QP."""
        return self._A_template.shape[1], self._A_template.shape[0]

    def _buffers(self, n_w: int, n_p: int) -> None:
        self._w_in = np.zeros(n_w)
        self._p_in = np.zeros(n_p)
        self._grad = np.zeros(n_w)
        self._a_nz = np.zeros(self._a_sparsity.nnz())
        buf, self._eval = self._data.buffer()
        buf.set_arg(0, memoryview(self._w_in))
        buf.set_arg(1, memoryview(self._p_in))
        buf.set_res(0, memoryview(self._grad))
        buf.set_res(1, memoryview(self._a_nz))
        # g goes straight into the head of the QP's residual vector (g(w̄), w̄[bounded]).
        self._g = self._residual[: self._n_g]
        buf.set_res(2, memoryview(self._g))
        self._newton = np.zeros(1)  # ∞-norm of the Radau steps' collocation residual
        buf.set_res(3, memoryview(self._newton))
        self._buffer = buf  # keeps the memoryviews alive

    def iterate(
        self,
        w_lin: FloatArray,
        p: FloatArray,
        lam_g_warm: FloatArray | None,
        *,
        time_limit_s: float | None = None,
    ) -> RTIResult:
        """One SQP step from ``w_lin``; returns the new iterate (not yet accepted).

        Parameters
        ----------
        w_lin : shape (n_w,)  linearisation point (scaled variables)
        p : shape (n_p,)  parameters
        lam_g_warm : shape (n_g + n_w,) or None  dual warm start of the QP rows
        time_limit_s : OSQP's time limit for this QP (its matrix update and solve) [s]; None
            keeps the previous one

        Returns NUMERICAL_ERROR, without solving, when the QP data are not finite or the
        Newton solve of a Radau step did not converge (its residual above
        :data:`~mecanum_mpc.controllers.discretization.NEWTON_RESIDUAL_TOLERANCE`): the
        linearisation would then describe a step the model does not take.
        """
        if time_limit_s is not None:
            self._solver.set_time_limit(time_limit_s)
        adv = self._uses_advance(w_lin, p)
        if adv is not None:
            return self._feedback(adv, w_lin, p)
        start = time.perf_counter()
        self._w_in[:] = w_lin
        self._p_in[:] = p
        self._eval()
        # One sum per array: NaN or ±inf anywhere makes it non-finite.
        finite = math.isfinite(self._a_nz.sum() + self._g.sum())
        if not (finite and self._newton[0] <= NEWTON_RESIDUAL_TOLERANCE):
            return RTIResult(w_lin, self._zero_y.copy(), SolverStatus.NUMERICAL_ERROR, 0, 0.0)
        n_g = self._n_g
        np.take(w_lin, self._bounded, out=self._residual[n_g:])
        np.subtract(self._l, self._residual, out=self._l_qp)
        np.subtract(self._u, self._residual, out=self._u_qp)
        solver = self._solver
        solver.update(self._grad, self._l_qp, self._u_qp, self._a_nz)
        solver.warm_start(self._zero_w, self._zero_y if lam_g_warm is None else lam_g_warm)
        return self._result(w_lin, solver.solve(), start)

    def _result(self, w_lin: FloatArray, out: SolveOutcome, start: float) -> RTIResult:
        """The new iterate w̄ + Δ of a QP solve (not finite: w̄, NUMERICAL_ERROR)."""
        status = self._status_map.get(out.status, SolverStatus.NUMERICAL_ERROR)
        dw = out.x
        finite = math.isfinite(dw.sum())
        if status in (SolverStatus.SOLVED, SolverStatus.SOLVED_INACCURATE) and not finite:
            status = SolverStatus.NUMERICAL_ERROR
        return RTIResult(
            w=w_lin + dw if finite else w_lin,
            lam_g=out.y,
            status=status,
            iterations=out.iterations,
            solve_time_s=time.perf_counter() - start,
            qp_time_s=out.solve_time_s,
        )

    def shift_duals(self, y: FloatArray) -> FloatArray:
        """Shift the QP duals (constraint rows then variable-bound rows) by one stage."""
        if self._dual_source is None:
            return self._shift_duals_by_blocks(y)
        # The shift as one gather (built and checked in _dual_shift_map), ~10 µs less.
        out = y[self._dual_source]
        out[self._dual_zero] = 0.0
        return out

    def _dual_shift_map(self) -> None:
        """The stage shift of the duals as a gather: each output row's source row, or a zero.

        The shift only selects and zero-fills, so shifting the row numbers 1..m gives each
        output's source (0: filled with zero). Checked on a random vector; a shift that did
        more than select keeps the block-wise path."""
        m = self._l.shape[0]
        self._dual_source = None
        source = self._shift_duals_by_blocks(np.arange(1.0, m + 1.0)).astype(np.int64) - 1
        zero = source < 0
        probe = np.random.default_rng(0).standard_normal(m)
        gathered = probe[np.where(zero, 0, source)]
        gathered[zero] = 0.0
        if np.array_equal(gathered, self._shift_duals_by_blocks(probe)):
            self._dual_source, self._dual_zero = np.where(zero, 0, source), zero

    def _shift_duals_by_blocks(self, y: FloatArray) -> FloatArray:
        n_g = self._n_g
        y_w = np.zeros(self.ocp.layout.n_w)
        y_w[self._bounded] = y[n_g:]
        return np.concatenate(
            [
                self.ocp.shift_constraints_dual(y[:n_g]),
                self.ocp.shift_variables_dual(y_w)[self._bounded],
            ]
        )


def _to_csc(matrix: ca.DM) -> sp.csc_matrix:
    spy = matrix.sparsity()
    return sp.csc_matrix(
        (np.asarray(matrix.nonzeros(), dtype=float), spy.row(), spy.colind()),
        shape=(spy.size1(), spy.size2()),
    )
