"""Issue 12's goals, measured: the 4-wheel preset beside the paper's robot, in one process.

Run: python benchmarks/bench_platforms.py [--quick] [--offline-budget] [--horizon N]
     [--platforms a,b]

For each platform (default: the paper's robot as ``PlatformParams()``, the published code path,
and the ``mecanum4`` preset) and each controller (PI, LMPC, NMPC-RTI; built by
``make_controller`` at N = 25, dt = 10 ms), every shipped scenario that fits the platform's
capability envelope runs in closed loop against the full simulator (``run_one``, the code of
``mecanum-mpc run``), and ``aggressive``, which fits neither, runs as given to see how each
controller degrades. A controller that cannot be built for a platform (or a run that raises)
is a row saying so, never a missing row.

Columns of the first table (the goals of issue 12 in brackets):

- fits: the scenario is inside the platform's envelope (``CapabilityEnvelope.fits``);
- peak |u_m|: the largest friction effort F/(μN) any wheel demanded *between samples*, on
  the plant (``metrics.peak_friction_effort``) [<= 1.00; tests allow 1.02];
- fallbacks: steps whose voltages came from a fallback instead of the solver, by kind [0];
  ``capped_solve`` is a solve the step budget (the period less a margin, wall clock) cut
  short: on a loaded machine it measures the load (``--offline-budget`` takes the budget
  away, to see the algorithm's own);
- plan |u|/U_max: the largest voltage the controller itself planned, before any guard or
  clip (``peak_planned_voltage_ratio``) [<= 1];
- RMS e_vx, e_vy [mm/s], e_ω [mrad/s]: tracking error, true minus reference body velocity;
- slip steps: intervals with a wheel slipping faster than 10 mm/s;
- step p50 / p99 [ms]: controller step time over the run (step 0 included);
- goals: "met" when the three bracketed goals hold on a fitting scenario, else which missed;
  on ``aggressive`` (outside the envelope, so asking more than the floor gives) "graceful"
  when the controller gives up tracking rather than traction: the run finishes with 0
  fallbacks, no planned voltage above U_max, |u_m| <= 1.02 and no wheel slipping (the PI
  baseline, which has no friction constraint, is expected to miss this).

The second table is the LMPC's step time at N = 25 on the scenarios that fit *every* platform
(median and p99 over all their steps after the first, ``WARM_UP``), and its ratio to the
first platform's [mecanum4/kubela2008 median <= 1.3]. The machine is shared: the ratio from
one run of this script is what counts, not the absolute times.
"""

from __future__ import annotations

import argparse
import os
import platform as host
import sys
import time
from collections import Counter
from dataclasses import dataclass

import numpy as np

from mecanum_mpc.benchmark import RunOutcome, RunSpec, run_one, wheel_count
from mecanum_mpc.controllers.base import FallbackKind
from mecanum_mpc.controllers.registry import ControllerKind, ControllerOptions, make_controller
from mecanum_mpc.controllers.tuning import OFFLINE_STEP_BUDGET_S
from mecanum_mpc.envelope import capability_envelope
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.platform import Platform
from mecanum_mpc.platform_file import resolve_platform
from mecanum_mpc.scenario import list_scenarios, load_scenario

KINDS = (ControllerKind.PI, ControllerKind.LMPC, ControllerKind.NMPC_RTI)
GRACEFUL = "aggressive"  # the shipped scenario beyond every envelope
WARM_UP = 1  # steps left out of the step-time statistics (step 0 builds warm starts)
FRICTION_GOAL = 1.00
FRICTION_TOLERANCE = 1.02  # the tests' bound: the plant's between-sample peak detection
VOLTAGE_GOAL = 1.0 + 1e-9  # planned voltages are held at (1 − 1e-3)·U_max
QUICK_DURATION_S = 1.5


@dataclass(frozen=True)
class Row:
    """One cell of the matrix: a finished run, or why there is none."""

    platform: str
    kind: ControllerKind
    scenario: str
    fits: bool
    outcome: RunOutcome | None = None
    problem: str = ""


def _name(params: PlatformParams | Platform) -> str:
    return params.name if isinstance(params, Platform) else "kubela2008"


