"""``--floor``, ``--imu`` and ``--adaptive-traction`` on the command line and in the run specs."""

from __future__ import annotations

import csv

import pytest

from mecanum_mpc.benchmark import PlantOptions
from mecanum_mpc.cli import main
from mecanum_mpc.controllers.registry import ControllerKind
from mecanum_mpc.floor import resolve_floor
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.sweep import SweepGrid, controller_label

BAD_FLOOR = """
name = "bad"
description = "a key with a negative radius"
friction_coefficient = 0.8

[[patches]]
shape = "disc"
friction_coefficient = 0.3
centre_x_m = 0.0
centre_y_m = 0.0
radius_m = -0.4
"""


def _status(args, capsys):
    try:
        status = main(args)
    except SystemExit as exc:  # argparse's own exit
        status = exc.code
    return status, capsys.readouterr()


def test_run_with_a_floor_an_imu_and_adaptive_traction(capsys):
    args = ["run", "--floor", "wet_strip", "--imu", "--adaptive-traction", "--noise"]
    status, out = _status([*args, "--duration", "0.3", "--quiet"], capsys)
    assert status == 0, out.err
    assert "lmpc on paper_step" in out.out


@pytest.mark.parametrize("command", ["run", "bench", "sweep"])
def test_a_bad_floor_file_names_file_and_key_before_any_run(command, tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text(BAD_FLOOR)
    args = [command, "--floor", str(path)]
    if command != "run":
        args += ["--out", str(tmp_path / "out")]
    status, out = _status(args, capsys)
    assert status == 2
    lines = out.err.strip().splitlines()
    assert len(lines) == 1
    assert str(path) in lines[0]
    assert "patches[0].radius_m" in lines[0]
    assert not (tmp_path / "out").exists()


def test_unknown_floor_name_lists_the_shipped_ones(capsys):
    status, out = _status(["run", "--floor", "ice_rink"], capsys)
    assert status == 2
    assert "wet_strip" in out.err
    assert "ice_rink" in out.err


@pytest.mark.parametrize(
    "args",
    [
        ["run", "--controller", "pi", "--adaptive-traction"],
        ["run", "--compare", "pi", "--adaptive-traction"],
        ["bench", "--adaptive-traction"],  # all controllers, the PI baseline among them
    ],
)
def test_adaptive_traction_with_the_pi_baseline_is_refused(args, tmp_path, capsys):
    if args[0] == "bench":
        args = [*args, "--out", str(tmp_path / "out")]
    status, out = _status(args, capsys)
    assert status == 2
    assert "--adaptive-traction" in out.err
    assert "pi" in out.err
    assert out.out == ""


def test_mu_with_a_floor_sets_the_floor_outside_its_patches():
    floor = resolve_floor("wet_strip")
    config = PlantOptions(friction_coefficient=0.5, floor=floor).plant_config(PlatformParams())
    assert config.floor.friction_coefficient == 0.5
    assert [p.friction_coefficient for p in config.floor.patches] == [0.3]
    alone = PlantOptions(floor=floor).plant_config(PlatformParams())
    assert alone.floor == floor
    with pytest.raises(ValueError, match="floor"):
        PlantOptions(floor="wet_strip")


def test_sweep_grid_adapts_the_mpcs_and_runs_pi_once():
    grid = SweepGrid(
        controllers=(ControllerKind.PI, ControllerKind.LMPC),
        adaptive_traction=(False, True),
        floor=resolve_floor("wet_strip"),
        friction_coefficients=(None,),
    )
    labels = [controller_label(spec) for spec in grid.cases()]
    assert labels == ["pi", "lmpc", "lmpc+traction"]
    assert all(spec.plant.floor.name == "wet_strip" for spec in grid.cases())


def test_sweep_command_with_floor_and_adaptation(tmp_path, capsys):
    out_dir = tmp_path / "sweep"
    args = ["sweep", "--controllers", "lmpc", "--adaptive-traction", "both"]
    args += ["--floor", "wet_strip", "--duration", "0.2", "--workers", "1", "--quiet"]
    status, out = _status([*args, "--out", str(out_dir)], capsys)
    assert status == 0, out.err
    rows = list(csv.DictReader((out_dir / "runs.csv").open()))
    assert [r["adaptive_traction"] for r in rows] == ["False", "True"]
    assert {r["floor"] for r in rows} == {"wet_strip"}
