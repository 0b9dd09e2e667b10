"""The RTI's feedback/preparation split (issue 11's worst step): ``NonlinearMPC.prepare_next``.

What must hold:
- x0 enters the RTI's QP only through the initial-state rows, affinely, so the QP a prepared
  step solves is the QP the plain step builds: solved tightly, both land on the same optimum
  from any measurement (a second, independent path: the plain step evaluates everything at
  the measured x0);
- a measurement equal to the prediction meets the prepared QP, solved from its own solution:
  the first termination check stops it;
- a prepared QP is used only by the step it was prepared for: another preview, or IPOPT, or a
  step after a fallback gives the plain step;
- on ``aggressive`` (the plain RTI's QPs hit the 100-iteration cap there) no feedback QP is
  capped, with the constraints and the tracking of the plain loop (slow).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from advance_cases import AGGRESSIVE, DT, held_preview, noisy

from mecanum_mpc.closed_loop import run_closed_loop
from mecanum_mpc.controllers.base import FallbackKind, SolverStatus
from mecanum_mpc.controllers.nmpc import NMPCConfig, NMPCSolver, NonlinearMPC
from mecanum_mpc.controllers.nmpc.config import RTISettings
from mecanum_mpc.controllers.tuning import OFFLINE_STEP_BUDGET_S, MPCTuning
from mecanum_mpc.metrics import compute_metrics
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.reference import EnvelopePolicy, generate_reference
from mecanum_mpc.scenario import load_scenario
from mecanum_mpc.signals import ReferencePreview
from mecanum_mpc.simulator import PlantConfig, Simulator

N = 10
TUNING = MPCTuning(horizon=N, sample_time_s=DT, step_budget_s=OFFLINE_STEP_BUDGET_S)
# Tight QPs (two solves of one QP agree far below 1e-5 V); the first step's sweeps are not
# what is compared (both controllers make the same ones), so few of them.
TIGHT = RTISettings(eps_abs=1e-9, eps_rel=1e-9, qp_max_iter=50000, initial_iterations=2)


def _preview(k: int, v: tuple[float, float, float] = AGGRESSIVE) -> ReferencePreview:
    return held_preview(k, N, v)


@pytest.fixture(scope="module")
def tight_pair() -> tuple[NonlinearMPC, NonlinearMPC]:
    """A plain and a split RTI, both with tightly solved QPs (reset by each test)."""
    config = NMPCConfig(solver=NMPCSolver.RTI, tuning=TUNING, rti=TIGHT)
    return NonlinearMPC(config), NonlinearMPC(config)


def _first_step(ctrl: NonlinearMPC):
    ctrl.reset()
    ctrl.prepare(_preview(0))
    return ctrl.step(0.0, np.zeros(6), _preview(0))


def test_initial_rows_are_the_only_place_x0_enters(tight_pair):
    """The structure the split rests on, identified at construction: x0 (6 states) reaches
    6 residual rows, each through one state with the same |coefficient| per state."""
    rti = tight_pair[1]._chain.rti
    assert rti.can_advance
    assert rti._x0_rows.size == 6
    nonzero = rti._x0_map != 0.0
    assert np.all(nonzero.sum(axis=1) == 1)  # one state per row
    assert np.all(nonzero.sum(axis=0) == 1)  # one row per state


def test_prepared_step_solves_the_plain_steps_qp(tight_pair):
    plain, split = tight_pair
    for seed in (0,):
        first_p, first_s = _first_step(plain), _first_step(split)
        np.testing.assert_array_equal(first_p.voltages, first_s.voltages)
        advance = split.prepare_next(first_s, _preview(1))
        assert advance is not None
        assert advance.status is SolverStatus.SOLVED
        m = noisy(first_s.predicted_states[1], seed)
        second_p, second_s = plain.step(DT, m, _preview(1)), split.step(DT, m, _preview(1))
        assert second_p.status is second_s.status is SolverStatus.SOLVED
        np.testing.assert_allclose(second_s.voltages, second_p.voltages, atol=1e-5)
        # The whole plan too; its last inputs are priced lightly (the terminal stage), so the
        # tight tolerance pins them less: 1e-4 V.
        np.testing.assert_allclose(second_s.predicted_inputs, second_p.predicted_inputs, atol=1e-4)


def test_measurement_at_the_prediction_stops_at_the_first_check(tight_pair):
    split = tight_pair[1]
    first = _first_step(split)
    assert split.prepare_next(first, _preview(1)) is not None
    second = split.step(DT, first.predicted_states[1], _preview(1))
    assert second.status is SolverStatus.SOLVED
    assert second.iterations <= TIGHT.qp_check_termination


def test_prepared_qp_only_for_its_own_step(tight_pair):
    """Another preview than the prepared one, or a result that fell back: the plain step's
    QP, solved from Δ = 0 (its optimum; OSQP's ρ may differ after the prepared solve, so
    the comparison is at the tight tolerance, not bit for bit)."""
    plain, split = tight_pair
    other = _preview(1, (0.5, 0.0, 0.0))
    for make_result in (
        lambda r: r,
        lambda r: dataclasses.replace(r, fallback=FallbackKind.SAFE_BRAKE),
    ):
        _first_step(plain)
        first_s = _first_step(split)
        prepared = split.prepare_next(make_result(first_s), _preview(1))
        m = noisy(first_s.predicted_states[1], 3)
        preview = other if prepared is not None else _preview(1)
        second_p, second_s = plain.step(DT, m, preview), split.step(DT, m, preview)
        np.testing.assert_allclose(second_s.voltages, second_p.voltages, atol=1e-5)
    assert split._chain.rti._advanced is None


def test_ipopt_prepares_nothing():
    ctrl = NonlinearMPC(NMPCConfig(solver=NMPCSolver.IPOPT, tuning=TUNING))
    first = ctrl.step(0.0, np.zeros(6), _preview(0))
    assert ctrl.prepare_next(first, _preview(1)) is None


@pytest.mark.slow
def test_aggressive_feedback_qps_are_not_capped():
    """``aggressive``: the plain RTI's QPs hit the 100-iteration cap on tens of steps; with the
    split no feedback QP does, and constraints and tracking are those of the plain loop."""
    params = PlatformParams()
    reference = generate_reference(load_scenario("aggressive"), DT, params, EnvelopePolicy.PASS)
    tuning = MPCTuning(horizon=25, sample_time_s=DT, step_budget_s=OFFLINE_STEP_BUDGET_S)
    config = NMPCConfig(params=params, solver=NMPCSolver.RTI, tuning=tuning)
    cap = config.rti.qp_max_iter
    logs = {}
    for advance in (False, True):
        ctrl = NonlinearMPC(config)
        plant = Simulator(PlantConfig(params=params))
        logs[advance] = run_closed_loop(plant, ctrl, reference, advance=advance)
    plain, split = logs[False], logs[True]
    assert np.sum(plain.iterations[1:] >= cap) > 10  # the problem the split is for
    assert np.all(split.iterations[1:] < cap)
    for log in (plain, split):
        m = compute_metrics(log, params)
        assert m.peak_friction_effort <= 1.02
        assert m.peak_planned_voltage_ratio <= 1.0 + 1e-3
    e_plain = compute_metrics(plain, params).rms_velocity_error
    e_split = compute_metrics(split, params).rms_velocity_error
    np.testing.assert_allclose(e_split, e_plain, rtol=0.05, atol=1e-3)
