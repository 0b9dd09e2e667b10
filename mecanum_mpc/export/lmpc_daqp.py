"""Export of the linearised MPC on DAQP, a condensed QP (``mecanum-mpc export --controller
lmpc --qp-solver daqp``; ``docs/export.md``).

What is generated, and from what:

- the sparse QP's per-step numbers (A's values at a re-linearisation, q, l, u every step) by
  the *same* CasADi functions as the OSQP export (:mod:`.lmpc_numerics`), and the model
  check's and the braking law's model evaluations;
- the condensing of that QP in hand-written C (``c/lmpc_daqp.c.in``) over index tables fixed
  at export from the layout's sparsity (:mod:`.lmpc_condense`): the states eliminated through
  the init and dynamics rows by forward substitution, T, H and G at a new A, t, f and the
  bound shifts every step. Hand-written rather than CasADi-generated: as SX expressions,
  H = Tᵀ·P·T alone is ~10⁵–10⁶ nodes (minutes of compilation, megabytes of C), while the
  loops over the known extents do the same products with no code growth in N;
- DAQP (``c/daqp``, vendored: daqp 0.11.0, the Python wheel's release, MIT), its workspace set
  up once in init on the QP at rest, updated with only what changed each step (f and the
  bounds; H and G at a new A), warm-started by its own active set of the previous solve;
- the glue of ``LinearMPC.step`` (as the OSQP export: the measured state, the
  re-linearisation rule, the model check of inexact and capped solves, the fallback chain
  (shifted plan, then :class:`~mecanum_mpc.controllers.fallback.SafeBrake`), the voltage
  clip); ``reset`` drops DAQP's active set (the next solve is cold).

The configurations refused are the OSQP export's (:func:`.lmpc.check_exportable`), except that
OSQP's own settings (warm start, polishing, cold-start tolerances) do not apply.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mecanum_mpc.controllers.lmpc import LinearMPC
from mecanum_mpc.export.lmpc import (
    lmpc_project,
    refused_settings,
    shared_arrays,
    shared_defines,
    write_glue,
)
from mecanum_mpc.export.lmpc_condense import CondensedTables, condensed_tables
from mecanum_mpc.export.lmpc_numerics import lmpc_functions
from mecanum_mpc.export.project import (
    DAQP_RULES,
    ExportedProject,
    c_array,
    check_c_name,
    prepare_directory,
    write_casadi_functions,
    write_daqp_solver,
    write_makefile,
)

__all__ = ["check_exportable_daqp", "export_lmpc_daqp"]

# DAQPWarmStart's code in the C glue (C_DAQP_WARM).
_WARM_CODES = {"kept": 0, "shifted": 1, "cold": 2}

# The generated functions the DAQP glue calls (the OSQP warm starts are not needed).
_FUNCTIONS = ("qp_matrix", "qp_vectors", "check_step", "brake_ends", "brake_efforts")


def check_exportable_daqp(controller: LinearMPC) -> list[str]:
    """Raise ``ValueError`` for a configuration the DAQP export does not support; return the
    notes on how the exported controller differs from the Python one."""
    cfg = controller.config
    refused = refused_settings(controller)
    if cfg.daqp.time_limit_s is not None:
        refused.append("daqp.time_limit_s (the generated DAQP has no timer)")
    if refused:
        raise ValueError("the LMPC export (DAQP) does not support " + "; ".join(refused))
    return [
        "no wall-clock limit in the C step (DAQP is built without its timer); the measurement "
        "supervision of Python's step is not in the C code",
        "DAQP's workspace is allocated once, in init (setup_daqp_main); no allocation in a step",
    ]


def export_lmpc_daqp(
    controller: LinearMPC, out_dir: str | Path, *, name: str = "mm_lmpc", force: bool = False
) -> ExportedProject:
    """Write ``controller`` (its configuration) as a C project on DAQP; see the module
    docstring. The generated controller starts where a newly constructed
    ``LinearMPC(controller.config)`` starts."""
    check_c_name(name)
    notes = check_exportable_daqp(controller)
    fresh = LinearMPC(controller.config)
    tables = condensed_tables(fresh.layout, fresh.layout.scale_p(fresh._cost_matrix()))
    directory = prepare_directory(out_dir, force=force)
    daqp_sources, includes = write_daqp_solver(directory)
    wanted = {f"{name}_{k}" for k in _FUNCTIONS}
    functions = [f for f in lmpc_functions(fresh, name) if f.name() in wanted]
    casadi_c, _ = write_casadi_functions(functions, directory, name=f"{name}_casadi")
    (directory / f"{name}_config.h").write_text(_config_header(fresh, name, functions, tables))
    header = write_glue(directory, controller, fresh, name, "lmpc_daqp")
    # The condensing's loops are multiply-add streams over known extents: -O3 vectorises
    # them (element-wise, so the results are those of -O2); DAQP keeps its wheel's flags.
    rules = DAQP_RULES + (
        f"{name}.o: {name}.c {name}_config.h {name}.h\n"
        "\t$(CC) $(CFLAGS) -O3 $(INCLUDES) -c $< -o $@\n"
    )
    write_makefile(
        directory,
        name=name,
        sources=[f"{name}.c", casadi_c, *daqp_sources],
        includes=includes,
        example="example.c",
        rules=rules,
    )
    return lmpc_project(directory, name, header, notes)


def _config_header(ctrl: LinearMPC, name: str, functions: list, tables: CondensedTables) -> str:
    """The glue's constants and the condensing's tables (``<name>_config.h``)."""
    lay, daqp = ctrl.layout, ctrl.config.daqp
    w_of = {int(c): k for k, c in enumerate(tables.w_col)}
    u_w = np.array([[w_of[int(c)] for c in row] for row in lay.u_cols])
    if not np.array_equal(u_w.ravel(), u_w[0, 0] + np.arange(u_w.size)):
        raise RuntimeError("the condensed inputs are not contiguous in stage order")
    u_scale = lay.col_scale[lay.u_cols[0]]
    if not np.allclose(lay.col_scale[lay.u_cols], u_scale, rtol=0, atol=0):
        raise RuntimeError("the input columns' scaling differs between stages")
    # prepare_next's x̂_1: the elimination index and scale of each stage-1 state column
    x1_cols = np.asarray(lay.x_cols)[1]
    p_of = {int(c): p for p, c in enumerate(tables.x_col)}
    x1_p = np.array([p_of[int(c)] for c in x1_cols])
    lines = [
        f"/* Constants of the generated LMPC {name} on DAQP (mecanum-mpc export). */",
        f"#ifndef {name.upper()}_CONFIG_H",
        f"#define {name.upper()}_CONFIG_H",
        f"#define C_NV {lay.n}",
        f"#define C_NC {lay.m}",
        f"#define C_NNZA {lay.perm.size}",
        f"#define C_WU0 {int(u_w[0, 0])}",
        *shared_defines(ctrl, functions),
        f"#define C_DAQP_ITER_LIMIT {int(daqp.iter_limit)}",
        f"#define C_DAQP_PRIMAL_TOL {float(daqp.primal_tol)!r}",
        f"#define C_DAQP_DUAL_TOL {float(daqp.dual_tol)!r}",
        f"#define C_DAQP_EPS_PROX {float(daqp.eps_prox)!r}",
        f"#define C_DAQP_WARM {_WARM_CODES[daqp.warm_start_mode.value]}",
        *shared_arrays(ctrl, u_scale),
        f"static const int C_X1_P[{ctrl.nx}] = {{{c_array(x1_p, integer=True)}}};",
        f"static const double C_X1_SCALE[{ctrl.nx}] = {{{c_array(lay.col_scale[x1_cols])}}};",
        f"static const int C_Y_SHIFT[{lay.m}] = "
        f"{{{c_array(lay.y_shift, integer=True, per_line=16)}}};",
        *tables.c_lines(),
        "#endif",
        "",
    ]
    return "\n".join(lines)
