"""The bound handed on: probing in steps, the regrip bound, and the grid's scenario, platform
and floor (issue 13)."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from mecanum_mpc.envelope import capability_envelope
from mecanum_mpc.floor import resolve_floor
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.platform_file import resolve_platform
from mecanum_mpc.reference import EnvelopePolicy, generate_reference
from mecanum_mpc.scenario import list_scenarios, load_scenario
from mecanum_mpc.traction_bounds import FrictionBounds, TractionTuning

DT = 0.01
BENCH = Path(__file__).resolve().parent.parent / "benchmarks"
FAST_REVERSAL = BENCH / "scenarios" / "fast_reversal.toml"
RAISED_CG = BENCH / "platforms" / "kubela2008_cg10.toml"
SLIP, ROLL = np.array([True]), np.array([False])


def _after_a_slip(mu: float, tuning: TractionTuning) -> FrictionBounds:
    bounds = FrictionBounds(1, 0.8, tuning)
    bounds.update(SLIP, np.array([mu]), DT)
    return bounds


def test_regrip_bound_while_slipping_then_the_margin_alone():
    """With a fixed regrip cut (regrip_time_s 0): a slipping wheel is handed (1 − regrip)·μ;
    once it rolls, (1 − margin)·μ."""
    tuning = TractionTuning(regrip_margin=0.3, regrip_time_s=0.0)
    bounds = _after_a_slip(0.3, tuning)
    assert bounds.bound()[0] == pytest.approx((1 - tuning.regrip_margin) * 0.3)
    assert bounds.friction[0] == pytest.approx((1 - tuning.margin) * 0.3)
    bounds.update(ROLL, np.array([0.2]), DT)
    assert bounds.bound()[0] == pytest.approx((1 - tuning.margin) * 0.3)
    off = TractionTuning(regrip_margin=0.0, regrip_time_s=0.0)  # no regrip bound: the margin
    assert _after_a_slip(0.3, off).bound()[0] == pytest.approx((1 - off.margin) * 0.3)


def test_probing_is_handed_on_in_steps_while_the_estimate_ramps():
    """μ̂ grows at the documented rate; the bound stays until μ̂ is one step above it, then
    jumps to μ̂ at once: no sample raises it by less than the step."""
    tuning = TractionTuning()
    bounds = _after_a_slip(0.3, tuning)
    start = bounds.friction[0]
    mu_hat, handed = [], []
    for _ in range(400):
        bounds.update(ROLL, np.array([bounds.bound()[0]]), DT)  # riding the bound: tested
        mu_hat.append(bounds.friction[0])
        handed.append(bounds.bound()[0])
    mu_hat, handed = np.array(mu_hat), np.array(handed)
    assert mu_hat[-1] > start * (1 + tuning.probe_step) ** 2  # it did probe (several steps)
    assert np.all(handed <= mu_hat + 1e-15)  # never above the estimate
    raises = np.flatnonzero(np.diff(handed) > 0)
    assert len(raises) >= 2
    ratios = handed[raises + 1] / handed[raises]
    below_cap = handed[raises + 1] < 0.8  # the last raise may land on the platform's μ
    assert np.all(ratios[below_cap] >= 1 + tuning.probe_step - 1e-12)
    assert handed[-1] == 0.8
    # Each raise lands on μ̂ (the bound catches up whole), not beyond it.
    np.testing.assert_array_equal(handed[raises + 1], mu_hat[raises + 1])
    # A ramp (probe_step 0) hands μ̂ on as it grows.
    ramp = _after_a_slip(0.3, TractionTuning(probe_step=0.0))
    for _ in range(100):
        ramp.update(ROLL, np.array([ramp.bound()[0]]), DT)
    assert ramp.bound()[0] == ramp.friction[0]


def test_a_cut_is_handed_on_at_once():
    tuning = TractionTuning()
    bounds = _after_a_slip(0.5, tuning)
    for _ in range(300):
        bounds.update(ROLL, np.array([bounds.bound()[0]]), DT)
    before = bounds.bound()[0]
    bounds.update(SLIP, np.array([0.3]), DT)
    bounds.update(ROLL, np.array([0.2]), DT)
    assert bounds.bound()[0] == pytest.approx((1 - tuning.margin) * 0.3)
    assert bounds.bound()[0] < before


def test_fast_reversal_fits_the_nominal_envelope_and_reverses_its_turn():
    scenario = load_scenario(FAST_REVERSAL)
    for params in (PlatformParams(), resolve_platform(str(RAISED_CG))):
        assert capability_envelope(params).fits(scenario)
    reference = generate_reference(scenario, DT, policy=EnvelopePolicy.PASS)
    yaw = reference.body_velocity[:, 2]
    turning = yaw[np.abs(yaw) > 1.0]
    assert np.count_nonzero(np.diff(np.sign(turning))) >= 3  # left, right, left, right
    assert np.abs(reference.body_velocity[:, 0]).max() > 0.8  # fast: ±0.85 m/s
    assert reference.body_velocity[-1] == pytest.approx(np.zeros(3), abs=1e-9)
    # Shipped beside the benchmarks: the shipped scenarios (and their tables) are unchanged.
    assert scenario.name not in list_scenarios()


def test_raised_cg_variant_is_the_paper_robot_but_for_its_cg():
    paper = resolve_platform("kubela2008")
    raised = resolve_platform(str(RAISED_CG))
    assert raised.cg_height_m == 0.10
    assert raised.replace(cg_height_m=0.0, name=paper.name, description=paper.description) == paper
    # The envelope works on it for every shipped scenario (it crashed on rounding once).
    envelope = capability_envelope(raised)
    for name in list_scenarios():
        demand = envelope.demand(load_scenario(name))
        assert math.isfinite(demand.friction_effort)
        assert math.isfinite(demand.voltage_v)


def test_wet_band_lies_across_the_fast_reversal():
    band = resolve_floor("wet_band")
    assert band.friction_at(0.3, 0.7) == 0.3
    assert band.friction_at(0.3, 0.2) == 0.8
    reference = generate_reference(load_scenario(FAST_REVERSAL), DT, policy=EnvelopePolicy.PASS)
    on_band = [band.friction_at(x, y) == 0.3 for x, y, _ in reference.pose]
    # Crossed mid-run, not from the start nor to the end.
    assert not on_band[0]
    assert not on_band[-1]
    assert 0.1 < np.mean(on_band) < 0.6


def test_grid_covers_issue_13s_cases_and_summarises_the_goals():
    sys.path.insert(0, str(BENCH))
    import floor_grid as fg

    cases = fg.grid_cases()
    # 5 μ × (uniform + wet except at the nominal 0.8) × 2 CG × 4 scenarios × 2 × 2.
    assert len(cases) == 9 * 2 * 4 * 2 * 2
    assert len(set(cases)) == len(cases)
    case = fg.Case("cg0", "aggressive", 0.3, "uniform", "lmpc", True)

    def outcome(slipping, peak, flagged=0, mu=0.3, adaptive=True):
        c = fg.Case("cg0", "aggressive", mu, "uniform", "lmpc", adaptive)
        return fg.Outcome(c, 475, slipping, peak, 0.1, 0.2, flagged, 0, 0, 1.0)

    lines = fg.summary([outcome(20, 0.1), outcome(10, 0.2), outcome(0, 0.003, 1, mu=0.8)])
    assert "runs above 3 %: 1" in lines[0]  # 20/475 = 4.2 %, 10/475 = 2.1 %
    assert "runs above 150 mm/s: 1" in lines[1]
    assert "1 of 1 adaptive runs with a false slip detection" in lines[3]
    assert "| 0 | aggressive | 0.3 | uniform | lmpc+traction |" in fg.row(outcome(20, 0.1))
    assert case in cases
