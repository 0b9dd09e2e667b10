"""The generated C LMPC (``mecanum-mpc export --controller lmpc``) against the Python LMPC.

Truth here is a second implementation: the C project computes the step from OSQP's
generated solver, CasADi-generated numerics and hand-written glue; the Python
:class:`LinearMPC` computes it from numpy, SciPy's SuperLU, osqp-python and its own control
flow. Fed the same measurements and previews (the plant driven by the Python voltages), the
two must agree to 1e-6 V with the same statuses, fallbacks and iteration counts: the solver is
the same code, started from the same workspace, so only rounding separates them (measured
~1e-11 V).

One exception (docs/export.md): a cold solve after ``reset`` whose equality-QP start is not the
QP's optimum (a bound active at the first step, as on the aggressive scenario) is polished by
Python's OSQP; the generated OSQP has no polishing, so the C solve goes on to the cold
tolerance instead, and from there the two agree to the solver's tolerance only. The default
tests use scenarios whose cold starts are optimal (figure_eight); the aggressive scenario is
compared at the solver tolerance with the default configuration, and exactly with
``ColdStart.PLAIN`` (slow). The controllers get a 60 s step budget: the generated OSQP has no
timer, and the test checks the numbers, not timing.

Each test loads its own copy of the shared library (a library's controller state is static
and one ``dlopen`` per file is one instance).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from export_builds import (
    assert_same,
    build,
    library_copy,
    needs_compiler,
    paired_events,
    twin_loop,
)

from mecanum_mpc.controllers.base import FallbackKind, SolverStatus
from mecanum_mpc.controllers.lmpc import (
    ColdStart,
    LinearizationMode,
    LinearMPC,
    LMPCConfig,
    OSQPSettings,
)
from mecanum_mpc.controllers.tuning import MPCTuning
from mecanum_mpc.export import CompilerNotFoundError, ExportedProject, export_controller
from mecanum_mpc.export.lmpc_ctypes import GeneratedLMPC
from mecanum_mpc.export.lmpc_numerics import lmpc_functions
from mecanum_mpc.export.project import find_c_compiler, prepare_directory
from mecanum_mpc.params import PlatformParams

DT = 0.01
N = 25


def config(params=None, cold_start: ColdStart = ColdStart.EQUALITY_QP) -> LMPCConfig:
    return LMPCConfig(
        params=PlatformParams() if params is None else params,
        tuning=MPCTuning(horizon=N, sample_time_s=DT, step_budget_s=60.0),
        solver=OSQPSettings(cold_start=cold_start),
    )


@pytest.fixture(scope="module")
def paper_project(tmp_path_factory) -> ExportedProject:
    needs_compiler()
    return build(config(), tmp_path_factory.mktemp("lmpc") / "project")


def instance(project: ExportedProject, tmp_path, n: int) -> GeneratedLMPC:
    return GeneratedLMPC(library_copy(project, tmp_path), project.name, N, n)


def test_generated_numerics_equal_the_python_qp_data():
    """The CasADi functions (A's values, q, l, u, the shifted warm start) equal the Python
    controller's buffers at a random state, load torque and traction."""
    ctrl = LinearMPC(config())
    f_matrix, f_vectors, f_shift, *_ = lmpc_functions(ctrl, "t")
    rng = np.random.default_rng(3)
    x = np.r_[rng.uniform(-150, 150, 3), rng.uniform(-2, 2, 3)]
    x_lin = np.r_[x[:3], np.zeros(3)]
    w, ratio = rng.uniform(-0.1, 0.1, 3), rng.uniform(0.5, 1.0, 3)
    ctrl._set_load(w)
    ctrl._data.set_traction(ratio)
    ctrl._data.linearize(np.tile(x_lin, (N + 1, 1)), exact=False, uniform=True)
    a = np.array(f_matrix(x_lin, ratio)).ravel()
    np.testing.assert_allclose(a, ctrl.layout.a_data(), rtol=1e-12, atol=1e-14)
    v, acc, u_prev = rng.normal(size=(N + 1, 3)), rng.normal(size=(N + 1, 3)), rng.normal(size=3)
    q = ctrl._data.cost_vector(v, acc, u_prev).copy()
    lo, hi = (b.copy() for b in ctrl._data.bounds(x, u_prev))
    got = [
        np.array(r).ravel() for r in f_vectors(x, v.ravel(), acc.ravel(), u_prev, w, ratio, x_lin)
    ]
    for mine, theirs in zip(got, (q, lo, hi), strict=True):
        np.testing.assert_allclose(mine, theirs, rtol=1e-12, atol=1e-12)
    z = rng.normal(size=ctrl.layout.n)
    np.testing.assert_allclose(
        np.array(f_shift(z, x, x_lin, w)).ravel(),
        ctrl._data.shifted_primal(z, x),
        rtol=1e-12,
        atol=1e-12,
    )


def test_closed_loop_voltages_equal_python(paper_project, tmp_path):
    """The default configuration on figure_eight, a load torque, a traction change and a
    reset while moving (a cold start away from rest: the refined equality start) on the way:
    the same voltages, statuses and iterations."""
    py = LinearMPC(config())
    c = instance(paper_project, tmp_path, 3)
    ev = paired_events(3)
    pairs = twin_loop(
        py, c, "figure_eight", 150, {40: ev["load"], 70: ev["traction"], 110: ev["reset"]}
    )
    assert_same(pairs, py.model.supply_voltage_v)
    assert sum(g.linearized for _, g in pairs) >= 5  # the re-linearisation path ran


def test_forced_failures_take_the_same_fallbacks(paper_project, tmp_path):
    """max_iter = 3 (below the termination check every 5): every warm solve is capped, so
    the checked capped solve and the brake occur; C equals Python."""
    py = LinearMPC(config())
    c = instance(paper_project, tmp_path, 3)

    def starve(p, g):
        p.update_solver_budget(max_iter=3)
        g.update_solver_budget(max_iter=3)

    pairs = twin_loop(py, c, "figure_eight", 60, {1: starve})
    assert_same(pairs, py.model.supply_voltage_v)
    kinds = {r.fallback for r, _ in pairs}
    assert {FallbackKind.CAPPED_SOLVE, FallbackKind.SAFE_BRAKE} <= kinds
    assert all(r.status is SolverStatus.MAX_ITER for r, _ in pairs[2:])


def test_polished_cold_start_agrees_to_the_solver_tolerance(paper_project, tmp_path):
    """Aggressive scenario, default configuration: Python polishes the first solve (a bound
    is active), C runs it on to cold_start_eps = 1e-6; the statuses and fallbacks are the
    same and the voltages within the solver's tolerance (eps_rel 1e-3 of ~10 V: 1e-2 V)."""
    py = LinearMPC(config())
    c = instance(paper_project, tmp_path, 3)
    pairs = twin_loop(py, c, "aggressive", 80)
    assert pairs[0][1].iterations != pairs[0][0].iterations  # a different path, as stated
    for r, g in pairs:
        assert g.status is r.status
        assert g.fallback is r.fallback
        np.testing.assert_allclose(g.voltages, r.voltages, rtol=0, atol=1e-2)


@pytest.mark.slow
def test_plain_cold_start_aggressive_equals_python(tmp_path):
    """ColdStart.PLAIN on the aggressive scenario (friction bound active, adaptive ρ), with
    the events on the way: the same steps throughout."""
    needs_compiler()
    cfg = config(cold_start=ColdStart.PLAIN)
    project = build(cfg, tmp_path / "plain")
    py = LinearMPC(cfg)
    c = instance(project, tmp_path, 3)
    ev = paired_events(3)
    pairs = twin_loop(
        py, c, "aggressive", 300, {100: ev["load"], 150: ev["traction"], 220: ev["reset"]}
    )
    assert_same(pairs, py.model.supply_voltage_v)
    assert any(r.iterations > 25 for r, _ in pairs)  # adaptive ρ (every 25) ran


@pytest.mark.slow
def test_mecanum4_closed_loop_equals_python(tmp_path):
    """Four wheels (K⁺ measurement, load-transfer rows, traction in A): same steps."""
    needs_compiler()
    from mecanum_mpc.platform_file import resolve_platform

    cfg = config(resolve_platform("mecanum4"), cold_start=ColdStart.PLAIN)
    project = build(cfg, tmp_path / "m4")
    py = LinearMPC(cfg)
    c = instance(project, tmp_path, 4)
    ev = paired_events(4)
    pairs = twin_loop(py, c, "aggressive", 250, {80: ev["load"], 120: ev["traction"]})
    assert_same(pairs, py.model.supply_voltage_v)


def test_bad_inputs_are_refused_without_changing_anything(paper_project, tmp_path):
    c = instance(paper_project, tmp_path, 3)
    assert c.set_traction(np.array([0.4, -1.0, 0.4])) == -1
    assert c.set_load_torque(np.array([0.0, np.nan, 0.0])) == -1
    zero = np.zeros((N + 1, 3))
    bad = c.step(np.array([0.0, np.inf, 0, 0, 0, 0]), zero, zero)
    assert bad.code == -1
    assert np.all(bad.voltages == 0.0)
    good = c.step(np.zeros(6), zero, zero)
    assert good.code == 0
    assert good.status is SolverStatus.SOLVED
    np.testing.assert_allclose(good.voltages, 0.0, atol=1e-3)  # at rest, no reference: ~0 V


def test_unsupported_configurations_are_refused(tmp_path):
    ltv = LinearMPC(replace(config(), linearization=LinearizationMode.LTV, strict=True))
    with pytest.raises(ValueError, match=r"LTV.*strict"):
        export_controller(ltv, tmp_path / "x")
    assert not (tmp_path / "x").exists()  # refused before anything was written


def test_output_folder_rules(tmp_path):
    full = tmp_path / "full"
    full.mkdir()
    (full / "keep.txt").write_text("mine")
    with pytest.raises(ValueError, match=r"not empty.*--force"):
        prepare_directory(full, force=False)
    prepare_directory(full, force=True)
    assert (full / "keep.txt").read_text() == "mine"  # force replaces, never deletes
    (tmp_path / "file").write_text("")
    with pytest.raises(ValueError, match="is a file"):
        prepare_directory(tmp_path / "file", force=True)


def test_no_compiler_is_an_error_only_for_building(tmp_path, monkeypatch):
    monkeypatch.setenv("PATH", str(tmp_path))
    monkeypatch.delenv("CC", raising=False)
    assert find_c_compiler() is None
    record = ExportedProject(
        directory=tmp_path,
        name="p",
        controller="lmpc",
        header=tmp_path / "p.h",
        library=tmp_path / "libp.a",
        example=tmp_path / "example",
    )
    with pytest.raises(CompilerNotFoundError, match="no C compiler"):
        record.build()


def test_cli_refuses_a_non_empty_folder(tmp_path, capsys):
    from mecanum_mpc.cli import main

    (tmp_path / "old.c").write_text("")
    assert main(["export", "--controller", "lmpc", "--out", str(tmp_path)]) == 2
    assert "not empty" in capsys.readouterr().err
    with pytest.raises(SystemExit) as stop:
        main(["export", "--controller", "pi", "--out", str(tmp_path / "n")])
    assert stop.value.code == 2
