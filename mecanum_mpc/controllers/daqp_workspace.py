"""DAQP settings and the DAQP workspace of the linearised MPC's condensed QP.

``LMPCConfig(qp_solver=QPSolver.DAQP)`` solves the LMPC's QP condensed
(:mod:`~mecanum_mpc.controllers.lmpc.condensed`: the states eliminated, 100 variables and 300
general rows for the paper's robot at N = 25) with DAQP (Arnström, Bemporad and Axehill, 2022:
a dual active-set method; MIT, the QP solver of LinearMPC.jl). :class:`DAQPWorkspace` offers
the calls of :class:`~mecanum_mpc.controllers.osqp_workspace.OSQPWorkspace` that the LMPC's
solve chain makes (``update``, ``warm_start``, ``solve``, ``set_time_limit``,
``update_settings``, ``reset_rho``), on the sparse QP's own vectors: the chain, its fallbacks,
the step budget and ``prepare``/``prepare_next`` are the same code for both solvers.

What differs from OSQP:

- DAQP is exact: a solve ends at the QP's optimum (to ``primal_tol``), not at a tolerance of
  ADMM's residuals, so the voltages differ from OSQP's by OSQP's own inaccuracy (~1e-4 V
  median, up to ~0.2 V on the aggressive reference); there is no cold phase to a tighter
  tolerance and no equality-constrained cold start.
- The warm start is an active set, not a point: by default (:attr:`DAQPWarmStart.KEPT`) the
  working set DAQP ends a solve with is the start of the next (DAQP keeps it through
  ``update``); :attr:`DAQPWarmStart.SHIFTED` starts from the previous solution's active set
  shifted one stage (the chain's shifted duals), :attr:`DAQPWarmStart.COLD` from none. A
  start without a plan (the first after ``reset``, or the chain's zero duals) is cold.
- A re-linearisation costs DAQP its own factorisation of the new H and G (its LDP transform:
  the Cholesky factor R of H, R⁻¹ and G·R⁻¹, ~0.9 ms at N = 25 here, where OSQP refactorises
  in ~0.1 ms), besides the condensing (~0.3 ms): DAQP's tail is longer than OSQP's unless
  ``prepare_next`` moves the re-linearisations out of the feedback step (BENCHMARKS.md).
- ``time_limit`` is DAQP's own (checked every few iterations); the chain's limit counts the
  update (done here when ``solve`` is called), so DAQP gets what is left of it after that.
"""

from __future__ import annotations

import enum
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import daqp
import numpy as np
from numpy.typing import NDArray

from mecanum_mpc.controllers.base import SolverStatus
from mecanum_mpc.controllers.budget import MIN_SOLVER_TIME_S
from mecanum_mpc.controllers.osqp_workspace import SolveOutcome

if TYPE_CHECKING:  # the LMPC package imports this module (its config): no import cycle
    from mecanum_mpc.controllers.lmpc.condensed import CondensedQP

FloatArray = NDArray[np.float64]

__all__ = ["DAQP_STATUS", "DAQPSettings", "DAQPWarmStart", "DAQPWorkspace"]


class DAQPWarmStart(enum.Enum):
    """Where a DAQP solve starts its working set (module docstring)."""

    KEPT = "kept"  # DAQP's own final working set of the last solve
    SHIFTED = "shifted"  # the last solution's active set shifted one stage
    COLD = "cold"  # no active constraint


DAQP_STATUS: dict[int, SolverStatus] = {
    # DAQP's exit flags (daqp/include/constants.h); others map to NUMERICAL_ERROR.
    1: SolverStatus.SOLVED,  # EXIT_OPTIMAL
    2: SolverStatus.SOLVED_INACCURATE,  # EXIT_SOFT_OPTIMAL (the QP has no soft rows)
    -1: SolverStatus.INFEASIBLE,  # EXIT_INFEASIBLE
    -3: SolverStatus.INFEASIBLE,  # EXIT_UNBOUNDED
    -4: SolverStatus.MAX_ITER,  # EXIT_ITERLIMIT
    -7: SolverStatus.TIME_LIMIT,  # EXIT_TIMELIMIT
    # -2 EXIT_CYCLE, -5 EXIT_NONCONVEX, -6 EXIT_OVERDETERMINED_INITIAL: NUMERICAL_ERROR
}

_OVERDETERMINED_INITIAL = -6


