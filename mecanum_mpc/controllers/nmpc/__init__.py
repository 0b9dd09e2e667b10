"""Nonlinear MPC on the full CasADi model: IPOPT or a real-time iteration (RTI).

The subpackage, one module per part (see :mod:`~mecanum_mpc.controllers.nmpc.controller` for
the method):

- :mod:`~mecanum_mpc.controllers.nmpc.config`: :class:`NMPCConfig`, :class:`NMPCSolver` and
  the solver settings (frozen, SI units);
- :mod:`~mecanum_mpc.controllers.nmpc.transcription`: the tracking OCP as a parametric NLP;
- :mod:`~mecanum_mpc.controllers.nmpc.ocp_layout`: where its blocks sit in the NLP vectors;
- :mod:`~mecanum_mpc.controllers.nmpc.friction`: the friction rows (per wheel, load transfer)
  and the light price on internal voltages (n >= 4);
- :mod:`~mecanum_mpc.controllers.nmpc.rti`: one Gauss–Newton SQP step per sample on OSQP;
- :mod:`~mecanum_mpc.controllers.nmpc.solvers`: IPOPT's construction and call, the terminal
  Riccati weight;
- :mod:`~mecanum_mpc.controllers.nmpc.jit_cache`: the per-user cache of compiled functions;
- :mod:`~mecanum_mpc.controllers.nmpc.solve_chain`: solve, accept / check, fallback and the
  warm start between steps (:class:`NMPCSolveChain`);
- :mod:`~mecanum_mpc.controllers.nmpc.pose_input`: the pose held for the next step (pose
  tracking);
- :mod:`~mecanum_mpc.controllers.nmpc.controller`: :class:`NonlinearMPC` itself.

The shared discretisations and the OSQP workspace stay in
:mod:`~mecanum_mpc.controllers.discretization` and
:mod:`~mecanum_mpc.controllers.osqp_workspace` (the linearised MPC uses them too).
"""

from mecanum_mpc.controllers.nmpc.config import (
    IpoptSettings,
    NMPCConfig,
    NMPCSolver,
    RTISettings,
)
from mecanum_mpc.controllers.nmpc.controller import NMPCSolveError, NonlinearMPC
from mecanum_mpc.controllers.nmpc.solvers import _Solution, terminal_riccati_weight

__all__ = [
    "IpoptSettings",
    "NMPCConfig",
    "NMPCSolveError",
    "NMPCSolver",
    "NonlinearMPC",
    "RTISettings",
    "_Solution",
    "terminal_riccati_weight",
]
