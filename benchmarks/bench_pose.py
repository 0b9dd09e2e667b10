"""Pose tracking beside velocity tracking (issue 14's goals), one process, one table.

Run: python benchmarks/bench_pose.py [--scenarios a,b] [--controllers lmpc,rti,ipopt]
[--offset-free] (``--solver rti|ipopt`` is the older spelling of ``--controllers rti`` or
``ipopt``)

The paper robot, the LMPC and the NMPC (N = 25, dt = 10 ms; default the LMPC and the NMPC-RTI)
in both tracking modes (``--track velocity`` and ``--track pose``), on every shipped scenario
that fits the capability envelope (those that do not are listed and skipped; ``aggressive`` is
always run, with EnvelopePolicy.PASS), with issue 14's plant: 5 kg payload, 0.3 N·m load per
wheel, true floor μ = 0.6 (the controller believes 0.8), encoder and current noise, and the
typical localisation sensor (20 Hz, 50 ms latency, noise, occasional loss;
``LocalisationConfig.typical()``). The pose-tracking controller fuses odometry and those fixes
(``PoseEstimator``); the velocity-tracking one has no use for them.

Columns: final and peak position error (true minus reference pose, metrics.py), final and peak
heading error, peak path error (distance to the reference path), peak applied voltage / U_max,
peak friction effort F/(μN) against the TRUE μ, fallbacks, and the controller's step time
(median and p99 over all steps of the run, wrapper and estimator included; the first step, the
RTI's cold start, is in it). The offline step budget keeps the outcome independent of the
machine's load; the timing is the machine's and noisy (2 shared cores): compare the ratio
printed at the end, pose over velocity median, per controller within one run (issue 14's
speed goal: the pose LMPC's median at most 1.5× the velocity LMPC's).
"""

from __future__ import annotations

import argparse

import numpy as np
from threadpoolctl import threadpool_limits

SCENARIOS = (
    "paper_step",
    "spin_translate",
    "square_world",
    "figure_eight",
    "warehouse_aisle",
    "aggressive",
)


def _fits(name: str) -> bool:
    from mecanum_mpc.reference import EnvelopePolicy, generate_reference
    from mecanum_mpc.scenario import load_scenario

    try:
        generate_reference(load_scenario(name), 0.01, policy=EnvelopePolicy.ERROR)
    except ValueError:
        return False
    return True


CONTROLLERS = {"lmpc": "lmpc", "rti": "nmpc-rti", "ipopt": "nmpc"}


def main(scenarios: list[str], controllers: list[str], offset_free: bool) -> None:
    from mecanum_mpc.benchmark import PlantOptions
    from mecanum_mpc.controllers.registry import ControllerKind
    from mecanum_mpc.controllers.tuning import TrackingMode
    from mecanum_mpc.localisation import LocalisationConfig

    kinds = [ControllerKind(CONTROLLERS[c]) for c in controllers]
    plant = PlantOptions(
        payload_kg=5.0,
        friction_coefficient=0.6,
        load_torque_nm=(0.3, 0.3, 0.3),
        noise=True,
        localisation=LocalisationConfig.typical(),
    )
    print(
        f"{', '.join(k.value for k in kinds)}{' + offset-free' if offset_free else ''}: 5 kg, "
        "0.3 N·m per wheel, μ = 0.6, noise, 20 Hz localisation\n"
    )
    print(
        "| scenario | controller | track | final pos [mm] | peak pos [mm] | final heading [mrad] "
        "| peak heading [mrad] | peak path [mm] | peak U/U_max | peak F/(μN) | fallbacks "
        "| step median / p99 [ms] |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    medians = {(k, m): [] for k in kinds for m in TrackingMode}
    for name in scenarios:
        fits = _fits(name)
        if not fits and name != "aggressive":
            print(f"| {name} | (exceeds the envelope: skipped) ||||||||||")
            continue
        for kind in kinds:
            for track in (TrackingMode.VELOCITY, TrackingMode.POSE):
                m = _run(name, kind, track, offset_free, plant)
                medians[kind, track].append(m.step_time_median_s)
                _row(name if fits else f"{name} (beyond envelope)", kind, track, m)
    for kind in kinds:
        ratios = np.array(medians[kind, TrackingMode.POSE]) / np.array(
            medians[kind, TrackingMode.VELOCITY]
        )
        print(
            f"\n{kind.value}: step median, pose / velocity: {np.median(ratios):.2f} "
            f"(range {ratios.min():.2f}–{ratios.max():.2f} over {len(ratios)} scenarios)"
        )


def _run(name, kind, track, offset_free: bool, plant):
    """One closed loop's metrics (offline step budget, EnvelopePolicy.PASS)."""
    from mecanum_mpc.benchmark import RunSpec, run_one
    from mecanum_mpc.controllers.registry import ControllerOptions
    from mecanum_mpc.controllers.tuning import OFFLINE_STEP_BUDGET_S
    from mecanum_mpc.reference import EnvelopePolicy

    options = ControllerOptions(
        track=track, offset_free=offset_free, step_budget_s=OFFLINE_STEP_BUDGET_S
    )
    return run_one(RunSpec(name, kind, options, plant, policy=EnvelopePolicy.PASS)).metrics


def _row(label: str, kind, track, m) -> None:
    print(
        f"| {label} | {kind.value} | {track.value} | {1e3 * m.final_position_drift_m:.1f} "
        f"| {1e3 * m.peak_position_drift_m:.1f} "
        f"| {1e3 * abs(m.final_heading_drift_rad):.1f} "
        f"| {1e3 * m.peak_heading_drift_rad:.1f} | {1e3 * m.peak_path_error_m:.1f} "
        f"| {m.peak_voltage_ratio:.3f} | {m.peak_friction_effort:.3f} "
        f"| {m.fallback_count} "
        f"| {1e3 * m.step_time_median_s:.2f} / {1e3 * m.step_time_p99_s:.2f} |",
        flush=True,
    )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", default=",".join(SCENARIOS))
    parser.add_argument(
        "--controllers",
        default="lmpc,rti",
        help=f"comma-separated, of {', '.join(CONTROLLERS)} (default lmpc,rti)",
    )
    parser.add_argument("--solver", choices=("rti", "ipopt"), default=None)
    parser.add_argument("--offset-free", action="store_true")
    args = parser.parse_args()
    chosen = [args.solver] if args.solver else args.controllers.split(",")
    unknown = [c for c in chosen if c not in CONTROLLERS]
    if unknown:
        parser.error(f"unknown controller(s) {unknown}; choose from {', '.join(CONTROLLERS)}")
    with threadpool_limits(limits=1):
        main(args.scenarios.split(","), chosen, args.offset_free)
