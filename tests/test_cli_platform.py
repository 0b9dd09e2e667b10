"""``--platform`` on run, bench and sweep: the plant and the controllers' model on any platform,
a bad file refused before anything runs, and the paper's robot untouched without the flag."""

from __future__ import annotations

import csv
import pickle

import numpy as np
import pytest

from mecanum_mpc import cli
from mecanum_mpc.benchmark import PlantOptions, RunSpec, platform_label, run_one
from mecanum_mpc.closed_loop import ClosedLoopLog
from mecanum_mpc.controllers.registry import ControllerKind, ControllerOptions
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.platform_file import PLATFORM_DIR, resolve_platform
from mecanum_mpc.sweep import SweepGrid, run_case
from mecanum_mpc.sweep_summary import results_csv_rows

MECANUM4 = resolve_platform("mecanum4")


def _bad_platform_file(tmp_path):
    bad = tmp_path / "bad.toml"
    text = (PLATFORM_DIR / "mecanum4.toml").read_text()
    assert text.count("mass_kg = 20.0") == 1
    bad.write_text(text.replace("mass_kg = 20.0", "mass_kg = -3.0"))
    return bad


def test_run_on_mecanum4_drives_four_wheels(tmp_path, capsys):
    npz = tmp_path / "run.npz"
    args = ["run", "--platform", "mecanum4", "--controller", "pi", "--duration", "0.3"]
    assert cli.main([*args, "--save", str(npz), "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "\npi on paper_step (mecanum4, 4 wheels): 30 steps" in out
    # The paper's step (1, 0.2, 0) m/s needs more voltage than mecanum4's envelope budget:
    # an X-arranged wheel turns at (|v_x| + |v_y|)/R, whose back-EMF alone exceeds 85 % of
    # U_max. The envelope policy of the paper's robot holds: a note, and the run as given.
    wheel = MECANUM4.wheels[0]
    motor_speed = (1.0 + 0.2) / wheel.wheel_radius_m * wheel.gear_ratio
    assert motor_speed / wheel.motor.speed_constant_rad_per_vs > 0.85 * 24.0
    assert out.startswith("note: paper_step exceeds the capability envelope (voltage")
    log = ClosedLoopLog.load(npz)
    # The plant has four drives, and the PI (built on the same platform) commands four.
    assert log.n_wheels == 4
    assert log.applied_voltages.shape == (30, 4)
    assert np.all(np.abs(log.applied_voltages) <= MECANUM4.supply_voltage_v)
    # It moves the robot forward as the paper's step asks (v_x toward 1 m/s, v_y toward 0.2).
    assert log.true_body_velocity[-1, 0] > 0.05
    assert log.true_body_velocity[-1, 1] > 0.0


def test_run_mismatch_options_act_on_top_of_the_platform():
    base = RunSpec("paper_step", ControllerKind.PI, params=MECANUM4, duration_s=0.1)
    heavy = RunSpec(
        "paper_step",
        ControllerKind.PI,
        params=MECANUM4,
        plant=PlantOptions(payload_kg=5.0, friction_coefficient=0.5),
        duration_s=0.1,
    )
    true = run_one(heavy).plant_params
    assert true.mass_kg == pytest.approx(MECANUM4.mass_kg + 5.0)
    assert true.friction_coefficient == 0.5
    assert true.n_wheels == 4
    assert run_one(base).plant_params == MECANUM4


def test_load_torque_needs_one_value_per_wheel(capsys):
    args = ["run", "--platform", "mecanum4", "--controller", "pi", "--load-torque", "0.1", "0.1"]
    assert cli.main([*args, "0.1"]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert "--load-torque: expected 4 values, one per wheel (mecanum4, 4 wheels), got 3" in (
        captured.err
    )
    assert cli.main(["run", "--controller", "pi", "--load-torque", "0.1", "0.1"]) == 2
    assert "expected 3 values" in capsys.readouterr().err


def test_bench_on_omni3_names_the_platform(tmp_path, capsys):
    args = ["bench", "--platform", "omni3", "--controllers", "pi", "--scenarios", "paper_step"]
    assert cli.main([*args, "--duration", "0.2", "--out", str(tmp_path), "--no-plots"]) == 0
    out = capsys.readouterr().out
    assert "platform omni3, 3 wheels" in out
    md = (tmp_path / "table.md").read_text()
    assert md.startswith("Closed-loop benchmark: platform omni3, 3 wheels, dt = 10 ms")
    (row,) = list(csv.DictReader((tmp_path / "table.csv").open()))
    assert row["platform"] == "omni3"
    assert int(row["n_steps"]) == 20


def test_sweep_with_a_platform(tmp_path, capsys):
    args = ["sweep", "--platform", "mecanum4", "--controllers", "pi", "--load-torque", "0.1"]
    args += ["--duration", "0.2", "--workers", "1", "--out", str(tmp_path), "--quiet"]
    assert cli.main(args) == 0
    assert "Sweep on platform mecanum4, 4 wheels" in (tmp_path / "summary.md").read_text()
    (row,) = list(csv.DictReader((tmp_path / "runs.csv").open()))
    assert row["platform"] == "mecanum4"
    assert row["load_torque_nm"] == "0.1 0.1 0.1 0.1"  # the magnitude at every wheel
    assert (tmp_path / "sweep.png").exists()


def test_sweep_cases_carry_the_platform_and_pickle():
    grid = SweepGrid(
        controllers=(ControllerKind.PI,),
        load_torques_nm=((0.0,) * 4, (0.1,) * 4),
        duration_s=0.1,
        params=MECANUM4,
    )
    cases = grid.cases()
    assert len(cases) == 2
    for case in cases:
        assert case.params is MECANUM4
        copy = pickle.loads(pickle.dumps(case))  # what a process pool or Dask ships
        assert copy == case
    result = run_case(pickle.loads(pickle.dumps(cases[1])))
    assert results_csv_rows([result])[0]["platform"] == "mecanum4"
    with pytest.raises(ValueError, match=r"load_torques_nm must hold 4 values per case"):
        SweepGrid(load_torques_nm=((0.0, 0.0, 0.0),), params=MECANUM4)


@pytest.mark.parametrize("command", ["run", "bench", "sweep"])
def test_bad_platform_file_exits_2_before_anything_runs(tmp_path, capsys, command):
    bad = _bad_platform_file(tmp_path)
    out = tmp_path / "out"
    args = [command, "--platform", str(bad)]
    if command != "run":
        args += ["--out", str(out)]
    assert cli.main(args) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1
    assert str(bad) in lines[0]
    assert "key 'mass_kg'" in lines[0]
    assert captured.out == ""
    assert not out.exists()  # nothing written
    assert cli.main([command, "--platform", "nosuch"]) == 2
    assert "unknown platform 'nosuch'" in capsys.readouterr().err


def test_help_says_what_the_platform_sets(capsys):
    for command in ("run", "bench", "sweep"):
        with pytest.raises(SystemExit):
            cli.main([command, "--help"])
        text = " ".join(capsys.readouterr().out.split())
        assert "--platform NAME|FILE.toml" in text
        assert "controllers' model" in text
        assert "run as given" in text


def test_without_platform_the_run_is_the_paper_robots(capsys):
    """No --platform: the paper's PlatformParams(), no label anywhere; the kubela2008 preset
    is the same robot (to rounding), so its run agrees to far below anything printed."""
    assert platform_label(PlatformParams()) is None
    args = ["run", "--controller", "pi", "--duration", "0.3", "--quiet"]
    assert cli.main(args) == 0
    default = capsys.readouterr().out
    assert default.startswith("pi on paper_step: 30 steps")
    options = ControllerOptions()
    paper = run_one(RunSpec("paper_step", ControllerKind.PI, options, duration_s=0.3))
    preset = run_one(
        RunSpec(
            "paper_step",
            ControllerKind.PI,
            options,
            duration_s=0.3,
            params=resolve_platform("kubela2008"),
        )
    )
    assert paper.spec.params == PlatformParams()
    np.testing.assert_allclose(
        preset.log.applied_voltages, paper.log.applied_voltages, rtol=0, atol=1e-6
    )
    assert f"{paper.metrics.peak_friction_effort:.3f}" in default


def test_run_animates_a_platform(tmp_path, capsys):
    """The animation draws each wheel with its own radius and frames the farthest wheel (it
    read the paper's single radius and L, and failed after the run)."""
    from mecanum_mpc.animation import _reach, _wheel_radii

    np.testing.assert_array_equal(_wheel_radii(MECANUM4), np.full(4, 0.0475))
    assert _reach(MECANUM4) == pytest.approx(np.hypot(0.47 / 2, 0.30 / 2), rel=1e-12)
    assert _reach(PlatformParams()) == PlatformParams().platform_radius_m
    gif = tmp_path / "run.gif"
    args = ["run", "--platform", "mecanum4", "--controller", "pi", "--duration", "0.2"]
    assert cli.main([*args, "--animate", str(gif), "--quiet"]) == 0
    assert gif.read_bytes()[:6] in (b"GIF87a", b"GIF89a")
    assert f"animation written to {gif}" in capsys.readouterr().out


def test_random_sweep_draws_one_load_per_wheel():
    """n load torques per case on a platform; the paper robot's three draws as they were
    (payload, μ, then three loads from one generator)."""
    from mecanum_mpc.sweep import random_cases

    base = SweepGrid(controllers=(ControllerKind.PI,))
    assert SweepGrid(params=MECANUM4).cases()[0].plant.load_torque_nm is None  # none, any n
    four = random_cases(SweepGrid(controllers=(ControllerKind.PI,), params=MECANUM4), 3)
    assert all(len(c.plant.load_torque_nm) == 4 for c in four)
    assert all(c.params is MECANUM4 for c in four)
    rng = np.random.default_rng(0)
    rng.uniform(0.0, 10.0)
    rng.uniform(0.4, 0.9)
    expected = tuple(float(v) for v in rng.uniform(-0.3, 0.3, 3))
    assert random_cases(base, 1)[0].plant.load_torque_nm == expected
