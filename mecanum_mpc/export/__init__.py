"""Generated C controllers: ``mecanum-mpc export`` (issue 15).

:func:`export_controller` writes a controller as a self-contained C99 project (no Python, no
CasADi runtime; a documented API header, a static library and an example program through a
Makefile; no dynamic allocation in the step). The shared machinery is in :mod:`.project`;
each controller kind has its exporter: :mod:`.lmpc` (the linearised MPC on OSQP's generated
solver) and :mod:`.rti` (the real-time-iteration NMPC). See ``docs/export.md``.
"""

from __future__ import annotations

from pathlib import Path

from mecanum_mpc.export.project import (
    CompilerNotFoundError,
    ExportedProject,
    StaticMemory,
    find_c_compiler,
)

__all__ = [
    "CompilerNotFoundError",
    "ExportedProject",
    "StaticMemory",
    "export_controller",
    "find_c_compiler",
    "lmpc_qp_solver",
]

QP_SOLVERS = ("osqp", "daqp")


def lmpc_qp_solver(controller: object, qp_solver: object | None) -> str:
    """The QP solver of an LMPC export: ``qp_solver`` (a name or an enum whose value is one)
    if given, else the controller's ``config.qp_solver`` where it has one, else ``"osqp"``.
    Raises ``ValueError`` naming an unknown solver."""
    choice = qp_solver
    if choice is None:
        choice = getattr(getattr(controller, "config", None), "qp_solver", "osqp")
    value = str(getattr(choice, "value", choice)).lower()
    if value not in QP_SOLVERS:
        raise ValueError(f"qp_solver must be one of {', '.join(QP_SOLVERS)}, got {choice!r}")
    return value


def export_controller(
    controller: object,
    out_dir: str | Path,
    *,
    name: str | None = None,
    force: bool = False,
    qp_solver: str | None = None,
) -> ExportedProject:
    """Write ``controller`` as a C project in ``out_dir`` (see the package docstring).

    Parameters
    ----------
    controller : a plain :class:`~mecanum_mpc.controllers.lmpc.LinearMPC` or a
        :class:`~mecanum_mpc.controllers.nmpc.NonlinearMPC` with the RTI solver (not wrapped
        in an offset-free, adaptive-traction or pose-tracking layer)
    out_dir : the project folder; an existing non-empty folder is refused unless ``force``
    name : the API prefix and library name (default ``mm_lmpc`` / ``mm_rti``)
    force : write over the files of an existing folder
    qp_solver : the LMPC's QP solver in C: ``"osqp"`` (OSQP's generated solver, the default)
        or ``"daqp"`` (the condensed QP on the vendored DAQP, :mod:`.lmpc_daqp`); None: the
        controller's own ``config.qp_solver`` where it has one, else OSQP. For the RTI it
        must be its own ``config.rti.qp_solver`` (DAQP: :mod:`.rti_daqp`) or None

    Returns
    -------
    ExportedProject, not yet built (:meth:`ExportedProject.build`)

    Raises
    ------
    ValueError : a controller kind or configuration the export does not support (named)
    """
    from mecanum_mpc.controllers.lmpc import LinearMPC

    if isinstance(controller, LinearMPC):
        if lmpc_qp_solver(controller, qp_solver) == "daqp":
            from mecanum_mpc.export.lmpc_daqp import export_lmpc_daqp

            return export_lmpc_daqp(controller, out_dir, name=name or "mm_lmpc", force=force)
        from mecanum_mpc.export.lmpc import export_lmpc

        return export_lmpc(controller, out_dir, name=name or "mm_lmpc", force=force)
    from mecanum_mpc.controllers.nmpc import NMPCSolver, NonlinearMPC

    if qp_solver is not None and not isinstance(controller, NonlinearMPC):
        raise ValueError("qp_solver (--qp-solver) applies to the lmpc and nmpc-rti exports only")
    if isinstance(controller, NonlinearMPC):
        if controller.config.solver is not NMPCSolver.RTI:
            raise ValueError(
                "export supports the real-time-iteration NMPC (nmpc-rti), not the IPOPT NMPC: "
                "IPOPT is not code-generated"
            )
        own = controller.config.rti.qp_solver.value
        if qp_solver is not None and lmpc_qp_solver(controller, qp_solver) != own:
            raise ValueError(
                f"qp_solver {qp_solver!r}: this RTI solves its QPs with {own} "
                "(RTISettings.qp_solver); build the controller with the solver to export"
            )
        if own == "daqp":
            from mecanum_mpc.export.rti_daqp import export_rti_daqp

            return export_rti_daqp(controller, out_dir, name=name or "mm_rti", force=force)
        try:
            from mecanum_mpc.export.rti import export_rti
        except ModuleNotFoundError as exc:
            if exc.name != "mecanum_mpc.export.rti":
                raise
            raise ValueError(
                "the nmpc-rti export (mecanum_mpc.export.rti) is not in this installation"
            ) from None

        return export_rti(controller, out_dir, name=name or "mm_rti", force=force)
    raise ValueError(
        f"export supports LinearMPC (lmpc) and the RTI NonlinearMPC (nmpc-rti), got "
        f"{type(controller).__name__}; export the plain controller, not a wrapper around it "
        "(offset-free, adaptive traction and pose tracking run outside the generated code)"
    )
