"""The cold start of the LMPC from the equality-constrained QP (controllers/lmpc/eqp_start.py).

Independent references: OSQP run to 1e-9 on the same QP (the optimum), a KKT system factorised
afresh for the A in question (the refinement's target), and the QP's own rows (dynamics hold).
"""

from __future__ import annotations

import numpy as np
import pytest

from mecanum_mpc.controllers.base import SolverStatus
from mecanum_mpc.controllers.lmpc import ColdStart, LinearMPC, LMPCConfig, OSQPSettings
from mecanum_mpc.controllers.lmpc.eqp_start import EqualityStart, same_values
from mecanum_mpc.controllers.tuning import MPCTuning
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.signals import ReferencePreview

DT = 0.01
N = 25
TIGHT = OSQPSettings(eps_abs=1e-9, eps_rel=1e-9, max_iter=100_000, cold_start=ColdStart.PLAIN)


def make(solver: OSQPSettings | None = None) -> LinearMPC:
    tuning = MPCTuning(horizon=N, step_budget_s=60.0)  # no budget stop in these checks
    return LinearMPC(
        LMPCConfig(params=PlatformParams(), tuning=tuning, solver=solver or OSQPSettings())
    )


def preview(velocity) -> ReferencePreview:
    t = DT * np.arange(N + 1)
    v = np.tile(np.asarray(velocity, dtype=float), (N + 1, 1))
    return ReferencePreview(t, v, np.zeros_like(v))


def qp_data(ctrl: LinearMPC, x0: np.ndarray, velocity) -> tuple[np.ndarray, ...]:
    """This step's scaled OSQP data (A values, q, l, u) as the controller builds it."""
    v_ref, a_ref = ctrl._reference(preview(velocity))
    ctrl._linearize(x0)
    q = ctrl._data.cost_vector(v_ref, a_ref, np.zeros(3)).copy()
    lo, hi = (b.copy() for b in ctrl._data.bounds(x0, np.zeros(3)))
    return ctrl.layout.a_data(), q, lo, hi


def test_unconstrained_start_is_the_qp_optimum_and_osqp_stops_at_once():
    """Small step, no bound active: the KKT solve is the QP's optimum (OSQP at 1e-9 on the
    same QP is the independent method) and the cold solve stops at its first check."""
    velocity = (0.02, -0.01, 0.0)
    ctrl = make()
    a, q, lo, hi = qp_data(ctrl, np.zeros(6), velocity)
    start = ctrl._eqp.start(a, q, lo, hi)
    assert start is not None
    assert start.optimal
    u0 = ctrl._data.unpack(start.z)[1][0]
    exact = make(TIGHT).step(0.0, np.zeros(6), preview(velocity))
    np.testing.assert_allclose(u0, exact.voltages, atol=1e-6)
    ctrl.reset()
    result = ctrl.step(0.0, np.zeros(6), preview(velocity))
    assert result.status is SolverStatus.SOLVED
    assert result.iterations <= ctrl.config.solver.check_termination
    np.testing.assert_allclose(result.voltages, exact.voltages, atol=1e-6)


@pytest.mark.parametrize("velocity", [(0.1, 0.05, 0.2), (0.3, 0.1, 0.5), (1.0, 0.2, 0.0)])
def test_cold_step_with_active_bounds_matches_the_tight_qp(velocity):
    """Friction bound active (the start violates it): polishing or the tight phase must still
    give the QP's optimum; 1e-4 V is 20× tighter than the existing 5e-3 V requirement."""
    exact = make(TIGHT).step(0.0, np.zeros(6), preview(velocity))
    assert np.max(np.abs(exact.predicted_friction_effort)) > 0.99  # the bound is active
    ctrl = make()
    a, q, lo, hi = qp_data(ctrl, np.zeros(6), velocity)
    assert not ctrl._eqp.start(a, q, lo, hi).optimal
    ctrl.reset()
    result = ctrl.step(0.0, np.zeros(6), preview(velocity))
    assert result.status is SolverStatus.SOLVED
    np.testing.assert_allclose(result.voltages, exact.voltages, atol=1e-4)


def test_refined_start_away_from_rest_equals_a_fresh_factorisation():
    """Linearised while moving (gyroscopic term ≠ 0): the stored factors at rest refine to the
    solution of a KKT matrix factorised for this A, without a new factorisation; the plan
    obeys the QP's dynamics rows."""
    ctrl = make()
    x0 = np.r_[ctrl.model.speed_matrix @ np.array([0.3, 0.1, 0.8]), np.zeros(3)]
    a, q, lo, hi = qp_data(ctrl, x0, (0.3, 0.1, 0.5))
    rest = ctrl._eqp._a_key
    assert not same_values(a, rest)  # a different model, not rounding
    count = ctrl._eqp.factorization_count
    refined = ctrl._eqp.start(a, q, lo, hi)
    assert ctrl._eqp.factorization_count == count
    fresh = EqualityStart(ctrl.layout, ctrl.layout.scale_p(ctrl._cost_matrix()))
    assert fresh.factorize(a)
    direct = fresh.start(a, q, lo, hi)
    np.testing.assert_allclose(refined.z, direct.z, rtol=0, atol=1e-8 * np.max(np.abs(direct.z)))
    np.testing.assert_allclose(refined.y, direct.y, rtol=0, atol=1e-8 * np.max(np.abs(direct.y)))
    lay = ctrl.layout
    rows = np.r_[lay.rows_init.ravel(), lay.rows_dyn.ravel()]
    az = ctrl._eqp._a_work @ refined.z
    np.testing.assert_allclose(az[rows], lo[rows], atol=1e-9)


def test_plain_cold_start_gives_the_same_first_input():
    """The option kept for comparison: both starts reach the same optimum (5e-3 V, the
    accuracy the existing cold-start tests require of the old route)."""
    velocity = (0.1, 0.05, 0.2)
    eqp = make().step(0.0, np.zeros(6), preview(velocity))
    plain = make(OSQPSettings(cold_start=ColdStart.PLAIN)).step(0.0, np.zeros(6), preview(velocity))
    np.testing.assert_allclose(eqp.voltages, plain.voltages, atol=5e-3)


def test_cold_start_setting_is_checked():
    with pytest.raises(ValueError, match="cold_start must be a ColdStart"):
        OSQPSettings(cold_start="equality_qp")
