"""The summary tables of finished runs: their columns, the labels they group by, and the
Markdown, console and CSV forms (what ``mecanum-mpc run``, ``bench`` and ``sweep`` print).

The runs themselves (:class:`~mecanum_mpc.benchmark.RunSpec`,
:func:`~mecanum_mpc.benchmark.run_one`) live in :mod:`mecanum_mpc.benchmark`, which re-exports
every name here.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

from mecanum_mpc.controllers.qp_solver import QPSolver
from mecanum_mpc.controllers.registry import ControllerKind
from mecanum_mpc.controllers.tuning import TrackingMode
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.platform import Platform

if TYPE_CHECKING:
    from mecanum_mpc.benchmark import RunOutcome, RunSpec

__all__ = [
    "CONSOLE_COLUMNS",
    "CONSOLE_LEGEND",
    "CONSOLE_OMITTED",
    "SUMMARY_COLUMNS",
    "Column",
    "controller_label",
    "csv_table",
    "markdown_table",
    "platform_label",
    "table_rows",
    "text_table",
    "wheel_count",
]


# Labels ------------------------------------------------------------------------------------
def controller_label(spec: RunSpec) -> str:
    """``kind`` or ``kind+offset-free`` (``+traction``, ``+pose``, ``+daqp``) for a run (what
    summaries and plots group by)."""
    suffix = "+offset-free" if spec.options.offset_free else ""
    suffix += "+traction" if spec.options.adaptive_traction else ""
    suffix += "+pose" if spec.options.track is TrackingMode.POSE else ""
    has_qp = spec.controller in (ControllerKind.LMPC, ControllerKind.NMPC_RTI)
    suffix += "+daqp" if has_qp and spec.options.qp_solver is QPSolver.DAQP else ""
    return spec.controller.value + suffix


def wheel_count(params: PlatformParams | Platform) -> int:
    """n: the paper's ``PlatformParams`` have three wheels."""
    return params.n_wheels if isinstance(params, Platform) else 3


def platform_label(params: PlatformParams | Platform) -> str | None:
    """How summaries, tables and figures name the platform: None for the paper's
    ``PlatformParams`` (whose output stays as it always was), else ``"mecanum4, 4 wheels"``."""
    if isinstance(params, Platform):
        return f"{params.name}, {params.n_wheels} wheels"
    return None


# Tables ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Column:
    """A column of the summary table: header, how to get the value, how to print it, and a
    two-line header for the console table (``short``; default: the header)."""

    header: str
    value: Callable[[RunOutcome], float | int | str]
    fmt: str = "{:.3g}"
    short: tuple[str, str] | None = None


def _mm_or_dash(metres: float) -> str:
    """[mm] to one decimal, or "–" for a run without the quantity (NaN)."""
    return "–" if math.isnan(metres) else f"{1e3 * metres:.1f}"


def _ms(seconds: float) -> float:
    return 1e3 * seconds


SUMMARY_COLUMNS: tuple[Column, ...] = (
    Column("scenario", lambda o: o.metrics.scenario, "{}", ("scenario", "")),
    Column("controller", lambda o: controller_label(o.spec), "{}", ("ctrl", "")),
    Column(
        "RMS e_vx [mm/s]",
        lambda o: 1e3 * o.metrics.rms_velocity_error[0],
        "{:.2f}",
        ("e_vx", "mm/s"),
    ),
    Column(
        "RMS e_vy [mm/s]",
        lambda o: 1e3 * o.metrics.rms_velocity_error[1],
        "{:.2f}",
        ("e_vy", "mm/s"),
    ),
    Column(
        "RMS e_ω [mrad/s]",
        lambda o: 1e3 * o.metrics.rms_velocity_error[2],
        "{:.2f}",
        ("e_ω", "mrad/s"),
    ),
    Column(
        "peak drift [mm]",
        lambda o: 1e3 * o.metrics.peak_position_drift_m,
        "{:.1f}",
        ("drift", "peak"),
    ),
    Column(
        "final drift [mm]",
        lambda o: 1e3 * o.metrics.final_position_drift_m,
        "{:.1f}",
        ("drift", "final"),
    ),
    Column(
        "peak heading error [mrad]",
        lambda o: 1e3 * o.metrics.peak_heading_drift_rad,
        "{:.1f}",
        ("head", "mrad"),
    ),
    Column(
        "peak path error [mm]",
        lambda o: 1e3 * o.metrics.peak_path_error_m,
        "{:.1f}",
        ("path", "mm"),
    ),
    Column(
        "peak estimate error [mm]",
        lambda o: _mm_or_dash(o.metrics.peak_estimate_error_m),
        "{}",
        ("est.", "mm"),
    ),
    Column(
        "RMS path error [mm]",
        lambda o: 1e3 * o.metrics.rms_path_error_m,
        "{:.1f}",
        ("path", "RMS mm"),
    ),
    # The plan before any guard or clip: the applied voltage is clipped and cannot show it.
    Column(
        "peak planned |u_n|/U_max",
        lambda o: o.metrics.peak_planned_voltage_ratio,
        "{:.3f}",
        ("plan |u|", "/U_max"),
    ),
    Column("steps clipped", lambda o: o.metrics.steps_clipped, "{}", ("clip", "steps")),
    Column("peak |u_m|", lambda o: o.metrics.peak_friction_effort, "{:.3f}", ("|u_m|", "peak")),
    Column(
        "steps |u_m|>1",
        lambda o: o.metrics.steps_friction_effort_above_1,
        "{}",
        ("|u_m|>1", "steps"),
    ),
    Column("peak slip [mm/s]", lambda o: 1e3 * o.metrics.peak_slip_m_s, "{:.2f}", ("slip", "mm/s")),
    Column("steps slipping", lambda o: o.metrics.steps_slipping, "{}", ("slip", "steps")),
    Column("fallbacks", lambda o: o.metrics.fallback_count, "{}", ("fall-", "backs")),
    Column(
        "solve median [ms]",
        lambda o: _ms(o.metrics.solve_time_median_s),
        "{:.3f}",
        ("solve", "p50 ms"),
    ),
    Column(
        "solve p99 [ms]", lambda o: _ms(o.metrics.solve_time_p99_s), "{:.3f}", ("solve", "p99 ms")
    ),
    Column(
        "step median [ms]",
        lambda o: _ms(o.metrics.step_time_median_s),
        "{:.3f}",
        ("step", "p50 ms"),
    ),
    Column(
        "step max incl. step 0 [ms]",
        lambda o: _ms(o.metrics.step_time_max_s),
        "{:.3f}",
        ("step", "max ms"),
    ),
    Column("real-time factor", lambda o: o.metrics.real_time_factor, "{:.1f}", ("real-", "time x")),
)

