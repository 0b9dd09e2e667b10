"""The floor prior (``TractionTuning.floor_prior``, issue 13): what one wheel's slip measured
becomes the bound of the wheels that know no better, and their probing lifts it again.

Expected values follow from the rule as stated (a measured μ less the margin, the proven
traction less the margin, the probing's hold, rate and step) on hand-built sample sequences,
and for the wrapper from a hand-built slip on the simulator (8 V against −8 V spins two wheels
on a floor of μ 0.3, the third carries nothing).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from mecanum_mpc.controllers.adaptive_traction import AdaptiveTractionController
from mecanum_mpc.controllers.base import ControlResult
from mecanum_mpc.model import PlatformModel
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.signals import ReferencePreview
from mecanum_mpc.simulator import PlantConfig, Simulator
from mecanum_mpc.traction import TractionEstimator
from mecanum_mpc.traction_bounds import FrictionBounds, TractionTuning

DT = 0.01
PAPER = PlatformParams()
ROLL3 = np.zeros(3, dtype=bool)
SLIP0 = np.array([True, False, False])


def test_a_slip_is_the_prior_under_a_wheel_that_proved_less_and_only_there():
    """Wheel 0 slips at 0.30: μ_0 = 0.95·0.30. Wheel 1 carried 0.10 (proved 0.095): its prior
    is 0.285. Wheel 2 carried 0.50 without slipping (proved 0.475 > 0.285, another floor):
    none. μ̂ itself is untouched (the prior is a separate ceiling)."""
    bounds = FrictionBounds(3, 0.8, TractionTuning())
    bounds.update(SLIP0, np.array([0.30, 0.10, 0.50]), DT)
    margin = bounds.tuning.margin
    assert bounds.friction[0] == pytest.approx((1 - margin) * 0.30)
    np.testing.assert_array_equal(bounds.friction[1:], 0.8)
    prior = bounds.prior_bound()
    assert prior[0] == math.inf  # its own slip: its own bound
    assert prior[1] == pytest.approx((1 - margin) * 0.30)
    assert prior[2] == math.inf


def test_the_least_of_this_samples_slips_is_the_prior():
    bounds = FrictionBounds(3, 0.8, TractionTuning())
    bounds.update(np.array([True, True, False]), np.array([0.40, 0.30, 0.0]), DT)
    assert bounds.prior_bound()[2] == pytest.approx(0.95 * 0.30)


def test_the_prior_is_probed_up_after_the_hold_in_steps_and_then_ends():
    """Carried at 0.9 of the prior (tested), the prior stays for the hold (0.5 s), then grows
    by 0.3/s and is handed on in 16 % steps: the first step after ln(1.16)/ln(1 + 0.3·dt)
    samples of probing; once it reaches μ̂ (0.8) it says nothing more (inf)."""
    t = TractionTuning()
    bounds = FrictionBounds(3, 0.8, t)
    bounds.update(SLIP0, np.array([0.30, 0.0, 0.0]), DT)
    start = bounds.prior_bound()[1]
    history = []
    for _ in range(2000):
        prior = bounds.prior_bound()
        used = np.array([0.0, 0.9 * prior[1] if np.isfinite(prior[1]) else 0.0, 0.0])
        bounds.update(ROLL3, used, DT)
        history.append(bounds.prior_bound()[1])
    history = np.array(history)
    hold = round(t.probe_hold_s / DT)
    steps = math.ceil(math.log(1 + t.probe_step) / math.log(1 + t.probe_rate_per_s * DT))
    first = int(np.flatnonzero(history != start)[0])
    # history[k] follows the (k + 2)-th update, the prior's clock then reads (k + 2)·dt: it
    # probes from k = hold − 2 on, and the step is released at the steps-th growth.
    assert abs(first - (hold - 2 + steps - 1)) <= 1
    assert history[first] == pytest.approx(start * (1 + t.probe_step), rel=0.01)
    finite = history[np.isfinite(history)]
    assert np.all(np.diff(finite) >= 0.0)  # probing only raises it
    assert history[-1] == math.inf  # reached the wheel's own μ̂


def test_a_wheels_own_slip_ends_its_prior():
    bounds = FrictionBounds(3, 0.8, TractionTuning())
    bounds.update(SLIP0, np.array([0.30, 0.0, 0.0]), DT)
    assert np.isfinite(bounds.prior_bound()[1])
    bounds.update(np.array([False, True, False]), np.array([0.0, 0.5, 0.0]), DT)
    assert bounds.prior_bound()[1] == math.inf
    assert bounds.friction[1] == pytest.approx(0.95 * 0.5)


def test_a_later_slip_on_a_lower_floor_lowers_the_prior_a_higher_one_does_not_raise_it():
    bounds = FrictionBounds(3, 0.8, TractionTuning())
    bounds.update(SLIP0, np.array([0.30, 0.0, 0.0]), DT)
    # Still slipping, riding its bound (0.25 >= 0.8·0.285): the least within a slip.
    bounds.update(np.array([True, False, False]), np.array([0.25, 0.0, 0.0]), DT)
    assert bounds.prior_bound()[1] == pytest.approx(0.95 * 0.25)
    bounds.update(ROLL3, np.zeros(3), DT)
    bounds.update(np.array([False, False, True]), np.array([0.0, 0.0, 0.40]), DT)
    assert bounds.prior_bound()[1] == pytest.approx(0.95 * 0.25)


def test_a_continuing_slip_that_carried_less_than_it_was_handed_measures_nothing():
    """A wheel flagged again while it carried 0.10 under a bound of 0.285 was asked for 0.10,
    not for μN (it may have regripped): μ̂ keeps the slip's 0.285; a reading that rides the
    bound (0.25 >= 0.8·0.285) still lowers it."""
    bounds = FrictionBounds(1, 0.8, TractionTuning())
    slip = np.array([True])
    bounds.update(slip, np.array([0.30]), DT)
    bounds.update(slip, np.array([0.10]), DT)
    assert bounds.friction[0] == pytest.approx(0.95 * 0.30)
    bounds.update(slip, np.array([0.25]), DT)
    assert bounds.friction[0] == pytest.approx(0.95 * 0.25)


def test_off_there_is_no_prior():
    bounds = FrictionBounds(3, 0.8, TractionTuning(floor_prior=False))
    bounds.update(SLIP0, np.array([0.30, 0.0, 0.0]), DT)
    assert np.all(bounds.prior_bound() == math.inf)


class _HeldVoltages:
    """A stand-in MPC: always the same voltages; records the bounds it is handed."""

    sample_time_s, horizon, name = DT, 3, "held"

    def __init__(self, voltages):
        self.voltages = np.asarray(voltages, dtype=float)
        self.mu = np.full(3, PAPER.friction_coefficient)

    def reset(self):
        pass

    def set_traction(self, mu):
        self.mu = np.array(mu, dtype=float)

    def step(self, time_s, measurement, preview):
        return ControlResult(voltages=self.voltages.copy())


def test_the_wrapper_hands_the_prior_on_under_the_wheel_that_carries_nothing():
    """8 V against −8 V at μ 0.3 spins wheels 0 and 1 (both slip and measure about 0.3);
    wheel 2 carries nothing, so it has proven nothing: the bound handed on under it is the
    least μ the other two measured (0.95·0.3, to 5 % below), while its own μ̂ stays the
    platform's."""
    inner = _HeldVoltages([8.0, -8.0, 0.0])
    estimator = TractionEstimator(PlatformModel(PAPER), DT)
    wrapper = AdaptiveTractionController(inner, estimator)
    sim = Simulator(PlantConfig(params=PAPER.replace(friction_coefficient=0.3), seed=0))
    preview = ReferencePreview(
        time_s=np.arange(4) * DT, body_velocity=np.zeros((4, 3)), body_acceleration=np.zeros((4, 3))
    )
    measurement = sim.reset()
    wrapper.step(0.0, measurement, preview)  # step 0: no interval to evaluate yet
    measurement = sim.step(inner.voltages, DT)
    estimate = wrapper.step(DT, measurement, preview).traction  # the first interval's
    assert estimate.slipping[:2].all()
    assert estimator.friction[2] == PAPER.friction_coefficient
    # The measured μ under-reads a little (the wheels rolled for part of the interval): the
    # safe side, within 5 %.
    measured = (1 - estimator.tuning.margin) * 0.3
    assert 0.95 * measured <= inner.mu[2] <= 1.01 * measured
    assert inner.mu[2] == pytest.approx(estimator.friction[:2].min())
    np.testing.assert_array_equal(estimate.bound, inner.mu)  # what is logged is what was set
