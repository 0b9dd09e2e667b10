"""The closed-loop runner and its log."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest

from mecanum_mpc.closed_loop import ClosedLoopLog, run_closed_loop
from mecanum_mpc.controllers.base import ControlResult, FallbackKind, SolverStatus
from mecanum_mpc.controllers.pi import PIController
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.reference import SampledReference
from mecanum_mpc.signals import ReferencePreview
from mecanum_mpc.simulator import PlantConfig, PlantState, Simulator

PARAMS = PlatformParams()


def step_reference(velocity, dt=0.01, duration_s=0.3, step_s=0.0, with_pose=False):
    """A velocity step at ``step_s``; ``with_pose`` adds the pose of the straight-line motion
    (θ stays 0), integrated by the rectangle rule."""
    ref = SampledReference.step(velocity, dt, duration_s, start_s=step_s)
    if not with_pose:
        return ref
    v = ref.body_velocity
    pose = np.column_stack([np.cumsum(v[:, 0]) * dt, np.cumsum(v[:, 1]) * dt, np.zeros(len(v))])
    return SampledReference(dt, v, pose=pose)


class FixedVoltages:
    """A 'controller' that always commands the same voltages (with a fallback flag)."""

    name = "fixed"

    def __init__(self, voltages, dt=0.01, horizon=3):
        self.voltages = np.asarray(voltages, dtype=float)
        self.sample_time_s, self.horizon = dt, horizon
        self.previews: list[ReferencePreview] = []
        self.resets = 0

    def reset(self):
        self.resets += 1
        self.previews.clear()

    def step(self, time_s, measurement, preview):
        self.previews.append(preview)
        return ControlResult(
            voltages=self.voltages,
            status=SolverStatus.MAX_ITER,
            fallback=FallbackKind.SAFE_BRAKE,
            iterations=7,
            solve_time_s=1e-4,
            step_time_s=2e-4,
        )


def test_log_rows_line_up_with_the_plant():
    plant = Simulator()
    controller = FixedVoltages([30.0, -2.0, 1.0], horizon=3)
    log = run_closed_loop(plant, controller, step_reference([0.5, 0.0, 0.0]))
    n = 30
    assert log.n_steps == n
    assert controller.resets == 1
    np.testing.assert_allclose(log.time_s, np.arange(n) * 0.01)
    # Row k holds the state at t_k; the state after the last step is final_state.
    np.testing.assert_array_equal(log.true_state[0], np.zeros(12))
    np.testing.assert_array_equal(log.final_state, plant.state_vector)
    history = plant.history
    assert len(history) == n
    for k in (0, 5, n - 1):
        np.testing.assert_array_equal(log.slip_velocity_peak[k], history[k].slip_velocity_peak)
        assert history[k].time_s == pytest.approx(log.time_s[k])
    # Measurements equal the true speeds (no noise configured).
    np.testing.assert_array_equal(log.measured_motor_speeds, log.true_state[:, 0:3])
    # Driver: 30 V is clipped to 24 V every step, the others pass.
    np.testing.assert_array_equal(log.applied_voltages[:, 0], 24.0)
    assert log.clipped[:, 0].all()
    assert not log.clipped[:, 1:].any()
    np.testing.assert_array_equal(log.commanded_voltages[:, 0], 30.0)
    # Diagnostics are carried through.
    assert set(log.status) == {"max_iter"}
    assert set(log.fallback) == {"safe_brake"}
    assert (log.iterations == 7).all()
    assert np.isnan(log.predicted_friction_effort).all()
    assert np.isnan(log.reference_pose).all()
    assert log.controller_name == "fixed"
    assert log.dt_s == 0.01
    # The controller saw previews of its horizon, held past the reference's end.
    assert all(p.horizon == 3 for p in controller.previews)


def test_duration_past_the_reference_holds_its_last_sample():
    reference = step_reference([0.2, 0.0, 0.0], duration_s=0.1)
    log = run_closed_loop(Simulator(), PIController(PARAMS), reference, duration_s=0.25)
    assert log.n_steps == 25
    np.testing.assert_array_equal(log.reference_body_velocity[-1], [0.2, 0.0, 0.0])


def test_progress_and_initial_state():
    fractions: list[float] = []
    start = PlantState.rolling(PARAMS, [0.3, 0.0, 0.0], pose=[1.0, 2.0, 0.5])
    log = run_closed_loop(
        Simulator(),
        PIController(PARAMS),
        step_reference([0.3, 0.0, 0.0], duration_s=0.5),
        initial_state=start,
        progress=fractions.append,
    )
    np.testing.assert_array_equal(log.true_state[0], start.as_vector())
    assert fractions[-1] == 1.0
    assert all(b > a for a, b in itertools.pairwise(fractions))
    # Started in steady rolling at the reference: the PI has nothing to correct.
    np.testing.assert_allclose(log.true_state[:, 6], 0.3, atol=1e-3)


def test_bad_wiring_raises():
    with pytest.raises(ValueError, match="sample time"):
        run_closed_loop(Simulator(), FixedVoltages([0, 0, 0], dt=0.02), step_reference([0, 0, 0]))

    class NotAResult(FixedVoltages):
        def step(self, time_s, measurement, preview):
            return self.voltages

    with pytest.raises(ValueError, match="ControlResult"):
        run_closed_loop(Simulator(), NotAResult([0, 0, 0]), step_reference([0, 0, 0]))
    with pytest.raises(ValueError, match="duration"):
        run_closed_loop(
            Simulator(), FixedVoltages([0, 0, 0]), step_reference([0, 0, 0]), duration_s=-1.0
        )


def _assert_logs_equal(a: ClosedLoopLog, b: ClosedLoopLog, *, timings: bool = True) -> None:
    for f in dataclasses.fields(ClosedLoopLog):
        if not timings and f.name in (
            "solve_time_s",
            "step_time_s",
            "plant_time_s",
            "loop_wall_time_s",
        ):
            continue
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype, f.name
            np.testing.assert_array_equal(x, y, err_msg=f.name)
        else:
            assert x == y, f.name


def test_saved_log_round_trips_exactly(tmp_path):
    plant = Simulator(PlantConfig(speed_noise_std_rad_s=0.1, seed=11))
    reference = step_reference([0.4, -0.1, 0.0], with_pose=True)
    log = run_closed_loop(plant, PIController(PARAMS), reference, scenario="unit step")
    path = log.save(tmp_path / "run")
    assert path.suffix == ".npz"
    loaded = ClosedLoopLog.load(path)
    _assert_logs_equal(log, loaded)
    assert loaded.scenario == "unit step"
    assert loaded.seed == 11
    assert np.isfinite(loaded.reference_pose).all()

    # Same seed, same run (timings aside): the noise is reproducible.
    again = run_closed_loop(plant, PIController(PARAMS), reference, scenario="unit step")
    _assert_logs_equal(log, again, timings=False)


def test_load_rejects_unknown_format(tmp_path):
    log = run_closed_loop(Simulator(), FixedVoltages([1, 1, 1]), step_reference([0, 0, 0]))
    path = log.save(tmp_path / "run.npz")
    with np.load(path) as data:
        contents = dict(data)
    contents["metadata"] = np.array('{"format_version": 99}')
    np.savez(path, **contents)
    with pytest.raises(ValueError, match="format"):
        ClosedLoopLog.load(path)


def test_log_validates_shapes():
    log = run_closed_loop(Simulator(), FixedVoltages([1, 1, 1]), step_reference([0, 0, 0]))
    with pytest.raises(ValueError, match="applied_voltages"):
        dataclasses.replace(log, applied_voltages=np.zeros((log.n_steps, 2)))
