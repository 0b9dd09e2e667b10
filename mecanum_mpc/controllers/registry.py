"""Controllers by name: what the command line, the benchmarks and the sweeps build.

``make_controller(ControllerKind.LMPC, params, ControllerOptions(horizon=25))`` gives a ready
controller; every kind takes the same :class:`ControllerOptions`, and options a kind has no
use for (the PI baseline has no horizon) are ignored.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

from mecanum_mpc.controllers.base import Controller
from mecanum_mpc.controllers.qp_solver import QPSolver
from mecanum_mpc.controllers.supervision_settings import SupervisionSettings
from mecanum_mpc.controllers.tuning import (
    ConstraintSettings,
    MPCTuning,
    TrackingMode,
    TrackingWeights,
)
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.platform import Platform


class ControllerKind(enum.Enum):
    """The controllers of the toolkit, by their command-line names."""

    PI = "pi"  # per-wheel PI with feed-forward and anti-windup (the baseline)
    LMPC = "lmpc"  # linearised MPC on OSQP
    NMPC = "nmpc"  # nonlinear MPC, IPOPT
    NMPC_RTI = "nmpc-rti"  # nonlinear MPC, one Gauss–Newton SQP step per sample

    @classmethod
    def parse(cls, name: str) -> ControllerKind:
        """The kind called ``name``; ValueError listing the choices otherwise."""
        try:
            return cls(name)
        except ValueError:
            choices = ", ".join(k.value for k in cls)
            raise ValueError(f"unknown controller {name!r}; choose one of {choices}") from None


@dataclass(frozen=True)
class ControllerOptions:
    """Settings every kind understands.

    Attributes
    ----------
    sample_time_s : control period dt [s]
    horizon : MPC prediction steps N [-]
    weights : MPC cost weights
    constraints : MPC constraint handling (friction margin, soft/hard, limits)
    offset_free : put the controller behind the load-torque Kalman filter
        (:class:`~mecanum_mpc.controllers.offset_free.OffsetFreeController`)
    adaptive_traction : set the MPC's friction bound each step from a traction estimator
        (:class:`~mecanum_mpc.controllers.adaptive_traction.AdaptiveTractionController`,
        outermost, around the offset-free filter when both are on); MPCs only
    step_budget_s : the MPCs' wall-clock budget per step [s], None = the period less a margin
        (:attr:`MPCTuning.step_budget_s`; the ``solver-stall`` fault sets it far too small)
    supervision : lost samples and sensor faults, for every kind
        (:mod:`~mecanum_mpc.controllers.supervision`)
    track : what the MPC tracks, VELOCITY (default) or POSE (``--track``). POSE is the MPCs'
        (lmpc, nmpc, nmpc-rti) behind a :class:`~mecanum_mpc.controllers.pose_tracking.
        PoseTrackingController` (outermost, odometry and the plant's localisation fixes);
        the PI baseline has none: ValueError for it
    qp_solver : the QP solver of the LMPC and of the RTI (``--qp-solver``): OSQP (default,
        the sparse QP) or DAQP on the condensed QP
        (:class:`~mecanum_mpc.controllers.qp_solver.QPSolver`; for the RTI
        ``RTISettings.qp_solver``, real-time only with the feedback/preparation split); the PI
        and the IPOPT NMPC ignore it
    """

    sample_time_s: float = 0.01
    horizon: int = 25
    weights: TrackingWeights = field(default_factory=TrackingWeights)
    constraints: ConstraintSettings = field(default_factory=ConstraintSettings)
    offset_free: bool = False
    adaptive_traction: bool = False
    step_budget_s: float | None = None
    supervision: SupervisionSettings = field(default_factory=SupervisionSettings)
    track: TrackingMode = TrackingMode.VELOCITY
    qp_solver: QPSolver = QPSolver.OSQP

    def __post_init__(self) -> None:
        if not isinstance(self.qp_solver, QPSolver):
            raise ValueError(f"qp_solver must be a QPSolver, got {self.qp_solver!r}")
        if not isinstance(self.track, TrackingMode):
            raise ValueError(f"track must be a TrackingMode, got {self.track!r}")
        if not (math.isfinite(self.sample_time_s) and self.sample_time_s > 0.0):
            raise ValueError(f"sample_time_s must be > 0 s, got {self.sample_time_s!r}")
        if isinstance(self.horizon, bool) or not isinstance(self.horizon, int) or self.horizon < 1:
            raise ValueError(f"horizon must be an integer >= 1, got {self.horizon!r}")
        budget = self.step_budget_s
        if budget is not None and not (isinstance(budget, int | float) and 0.0 < budget < math.inf):
            raise ValueError(f"step_budget_s must be > 0 s (or None), got {budget!r}")

    @property
    def tuning(self) -> MPCTuning:
        """The shared MPC tuning these options describe."""
        return MPCTuning(
            horizon=self.horizon,
            sample_time_s=self.sample_time_s,
            weights=self.weights,
            constraints=self.constraints,
            step_budget_s=self.step_budget_s,
            supervision=self.supervision,
        )


def make_controller(
    kind: ControllerKind | str,
    params: PlatformParams | Platform,
    options: ControllerOptions | None = None,
) -> Controller:
    """Build the controller ``kind`` on the model ``params`` (what the controller believes).

    With ``options.offset_free`` the controller comes behind the load-torque Kalman filter.
    The import of each controller is deferred so that building the PI baseline does not pay
    for CasADi's NLP machinery.
    """
    kind = ControllerKind.parse(kind) if isinstance(kind, str) else kind
    opts = options or ControllerOptions()
    if opts.adaptive_traction and kind is ControllerKind.PI:
        raise ValueError(
            "adaptive traction needs an MPC (lmpc, nmpc, nmpc-rti): the pi baseline has no "
            "friction bound to adapt"
        )
    if opts.track is TrackingMode.POSE and kind is ControllerKind.PI:
        raise ValueError(
            f"--track pose is supported by lmpc, nmpc and nmpc-rti, not {kind.value} (the pi "
            "baseline has no pose mode)"
        )
    controller = _plain_controller(kind, params, opts)
    if opts.offset_free:
        controller = _offset_free(controller, params, opts)
    if opts.adaptive_traction:
        from mecanum_mpc.controllers.adaptive_traction import AdaptiveTractionController
        from mecanum_mpc.model import PlatformModel
        from mecanum_mpc.traction import TractionEstimator

        estimator = TractionEstimator(PlatformModel(params), opts.sample_time_s)
        controller = AdaptiveTractionController(controller, estimator)
    if opts.track is TrackingMode.POSE:
        from mecanum_mpc.controllers.pose_tracking import PoseTrackingController
        from mecanum_mpc.pose_estimator import PoseEstimator

        controller = PoseTrackingController(controller, PoseEstimator(params))
    return controller


def _offset_free(
    controller: Controller, params: PlatformParams | Platform, opts: ControllerOptions
) -> Controller:
    from mecanum_mpc.controllers.offset_free import OffsetFreeController
    from mecanum_mpc.estimator import LoadTorqueEstimator
    from mecanum_mpc.model import PlatformModel

    estimator = LoadTorqueEstimator(PlatformModel(params), opts.sample_time_s)
    return OffsetFreeController(controller, estimator, supervision=opts.supervision)


def _plain_controller(
    kind: ControllerKind, params: PlatformParams | Platform, opts: ControllerOptions
) -> Controller:
    if kind is ControllerKind.PI:
        from mecanum_mpc.controllers.pi import PIController, PITuning

        tuning = PITuning.from_model(params, sample_time_s=opts.sample_time_s)
        return PIController(params, tuning, supervision=opts.supervision)
    if kind is ControllerKind.LMPC:
        from mecanum_mpc.controllers.lmpc import LinearMPC, LMPCConfig

        config = LMPCConfig(
            params=params, tuning=opts.tuning, track=opts.track, qp_solver=opts.qp_solver
        )
        controller: Controller = LinearMPC(config)
    else:
        from mecanum_mpc.controllers.nmpc import NMPCConfig, NMPCSolver, NonlinearMPC, RTISettings

        solver = NMPCSolver.IPOPT if kind is ControllerKind.NMPC else NMPCSolver.RTI
        rti = RTISettings(qp_solver=opts.qp_solver if solver is NMPCSolver.RTI else QPSolver.OSQP)
        config = NMPCConfig(
            params=params, tuning=opts.tuning, solver=solver, track=opts.track, rti=rti
        )
        controller = NonlinearMPC(config)
    return controller
