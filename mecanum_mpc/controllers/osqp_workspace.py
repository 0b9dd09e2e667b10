"""OSQP settings and the OSQP workspace of the linearised MPC (built once, updated per step)."""

from __future__ import annotations

import enum
import itertools
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import osqp
from numpy.typing import NDArray

from mecanum_mpc.controllers.base import SolverStatus

FloatArray = NDArray[np.float64]


class ColdStart(enum.Enum):
    """Start of a solve without a shifted plan (the first after construction or ``reset``)."""

    PLAIN = "plain"  # the measured state and the last voltage held, zero duals
    EQUALITY_QP = "equality_qp"  # optimum of the QP with its equality rows only (lmpc.eqp_start)


@dataclass(frozen=True)
class OSQPSettings:
    """OSQP settings of the linearised MPC (see the osqp documentation for each).

    Defaults, measured on closed loops of the figure-eight and aggressive references at N = 25:
    eps 1e-4 absolute / 1e-3 relative (~0.1 % of the velocity and friction-effort scales; the
    loosest setting tried, 2e-3/3e-3, saved < 1 iteration) converges in 5–55 iterations from the
    shifted warm start (median 5, mean 7, p99 30–45; median 10 before the warm start got the
    measured x_0 and a model-consistent tail, see ``SolveChain._warm_start``); the iteration cap
    bounds the worst case (a capped solve falls back, it does not stall); polishing is off (a
    second factorisation, not needed at this accuracy); adaptive ρ every 25 iterations (a fixed
    interval, so runs are deterministic; a ρ update refactorises; ρ 0.03/0.3, intervals 15/50,
    α 1.4/1.8 and σ 1e-4 were no better); termination checked every 5 iterations (checked
    every iteration, 37 % of the solves converge after 1 iteration and 64 % within 5, but a
    check costs a residual evaluation, ~12 µs, as much as an iteration: intervals 1, 2, 3 and 6
    were slower). One pass of OSQP's Ruiz equilibration (``scaling=1``) on top of the
    controller's physical scaling: OSQP re-runs it on every update of A, ~13 µs per pass on
    top of ~70 µs for the refactorisation at N = 25; one pass gave the same iteration counts as
    ten (mean 10.3 vs 10.1, p99 32 vs 35) for an update of ~87 instead of ~200 µs; none
    (``scaling=0``) took more iterations (mean 13.1) and leaves the slack column, scaled by
    1/l1, badly conditioned, so the controller then keeps the physical slack (see
    :mod:`.lmpc.qp_layout`). The duality-gap test (``check_dualgap``) gave a slightly lower mean but
    a longer tail (p99 31 vs 25 iterations) and is off.

    The tolerances are relative to the QP as the controller scales it, whose slack column is
    scaled so that the L1 price no longer dominates ‖q‖∞ (see :mod:`.lmpc.qp_layout`); before that,
    the relative dual tolerance was ~1 and the solves stopped up to ~0.6 V from the optimum
    under model mismatch (now ~2e-3 V). Accurate solves cost iterations when the friction
    bound is active: on the aggressive reference p99 75 instead of 30 iterations with the old
    warm start (45–55 with the current one). A solve without a warm start (the first after
    ``reset``) runs to ``cold_start_eps`` = 1e-6: at the default tolerance the first voltage was
    ~0.03 V (slack scaled) and ~2–3 V (slack unscaled) off the optimum; 1e-6 costs ~100–500
    iterations (1–6 ms at N = 25), once per ``reset``.
    With ``cold_start`` = ``EQUALITY_QP`` (the default) that solve starts at the optimum of
    the equality-constrained QP: with no bound active that is the optimum (5 iterations);
    with an active bound OSQP runs at the default tolerance with polishing (~45–120
    iterations on the references measured) and goes on to 1e-6 only when polishing fails.

    Attributes
    ----------
    eps_abs, eps_rel : termination tolerances  [-]
    max_iter : iteration cap  [-]
    polishing : solution polishing
    adaptive_rho : adapt the ADMM penalty
    adaptive_rho_interval : iterations between ρ updates  [-]
    check_termination : iterations between termination checks  [-]
    rho, sigma, alpha : ADMM parameters  [-]
    scaling : Ruiz equilibration iterations  [-]
    time_limit_s : OSQP time limit, None for none  [s]
    warm_start : warm-start from the shifted previous solution
    check_dualgap : also require OSQP's duality-gap criterion
    cold_start_eps : tolerance (eps_abs = eps_rel, or the default if tighter) of a solve
        without a warm start (first step, after ``reset``); None: the default tolerance  [-]
    cold_start_max_iter : iteration cap of such a solve (the larger of it and max_iter)  [-]
    cold_start : the start of such a solve (:class:`ColdStart`)
    """

    eps_abs: float = 1e-4
    eps_rel: float = 1e-3
    max_iter: int = 400
    polishing: bool = False
    adaptive_rho: bool = True
    adaptive_rho_interval: int = 25
    check_termination: int = 5
    rho: float = 0.1
    sigma: float = 1e-6
    alpha: float = 1.6
    scaling: int = 1
    time_limit_s: float | None = None
    warm_start: bool = True
    check_dualgap: bool = False
    cold_start_eps: float | None = 1e-6
    cold_start_max_iter: int = 4000
    cold_start: ColdStart = ColdStart.EQUALITY_QP

    def __post_init__(self) -> None:
        for name in ("eps_abs", "eps_rel", "rho", "sigma"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be finite and > 0, got {value!r}")
        if self.cold_start_eps is not None and not (
            np.isfinite(self.cold_start_eps) and self.cold_start_eps > 0.0
        ):
            raise ValueError(f"cold_start_eps must be None or > 0, got {self.cold_start_eps!r}")
        if not isinstance(self.cold_start, ColdStart):
            raise ValueError(f"cold_start must be a ColdStart, got {self.cold_start!r}")
        if not (np.isfinite(self.alpha) and 0.0 < self.alpha < 2.0):
            raise ValueError(f"alpha must lie in (0, 2), got {self.alpha!r}")
        for name in (
            "max_iter",
            "adaptive_rho_interval",
            "check_termination",
            "scaling",
            "cold_start_max_iter",
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"{name} must be an integer >= 0, got {value!r}")
        if self.max_iter < 1:
            raise ValueError(f"max_iter must be >= 1, got {self.max_iter!r}")
        if self.time_limit_s is not None and not (
            np.isfinite(self.time_limit_s) and self.time_limit_s > 0.0
        ):
            raise ValueError(f"time_limit_s must be None or > 0 s, got {self.time_limit_s!r}")

    def osqp_kwargs(self) -> dict[str, float | int | bool]:
        """Keyword arguments for ``osqp.OSQP.setup``."""
        kwargs: dict[str, float | int | bool] = {
            "eps_abs": self.eps_abs,
            "eps_rel": self.eps_rel,
            "max_iter": self.max_iter,
            "polishing": self.polishing,
            "adaptive_rho": self.adaptive_rho,
            "adaptive_rho_interval": self.adaptive_rho_interval,
            "check_termination": self.check_termination,
            "rho": self.rho,
            "sigma": self.sigma,
            "alpha": self.alpha,
            "scaling": self.scaling,
            "warm_starting": self.warm_start,
            "check_dualgap": self.check_dualgap,
            "verbose": False,
        }
        if self.time_limit_s is not None:
            kwargs["time_limit"] = self.time_limit_s
        return kwargs


# Versions guard ---------------------------------------------------------------------------
OSQP_SUPPORTED = ((1, 0), (2, 0))
"""[lowest, first unsupported) osqp-python versions: the 1.x API (``OSQP().setup/update/
warm_start/solve``, ``osqp.SolverStatus``); pyproject.toml pins the same range."""

RAW_PATH_VERSIONS = ((1, 0), (1, 2))
"""[lowest, first unverified) versions whose private compiled solver (``OSQP._solver``) the fast
path calls. It is private API and may change in any release: versions outside this range
use the public API (the same results, ~50 µs more per step) until checked and added here."""


def osqp_version(module: object = osqp) -> tuple[int, ...]:
    """``module.__version__`` as numbers (``"1.1.3"`` → (1, 1, 3)); () when unreadable."""
    text = str(getattr(module, "__version__", ""))
    parts = []
    for piece in text.split("."):
        digits = "".join(itertools.takewhile(str.isdigit, piece))
        if not digits:
            break
        parts.append(int(digits))
    return tuple(parts)


def check_osqp(module: object = osqp) -> None:
    """Raise ImportError, naming the versions, unless ``module`` is an osqp-python this
    module supports (:data:`OSQP_SUPPORTED`, with the attributes it relies on)."""
    version = osqp_version(module)
    low, high = OSQP_SUPPORTED
    missing = [name for name in ("OSQP", "SolverStatus") if not hasattr(module, name)]
    if not (low <= version < high) or missing:
        found = getattr(module, "__version__", "unknown")
        lacking = f", lacking osqp.{', osqp.'.join(missing)}" if missing else ""
        raise ImportError(
            f"mecanum_mpc needs osqp >= {'.'.join(map(str, low))}, < {'.'.join(map(str, high))} "
            f"(found {found}{lacking}): pip install 'osqp>=1.0,<2'"
        )


def _raw_solver(solver: object, version: tuple[int, ...]) -> object | None:
    """The private compiled solver of ``solver`` if the fast path may use it, else None."""
    low, high = RAW_PATH_VERSIONS
    raw = getattr(solver, "_solver", None)
    needed = ("update_data_vec", "update_data_mat", "warm_start", "solve", "info", "solution")
    if not (low <= version < high) or raw is None or not all(hasattr(raw, a) for a in needed):
        return None
    return raw


check_osqp()

_OSQP_DEFAULT_RHO = 0.1
"""OSQP's ρ when the settings give none (the osqp documentation's default)."""

STATUS_MAP: dict[osqp.SolverStatus, SolverStatus] = {
    # Statuses not listed (non-convex, interrupted, unsolved) map to NUMERICAL_ERROR.
    osqp.SolverStatus.OSQP_SOLVED: SolverStatus.SOLVED,
    osqp.SolverStatus.OSQP_SOLVED_INACCURATE: SolverStatus.SOLVED_INACCURATE,
    osqp.SolverStatus.OSQP_MAX_ITER_REACHED: SolverStatus.MAX_ITER,
    osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE: SolverStatus.INFEASIBLE,
    osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE_INACCURATE: SolverStatus.INFEASIBLE,
    osqp.SolverStatus.OSQP_DUAL_INFEASIBLE: SolverStatus.INFEASIBLE,
    osqp.SolverStatus.OSQP_DUAL_INFEASIBLE_INACCURATE: SolverStatus.INFEASIBLE,
    osqp.SolverStatus.OSQP_TIME_LIMIT_REACHED: SolverStatus.TIME_LIMIT,
}


class SolveOutcome(NamedTuple):
    """One OSQP solve: raw status, iterations, OSQP's own solve time [s], primal and dual;
    ``polished``: OSQP's solution polishing ran and succeeded (x, y are the polished ones).

    An immutable record built every step (a named tuple: ~1 µs less than a frozen dataclass).
    """

    status: osqp.SolverStatus
    iterations: int
    solve_time_s: float
    x: FloatArray
    y: FloatArray
    polished: bool = False


class OSQPWorkspace:
    """An OSQP workspace set up once; per step only vectors/values are updated.

    The per-step calls go straight to the compiled solver object of osqp-python 1.x
    (``OSQP._solver``) when it is there: the Python wrapper re-clips every bound vector, builds
    derivative caches and result namespaces, ~50 µs per step that this path avoids. Bounds
    passed here must already lie within ±``infinity``. Only on the verified versions
    (:data:`RAW_PATH_VERSIONS`) and when the attributes are there; otherwise the public API
    is used.
    """

    def __init__(self, P, q, A, l, u, settings: dict) -> None:  # noqa: E741
        self._osqp = osqp.OSQP()
        self._osqp.setup(P, q, A, l, u, **settings)
        self._raw = _raw_solver(self._osqp, osqp_version())
        has_settings = self._raw is not None and hasattr(self._raw, "get_settings")
        self._settings = self._raw.get_settings() if has_settings else None
        self.infinity = float(self._osqp.constant("OSQP_INFTY"))
        self._rho = float(settings.get("rho", _OSQP_DEFAULT_RHO))

    def reset_rho(self) -> None:
        """Set the ADMM penalty ρ back to its value at setup (one refactorisation, ~0.1 ms).

        With ``adaptive_rho`` OSQP keeps the ρ its last solves adapted to, across data
        updates and warm starts; a controller's ``reset`` calls this so that what it solves
        after the reset does not depend on what it solved before (measured on the RTI: a step
        after reset differed by ~1e-5 V with the ρ of an earlier run, ~1e-14 V with this).
        """
        if self._raw is not None:
            self._raw.update_rho(self._rho)
        else:
            self._osqp.update_settings(rho=self._rho)

    def set_rho(self, rho: float) -> None:
        """Set the ADMM penalty ρ (> 0) for the next solves (one refactorisation, ~0.1 ms)."""
        if self._raw is not None:
            self._raw.update_rho(rho)
        else:
            self._osqp.update_settings(rho=rho)

    @property
    def rho(self) -> float:
        """The ADMM penalty ρ the next solve starts from (as adapted by the last solves)."""
        if self._raw is not None and hasattr(self._raw, "get_settings"):
            return float(self._raw.get_settings().rho)
        return float(self._osqp.settings.rho)

    def update(self, q: FloatArray, l: FloatArray, u: FloatArray, ax: FloatArray | None) -> None:  # noqa: E741
        if self._raw is None:
            if ax is None:
                self._osqp.update(q=q, l=l, u=u)
            else:
                self._osqp.update(q=q, l=l, u=u, Ax=ax)
            return
        self._raw.update_data_vec(q=q, l=l, u=u)
        if ax is not None:
            self._raw.update_data_mat(P_x=None, P_i=None, A_x=ax, A_i=None)

    def keep_vectors(self) -> None:
        """Nothing to keep: OSQP holds the vectors of the last :meth:`update` (the QP
        ``LinearMPC.prepare_next`` prepared), the base of :meth:`update_initial_state`."""

    def update_initial_state(self, q: FloatArray, l: FloatArray, u: FloatArray) -> None:  # noqa: E741
        """The vectors of a QP whose A OSQP holds and whose q and bounds are those of the last
        :meth:`update` but for the initial state's rows of l, u (the sparse QP's only x_0
        terms): q, l, u again (without q OSQP's solve moves by ~1e-10 V on the same data,
        measured on osqp 1.1.3; with it, it is bit-identical to :meth:`update`)."""
        self.update(q, l, u, None)

    def set_time_limit(self, seconds: float) -> None:
        """OSQP's ``time_limit`` for the next solves [s] (> 0).

        OSQP counts the data updates since the last solve (a matrix update refactorises) and
        the solve itself against it. Through the compiled object this costs ~0.4 µs (the
        wrapper's ``update_settings`` ~10 µs), so it can be set every step.
        """
        if self._settings is None:
            self._osqp.update_settings(time_limit=seconds)
            return
        self._settings.time_limit = seconds
        self._raw.update_settings(self._settings)

    def update_settings(self, **settings: float | int | bool) -> None:
        """Change the settings OSQP allows to change after setup (e.g. ``max_iter``).

        Through the compiled object when there is one: the wrapper's ``update_settings``
        re-sends its own copy of every setting, which resets a ``time_limit`` set by
        :meth:`set_time_limit` to the one given at setup.
        """
        if self._settings is None:
            self._osqp.update_settings(**settings)
            return
        for name, value in settings.items():
            setattr(self._settings, name, value)
        self._raw.update_settings(self._settings)

    def warm_start(self, x: FloatArray, y: FloatArray) -> None:
        if self._raw is None:
            self._osqp.warm_start(x=x, y=y)
        else:
            self._raw.warm_start(x, y)

    def solve(self) -> SolveOutcome:
        if self._raw is None:
            res = self._osqp.solve(raise_error=False)
            info, x, y = res.info, res.x, res.y
        else:
            self._raw.solve()
            info, sol = self._raw.info, self._raw.solution
            # Each read of the compiled solution's x, y returns a new array, a copy of the C
            # solution that later solves leave alone (checked on osqp 1.1.3): no second copy.
            x, y = sol.x, sol.y
            if x.dtype == np.float64 and y.dtype == np.float64:
                return SolveOutcome(
                    info.status_val,
                    int(info.iter),
                    float(info.solve_time),
                    x,
                    y,
                    int(getattr(info, "status_polish", 0)) == 1,
                )
        return SolveOutcome(
            status=info.status_val,
            iterations=int(info.iter),
            solve_time_s=float(info.solve_time),
            x=np.array(x, dtype=float),
            y=np.array(y, dtype=float),
            polished=int(getattr(info, "status_polish", 0)) == 1,
        )
