"""Adaptive friction bounds in closed loop: fewer slips on unknown floors, nothing changed on the
nominal one; the load-torque filter stops absorbing slip."""

from __future__ import annotations

import numpy as np
import pytest

from mecanum_mpc.closed_loop import run_closed_loop
from mecanum_mpc.controllers.adaptive_traction import AdaptiveTractionController
from mecanum_mpc.controllers.offset_free import OffsetFreeController
from mecanum_mpc.controllers.registry import ControllerOptions, make_controller
from mecanum_mpc.controllers.tuning import OFFLINE_STEP_BUDGET_S
from mecanum_mpc.estimator import LoadTorqueEstimator
from mecanum_mpc.floor import DiscPatch, FloorMap
from mecanum_mpc.metrics import compute_metrics
from mecanum_mpc.model import PlatformModel
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.platform_file import resolve_platform
from mecanum_mpc.reference import EnvelopePolicy, generate_reference
from mecanum_mpc.scenario import load_scenario
from mecanum_mpc.signals import Measurement
from mecanum_mpc.simulator import PlantConfig, Simulator
from mecanum_mpc.traction import TractionEstimator

DT = 0.01
PAPER = PlatformParams()
NOISY = {"speed_noise_std_rad_s": 0.3, "speed_quantum_rad_s": 0.15, "current_noise_std_a": 0.02}


def _run(scenario, adaptive, *, mu=0.8, floor=None, offset_free=False, seed=1, spy=None):
    reference = generate_reference(load_scenario(scenario), DT, policy=EnvelopePolicy.PASS)
    params = PAPER.replace(friction_coefficient=mu)
    plant = Simulator(PlantConfig(params=params, floor=floor, seed=seed, **NOISY))
    options = ControllerOptions(
        adaptive_traction=adaptive, offset_free=offset_free, step_budget_s=OFFLINE_STEP_BUDGET_S
    )
    controller = make_controller("lmpc", PAPER, options)
    if spy is not None:
        controller = spy(controller)
    log = run_closed_loop(plant, controller, reference)
    return log, compute_metrics(log, plant.params), controller, plant


class _Trace:
    """Records the traction estimate of each step (a controller like any other)."""

    def __init__(self, inner):
        self.inner, self.sample_time_s, self.horizon = inner, inner.sample_time_s, inner.horizon
        self.friction = []

    def reset(self):
        self.inner.reset()

    def step(self, t, m, preview):
        result = self.inner.step(t, m, preview)
        self.friction.append(self.inner.last_traction.friction.copy())
        return result


def test_nominal_floor_with_noise_changes_nothing():
    """No false slip on the floor the controller believes: the same voltages as without
    (paper_step's demand rises smoothly, so the cautious launch's cap is never handed on)."""
    plain, _, _, _ = _run("paper_step", False)
    adaptive, _metrics, controller, _ = _run("paper_step", True)
    assert controller.slip_steps == 0
    np.testing.assert_array_equal(controller.estimator.friction, PAPER.friction_coefficient)
    np.testing.assert_array_equal(adaptive.commanded_voltages, plain.commanded_voltages)


def test_nominal_floor_aggressive_launch_costs_under_five_percent():
    """``aggressive`` asks 0.79·N of a wheel from rest: the launch cap (0.52) holds it for
    the first samples (by design: on an unknown floor that ask spins a wheel up to 0.25 m/s
    before any sample), no slip is flagged, and the tracking stays within issue 13's 5 %."""
    _, plain, _, _ = _run("aggressive", False)
    adaptive, metrics, controller, _ = _run("aggressive", True)
    assert controller.slip_steps == 0
    np.testing.assert_array_equal(controller.estimator.friction, PAPER.friction_coefficient)
    assert adaptive.friction_bound[0].min() < PAPER.friction_coefficient  # the cap was used
    ratio = np.hypot(*metrics.rms_velocity_error[:2]) / np.hypot(*plain.rms_velocity_error[:2])
    assert 1.0 <= ratio <= 1.05


