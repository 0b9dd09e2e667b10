"""``mecanum-mpc run``: one controller on one scenario against the full simulator."""

from __future__ import annotations

import argparse
import math
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

from mecanum_mpc.commands.arguments import (
    add_advance_argument,
    add_design_arguments,
    add_localisation_argument,
    add_platform_argument,
    figure_path,
    finite_float,
    localisation_from_args,
    nonnegative_float,
    nonnegative_int,
    npz_path,
    platform_from_args,
    positive_float,
    qp_solver,
    track_mode,
    writable_file,
)
from mecanum_mpc.controllers.qp_solver import QPSolver
from mecanum_mpc.controllers.registry import ControllerKind
from mecanum_mpc.controllers.tuning import TrackingMode
from mecanum_mpc.faults import SOLVER_STALL_BUDGET_S, FaultKind

if TYPE_CHECKING:
    from mecanum_mpc.benchmark import PlantOptions, PlatformLike, RunOutcome, RunSpec
    from mecanum_mpc.controllers.registry import ControllerOptions
    from mecanum_mpc.floor import FloorMap
    from mecanum_mpc.imu import IMUConfig

HELP = "run a controller on a scenario in closed loop against the full simulator"


def comma_names(text: str) -> tuple[str, ...]:
    """argparse type: a comma-separated list of names, at least one."""
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    if not names:
        raise argparse.ArgumentTypeError(f"expected comma-separated names, got {text!r}")
    return names


