"""Linearised MPC on OSQP: sparse QP built once, updated every step.

Platform. Any :class:`~mecanum_mpc.platform.Platform` of n >= 3 Mecanum or omni wheels, or
the paper's :class:`~mecanum_mpc.params.PlatformParams`. The state is the model's
x = (q̇, i) of size 3 + n (q̇ = φ for the paper's robot, the body velocity ν for n >= 4,
``model.coordinates``), the inputs the n voltages; every size comes from the model. A
:class:`~mecanum_mpc.signals.Measurement` of n wheel speeds and currents becomes the state
through the least-squares body velocity ν = K⁺·φ for n >= 4 (identity for n = 3).

Prediction. The CasADi model is linearised (gyroscopic terms included) either at the measured
operating point (:attr:`LinearizationMode.OPERATING_POINT`, re-linearised only when the body
velocity has moved more than ``relinearize_threshold`` since the last linearisation, with the
exact zero-order hold) or stage by stage along the previous predicted trajectory
(:attr:`LinearizationMode.LTV`, every step). The model is LTI apart from the gyroscopic term,
which is bilinear in the body velocity, so the Jacobians are affine in the speeds and the zero-
order hold is a series in them: by default the per-step discretisation is the second-order
series of the exact ZOH (error ~5e-6 relative, numpy only); ``exact_discretization=True`` calls
scipy's matrix exponential instead (see :mod:`~mecanum_mpc.controllers.lmpc.prediction` for
both and for why the series is the default).

QP (layout in :mod:`~mecanum_mpc.controllers.lmpc.qp_layout`, the per-step numbers written by
:mod:`~mecanum_mpc.controllers.lmpc.qp_data`). Cost, with e_k the body-velocity
error S·x_k − u*_ref,k (ν = S·x: S = [K⁻¹ 0] for the paper's robot, [I 0] for n >= 4) and
u_ff,k the reference's feed-forward voltage (the model's ``inverse_dynamics`` of the preview's
velocity and acceleration; for n >= 4 its minimum-norm torques, no internal forces)::

    Σ_{k=1}^{N−1} e_kᵀ·Q_v·e_k + Σ_{k=0}^{N−1} [r·|u_k − u_ff,k|² + ρ·|u_k − u_{k−1}|²]
      + (x_N − x_ss,N)ᵀ·P_f·(x_N − x_ss,N) + Σ (l1·s + l2·s²),

u_{−1} the last applied voltage, P_f the discrete Riccati solution (python-control ``dare``) of
the model discretised at rest, x_ss,N the steady state of the last preview velocity. Without
``terminal_riccati`` the terminal term is the stage term. Constraints: |u_k| <= U_max (hard),
friction effort (below), optional rate and current limits.

Traction allocation (n >= 4). The n − 3 internal torque combinations
(``model.internal_torques``) change no acceleration, so they cost no tracking error: only the
input terms price them, with the same r and ρ as every voltage direction. Those weights are
light on purpose (defaults r = 1e-4 1/V², ρ = 1e-3 1/V²: 10 V of internal voltage cost as much
as a 1 cm/s velocity error over one stage), and the friction bound is an exact penalty, so the
QP takes whatever internal torque a wheel's bound needs (force off a front wheel unloaded by
the load transfer) and otherwise returns to the minimum-norm allocation of u_ff. A zero price
was not chosen: the internal directions would then have no curvature at all (a singular
Hessian, and an arbitrary internal torque wherever no bound is active).

Friction effort between samples. After a voltage step the current reaches its quasi-steady
value (u_k − φ/k_n)/R_A within ~1 ms (L_A/R_A ≈ 0.18 ms), and for the rest of the interval it
tracks that value as φ moves. The bound is per wheel: |e_i| <= b on the effort e = F/(μ·N) when
the CG is at floor height (the paper's robot: constant loads), and with the CG above the floor,
where the loads N_i(a) move with the acceleration, |F_i| <= b·μ·N_i(a) as two rows per wheel
(:mod:`~mecanum_mpc.controllers.lmpc.structure`; their sum implies N_i >= 0), from the model's
``friction_bound_quasi_steady``. With the gyroscopic force frozen over 10 ms, u_m (or F and N)
is affine in (φ, i), so along the interval it is affine in φ(t); φ moves monotonically over 10
ms (the mechanical poles are ≥ 36 ms), so the quasi-steady effort at (φ_k, u_k) and at
(φ_{k+1}, u_k) bounds it over the whole interval. Both are constrained for every stage k.
Residuals not covered: the ~0.2 ms current transient between the previous and the new quasi-
steady value (its effort lies between the two bounded values), the lag of the current behind
its quasi-steady value (L_A/R_A·φ̇/(k_n·R_A), ~1e-3 A), the curvature of the gyroscopic term
within an interval (m·Δω_R·Δv, < 0.1 % of μN) and plant/model mismatch. With
``between_samples=False`` only the effort at the sample instants (the actual current) is
constrained, the formulation that exceeds the limit between samples.

Disturbance. :meth:`LinearMPC.set_load_torque` sets load torques w at the wheels (eq. 21),
held over the horizon: the dynamics rows get B_wd·w in their affine term (B_wd = Γ·B_w from the
same ZOH), the friction rows E_w·w (the load changes the accelerations and hence the contact
forces), and the feed-forward u_ff,k and the terminal x_ss,N are the inverse dynamics with w.
The QP's matrices do not depend on w; only vectors change.

Traction. :meth:`LinearMPC.set_traction` sets the friction coefficient μ_i assumed under each
wheel (a traction estimator's bound), from the next step: the bounds become |e_i| <= b·μ_i/μ
(constant loads: only the constraint vectors change, no re-factorisation) or
|F_i| <= b·μ_i·N_i(a) (load transfer: μ_i is a coefficient of the rows, so A's values change in
their fixed pattern and OSQP refactorises once); the fallback check and the braking law use
the same μ_i. ``reset()`` restores the platform's μ.

Pose tracking (``LMPCConfig.track = TrackingMode.POSE``, issue 14). The path-frame pose error
(along, cross, heading) of nodes 0..N joins the QP as variables, with its dynamics linearised
along the reference preview and integrated by the trapezoidal rule on the velocity nodes
(:mod:`~mecanum_mpc.controllers.lmpc.pose_error`, derivation and error there), and the cost
gains Σ_{k=1}^{N} e_kᵀ·W_p·e_k (``TrackingWeights.position``, ``heading``).
:meth:`LinearMPC.set_pose` gives the current pose before each step; the preview must carry the
reference's poses. The velocity mode's QP is unchanged (the pose variables and rows come after
all others and exist only in pose mode).

Soft constraint: one slack per stage covers all wheels and both ends, with an exact L1 penalty
and a small quadratic term, so the QP stays feasible; ``ConstraintMode.HARD`` drops the slacks.
With OPERATING_POINT the whole horizon uses the model linearised at the current speed, so the
gyroscopic term of the later stages is extrapolated (m·Δω_R·Δv over the horizon, not over one
interval); the first interval, the one applied, is bounded as above. LTV removes that error.

Accuracy. OSQP's relative tolerance is relative to the largest entry of q, A'y and Pz; the
slack's L1 price (1e3) used to be that entry, so eps_rel = 1e-3 allowed a dual residual ~1
against voltage gradients ~1e-3: cold solves stopped volts from the optimum and warm-started
ones under model mismatch up to ~0.6 V. The slack column is now scaled by 1/l1
(:mod:`~mecanum_mpc.controllers.lmpc.qp_layout`), and a solve without a warm start runs to
``OSQPSettings.cold_start_eps`` (first step after ``reset``; 1e-6, a few hundred iterations
once). The first input then equals the LQR law / the tightly solved QP to ~1e-4 V. That solve
starts from the optimum of the QP with its equality rows only (``ColdStart.EQUALITY_QP``,
:mod:`~mecanum_mpc.controllers.lmpc.eqp_start`, a sparse KKT solve factorised at construction): the
QP's optimum when no bound is active, else polished by OSQP; the 1e-6 phase only runs when
polishing fails.

Failures and the step budget (one implementation with the NMPC,
:mod:`~mecanum_mpc.controllers.fallback`). OSQP's time limit is what the budget
(:attr:`MPCTuning.step_budget`) leaves when the QP update starts, less 10 % for the check and
the result. A solved QP is applied; a *solved inaccurate* one, or one stopped by the iteration
cap or the time limit, only if its first input passes the model check from the measured state
(a capped one then counts as a fallback, ``CAPPED_SOLVE``, and is still the next warm start if
it fails); otherwise the next input of the previous plan if it passes the same check, else
:class:`~mecanum_mpc.controllers.fallback.SafeBrake`. The construction solves once at rest, so
that OSQP's setup time is not counted against the first step's limit. Step 0 itself is
prepared before the clock starts (:meth:`LinearMPC.prepare`, called by the closed loop after
``reset``): its cold solve is done there, and step 0 reuses it or warm-starts from its plan.
``reset`` also sets OSQP's adapted ρ back, so a run does not depend on the one before.

Cost per step: BENCHMARKS.md (``python benchmarks/bench_lmpc.py``; two source trees side by
side, per phase: ``benchmarks/compare_trees.py``). The plan's friction effort is computed when
the result's field is read (:class:`~mecanum_mpc.controllers.base.DeferredEffortResult`). OSQP:
~11–13 µs per ADMM iteration plus ~25 µs per solve, median 5 iterations from the shifted warm
start; a re-linearisation (OPERATING_POINT: ~14 % of the steps) adds ~45 µs for the series ZOH
and ~85 µs for OSQP's matrix update; the p99 is set by runs of re-linearised steps with the
friction bound active in the plan (55–60 iterations each).
"""

