"""Step 0 prepared before the clock starts (issue 11): ``prepare`` on the LMPC and the NMPC.

What must hold, whatever the preparation does inside:
- step 0 with the prepared problem gives the voltages an unprepared controller gives (the
  cold solve is the independent path), and the whole closed loop stays the same;
- step 0 with a different measurement is a warm solve that reaches the same optimum as a
  cold solve of that step (an IPOPT solve for the RTI, a tight cold QP for the LMPC), in the
  iterations of a warm step, not a cold one;
- preparing applies nothing: the last voltage, the load torque and the traction set before
  are kept; a failure at step 0 falls back to the prepared plan's input for step 0.
"""

from __future__ import annotations

import numpy as np
import osqp
import pytest

from mecanum_mpc.closed_loop import run_closed_loop
from mecanum_mpc.controllers.base import FallbackKind, SolverStatus
from mecanum_mpc.controllers.lmpc import LinearMPC, LMPCConfig
from mecanum_mpc.controllers.nmpc import IpoptSettings, NMPCConfig, NMPCSolver, NonlinearMPC
from mecanum_mpc.controllers.osqp_workspace import SolveOutcome
from mecanum_mpc.controllers.tuning import OFFLINE_STEP_BUDGET_S, MPCTuning
from mecanum_mpc.reference import EnvelopePolicy, generate_reference
from mecanum_mpc.scenario import load_scenario
from mecanum_mpc.signals import Measurement, ReferencePreview
from mecanum_mpc.simulator import PlantConfig, Simulator

DT = 0.01
# The offline budget: no solve is stopped by a busy machine, so runs compare bit for bit.
TUNING = MPCTuning(horizon=15, sample_time_s=DT, step_budget_s=OFFLINE_STEP_BUDGET_S)


def _preview(v: tuple[float, float, float], n: int = TUNING.horizon) -> ReferencePreview:
    """A step of the body velocity to ``v`` from rest (held over the preview)."""
    return ReferencePreview(
        time_s=np.arange(n + 1) * DT,
        body_velocity=np.tile(v, (n + 1, 1)),
        body_acceleration=np.zeros((n + 1, 3)),
    )


def _noisy(seed: int) -> Measurement:
    """Rest as a noisy sensor reads it (encoder 0.3 rad/s, current 0.02 A)."""
    rng = np.random.default_rng(seed)
    return Measurement(motor_speeds=rng.normal(0, 0.3, 3), currents=rng.normal(0, 0.02, 3))


def _lmpc() -> LinearMPC:
    return LinearMPC(LMPCConfig(tuning=TUNING))


# A saturating step (the friction bound active from the start) and one inside the limits.
AGGRESSIVE = (1.0, 0.2, 0.0)
GENTLE = (0.05, 0.0, 0.0)


@pytest.mark.parametrize("v", [AGGRESSIVE, GENTLE])
def test_lmpc_prepared_step0_is_the_unprepared_step0(v):
    """The prepared problem met at step 0: the same voltages as the cold solve, to the bit,
    and no solver iterations at step 0 (the solve was done before)."""
    preview, x = _preview(v), _noisy(1)
    plain = _lmpc().step(0.0, x, preview)
    ctl = _lmpc()
    prepared = ctl.prepare(preview, x)
    first = ctl.step(0.0, x, preview)
    assert prepared.status is first.status is plain.status is SolverStatus.SOLVED
    np.testing.assert_array_equal(first.voltages, plain.voltages)
    assert first.iterations == 0
    assert prepared.iterations == plain.iterations


def test_lmpc_prepared_at_rest_then_moved_reaches_the_cold_optimum():
    """Prepared at rest, measured with sensor noise: step 0 solves warm and lands on the cold
    solve's optimum within the warm tolerance (5e-3 V, as the cold-vs-tight test of
    test_lmpc), in a warm step's iterations (the cold solve with the friction bound active
    takes ~100)."""
    preview = _preview(AGGRESSIVE)
    for seed in range(3):
        x = _noisy(seed)
        cold = _lmpc().step(0.0, x, preview)
        ctl = _lmpc()
        ctl.prepare(preview)
        warm = ctl.step(0.0, x, preview)
        assert warm.status is SolverStatus.SOLVED
        np.testing.assert_allclose(warm.voltages, cold.voltages, atol=5e-3)
        assert warm.iterations <= 25 < cold.iterations


