"""The generated C RTI (issue 15) against the Python RTI it was exported from.

Each lockstep test exports a freshly built NonlinearMPC (solver RTI), builds the project with
the system compiler (skipped, with the reason, when there is none), loads it with ctypes and
runs the Python simulator in closed loop on the Python controller's voltages while the C
controller gets the same measurements and references. Expected: the same voltages to 1e-6 V,
the same statuses and fallback kinds, step by step. The two share no code at run time: the
C step is a port of the control flow, its numerics CasADi's generated C of the controller's
functions and OSQP's generated solver, so agreement to ~1e-10 V (what these runs show) means
the port computes what the controller computes, QP by QP, including OSQP's adaptive ρ.

A step budget of 10 s is set in the lockstep tests: the Python controller hands OSQP what is
left of its budget as a time limit, and on this shared machine the 8 ms default stops some
of its cold-start QPs (TIME_LIMIT), which the generated OSQP (no wall-time limit) does not
do; with a budget nothing is time-limited and both follow the same iterations.

The build uses ``-O0`` (the 1.5 MB generated CasADi file compiles in ≈ 5 s instead of
≈ 40 s at -O2): the same IEEE double arithmetic (x86-64 SSE2, no FMA contraction in C99
mode), so the numbers are those of the default build the benchmark times.
"""

from __future__ import annotations

import copy
import dataclasses
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from export_builds import rti_lockstep

from mecanum_mpc.controllers.base import FallbackKind, SolverStatus
from mecanum_mpc.controllers.nmpc import NMPCConfig, NMPCSolver, NonlinearMPC, RTISettings
from mecanum_mpc.controllers.tuning import MPCTuning
from mecanum_mpc.export import export_controller, find_c_compiler
from mecanum_mpc.export.rti import check_exportable, export_rti
from mecanum_mpc.export.rti_ctypes import GeneratedRTI
from mecanum_mpc.platform_file import resolve_platform
from mecanum_mpc.reference import EnvelopePolicy, SampledReference, generate_reference
from mecanum_mpc.scenario import load_scenario

DT = 0.01
VOLTAGE_TOLERANCE = 1e-6  # [V]
TEST_CFLAGS = "-std=c99 -O0 -fPIC"


def _controller(**config: object) -> NonlinearMPC:
    config.setdefault("tuning", MPCTuning(step_budget_s=10.0))
    return NonlinearMPC(NMPCConfig(solver=NMPCSolver.RTI, **config))


