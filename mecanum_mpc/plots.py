"""Figures (matplotlib, headless-safe: the Agg canvas is used directly, no pyplot state)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.ticker import FormatStrFormatter, NullFormatter

from mecanum_mpc.metrics import (
    DEFAULT_SLIP_THRESHOLD_M_S,
    anchored_reference_pose,
    distance_to_path,
)
from mecanum_mpc.open_loop import StepResponse
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.plots_envelope import envelope_figure

if TYPE_CHECKING:
    from matplotlib.axes import Axes

    from mecanum_mpc.closed_loop import ClosedLoopLog
    from mecanum_mpc.envelope import CapabilityEnvelope
    from mecanum_mpc.scenario import Scenario
    from mecanum_mpc.sweep import CaseResult

# One colour per wheel (any n: cycled); red is kept for the limit lines.
WHEEL_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown", "tab:pink")
AXIS_LABELS = ("$v_x$ [m/s]", "$v_y$ [m/s]", r"$\omega_R$ [rad/s]")


def _wheel_colour(i: int) -> str:
    return WHEEL_COLOURS[i % len(WHEEL_COLOURS)]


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
    n = len(response.voltages)  # wheels; the state is (q̇, i) of size 3 + n
    ax = axes[0]
    for j, label in enumerate(AXIS_LABELS):
        ax.plot(t, response.body_velocity[:, j], label=label.split(" ")[0])
        if np.isfinite(response.target_body_velocity[j]):
            ax.axhline(response.target_body_velocity[j], color="0.6", lw=0.8, ls=":")
    ax.set_ylabel("body velocity\n[m/s], [rad/s]")
    ax.legend(loc="lower right", ncols=3)
    ax.set_title(title or f"Open-loop voltage step of the {3 + n}-state model (cf. paper Fig. 5)")

    ax = axes[1]
    for i in range(n):
        ax.plot(
            t,
            np.full_like(t, response.voltages[i]),
            color=_wheel_colour(i),
            label=f"$u_{{n{i + 1}}}$",
        )
    _limit_lines(ax, response.supply_voltage_v, r"$\pm U_{max}$")
    ax.set_ylabel("voltage [V]")
    ax.legend(loc="center right", ncols=4)

    ax = axes[2]
    for i in range(n):
        ax.plot(t, response.states[:, 3 + i], color=_wheel_colour(i), label=f"$i_{i + 1}$")
    ax.set_ylabel("current [A]")
    ax.legend(loc="upper right", ncols=3)

    ax = axes[3]
    for i in range(n):
        ax.plot(
            t, response.friction_effort[:, i], color=_wheel_colour(i), label=f"$u_{{m{i + 1}}}$"
        )
    _limit_lines(ax, 1.0, "friction limit ±1")
    ax.set_ylabel("friction effort [-]")
    ax.set_xlabel("time t [s]")
    ax.legend(loc="upper right", ncols=4)
    for a in axes:
        a.grid(True, alpha=0.3)
    return _save(fig, path)


# Closed loop ------------------------------------------------------------------------------
def _legend_above(ax: Axes, ncols: int = 4) -> None:
    """A legend in a strip above the panel, where it cannot cover the data."""
    ax.legend(
        loc="lower left",
        bbox_to_anchor=(0.0, 1.0),
        ncols=ncols,
        fontsize="small",
        frameon=False,
        borderaxespad=0.1,
        handlelength=1.6,
        columnspacing=1.0,
    )


def _time_axis(ax: Axes) -> None:
    ax.set_xlabel("time t [s]")
    ax.grid(True, alpha=0.3)


def _velocity_panels(ax_v: Axes, ax_w: Axes, log: ClosedLoopLog) -> None:
    """Translational (m/s) and yaw (rad/s) tracking on axes of their own."""
    t, v, ref = log.time_s, log.true_body_velocity, log.reference_body_velocity
    for j, ax in ((0, ax_v), (1, ax_v), (2, ax_w)):
        short = AXIS_LABELS[j].split(" ")[0]
        ax.plot(t, v[:, j], color=WHEEL_COLOURS[j], label=short)
        ax.plot(t, ref[:, j], color=WHEEL_COLOURS[j], ls="--", lw=1.0, label=f"{short} reference")
    ax_v.set_ylabel("body velocity [m/s]")
    ax_w.set_ylabel("yaw rate $\\omega_R$ [rad/s]")
    _legend_above(ax_v)
    _legend_above(ax_w)


def _voltage_panel(ax: Axes, log: ClosedLoopLog, u_max: float, name: str = "") -> None:
    for i in range(log.applied_voltages.shape[1]):
        ax.step(
            log.time_s,
            log.applied_voltages[:, i],
            where="post",
            color=_wheel_colour(i),
            lw=0.9,
            label=f"$u_{{n{i + 1}}}$",
        )
    _limit_lines(ax, u_max, rf"$\pm U_{{max}}$ = {u_max:g} V")
    ax.set_ylim(-1.12 * u_max, 1.12 * u_max)
    ax.set_ylabel("applied voltage [V]")
    if name:
        ax.set_title(name, loc="right", fontsize="medium", fontweight="bold")
    _legend_above(ax)


def _effort_panel(ax: Axes, log: ClosedLoopLog) -> None:
    for i in range(log.demanded_friction_effort_peak.shape[1]):
        ax.plot(
            log.time_s,
            np.abs(log.demanded_friction_effort_peak[:, i]),
            color=_wheel_colour(i),
            label=f"wheel {i + 1}",
        )
    ax.axhline(1.0, color="tab:red", ls="--", lw=1.0, label="friction limit 1 (above: slip)")
    peak = float(np.max(np.abs(log.demanded_friction_effort_peak)))
    ax.set_ylim(0.0, max(1.15, 1.05 * peak))  # the limit line stays clear of the frame
    ax.set_ylabel("friction effort F/(μN) [-]\n(peak within each interval)")
    _legend_above(ax)


def _slip_panel(ax: Axes, log: ClosedLoopLog, threshold_m_s: float, steps: int) -> None:
    slip_mm = 1e3 * np.abs(log.slip_velocity_peak)
    for i in range(slip_mm.shape[1]):
        ax.plot(log.time_s, slip_mm[:, i], color=_wheel_colour(i), label=f"wheel {i + 1}")
    ax.axhline(
        1e3 * threshold_m_s,
        color="tab:red",
        ls="--",
        lw=1.0,
        label=f"slipping above {1e3 * threshold_m_s:g} mm/s: {steps} steps",
    )
    top = max(1.5e3 * threshold_m_s, 1.05 * float(slip_mm.max()))
    ax.set_ylim(0.0, top)
    ax.set_ylabel("peak slip velocity\nwithin each interval [mm/s]")
    _legend_above(ax)


def _drift_panel(ax: Axes, log: ClosedLoopLog) -> None:
    drift = log.true_pose - anchored_reference_pose(log)
    distance_mm = 1e3 * np.hypot(drift[:, 0], drift[:, 1])
    ax.plot(log.time_s, distance_mm, color="tab:blue", label="distance from reference position")
    path_mm = 1e3 * distance_to_path(log.true_pose[:, :2], anchored_reference_pose(log)[:, :2])
    ax.plot(log.time_s, path_mm, color="tab:orange", label="distance from reference path")
    k = int(np.argmax(distance_mm))
    ax.plot(log.time_s[k], distance_mm[k], "v", color="k", label=f"peak {distance_mm[k]:.1f} mm")
    ax.plot(
        log.time_s[-1], distance_mm[-1], "o", color="k", label=f"final {distance_mm[-1]:.1f} mm"
    )
    ax.set_ylim(bottom=0.0)
    ax.set_ylabel("position drift [mm]")
    _legend_above(ax, ncols=3)


def _path_panel(ax: Axes, log: ClosedLoopLog) -> None:
    pose = log.true_pose
    ref = anchored_reference_pose(log)
    ax.plot(ref[:, 0], ref[:, 1], color="0.4", ls="--", label="reference")
    ax.plot(pose[:, 0], pose[:, 1], color="tab:blue", label="robot")
    ax.plot(pose[0, 0], pose[0, 1], "o", color="tab:green", label="start")
    ax.plot(pose[-1, 0], pose[-1, 1], "s", color="tab:blue", label="end")
    # The error: from where the robot should be to where it is at the same instant (about 25
    # links along the run), magnified to show at the path's scale, and the point farthest
    # from the path.
    every = max(1, len(pose) // 25)
    error = pose[::every, :2] - ref[::every, :2]
    scale = _magnification(np.ptp(ref[:, :2], axis=0).max(), np.hypot(*error.T).max())
    links = np.stack([ref[::every, :2], ref[::every, :2] + scale * error], axis=1)
    ax.add_collection(LineCollection(links, colors="tab:red", linewidths=0.8))
    ax.plot([], [], color="tab:red", lw=0.8, label=f"position error ×{scale:g}")
    path_m = distance_to_path(pose[:, :2], ref[:, :2])
    k = int(np.argmax(path_m))
    ax.plot(
        pose[k, 0],
        pose[k, 1],
        "x",
        color="tab:orange",
        label=f"peak path error {1e3 * path_m[k]:.1f} mm",
    )
    ax.set_xlabel("world X [m]")
    ax.set_ylabel("world Y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    _legend_above(ax)


def _magnification(extent_m: float, error_m: float) -> float:
    """1, 2 or 5 × 10^k that brings the largest error to about a tenth of the path's extent
    (at least 1: an error already that large is drawn as it is)."""
    if not (error_m > 0.0 and extent_m > 0.0):
        return 1.0
    wanted = 0.1 * extent_m / error_m
    if wanted <= 1.0:
        return 1.0
    decade = 10.0 ** np.floor(np.log10(wanted))
    return float(max(m * decade for m in (1.0, 2.0, 5.0) if m * decade <= wanted))


def _solve_time_panel(ax: Axes, log: ClosedLoopLog) -> None:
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
    ax.set_xlabel("controller solve time per step [ms] (log scale)")
    ax.set_ylabel("steps")
    ax.grid(True, alpha=0.3)
    _legend_above(ax, ncols=3)


def _adapted(log: ClosedLoopLog) -> bool:
    """Whether an adaptive traction estimator ran (μ̂ > 0 logged; NaN or 0 when none did)."""
    mu = log.estimated_friction
    return bool(np.any(np.isfinite(mu) & (mu > 0.0)))


def _traction_panels(ax_mu: Axes, ax_conf: Axes, log: ClosedLoopLog) -> None:
    """The friction bound applied and μ̂ beside the floor's true μ under each wheel, the steps
    flagged as slipping; and the estimate's confidence."""
    for i in range(log.n_wheels):
        colour = _wheel_colour(i)
        bound = log.friction_bound[:, i]
        ax_mu.plot(log.time_s, bound, color=colour, label=f"bound wheel {i + 1}")
        ax_mu.plot(log.time_s, log.estimated_friction[:, i], color=colour, lw=0.8, alpha=0.5)
        true = log.friction_coefficient_end[:, i]
        if np.isfinite(true).any():
            ax_mu.plot(log.time_s, true, color=colour, ls=":", lw=1.0)
        flagged = log.traction_slipping[:, i]
        ax_mu.plot(log.time_s[flagged], log.estimated_friction[flagged, i], "v", color=colour, ms=4)
        ax_conf.plot(
            log.time_s, log.traction_confidence[:, i], color=colour, label=f"wheel {i + 1}"
        )
    ax_mu.plot([], [], color="0.3", lw=0.8, alpha=0.5, label="μ̂ (estimate)")
    ax_mu.plot([], [], color="0.3", ls=":", lw=1.0, label="true μ under the wheel")
    ax_mu.plot([], [], "v", color="0.3", ms=4, label="flagged: wheel slipped")
    ax_mu.set_ylim(bottom=0.0)
    ax_mu.set_ylabel("friction bound μ̂ [-]\n(applied in each step, and μ̂)")
    ax_conf.set_ylim(-0.05, 1.05)
    ax_conf.set_ylabel("confidence of μ̂ [-]\n(tested share of the bound)")
    _legend_above(ax_mu)
    _legend_above(ax_conf)


