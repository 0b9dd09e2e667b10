"""Construction of the linearised MPC's QP pieces, once per controller.

:func:`build_qp` assembles what :class:`~mecanum_mpc.controllers.lmpc.LinearMPC` builds at
construction and reuses on every step: the fixed sparse layout
(:class:`~mecanum_mpc.controllers.lmpc.qp_layout.QPLayout`), the pose-error rows (pose
tracking), the terminal weight, the per-step data buffers
(:class:`~mecanum_mpc.controllers.lmpc.qp_data.LMPCQPData`) written at rest, the cost matrix,
the OSQP workspace (``setup`` once) and the equality-constrained cold start
(:mod:`~mecanum_mpc.controllers.lmpc.eqp_start`). The formulation (cost, terminal term,
constraints) is documented in :mod:`~mecanum_mpc.controllers.lmpc.controller`.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import control
import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from mecanum_mpc.controllers.daqp_workspace import DAQPWorkspace
from mecanum_mpc.controllers.lmpc.condensed import CondensedQP
from mecanum_mpc.controllers.lmpc.config import DAQPForm, LMPCConfig, QPSolver
from mecanum_mpc.controllers.lmpc.daqp_ldp import DAQPLDPWorkspace
from mecanum_mpc.controllers.lmpc.deferred_plan import CondensedDAQPWorkspace
from mecanum_mpc.controllers.lmpc.eqp_start import EqualityStart
from mecanum_mpc.controllers.lmpc.pose_error import PoseErrorRows
from mecanum_mpc.controllers.lmpc.prediction import PredictionModel
from mecanum_mpc.controllers.lmpc.qp_data import LMPCQPData
from mecanum_mpc.controllers.lmpc.qp_layout import QPLayout
from mecanum_mpc.controllers.lmpc.structure import FrictionRows
from mecanum_mpc.controllers.osqp_workspace import ColdStart, OSQPWorkspace
from mecanum_mpc.controllers.tuning import ConstraintMode, TrackingMode, TrackingWeights
from mecanum_mpc.model import Coordinates, PlatformModel

FloatArray = NDArray[np.float64]

__all__ = ["QPPieces", "build_qp", "cost_matrix", "current_coefficients", "terminal_weight"]


@dataclass(frozen=True)
class QPPieces:
    """What :func:`build_qp` builds: the fixed QP and the objects that update and solve it.

    Attributes
    ----------
    layout : the fixed QP layout
    pose_rows : the pose-error rows (``TrackingMode.POSE``) or None
    terminal : shape (nx, nx)  the terminal weight P_f on the SI state deviation
    data : the per-step data buffers, linearised at rest
    solver : the OSQP workspace (or, ``QPSolver.DAQP``, the DAQP workspace of the condensed
        QP), set up with the QP at rest
    eqp : the equality-constrained cold start (``ColdStart.EQUALITY_QP``) or None
    """

    layout: QPLayout
    pose_rows: PoseErrorRows | None
    terminal: FloatArray
    data: LMPCQPData
    solver: OSQPWorkspace | DAQPWorkspace
    eqp: EqualityStart | None


def current_coefficients(model: PlatformModel) -> tuple[FloatArray, FloatArray]:
    """(∂i_qs/∂q̇ (n, 3), ∂i_qs/∂u (n,)) of the model's quasi-steady current (linear)."""
    s = model.symbols
    i_qs = model.quasi_steady_current(model.motor_speeds(s.x), s.u)
    jac = ca.Function("i_qs_jac", [s.x, s.u], [ca.jacobian(i_qs, s.x), ca.jacobian(i_qs, s.u)])
    d_x, d_u = (np.array(v) for v in jac(np.zeros(model.n_states), np.zeros(model.n_inputs)))
    return d_x[:, :3].copy(), np.diag(d_u).copy()


def terminal_weight(weights: TrackingWeights, prediction: PredictionModel) -> FloatArray:
    """P_f (nx, nx): the discrete Riccati solution of the model discretised at rest
    (python-control ``dare``), or the stage weight without ``terminal_riccati``."""
    cv = prediction.velocity_map
    q_state = cv.T @ weights.velocity_matrix @ cv
    if not weights.terminal_riccati:
        return q_state
    nx, nu = cv.shape[1], prediction.model.n_inputs
    rest = prediction.discretize_exact(np.zeros(nx))
    r = max(weights.voltage, 1e-9) * np.eye(nu)  # dare needs R > 0
    P, _, _ = control.dare(rest.Ad, rest.Bd, q_state, r)
    return 0.5 * (P + P.T)


