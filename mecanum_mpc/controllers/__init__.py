"""Controllers: the PI baseline, the linearised MPC (OSQP) and the nonlinear MPC (CasADi).

The controller classes are imported from their modules (``controllers.lmpc`` (a subpackage),
``controllers.nmpc``, ``controllers.pi``) or built by name with
:func:`~mecanum_mpc.controllers.registry.make_controller`; this package itself imports only
the interface, so that importing it does not build any CasADi machinery.
"""

from mecanum_mpc.controllers.base import (
    Controller,
    ControlResult,
    FallbackKind,
    SolverStatus,
)
from mecanum_mpc.controllers.registry import ControllerKind, ControllerOptions, make_controller

__all__ = [
    "ControlResult",
    "Controller",
    "ControllerKind",
    "ControllerOptions",
    "FallbackKind",
    "SolverStatus",
    "make_controller",
]
