"""``mecanum-mpc export``: a controller as a self-contained C99 project (``docs/export.md``)."""

from __future__ import annotations

import argparse
from pathlib import Path

from mecanum_mpc.commands.arguments import (
    add_design_arguments,
    add_platform_argument,
    platform_from_args,
    qp_solver,
)
from mecanum_mpc.controllers.qp_solver import QPSolver

HELP = "write a controller as a self-contained C99 project (static library, example program)"

# The controllers the export generates C for.
EXPORTABLE = ("lmpc", "nmpc-rti")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--controller",
        required=True,
        choices=EXPORTABLE,
        help="the controller to generate: lmpc (linearised MPC, OSQP's generated solver) or "
        "nmpc-rti (real-time iteration)",
    )
    add_platform_argument(parser)
    add_design_arguments(parser)
    parser.add_argument(
        "--out", required=True, metavar="DIR", type=Path, help="folder of the C project"
    )
    parser.add_argument(
        "--force", action="store_true", help="write over the files of an existing folder"
    )
    parser.add_argument(
        "--name",
        default=None,
        help="API prefix and library name (default mm_lmpc / mm_rti); a C identifier",
    )
    parser.add_argument(
        "--qp-solver",
        type=qp_solver,
        default=None,
        help="lmpc and nmpc-rti: the QP solver of the generated C, osqp (OSQP's generated "
        "solver, default) or daqp (the condensed QP on the vendored DAQP active-set solver; "
        "for nmpc-rti with the feedback/preparation split, mm_rti_prepare_next)",
    )
    parser.add_argument(
        "--build",
        action="store_true",
        help="also build it with the system C compiler (make); an error if there is none",
    )


def run(args: argparse.Namespace) -> int:
    from mecanum_mpc.commands.run import controller_options
    from mecanum_mpc.controllers.registry import make_controller
    from mecanum_mpc.export import export_controller

    if args.name is not None and not (args.name.isidentifier() and args.name.isascii()):
        raise ValueError(f"--name must be a C identifier, got {args.name!r}")
    out: Path = args.out
    if out.is_dir() and any(out.iterdir()) and not args.force:
        # Refused before the controller is built (seconds of setup).
        raise ValueError(
            f"--out {out} exists and is not empty; choose another folder or pass --force to "
            "write over it"
        )
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file, expected a folder for the C project")
    if args.qp_solver is not None and args.controller not in ("lmpc", "nmpc-rti"):
        raise ValueError("--qp-solver applies to --controller lmpc and nmpc-rti only")
    # The controller is built with that solver (LMPCConfig.qp_solver, RTISettings.qp_solver);
    # the export follows the controller.
    args.qp_solver = args.qp_solver or QPSolver.OSQP
    params = platform_from_args(args)
    controller = make_controller(args.controller, params, controller_options(args))
    project = export_controller(controller, out, name=args.name, force=args.force)
    print(f"wrote {args.controller} as C to {project.directory}: {project.header.name}, Makefile")
    for note in project.notes:
        print(f"  note: {note}")
    if args.build:
        project = project.build()
        memory = project.static_memory
        size = "" if memory is None else f", static memory {memory.ram} B (code {memory.text} B)"
        print(f"built {project.library.name} and {project.example.name}{size}")
    else:
        print(f"build it with: make -C {project.directory}")
    return 0