def test_lmpc_prepare_applies_nothing_and_keeps_the_settings():
    """Load torque and traction set after reset are the prepared problem's; the last voltage
    is still zero at step 0 (the rate term): the same step 0 as a controller not prepared."""
    preview, load, mu = _preview(AGGRESSIVE), np.array([0.2, -0.1, 0.05]), [0.5, 0.8, 0.8]
    results = []
    for prepare in (False, True):
        ctl = _lmpc()
        ctl.set_load_torque(load)
        ctl.set_traction(mu)
        if prepare:
            ctl.prepare(preview)
            assert ctl.fallback_count == 0
        results.append(ctl.step(0.0, np.zeros(6), preview))
    np.testing.assert_array_equal(results[1].voltages, results[0].voltages)
    assert results[1].iterations == 0


def test_lmpc_prepared_closed_loop_is_the_unprepared_one():
    """A whole closed loop (aggressive, 0.6 s) with and without the preparation the closed
    loop does: the same voltages to the bit (step 0 reused, everything after identical)."""
    reference = generate_reference(load_scenario("aggressive"), DT, policy=EnvelopePolicy.PASS)
    logs = []
    for prepare in (True, False):
        ctl = _lmpc()
        if not prepare:
            ctl.prepare = None  # the closed loop looks it up and skips a None
        logs.append(run_closed_loop(Simulator(PlantConfig()), ctl, reference, duration_s=0.6))
    np.testing.assert_array_equal(logs[0].applied_voltages, logs[1].applied_voltages)
    assert logs[0].iterations[0] == 0 < logs[1].iterations[0]


def test_lmpc_step0_failure_falls_back_to_the_prepared_plan():
    """A failed solve at step 0 (measurement moved, so it solves) takes the prepared plan's
    input for step 0 after the model check: the voltages prepare planned."""
    preview = _preview(GENTLE)
    ctl = _lmpc()
    planned = ctl.prepare(preview).planned_voltages
    failed = SolveOutcome(
        status=osqp.SolverStatus.OSQP_NON_CVX,  # mapped to a numerical error
        iterations=0,
        solve_time_s=0.0,
        x=np.zeros(ctl.layout.n),
        y=np.zeros(ctl.layout.m),
    )
    ctl._solver.solve = lambda: failed
    result = ctl.step(0.0, np.full(6, 1e-3), preview)
    assert result.fallback is FallbackKind.SHIFTED_PLAN
    np.testing.assert_array_equal(result.voltages, planned)


def test_prepare_refuses_bad_input():
    ctl = _lmpc()
    with pytest.raises(ValueError, match="preview"):
        ctl.prepare(_preview(GENTLE, n=3))
    with pytest.raises(ValueError, match="measurement"):
        ctl.prepare(_preview(GENTLE), np.zeros(4))
    nmpc = NonlinearMPC(NMPCConfig(solver=NMPCSolver.RTI, tuning=TUNING))
    with pytest.raises(ValueError, match="preview"):
        nmpc.prepare(_preview(GENTLE, n=3))


@pytest.fixture(scope="module")
def rti() -> NonlinearMPC:
    return NonlinearMPC(NMPCConfig(solver=NMPCSolver.RTI, tuning=TUNING))


def test_rti_prepared_step0_is_the_unprepared_step0(rti):
    """The RTI's initial sweeps at prepare: step 0 with the prepared problem applies what the
    unprepared step 0 (the sweeps inside the step) applies, with no sweep of its own. The
    controller is shared and has solved before: ``reset`` forgets OSQP's adapted ρ too."""
    preview, x = _preview(AGGRESSIVE), _noisy(2)
    rti.reset()
    plain = rti.step(0.0, x, preview)
    rti.reset()
    rti.prepare(preview, x)
    first = rti.step(0.0, x, preview)
    # Not to the bit: the shared controller's QP solver refactorised at each reset (ρ).
    np.testing.assert_allclose(first.voltages, plain.voltages, rtol=0, atol=1e-9)
    assert first.iterations == 0 < plain.iterations


