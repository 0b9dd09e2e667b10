"""Compare NMPC (IPOPT), NMPC (real-time iteration) and the linearised MPC in one process.

Problem: horizon N = 25, dt = 10 ms, full nonlinear 6-state model with gyroscopic terms for
the NMPC (Radau IIA, 2 stages per interval; NMPC-RTI-REDUCED: currents eliminated, 3 states,
RK4), voltage bounds hard, friction effort soft (exact
L1 + small L2) at the quasi-steady current at both ends of every interval. Plant: the full
12-state simulator (wheel slip, stiff integration), nominal parameters. Scenarios: the
jerk-limited references ``paper_step``, ``spin_translate`` (translating while turning, where
the gyroscopic nonlinearity matters), ``aggressive`` (outside the capability envelope) and the
raw, unfiltered paper step (1, 0.2, 0) m/s from rest (friction bound active for ~0.2 s).

Per controller and scenario: step-time distribution after a warm-up of ``--warmup`` steps
(median / p99 / max, the controller's whole ``step`` call), the max over every step including
step 0 and step 0 itself (the first after ``reset`` and ``prepare``, which the closed loop calls
with the measurement the robot stands at, so that step 0 takes the prepared solve), the thread
CPU time of the same calls (p99, max incl. step 0), the steps the budget stopped, solver
iterations, fallbacks, tracking (RMS and peak body-velocity error) and constraint metrics (peak
planned |u|/U_max before any clip, driver clips, peak demanded friction effort between samples,
intervals above 1). Per controller, step 0 when the measurement differs from the prepared one
(``step0_probe.py``: prepared at rest, measured with sensor noise, so step 0 solves).

Variants ``NMPC-RTI (DAQP)`` and ``NMPC-RTI (DAQP)+advance`` (issue 15): the RTI with its QP
condensed and solved by DAQP (``RTISettings(qp_solver=QPSolver.DAQP)``), without and with the
split (its preparation: QP data, condensing, DAQP's factorisation; its feedback: the condensed
vectors moved by the measured x0 and a solve from the kept working set).

Variants ``LMPC+advance`` and ``NMPC-RTI+advance``: the same controllers with the
feedback/preparation split (the closed loop calls ``prepare_next`` after each voltage); their
step columns are the feedback phase, and a line per controller gives the preparation phase
and the sum of both per period. Per LMPC and RTI variant, issue 11's goal (max over every step
including step 0, every scenario: LMPC <= 1 ms, RTI <= 2.5 ms) in wall and thread CPU time.

Platforms (``--platforms``, presets or platform files; default ``kubela2008 mecanum4``): every
controller and scenario runs on each, the controller's model and the plant both that platform,
in one process so that the platforms' step times compare (mecanum4: 4 wheels, state (ν, i) of
7, N = 25; NLP and QP sizes printed per controller). JIT variants and the LMPC run on the paper
robot only (the LMPC is skipped, with a note, where it does not take the platform).

Per IPOPT run, issue 11's goal (never over its budget, an overrun a counted fallback): the
steps over the budget by wall time from the step's call to its return, the same without the
time the step's thread waited for a CPU, and the solver thread's counts (calls abandoned at the
budget, steps that found one still running), and the "after the wait" lines: the wall and
thread CPU time from the step's last wait for the solver thread to its return, per outcome
(median / p99 / p99.9 / max), how late the step's thread resumed after a wait that timed out,
and the reads of IPOPT's ``stats()`` (on which thread, CPU, page faults). ``--paced`` starts
each step a control period after the previous one in wall time
(:class:`phase_timing.PhaseTimed`), as on a robot: unpaced, the next step follows ≈ 1 ms after
a returned one and finds an abandoned IPOPT call still running far more often than a real-time
loop would. IPOPT's goal is judged paced.

Run: ``python benchmarks/bench_nmpc.py [--no-jit] [--scenarios paper_step spin_translate]
[--platforms kubela2008 mecanum4] [--paced]``. JIT variants compile with the system C compiler at
construction (10–60 s each).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from phase_timing import (
    GOAL_S,
    PhaseTimed,
    PhaseTimes,
    WaitProbe,
    after_wait_lines,
    collect,
    gc_summary,
    slowest,
    verdict,
)
from step0_probe import probe_step0
from threadpoolctl import threadpool_limits

from mecanum_mpc.closed_loop import run_closed_loop
from mecanum_mpc.controllers.base import Controller
from mecanum_mpc.controllers.discretization import Discretization
from mecanum_mpc.controllers.nmpc import NMPCConfig, NMPCSolver, NonlinearMPC
from mecanum_mpc.controllers.nmpc.config import RTISettings
from mecanum_mpc.controllers.qp_solver import QPSolver
from mecanum_mpc.envelope import capability_envelope
from mecanum_mpc.metrics import compute_metrics
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.platform import Platform
from mecanum_mpc.platform_file import resolve_platform
from mecanum_mpc.reference import EnvelopePolicy, SampledReference, generate_reference
from mecanum_mpc.scenario import load_scenario
from mecanum_mpc.simulator import PlantConfig, Simulator

DT = 0.01
RAW_STEP = "raw_paper_step"


@dataclass(frozen=True)
class Entry:
    """One controller of the table: a name and how to build it."""

    name: str
    build: Callable[[], Controller]
    advance: bool = False  # closed loop with the feedback/preparation split (prepare_next)


def _controllers(jit: bool, params: PlatformParams | Platform) -> list[Entry]:
    entries = []
    paper = isinstance(params, PlatformParams)
    if paper:
        try:
            from mecanum_mpc.controllers.lmpc import LinearMPC, LMPCConfig

            entries.append(Entry("LMPC (OSQP)", lambda: LinearMPC(LMPCConfig())))
            entries.append(Entry("LMPC+advance", lambda: LinearMPC(LMPCConfig()), True))
        except ImportError:  # pragma: no cover - the LMPC is part of the package
            print("LMPC not available; skipped")
    entries += [
        Entry(
            "NMPC-IPOPT",
            lambda: NonlinearMPC(NMPCConfig(params=params, solver=NMPCSolver.IPOPT)),
        ),
        Entry("NMPC-RTI", lambda: NonlinearMPC(NMPCConfig(params=params, solver=NMPCSolver.RTI))),
        Entry(
            "NMPC-RTI+advance",
            lambda: NonlinearMPC(NMPCConfig(params=params, solver=NMPCSolver.RTI)),
            True,
        ),
        Entry("NMPC-RTI (DAQP)", lambda: _daqp_rti(params)),
        Entry("NMPC-RTI (DAQP)+advance", lambda: _daqp_rti(params), True),
        Entry(
            "NMPC-RTI-REDUCED",
            lambda: NonlinearMPC(
                NMPCConfig(
                    params=params,
                    solver=NMPCSolver.RTI,
                    discretization=Discretization.REDUCED_RK4,
                )
            ),
        ),
    ]
    if jit and paper:
        entries += [
            Entry("NMPC-IPOPT-JIT", lambda: NonlinearMPC(NMPCConfig(jit=True))),
            Entry(
                "NMPC-RTI-JIT",
                lambda: NonlinearMPC(NMPCConfig(solver=NMPCSolver.RTI, jit=True)),
            ),
        ]
    return entries


def _daqp_rti(params: PlatformParams | Platform) -> NonlinearMPC:
    """The RTI with its QP condensed and solved by DAQP (issue 15)."""
    rti = RTISettings(qp_solver=QPSolver.DAQP)
    return NonlinearMPC(NMPCConfig(params=params, solver=NMPCSolver.RTI, rti=rti))


def _references(
    names: list[str], params: PlatformParams | Platform
) -> dict[str, tuple[object, bool]]:
    env = capability_envelope(params)
    out: dict[str, tuple[object, bool]] = {}
    for name in names:
        if name == RAW_STEP:
            out[name] = (SampledReference.step((1.0, 0.2, 0.0), DT, 1.5), False)
            continue
        scenario = load_scenario(name)
        out[name] = (
            generate_reference(scenario, DT, policy=EnvelopePolicy.PASS),
            env.fits(scenario),
        )
    return out


def _size(controller: Controller) -> str:
    if isinstance(controller, NonlinearMPC):
        lay = controller.ocp.layout
        text = f"NLP {lay.n_w} variables, {lay.n_g} constraints"
        if controller._rti is not None:
            n, m = controller._rti.qp_size
            text += f"; QP {n} variables, {m} rows, {controller._rti.nnz_constraint_jacobian} nnz"
        return text
    layout = getattr(controller, "layout", None)
    if layout is not None and hasattr(layout, "n"):
        return f"QP {layout.n} variables"
    return ""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--no-jit", action="store_true", help="skip the JIT-compiled variants")
    parser.add_argument("--warmup", type=int, default=10, help="steps left out of the timing")
    parser.add_argument(
        "--paced",
        action="store_true",
        help="start each step a control period after the previous one, in wall time "
        "(phase_timing.PhaseTimed: what IPOPT's solver thread meets on a robot)",
    )
    parser.add_argument(
        "--scenarios",
        nargs="+",
        default=["paper_step", "spin_translate", "aggressive", RAW_STEP],
    )
    parser.add_argument(
        "--controllers",
        nargs="+",
        default=None,
        help="only these controllers (names as in the table, e.g. NMPC-RTI NMPC-IPOPT)",
    )
    parser.add_argument(
        "--platforms",
        nargs="+",
        default=["kubela2008", "mecanum4"],
        help="presets or platform files; kubela2008 runs as the paper's PlatformParams()",
    )
    args = parser.parse_args()
    print(f"N = 25, dt = {DT * 1e3:g} ms, plant: full simulator, nominal parameters")
    header = (
        f"{'platform':10s} {'controller':23s} {'scenario':16s} {'fits':>4s} "
        f"{'med ms':>7s} {'p99 ms':>7s} "
        f"{'max ms':>7s} {'max0 ms':>7s} {'st0 ms':>7s} {'cpu99':>7s} {'cpumax0':>7s} "
        f"{'TL':>3s} {'it med':>6s} {'fb':>3s} "
        f"{'rms vx':>8s} {'rms vy':>8s} {'rms wz':>8s} "
        f"{'peak |e|':>8s} {'plan/Umax':>9s} {'clip':>4s} {'peak um':>7s} {'>1':>3s}"
    )
    runs = []
    for platform_name in args.platforms:
        params = _platform(platform_name)
        references = _references(args.scenarios, params)
        runs += [
            (order, platform_name, params, entry, references)
            for order, entry in enumerate(_controllers(not args.no_jit, params))
            if args.controllers is None or entry.name in args.controllers
        ]
    # Controller by controller, the platforms back to back: the machine's load drifts, and the
    # comparison that matters is one solver on two platforms.
    runs.sort(key=lambda run: run[0])
    rows = []
    for _, platform_name, params, entry, references in runs:
        rows += _rows(platform_name, params, entry, references, args.warmup, args.paced)
    print()
    print(header)
    for row in rows:
        print(row)
    print(
        "\nmed/p99/max: controller step wall time after warm-up; max0: max over every step "
        "including step 0; st0: step 0 (the first after reset and prepare); cpu99, cpumax0: "
        "thread CPU time, p99 after warm-up and max including step 0; TL: steps the budget "
        "stopped (counted fallbacks); plan/Umax: peak planned |u|/U_max before any clip; "
        "clip: steps the driver clipped; it med: median solver "
        "iterations (IPOPT iterations, or OSQP iterations of the one RTI QP); fb: fallbacks; "
        "rms: body-velocity error [m/s, m/s, rad/s]; peak um: max demanded friction effort "
        "between samples; >1: intervals above 1."
    )


def _summary(label: str, entry: Entry, phases: list, scenarios: list[str]) -> None:
    """Issue 11's goal per scenario and over every scenario (max incl. step 0, wall and thread
    CPU) and, for a split, the preparation phase and the sum of both per period."""
    wall = max(float(p.feedback_wall.max()) for p in phases)
    cpu = max(float(p.feedback_cpu.max()) for p in phases)
    goal = next((g for key, g in GOAL_S.items() if entry.name.startswith(key)), None)
    if goal is not None:
        phase = "feedback phase " if entry.advance else ""
        for scen, p in zip(scenarios, phases, strict=True):
            line = verdict(
                entry.name, goal, float(p.feedback_wall.max()), float(p.feedback_cpu.max())
            )
            print(f"{label} [{scen}]: {phase}{line}")
        print(f"{label} [every scenario]: {phase}{verdict(entry.name, goal, wall, cpu)}")
        for line in slowest(phases, scenarios):
            print(f"{label}: slowest {phase.strip() or 'step'}: {line}")
        print(f"{label}: {gc_summary(phases)}")
    feedback_cpu = np.concatenate([p.feedback_cpu for p in phases]) * 1e3
    phase = "feedback " if entry.advance else "step "
    print(
        f"{label}: thread CPU [ms] {phase}median {np.median(feedback_cpu):.3f} / p99 "
        f"{np.percentile(feedback_cpu, 99):.3f} / max {feedback_cpu.max():.3f}"
    )
    if entry.advance:
        prep_cpu = max(float(p.prepare_cpu.max(initial=0.0)) for p in phases)
        prep_wall = max(float(p.prepare_wall.max(initial=0.0)) for p in phases)
        its = np.concatenate([p.prepare_iterations for p in phases])
        sum_wall = max(float(p.period_wall.max()) for p in phases)
        sum_cpu = max(float(p.period_cpu.max()) for p in phases)
        prepare_cpu = np.concatenate([p.prepare_cpu for p in phases]) * 1e3
        print(
            f"{label}: thread CPU [ms] preparation median {np.median(prepare_cpu):.3f} / p99 "
            f"{np.percentile(prepare_cpu, 99):.3f}"
        )
        print(
            f"{label}: preparation max wall {1e3 * prep_wall:.3f} ms, cpu {1e3 * prep_cpu:.3f} "
            f"ms, iterations max {its.max(initial=0)}, {int(np.sum(its < 0))} steps not "
            f"prepared; feedback + preparation per period max wall {1e3 * sum_wall:.3f} ms, "
            f"cpu {1e3 * sum_cpu:.3f} ms (period {1e3 * DT:g} ms)"
        )


def _ipopt_overruns(
    label: str, ctrl: Controller, phases: PhaseTimes, probe: WaitProbe | None = None
) -> None:
    """IPOPT's goal (issue 11: never over its budget, an overrun a counted fallback): the
    steps over the budget by wall time (step 0 included), those still over it without the
    time the step's thread waited for a CPU (the machine's share), and the solver thread's
    counts: calls the step stopped waiting for at the budget, and steps that found one still
    running (both checked fallbacks with status TIME_LIMIT); with ``probe``, the work after the
    step's wait, its wake-up and the statistics reads (:class:`phase_timing.WaitProbe`)."""
    chain = getattr(ctrl, "_chain", None)
    if getattr(chain, "ipopt", None) is None:
        return
    budget = ctrl.budget.budget_s
    step_time_s = phases.feedback_wall
    over = step_time_s > budget
    own = step_time_s - np.nan_to_num(phases.feedback_runq)
    counts = (
        f"; abandoned at the budget {chain.abandoned_steps}, found the solver busy "
        f"{chain.busy_steps}"
        if getattr(chain, "thread", None) is not None
        else "; no solver thread"
    )
    print(
        f"{label}: steps over the {1e3 * budget:g} ms budget {int(over.sum())} of "
        f"{step_time_s.size} (max {1e3 * step_time_s.max():.3f} ms); without the step thread's "
        f"run-queue wait {int(np.sum(own > budget))} (max {1e3 * own.max():.3f} ms){counts}"
    )
    if probe is not None and probe.active:
        for line in after_wait_lines(probe.record):
            print(f"{label}: {line}")


