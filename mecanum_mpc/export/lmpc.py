"""Export of the linearised MPC as a self-contained C99 project (``mecanum-mpc export
--controller lmpc``; ``docs/export.md``).

What is generated, and from what:

- OSQP's solver, generated from a freshly constructed copy of the controller's own workspace
  (``OSQP.codegen`` with ``parameters='matrices'``: A's values change at a re-linearisation),
  so the C solver starts from the state a new :class:`~mecanum_mpc.controllers.lmpc.LinearMPC`
  has: the same scaled data, factorisation, ρ and iterate;
- the per-step numerics as CasADi functions (:mod:`.lmpc_numerics`) built from the same
  identified model and QP numbers, generated as plain C;
- hand-written glue (``c/lmpc.c.in``) for the control flow of ``LinearMPC.step``: the measured
  state, the re-linearisation rule, the updates, the shifted warm start, the cold solve, the
  model check of inaccurate and capped solves and the fallback chain (shifted plan, then
  :class:`~mecanum_mpc.controllers.fallback.SafeBrake`), the voltage clip;
- ``<name>_config.h``: the constants of the glue (sizes, scalings, shift maps, settings).

Supported: the OPERATING_POINT linearisation with the series ZOH and the gyroscopic terms
(the defaults), soft or hard friction rows, between samples or at the samples, rate and
current limits, any platform of the toolkit (n >= 4 through K⁺, load transfer through the
paired rows and traction in A). Refused with a ``ValueError`` naming the setting: LTV, the
exact discretisation per step, a model without the gyroscopic terms, ``strict``, no warm start,
an OSQP ``time_limit_s``, polishing, pose tracking (``track=POSE``). Not in the C code: the
measurement supervision (:mod:`~mecanum_mpc.controllers.supervision`; the C step takes a
complete finite measurement), OSQP's wall-clock limit (the generated solver has no timer), and
OSQP's polishing: the equality-QP cold start (``ColdStart.EQUALITY_QP``, the default) is generated
(the SuperLU factors of its KKT matrix at rest, with the same refinement), but when that start
is not the QP's optimum Python polishes the first solve and the C code, without polishing,
runs it on to ``cold_start_eps`` instead (that step and its successors then agree to the
solver tolerance). When the refinement does not converge (Python refactorises) the C code
takes the plain start.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import scipy.sparse as sp

from mecanum_mpc.controllers.discretization import NEWTON_RESIDUAL_TOLERANCE
from mecanum_mpc.controllers.lmpc import ColdStart, LinearizationMode, LinearMPC
from mecanum_mpc.controllers.lmpc.eqp_start import (
    _FEASIBLE_TOL,
    _REFINE_STEPS,
    _REFINE_TOL,
    same_values,
)
from mecanum_mpc.controllers.tuning import TrackingMode
from mecanum_mpc.export.lmpc_numerics import lmpc_functions
from mecanum_mpc.export.project import (
    ExportedProject,
    c_array,
    check_c_name,
    prepare_directory,
    write_casadi_functions,
    write_makefile,
    write_osqp_solver,
)

__all__ = [
    "check_exportable",
    "export_lmpc",
    "glue_template",
    "lmpc_project",
    "refused_settings",
    "write_glue",
]


def refused_settings(controller: LinearMPC) -> list[str]:
    """The settings neither LMPC export supports (OSQP's nor DAQP's), each named with why."""
    cfg = controller.config
    refused = []
    if cfg.linearization is not LinearizationMode.OPERATING_POINT:
        refused.append("linearization LTV (only OPERATING_POINT is exported)")
    if cfg.exact_discretization:
        refused.append("exact_discretization=True (the series ZOH is exported)")
    if not controller._varying:
        refused.append("a model without the gyroscopic terms (gyroscopic=False)")
    if cfg.strict:
        refused.append("strict=True (the C step never raises)")
    if cfg.track is not TrackingMode.VELOCITY:
        refused.append("track POSE (the pose-error rows are not exported)")
    return refused


def check_exportable(controller: LinearMPC) -> list[str]:
    """Raise ``ValueError`` for a configuration the C export does not support; return the
    notes on how the exported controller differs from the Python one."""
    cfg = controller.config
    refused = refused_settings(controller)
    if not cfg.solver.warm_start:
        refused.append("solver.warm_start=False")
    if cfg.solver.time_limit_s is not None:
        refused.append("solver.time_limit_s (the generated OSQP has no timer)")
    if cfg.solver.polishing:
        refused.append("solver.polishing (not in OSQP's generated code)")
    if refused:
        raise ValueError("the LMPC export does not support " + "; ".join(refused))
    notes = [
        "no wall-clock limit in the C step (OSQP's generated code has no timer); the "
        "measurement supervision of Python's step is not in the C code",
    ]
    if cfg.solver.cold_start is ColdStart.EQUALITY_QP:
        notes.append(
            "a cold solve after reset whose equality-QP start is not optimal is not polished "
            "(no polishing in OSQP's generated code): it runs on to cold_start_eps, and that "
            "step equals Python's to the solver tolerance only"
        )
    return notes


def _template(name: str) -> str:
    return (resources.files("mecanum_mpc.export") / "c" / name).read_text()


def glue_template(name: str) -> str:
    """A glue template (``lmpc.c.in``, ``lmpc_daqp.c.in``) with the parts both glues share
    filled in: the model check and the brake (``lmpc_shared_fallback.c.in``) and the input
    setters (``lmpc_shared_inputs.c.in``)."""
    text = _template(name)
    for key, part in (("SHARED_FALLBACK", "fallback"), ("SHARED_INPUTS", "inputs")):
        text = text.replace(f"@{key}@\n", _template(f"lmpc_shared_{part}.c.in"))
    return text


def _fill(text: str, subs: dict[str, str]) -> str:
    for key, value in subs.items():
        text = text.replace(f"@{key}@", value)
    return text


def export_lmpc(
    controller: LinearMPC, out_dir: str | Path, *, name: str = "mm_lmpc", force: bool = False
) -> ExportedProject:
    """Write ``controller`` (its configuration) as a C project; see the module docstring.

    The generated controller starts where a newly constructed ``LinearMPC(controller.config)``
    starts (the export builds one for its OSQP workspace), whatever ``controller`` has done.
    """
    check_c_name(name)
    notes = check_exportable(controller)
    fresh = LinearMPC(controller.config)
    directory = prepare_directory(out_dir, force=force)
    osqp_sources, includes = write_osqp_solver(
        fresh._solver._osqp, directory, prefix=f"{name}_", parameters="matrices"
    )
    functions = lmpc_functions(fresh, name)
    for f in functions:
        for i in range(f.n_out()):
            if not f.sparsity_out(i).is_dense():
                raise RuntimeError(f"{f.name()} output {i} is not dense")
    casadi_c, _ = write_casadi_functions(functions, directory, name=f"{name}_casadi")
    (directory / f"{name}_config.h").write_text(_config_header(fresh, name, functions))
    header = write_glue(directory, controller, fresh, name, "lmpc")
    write_makefile(
        directory,
        name=name,
        sources=[f"{name}.c", casadi_c, *osqp_sources],
        includes=includes,
        example="example.c",
    )
    return lmpc_project(directory, name, header, notes)


def write_glue(
    directory: Path, controller: LinearMPC, fresh: LinearMPC, name: str, glue: str
) -> Path:
    """The header ``<name>.h``, the glue ``<name>.c`` and ``example.c`` from the templates
    ``<glue>.h.in``, ``<glue>.c.in`` (``lmpc`` or ``lmpc_daqp``) and ``lmpc_example.c.in``;
    returns the header's path."""
    platform = getattr(controller.config.params, "name", "kubela2008 (PlatformParams)")
    subs = {
        "PFX": name,
        "PFXU": name.upper(),
        "N": str(fresh.horizon),
        "NX": str(fresh.nx),
        "NU": str(fresh.nu),
        "DT": f"{fresh.sample_time_s:g}",
        "PLATFORM": str(platform),
    }
    header = directory / f"{name}.h"
    header.write_text(_fill(_template(f"{glue}.h.in"), subs))
    (directory / f"{name}.c").write_text(_fill(glue_template(f"{glue}.c.in"), subs))
    (directory / "example.c").write_text(_fill(_template("lmpc_example.c.in"), subs))
    return header


