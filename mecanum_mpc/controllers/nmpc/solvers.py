"""The NMPC's solver pieces: IPOPT's construction and call, the step's solution record, and the
terminal weight (the discrete Riccati matrix of the model at rest).

:class:`~mecanum_mpc.controllers.nmpc.controller.NonlinearMPC` builds IPOPT once with
:func:`build_ipopt` and calls it through :func:`solve_ipopt`; both solvers' steps end in a
:class:`_Solution`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca
import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from mecanum_mpc.controllers.base import SolverStatus
from mecanum_mpc.controllers.nmpc.config import NMPCConfig
from mecanum_mpc.controllers.nmpc.friction import voltage_weight_root
from mecanum_mpc.controllers.nmpc.rti_qp_data import jit_options
from mecanum_mpc.controllers.nmpc.transcription import TrackingOCP
from mecanum_mpc.controllers.tuning import MPCTuning
from mecanum_mpc.linear import Linearizer, discretize_zoh
from mecanum_mpc.model import Coordinates, PlatformModel

FloatArray = NDArray[np.float64]

__all__ = [
    "IterationDeadline",
    "build_ipopt",
    "ipopt_solution",
    "ipopt_status",
    "solve_ipopt",
    "terminal_riccati_weight",
]

_IPOPT_STATUS = {
    "Solve_Succeeded": SolverStatus.SOLVED,
    "Solved_To_Acceptable_Level": SolverStatus.SOLVED_INACCURATE,
    "Maximum_Iterations_Exceeded": SolverStatus.MAX_ITER,
    "Infeasible_Problem_Detected": SolverStatus.INFEASIBLE,
    "Maximum_CpuTime_Exceeded": SolverStatus.TIME_LIMIT,
    "Maximum_WallTime_Exceeded": SolverStatus.TIME_LIMIT,
    # The only user stop is IterationDeadline's: an iteration would not fit the budget.
    "User_Requested_Stop": SolverStatus.TIME_LIMIT,
}

ITERATION_DECAY = 0.9
"""Per iteration, the longest-iteration estimate of :class:`IterationDeadline` shrinks by this
factor before the new iteration's time is taken into it [-]."""


class IterationDeadline(ca.Callback):
    """IPOPT's iteration callback: stop *before* an iteration that would end past a deadline.

    IPOPT's ``max_wall_time`` is checked once per iteration, after it: a call that passes the
    check just before the cap runs one more iteration (3–8 ms here) past it. Called by IPOPT
    at every iteration, this callback stops the solve (``User_Requested_Stop``, reported
    ``TIME_LIMIT``) when the time now plus the longest iteration seen lately would pass the
    deadline set by :meth:`arm`. Iterations are timed in thread CPU time, so a preempted one
    does not inflate the estimate; the estimate decays by :data:`ITERATION_DECAY` per
    iteration and per call. What it cannot stop: the part of a call before IPOPT's first iteration
    (CasADi's call, IPOPT's set-up, the first evaluations and factorisation); for that the call
    runs on a solver thread the step does not wait for past its budget
    (:mod:`~mecanum_mpc.controllers.nmpc.solver_thread`), which then calls :meth:`abort`.

    It also counts its calls: IPOPT calls it once per iterate, from iteration 0 on, so a call
    that reached it ``calls`` times made ``calls − 1`` iterations (:attr:`iterations`, equal
    to ``stats()['iter_count']``: issue 11, ``tests/test_ipopt_statistics.py``), and a call it
    stopped ended ``User_Requested_Stop`` (IPOPT checks the callback before its convergence
    test): what the step needs of a stopped call, without the call's ``stats()``.

    Parameters
    ----------
    n_w, n_g, n_p : sizes of the NLP's variables, constraints and parameters

    Attributes
    ----------
    stopped : whether it stopped the current (or last) call
    calls : its calls in the current (or last) call
    """

    def __init__(self, n_w: int, n_g: int, n_p: int) -> None:
        ca.Callback.__init__(self)
        self._sizes = {"x": n_w, "lam_x": n_w, "g": n_g, "lam_g": n_g, "lam_p": n_p, "f": 1}
        self.deadline = math.inf
        self.longest_s = 0.0
        self.stopped = False
        self.calls = 0
        self.on_first: Callable[[], None] | None = None  # called at a call's first iterate
        self._last: float | None = None
        self.construct("ipopt_deadline", {})

    def arm(self, deadline: float) -> None:
        """The next call stops before an iteration that would end after ``deadline``
        (``time.perf_counter()`` [s]; ``math.inf``: never). The estimate decays here too:
        a call stopped before its first iteration times none, and without this one long
        iteration would stop every later call there."""
        self.deadline, self.stopped, self._last, self.calls = deadline, False, None, 0
        self.longest_s *= ITERATION_DECAY

    @property
    def iterations(self) -> int:
        """IPOPT's iterations in the current (or last) call: its iterates less the start."""
        return max(self.calls - 1, 0)

    def abort(self) -> None:
        """Stop the running call at its next iteration check, whatever the time (a step gave
        up waiting for it; set from another thread: one attribute write under the GIL)."""
        self.deadline = -math.inf

    def get_n_in(self) -> int:
        return ca.nlpsol_n_out()

    def get_n_out(self) -> int:
        return 1

    def get_name_in(self, i: int) -> str:
        return ca.nlpsol_out(i)

    def get_name_out(self, i: int) -> str:
        return "stop"

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(self._sizes[ca.nlpsol_out(i)], 1)

    def eval(self, arg: list) -> list[int]:
        self.calls += 1
        if self.calls == 1 and self.on_first is not None:
            self.on_first()
        cpu = time.thread_time()
        if self._last is not None:
            self.longest_s = max(self.longest_s * ITERATION_DECAY, cpu - self._last)
        self._last = cpu
        if time.perf_counter() + self.longest_s > self.deadline:
            self.stopped = True
            return [1]
        return [0]


