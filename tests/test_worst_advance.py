"""The LMPC's feedback/preparation split (issue 11's worst step): ``LinearMPC.prepare_next``.

What must hold, whatever the preparation does inside:
- it changes the warm start and where the rows are linearised, never the QP a step solves
  from its own data: with a model whose rows do not depend on the speeds (no gyroscopic term)
  a prepared and a plain step solve the same QP and reach the same optimum (both solved
  tightly), for any measurement;
- a measurement equal to the predicted state meets the prepared QP itself: the step takes the
  prepared solve (0 iterations), the optimum a plain controller reaches on the same data;
- nothing is applied: a prepare after a fallback, or one whose solve is not accurate, leaves
  the next step as it would have been without it (bit for bit);
- on the worst scenario (``aggressive``) the feedback step needs far fewer ADMM iterations
  than the plain step, with the constraints still held (slow).
"""

from __future__ import annotations

import dataclasses
import time
import warnings

import numpy as np
import pytest
from advance_cases import AGGRESSIVE, DT, held_preview, noisy

from mecanum_mpc.closed_loop import run_closed_loop
from mecanum_mpc.controllers.base import ControlResult, FallbackKind, SolverStatus
from mecanum_mpc.controllers.budget import PREPARE_LIMIT_S, RealTimeWarning, StepBudget
from mecanum_mpc.controllers.lmpc import LinearMPC, LMPCConfig, OSQPSettings
from mecanum_mpc.controllers.tuning import OFFLINE_STEP_BUDGET_S, MPCTuning
from mecanum_mpc.metrics import compute_metrics
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.reference import EnvelopePolicy, generate_reference
from mecanum_mpc.scenario import load_scenario
from mecanum_mpc.signals import ReferencePreview
from mecanum_mpc.simulator import PlantConfig, Simulator

N = 15
TUNING = MPCTuning(horizon=N, sample_time_s=DT, step_budget_s=OFFLINE_STEP_BUDGET_S)
# Tight enough that two solves of one QP from different starts agree far below 1e-4 V.
TIGHT = OSQPSettings(eps_abs=1e-9, eps_rel=1e-9, max_iter=20000)


def _preview(k: int, v: tuple[float, float, float] = AGGRESSIVE) -> ReferencePreview:
    return held_preview(k, N, v)


def _lmpc(*, gyroscopic: bool = True, solver: OSQPSettings = TIGHT) -> LinearMPC:
    return LinearMPC(LMPCConfig(tuning=TUNING, gyroscopic=gyroscopic, solver=solver))


def test_prepared_step_solves_the_plain_steps_qp():
    """No speed-dependent rows: the split only moves the warm start, so the prepared and the
    plain controller reach the same optimum of the same QP from any measurement."""
    plain, split = _lmpc(gyroscopic=False), _lmpc(gyroscopic=False)
    assert not split._linearizer.varying  # precondition: no re-linearisation at all
    rest = np.zeros(6)
    for seed in range(3):
        plain.reset(), split.reset()
        first_p = plain.step(0.0, rest, _preview(0))
        first_s = split.step(0.0, rest, _preview(0))
        advance = split.prepare_next(first_s, _preview(1))
        assert advance is not None
        assert advance.status is SolverStatus.SOLVED
        m = noisy(first_s.predicted_states[1], seed)
        second_p = plain.step(DT, m, _preview(1))
        second_s = split.step(DT, m, _preview(1))
        np.testing.assert_array_equal(first_p.voltages, first_s.voltages)
        assert second_s.status is second_p.status is SolverStatus.SOLVED
        np.testing.assert_allclose(second_s.voltages, second_p.voltages, atol=1e-4)


def test_measurement_at_the_prediction_takes_the_prepared_solve():
    """With the gyroscopic term (the rows re-linearise at the predicted state): measured at
    exactly that state, the step meets the prepared QP, takes its solve (0 iterations) and
    lands where a plain controller lands on the same data (its trigger fires at the same
    state, so it builds the same QP)."""
    plain, split = _lmpc(), _lmpc()
    rest = np.zeros(6)
    first_p = plain.step(0.0, rest, _preview(0))
    first_s = split.step(0.0, rest, _preview(0))
    advance = split.prepare_next(first_s, _preview(1))
    assert advance is not None
    assert advance.status is SolverStatus.SOLVED
    x1 = first_s.predicted_states[1]
    count = split.linearization_count
    second_s = split.step(DT, x1, _preview(1))
    second_p = plain.step(DT, first_p.predicted_states[1], _preview(1))
    assert split.linearization_count == count  # the step kept the prepared rows
    assert second_s.iterations == 0
    np.testing.assert_array_equal(second_s.voltages, advance.voltages)
    np.testing.assert_allclose(second_s.voltages, second_p.voltages, atol=1e-4)
    # The rows were linearised where the plain controller linearised them (the same state).
    np.testing.assert_allclose(split.linearization_points, plain.linearization_points)


def test_no_advance_after_a_fallback_or_for_another_plan():
    """A result that fell back, or a plan the controller does not hold, prepares nothing and
    the next step is the plain one, bit for bit."""
    plain, split = _lmpc(solver=OSQPSettings()), _lmpc(solver=OSQPSettings())
    rest = np.zeros(6)
    plain.step(0.0, rest, _preview(0))
    first_s = split.step(0.0, rest, _preview(0))
    braked = dataclasses.replace(first_s, fallback=FallbackKind.SAFE_BRAKE)
    assert split.prepare_next(braked, _preview(1)) is None
    foreign = dataclasses.replace(first_s, predicted_states=first_s.predicted_states.copy())
    assert split.prepare_next(foreign, _preview(1)) is None
    m = noisy(first_s.predicted_states[1], 0)
    np.testing.assert_array_equal(
        split.step(DT, m, _preview(1)).voltages, plain.step(DT, m, _preview(1)).voltages
    )


