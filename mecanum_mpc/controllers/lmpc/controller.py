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
(:mod:`~mecanum_mpc.controllers.lmpc.pose_error`, derivation and error there; kept at every
second node by default, the others eliminated exactly:
:mod:`~mecanum_mpc.controllers.lmpc.pose_grid`), and the cost gains Σ_{k=1}^{N} e_kᵀ·W_p·e_k
(``TrackingWeights.position``, ``heading``).
:meth:`LinearMPC.set_pose` gives the current pose before each step; the preview must carry the
reference's poses. The velocity mode's QP is unchanged (the pose variables and rows come after
all others and exist only in pose mode).

Soft constraint: one slack per stage covers all wheels and both ends, with an exact L1 penalty
and a small quadratic term, so the QP stays feasible; ``ConstraintMode.HARD`` drops the slacks.
With OPERATING_POINT the whole horizon uses the model linearised at the current speed, so the
gyroscopic term of the later stages is extrapolated (m·Δω_R·Δv over the horizon, not over one
interval); the first interval, the one applied, is bounded as above. LTV removes that error.

QP solver (``LMPCConfig.qp_solver``): OSQP on the sparse QP (default), or DAQP on the same QP
condensed (the states eliminated, :mod:`~mecanum_mpc.controllers.lmpc.condensed`, solved exactly
by a dual active-set method, :mod:`~mecanum_mpc.controllers.daqp_workspace`), behind the same
solve chain; velocity tracking only.

Solving (:mod:`~mecanum_mpc.controllers.lmpc.solve_chain`, :class:`SolveChain`): the accuracy
of the cold start, the accept / check / fallback chain on a failed or capped solve, the step
budget and step 0 prepared before the clock (:meth:`LinearMPC.prepare`). The QP pieces are
built once by :func:`~mecanum_mpc.controllers.lmpc.qp_build.build_qp`.

Feedback phase. After ``prepare_next`` the next step, if nothing but the measurement changed,
only writes x_0 and solves (:mod:`~mecanum_mpc.controllers.lmpc.prepared`,
:mod:`~mecanum_mpc.controllers.lmpc.advance`); with DAQP the plan's states and duals are
computed when read (:mod:`~mecanum_mpc.controllers.lmpc.deferred_plan`).

