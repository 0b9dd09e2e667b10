"""The linearised MPC on OSQP (see :mod:`.controller` for the formulation).

Modules: :mod:`.config` (the frozen description), :mod:`.prediction` (the model's identified
polynomial structure and its discretisation), :mod:`.qp_layout` (the fixed sparse QP),
:mod:`.qp_data` (the per-step numbers), :mod:`.qp_build` (their construction, once),
:mod:`.linearization` (when and where to re-linearise), :mod:`.eqp_start` (the cold start),
:mod:`.solve_chain` (warm start, solve, accept / check, fallback), :mod:`.condensed` (the QP
condensed for DAQP, ``LMPCConfig.qp_solver``), :mod:`.pose_error` (the
pose rows) and :mod:`.controller` (:class:`LinearMPC`).
"""

from mecanum_mpc.controllers.daqp_workspace import DAQPSettings, DAQPWarmStart
from mecanum_mpc.controllers.lmpc.config import (
    DAQPForm,
    LinearizationMode,
    LMPCConfig,
    LMPCSolveError,
    QPSolver,
)
from mecanum_mpc.controllers.lmpc.controller import LinearMPC
from mecanum_mpc.controllers.lmpc.qp_layout import VariableScaling
from mecanum_mpc.controllers.osqp_workspace import ColdStart, OSQPSettings

__all__ = [
    "ColdStart",
    "DAQPForm",
    "DAQPSettings",
    "DAQPWarmStart",
    "LMPCConfig",
    "LMPCSolveError",
    "LinearMPC",
    "LinearizationMode",
    "OSQPSettings",
    "QPSolver",
    "VariableScaling",
]
