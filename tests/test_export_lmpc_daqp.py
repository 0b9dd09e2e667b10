"""The generated C LMPC on DAQP (``mecanum-mpc export --controller lmpc --qp-solver daqp``).

Truth here is twofold:

- a second implementation of the controller: the Python LMPC with ``QPSolver.DAQP``
  (:mod:`~mecanum_mpc.controllers.lmpc.condensed`, numpy, the daqp wheel) fed the same
  measurements and previews (the plant driven by the Python voltages): the same voltages to
  1e-6 V, statuses, fallbacks and iteration counts. DAQP is an exact active-set method and
  both sides run DAQP 0.11.0's C code on the same condensed QP (the C condensing's own
  rounding only), so they agree to rounding (measured ~1e-13 V);
- a second method for the condensing: the C step's sparse QP (q, l, u, A's values) condensed
  by dense linear algebra here (x̃ = −E_x⁻¹E_w·w̃ + E_x⁻¹e, then MᵀPM), which the C condensed QP
  (H, f, G, bounds) must equal to rounding; and the sparse QP's optimum, computed by OSQP at
  eps 1e-9 with polishing on that QP, which the C voltages must equal.

The feedback/preparation split (``<name>_prepare_next``) is checked the first way, against
the Python DAQP LMPC's ``prepare_next`` in the same loop (:func:`split_loop`).

Builds take ~10–20 s (the generated numerics at -O0), so the project is built once per module
and each test loads its own copy of the shared library (its controller state is static).
"""

from __future__ import annotations

import numpy as np
import osqp
import pytest
import scipy.sparse as sp
from export_builds import (
    VOLTAGE_TOL,
    allocation_counts,
    assert_same,
    build,
    library_copy,
    needs_compiler,
    paired_events,
    twin_loop,
)

from mecanum_mpc.controllers.base import FallbackKind, SolverStatus
from mecanum_mpc.controllers.lmpc import LinearMPC, LMPCConfig, QPSolver
from mecanum_mpc.controllers.tuning import MPCTuning
from mecanum_mpc.export import ExportedProject, export_controller
from mecanum_mpc.export.lmpc_ctypes import GeneratedDAQPLMPC
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.platform_file import resolve_platform

DT = 0.01
N = 25


def config(params=None, **kwargs) -> LMPCConfig:
    return LMPCConfig(
        params=PlatformParams() if params is None else params,
        tuning=MPCTuning(horizon=N, sample_time_s=DT, step_budget_s=60.0),
        qp_solver=QPSolver.DAQP,
        **kwargs,
    )


@pytest.fixture(scope="module")
def paper_project(tmp_path_factory) -> ExportedProject:
    needs_compiler()
    return build(config(), tmp_path_factory.mktemp("lmpc_daqp") / "project")


@pytest.fixture(scope="module")
def mecanum4_project(tmp_path_factory) -> ExportedProject:
    """The mecanum4 project, built once for the slow four-wheel tests."""
    needs_compiler()
    return build(config(resolve_platform("mecanum4")), tmp_path_factory.mktemp("m4") / "project")


def instance(project: ExportedProject, tmp_path, ctrl: LinearMPC) -> GeneratedDAQPLMPC:
    return GeneratedDAQPLMPC(library_copy(project, tmp_path), project.name, ctrl)


def _dense_condensing(ctrl: LinearMPC, a, q, lo, hi):
    """The sparse QP condensed by dense linear algebra (independent of both condensings)."""
    lay = ctrl.layout
    A = sp.csc_matrix((a, lay.a_indices, lay.a_indptr), shape=(lay.m, lay.n)).toarray()
    P = lay.scale_p(ctrl._cost_matrix())
    P = (P + P.T - sp.diags(P.diagonal())).toarray()
    eq = np.r_[lay.rows_init.ravel(), lay.rows_dyn.ravel()]
    xs = lay.x_cols.ravel()
    ws = np.setdiff1d(np.arange(lay.n), xs)
    M = np.zeros((lay.n, ws.size))
    M[xs] = -np.linalg.solve(A[eq][:, xs], A[eq][:, ws])
    M[ws] = np.eye(ws.size)
    m0 = np.zeros(lay.n)
    m0[xs] = np.linalg.solve(A[eq][:, xs], lo[eq])
    general = np.setdiff1d(np.arange(lay.m), eq)
    general = general[(A[general][:, xs] != 0).any(1) | ((A[general][:, ws] != 0).sum(1) > 1)]
    g0 = A[general] @ m0
    return {
        "H": M.T @ P @ M,
        "f": M.T @ (P @ m0 + q),
        "G": A[general] @ M,
        "bu": np.minimum(hi[general] - g0, 1e30),
        "bl": np.maximum(lo[general] - g0, -1e30),
        "sparse": (sp.csc_matrix(np.triu(P)), A, lo, hi),
    }


