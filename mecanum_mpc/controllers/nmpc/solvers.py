"""The NMPC's solver pieces: IPOPT's construction and call, the step's solution record, and the
terminal weight (the discrete Riccati matrix of the model at rest).

:class:`~mecanum_mpc.controllers.nmpc.controller.NonlinearMPC` builds IPOPT once with
:func:`build_ipopt` and calls it through :func:`solve_ipopt`; both solvers' steps end in a
:class:`_Solution`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from mecanum_mpc.controllers.base import SolverStatus
from mecanum_mpc.controllers.nmpc.config import NMPCConfig
from mecanum_mpc.controllers.nmpc.friction import voltage_weight_root
from mecanum_mpc.controllers.nmpc.rti import jit_options
from mecanum_mpc.controllers.nmpc.transcription import TrackingOCP
from mecanum_mpc.controllers.tuning import MPCTuning
from mecanum_mpc.linear import Linearizer, discretize_zoh
from mecanum_mpc.model import Coordinates, PlatformModel

FloatArray = NDArray[np.float64]

__all__ = ["build_ipopt", "solve_ipopt", "terminal_riccati_weight"]

_IPOPT_STATUS = {
    "Solve_Succeeded": SolverStatus.SOLVED,
    "Solved_To_Acceptable_Level": SolverStatus.SOLVED_INACCURATE,
    "Maximum_Iterations_Exceeded": SolverStatus.MAX_ITER,
    "Infeasible_Problem_Detected": SolverStatus.INFEASIBLE,
    "Maximum_CpuTime_Exceeded": SolverStatus.TIME_LIMIT,
    "Maximum_WallTime_Exceeded": SolverStatus.TIME_LIMIT,
}


@dataclass(frozen=True)
class _Solution:
    """What a solver step returns: the iterate w (scaled), its duals (None where the solver
    keeps none), status, iterations and solve time [s]."""

    w: FloatArray
    lam_w: FloatArray | None
    lam_g: FloatArray | None
    status: SolverStatus
    iterations: int
    solve_time_s: float


# MUMPS's symbolic analysis of the KKT matrix runs at the first factorisation of every IPOPT
# call (CasADi's IPOPT builds a new algorithm and linear solver per call), before IPOPT's first
# wall-time check: perf over a closed loop on ``aggressive`` put MUMPS at 45 % of the calls'
# CPU, its AMF ordering alone (``mumps_cst_amf_``) at 15 %. AMD ordering and no permuting
# scaling give the same iterates on this problem (voltages within 1e-13 V, the same iteration
# counts, 230 recorded calls) at 0.74× the CPU per call (interleaved in one process; AMD
# alone 0.79×, no scaling alone 0.76×). Set unless the configuration names them.
_MUMPS_FAST_ANALYSIS = {"ipopt.mumps_pivot_order": 0, "ipopt.mumps_permuting_scaling": 0}


def build_ipopt(
    ocp: TrackingOCP, config: NMPCConfig, wall_time_s: float, jit_directory: str | None
) -> ca.Function:
    """IPOPT on the NLP of ``ocp``, options from ``config``; its wall time capped at
    ``wall_time_s`` [s] (or the configured cap, if tighter). MUMPS orders the KKT matrix by
    AMD and skips its permuting scaling (:data:`_MUMPS_FAST_ANALYSIS`)."""
    cfg = config
    opts = {**_MUMPS_FAST_ANALYSIS, **cfg.ipopt.options()}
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
) -> _Solution:
    """One warm-started IPOPT solve from the primal ``guess`` and the duals (zero if None)."""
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
    stats = solver.stats()
    status = _IPOPT_STATUS.get(stats.get("return_status", ""), SolverStatus.NUMERICAL_ERROR)
    return _Solution(
        w=np.asarray(sol["x"]).ravel(),
        lam_w=np.asarray(sol["lam_x"]).ravel(),
        lam_g=np.asarray(sol["lam_g"]).ravel(),
        status=status,
        iterations=int(stats.get("iter_count", 0)),
        solve_time_s=elapsed,
    )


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
