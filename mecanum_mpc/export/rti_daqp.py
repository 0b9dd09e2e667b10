"""Export of the RTI on DAQP: the condensed QP in C (``mecanum-mpc export --controller nmpc-rti
--qp-solver daqp``; ``docs/export.md``).

What is generated, and from what:

- the QP data (gradient, constraint Jacobian values, g, the Radau Newton residual) and the
  model check's and braking law's model evaluations by the *same* CasADi functions as the OSQP
  RTI export (:func:`~mecanum_mpc.export.rti._casadi_functions`);
- the condensing of that QP in hand-written C (``c/rti_daqp_qp.c``), a port of
  :class:`~mecanum_mpc.controllers.nmpc.rti_condensing.RTICondensing` over index tables fixed
  at export from the controller's own condensing (``<name>_cond.h``): the LTV forward
  recursion for T (block lower triangular, voltage columns only), H, G, the simple bounds,
  the vectors (c, f, the bounds), Φ and the x0 maps of f and of the general bounds;
- the condensed QP's least-distance problem formed with its structure in hand-written C
  (``c/rti_daqp_ldp.c``), a port of
  :class:`~mecanum_mpc.controllers.nmpc.rti_ldp.RTILDPWorkspace`: the Cholesky factor of H's
  coupled (voltage) block and its inverse, the slacks' diagonal, M = [R⁻¹; G·R⁻¹] (G's
  voltage block is block lower triangular in time), the bounds d = b + [x; G·x] with
  x = H⁻¹·f and their x0 maps;
- DAQP (``c/daqp``, vendored 0.11.0), its workspace allocated once in init, handed that LDP
  (H = I, no f, A = M) as ``RTILDPWorkspace`` hands it (``c/rti_daqp_ldp.c``);
- the control flow of ``NonlinearMPC.step`` (``c/rti_daqp.c``) as in the OSQP export
  (``c/rti.c``: parameter
  vector, SQP sweeps after a reset, shifts, the model check, the fallback chain, the clip),
  plus the feedback/preparation split: ``<name>_prepare_next`` is
  :func:`~mecanum_mpc.controllers.nmpc.advance.prepare_next` (the QP data, the condensing and
  DAQP's factorisation at the predicted state, and its solve), and the next ``<name>_step``
  with the same linearisation point and parameters but x0 only moves f and the general bounds
  by δx0 and solves from DAQP's kept working set (``CondensedRealTimeIteration._feedback``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mecanum_mpc.controllers.daqp_workspace import DAQPWarmStart
from mecanum_mpc.controllers.nmpc import NonlinearMPC
from mecanum_mpc.controllers.nmpc.rti import PREPARE_ITERATION_FACTOR
from mecanum_mpc.controllers.nmpc.rti_condensed import CondensedRealTimeIteration
from mecanum_mpc.controllers.nmpc.rti_condensing import RTICondensing
from mecanum_mpc.controllers.nmpc.rti_ldp import RTILDPWorkspace, ldp_split
from mecanum_mpc.controllers.qp_solver import QPSolver
from mecanum_mpc.export.project import (
    DAQP_RULES,
    ExportedProject,
    c_array,
    check_c_name,
    prepare_directory,
    write_daqp_solver,
    write_makefile,
)
from mecanum_mpc.export.rti import _template, rti_project, write_numerics
from mecanum_mpc.export.rti import check_exportable as check_exportable_osqp
from mecanum_mpc.export.rti_example import write_example

__all__ = ["RTI_DAQP_NOTES", "check_exportable_daqp", "condensing_header", "export_rti_daqp"]

RTI_DAQP_NOTES = (
    "matches a freshly constructed NonlinearMPC (solver RTI, qp_solver DAQP): mm_rti_init "
    "runs the same QP at rest; mm_rti_reset drops DAQP's working set and a prepared QP",
    "the measurement supervisor (lost samples, sensor faults, supervisor braking) is not "
    "exported: the C step expects a complete, finite measurement (else MM_RTI_ERR_BAD_INPUT)",
    "DAQP is built without its timer: no TIME_LIMIT status; the step budget still ends the "
    "initial SQP sweeps after a reset",
    "one controller per program (static storage); DAQP's workspace is allocated once in "
    "mm_rti_init, nothing in a step",
)

_WARM_CODES = {DAQPWarmStart.KEPT: 0, DAQPWarmStart.SHIFTED: 1, DAQPWarmStart.COLD: 2}


def check_exportable_daqp(controller: object) -> NonlinearMPC:
    """The controller if the DAQP RTI export supports it; ``ValueError`` naming what is not."""
    ctrl = check_exportable_osqp(controller)
    problems = []
    if ctrl.config.rti.qp_solver is not QPSolver.DAQP:
        problems.append("its RTI solves the QP with OSQP (RTISettings.qp_solver is not DAQP)")
    if ctrl.config.rti.daqp.time_limit_s is not None:
        problems.append("daqp.time_limit_s (the generated DAQP has no timer)")
    if not isinstance(ctrl._rti, CondensedRealTimeIteration) or not ctrl._rti.can_advance:
        problems.append("a condensing whose x0 does not enter through the initial rows only")
    elif not isinstance(ctrl._rti._solver, RTILDPWorkspace) or not np.array_equal(
        ldp_split(ctrl._rti.condensing)[0], ctrl._rti.condensing._v_dyn
    ):
        problems.append(
            "a condensed Hessian that couples more than the inputs (the generated LDP "
            "factorises the inputs' block densely and the rest as a diagonal)"
        )
    if problems:
        raise ValueError("cannot export this NMPC to C on DAQP: " + "; ".join(problems))
    return ctrl


def _ints(name: str, values: np.ndarray) -> str:
    arr = np.asarray(values, dtype=np.int64).ravel()
    body = c_array(arr, integer=True, per_line=16) if arr.size else "0"
    return f"static const int {name}[{max(arr.size, 1)}] = {{\n    {body}}};"


def _doubles(name: str, values: np.ndarray) -> str:
    arr = np.asarray(values, dtype=float).ravel()
    body = c_array(arr) if arr.size else "0.0"
    return f"static const double {name}[{max(arr.size, 1)}] = {{\n    {body}}};"


def _csr(prefix: str, matrix: object) -> list[str]:
    import scipy.sparse as sp

    m = sp.csr_matrix(matrix)
    m.sort_indices()
    return [
        _ints(f"{prefix}_PTR", m.indptr),
        _ints(f"{prefix}_COL", m.indices),
        _doubles(f"{prefix}_VAL", m.data),
        f"#define {prefix}_NNZ {m.nnz}",
    ]


def condensing_header(controller: NonlinearMPC, name: str) -> str:
    """``<name>_cond.h``: the sizes and index tables of the controller's condensing."""
    rti = controller._rti
    cq: RTICondensing = rti.condensing
    N, nx = cq.horizon, cq.nx
    nus = cq._v_stage.shape[1]
    if not np.array_equal(cq._v_stage, np.arange(N * nus).reshape(N, nus)):
        raise ValueError("cannot export: the stages' inputs are not in stage order")
    node_of_x = np.repeat(np.arange(N + 1), nx)
    gx = cq._a_gx
    # Per general-row entry: the node of its state column (T's columns stop at node·nu).
    gx_node = node_of_x[gx.indices]
    pxx = cq._p_xx
    # The LDP's blocks (RTILDPWorkspace): P's entries on the inputs' block (H_DD's constant
    # part, row-major in C_NDYN) and its diagonal on the rest (H there).
    _, diag = ldp_split(cq)
    p_dd = np.asarray(cq._p_vv)[np.ix_(cq._v_dyn, cq._v_dyn)]
    p_dd_flat = np.flatnonzero(p_dd)
    daqp = controller.config.rti.daqp
    up = name.upper()
    lines = [
        f"/* {name}_cond.h -- the condensing's tables (mecanum-mpc export, rti_daqp.py). */",
        f"#ifndef {up}_COND_H",
        f"#define {up}_COND_H",
        f"#define C_NV {cq.n_w}",
        f"#define C_NGEN {cq.n_general}",
        f"#define C_NDYN {cq.n_dyn}",
        f"#define C_NXS {cq.n_x}",
        f"#define C_NUS {nus}",
        f"#define C_NBD {cq._bounded.size}",
        f"#define C_NX0R {cq._x0_comp.size}",
        f"#define C_CROSS {int(cq._cross)}",
        f"#define C_DAQP_ITER_LIMIT {int(daqp.iter_limit)}",
        f"#define C_DAQP_PRIMAL_TOL {float(daqp.primal_tol)!r}",
        f"#define C_DAQP_DUAL_TOL {float(daqp.dual_tol)!r}",
        f"#define C_DAQP_EPS_PROX {float(daqp.eps_prox)!r}",
        f"#define C_DAQP_WARM {_WARM_CODES[daqp.warm_start_mode]}",
        f"#define C_PREPARE_FACTOR {PREPARE_ITERATION_FACTOR}",
        _ints("C_X_FLAT", cq._x_flat),
        _ints("C_V_COLS", cq.v_cols),
        _ints("C_V_DYN", cq._v_dyn),
        _ints("C_V_DIAG", diag),
        _ints("C_PDD_FLAT", p_dd_flat),
        _doubles("C_PDD_VAL", p_dd[p_dd != 0.0]),
        f"#define C_PDD_NNZ {p_dd_flat.size}",
        _doubles("C_PSS", np.asarray(cq._p_vv)[diag, diag]),
        _ints("C_EQ_ROWS", cq.equality_rows),
        _ints("C_POS_D", cq._pos_d),
        _ints("C_POS_A", cq._pos_a),
        _ints("C_POS_B", cq._pos_b),
        _ints("C_B_IDX", cq._bounded),
        _ints("C_B_ROW", cq._simple_bounded_rows),
        _ints("C_B_POS", cq._pos_simple),
        _ints("C_G_ROW", cq.general_rows),
        _ints("C_GX_PTR", gx.indptr),
        _ints("C_GX_COL", gx.indices),
        _ints("C_GX_NODE", gx_node),
        _ints("C_GX_POS", cq._pos_gx),
        f"#define C_GX_NNZ {gx.indices.size}",
        _ints("C_GV_FLAT", cq._flat_gv),
        _ints("C_GV_POS", cq._pos_gv),
        f"#define C_GV_NNZ {cq._pos_gv.size}",
        *_csr("C_PXX", pxx),
        *_csr("C_PVV", cq._p_vv),
        *_csr("C_PVX", cq._p_vx),
        _ints("C_X0_COMP", cq._x0_comp),
        _doubles("C_X0_E", cq._x0_e),
        "#endif",
        "",
    ]
    return "\n".join(lines)


