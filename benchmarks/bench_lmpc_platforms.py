"""Per-step time of the linearised MPC on the platform presets, side by side in one process.

Problem: N = 25, dt = 10 ms, the default LMPC (linearised at the operating point, soft friction
bound at both ends of every interval, hard |u| <= U_max): on the paper's robot
(``PlatformParams()``, 6 states, 3 voltages, constant loads: one effort row per wheel and end)
and on ``mecanum4`` (7 states (ν, i), 4 voltages, CG 0.08 m: the two load-transfer rows
|F_i| <= μ·N_i(a) per wheel and end), ``omni3`` (6 states, 3 voltages, CG 0.10 m). The QP
size (variables, rows, non-zeros) is printed per platform. Plant: the full simulator of the
same platform. Scenarios: those given (default the two that fit every preset's envelope and
``aggressive``, where the friction bound is active), each run against every platform.

Timing: ``ControlResult.step_time_s`` (wall time of the whole ``step``) and the thread CPU
time of the same calls, pooled over the scenarios after dropping each run's first
``--warmup`` steps, over ``--rounds`` rounds that alternate the platforms (the machine is
shared: the rounds spread its drift over all of them). The ratio column is each platform's
median over the paper robot's (goal of issue 12: mecanum4 <= 1.3).

Run: ``python benchmarks/bench_lmpc_platforms.py [--scenarios ...] [--rounds 3]``.
"""

from __future__ import annotations

import argparse

import numpy as np
from threadpoolctl import threadpool_limits

from mecanum_mpc.benchmark import CpuTimed
from mecanum_mpc.closed_loop import run_closed_loop
from mecanum_mpc.controllers.lmpc import LinearMPC, LMPCConfig
from mecanum_mpc.controllers.tuning import MPCTuning
from mecanum_mpc.metrics import compute_metrics
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.platform_file import resolve_platform
from mecanum_mpc.reference import EnvelopePolicy, generate_reference
from mecanum_mpc.scenario import load_scenario
from mecanum_mpc.simulator import PlantConfig, Simulator

DT = 0.01
HORIZON = 25


def describe(ctrl: LinearMPC) -> str:
    lay = ctrl.layout
    rows = lay.rows_friction.size
    kind = "load-transfer rows" if ctrl.prediction.rows_qs.load_transfer else "effort rows"
    return (
        f"{lay.n} variables, {lay.m} rows ({rows} friction, {kind}), nnz(A) = {lay.a_indices.size}"
    )


def stats(samples: list[np.ndarray]) -> tuple[float, float]:
    s = np.concatenate(samples) * 1e3
    return float(np.median(s)), float(np.percentile(s, 99))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--scenarios", nargs="+", default=["square_world", "warehouse_aisle", "aggressive"]
    )
    parser.add_argument("--platforms", nargs="+", default=["paper", "mecanum4", "omni3"])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--warmup", type=int, default=10, help="steps dropped per run")
    args = parser.parse_args()

    platforms = {
        name: PlatformParams() if name == "paper" else resolve_platform(name)
        for name in args.platforms
    }
    tuning = MPCTuning(horizon=HORIZON, sample_time_s=DT)
    controllers = {
        name: CpuTimed(LinearMPC(LMPCConfig(params=p, tuning=tuning)))
        for name, p in platforms.items()
    }
    references = {
        (name, sc): generate_reference(load_scenario(sc), DT, p, EnvelopePolicy.PASS)
        for name, p in platforms.items()
        for sc in args.scenarios
    }
    print(f"N = {HORIZON}, dt = {DT * 1e3:g} ms, scenarios {', '.join(args.scenarios)}")
    for name, ctrl in controllers.items():
        print(f"  {name:9s} {describe(ctrl.inner)}")
        # Warm-up: first-use costs (numpy, OSQP) out of the measurement.
        ref = references[(name, args.scenarios[0])]
        plant = Simulator(PlantConfig(params=platforms[name]))
        run_closed_loop(plant, ctrl, ref, duration_s=0.3)

    wall: dict[str, list[np.ndarray]] = {name: [] for name in platforms}
    cpu: dict[str, list[np.ndarray]] = {name: [] for name in platforms}
    iters: dict[str, list[np.ndarray]] = {name: [] for name in platforms}
    per_scenario: dict[tuple[str, str], list[np.ndarray]] = {key: [] for key in references}
    last = {}
    for _ in range(args.rounds):
        for sc in args.scenarios:
            for name, ctrl in controllers.items():
                ctrl.cpu_s = []
                plant = Simulator(PlantConfig(params=platforms[name]))
                log = run_closed_loop(plant, ctrl, references[(name, sc)], scenario=sc)
                wall[name].append(log.step_time_s[args.warmup :])
                cpu[name].append(np.asarray(ctrl.cpu_s)[args.warmup :])
                iters[name].append(log.iterations[args.warmup :])
                per_scenario[(name, sc)].append(np.asarray(ctrl.cpu_s)[args.warmup :])
                last[(name, sc)] = log

    base = next(iter(platforms))
    ref_wall, ref_cpu = stats(wall[base])[0], stats(cpu[base])[0]
    print(
        f"\n{'platform':9s} {'steps':>6s} {'wall median':>11s} {'p99':>7s} {'cpu median':>10s}"
        f" {'p99':>7s} {'ratio wall':>10s} {'ratio cpu':>9s} {'iter med':>8s} {'p99':>5s}"
    )
    for name in platforms:
        w_med, w_p99 = stats(wall[name])
        c_med, c_p99 = stats(cpu[name])
        it = np.concatenate(iters[name])
        print(
            f"{name:9s} {it.size:6d} {w_med:9.3f}ms {w_p99:7.3f} {c_med:8.3f}ms {c_p99:7.3f}"
            f" {w_med / ref_wall:10.2f} {c_med / ref_cpu:9.2f} {np.median(it):8.0f}"
            f" {np.percentile(it, 99):5.0f}"
        )

    print("\ncpu median per scenario [ms] (ratio to the first platform)")
    for sc in args.scenarios:
        medians = {name: stats(per_scenario[(name, sc)])[0] for name in platforms}
        cells = "  ".join(
            f"{name} {med:.3f} ({med / medians[base]:.2f})" for name, med in medians.items()
        )
        print(f"  {sc:16s} {cells}")

    print("\nclosed-loop metrics (last round; plant = controller parameters, no noise)")
    print(
        f"{'platform':9s} {'scenario':16s} {'rms |e_v| m/s':>13s} {'peak u_m':>9s}"
        f" {'planned|u|/Umax':>15s} {'peak slip m/s':>13s} {'fallbacks':>9s}"
    )
    for (name, sc), log in last.items():
        m = compute_metrics(log, platforms[name])
        rms = float(np.hypot(m.rms_velocity_error[0], m.rms_velocity_error[1]))
        print(
            f"{name:9s} {sc:16s} {rms:13.4f} {m.peak_friction_effort:9.3f}"
            f" {m.peak_planned_voltage_ratio:15.4f} {m.peak_slip_m_s:13.4f} {m.fallback_count:9d}"
        )


if __name__ == "__main__":
    with threadpool_limits(limits=1):  # small matrices: BLAS threads only add contention
        main()