def plot_closed_loop(
    log: ClosedLoopLog,
    params: PlatformParams,
    path: str | Path,
    *,
    title: str | None = None,
    slip_threshold_m_s: float = DEFAULT_SLIP_THRESHOLD_M_S,
) -> Path:
    """Write :func:`closed_loop_figure` as a PNG; returns the path written."""
    fig = closed_loop_figure(log, params, title=title, slip_threshold_m_s=slip_threshold_m_s)
    return _save(fig, path)


def closed_loop_figure(
    log: ClosedLoopLog,
    params: PlatformParams,
    *,
    title: str | None = None,
    slip_threshold_m_s: float = DEFAULT_SLIP_THRESHOLD_M_S,
) -> Figure:
    """Eight panels of one closed-loop run.

    Left, against time: v_x and v_y [m/s] and ω_R [rad/s], each beside its reference (dashed);
    applied voltages with ±U_max; the between-sample peak friction effort with its limit 1.
    Right: slip velocity with the threshold above which a step counts as slipping; position
    drift from the reference (peak and final marked); the world path beside the reference;
    the controller's solve times against the control period. With adaptive traction (μ̂ in
    the log) a fifth row adds the friction bound μ̂ per wheel beside the floor's true μ, the
    steps flagged as slipping, and the estimate's confidence.

    ``log`` is a :class:`mecanum_mpc.closed_loop.ClosedLoopLog`, ``params`` the plant's
    parameters (for U_max), ``slip_threshold_m_s`` the metrics' slip threshold [m/s].
    """
    adapted = _adapted(log)
    fig = Figure(figsize=(13.0, 12.5 if adapted else 10.0), layout="constrained")
    grid = fig.add_gridspec(5 if adapted else 4, 2)
    left = [fig.add_subplot(grid[0, 0])]
    left += [fig.add_subplot(grid[r, 0], sharex=left[0]) for r in (1, 2, 3)]
    ax_slip = fig.add_subplot(grid[0, 1], sharex=left[0])
    ax_drift = fig.add_subplot(grid[1, 1], sharex=left[0])
    _velocity_panels(left[0], left[1], log)
    _voltage_panel(left[2], log, params.supply_voltage_v)
    _effort_panel(left[3], log)
    slipping = int(np.any(np.abs(log.slip_velocity_peak) > slip_threshold_m_s, axis=1).sum())
    _slip_panel(ax_slip, log, slip_threshold_m_s, slipping)
    _drift_panel(ax_drift, log)
    timed = [*left, ax_slip, ax_drift]
    if adapted:
        traction = [fig.add_subplot(grid[4, c], sharex=left[0]) for c in (0, 1)]
        _traction_panels(*traction, log)
        timed += traction
    for ax in timed:
        _time_axis(ax)
    _path_panel(fig.add_subplot(grid[2, 1]), log)
    _solve_time_panel(fig.add_subplot(grid[3, 1]), log)
    fig.suptitle(title or f"{log.controller_name} on {log.scenario or 'reference'}")
    return fig


