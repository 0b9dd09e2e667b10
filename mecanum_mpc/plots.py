"""Figures (matplotlib, headless-safe: the Agg canvas is used directly, no pyplot state)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import FormatStrFormatter, NullFormatter

from mecanum_mpc.open_loop import StepResponse
from mecanum_mpc.params import PlatformParams

if TYPE_CHECKING:
    from matplotlib.axes import Axes

    from mecanum_mpc.closed_loop import ClosedLoopLog
    from mecanum_mpc.sweep import CaseResult

WHEEL_COLOURS = ("tab:blue", "tab:orange", "tab:green")
AXIS_LABELS = ("$v_x$ [m/s]", "$v_y$ [m/s]", r"$\omega_R$ [rad/s]")


def _limit_lines(ax, bound: float, label: str) -> None:
    for sign in (1.0, -1.0):
        ax.axhline(
            sign * bound, color="tab:red", ls="--", lw=1.0, label=label if sign > 0 else None
        )


def plot_step_response(
    response: StepResponse, path: str | Path, *, title: str | None = None
) -> Path:
    """Write the open-loop step (paper Fig. 5 plus voltages, currents, friction efforts) as PNG.

    Returns the path written.
    """
    fig = Figure(figsize=(9.0, 10.0), layout="constrained")
    axes = fig.subplots(4, 1, sharex=True)
    t = response.time_s
    ax = axes[0]
    for j, label in enumerate(AXIS_LABELS):
        ax.plot(t, response.body_velocity[:, j], label=label.split(" ")[0])
        if np.isfinite(response.target_body_velocity[j]):
            ax.axhline(response.target_body_velocity[j], color="0.6", lw=0.8, ls=":")
    ax.set_ylabel("body velocity\n[m/s], [rad/s]")
    ax.legend(loc="lower right", ncols=3)
    ax.set_title(title or "Open-loop voltage step of the 6-state model (cf. paper Fig. 5)")

    ax = axes[1]
    for i in range(3):
        ax.plot(
            t,
            np.full_like(t, response.voltages[i]),
            color=WHEEL_COLOURS[i],
            label=f"$u_{{n{i + 1}}}$",
        )
    _limit_lines(ax, response.supply_voltage_v, r"$\pm U_{max}$")
    ax.set_ylabel("voltage [V]")
    ax.legend(loc="center right", ncols=4)

    ax = axes[2]
    for i in range(3):
        ax.plot(t, response.states[:, 3 + i], color=WHEEL_COLOURS[i], label=f"$i_{i + 1}$")
    ax.set_ylabel("current [A]")
    ax.legend(loc="upper right", ncols=3)

    ax = axes[3]
    for i in range(3):
        ax.plot(
            t, response.friction_effort[:, i], color=WHEEL_COLOURS[i], label=f"$u_{{m{i + 1}}}$"
        )
    _limit_lines(ax, 1.0, "friction limit ±1")
    ax.set_ylabel("friction effort [-]")
    ax.set_xlabel("time t [s]")
    ax.legend(loc="upper right", ncols=4)
    for a in axes:
        a.grid(True, alpha=0.3)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    return path


# Closed loop ------------------------------------------------------------------------------
def _velocity_panel(
    ax: Axes, log: ClosedLoopLog, *, label: str | None = None, reference: bool = True
) -> None:
    v = log.true_body_velocity
    for j, name in enumerate(AXIS_LABELS):
        short = name.split(" ")[0]
        ax.plot(log.time_s, v[:, j], color=WHEEL_COLOURS[j], label=f"{short} {label or ''}".strip())
        if reference:
            ax.plot(
                log.time_s,
                log.reference_body_velocity[:, j],
                color=WHEEL_COLOURS[j],
                ls="--",
                lw=1.0,
                alpha=0.8,
                label=f"{short} reference",
            )
    ax.set_ylabel("body velocity\n[m/s], [rad/s]")


def plot_closed_loop(
    log: ClosedLoopLog, params: PlatformParams, path: str | Path, *, title: str | None = None
) -> Path:
    """Six panels of one closed-loop run: velocities (reference dashed), applied voltages with
    ±U_max, between-sample friction effort with ±1, slip velocity, world path, solve times.

    ``log`` is a :class:`mecanum_mpc.closed_loop.ClosedLoopLog`, ``params`` the plant's
    parameters (for U_max). Returns the path written.
    """
    fig = Figure(figsize=(13.0, 10.0), layout="constrained")
    axes = fig.subplots(3, 2)
    t = log.time_s
    _velocity_panel(axes[0, 0], log)
    axes[0, 0].legend(loc="best", ncols=2, fontsize="small")
    axes[0, 0].set_title("tracking")

    ax = axes[1, 0]
    for i in range(3):
        ax.step(
            t,
            log.applied_voltages[:, i],
            where="post",
            color=WHEEL_COLOURS[i],
            label=f"$u_{{n{i + 1}}}$",
        )
    _limit_lines(ax, params.supply_voltage_v, r"$\pm U_{max}$")
    ax.set_ylabel("applied voltage [V]")
    ax.legend(loc="best", ncols=4, fontsize="small")

    ax = axes[2, 0]
    for i in range(3):
        ax.plot(
            t,
            log.demanded_friction_effort_peak[:, i],
            color=WHEEL_COLOURS[i],
            label=f"wheel {i + 1}",
        )
    ax.axhline(1.0, color="tab:red", ls="--", lw=1.0, label="limit 1")
    ax.set_ylim(bottom=0.0)
    ax.set_ylabel("peak |friction effort|\nwithin each interval [-]")
    ax.set_xlabel("time t [s]")
    ax.legend(loc="best", ncols=4, fontsize="small")

    ax = axes[0, 1]
    for i in range(3):
        ax.plot(
            t, 1e3 * log.slip_velocity_peak[:, i], color=WHEEL_COLOURS[i], label=f"wheel {i + 1}"
        )
    ax.set_ylabel("peak |slip velocity| [mm/s]")
    ax.set_title("wheel slip")
    ax.legend(loc="best", fontsize="small")

    ax = axes[1, 1]
    pose = log.true_pose
    ax.plot(pose[:, 0], pose[:, 1], color="tab:blue", label="robot")
    if np.all(np.isfinite(log.reference_pose)):
        ref = log.reference_pose - log.reference_pose[0] + pose[0]
        ax.plot(ref[:, 0], ref[:, 1], color="0.4", ls="--", label="reference")
    ax.plot(pose[0, 0], pose[0, 1], "o", color="tab:green", label="start")
    ax.set_xlabel("X [m]")
    ax.set_ylabel("Y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title("world-frame path")
    ax.legend(loc="best", fontsize="small")

    ax = axes[2, 1]
    solve_ms = np.maximum(1e3 * log.solve_time_s, 1e-4)
    period_ms = 1e3 * log.dt_s
    bins = np.logspace(np.log10(solve_ms.min()), np.log10(max(solve_ms.max(), period_ms)), 50)
    ax.hist(solve_ms, bins=bins, color="tab:purple", alpha=0.8, label="solve time")
    ax.set_xscale("log")
    ax.xaxis.set_major_formatter(FormatStrFormatter("%g"))
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.axvline(period_ms, color="tab:red", ls="--", label=f"control period {period_ms:g} ms")
    median = float(np.median(solve_ms))
    ax.axvline(median, color="k", lw=1.0, label=f"median {median:.3g} ms")
    ax.set_xlabel("solve time per step [ms] (log scale)")
    ax.set_ylabel("steps")
    ax.legend(loc="best", fontsize="small")
    for a in axes.flat:
        a.grid(True, alpha=0.3)
    fig.suptitle(title or f"{log.controller_name} on {log.scenario or 'reference'}")
    return _save(fig, path)


def plot_comparison(
    logs: Sequence[ClosedLoopLog],
    params: PlatformParams,
    path: str | Path,
    *,
    title: str | None = None,
    labels: Sequence[str] | None = None,
) -> Path:
    """Overlay several controllers on one scenario: each velocity component's tracking error,
    the peak friction effort and the largest applied |voltage| per step. ``labels`` default to
    the logs' controller names."""
    fig = Figure(figsize=(11.0, 10.0), layout="constrained")
    axes = fig.subplots(5, 1, sharex=True)
    colours = [f"C{k}" for k in range(10)]
    names = list(labels) if labels is not None else [log.controller_name for log in logs]
    for k, log in enumerate(logs):
        err = log.true_body_velocity - log.reference_body_velocity
        for j in range(3):
            axes[j].plot(log.time_s, err[:, j], color=colours[k % 10], label=names[k])
        axes[3].plot(
            log.time_s,
            np.max(log.demanded_friction_effort_peak, axis=1),
            color=colours[k % 10],
            label=names[k],
        )
        axes[4].plot(
            log.time_s,
            np.max(np.abs(log.applied_voltages), axis=1),
            color=colours[k % 10],
            label=names[k],
        )
    for j, name in enumerate(AXIS_LABELS):
        axes[j].set_ylabel(f"error of {name}")
    axes[3].axhline(1.0, color="tab:red", ls="--", lw=1.0, label="limit 1")
    axes[3].set_ylabel("max peak |u_m| [-]")
    axes[4].axhline(params.supply_voltage_v, color="tab:red", ls="--", lw=1.0, label=r"$U_{max}$")
    axes[4].set_ylabel("max |u_n| [V]")
    axes[4].set_xlabel("time t [s]")
    for a in axes:
        a.grid(True, alpha=0.3)
        a.legend(loc="best", fontsize="small", ncols=3)
    scenario = logs[0].scenario if logs else ""
    fig.suptitle(title or f"controllers compared on {scenario}")
    return _save(fig, path)