@dataclass(frozen=True)
class _Solution:
    """What a solver step returns: the iterate w (scaled), its duals (None where the solver
    keeps none), status, iterations and solve time [s]; from IPOPT's solver thread also what
    was concluded there after the call: ``checked``, the model check of its first input (None:
    not made), and ``warm``, the iterate shifted one stage as the next warm start (w, lam_w,
    lam_g; None: not made)."""

    w: FloatArray
    lam_w: FloatArray | None
    lam_g: FloatArray | None
    status: SolverStatus
    iterations: int
    solve_time_s: float
    checked: bool | None = None
    warm: tuple[FloatArray, FloatArray | None, FloatArray | None] | None = None


# MUMPS's symbolic analysis of the KKT matrix runs at the first factorisation of every IPOPT
# call (CasADi's IPOPT builds a new algorithm and linear solver per call), before IPOPT's first
# wall-time check: perf over a closed loop on ``aggressive`` put MUMPS at 45 % of the calls'
# CPU, its AMF ordering alone (``mumps_cst_amf_``) at 15 %. AMD ordering and no permuting
# scaling give the same iterates on this problem (voltages within 1e-13 V, the same iteration
# counts, 230 recorded calls) at 0.74× the CPU per call (interleaved in one process; AMD
# alone 0.79×, no scaling alone 0.76×). Set unless the configuration names them.
_MUMPS_FAST_ANALYSIS = {"ipopt.mumps_pivot_order": 0, "ipopt.mumps_permuting_scaling": 0}


def build_ipopt(
    ocp: TrackingOCP,
    config: NMPCConfig,
    wall_time_s: float,
    jit_directory: str | None,
    deadline: IterationDeadline | None = None,
) -> ca.Function:
    """IPOPT on the NLP of ``ocp``, options from ``config``; its wall time capped at
    ``wall_time_s`` [s] (or the configured cap, if tighter); ``deadline``: its iteration
    callback (armed per call by :func:`solve_ipopt`). MUMPS orders the KKT matrix by AMD and
    skips its permuting scaling (:data:`_MUMPS_FAST_ANALYSIS`)."""
    cfg = config
    opts = {**_MUMPS_FAST_ANALYSIS, **cfg.ipopt.options()}
    if deadline is not None:
        opts["iteration_callback"] = deadline
    wall = wall_time_s
    if cfg.ipopt.max_wall_time_s is not None:
        wall = min(wall, cfg.ipopt.max_wall_time_s)
    opts["ipopt.max_wall_time"] = wall
    if ocp.symbolic is ca.SX:
        opts["expand"] = True
    if cfg.jit:
        opts.update(jit_options(cfg.jit_flags, jit_directory))
    nlp = {"x": ocp.w, "p": ocp.p, "f": ocp.f, "g": ocp.g}
    return ca.nlpsol("nmpc_ipopt", "ipopt", nlp, opts)