def test_an_inaccurate_advance_is_dropped():
    """An advance stopped by a one-iteration cap is not kept: the next step is the plain one,
    bit for bit (no speed-dependent rows, so the advance cannot have changed A either)."""
    plain = _lmpc(gyroscopic=False, solver=OSQPSettings())
    split = _lmpc(gyroscopic=False, solver=OSQPSettings())
    rest = np.zeros(6)
    plain.step(0.0, rest, _preview(0))
    first = split.step(0.0, rest, _preview(0))
    split.update_solver_budget(max_iter=1)
    assert split.prepare_next(first, _preview(1)) is None
    split.update_solver_budget(max_iter=OSQPSettings().max_iter)
    assert split.fallback_count == 0  # the advance's capped solve was not counted
    m = noisy(first.predicted_states[1], 1)
    second_p, second_s = plain.step(DT, m, _preview(1)), split.step(DT, m, _preview(1))
    np.testing.assert_array_equal(second_s.voltages, second_p.voltages)
    assert second_s.iterations == second_p.iterations


def test_limited_offline_budget_keeps_the_limit_and_counts_nothing():
    """The preparation inside the period keeps the step's solver limit (not the 10 s of the
    preparation before the clock) and is not counted as a step (no real-time warning)."""
    budget = StepBudget(1e-3, 1e-4, "test")
    with budget.offline():
        assert budget.solver_limit(time.perf_counter()) == PREPARE_LIMIT_S
    start = time.perf_counter()
    with budget.offline(limited=True), warnings.catch_warnings():
        warnings.simplefilter("error", RealTimeWarning)
        assert budget.solver_limit(start) <= 1e-3 - 1e-4
        for _ in range(10):
            budget.record(1.0, stopped=True)  # far over the budget: still nothing counted
    assert not budget.warned
    assert budget.solver_limit(start) < PREPARE_LIMIT_S


class _Recorder:
    """A controller that holds 0 V and records what ``prepare_next`` is given."""

    sample_time_s, horizon = DT, 3

    def __init__(self) -> None:
        self.calls: list[tuple[ControlResult, float]] = []

    def reset(self) -> None:
        self.calls.clear()

    def step(self, time_s, measurement, preview) -> ControlResult:
        return ControlResult(voltages=np.zeros(3), status=SolverStatus.SOLVED)

    def prepare_next(self, result, preview) -> None:
        self.calls.append((result, float(preview.time_s[0])))


def test_closed_loop_calls_prepare_next_with_the_next_preview():
    """``advance=True``: after every step but the last, with that step's result and the next
    step's preview; off by default."""
    reference = generate_reference(load_scenario("paper_step"), DT, PlatformParams())
    plant, ctrl = Simulator(PlantConfig()), _Recorder()
    run_closed_loop(plant, ctrl, reference, duration_s=0.05)
    assert ctrl.calls == []
    log = run_closed_loop(plant, ctrl, reference, duration_s=0.05, advance=True)
    assert [t for _, t in ctrl.calls] == pytest.approx([DT * k for k in range(1, 5)])
    assert len(log.time_s) == 5


@pytest.mark.slow
def test_aggressive_feedback_step_needs_fewer_iterations():
    """``aggressive`` (the friction bound active for ~0.3 s, the plain LMPC's worst steps take
    55–60 ADMM iterations): with the split the feedback steps need at most half the plain
    maximum, and the constraints and the tracking are those of the plain loop."""
    params = PlatformParams()
    reference = generate_reference(load_scenario("aggressive"), DT, params, EnvelopePolicy.PASS)
    tuning = MPCTuning(horizon=25, sample_time_s=DT, step_budget_s=OFFLINE_STEP_BUDGET_S)
    logs = {}
    for advance in (False, True):
        ctrl = LinearMPC(LMPCConfig(params=params, tuning=tuning))
        logs[advance] = run_closed_loop(
            Simulator(PlantConfig(params=params)), ctrl, reference, advance=advance
        )
    plain, split = logs[False], logs[True]
    assert split.iterations[1:].max() <= plain.iterations[1:].max() / 2
    for log in (plain, split):
        m = compute_metrics(log, params)
        assert m.peak_friction_effort <= 1.02  # demanded, between samples
        assert m.peak_planned_voltage_ratio <= 1.0 + 1e-3
        assert m.fallback_count == 0
    e_plain = compute_metrics(plain, params).rms_velocity_error
    e_split = compute_metrics(split, params).rms_velocity_error
    np.testing.assert_allclose(e_split, e_plain, rtol=0.05, atol=1e-3)


def test_four_wheels_prepare_at_the_predicted_body_velocity():
    """mecanum4 (state ν, measured as wheel speeds φ = K·ν): measured exactly at the predicted
    state, the step meets the prepared QP (0 iterations), which needs the channels of the
    prediction to map back onto it (K⁺·K = I)."""
    from mecanum_mpc.platform_file import resolve_platform

    platform = resolve_platform("mecanum4")
    ctrl = LinearMPC(LMPCConfig(params=platform, tuning=TUNING))
    n = ctrl.n_wheels
    first = ctrl.step(0.0, np.zeros(2 * n), _preview(0, (0.5, 0.2, 0.3)))
    assert ctrl.prepare_next(first, _preview(1, (0.5, 0.2, 0.3))) is not None
    x1 = first.predicted_states[1]
    channels = np.concatenate([ctrl.model.speed_matrix @ x1[:3], x1[3:]])
    second = ctrl.step(DT, channels, _preview(1, (0.5, 0.2, 0.3)))
    assert second.status is SolverStatus.SOLVED
    assert second.iterations == 0
