"""The cautious launch on demand, the regrip cut and the shared probe hold (issue 13).

Expected values come from the physics each rule states, written here from the motor
constants (the launch's margin, a slipping wheel's regrip rate), from hand-built sample
sequences, and for the wrapper from a stand-in MPC whose plans are set by the test.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from mecanum_mpc.controllers.adaptive_traction import AdaptiveTractionController
from mecanum_mpc.controllers.base import ControlResult
from mecanum_mpc.controllers.registry import ControllerOptions, make_controller
from mecanum_mpc.controllers.tuning import OFFLINE_STEP_BUDGET_S
from mecanum_mpc.model import PlatformModel
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.signals import Measurement, ReferencePreview
from mecanum_mpc.simulator import PlantConfig, Simulator
from mecanum_mpc.traction import TractionEstimator
from mecanum_mpc.traction_bounds import FrictionBounds, TractionTuning

DT = 0.01
PAPER = PlatformParams()
REST = Measurement(motor_speeds=np.zeros(3), currents=np.zeros(3))
ROLL3 = np.zeros(3, dtype=bool)


# The cap ------------------------------------------------------------------------------
def test_cap_is_the_proven_traction_plus_the_launch_margin():
    """cap = max(μ_t, μ_f) + (μ_0 − μ_f): untested, μ_0; after carrying 0.5 without a slip,
    0.5 + (μ_0 − 0.3); never above the platform's μ."""
    tuning = TractionTuning(proof_memory_s=0.0)
    start = np.array([0.52, 0.52, 0.52])
    bounds = FrictionBounds(3, 0.8, tuning, start)
    np.testing.assert_array_equal(bounds.bound(), 0.8)  # on demand: μ̂ is the platform's
    np.testing.assert_allclose(bounds.launch_bound(), start)
    bounds.update(ROLL3, np.array([0.5, 0.1, 0.75]), DT)
    np.testing.assert_allclose(bounds.launch_bound()[:2], [0.5 + 0.22, 0.52])
    # Wheel 2's cap reached μ: its launch is over (inf); without a fading proof it stays over.
    assert bounds.launch_bound()[2] == math.inf
    bounds.update(ROLL3, np.zeros(3), DT)
    assert bounds.launch_bound()[2] == math.inf


def test_the_proof_fades_with_its_memory_and_a_slip_is_a_proof():
    """With proof_memory_s = τ the proven traction decays as exp(−t/τ) while the wheel
    carries less; a slip proves the μ it measured (the cap stays above the bound)."""
    tau = 0.5
    tuning = TractionTuning(proof_memory_s=tau)
    bounds = FrictionBounds(1, 0.8, tuning, np.array([0.52]))
    bounds.update(np.array([False]), np.array([0.55]), DT)
    np.testing.assert_allclose(bounds.launch_bound(), 0.55 + 0.22)
    for _ in range(10):  # 0.1 s carrying nothing
        bounds.update(np.array([False]), np.array([0.0]), DT)
    faded = 0.55 * math.exp(-10 * DT / tau)
    np.testing.assert_allclose(bounds.launch_bound(), faded + 0.22, rtol=1e-9)
    for _ in range(100):  # long forgotten: back to the floor's assumption, μ_0
        bounds.update(np.array([False]), np.array([0.0]), DT)
    np.testing.assert_allclose(bounds.launch_bound(), 0.52)
    bounds.update(np.array([True]), np.array([0.35]), DT)
    np.testing.assert_allclose(bounds.launch_bound(), 0.35 + 0.22)
    assert bounds.launch_bound()[0] > bounds.bound()[0]


def test_fixed_launch_has_no_cap():
    bounds = FrictionBounds(2, 0.8, TractionTuning(launch_on_demand=False), np.full(2, 0.52))
    np.testing.assert_array_equal(bounds.bound(), 0.52)
    assert np.isinf(bounds.launch_bound()).all()


# The regrip cut -----------------------------------------------------------------------
@pytest.mark.parametrize(("cut", "expected"), [(0.01, 0.05), (0.2, 0.2), (0.9, 0.3)])
def test_regrip_cut_is_clipped_between_the_margin_and_regrip_margin(cut, expected):
    tuning = TractionTuning(regrip_margin=0.3, regrip_time_s=0.01, margin=0.05)
    bounds = FrictionBounds(1, 0.8, tuning)
    bounds.update(np.array([True]), np.array([0.3]), DT, regrip_cut=np.array([cut]))
    assert bounds.bound()[0] == pytest.approx((1 - expected) * 0.3)
    bounds.update(np.array([False]), np.array([0.2]), DT, regrip_cut=np.array([cut]))
    assert bounds.bound()[0] == pytest.approx((1 - tuning.margin) * 0.3)  # rolls: the margin


