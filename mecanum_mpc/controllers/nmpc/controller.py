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

Failures and the step budget (one implementation with the LMPC): the accept / check /
fallback chain, the warm start, the RTI's initial sweeps and step 0 prepared before the clock
(:meth:`NonlinearMPC.prepare`) are documented with the class that runs them,
:class:`~mecanum_mpc.controllers.nmpc.solve_chain.NMPCSolveChain`.
"""

from __future__ import annotations

import tempfile
import time
import weakref

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from mecanum_mpc.casadi_lock import builds_casadi
from mecanum_mpc.controllers.base import ControlResult, SolverStatus
from mecanum_mpc.controllers.budget import StepBudget
from mecanum_mpc.controllers.disturbance import validate_load_torque, validate_traction
from mecanum_mpc.controllers.fallback import CheckedFallback, InputCheck, SafeBrake
from mecanum_mpc.controllers.nmpc.advance import prepare_next
from mecanum_mpc.controllers.nmpc.config import (
    IpoptSettings,
    NMPCConfig,
    NMPCSolver,
    RTISettings,
)
from mecanum_mpc.controllers.nmpc.jit_cache import default_jit_cache_dir
from mecanum_mpc.controllers.nmpc.pose_input import PoseInput
from mecanum_mpc.controllers.nmpc.pose_state import validate_pose
from mecanum_mpc.controllers.nmpc.rti import RealTimeIteration
from mecanum_mpc.controllers.nmpc.rti_condensed import CondensedRealTimeIteration
from mecanum_mpc.controllers.nmpc.solve_chain import (  # re-exported: export/rti.py imports it
    _SQP_CONVERGED_STEP,  # noqa: F401
    NMPCSolveChain,
    NMPCSolveError,
)
from mecanum_mpc.controllers.nmpc.solver_thread import IpoptThread
from mecanum_mpc.controllers.nmpc.solvers import (
    IterationDeadline,
    build_ipopt,
    terminal_riccati_weight,
)
from mecanum_mpc.controllers.nmpc.transcription import TrackingOCP
from mecanum_mpc.controllers.qp_solver import QPSolver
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

# Share of the step budget kept back from the solver [-]: IPOPT checks its wall time once per
# iteration (≈ 0.5–2 ms here), so its reserve covers one iteration and CasADi's return; the
# RTI's covers the model check and the result after the QP.
_IPOPT_RESERVE = 0.3
_RTI_RESERVE = 0.15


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
        self._rti: RealTimeIteration | None = None
        budget = config.tuning.step_budget
        reserve = _IPOPT_RESERVE if config.solver is NMPCSolver.IPOPT else _RTI_RESERVE
        self.budget = StepBudget(budget, reserve * budget, self.name)
        if config.solver is NMPCSolver.IPOPT:
            self._ipopt = self._build_ipopt()
        elif config.rti.qp_solver is QPSolver.DAQP:
            self._rti = CondensedRealTimeIteration(
                self.ocp, settings=config.rti.daqp, **self._jit_arguments(config)
            )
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
        # Solve, accept / check / fall back, and what a step leaves for the next.
        self._chain = NMPCSolveChain(
            self.ocp,
            config,
            self._ipopt,
            self._rti,
            self._fallback,
            self.budget,
            u_max=self._u_max,
            jit_dir=self._jit_dir,
        )
        self._chain.ipopt_deadline = getattr(self, "_ipopt_deadline", None)
        # The step's solve (``at``: the measured state and load torques its checked fallback
        # is prepared from during an IPOPT call); an attribute, so that tests can replace it.
        self._solve = self._chain.solve
        if self._ipopt is not None:
            # IPOPT runs on a thread of its own, so that a step returns within its budget
            # (solve_chain); stopped by close(), or when the controller is collected.
            thread = IpoptThread(self._ipopt, self.ocp, self._ipopt_deadline, f"{self.name}")
            self._chain.thread = thread
            # The thread checks a returned iterate itself, with CasADi buffers of its own.
            self._chain.thread_check = InputCheck(
                self.model, self.sample_time_s, cons, friction_constrained=cons.friction_limit
            )
            self._finalizer = weakref.finalize(self, thread.close)
        self._pose_input = PoseInput(self.horizon, self.name)
        # Lost samples and sensor faults are handled before the NLP sees them (supervision).
        tuning = config.tuning
        self.supervisor = MeasurementSupervisor(self.model, self.sample_time_s, tuning.supervision)
        self.reset()
        self._prepare()

    def _jit_arguments(self, config: NMPCConfig) -> dict[str, object]:
        """The JIT keywords of the condensed RTI (those of the OSQP one, inline above)."""
        cache = (config.jit_cache_dir or default_jit_cache_dir()) if config.jit_cache else None
        return {
            "jit": config.jit,
            "jit_flags": config.jit_flags,
            "jit_directory": self._jit_dir,
            "jit_cache_dir": cache,
        }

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
            self._chain.solve_ipopt(guess, p)

    def _build_ipopt(self) -> ca.Function:
        # The step budget caps IPOPT's wall time (a fixed option: the work before the solve
        # is a parameter vector, ≈ 20 µs); a configured cap, if tighter, wins.
        wall = self.budget.budget_s - self.budget.reserve_s
        lay = self.ocp.layout
        self._ipopt_deadline = IterationDeadline(lay.n_w, lay.n_g, self.ocp.p.shape[0])
        return build_ipopt(self.ocp, self.config, wall, self._jit_dir, self._ipopt_deadline)

    def close(self) -> None:
        """Stop IPOPT's solver thread (aborting a running call) and wait for it; idempotent.
        Also done when the controller is collected, or by ``with NonlinearMPC(...) as c:``.
        An IPOPT step after it raises; the RTI has no thread."""
        self._chain.close()

    def __enter__(self) -> NonlinearMPC:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def name(self) -> str:
        """Label for logs and tables, e.g. ``NMPC-RTI`` or ``NMPC-IPOPT-JIT``."""
        suffix = "-JIT" if self.config.jit else ""
        return f"NMPC-{self.config.solver.name}{suffix}"

    # Controller protocol ------------------------------------------------------------------
    def reset(self) -> None:
        """Forget warm starts, the stored plan, the previous voltages and all counters; the load
        torques back to zero and the traction back to the platform's μ."""
        self._w = np.zeros(self.n_wheels)
        self.set_traction(None)
        self._chain.reset()
        self.budget.reset()
        self.supervisor.reset()
        self._pose_input.reset()

    @property
    def fallback_count(self) -> int:
        """Steps since ``reset`` that fell back (or applied a capped solve)."""
        return self._chain.fallback_count

    @property
    def status_counts(self) -> dict[SolverStatus, int]:
        """Solver statuses since ``reset``."""
        return self._chain.status_counts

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
        self._pose_input.pose = value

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
        sol = self._solve(guess, p, start, (x0, self._w))
        self._chain.status_counts[sol.status] += 1
        result = self._chain.conclude(time_s, sol, x0, self._w, p, start)
        self.budget.record(result.step_time_s, stopped=sol.status is SolverStatus.TIME_LIMIT)
        return result

    def _problem(
        self, measurement: Measurement, preview: ReferencePreview
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(measured state x0, NLP parameters p, primal start) of a step."""
        x0 = self._measured_state(measurement)
        v_ref, a_ref = self._reference(preview)
        u_prev, w_guess = self._chain.u_prev, self._chain.w_guess
        if self.ocp.pose:
            x_nlp, pose_ref = self._pose_input.augment(x0, preview)
            p = self.ocp.parameters(x_nlp, v_ref, a_ref, u_prev, self._w, self._mu, pose_ref)
        else:
            x_nlp = x0
            p = self.ocp.parameters(x0, v_ref, a_ref, u_prev, self._w, self._mu)
        guess = w_guess if w_guess is not None else self.ocp.initial_guess(x_nlp, u_prev)
        return x0, p, guess

    def prepare_next(
        self, result: ControlResult, preview: ReferencePreview
    ) -> ControlResult | None:
        """After ``result`` was applied, prepare the next RTI step: its QP at the shifted plan,
        solved at the predicted state, so that the next ``step`` only writes the measurement
        in and corrects (feedback/preparation split, :mod:`~mecanum_mpc.controllers.nmpc.
        advance`; ``run_closed_loop(advance=True)``). None when nothing was prepared (IPOPT,
        pose tracking, after a fallback or a braked step)."""
        return prepare_next(self, result, preview)

    def prepare(
        self, preview: ReferencePreview, measurement: Measurement | NDArray | None = None
    ) -> ControlResult:
        """Solve step 0's NLP before the clock starts, so that step 0 is a warm step.

        For a caller that knows the reference before the first step (the closed loop calls it
        after ``reset``): step 0's problem for the expected measurement (default: at rest, no
        current) and ``preview``, solved as step 0 would be without preparation (IPOPT from
        the initial guess; the RTI's initial sweeps), but not held to the step budget
        (:meth:`~mecanum_mpc.controllers.budget.StepBudget.offline`; IPOPT: a second solver
        without the step's wall-time cap, see :meth:`NMPCSolveChain.prepare_ipopt`).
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
        self._chain.begin_prepare()
        held = self._pose_input
        pose, heading = held.pose, held.ref_heading
        expected = getattr(preview, "pose", None)  # the reference's start pose
        if self.ocp.pose and pose is None and expected is not None:
            held.pose = np.asarray(expected[0], dtype=float)
        try:
            with self.budget.offline():
                _, p, guess = self._problem(x, preview)
                if self._ipopt is not None:
                    sol = self._chain.prepare_ipopt(guess, p, start)
                else:
                    sol = self._solve(guess, p, start)
        finally:
            held.pose, held.ref_heading = pose, heading
        plan = self.ocp.inputs(sol.w)
        self._chain.keep_prepared(sol, plan, p)
        return ControlResult(
            voltages=self._chain.guard(plan[0]),
            status=sol.status,
            solve_time_s=sol.solve_time_s,
            step_time_s=time.perf_counter() - start,
            iterations=sol.iterations,
            fallback_count=self.fallback_count,
            predicted_inputs=plan,
            planned_voltages=plan[0].copy(),
        )

    # Inputs ------------------------------------------------------------------------------
    def _measured_state(self, measurement: Measurement) -> FloatArray:
        """The model's state from the 2n channels (φ, i): (K⁺·φ, i) for n >= 4."""
        n = self.n_wheels
        supervisor = self.supervisor
        if measurement is supervisor.acting:
            # The supervisor's sample: its channels are read, shape-checked and finite.
            x = supervisor.acting_state
        elif isinstance(measurement, Measurement):
            x = measurement.state
        else:
            x = np.asarray(measurement, dtype=float)
        if measurement is not supervisor.acting and (
            x.shape != (2 * n,) or not np.isfinite(x).all()
        ):
            raise ValueError(
                f"measurement must be a Measurement of {n} wheels or {2 * n} finite numbers "
                f"(motor speeds, currents), got {x!r}"
            )
        if self._speeds_to_state is None:
            return x
        return np.concatenate([self._speeds_to_state @ x[:n], x[n:]])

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
