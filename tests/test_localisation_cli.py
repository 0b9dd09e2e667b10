"""--localisation on the commands, the estimate in the log, its error in the tables."""

from __future__ import annotations

import numpy as np
import pytest

from mecanum_mpc import cli
from mecanum_mpc.benchmark import PlantOptions, RunSpec, csv_table, markdown_table, run_one
from mecanum_mpc.closed_loop import ClosedLoopLog
from mecanum_mpc.commands.arguments import localisation_from_args
from mecanum_mpc.controllers.registry import ControllerKind
from mecanum_mpc.localisation import LocalisationConfig
from mecanum_mpc.sweep import SweepGrid


@pytest.fixture(scope="module")
def outcomes():
    spec = RunSpec("warehouse_aisle", ControllerKind.PI, duration_s=2.0)
    with_fixes = RunSpec(
        "warehouse_aisle",
        ControllerKind.PI,
        duration_s=2.0,
        plant=PlantOptions(localisation=LocalisationConfig(), noise=True),
    )
    return run_one(spec), run_one(with_fixes)


def test_the_estimator_runs_beside_the_controller_only_with_the_sensor(outcomes, tmp_path):
    plain, fixed = outcomes
    assert np.isnan(plain.log.estimated_pose).all()
    assert np.isnan(plain.metrics.peak_estimate_error_m)
    error = fixed.log.estimated_pose - fixed.log.true_pose
    assert np.isfinite(error).all()
    # Fixes of σ = 5 mm at 20 Hz fused with odometry: within a few σ, and the same numbers
    # as the metrics report.
    distance = np.hypot(error[:, 0], error[:, 1])
    assert fixed.metrics.peak_estimate_error_m == pytest.approx(distance.max())
    assert 0.0 < fixed.metrics.peak_estimate_error_m < 0.02
    # The velocity controller does not use the estimate: same voltages either way (seed 0).
    noisy = run_one(
        RunSpec(
            "warehouse_aisle", ControllerKind.PI, duration_s=2.0, plant=PlantOptions(noise=True)
        )
    )
    np.testing.assert_array_equal(noisy.log.applied_voltages, fixed.log.applied_voltages)
    path = fixed.log.save(tmp_path / "run.npz")
    np.testing.assert_array_equal(ClosedLoopLog.load(path).estimated_pose, fixed.log.estimated_pose)


def test_a_log_without_the_column_loads_with_nan(outcomes, tmp_path):
    path = outcomes[1].log.save(tmp_path / "run.npz")
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files if k != "estimated_pose"}
    np.savez(tmp_path / "old.npz", **arrays)
    assert np.isnan(ClosedLoopLog.load(tmp_path / "old.npz").estimated_pose).all()


def test_tables_show_the_estimate_error_or_a_dash(outcomes):
    md = markdown_table(outcomes)
    assert "peak estimate error [mm]" in md
    rows = md.splitlines()[2:]
    assert "| – |" in rows[0]
    assert f"| {1e3 * outcomes[1].metrics.peak_estimate_error_m:.1f} |" in rows[1]
    assert "peak_path_error_m" in csv_table(outcomes).splitlines()[0]


def test_run_prints_the_estimate_error_with_the_flag(capsys):
    args = ["run", "--controller", "pi", "--scenario", "paper_step", "--duration", "0.5", "--quiet"]
    assert cli.main([*args, "--localisation"]) == 0
    out = capsys.readouterr().out
    assert "pose estimate error" in out
    assert "path error" in out
    assert cli.main(args) == 0
    assert "pose estimate error" not in capsys.readouterr().out


@pytest.mark.parametrize("command", ["run", "bench", "sweep"])
def test_the_flag_exists_on_each_closed_loop_command(command):
    parser = cli.build_parser()
    args = parser.parse_args([command, "--localisation"])
    assert localisation_from_args(args) == LocalisationConfig.typical()
    assert localisation_from_args(parser.parse_args([command])) is None


def test_sweep_cases_carry_the_sensor():
    grid = SweepGrid(localisation=LocalisationConfig())
    assert all(case.plant.localisation == LocalisationConfig() for case in grid.cases())
    with pytest.raises(ValueError, match="localisation"):
        PlantOptions(localisation="on")


def test_a_sweep_case_keeps_the_pose_errors():
    from mecanum_mpc.sweep import run_case
    from mecanum_mpc.sweep_summary import results_csv_rows

    plain = RunSpec("paper_step", ControllerKind.PI, duration_s=1.0)
    fixed = RunSpec(
        "paper_step",
        ControllerKind.PI,
        duration_s=1.0,
        plant=PlantOptions(localisation=LocalisationConfig()),
    )
    results = [run_case(plain), run_case(fixed)]
    assert results[0].peak_estimate_error_m is None
    assert 0.0 < results[1].peak_estimate_error_m < 0.02
    assert results[0].final_position_drift_m == pytest.approx(
        run_one(plain).metrics.final_position_drift_m
    )
    rows = results_csv_rows(results)
    assert rows[0]["peak_estimate_error_m"] == ""
    assert rows[1]["peak_path_error_m"] == results[1].peak_path_error_m
