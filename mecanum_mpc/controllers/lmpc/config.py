"""Description of a linearised MPC: one frozen configuration (see :mod:`.controller`)."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

from mecanum_mpc.controllers.daqp_workspace import DAQPSettings
from mecanum_mpc.controllers.lmpc.pose_grid import pose_nodes
from mecanum_mpc.controllers.lmpc.qp_layout import VariableScaling
from mecanum_mpc.controllers.osqp_workspace import OSQPSettings
from mecanum_mpc.controllers.qp_solver import QPSolver
from mecanum_mpc.controllers.tuning import MPCTuning, TrackingMode
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.platform import Platform


class LinearizationMode(enum.Enum):
    """Where the prediction model is linearised."""

    OPERATING_POINT = "operating_point"  # at the measured state, re-used while it stays close
    LTV = "ltv"  # per stage, along the previous predicted trajectory (shifted)


class DAQPForm(enum.Enum):
    """What DAQP is given of the condensed QP (``QPSolver.DAQP``)."""

    QP = "qp"  # H and f: DAQP forms its least-distance problem itself (what the C export mirrors)
    LDP = "ldp"  # the least-distance problem formed here with BLAS (lmpc.daqp_ldp): faster steps


class LMPCSolveError(RuntimeError):
    """Raised by a ``strict`` controller when OSQP returns no acceptable plan."""


@dataclass(frozen=True)
class LMPCConfig:
    """Everything that describes a linearised MPC.

    Attributes
    ----------
    params : the controller's model: the paper's :class:`PlatformParams` (default) or any
        :class:`~mecanum_mpc.platform.Platform` of n >= 3 Mecanum or omni wheels
    tuning : horizon, sample time, weights, constraints (shared with the NMPC)
    solver : OSQP settings (with ``QPSolver.DAQP`` only its slack scaling rule applies:
        ``scaling`` > 0 scales the slack column by 1/l1, as the OSQP path's QP)
    qp_solver : ``OSQP`` (default: the sparse QP) or ``DAQP``: the same QP condensed (the
        states eliminated, :mod:`~mecanum_mpc.controllers.lmpc.condensed`) and solved exactly
        by DAQP's active-set method (:mod:`~mecanum_mpc.controllers.daqp_workspace`); velocity
        tracking only (``TrackingMode.POSE`` raises ``ValueError``)
    daqp : DAQP settings (``QPSolver.DAQP``)
    daqp_form : ``QPSolver.DAQP`` only: what DAQP is given, the QP (default) or its
        least-distance problem formed here (:mod:`~mecanum_mpc.controllers.lmpc.daqp_ldp`:
        the same optimum, the steps ~20 µs faster; an iterate stopped by a cap differs from
        DAQP's own, so the C export, which mirrors the QP form, does not reproduce its capped
        steps)
    linearization : where the model is linearised
    gyroscopic : include the body-frame gyroscopic terms in the prediction model
    relinearize_threshold : OPERATING_POINT only: re-linearise when any body-velocity component
        moved more than this since the last linearisation  [m/s, m/s, rad/s]
    exact_discretization : re-linearise with scipy's matrix exponential instead of the
        second-order series of the exact ZOH (the series is within ~5e-6 and avoids LAPACK in
        the per-step path)
    scaling : fixed variable scaling of the QP
    strict : raise :class:`LMPCSolveError` instead of falling back
    track : what the cost tracks. ``VELOCITY`` (default: the paper's formulation, every
        published number) or ``POSE``: the path-frame pose error, linearised along the
        reference (:mod:`~mecanum_mpc.controllers.lmpc.pose_error`), joins the QP and its cost
        (``TrackingWeights.position``, ``heading``); the controller then needs ``set_pose``
        before each step (:class:`~mecanum_mpc.controllers.pose_tracking.
        PoseTrackingController` does that)
    pose_relinearize_threshold : POSE only: rewrite the pose-error blocks of A (an OSQP
        refactorisation) when a stage's mean reference velocity moved more than this since
        they were written  [m/s, m/s, rad/s]; 0 rewrites them whenever it changes
    pose_error_limit : POSE only: (position [m], heading [rad]), the largest pose error the QP
        is given (the position error shortened, the heading clipped); beyond it the robot is
        brought back as from the limit, at a bounded pace. Default (0.05 m, 0.1 rad): larger
        errors made the pose cost outweigh the friction slack's exact price (see
        :mod:`~mecanum_mpc.controllers.lmpc.pose_error`, "Large errors"). None: no limit
    pose_node_stride : POSE only: the QP keeps the pose error every this many nodes, counted
        back from N, the inner nodes eliminated from the same trapezoidal rows
        (:mod:`~mecanum_mpc.controllers.lmpc.pose_grid`); 1: at every node. Default 2: the
        pose part of the QP halved, the same accuracy goals met (BENCHMARKS.md, issue 14)
    """

    params: PlatformParams | Platform = field(default_factory=PlatformParams)
    tuning: MPCTuning = field(default_factory=MPCTuning)
    solver: OSQPSettings = field(default_factory=OSQPSettings)
    linearization: LinearizationMode = LinearizationMode.OPERATING_POINT
    gyroscopic: bool = True
    relinearize_threshold: float = 0.05
    exact_discretization: bool = False
    scaling: VariableScaling = field(default_factory=VariableScaling)
    strict: bool = False
    track: TrackingMode = TrackingMode.VELOCITY
    pose_relinearize_threshold: float = 0.05
    pose_error_limit: tuple[float, float] | None = (0.05, 0.1)
    pose_node_stride: int = 2
    qp_solver: QPSolver = QPSolver.OSQP
    daqp: DAQPSettings = field(default_factory=DAQPSettings)
    daqp_form: DAQPForm = DAQPForm.QP

    def __post_init__(self) -> None:
        if not isinstance(self.track, TrackingMode):
            raise ValueError(f"track must be a TrackingMode, got {self.track!r}")
        if not isinstance(self.qp_solver, QPSolver):
            raise ValueError(f"qp_solver must be a QPSolver, got {self.qp_solver!r}")
        if not isinstance(self.daqp, DAQPSettings):
            raise ValueError(f"daqp must be DAQPSettings, got {type(self.daqp).__name__}")
        if not isinstance(self.daqp_form, DAQPForm):
            raise ValueError(f"daqp_form must be a DAQPForm, got {self.daqp_form!r}")
        if self.qp_solver is QPSolver.DAQP and self.track is not TrackingMode.VELOCITY:
            raise ValueError(
                "qp_solver=QPSolver.DAQP supports velocity tracking only (track=VELOCITY): "
                "the condensed QP has no pose rows"
            )
        threshold = self.pose_relinearize_threshold
        if isinstance(threshold, bool) or not (np.isfinite(threshold) and threshold >= 0.0):
            raise ValueError(
                f"pose_relinearize_threshold must be finite and >= 0, got {threshold!r}"
            )
        pose_nodes(1, self.pose_node_stride)  # validates (ValueError naming the field)
        limit = self.pose_error_limit
        if limit is not None and (
            len(limit) != 2 or not all(np.isfinite(v) and v > 0.0 for v in limit)
        ):
            raise ValueError(
                f"pose_error_limit must be None or 2 finite numbers > 0 (m, rad), got {limit!r}"
            )
        if not isinstance(self.linearization, LinearizationMode):
            raise ValueError(
                f"linearization must be a LinearizationMode, got {self.linearization!r}"
            )
        if not (np.isfinite(self.relinearize_threshold) and self.relinearize_threshold >= 0.0):
            raise ValueError(
                f"relinearize_threshold must be finite and >= 0, got {self.relinearize_threshold!r}"
            )
