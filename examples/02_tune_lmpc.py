"""Example 2: tuning the linearised MPC: horizon and weight sweeps, and the trade-off.

Run: python examples/02_tune_lmpc.py [--out DIR] [--quick]

Runs the LMPC against the full simulator on the figure of eight for several horizons N and
velocity-tracking weights, and plots tracking error against the time a step costs (horizon
sweep) and against the weight (annotated with the mean voltage change per step).
Copy this file to tune your own.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from mecanum_mpc.benchmark import RunSpec, run_one
from mecanum_mpc.controllers.registry import ControllerKind, ControllerOptions
from mecanum_mpc.controllers.tuning import TrackingWeights
from mecanum_mpc.metrics import ClosedLoopMetrics

SCENARIO = "figure_eight"


def _run(
    horizon: int, velocity_weight: float, duration: float | None
) -> tuple[ClosedLoopMetrics, float]:
    weights = TrackingWeights(velocity=(velocity_weight, velocity_weight, velocity_weight / 10))
    spec = RunSpec(
        scenario=SCENARIO,
        controller=ControllerKind.LMPC,
        options=ControllerOptions(horizon=horizon, weights=weights),
        duration_s=duration,
    )
    outcome = run_one(spec)
    voltage_activity = float(np.mean(np.abs(np.diff(outcome.log.applied_voltages, axis=0))))
    return outcome.metrics, voltage_activity


def main(out_dir: str | Path = "out/examples", quick: bool = False) -> dict[str, object]:
    out = Path(out_dir)
    duration = 2.0 if quick else None
    horizons = (5, 15) if quick else (5, 10, 25, 50)
    weights = (10.0, 1000.0) if quick else (1.0, 10.0, 100.0, 1000.0)

    horizon_rows = []
    for n in horizons:
        m, _ = _run(n, 100.0, duration)
        error = 1e3 * float(np.hypot(*m.rms_velocity_error[:2]))
        horizon_rows.append((n, error, 1e3 * m.step_time_median_s, m.peak_friction_effort))
        print(
            f"N = {n:3d}: planar RMS error {error:6.3f} mm/s, step median "
            f"{1e3 * m.step_time_median_s:.3f} ms, peak |u_m| {m.peak_friction_effort:.3f}"
        )
    weight_rows = []
    for q in weights:
        m, activity = _run(25 if not quick else 10, q, duration)
        error = 1e3 * float(np.hypot(*m.rms_velocity_error[:2]))
        weight_rows.append((q, error, activity))
        print(
            f"velocity weight {q:7.1f}: planar RMS error {error:6.3f} mm/s, "
            f"mean |Δu| per step {activity:.3f} V"
        )

    fig = Figure(figsize=(11.0, 4.5), layout="constrained")
    ax_h, ax_w = fig.subplots(1, 2)
    h = np.array(horizon_rows)
    ax_h.plot(h[:, 2], h[:, 1], "o-")
    for n, err, step, _ in horizon_rows:
        ax_h.annotate(f"N={n}", (step, err), textcoords="offset points", xytext=(5, 5))
    ax_h.set_xlabel("median step time [ms]")
    ax_h.set_ylabel("planar RMS tracking error [mm/s]")
    ax_h.set_title("horizon: accuracy against computation")
    w = np.array(weight_rows)
    ax_w.loglog(w[:, 0], w[:, 1], "o-", color="tab:orange", label="tracking error")
    ax_w.set_xlabel("velocity weight q (v_x, v_y; ω_R gets q/10)  [1/(m/s)²]")
    ax_w.set_ylabel("planar RMS tracking error [mm/s]")
    ax_w.set_title("velocity weight against the fixed voltage weight 1e-4")
    for q, err, act in weight_rows:
        ax_w.annotate(f"|Δu| {act:.3f} V", (q, err), textcoords="offset points", xytext=(5, 5))
    for a in (ax_h, ax_w):
        a.grid(True, alpha=0.3)
    fig.suptitle(f"Tuning the linearised MPC on {SCENARIO} (dt = 10 ms)")
    out.mkdir(parents=True, exist_ok=True)
    path = out / "02_lmpc_tuning.png"
    fig.savefig(path, dpi=100)
    return {"horizons": horizon_rows, "weights": weight_rows, "png": path}


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/examples", help="folder for the figure")
    parser.add_argument("--quick", action="store_true", help="fewer, shorter runs")
    args = parser.parse_args()
    main(args.out, args.quick)
