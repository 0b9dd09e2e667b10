"""What a sweep reports: per-controller aggregates, their Markdown table, flat CSV rows.

:func:`summarize` gives, per controller, the fraction of runs whose controller planned a voltage
above U_max before any guard or clip, or whose driver had to clip (must be 0), the fraction with
a between-sample friction effort above 1, the fraction with wheel slip, tracking-error
percentiles and fallback counts; the runs are :class:`~mecanum_mpc.sweep.CaseResult` records.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from mecanum_mpc.benchmark import wheel_count
from mecanum_mpc.platform import Platform

if TYPE_CHECKING:
    from mecanum_mpc.sweep import CaseResult

__all__ = ["ControllerSummary", "results_csv_rows", "summarize", "summary_markdown"]


@dataclass(frozen=True)
class ControllerSummary:
    """Aggregate of one controller's runs in a sweep (fractions in [0, 1])."""

    controller: str
    runs: int
    voltage_violation_rate: float
    friction_violation_rate: float
    slip_rate: float
    tracking_error_p50_m_s: float
    tracking_error_p90_m_s: float
    tracking_error_max_m_s: float
    yaw_rate_error_p50_rad_s: float
    peak_friction_effort_max: float
    fallbacks: int
    extra: dict[str, float] = field(default_factory=dict)


def summarize(
    results: Iterable[CaseResult], key: Callable[[CaseResult], str] | None = None
) -> list[ControllerSummary]:
    """Per controller (``key``, default :attr:`CaseResult.label`; e.g.
    :func:`by_controller_and_margin`), in the order they first appear."""
    groups: dict[str, list[CaseResult]] = {}
    for r in results:
        groups.setdefault(r.label if key is None else key(r), []).append(r)
    out = []
    for name, rs in groups.items():
        err = np.array([r.tracking_error for r in rs])
        out.append(
            ControllerSummary(
                controller=name,
                runs=len(rs),
                voltage_violation_rate=float(np.mean([r.voltage_violation for r in rs])),
                friction_violation_rate=float(np.mean([r.friction_violation for r in rs])),
                slip_rate=float(np.mean([r.slipped for r in rs])),
                tracking_error_p50_m_s=float(np.percentile(err, 50)),
                tracking_error_p90_m_s=float(np.percentile(err, 90)),
                tracking_error_max_m_s=float(err.max()),
                yaw_rate_error_p50_rad_s=float(
                    np.percentile([r.rms_velocity_error[2] for r in rs], 50)
                ),
                peak_friction_effort_max=float(max(r.peak_friction_effort for r in rs)),
                fallbacks=int(sum(r.fallback_count for r in rs)),
            )
        )
    return out


def summary_markdown(summaries: Sequence[ControllerSummary]) -> str:
    """The per-controller summary as a Markdown table."""
    header = (
        "| controller | runs | voltage > U_max | friction effort > 1 | wheel slip | "
        "planar error p50 [mm/s] | p90 [mm/s] | max [mm/s] | ω_R error p50 [mrad/s] | "
        "max peak \\|u_m\\| | fallbacks |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|\n"
    )
    rows = [
        f"| {s.controller} | {s.runs} | {100 * s.voltage_violation_rate:.0f} % | "
        f"{100 * s.friction_violation_rate:.0f} % | {100 * s.slip_rate:.0f} % | "
        f"{1e3 * s.tracking_error_p50_m_s:.2f} | {1e3 * s.tracking_error_p90_m_s:.2f} | "
        f"{1e3 * s.tracking_error_max_m_s:.2f} | {1e3 * s.yaw_rate_error_p50_rad_s:.2f} | "
        f"{s.peak_friction_effort_max:.3f} | {s.fallbacks} |"
        for s in summaries
    ]
    return header + "\n".join(rows) + "\n"


def results_csv_rows(results: Iterable[CaseResult]) -> list[dict[str, object]]:
    """One flat row per run, for CSV."""
    rows = []
    for r in results:
        p = r.spec.plant
        loads = p.load_torque_nm or (0.0,) * wheel_count(r.spec.params)
        platform = r.spec.params
        rows.append(
            ({"platform": platform.name} if isinstance(platform, Platform) else {})
            | {
                "scenario": r.spec.scenario,
                "controller": r.spec.controller.value,
                "payload_kg": p.payload_kg,
                "friction_coefficient": p.friction_coefficient,
                "load_torque_nm": " ".join(f"{v:g}" for v in loads),
                "friction_margin": r.spec.options.constraints.friction_margin,
                "offset_free": r.spec.options.offset_free,
                "adaptive_traction": r.spec.options.adaptive_traction,
                "floor": "" if p.floor is None else p.floor.name,
                "seed": p.seed,
                "tracking_error_m_s": r.tracking_error,
                "rms_yaw_rate_error_rad_s": r.rms_velocity_error[2],
                "peak_voltage_ratio": r.peak_voltage_ratio,
                "peak_planned_voltage_ratio": r.peak_planned_voltage_ratio,
                "steps_clipped": r.steps_clipped,
                "peak_friction_effort": r.peak_friction_effort,
                "peak_slip_m_s": r.peak_slip_m_s,
                "steps_slipping": r.steps_slipping,
                "fallback_count": r.fallback_count,
                "final_position_drift_m": r.final_position_drift_m,
                "peak_path_error_m": r.peak_path_error_m,
                "peak_estimate_error_m": (
                    "" if r.peak_estimate_error_m is None else r.peak_estimate_error_m
                ),
            }
        )
    return rows
