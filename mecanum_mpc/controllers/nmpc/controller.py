"""Nonlinear MPC on the full CasADi model of any platform: IPOPT or a real-time iteration.

Platforms. ``NMPCConfig.params`` is the paper's :class:`~mecanum_mpc.params.PlatformParams`
(6 states (φ, i), 3 voltages; its numbers as published) or any
:class:`~mecanum_mpc.platform.Platform` of n >= 3 Mecanum or omni wheels: the model's state
x = (q̇, i) of size 3 + n (q̇ = ν for n >= 4), n voltages, n load torques, sizes from the
model. The measured motor speeds enter as K⁺·φ for n >= 4 (least squares over the rolling
constraints). Friction rows per wheel, with the load-transfer bound |F_i| <= μ_i·N_i(a) as
linear rows when the CG is above the floor; for n >= 4 the internal voltage components
(torques that move nothing) are priced lightly so that the optimiser allocates traction (see
:mod:`~mecanum_mpc.controllers.nmpc.friction`).

The optimal-control problem is the linearised MPC's (same :class:`MPCTuning`, same cost, same
constraint semantics), but on the nonlinear model with its gyroscopic terms and the nonlinear
friction-effort expressions, discretised by Radau IIA collocation so that the stiff electrical
pole is handled (see :mod:`~mecanum_mpc.controllers.nmpc.transcription`). Cost, with e_k the
body-velocity error K⁻¹·φ_k − u*_ref,k (ν_k − u*_ref,k for n >= 4) and u_ff,k the feed-forward
voltage of the reference's velocity and acceleration (``model.inverse_dynamics``)::

    Σ_{k=1}^{N−1} e_kᵀ·Q_v·e_k + Σ_{k=0}^{N−1} [r·|u_k − u_ff,k|² + ρ·|u_k − u_{k−1}|²]
      + (x_N − x_ss,N)ᵀ·P_f·(x_N − x_ss,N) + Σ (l1·s + l2·s²)

P_f the discrete Riccati matrix of the model linearised at rest (``terminal_riccati``; else the
stage term at N). Constraints: |u| <= U_max as variable bounds (hard), friction efforts at the
quasi-steady current at both ends of every interval (soft with slacks and the exact L1 penalty,
or hard), optional current and voltage-rate limits (hard).

Solvers (:class:`NMPCSolver`):

- ``IPOPT``: interior point on the direct-collocation NLP, built once with the measured state,
  reference preview and previous voltages as parameters; warm-started in primal and dual
  variables from the shifted previous solution (see :class:`IpoptSettings` for the options).
- ``RTI``: one Gauss–Newton SQP step per sample on the Radau multiple-shooting NLP, QPs by
  OSQP (:mod:`~mecanum_mpc.controllers.nmpc.rti`). A QP stopped at its iteration cap is used only
  if the model check below passes for the voltages it applies (see :class:`RTISettings`).
  Chosen over CasADi's ``sqpmethod`` with ``max_iter=1`` because it measured 3–4× faster on
  this problem already in its first version (N = 25: ≈ 1.4 ms vs ≈ 5 ms median per step with
  ``qrqp`` or ``osqp``; the ``hpipm`` plugin rejects the NLP's structure, as does
  ``fatrop``'s structure detection): the cost is linear least squares, so Gauss–Newton is
  exact for it and its Hessian constant, the QP data come from one function in a fixed
  pattern, and OSQP's update/warm-start path avoids ``nlpsol``'s per-call setup. Now
  ≈ 0.85 ms median per step (QP data by a batched implicit step and an SX function, OSQP
  tuned for a matrix update every step; the breakdown is in the rti module). With
  ``jit=True`` the QP-data function is compiled (≈ 0.65 ms median; ≈ 30–40 s to compile,
  once per machine with ``jit_cache``, then ≈ 0.4 s to load).

Pose tracking (``NMPCConfig.track = TrackingMode.POSE``, issue 14). The world pose (X, Y, θ)
joins every node's state with the exact planar kinematics of the body velocity, integrated by
the same Radau IIA scheme (:mod:`~mecanum_mpc.controllers.nmpc.pose_state`), and the cost
gains W_p on the pose error in the reference's path frame for k = 1..N
(``TrackingWeights.position``, ``heading``). :meth:`NonlinearMPC.set_pose` gives the current
pose before each step (:class:`~mecanum_mpc.controllers.pose_tracking.PoseTrackingController`
does it from the pose estimator); the preview must carry the reference's poses. The velocity
mode's NLP is unchanged (the paper robot's voltages are identical to the last bit).

Disturbance and traction. :meth:`NonlinearMPC.set_load_torque` sets load torques M_w at the
wheels (eq. 21), held over the horizon; :meth:`NonlinearMPC.set_traction` the friction
coefficient μ_i assumed under each wheel. Both are NLP parameters (see
:class:`~mecanum_mpc.controllers.nmpc.transcription.TrackingOCP`), so the NLP and the RTI's
QP-data function are built once and a new value only changes the parameter vector.

Failures and the step budget (one implementation with the LMPC,
:mod:`~mecanum_mpc.controllers.fallback`). An accurate solve is applied. An inaccurate one
(IPOPT's acceptable level), a capped one (iteration cap, or the step budget: IPOPT's
``max_wall_time`` and the RTI's QP time limit are what the budget
(:attr:`MPCTuning.step_budget`) leaves, less a reserve) is applied only if its first input
passes the model check from the measured state (|u| <= U_max, a converged Radau step, the
friction bound + 0.02 where the problem constrains it); a capped one then counts as a fallback
(``CAPPED_SOLVE``), except a capped RTI QP with ``accept_capped_qp`` (the RTI's own inexact
step). Otherwise the next input of the last accepted plan, if it passes the same check; else
:class:`~mecanum_mpc.controllers.fallback.SafeBrake`. A capped iterate that fails its check
is still the next warm start (so a budget that stops IPOPT's cold start does not stop every
step after it). The RTI's initial sweeps after ``reset`` stop when another would overrun the
budget. Step 0 is prepared before the clock starts (:meth:`NonlinearMPC.prepare`, called by
the closed loop after ``reset``): IPOPT's cold solve and the RTI's initial sweeps are done
there, and step 0 reuses them (the same parameters) or warm-starts from them. IPOPT checks its
wall time only between iterations, and the part of a call before its first iteration check
(CasADi's call, IPOPT's initialisation, the first evaluations and factorisation) cannot be
stopped at all: its budget is not a hard bound; a stopped solve is a counted fallback
(``TIME_LIMIT``). ``reset`` also sets the RTI's OSQP ρ back, so a run does not depend on the
one before. The voltages are clipped to ±U_max as the last guard; ``planned_voltages`` is the
output before it. Fallbacks and statuses are counted; with ``strict=True`` a failure raises
:class:`NMPCSolveError` instead. A setting whose warm-up steps overrun the budget warns
(:class:`~mecanum_mpc.controllers.budget.RealTimeWarning`).
"""