def test_closed_loop_voltages_equal_python_daqp(paper_project, tmp_path):
    """figure_eight with a load torque, a traction change and a reset while moving on the way:
    the C controller equals the Python DAQP LMPC step by step."""
    py = LinearMPC(config())
    c = instance(paper_project, tmp_path, py)
    ev = paired_events(3)
    pairs = twin_loop(
        py, c, "figure_eight", 150, {40: ev["load"], 70: ev["traction"], 110: ev["reset"]}
    )
    assert_same(pairs, py.model.supply_voltage_v)
    assert sum(g.linearized for _, g in pairs) >= 5  # the re-linearisation path ran


def test_condensed_qp_and_optimum_by_a_second_method(paper_project, tmp_path):
    """At C steps of the aggressive reference (bounds active): C's condensed QP equals the
    dense condensing of C's own sparse QP, and C's first input equals the sparse QP's
    optimum computed by OSQP at eps 1e-9 (polished)."""
    py = LinearMPC(config())
    c = instance(paper_project, tmp_path, py)
    u_scale = py.layout.col_scale[py.layout.u_cols[0]]
    checked = []

    def inspect(k, c, g):
        if k % 9 != 4:
            return
        sq, cd = c.sparse(), c.condensed()
        ref = _dense_condensing(py, sq["a"], sq["q"], sq["l"], sq["u"])
        for key in ("H", "f", "G"):
            scale = max(1.0, np.abs(ref[key]).max())
            np.testing.assert_allclose(cd[key], ref[key], rtol=0, atol=1e-10 * scale)
        nw = ref["H"].shape[0]
        np.testing.assert_allclose(cd["bu"][nw:], ref["bu"], rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(cd["bl"][nw:], ref["bl"], rtol=1e-12, atol=1e-9)
        P, A, lo, hi = ref["sparse"]
        solver = osqp.OSQP()
        solver.setup(
            P, sq["q"], sp.csc_matrix(A), lo, hi, eps_abs=1e-9, eps_rel=1e-9, polishing=True,
            max_iter=200000, verbose=False,
        )  # fmt: skip
        z = solver.solve().x
        u0 = z[py.layout.u_cols[0]] * u_scale
        if g.status is SolverStatus.SOLVED:
            np.testing.assert_allclose(g.planned, u0, rtol=0, atol=1e-5)
            eq = py.layout.rows_init.size + py.layout.rows_dyn.size
            az = A @ z
            active = np.minimum(np.abs(az - lo), np.abs(az - hi))[eq:] < 1e-7
            checked.append(int(active.sum()))

    twin_loop(py, c, "aggressive", 60, inspect=inspect)
    assert len(checked) >= 5
    assert max(checked) > 0  # some inequality row is active at the optimum


def test_forced_failures_take_the_same_fallbacks(paper_project, tmp_path):
    """An iteration cap of 2 on the aggressive reference: capped solves whose first input
    passes the model check (applied), and ones that fail it (the shifted plan, the brake);
    C equals Python through all of them."""
    py = LinearMPC(config())
    c = instance(paper_project, tmp_path, py)

    def starve(p, g):
        p.update_solver_budget(max_iter=2)
        g.update_solver_budget(max_iter=2)

    pairs = twin_loop(py, c, "aggressive", 60, {1: starve})
    assert_same(pairs, py.model.supply_voltage_v)
    kinds = {r.fallback for r, _ in pairs}
    expected = {FallbackKind.CAPPED_SOLVE, FallbackKind.SHIFTED_PLAN, FallbackKind.SAFE_BRAKE}
    assert expected <= kinds
    assert all(r.status is SolverStatus.MAX_ITER for r, _ in pairs[1:])


@pytest.mark.slow
def test_mecanum4_closed_loop_equals_python_daqp(mecanum4_project, tmp_path):
    """Four wheels (K⁺ measurement, load-transfer rows, traction in A) on DAQP: same steps."""
    py = LinearMPC(config(resolve_platform("mecanum4")))
    c = instance(mecanum4_project, tmp_path, py)
    ev = paired_events(4)
    pairs = twin_loop(py, c, "aggressive", 160, {50: ev["load"], 90: ev["traction"]})
    assert_same(pairs, py.model.supply_voltage_v)


def split_loop(py: LinearMPC, c, scenario: str, steps: int, events=None):
    """:func:`twin_loop` with the split: after each step's voltages are applied, both prepare
    the next step (``LinearMPC.prepare_next``, ``<name>_prepare_next``) on the same preview."""
    preps = []

    def prepare(k, r, nxt):
        a = py.prepare_next(r, nxt)
        b = c.prepare_next(nxt.body_velocity, nxt.body_acceleration)
        assert b.code in (0, 1), f"step {k}"
        assert (a is not None) is (b.code == 1), f"step {k}: prepared in one only"
        if a is not None:
            assert b.iterations == a.iterations, f"step {k}"
            np.testing.assert_allclose(b.voltages, a.voltages, rtol=0, atol=VOLTAGE_TOL)
        preps.append((a, b))

    return twin_loop(py, c, scenario, steps, events, prepare=prepare), preps


def test_split_equals_python_daqp_advance(paper_project, tmp_path):
    """The feedback/preparation split in C against the Python DAQP LMPC's prepare_next on
    the aggressive reference, through a load-torque change, a traction change and a reset:
    the same feedback voltages, statuses, fallbacks and iterations, the same preparations;
    the re-linearisations happen in the preparations, none in a prepared feedback step."""
    py = LinearMPC(config())
    c = instance(paper_project, tmp_path, py)
    ev = paired_events(3)
    events = {40: ev["load"], 70: ev["traction"], 100: ev["reset"]}
    pairs, preps = split_loop(py, c, "aggressive", 130, events)
    assert_same(pairs, py.model.supply_voltage_v)
    prepared = [b.code == 1 for _, b in preps]
    assert sum(prepared) >= 120  # every accepted step is prepared
    assert sum(b.linearized for _, b in preps if b.code == 1) >= 5
    # a feedback step on a prepared plan (the reset at 100 forgets it) keeps the rows
    after_prep = [g for k, (_, g) in enumerate(pairs[1:]) if prepared[k] and k + 1 != 100]
    assert len(after_prep) >= 120
    assert not any(g.linearized for g in after_prep)
    # Without the split the same loop's voltages differ (the rows of x̂_1, another start):
    # the comparison above is of the split, not of the plain step.
    (tmp_path / "plain").mkdir()
    plain = twin_loop(py, instance(paper_project, tmp_path / "plain", py), "aggressive", 40)
    moved = [
        np.max(np.abs(g.voltages - p.voltages))
        for (_, g), (p, _) in zip(pairs, plain, strict=False)
    ]
    assert max(moved) > 1e-6


def test_split_through_capped_solves(paper_project, tmp_path):
    """An iteration cap of 2: the feedback steps fall back (the capped solve, the shifted plan,
    the brake) and the preparations are dropped or skipped (nothing SOLVED to keep); C
    follows Python through all of them, prepared plans' fallbacks included."""
    py = LinearMPC(config())
    c = instance(paper_project, tmp_path, py)

    def starve(p, g):
        p.update_solver_budget(max_iter=2)
        g.update_solver_budget(max_iter=2)

    def relax(p, g):
        p.update_solver_budget(max_iter=1000)
        g.update_solver_budget(max_iter=1000)

    pairs, preps = split_loop(py, c, "aggressive", 80, {20: starve, 50: relax})
    assert_same(pairs, py.model.supply_voltage_v)
    kinds = {r.fallback for r, _ in pairs[20:50]}
    assert {FallbackKind.CAPPED_SOLVE, FallbackKind.SHIFTED_PLAN} <= kinds
    fell_back = [r.fallback is not FallbackKind.NONE for r, _ in pairs]
    # no accepted plan, nothing to predict from: skipped
    assert not any(b.code == 1 for (_, b), f in zip(preps, fell_back, strict=True) if f)
    # an advance capped at 2 iterations is not SOLVED: dropped, the step after it plain
    dropped = [k for k in range(20, 49) if not fell_back[k] and preps[k][1].code == 0]
    assert dropped
    assert sum(b.code == 1 for _, b in preps[50:]) >= 25


def test_prepare_next_refuses_and_skips(paper_project, tmp_path):
    """Before any reference: the error code; right after a reset (no plan to predict from)
    and a second time after a prepared step (no step since): nothing prepared."""
    import ctypes

    py = LinearMPC(config())
    c = instance(paper_project, tmp_path, py)
    res = c._result
    assert c._fn["prepare_next"](ctypes.byref(res)) == -2
    v = np.tile([0.5, 0.0, 0.5], (N + 1, 1))
    a = np.zeros((N + 1, 3))
    assert c.prepare_next(v, a).code == 0  # no plan yet
    assert c.step(np.zeros(6), v, a).fallback is FallbackKind.NONE
    assert c.prepare_next(v, a).code == 1
    assert c.prepare_next(v, a).code == 0  # the plan it would predict from is spent
    c.reset()
    assert c.prepare_next(v, a).code == 0


@pytest.mark.slow
def test_mecanum4_split_equals_python_daqp(mecanum4_project, tmp_path):
    """Four wheels (x̂_1's ν read back through K⁺·K, traction in A) with the split."""
    py = LinearMPC(config(resolve_platform("mecanum4")))
    c = instance(mecanum4_project, tmp_path, py)
    ev = paired_events(4)
    pairs, _ = split_loop(py, c, "aggressive", 160, {50: ev["load"], 90: ev["traction"]})
    assert_same(pairs, py.model.supply_voltage_v)


ALLOC_PROBE = r"""
#include <stdio.h>
#include <stdlib.h>
#include <math.h>
#include "mm_lmpc.h"
static long n_alloc;
void *__real_malloc(size_t n);
void *__real_calloc(size_t n, size_t m);
void *__real_realloc(void *p, size_t n);
void *__wrap_malloc(size_t n) { ++n_alloc; return __real_malloc(n); }
void *__wrap_calloc(size_t n, size_t m) { ++n_alloc; return __real_calloc(n, m); }
void *__wrap_realloc(void *p, size_t n) { ++n_alloc; return __real_realloc(p, n); }
int main(void) {
    static double meas[2 * MM_LMPC_NU], v[3 * (MM_LMPC_N + 1)], a[3 * (MM_LMPC_N + 1)];
    mm_lmpc_result res, prep;
    long in_init, k, i, relin = 0;
    mm_lmpc_init();
    in_init = n_alloc;
    for (k = 0; k < 200; ++k) {
        for (i = 0; i <= MM_LMPC_N; ++i) {
            v[3 * i] = 0.8 * sin(0.05 * (k + i));
            v[3 * i + 2] = 1.5 * cos(0.03 * (k + i));
        }
        if (k == 120) mm_lmpc_reset();
        mm_lmpc_set_reference(v, a);
        mm_lmpc_step(meas, &res);
        relin += res.linearized;
        if (k >= 60) { /* the split from here on: the preparations allocate nothing either */
            mm_lmpc_prepare_next(&prep);
            relin += prep.linearized;
        }
        for (i = 0; i < MM_LMPC_NU; ++i) meas[i] = 0.9 * meas[i] + 2.0 * res.voltages[i];
    }
    printf("%ld %ld %ld\n", in_init, n_alloc - in_init, relin);
    return 0;
}
"""


def test_no_allocation_in_a_step(paper_project, tmp_path):
    """malloc, calloc and realloc wrapped at link time (GNU ld --wrap): DAQP allocates in
    init only; 200 steps with re-linearisations and a reset, 140 of them with the split
    (prepare_next), allocate nothing."""
    in_init, in_steps, relin = allocation_counts(
        paper_project.directory, "libmm_lmpc.a", ALLOC_PROBE, tmp_path
    )
    assert in_init > 0  # the wrapper sees DAQP's setup
    assert in_steps == 0
    assert relin >= 5


@pytest.mark.slow
def test_rate_limit_equals_python_daqp(tmp_path):
    """A voltage-rate limit: general rows of two inputs, and the first stage's on the voltage
    row (a simple bound that moves with u_prev); same steps through a reset."""
    needs_compiler()
    from mecanum_mpc.controllers.tuning import ConstraintSettings

    cons = ConstraintSettings(voltage_rate_limit_v_per_s=600.0)
    tuning = MPCTuning(horizon=N, sample_time_s=DT, step_budget_s=60.0, constraints=cons)
    cfg = LMPCConfig(params=PlatformParams(), tuning=tuning, qp_solver=QPSolver.DAQP)
    project = build(cfg, tmp_path / "rate")
    py = LinearMPC(cfg)
    c = instance(project, tmp_path, py)
    pairs = twin_loop(py, c, "aggressive", 120, {60: paired_events(3)["reset"]})
    assert_same(pairs, py.model.supply_voltage_v)
    assert c.sizes["ng"] == 300 + 3 * (N - 1)  # the rate rows are general rows


def test_daqp_export_refuses_what_it_does_not_generate(tmp_path):
    from mecanum_mpc.controllers.daqp_workspace import DAQPSettings

    cfg = config(daqp=DAQPSettings(time_limit_s=1e-3))
    with pytest.raises(ValueError, match="time_limit_s"):
        export_controller(LinearMPC(cfg), tmp_path / "p")
    with pytest.raises(ValueError, match="qp_solver must be one of"):
        export_controller(LinearMPC(config()), tmp_path / "q", qp_solver="qpoases")


def test_osqp_controller_exports_daqp_on_request(tmp_path):
    """--qp-solver daqp on the default (OSQP) LMPC writes the DAQP project (the vendored
    solver and its licence), without building it."""
    ctrl = LinearMPC(config().__class__(params=PlatformParams()))
    project = export_controller(ctrl, tmp_path / "p", qp_solver="daqp")
    assert (project.directory / "daqp" / "LICENSE").read_text().startswith("MIT")
    assert "daqp/src/daqp.c" in (project.directory / "Makefile").read_text()
    assert "osqp" not in (project.directory / "Makefile").read_text()
