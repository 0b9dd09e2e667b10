"""The capability envelope's figure (headless-safe: no pyplot state); written by
:func:`mecanum_mpc.plots.plot_envelope`."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.figure import Figure

from mecanum_mpc.envelope import CapabilityEnvelope

if TYPE_CHECKING:
    from mecanum_mpc.scenario import Scenario

SCENARIO_MARKERS = ("o", "s", "D", "^", "v", "P", "X", "*")
TURNING_EXAMPLE = np.array([1.0, 0.0, 1.0])  # v_x = 1 m/s while ω_R = 1 rad/s


def envelope_figure(envelope: CapabilityEnvelope, scenarios: Sequence[Scenario] = ()) -> Figure:
    """The planar acceleration and speed envelopes, with the ``scenarios``' velocity targets
    (hollow marker: fits the envelope, filled: does not)."""
    directions = np.linspace(0.0, 2.0 * np.pi, 721)
    unit = np.stack([np.cos(directions), np.sin(directions)], axis=-1)
    full = CapabilityEnvelope.from_platform(envelope.params, friction_usage=1.0, voltage_usage=1.0)

    fig = Figure(figsize=(12.0, 5.8), layout="constrained")
    ax_a, ax_v = fig.subplots(1, 2)

    def closed(radius: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return radius * unit[:, 0], radius * unit[:, 1]

    ax_a.plot(
        *closed(full.planar_acceleration_limit(directions)),
        color="tab:red",
        label=r"friction limit $|u_m| = 1$ (at rest)",
    )
    ax_a.plot(
        *closed(envelope.planar_acceleration_limit(directions)),
        color="tab:blue",
        label=rf"reference budget $|u_m| = {envelope.friction_usage:g}$ (at rest)",
    )
    turning = envelope.planar_acceleration_limit(directions, TURNING_EXAMPLE)
    ax_a.plot(
        *closed(turning),
        color="tab:purple",
        ls="--",
        label=r"same budget at $v_x$ = 1 m/s, $\omega_R$ = 1 rad/s (centripetal)",
    )
    r = envelope.planar_acceleration_m_s2
    ax_a.plot(
        *closed(np.full_like(directions, r)),
        color="tab:green",
        ls=":",
        label=f"every direction: {r:.2f} m/s²",
    )
    bx, by = envelope.acceleration_box[:2]
    ax_a.plot(
        [-bx, bx, bx, -bx, -bx],
        [-by, -by, by, by, -by],
        color="black",
        lw=1.2,
        label=rf"per-axis box ($|\alpha| \leq$ {envelope.acceleration_box[2]:.1f} rad/s²)",
    )
    ax_a.set_xlabel(r"body acceleration $\dot v_x$ [m/s²]")
    ax_a.set_ylabel(r"body acceleration $\dot v_y$ [m/s²]")
    ax_a.set_title(r"Friction: reachable planar accelerations ($\alpha = 0$)")

    u_max = envelope.params.supply_voltage_v
    ax_v.plot(
        *closed(full.planar_speed_limit(directions)),
        color="tab:red",
        label=f"steady state at U_max = {u_max:g} V",
    )
    ax_v.plot(
        *closed(envelope.usable_planar_speed(directions)),
        color="tab:blue",
        label=f"{envelope.voltage_usage:.0%} of U_max with the box's acceleration current",
    )
    ax_v.plot(
        *closed(np.full_like(directions, envelope.planar_speed_m_s)),
        color="tab:green",
        ls=":",
        label=f"every direction: {envelope.planar_speed_m_s:.2f} m/s",
    )
    # Targets of several scenarios coincide (v_x = 0.5 m/s, for one): distinct shapes, drawn
    # largest first, so that a later, smaller marker sits inside an earlier one.
    for k, scenario in enumerate(scenarios):
        targets = scenario.targets
        colour = f"C{k % 10}"
        fits = envelope.fits(scenario)
        ax_v.plot(
            targets[:, 0],
            targets[:, 1],
            SCENARIO_MARKERS[k % len(SCENARIO_MARKERS)],
            ms=13.0 - 1.4 * (k % 6),
            mew=1.6,
            ls="none",
            color=colour,
            mfc="none" if fits else colour,
            zorder=3 + k,
            label=f"{scenario.name} ({scenario.frame.value} frame"
            + (")" if fits else ", does not fit)"),
        )
    ax_v.set_xlabel(r"velocity $v_x$ [m/s]")
    ax_v.set_ylabel(r"velocity $v_y$ [m/s]")
    ax_v.set_title(r"Voltage: reachable planar speeds ($\omega_R = 0$)")

    for ax in (ax_a, ax_v):
        ax.set_aspect("equal")
        ax.grid(True, lw=0.4, alpha=0.6)
        ax.axhline(0.0, color="0.5", lw=0.6)
        ax.axvline(0.0, color="0.5", lw=0.6)
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.14), fontsize=8, ncols=2)
    return fig