from __future__ import annotations

import math
import tempfile
import time
from dataclasses import replace

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from mecanum_mpc.casadi_lock import builds_casadi
from mecanum_mpc.controllers.base import ControlResult, FallbackKind, SolverStatus
from mecanum_mpc.controllers.budget import PREPARE_LIMIT_S, StepBudget
from mecanum_mpc.controllers.disturbance import validate_load_torque, validate_traction
from mecanum_mpc.controllers.fallback import CheckedFallback, InputCheck, SafeBrake
from mecanum_mpc.controllers.nmpc.config import (
    IpoptSettings,
    NMPCConfig,
    NMPCSolver,
    RTISettings,
)
from mecanum_mpc.controllers.nmpc.jit_cache import default_jit_cache_dir
from mecanum_mpc.controllers.nmpc.pose_state import unwrap_onto, validate_pose
from mecanum_mpc.controllers.nmpc.rti import RealTimeIteration
from mecanum_mpc.controllers.nmpc.solvers import (
    _Solution,
    build_ipopt,
    solve_ipopt,
    terminal_riccati_weight,
)
from mecanum_mpc.controllers.nmpc.transcription import TrackingOCP
from mecanum_mpc.controllers.supervision import MeasurementSupervisor, supervised
from mecanum_mpc.controllers.tuning import TrackingMode
from mecanum_mpc.model import Coordinates, PlatformModel
from mecanum_mpc.signals import Measurement, ReferencePreview

FloatArray = NDArray[np.float64]

__all__ = [
    "IpoptSettings",
    "NMPCConfig",
    "NMPCSolveError",
    "NMPCSolver",
    "NonlinearMPC",
    "RTISettings",
    "terminal_riccati_weight",
]

# Statuses whose iterate is used only after the model check: low accuracy, or stopped by a cap.
_CHECKED = (SolverStatus.SOLVED_INACCURATE, SolverStatus.MAX_ITER, SolverStatus.TIME_LIMIT)
_CAPPED = (SolverStatus.MAX_ITER, SolverStatus.TIME_LIMIT)
# Share of the step budget kept back from the solver [-]: IPOPT checks its wall time once per
# iteration (≈ 0.5–2 ms here), so its reserve covers one iteration and CasADi's return; the
# RTI's covers the model check and the result after the QP.
_IPOPT_RESERVE = 0.3
_RTI_RESERVE = 0.15
# An SQP step this small (∞-norm in the scaled variables: voltages/U_max, states/scale) ends
# the initial sweeps after ``reset``: ≈ 24 mV. The sweeps contract by ≈ 3.5 each (their QPs
# are inexact ADMM solves warm-started at Δ = 0), so this is reached after ≈ 4 instead of 10,
# and every later RTI step refines the plan further anyway.
_SQP_CONVERGED_STEP = 1e-3


