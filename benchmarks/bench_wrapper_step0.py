"""Step 0 through the composition wrappers, prepared or not (issue 11, item 4).

For each wrapper chain (the MPC alone, behind the load-torque filter ``+ekf``, with adaptive
traction ``+traction``, both, and pose tracking ``+pose``) and each of LMPC and NMPC-RTI: closed
loops on ``aggressive`` (the paper robot, noisy sensors, ``--duration`` s), alternately with the
closed loop's ``prepare`` and without it (the controller's ``prepare`` hidden), interleaved in
one process run on one controller (``run_closed_loop`` resets it each run); the first pair is
dropped (first pass through the code). Reported per chain: step 0's wall time (the whole
wrapped step, ``ControlResult.step_time_s``) and solver iterations, prepared and not, and
the prepared step 0 against the median warm step (steps 1.., the same runs) — the issue's
goal is step 0 <= 2x a warm step.

Run: ``python benchmarks/bench_wrapper_step0.py [--repeats 5] [--duration 0.3]``.
"""

from __future__ import annotations

import argparse

import numpy as np
from threadpoolctl import threadpool_limits

from mecanum_mpc.closed_loop import run_closed_loop
from mecanum_mpc.controllers.registry import ControllerOptions, make_controller
from mecanum_mpc.controllers.tuning import TrackingMode
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.reference import EnvelopePolicy, generate_reference
from mecanum_mpc.scenario import load_scenario
from mecanum_mpc.simulator import PlantConfig, Simulator

CHAINS = {
    "": {},
    "+ekf": {"offset_free": True},
    "+traction": {"adaptive_traction": True},
    "+ekf+traction": {"offset_free": True, "adaptive_traction": True},
    "+pose": {"track": TrackingMode.POSE},
}


def _runs(kind: str, chain: dict, repeats: int, duration_s: float) -> dict[bool, list]:
    """Step-0 time, step-0 iterations and the warm-step median of each run, by prepare."""
    params = PlatformParams()
    reference = generate_reference(load_scenario("aggressive"), 0.01, policy=EnvelopePolicy.PASS)
    controller = make_controller(kind, params, ControllerOptions(**chain))
    out: dict[bool, list] = {True: [], False: []}
    for r in range(repeats + 1):
        for prepared in (True, False):
            if prepared:
                controller.__dict__.pop("prepare", None)  # the class's prepare again
            else:
                controller.prepare = None  # the closed loop skips a None
            plant = Simulator(
                PlantConfig(seed=r, speed_noise_std_rad_s=0.3, current_noise_std_a=0.02)
            )
            log = run_closed_loop(plant, controller, reference, duration_s=duration_s)
            if r > 0:
                warm = float(np.median(log.step_time_s[1:]))
                out[prepared].append((log.step_time_s[0], log.iterations[0], warm))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="runs per case (5)")
    parser.add_argument("--duration", type=float, default=0.3, help="simulated s per run (0.3)")
    args = parser.parse_args()
    print(
        f"aggressive, paper robot, N = 25, dt = 10 ms, noisy sensors; {args.repeats} runs each "
        "(median [min–max]); warm = median of steps 1.. of the prepared runs"
    )
    print(
        f"{'controller':22s} {'step 0 prepared ms':>22s} {'it':>4s} "
        f"{'step 0 unprepared ms':>22s} {'it':>5s} {'warm ms':>8s} {'prep/warm':>10s}"
    )
    for kind in ("lmpc", "nmpc-rti"):
        for name, chain in CHAINS.items():
            runs = _runs(kind, chain, args.repeats, args.duration)
            p, u = (np.array(runs[flag]) for flag in (True, False))
            warm = float(np.median(p[:, 2]))

            def span(col: np.ndarray) -> str:
                ms = 1e3 * col
                return f"{np.median(ms):.3f} [{ms.min():.3f}–{ms.max():.3f}]"

            print(
                f"{kind + name:22s} {span(p[:, 0]):>22s} {int(np.median(p[:, 1])):>4d} "
                f"{span(u[:, 0]):>22s} {int(np.median(u[:, 1])):>5d} {1e3 * warm:>8.3f} "
                f"{float(np.median(p[:, 0])) / warm:>10.2f}"
            )


if __name__ == "__main__":
    with threadpool_limits(limits=1):
        main()
