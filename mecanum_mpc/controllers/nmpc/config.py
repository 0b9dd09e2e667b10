"""Configuration of the nonlinear MPC: solver choice and settings (frozen, SI units).

See :mod:`mecanum_mpc.controllers.nmpc` for the controller that consumes them; the tuning
shared with the linearised MPC is :class:`~mecanum_mpc.controllers.tuning.MPCTuning`.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

from mecanum_mpc.controllers.daqp_workspace import DAQPSettings
from mecanum_mpc.controllers.discretization import Discretization
from mecanum_mpc.controllers.qp_solver import QPSolver
from mecanum_mpc.controllers.tuning import MPCTuning, TrackingMode
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.platform import Platform


class NMPCSolver(enum.Enum):
    """Which optimiser runs each step."""

    IPOPT = "ipopt"  # interior point to convergence, warm-started
    RTI = "rti"  # one Gauss–Newton SQP step per sample (OSQP)


@dataclass(frozen=True)
class IpoptSettings:
    """IPOPT options tuned for MPC (warm-started, small problems, a hard iteration cap).

    Attributes
    ----------
    max_iter : iteration cap; a capped solve falls back instead of stalling the loop
    tol : convergence tolerance (IPOPT's scaled NLP error)  [-]
    acceptable_tol : tolerance of an "acceptable" early exit (reported SOLVED_INACCURATE)  [-]
    acceptable_iter : consecutive acceptable iterates needed for that exit
    mu_init : initial barrier parameter; small because the warm start is near the optimum
    max_wall_time_s : wall-time cap per solve, ``None`` for none  [s]
    exact_hessian : exact Lagrangian Hessian (cheap on the SX collocation NLP); ``False`` uses
        L-BFGS, which measured ~20× slower here (many more iterations)
    """

    max_iter: int = 100
    tol: float = 1e-6
    acceptable_tol: float = 1e-4
    acceptable_iter: int = 15
    mu_init: float = 1e-3
    max_wall_time_s: float | None = None
    exact_hessian: bool = True

    def __post_init__(self) -> None:
        if isinstance(self.max_iter, bool) or not isinstance(self.max_iter, int):
            raise ValueError(f"max_iter must be an integer >= 0, got {self.max_iter!r}")
        if self.max_iter < 0:
            raise ValueError(f"max_iter must be an integer >= 0, got {self.max_iter!r}")
        for name in ("tol", "acceptable_tol", "mu_init"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be finite and > 0, got {value!r}")
        if self.max_wall_time_s is not None and not (
            np.isfinite(self.max_wall_time_s) and self.max_wall_time_s > 0.0
        ):
            raise ValueError(f"max_wall_time_s must be > 0 s or None, got {self.max_wall_time_s!r}")

    def options(self) -> dict[str, object]:
        """The ``nlpsol`` option dictionary."""
        opts: dict[str, object] = {
            "print_time": False,
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "ipopt.linear_solver": "mumps",  # the one shipped in the casadi wheel
            "ipopt.max_iter": self.max_iter,
            "ipopt.tol": self.tol,
            "ipopt.acceptable_tol": self.acceptable_tol,
            "ipopt.acceptable_iter": self.acceptable_iter,
            "ipopt.mu_init": self.mu_init,
            # Start from the shifted primal-dual solution and do not push it into the interior:
            # with the default push (1e-2) the warm start is thrown away.
            "ipopt.warm_start_init_point": "yes",
            "ipopt.warm_start_bound_push": 1e-6,
            "ipopt.warm_start_bound_frac": 1e-6,
            "ipopt.warm_start_slack_bound_push": 1e-6,
            "ipopt.warm_start_slack_bound_frac": 1e-6,
            "ipopt.warm_start_mult_bound_push": 1e-6,
            "ipopt.mu_strategy": "adaptive",
            "ipopt.hessian_approximation": "exact" if self.exact_hessian else "limited-memory",
            "error_on_fail": False,
        }
        if self.max_wall_time_s is not None:
            opts["ipopt.max_wall_time"] = self.max_wall_time_s
        return opts


@dataclass(frozen=True)
class RTISettings:
    """Real-time-iteration settings.

    Attributes
    ----------
    eps_abs, eps_rel : OSQP tolerances on the scaled QP  [-]
    qp_max_iter : OSQP iteration cap per QP (~14 µs per iteration on this problem). Most QPs
        converge in 10–30 iterations; when the voltages saturate ADMM can need ~10³, which
        would blow the sample time.
    accept_capped_qp : accept a QP stopped at ``qp_max_iter`` (reported SOLVED_INACCURATE) if
        the voltages it applies now are within ±U_max and their quasi-steady friction effort
        at the measured state and at the Radau-predicted end of the interval is within the
        bound (+0.02); otherwise MAX_ITER and the fallback. In the spirit of RTI: an inexact
        iterate that keeps the constraints of the step actually applied, refined next sample.
    initial_iterations : SQP iterations on the first step after ``reset`` (no warm start yet)
    qp_scaling : OSQP's Ruiz equilibration iterations. They re-run on every matrix update, i.e.
        every RTI step, ≈ 14 µs each on top of the ≈ 60 µs refactorisation (10, OSQP's
        default: ≈ 200 µs per update; 5: ≈ 130 µs). Measured on 1292 QPs recorded from the
        spin_translate, aggressive and raw-step loops, against the same QPs solved to 1e-9:
        5 and 10 need the same iterations (median 20) and stop with at most ≈ 0.1 V error in
        u_0; 1–3 stop up to 0.36 V off (8 QPs) and from rest a QP capped at 10 iterations is
        reported solved at a tenth of the traction it should use; 0 needs 50 % more
        iterations (the variables are physically scaled, rows and cost are not equilibrated).
    qp_adaptive_rho_interval : OSQP iterations between ρ updates (OSQP's default 50; 0 would
        derive it from the measured setup time, i.e. from the machine's load)
    qp_check_termination : OSQP iterations between termination checks
    qp_check_dualgap : also require OSQP's duality-gap test (OSQP ≥ 1.0 default) besides the
        primal and dual residuals. With it 127 of the 1292 recorded QPs hit ``qp_max_iter``
        (100), without it 59 (mean 21 instead of 29 iterations), and the solutions are no
        further from the exact ones (u_0 error median 1.3e-6 V, p95 0.025 V vs 0.041 V).
    qp_solver : ``OSQP`` (default: the sparse QP, every published number; the settings above)
        or ``DAQP``: the QP condensed and solved by DAQP's dual active set
        (:mod:`~mecanum_mpc.controllers.nmpc.rti_condensed`; shooting discretisations only)
    daqp : DAQP's settings for ``qp_solver=DAQP`` (its ``iter_limit`` is the per-QP cap;
        ``eps_abs``, ``eps_rel`` and the ``qp_*`` OSQP settings above do not apply)
    """

    eps_abs: float = 1e-4
    eps_rel: float = 1e-4
    qp_max_iter: int = 100
    accept_capped_qp: bool = True
    initial_iterations: int = 10
    qp_scaling: int = 5
    qp_adaptive_rho_interval: int = 50
    qp_check_termination: int = 10
    qp_check_dualgap: bool = False
    qp_solver: QPSolver = QPSolver.OSQP
    daqp: DAQPSettings = field(default_factory=DAQPSettings)

    def __post_init__(self) -> None:
        if not isinstance(self.qp_solver, QPSolver):
            raise ValueError(f"qp_solver must be a QPSolver, got {self.qp_solver!r}")
        if not isinstance(self.daqp, DAQPSettings):
            raise ValueError(f"daqp must be a DAQPSettings, got {self.daqp!r}")
        for name in ("eps_abs", "eps_rel"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be finite and > 0, got {value!r}")
        if not isinstance(self.qp_check_dualgap, bool):
            raise ValueError(f"qp_check_dualgap must be a bool, got {self.qp_check_dualgap!r}")
        minimum = {
            "qp_max_iter": 1,
            "initial_iterations": 1,
            "qp_scaling": 0,
            "qp_adaptive_rho_interval": 0,
            "qp_check_termination": 1,
        }
        for name, low in minimum.items():
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")


@dataclass(frozen=True)
class NMPCConfig:
    """Everything that defines a :class:`NonlinearMPC`.

    Attributes
    ----------
    params : the controller's platform: the paper's :class:`PlatformParams` (default) or any
        :class:`Platform` of n >= 3 Mecanum or omni wheels (n states 3 + n, n voltages)
    tuning : horizon, sample time, weights and constraints (shared with the linearised MPC)
    solver : IPOPT or RTI
    discretization : ``None`` picks the measured-fastest full-model scheme per solver
        (COLLOCATION for IPOPT, RADAU_SHOOTING for RTI). ``REDUCED_RK4`` (currents eliminated,
        3 states; ≈ 1.8 % coarser speed prediction after each voltage jump, see
        :mod:`~mecanum_mpc.controllers.discretization`) is only used when asked for.
    collocation_degree : Radau IIA stages per interval (order 2d − 1); 2 measured best (more
        stages do not improve the fast current, see the discretization module, and cost time)
    gyroscopic : include the body-frame gyroscopic terms in the model
    jit : compile the CasADi functions with the system C compiler (``gcc`` via CasADi's
        ``shell`` compiler); takes seconds to tens of seconds at construction
    jit_flags : compiler flags for ``jit``
    jit_cache : with ``jit`` and the RTI, compile the QP-data function once into
        ``jit_cache_dir`` and load it from there afterwards (keyed by a hash of its C code;
        ≈ 30 s the first time, ≈ 1 s after). IPOPT's JIT always compiles at construction.
    jit_cache_dir : the cache folder; ``None``: ``$MECANUM_MPC_JIT_CACHE``, else
        ``$XDG_CACHE_HOME/mecanum_mpc/jit`` (default ``~/.cache/mecanum_mpc/jit``)
    ipopt, rti : solver settings
    brake_time_constant_s, brake_effort_bound : :class:`SafeBrake` settings  [s], [-]
    strict : raise :class:`NMPCSolveError` instead of falling back
    internal_voltage_weight : ε in [0, 1], the share of the voltage weight r that prices the
        internal voltage components of a platform of n >= 4 wheels (torque combinations that
        move nothing; traction allocation, see :mod:`~mecanum_mpc.controllers.nmpc.friction`);
        no effect for n = 3  [-]
    track : what the cost tracks. ``VELOCITY`` (default: the paper's formulation, every
        published number) or ``POSE``: the world pose joins the OCP's state (exact planar
        kinematics) and its path-frame error the cost (``tuning.weights.position``,
        ``heading``); the controller then needs ``set_pose`` before each step
        (:class:`~mecanum_mpc.controllers.pose_tracking.PoseTrackingController` does that).
        Full-model discretisations only; the RTI needs equal along/cross position weights.
    """

    params: PlatformParams | Platform = field(default_factory=PlatformParams)
    tuning: MPCTuning = field(default_factory=MPCTuning)
    solver: NMPCSolver = NMPCSolver.IPOPT
    discretization: Discretization | None = None
    collocation_degree: int = 2
    gyroscopic: bool = True
    jit: bool = False
    jit_flags: tuple[str, ...] = ("-O2",)
    jit_cache: bool = True
    jit_cache_dir: str | None = None
    ipopt: IpoptSettings = field(default_factory=IpoptSettings)
    rti: RTISettings = field(default_factory=RTISettings)
    brake_time_constant_s: float = 0.3
    brake_effort_bound: float = 0.8
    strict: bool = False
    internal_voltage_weight: float = 0.01
    track: TrackingMode = TrackingMode.VELOCITY

    def __post_init__(self) -> None:
        checks = (
            ("params", PlatformParams | Platform),
            ("tuning", MPCTuning),
            ("solver", NMPCSolver),
            ("ipopt", IpoptSettings),
            ("rti", RTISettings),
            ("track", TrackingMode),
        )
        for name, kind in checks:
            if not isinstance(getattr(self, name), kind):
                label = " or ".join(k.__name__ for k in getattr(kind, "__args__", (kind,)))
                raise ValueError(f"{name} must be a {label}, got {getattr(self, name)!r}")
        share = self.internal_voltage_weight
        if isinstance(share, bool) or not (
            isinstance(share, int | float) and np.isfinite(share) and 0.0 <= share <= 1.0
        ):
            raise ValueError(f"internal_voltage_weight must lie in [0, 1], got {share!r}")
        if self.discretization is not None and not isinstance(self.discretization, Discretization):
            raise ValueError(
                f"discretization must be a Discretization or None, got {self.discretization!r}"
            )
        if not isinstance(self.jit_cache, bool):
            raise ValueError(f"jit_cache must be a bool, got {self.jit_cache!r}")
        if self.jit_cache_dir is not None and not (
            isinstance(self.jit_cache_dir, str) and self.jit_cache_dir
        ):
            raise ValueError(
                f"jit_cache_dir must be a non-empty path or None, got {self.jit_cache_dir!r}"
            )
        if self.track is TrackingMode.POSE:
            self._check_pose_mode()
        if (
            self.solver is NMPCSolver.RTI
            and self.rti.qp_solver is QPSolver.DAQP
            and self.resolved_discretization is Discretization.COLLOCATION
        ):
            raise ValueError("the RTI's DAQP solver (condensed QP) needs a shooting discretisation")
        degree = self.collocation_degree
        if isinstance(degree, bool) or not isinstance(degree, int) or not 1 <= degree <= 9:
            raise ValueError(f"collocation_degree must be an integer in 1..9, got {degree!r}")

    def _check_pose_mode(self) -> None:
        if self.resolved_discretization is Discretization.REDUCED_RK4:
            raise ValueError("track=POSE needs a full-model discretisation, not REDUCED_RK4")
        along, cross = self.tuning.weights.position
        if self.solver is NMPCSolver.RTI and along != cross:
            raise ValueError(
                "track=POSE with the RTI needs equal along/cross position weights (its "
                f"Gauss–Newton Hessian is built once), got {self.tuning.weights.position!r}"
            )

    @property
    def resolved_discretization(self) -> Discretization:
        """The discretisation actually used."""
        if self.discretization is not None:
            return self.discretization
        if self.solver is NMPCSolver.RTI:
            return Discretization.RADAU_SHOOTING
        return Discretization.COLLOCATION