def _build(controller: NonlinearMPC, directory: Path) -> GeneratedRTI:
    """Export ``controller``, build the shared library, load it (skip without a compiler)."""
    cc = find_c_compiler()
    if cc is None or shutil.which("make") is None:
        pytest.skip("no C compiler or make on this machine: the generated C cannot be built")
    project = export_rti(controller, directory)
    proc = subprocess.run(
        ["make", "-j2", f"CC={cc}", f"CFLAGS={TEST_CFLAGS}", "shared"],
        cwd=directory,
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    return GeneratedRTI(
        project.shared_library, n_wheels=controller.n_wheels, horizon=controller.horizon
    )


def _assert_same(pairs: list[tuple[object, object]], u_max: float) -> None:
    for k, (py, c) in enumerate(pairs):
        assert np.max(np.abs(py.voltages - c.voltages)) <= VOLTAGE_TOLERANCE, (k, py, c)
        assert (py.status, py.fallback) == (c.status, c.fallback), k
        assert py.fallback_count == c.fallback_count, k
        assert np.all(np.abs(c.voltages) <= u_max), k


def _raw_step() -> SampledReference:
    # From rest to (1, 0.2, 0) m/s at once: the friction bound is active for ~0.2 s and the
    # first QPs stop at their iteration cap (accepted after the model check).
    return SampledReference.step((1.0, 0.2, 0.0), DT, 1.5)


def test_generated_rti_matches_python_on_raw_step(tmp_path: Path) -> None:
    """Paper robot, default settings: 40 steps from rest (the cold-start sweeps, capped and
    inaccurate QPs, friction bound active)."""
    controller = _controller()
    generated = _build(controller, tmp_path / "rti")
    pairs = rti_lockstep(controller, generated, _raw_step(), 40)[0]
    _assert_same(pairs, controller.model.supply_voltage_v)
    statuses = {py.status for py, _ in pairs}
    # The run covers what it claims: the QPs that needed the model check happened.
    assert SolverStatus.SOLVED_INACCURATE in statuses
    assert pairs[0][1].sweeps > 1  # initial sweeps after the reset
    assert all(c.sweeps == 1 for _, c in pairs[1:])
    # No dynamic allocation anywhere in the library: it does not even link the allocator.
    if shutil.which("nm") is not None:
        symbols = subprocess.run(
            ["nm", "-D", "--undefined-only", str(generated.library)],
            capture_output=True,
            text=True,
            check=True,
        ).stdout
        assert re.search(r"\b(malloc|calloc|realloc|free)\b", symbols) is None, symbols
    # Bad inputs: a named error, and the controller steps on afterwards.
    with pytest.raises(ValueError, match="not finite"):
        generated.step(np.r_[np.nan, np.zeros(5)])
    with pytest.raises(ValueError, match="<= 0"):
        generated.set_traction(np.array([0.5, 0.0, 0.5]))
    result = generated.step(np.zeros(6))
    assert result.status in (SolverStatus.SOLVED, SolverStatus.SOLVED_INACCURATE)
    assert np.all(np.abs(result.voltages) <= controller.model.supply_voltage_v)


@pytest.mark.slow
def test_generated_rti_matches_python_with_load_and_traction(tmp_path: Path) -> None:
    """The aggressive scenario, step 0 prepared, with a load torque and a slippery wheel set
    mid-run, a reset (OSQP's ρ back, the sweeps again) and the traction restored, 400 steps."""
    controller = _controller()
    generated = _build(controller, tmp_path / "rti")
    reference = generate_reference(load_scenario("aggressive"), DT, policy=EnvelopePolicy.PASS)
    events = {
        80: ("set_load_torque", np.array([0.05, -0.02, 0.03])),
        150: ("set_traction", np.array([0.3, 0.5, 0.5])),
        220: ("reset", None),
        240: ("set_traction", np.array([0.4, 0.4, 0.6])),
        300: ("set_traction", None),
    }
    pairs = rti_lockstep(controller, generated, reference, 400, events, prepare=True)[0]
    _assert_same(pairs, controller.model.supply_voltage_v)
    assert pairs[0][1].iterations == 0  # step 0 took the prepared solution
    assert pairs[220][1].sweeps > 1  # the reset's cold start


@pytest.mark.slow
def test_generated_rti_fallback_chain_matches_python(tmp_path: Path) -> None:
    """QPs capped at 40 iterations and not accepted on the aggressive scenario: the capped
    ones go to the fallback chain (from rest the braking law, later the next input of the
    stored plan after its model check), in both."""
    controller = _controller(rti=RTISettings(qp_max_iter=40, accept_capped_qp=False))
    generated = _build(controller, tmp_path / "rti")
    with pytest.raises(ValueError, match="no reference"):
        generated.step(np.zeros(6))
    reference = generate_reference(load_scenario("aggressive"), DT, policy=EnvelopePolicy.PASS)
    pairs = rti_lockstep(controller, generated, reference, 150)[0]
    _assert_same(pairs, controller.model.supply_voltage_v)
    kinds = {py.fallback for py, _ in pairs}
    assert {FallbackKind.SHIFTED_PLAN, FallbackKind.SAFE_BRAKE} <= kinds


@pytest.mark.slow
def test_generated_rti_matches_python_on_mecanum4(tmp_path: Path) -> None:
    """Four Mecanum wheels, CG above the floor (load-transfer friction rows), state (ν, i):
    the measured speeds enter through K⁺ in both."""
    controller = _controller(params=resolve_platform("mecanum4"))
    generated = _build(controller, tmp_path / "rti")
    reference = generate_reference(load_scenario("aggressive"), DT, policy=EnvelopePolicy.PASS)
    pairs = rti_lockstep(controller, generated, reference, 300, prepare=True)[0]
    _assert_same(pairs, controller.model.supply_voltage_v)


@pytest.fixture(scope="module")
def rti_controller() -> NonlinearMPC:
    return _controller()


def test_export_refuses_unsupported_configurations(rti_controller: NonlinearMPC) -> None:
    cases = {
        "strict": dataclasses.replace(rti_controller.config, strict=True),
        "IPOPT": dataclasses.replace(rti_controller.config, solver=NMPCSolver.IPOPT),
    }
    for word, config in cases.items():
        fake = copy.copy(rti_controller)
        fake.config = config
        with pytest.raises(ValueError, match=word):
            check_exportable(fake)
    posed = copy.copy(rti_controller)
    posed.ocp = copy.copy(rti_controller.ocp)
    posed.ocp.pose = True
    with pytest.raises(ValueError, match="POSE"):
        check_exportable(posed)
    with pytest.raises(ValueError, match="C identifier"):
        export_rti(rti_controller, "unused", name="mm-rti")
    with pytest.raises(ValueError, match="NonlinearMPC"):
        check_exportable(object())


def test_export_writes_a_self_contained_project(
    rti_controller: NonlinearMPC, tmp_path: Path
) -> None:
    project = export_controller(rti_controller, tmp_path / "p")
    assert project.controller == "nmpc-rti"
    names = {p.name for p in project.directory.iterdir()}
    assert {"mm_rti.h", "mm_rti.c", "mm_rti_casadi.c", "Makefile", "example.c"} <= names
    sources = [*project.directory.glob("*.c"), *(project.directory / "osqp").rglob("*.c")]
    library_sources = [s for s in sources if s.name != "example.c"]
    for path in library_sources:
        text = path.read_text()
        # No Python, no CasADi runtime (the heap: see the built library's symbols).
        assert "Python.h" not in text, path
        assert "casadi/" not in text, path
    config = (project.directory / "mm_rti_config.h").read_text()
    n_var, n_rows = rti_controller._rti.qp_size
    assert f"#define MM_RTI_N_W {n_var}\n" in config
    assert f"#define MM_RTI_N_ROWS {n_rows}\n" in config
    # The bound vectors are written exactly (%.17g round-trips a double).
    data = (project.directory / "mm_rti_data.c").read_text()
    block = data.split("mm_rti_lower[")[1].split("{", 1)[1].split("}", 1)[0]
    lower = np.array([float(v) for v in block.replace("\n", " ").split(",")])
    assert np.array_equal(lower, rti_controller._rti._l)
    with pytest.raises(ValueError, match="not empty"):
        export_rti(rti_controller, tmp_path / "p")
