"""Floor benchmarks: the floor-map lookup, and the closed loop on floors the controller does
not know (issue 13's sweep grid), with and without adaptive traction.

Run: python benchmarks/bench_floor.py [--calls N]            (lookup timing)
     python benchmarks/bench_floor.py --closed-loop [--scenarios a,b] [--mu 0.8,0.6] [--seeds N]
     python benchmarks/bench_floor.py --grid [--jobs 2] [--scenarios ..] [--mu ..]
         [--controllers lmpc,nmpc-rti] [--cg cg0,cg10] [--imu] [--no-cautious-launch]
         [--adaptive-only] [--csv FILE]
                                                    (issue 13's full grid: floor_grid.py)

Lookup. For each shipped floor and each preset platform it times, after 500 warm-up calls, N
single-pose lookups ``FloorMap.wheel_friction(pose, wheel_positions)`` at random poses in a
6 m × 6 m area, and one batched lookup of all N poses; it reports median and p99 per single
call in microseconds and the batch time per pose. The machine is shared: compare within one
run.

Closed loop. The paper robot (or ``--platform NAME``), the LMPC (N = 25, dt = 10 ms)
believing μ = 0.8, measurement noise on (the ``--noise`` levels), the offline step budget
(results do not depend on the machine's load), over scenarios × true μ × floor × {plain,
adaptive traction}: the floor is uniform at μ_true, or ``wet`` = the shipped wet_strip (dry
0.8, a strip across 0.8 m <= X <= 1.4 m) with μ_true on the strip. Columns: share of steps
slipping (slip > 10 mm/s), peak slip velocity, final position drift, planar tracking error
(RMS of the planar velocity error), steps the traction estimator flagged as slipping (on the
nominal floor: false slip detections), and the median step time (controller ``step``,
estimator included).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from mecanum_mpc import kinematics
from mecanum_mpc.floor import list_floors, resolve_floor
from mecanum_mpc.platform_file import list_platforms, resolve_platform


def closed_loop(scenarios: list[str], mus: list[float], seeds: int, platform: str) -> None:
    """The closed-loop grid of the module docstring, one row per case (seeds pooled)."""
    import dataclasses

    from mecanum_mpc.closed_loop import run_closed_loop
    from mecanum_mpc.controllers.registry import ControllerOptions, make_controller
    from mecanum_mpc.controllers.tuning import OFFLINE_STEP_BUDGET_S
    from mecanum_mpc.metrics import compute_metrics
    from mecanum_mpc.params import PlatformParams
    from mecanum_mpc.reference import EnvelopePolicy, generate_reference
    from mecanum_mpc.scenario import load_scenario
    from mecanum_mpc.simulator import PlantConfig, Simulator

    params = PlatformParams() if platform == "kubela2008" else resolve_platform(platform)
    strip = resolve_floor("wet_strip")
    noise = {"speed_noise_std_rad_s": 0.3, "speed_quantum_rad_s": 0.15, "current_noise_std_a": 0.02}
    print(
        "| scenario | μ_true | floor | controller | slipping | peak slip [mm/s] | final drift [mm] "
        "| tracking [mm/s] | flagged steps | step median [ms] |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for scenario in scenarios:
        reference = generate_reference(
            load_scenario(scenario), 0.01, params, policy=EnvelopePolicy.PASS
        )
        for mu in mus:
            wet = dataclasses.replace(
                strip, patches=(dataclasses.replace(strip.patches[0], friction_coefficient=mu),)
            )
            for floor_name, floor in (("uniform", None), ("wet", wet)):
                if floor_name == "wet" and mu == params.friction_coefficient:
                    continue  # the same as the uniform floor
                true = params if floor else params.replace(friction_coefficient=mu)
                for adaptive in (False, True):
                    rows = []
                    for seed in range(seeds):
                        plant = Simulator(PlantConfig(params=true, floor=floor, seed=seed, **noise))
                        options = ControllerOptions(
                            adaptive_traction=adaptive, step_budget_s=OFFLINE_STEP_BUDGET_S
                        )
                        controller = make_controller("lmpc", params, options)
                        log = run_closed_loop(plant, controller, reference)
                        m = compute_metrics(log, plant.params)
                        flagged = getattr(controller, "slip_steps", 0)
                        rows.append((m, flagged))
                    _row(scenario, mu, floor_name, adaptive, rows)


def _row(scenario: str, mu: float, floor: str, adaptive: bool, rows: list) -> None:
    metrics = [m for m, _ in rows]
    steps = sum(m.n_steps for m in metrics)
    slipping = sum(m.steps_slipping for m in metrics)
    peak = max(m.peak_slip_m_s for m in metrics)
    drift = max(m.final_position_drift_m for m in metrics)
    tracking = max(float(np.hypot(*m.rms_velocity_error[:2])) for m in metrics)
    flagged = sum(f for _, f in rows)
    step = float(np.median([m.step_time_median_s for m in metrics]))
    name = "lmpc+traction" if adaptive else "lmpc"
    print(
        f"| {scenario} | {mu:g} | {floor} | {name} | {100 * slipping / steps:.1f} % "
        f"({slipping}/{steps}) | {1e3 * peak:.0f} | {1e3 * drift:.0f} | {1e3 * tracking:.1f} "
        f"| {flagged if adaptive else '–'} | {1e3 * step:.2f} |",
        flush=True,
    )


def grid(args: argparse.Namespace) -> None:
    """Issue 13's full grid (floor_grid.py's docstring): the table, then the goals."""
    import csv
    import dataclasses
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import floor_grid as fg

    cases = fg.grid_cases(
        mus=tuple(float(v) for v in args.mu.split(",")) if args.mu else fg.MUS,
        scenarios=tuple(args.scenarios.split(",")) if args.scenarios else fg.SCENARIOS,
        controllers=tuple(args.controllers.split(",")),
        platforms=tuple(args.cg.split(",")),
        seed=args.seed,
    )
    if args.imu:
        cases = [dataclasses.replace(c, imu=True) for c in cases]
    if args.no_cautious_launch:
        cases = [dataclasses.replace(c, launch=False) for c in cases]
    if args.adaptive_only:
        cases = [c for c in cases if c.adaptive]
    if args.jobs > 2:
        raise SystemExit("--jobs: at most 2 processes on this shared machine")
    print(f"{len(cases)} runs in {args.jobs} process(es)", file=sys.stderr, flush=True)
    start = time.perf_counter()
    print(fg.HEADER, flush=True)
    outcomes = fg.run_grid(cases, args.jobs, progress=lambda o: print(fg.row(o), flush=True))
    print(f"\nwall time {time.perf_counter() - start:.0f} s for {len(cases)} runs")
    for line in fg.summary(outcomes):
        print("- " + line)
    if args.csv:
        with open(args.csv, "w", newline="") as f:
            out = csv.writer(f)
            names = [f.name for f in dataclasses.fields(fg.Case)]
            values = [f.name for f in dataclasses.fields(fg.Outcome) if f.name != "case"]
            out.writerow(names + values)
            for o in outcomes:
                c = dataclasses.astuple(o.case)
                out.writerow([*c, *(getattr(o, v) for v in values)])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=5000)
    parser.add_argument("--closed-loop", action="store_true", help="the closed-loop grid")
    parser.add_argument("--grid", action="store_true", help="issue 13's full grid")
    parser.add_argument("--scenarios", default=None)
    parser.add_argument("--mu", default=None)
    parser.add_argument("--seeds", type=int, default=1)
    parser.add_argument("--platform", default="kubela2008", help="a preset (closed loop)")
    parser.add_argument("--jobs", type=int, default=1, help="grid processes (at most 2)")
    parser.add_argument("--controllers", default="lmpc,nmpc-rti", help="grid controllers")
    parser.add_argument("--cg", default="cg0,cg10", help="grid platforms: cg0, cg10")
    parser.add_argument("--seed", type=int, default=0, help="grid plant seed")
    parser.add_argument(
        "--imu", action="store_true", help="grid: a consumer IMU on the robot (IMUConfig.typical)"
    )
    parser.add_argument(
        "--no-cautious-launch",
        action="store_true",
        help="grid: adaptive runs without the cautious launch (TractionTuning.launch_slip_m_s 0)",
    )
    parser.add_argument(
        "--adaptive-only",
        action="store_true",
        help="grid: only the adaptive runs (the plain controllers ignore the IMU)",
    )
    parser.add_argument("--csv", default=None, help="grid: also write the rows to this CSV")
    args = parser.parse_args()
    if args.grid:
        grid(args)
        return
    if args.closed_loop:
        mus = [float(v) for v in (args.mu or "0.8,0.6,0.45,0.3").split(",")]
        scenarios = (args.scenarios or "aggressive,paper_step").split(",")
        closed_loop(scenarios, mus, args.seeds, args.platform)
        return
    rng = np.random.default_rng(0)
    poses = rng.uniform([-3.0, -3.0, -np.pi], [3.0, 3.0, np.pi], (args.calls, 3))
    print(
        f"{'floor':<16s} {'platform':<12s} {'patches':>7s}  {'single med/p99 [µs]':>20s}  "
        f"{'batch [µs/pose]':>15s}"
    )
    for floor_name in list_floors():
        floor = resolve_floor(floor_name)
        for name in list_platforms():
            positions = kinematics.wheel_positions(resolve_platform(name))
            for pose in poses[:500]:
                floor.wheel_friction(pose, positions)
            times = []
            for pose in poses:
                t0 = time.perf_counter()
                floor.wheel_friction(pose, positions)
                times.append(time.perf_counter() - t0)
            t = 1e6 * np.asarray(times)
            t0 = time.perf_counter()
            floor.wheel_friction(poses, positions)
            batch = 1e6 * (time.perf_counter() - t0) / args.calls
            print(
                f"{floor_name:<16s} {name:<12s} {len(floor.patches):>7d}  "
                f"{np.median(t):>9.1f}/{np.percentile(t, 99):>9.1f}  {batch:>15.2f}"
            )


if __name__ == "__main__":
    with threadpool_limits(limits=1):
        main()
