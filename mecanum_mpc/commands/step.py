"""``mecanum-mpc step``: the paper's open-loop experiment (section 3, Fig. 5), on any platform."""

from __future__ import annotations

import argparse

import numpy as np

from mecanum_mpc.commands.arguments import (
    add_platform_argument,
    figure_path,
    finite_float,
    platform_from_args,
    positive_float,
)
from mecanum_mpc.messages import plain
from mecanum_mpc.model import PlatformModel
from mecanum_mpc.open_loop import PAPER_STEP_VELOCITY, paper_step

HELP = "simulate the paper's open-loop velocity step (Fig. 5) and plot it"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--velocity",
        nargs=3,
        type=finite_float,
        metavar=("VX", "VY", "OMEGA"),
        default=PAPER_STEP_VELOCITY,
        help="desired body velocity [m/s m/s rad/s] (default: the paper's 1 0.2 0)",
    )
    parser.add_argument("--duration", type=positive_float, default=1.5, help="simulated time [s]")
    add_platform_argument(parser)
    parser.add_argument(
        "--plot", type=figure_path, default="step.png", help="PNG file to write (step.png)"
    )
    parser.add_argument(
        "--no-gyroscopic",
        action="store_true",
        help="use the paper's linear model (no body-frame terms)",
    )


def run(args: argparse.Namespace) -> int:
    from mecanum_mpc.plots import plot_step_response

    # No --platform: the paper's PlatformParams() itself, so the published numbers stay exact.
    platform = platform_from_args(args)
    model = PlatformModel(platform, gyroscopic=not args.no_gyroscopic)
    try:
        response = paper_step(model, np.asarray(args.velocity), args.duration)
    except ValueError as exc:  # the voltages that would hold it are beyond the supply
        raise ValueError(f"--velocity {' '.join(plain(v) for v in args.velocity)}: {exc}") from None
    path = plot_step_response(response, args.plot)
    rise = response.rise_times_s()
    print(
        f"Open-loop step of the {model.n_states}-state model of {model.platform.name} "
        f"({model.n_wheels} wheels; paper section 3)"
    )
    print(
        f"  voltages      u_n = {np.array2string(response.voltages, precision=3)} V"
        f"  (limit ±{response.supply_voltage_v:g} V)"
    )
    for j, name in enumerate(("v_x [m/s]", "v_y [m/s]", "omega_R [rad/s]")):
        rise_text = "   n/a" if np.isnan(rise[j]) else f"{rise[j]:6.3f} s"
        print(
            f"  {name:16s} target {response.target_body_velocity[j]:7.3f}   "
            f"final {response.body_velocity[-1, j]:7.3f}   90 % rise {rise_text}"
        )
    peak = response.peak_friction_effort
    verdict = (
        "EXCEEDS the friction limit: the wheels would slip" if peak > 1 else "within the limit"
    )
    print(f"  peak |u_m|    {peak:.3f}  ({verdict})")
    print(f"  plot written to {path}")
    return 0