def solve_ipopt(
    solver: ca.Function,
    ocp: TrackingOCP,
    guess: FloatArray,
    p: FloatArray,
    lam_w: FloatArray | None,
    lam_g: FloatArray | None,
    deadline: IterationDeadline | None = None,
    until: float = math.inf,
) -> _Solution:
    """One warm-started IPOPT solve from the primal ``guess`` and the duals (zero if None);
    ``deadline``: the solver's iteration callback, armed to stop before an iteration that
    would end after ``until`` (``time.perf_counter()`` [s])."""
    if deadline is not None:
        deadline.arm(until)
    lam_w = np.zeros(ocp.layout.n_w) if lam_w is None else lam_w
    lam_g = np.zeros(ocp.layout.n_g) if lam_g is None else lam_g
    start = time.perf_counter()
    sol = solver(
        x0=guess,
        p=p,
        lbx=ocp.lbw,
        ubx=ocp.ubw,
        lbg=ocp.lbg,
        ubg=ocp.ubg,
        lam_x0=lam_w,
        lam_g0=lam_g,
    )
    elapsed = time.perf_counter() - start
    return ipopt_solution(
        solver.stats(),
        np.asarray(sol["x"]).ravel(),
        np.asarray(sol["lam_x"]).ravel(),
        np.asarray(sol["lam_g"]).ravel(),
        elapsed,
    )


def ipopt_solution(
    stats: dict, w: FloatArray, lam_w: FloatArray, lam_g: FloatArray, elapsed_s: float
) -> _Solution:
    """The solution record of an IPOPT call from its ``stats()``, outputs and wall time [s]."""
    return _Solution(
        w=w,
        lam_w=lam_w,
        lam_g=lam_g,
        status=ipopt_status(stats.get("return_status", "")),
        iterations=int(stats.get("iter_count", 0)),
        solve_time_s=elapsed_s,
    )


def ipopt_status(return_status: str) -> SolverStatus:
    """The solver status of IPOPT's ``return_status`` (an unknown one: NUMERICAL_ERROR)."""
    return _IPOPT_STATUS.get(return_status, SolverStatus.NUMERICAL_ERROR)


def terminal_riccati_weight(
    model: PlatformModel, tuning: MPCTuning, internal_voltage_weight: float = 0.01
) -> FloatArray:
    """P_f: discrete Riccati matrix of the model linearised at rest, shape (3 + n, 3 + n).

    Stage weights Q = Cᵀ·Q_v·C on the body velocity v = C·x (C = K⁻¹·[I 0] on the paper
    robot's (φ, i), [I 0] on (ν, i) for n >= 4) and R = r·I on the voltages, for n >= 4 with
    the internal voltage components at the share ``internal_voltage_weight`` of r, as in the
    stage cost (the rate term is left out of the terminal LQR).
    """
    nx, n = model.n_states, model.n_inputs
    rest = discretize_zoh(Linearizer(model)(np.zeros(nx), np.zeros(n)), tuning.sample_time_s)
    if model.coordinates is Coordinates.MOTOR_SPEEDS:
        cv = np.linalg.inv(model.speed_matrix) @ np.eye(3, nx)
    else:
        cv = np.eye(3, nx)
    q = cv.T @ tuning.weights.velocity_matrix @ cv
    r = max(tuning.weights.voltage, 1e-9) * np.eye(n)
    root = voltage_weight_root(model, max(internal_voltage_weight, 1e-6))
    if root is not None:
        r = r @ (root.T @ root)
    P = scipy.linalg.solve_discrete_are(rest.Ad, rest.Bd, q, r)
    return 0.5 * (P + P.T)
