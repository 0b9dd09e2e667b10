"""Linearised MPC on OSQP: sparse QP built once, updated every step.

Prediction. The CasADi model is linearised (gyroscopic terms included) either at the measured
operating point (:attr:`LinearizationMode.OPERATING_POINT`, re-linearised only when the body
velocity has moved more than ``relinearize_threshold`` since the last linearisation, with the
exact zero-order hold) or stage by stage along the previous predicted trajectory
(:attr:`LinearizationMode.LTV`, every step). The model is LTI apart from the gyroscopic term,
which is bilinear in the body velocity, so the Jacobians are affine in the speeds and the zero-
order hold is a series in them: by default the per-step discretisation is the second-order
series of the exact ZOH (error ~5e-6 relative, numpy only); ``exact_discretization=True`` calls
scipy's matrix exponential instead (see :mod:`~mecanum_mpc.controllers.lmpc_prediction` for
both and for why the series is the default).

QP (layout in :mod:`~mecanum_mpc.controllers.qp_layout`). Cost, with e_k the body-velocity
error K⁻¹·φ_k − u*_ref,k and u_ff,k the reference's feed-forward voltage (inverse dynamics of
the preview's velocity and acceleration)::

    Σ_{k=1}^{N−1} e_kᵀ·Q_v·e_k + Σ_{k=0}^{N−1} [r·|u_k − u_ff,k|² + ρ·|u_k − u_{k−1}|²]
      + (x_N − x_ss,N)ᵀ·P_f·(x_N − x_ss,N) + Σ (l1·s + l2·s²),

u_{−1} the last applied voltage, P_f the discrete Riccati solution (python-control ``dare``) of
the model discretised at rest, x_ss,N the steady state of the last preview velocity. Without
``terminal_riccati`` the terminal term is the stage term. Constraints: |u_k| <= U_max (hard),
friction effort (below), optional rate and current limits.

Friction effort between samples. After a voltage step the current reaches its quasi-steady
value (u_k − φ/k_n)/R_A within ~1 ms (L_A/R_A ≈ 0.18 ms), and for the rest of the interval it
tracks that value as φ moves. With the gyroscopic force frozen over 10 ms, u_m is affine in
(φ, i), so along the interval it is affine in φ(t); φ moves monotonically over 10 ms (the
mechanical poles are ≥ 36 ms), so the quasi-steady effort at (φ_k, u_k) and at (φ_{k+1}, u_k)
bounds it over the whole interval. Both are constrained for every stage k. Residuals not
covered: the ~0.2 ms current transient between the previous and the new quasi-steady value
(its effort lies between the two bounded values), the lag of the current behind its
quasi-steady value (L_A/R_A·φ̇/(k_n·R_A), ~1e-3 A), the curvature of the gyroscopic term
within an interval (m·Δω_R·Δv, < 0.1 % of μN) and plant/model mismatch. With
``between_samples=False`` only the effort at the sample instants (the actual current) is
constrained, the formulation that exceeds the limit between samples.

Disturbance. :meth:`LinearMPC.set_load_torque` sets load torques w at the wheels (eq. 21),
held over the horizon: the dynamics rows get B_wd·w in their affine term (B_wd = Γ·B_w from the
same ZOH), the friction rows E_w·w (the load changes the accelerations and hence the contact
forces), and the feed-forward u_ff,k and the terminal x_ss,N are the inverse dynamics with w.
The QP's matrices do not depend on w; only vectors change.

Soft constraint: one slack per stage covers all wheels and both ends, with an exact L1 penalty
and a small quadratic term, so the QP stays feasible; ``ConstraintMode.HARD`` drops the slacks.
With OPERATING_POINT the whole horizon uses the model linearised at the current speed, so the
gyroscopic term of the later stages is extrapolated (m·Δω_R·Δv over the horizon, not over one
interval); the first interval, the one applied, is bounded as above. LTV removes that error.

Accuracy. OSQP's relative tolerance is relative to the largest entry of q, A'y and Pz; the
slack's L1 price (1e3) used to be that entry, so eps_rel = 1e-3 allowed a dual residual ~1
against voltage gradients ~1e-3: cold solves stopped volts from the optimum and warm-started
ones under model mismatch up to ~0.6 V. The slack column is now scaled by 1/l1
(:mod:`~mecanum_mpc.controllers.qp_layout`), and a solve without a warm start runs to
``OSQPSettings.cold_start_eps`` (first step after ``reset``; 1e-6, a few hundred iterations
once). The first input then equals the LQR law / the tightly solved QP to ~1e-4 V.

Cost per step (N = 25, dt = 10 ms, this 2-core machine shared with other jobs;
``python benchmarks/bench_lmpc.py``, figure eight + aggressive, 1459 steps after warm-up):
median ~0.13–0.15 ms, p99 ~0.7–1.1 ms (before this tuning 0.24–0.28 and ~0.8 ms). OSQP:
~11–13 µs per ADMM iteration plus ~25 µs per solve, median 5 iterations (the shifted warm
start with the measured x_0 and a model-consistent x_N; termination checked every 5); ~50 µs
of numpy around it (q from one product of the preview monomials, bounds written by slices into
persistent buffers, only x_0 and u_0's rate rows per step). A re-linearisation
(OPERATING_POINT: ~14 % of the steps on these references) adds ~45 µs for the series ZOH and
the slot writes and ~85 µs for OSQP's matrix update (one Ruiz pass and the refactorisation).
The p99 is set by runs of re-linearised steps where the friction bound is violated in the
plan (slack > 0, the L1 regime): 55–60 iterations each to the now meaningful tolerance (the
loose old criterion stopped there after 20–30).
"""