def export_rti_daqp(
    controller: NonlinearMPC, out_dir: str | Path, *, name: str = "mm_rti", force: bool = False
) -> ExportedProject:
    """Write the DAQP RTI ``controller`` as a C project in ``out_dir`` (module docstring).

    Parameters
    ----------
    controller : a :class:`NonlinearMPC` with ``solver=RTI`` and
        ``RTISettings(qp_solver=QPSolver.DAQP)`` (velocity tracking, RADAU_SHOOTING, not
        strict, no DAQP time limit); any platform
    out_dir : the project folder
    name : the API prefix and library name (a C identifier)
    force : write over the files of an existing folder

    Raises
    ------
    ValueError : an unsupported configuration (named) or a name that is not a C identifier
    """
    check_exportable_daqp(controller)
    check_c_name(name)
    directory = prepare_directory(out_dir, force=force)
    daqp_sources, includes = write_daqp_solver(directory)
    casadi_c = write_numerics(controller, directory, name)
    (directory / f"{name}_cond.h").write_text(condensing_header(controller, name))
    (directory / f"{name}.h").write_text(_template("rti_daqp.h", name))
    (directory / f"{name}.c").write_text(_template("rti_daqp.c", name))
    (directory / f"{name}_qp.h").write_text(_template("rti_daqp_qp.h", name))
    (directory / f"{name}_qp.c").write_text(_template("rti_daqp_qp.c", name))
    (directory / f"{name}_ldp.c").write_text(_template("rti_daqp_ldp.c", name))
    example = write_example(directory, name)
    rules = DAQP_RULES
    write_makefile(
        directory,
        name=name,
        sources=[
            f"{name}.c",
            f"{name}_qp.c",
            f"{name}_ldp.c",
            f"{name}_data.c",
            casadi_c,
            *daqp_sources,
        ],
        includes=includes,
        example=example,
        rules=rules,
    )
    return rti_project(directory, name, RTI_DAQP_NOTES)
