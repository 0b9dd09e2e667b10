"""Example 3: nonlinear against linearised MPC when the robot turns while it translates.

Run: python examples/03_nmpc_vs_lmpc.py [--out DIR] [--quick]

On ``spin_translate`` the body frame turns at up to 1.5 rad/s while the robot translates, so the
gyroscopic terms m·ω_R×v change the dynamics along the way. The LMPC predicts with a model
linearised at the current operating point; the NMPC (real-time iteration) with the nonlinear
model. Both run against the full simulator; the figure overlays their tracking errors.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from mecanum_mpc.benchmark import RunSpec, run_one
from mecanum_mpc.controllers.registry import ControllerKind
from mecanum_mpc.plots import plot_comparison

KINDS = (ControllerKind.LMPC, ControllerKind.NMPC_RTI)


def main(out_dir: str | Path = "out/examples", quick: bool = False) -> dict[str, object]:
    out = Path(out_dir)
    outcomes = [
        run_one(RunSpec("spin_translate", kind, duration_s=2.0 if quick else None))
        for kind in KINDS
    ]
    for o in outcomes:
        m = o.metrics
        print(
            f"{o.spec.controller.value:9s} RMS error v_x {1e3 * m.rms_velocity_error[0]:.3f}, "
            f"v_y {1e3 * m.rms_velocity_error[1]:.3f} mm/s, ω_R "
            f"{1e3 * m.rms_velocity_error[2]:.3f} mrad/s; step median "
            f"{1e3 * m.step_time_median_s:.2f} ms; peak |u_m| {m.peak_friction_effort:.3f}"
        )
    lmpc, nmpc = (np.hypot(*o.metrics.rms_velocity_error[:2]) for o in outcomes)
    print(f"NMPC planar tracking error is {lmpc / nmpc:.1f}x smaller than the LMPC's")
    params = outcomes[0].spec.params
    path = plot_comparison(
        [o.log for o in outcomes],
        params,
        out / "03_nmpc_vs_lmpc.png",
        labels=[k.value for k in KINDS],
        title="Turning while translating: nonlinear vs linearised MPC",
    )
    return {"outcomes": outcomes, "png": path}


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/examples", help="folder for the figure")
    parser.add_argument("--quick", action="store_true", help="a shorter run")
    args = parser.parse_args()
    main(args.out, args.quick)
