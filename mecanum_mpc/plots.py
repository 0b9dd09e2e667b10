"""Figures (matplotlib, headless-safe: the Agg canvas is used directly, no pyplot state)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from mecanum_mpc.open_loop import StepResponse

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
