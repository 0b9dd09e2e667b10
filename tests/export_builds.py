"""Building an exported LMPC project for the tests, shared by the OSQP and the DAQP export's.

A quick build: without -ffast-math the optimisation level does not change a floating-point
result, and -O0 compiles the generated numerics in a third of the time. Each test loads its
own copy of the shared library, since the generated controller's state is static.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from mecanum_mpc.controllers.lmpc import LinearMPC, LMPCConfig
from mecanum_mpc.export import ExportedProject, export_controller
from mecanum_mpc.export.project import find_c_compiler

TEST_CFLAGS = "-std=c99 -O0 -fPIC -w"


def needs_compiler() -> None:
    if find_c_compiler() is None or shutil.which("make") is None:
        pytest.skip("no C compiler or make on this machine: the generated C cannot be built")


def build(cfg: LMPCConfig, folder) -> ExportedProject:
    project = export_controller(LinearMPC(cfg), folder)
    return project.build(shared=True, cflags=TEST_CFLAGS, jobs=2)


def library_copy(project: ExportedProject, tmp_path: Path) -> Path:
    """A copy of the project's shared library of this test's own (its own static state)."""
    copy = tmp_path / f"lib{project.name}_{tmp_path.name}.so"
    shutil.copy(project.shared_library, copy)
    return copy
