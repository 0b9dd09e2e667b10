"""The supervisor's brake (lost samples, sensor faults) honours ``set_traction`` too.

The truth: an effort is F/(μ·N), so against an assumed floor μ_a the model's effort (computed
at the model's μ_0) scales by μ_0/μ_a. A brake told the floor must keep that scaled effort
within its bound; a brake that believes μ_0 does not, braking hard from speed (which is what
makes the test able to fail).
"""

from __future__ import annotations

import numpy as np
import pytest

from mecanum_mpc.controllers.registry import ControllerOptions, make_controller
from mecanum_mpc.controllers.supervision_settings import SupervisionSettings
from mecanum_mpc.model import PlatformModel
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.signals import Measurement

PARAMS = PlatformParams()
MU_FLOOR = 0.3


def _brake_effort(kind: str, tell_floor: bool) -> tuple[float, float]:
    """Peak quasi-steady effort of the supervisor's brake from 0.8 m/s, against μ_FLOOR."""
    ctrl = make_controller(kind, PARAMS, ControllerOptions(step_budget_s=60.0))
    if tell_floor:
        ctrl.set_traction(np.full(3, MU_FLOOR))
    model = PlatformModel(PARAMS)
    x, _ = model.steady_state(np.array([0.8, 0.3, 0.0]))
    sample = ctrl.supervisor.begin(0.0, Measurement(x[:3], x[3:]))
    u = ctrl.supervisor.brake_voltages(sample)
    effort = np.array(model.friction_effort_quasi_steady(x, u, np.zeros(3))).ravel()
    mu_0 = PARAMS.friction_coefficient
    return float(np.abs(effort).max() * mu_0 / MU_FLOOR), SupervisionSettings().brake_effort_bound


@pytest.mark.parametrize("kind", ["lmpc", "nmpc-rti"])
def test_the_supervisors_brake_stays_within_the_assumed_floor(kind):
    told, bound = _brake_effort(kind, tell_floor=True)
    assert told <= bound + 1e-6
    untold, _ = _brake_effort(kind, tell_floor=False)
    assert untold > bound  # the nominal brake asks more of this floor than it has
