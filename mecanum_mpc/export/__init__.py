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
]


def export_controller(
    controller: object,
    out_dir: str | Path,
    *,
    name: str | None = None,
    force: bool = False,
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

    Returns
    -------
    ExportedProject, not yet built (:meth:`ExportedProject.build`)

    Raises
    ------
    ValueError : a controller kind or configuration the export does not support (named)
    """
    from mecanum_mpc.controllers.lmpc import LinearMPC

    if isinstance(controller, LinearMPC):
        from mecanum_mpc.export.lmpc import export_lmpc

        return export_lmpc(controller, out_dir, name=name or "mm_lmpc", force=force)
    from mecanum_mpc.controllers.nmpc import NMPCSolver, NonlinearMPC

    if isinstance(controller, NonlinearMPC):
        if controller.config.solver is not NMPCSolver.RTI:
            raise ValueError(
                "export supports the real-time-iteration NMPC (nmpc-rti), not the IPOPT NMPC: "
                "IPOPT is not code-generated"
            )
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