@dataclass(frozen=True)
class DAQPSettings:
    """DAQP settings of the linearised MPC (see DAQP's documentation, "parameters").

    Defaults: DAQP's own tolerances (primal 1e-6 in the scaled rows, ~1e-5 V), its automatic
    proximal regularisation (applied only when H is not numerically positive definite; the
    slack's curvature is small, 2·l2·(1/l1)² in the scaled variables), an iteration cap far
    above what the references need (at most 48 measured, median 1–2 with the kept working
    set on the figure-eight and aggressive loops) and the kept working set as the warm start.

    Attributes
    ----------
    iter_limit : DAQP's iteration cap  [-]
    primal_tol : primal feasibility tolerance  [-]
    dual_tol : dual feasibility tolerance  [-]
    eps_prox : DAQP's proximal weight: negative automatic, 0 off  [-]
    time_limit_s : DAQP time limit, None for only the step budget  [s]
    warm_start : the working set a solve starts from (:class:`DAQPWarmStart`)
    """

    iter_limit: int = 1000
    primal_tol: float = 1e-6
    dual_tol: float = 1e-12
    eps_prox: float = -1e-6
    time_limit_s: float | None = None
    warm_start_mode: DAQPWarmStart = DAQPWarmStart.KEPT

    def __post_init__(self) -> None:
        if isinstance(self.iter_limit, bool) or not isinstance(self.iter_limit, int):
            raise ValueError(f"iter_limit must be an integer >= 1, got {self.iter_limit!r}")
        if self.iter_limit < 1:
            raise ValueError(f"iter_limit must be an integer >= 1, got {self.iter_limit!r}")
        for name in ("primal_tol", "dual_tol"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be finite and > 0, got {value!r}")
        if not np.isfinite(self.eps_prox):
            raise ValueError(f"eps_prox must be finite, got {self.eps_prox!r}")
        if self.time_limit_s is not None and not (
            np.isfinite(self.time_limit_s) and self.time_limit_s > 0.0
        ):
            raise ValueError(f"time_limit_s must be None or > 0 s, got {self.time_limit_s!r}")
        if not isinstance(self.warm_start_mode, DAQPWarmStart):
            raise ValueError(
                f"warm_start_mode must be a DAQPWarmStart, got {self.warm_start_mode!r}"
            )

    # The solve chain's view of a solver's settings (as OSQPSettings'):
    @property
    def warm_start(self) -> bool:
        """Whether a solve starts from the last one's active set (not ``COLD``)."""
        return self.warm_start_mode is not DAQPWarmStart.COLD

    @property
    def cold_start_eps(self) -> None:
        """None: DAQP is exact, a solve without a warm start needs no tighter phase."""
        return None

    def daqp_settings(self) -> dict[str, float | int]:
        """DAQP's settings dict entries these set (``time_limit`` 0: none)."""
        return {
            "iter_limit": self.iter_limit,
            "primal_tol": self.primal_tol,
            "dual_tol": self.dual_tol,
            "eps_prox": self.eps_prox,
            "time_limit": 0.0 if self.time_limit_s is None else self.time_limit_s,
        }


class DAQPWorkspace:
    """A persistent ``daqp.Model`` of the condensed QP, with OSQPWorkspace's calls.

    Parameters
    ----------
    condensed : the condensing of the controller's layout (``relinearize`` is called here)
    q, lo, hi : the sparse QP's scaled vectors at construction
    a_data : the sparse QP's scaled values of A at construction (``layout.a_data()``)
    settings : the DAQP settings

    Raises
    ------
    ValueError : DAQP's setup fails (H not positive definite, inconsistent sizes)
    """

    status_map = DAQP_STATUS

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
        condensed.relinearize(a_data)
        self._model = daqp.Model()
        self._setup(*condensed.vectors(q, lo, hi))
        self._configure(lo)

    def _setup(self, f: FloatArray, upper: FloatArray, lower: FloatArray) -> None:
        """DAQP's setup on the condensed QP with its first vectors (f and the general
        bounds); an LDP workspace (:mod:`~mecanum_mpc.controllers.daqp_ldp_base`) sets up its
        LDP instead."""
        cqp = self.condensed
        flag, _ = self._model.setup(cqp.H, f, cqp.G, upper, lower)
        if flag < 0:
            raise ValueError(f"DAQP's setup of the condensed QP failed (exit flag {flag})")

    def _configure(self, lo: FloatArray) -> None:
        """After DAQP's setup: its settings from :attr:`settings`, no time limit, no pending
        matrices or working set; ``lo`` the lower voltage bounds the plan is recovered with."""
        self._settings = self._model.settings
        self._settings.update(self.settings.daqp_settings())
        self._model.settings = self._settings
        self._time_cap = self._settings["time_limit"]
        self._limit: tuple[float, float] | None = None  # (limit [s], when it was set)
        self._matrices = False  # the matrices changed since DAQP last got them
        self._sense: NDArray[np.int32] | None = None
        self._lo = lo

    def reset_rho(self) -> None:
        """The ``reset`` of OSQP's adapted ρ, here: forget the kept working set (the next
        solve starts cold), so a run does not depend on the one before."""
        self._sense = np.zeros(self.condensed.n_w + self.condensed.n_general, dtype=np.int32)

    def update(self, q: FloatArray, l: FloatArray, u: FloatArray, ax: FloatArray | None) -> None:  # noqa: E741
        """The sparse QP's new vectors (and values of A, a re-linearisation: condensed here);
        DAQP gets them at :meth:`solve`."""
        if ax is not None:
            self.condensed.relinearize(ax)
            self._matrices = True
        self.condensed.vectors(q, l, u)
        self._lo = l

    def keep_vectors(self) -> None:
        """Keep the last :meth:`update`'s vectors as the base of :meth:`update_initial_state`
        (the QP ``LinearMPC.prepare_next`` prepared)."""
        self.condensed.keep_base()

    def update_initial_state(self, q: FloatArray, l: FloatArray, u: FloatArray) -> None:  # noqa: E741
        """The kept vectors (:meth:`keep_vectors`) with only the initial state's rows of l
        (= u) new, q and the other rows as kept: f and the general bounds moved affinely by
        the initial state (``CondensedQP.shift_x0``)."""
        del q, u  # q is the kept one; the initial rows' l = u
        self.condensed.shift_x0(l)
        self._lo = l

    def set_time_limit(self, seconds: float) -> None:
        """What the next solve may take, counted from now (the update included) [s]."""
        self._limit = (seconds, time.perf_counter())

    def update_settings(self, **settings: float | int | bool) -> None:
        """``max_iter`` (DAQP's ``iter_limit``) or ``time_limit`` [s]; anything else (OSQP's
        tolerances, polishing) raises ``ValueError`` before any is set."""
        names = {"max_iter": "iter_limit", "time_limit": "time_limit"}
        unknown = sorted(set(settings) - set(names))
        if unknown:
            raise ValueError(f"the DAQP solver has no setting {', '.join(unknown)}")
        for name, value in settings.items():
            self._settings[names[name]] = value
        if "time_limit" in settings:
            self._time_cap = float(settings["time_limit"])
        self._model.settings = self._settings

    def warm_start(self, x: FloatArray | None, y: FloatArray) -> None:
        """Start from the active set of the sparse QP's duals y (``SHIFTED``), or keep DAQP's
        own working set (``KEPT``); zero duals (no plan) start cold in both modes."""
        del x  # an active-set method starts from a working set, not a point
        mode = self.settings.warm_start_mode
        if mode is DAQPWarmStart.SHIFTED or not y.any():  # ndarray.any: no wrapper (~2 µs)
            self._sense = self.condensed.active_set(y)
        elif mode is DAQPWarmStart.COLD:
            self.reset_rho()

    def solve(self) -> SolveOutcome:
        """Hand DAQP the data of the last :meth:`update` (and the warm start) and solve.

        An initial working set DAQP cannot factor (linearly dependent rows, exit −6) is
        dropped and the solve repeated cold."""
        cqp = self.condensed
        data: dict[str, NDArray] = {"f": cqp.f, "bupper": cqp.upper, "blower": cqp.lower}
        if self._matrices:
            data["H"], data["A"] = cqp.H, cqp.G
        x, flag, iterations, solve_time, lam = self._solve_daqp(data)
        z = cqp.primal(x, self._lo)
        y = cqp.inequality_duals(lam)
        return SolveOutcome(flag, iterations, solve_time, z, y)

    def _solve_daqp(
        self, data: dict[str, NDArray]
    ) -> tuple[FloatArray, int, int, float, FloatArray]:
        """DAQP's ``update`` with ``data`` (and the warm start) and its solve, repeated cold
        once if DAQP cannot factor the initial working set: (x, exit flag, iterations, solve
        time [s], λ)."""
        model, rows = self._model, data["bupper"].size
        if self._sense is not None:
            data["sense"] = self._sense
        if self.settings.warm_start_mode is DAQPWarmStart.COLD and "sense" not in data:
            data["sense"] = np.zeros(rows, dtype=np.int32)
        model.update(**data)
        self._matrices, self._sense = False, None
        self._apply_time_limit()
        x, _, flag, info = model.solve()
        iterations, solve_time = int(info["iterations"]), float(info["solve_time"])
        if flag == _OVERDETERMINED_INITIAL and "sense" in data:
            model.update(sense=np.zeros(rows, dtype=np.int32))
            self._apply_time_limit()
            x, _, flag, info = model.solve()
            iterations += int(info["iterations"])
            solve_time += float(info["solve_time"])
        return x, int(flag), iterations, solve_time, info["lam"]

    def _apply_time_limit(self) -> None:
        """DAQP's time limit: what the chain's limit leaves now, or the configured cap."""
        if self._limit is None:
            return
        seconds, since = self._limit
        left = max(seconds - (time.perf_counter() - since), MIN_SOLVER_TIME_S)
        if self._time_cap > 0.0:
            left = min(left, self._time_cap)
        self._settings["time_limit"] = left
        self._model.settings = {"time_limit": left}  # DAQP sets the keys given (~2 µs less)