def _first_line(exc: BaseException) -> str:
    text = f"{type(exc).__name__}: {exc}".splitlines()[0]
    return text if len(text) <= 90 else text[:87] + "..."


def _buildable(
    kind: ControllerKind, params: PlatformParams | Platform, opts: ControllerOptions
) -> str:
    """'' when ``make_controller`` builds ``kind`` for ``params``, else why it does not."""
    try:
        make_controller(kind, params, opts)
    except Exception as exc:  # any failure is a finding, reported in the table
        return "cannot be built: " + _first_line(exc)
    return ""


def run_rows(
    platforms: dict[str, PlatformParams | Platform],
    horizon: int,
    duration_s: float | None,
    step_budget_s: float | None = None,
) -> list[Row]:
    """Every platform × controller × (fitting scenario, plus ``aggressive``)."""
    opts = ControllerOptions(horizon=horizon, step_budget_s=step_budget_s)
    rows = []
    for name, params in platforms.items():
        env = capability_envelope(params)
        fitting = {s: env.fits(load_scenario(s)) for s in list_scenarios()}
        scenarios = [s for s, ok in fitting.items() if ok or s == GRACEFUL]
        for kind in KINDS:
            problem = _buildable(kind, params, opts)
            for scenario in scenarios:
                row = Row(name, kind, scenario, fitting[scenario], problem=problem)
                if not problem:
                    spec = RunSpec(scenario, kind, opts, duration_s=duration_s, params=params)
                    try:
                        row = Row(name, kind, scenario, fitting[scenario], run_one(spec))
                    except Exception as exc:  # reported, not skipped
                        row = Row(name, kind, scenario, fitting[scenario], problem=_first_line(exc))
                rows.append(row)
                line = f"  {name:12s} {kind.value:9s} {scenario:16s} {_verdict(row)}"
                print(line, file=sys.stderr, flush=True)
    return rows


def _verdict(row: Row) -> str:
    """'met' / 'NOT met: ...' on a fitting scenario, 'graceful' / 'NOT graceful: ...' beyond."""
    if row.outcome is None:
        return row.problem
    m = row.outcome.metrics
    effort_bound = FRICTION_GOAL if row.fits else FRICTION_TOLERANCE
    misses = [
        what
        for what, bad in (
            (f"|u_m| > {effort_bound:g}", m.peak_friction_effort > effort_bound),
            ("fallbacks", m.fallback_count > 0),
            ("planned |u| > U_max", m.peak_planned_voltage_ratio > VOLTAGE_GOAL),
            ("slip", not row.fits and m.steps_slipping > 0),
        )
        if bad
    ]
    word = "met" if row.fits else "graceful"
    return word if not misses else f"NOT {word}: " + ", ".join(misses)


def _fallbacks(outcome: RunOutcome) -> str:
    """The count, with the kinds: ``capped_solve`` is a solve the step budget (wall clock)
    stopped, so on a loaded machine it counts time, not the algorithm."""
    kinds = Counter(k for k in outcome.log.fallback.tolist() if k != FallbackKind.NONE.value)
    detail = ", ".join(f"{kind} {count}" for kind, count in sorted(kinds.items()))
    return f"{outcome.metrics.fallback_count}" + (f" ({detail})" if detail else "")


def _cell(text: str) -> str:
    return text.replace("|", "\\|")  # a bare | would split the Markdown cell


def results_table(rows: list[Row]) -> str:
    """The first table (see the module docstring for the columns)."""
    head = (
        "| platform | controller | scenario | fits | peak \\|u_m\\| | fallbacks | "
        "plan \\|u\\|/U_max | RMS e_vx [mm/s] | RMS e_vy [mm/s] | RMS e_ω [mrad/s] | "
        "slip steps | step p50 [ms] | step p99 [ms] | goals |"
    )
    lines = [head, "|" + "---|" * 14]
    for r in rows:
        lead = f"| {r.platform} | {r.kind.value} | {r.scenario} | {'yes' if r.fits else 'no'} |"
        if r.outcome is None:
            lines.append(lead + " – |" * 9 + f" {_cell(r.problem)} |")
            continue
        m = r.outcome.metrics
        e = 1e3 * m.rms_velocity_error
        lines.append(
            lead + f" {m.peak_friction_effort:.3f} | {_fallbacks(r.outcome)} | "
            f"{m.peak_planned_voltage_ratio:.3f} | {e[0]:.2f} | {e[1]:.2f} | {e[2]:.2f} | "
            f"{m.steps_slipping} | {1e3 * m.step_time_median_s:.3f} | "
            f"{1e3 * m.step_time_p99_s:.3f} | {_cell(_verdict(r))} |"
        )
    return "\n".join(lines) + "\n"