class NMPCSolveError(RuntimeError):
    """Raised by a ``strict`` controller when the solver returns no acceptable plan."""


class NonlinearMPC:
    """Nonlinear MPC implementing the :class:`~mecanum_mpc.controllers.base.Controller` protocol.

    Parameters
    ----------
    config : the problem and solver description; everything heavy (NLP, IPOPT instance, RTI
        function and OSQP workspace) is built here, once.

    Attributes
    ----------
    sample_time_s, horizon : dt [s] and N
    ocp : the transcribed NLP
    status_counts : statuses since ``reset``
    """

    @builds_casadi
    def __init__(self, config: NMPCConfig) -> None:
        if not isinstance(config, NMPCConfig):
            raise ValueError(f"config must be an NMPCConfig, got {config!r}")
        self.config = config
        self.sample_time_s = config.tuning.sample_time_s
        self.horizon = config.tuning.horizon
        self.model = PlatformModel(config.params, gyroscopic=config.gyroscopic)
        self.n_wheels = self.model.n_wheels
        terminal = (
            terminal_riccati_weight(self.model, config.tuning, config.internal_voltage_weight)
            if config.tuning.weights.terminal_riccati
            else None
        )
        self.ocp = TrackingOCP(
            self.model,
            config.tuning,
            config.resolved_discretization,
            config.collocation_degree,
            terminal,
            config.internal_voltage_weight,
            pose=config.track is TrackingMode.POSE,
        )
        self._mu_nominal = np.full(self.n_wheels, self.ocp.friction.mu_nominal)
        # Measured channels (φ, i) -> the model's state: (K⁺·φ, i) for n >= 4 (least squares;
        # the rolling constraints make it exact for rigid motion), the identity for n = 3.
        motor = self.model.coordinates is Coordinates.MOTOR_SPEEDS
        self._speeds_to_state = None if motor else np.linalg.pinv(self.model.speed_matrix)
        # Compiler scratch files live (and die) with the controller, never in the cwd.
        self._jit_tmp = (
            tempfile.TemporaryDirectory(prefix="mecanum_nmpc_jit_") if config.jit else None
        )
        self._jit_dir = None if self._jit_tmp is None else self._jit_tmp.name
        self._ipopt: ca.Function | None = None
        self._ipopt_prepare: ca.Function | None = None  # prepare's, without the step's cap
        self._rti: RealTimeIteration | None = None
        budget = config.tuning.step_budget
        reserve = _IPOPT_RESERVE if config.solver is NMPCSolver.IPOPT else _RTI_RESERVE
        self.budget = StepBudget(budget, reserve * budget, self.name)
        if config.solver is NMPCSolver.IPOPT:
            self._ipopt = self._build_ipopt()
        else:
            self._rti = RealTimeIteration(
                self.ocp,
                eps_abs=config.rti.eps_abs,
                eps_rel=config.rti.eps_rel,
                max_iter=config.rti.qp_max_iter,
                scaling=config.rti.qp_scaling,
                adaptive_rho_interval=config.rti.qp_adaptive_rho_interval,
                check_termination=config.rti.qp_check_termination,
                check_dualgap=config.rti.qp_check_dualgap,
                jit=config.jit,
                jit_flags=config.jit_flags,
                jit_directory=self._jit_dir,
                jit_cache_dir=(config.jit_cache_dir or default_jit_cache_dir())
                if config.jit_cache
                else None,
            )
        self._brake = SafeBrake(
            self.model,
            time_constant_s=config.brake_time_constant_s,
            effort_bound=config.brake_effort_bound,
        )
        self._u_max = self.model.supply_voltage_v
        cons = config.tuning.constraints
        self._fallback = CheckedFallback(
            InputCheck(
                self.model,
                self.sample_time_s,
                cons,
                friction_constrained=cons.friction_limit,
            ),
            self._brake,
        )
        # Lost samples and sensor faults are handled before the NLP sees them (supervision).
        tuning = config.tuning
        self.supervisor = MeasurementSupervisor(self.model, self.sample_time_s, tuning.supervision)
        self.reset()
        self._prepare()

    def _prepare(self) -> None:
        """One solve at rest at construction, so that no step pays for first-use costs.

        OSQP counts its setup time against the time limit of the first QP after ``setup``
        (the RTI's first real QP would stop at 0 iterations), and the first IPOPT call and
        the first pass through the per-step code are slower than the later ones.
        """
        n, zero, u0 = self.horizon, np.zeros(self.ocp.n_full), np.zeros(self.n_wheels)
        p = self.ocp.parameters(zero, np.zeros((n + 1, 3)), np.zeros((n, 3)), u0, u0)
        guess = self.ocp.initial_guess(zero, u0)
        if self._rti is not None:
            self._rti.iterate(guess, p, None, time_limit_s=60.0)
        else:
            self._solve_ipopt(guess, p)

    def _build_ipopt(self) -> ca.Function:
        # The step budget caps IPOPT's wall time (a fixed option: the work before the solve
        # is a parameter vector, ≈ 20 µs); a configured cap, if tighter, wins.
        wall = self.budget.budget_s - self.budget.reserve_s
        return build_ipopt(self.ocp, self.config, wall, self._jit_dir)

    @property
    def name(self) -> str:
        """Label for logs and tables, e.g. ``NMPC-RTI`` or ``NMPC-IPOPT-JIT``."""
        suffix = "-JIT" if self.config.jit else ""
        return f"NMPC-{self.config.solver.name}{suffix}"

    # Controller protocol ------------------------------------------------------------------
    def reset(self) -> None:
        """Forget warm starts, the stored plan, the previous voltages and all counters; the load
        torques back to zero and the traction back to the platform's μ."""
        self._w_guess: FloatArray | None = None
        self._lam_w: FloatArray | None = None
        self._lam_g: FloatArray | None = None
        self._plan: FloatArray | None = None
        self._plan_age = 0
        self._u_prev = np.zeros(self.n_wheels)
        self._w = np.zeros(self.n_wheels)
        self.set_traction(None)
        self.fallback_count = 0
        self.status_counts: dict[SolverStatus, int] = dict.fromkeys(SolverStatus, 0)
        self.budget.reset()
        self.supervisor.reset()
        if self._rti is not None:
            self._rti.reset()  # OSQP's adapted ρ: a run does not depend on the one before
        self._pose: FloatArray | None = None
        self._ref_heading: float | None = None
        # prepare's NLP parameters and solution, for step 0 if its parameters are the same.
        self._prepared: tuple[FloatArray, _Solution] | None = None

    @property
    def tracks_pose(self) -> bool:
        """Whether the OCP tracks the pose (``config.track`` is POSE): needs ``set_pose``."""
        return self.ocp.pose

    def set_pose(self, pose: ArrayLike) -> None:
        """Set the robot's current world pose (X, Y, θ) for the next step (pose tracking).

        ``reset()`` forgets it; a pose-tracking step without one raises.

        Parameters
        ----------
        pose : shape (3,)  [m, m, rad], any branch of θ

        Raises
        ------
        ValueError : not 3 finite numbers, or the controller does not track the pose
        """
        value = validate_pose(pose)
        if not self.ocp.pose:
            raise ValueError(f"{self.name} tracks the velocity (config.track): set_pose is unused")
        self._pose = value

    def set_load_torque(self, load_torque_nm: ArrayLike) -> None:
        """Set the load torques M_w the prediction uses, held constant over the horizon.

        M_w is a parameter of the NLP (and of the RTI's QP-data function), so nothing is
        rebuilt: it enters the dynamics, the friction efforts, the feed-forward voltages and
        the terminal steady state, the plan-reuse check and the braking fallback.
        ``reset()`` sets it back to zero.

        Parameters
        ----------
        load_torque_nm : shape (n,)  [N·m], at the wheels (eq. 21)

        Raises
        ------
        ValueError : not n finite numbers
        """
        self._w = validate_load_torque(load_torque_nm, self.n_wheels)

    @property
    def load_torque(self) -> FloatArray:
        """The load torques M_w the prediction currently uses, shape (n,)  [N·m]."""
        return self._w.copy()

    def set_traction(self, mu: ArrayLike | None) -> None:
        """Set the friction coefficient assumed under each wheel, from the next step on.

        μ_i is a parameter of the NLP (and of the RTI's QP-data function): nothing is rebuilt.
        It scales the friction rows, |F_i| <= b·μ_i·N_i (the efforts F_i/(μ_i·N_i) reported
        in ``predicted_friction_effort`` too), and the fallback's model check and braking law
        bound the effort against it as well. ``None`` (and ``reset()``) restores the
        platform's μ.

        Parameters
        ----------
        mu : shape (n,)  [-], finite and > 0; or None

        Raises
        ------
        ValueError : not n finite numbers > 0
        """
        value = self._mu_nominal if mu is None else validate_traction(mu, self.n_wheels)
        self._mu = value.copy()
        self._fallback.set_traction_scale(self._mu_nominal / self._mu)
        self.supervisor.set_traction_scale(self._mu_nominal / self._mu)

    @property
    def traction(self) -> FloatArray:
        """The friction coefficients the friction rows assume, shape (n,)  [-]."""
        return self._mu.copy()

    @supervised
    def step(
        self, time_s: float, measurement: Measurement, preview: ReferencePreview
    ) -> ControlResult:
        """Solve the OCP from the measured state and return the first voltages.

        Parameters
        ----------
        time_s : current time [s] (the preview carries the timing; unused otherwise)
        measurement : measured motor speeds and currents
        preview : reference with at least N + 1 rows at the controller's sample time
        """
        start = time.perf_counter()
        x0, p, guess = self._problem(measurement, preview)
        sol = self._solve(guess, p, start)
        self.status_counts[sol.status] += 1
        result = self._conclude(time_s, sol, x0, p, start)
        self.budget.record(result.step_time_s, stopped=sol.status is SolverStatus.TIME_LIMIT)
        return result

    def _problem(
        self, measurement: Measurement, preview: ReferencePreview
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(measured state x0, NLP parameters p, primal start) of a step."""
        x0 = self._measured_state(measurement)
        v_ref, a_ref = self._reference(preview)
        if self.ocp.pose:
            x_nlp, pose_ref = self._with_pose(x0, preview)
            p = self.ocp.parameters(x_nlp, v_ref, a_ref, self._u_prev, self._w, self._mu, pose_ref)
        else:
            x_nlp = x0
            p = self.ocp.parameters(x0, v_ref, a_ref, self._u_prev, self._w, self._mu)
        guess = (
            self._w_guess
            if self._w_guess is not None
            else self.ocp.initial_guess(x_nlp, self._u_prev)
        )
        return x0, p, guess

    def prepare(
        self, preview: ReferencePreview, measurement: Measurement | NDArray | None = None
    ) -> ControlResult:
        """Solve step 0's NLP before the clock starts, so that step 0 is a warm step.

        For a caller that knows the reference before the first step (the closed loop calls it
        after ``reset``): step 0's problem for the expected measurement (default: at rest, no
        current) and ``preview``, solved as step 0 would be without preparation (IPOPT from
        the initial guess; the RTI's initial sweeps), but not held to the step budget
        (:meth:`~mecanum_mpc.controllers.budget.StepBudget.offline`; IPOPT: a second solver
        without the step's wall-time cap, see :meth:`_prepare_ipopt`).
        Its primal-dual solution is step 0's warm start, unshifted: the
        RTI's step 0 is then one sweep, IPOPT's a warm-started solve. Nothing is applied: the
        last voltage, the counters and the budget's warm-up stay as they were; the load torques
        and traction set before are used. In pose tracking the pose set by :meth:`set_pose`
        is used, else the preview's first pose. An iterate that is inexact or capped (the RTI's
        capped QPs, an IPOPT wall-time stop) is still kept as the warm start: step 0 solves
        and checks anew. A failed solve (not finite, infeasible, a numerical error) is
        dropped, and step 0 then starts cold as without preparation.

        Parameters
        ----------
        preview : the reference rows 0..N of step 0
        measurement : the expected step-0 measurement, a :class:`Measurement` or its channels
            (φ, i), shape (2n,)  [rad/s, A]; None: at rest

        Returns
        -------
        The prepared solve as a ControlResult (status, iterations, solve time, plan)

        Raises
        ------
        ValueError : as :meth:`step`, for a malformed preview or measurement
        """
        start = time.perf_counter()
        x = np.zeros(2 * self.n_wheels) if measurement is None else measurement
        self._w_guess = self._lam_w = self._lam_g = self._plan = self._prepared = None
        self._plan_age = 0
        pose, heading = self._pose, self._ref_heading
        expected = getattr(preview, "pose", None)  # the reference's start pose
        if self.ocp.pose and pose is None and expected is not None:
            self._pose = np.asarray(expected[0], dtype=float)
        try:
            with self.budget.offline():
                _, p, guess = self._problem(x, preview)
                if self._ipopt is not None:
                    sol = self._prepare_ipopt(guess, p, start)
                else:
                    sol = self._solve(guess, p, start)
        finally:
            self._pose, self._ref_heading = pose, heading
        plan = self.ocp.inputs(sol.w)
        if (sol.status is SolverStatus.SOLVED or sol.status in _CHECKED) and math.isfinite(
            sol.w.sum()
        ):
            # Step 0's own iterate: its warm start as it is (step 0 solves and checks anew);
            # a fallback there takes input 0 of the plan, after the model check.
            self._w_guess, self._lam_w, self._lam_g = sol.w, sol.lam_w, sol.lam_g
            self._plan, self._plan_age = plan, -1
            self._prepared = (p.copy(), sol)
        return ControlResult(
            voltages=self._guard(plan[0]),
            status=sol.status,
            solve_time_s=sol.solve_time_s,
            step_time_s=time.perf_counter() - start,
            iterations=sol.iterations,
            fallback_count=self.fallback_count,
            predicted_inputs=plan,
            planned_voltages=plan[0].copy(),
        )

    def _prepare_ipopt(self, guess: FloatArray, p: FloatArray, start: float) -> _Solution:
        """IPOPT's solve in :meth:`prepare`. Its ``max_wall_time`` is fixed when it is built
        (the step budget), so prepare uses a second IPOPT on the same NLP capped at
        :data:`~mecanum_mpc.controllers.budget.PREPARE_LIMIT_S` only (built at the first
        prepare, ≈ 0.3 s, then kept; the same iterates as the capped one until its cap). With
        ``jit`` (a second compilation would take 10–60 s) the capped solver is called again
        from its iterate until it converges, a call makes no iteration, or the limit passes;
        iterations and solve times then add up."""
        if not self.config.jit:
            if self._ipopt_prepare is None:
                self._ipopt_prepare = self._build_prepare_ipopt()
            return solve_ipopt(self._ipopt_prepare, self.ocp, guess, p, None, None)
        sol = self._solve_ipopt(guess, p)
        iterations, solve_time = sol.iterations, sol.solve_time_s
        while (
            sol.status is SolverStatus.TIME_LIMIT
            and math.isfinite(sol.w.sum())
            and time.perf_counter() - start < PREPARE_LIMIT_S
        ):
            sol = solve_ipopt(self._ipopt, self.ocp, sol.w, p, sol.lam_w, sol.lam_g)
            iterations += sol.iterations
            solve_time += sol.solve_time_s
            if sol.iterations == 0:
                break  # a cap below IPOPT's cost per call: no progress to go on with
        return replace(sol, iterations=iterations, solve_time_s=solve_time)

    @builds_casadi
    def _build_prepare_ipopt(self) -> ca.Function:
        config = replace(self.config, ipopt=replace(self.config.ipopt, max_wall_time_s=None))
        return build_ipopt(self.ocp, config, PREPARE_LIMIT_S, self._jit_dir)

    def _conclude(
        self, time_s: float, sol: _Solution, x0: FloatArray, p: FloatArray, start: float
    ) -> ControlResult:
        """Accept an accurate solve; an inaccurate or capped one only after the model check
        from the measured state (a capped one then counts as a fallback, except a capped RTI
        QP with ``accept_capped_qp``, the RTI's own inexact step); otherwise the fallback
        chain. A capped iterate that fails the check is still the next warm start."""
        # A NaN or ±inf anywhere in w makes its sum non-finite (one reduction, no temporary).
        finite = math.isfinite(sol.w.sum())
        status, kind, accept = sol.status, FallbackKind.NONE, False
        if finite and status is SolverStatus.SOLVED:
            accept = True
        elif finite and status in _CHECKED and self._usable(status):
            accept = self._fallback.check(x0, self.ocp.inputs(sol.w)[0], self._w)
            if accept and status is SolverStatus.MAX_ITER and self._rti is not None:
                status = SolverStatus.SOLVED_INACCURATE
            elif accept and status in _CAPPED:
                kind = FallbackKind.CAPPED_SOLVE
        if self.config.strict and not (accept and kind is FallbackKind.NONE):
            raise NMPCSolveError(f"NMPC solve failed at t = {time_s:.4f} s: {sol.status.value}")
        if accept:
            return self._accept(sol, status, kind, p, start)
        keep = finite and status in _CAPPED
        return self._fall_back(sol, x0, start, keep_iterate=keep)

    def _usable(self, status: SolverStatus) -> bool:
        """Whether an iterate with this status may be applied after a passing check."""
        if status is SolverStatus.MAX_ITER and self._rti is not None:
            return self.config.rti.accept_capped_qp
        return True

    # Solving -----------------------------------------------------------------------------
    def _solve(self, guess: FloatArray, p: FloatArray, start: float) -> _Solution:
        """The step's solve; step 0 after :meth:`prepare` with the prepared parameters takes
        the prepared solution (0 iterations, no solve time: the same computation, done
        before the clock started)."""
        prepared, self._prepared = self._prepared, None
        if prepared is not None and np.array_equal(prepared[0], p):
            return replace(prepared[1], iterations=0, solve_time_s=0.0)
        if self._ipopt is not None:
            return self._solve_ipopt(guess, p)
        return self._solve_rti(guess, p, start)

    def _solve_ipopt(self, guess: FloatArray, p: FloatArray) -> _Solution:
        return solve_ipopt(self._ipopt, self.ocp, guess, p, self._lam_w, self._lam_g)

    def _solve_rti(self, guess: FloatArray, p: FloatArray, start: float) -> _Solution:
        """One SQP sweep, or after ``reset`` up to ``initial_iterations`` of them while the
        step budget lasts (each QP gets what is left as its time limit). A capped QP ends the
        sweeps with status MAX_ITER or TIME_LIMIT; the caller checks its iterate."""
        rti = self._rti
        cold = self._w_guess is None
        sweeps = self.config.rti.initial_iterations if cold else 1
        w, y = guess, self._lam_g
        iterations, solve_time, longest = 0, 0.0, 0.0
        status = SolverStatus.SOLVED
        usable = [SolverStatus.SOLVED, SolverStatus.SOLVED_INACCURATE]
        if self.config.rti.accept_capped_qp:
            usable.append(SolverStatus.MAX_ITER)  # its iterate is checked by the caller
        for sweep in range(sweeps):
            left = self.budget.solver_limit(start)
            if sweep > 0 and left < longest:
                break  # another sweep would overrun: the iterate so far is an RTI iterate
            res = rti.iterate(w, p, y, time_limit_s=left)
            iterations += res.iterations
            solve_time += res.solve_time_s
            longest = max(longest, res.solve_time_s)
            if res.status not in usable:
                # A QP stopped by the budget ends the sweeps, its iterate goes on to the
                # check; a failed one is not used.
                lam = res.lam_g if res.status in _CAPPED else None
                return _Solution(res.w, None, lam, res.status, iterations, solve_time)
            if res.status is not SolverStatus.SOLVED and status is not SolverStatus.MAX_ITER:
                status = res.status  # MAX_ITER (to be checked) over SOLVED_INACCURATE
            converged = sweep > 0 and np.max(np.abs(res.w - w)) <= _SQP_CONVERGED_STEP
            w, y = res.w, res.lam_g
            if converged:
                break  # the SQP has converged: more sweeps would not change the plan
        return _Solution(w, None, y, status, iterations, solve_time)

    # Results -----------------------------------------------------------------------------
    def _accept(
        self, sol: _Solution, status: SolverStatus, kind: FallbackKind, p: FloatArray, start: float
    ) -> ControlResult:
        ocp = self.ocp
        plan = ocp.inputs(sol.w)
        voltages = self._guard(plan[0])
        self._plan, self._plan_age = plan, 0
        self._keep_warm_start(sol)
        if kind is not FallbackKind.NONE:
            self.fallback_count += 1
        self._u_prev = voltages
        return ControlResult(
            voltages=voltages,
            status=status,
            solve_time_s=sol.solve_time_s,
            step_time_s=time.perf_counter() - start,
            iterations=sol.iterations,
            fallback=kind,
            fallback_count=self.fallback_count,
            predicted_states=ocp.states(sol.w, p[: self.model.n_states])[:, : self.model.n_states],
            predicted_inputs=plan,
            predicted_friction_effort=ocp.peak_efforts(sol.w, p),
            planned_voltages=plan[0].copy(),
        )

    def _keep_warm_start(self, sol: _Solution) -> None:
        """The shifted primal-dual iterate of ``sol`` is the next step's warm start."""
        ocp = self.ocp
        self._w_guess = ocp.shift_primal(sol.w)
        if self._rti is not None:
            self._lam_g = None if sol.lam_g is None else self._rti.shift_duals(sol.lam_g)
        elif sol.lam_w is None or sol.lam_g is None:
            self._lam_w = self._lam_g = None
        else:
            self._lam_w = ocp.shift_variables_dual(sol.lam_w)
            self._lam_g = ocp.shift_constraints_dual(sol.lam_g)

    def _fall_back(
        self, sol: _Solution, x0: FloatArray, start: float, *, keep_iterate: bool
    ) -> ControlResult:
        """The next input of the stored plan if it passes the model check, else the brake.

        ``keep_iterate``: a capped solve's iterate (finite, failed its check) is the next warm
        start; otherwise braking leaves the old plan behind and the solver restarts cold from
        the measured state (the RTI then runs its initial iterations again).
        """
        self.fallback_count += 1
        candidate = None
        if self._plan is not None and self._plan_age + 1 < self.horizon:
            candidate = self._plan[self._plan_age + 1]
        choice = self._fallback.choose(x0, self._w, candidate)
        if choice.kind is FallbackKind.SHIFTED_PLAN:
            self._plan_age += 1
        else:
            self._plan = None
        if keep_iterate:
            self._keep_warm_start(sol)
        elif choice.kind is FallbackKind.SHIFTED_PLAN:
            self._shift_warm_start()
        else:
            self._w_guess = self._lam_w = self._lam_g = None
        voltages = self._guard(choice.planned)
        self._u_prev = voltages
        return ControlResult(
            voltages=voltages,
            status=sol.status,
            solve_time_s=sol.solve_time_s,
            step_time_s=time.perf_counter() - start,
            iterations=sol.iterations,
            fallback=choice.kind,
            fallback_count=self.fallback_count,
            planned_voltages=choice.planned,
        )

    def _shift_warm_start(self) -> None:
        """Move the stored primal-dual guess one stage on, as after an accepted solve."""
        ocp = self.ocp
        if self._w_guess is not None:
            self._w_guess = ocp.shift_primal(self._w_guess)
        if self._lam_w is not None:
            self._lam_w = ocp.shift_variables_dual(self._lam_w)
        if self._lam_g is not None:
            shift = self._rti.shift_duals if self._rti is not None else ocp.shift_constraints_dual
            self._lam_g = shift(self._lam_g)

    def _guard(self, voltages: FloatArray) -> FloatArray:
        """Last line of defence: finite and within ±U_max, whatever produced it."""
        u = np.asarray(voltages, dtype=float).ravel()
        if u.shape != (self.n_wheels,) or not np.isfinite(u).all():
            u = np.zeros(self.n_wheels)
        return np.minimum(np.maximum(u, -self._u_max), self._u_max)

    # Inputs ------------------------------------------------------------------------------
    def _measured_state(self, measurement: Measurement) -> FloatArray:
        """The model's state from the 2n channels (φ, i): (K⁺·φ, i) for n >= 4."""
        n = self.n_wheels
        if isinstance(measurement, Measurement):
            x = measurement.state
        else:
            x = np.asarray(measurement, dtype=float)
        if x.shape != (2 * n,) or not np.all(np.isfinite(x)):
            raise ValueError(
                f"measurement must be a Measurement of {n} wheels or {2 * n} finite numbers "
                f"(motor speeds, currents), got {x!r}"
            )
        if self._speeds_to_state is None:
            return x
        return np.concatenate([self._speeds_to_state @ x[:n], x[n:]])

    def _with_pose(
        self, x0: FloatArray, preview: ReferencePreview
    ) -> tuple[FloatArray, FloatArray]:
        """(x0 with the pose appended, reference poses of rows 0..N) for the pose OCP.

        The reference headings are unwrapped along the preview and the robot's heading moved
        onto their branch, so that θ − θ_ref is the wrapped heading error (pose_state module).
        """
        if self._pose is None:
            raise ValueError(f"{self.name} tracks the pose: call set_pose before every step")
        if preview.pose is None:
            raise ValueError("pose tracking needs a reference with poses (ReferencePreview.pose)")
        ref = preview.pose[: self.horizon + 1].copy()
        ref[:, 2] = np.unwrap(ref[:, 2])
        if self._ref_heading is not None:
            # Stay on last step's branch: the warm start's headings are on it.
            turns = np.round((self._ref_heading - ref[0, 2]) / (2.0 * np.pi))
            ref[:, 2] += 2.0 * np.pi * turns
        self._ref_heading = float(ref[0, 2])
        pose = self._pose.copy()
        pose[2] = unwrap_onto(pose[2], ref[0, 2])
        return np.concatenate([x0, pose]), ref

    def _reference(self, preview: ReferencePreview) -> tuple[FloatArray, FloatArray]:
        if not isinstance(preview, ReferencePreview):
            raise ValueError(f"preview must be a ReferencePreview, got {type(preview).__name__}")
        n = self.horizon
        if preview.horizon < n:
            raise ValueError(
                f"preview must have at least N + 1 = {n + 1} rows, got {preview.horizon + 1}"
            )
        if preview.horizon >= 1:
            dt = float(preview.time_s[1] - preview.time_s[0])
            # np.isclose(dt, T, rtol=1e-6, atol=1e-12) in scalar arithmetic (≈ 10× cheaper).
            if not abs(dt - self.sample_time_s) <= 1e-12 + 1e-6 * abs(self.sample_time_s):
                raise ValueError(
                    f"preview sample time {dt!r} s differs from the controller's "
                    f"{self.sample_time_s!r} s"
                )
        return preview.body_velocity[: n + 1], preview.body_acceleration[:n]
