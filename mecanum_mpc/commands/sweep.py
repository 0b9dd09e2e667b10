"""``mecanum-mpc sweep``: Monte-Carlo robustness sweep on a process pool or a Dask cluster."""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from mecanum_mpc.commands.arguments import (
    add_advance_argument,
    add_localisation_argument,
    add_platform_argument,
    comma_floats,
    finite_float,
    fraction_below_1,
    localisation_from_args,
    nonnegative_float,
    platform_from_args,
    positive_float,
    positive_int,
    qp_solver,
    track_mode,
)
from mecanum_mpc.commands.run import (
    add_fault_argument,
    check_runs,
    comma_kinds,
    comma_names,
    floor_map,
    plant_faults,
    step_budget,
)
from mecanum_mpc.controllers.registry import ControllerKind

if TYPE_CHECKING:
    from distributed import Client as DaskClient

    from mecanum_mpc.benchmark import RunSpec
    from mecanum_mpc.sweep import WorkerLoss

HELP = "robustness sweep over mismatch × scenarios × controllers (process pool or Dask)"


_OFFSET_FREE = {"off": (False,), "on": (True,), "both": (False, True)}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenarios", type=comma_names, default=("paper_step",), help="comma list")
    parser.add_argument(
        "--controllers",
        type=comma_kinds,
        default=(ControllerKind.PI, ControllerKind.LMPC),
        help="comma list (pi,lmpc)",
    )
    add_platform_argument(parser, closed_loop=True)
    parser.add_argument(
        "--payload",
        type=comma_floats(nonnegative_float),
        default=(0.0,),
        help="payloads [kg], comma list",
    )
    parser.add_argument(
        "--mu",
        type=comma_floats(positive_float),
        default=None,
        help="true floor μ values, comma list (0.8; with --floor: its μ outside the patches, "
        "default the floor's own)",
    )
    parser.add_argument(
        "--load-torque",
        type=comma_floats(finite_float),
        default=(0.0,),
        help="load torque magnitudes [N·m] applied to all wheels, comma list",
    )
    parser.add_argument(
        "--friction-margin",
        type=comma_floats(fraction_below_1),
        default=(0.0,),
        help="MPC friction margins, comma list",
    )
    parser.add_argument(
        "--offset-free",
        choices=tuple(_OFFSET_FREE),
        default="off",
        help="MPCs plain (off), behind the load-torque Kalman filter (on), or both (off)",
    )
    parser.add_argument(
        "--adaptive-traction",
        choices=tuple(_OFFSET_FREE),
        default="off",
        help="MPCs with their fixed friction bound (off), with the traction estimator's (on), "
        "or both (off)",
    )
    parser.add_argument(
        "--track",
        type=track_mode,
        default="velocity",
        help="what the MPCs track: velocity (default) or pose (lmpc, nmpc and nmpc-rti only)",
    )
    parser.add_argument(
        "--qp-solver",
        type=qp_solver,
        default="osqp",
        help="the lmpc's QP solver: osqp (default) or daqp (the QP condensed, solved exactly)",
    )
    parser.add_argument(
        "--floor",
        type=floor_map,
        default=None,
        metavar="NAME|FILE.toml",
        help="the true floor of every run: a shipped floor or a floor file",
    )
    parser.add_argument("--imu", action="store_true", help="an IMU on the robot (typical MEMS)")
    parser.add_argument("--seeds", type=positive_int, default=1, help="noise seeds per case (1)")
    parser.add_argument("--noise", action="store_true", help="encoder and current noise")
    add_fault_argument(parser)
    add_localisation_argument(parser)
    parser.add_argument(
        "--random",
        type=positive_int,
        default=None,
        metavar="N",
        help="N random mismatches (payload 0-10 kg, μ 0.4-0.9, load ±0.3 N·m) instead of the grid",
    )
    parser.add_argument("--dt", type=positive_float, default=0.01, help="control period [s]")
    parser.add_argument("--horizon", type=positive_int, default=25, help="MPC horizon N")
    add_advance_argument(parser)
    parser.add_argument(
        "--duration", type=positive_float, default=None, help="simulated time per run [s]"
    )
    parser.add_argument(
        "--workers", type=positive_int, default=None, help="local processes (all cores)"
    )
    parser.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="Dask scheduler address (e.g. tcp://127.0.0.1:8786); default: local process pool",
    )
    parser.add_argument(
        "--scheduler-timeout",
        type=positive_float,
        default=3.0,
        metavar="SECONDS",
        help="give up on reaching the scheduler, and on its having a worker, after this (3)",
    )
    parser.add_argument("--out", default="sweep", help="output folder (sweep)")
    parser.add_argument(
        "--quiet",
        action="store_true",
        help="no progress (a bar on a terminal, plain lines otherwise, on stderr)",
    )
    parser.epilog = (
        "Summary columns: share of runs with an applied voltage above U_max, with a friction "
        "effort F/(mu*N) above 1 between samples, and with a wheel slipping faster than 10 mm/s; "
        "planar error = sqrt(RMS e_vx^2 + RMS e_vy^2) of one run (true minus reference body "
        "velocity), its median (p50), 90th percentile and maximum over the runs; yaw-rate "
        "error p50 = median RMS of omega_R's error; max peak |u_m| = the highest friction "
        "effort of any run; fallbacks = steps, summed over the runs, whose voltages came from "
        "a fallback instead of the solver."
    )