def timing_table(rows: list[Row]) -> str:
    """LMPC step time on the scenarios every platform fits, and its ratio to the first's."""
    platforms = list(dict.fromkeys(r.platform for r in rows))
    common = set.intersection(
        *({r.scenario for r in rows if r.platform == p and r.fits} for p in platforms)
    )
    lines = [
        f"LMPC step time at N = {_horizon(rows)} on the scenarios every platform fits "
        f"({', '.join(sorted(common)) or 'none'}), steps after the first {WARM_UP}:",
        "",
        "| platform | n | steps | step median [ms] | step p99 [ms] | median ratio | p99 ratio |",
        "|---|---|---|---|---|---|---|",
    ]
    first = None
    for p in platforms:
        runs = [
            r.outcome
            for r in rows
            if r.platform == p and r.kind is ControllerKind.LMPC and r.scenario in common
        ]
        if not common or any(o is None for o in runs) or not runs:
            why = next((r.problem for r in rows if r.platform == p and r.problem), "no runs")
            lines.append(f"| {p} | – | – | – | – | – | {_cell(why)} |")
            continue
        times = np.concatenate([o.log.step_time_s[WARM_UP:] for o in runs])
        median, p99 = float(np.median(times)), float(np.percentile(times, 99))
        first = first or (median, p99)
        n = wheel_count(runs[0].spec.params)
        lines.append(
            f"| {p} | {n} | {times.size} | {1e3 * median:.3f} | {1e3 * p99:.3f} | "
            f"{median / first[0]:.2f} | {p99 / first[1]:.2f} |"
        )
    return "\n".join(lines) + "\n"


def _horizon(rows: list[Row]) -> int:
    return next((r.outcome.spec.options.horizon for r in rows if r.outcome is not None), 0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--quick", action="store_true", help=f"each run {QUICK_DURATION_S:g} s (a smoke test)"
    )
    parser.add_argument("--horizon", type=int, default=25, help="MPC horizon N (25)")
    parser.add_argument(
        "--offline-budget",
        action="store_true",
        help="no wall-clock step budget (OFFLINE_STEP_BUDGET_S, as a sweep): fallbacks that "
        "do not depend on the machine's load",
    )
    parser.add_argument(
        "--platforms",
        default="kubela2008,mecanum4",
        help="comma list of presets or files; kubela2008 is the paper's PlatformParams()",
    )
    args = parser.parse_args()
    platforms: dict[str, PlatformParams | Platform] = {}
    for name in args.platforms.split(","):
        params = PlatformParams() if name == "kubela2008" else resolve_platform(name)
        platforms[_name(params)] = params
    duration = QUICK_DURATION_S if args.quick else None
    length = f"quick ({QUICK_DURATION_S:g} s per run)" if args.quick else "whole scenarios"
    start = time.perf_counter()
    budget = OFFLINE_STEP_BUDGET_S if args.offline_budget else None
    rows = run_rows(platforms, args.horizon, duration, budget)
    print()
    print(
        f"Platforms benchmark: N = {args.horizon}, dt = 10 ms, "
        f"step budget {'offline' if args.offline_budget else 'real time'}, "
        f"{length}; "
        f"machine: {host.machine()}, {os.cpu_count()} cores, Python {host.python_version()}; "
        f"{time.perf_counter() - start:.0f} s in all\n"
    )
    print(results_table(rows))
    print(timing_table(rows))


if __name__ == "__main__":
    main()