from __future__ import annotations

import math
import time
from dataclasses import replace

import casadi as ca
import control
import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from mecanum_mpc.casadi_lock import builds_casadi
from mecanum_mpc.controllers.base import (
    ControlResult,
    DeferredEffortResult,
    FallbackKind,
    SolverStatus,
)
from mecanum_mpc.controllers.budget import StepBudget
from mecanum_mpc.controllers.disturbance import validate_load_torque, validate_traction
from mecanum_mpc.controllers.fallback import CheckedFallback, InputCheck, SafeBrake
from mecanum_mpc.controllers.lmpc.config import LinearizationMode, LMPCConfig, LMPCSolveError
from mecanum_mpc.controllers.lmpc.eqp_start import (
    EqualityStart,
    StartPoint,
    cold_solve,
    same_values,
)
from mecanum_mpc.controllers.lmpc.pose_error import PoseErrorRows
from mecanum_mpc.controllers.lmpc.prediction import PredictionModel
from mecanum_mpc.controllers.lmpc.qp_data import LMPCQPData
from mecanum_mpc.controllers.lmpc.qp_layout import QPLayout, VariableScaling
from mecanum_mpc.controllers.nmpc.pose_state import validate_pose
from mecanum_mpc.controllers.osqp_workspace import (
    STATUS_MAP,
    ColdStart,
    OSQPSettings,
    OSQPWorkspace,
    SolveOutcome,
)
from mecanum_mpc.controllers.supervision import MeasurementSupervisor, supervised
from mecanum_mpc.controllers.tuning import ConstraintMode, TrackingMode
from mecanum_mpc.model import Coordinates, PlatformModel
from mecanum_mpc.signals import Measurement, ReferencePreview