def lmpc_project(directory: Path, name: str, header: Path, notes: list[str]) -> ExportedProject:
    """The written LMPC project (either QP solver)."""
    return ExportedProject(
        directory=directory,
        name=name,
        controller="lmpc",
        header=header,
        library=directory / f"lib{name}.a",
        example=directory / "example",
        notes=tuple(notes),
    )


def _config_header(ctrl: LinearMPC, name: str, functions: list) -> str:
    """The glue's constants (``<name>_config.h``)."""
    lay, solver = ctrl.layout, ctrl.config.solver
    cold_eps = -1.0 if solver.cold_start_eps is None else float(solver.cold_start_eps)
    u_scale = lay.col_scale[lay.u_cols[0]]
    lines = [
        f"/* Constants of the generated LMPC {name} (mecanum-mpc export). */",
        f"#ifndef {name.upper()}_CONFIG_H",
        f"#define {name.upper()}_CONFIG_H",
        f"#define C_NV {lay.n}",
        f"#define C_NC {lay.m}",
        f"#define C_NNZA {lay.perm.size}",
        f"#define C_U0_COL {int(lay.u_cols[0, 0])}",
        *shared_defines(ctrl, functions),
        f"#define C_COLD_EPS {cold_eps!r}",
        f"#define C_COLD_MAX_ITER {int(solver.cold_start_max_iter)}",
        f"#define C_MAX_ITER {int(solver.max_iter)}",
        f"#define C_EPS_ABS {float(solver.eps_abs)!r}",
        f"#define C_EPS_REL {float(solver.eps_rel)!r}",
        f"#define C_RHO {float(ctrl._solver._rho)!r}",
        *shared_arrays(ctrl, u_scale),
        f"static const int C_Z_SHIFT[{lay.n}] = "
        f"{{{c_array(lay.z_shift, integer=True, per_line=16)}}};",
        f"static const int C_Y_SHIFT[{lay.m}] = "
        f"{{{c_array(lay.y_shift, integer=True, per_line=16)}}};",
        *_eqp_constants(ctrl),
        "#endif",
        "",
    ]
    return "\n".join(lines)