Cost per step: BENCHMARKS.md (``benchmarks/bench_lmpc.py``; two trees per phase:
``benchmarks/compare_trees.py``). The plan's friction effort is computed when the result's
field is read (:class:`~mecanum_mpc.controllers.base.DeferredEffortResult`). OSQP: ~11–13 µs
per ADMM iteration plus ~25 µs per solve, median 5 iterations warm; a re-linearisation (~14 %
of the steps) adds ~45 µs (series ZOH) and ~85 µs (OSQP's matrix update).
"""

from __future__ import annotations

import math
import time

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from mecanum_mpc.casadi_lock import builds_casadi
from mecanum_mpc.controllers.base import ControlResult
from mecanum_mpc.controllers.budget import StepBudget
from mecanum_mpc.controllers.disturbance import validate_load_torque, validate_traction
from mecanum_mpc.controllers.fallback import CheckedFallback, InputCheck, SafeBrake
from mecanum_mpc.controllers.lmpc.config import (
    LinearizationMode,
    LMPCConfig,
    LMPCSolveError,
    QPSolver,
)
from mecanum_mpc.controllers.lmpc.eqp_start import EqualityStart
from mecanum_mpc.controllers.lmpc.linearization import Linearizer
from mecanum_mpc.controllers.lmpc.prediction import PredictionModel
from mecanum_mpc.controllers.lmpc.prepared import PreparedSteps, _Prepared
from mecanum_mpc.controllers.lmpc.qp_build import build_qp, cost_matrix
from mecanum_mpc.controllers.lmpc.qp_layout import VariableScaling
from mecanum_mpc.controllers.lmpc.solve_chain import SolveChain
from mecanum_mpc.controllers.nmpc.pose_state import validate_pose
from mecanum_mpc.controllers.osqp_workspace import ColdStart, OSQPSettings, OSQPWorkspace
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
    "QPSolver",
    "VariableScaling",
]


# ndarray.sum without its Python-level wrapper (~1 µs a call): the step's finiteness test.
_sum = np.add.reduce

# Share of the step budget kept back from OSQP for the model check and the result [-].
_BUDGET_RESERVE = 0.1


class LinearMPC(PreparedSteps):
    """Linearised MPC on OSQP (see module docstring); implements the ``Controller`` protocol.

    Parameters
    ----------
    config : the controller's description

    Attributes
    ----------
    sample_time_s, horizon : from the tuning
    model, prediction : the CasADi model and its identified structure
    layout : the fixed QP layout
    fallback : the checked fallback chain; budget : the step budget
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
        qp = build_qp(config, self.model, self.prediction, self._rows)
        self.layout, self._pose_rows, self._terminal = qp.layout, qp.pose_rows, qp.terminal
        self._data = qp.data
        self._linearizer = Linearizer(
            qp.data,
            config.linearization,
            self._speed_map,
            config.relinearize_threshold,
            exact=config.exact_discretization,
            varying=self._varying,
        )
        self.setup_count = 1
        # Warm start, solve, accept / check / fall back, and what a step leaves for the next.
        self._chain = SolveChain(
            qp.solver,
            qp.eqp,
            qp.data,
            qp.pose_rows,
            self.fallback,
            self.budget,
            config.daqp if config.qp_solver is QPSolver.DAQP else config.solver,
            strict=config.strict,
            u_max=self._u_max,
        )
        # Lost samples and sensor faults are handled before the QP sees them (supervision).
        self.supervisor = MeasurementSupervisor(self.model, self.sample_time_s, tuning.supervision)
        self.reset()
        zero = np.zeros((self.horizon + 1, 3))
        q = self._data.cost_vector(zero, zero, np.zeros(self.nu))
        self._chain.solve_at_rest(q, *self._data.bounds(np.zeros(self.nx), np.zeros(self.nu)))

    # What the solve chain holds (read by tests, benchmarks and the C export) -----------------
    @property
    def _solver(self) -> OSQPWorkspace:
        return self._chain.solver

    @property
    def _eqp(self) -> EqualityStart | None:
        return self._chain.eqp

    @property
    def _a_sent(self) -> FloatArray:
        """A's values OSQP holds."""
        return self._chain.a_sent

    @property
    def fallback_count(self) -> int:
        """Steps since ``reset`` that fell back (or applied a capped solve)."""
        return self._chain.fallback_count

    @property
    def linearization_count(self) -> int:
        """Linearisations since ``reset``."""
        return self._linearizer.count

    @property
    def linearization_points(self) -> FloatArray:
        """(N+1, nx) states the current QP's stages were linearised at."""
        return self._linearizer.points

    def _cost_matrix(self) -> sp.csc_matrix:
        """The QP's cost matrix P in SI variables (:func:`.qp_build.cost_matrix`)."""
        return cost_matrix(self.layout, self.config, self._velocity_map, self._terminal)

    # Public API -----------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget warm starts, the stored plan, counters and the last applied voltage."""
        self._fast: _Prepared | None = None
        self._chain.reset()
        self._linearizer.reset()
        if self._pose_rows is not None:
            self._pose_rows.pose = None
        self._set_load(np.zeros(self.nu))
        self.set_traction(None)
        self.budget.reset()
        self.supervisor.reset()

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
        self._pose_rows.pose = value

    @property
    def predicted_pose_error(self) -> FloatArray | None:
        """The last accepted plan's pose errors e_0..e_N (N+1, 3) [m, m, rad] in the
        reference's path frame (pose tracking; None otherwise or before a plan)."""
        if self._pose_rows is None or self._chain.z_ws is None:
            return None
        return self._pose_rows.unpack(self._chain.z_ws)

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
        fast, self._fast = self._fast, None
        if fast is not None and self._prepared_for(fast, v_ref, a_ref):
            return self._feedback(time_s, x0, start)
        u_prev = self._chain.u_prev
        with np.errstate(all="ignore"):
            a_changed = self._linearize(x0)
            if self._data.a_dirty:  # a traction change rewrote friction rows (load transfer)
                a_changed, self._data.a_dirty = True, False
            q = self._data.cost_vector(v_ref, a_ref, u_prev)
            lo, hi = self._data.bounds(x0, u_prev)
            if self._pose_rows is not None:
                a_changed = self._pose_rows.update_step(preview, v_ref, lo, hi, a_changed)
            a_data = self.layout.a_data() if a_changed else None
            # One reduction: any NaN/inf (or an overflow, treated the same) makes it non-finite;
            # the rows refreshed at a linearisation are summed then (LMPCQPData.refresh).
            total = _sum(q) + self._data.vector_total
            if a_data is not None:
                total += _sum(a_data)
        if math.isfinite(total):
            return self._chain.run(time_s, x0, self._w, (q, lo, hi, a_data), start)
        # Data the solver must not see; force a fresh linearisation next step.
        self._linearizer.invalidate()
        return self._chain.run(time_s, x0, self._w, None, start)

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
        self._chain.update_budget(
            max_iter=max_iter, eps_abs=eps_abs, eps_rel=eps_rel, time_limit_s=time_limit_s
        )

    # Per-step pieces ----------------------------------------------------------------------------
    def _measured_state(self, measurement: Measurement | NDArray) -> FloatArray:
        """The model state (q̇, i) (nx,) of a :class:`Measurement` or of its channels (φ, i),
        shape (2n,): the same for the paper's robot, (K⁺·φ, i) for n >= 4 (the least-squares
        body velocity of the measured wheel speeds)."""
        n = self.nu
        supervisor = self.supervisor
        if measurement is supervisor.acting:
            # The supervisor's sample: its channels are read, shape-checked and finite.
            x = supervisor.acting_state
        elif isinstance(measurement, Measurement):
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
        if not (measurement is supervisor.acting or np.isfinite(x).all()):
            raise ValueError(f"measurement must be finite, got {x.tolist()}")
        if self._to_state is not None:
            x = np.concatenate([self._to_state @ x[:n], x[n:]])
        return x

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
        """Refresh the prediction matrices in A (:meth:`Linearizer.update`); True when A's
        values changed."""
        return self._linearizer.update(x0, self._chain.x_pred)