def comma_kinds(text: str) -> tuple[ControllerKind, ...]:
    """argparse type: a comma-separated list of controller names."""
    try:
        return tuple(ControllerKind.parse(n) for n in comma_names(text))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def fault_kind(text: str) -> FaultKind:
    """argparse type: one fault kind by name."""
    try:
        return FaultKind.parse(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_fault_argument(parser: argparse.ArgumentParser) -> None:
    """``--fault KIND`` (repeatable), shared by ``run``, ``bench`` and ``sweep``."""
    parser.add_argument(
        "--fault",
        type=fault_kind,
        action="append",
        default=[],
        metavar="KIND",
        help="inject a fault (repeatable): "
        + ", ".join(k.value for k in FaultKind)
        + "; wheel 1, the dropout (p = 5 %%) from the start, the others from mid-run",
    )


def plant_faults(args: argparse.Namespace) -> tuple[FaultKind, ...]:
    """The plant faults asked for (``solver-stall`` is a controller setting)."""
    return tuple(dict.fromkeys(f for f in getattr(args, "fault", ()) if f.in_plant))


def step_budget(args: argparse.Namespace) -> float | None:
    """The MPCs' step budget: the ``solver-stall`` fault's, else the default (None)."""
    return SOLVER_STALL_BUDGET_S if FaultKind.SOLVER_STALL in getattr(args, "fault", ()) else None


def add_controller_arguments(parser: argparse.ArgumentParser) -> None:
    """Options shared by ``run``, ``bench`` and ``sweep``."""
    add_design_arguments(parser)
    add_advance_argument(parser)
    parser.add_argument("--duration", type=positive_float, default=None, help="simulated time [s]")
    parser.add_argument(
        "--track",
        type=track_mode,
        default="velocity",
        help="what the MPC tracks: velocity (default, the paper's formulation) or pose (the "
        "world pose in the MPC's cost, fed by odometry and --localisation fixes; lmpc, nmpc "
        "and nmpc-rti only)",
    )
    parser.add_argument(
        "--qp-solver",
        type=qp_solver,
        default="osqp",
        help="the QP solver of lmpc and nmpc-rti: osqp (default, the sparse QP) or daqp (the QP "
        "condensed, solved exactly by DAQP's active-set method; lmpc: velocity tracking only; "
        "nmpc-rti: real-time only with --advance)",
    )


def floor_map(text: str) -> FloorMap:
    """argparse type for ``--floor``: a shipped floor's name or a floor file, loaded now, so
    that a bad file is reported (file and key) before anything runs."""
    from mecanum_mpc.floor import resolve_floor

    try:
        return resolve_floor(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_floor_arguments(parser: argparse.ArgumentParser) -> None:
    """``--floor``, ``--imu`` and ``--adaptive-traction`` for ``run`` and ``bench``."""
    parser.add_argument(
        "--floor",
        type=floor_map,
        default=None,
        metavar="NAME|FILE.toml",
        help="the true floor: a shipped floor (wet_strip, rug_and_puddle) or a floor file; "
        "with --mu, μ replaces the floor's μ outside its patches",
    )
    parser.add_argument(
        "--imu", action="store_true", help="an IMU on the robot (typical MEMS noise and bias)"
    )
    parser.add_argument(
        "--adaptive-traction",
        action="store_true",
        help="the MPC's friction bound from a traction estimator (MPCs only)",
    )


def add_plant_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--payload", type=nonnegative_float, default=0.0, help="extra payload [kg]")
    parser.add_argument(
        "--mu",
        type=positive_float,
        default=None,
        help="true floor friction μ [-] (with --floor: outside its patches)",
    )
    parser.add_argument(
        "--load-torque",
        type=finite_float,
        nargs="+",
        default=None,
        metavar=("M1", "M2"),
        help="constant load torques at the wheels [N·m], one per wheel (3 on the paper's robot)",
    )
    parser.add_argument("--noise", action="store_true", help="encoder and current noise")
    parser.add_argument("--delay", action="store_true", help="one-sample actuation delay")
    parser.add_argument("--seed", type=nonnegative_int, default=0, help="noise and fault seed (0)")
    add_fault_argument(parser)
    add_localisation_argument(parser)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--controller",
        default="lmpc",
        help="one of: " + ", ".join(k.value for k in ControllerKind) + " (lmpc)",
    )
    parser.add_argument(
        "--scenario", default="paper_step", help="shipped scenario name or TOML path"
    )
    add_platform_argument(parser, closed_loop=True)
    add_controller_arguments(parser)
    add_plant_arguments(parser)
    add_floor_arguments(parser)
    parser.add_argument(
        "--compare",
        type=comma_kinds,
        default=(),
        metavar="CONTROLLERS",
        help="also run these (comma-separated) on the same scenario and plot them together",
    )
    parser.add_argument(
        "--offset-free",
        action="store_true",
        help="put the controller behind the load-torque Kalman filter",
    )
    parser.add_argument(
        "--plot",
        type=figure_path,
        default=None,
        metavar="FILE.png",
        help="write the run's figure to FILE.png (with --compare also FILE_comparison.png)",
    )
    parser.add_argument(
        "--save",
        type=npz_path,
        default=None,
        metavar="FILE.npz",
        help="write the log to FILE.npz (with --compare each other controller's log to "
        "FILE_<controller>.npz)",
    )
    parser.add_argument(
        "--animate",
        type=writable_file,
        default=None,
        metavar="FILE.gif",
        help="write an animation of the (first) controller's run, seen from above, to FILE.gif "
        "(Pillow) or FILE.mp4 "
        "(needs ffmpeg)",
    )
    parser.add_argument(
        "--quiet",
        action="store_true",
        help="no progress (a bar on a terminal, plain lines otherwise, on stderr)",
    )
    parser.epilog = SUMMARY_EPILOG


def check_runs(scenarios: tuple[str, ...] | list[str], dt: float, duration_s: float | None) -> None:
    """Plan every scenario's reference at ``dt`` and bound ``--duration`` before any run: a
    scenario Ruckig cannot plan, an over-long one or a ``--duration`` of more steps than a
    reference may have samples is a one-line error now, not after the first runs (or, on a
    pool or cluster, inside a worker)."""
    from mecanum_mpc.messages import plain
    from mecanum_mpc.reference import MAX_REFERENCE_SAMPLES, EnvelopePolicy, generate_reference
    from mecanum_mpc.scenario import load_scenario

    if duration_s is not None and duration_s / dt > MAX_REFERENCE_SAMPLES:
        raise ValueError(
            f"--duration {plain(duration_s)} s at --dt {plain(dt)} s is "
            f"{duration_s / dt:.3g} steps, more than the {MAX_REFERENCE_SAMPLES:.3g} a run may have"
        )
    for name in scenarios:
        generate_reference(load_scenario(name), dt, policy=EnvelopePolicy.PASS)


def controller_options(args: argparse.Namespace) -> ControllerOptions:
    from mecanum_mpc.controllers.registry import ControllerOptions
    from mecanum_mpc.controllers.tuning import ConstraintSettings

    return ControllerOptions(
        sample_time_s=args.dt,
        horizon=args.horizon,
        constraints=ConstraintSettings(friction_margin=args.friction_margin),
        offset_free=getattr(args, "offset_free", False),
        adaptive_traction=getattr(args, "adaptive_traction", False),
        step_budget_s=step_budget(args),
        track=getattr(args, "track", TrackingMode.VELOCITY),
        qp_solver=getattr(args, "qp_solver", QPSolver.OSQP),
    )


def plant_options(args: argparse.Namespace, platform: PlatformLike) -> PlantOptions:
    """The plant's mismatch and disturbances; ``--load-torque`` must give one value per wheel
    of ``platform`` (ValueError naming the flag otherwise, before any run)."""
    from mecanum_mpc.benchmark import PlantOptions, platform_label, wheel_count

    loads = None if args.load_torque is None else tuple(args.load_torque)
    n = wheel_count(platform)
    if loads is not None and len(loads) != n:
        label = platform_label(platform) or "the paper's robot, 3 wheels"
        raise ValueError(
            f"--load-torque: expected {n} values, one per wheel ({label}), got {len(loads)}"
        )
    return PlantOptions(
        payload_kg=args.payload,
        friction_coefficient=args.mu,
        load_torque_nm=loads,
        noise=args.noise,
        delay=args.delay,
        seed=args.seed,
        faults=plant_faults(args),
        localisation=localisation_from_args(args),
        floor=getattr(args, "floor", None),
        imu=_imu(args),
    )


def _imu(args: argparse.Namespace) -> IMUConfig | None:
    from mecanum_mpc.imu import IMUConfig

    return IMUConfig.typical() if getattr(args, "imu", False) else None


def check_adaptive(args: argparse.Namespace, kinds: tuple[ControllerKind, ...]) -> None:
    """``--adaptive-traction`` with the PI baseline is refused before any run."""
    if getattr(args, "adaptive_traction", False) and ControllerKind.PI in kinds:
        raise ValueError(
            "--adaptive-traction needs MPC controllers (lmpc, nmpc, nmpc-rti): pi has no "
            "friction bound to adapt"
        )


def run(args: argparse.Namespace) -> int:
    from mecanum_mpc.benchmark import RunSpec
    from mecanum_mpc.envelope import capability_envelope
    from mecanum_mpc.scenario import load_scenario

    platform = platform_from_args(args)  # a bad platform file: exit 2 before anything runs
    kind = ControllerKind.parse(args.controller)
    check_adaptive(args, (kind, *args.compare))
    scenario = load_scenario(args.scenario)
    check_runs([args.scenario], args.dt, args.duration)
    spec = RunSpec(
        scenario=args.scenario,
        controller=kind,
        options=controller_options(args),
        plant=plant_options(args, platform),
        duration_s=args.duration,
        params=platform,
        advance=args.advance,
    )
    problems = capability_envelope(spec.params).check(scenario)
    if problems:
        print(
            f"note: {scenario.name} exceeds the capability envelope ({problems[0]}); "
            "run as given, to test constraint handling"
        )
    if args.animate:
        from mecanum_mpc.animation import check_writer

        check_writer(args.animate)  # a missing writer fails now, not after the runs
    for output in (args.save, args.plot, args.animate):
        if output:  # a missing folder must not cost a finished run
            Path(output).parent.mkdir(parents=True, exist_ok=True)
    outcomes = [_run_with_progress(spec, args.quiet)]
    for other in args.compare:
        outcomes.append(_run_with_progress(replace(spec, controller=other), args.quiet))
    print("\n\n".join(summary(o) for o in outcomes))
    if args.save:
        for outcome, path in zip(outcomes, companion_paths(args.save, outcomes), strict=True):
            print(f"log of {outcome.spec.controller.value} written to {outcome.log.save(path)}")
    if args.plot:
        _plot(outcomes, args.plot)
    if args.animate:
        from mecanum_mpc.animation import animate_run

        o = outcomes[0]
        written = animate_run(o.log, o.plant_params, args.animate, progress=not args.quiet)
        print(f"animation written to {written}")
    return 0


def companion_paths(path: str | Path, outcomes: list[RunOutcome]) -> list[Path]:
    """Where each run's file goes: ``path`` for the first, ``<stem>_<controller><suffix>``
    for the others (numbered when a controller appears twice)."""
    path = Path(path)
    paths, seen = [path], {outcomes[0].spec.controller.value}
    for k, o in enumerate(outcomes[1:], start=2):
        name = o.spec.controller.value
        if name in seen:
            name = f"{name}_{k}"
        seen.add(name)
        paths.append(path.with_name(f"{path.stem}_{name}{path.suffix}"))
    return paths


def _plot(outcomes: list[RunOutcome], plot: str) -> None:
    from mecanum_mpc.benchmark import platform_label
    from mecanum_mpc.plots import plot_closed_loop, plot_comparison

    first = outcomes[0]
    threshold = first.metrics.slip_threshold_m_s
    label = platform_label(first.spec.params)
    on = "" if label is None else f" ({label})"
    title = (
        None if label is None else f"{first.log.controller_name} on {first.metrics.scenario}{on}"
    )
    written = plot_closed_loop(
        first.log, first.plant_params, plot, title=title, slip_threshold_m_s=threshold
    )
    print(f"figure of {first.spec.controller.value} written to {written}")
    if len(outcomes) > 1:
        path = Path(plot)
        path = path.with_name(f"{path.stem}_comparison{path.suffix or '.png'}")
        logs = [o.log for o in outcomes]
        labels = [o.spec.controller.value for o in outcomes]
        title = None if label is None else f"controllers compared on {first.metrics.scenario}{on}"
        written = plot_comparison(logs, first.plant_params, path, title=title, labels=labels)
        print(f"comparison written to {written}")


def _run_with_progress(spec: RunSpec, quiet: bool) -> RunOutcome:
    from mecanum_mpc.benchmark import run_one
    from mecanum_mpc.progress import Progress

    label = f"{spec.controller.value} on {Path(spec.scenario).stem}"
    with Progress(label, enabled=not quiet) as progress:
        return run_one(spec, progress=progress.fraction)


SUMMARY_EPILOG = """What the summary reports (all against the simulated, "true" robot):
tracking error = true body velocity minus reference, RMS and peak over the run, per axis;
position drift = distance of the robot's (X, Y) from the reference position at the same
instant, peak over the run
and at the end (the reference path starts at the robot's true initial pose); heading error =
robot's heading minus the reference's at the same instant; path error = distance of the
robot's (X, Y) from the reference path anywhere along it (on the path but late: no path error);
peak voltage / U_max = largest applied |motor voltage| over the supply voltage (the driver
clips, so it never exceeds 1; the commanded peak may); friction effort = F/(mu*N), the share
of the floor's traction a wheel uses, largest value between samples (above 1: more asked than
the floor can give); slip = the wheel's slip velocity along the roller, a step counts as
slipping above the threshold shown; fallbacks = steps whose voltage came from a fallback
instead of the solver; solve time = the controller's optimiser time per step; real-time
factor = simulated time / wall time of the loop."""


def summary(outcome: RunOutcome) -> str:
    """A readable summary of one run, every figure beside its limit (terms: SUMMARY_EPILOG)."""
    from mecanum_mpc.benchmark import platform_label

    m, spec = outcome.metrics, outcome.spec
    dt_ms = spec.options.sample_time_s * 1e3
    rms, peak = 1e3 * m.rms_velocity_error, 1e3 * m.peak_velocity_error
    label = platform_label(spec.params)
    on = "" if label is None else f" ({label})"
    lines = [
        f"{spec.controller.value} on {m.scenario}{on}: {m.n_steps} steps of {dt_ms:g} ms "
        f"({m.n_steps * dt_ms / 1e3:.2f} s simulated); controller built in "
        f"{outcome.build_time_s:.2f} s",
        "  tracking error (true − reference), RMS / peak",
        f"                              v_x {rms[0]:.2f} / {peak[0]:.2f} mm/s, "
        f"v_y {rms[1]:.2f} / {peak[1]:.2f} mm/s, ω_R {rms[2]:.2f} / {peak[2]:.2f} mrad/s",
        f"  position drift, peak / final  {1e3 * m.peak_position_drift_m:.1f} / "
        f"{1e3 * m.final_position_drift_m:.1f} mm   (from the reference position)",
        f"  heading error, peak / final   {1e3 * m.peak_heading_drift_rad:.1f} / "
        f"{1e3 * abs(m.final_heading_drift_rad):.1f} mrad",
        f"  path error, peak / RMS / final  {1e3 * m.peak_path_error_m:.1f} / "
        f"{1e3 * m.rms_path_error_m:.1f} / {1e3 * m.final_path_error_m:.1f} mm   "
        "(from the reference path)",
        *(
            [
                f"  pose estimate error, peak / final  {1e3 * m.peak_estimate_error_m:.1f} / "
                f"{1e3 * m.final_estimate_error_m:.1f} mm, heading peak "
                f"{1e3 * m.peak_estimate_heading_error_rad:.1f} mrad   (odometry + fixes)"
            ]
            if math.isfinite(m.peak_estimate_error_m)
            else []
        ),
        f"  peak voltage / U_max        {m.peak_voltage_ratio:.3f}   (limit 1; steps above: "
        f"{m.steps_voltage_above_1}; commanded peak {m.peak_commanded_voltage_ratio:.3f}, "
        f"clipped by the driver in {m.steps_clipped} steps)",
        f"  peak friction effort F/(μN) {m.peak_friction_effort:.3f}   (limit 1, between "
        f"samples; steps above: {m.steps_friction_effort_above_1})",
        f"  peak slip velocity          {1e3 * m.peak_slip_m_s:.2f} mm/s   (steps slipping, "
        f"above {1e3 * m.slip_threshold_m_s:g} mm/s: {m.steps_slipping})",
        f"  fallbacks                   {m.fallback_count}   (steps not from the solver)",
        f"  samples lost                {m.samples_lost}   (steps predicting "
        f"{m.steps_predicting}, degraded {m.steps_degraded}; detected fault: {m.detected_fault})",
        f"  solve time median / p99     {1e3 * m.solve_time_median_s:.3f} / "
        f"{1e3 * m.solve_time_p99_s:.3f} ms   (control period {dt_ms:g} ms)",
        f"  real-time factor            {m.real_time_factor:.1f}x   (simulated / wall time)",
    ]
    return "\n".join(lines)
