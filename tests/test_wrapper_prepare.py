"""Step 0 prepared through the composition wrappers (issue 11, item 4).

What must hold: a wrapper's ``prepare`` hands the inner controller what step 0 will hand it
(the filter's estimate and load, the traction bound, the estimated pose) before the inner
controller prepares, so that step 0 meets the prepared problem. The independent path is the
unprepared controller: step 0 after ``prepare`` gives its voltages to the bit (offline budget:
the prepared solve is the same deterministic computation) in 0 iterations, where the
unprepared one needs a cold solve. Each case also shows that a naive forward (the inner
``prepare`` with the raw sample, without the bound, without the pose) does *not* meet step 0's
problem, so these tests can fail. ``prepare_next`` is not forwarded (docstrings of the
wrappers): with ``advance=True`` the steps are plain ones.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mecanum_mpc.closed_loop import run_closed_loop
from mecanum_mpc.controllers.adaptive_traction import AdaptiveTractionController
from mecanum_mpc.controllers.base import SolverStatus
from mecanum_mpc.controllers.offset_free import OffsetFreeController
from mecanum_mpc.controllers.registry import ControllerOptions, make_controller
from mecanum_mpc.controllers.tuning import OFFLINE_STEP_BUDGET_S, TrackingMode
from mecanum_mpc.estimator import LoadTorqueEstimator
from mecanum_mpc.model import PlatformModel
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.platform_file import resolve_platform
from mecanum_mpc.reference import EnvelopePolicy, generate_reference
from mecanum_mpc.scenario import load_scenario
from mecanum_mpc.signals import Measurement, PoseMeasurement, ReferencePreview
from mecanum_mpc.simulator import PlantConfig, Simulator
from mecanum_mpc.traction import TractionEstimator
from mecanum_mpc.traction_bounds import TractionTuning

DT = 0.01
HORIZON = 15
PAPER = PlatformParams()
# The fixed cautious launch: the bound at step 0 is 0.52 on the paper robot, not its μ 0.8,
# so a prepare that does not hand the bound on prepares another QP than step 0's. (The
# default launch, on demand, reads the prepared plan: tests/test_traction_launch.py.)
LAUNCH = TractionTuning(launch_slip_m_s=0.1, launch_on_demand=False)


def _options(kind_offset_free: bool = False) -> ControllerOptions:
    return ControllerOptions(
        horizon=HORIZON, offset_free=kind_offset_free, step_budget_s=OFFLINE_STEP_BUDGET_S
    )


def _preview(v: tuple[float, float, float] = (0.6, 0.2, 0.0)) -> ReferencePreview:
    """A step of the body velocity to ``v`` from rest, held over the preview."""
    return ReferencePreview(
        time_s=np.arange(HORIZON + 1) * DT,
        body_velocity=np.tile(v, (HORIZON + 1, 1)),
        body_acceleration=np.zeros((HORIZON + 1, 3)),
    )


def _noisy(n: int, seed: int = 1) -> Measurement:
    """Rest as noisy sensors read it: for n = 4 not a rigid motion, so the filter's channels
    (φ̂ = K·ν̂) differ from the raw sample."""
    rng = np.random.default_rng(seed)
    return Measurement(motor_speeds=rng.normal(0, 0.4, n), currents=rng.normal(0, 0.03, n))


def _offset_free(platform, kind: str = "lmpc") -> OffsetFreeController:
    inner = make_controller(kind, platform, _options())
    return OffsetFreeController(inner, LoadTorqueEstimator(PlatformModel(platform), DT))


def _adaptive(platform, offset_free: bool) -> AdaptiveTractionController:
    inner = _offset_free(platform) if offset_free else make_controller("lmpc", platform, _options())
    estimator = TractionEstimator(PlatformModel(platform), DT, LAUNCH)
    return AdaptiveTractionController(inner, estimator)


def _assert_prepared_step0_is_the_plain_one(build, x: Measurement, *, solved: bool = True) -> None:
    preview = _preview()
    plain = build().step(0.0, x, preview)
    ctl = build()
    prepared = ctl.prepare(preview, x)
    first = ctl.step(0.0, x, preview)
    assert prepared.status is first.status is plain.status
    if solved:  # the LMPC; the RTI's step 0 from rest may end capped (SOLVED_INACCURATE)
        assert plain.status is SolverStatus.SOLVED
    np.testing.assert_array_equal(first.voltages, plain.voltages)
    assert first.iterations == 0 < plain.iterations


@pytest.mark.parametrize("platform", ["paper", "mecanum4"])
def test_offset_free_prepared_step0_is_the_unprepared_step0(platform):
    plat = PAPER if platform == "paper" else resolve_platform("mecanum4")
    x = _noisy(3 if platform == "paper" else 4)
    _assert_prepared_step0_is_the_plain_one(lambda: _offset_free(plat), x)


def test_offset_free_prepare_leaves_the_filter_and_counters_as_they_were():
    """Preparing applies nothing: the filter's estimate, the clamp count, and step 0 repeats
    the filter's first update (its estimate equals the unprepared controller's)."""
    x, preview = _noisy(3), _preview()
    ctl = _offset_free(PAPER)
    before = ctl.estimator.estimate
    ctl.prepare(preview, x)
    after = ctl.estimator.estimate
    for a, b in zip(before, after, strict=True):
        np.testing.assert_array_equal(a, b)
    assert ctl.clamped_steps == 0
    assert ctl.last_estimate is None
    ctl.step(0.0, x, preview)
    plain = _offset_free(PAPER)
    plain.step(0.0, x, preview)
    np.testing.assert_array_equal(ctl.last_estimate.state, plain.last_estimate.state)


def test_offset_free_naive_forward_misses_step0_on_four_wheels():
    """The inner prepare with the raw sample (not the filter's channels) is another QP than
    the one step 0 meets on mecanum4: step 0 then solves (iterations > 0)."""
    plat = resolve_platform("mecanum4")
    x, preview = _noisy(4), _preview()
    ctl = _offset_free(plat)
    ctl.controller.prepare(preview, x)
    assert ctl.step(0.0, x, preview).iterations > 0


def test_offset_free_prepare_at_rest_is_step0_at_a_zero_sample():
    """``measurement=None`` prepares for the robot at rest, no current: met by a zero sample."""
    preview = _preview()
    ctl = _offset_free(PAPER)
    ctl.prepare(preview, None)
    assert ctl.step(0.0, Measurement(np.zeros(3), np.zeros(3)), preview).iterations == 0


def test_offset_free_without_inner_prepare_prepares_nothing():
    """The PI baseline has no prepare: the wrapper's returns None and changes nothing."""
    inner = make_controller("pi", PAPER, _options())
    ctl = OffsetFreeController(inner, LoadTorqueEstimator(PlatformModel(PAPER), DT))
    assert ctl.prepare(_preview(), _noisy(3)) is None


def test_offset_free_rejects_a_malformed_expected_sample():
    ctl = _offset_free(PAPER)
    with pytest.raises(ValueError, match="6 channels"):
        ctl.prepare(_preview(), np.zeros(5))


@pytest.mark.parametrize("offset_free", [False, True])
def test_adaptive_traction_prepared_step0_is_the_unprepared_step0(offset_free):
    """With the cautious launch's bound (0.52, not μ 0.8), around the MPC or the filter."""
    _assert_prepared_step0_is_the_plain_one(lambda: _adaptive(PAPER, offset_free), _noisy(3))


def test_adaptive_traction_naive_forward_misses_step0():
    """The inner prepare without the bound handed on prepares under μ 0.8; step 0 sets 0.52,
    rewrites the friction rows, and solves."""
    x, preview = _noisy(3), _preview()
    ctl = _adaptive(PAPER, offset_free=False)
    ctl.controller.prepare(preview, x)
    assert ctl.step(0.0, x, preview).iterations > 0


def test_rti_behind_the_filter_prepared_step0_is_the_unprepared_step0():
    """The RTI behind the load-torque filter: step 0 takes the prepared iterate."""
    _assert_prepared_step0_is_the_plain_one(
        lambda: _offset_free(PAPER, "nmpc-rti"), _noisy(3), solved=False
    )


@pytest.mark.parametrize("adaptive", [False, True])
def test_wrapped_closed_loop_is_the_unprepared_one(adaptive):
    """A closed loop (aggressive, 0.5 s, noisy sensors) with and without the preparation the
    closed loop does: the same voltages to the bit, step 0 on the prepared path."""
    reference = generate_reference(load_scenario("aggressive"), DT, policy=EnvelopePolicy.PASS)
    logs = []
    for prepare in (True, False):
        ctl = _adaptive(PAPER, offset_free=True) if adaptive else _offset_free(PAPER)
        if not prepare:
            ctl.prepare = None  # the closed loop looks it up and skips a None
        plant = Simulator(PlantConfig(seed=3, speed_noise_std_rad_s=0.3, current_noise_std_a=0.02))
        logs.append(run_closed_loop(plant, ctl, reference, duration_s=0.5))
    np.testing.assert_array_equal(logs[0].applied_voltages, logs[1].applied_voltages)
    assert logs[0].iterations[0] == 0 < logs[1].iterations[0]


def test_wrappers_do_not_prepare_the_next_step():
    """``prepare_next`` is not forwarded (the next estimate changes the QP's load and bound):
    with ``advance=True`` a wrapped controller's run is its plain run, to the bit."""
    for ctl in (_offset_free(PAPER), _adaptive(PAPER, offset_free=False)):
        assert not hasattr(ctl, "prepare_next")
    reference = generate_reference(load_scenario("aggressive"), DT, policy=EnvelopePolicy.PASS)
    logs = [
        run_closed_loop(
            Simulator(PlantConfig()),
            _offset_free(PAPER),
            reference,
            duration_s=0.3,
            advance=advance,
        )
        for advance in (False, True)
    ]
    np.testing.assert_array_equal(logs[0].applied_voltages, logs[1].applied_voltages)


def _pose_preview() -> ReferencePreview:
    """A straight path at (0.3, 0.1) m/s from the origin, with its poses."""
    t = np.arange(HORIZON + 1) * DT
    return ReferencePreview(
        time_s=t,
        body_velocity=np.tile((0.3, 0.1, 0.0), (HORIZON + 1, 1)),
        body_acceleration=np.zeros((HORIZON + 1, 3)),
        pose=np.c_[0.3 * t, 0.1 * t, np.zeros_like(t)],
    )


def _pose_tracking(kind: str, offset_free: bool):
    options = ControllerOptions(
        horizon=HORIZON,
        track=TrackingMode.POSE,
        offset_free=offset_free,
        step_budget_s=OFFLINE_STEP_BUDGET_S,
    )
    return make_controller(kind, PAPER, options)


def _with_fix(x: Measurement) -> Measurement:
    """``x`` with a localisation fix at t = 0 near the path's start."""
    fix = PoseMeasurement(
        pose=np.array([0.02, -0.015, 0.03]), time_s=0.0, position_std_m=0.005, heading_std_rad=0.005
    )
    return dataclasses.replace(x, pose=fix)


@pytest.mark.parametrize(
    ("kind", "offset_free"), [("lmpc", False), ("lmpc", True), ("nmpc-rti", False)]
)
def test_pose_tracking_prepared_step0_is_the_unprepared_step0(kind, offset_free):
    """The pose estimated at step 0 (restart at the path's start, the sample's fix) is handed
    on before the inner prepare: step 0 meets the prepared problem."""
    preview, x = _pose_preview(), _with_fix(_noisy(3))
    plain = _pose_tracking(kind, offset_free).step(0.0, x, preview)
    ctl = _pose_tracking(kind, offset_free)
    prepared = ctl.prepare(preview, x)
    assert ctl.last_estimate is None  # step 0 restarts the estimator itself
    first = ctl.step(0.0, x, preview)
    assert prepared.status is first.status is plain.status
    np.testing.assert_array_equal(first.voltages, plain.voltages)
    assert first.iterations == 0 < plain.iterations


def test_pose_tracking_naive_forward_has_no_pose():
    """The LMPC's prepare without the wrapper's set_pose has no pose to track: refused."""
    ctl = _pose_tracking("lmpc", offset_free=False)
    with pytest.raises(ValueError, match="set_pose"):
        ctl.controller.prepare(_pose_preview(), _noisy(3))


def test_pose_tracking_prepare_needs_poses():
    ctl = _pose_tracking("lmpc", offset_free=False)
    with pytest.raises(ValueError, match="poses"):
        ctl.prepare(_preview(), None)
    assert not hasattr(ctl, "prepare_next")
