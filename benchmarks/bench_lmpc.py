"""Per-step time and closed-loop metrics of the linearised MPC (OSQP, DAQP) against the simulator.

Problem: the 6-state model, 3 voltages, horizons N = 10, 25, 50 at dt = 10 ms; hard |u| <= 24 V
on every stage, the soft friction-effort bound |u_m| <= 1 at both ends of every interval
(between samples), one slack per stage; the QP size (variables, rows, non-zeros) is printed per
N. Plant: the 12-state simulator with wheel slip. The per-step time is ``ControlResult.
step_time_s``, the wall time of the whole ``step`` call (linearise + update + solve + result),
pooled over the scenarios after dropping each run's first ``--warmup`` steps (and after a short
warm-up run), and the max over every step including step 0 (the first after ``reset``, which
the closed loop calls at the start of each run, then ``prepare`` from the measurement the robot
stands at: step 0 takes the prepared solve) with the steps the budget stopped; beside it
the thread CPU time of the same calls (robust to preemption on a shared machine), OSQP's own
solve time and the iteration count; and step 0 when the measurement differs from the prepared
one (``step0_probe.py``: prepared at rest, measured with sensor noise, so step 0 solves).

Controllers, in one process: LMPC linearised at the operating point (re-linearised when the
body velocity moved > 0.05), the same with the feedback/preparation split (``lmpc-op+advance``:
the closed loop calls ``prepare_next`` after each voltage, which solves the next step's QP at
the predicted state; its "step" rows are the feedback phase, and the script prints the
preparation phase and the sum of both per period beside them,
:mod:`mecanum_mpc.controllers.lmpc.advance`), LMPC along the previous trajectory (LTV, OSQP
scaling off: it updates A every step), the same LMPC with the effort bounded only at the sample
instants (the "straightforward" formulation), the operating-point LMPC with its QP condensed and
solved by DAQP (``lmpc-op-daqp``, ``QPSolver.DAQP``: DAQP's kept working set as the warm start;
``lmpc-op-daqp-shifted``: the last active set shifted one stage; ``lmpc-op-daqp+advance``: with
the feedback/preparation split, which moves the re-linearisations, DAQP's refactorisation
included, into the preparation phase), and the PI baseline for the
closed-loop metrics; ``lmpc-op-daqp-ldp`` (``+advance``): DAQP given the condensed QP's
least-distance problem formed with BLAS (``DAQPForm.LDP``, :mod:`mecanum_mpc.controllers.lmpc.
daqp_ldp`). For each DAQP variant, the commanded voltages' difference to ``lmpc-op``
(OSQP) on the same closed loops and both metrics side by side ("QP" rows: the solver's own
time, OSQP's or DAQP's).
Per variant, issue 11's goal (max over every step including step 0 <= 1 ms) in wall and thread
CPU time, and the slowest steps with what else happened in them: the time their thread waited
for a CPU, involuntary switches, page faults and any garbage collection
(:mod:`phase_timing`), and how many steps had a collection inside.

Run: ``python benchmarks/bench_lmpc.py [--horizons 10 25 50]
[--scenarios figure_eight aggressive | all] [--variants lmpc-op lmpc-op-daqp …]``. Issue 15's
DAQP comparison (N = 25, the six scenarios): ``python benchmarks/bench_lmpc.py --horizons 25
--scenarios all --variants lmpc-op lmpc-op+advance lmpc-op-daqp lmpc-op-daqp+advance
lmpc-op-daqp-shifted``; the Python LMPC's goal (median <= 0.10 ms, the feedback phase): add
``lmpc-op-daqp-ldp lmpc-op-daqp-ldp+advance``.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import replace

import numpy as np
from phase_timing import (
    GOAL_S,
    PhaseTimed,
    PhaseTimes,
    collect,
    gc_summary,
    interference,
    verdict,
)
from step0_probe import probe_step0
from threadpoolctl import threadpool_limits

from mecanum_mpc.closed_loop import ClosedLoopLog, run_closed_loop
from mecanum_mpc.controllers.base import Controller
from mecanum_mpc.controllers.lmpc import (
    DAQPForm,
    DAQPSettings,
    DAQPWarmStart,
    LinearizationMode,
    LinearMPC,
    LMPCConfig,
    OSQPSettings,
    QPSolver,
)
from mecanum_mpc.controllers.pi import PIController
from mecanum_mpc.controllers.tuning import ConstraintSettings, MPCTuning
from mecanum_mpc.metrics import compute_metrics
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.reference import EnvelopePolicy, generate_reference
from mecanum_mpc.scenario import list_scenarios, load_scenario
from mecanum_mpc.simulator import PlantConfig, Simulator

DT = 0.01
PARAMS = PlatformParams()


def lmpc_variants(horizon: int) -> dict[str, tuple[Callable[[], Controller], bool]]:
    """label -> (builder, advance: run the closed loop with the feedback/preparation split)."""
    base = LMPCConfig(params=PARAMS, tuning=MPCTuning(horizon=horizon, sample_time_s=DT))
    samples = replace(
        base,
        tuning=replace(base.tuning, constraints=ConstraintSettings(between_samples=False)),
    )
    # One Ruiz pass per matrix update costs ~15 µs more than none, and the L1-scaled slack
    # column needs OSQP's equilibration to keep the tolerance meaningful.
    ltv = replace(base, linearization=LinearizationMode.LTV, solver=OSQPSettings())
    daqp = replace(base, qp_solver=QPSolver.DAQP)
    daqp_shifted = replace(daqp, daqp=DAQPSettings(warm_start_mode=DAQPWarmStart.SHIFTED))
    ldp = replace(daqp, daqp_form=DAQPForm.LDP)
    return {
        "lmpc-op": (lambda: LinearMPC(base), False),
        "lmpc-op-daqp": (lambda: LinearMPC(daqp), False),
        "lmpc-op-daqp+advance": (lambda: LinearMPC(daqp), True),
        "lmpc-op-daqp-shifted": (lambda: LinearMPC(daqp_shifted), False),
        "lmpc-op-daqp-ldp": (lambda: LinearMPC(ldp), False),
        "lmpc-op-daqp-ldp+advance": (lambda: LinearMPC(ldp), True),
        "lmpc-op+advance": (lambda: LinearMPC(base), True),
        "lmpc-ltv": (lambda: LinearMPC(ltv), False),
        "lmpc-samples-only": (lambda: LinearMPC(samples), False),
    }


def describe(ctrl: LinearMPC) -> str:
    lay = ctrl.layout
    return (
        f"N = {ctrl.horizon}: {lay.n} variables, {lay.m} rows, nnz(A) = {lay.a_indices.size}"
        f" ({len(lay.friction_ends) * 3 * lay.n_sign * ctrl.horizon} friction rows)"
    )


def distribution(samples: np.ndarray, scale: float = 1e3, unit: str = "ms") -> str:
    s = np.asarray(samples, dtype=float) * scale
    return f"median {np.median(s):7.3f}  p99 {np.percentile(s, 99):7.3f}  max {s.max():7.3f} {unit}"


def run(
    make: Callable[[], Controller], references: dict, warmup: int, *, advance: bool = False
) -> tuple[list[ClosedLoopLog], list[PhaseTimes], PhaseTimed]:
    """The closed loops of one controller: logs, the phase times of every step (step 0
    included; the feedback step and, with ``advance``, the preparation after it) and the
    timed controller."""
    ctrl = PhaseTimed(make())
    first = next(iter(references.values()))
    plant = Simulator(PlantConfig(params=PARAMS))
    run_closed_loop(plant, ctrl, first, duration_s=0.3, advance=advance)
    logs, phases = [], []
    for name, ref in references.items():
        ctrl.clear()
        plant = Simulator(PlantConfig(params=PARAMS))
        log = run_closed_loop(plant, ctrl, ref, scenario=name, advance=advance)
        logs.append(log)
        phases.append(collect(ctrl, log.step_time_s))
    return logs, phases, ctrl


def slowest(logs: list[ClosedLoopLog], phases: list[PhaseTimes], count: int = 5) -> str:
    """The slowest steps by thread CPU time: scenario, step, CPU [ms] and iterations."""
    rows = [
        (float(t), log.scenario, k, int(log.iterations[k]), p)
        for log, p in zip(logs, phases, strict=True)
        for k, t in enumerate(p.feedback_cpu)
    ]
    rows.sort(key=lambda row: -row[0])
    return (
        "slowest (cpu): "
        + ", ".join(
            f"{name}[{k}] {1e3 * t:.2f} ms {it} it.{interference(p, k)}"
            for t, name, k, it, p in rows[:count]
        )
        + f"; {gc_summary(phases)}"
    )


def report_phases(label: str, phases: list[PhaseTimes], warmup: int) -> None:
    """Print the preparation phase and the per-period sum of a split variant."""
    prep = np.concatenate([p.prepare_cpu[warmup:] for p in phases])
    prep_wall = np.concatenate([p.prepare_wall for p in phases])
    its = np.concatenate([p.prepare_iterations for p in phases])
    period_wall = np.concatenate([p.period_wall for p in phases])
    period_cpu = np.concatenate([p.period_cpu for p in phases])
    print(
        f"  {'':18s} prep  cpu {distribution(prep)}; wall max {1e3 * prep_wall.max():.3f} ms; "
        f"iterations median {np.median(its[its >= 0]):.0f} max {its.max()}; "
        f"{int(np.sum(its < 0))} steps not prepared"
    )
    print(
        f"  {'':18s} sum   feedback + preparation per period, max incl. step 0: wall "
        f"{1e3 * period_wall.max():.3f} ms, cpu {1e3 * period_cpu.max():.3f} ms "
        f"(period {1e3 * DT:g} ms)"
    )


def compare_solvers(by_label: dict[str, list[ClosedLoopLog]]) -> None:
    """Each DAQP variant's commanded voltages against the OSQP LMPC's on the same closed loops
    (max and median |Δu| over the wheels and steps) and the metrics that differ between
    them side by side."""
    if "lmpc-op" not in by_label:
        return
    for label, logs in by_label.items():
        if "daqp" not in label or "advance" in label:
            continue
        print(f"  {label} against lmpc-op (same closed loops):")
        for osqp_log, log in zip(by_label["lmpc-op"], logs, strict=True):
            du = np.abs(log.commanded_voltages - osqp_log.commanded_voltages)
            a, b = compute_metrics(osqp_log, PARAMS), compute_metrics(log, PARAMS)
            rms = [float(np.hypot(*m.rms_velocity_error[:2])) for m in (a, b)]
            print(
                f"    {log.scenario:16s} |Δu| max {du.max():.2e} median {np.median(du):.1e} V;"
                f" rms |e_v| {rms[0]:.4f} / {rms[1]:.4f} m/s, peak u_m "
                f"{a.peak_friction_effort:.3f} / {b.peak_friction_effort:.3f}, fallbacks "
                f"{a.fallback_count} / {b.fallback_count} (OSQP / DAQP)"
            )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--horizons", type=int, nargs="+", default=[10, 25, 50])
    parser.add_argument(
        "--scenarios", nargs="+", default=["figure_eight", "aggressive"], help="or: all"
    )
    parser.add_argument("--warmup", type=int, default=10, help="steps dropped per run")
    parser.add_argument(
        "--variants", nargs="+", default=None, help="LMPC variants to run (default: all)"
    )
    args = parser.parse_args()
    if args.scenarios == ["all"]:
        args.scenarios = list(list_scenarios())

    references = {
        name: generate_reference(load_scenario(name), DT, PARAMS, EnvelopePolicy.PASS)
        for name in args.scenarios
    }
    print(f"dt = {DT * 1e3:g} ms, scenarios {', '.join(args.scenarios)}")
    rows = []
    for horizon in args.horizons:
        print("\n" + describe(LinearMPC(LMPCConfig(tuning=MPCTuning(horizon=horizon)))))
        variants = lmpc_variants(horizon)
        unknown = set(args.variants or ()) - set(variants)
        if unknown:
            parser.error(f"unknown variants {sorted(unknown)}; known: {sorted(variants)}")
        by_label: dict[str, list[ClosedLoopLog]] = {}
        for label, (make, advance) in variants.items():
            if args.variants is not None and label not in args.variants:
                continue
            logs, phases, timed = run(make, references, args.warmup, advance=advance)
            by_label[label] = logs
            cpu = np.concatenate([p.feedback_cpu[args.warmup :] for p in phases])
            cpu_every = np.concatenate([p.feedback_cpu for p in phases])
            step = np.concatenate([log.step_time_s[args.warmup :] for log in logs])
            every = np.concatenate([log.step_time_s for log in logs])
            first = np.array([log.step_time_s[0] for log in logs])
            stopped = sum(int(np.sum(log.status == "time_limit")) for log in logs)
            solve = np.concatenate([log.solve_time_s[args.warmup :] for log in logs])
            iters = np.concatenate([log.iterations[args.warmup :] for log in logs])
            print(f"  {label:18s} step  {distribution(step)}   ({step.size} steps)")
            print(
                f"  {'':18s} all   max incl. step 0 {1e3 * every.max():7.3f} ms; step 0 after "
                f"reset {', '.join(f'{1e3 * t:.3f}' for t in first)} ms; "
                f"{stopped} of {every.size} steps stopped by the budget"
            )
            print(
                f"  {'':18s} cpu   {distribution(cpu)}; max incl. step 0 "
                f"{1e3 * cpu_every.max():.3f} ms"
            )
            print(f"  {'':18s} QP    {distribution(solve)}")
            print(
                f"  {'':18s} iter  median {np.median(iters):5.0f}  p99 "
                f"{np.percentile(iters, 99):5.0f}  max {iters.max():5d}"
            )
            if advance:
                report_phases(label, phases, args.warmup)
            print(f"  {'':18s} {slowest(logs, phases)}")
            print(f"  {'':18s} {verdict('LMPC', GOAL_S['LMPC'], every.max(), cpu_every.max())}")
            probe = probe_step0(timed.inner, references.values())
            print(f"  {'':18s} {probe.summary(float(np.median(step)))}")
            rows += [(f"{label} N={horizon}", log) for log in logs]
        compare_solvers(by_label)
    rows += [("pi", log) for log in run(lambda: PIController(PARAMS), references, args.warmup)[0]]

    print("\nclosed-loop metrics (plant = controller parameters, no noise)")
    header = (
        f"{'controller':24s} {'scenario':14s} {'rms |e_v| m/s':>13s} {'peak u_m':>9s}"
        f" {'steps u_m>1':>11s} {'peak slip m/s':>13s} {'planned|u|/Umax':>15s}"
        f" {'steps>Umax':>10s} {'clipped':>7s} {'fallbacks':>9s}"
    )
    print(header)
    for label, log in rows:
        m = compute_metrics(log, PARAMS)
        rms = float(np.hypot(m.rms_velocity_error[0], m.rms_velocity_error[1]))
        print(
            f"{label:24s} {log.scenario:14s} {rms:13.4f} {m.peak_friction_effort:9.3f}"
            f" {m.steps_friction_effort_above_1:11d} {m.peak_slip_m_s:13.4f}"
            f" {m.peak_planned_voltage_ratio:15.4f} {m.steps_planned_voltage_above_1:10d}"
            f" {m.steps_clipped:7d} {m.fallback_count:9d}"
        )


if __name__ == "__main__":
    with threadpool_limits(limits=1):  # small matrices: BLAS threads only add contention
        main()