def _platform(name: str) -> PlatformParams | Platform:
    """The paper's PlatformParams for kubela2008 (its published code path), else the preset."""
    return PlatformParams() if name == "kubela2008" else resolve_platform(name)


def _rows(
    platform_name: str,
    params: PlatformParams | Platform,
    entry: Entry,
    references: dict[str, tuple[object, bool]],
    warmup: int,
    paced: bool = False,
) -> list[str]:
    rows = []
    start = time.perf_counter()
    inner = entry.build()
    build_s = time.perf_counter() - start
    print(f"{platform_name} {entry.name}: built in {build_s:.2f} s; {_size(inner)}")
    controller = PhaseTimed(inner, DT if paced else None)
    plant = PlantConfig(params=params)
    warm, phases = [], []
    for scen, (reference, fits) in references.items():
        controller.clear()
        log = run_closed_loop(
            Simulator(plant), controller, reference, scenario=scen, advance=entry.advance
        )
        phases.append(collect(controller, log.step_time_s, log.iterations))
        cpu = np.asarray(controller.cpu_s) * 1e3
        met = compute_metrics(log, params)
        steps = log.step_time_s[warmup:] * 1e3
        warm.append(np.median(steps) / 1e3)
        rows.append(
            f"{platform_name:10s} {entry.name:23s} {scen:16s} {'yes' if fits else 'no':>4s} "
            f"{np.median(steps):7.3f} {np.percentile(steps, 99):7.3f} {steps.max():7.3f} "
            f"{1e3 * log.step_time_s.max():7.3f} {1e3 * log.step_time_s[0]:7.3f} "
            f"{np.percentile(cpu[warmup:], 99):7.3f} {cpu.max():7.3f} "
            f"{int(np.sum(log.status == 'time_limit')):3d} "
            f"{int(np.median(log.iterations)):6d} {met.fallback_count:3d} "
            f"{met.rms_velocity_error[0]:8.2e} {met.rms_velocity_error[1]:8.2e} "
            f"{met.rms_velocity_error[2]:8.2e} {np.max(met.peak_velocity_error):8.2e} "
            f"{met.peak_planned_voltage_ratio:9.4f} {met.steps_clipped:4d} "
            f"{met.peak_friction_effort:7.4f} "
            f"{met.steps_friction_effort_above_1:3d}"
        )
        _ipopt_overruns(
            f"{platform_name} {entry.name} [{scen}]", inner, phases[-1], controller.probe
        )
    _summary(f"{platform_name} {entry.name}", entry, phases, list(references))
    if callable(getattr(inner, "prepare", None)):
        probe = probe_step0(inner, [ref for ref, _ in references.values()])
        print(f"{platform_name} {entry.name}: {probe.summary(float(np.median(warm)))}")
    return rows


if __name__ == "__main__":
    with threadpool_limits(limits=1):  # small matrices: BLAS threads only add contention
        main()
