"""Robustness sweep for BENCHMARKS.md: controllers × floor friction × load/payload × scenarios.

Grid (full factorial, :class:`mecanum_mpc.sweep.SweepGrid`):

- controllers: the PI baseline, the linearised MPC (OSQP) and the nonlinear MPC (RTI), each MPC
  plain and offset-free (behind the load-torque Kalman filter), each MPC with friction margin
  0 and 0.2 (the bound |u_m| <= 1 − margin); the PI once (no friction constraint, no
  disturbance input);
- the true floor's μ in {0.8, 0.6, 0.45} (every controller believes 0.8);
- mismatch: none, or a constant load torque of 0.3 N·m at every wheel plus 5 kg of payload
  (0.3 N·m is ≈ 3.4 % of the stall torque at the wheel, a rolling-resistance coefficient
  ≈ 0.08 at 20 kg; equal wheel loads turn the robot, so the plain MPCs' offset is in ω_R);
- scenarios ``aggressive`` (asks for more traction than the floor allows: rides the friction
  limit) and ``paper_step`` (the paper's step, held for 4 s: shows the steady-state offset).

MPC horizon N = 25, dt = 10 ms, no measurement noise (so that the offset is the load's and not
the noise's). 108 closed loops; ≈ 1–2 min on 2 workers on this machine.

Output: the per-controller summary (over both scenarios, then per scenario and mismatch) as
Markdown tables (:func:`mecanum_mpc.sweep_summary.summary_markdown`), the plots
(slip rate and median tracking error against μ, :func:`mecanum_mpc.plots.plot_sweep`; all runs,
and per scenario) and every run as CSV in ``--out``.

Run: ``python benchmarks/bench_sweep.py [--workers 2] [--out out/bench_sweep]``.
"""

from __future__ import annotations

import argparse
import csv
import time
from pathlib import Path

from mecanum_mpc.controllers.registry import ControllerKind
from mecanum_mpc.plots import plot_sweep
from mecanum_mpc.sweep import SweepGrid, by_controller_and_margin, run_sweep
from mecanum_mpc.sweep_summary import results_csv_rows, summarize, summary_markdown

LOAD_NM = 0.3
PAYLOAD_KG = 5.0

GRID = SweepGrid(
    scenarios=("aggressive", "paper_step"),
    controllers=(ControllerKind.PI, ControllerKind.LMPC, ControllerKind.NMPC_RTI),
    friction_coefficients=(0.8, 0.6, 0.45),
    friction_margins=(0.0, 0.2),
    offset_free=(False, True),
    horizon=25,
    sample_time_s=0.01,
)


def cases():
    """The grid twice: without mismatch, and with the load torque and the payload together."""
    free = GRID.cases()
    loaded = SweepGrid(
        **{
            **GRID.__dict__,
            "payloads_kg": (PAYLOAD_KG,),
            "load_torques_nm": ((LOAD_NM, LOAD_NM, LOAD_NM),),
        }
    ).cases()
    return free + loaded


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=2, help="local processes (2)")
    parser.add_argument("--out", default="out/bench_sweep", help="output folder")
    args = parser.parse_args()

    runs = cases()
    print(
        f"{len(runs)} closed loops (N = {GRID.horizon}, dt = {1e3 * GRID.sample_time_s:g} ms) "
        f"on {args.workers} workers ...",
        flush=True,
    )
    start = time.perf_counter()
    results = run_sweep(runs, max_workers=args.workers)
    wall = time.perf_counter() - start
    print(f"done in {wall:.0f} s\n")

    print("All runs (both scenarios, both mismatch cases, all μ):\n")
    print(summary_markdown(summarize(results, key=by_controller_and_margin)))
    for scenario in GRID.scenarios:
        mine = [r for r in results if r.spec.scenario == scenario]
        for loaded in (False, True):
            part = [r for r in mine if (r.spec.plant.payload_kg > 0.0) == loaded]
            what = (
                f"load {LOAD_NM:g} N·m per wheel + {PAYLOAD_KG:g} kg payload"
                if loaded
                else "no load, no payload"
            )
            print(f"{scenario}, {what} (μ = 0.8, 0.6, 0.45):\n")
            print(summary_markdown(summarize(part, key=by_controller_and_margin)))

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = results_csv_rows(results)
    with (out / "runs.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    plots = [plot_sweep(results, out / "sweep.png")]
    for scenario in GRID.scenarios:
        mine = [r for r in results if r.spec.scenario == scenario]
        plots.append(plot_sweep(mine, out / f"sweep_{scenario}.png"))
    print("written: " + ", ".join(str(p) for p in [*plots, out / "runs.csv"]))


if __name__ == "__main__":
    main()
