"""The RTI's QP-data function: gradient, constraint-Jacobian nonzeros and residual at w̄.

One CasADi function (w, p) -> (∇f, nonzeros of [∂g/∂w; select], g, Newton residual), built once
per controller (:class:`~mecanum_mpc.controllers.nmpc.rti.RealTimeIteration`) and for the C
export (:mod:`mecanum_mpc.export.rti`), and the options of CasADi's JIT through the system C
compiler (:func:`jit_options`, also IPOPT's).
"""

from __future__ import annotations

import os
import tempfile

import casadi as ca
import numpy as np

from mecanum_mpc.controllers.discretization import Discretization, radau_steps_jacobian
from mecanum_mpc.controllers.nmpc.transcription import TrackingOCP

__all__ = ["jit_options", "qp_data_function"]


def qp_data_function(
    ocp: TrackingOCP, select: ca.DM, opts: dict[str, object]
) -> tuple[ca.Function, ca.Sparsity]:
    """(w, p) -> (∇f, nonzeros of [∂g/∂w; select], g) and the pattern of that matrix.

    Radau shooting: the N implicit steps and their Jacobians come from one
    :func:`radau_steps_jacobian` call (implicit-function theorem at the Newton root), and
    everything else from one SX function of the OCP with those end states linearised at w
    (:meth:`TrackingOCP.shooting_linearization`), the same values as differentiating the MX
    NLP, at ≈ 1/4 of the cost (CasADi's MX Jacobian re-derives each step per direction block
    and walks ~5000 MX nodes). Other discretisations are SX already and are differentiated
    directly.
    """
    if ocp.discretization is not Discretization.RADAU_SHOOTING:
        a_full = ca.vertcat(ca.jacobian(ocp.g, ocp.w), select)
        data = ca.Function(
            "rti_qp_data",
            [ocp.w, ocp.p],
            # No Newton solve inside these discretisations: its residual is 0.
            [ca.gradient(ocp.f, ocp.w), _nonzeros(a_full), ocp.g, ca.DM.zeros(1)],
            ["w", "p"],
            ["grad", "a_nz", "g", "newton_residual"],
            opts,
        )
        return data, a_full.sparsity()
    lin = ocp.shooting_linearization()
    a_full = ca.vertcat(ca.jacobian(lin.g, lin.w), select)
    core = ca.Function(
        "rti_qp_core",
        [lin.w, lin.w_bar, lin.p, lin.x_end, lin.jac],
        [ca.gradient(lin.f, lin.w), _nonzeros(a_full), lin.g],
    )
    lay, n = ocp.layout, ocp.layout.horizon
    w, p = ca.MX.sym("w", lay.n_w), ca.MX.sym("p", ocp.p.shape[0])
    x_scale, u_scale = ca.DM(np.diag(ocp.x_scale)), ca.DM(np.diag(ocp.u_scale))
    x = x_scale @ ca.reshape(w[lay.x_index[:n].ravel().tolist()], lay.n_states, n)
    u = u_scale @ ca.reshape(w[lay.u_index.ravel().tolist()], ocp.n_inputs, n)
    step = radau_steps_jacobian(ocp.dynamics, ocp.tuning.sample_time_s, ocp.degree, n)
    x_end, jac_xu, newton = step(x, u, ca.repmat(p[ocp.load_slice], 1, n))
    data = ca.Function(
        "rti_qp_data",
        [w, p],
        [*core(w, w, p, x_end, jac_xu), newton],
        ["w", "p"],
        ["grad", "a_nz", "g", "newton_residual"],
        opts,
    )
    return data, a_full.sparsity()


def _nonzeros(matrix: ca.SX | ca.MX) -> ca.SX | ca.MX:
    """The structural nonzeros of a sparse expression as a dense column (CCS order)."""
    if isinstance(matrix, ca.SX):
        return ca.vertcat(*matrix.nonzeros())
    return matrix.nz[:]


def jit_options(flags: tuple[str, ...], directory: str | None) -> dict[str, object]:
    """CasADi JIT through the system C compiler, temporary files kept out of the cwd."""
    folder = (directory or tempfile.gettempdir()) + os.sep
    return {
        "jit": True,
        "compiler": "shell",
        "jit_temp_suffix": True,
        "jit_cleanup": False,
        "jit_name": "mecanum_jit",
        # The owner of ``directory`` removes it; CasADi must not race it at unload.
        "jit_options": {
            "flags": list(flags),
            "verbose": False,
            "directory": folder,
            "cleanup": False,
        },
    }