def run(args: argparse.Namespace) -> int:
    from mecanum_mpc.imu import IMUConfig
    from mecanum_mpc.sweep import (
        SweepGrid,
        SweepWorkerError,
        random_cases,
        run_sweep,
    )
    from mecanum_mpc.sweep_summary import results_csv_rows, summarize, summary_markdown

    robot = platform_from_args(args)  # a bad platform file: exit 2 before anything runs
    from mecanum_mpc.benchmark import platform_label, wheel_count

    check_runs(args.scenarios, args.dt, args.duration)
    grid = SweepGrid(
        scenarios=args.scenarios,
        controllers=args.controllers,
        payloads_kg=args.payload,
        friction_coefficients=args.mu or ((None,) if args.floor else (0.8,)),
        load_torques_nm=tuple((t,) * wheel_count(robot) for t in args.load_torque),
        friction_margins=args.friction_margin,
        offset_free=_OFFSET_FREE[getattr(args, "offset_free", "off")],
        adaptive_traction=_OFFSET_FREE[args.adaptive_traction],
        floor=args.floor,
        imu=IMUConfig.typical() if args.imu else None,
        seeds=tuple(range(args.seeds)),
        noise=args.noise,
        horizon=args.horizon,
        sample_time_s=args.dt,
        duration_s=args.duration,
        faults=plant_faults(args),
        localisation=localisation_from_args(args),
        step_budget_s=step_budget(args),
        params=robot,
        track=args.track,
        advance=args.advance,
        qp_solver=args.qp_solver,
    )
    cases = grid.cases() if args.random is None else random_cases(grid, args.random)
    from mecanum_mpc.progress import Progress

    progress = Progress(f"sweep of {len(cases)} runs", len(cases), enabled=not args.quiet)

    def report(done: int, total: int) -> None:
        progress.update(done)

    losses: list[WorkerLoss] = []
    try:
        if args.scheduler:
            # Connect first: an unreachable scheduler is an error before anything is printed.
            with _connect(args.scheduler, args.scheduler_timeout) as client, progress:
                _announce(cases, f"Dask scheduler {args.scheduler}")
                results = run_sweep(
                    cases,
                    client,
                    progress=report,
                    on_worker_lost=lambda loss: _warn(loss, cases, losses),
                )
        else:
            _announce(cases, "a local process pool")
            with progress:
                results = run_sweep(cases, max_workers=args.workers, progress=report)
    except SweepWorkerError as exc:
        print(f"mecanum-mpc sweep: error: {exc}", file=sys.stderr)
        return 1
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    label = platform_label(robot)
    table = summary_markdown(summarize(results))
    if label is not None:
        table = f"Sweep on platform {label}\n\n" + table
    (out / "summary.md").write_text(table)
    rows = results_csv_rows(results)
    with (out / "runs.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    from mecanum_mpc.plots import plot_sweep  # matplotlib: only once there is something to plot

    plot_sweep(results, out / "sweep.png")
    print(table, end="")
    print(f"written: {out / 'summary.md'}, {out / 'runs.csv'}, {out / 'sweep.png'}")
    if losses:  # said again at the end, where a user looks once the sweep is done
        print(
            f"mecanum-mpc sweep: warning: {len(losses)} Dask worker(s) died during the sweep "
            "(see above); Dask reran their runs, the results are complete",
            file=sys.stderr,
        )
    return 0


def _connect(address: str, timeout_s: float) -> DaskClient:
    """A client of the scheduler at ``address`` with at least one worker, or a ValueError
    naming the flag within ``timeout_s`` (distributed's own default waits 30 s, then raises a
    long traceback)."""
    try:
        from distributed import Client
    except ImportError:
        raise ValueError("--scheduler needs Dask: pip install 'mecanum_mpc[distributed]'") from None
    try:
        client = Client(address, timeout=timeout_s)
    except ValueError as exc:  # a malformed address
        raise ValueError(f"--scheduler {address}: {exc}") from None
    except (OSError, TimeoutError):
        raise ValueError(
            f"--scheduler {address}: no Dask scheduler reachable there within {timeout_s:g} s "
            "(see --scheduler-timeout)"
        ) from None
    try:
        client.wait_for_workers(1, timeout=timeout_s)
    except (OSError, TimeoutError):
        client.close()
        raise ValueError(
            f"--scheduler {address}: the scheduler has no workers (none joined within "
            f"{timeout_s:g} s; start one with: dask worker {address})"
        ) from None
    return client


def _announce(cases: list[RunSpec], where: str) -> None:
    print(f"running {len(cases)} closed loops on {where} ...", flush=True)


def _warn(loss: WorkerLoss, cases: list[RunSpec], losses: list[WorkerLoss]) -> None:
    losses.append(loss)
    print(f"mecanum-mpc sweep: warning: {loss.message(cases)}", file=sys.stderr, flush=True)