from __future__ import annotations

import math
import time

import control
import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from mecanum_mpc.controllers.base import ControlResult, FallbackKind, SolverStatus
from mecanum_mpc.controllers.disturbance import validate_load_torque
from mecanum_mpc.controllers.fallback import SafeBrake
from mecanum_mpc.controllers.lmpc_config import LinearizationMode, LMPCConfig, LMPCSolveError
from mecanum_mpc.controllers.lmpc_prediction import PredictionModel
from mecanum_mpc.controllers.osqp_workspace import (
    STATUS_MAP,
    OSQPSettings,
    OSQPWorkspace,
    SolveOutcome,
)
from mecanum_mpc.controllers.qp_layout import NU, NX, QPLayout, VariableScaling
from mecanum_mpc.controllers.tuning import ConstraintMode
from mecanum_mpc.model import PlatformModel, quasi_steady_current
from mecanum_mpc.signals import Measurement, ReferencePreview

FloatArray = NDArray[np.float64]

__all__ = [
    "LMPCConfig",
    "LMPCSolveError",
    "LinearMPC",
    "LinearizationMode",
    "OSQPSettings",
    "VariableScaling",
]


_ACCEPTED = (SolverStatus.SOLVED, SolverStatus.SOLVED_INACCURATE)


def _larger(a: FloatArray, b: FloatArray) -> FloatArray:
    """Elementwise the one of a, b with the larger magnitude (a on ties)."""
    return np.where(np.abs(b) > np.abs(a), b, a)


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

    def __init__(self, config: LMPCConfig) -> None:
        if not isinstance(config, LMPCConfig):
            raise ValueError(f"config must be an LMPCConfig, got {type(config).__name__}")
        self.config = config
        tuning = config.tuning
        cons = tuning.constraints
        self.sample_time_s = tuning.sample_time_s
        self.horizon = tuning.horizon
        prm = config.params
        self.model = PlatformModel(prm, gyroscopic=config.gyroscopic)
        self.prediction = PredictionModel(self.model, self.sample_time_s)
        self.brake = SafeBrake(self.model)
        self._k = self.model.speed_matrix
        self._k_inv = np.linalg.inv(self._k)
        self._u_max = prm.supply_voltage_v
        self._soft = cons.friction_mode is ConstraintMode.SOFT
        self._between = cons.between_samples
        self._effort = self.prediction.effort_qs if self._between else self.prediction.effort_sample
        self._varying = bool(np.any(self.prediction.Aphi) or np.any(self._effort.Dphi))

        current = None
        if cons.current_limit_a is not None:
            d_phi = np.diag(quasi_steady_current(prm, np.eye(3), np.zeros((3, 3)))).copy()
            d_u = np.diag(quasi_steady_current(prm, np.zeros((3, 3)), np.eye(3))).copy()
            current = (d_phi, d_u)
        self.layout = QPLayout(
            self.horizon,
            soft=self._soft,
            rate_limit=cons.voltage_rate_limit_v_per_s is not None and self.horizon > 1,
            current_limit=current is not None,
            friction_ends=(0, 1) if self._between else (1,),
            effort_columns=self._effort.state_columns,
            effort_input=self._effort.Eu,
            current_coefficients=current,
            scaling=config.scaling,
            # The slack in units of 1/l1 keeps the L1 price out of OSQP's relative tolerance
            # (qp_layout); its column in A is then ~1e-3, which only OSQP's equilibration
            # repairs: without it (scaling=0) the slack converged so slowly that the plans
            # exceeded the friction bound by up to 0.6 %, so keep the physical slack there.
            slack_scale=1.0 / cons.friction_l1_penalty if config.solver.scaling > 0 else 1.0,
        )
        self._terminal = self._terminal_weight()
        self._build_bounds()
        self._build_index_maps()
        self.linearization_count = 0
        self._w = np.zeros(3)
        self._effort_w = np.zeros(3)
        self._linearize_all(np.zeros((self.horizon + 1, NX)), exact=True)
        P = self.layout.scale_p(self._cost_matrix())
        self._solver = OSQPWorkspace(
            P,
            self._q_buf,
            self.layout.a_matrix(),
            self._lo_buf,
            self._hi_buf,
            config.solver.osqp_kwargs(),
        )
        self.setup_count = 1
        self.reset()

    # Construction ---------------------------------------------------------------------------
    def _terminal_weight(self) -> FloatArray:
        w = self.config.tuning.weights
        cv = self._k_inv @ np.eye(3, NX)
        q_state = cv.T @ w.velocity_matrix @ cv
        if not w.terminal_riccati:
            return q_state
        rest = self.prediction.discretize_exact(np.zeros(NX))
        r = max(w.voltage, 1e-9) * np.eye(NU)  # dare needs R > 0
        P, _, _ = control.dare(rest.Ad, rest.Bd, q_state, r)
        return 0.5 * (P + P.T)

    def _cost_matrix(self) -> sp.csc_matrix:
        w, cons = self.config.tuning.weights, self.config.tuning.constraints
        cv = self._k_inv @ np.eye(3, NX)
        return self.layout.cost_matrix(
            stage_state=cv.T @ w.velocity_matrix @ cv,
            terminal_state=self._terminal,
            voltage=w.voltage,
            voltage_rate=w.voltage_rate,
            # A tiny floor keeps the slack's curvature positive even with l2 = 0.
            slack=max(cons.friction_l2_penalty, 1e-9),
        )

    def _build_bounds(self) -> None:
        lay, cons = self.layout, self.config.tuning.constraints
        inf = 1e30  # OSQP_INFTY: larger bounds are treated as absent
        lo, hi = np.full(lay.m, -inf), np.full(lay.m, inf)
        lo[lay.rows_voltage], hi[lay.rows_voltage] = -self._u_max, self._u_max
        if lay.rows_slack is not None:
            lo[lay.rows_slack] = 0.0
        if lay.rows_rate is not None:
            step = cons.voltage_rate_limit_v_per_s * self.sample_time_s
            lo[lay.rows_rate], hi[lay.rows_rate] = -step, step
        if lay.rows_current is not None:
            lo[lay.rows_current] = -cons.current_limit_a
            hi[lay.rows_current] = cons.current_limit_a
        # Scaled l, u and q handed to OSQP (which copies them): the rows that change with the
        # linearisation or the load torque are rewritten in _refresh_vectors, the initial state,
        # the rate rows of u_0 and q every step; the others never change.
        self._lo_buf, self._hi_buf = lo * lay.row_scale, hi * lay.row_scale
        self._q_buf = np.zeros(lay.n)
        if lay.s_cols is not None:
            self._q_buf[lay.s_cols] = cons.friction_l1_penalty * lay.col_scale[lay.s_cols]
        self._rate_step = (
            None
            if cons.voltage_rate_limit_v_per_s is None
            else cons.voltage_rate_limit_v_per_s * self.sample_time_s
        )

    def _build_index_maps(self) -> None:
        """Flat index arrays, so that the per-step path is plain numpy slicing."""
        lay, N, w = self.layout, self.horizon, self.config.tuning.weights
        # The layout stores x_0..x_N, then u_0..u_{N−1}, init rows then dynamics rows, each
        # block contiguous: the per-step writes are slices.
        assert np.array_equal(lay.x_cols.ravel(), np.arange(NX * (N + 1)))
        assert np.array_equal(lay.u_cols.ravel(), lay.u_cols[0, 0] + np.arange(NU * N))
        assert np.array_equal(lay.rows_dyn.ravel(), NX + np.arange(NX * N))
        u0 = int(lay.u_cols[0, 0])
        self._sl_x_mid = slice(NX, NX * N)
        self._sl_x_last = slice(NX * N, NX * (N + 1))
        self._sl_u = slice(u0, u0 + NU * N)
        self._sl_u0 = slice(u0, u0 + NU)
        self._sl_dyn = slice(NX, NX * (N + 1))
        self._ir_u0 = lay.rows_voltage[0]
        fr = lay.rows_friction  # (N, n_end, sign, wheel)
        self._ir_fric_upper = fr[:, :, 0].ravel()
        self._ir_fric_lower = fr[:, :, -1].ravel()
        self._ix_ends = np.arange(N)[:, None] + np.asarray(lay.friction_ends)[None, :]
        cv = self._k_inv @ np.eye(3, NX)
        self._x_scale = lay.col_scale[lay.x_cols[0]].copy()
        self._u_scale = lay.col_scale[lay.u_cols[0]].copy()
        rs = lay.row_scale
        self._rs_init = rs[lay.rows_init]
        self._rs_dyn = rs[lay.rows_dyn.ravel()]
        self._rs_u0 = rs[self._ir_u0]
        self._rs_fric_upper = rs[self._ir_fric_upper]
        self._rs_fric_lower = rs[self._ir_fric_lower]
        # q in OSQP's (scaled) variables: v_ref (3,) -> q_x (6,); feed-forward -> q_u; x_ss -> q_N.
        self._q_velocity = (-2.0 * w.velocity_matrix @ cv) * self._x_scale
        self._q_voltage = -2.0 * w.voltage * self._u_scale
        self._q_rate = -2.0 * w.voltage_rate * self._u_scale
        # (i, u) = (v, a, v⊗v) @ G + g0 + w @ Gw, see PredictionModel.feedforward_map.
        self._ff_G, self._ff_g0, self._ff_gw = self.prediction.feedforward_map(self._k)
        self._q_ff_map = self._ff_G[:, 3:] * self._q_voltage
        # Terminal: q_N = Q_t·x_ss, x_ss = (K·v_N, i_ss(v_N, a = 0)); the acceleration rows
        # of the map are zero (steady state).
        q_t = -2.0 * self._terminal * self._x_scale[:, None]
        phi_rows = np.vstack([self._k.T, np.zeros((12, 3))])
        i_rows = self._ff_G[:, :3].copy()
        i_rows[3:6] = 0.0
        self._q_terminal_map = phi_rows @ q_t[:, :3].T + i_rows @ q_t[:, 3:].T
        self._q_terminal_i = q_t[:, 3:].T
        self._feats = np.zeros((N + 1, 15))
        self._cd = np.zeros((N, NX))
        self._bwd = np.zeros((N * NX, NU))
        self._fric_const = np.zeros((N, len(lay.friction_ends), NU))
        self._effort_cols = list(lay.effort_columns)

    # Public API -----------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget warm starts, the stored plan, counters and the last applied voltage."""
        self.fallback_count = 0
        self.linearization_count = 0
        self._u_prev = np.zeros(NU)
        self._plan: FloatArray | None = None
        self._plan_age = 0
        self._x_pred: FloatArray | None = None
        self._z_ws: FloatArray | None = None
        self._y_ws: FloatArray | None = None
        self._phi_lin: FloatArray | None = None
        self._set_load(np.zeros(3))

    def set_load_torque(self, load_torque_nm: ArrayLike) -> None:
        """Set the load torques M_w the prediction uses, held constant over the horizon.

        They enter the dynamics (the affine term B_wd·w of the ZOH), the friction efforts
        (E_w·w), the feed-forward voltages and the terminal steady state of the cost, and the
        braking fallback. ``reset()`` sets them back to zero.

        Parameters
        ----------
        load_torque_nm : shape (3,)  [N·m], at the wheels (eq. 21)

        Raises
        ------
        ValueError : not 3 finite numbers
        """
        self._set_load(validate_load_torque(load_torque_nm))

    def _set_load(self, w: FloatArray) -> None:
        self._w = w
        self._effort_w = self._effort.Ew @ w
        ff_const = self._ff_g0 + w @ self._ff_gw
        self._q_ff_const = ff_const[3:] * self._q_voltage
        self._q_terminal_const = ff_const[:3] @ self._q_terminal_i
        self._refresh_vectors()

    @property
    def load_torque(self) -> FloatArray:
        """The load torques M_w the prediction currently uses, shape (3,)  [N·m]."""
        return self._w.copy()

    def step(
        self, time_s: float, measurement: Measurement | NDArray, preview: ReferencePreview
    ) -> ControlResult:
        """One control step: linearise, update the QP, solve, apply or fall back.

        Parameters
        ----------
        time_s : current time  [s] (the preview carries the timing; unused otherwise)
        measurement : a :class:`Measurement` or the state x = (φ, i), shape (6,)  [rad/s, A]
        preview : reference rows 0..N (at least N+1 rows)

        Returns
        -------
        ControlResult with voltages (3,) within ±U_max and the diagnostics
        """
        start = time.perf_counter()
        x0 = self._measured_state(measurement)
        v_ref, a_ref = self._reference(preview)
        lay = self.layout
        with np.errstate(all="ignore"):
            a_changed = self._linearize(x0)
            q = self._cost_vector(v_ref, a_ref)
            lo, hi = self._bounds(x0)
            a_data = lay.a_data() if a_changed else None
            # One reduction: any NaN/inf (or an overflow, treated the same) makes it non-finite;
            # the rows refreshed at a linearisation are summed then (_refresh_vectors).
            total = q.sum() + self._vector_total
            if a_data is not None:
                total += a_data.sum()
        finite = math.isfinite(total)
        if finite:
            self._solver.update(q, lo, hi, a_data)
            self._warm_start(x0)
            res = self._solve(cold=self._z_ws is None)
            status = STATUS_MAP.get(res.status, SolverStatus.NUMERICAL_ERROR)
            if status in _ACCEPTED and not math.isfinite(res.x.sum()):
                status = SolverStatus.NUMERICAL_ERROR
            solve_time, iterations = res.solve_time_s, res.iterations
        else:
            # Data the solver must not see; force a fresh linearisation next step.
            self._phi_lin = None
            status, solve_time, iterations = SolverStatus.NUMERICAL_ERROR, 0.0, 0
        if status in _ACCEPTED:
            return self._accept(res, status, solve_time, iterations, start)
        if self.config.strict:
            raise LMPCSolveError(f"OSQP returned {status.value} at t = {time_s} s")
        return self._fall_back(x0, status, solve_time, iterations, start)

    def update_solver_budget(
        self,
        *,
        max_iter: int | None = None,
        eps_abs: float | None = None,
        eps_rel: float | None = None,
        time_limit_s: float | None = None,
    ) -> None:
        """Change the solver's budget between steps without rebuilding the workspace.

        Raises ``ValueError`` for a non-positive value.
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
        self._solver.update_settings(**changes)

    # Per-step pieces ----------------------------------------------------------------------------
    @staticmethod
    def _measured_state(measurement: Measurement | NDArray) -> FloatArray:
        if isinstance(measurement, Measurement):
            x = measurement.state
        else:
            x = np.asarray(measurement, dtype=float)
            if x.shape != (NX,):
                raise ValueError(f"measurement state must have shape (6,), got {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ValueError(f"measurement must be finite, got {x.tolist()}")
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
        """Refresh the prediction matrices in A; True when A's values changed."""
        if not self._varying:
            if self._phi_lin is None:
                self._phi_lin = x0[:3].copy()
            return False
        N = self.horizon
        if self.config.linearization is LinearizationMode.LTV and self._x_pred is not None:
            points = np.empty((N + 1, NX))
            points[:N] = self._x_pred[1:]
            points[N] = self._x_pred[N]
            points[0] = x0
            self._linearize_all(points, exact=self.config.exact_discretization)
            return True
        if self._phi_lin is not None:
            moved = self._k_inv @ (x0[:3] - self._phi_lin)
            if np.max(np.abs(moved)) <= self.config.relinearize_threshold:
                return False
        self._phi_lin = x0[:3].copy()
        points = np.zeros((N + 1, NX))
        points[:, :3] = x0[:3]
        self._linearize_all(points, exact=self.config.exact_discretization, uniform=True)
        return True

    def _linearize_all(
        self, points: FloatArray, *, exact: bool, uniform: bool | None = None
    ) -> None:
        """Write A_d, B_d, c_d and the friction rows linearised at ``points`` (N+1, 6);
        ``uniform``: all rows equal (checked when None)."""
        lay, N = self.layout, self.horizon
        self.linearization_points = points  # diagnostics: where the current QP was built
        if uniform is None:
            uniform = bool(np.all(points == points[0]))
        # A uniform linearisation is computed once and broadcast over the stages.
        stage_points = points[:1] if uniform else points[:N]
        if exact:
            discs = [self.prediction.discretize_exact(p) for p in stage_points]
            Ad = np.stack([d.Ad for d in discs])
            Bd = np.stack([d.Bd for d in discs])
            Bwd = np.stack([d.Bwd for d in discs])
            cd = np.stack([d.cd for d in discs])
        else:
            Ad, Bd, Bwd, cd = self.prediction.discretize_series_with_load(stage_points)
        n_end = len(lay.friction_ends)
        if uniform:
            D, const = self._effort.linearize(points[:1])
            D, const = D[:, None], const[:, None]  # (1, 1, 3, 6), (1, 1, 3): broadcast below
        else:
            at_end = points[self._ix_ends]  # (N, n_end, 6)
            D, const = self._effort.linearize(at_end.reshape(-1, NX))
            D, const = D.reshape(N, n_end, NU, NX), const.reshape(N, n_end, NU)
        self._fric_D = D
        self._fric_const[:] = const
        # The slots are contiguous slices of the COO values, so these are broadcasting writes
        # into views (np.broadcast_to + ravel cost ~7 µs each here).
        vals = lay.coo_values
        vals[lay.slot_ad].reshape(-1, NX * NX)[:] = Ad.reshape(-1, NX * NX)
        vals[lay.slot_bd].reshape(-1, NX * NU)[:] = Bd.reshape(-1, NX * NU)
        shape = (N, n_end, lay.n_sign, NU, len(lay.effort_columns))
        vals[lay.slot_friction].reshape(shape)[:] = D[..., self._effort_cols][:, :, None]
        # Last stage's model, for the warm start's tail (see _warm_start).
        self._ad_last, self._bd_last = Ad[-1], Bd[-1]
        self._cd[:] = cd
        # (6·N, 3): w -> the load's share of the affine terms.
        self._bwd.reshape(N, NX, NU)[:] = Bwd
        self._fric_uniform = (D[0, 0], const[0, 0]) if uniform else None
        self.linearization_count += 1
        self._refresh_vectors()

    def _refresh_vectors(self) -> None:
        """Rewrite the bounds that depend on the linearisation and the load torque."""
        lo, hi = self._lo_buf, self._hi_buf
        rhs = -(self._cd.ravel() + self._bwd @ self._w)
        self._dyn_rhs_last = rhs[-NX:]
        lo[self._sl_dyn] = hi[self._sl_dyn] = rhs * self._rs_dyn
        bound = self.config.tuning.constraints.friction_bound
        const = (self._fric_const + self._effort_w).ravel()  # (N, n_end, 3) flattened
        hi[self._ir_fric_upper] = (bound - const) * self._rs_fric_upper
        lo[self._ir_fric_lower] = (-bound - const) * self._rs_fric_lower
        with np.errstate(all="ignore"):
            self._vector_total = float(rhs.sum() + const.sum())

    def _cost_vector(self, v_ref: FloatArray, a_ref: FloatArray) -> FloatArray:
        """Linear cost term q in OSQP's variables (½·zᵀPz + qᵀz convention).

        Stages 1..N−1 track v_ref; the voltages of stages 0..N−1 are pulled to the preview's
        feed-forward; x_N to the steady state of the last preview velocity (terminal cost).
        Both are affine in the monomials f = (v, a, v⊗v) of the preview rows (see
        :meth:`PredictionModel.feedforward_map`), so each block is one product.
        """
        N, q, f = self.horizon, self._q_buf, self._feats
        f[:, :3] = v_ref
        f[:, 3:6] = a_ref
        f[:, 6:] = (v_ref[:, :, None] * v_ref[:, None, :]).reshape(N + 1, 9)
        q[self._sl_x_mid] = (v_ref[1:N] @ self._q_velocity).ravel()
        q_u = f[:N] @ self._q_ff_map + self._q_ff_const
        q_u[0] += self._q_rate * self._u_prev
        q[self._sl_u] = q_u.ravel()
        q[self._sl_x_last] = f[N] @ self._q_terminal_map + self._q_terminal_const
        return q

    def _bounds(self, x0: FloatArray) -> tuple[FloatArray, FloatArray]:
        """l, u in OSQP's rows; only the initial state and the rate rows of u_0 change here."""
        lo, hi = self._lo_buf, self._hi_buf
        lo[:NX] = hi[:NX] = x0 * self._rs_init
        if self._rate_step is not None:
            lo[self._ir_u0] = np.maximum(-self._u_max, self._u_prev - self._rate_step) * self._rs_u0
            hi[self._ir_u0] = np.minimum(self._u_max, self._u_prev + self._rate_step) * self._rs_u0
        return lo, hi

    def _solve(self, *, cold: bool) -> SolveOutcome:
        """Solve; without a warm start to the tighter cold-start tolerance and budget.

        From a cold start the default tolerance stops far from the optimum (the first
        voltages were measured a volt and more off); the shifted warm starts of the later steps
        start near it. The cold-start budget is spent once per ``reset``.
        """
        cfg = self.config.solver
        if not cold or cfg.cold_start_eps is None:
            return self._solver.solve()
        self._solver.update_settings(
            eps_abs=min(cfg.cold_start_eps, cfg.eps_abs),
            eps_rel=min(cfg.cold_start_eps, cfg.eps_rel),
            max_iter=max(cfg.cold_start_max_iter, cfg.max_iter),
        )
        try:
            return self._solver.solve()
        finally:
            self._solver.update_settings(
                eps_abs=cfg.eps_abs, eps_rel=cfg.eps_rel, max_iter=cfg.max_iter
            )

    def _warm_start(self, x0: FloatArray) -> None:
        if not self.config.solver.warm_start:
            return
        lay = self.layout
        if self._z_ws is None:
            z = np.zeros(lay.n)
            z[lay.x_cols] = x0
            z[lay.u_cols] = self._u_prev
            self._solver.warm_start(z / lay.col_scale, np.zeros(lay.m))
            return
        # Shifted plan, made consistent with this step's data: x_0 is the measurement (the
        # init row), x_N the last stage's model applied to (x_{N−1}, u_{N−1}) instead of a
        # repeated x_N, so the dynamics rows start with no residual at the tail. Measured on the
        # figure-eight and aggressive closed loops (N = 25): mean 8.7 -> 5.1 ADMM iterations to
        # convergence, median step iterations 10 -> 5 (termination checked every 5).
        N = self.horizon
        z = self._z_ws[lay.z_shift]
        sx, su = self._x_scale, self._u_scale
        z[:NX] = x0 / sx
        x_prev = z[lay.x_cols[N - 1]] * sx
        u_last = z[lay.u_cols[N - 1]] * su
        x_n = self._ad_last @ x_prev + self._bd_last @ u_last - self._dyn_rhs_last
        z[lay.x_cols[N]] = x_n / sx
        self._solver.warm_start(z, self._y_ws[lay.y_shift])

    def _accept(
        self,
        res: SolveOutcome,
        status: SolverStatus,
        solve_time: float,
        iterations: int,
        start: float,
    ) -> ControlResult:
        N = self.horizon
        z = res.x * self.layout.col_scale
        x_pred = z[: NX * (N + 1)].reshape(N + 1, NX)
        u_pred = z[self._sl_u].reshape(N, NU)
        self._z_ws, self._y_ws = res.x, res.y
        self._x_pred = x_pred
        self._plan, self._plan_age = u_pred, 0
        voltages = np.clip(u_pred[0], -self._u_max, self._u_max)
        self._u_prev = voltages
        return ControlResult(
            voltages=voltages,
            status=status,
            solve_time_s=solve_time,
            step_time_s=time.perf_counter() - start,
            iterations=iterations,
            fallback=FallbackKind.NONE,
            fallback_count=self.fallback_count,
            predicted_states=x_pred,
            predicted_inputs=u_pred,
            predicted_friction_effort=self._predicted_effort(x_pred, u_pred),
        )

    def _predicted_effort(self, x_pred: FloatArray, u_pred: FloatArray) -> FloatArray:
        """The constrained effort of each stage: the end with the larger magnitude, (N, 3)."""
        if self._fric_uniform is not None:
            N, (D, const) = self.horizon, self._fric_uniform
            xd = x_pred @ D.T
            base = u_pred @ self._effort.Eu.T + (const + self._effort_w)
            ends = self.layout.friction_ends
            first = xd[ends[0] : ends[0] + N] + base
            return first if len(ends) == 1 else _larger(first, xd[ends[1] : ends[1] + N] + base)
        x_end = x_pred[self._ix_ends]  # (N, n_end, 6)
        e = np.einsum("kewj,kej->kew", self._fric_D, x_end)
        e += (u_pred @ self._effort.Eu.T)[:, None, :] + self._fric_const + self._effort_w
        if e.shape[1] == 1:
            return e[:, 0]
        return _larger(e[:, 0], e[:, 1])

    def _fall_back(
        self,
        x0: FloatArray,
        status: SolverStatus,
        solve_time: float,
        iterations: int,
        start: float,
    ) -> ControlResult:
        self.fallback_count += 1
        self._plan_age += 1
        lay = self.layout
        if self._plan is not None and self._plan_age < self.horizon:
            voltages, kind = self._plan[self._plan_age], FallbackKind.SHIFTED_PLAN
        else:
            voltages, kind = self.brake.voltages(x0, self._w), FallbackKind.SAFE_BRAKE
        if self._z_ws is not None:
            # Keep the warm start moving with time so a later solve starts from the plan.
            self._z_ws, self._y_ws = self._z_ws[lay.z_shift], self._y_ws[lay.y_shift]
        if self._x_pred is not None:
            self._x_pred = np.vstack([self._x_pred[1:], self._x_pred[-1:]])
        voltages = np.clip(np.nan_to_num(voltages), -self._u_max, self._u_max)
        self._u_prev = voltages
        return ControlResult(
            voltages=voltages,
            status=status,
            solve_time_s=solve_time,
            step_time_s=time.perf_counter() - start,
            iterations=iterations,
            fallback=kind,
            fallback_count=self.fallback_count,
        )
