"""The pose estimator's per-step cost in two source trees, interleaved, on the same inputs.

Records, with this tree, what :class:`~mecanum_mpc.pose_estimator.PoseEstimator` receives inside
``bench_pose.py``'s pose-tracking LMPC (paper robot, N = 25, dt = 10 ms; 5 kg payload, 0.3 N·m
load per wheel, μ = 0.6, encoder and current noise, the typical localisation sensor: 20 Hz,
50 ms late, 5 % lost) on each scenario: the reset pose and every (time, measurement). Then it
replays those inputs in a fresh process per tree and round, alternating the trees (A B A B ...),
each through a new estimator with the tree's default configuration, timing every ``update``
call (``time.perf_counter`` around it). Reported per scenario: the median, mean and p99 of the
update time over the steps after the first 50 (the fastest round's), and the largest difference
between the two trees' estimates (pose and covariance; the inputs are recorded, so the
difference is the estimator's arithmetic alone). One step in five carries a fix (applied at its
stamp, five steps back, the odometry since then replayed): the mean counts them, the median
mostly not.

Run: ``python benchmarks/compare_pose_estimator.py /work/main . [--rounds 3]``.
"""

from __future__ import annotations

import argparse
import os
import pickle
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from bench_pose import SCENARIOS, issue14_plant

WARMUP = 50


def record(path: Path, scenarios: list[str]) -> None:
    """Run the closed loops with this tree; pickle each scenario's estimator inputs."""
    from mecanum_mpc.closed_loop import run_closed_loop
    from mecanum_mpc.controllers.registry import ControllerKind, ControllerOptions, make_controller
    from mecanum_mpc.controllers.tuning import OFFLINE_STEP_BUDGET_S, TrackingMode
    from mecanum_mpc.params import PlatformParams
    from mecanum_mpc.reference import EnvelopePolicy, generate_reference
    from mecanum_mpc.scenario import load_scenario
    from mecanum_mpc.simulator import Simulator

    plant = issue14_plant()
    params = PlatformParams()
    options = ControllerOptions(track=TrackingMode.POSE, step_budget_s=OFFLINE_STEP_BUDGET_S)
    runs = {}
    for name in scenarios:
        reference = generate_reference(
            load_scenario(name), options.sample_time_s, params, EnvelopePolicy.PASS
        )
        controller = make_controller(ControllerKind.LMPC, params, options)
        estimator = controller.pose_estimator
        inputs: list = []
        update = estimator.update

        def recorded(t, measurement, update=update, inputs=inputs):
            inputs.append((t, measurement))
            return update(t, measurement)

        starts: list = []
        reset = estimator.reset

        def recorded_reset(pose=None, covariance=None, time_s=0.0, reset=reset, starts=starts):
            starts.append(np.array(pose, dtype=float))  # the wrapper's: the reference's pose
            reset(pose, covariance, time_s)

        estimator.update, estimator.reset = recorded, recorded_reset
        config = plant.plant_config(params, reference.duration_s)
        run_closed_loop(Simulator(config), controller, reference, scenario=name)
        runs[name] = (starts[-1], inputs)
    path.write_bytes(pickle.dumps(runs))


def replay(inputs: Path, out: Path) -> None:
    """Time this tree's estimator on recorded inputs; pickle times and estimates."""
    from mecanum_mpc.params import PlatformParams
    from mecanum_mpc.pose_estimator import PoseEstimator

    result = {}
    for name, (start, steps) in pickle.loads(inputs.read_bytes()).items():
        estimator = PoseEstimator(PlatformParams())
        estimator.reset(start, time_s=steps[0][0])
        times = np.empty(len(steps))
        poses, covs = np.empty((len(steps), 3)), np.empty((len(steps), 3, 3))
        for k, (t, measurement) in enumerate(steps):
            begin = time.perf_counter()
            estimate = estimator.update(t, measurement)
            times[k] = time.perf_counter() - begin
            poses[k], covs[k] = estimate.pose, estimate.covariance
        result[name] = (times, poses, covs)
    out.write_bytes(pickle.dumps(result))


def main(trees: list[str], rounds: int, scenarios: list[str]) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        inputs = Path(tmp) / "inputs.pkl"
        record(inputs, scenarios)
        best: dict[tuple[int, str], tuple] = {}
        estimates: dict[int, dict] = {}
        for r in range(rounds):
            for i, tree in enumerate(trees):
                out = Path(tmp) / f"out{i}_{r}.pkl"
                env = dict(os.environ, PYTHONPATH=str(Path(tree).resolve()), OMP_NUM_THREADS="1")
                subprocess.run(
                    [sys.executable, __file__, "--replay", str(inputs), str(out)],
                    check=True,
                    env=env,
                    cwd=tree,
                )
                data = pickle.loads(out.read_bytes())
                estimates[i] = data
                for name, (times, _, _) in data.items():
                    t = times[WARMUP:]
                    stats = (np.median(t), np.mean(t), np.percentile(t, 99))
                    if (i, name) not in best or stats[0] < best[i, name][0]:
                        best[i, name] = stats
    print(f"A = {trees[0]}, B = {trees[1]}; {rounds} alternating round(s), the fastest median")
    print("| scenario | steps | A median / mean / p99 [µs] | B median / mean / p99 [µs] ", end="")
    print("| B/A median | B/A mean | max abs Δpose | max abs Δcov |")
    print("|---|---|---|---|---|---|---|---|")
    for name in scenarios:
        a, b = best[0, name], best[1, name]
        _, pa, ca = estimates[0][name]
        _, pb, cb = estimates[1][name]
        print(
            f"| {name} | {len(pa)} | {1e6 * a[0]:.1f} / {1e6 * a[1]:.1f} / {1e6 * a[2]:.1f} "
            f"| {1e6 * b[0]:.1f} / {1e6 * b[1]:.1f} / {1e6 * b[2]:.1f} | {b[0] / a[0]:.2f} "
            f"| {b[1] / a[1]:.2f} | {np.abs(pa - pb).max():.1e} | {np.abs(ca - cb).max():.1e} |"
        )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("trees", nargs="*", help="two source trees: A (before) and B (after)")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--scenarios", default=",".join(SCENARIOS))
    parser.add_argument("--replay", nargs=2, metavar=("INPUTS", "OUT"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.replay:
        replay(Path(args.replay[0]), Path(args.replay[1]))
    else:
        if len(args.trees) != 2:
            parser.error("give two source trees, A and B")
        if args.rounds < 1:
            parser.error("--rounds must be >= 1")
        main(args.trees, args.rounds, args.scenarios.split(","))
