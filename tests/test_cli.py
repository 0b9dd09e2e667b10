"""The command line driven as a user would: subprocesses, files written, exit statuses."""

import csv
import re
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from mecanum_mpc.closed_loop import ClosedLoopLog

USER_SCENARIO = """
name = "my_strafe"
description = "a user's own file: strafe left, then stop"
frame = "body"

[limits.x]
max_velocity = 1.0
max_acceleration = 1.0
max_jerk = 5.0

[limits.y]
max_velocity = 0.5
max_acceleration = 1.0
max_jerk = 5.0

[limits.yaw]
max_velocity = 1.0
max_acceleration = 2.0
max_jerk = 10.0

[[segments]]
target_velocity = [0.0, 0.4, 0.0]
hold_s = 0.3

[[segments]]
target_velocity = [0.0, 0.0, 0.0]
hold_s = 0.1
"""


def cli(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "mecanum_mpc.cli", *args],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=cwd,
    )


def test_run_shipped_scenario_writes_plot_and_log(tmp_path, png_size):
    png, npz = tmp_path / "run.png", tmp_path / "run.npz"
    res = cli(
        "run",
        "--controller",
        "pi",
        "--scenario",
        "paper_step",
        "--duration",
        "1",
        "--plot",
        str(png),
        "--save",
        str(npz),
    )
    assert res.returncode == 0, res.stderr
    assert "peak friction effort" in res.stdout
    assert "real-time factor" in res.stdout
    assert png_size(png) == (1300, 1000)
    log = ClosedLoopLog.load(npz)
    assert log.n_steps == 100
    assert np.all(np.abs(log.applied_voltages) <= 24.0)


def test_run_user_scenario_file(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text(USER_SCENARIO)
    res = cli("run", "--controller", "lmpc", "--horizon", "10", "--scenario", str(path))
    assert res.returncode == 0, res.stderr
    assert "lmpc on my_strafe" in res.stdout


def test_bench_subset_writes_tables_and_figures(tmp_path, png_size):
    out = tmp_path / "bench"
    res = cli(
        "bench",
        "--scenarios",
        "paper_step,spin_translate",
        "--controllers",
        "pi",
        "--duration",
        "0.5",
        "--out",
        str(out),
    )
    assert res.returncode == 0, res.stderr
    rows = list(csv.DictReader((out / "table.csv").open()))
    assert [r["scenario"] for r in rows] == ["paper_step", "spin_translate"]
    assert all(r["controller"] == "pi" for r in rows)
    assert all(int(r["n_steps"]) == 50 for r in rows)
    md = (out / "table.md").read_text()
    assert md.count("| paper_step |") == 1
    assert r"peak \|u_m\|" in md
    # Well-formed: every table line has as many cell separators (unescaped |) as the header.
    table = [line for line in md.splitlines() if line.startswith("|")]
    counts = {len(re.findall(r"(?<!\\)\|", line)) for line in table}
    assert len(table) == 4
    assert len(counts) == 1
    for name in ("paper_step_pi", "spin_translate_pi", "paper_step_comparison"):
        width, height = png_size(out / f"{name}.png")
        assert width > 500
        assert height > 500


def _bad(tmp_path):
    bad_toml = tmp_path / "broken.toml"
    bad_toml.write_text("name = 'x'\n[[segments]\n")
    unknown_key = tmp_path / "typo.toml"
    unknown_key.write_text(USER_SCENARIO.replace("hold_s = 0.1", "hold_s = 0.1\nspeed = 3"))
    return {
        "unknown controller": (["run", "--controller", "mpc9000"], "unknown controller"),
        "unknown scenario": (["run", "--scenario", "nowhere"], "unknown scenario"),
        "unparsable file": (["run", "--scenario", str(bad_toml)], "broken.toml"),
        "unknown key": (["run", "--scenario", str(unknown_key)], "speed"),
        "negative dt": (["run", "--dt", "-0.01"], "sample_time_s"),
        "not a number": (["run", "--horizon", "ten"], "--horizon"),
        "bad mu": (["run", "--mu", "-1"], "friction_coefficient"),
        "bench unknown controller": (["bench", "--controllers", "pi,nope"], "unknown controller"),
    }


@pytest.mark.parametrize(
    "case",
    [
        "unknown controller",
        "unknown scenario",
        "unparsable file",
        "unknown key",
        "negative dt",
        "not a number",
        "bad mu",
        "bench unknown controller",
    ],
)
def test_bad_input_gives_one_line_and_status_2(case, tmp_path):
    args, expected = _bad(tmp_path)[case]
    res = cli(*args, "--out", str(tmp_path)) if args[0] == "bench" else cli(*args)
    assert res.returncode == 2
    assert "Traceback" not in res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert expected in lines[0]
    assert textwrap.shorten(lines[0], 400)
