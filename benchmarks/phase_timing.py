"""Thread CPU and wall time of both phases of a controller with a feedback/preparation split.

:class:`PhaseTimed` delegates to a controller and records, per step, the thread CPU time of
``step`` (the feedback phase: measurement to voltage) and the wall and thread CPU time of
``prepare_next`` (the preparation phase after the voltage is applied, when the closed loop
runs with ``advance=True``). The sum of a step's feedback and the preparation that follows
it is what one control period must hold. Used by ``bench_lmpc.py`` and ``bench_nmpc.py``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

GOAL_S = {"LMPC": 1e-3, "NMPC-RTI": 2.5e-3}
"""Issue 11's goals: the max over every step including step 0, per controller [s]."""


class PhaseTimed:
    """Delegating controller that times ``step`` and (if the inner has it) ``prepare_next``."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self.sample_time_s = inner.sample_time_s
        self.horizon = inner.horizon
        self.name = type(inner).__name__
        self.clear()
        if hasattr(inner, "prepare_next"):
            self.prepare_next = self._prepare_next

    def clear(self) -> None:
        self.cpu_s: list[float] = []
        self.prep_cpu_s: list[float] = []
        self.prep_wall_s: list[float] = []
        self.prep_iterations: list[int] = []

    def reset(self) -> None:
        self.inner.reset()

    def prepare(self, preview, measurement=None):
        prepare = getattr(self.inner, "prepare", None)
        return None if prepare is None else prepare(preview, measurement)

    def step(self, time_s, measurement, preview):
        start = time.thread_time()
        result = self.inner.step(time_s, measurement, preview)
        self.cpu_s.append(time.thread_time() - start)
        return result

    def _prepare_next(self, result, preview):
        wall, cpu = time.perf_counter(), time.thread_time()
        out = self.inner.prepare_next(result, preview)
        self.prep_cpu_s.append(time.thread_time() - cpu)
        self.prep_wall_s.append(time.perf_counter() - wall)
        self.prep_iterations.append(-1 if out is None else int(out.iterations))
        return out


@dataclass(frozen=True)
class PhaseTimes:
    """Per-step times of one run [s]: feedback wall (the log's step time) and CPU, and the
    preparation after each step (zeros without a split; K − 1 of them: none after the last)."""

    feedback_wall: np.ndarray
    feedback_cpu: np.ndarray
    prepare_wall: np.ndarray
    prepare_cpu: np.ndarray
    prepare_iterations: np.ndarray
    feedback_iterations: np.ndarray | None = None

    @property
    def period_wall(self) -> np.ndarray:
        """Feedback of step k plus the preparation after it [s] (what a period must hold)."""
        out = self.feedback_wall.copy()
        out[: self.prepare_wall.size] += self.prepare_wall
        return out

    @property
    def period_cpu(self) -> np.ndarray:
        out = self.feedback_cpu.copy()
        out[: self.prepare_cpu.size] += self.prepare_cpu
        return out


def collect(
    timed: PhaseTimed, step_time_s: np.ndarray, iterations: np.ndarray | None = None
) -> PhaseTimes:
    """The phases of the run just made with ``timed`` (its log's ``step_time_s`` and, for
    :func:`slowest`, its ``iterations``)."""
    return PhaseTimes(
        np.asarray(step_time_s, dtype=float),
        np.asarray(timed.cpu_s, dtype=float),
        np.asarray(timed.prep_wall_s, dtype=float),
        np.asarray(timed.prep_cpu_s, dtype=float),
        np.asarray(timed.prep_iterations, dtype=int),
        None if iterations is None else np.asarray(iterations, dtype=int),
    )


def slowest(phases: list[PhaseTimes], names: list[str], count: int = 3) -> list[str]:
    """The ``count`` slowest feedback steps by thread CPU over the runs, one line each: where,
    CPU and wall time, solver iterations, and whether the preparation after the step before
    prepared it (its iterations and wall time; "not prepared": the step was a plain one,
    after a preparation that returned nothing, e.g. stopped by the budget or not accurate)."""
    rows = [
        (float(p.feedback_cpu[k]), name, k, p)
        for name, p in zip(names, phases, strict=True)
        for k in range(p.feedback_cpu.size)
    ]
    rows.sort(key=lambda row: -row[0])
    out = []
    for cpu, name, k, p in rows[:count]:
        its = "?" if p.feedback_iterations is None else str(int(p.feedback_iterations[k]))
        if k == 0:
            before = "step 0 (prepared before the clock)"
        elif p.prepare_iterations.size >= k:
            pit = int(p.prepare_iterations[k - 1])
            before = (
                "not prepared"
                if pit < 0
                else f"prepared ({pit} it., {1e3 * p.prepare_wall[k - 1]:.3f} ms wall)"
            )
        else:
            before = "no split"
        out.append(
            f"{name} k={k}: cpu {1e3 * cpu:.3f} ms, wall {1e3 * p.feedback_wall[k]:.3f} ms, "
            f"{its} it., {before}"
        )
    return out


def verdict(label: str, goal_s: float, wall_max_s: float, cpu_max_s: float) -> str:
    """One line: the max over every step incl. step 0, wall and CPU, against the goal."""
    ms = 1e3

    def word(t: float) -> str:
        return "met" if t <= goal_s else "NOT met"

    return (
        f"goal {label} max incl. step 0 <= {ms * goal_s:g} ms: wall {ms * wall_max_s:.3f} ms "
        f"({word(wall_max_s)}), thread CPU {ms * cpu_max_s:.3f} ms ({word(cpu_max_s)})"
    )