CONSOLE_OMITTED = (
    "peak drift [mm]",
    "peak heading error [mrad]",
    "peak estimate error [mm]",
    "RMS path error [mm]",
    "peak slip [mm/s]",
    "step median [ms]",
    "steps clipped",
    "step max incl. step 0 [ms]",
)
"""Columns of the Markdown table the console table leaves out, to fit about 120 columns."""

CONSOLE_COLUMNS: tuple[Column, ...] = tuple(
    c for c in SUMMARY_COLUMNS if c.header not in CONSOLE_OMITTED
)

CONSOLE_LEGEND = (
    "e_vx, e_vy, e_ω: RMS of true minus reference body velocity; drift: distance of the robot\n"
    "from the reference position at the end; path: its peak distance from the reference path\n"
    "(anywhere along it); plan |u|/U_max: peak planned voltage (before any\n"
    "clip) over the supply; |u_m|: peak friction effort F/(μN) between samples (> 1: more\n"
    "traction asked than the floor gives); slip steps: intervals with a wheel slipping faster\n"
    "than 10 mm/s; solve: controller time per step; real-time x: simulated time / wall time.\n"
    "All columns, peak drift included, are in table.md and table.csv; definitions in the README."
)


def table_rows(
    outcomes: Iterable[RunOutcome], columns: Sequence[Column] = SUMMARY_COLUMNS
) -> list[list[str]]:
    """Formatted cells, one row per outcome."""
    return [[c.fmt.format(c.value(o)) for c in columns] for o in outcomes]


def markdown_table(
    outcomes: Iterable[RunOutcome], columns: Sequence[Column] = SUMMARY_COLUMNS
) -> str:
    """The summary as a Markdown table."""

    def cell(text: str) -> str:
        return text.replace("|", "\\|")  # a bare | would split the cell

    header = "| " + " | ".join(cell(c.header) for c in columns) + " |"
    rule = "|" + "|".join("---" for _ in columns) + "|"
    body = ["| " + " | ".join(cell(v) for v in row) + " |" for row in table_rows(outcomes, columns)]
    return "\n".join([header, rule, *body]) + "\n"


def text_table(outcomes: Iterable[RunOutcome], columns: Sequence[Column] = CONSOLE_COLUMNS) -> str:
    """The summary as aligned plain text for a terminal, with two-line headers (about 120
    characters wide with the default columns)."""
    heads = [c.short or (c.header, "") for c in columns]
    rows = [[h[0] for h in heads], [h[1] for h in heads], *table_rows(outcomes, columns)]
    widths = [max(len(r[k]) for r in rows) for k in range(len(columns))]
    lines = [
        " ".join(
            cell.ljust(w) if k < 2 else cell.rjust(w)
            for k, (cell, w) in enumerate(zip(r, widths, strict=True))
        ).rstrip()
        for r in rows
    ]
    lines.insert(2, " ".join("-" * w for w in widths))
    return "\n".join(lines) + "\n"


def csv_table(outcomes: Iterable[RunOutcome]) -> str:
    """Every metric (unformatted, SI units) as CSV, one row per outcome; a ``platform``
    column (name) for runs on any other platform than the paper's ``PlatformParams``."""
    rows = [
        o.metrics.as_row()
        | {"controller": controller_label(o.spec)}
        | ({"platform": o.spec.params.name} if isinstance(o.spec.params, Platform) else {})
        for o in outcomes
    ]
    if not rows:
        return ""
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(rows[0]))
    writer.writeheader()
    writer.writerows(rows)
    return buffer.getvalue()
