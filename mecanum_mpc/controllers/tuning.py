"""Tuning shared by the linearised and the nonlinear MPC: horizon, sample time, weights and
constraint handling. Solver-specific settings live with each controller."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np

from mecanum_mpc.controllers.supervision_settings import SupervisionSettings

STEP_BUDGET_MARGIN = 0.2
"""Share of the control period a step leaves to measurement, actuation and the loop [-]."""

VOLTAGE_BOUND_BACKOFF = 1e-3
"""The optimisers bound the voltages at (1 − this)·U_max [-]. OSQP meets a constraint only to its
primal tolerance (overshoots up to 1.2e-4·U_max were measured at an active bound), so without a
back-off the controller's own plan, before any clip, could ask for a few mV above U_max."""

OFFLINE_STEP_BUDGET_S = 60.0
"""A step budget no step reaches [s], for offline studies (sweeps, reference solves) whose
results must not depend on how loaded the machine is: with the real-time budget a solve that
a busy machine slows down is stopped, and the run takes its checked fallback instead."""


class TrackingMode(enum.Enum):
    """What the MPC's cost tracks.

    ``VELOCITY`` (the default, the paper's formulation): the body velocity, the pose only
    through its integral, so position errors pile up. ``POSE``: the world pose (X, Y, θ) is
    part of the prediction (the NMPC: exact planar kinematics; the LMPC: the path-frame error
    linearised along the reference, :mod:`~mecanum_mpc.controllers.lmpc.pose_error`) and its
    error, in the reference's path frame, is priced beside the velocity error
    (``TrackingWeights.position``, ``heading``).
    """

    VELOCITY = "velocity"
    POSE = "pose"


class ConstraintMode(enum.Enum):
    """How the friction-effort bound |u_m| <= 1 − margin enters the optimisation."""

    SOFT = "soft"  # exact L1 penalty on a slack plus a small quadratic term: always feasible
    HARD = "hard"  # a hard constraint: infeasible plans are reported and the fallback is used


def _check_vector(name: str, value: tuple[float, ...], length: int, *, positive: bool) -> None:
    if len(value) != length or not all(math.isfinite(v) for v in value):
        raise ValueError(f"{name} must be {length} finite numbers, got {value!r}")
    if any(v < 0.0 for v in value) or (positive and any(v == 0.0 for v in value)):
        kind = "> 0" if positive else ">= 0"
        raise ValueError(f"{name} must be {kind}, got {value!r}")


def _check_scalar(name: str, value: float, *, positive: bool) -> None:
    if not math.isfinite(value) or value < 0.0 or (positive and value == 0.0):
        kind = "> 0" if positive else ">= 0"
        raise ValueError(f"{name} must be finite and {kind}, got {value!r}")


@dataclass(frozen=True)
class TrackingWeights:
    """Stage-cost weights of body-velocity tracking and input effort.

    Cost per stage: Σ_j velocity[j]·e_j² + voltage·|u − u_ff|² + voltage_rate·|u_k − u_{k−1}|²,
    with e the body-velocity error (v_x, v_y, ω_R), u the motor voltages and u_ff the
    feed-forward voltage of the reference (inverse dynamics of its velocity and acceleration),
    so that the voltage term does not pull the plan off the reference.

    Attributes
    ----------
    velocity : weights on (v_x, v_y, ω_R) errors  [1/(m/s)², 1/(m/s)², 1/(rad/s)²]
    voltage : weight on the voltages' deviation from the feed-forward  [1/V²]
    voltage_rate : weight on the voltage change between stages  [1/V²]
    terminal_riccati : add the discrete-Riccati (LQR) terminal cost on the state deviation
    position : pose tracking only (:attr:`TrackingMode.POSE`): weights on the position error
        along and across the reference's path (the world error rotated by −θ_ref)  [1/m²].
        Default 10⁴ both: 1 cm of error costs as much as 0.1 m/s of velocity error, so the
        velocity term still shapes the transient and the pose term removes the drift.
        Equal weights are required by the RTI (its Gauss–Newton Hessian is built once and
        R(θ_ref)ᵀ·diag(w)·R(θ_ref) depends on θ_ref unless the weights are equal)
    heading : pose tracking only: weight on the heading error θ − θ_ref  [1/rad²]; default
        10⁴ (1 rad as much as 1 m). Without the load-torque filter a constant unknown load
        leaves a steady offset ∝ load/weight (no integral action): on ``paper_step`` with
        5 kg and 0.3 N·m per wheel (a yaw torque for three wheels) 7.1 mrad with 10³, 2.7
        mrad with 10⁴, the position error 0.3–0.4 mm either way
    """

    velocity: tuple[float, float, float] = (100.0, 100.0, 10.0)
    voltage: float = 1e-4
    voltage_rate: float = 1e-3
    terminal_riccati: bool = True
    position: tuple[float, float] = (1e4, 1e4)
    heading: float = 1e4

    def __post_init__(self) -> None:
        _check_vector("velocity", tuple(self.velocity), 3, positive=True)
        _check_vector("position", tuple(self.position), 2, positive=False)
        _check_scalar("heading", self.heading, positive=False)
        _check_scalar("voltage", self.voltage, positive=False)
        _check_scalar("voltage_rate", self.voltage_rate, positive=False)

    @property
    def velocity_matrix(self) -> np.ndarray:
        """diag(velocity), shape (3, 3)."""
        return np.diag(np.asarray(self.velocity, dtype=float))


