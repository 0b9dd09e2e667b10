"""Building exported projects for the tests, shared by the OSQP and the DAQP exports'.

A quick build: without -ffast-math the optimisation level does not change a floating-point
result, and -O0 compiles the generated numerics in a third of the time. Each test loads its
own copy of the shared library, since the generated controller's state is static.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from mecanum_mpc.controllers.lmpc import LinearMPC, LMPCConfig
from mecanum_mpc.export import ExportedProject, export_controller
from mecanum_mpc.export.project import find_c_compiler
from mecanum_mpc.reference import EnvelopePolicy, generate_reference
from mecanum_mpc.scenario import load_scenario
from mecanum_mpc.simulator import PlantConfig, Simulator

TEST_CFLAGS = "-std=c99 -O0 -fPIC -w"
DT = 0.01  # [s]
VOLTAGE_TOL = 1e-6  # [V]: rounding only (the export tests' module docstrings)


def needs_compiler() -> None:
    if find_c_compiler() is None or shutil.which("make") is None:
        pytest.skip("no C compiler or make on this machine: the generated C cannot be built")


def allocation_counts(directory: Path, library: str, probe: str, tmp_path: Path) -> list[int]:
    """Build the C program ``probe`` against ``directory/library`` with malloc, calloc and
    realloc wrapped at link time (GNU ld --wrap) and run it: the integers it prints (its
    allocation counts). Skips where the linker does not wrap symbols."""
    source, exe = tmp_path / "probe.c", tmp_path / "probe"
    source.write_text(probe)
    flags = "-Wl,--wrap=malloc,--wrap=calloc,--wrap=realloc"
    cmd = [find_c_compiler(), "-std=c99", "-O0", f"-I{directory}", str(source)]
    cmd += [str(directory / library), flags, "-lm", "-o", str(exe)]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        pytest.skip(f"the linker does not wrap symbols here: {proc.stderr[-300:]}")
    return [int(word) for word in subprocess.check_output([str(exe)], text=True).split()]


def build(cfg: LMPCConfig, folder) -> ExportedProject:
    project = export_controller(LinearMPC(cfg), folder)
    return project.build(shared=True, cflags=TEST_CFLAGS, jobs=2)


def library_copy(project: ExportedProject, tmp_path: Path) -> Path:
    """A copy of the project's shared library of this test's own (its own static state)."""
    copy = tmp_path / f"lib{project.name}_{tmp_path.name}.so"
    shutil.copy(project.shared_library, copy)
    return copy


def twin_loop(py: LinearMPC, c, scenario: str, steps: int, events=None, inspect=None, prepare=None):
    """Drive the plant with the Python voltages; step both controllers on the same data.
    ``prepare(k, result, next_preview)``: called after each step, before the plant moves (the
    feedback/preparation split)."""
    params = py.config.params
    ref = generate_reference(load_scenario(scenario), DT, params, EnvelopePolicy.PASS)
    plant = Simulator(PlantConfig(params=params))
    meas = plant.reset()
    py.reset()
    c.reset()
    pairs = []
    for k in range(steps):
        if events and k in events:
            events[k](py, c)
        preview = ref.preview(k, py.horizon)
        r = py.step(k * DT, meas, preview)
        g = c.step(meas.state, preview.body_velocity, preview.body_acceleration)
        assert g.code == 0
        if inspect is not None:
            inspect(k, c, g)
        pairs.append((r, g))
        if prepare is not None:
            prepare(k, r, ref.preview(k + 1, py.horizon))
        meas = plant.step(r.voltages, DT)
    return pairs


def paired_events(n: int) -> dict:
    """Events applied to both controllers at once (Python, generated): a load torque, a
    traction change, a reset."""

    def load(p, g):
        w = np.full(n, 0.05)
        p.set_load_torque(w)
        g.set_load_torque(w)

    def traction(p, g):
        mu = np.linspace(0.3, 0.5, n)
        p.set_traction(mu)
        g.set_traction(mu)

    def reset(p, g):
        p.reset()
        g.reset()

    return {"load": load, "traction": traction, "reset": reset}


def assert_same(pairs, u_max: float) -> None:
    """Python's and the generated controller's steps alike: statuses, fallbacks, iterations,
    fallback counts, voltages to VOLTAGE_TOL, and no voltage above ``u_max``."""
    for k, (r, g) in enumerate(pairs):
        assert g.status is r.status, f"step {k}"
        assert g.fallback is r.fallback, f"step {k}"
        assert g.iterations == r.iterations, f"step {k}"
        assert g.fallback_count == r.fallback_count, f"step {k}"
        np.testing.assert_allclose(g.voltages, r.voltages, rtol=0, atol=VOLTAGE_TOL)
        assert np.all(np.abs(g.voltages) <= u_max)


def rti_lockstep(
    controller, generated, reference, steps, events=None, *, split=False, prepare=False
):
    """The Python simulator on the Python RTI's voltages, the generated RTI stepped on the same
    inputs: (Python, C) step results and, with ``split``, (Python, C) results of preparing
    each next step (``prepare_next``). ``events``: {k: ("reset", None) or (setter, value)}
    before step k; ``prepare``: step 0 prepared first, as ``run_closed_loop`` does."""
    plant = Simulator(PlantConfig(params=controller.config.params))
    measurement = plant.reset()
    controller.reset()
    generated.reset()
    if prepare:
        first = reference.preview(0, controller.horizon)
        py, c = controller.prepare(first), generated.prepare(first)
        assert np.max(np.abs(py.voltages - c.voltages)) <= VOLTAGE_TOL
        assert (py.status, py.iterations) == (c.status, c.iterations)
    pairs, prepared = [], []
    for k in range(steps):
        what, value = (events or {}).get(k, (None, None))
        if what == "reset":
            controller.reset()
            generated.reset()
        elif what is not None:
            getattr(controller, what)(value)
            getattr(generated, what)(value)
        preview = reference.preview(k, controller.horizon)
        py = controller.step(k * DT, measurement, preview)
        generated.set_reference(preview)
        pairs.append((py, generated.step(measurement)))
        if split:
            upcoming = reference.preview(k + 1, controller.horizon)
            prepared.append(
                (controller.prepare_next(py, upcoming), generated.prepare_next(upcoming))
            )
        measurement = plant.step(py.voltages, DT)
    return pairs, prepared
