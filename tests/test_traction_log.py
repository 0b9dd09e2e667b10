"""μ̂ in the closed-loop log: the traction estimate behind each step's bound is recorded, saved
and plotted (issue 13)."""

from __future__ import annotations

import numpy as np
import pytest

from mecanum_mpc.cli import main
from mecanum_mpc.closed_loop import ClosedLoopLog, run_closed_loop
from mecanum_mpc.controllers.registry import ControllerOptions, make_controller
from mecanum_mpc.controllers.tuning import OFFLINE_STEP_BUDGET_S
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.plots import closed_loop_figure
from mecanum_mpc.reference import EnvelopePolicy, generate_reference
from mecanum_mpc.scenario import load_scenario
from mecanum_mpc.simulator import PlantConfig, Simulator

PAPER = PlatformParams()
TRUE_MU = 0.3
NOISY = {"speed_noise_std_rad_s": 0.3, "speed_quantum_rad_s": 0.15, "current_noise_std_a": 0.02}
_TRACTION = (
    "estimated_friction",
    "traction_confidence",
    "friction_bound",
    "traction_bound_n",
    "traction_slipping",
)


def _run(adaptive: bool, duration_s: float = 1.0) -> ClosedLoopLog:
    """paper_step on a floor of μ 0.3 (the controller believes 0.8): it slips at once."""
    reference = generate_reference(load_scenario("paper_step"), 0.01, policy=EnvelopePolicy.PASS)
    plant = Simulator(
        PlantConfig(params=PAPER.replace(friction_coefficient=TRUE_MU), seed=1, **NOISY)
    )
    options = ControllerOptions(adaptive_traction=adaptive, step_budget_s=OFFLINE_STEP_BUDGET_S)
    controller = make_controller("lmpc", PAPER, options)
    return run_closed_loop(plant, controller, reference, duration_s=duration_s)


@pytest.fixture(scope="module")
def adaptive_log() -> ClosedLoopLog:
    return _run(True)


def test_the_bound_starts_at_the_belief_and_lands_below_the_true_floor(adaptive_log):
    log = adaptive_log
    flagged = log.traction_slipping.any(axis=1)
    assert flagged.any()
    first = int(np.argmax(flagged))
    # Before the first slip nothing is known: the platform's μ under every wheel.
    np.testing.assert_array_equal(log.estimated_friction[:first], PAPER.friction_coefficient)
    # A wheel flagged slipping carries F = μ_true·N: its bound is μ_true less the 5 % margin
    # (±5 % for what the estimate reads of the slip's force).
    wheel = int(np.argmax(log.traction_slipping[first]))
    np.testing.assert_allclose(log.estimated_friction[first, wheel], 0.95 * TRUE_MU, rtol=0.05)
    # The slip itself is the plant's: the estimator's flag follows a true slip.
    assert np.abs(log.slip_velocity_peak[: first + 1]).max() > 0.01


def test_force_bound_is_mu_times_the_static_loads(adaptive_log):
    """CG at floor height: N_i = m·g/3 on every wheel, whatever the bound."""
    log = adaptive_log
    evaluated = np.isfinite(log.traction_bound_n).all(axis=1)
    assert evaluated[1:].mean() > 0.95  # all but the first sample (no interval before it)
    loads = log.traction_bound_n[evaluated] / log.friction_bound[evaluated]
    np.testing.assert_allclose(loads, PAPER.mass_kg * PAPER.gravity_m_per_s2 / 3, rtol=1e-3)
    confidence = log.traction_confidence
    assert np.all((confidence >= 0.0) & (confidence <= 1.0))


def test_traction_columns_round_trip_and_are_empty_without_adaptation(adaptive_log, tmp_path):
    loaded = ClosedLoopLog.load(adaptive_log.save(tmp_path / "adaptive.npz"))
    for name in _TRACTION:
        np.testing.assert_array_equal(getattr(loaded, name), getattr(adaptive_log, name))
    plain = _run(False, duration_s=0.1)
    assert np.isnan(plain.estimated_friction).all()
    assert np.isnan(plain.traction_bound_n).all()
    assert not plain.traction_slipping.any()
    # A log written before these columns existed loads with them empty.
    path = plain.save(tmp_path / "plain.npz")
    with np.load(path, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files if k not in _TRACTION}
    np.savez(tmp_path / "old.npz", **arrays)
    old = ClosedLoopLog.load(tmp_path / "old.npz")
    assert np.isnan(old.traction_confidence).all()
    assert not old.traction_slipping.any()


def test_run_plot_has_the_traction_panels_only_with_adaptation(adaptive_log):
    def labels(log):
        return [ax.get_ylabel() for ax in closed_loop_figure(log, PAPER).axes]

    adapted = labels(adaptive_log)
    assert any(label.startswith("friction bound μ̂") for label in adapted)
    assert any(label.startswith("confidence of μ̂") for label in adapted)
    plain = labels(_run(False, duration_s=0.1))
    assert not any("μ̂" in label for label in plain)


def test_cli_save_keeps_the_estimate(tmp_path, capsys):
    path = tmp_path / "run.npz"
    args = ["run", "--adaptive-traction", "--mu", "0.3", "--duration", "0.3", "--quiet"]
    assert main([*args, "--save", str(path)]) == 0, capsys.readouterr().err
    log = ClosedLoopLog.load(path)
    assert np.isfinite(log.estimated_friction).all()
    assert log.estimated_friction.min() < 0.5  # the floor of μ 0.3 was found