def test_rti_prepared_at_rest_then_moved_is_one_sweep_near_the_optimum(rti):
    """Prepared at rest, measured with noise: step 0 is one sweep (a single QP: at most
    ``qp_max_iter`` iterations) and lands near the NLP's optimum, which IPOPT computes
    independently. Tolerance 0.1 V: the initial sweeps stop at a step of ~24 mV and the
    RTI's QPs are inexact (its own tests allow ~0.1 V on u_0)."""
    preview = _preview(GENTLE)
    x = _noisy(3)
    ipopt = NonlinearMPC(NMPCConfig(solver=NMPCSolver.IPOPT, tuning=TUNING))
    exact = ipopt.step(0.0, x, preview)
    assert exact.status is SolverStatus.SOLVED
    rti.reset()
    rti.prepare(preview)
    first = rti.step(0.0, x, preview)
    assert 0 < first.iterations <= rti.config.rti.qp_max_iter
    np.testing.assert_allclose(first.voltages, exact.voltages, atol=0.1)


def test_ipopt_prepared_step0_is_the_unprepared_step0():
    preview, x = _preview(GENTLE), np.zeros(6)
    config = NMPCConfig(solver=NMPCSolver.IPOPT, tuning=TUNING)
    plain = NonlinearMPC(config).step(0.0, x, preview)
    ctl = NonlinearMPC(config)
    ctl.prepare(preview)
    first = ctl.step(0.0, x, preview)
    np.testing.assert_array_equal(first.voltages, plain.voltages)
    assert first.iterations == 0


def test_rti_reset_forgets_what_it_solved_before(rti):
    """``reset`` forgets everything: after another run, the same step as a fresh controller
    (OSQP's adapted ρ used to survive it: ~1e-5 V apart)."""
    preview, x = _preview(AGGRESSIVE), _noisy(4)
    fresh = NonlinearMPC(NMPCConfig(solver=NMPCSolver.RTI, tuning=TUNING)).step(0.0, x, preview)
    rti.reset()
    for k in range(5):
        rti.step(k * DT, _noisy(10 + k), _preview(GENTLE))
    rti.reset()
    again = rti.step(0.0, x, preview)
    np.testing.assert_allclose(again.voltages, fresh.voltages, rtol=0, atol=1e-9)


def test_ipopt_prepare_is_not_held_to_the_wall_time_cap():
    """IPOPT's wall-time cap is fixed when it is built: prepare solves without it, so step 0
    starts from IPOPT's optimum, the one an uncapped IPOPT computes (tolerance 1e-3 V:
    IPOPT's tol 1e-6 on the scaled NLP), and is not a capped solve (a fallback)."""
    preview, x = _preview(AGGRESSIVE), np.zeros(6)
    uncapped = NonlinearMPC(NMPCConfig(solver=NMPCSolver.IPOPT, tuning=TUNING))
    exact = uncapped.step(0.0, x, preview)
    assert exact.status is SolverStatus.SOLVED
    capped = NonlinearMPC(
        NMPCConfig(
            solver=NMPCSolver.IPOPT, tuning=TUNING, ipopt=IpoptSettings(max_wall_time_s=1e-3)
        )
    )
    # The cold solve takes ~10 iterations and several ms: stopped at least once.
    assert capped.step(0.0, x, preview).status is SolverStatus.TIME_LIMIT
    capped.reset()
    prepared = capped.prepare(preview, x)
    assert prepared.status is SolverStatus.SOLVED
    first = capped.step(0.0, x, preview)
    assert first.status is SolverStatus.SOLVED
    assert first.fallback is FallbackKind.NONE
    np.testing.assert_allclose(first.voltages, exact.voltages, atol=1e-3)