FloatArray = NDArray[np.float64]

__all__ = [
    "ColdStart",
    "LMPCConfig",
    "LMPCSolveError",
    "LinearMPC",
    "LinearizationMode",
    "OSQPSettings",
    "VariableScaling",
]


_ACCEPTED = (SolverStatus.SOLVED, SolverStatus.SOLVED_INACCURATE)
# Statuses whose iterate is used after a model check: low accuracy, or stopped by a cap.
_CHECKED = (SolverStatus.SOLVED_INACCURATE, SolverStatus.MAX_ITER, SolverStatus.TIME_LIMIT)
_CAPPED = (SolverStatus.MAX_ITER, SolverStatus.TIME_LIMIT)
# Share of the step budget kept back from OSQP for the model check and the result [-].
_BUDGET_RESERVE = 0.1


def _same_data(a: tuple[FloatArray, ...], b: tuple[FloatArray, ...]) -> bool:
    """Whether two steps' QP data (q, l, u, A's values) are identical, bit for bit."""
    return all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))


class LinearMPC:
    """Linearised MPC on OSQP (see module docstring); implements the ``Controller`` protocol.

    Parameters
    ----------
    config : the controller's description

    Attributes
    ----------
    sample_time_s, horizon : from the tuning
    model, prediction : the CasADi model and its identified structure
    layout : the fixed QP layout
    setup_count : OSQP ``setup`` calls (1: the workspace is built once)
    linearization_count : linearisations since ``reset``
    linearization_points : (N+1, 6) states the current QP's stages were linearised at
    """

    @builds_casadi
    def __init__(self, config: LMPCConfig) -> None:
        if not isinstance(config, LMPCConfig):
            raise ValueError(f"config must be an LMPCConfig, got {type(config).__name__}")
        self.config = config
        tuning = config.tuning
        cons = tuning.constraints
        self.sample_time_s = tuning.sample_time_s
        self.horizon = tuning.horizon
        self.model = PlatformModel(config.params, gyroscopic=config.gyroscopic)
        self.prediction = PredictionModel(self.model, self.sample_time_s, cons.friction_bound)
        self.nx, self.nu = self.model.n_states, self.model.n_inputs
        self.brake = SafeBrake(self.model)
        self.fallback = CheckedFallback(
            InputCheck(
                self.model,
                self.sample_time_s,
                cons,
                friction_constrained=cons.friction_limit,
            ),
            self.brake,
        )
        self.budget = StepBudget(
            tuning.step_budget, _BUDGET_RESERVE * tuning.step_budget, "LinearMPC"
        )
        self._velocity_map = self.prediction.velocity_map  # ν = S·x, shape (3, nx)
        self._speed_map = np.ascontiguousarray(self._velocity_map[:, :3])  # ν of q̇, (3, 3)
        self._relin_threshold = config.relinearize_threshold
        # Channels (φ, i) -> state (q̇, i): identity for the paper's robot, (K⁺·φ, i) for
        # n >= 4 (the least-squares body velocity of the measured wheel speeds).
        self._to_state = (
            None
            if self.model.coordinates is Coordinates.MOTOR_SPEEDS
            else np.linalg.pinv(self.model.speed_matrix)
        )
        self._u_max = self.model.supply_voltage_v
        self._mu_model = float(self.model.nominal_p[1])  # the model's μ [-]
        self._soft = cons.friction_mode is ConstraintMode.SOFT
        self._between = cons.between_samples
        self._rows = self.prediction.rows_qs if self._between else self.prediction.rows_sample
        self._varying = bool(
            np.any(self.prediction.Aphi) or any(np.any(p.Dphi) for p in self._rows.parts)
        )
        current = self._current_coefficients() if cons.current_limit_a is not None else None
        self.layout = QPLayout(
            self.horizon,
            soft=self._soft,
            rate_limit=cons.voltage_rate_limit_v_per_s is not None and self.horizon > 1,
            current_limit=current is not None,
            friction_ends=(0, 1) if self._between else (1,),
            effort_columns=self._rows.state_columns,
            effort_input=self._rows.input_matrix(np.ones(self.nu)),
            current_coefficients=current,
            scaling=config.scaling,
            # The slack in units of 1/l1 keeps the L1 price out of OSQP's relative tolerance
            # (qp_layout); its column in A is then ~1e-3, which only OSQP's equilibration
            # repairs: without it (scaling=0) the slack converged so slowly that the plans
            # exceeded the friction bound by up to 0.6 %, so keep the physical slack there.
            slack_scale=1.0 / cons.friction_l1_penalty if config.solver.scaling > 0 else 1.0,
            n_states=self.nx,
            n_inputs=self.nu,
            motor_speeds=self.model.coordinates is Coordinates.MOTOR_SPEEDS,
            paired_rows=self._rows.load_transfer,
            pose_velocity_map=self._velocity_map if self.tracks_pose else None,
        )
        self._pose_rows = (
            PoseErrorRows(
                self.layout,
                self._velocity_map,
                self.sample_time_s,
                config.pose_relinearize_threshold,
                config.pose_error_limit,
            )
            if self.tracks_pose
            else None
        )
        self._terminal = self._terminal_weight()
        # The per-step numbers (A's varying values, q, l, u, warm start) live in LMPCQPData's
        # persistent buffers; OSQP copies q, l and u at setup and at each update.
        self._data = LMPCQPData(
            self.layout,
            self.prediction,
            self._rows,
            tuning.weights,
            cons,
            self._terminal,
            self.sample_time_s,
            self._u_max,
        )
        if self._pose_rows is not None:
            self._pose_rows.rest(self._data.lo, self._data.hi)
        self.linearization_count = 0
        self._linearize_all(np.zeros((self.horizon + 1, self.nx)), exact=True)
        P = self.layout.scale_p(self._cost_matrix())
        self._solver = OSQPWorkspace(
            P,
            self._data.q,
            self.layout.a_matrix(),
            self._data.lo,
            self._data.hi,
            config.solver.osqp_kwargs(),
        )
        self.setup_count = 1
        self._a_sent = self.layout.a_data()  # A's values OSQP holds
        self._eqp = (
            EqualityStart(self.layout, P)
            if config.solver.cold_start is ColdStart.EQUALITY_QP
            else None
        )
        self._time_cap = config.solver.time_limit_s  # [s] or None: only the step budget
        # Lost samples and sensor faults are handled before the QP sees them (supervision).
        self.supervisor = MeasurementSupervisor(self.model, self.sample_time_s, tuning.supervision)
        self.reset()
        self._prepare()

    # Construction ---------------------------------------------------------------------------
    def _prepare(self) -> None:
        """One solve at rest at construction, so that no step pays for first-use costs.

        OSQP counts its setup time against the time limit of the first solve after ``setup``
        (a limit of a few ms would stop the first real step at 0 iterations), and the first
        pass through the per-step code (numpy, OSQP's workspace) is slower than the later ones.
        """
        rest = np.zeros(self.nx)
        zero = np.zeros((self.horizon + 1, 3))
        q = self._data.cost_vector(zero, zero, np.zeros(self.nu))
        lo, hi = self._data.bounds(rest, np.zeros(self.nu))
        self._solver.update(q, lo, hi, None)
        if self._eqp is not None:
            # Factorises the KKT matrix at rest (the A of a start at rest) and runs its path.
            self._eqp.start(self.layout.a_data(), q, lo, hi)
        self._solver.solve()

    def _terminal_weight(self) -> FloatArray:
        w = self.config.tuning.weights
        cv = self._velocity_map
        q_state = cv.T @ w.velocity_matrix @ cv
        if not w.terminal_riccati:
            return q_state
        rest = self.prediction.discretize_exact(np.zeros(self.nx))
        r = max(w.voltage, 1e-9) * np.eye(self.nu)  # dare needs R > 0
        P, _, _ = control.dare(rest.Ad, rest.Bd, q_state, r)
        return 0.5 * (P + P.T)

    def _cost_matrix(self) -> sp.csc_matrix:
        w, cons = self.config.tuning.weights, self.config.tuning.constraints
        cv = self._velocity_map
        return self.layout.cost_matrix(
            stage_state=cv.T @ w.velocity_matrix @ cv,
            terminal_state=self._terminal,
            voltage=w.voltage,
            voltage_rate=w.voltage_rate,
            # A tiny floor keeps the slack's curvature positive even with l2 = 0.
            slack=max(cons.friction_l2_penalty, 1e-9),
            pose=np.diag([*w.position, w.heading]) if self.tracks_pose else None,
        )

    # Public API -----------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget warm starts, the stored plan, counters and the last applied voltage."""
        self.fallback_count = 0
        self.linearization_count = 0
        self._u_prev = np.zeros(self.nu)
        self._plan: FloatArray | None = None
        self._plan_age = 0
        self._x_pred: FloatArray | None = None
        self._z_ws: FloatArray | None = None
        self._cold_start: StartPoint | None = None
        self._y_ws: FloatArray | None = None
        # The warm start is step 0's own prepared plan (prepare), not last step's to shift.
        self._ws_current = False
        self._preparing = False
        # prepare's QP data (q, l, u, A's values) and solve, and the solve step 0 reuses.
        self._prepared: tuple[tuple[FloatArray, ...], SolveOutcome] | None = None
        self._reuse: SolveOutcome | None = None
        self._phi_lin: FloatArray | None = None
        self._pose: FloatArray | None = None
        self._set_load(np.zeros(self.nu))
        self.set_traction(None)
        self.budget.reset()
        self.supervisor.reset()
        self._solver.reset_rho()  # OSQP's adapted ρ: a run does not depend on the one before

    def prepare(
        self, preview: ReferencePreview, measurement: Measurement | NDArray | None = None
    ) -> ControlResult:
        """Solve step 0's QP before the clock starts, so that step 0 is a warm step.

        For a caller that knows the reference before the first step (the closed loop calls it
        after ``reset``): the QP of step 0 for the expected measurement (default: at rest, no
        current) and ``preview``, solved as step 0 would be without preparation (the cold
        start to ``cold_start_eps``), but not held to the step budget
        (:meth:`~mecanum_mpc.controllers.budget.StepBudget.offline`). When step 0 then meets
        the very same QP data (the expected measurement), it takes this solve (the same
        deterministic computation: the same voltages as without preparation, to the bit);
        otherwise the plan, unshifted, is its warm start, and step 0 costs a warm solve.
        Nothing is applied: the last voltage, the
        fallback count and the budget's warm-up stay as they were; the load torques and the
        traction set before are used. A solve that is not accurate (any status but SOLVED) is
        dropped, and step 0 then starts cold as without preparation.

        Parameters
        ----------
        preview : the reference rows 0..N of step 0
        measurement : the expected step-0 measurement, a :class:`Measurement` or its channels
            (φ, i), shape (2n,)  [rad/s, A]; None: at rest

        Returns
        -------
        The prepared step's ControlResult (its status, iterations and solve time)

        Raises
        ------
        ValueError : as :meth:`step`, for a malformed preview or measurement
        """
        x = np.zeros(2 * self.nu) if measurement is None else measurement
        # Always from a cold start: the accuracy of step 0 without preparation.
        self._z_ws = self._y_ws = self._plan = self._x_pred = None
        self._plan_age, self._ws_current, self._prepared = 0, False, None
        u_prev, fallbacks = self._u_prev, self.fallback_count
        self._preparing = True
        try:
            with self.budget.offline():
                t0 = float(preview.time_s[0]) if isinstance(preview, ReferencePreview) else 0.0
                result = LinearMPC.step.__wrapped__(self, t0, x, preview)
        finally:
            self._preparing = False
        self._u_prev, self.fallback_count = u_prev, fallbacks
        if result.status is SolverStatus.SOLVED and result.fallback is FallbackKind.NONE:
            # The plan starts at step 0: a fallback there takes its input 0 (age −1 + 1). No
            # stored trajectory for LTV: step 0 linearises at the measurement, as unprepared.
            self._ws_current, self._plan_age, self._x_pred = True, -1, None
        else:
            self._z_ws = self._y_ws = self._plan = self._x_pred = self._prepared = None
            self._plan_age = 0
        return result

    def set_load_torque(self, load_torque_nm: ArrayLike) -> None:
        """Set the load torques M_w the prediction uses, held constant over the horizon.

        They enter the dynamics (the affine term B_wd·w of the ZOH), the friction efforts
        (E_w·w), the feed-forward voltages and the terminal steady state of the cost, and the
        braking fallback. ``reset()`` sets them back to zero.

        Parameters
        ----------
        load_torque_nm : shape (n,)  [N·m], at the wheels (eq. 21)

        Raises
        ------
        ValueError : not n finite numbers
        """
        self._set_load(validate_load_torque(load_torque_nm, self.nu))

    def _set_load(self, w: FloatArray) -> None:
        self._w = w
        self._data.set_load(w)

    def set_traction(self, mu: ArrayLike | None) -> None:
        """Set the friction coefficient the controller assumes under each wheel.

        Effective from the next step: every wheel's friction force is then kept within
        μ_i·N_i (its effort F_i/(μ_i·N_i) within the friction bound) in the QP, in the check of
        a fallback input and in the braking law; ``predicted_friction_effort`` is relative to
        these μ_i. With the CG at floor height the normal loads are constant and only the
        constraint vectors change (no re-factorisation). ``reset()`` and ``None`` restore the
        platform's own μ.

        Parameters
        ----------
        mu : shape (n,)  [-], finite and > 0, or None for the platform's μ

        Raises
        ------
        ValueError : not n finite numbers > 0
        """
        n = self.model.n_wheels
        nominal = np.full(n, self._mu_model)
        self._mu = nominal if mu is None else validate_traction(mu, n)
        ratio = self._mu / self._mu_model
        self._data.set_traction(ratio)
        self.fallback.set_traction_scale(1.0 / ratio)
        self.supervisor.set_traction_scale(1.0 / ratio)

    @property
    def tracks_pose(self) -> bool:
        """Whether the QP tracks the pose (``config.track`` is POSE): needs ``set_pose``."""
        return self.config.track is TrackingMode.POSE

    @property
    def n_wheels(self) -> int:
        """n, the number of wheels (and voltages)."""
        return self.nu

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
        if not self.tracks_pose:
            raise ValueError("LinearMPC tracks the velocity (config.track): set_pose is unused")
        self._pose = value

    @property
    def predicted_pose_error(self) -> FloatArray | None:
        """The last accepted plan's pose errors e_0..e_N (N+1, 3) [m, m, rad] in the
        reference's path frame (pose tracking; None otherwise or before a plan)."""
        if self._pose_rows is None or self._z_ws is None:
            return None
        return self._pose_rows.unpack(self._z_ws)

    @property
    def traction(self) -> FloatArray:
        """The friction coefficients μ_i the controller assumes, shape (n,)  [-]."""
        return self._mu.copy()

    @property
    def load_torque(self) -> FloatArray:
        """The load torques M_w the prediction currently uses, shape (n,)  [N·m]."""
        return self._w.copy()

    @supervised
    def step(
        self, time_s: float, measurement: Measurement | NDArray, preview: ReferencePreview
    ) -> ControlResult:
        """One control step: linearise, update the QP, solve, apply or fall back.

        Parameters
        ----------
        time_s : current time  [s] (the preview carries the timing; unused otherwise)
        measurement : a :class:`Measurement` or its channels (φ, i), shape (2n,)  [rad/s, A]
            (for the paper's robot the state x = (φ, i))
        preview : reference rows 0..N (at least N+1 rows)

        Returns
        -------
        ControlResult with voltages (n,) within ±U_max and the diagnostics
        """
        start = time.perf_counter()
        x0 = self._measured_state(measurement)
        v_ref, a_ref = self._reference(preview)
        lay = self.layout
        with np.errstate(all="ignore"):
            a_changed = self._linearize(x0)
            if self._data.a_dirty:  # a traction change rewrote friction rows (load transfer)
                a_changed, self._data.a_dirty = True, False
            q = self._data.cost_vector(v_ref, a_ref, self._u_prev)
            lo, hi = self._data.bounds(x0, self._u_prev)
            if self._pose_rows is not None:
                a_changed = self._pose_update(preview, v_ref, lo, hi, a_changed)
            a_data = lay.a_data() if a_changed else None
            # One reduction: any NaN/inf (or an overflow, treated the same) makes it non-finite;
            # the rows refreshed at a linearisation are summed then (LMPCQPData.refresh).
            total = q.sum() + self._data.vector_total
            if a_data is not None:
                total += a_data.sum()
        res = None
        if math.isfinite(total):
            # OSQP counts the matrix update and the solve against what the budget has left
            # now that the linearisation is done (its own time is already spent).
            self._solver.set_time_limit(self._time_limit(self.budget.solver_limit(start)))
            if self._z_ws is None and a_data is not None and same_values(a_data, self._a_sent):
                # The first step after reset, at rest, re-linearises to the model OSQP already
                # holds (up to rounding): its refactorisation (~120 µs) would change nothing.
                a_data = None
            self._solver.update(q, lo, hi, a_data)
            if a_data is not None:
                self._a_sent = a_data
            self._warm_start(x0, q, lo, hi)
            res = self._solve(cold=self._z_ws is None, start=start)
            status = STATUS_MAP.get(res.status, SolverStatus.NUMERICAL_ERROR)
            solve_time, iterations = res.solve_time_s, res.iterations
            if not math.isfinite(res.x.sum()):
                status, res = SolverStatus.NUMERICAL_ERROR, None
        else:
            # Data the solver must not see; force a fresh linearisation next step.
            self._phi_lin = None
            status, solve_time, iterations = SolverStatus.NUMERICAL_ERROR, 0.0, 0
        result = self._conclude(time_s, x0, res, status, solve_time, iterations, start)
        self.budget.record(result.step_time_s, stopped=status is SolverStatus.TIME_LIMIT)
        return result

    def _pose_update(
        self,
        preview: ReferencePreview,
        v_ref: FloatArray,
        lo: FloatArray,
        hi: FloatArray,
        a_changed: bool,
    ) -> bool:
        """This step's pose rows (:meth:`PoseErrorRows.update`); True when A changed."""
        if self._pose is None:
            raise ValueError("LinearMPC tracks the pose: call set_pose before every step")
        if preview.pose is None:
            raise ValueError("pose tracking needs a reference with poses (ReferencePreview.pose)")
        return self._pose_rows.update(
            v_ref, self._pose, preview.pose[0], lo, hi, a_changed=a_changed
        )

    def _time_limit(self, budget_left: float) -> float:
        """OSQP's time limit: what the budget has left, or the configured one if tighter."""
        return budget_left if self._time_cap is None else min(self._time_cap, budget_left)

    def _conclude(
        self,
        time_s: float,
        x0: FloatArray,
        res: SolveOutcome | None,
        status: SolverStatus,
        solve_time: float,
        iterations: int,
        start: float,
    ) -> ControlResult:
        """Accept an accurate solve; use an inaccurate or capped one only after the model check
        from the measured state; otherwise the checked fallback chain."""
        kind = FallbackKind.NONE
        if res is not None and status in _CHECKED:
            u0 = self._data.unpack(res.x)[1][0]
            if not self.fallback.check(x0, u0, self._w):
                if status in _CAPPED:
                    # Not safe to apply, but the best start there is: the next solve goes on
                    # from here (else a cold start stopped by the budget would repeat forever).
                    self._z_ws, self._y_ws = res.x, res.y
                res = None
            elif status in _CAPPED:
                kind = FallbackKind.CAPPED_SOLVE
        elif status is not SolverStatus.SOLVED:
            res = None
        strict_fail = res is None or kind is not FallbackKind.NONE
        if strict_fail and self.config.strict:
            raise LMPCSolveError(f"OSQP returned {status.value} at t = {time_s} s")
        if res is None:
            return self._fall_back(x0, status, solve_time, iterations, start)
        return self._accept(res, status, kind, solve_time, iterations, start)

    def update_solver_budget(
        self,
        *,
        max_iter: int | None = None,
        eps_abs: float | None = None,
        eps_rel: float | None = None,
        time_limit_s: float | None = None,
    ) -> None:
        """Change the solver's budget between steps without rebuilding the workspace.

        ``time_limit_s`` caps OSQP's time per solve below what the step budget leaves (each
        step sets the smaller of the two). Raises ``ValueError`` for a non-positive value.
        """
        changes: dict[str, float | int] = {}
        for name, value in (
            ("max_iter", max_iter),
            ("eps_abs", eps_abs),
            ("eps_rel", eps_rel),
            ("time_limit", time_limit_s),
        ):
            if value is None:
                continue
            if isinstance(value, bool) or not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be > 0, got {value!r}")
            changes[name] = int(value) if name == "max_iter" else float(value)
        if "time_limit" in changes:
            self._time_cap = changes.pop("time_limit")
        self._solver.update_settings(**changes)

    # Per-step pieces ----------------------------------------------------------------------------
    def _measured_state(self, measurement: Measurement | NDArray) -> FloatArray:
        """The model state (q̇, i) (nx,) of a :class:`Measurement` or of its channels (φ, i),
        shape (2n,): the same for the paper's robot, (K⁺·φ, i) for n >= 4 (the least-squares
        body velocity of the measured wheel speeds)."""
        n = self.nu
        if isinstance(measurement, Measurement):
            x = measurement.state
            if x.shape != (2 * n,):
                raise ValueError(
                    f"measurement has {x.shape[0] // 2} wheels, the controller's platform {n}"
                )
        else:
            x = np.asarray(measurement, dtype=float)
            if x.shape != (2 * n,):
                raise ValueError(
                    f"measurement state must have shape ({2 * n},) (motor speeds, then "
                    f"currents), got {x.shape}"
                )
        if not np.isfinite(x).all():
            raise ValueError(f"measurement must be finite, got {x.tolist()}")
        if self._to_state is not None:
            x = np.concatenate([self._to_state @ x[:n], x[n:]])
        return x

    def _current_coefficients(self) -> tuple[FloatArray, FloatArray]:
        """(∂i_qs/∂q̇ (n, 3), ∂i_qs/∂u (n,)) of the model's quasi-steady current (linear)."""
        m = self.model
        s = m.symbols
        i_qs = m.quasi_steady_current(m.motor_speeds(s.x), s.u)
        jac = ca.Function("i_qs_jac", [s.x, s.u], [ca.jacobian(i_qs, s.x), ca.jacobian(i_qs, s.u)])
        d_x, d_u = (np.array(v) for v in jac(np.zeros(self.nx), np.zeros(self.nu)))
        return d_x[:, :3].copy(), np.diag(d_u).copy()

    def _reference(self, preview: ReferencePreview) -> tuple[FloatArray, FloatArray]:
        if not isinstance(preview, ReferencePreview):
            raise ValueError(f"preview must be a ReferencePreview, got {type(preview).__name__}")
        if preview.horizon < self.horizon:
            raise ValueError(
                f"preview has {preview.horizon} steps ahead, the controller needs {self.horizon}"
            )
        n = self.horizon + 1
        return preview.body_velocity[:n], preview.body_acceleration[:n]

    def _linearize(self, x0: FloatArray) -> bool:
        """Refresh the prediction matrices in A; True when A's values changed."""
        if not self._varying:
            if self._phi_lin is None:
                self._phi_lin = x0[:3].copy()
            return False
        N = self.horizon
        if self.config.linearization is LinearizationMode.LTV and self._x_pred is not None:
            points = np.empty((N + 1, self.nx))
            points[:N] = self._x_pred[1:]
            points[N] = self._x_pred[N]
            points[0] = x0
            self._linearize_all(points, exact=self.config.exact_discretization)
            return True
        if self._phi_lin is not None:
            moved = self._speed_map @ (x0[:3] - self._phi_lin)
            if abs(moved).max() <= self._relin_threshold:
                return False
        self._phi_lin = x0[:3].copy()
        points = np.zeros((N + 1, self.nx))
        points[:, :3] = x0[:3]
        self._linearize_all(points, exact=self.config.exact_discretization, uniform=True)
        return True

    def _linearize_all(
        self, points: FloatArray, *, exact: bool, uniform: bool | None = None
    ) -> None:
        """Write the QP data linearised at ``points`` (N+1, 6) (:meth:`LMPCQPData.linearize`);
        ``uniform``: all rows equal (checked when None)."""
        self.linearization_points = points  # diagnostics: where the current QP was built
        self._data.linearize(points, exact=exact, uniform=uniform)
        self.linearization_count += 1

    def _solve(self, *, cold: bool, start: float) -> SolveOutcome:
        """Solve; without a warm start, on to the accuracy of ``cold_start_eps`` from the
        equality-constrained QP's optimum (:func:`.eqp_start.cold_solve`), within what the step
        budget has left. The cold-start budget is spent once per ``reset``. Step 0 after
        :meth:`prepare` with the prepared QP's very data takes the prepared solve (0
        iterations, no solve time: it is the same deterministic computation, done before)."""
        if self._reuse is not None:
            res, self._reuse = self._reuse, None
            return replace(res, iterations=0, solve_time_s=0.0)
        cfg = self.config.solver
        if not cold or cfg.cold_start_eps is None:
            res = self._solver.solve()
        else:
            res = cold_solve(
                self._solver,
                cfg,
                self._cold_start,
                lambda: self._time_limit(self.budget.solver_limit(start)),
            )
        if self._preparing:
            self._prepared = (self._prepared[0], res) if self._prepared is not None else None
        return res

    def _warm_start(self, x0: FloatArray, q: FloatArray, lo: FloatArray, hi: FloatArray) -> None:
        """Shifted previous plan; without one, the equality-constrained QP's optimum
        (:mod:`.eqp_start`) or, with ``ColdStart.PLAIN``, x0 and u_prev held."""
        self._cold_start = None
        if self._preparing:
            self._prepared = ((q.copy(), lo.copy(), hi.copy(), self._a_sent.copy()), None)
        if not self.config.solver.warm_start:
            return
        lay = self.layout
        if self._ws_current:
            prepared, self._prepared = self._prepared, None
            if prepared is not None and _same_data(prepared[0], (q, lo, hi, self._a_sent)):
                # Step 0 with prepare's very QP: its solve, which OSQP still holds, is reused.
                self._reuse = prepared[1]
                return
            # Step 0's prepared plan: this step's own, unshifted; x_0 the measurement.
            z = self._z_ws.copy()
            z[: self.nx] = x0 / lay.col_scale[: self.nx]
            self._solver.warm_start(z, self._y_ws)
            return
        if self._z_ws is None:
            start = None if self._eqp is None else self._eqp.start(lay.a_data(), q, lo, hi)
            self._cold_start = start
            if start is None:
                self._solver.warm_start(
                    self._data.initial_primal(x0, self._u_prev), np.zeros(lay.m)
                )
            else:
                self._solver.warm_start(start.z, start.y)
            return
        # Shifted plan made consistent with this step's data (LMPCQPData.shifted_primal).
        z = self._data.shifted_primal(self._z_ws, x0)
        if self._pose_rows is not None:
            self._pose_rows.warm_start(z)
        self._solver.warm_start(z, self._y_ws[lay.y_shift])

    def _accept(
        self,
        res: SolveOutcome,
        status: SolverStatus,
        kind: FallbackKind,
        solve_time: float,
        iterations: int,
        start: float,
    ) -> ControlResult:
        """Apply the first input of a solve (accurate, or checked: ``kind`` CAPPED_SOLVE for
        an iterate stopped by a cap, which counts as a fallback)."""
        x_pred, u_pred = self._data.unpack(res.x)
        self._z_ws, self._y_ws, self._ws_current = res.x, res.y, False
        self._x_pred = x_pred
        self._plan, self._plan_age = u_pred, 0
        if kind is not FallbackKind.NONE:
            self.fallback_count += 1
        # np.clip's Python wrappers cost ~5 µs here; the same values (NaN passes both).
        voltages = np.minimum(np.maximum(u_pred[0], -self._u_max), self._u_max)
        self._u_prev = voltages
        # The plan's friction effort is a diagnostic: computed when the record's field is read.
        return DeferredEffortResult.deferred(
            self._data.deferred_effort(x_pred, u_pred),
            voltages=voltages,
            status=status,
            solve_time_s=solve_time,
            step_time_s=time.perf_counter() - start,
            iterations=iterations,
            fallback=kind,
            fallback_count=self.fallback_count,
            predicted_states=x_pred,
            predicted_inputs=u_pred,
            planned_voltages=u_pred[0].copy(),
        )

    def _fall_back(
        self,
        x0: FloatArray,
        status: SolverStatus,
        solve_time: float,
        iterations: int,
        start: float,
    ) -> ControlResult:
        """The next input of the stored plan if it passes the model check from the measured
        state, else :class:`SafeBrake` (which also drops the plan)."""
        self.fallback_count += 1
        self._plan_age += 1
        lay = self.layout
        candidate = None
        if self._plan is not None and self._plan_age < self.horizon:
            candidate = self._plan[self._plan_age]
        choice = self.fallback.choose(x0, self._w, candidate)
        if choice.kind is FallbackKind.SAFE_BRAKE:
            self._plan = None  # a plan that failed its check is not tried again
        if self._z_ws is not None and not self._ws_current:
            # Keep the warm start moving with time so a later solve starts from the plan.
            self._z_ws, self._y_ws = self._z_ws[lay.z_shift], self._y_ws[lay.y_shift]
        self._ws_current = False  # a prepared plan is now the last step's
        if self._x_pred is not None:
            self._x_pred = np.vstack([self._x_pred[1:], self._x_pred[-1:]])
        voltages = np.clip(np.nan_to_num(choice.planned), -self._u_max, self._u_max)
        self._u_prev = voltages
        return ControlResult(
            voltages=voltages,
            status=status,
            solve_time_s=solve_time,
            step_time_s=time.perf_counter() - start,
            iterations=iterations,
            fallback=choice.kind,
            fallback_count=self.fallback_count,
            planned_voltages=choice.planned,
        )
