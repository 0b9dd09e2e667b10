"""``mecanum-mpc envelope``: the platform's capability envelope, printed and plotted."""

from __future__ import annotations

import argparse

import numpy as np

from mecanum_mpc.commands.arguments import add_platform_argument, figure_path, share
from mecanum_mpc.envelope import PROFILE_CHECK_DT_S, CapabilityEnvelope
from mecanum_mpc.scenario import Scenario, list_scenarios, load_scenario

HELP = "print the friction/voltage capability envelope and plot it"

FIT_EPILOG = (
    "peak |u_m|: the largest friction effort F/(mu*N) at any wheel along the scenario's "
    f"jerk-limited profile (sampled every {PROFILE_CHECK_DT_S * 1e3:g} ms, rolling wheels); "
    "peak |u| [V]: the largest "
    "motor voltage it needs (quasi-steady current, no load); fits: both stay within the "
    "budgets (--friction-usage of mu*N, --voltage-usage of U_max)."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--plot", type=figure_path, metavar="FILE", help="write the envelope figure to FILE (PNG)"
    )
    add_envelope_arguments(parser)
    parser.epilog = FIT_EPILOG


def add_envelope_arguments(parser: argparse.ArgumentParser) -> None:
    """``--platform``, ``--friction-usage`` and ``--voltage-usage``, shared with
    ``mecanum-mpc scenarios``."""
    add_platform_argument(parser)
    parser.add_argument(
        "--friction-usage",
        type=share,
        default=0.8,
        help="share of the friction limit a reference may use (default 0.8)",
    )
    parser.add_argument(
        "--voltage-usage",
        type=share,
        default=0.85,
        help="share of U_max a reference may use (default 0.85)",
    )


def envelope_from_args(args: argparse.Namespace) -> CapabilityEnvelope:
    """The envelope the options of :func:`add_envelope_arguments` describe.

    No ``--platform``: the paper's ``PlatformParams()`` itself, so its numbers stay exact.
    A bad platform raises ``ValueError`` naming the file and key (the CLI exits 2).
    """
    usage = {"friction_usage": args.friction_usage, "voltage_usage": args.voltage_usage}
    if args.platform is None:
        return CapabilityEnvelope.from_params(**usage)
    from mecanum_mpc.platform_file import resolve_platform

    return CapabilityEnvelope.from_platform(resolve_platform(args.platform), **usage)


def platform_title(envelope: CapabilityEnvelope) -> str:
    """'of the platform' for the paper's robot (unchanged output), else its name and n."""
    name = getattr(envelope.params, "name", None)
    if name is None:
        return "of the platform"
    return f"of {name}, {envelope.n_wheels} wheels"


def run(args: argparse.Namespace) -> int:
    envelope = envelope_from_args(args)
    p = envelope.params
    u_lim = envelope.voltage_usage * p.supply_voltage_v
    box = envelope.acceleration_box
    print(f"Capability envelope {platform_title(envelope)} (rolling wheels, quasi-steady currents)")
    print(
        f"  budgets                |u_m| <= {envelope.friction_usage:g} of mu*N "
        f"(mu = {p.friction_coefficient:g}),  |u| <= {u_lim:.1f} V of {p.supply_voltage_v:g} V"
    )
    print(
        f"  planar acceleration    {envelope.planar_acceleration_m_s2:.3f} m/s^2 in every "
        f"direction from rest (best direction "
        f"{float(np.max(envelope.planar_acceleration_limit(np.linspace(0, np.pi, 721)))):.3f})"
    )
    print(f"  angular acceleration   {envelope.angular_acceleration_rad_s2:.2f} rad/s^2 from rest")
    print(
        f"  per-axis box           |a_x| <= {box[0]:.3f} m/s^2, |a_y| <= {box[1]:.3f} m/s^2, "
        f"|alpha| <= {box[2]:.2f} rad/s^2 (all combinations, from rest)"
    )
    lim = envelope.speed_limit
    print(
        f"  voltage limit bites at v_x = {lim[0]:.3f} m/s, v_y = {lim[1]:.3f} m/s, "
        f"omega_R = {lim[2]:.2f} rad/s (steady state, each alone, U_max)"
    )
    print(f"  planar speed           {envelope.planar_speed_m_s:.3f} m/s in every direction")
    use = envelope.usable_speed
    print(
        f"  usable speed           v_x {use[0]:.3f} m/s, v_y {use[1]:.3f} m/s, omega_R "
        f"{use[2]:.2f} rad/s with the whole box of acceleration still available"
    )
    print()
    print("  shipped scenarios, peak use along each one's profile (as `mecanum-mpc scenarios`):")
    print(f"    {FIT_HEADER}")
    for name in list_scenarios():
        print(f"    {name:18s} {fit_cells(envelope, load_scenario(name))}".rstrip())
    if args.plot:
        from mecanum_mpc.plots import plot_envelope

        scenarios = [load_scenario(name) for name in list_scenarios()]
        path = plot_envelope(envelope, args.plot, scenarios)
        print(f"\n  plot written to {path}")
    return 0


FIT_HEADER = f"{'name':18s} {'peak |u_m|':>10s} {'peak |u| [V]':>12s}  fits"


def fit_cells(envelope: CapabilityEnvelope, scenario: Scenario) -> str:
    """The columns of FIT_HEADER after the name: the profile's peak use and the verdict."""
    demand = envelope.demand(scenario)
    fits = "yes" if envelope.fits(scenario) else "NO"
    return f"{demand.friction_effort:10.2f} {demand.voltage_v:12.1f}  {fits:4s}"
