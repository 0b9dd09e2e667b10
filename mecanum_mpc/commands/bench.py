"""``mecanum-mpc bench``: scenarios × controllers in one process; a Markdown table, a CSV of the
same runs, and the figures."""

from __future__ import annotations

import argparse
import os
import platform
from pathlib import Path
from typing import TYPE_CHECKING

from mecanum_mpc.commands.arguments import add_platform_argument, platform_from_args
from mecanum_mpc.commands.run import (
    add_controller_arguments,
    add_floor_arguments,
    add_plant_arguments,
    check_adaptive,
    check_runs,
    comma_kinds,
    comma_names,
    controller_options,
    plant_options,
)
from mecanum_mpc.controllers.registry import ControllerKind

if TYPE_CHECKING:
    from mecanum_mpc.benchmark import RunOutcome, RunSpec

HELP = "benchmark controllers × scenarios; writes a table (Markdown, CSV) and plots"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--scenarios", type=comma_names, default=None, help="comma-separated (default: all shipped)"
    )
    parser.add_argument(
        "--controllers",
        type=comma_kinds,
        default=None,
        help="comma-separated from " + ", ".join(k.value for k in ControllerKind) + " (all)",
    )
    parser.add_argument("--out", default="bench", help="output folder (bench)")
    parser.add_argument("--no-plots", action="store_true", help="write the tables only")
    parser.add_argument(
        "--quiet",
        action="store_true",
        help="no progress (a bar on a terminal, plain lines otherwise, on stderr)",
    )
    add_platform_argument(parser, closed_loop=True)
    add_controller_arguments(parser)
    add_plant_arguments(parser)
    add_floor_arguments(parser)
    parser.epilog = (
        "The console table leaves out a few columns to fit the terminal; table.md has them all "
        "and table.csv every metric in SI units. Columns: see the legend printed under the "
        "table and the README's 'What the numbers mean'."
    )


def run(args: argparse.Namespace) -> int:
    from mecanum_mpc.benchmark import (
        CONSOLE_LEGEND,
        csv_table,
        markdown_table,
        platform_label,
        run_matrix,
        text_table,
    )
    from mecanum_mpc.scenario import list_scenarios

    robot = platform_from_args(args)  # a bad platform file: exit 2 before any run
    scenarios = args.scenarios or list_scenarios()
    check_runs(scenarios, args.dt, args.duration)  # fail on a bad name or file before any run
    plant = plant_options(args, robot)
    options = controller_options(args)
    kinds = args.controllers or tuple(ControllerKind)
    check_adaptive(args, kinds)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    from mecanum_mpc.progress import Progress

    total = len(scenarios) * len(kinds)
    progress = Progress("bench", total, enabled=not args.quiet)

    def starting(spec: RunSpec, k: int, n: int) -> None:
        progress.label = f"bench {k + 1}/{n}: {spec.controller.value} on {Path(spec.scenario).stem}"

    def report(outcome: RunOutcome) -> None:
        m = outcome.metrics
        progress.note(
            f"  done: {outcome.spec.controller.value:9s} on {m.scenario:16s} "
            f"({m.n_steps} steps, real-time factor {m.real_time_factor:.1f})"
        )

    with progress:
        outcomes = run_matrix(
            scenarios,
            kinds,
            options=options,
            plant=plant,
            duration_s=args.duration,
            params=robot,
            advance=args.advance,
            on_start=starting,
            progress=progress.update,
            on_done=report,
        )
    machine = (
        f"{platform.machine()}, {os.cpu_count()} cores, "
        f"{platform.python_implementation()} {platform.python_version()}"
    )
    label = platform_label(robot)
    on = "" if label is None else f"platform {label}, "
    split = ", next step prepared after each voltage (--advance)" if args.advance else ""
    header = (
        f"Closed-loop benchmark: {on}dt = {args.dt * 1e3:g} ms, horizon N = {args.horizon}"
        f"{split}, machine: {machine}\n\n"
    )
    (out / "table.md").write_text(header + markdown_table(outcomes))
    (out / "table.csv").write_text(csv_table(outcomes))
    if not args.no_plots:
        _plots(outcomes, out, label)
    print()
    if label is not None:
        print(f"platform {label}")
    print(text_table(outcomes), end="")
    print(CONSOLE_LEGEND)
    print(
        f"\nwritten: {out / 'table.md'}, {out / 'table.csv'}" + ("" if args.no_plots else ", plots")
    )
    return 0


def _plots(outcomes: list[RunOutcome], out: Path, label: str | None) -> None:
    """The figures; titled with the platform ``label`` when it is not the paper's robot."""
    from mecanum_mpc.plots import plot_closed_loop, plot_comparison

    on = "" if label is None else f" ({label})"
    by_scenario: dict[str, list[RunOutcome]] = {}
    for o in outcomes:
        plot_closed_loop(
            o.log,
            o.plant_params,
            out / f"{o.metrics.scenario}_{o.spec.controller.value}.png",
            title=None if label is None else f"{o.log.controller_name} on {o.metrics.scenario}{on}",
            slip_threshold_m_s=o.metrics.slip_threshold_m_s,
        )
        by_scenario.setdefault(o.metrics.scenario, []).append(o)
    for name, group in by_scenario.items():
        plot_comparison(
            [o.log for o in group],
            group[0].plant_params,
            out / f"{name}_comparison.png",
            title=None if label is None else f"controllers compared on {name}{on}",
            labels=[o.spec.controller.value for o in group],
        )
