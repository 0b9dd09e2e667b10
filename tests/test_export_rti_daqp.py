"""The generated C RTI on DAQP (``export --controller nmpc-rti --qp-solver daqp``) against the
Python RTI on DAQP it was exported from, with and without the feedback/preparation split.

Each lockstep test runs the Python simulator in closed loop on the Python controller's
voltages while the C controller gets the same measurements and previews; with the split both
prepare the next step after each voltage (Python ``prepare_next``, C ``mm_rti_prepare_next``).
Expected: the same voltages to 1e-6 V, the same statuses, fallback kinds, fallback counts and
DAQP iteration counts, step by step, and the prepared solves alike. The two share no code at
run time (the C condensing is hand-written, the Python one numpy; the QP data CasADi's
generated C; DAQP the vendored C against the wheel), and DAQP ends at the QP's optimum, so
the voltages agree to rounding (~1e-12 V in these runs).

Every test that builds a project (≈ 20 s) is marked slow: ``python -m pytest -m slow
tests/test_export_rti_daqp.py`` runs them. The build uses ``-O0`` (tests/export_builds.py:
the same IEEE arithmetic, a third of the compile time); a 10 s step budget, as in
tests/test_export_rti.py.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from export_builds import (
    TEST_CFLAGS,
    allocation_counts,
    library_copy,
    needs_compiler,
    rti_lockstep,
)

from mecanum_mpc.controllers.base import FallbackKind, SolverStatus
from mecanum_mpc.controllers.daqp_workspace import DAQPSettings
from mecanum_mpc.controllers.nmpc import NMPCConfig, NMPCSolver, NonlinearMPC, RTISettings
from mecanum_mpc.controllers.qp_solver import QPSolver
from mecanum_mpc.controllers.tuning import MPCTuning
from mecanum_mpc.export import ExportedProject, export_controller
from mecanum_mpc.export.rti import export_rti
from mecanum_mpc.export.rti_ctypes import GeneratedRTI
from mecanum_mpc.export.rti_daqp import check_exportable_daqp
from mecanum_mpc.platform_file import resolve_platform
from mecanum_mpc.reference import EnvelopePolicy, SampledReference, generate_reference
from mecanum_mpc.scenario import load_scenario

DT = 0.01
VOLTAGE_TOLERANCE = 1e-6  # [V]


def daqp_rti(params=None, horizon: int = 25, **daqp_changes) -> NonlinearMPC:
    rti = RTISettings(qp_solver=QPSolver.DAQP, daqp=DAQPSettings(**daqp_changes))
    tuning = MPCTuning(horizon=horizon, step_budget_s=10.0)
    config = NMPCConfig(solver=NMPCSolver.RTI, tuning=tuning, rti=rti, **params or {})
    return NonlinearMPC(config)


def build(controller: NonlinearMPC, folder: Path) -> ExportedProject:
    project = export_controller(controller, folder)
    return project.build(shared=True, cflags=TEST_CFLAGS, jobs=2)


@pytest.fixture(scope="module")
def paper_project(tmp_path_factory) -> ExportedProject:
    needs_compiler()
    return build(daqp_rti(), tmp_path_factory.mktemp("rti_daqp") / "project")


def generated(project: ExportedProject, tmp_path: Path, ctrl: NonlinearMPC) -> GeneratedRTI:
    return GeneratedRTI(
        library_copy(project, tmp_path), n_wheels=ctrl.n_wheels, horizon=ctrl.horizon
    )


def assert_same(steps, prepared, u_max: float) -> None:
    for k, (py, c) in enumerate(steps):
        assert np.max(np.abs(py.voltages - c.voltages)) <= VOLTAGE_TOLERANCE, (k, py, c)
        assert (py.status, py.fallback, py.iterations) == (c.status, c.fallback, c.iterations), k
        assert py.fallback_count == c.fallback_count, k
        assert np.all(np.abs(c.voltages) <= u_max), k
    for k, (py, c) in enumerate(prepared):
        assert (py is None) == (c is None), k
        if py is not None:
            assert np.max(np.abs(py.voltages - c.voltages)) <= VOLTAGE_TOLERANCE, k
            assert (py.status, py.iterations) == (c.status, c.iterations), k


def raw_step() -> SampledReference:
    # From rest to (1, 0.2, 0) m/s at once: the friction bound is active for ~0.2 s.
    return SampledReference.step((1.0, 0.2, 0.0), DT, 1.5)


@pytest.mark.slow
def test_split_equals_python_daqp_on_raw_step(paper_project, tmp_path) -> None:
    """60 steps from rest with the split (every step after the first prepared, its feedback
    only the x0 shift and a warm DAQP solve), then 30 plain ones after a reset."""
    ctrl = daqp_rti()
    gen = generated(paper_project, tmp_path, ctrl)
    assert gen.has_prepare_next
    steps, prepared = rti_lockstep(ctrl, gen, raw_step(), 60, split=True)
    assert_same(steps, prepared, ctrl.model.supply_voltage_v)
    assert sum(c is not None for _, c in prepared) >= 55
    assert any(np.any(np.abs(c.planned_voltages) > 6.0) for _, c in steps)  # not at rest
    plain, _ = rti_lockstep(ctrl, gen, raw_step(), 30, split=False)
    assert_same(plain, [], ctrl.model.supply_voltage_v)
    assert plain[0][1].sweeps > 1  # the reset's cold start
    assert gen.static_bytes() > 0


@pytest.mark.slow
def test_no_allocation_in_a_step_or_a_preparation(paper_project, tmp_path) -> None:
    """malloc, calloc and realloc wrapped at link time (GNU ld --wrap): DAQP allocates in
    init only; 120 steps and 100 preparations, with a reset, allocate nothing."""
    in_init, in_steps, prepared = allocation_counts(
        paper_project.directory, "libmm_rti.a", ALLOC_PROBE, tmp_path
    )
    assert in_init > 0  # the wrapper sees DAQP's setup
    assert in_steps == 0
    assert prepared >= 90


ALLOC_PROBE = r"""
#include <stdio.h>
#include <stdlib.h>
#include <math.h>
#include "mm_rti.h"
static long n_alloc;
void *__real_malloc(size_t n);
void *__real_calloc(size_t n, size_t m);
void *__real_realloc(void *p, size_t n);
void *__wrap_malloc(size_t n) { ++n_alloc; return __real_malloc(n); }
void *__wrap_calloc(size_t n, size_t m) { ++n_alloc; return __real_calloc(n, m); }
void *__wrap_realloc(void *p, size_t n) { ++n_alloc; return __real_realloc(p, n); }
int main(void) {
    static double meas[2 * MM_RTI_N_WHEELS], v[3 * (MM_RTI_HORIZON + 1)], a[3 * MM_RTI_HORIZON];
    mm_rti_result res, prep;
    long in_init, k, i, prepared = 0;
    mm_rti_init();
    in_init = n_alloc;
    for (k = 0; k < 120; ++k) {
        for (i = 0; i <= MM_RTI_HORIZON; ++i) {
            v[3 * i] = 0.8 * sin(0.05 * (k + i));
            v[3 * i + 2] = 1.5 * cos(0.03 * (k + i));
        }
        if (k == 60) mm_rti_reset();
        mm_rti_set_reference(v, a);
        mm_rti_step(meas, &res);
        if (k >= 20) prepared += mm_rti_prepare_next(&prep) == MM_RTI_PREPARED;
        for (i = 0; i < MM_RTI_N_WHEELS; ++i) meas[i] = 0.9 * meas[i] + 2.0 * res.voltages[i];
    }
    printf("%ld %ld %ld\n", in_init, n_alloc - in_init, prepared);
    return 0;
}
"""


def test_export_refuses_what_it_does_not_generate() -> None:
    # N = 5: the refusals do not depend on the horizon, and the controllers build faster.
    osqp_rti = NonlinearMPC(NMPCConfig(solver=NMPCSolver.RTI, tuning=MPCTuning(horizon=5)))
    with pytest.raises(ValueError, match="qp_solver is not DAQP"):
        check_exportable_daqp(osqp_rti)
    with pytest.raises(ValueError, match="this RTI solves its QPs with osqp"):
        export_controller(osqp_rti, "unused", qp_solver="daqp")
    with pytest.raises(ValueError, match="time_limit_s"):
        check_exportable_daqp(daqp_rti(horizon=5, time_limit_s=0.005))
    with pytest.raises(ValueError, match="export_rti generates the OSQP RTI"):
        export_rti(daqp_rti(horizon=5), "unused")


@pytest.mark.slow
def test_split_with_load_traction_and_reset_equals_python(paper_project, tmp_path) -> None:
    """The aggressive scenario (friction bound active), step 0 prepared, a load torque and a
    slippery wheel set mid-run (the next step is then the plain one: its parameters differ
    from the prepared ones), a reset (DAQP cold), the traction restored; 350 steps."""
    ctrl = daqp_rti()
    gen = generated(paper_project, tmp_path, ctrl)
    reference = generate_reference(load_scenario("aggressive"), DT, policy=EnvelopePolicy.PASS)
    events = {
        80: ("set_load_torque", np.array([0.05, -0.02, 0.03])),
        150: ("set_traction", np.array([0.3, 0.5, 0.5])),
        220: ("reset", None),
        240: ("set_traction", np.array([0.4, 0.4, 0.6])),
        300: ("set_traction", None),
    }
    steps, prepared = rti_lockstep(
        ctrl, gen, reference, 350, split=True, events=events, prepare=True
    )
    assert_same(steps, prepared, ctrl.model.supply_voltage_v)
    assert steps[0][1].iterations == 0  # step 0 took the prepared solution
    assert steps[220][1].sweeps > 1  # the reset's cold start


@pytest.mark.slow
def test_capped_qps_take_the_same_fallbacks(tmp_path) -> None:
    """DAQP capped at 100 iterations and capped QPs not accepted: the cold start from rest
    (≈ 126 DAQP iterations over its SQP sweeps) is capped and takes the braking law in both,
    then the warm steps (1–4 iterations) and the split go on alike."""
    needs_compiler()
    rti = RTISettings(
        qp_solver=QPSolver.DAQP, accept_capped_qp=False, daqp=DAQPSettings(iter_limit=100)
    )
    ctrl = NonlinearMPC(
        NMPCConfig(solver=NMPCSolver.RTI, tuning=MPCTuning(step_budget_s=10.0), rti=rti)
    )
    project = build(ctrl, tmp_path / "project")
    gen = generated(project, tmp_path, ctrl)
    reference = generate_reference(load_scenario("aggressive"), DT, policy=EnvelopePolicy.PASS)
    steps, prepared = rti_lockstep(ctrl, gen, reference, 150, split=True)
    assert_same(steps, prepared, ctrl.model.supply_voltage_v)
    kinds = {py.fallback for py, _ in steps}
    assert FallbackKind.NONE in kinds
    assert len(kinds) > 1
    assert SolverStatus.MAX_ITER in {py.status for py, _ in steps}


@pytest.mark.slow
def test_mecanum4_split_equals_python(tmp_path) -> None:
    """Four Mecanum wheels (200 condensed variables, 600 general rows; x̂_1's ν read back
    through K and K⁺), with the split."""
    needs_compiler()
    ctrl = daqp_rti({"params": resolve_platform("mecanum4")})
    project = build(ctrl, tmp_path / "project")
    gen = generated(project, tmp_path, ctrl)
    reference = generate_reference(load_scenario("aggressive"), DT, policy=EnvelopePolicy.PASS)
    steps, prepared = rti_lockstep(ctrl, gen, reference, 150, split=True)
    assert_same(steps, prepared, ctrl.model.supply_voltage_v)


@pytest.mark.slow
def test_cli_exports_the_daqp_rti(tmp_path) -> None:
    from mecanum_mpc.cli import main

    out = tmp_path / "cli"
    args = ["export", "--controller", "nmpc-rti", "--qp-solver", "daqp", "--out", str(out)]
    assert main(args) == 0
    assert (out / "mm_rti_cond.h").is_file()
    assert "mm_rti_prepare_next" in (out / "mm_rti.h").read_text()
