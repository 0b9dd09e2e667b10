"""Step 0 of a prepared controller when the robot is not where it was expected (issue 11).

In a closed loop (``run_closed_loop``) the controller is prepared from the measurement the
robot stands at, so step 0 meets exactly the prepared problem and takes the prepared solve.
This probe times the other case: ``prepare`` at rest, then step 0 with a measurement that
differs by sensor noise (the simulator's noisy sensor levels: encoder σ = 0.3 rad/s, current
σ = 0.02 A, as in the tests of the noisy plant), so that step 0 must solve, warm-started from
the prepared plan. Each trial resets the controller; the first trial is dropped (first pass
through the code after a construction). Reported per controller: the step-0 wall time and
thread CPU time, its iterations, and the time ``prepare`` took (before the clock starts).

Used by ``bench_lmpc.py`` and ``bench_nmpc.py``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from mecanum_mpc.signals import Measurement

SPEED_NOISE_RAD_S = 0.3
CURRENT_NOISE_A = 0.02


@dataclass(frozen=True)
class Step0Probe:
    """Step-0 times [s] and iterations over the trials, and the ``prepare`` times [s]."""

    step_s: np.ndarray
    cpu_s: np.ndarray
    iterations: np.ndarray
    prepare_s: np.ndarray

    def summary(self, warm_median_s: float | None = None) -> str:
        """One line: medians and maxima in ms, and the ratio to a warm step's median."""
        ms = 1e3
        text = (
            f"step 0 prepared at rest, measured with noise ({self.step_s.size} trials): "
            f"median {ms * np.median(self.step_s):.3f} max {ms * self.step_s.max():.3f} ms "
            f"(cpu median {ms * np.median(self.cpu_s):.3f} max {ms * self.cpu_s.max():.3f}), "
            f"iterations {int(np.median(self.iterations))}–{int(self.iterations.max())}; "
            f"prepare {ms * np.median(self.prepare_s):.2f} ms median"
        )
        if warm_median_s:
            text += f"; step 0 / warm median {np.median(self.step_s) / warm_median_s:.2f}"
        return text


def probe_step0(controller, references, *, trials: int = 6, seed: int = 0) -> Step0Probe:
    """Prepare at rest and time step 0 with a noisy measurement, ``trials`` times per
    reference (``references``: sampled references with ``preview``)."""
    rng = np.random.default_rng(seed)
    n = controller.model.n_wheels
    steps, cpus, iters, preps = [], [], [], []
    for reference in references:
        for trial in range(trials + 1):
            controller.reset()
            preview = reference.preview(0, controller.horizon)
            start = time.perf_counter()
            controller.prepare(preview)
            prepare_s = time.perf_counter() - start
            measurement = Measurement(
                motor_speeds=rng.normal(0.0, SPEED_NOISE_RAD_S, n),
                currents=rng.normal(0.0, CURRENT_NOISE_A, n),
            )
            cpu = time.thread_time()
            result = controller.step(0.0, measurement, preview)
            cpu = time.thread_time() - cpu
            if trial == 0:
                continue
            steps.append(result.step_time_s)
            cpus.append(cpu)
            iters.append(result.iterations)
            preps.append(prepare_s)
    return Step0Probe(np.array(steps), np.array(cpus), np.array(iters), np.array(preps))
