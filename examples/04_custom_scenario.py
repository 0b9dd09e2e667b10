"""Example 4: writing your own scenario file, checking it, and running it.

Run: python examples/04_custom_scenario.py [--out DIR] [--quick]

Writes a TOML scenario (a strafe, a turn on the spot and a diagonal run), shows the error a
typo gets, checks the scenario against the platform's capability envelope, and runs the PI
baseline and the LMPC on it against the full simulator.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from mecanum_mpc.benchmark import RunSpec, run_one
from mecanum_mpc.controllers.registry import ControllerKind
from mecanum_mpc.envelope import capability_envelope
from mecanum_mpc.plots import plot_closed_loop, plot_comparison
from mecanum_mpc.scenario import load_scenario

SCENARIO = """\
name = "strafe_turn_diagonal"
description = "strafe left, turn on the spot, run diagonally, stop"
frame = "body"                       # targets are (v_x, v_y, omega_R) in the robot frame

[limits.x]
max_velocity = 1.0                   # m/s
max_acceleration = 1.0               # m/s^2
max_jerk = 6.0                       # m/s^3

[limits.y]
max_velocity = 0.6
max_acceleration = 0.8
max_jerk = 6.0

[limits.yaw]
max_velocity = 1.5                   # rad/s
max_acceleration = 3.0               # rad/s^2
max_jerk = 20.0                      # rad/s^3

[[segments]]
target_velocity = [0.0, 0.5, 0.0]    # m/s, m/s, rad/s
hold_s = 0.5                         # held this long once reached

[[segments]]
target_velocity = [0.0, 0.0, 1.2]
hold_s = 0.5

[[segments]]
target_velocity = [0.7, 0.4, 0.0]
hold_s = 0.8

[[segments]]
target_velocity = [0.0, 0.0, 0.0]
hold_s = 0.3
"""


def main(out_dir: str | Path = "out/examples", quick: bool = False) -> dict[str, object]:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "04_my_scenario.toml"
    path.write_text(SCENARIO)

    typo = out / "04_typo.toml"
    typo.write_text(SCENARIO.replace("hold_s = 0.3", "hold = 0.3"))
    try:
        load_scenario(typo)
    except ValueError as exc:
        print(f"a typo is caught before anything runs:\n  {exc}")

    scenario = load_scenario(path)
    problems = capability_envelope().check(scenario)
    print(f"{scenario.name}: fits the capability envelope: {not problems}")
    for problem in problems:
        print(f"  {problem}")

    duration = 1.5 if quick else None
    outcomes = [
        run_one(RunSpec(str(path), kind, duration_s=duration))
        for kind in (ControllerKind.PI, ControllerKind.LMPC)
    ]
    for o in outcomes:
        m = o.metrics
        print(
            f"{o.spec.controller.value:5s} RMS error (v_x, v_y, ω_R) = "
            f"{(1e3 * m.rms_velocity_error).round(2)} mm/s, mrad/s; peak |u_m| "
            f"{m.peak_friction_effort:.3f}"
        )
    params = outcomes[0].spec.params
    run_png = plot_closed_loop(outcomes[1].log, params, out / "04_my_scenario_lmpc.png")
    cmp_png = plot_comparison(
        [o.log for o in outcomes],
        params,
        out / "04_my_scenario_comparison.png",
        labels=["pi", "lmpc"],
    )
    return {"scenario": scenario, "outcomes": outcomes, "png": (run_png, cmp_png)}


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/examples", help="folder for files and figures")
    parser.add_argument("--quick", action="store_true", help="shorter runs")
    args = parser.parse_args()
    main(args.out, args.quick)
