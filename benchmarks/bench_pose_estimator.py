"""The pose estimator on closed-loop runs: its error, the worth of the latency buffer, its cost.

Per platform and scenario, one closed loop (the LMPC, N = 25, dt = 10 ms, tracking the body
velocity) against the full simulator with encoder and current noise and the typical
localisation sensor (20 Hz, σ = 5 mm / 5 mrad, 50 ms late, 5 % lost), over ``--seeds`` seeds.
The measurements the controller saw are recorded and fed, in the same process, to three
estimators:

- ``buffered``: :class:`~mecanum_mpc.pose_estimator.PoseEstimator` as shipped (each fix applied
  at its own time stamp, the odometry since then replayed);
- ``delay ignored``: the same filter taking each fix as if it described the pose now;
- ``odometry``: no fixes at all (wheel odometry alone).

With ``--disturbed`` the plant carries issue 14's disturbances: 5 kg of payload, 0.3 N·m of
load torque per wheel and a floor of μ = 0.6 (the controller believes the nominal robot), so
that wheels slip on the fast scenarios and the odometry alone drifts.

Reported: RMS and peak position error [mm] and RMS heading error [mrad] of each estimate
against the true pose (all samples of all seeds), and the buffered estimator's update time
per control step (median and p99 over every step after the first 50, in µs) beside the
controller's step time in the same run.

Run: ``python benchmarks/bench_pose_estimator.py [--scenarios spin_translate figure_eight]
[--platforms kubela2008 mecanum4] [--seeds 3]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np
from threadpoolctl import threadpool_limits

from mecanum_mpc.closed_loop import run_closed_loop
from mecanum_mpc.controllers.registry import ControllerKind, ControllerOptions, make_controller
from mecanum_mpc.controllers.tuning import OFFLINE_STEP_BUDGET_S
from mecanum_mpc.localisation import LocalisationConfig
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.platform_file import resolve_platform
from mecanum_mpc.pose_estimator import PoseEstimator, PoseEstimatorConfig
from mecanum_mpc.reference import EnvelopePolicy, generate_reference
from mecanum_mpc.scenario import load_scenario
from mecanum_mpc.signals import Measurement
from mecanum_mpc.simulator import PlantConfig, Simulator

NOISE = {"speed_noise_std_rad_s": 0.3, "speed_quantum_rad_s": 0.15, "current_noise_std_a": 0.02}
VARIANTS = {
    "buffered": PoseEstimatorConfig(),
    "delay ignored": PoseEstimatorConfig(latency_compensation=False),
    "odometry": None,
}


class _Recorder:
    """The controller, unchanged, with every (time, measurement) it was given kept."""

    def __init__(self, controller) -> None:
        self._controller = controller
        self.samples: list[tuple[float, Measurement]] = []

    def __getattr__(self, name: str):
        return getattr(self._controller, name)

    def reset(self) -> None:
        self.samples.clear()
        self._controller.reset()

    def step(self, time_s, measurement, preview):
        self.samples.append((time_s, measurement))
        return self._controller.step(time_s, measurement, preview)


def _estimate(platform, variant, samples, pose0):
    config = VARIANTS[variant]
    estimator = PoseEstimator(platform, config or PoseEstimatorConfig())
    estimator.reset(pose0)
    poses, times = [], []
    for t, m in samples:
        if config is None:
            m = dataclasses.replace(m, pose=None)
        start = time.perf_counter()
        poses.append(estimator.update(t, m).pose)
        times.append(time.perf_counter() - start)
    return np.array(poses), np.array(times)


def _plant(platform, seed: int, disturbed: bool) -> PlantConfig:
    true, load = platform, None
    if disturbed:
        true = platform.with_payload(5.0).replace(friction_coefficient=0.6)
        n = 3 if isinstance(platform, PlatformParams) else platform.n_wheels
        load = (0.3,) * n
    return PlantConfig(
        params=true, load_torque_nm=load, localisation=LocalisationConfig(), seed=seed, **NOISE
    )


def run(platform_name: str, scenario: str, seeds: int, disturbed: bool = False) -> None:
    platform = (
        PlatformParams() if platform_name == "kubela2008" else resolve_platform(platform_name)
    )
    options = ControllerOptions(step_budget_s=OFFLINE_STEP_BUDGET_S)
    ref = generate_reference(load_scenario(scenario), 0.01, platform, EnvelopePolicy.PASS)
    errors = {v: [] for v in VARIANTS}
    update_s, step_s = [], []
    for seed in range(seeds):
        plant = Simulator(_plant(platform, seed, disturbed))
        recorder = _Recorder(make_controller(ControllerKind.LMPC, platform, options))
        log = run_closed_loop(plant, recorder, ref)
        step_s.append(log.step_time_s[50:])
        for variant in VARIANTS:
            poses, times = _estimate(platform, variant, recorder.samples, log.true_pose[0])
            errors[variant].append(poses - log.true_pose)
            if variant == "buffered":
                update_s.append(times[50:])
    label = ", disturbed (5 kg, 0.3 N·m, μ = 0.6)" if disturbed else ""
    print(f"\n{platform_name}, {scenario}{label}: {seeds} seeds x {ref.n_samples - 1} steps")
    print(f"  {'estimator':14} {'RMS pos [mm]':>13} {'peak pos [mm]':>14} {'RMS head [mrad]':>16}")
    for variant, runs in errors.items():
        e = np.concatenate(runs)
        distance = np.hypot(e[:, 0], e[:, 1])
        rms = 1e3 * np.sqrt(np.mean(distance**2))
        head = 1e3 * np.sqrt(np.mean(np.angle(np.exp(1j * e[:, 2])) ** 2))
        print(f"  {variant:14} {rms:13.2f} {1e3 * distance.max():14.2f} {head:16.2f}")
    u, s = np.concatenate(update_s), np.concatenate(step_s)
    print(
        f"  update time median / p99: {1e6 * np.median(u):.0f} / {1e6 * np.percentile(u, 99):.0f}"
        f" µs; the LMPC's step in the same runs {1e6 * np.median(s):.0f} / "
        f"{1e6 * np.percentile(s, 99):.0f} µs"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--scenarios", nargs="+", default=["spin_translate", "figure_eight", "aggressive"]
    )
    parser.add_argument("--platforms", nargs="+", default=["kubela2008", "mecanum4"])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--disturbed", action="store_true", help="5 kg, 0.3 N·m, μ = 0.6")
    args = parser.parse_args()
    with threadpool_limits(limits=1):
        for platform in args.platforms:
            for scenario in args.scenarios:
                run(platform, scenario, args.seeds, args.disturbed)


if __name__ == "__main__":
    main()
