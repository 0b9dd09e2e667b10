"""Pose tracking beside velocity tracking (issue 14's goals), one process, one table.

Run: python benchmarks/bench_pose.py [--scenarios a,b] [--controllers lmpc,rti,ipopt]
[--offset-free] [--repeat R] [--lockstep] (``--solver rti|ipopt`` is the older spelling of
``--controllers rti`` or ``ipopt``)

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
RTI's cold start, is in it), and the median of the MPC's own step (the pose tracker's inner
controller timed apart: without the estimator). The offline step budget keeps the outcome
independent of the machine's load; the timing is the machine's and noisy (2 shared cores):
``--repeat R`` runs every case R times, velocity and pose tracking interleaved, and keeps the
fastest run's medians (the closed loops are identical, only the clock differs). Compare the
ratios printed at the end, pose over velocity median, per controller within one run (issue
14's speed goal: the pose LMPC's median at most 1.5× the velocity LMPC's). The last two
columns are the same medians in thread CPU time (``time.thread_time`` around each step, with
the estimator and without). ``--lockstep`` runs the two modes' closed loops of a case in two
threads that take turns step by step (each holds the turn over its control step and the
plant's interval), so both see the same load within milliseconds: on a shared machine the
steadier ratio; the loops themselves are the same as run one after the other.
"""

from __future__ import annotations

import argparse
import threading
import time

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


def issue14_plant():
    """Issue 14's plant: 5 kg payload, 0.3 N·m per wheel, μ = 0.6, noise, 20 Hz localisation."""
    from mecanum_mpc.benchmark import PlantOptions
    from mecanum_mpc.localisation import LocalisationConfig

    return PlantOptions(
        payload_kg=5.0,
        friction_coefficient=0.6,
        load_torque_nm=(0.3, 0.3, 0.3),
        noise=True,
        localisation=LocalisationConfig.typical(),
    )