@pytest.mark.parametrize(
    ("scenario", "mu", "without_at_least", "with_at_most"),
    [
        # Measured (seed 1): 465 -> 4 of 482 steps, and 475 -> 21 of 475 steps.
        ("paper_step", 0.3, 400, 12),
        pytest.param("aggressive", 0.45, 400, 40, marks=pytest.mark.slow),
    ],
)
def test_far_fewer_slipping_steps_on_a_slippery_floor(scenario, mu, without_at_least, with_at_most):
    _, plain, _, _ = _run(scenario, False, mu=mu)
    _, adaptive, trace, _ = _run(scenario, True, mu=mu, spy=_Trace)
    assert plain.steps_slipping >= without_at_least
    assert adaptive.steps_slipping <= with_at_most
    assert adaptive.peak_slip_m_s < 0.5 * plain.peak_slip_m_s
    assert adaptive.fallback_count == 0
    # The lowest bound of each wheel that slipped: the floor's μ less the 5 % margin, ±5 %.
    lowest = np.array(trace.friction).min(axis=0)
    slipped = lowest < PAPER.friction_coefficient
    assert slipped.any()
    margin = trace.inner.estimator.tuning.margin
    np.testing.assert_allclose(lowest[slipped], (1 - margin) * mu, rtol=0.05)


@pytest.mark.slow
def test_recovers_after_a_wet_patch():
    """A wet disc (μ = 0.3) where the robot starts, a dry floor (0.8) beyond: the bound drops
    to the wet μ, then grows once the robot is off the patch, never faster than the documented
    probing rate, and no wheel slips on the dry floor while it does."""
    wet = DiscPatch(friction_coefficient=0.3, centre_x_m=0.0, centre_y_m=0.0, radius_m=0.3)
    floor = FloorMap(friction_coefficient=0.8, patches=(wet,))
    _log, _, trace, plant = _run("aggressive", True, floor=floor, spy=_Trace)
    mu_hat = np.array(trace.friction)
    true_mu = np.array([r.friction_coefficient_end for r in plant.history])
    assert mu_hat[:60].min() <= 0.31  # measured the wet patch
    dry = np.flatnonzero((true_mu == 0.8).all(axis=1))
    off = dry[0]
    assert (true_mu[off:] == 0.8).all()  # it never comes back
    tuning = trace.inner.estimator.tuning
    growth = mu_hat[off + 1 :] / mu_hat[off:-1]
    assert growth.max() <= 1.0 + tuning.probe_rate_per_s * DT + 1e-12
    cut = mu_hat[off] < PAPER.friction_coefficient
    assert cut.any()
    assert np.all(mu_hat[-1][cut] >= 2.0 * mu_hat[off][cut])  # each cut wheel recovering
    slip_after = [np.abs(r.slip_velocity_peak).max() for r in plant.history[off + 50 :]]
    assert max(slip_after) < 0.15  # the bound on the peak slip


@pytest.mark.slow
def test_offset_free_filter_stops_absorbing_slip():
    """Offset-free LMPC on μ = 0.45: the filter read slip as load (|M̂_w| up to 7 N·m, the
    1 N·m clamp hit in 79 steps); with the slipping wheels frozen it stays small."""
    peaks = {}
    for adaptive in (False, True):

        def spy(controller, adaptive=adaptive):
            ekf = controller.controller if adaptive else controller
            seen = peaks.setdefault(adaptive, [])
            original = ekf.step

            def step(t, m, preview):
                result = original(t, m, preview)
                seen.append(np.abs(ekf.last_estimate.load_torque).max())
                return result

            ekf.step = step
            return controller

        _, metrics, _, _ = _run("aggressive", adaptive, mu=0.45, offset_free=True, spy=spy)
        peaks[adaptive] = (max(peaks[adaptive]), metrics.steps_slipping)
    assert peaks[True][0] < 0.5 * peaks[False][0]
    assert peaks[True][1] < 0.2 * peaks[False][1]


def test_pi_is_refused_with_a_clear_error():
    with pytest.raises(ValueError, match="pi"):
        make_controller("pi", PAPER, ControllerOptions(adaptive_traction=True))
    pi = make_controller("pi", PAPER)
    with pytest.raises(ValueError, match="set_traction"):
        AdaptiveTractionController(pi, TractionEstimator(PlatformModel(PAPER), DT))


def test_composition_and_sample_time_check():
    options = ControllerOptions(adaptive_traction=True, offset_free=True)
    controller = make_controller("lmpc", PAPER, options)
    assert isinstance(controller, AdaptiveTractionController)
    assert isinstance(controller.controller, OffsetFreeController)
    lmpc = make_controller("lmpc", PAPER)
    with pytest.raises(ValueError, match="sample time"):
        AdaptiveTractionController(lmpc, TractionEstimator(PlatformModel(PAPER), 0.02))