@dataclass(frozen=True)
class ConstraintSettings:
    """Constraint handling. The voltage bound |u_n,i| <= U_max is always hard.

    Attributes
    ----------
    friction_mode : soft (default) or hard friction-effort constraint
    friction_margin : the bound is |u_m| <= 1 − margin  [-], in [0, 1)
    friction_l1_penalty : exact-penalty weight on the slack (large enough to be exact)  [-]
    friction_l2_penalty : small quadratic weight on the slack  [-]
    between_samples : bound the friction effort where it peaks within each interval (at the
        quasi-steady current of the interval's voltage, at both ends of the interval), not only
        at the sample instants
    current_limit_a : optional |i| <= limit  [A]
    voltage_rate_limit_v_per_s : optional |u_k − u_{k−1}| <= limit·dt  [V/s]
    voltage_limit : keep |u_n| <= U_max in the problem (default). ``False`` removes it from the
        QP/NLP (the controller's last guard and the driver still clip what is applied): a
        counterfactual for tests and studies, to show that the checks of the planned voltage
        can fail
    friction_limit : keep the friction-effort bound in the problem (default). ``False`` gives
        its rows infinite bounds (the problem's structure is unchanged): the same kind of
        counterfactual for the demanded friction effort
    """

    friction_mode: ConstraintMode = ConstraintMode.SOFT
    friction_margin: float = 0.0
    friction_l1_penalty: float = 1e3
    friction_l2_penalty: float = 1e1
    between_samples: bool = True
    current_limit_a: float | None = None
    voltage_rate_limit_v_per_s: float | None = None
    voltage_limit: bool = True
    friction_limit: bool = True

    def __post_init__(self) -> None:
        for name in ("between_samples", "voltage_limit", "friction_limit"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be a bool, got {getattr(self, name)!r}")
        if not isinstance(self.friction_mode, ConstraintMode):
            raise ValueError(f"friction_mode must be a ConstraintMode, got {self.friction_mode!r}")
        if not (math.isfinite(self.friction_margin) and 0.0 <= self.friction_margin < 1.0):
            raise ValueError(f"friction_margin must lie in [0, 1), got {self.friction_margin!r}")
        _check_scalar("friction_l1_penalty", self.friction_l1_penalty, positive=True)
        _check_scalar("friction_l2_penalty", self.friction_l2_penalty, positive=False)
        if self.current_limit_a is not None:
            _check_scalar("current_limit_a", self.current_limit_a, positive=True)
        if self.voltage_rate_limit_v_per_s is not None:
            _check_scalar(
                "voltage_rate_limit_v_per_s", self.voltage_rate_limit_v_per_s, positive=True
            )

    @property
    def friction_bound(self) -> float:
        """1 − margin [-]."""
        return 1.0 - self.friction_margin


@dataclass(frozen=True)
class MPCTuning:
    """What both MPCs share.

    Attributes
    ----------
    horizon : N, prediction steps  [-]
    sample_time_s : control period dt  [s]
    weights : stage and terminal cost weights
    constraints : constraint handling
    step_budget_s : wall-clock budget of one ``step`` call [s]; ``None`` means the control
        period less :data:`STEP_BUDGET_MARGIN` of it (what measurement, actuation and the rest
        of the loop need). See :attr:`step_budget`.
    supervision : how lost samples are predicted, faults detected and the robot braked
        (:mod:`~mecanum_mpc.controllers.supervision`)
    """

    horizon: int = 25
    sample_time_s: float = 0.01
    weights: TrackingWeights = field(default_factory=TrackingWeights)
    constraints: ConstraintSettings = field(default_factory=ConstraintSettings)
    step_budget_s: float | None = None
    supervision: SupervisionSettings = field(default_factory=SupervisionSettings)

    def __post_init__(self) -> None:
        if isinstance(self.horizon, bool) or not isinstance(self.horizon, int) or self.horizon < 1:
            raise ValueError(f"horizon must be an integer >= 1, got {self.horizon!r}")
        _check_scalar("sample_time_s", self.sample_time_s, positive=True)
        if self.step_budget_s is not None:
            _check_scalar("step_budget_s", self.step_budget_s, positive=True)
        if not isinstance(self.supervision, SupervisionSettings):
            raise ValueError(f"supervision must be SupervisionSettings, got {self.supervision!r}")

    @property
    def step_budget(self) -> float:
        """The wall-clock budget of one step [s]: ``step_budget_s`` or (1 − margin)·dt."""
        if self.step_budget_s is not None:
            return self.step_budget_s
        return (1.0 - STEP_BUDGET_MARGIN) * self.sample_time_s
