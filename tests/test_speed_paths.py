"""The per-step shortcuts of issue 15 give what the long way gives.

- The controllers take the measured state from the supervisor's verdict
  (``MeasurementSupervisor.acting_state``) instead of reading the sample again: a sample with an
  implausible channel must reach the QP as the supervisor's estimate, exactly as if the
  estimate itself had been measured.
- The RTI's plan effort is computed when the record's field is read (as the LMPC's): what a
  caller reads must not depend on when it reads it, nor on what the controller did in between
  (later steps, a traction change).
"""

from __future__ import annotations

import numpy as np
from effort_recorder import EffortRecorder

from mecanum_mpc.closed_loop import run_closed_loop
from mecanum_mpc.controllers.base import MeasurementStatus
from mecanum_mpc.controllers.lmpc import LinearMPC, LMPCConfig
from mecanum_mpc.controllers.nmpc import NMPCConfig, NMPCSolver, NonlinearMPC
from mecanum_mpc.controllers.tuning import MPCTuning
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.reference import EnvelopePolicy, generate_reference
from mecanum_mpc.scenario import load_scenario
from mecanum_mpc.signals import Measurement, ReferencePreview
from mecanum_mpc.simulator import PlantConfig, Simulator

DT, N = 0.01, 8


def _preview(k: int) -> ReferencePreview:
    t = k * DT + DT * np.arange(N + 1)
    v = np.column_stack([0.6 * t, 0.2 * t, 0.5 * t])
    return ReferencePreview(t, v, np.tile([0.6, 0.2, 0.5], (N + 1, 1)))


def _lmpc() -> LinearMPC:
    return LinearMPC(LMPCConfig(tuning=MPCTuning(horizon=N, sample_time_s=DT, step_budget_s=60.0)))


def test_an_implausible_channel_reaches_the_qp_as_the_supervisors_estimate() -> None:
    moving = Measurement(np.array([3.0, -2.0, 1.0]), np.array([0.2, -0.1, 0.05]))
    first, twin = _lmpc(), _lmpc()
    for ctrl in (first, twin):
        ctrl.step(0.0, moving, _preview(0))
    # Wheel 2's encoder reads 1e7 rad/s, far beyond what the motor can reach: lost.
    wild = Measurement(np.array([3.1, -2.1, 1e7]), np.array([0.21, -0.11, 0.06]))
    got = first.step(DT, wild, _preview(1))
    assert got.measurement_status is MeasurementStatus.PARTIAL
    estimate = first.supervisor._x  # what the supervisor made of the sample (wheel 2 predicted)
    assert estimate[0] == 3.1
    assert estimate[3:].tolist() == [0.21, -0.11, 0.06]
    assert abs(estimate[2]) < 100.0  # the model's prediction, not the wild reading
    # The same estimate, measured: the twin's QP gets the same state, so the same voltages.
    same = twin.step(DT, Measurement(estimate[:3].copy(), estimate[3:].copy()), _preview(1))
    assert same.measurement_status is MeasurementStatus.VALID
    np.testing.assert_array_equal(got.voltages, same.voltages)


def test_rti_effort_read_late_equals_read_at_once() -> None:
    params = PlatformParams()
    ref = generate_reference(load_scenario("aggressive"), DT, params, EnvelopePolicy.PASS)
    tuning = MPCTuning(horizon=N, sample_time_s=DT, step_budget_s=60.0)
    runs = []
    for read_at_once in (True, False):
        ctrl = NonlinearMPC(NMPCConfig(params=params, tuning=tuning, solver=NMPCSolver.RTI))
        rec = EffortRecorder(ctrl, read_at_once, change_at=8)
        run_closed_loop(Simulator(PlantConfig(params=params)), rec, ref, duration_s=0.15)
        runs.append(rec)
    at_once, late = runs
    assert len(at_once.efforts) == len(late.results) == 15
    for k, (e, r) in enumerate(zip(at_once.efforts, late.results, strict=True)):
        np.testing.assert_array_equal(r.predicted_friction_effort, e, err_msg=f"step {k}")
        np.testing.assert_array_equal(r.voltages, at_once.results[k].voltages)
        assert e.shape == (N, 3)
        assert np.isfinite(e).all()
