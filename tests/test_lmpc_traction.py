"""``LinearMPC.set_traction``: the friction coefficient the controller assumes under each wheel.

The truths: the plant measures each wheel's effort against its own floor, so a controller told
the floor's μ must keep that effort within the bound where a controller that believes the
nominal μ does not; an effort is F/(μ·N), so halving one wheel's μ halves the force that
wheel may carry (its model effort, against the nominal μ, within half the bound); and a change
of μ with the CG at floor height is a change of the constraint vectors only (A untouched, no
new OSQP setup).
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

from mecanum_mpc.closed_loop import run_closed_loop
from mecanum_mpc.controllers.lmpc import LinearMPC, LMPCConfig
from mecanum_mpc.controllers.tuning import MPCTuning
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.reference import EnvelopePolicy, generate_reference
from mecanum_mpc.scenario import load_scenario
from mecanum_mpc.signals import ReferencePreview
from mecanum_mpc.simulator import PlantConfig, Simulator

PARAMS = PlatformParams()
DT = 0.01
EFFORT_TOL = 0.02  # as tests/test_lmpc_closed_loop.py (OSQP tolerance, in-interval curvature)


def controller() -> LinearMPC:
    tuning = MPCTuning(horizon=25, sample_time_s=DT, step_budget_s=60.0)
    return LinearMPC(LMPCConfig(params=PARAMS, tuning=tuning))


@functools.cache
def aggressive():
    return generate_reference(load_scenario("aggressive"), DT, PARAMS, EnvelopePolicy.PASS)


@pytest.mark.parametrize(
    "bad",
    [
        [0.8, 0.8],
        [0.8, 0.8, 0.8, 0.8],
        [0.8, 0.0, 0.8],
        [0.8, -0.1, 0.8],
        [0.8, float("nan"), 0.8],
        [0.8, float("inf"), 0.8],
        "high",
        0.8,
    ],
)
def test_bad_traction_is_refused_by_name_and_changes_nothing(bad):
    mpc = controller()
    mpc.set_traction([0.5, 0.6, 0.7])
    with pytest.raises(ValueError, match="traction mu must be 3 finite numbers > 0"):
        mpc.set_traction(bad)
    np.testing.assert_array_equal(mpc.traction, [0.5, 0.6, 0.7])


def test_reset_and_none_restore_the_platform_mu():
    mpc = controller()
    np.testing.assert_array_equal(mpc.traction, np.full(3, PARAMS.friction_coefficient))
    mpc.set_traction([0.3, 0.4, 0.5])
    mpc.reset()
    np.testing.assert_array_equal(mpc.traction, np.full(3, PARAMS.friction_coefficient))
    mpc.set_traction([0.3, 0.4, 0.5])
    mpc.set_traction(None)
    np.testing.assert_array_equal(mpc.traction, np.full(3, PARAMS.friction_coefficient))


def test_a_change_of_traction_changes_vectors_only():
    """CG at floor height: the loads are constant, so μ enters the bounds, not A."""
    mpc = controller()
    a_before = mpc.layout.a_data()
    hi_before = mpc._data.hi.copy()
    mpc.set_traction([0.4, 0.8, 0.2])
    np.testing.assert_array_equal(mpc.layout.a_data(), a_before)
    changed = np.flatnonzero(mpc._data.hi != hi_before)
    assert changed.size > 0
    assert set(changed.tolist()) <= set(mpc.layout.rows_friction.ravel().tolist())
    preview = ReferencePreview(
        DT * np.arange(26), np.tile([0.3, 0.0, 0.0], (26, 1)), np.zeros((26, 3))
    )
    mpc.step(0.0, np.zeros(6), preview)
    assert mpc.setup_count == 1


def test_halving_one_wheels_mu_halves_the_force_it_may_carry():
    """On ``aggressive`` the bound is active; with μ_2 halved, wheel 2's model effort (against
    the nominal μ) stays within half the bound and the plan's effort against the assumed μ
    within the bound, while with the nominal μ wheel 2 goes well above half."""
    mu = np.array([0.8, 0.4, 0.8])
    peaks = {}
    for name, traction in (("nominal", None), ("halved", mu)):
        mpc = controller()
        # Keep μ through the loop's reset: the closed loop resets the controller first.
        if traction is not None:
            reset = mpc.reset

            def reset_keeping(reset=reset, traction=traction, mpc=mpc):
                reset()
                mpc.set_traction(traction)

            mpc.reset = reset_keeping
        log = run_closed_loop(Simulator(PlantConfig(params=PARAMS)), mpc, aggressive())
        assert np.all(log.fallback == "none")
        peaks[name] = np.max(np.abs(log.demanded_friction_effort_peak), axis=0)
        if traction is not None:
            assert np.max(np.abs(log.predicted_friction_effort)) <= 1.0 + EFFORT_TOL
    assert peaks["nominal"][1] > 0.9
    assert peaks["halved"][1] <= 0.5 + EFFORT_TOL
    assert np.max(peaks["halved"]) <= 1.0 + EFFORT_TOL


@pytest.mark.slow  # two closed loops on aggressive (~5 s)
def test_told_the_true_floor_the_controller_stays_within_it():
    """Plant on μ = 0.4: believing 0.8 the MPC asks for more than the floor gives; told 0.4
    (all wheels) the plant's own effort stays within the bound."""
    plant = PlantConfig(params=PARAMS).with_friction_coefficient(0.4)
    believing = run_closed_loop(Simulator(plant), controller(), aggressive())
    assert np.max(np.abs(believing.demanded_friction_effort_peak)) > 1.5
    mpc = controller()
    reset = mpc.reset

    def reset_keeping():
        reset()
        mpc.set_traction([0.4, 0.4, 0.4])

    mpc.reset = reset_keeping
    told = run_closed_loop(Simulator(plant), mpc, aggressive())
    assert np.all(told.fallback == "none")
    assert np.max(np.abs(told.demanded_friction_effort_peak)) <= 1.0 + EFFORT_TOL