def test_estimators_regrip_cut_stops_the_estimated_slip_within_its_time():
    """A wheel spun by 8 V against −8 V at μ 0.3 (a hand-built slip): the bound handed on is
    (1 − c)·|F̂|/N with c = m_eff·ŝ/(τ_r·|F̂|), m_eff = J_u/a² from the motor constants: the
    cut whose deficit c·|F̂| stops ŝ within τ_r (clipped to [margin, regrip_margin])."""
    tuning = TractionTuning()
    model = PlatformModel(PAPER)
    c = model.motor_constants
    m_eff = c.drive_inertia_kgm2 / np.asarray(model.contact_levers) ** 2
    sim = Simulator(PlantConfig(params=PAPER.replace(friction_coefficient=0.3), seed=0))
    estimator = TractionEstimator(model, DT, tuning)
    estimator.update(0.0, sim.reset(), np.zeros(3))
    u = np.array([8.0, -8.0, 0.0])
    estimate = estimator.update(DT, sim.step(u, DT), u)
    assert estimate.slipping[:2].all()
    force = np.abs(estimate.contact_force_n)
    cut = m_eff * np.maximum(estimate.slip_speed_m_s, 0) / (tuning.regrip_time_s * force)
    cut = np.clip(cut, tuning.margin, tuning.regrip_margin)
    used = force / estimate.normal_loads_n
    np.testing.assert_allclose(estimate.bound[:2], ((1 - cut) * used)[:2], rtol=1e-9)
    assert estimate.bound[2] == PAPER.friction_coefficient


# The shared hold ----------------------------------------------------------------------
def test_a_wheel_finding_anothers_floor_takes_its_hold_doubled():
    """Wheel 0 slipped twice on 0.3 (its hold doubled to 1 s); wheel 1 then finds 0.3 too:
    its hold is 2 s (the floor confirmed once more), so it does not probe before then.
    Wheel 2 finds 0.5 (another floor): the first hold, 0.5 s."""
    tuning = TractionTuning()
    bounds = FrictionBounds(3, 0.8, tuning)
    slip0 = np.array([True, False, False])
    bounds.update(slip0, np.array([0.3, 0.0, 0.0]), DT)
    held = round(tuning.probe_hold_s / DT)
    for _ in range(held + 60):  # past the hold, probing (riding the bound)
        bounds.update(ROLL3, np.array([bounds.bound()[0], 0.0, 0.0]), DT)
    bounds.update(slip0, np.array([0.3, 0.0, 0.0]), DT)  # the same floor while probing
    bounds.update(np.array([False, True, True]), np.array([0.0, 0.3, 0.5]), DT)
    friction = bounds.friction.copy()
    steps = []
    for _ in range(300):
        bounds.update(ROLL3, bounds.friction * np.array([0.0, 1.0, 1.0]), DT)
        steps.append(bounds.friction.copy())
    steps = np.array(steps)
    first_raise = [int(np.flatnonzero(steps[:, i] > friction[i])[0]) for i in (1, 2)]
    assert abs(first_raise[0] - 4 * held) <= 1  # 2 s: twice wheel 0's doubled hold
    assert abs(first_raise[1] - held) <= 1  # a new floor: the first hold
    off = FrictionBounds(2, 0.8, TractionTuning(shared_floor_hold=False))
    off.update(np.array([True, False]), np.array([0.3, 0.0]), DT)
    off.update(np.array([False, True]), np.array([0.0, 0.3]), DT)
    assert off._hold[1] == tuning.probe_hold_s


# The wrapper --------------------------------------------------------------------------
class _PlannedMPC:
    """A stand-in MPC: records the bounds it is handed, returns the plans it is given."""

    sample_time_s, horizon, name = DT, 3, "planned"

    def __init__(self, efforts):
        self.efforts = list(efforts)
        self.handed = []
        self.mu = np.full(3, PAPER.friction_coefficient)

    def reset(self):
        pass

    def set_traction(self, mu):
        self.mu = np.array(mu, dtype=float)

    def step(self, time_s, measurement, preview):
        self.handed.append(self.mu.copy())
        effort = self.efforts.pop(0)
        return ControlResult(voltages=np.zeros(3), predicted_friction_effort=effort)


