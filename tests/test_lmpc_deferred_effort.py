"""The LMPC's plan effort is computed when ``predicted_friction_effort`` is read
(:class:`~mecanum_mpc.controllers.base.DeferredEffortResult`): what a caller sees must not
depend on when it reads it, nor on what the controller did in between."""

from __future__ import annotations

import dataclasses
import pickle

import numpy as np
from effort_recorder import EffortRecorder

from mecanum_mpc.closed_loop import run_closed_loop
from mecanum_mpc.controllers.base import ControlResult, DeferredEffortResult
from mecanum_mpc.controllers.lmpc import LinearizationMode, LinearMPC, LMPCConfig
from mecanum_mpc.controllers.tuning import MPCTuning
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.reference import EnvelopePolicy, generate_reference
from mecanum_mpc.scenario import load_scenario
from mecanum_mpc.signals import Measurement, ReferencePreview
from mecanum_mpc.simulator import PlantConfig, Simulator

DT, N = 0.01, 10


def _controller(mode: LinearizationMode = LinearizationMode.OPERATING_POINT) -> LinearMPC:
    tuning = MPCTuning(horizon=N, sample_time_s=DT, step_budget_s=60.0)
    return LinearMPC(LMPCConfig(tuning=tuning, linearization=mode))


def _inputs(k: int) -> tuple[float, Measurement, ReferencePreview]:
    """A speeding-up reference and a robot at rest (one step, no history)."""
    t = k * DT + DT * np.arange(N + 1)
    v = np.column_stack([0.6 * t, 0.2 * t, 0.5 * t])
    a = np.tile([0.6, 0.2, 0.5], (N + 1, 1))
    return k * DT, Measurement(np.zeros(3), np.zeros(3)), ReferencePreview(t, v, a)


def _run(read_at_once: bool) -> list[np.ndarray]:
    # LTV: every step rewrites the rows (stage by stage) that the effort is evaluated on.
    ctrl = _controller(LinearizationMode.LTV)
    rec = EffortRecorder(ctrl, read_at_once, change_at=15)
    ref = generate_reference(load_scenario("aggressive"), DT, PlatformParams(), EnvelopePolicy.PASS)
    run_closed_loop(Simulator(PlantConfig()), rec, ref, duration_s=0.3)
    assert ctrl.linearization_count >= 25  # the rows were rewritten in between
    assert all(r.predicted_friction_effort is not None for r in rec.results)
    # Otherwise read after every later step, linearisation and traction change.
    return rec.efforts if read_at_once else [r.predicted_friction_effort for r in rec.results]


def test_effort_read_late_equals_effort_read_at_the_step():
    early, late = _run(True), _run(False)
    assert len(early) == len(late) == 30
    for a, b in zip(early, late, strict=True):
        assert a.shape == (N, 3)
        np.testing.assert_array_equal(a, b)


def test_effort_is_the_linearised_rows_at_the_plan():
    """At the model's own μ the effort rows of the QP are the efforts: A's friction rows
    times the solution, plus their constant, equal the reported effort at the larger end."""
    ctrl = _controller()
    r = ctrl.step(*_inputs(3))
    lay = ctrl.layout
    # OSQP holds diag(row_scale)·A·diag(col_scale) (scaled rows and variables).
    A = lay.a_matrix().toarray() / lay.row_scale[:, None] / lay.col_scale[None, :]
    z = np.concatenate([r.predicted_states.ravel(), r.predicted_inputs.ravel()])
    z = np.concatenate([z, np.zeros(lay.n - z.size)])  # slacks do not enter these rows' values
    fr = lay.rows_friction  # (N, end, sign, wheel)
    # Row value = effort − constant; the bound rows hold upper − constant.
    const = ctrl._data._fric_const[..., 0, :]
    values = (A[fr[:, :, 0].ravel()] @ z).reshape(N, len(lay.friction_ends), 3) + const
    larger = np.where(np.abs(values[:, 1]) > np.abs(values[:, 0]), values[:, 1], values[:, 0])
    np.testing.assert_allclose(r.predicted_friction_effort, larger, atol=1e-9)


def test_record_behaves_like_an_eager_one():
    r = _controller().step(*_inputs(4))
    assert isinstance(r, DeferredEffortResult)
    assert isinstance(r, ControlResult)
    effort = r.predicted_friction_effort
    copy = pickle.loads(pickle.dumps(r))
    np.testing.assert_array_equal(copy.predicted_friction_effort, effort)
    np.testing.assert_array_equal(copy.voltages, r.voltages)
    replaced = dataclasses.replace(r, iterations=99)
    assert replaced.iterations == 99
    np.testing.assert_array_equal(replaced.predicted_friction_effort, effort)
    np.testing.assert_array_equal(dataclasses.asdict(r)["predicted_friction_effort"], effort)
    assert "predicted_friction_effort" in repr(r)