def test_frozen_loads_do_not_move():
    """set_slipping freezes a wheel's load torque and its variance exactly; the others and the
    states are still corrected; unfreezing resumes."""
    model = PlatformModel(PAPER)
    ekf = LoadTorqueEstimator(model, DT)
    x, u = model.steady_state(np.array([0.4, 0.0, 0.3]))
    ekf.reset(state=x)
    rng = np.random.default_rng(0)

    def sample():
        return Measurement(x[:3] + rng.normal(0, 2.0, 3), x[3:] + rng.normal(0, 0.5, 3))

    ekf.update(sample(), u)
    ekf.set_slipping(np.array([False, True, False]))
    loads = ekf.estimate[1].copy()
    cov = ekf.update(sample(), u).covariance[7, 7]
    moved = []
    for _ in range(10):
        estimate = ekf.update(sample(), u)
        assert estimate.load_torque[1] == loads[1]
        assert estimate.covariance[7, 7] == cov
        moved.append(estimate.load_torque[[0, 2]])
    assert np.ptp(np.array(moved), axis=0).min() > 0.0  # the free ones still learn
    ekf.set_slipping(None)
    assert ekf.update(sample(), u).load_torque[1] != loads[1]
    with pytest.raises(ValueError, match="slipping"):
        ekf.set_slipping(np.ones(4, dtype=bool))


def test_survives_lost_samples_and_keeps_voltages_within_limits():
    """Dropouts (20 % of samples) on a slippery floor: the estimator holds its estimate over a
    lost sample, the MPC's supervisor predicts, and no voltage leaves ±U_max."""
    from mecanum_mpc.faults import FaultKind, FaultSpec

    reference = generate_reference(load_scenario("paper_step"), DT)
    faults = (FaultSpec(FaultKind.DROPOUT, wheel=1, probability=0.2),)
    plant = Simulator(
        PlantConfig(params=PAPER.replace(friction_coefficient=0.3), faults=faults, seed=3)
    )
    controller = make_controller("lmpc", PAPER, ControllerOptions(adaptive_traction=True))
    log = run_closed_loop(plant, controller, reference)
    metrics = compute_metrics(log, plant.params)
    assert metrics.samples_lost > 0
    assert metrics.steps_voltage_above_1 == 0
    assert np.abs(log.commanded_voltages).max() <= PAPER.supply_voltage_v
    assert metrics.steps_slipping < 50  # 465 of 482 without adaptation, no dropouts


@pytest.mark.slow
def test_four_wheels_nominal_quiet_and_slippery_floor_better():
    """mecanum4 (m_eff three times the paper robot's, internal forces, load transfer) on
    aggressive: no false slip at μ = 0.8; at μ = 0.45 measured 160 -> 27 slipping steps and
    a peak slip of 791 -> 31 mm/s (seed 1)."""
    platform = resolve_platform("mecanum4")
    reference = generate_reference(
        load_scenario("aggressive"), DT, platform, policy=EnvelopePolicy.PASS
    )
    results = {}
    for mu, adaptive in ((0.8, True), (0.45, False), (0.45, True)):
        true = platform.replace(friction_coefficient=mu)
        plant = Simulator(PlantConfig(params=true, seed=1, **NOISY))
        options = ControllerOptions(adaptive_traction=adaptive, step_budget_s=OFFLINE_STEP_BUDGET_S)
        controller = make_controller("lmpc", platform, options)
        log = run_closed_loop(plant, controller, reference)
        results[mu, adaptive] = (compute_metrics(log, plant.params), controller)
    nominal, controller = results[0.8, True]
    assert controller.slip_steps == 0
    assert nominal.steps_slipping == 0
    plain, adaptive = results[0.45, False][0], results[0.45, True][0]
    assert plain.steps_slipping >= 120
    assert adaptive.steps_slipping <= 45
    assert adaptive.peak_slip_m_s < 0.1 * plain.peak_slip_m_s


@pytest.mark.slow
def test_rti_takes_the_bound_too():
    """The NMPC's real-time iteration behind the same wrapper: paper_step on μ = 0.3,
    measured 465 -> 5 slipping steps of 482 (seed 1)."""
    reference = generate_reference(load_scenario("paper_step"), DT)
    counts = {}
    for adaptive in (False, True):
        plant = Simulator(
            PlantConfig(params=PAPER.replace(friction_coefficient=0.3), seed=1, **NOISY)
        )
        options = ControllerOptions(adaptive_traction=adaptive, step_budget_s=OFFLINE_STEP_BUDGET_S)
        controller = make_controller("nmpc-rti", PAPER, options)
        log = run_closed_loop(plant, controller, reference)
        counts[adaptive] = compute_metrics(log, plant.params).steps_slipping
    assert counts[False] >= 400
    assert counts[True] <= 15
