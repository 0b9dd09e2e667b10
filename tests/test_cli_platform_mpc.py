"""The MPCs on ``mecanum4`` through the run specification ``run --platform`` builds: the goals
of issue 12 on a scenario that fits the 4-wheel envelope (``warehouse_aisle``), on the plant.

The step budget is the offline one (as in a sweep): with the default, the period less a
margin, the count of budget-capped steps follows the machine's load (1 to 12 of 150 RTI steps
on this shared machine), which a test must not.

The LMPC and NMPC for n wheels are other branches of issue 12 (issue-lmpc, merged; issue-nmpc).
Until the NMPC's is merged ``make_controller`` refuses a 4-wheel platform for it, which its
strict xfail expects; once it is, its case passes, the strict mark fails the run, and that
mark is to be removed (a reminder that cannot be missed).
"""

from __future__ import annotations

import numpy as np
import pytest

from mecanum_mpc.benchmark import RunSpec, run_one
from mecanum_mpc.controllers.registry import ControllerKind, ControllerOptions, make_controller
from mecanum_mpc.controllers.tuning import OFFLINE_STEP_BUDGET_S
from mecanum_mpc.platform_file import resolve_platform

MECANUM4 = resolve_platform("mecanum4")


@pytest.mark.parametrize(
    "controller",
    [
        ControllerKind.LMPC,
        ControllerKind.NMPC_RTI,
    ],
)
def test_mpc_on_mecanum4_keeps_traction_and_voltage(controller):
    options = ControllerOptions(step_budget_s=OFFLINE_STEP_BUDGET_S)
    make_controller(controller, MECANUM4, options)  # refused today (the xfail)
    spec = RunSpec("warehouse_aisle", controller, options, duration_s=1.5, params=MECANUM4)
    outcome = run_one(spec)
    log, m = outcome.log, outcome.metrics
    assert log.n_wheels == 4
    assert outcome.plant_params == MECANUM4
    assert m.peak_friction_effort <= 1.02  # between samples, on the plant
    assert m.fallback_count == 0
    assert m.peak_planned_voltage_ratio <= 1.0
    assert np.all(np.abs(log.applied_voltages) <= MECANUM4.supply_voltage_v)
    # It tracks: the error stays within 5 % of the reference's peak speed.
    peak = np.abs(log.reference_body_velocity).max()
    assert np.abs(log.true_body_velocity - log.reference_body_velocity).max() <= 0.05 * peak
