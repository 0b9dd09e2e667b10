"""Building an exported LMPC project for the tests, shared by the OSQP and the DAQP export's.

A quick build: without -ffast-math the optimisation level does not change a floating-point
result, and -O0 compiles the generated numerics in a third of the time. Each test loads its
own copy of the shared library, since the generated controller's state is static.
"""

from __future__ import annotations

import shutil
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


def build(cfg: LMPCConfig, folder) -> ExportedProject:
    project = export_controller(LinearMPC(cfg), folder)
    return project.build(shared=True, cflags=TEST_CFLAGS, jobs=2)


def library_copy(project: ExportedProject, tmp_path: Path) -> Path:
    """A copy of the project's shared library of this test's own (its own static state)."""
    copy = tmp_path / f"lib{project.name}_{tmp_path.name}.so"
    shutil.copy(project.shared_library, copy)
    return copy


def twin_loop(py: LinearMPC, c, scenario: str, steps: int, events=None, inspect=None):
    """Drive the plant with the Python voltages; step both controllers on the same data."""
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