def cost_matrix(
    layout: QPLayout, config: LMPCConfig, velocity_map: FloatArray, terminal: FloatArray
) -> sp.csc_matrix:
    """The QP's cost matrix P in SI variables (:meth:`QPLayout.cost_matrix`, unscaled)."""
    w, cons = config.tuning.weights, config.tuning.constraints
    cv = velocity_map
    return layout.cost_matrix(
        stage_state=cv.T @ w.velocity_matrix @ cv,
        terminal_state=terminal,
        voltage=w.voltage,
        voltage_rate=w.voltage_rate,
        # A tiny floor keeps the slack's curvature positive even with l2 = 0.
        slack=max(cons.friction_l2_penalty, 1e-9),
        pose=np.diag([*w.position, w.heading]) if config.track is TrackingMode.POSE else None,
    )


def _layout(
    config: LMPCConfig, model: PlatformModel, rows: FrictionRows, velocity_map: FloatArray
) -> QPLayout:
    cons = config.tuning.constraints
    horizon = config.tuning.horizon
    between = cons.between_samples
    current = current_coefficients(model) if cons.current_limit_a is not None else None
    return QPLayout(
        horizon,
        soft=cons.friction_mode is ConstraintMode.SOFT,
        rate_limit=cons.voltage_rate_limit_v_per_s is not None and horizon > 1,
        current_limit=current is not None,
        friction_ends=(0, 1) if between else (1,),
        effort_columns=rows.state_columns,
        effort_input=rows.input_matrix(np.ones(model.n_inputs)),
        current_coefficients=current,
        scaling=config.scaling,
        # The slack in units of 1/l1 keeps the L1 price out of OSQP's relative tolerance
        # (qp_layout); its column in A is then ~1e-3, which only OSQP's equilibration
        # repairs: without it (scaling=0) the slack converged so slowly that the plans
        # exceeded the friction bound by up to 0.6 %, so keep the physical slack there.
        slack_scale=1.0 / cons.friction_l1_penalty if config.solver.scaling > 0 else 1.0,
        n_states=model.n_states,
        n_inputs=model.n_inputs,
        motor_speeds=model.coordinates is Coordinates.MOTOR_SPEEDS,
        paired_rows=rows.load_transfer,
        pose_velocity_map=velocity_map if config.track is TrackingMode.POSE else None,
        pose_stride=config.pose_node_stride,
    )


def build_qp(
    config: LMPCConfig, model: PlatformModel, prediction: PredictionModel, rows: FrictionRows
) -> QPPieces:
    """Build the QP once: layout, pose rows, data linearised at rest, OSQP set up on it.

    Parameters
    ----------
    config : the controller's description
    model : its CasADi model
    prediction : the identified prediction model of ``model``
    rows : the constrained friction rows (``prediction.rows_qs`` between samples, else
        ``prediction.rows_sample``)
    """
    tuning = config.tuning
    velocity_map = prediction.velocity_map  # ν = S·x, shape (3, nx)
    layout = _layout(config, model, rows, velocity_map)
    pose_rows = (
        PoseErrorRows(
            layout,
            velocity_map,
            tuning.sample_time_s,
            config.pose_relinearize_threshold,
            config.pose_error_limit,
        )
        if config.track is TrackingMode.POSE
        else None
    )
    terminal = terminal_weight(tuning.weights, prediction)
    # The per-step numbers (A's varying values, q, l, u, warm start) live in LMPCQPData's
    # persistent buffers; OSQP copies q, l and u at setup and at each update.
    data = LMPCQPData(
        layout,
        prediction,
        rows,
        tuning.weights,
        tuning.constraints,
        terminal,
        tuning.sample_time_s,
        model.supply_voltage_v,
    )
    if pose_rows is not None:
        pose_rows.rest(data.lo, data.hi)
    data.linearize(np.zeros((tuning.horizon + 1, model.n_states)), exact=True, uniform=None)
    P = layout.scale_p(cost_matrix(layout, config, velocity_map, terminal))
    if config.qp_solver is QPSolver.DAQP:
        # The same scaled QP, condensed (lmpc.condensed); DAQP needs no equality start. The
        # states are eliminated through the init rows, so those need a value: at rest.
        lo, hi = data.bounds(np.zeros(model.n_states), np.zeros(model.n_inputs))
        condensed = CondensedQP(layout, P)
        form = DAQPLDPWorkspace if config.daqp_form is DAQPForm.LDP else CondensedDAQPWorkspace
        daqp_ws = form(condensed, data.q, lo, hi, layout.a_data(), config.daqp)
        return QPPieces(layout, pose_rows, terminal, data, daqp_ws, None)
    solver = OSQPWorkspace(
        P, data.q, layout.a_matrix(), data.lo, data.hi, config.solver.osqp_kwargs()
    )
    eqp = EqualityStart(layout, P) if config.solver.cold_start is ColdStart.EQUALITY_QP else None
    return QPPieces(layout, pose_rows, terminal, data, solver, eqp)
