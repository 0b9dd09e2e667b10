"""``mecanum-mpc run --platform mecanum4`` with the MPCs: the goals of issue 12 on a scenario
that fits the 4-wheel envelope (``warehouse_aisle``), on the plant.

The LMPC and NMPC for n wheels are other branches of issue 12 (issue-lmpc, issue-nmpc). Until
each is merged ``make_controller`` refuses a 4-wheel platform, which its strict xfail expects;
once it is, its case passes, the strict mark fails the run, and that mark is to be removed (a
reminder that cannot be missed).
"""

from __future__ import annotations

import numpy as np
import pytest

from mecanum_mpc import cli
from mecanum_mpc.closed_loop import ClosedLoopLog
from mecanum_mpc.controllers.registry import make_controller
from mecanum_mpc.metrics import compute_metrics
from mecanum_mpc.platform_file import resolve_platform

MECANUM4 = resolve_platform("mecanum4")


def _not_yet(branch: str) -> pytest.MarkDecorator:
    return pytest.mark.xfail(
        raises=(RuntimeError, ValueError),  # from make_controller only: a missed goal fails
        strict=True,
        reason=f"the controller for n wheels arrives with {branch}; then remove this mark",
    )


@pytest.mark.parametrize(
    "controller",
    [
        pytest.param("lmpc", marks=_not_yet("issue-lmpc")),
        pytest.param("nmpc-rti", marks=_not_yet("issue-nmpc")),
    ],
)
def test_mpc_on_mecanum4_keeps_traction_and_voltage(controller, tmp_path, capsys):
    make_controller(controller, MECANUM4)  # refused today (the xfail); built once L/N land
    npz = tmp_path / "run.npz"
    args = ["run", "--platform", "mecanum4", "--controller", controller]
    args += ["--scenario", "warehouse_aisle", "--duration", "1.5", "--quiet"]
    status = cli.main([*args, "--save", str(npz)])
    err = capsys.readouterr().err
    assert status == 0, err
    log = ClosedLoopLog.load(npz)
    assert log.n_wheels == 4
    m = compute_metrics(log, MECANUM4)
    assert m.peak_friction_effort <= 1.02  # between samples, on the plant
    assert m.fallback_count == 0
    assert m.peak_planned_voltage_ratio <= 1.0
    assert np.all(np.abs(log.applied_voltages) <= MECANUM4.supply_voltage_v)
    # It tracks: the reference's speed is reached to within 5 % of its peak.
    peak = np.abs(log.reference_body_velocity).max()
    assert np.abs(log.true_body_velocity - log.reference_body_velocity).max() <= 0.05 * peak