def _wrapped(efforts) -> tuple[AdaptiveTractionController, _PlannedMPC]:
    inner = _PlannedMPC(efforts)
    estimator = TractionEstimator(PlatformModel(PAPER), DT)
    return AdaptiveTractionController(inner, estimator), inner


def _preview() -> ReferencePreview:
    return ReferencePreview(
        time_s=np.arange(4) * DT, body_velocity=np.zeros((4, 3)), body_acceleration=np.zeros((4, 3))
    )


def test_cap_is_handed_only_where_the_last_plan_asks_for_more():
    """Plan 0 (no forecast yet: every wheel capped) asks, for interval 1, 0.2/0.7/0.9 of the
    bound 0.52 (the last one saturated: it rides the cap); step 1 caps wheel 2 only (0.52·0.2
    and 0.52·0.7 are within the caps; a saturated plan would ask more). Plan 1 then asks
    0.1 of μ everywhere: step 2 hands μ on."""
    cap0 = TractionEstimator(PlatformModel(PAPER), DT).last_estimate.launch_bound
    plans = [
        np.array([[0.1, 0.1, 0.1], [0.2, 0.7, 0.99], [0.2, 0.7, 0.99]]),
        np.array([[0.1, 0.1, 0.1], [0.1, 0.1, 0.1], [0.1, 0.1, 0.1]]),
        np.array([[0.1, 0.1, 0.1], [0.1, 0.1, 0.1], [0.1, 0.1, 0.1]]),
    ]
    ctl, inner = _wrapped(plans)
    for k in range(3):
        ctl.step(k * DT, REST, _preview())
    np.testing.assert_allclose(inner.handed[0], cap0)  # no plan to forecast from
    np.testing.assert_allclose(inner.handed[1][:2], 0.8)
    assert inner.handed[1][2] == pytest.approx(cap0[2])
    np.testing.assert_allclose(inner.handed[2], 0.8)
    # The log's bound is what was handed on.
    assert ctl.last_traction.bound == pytest.approx(inner.handed[2])


def test_a_plan_without_efforts_is_no_forecast():
    plans = [np.array([[0.1] * 3] * 3), None]
    ctl, inner = _wrapped(plans)
    cap0 = ctl.estimator.last_estimate.launch_bound
    ctl.step(0.0, REST, _preview())
    ctl.step(DT, REST, _preview())
    np.testing.assert_allclose(inner.handed[1], 0.8)  # plan 0 asked little
    ctl._forecast = ctl._asked(ControlResult(voltages=np.zeros(3)), 1, cap0)
    assert np.isinf(ctl._forecast).all()


@pytest.mark.parametrize("kind", ["lmpc", "nmpc-rti"])
def test_prepared_smooth_start_is_the_plain_controllers_step0(kind):
    """A gentle start (0.3 m/s², about 0.04·g): the prepared plan asks far less than the cap,
    so step 0 is the plain MPC's step 0 to the bit; a hard one (6 m/s², beyond the cap's
    0.52·g) is prepared under the cap and its first interval asks no wheel for more."""
    options = ControllerOptions(horizon=15, step_budget_s=OFFLINE_STEP_BUDGET_S)
    n = 16

    def preview(a):
        """Accelerating from rest at a [m/s²] along x."""
        t = np.arange(n) * DT
        return ReferencePreview(
            time_s=t,
            body_velocity=np.outer(a * t, [1.0, 0.0, 0.0]),
            body_acceleration=np.tile([a, 0.0, 0.0], (n, 1)),
        )

    def adaptive():
        inner = make_controller(kind, PAPER, options)
        return AdaptiveTractionController(inner, TractionEstimator(PlatformModel(PAPER), DT))

    gentle = preview(0.3)
    plain = make_controller(kind, PAPER, options)
    plain.prepare(gentle, REST)
    ctl = adaptive()
    ctl.prepare(gentle, REST)
    np.testing.assert_array_equal(
        ctl.step(0.0, REST, gentle).voltages, plain.step(0.0, REST, gentle).voltages
    )
    hard = preview(6.0)
    ctl = adaptive()
    ctl.prepare(hard, REST)
    result = ctl.step(0.0, REST, hard)
    cap = ctl.estimator.last_estimate.launch_bound
    handed = ctl.last_traction.bound
    assert np.any(handed < PAPER.friction_coefficient)
    asked = np.abs(result.predicted_friction_effort[0]) * handed
    assert np.all(asked <= cap * 1.01)