def shared_defines(ctrl: LinearMPC, functions: list) -> list[str]:
    """The ``#define`` lines both LMPC glues read (OSQP's and DAQP's): the CasADi work sizes,
    the model check's and the brake's constants, the re-linearisation threshold."""
    cfg, check, brake = ctrl.config, ctrl.fallback.check, ctrl.brake
    sizes = {
        what: max(getattr(f, f"sz_{what}")() for f in functions)
        for what in ("arg", "res", "iw", "w")
    }
    return [
        *(f"#define C_SZ_{k.upper()} {v}" for k, v in sizes.items()),
        f"#define C_HAS_TO_STATE {0 if ctrl._to_state is None else 1}",
        f"#define C_LOAD_TRANSFER {1 if ctrl._rows.load_transfer else 0}",
        f"#define C_CHECK_FRICTION {1 if cfg.tuning.constraints.friction_limit else 0}",
        f"#define C_BRAKE_GRID {brake._grid.size}",
        f"#define C_U_MAX {float(ctrl._u_max)!r}",
        f"#define C_MU_MODEL {float(ctrl._mu_model)!r}",
        f"#define C_RELIN_THRESHOLD {float(cfg.relinearize_threshold)!r}",
        f"#define C_NEWTON_TOL {float(NEWTON_RESIDUAL_TOLERANCE)!r}",
        f"#define C_CHECK_LIMIT {float(check.limit)!r}",
        f"#define C_BRAKE_BOUND {float(brake.effort_bound)!r}",
    ]


