"""Controllers: the PI baseline, the linearised MPC (OSQP) and the nonlinear MPC (CasADi)."""

from mecanum_mpc.controllers.base import (
    Controller,
    ControlResult,
    FallbackKind,
    SolverStatus,
)

__all__ = ["ControlResult", "Controller", "FallbackKind", "SolverStatus"]