def plot_comparison(
    logs: Sequence[ClosedLoopLog],
    params: PlatformParams,
    path: str | Path,
    *,
    title: str | None = None,
    labels: Sequence[str] | None = None,
) -> Path:
    """Write :func:`comparison_figure` as a PNG; returns the path written."""
    return _save(comparison_figure(logs, params, title=title, labels=labels), path)


def comparison_figure(
    logs: Sequence[ClosedLoopLog],
    params: PlatformParams,
    *,
    title: str | None = None,
    labels: Sequence[str] | None = None,
) -> Figure:
    """Several controllers on one scenario.

    Per body-velocity component: the velocity beside the reference (left) and the tracking
    error, true minus reference (right). Below: the friction effort of the wheel that uses
    the most traction in each interval, and each controller's applied voltages wheel by wheel
    (a period-2 limit cycle between ±U_max shows as a solid band). ``labels`` default to the
    logs' controller names.
    """
    if not logs:
        raise ValueError("plot_comparison needs at least one log")
    names = list(labels) if labels is not None else [log.controller_name for log in logs]
    if len(names) != len(logs):
        raise ValueError(f"{len(names)} labels for {len(logs)} logs")
    n_volt_rows = (len(logs) + 1) // 2
    fig = Figure(figsize=(13.0, 11.0 + 2.4 * (n_volt_rows - 1)), layout="constrained")
    grid = fig.add_gridspec(4 + n_volt_rows, 2)
    first = fig.add_subplot(grid[0, 0])
    rows = [
        (
            fig.add_subplot(grid[j, 0], sharex=first) if j else first,
            fig.add_subplot(grid[j, 1], sharex=first),
        )
        for j in range(3)
    ]
    units = ("m/s", "m/s", "rad/s")
    ref_log = logs[0]
    for j, (ax_v, ax_e) in enumerate(rows):
        symbol = AXIS_LABELS[j].split(" ")[0]
        ax_v.plot(
            ref_log.time_s,
            ref_log.reference_body_velocity[:, j],
            color="k",
            ls="--",
            lw=1.2,
            label="reference",
        )
        for k, log in enumerate(logs):
            colour = f"C{k % 10}"
            ax_v.plot(log.time_s, log.true_body_velocity[:, j], color=colour, label=names[k])
            error = log.true_body_velocity[:, j] - log.reference_body_velocity[:, j]
            ax_e.plot(log.time_s, error, color=colour, label=names[k])
        ax_e.axhline(0.0, color="0.5", lw=0.6)
        ax_v.set_ylabel(f"{symbol} [{units[j]}]")
        ax_e.set_ylabel(f"error of {symbol}: true − reference\n[{units[j]}]")
        _legend_above(ax_v)
        _legend_above(ax_e)
    ax_m = fig.add_subplot(grid[3, :], sharex=first)
    for k, log in enumerate(logs):
        peak = np.max(np.abs(log.demanded_friction_effort_peak), axis=1)
        ax_m.plot(log.time_s, peak, color=f"C{k % 10}", label=names[k])
    ax_m.axhline(1.0, color="tab:red", ls="--", lw=1.0, label="friction limit 1 (above: slip)")
    ax_m.set_ylim(0.0, max(1.15, 1.05 * ax_m.dataLim.y1))
    ax_m.set_ylabel("traction used by the most\nloaded wheel, F/(μN) [-]")
    _legend_above(ax_m, ncols=len(logs) + 1)
    time_axes = [ax for pair in rows for ax in pair] + [ax_m]
    for k, log in enumerate(logs):
        ax = fig.add_subplot(grid[4 + k // 2, k % 2], sharex=first)
        _voltage_panel(ax, log, params.supply_voltage_v, names[k])
        time_axes.append(ax)
    for ax in time_axes:
        _time_axis(ax)
    fig.suptitle(title or f"controllers compared on {logs[0].scenario}")
    return fig


def _save(fig: Figure, path: str | Path, dpi: int = 100) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    return path


def plot_sweep(results: Sequence[CaseResult], path: str | Path) -> Path:
    """Write :func:`sweep_figure` as a PNG; returns the path written."""
    return _save(sweep_figure(results), path)


def sweep_figure(results: Sequence[CaseResult]) -> Figure:
    """Robustness sweep: share of runs with wheel slip (above the metrics' slip threshold) and
    the median planar tracking error against the true friction coefficient, one line per
    controller and friction margin."""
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
    # A share is 0-100 %: never let autoscaling blow up a flat 0 % into ±0.04 %.
    ax_slip.set_ylim(-2.0, 102.0)
    if not any(r.slipped for r in results):
        ax_slip.text(
            0.5, 0.5, "no run slipped", transform=ax_slip.transAxes, ha="center", color="0.4"
        )
    ax_err.set_xlabel("true floor friction coefficient μ [-]")
    ax_err.set_ylabel("median planar tracking error [mm/s]\n√(RMS e_vx² + RMS e_vy²)")
    ax_err.set_ylim(bottom=0.0)
    for a in (ax_slip, ax_err):
        a.grid(True, alpha=0.3)
        _legend_above(a, ncols=2)
    platform = getattr(results[0].spec.params, "name", None) if results else None
    fig.suptitle("Robustness sweep" + ("" if platform is None else f" on {platform}"))
    return fig


# Capability envelope ------------------------------------------------------------------
def plot_envelope(
    envelope: CapabilityEnvelope, path: str | Path, scenarios: Sequence[Scenario] = ()
) -> Path:
    """Write the planar acceleration and speed envelopes as a PNG, with the ``scenarios``'
    velocity targets (hollow marker: fits the envelope, filled: does not); returns the path.
    The figure: :func:`mecanum_mpc.plots_envelope.envelope_figure`."""
    return _save(envelope_figure(envelope, scenarios), path, dpi=110)