def shared_arrays(ctrl: LinearMPC, u_scale) -> list[str]:
    """The constant arrays both LMPC glues read: the input scaling, the speed and state
    maps, the brake's grid and A's values at construction."""
    to_state = ctrl._to_state
    return [
        f"static const double C_U_SCALE[{ctrl.nu}] = {{{c_array(u_scale)}}};",
        f"static const double C_SPEED_MAP[9] = {{{c_array(ctrl._speed_map.ravel())}}};",
        "static const double C_TO_STATE[] = {"
        + (c_array(to_state.ravel()) if to_state is not None else "0.0")
        + "};",
        f"static const double C_BRAKE_GRID_VALUES[] = {{{c_array(ctrl.brake._grid)}}};",
        f"static const double C_A_INIT[{ctrl.layout.perm.size}] = {{{c_array(ctrl._a_sent)}}};",
    ]


def _csc(name: str, m: sp.spmatrix) -> list[str]:
    m = sp.csc_matrix(m)
    m.sort_indices()
    return [
        f"static const int {name}_P[] = {{{c_array(m.indptr, integer=True, per_line=16)}}};",
        f"static const int {name}_I[] = {{{c_array(m.indices, integer=True, per_line=16)}}};",
        f"static const double {name}_X[] = {{{c_array(m.data)}}};",
    ]


def _eqp_constants(ctrl: LinearMPC) -> list[str]:
    """The equality-QP cold start (:mod:`~mecanum_mpc.controllers.lmpc.eqp_start`): its
    index sets, P_ff, A's pattern and the SuperLU factors of the KKT matrix at rest."""
    eqp, lay = ctrl._eqp, ctrl.layout
    if eqp is None or eqp._lu is None:
        return ["#define C_EQP 0"]
    if not same_values(eqp._a_key, ctrl._a_sent):
        raise RuntimeError("the equality start was not factorised at the construction's A")
    lu = eqp._lu
    slack_rows = [] if lay.rows_slack is None else lay.rows_slack.tolist()
    s_cols = [] if lay.s_cols is None else lay.s_cols.tolist()
    coef = [] if eqp._slack_coef is None else eqp._slack_coef.tolist()
    return [
        "#define C_EQP 1",
        f"#define C_NF {eqp._nf}",
        f"#define C_NK {lu.shape[0]}",
        f"#define C_NS {len(slack_rows)}",
        f"#define C_REFINE_STEPS {_REFINE_STEPS}",
        f"#define C_REFINE_TOL {_REFINE_TOL!r}",
        f"#define C_FEASIBLE_TOL {_FEASIBLE_TOL!r}",
        f"static const int C_FREE[] = {{{c_array(eqp._free, integer=True, per_line=16)}}};",
        f"static const int C_EQ[] = {{{c_array(eqp._eq, integer=True, per_line=16)}}};",
        f"static const int C_PERM_R[] = {{{c_array(lu.perm_r, integer=True, per_line=16)}}};",
        f"static const int C_PERM_C[] = {{{c_array(lu.perm_c, integer=True, per_line=16)}}};",
        f"static const int C_SLACK_ROWS[] = {{{c_array(slack_rows or [0], integer=True)}}};",
        f"static const int C_S_COLS[] = {{{c_array(s_cols or [0], integer=True)}}};",
        f"static const double C_SLACK_COEF[] = {{{c_array(coef or [1.0])}}};",
        f"static const int C_A_P[] = {{{c_array(lay.a_indptr, integer=True, per_line=16)}}};",
        f"static const int C_A_I[] = {{{c_array(lay.a_indices, integer=True, per_line=16)}}};",
        *_csc("C_PFF", eqp._p_ff),
        *_csc("C_LF", lu.L),
        *_csc("C_UF", lu.U),
    ]