def _save(fig: Figure, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    return path


def plot_sweep(results: Sequence[CaseResult], path: str | Path) -> Path:
    """Robustness sweep: share of runs with wheel slip and with friction effort above 1
    against the true friction coefficient, one line per controller and friction margin."""
    fig = Figure(figsize=(11.0, 4.5), layout="constrained")
    ax_slip, ax_err = fig.subplots(1, 2)
    groups: dict[tuple[str, float], dict[float, list[CaseResult]]] = {}
    for r in results:
        key = (r.label, r.spec.options.constraints.friction_margin)
        mu = r.spec.plant.friction_coefficient or r.spec.params.friction_coefficient
        groups.setdefault(key, {}).setdefault(round(mu, 3), []).append(r)
    for k, ((name, margin), by_mu) in enumerate(sorted(groups.items())):
        mus = np.array(sorted(by_mu))
        slip = [np.mean([r.slipped for r in by_mu[m]]) for m in mus]
        err = [np.median([1e3 * r.tracking_error for r in by_mu[m]]) for m in mus]
        label = name if margin == 0 else f"{name}, margin {margin:g}"
        ax_slip.plot(mus, 100 * np.asarray(slip), "o-", color=f"C{k % 10}", label=label)
        ax_err.plot(mus, err, "o-", color=f"C{k % 10}", label=label)
    ax_slip.set_xlabel("true floor friction coefficient μ [-] (controllers assume 0.8)")
    ax_slip.set_ylabel("runs with wheel slip [%]")
    ax_err.set_xlabel("true floor friction coefficient μ [-]")
    ax_err.set_ylabel("median planar tracking error [mm/s]")
    for a in (ax_slip, ax_err):
        a.grid(True, alpha=0.3)
        a.legend(loc="best", fontsize="small")
    fig.suptitle("Robustness sweep")
    return _save(fig, path)
