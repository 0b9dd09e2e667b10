"""The choice of the linearised MPC's QP solver (a module of its own: the controller registry
and the command line name it without importing the LMPC)."""

from __future__ import annotations

import enum

__all__ = ["QPSolver"]


class QPSolver(enum.Enum):
    """The solver of the linearised MPC's QP (``LMPCConfig.qp_solver``)."""

    OSQP = "osqp"  # the sparse QP, ADMM (every published number)
    DAQP = "daqp"  # the condensed QP, dual active set (lmpc.condensed, daqp_workspace)
