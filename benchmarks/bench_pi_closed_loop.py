"""Time a 10 s closed loop of the PI baseline against the full simulator at dt = 10 ms.

Problem: 12-state plant (graded SDIRK2 grid, 15 substeps per 10 ms interval, one compiled
CasADi call), per-wheel PI with feed-forward (one compiled call), Ruckig reference
``figure_eight`` (10 s), 1000 control steps per run. The goal of issue 3 is a real-time factor
of at least 50 (<= 0.2 ms per step, everything included) on one core.

Run: ``python benchmarks/bench_pi_closed_loop.py [--repeats 5] [--scenario figure_eight]``.
Prints per-step distributions (after a warm-up run) and the real-time factor of each repeat.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from threadpoolctl import threadpool_limits

from mecanum_mpc.closed_loop import run_closed_loop
from mecanum_mpc.controllers.pi import PIController
from mecanum_mpc.metrics import compute_metrics
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.reference import EnvelopePolicy, generate_reference
from mecanum_mpc.scenario import load_scenario
from mecanum_mpc.simulator import IntegratorSettings, PlantConfig, Simulator

DT = 0.01


def _percentiles(samples: np.ndarray) -> str:
    us = samples * 1e6
    return (
        f"min {us.min():7.1f}  median {np.median(us):7.1f}  p99 {np.percentile(us, 99):7.1f}"
        f"  max {us.max():8.1f} µs"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--scenario", default="figure_eight")
    parser.add_argument("--duration", type=float, default=10.0, help="simulated time [s]")
    parser.add_argument(
        "--no-compile", action="store_true", help="CasADi virtual machine instead of C JIT"
    )
    args = parser.parse_args()

    params = PlatformParams()
    reference = generate_reference(
        load_scenario(args.scenario), DT, params, policy=EnvelopePolicy.PASS
    )
    settings = IntegratorSettings(compile_c=False if args.no_compile else None)
    build = time.perf_counter()
    plant = Simulator(PlantConfig(integrator=settings))
    controller = PIController(params)
    run_closed_loop(plant, controller, reference, duration_s=0.5)  # warm-up (and JIT)
    build = time.perf_counter() - build
    print(
        f"scenario {args.scenario!r}, {args.duration:g} s at dt = {DT * 1e3:g} ms "
        f"({round(args.duration / DT)} steps), {plant.substeps(DT).size} substeps/step, "
        f"compiled: {settings.compile_c is not False}; build + warm-up {build:.2f} s"
    )

    factors, plant_t, ctrl_t, loop_t = [], [], [], []
    for _ in range(args.repeats):
        log = run_closed_loop(plant, controller, reference, duration_s=args.duration)
        factors.append(compute_metrics(log, params).real_time_factor)
        plant_t.append(log.plant_time_s)
        ctrl_t.append(log.step_time_s)
        loop_t.append(log.loop_wall_time_s / log.n_steps)
    print(f"plant step      {_percentiles(np.concatenate(plant_t))}")
    print(f"controller step {_percentiles(np.concatenate(ctrl_t))}")
    print(
        f"whole loop per step (mean of each run): {', '.join(f'{t * 1e6:.0f}' for t in loop_t)} µs"
    )
    print(f"real-time factor per run: {', '.join(f'{f:.0f}' for f in factors)}")
    print(f"real-time factor median: {np.median(factors):.0f}x (goal >= 50x)")
    metrics = compute_metrics(log, params)
    print(
        f"last run: rms error {np.round(metrics.rms_velocity_error, 4).tolist()}, "
        f"peak demanded |u_m| {metrics.peak_friction_effort:.2f}, "
        f"steps slipping {metrics.steps_slipping}, steps clipped {metrics.steps_clipped}"
    )


if __name__ == "__main__":
    with threadpool_limits(limits=1):  # small matrices: BLAS threads only add contention
        main()