def main(
    scenarios: list[str],
    controllers: list[str],
    offset_free: bool,
    repeat: int,
    lockstep: bool = False,
) -> None:
    from mecanum_mpc.controllers.registry import ControllerKind
    from mecanum_mpc.controllers.tuning import TrackingMode

    kinds = [ControllerKind(CONTROLLERS[c]) for c in controllers]
    plant = issue14_plant()
    print(
        f"{', '.join(k.value for k in kinds)}{' + offset-free' if offset_free else ''}: 5 kg, "
        f"0.3 N·m per wheel, μ = 0.6, noise, 20 Hz localisation; {repeat} interleaved "
        f"repeat(s){', both modes in lock-step' if lockstep else ''}, the fastest median\n"
    )
    print(
        "| scenario | controller | track | final pos [mm] | peak pos [mm] | final heading [mrad] "
        "| peak heading [mrad] | peak path [mm] | peak U/U_max | peak F/(μN) | fallbacks "
        "| step median / p99 [ms] | MPC alone median [ms] | CPU median, step / MPC alone [ms] |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    medians = {(k, m): [] for k in kinds for m in TrackingMode}
    for name in scenarios:
        fits = _fits(name)
        if not fits and name != "aggressive":
            print(f"| {name} | (exceeds the envelope: skipped) |||||||||||")
            continue
        label = name if fits else f"{name} (beyond envelope)"
        for kind in kinds:
            runs: dict[TrackingMode, list] = {m: [] for m in TrackingMode}
            for _ in range(repeat):  # interleaved: both modes see the same machine load
                if lockstep:
                    for track, run in _lockstep(name, kind, offset_free, plant).items():
                        runs[track].append(run)
                    continue
                for track in TrackingMode:
                    runs[track].append(_run(name, kind, track, offset_free, plant))
            for track in TrackingMode:
                metrics = [r[0] for r in runs[track]]
                # Each repeat is the same closed loop (offline budget, fixed seeds); only the
                # clock differs: the fastest run's medians are the least disturbed ones.
                best = min(metrics, key=lambda m: m.step_time_median_s)
                alone = min(float(np.median(r[1])) for r in runs[track])
                cpu = [min(float(np.median(r[i])) for r in runs[track]) for i in (3, 2)]
                medians[kind, track].append((best.step_time_median_s, alone, *cpu))
                _row(label, kind, track, best, alone, cpu)
    for kind in kinds:
        pose = np.array(medians[kind, TrackingMode.POSE])
        velocity = np.array(medians[kind, TrackingMode.VELOCITY])
        for col, what in (
            (0, "with the pose estimator"),
            (1, "MPC alone"),
            (2, "CPU time, with the pose estimator"),
            (3, "CPU time, MPC alone"),
        ):
            ratios = pose[:, col] / velocity[:, col]
            print(
                f"\n{kind.value}: step median, pose / velocity ({what}): "
                f"{np.median(ratios):.2f} (range {ratios.min():.2f}–{ratios.max():.2f} over "
                f"{len(ratios)} scenarios)",
                end="",
            )
    print()


class _Turns:
    """Closed loops in threads taking turns, one control step (and the plant's interval after
    it) each: the modes' steps alternate within milliseconds, so they see the same machine
    load. A thread waits, not holding the GIL, while the other runs."""

    def __init__(self, names) -> None:
        self._cond = threading.Condition()
        self._active = list(names)
        self._turn = self._active[0]

    def take(self, name) -> None:
        """Hand the turn to the next loop and wait for it back (the caller holds it now)."""
        with self._cond:
            if self._turn == name and len(self._active) > 1:
                index = self._active.index(name)
                self._turn = self._active[(index + 1) % len(self._active)]
                self._cond.notify_all()
            self._cond.wait_for(lambda: self._turn == name)

    def finish(self, name) -> None:
        """The loop ``name`` has ended: the others go on without it."""
        with self._cond:
            index = self._active.index(name)
            self._active.remove(name)
            if self._turn == name and self._active:
                self._turn = self._active[index % len(self._active)]
            self._cond.notify_all()


def _lockstep(name, kind, offset_free: bool, plant) -> dict:
    """Both tracking modes' closed loops of ``name`` in lock-step (:class:`_Turns`)."""
    from mecanum_mpc.controllers.tuning import TrackingMode

    tracks = list(TrackingMode)
    turns = _Turns(tracks)
    results: dict = {}

    def loop(track) -> None:
        with turns._cond:  # construction inside the turn too: it is not what is timed
            turns._cond.wait_for(lambda: turns._turn == track)
        try:
            results[track] = _run(name, kind, track, offset_free, plant, (turns, track))
        finally:
            turns.finish(track)

    threads = [threading.Thread(target=loop, args=(t,)) for t in tracks]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    missing = [t.value for t in tracks if t not in results]
    if missing:
        raise RuntimeError(f"the lock-step loop(s) {missing} of {name} failed (see above)")
    return results


class _Timed:
    """Passes every call on to ``controller`` and keeps the step times it reports (its own,
    without the wrappers outside it: the pose tracker's estimator); with ``turns``, each step
    first takes its turn (:class:`_Turns`)."""

    def __init__(self, controller, turns=None) -> None:
        self._turns = turns
        self.controller = controller
        self.sample_time_s = controller.sample_time_s
        self.horizon = controller.horizon
        self.name = getattr(controller, "name", type(controller).__name__)
        self.times: list[float] = []
        self.cpu_times: list[float] = []

    def reset(self) -> None:
        self.controller.reset()

    @property
    def fallback_count(self) -> int:
        return int(getattr(self.controller, "fallback_count", 0))

    def step(self, time_s, measurement, preview):
        if self._turns is not None:
            self._turns[0].take(self._turns[1])
        start = time.thread_time()
        result = self.controller.step(time_s, measurement, preview)
        self.cpu_times.append(time.thread_time() - start)
        self.times.append(result.step_time_s)
        return result


def _run(name, kind, track, offset_free: bool, plant, turns=None):
    """One closed loop (offline step budget, EnvelopePolicy.PASS): its metrics, the MPC's
    own step times (the pose tracker's inner controller timed apart, :class:`_Timed`), and
    the thread CPU times of the MPC alone and of the whole step (estimator included)."""
    from mecanum_mpc.closed_loop import run_closed_loop
    from mecanum_mpc.controllers.pose_tracking import PoseTrackingController
    from mecanum_mpc.controllers.registry import ControllerOptions, make_controller
    from mecanum_mpc.controllers.tuning import OFFLINE_STEP_BUDGET_S
    from mecanum_mpc.metrics import compute_metrics
    from mecanum_mpc.params import PlatformParams
    from mecanum_mpc.pose_estimator import PoseEstimator
    from mecanum_mpc.reference import EnvelopePolicy, generate_reference
    from mecanum_mpc.scenario import load_scenario
    from mecanum_mpc.simulator import Simulator

    params = PlatformParams()
    options = ControllerOptions(
        track=track, offset_free=offset_free, step_budget_s=OFFLINE_STEP_BUDGET_S
    )
    reference = generate_reference(
        load_scenario(name), options.sample_time_s, params, EnvelopePolicy.PASS
    )
    config = plant.plant_config(params, reference.duration_s)
    controller = make_controller(kind, params, options)
    if isinstance(controller, PoseTrackingController):
        timed = controller.controller = _Timed(controller.controller)
        controller = outer = _Timed(controller, turns)
    else:
        controller = timed = outer = _Timed(controller, turns)
    log = run_closed_loop(
        Simulator(config),
        controller,
        reference,
        scenario=name,
        pose_estimator=PoseEstimator(params),  # the log's estimate column, as run_one
    )
    return (
        compute_metrics(log, config.params),
        np.array(timed.times),
        np.array(timed.cpu_times),
        np.array(outer.cpu_times),
    )


def _row(label: str, kind, track, m, alone: float, cpu: list[float]) -> None:
    print(
        f"| {label} | {kind.value} | {track.value} | {1e3 * m.final_position_drift_m:.1f} "
        f"| {1e3 * m.peak_position_drift_m:.1f} "
        f"| {1e3 * abs(m.final_heading_drift_rad):.1f} "
        f"| {1e3 * m.peak_heading_drift_rad:.1f} | {1e3 * m.peak_path_error_m:.1f} "
        f"| {m.peak_voltage_ratio:.3f} | {m.peak_friction_effort:.3f} "
        f"| {m.fallback_count} "
        f"| {1e3 * m.step_time_median_s:.2f} / {1e3 * m.step_time_p99_s:.2f} "
        f"| {1e3 * alone:.2f} | {1e3 * cpu[0]:.2f} / {1e3 * cpu[1]:.2f} |",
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
    parser.add_argument(
        "--repeat", type=int, default=1, help="interleaved repeats per case (timing noise)"
    )
    parser.add_argument(
        "--lockstep",
        action="store_true",
        help="run both modes' loops in two threads taking turns step by step (same load)",
    )
    args = parser.parse_args()
    if args.repeat < 1:
        parser.error("--repeat must be >= 1")
    chosen = [args.solver] if args.solver else args.controllers.split(",")
    unknown = [c for c in chosen if c not in CONTROLLERS]
    if unknown:
        parser.error(f"unknown controller(s) {unknown}; choose from {', '.join(CONTROLLERS)}")
    with threadpool_limits(limits=1):
        main(args.scenarios.split(","), chosen, args.offset_free, args.repeat, args.lockstep)
