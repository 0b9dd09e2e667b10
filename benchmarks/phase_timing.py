"""Thread CPU and wall time of both phases of a controller with a feedback/preparation split.

:class:`PhaseTimed` delegates to a controller and records, per step, the thread CPU time of
``step`` (the feedback phase: measurement to voltage) and the wall and thread CPU time of
``prepare_next`` (the preparation phase after the voltage is applied, when the closed loop
runs with ``advance=True``). The sum of a step's feedback and the preparation that follows
it is what one control period must hold. Used by ``bench_lmpc.py`` and ``bench_nmpc.py``.

Paced runs (``pace_s``): the closed loop runs as fast as it can, so the next step follows a
returned one after the plant's step only (≈ 1 ms of wall time), not after a control period.
A controller with work left running after its step returns (IPOPT's solver thread finishing
an abandoned call) then meets it far sooner than on a robot. With ``pace_s`` the wrapper
sleeps before each step until its period starts (``pace_s`` after the previous one, counted
from step 0), outside the timed call, as a real-time loop would.

Two causes of a slow step that are not the controller's work are recorded per step too: the
time the step's thread spent runnable but waiting for a CPU (the run-queue wait of
``/proc/thread-self/schedstat``, Linux; NaN elsewhere), and the time Python's cyclic garbage
collector ran inside the step (``gc.callbacks``) with the oldest generation it collected;
beside them the step thread's involuntary context switches and minor page faults
(``getrusage(RUSAGE_THREAD)``, Linux). On this kernel (no IRQ time accounting) interrupts
served during a step count as its thread's CPU time; hypervisor steal does not.

IPOPT's solver thread (:class:`WaitProbe`, issue 11): per step, the wall and thread CPU time
from the moment the step's thread resumed after its last wait for the solver thread to the
step's return ("after the wait": what ``IPOPT_AFTER_WAIT_S`` in ``nmpc/solve_chain.py`` must
cover), how late it resumed after a wait that timed out (the wake-up), and every ``stats()``
read of the solver's buffer (thread CPU, page faults, on which thread). It wraps the thread's
methods on the instance, so it measures main's tree (statistics read in ``_take`` on the step's
thread) and this branch's alike.
"""

from __future__ import annotations

import gc
import resource
import threading
import time
from dataclasses import dataclass, field

import numpy as np

GOAL_S = {"LMPC": 1e-3, "NMPC-RTI": 2.5e-3}
"""Issue 11's goals: the max over every step including step 0, per controller [s]."""

_SCHEDSTAT = "/proc/thread-self/schedstat"
_RUSAGE_THREAD = getattr(resource, "RUSAGE_THREAD", None)


def _switches_and_faults() -> tuple[int, int]:
    """The calling thread's involuntary context switches and minor faults so far."""
    if _RUSAGE_THREAD is None:
        return 0, 0
    usage = resource.getrusage(_RUSAGE_THREAD)
    return usage.ru_nivcsw, usage.ru_minflt


def run_queue_wait_s() -> float:
    """The calling thread's total run-queue wait so far [s] (NaN where the kernel has none)."""
    try:
        with open(_SCHEDSTAT, "rb") as f:
            return int(f.read().split()[1]) * 1e-9
    except (OSError, IndexError, ValueError):
        return float("nan")


class _GCClock:
    """Thread CPU time of the cyclic collector's runs and the oldest generation collected."""

    def __init__(self) -> None:
        self.total_s, self.generation, self._start = 0.0, -1, 0.0

    def __call__(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._start = time.thread_time()
        else:
            self.total_s += time.thread_time() - self._start
            self.generation = max(self.generation, int(info.get("generation", -1)))


@dataclass
class WaitRecord:
    """What :class:`WaitProbe` measured over a run (lists per step / per ``stats()`` read)."""

    after_wall_s: list[float] = field(default_factory=list)  # resume to the step's return
    after_cpu_s: list[float] = field(default_factory=list)
    outcome: list[str] = field(default_factory=list)  # "returned", "abandoned", "busy", "none"
    wake_late_s: list[float] = field(default_factory=list)  # resume − deadline, timed-out waits
    stats_cpu_s: list[float] = field(default_factory=list)
    stats_faults: list[int] = field(default_factory=list)
    stats_on_step_thread: list[bool] = field(default_factory=list)


class _StatsProbe:
    """Stands in for the solver thread's CasADi buffer: times its ``stats()`` reads."""

    def __init__(self, buffer, record: WaitRecord, step_thread: int) -> None:
        self._buffer, self._record, self._step_thread = buffer, record, step_thread

    def stats(self):
        faults, cpu = _switches_and_faults()[1], time.thread_time()
        out = self._buffer.stats()
        rec = self._record
        rec.stats_cpu_s.append(time.thread_time() - cpu)
        rec.stats_faults.append(_switches_and_faults()[1] - faults)
        rec.stats_on_step_thread.append(threading.get_ident() == self._step_thread)
        return out


class WaitProbe:
    """Instruments an NMPC's IPOPT solver thread (module docstring); inactive without one."""

    def __init__(self, controller) -> None:
        self.record = WaitRecord()
        thread = getattr(getattr(controller, "_chain", None), "thread", None)
        self.active = thread is not None
        self._mark: tuple[float, float] | None = None
        self._outcome = "none"
        self._depth = 0
        self._stats: _StatsProbe | None = None
        if not self.active:
            return
        self._stats = _StatsProbe(thread._buffer, self.record, threading.get_ident())
        thread._buffer = self._stats
        take = thread._take

        def timed_take():
            if self._depth and self._mark is None:
                self._mark = (time.perf_counter(), time.thread_time())
            return take()

        thread._take = timed_take
        # The deadline of a wait: solve's wait_until (main: keyword), result's wait_until (its
        # first argument), wait's until (its first argument).
        if hasattr(thread, "result"):
            thread.result = self._wrap(thread.result, "wait_until", 0)
        thread.solve = self._wrap(thread.solve, "wait_until", None)
        thread.wait = self._wrap(thread.wait, "until", 0)

    def _wrap(self, method, deadline_arg: str, position: int | None):
        def wrapped(*args, **kwargs):
            self._depth += 1
            outer = self._depth == 1
            if outer:
                self._mark = None
            try:
                out = method(*args, **kwargs)
            finally:
                self._depth -= 1
            if not outer:
                return out
            now = (time.perf_counter(), time.thread_time())
            if self._mark is None:
                self._mark = now
            if out is None or out is False:  # timed out: abandoned or busy
                self._outcome = "busy" if method.__name__ == "wait" else "abandoned"
                deadline = kwargs.get(deadline_arg)
                if deadline is None and position is not None and len(args) > position:
                    deadline = args[position]
                if deadline is not None:
                    self.record.wake_late_s.append(self._mark[0] - deadline)
            elif method.__name__ != "wait":
                self._outcome = "returned"
            return out

        wrapped.__name__ = method.__name__
        return wrapped

    def begin_step(self) -> None:
        self._mark, self._outcome = None, "none"

    def end_step(self) -> None:
        """After the step returned: its time after its last wait (NaN: it waited for none)."""
        if not self.active:
            return
        rec = self.record
        if self._mark is None:
            rec.after_wall_s.append(float("nan"))
            rec.after_cpu_s.append(float("nan"))
        else:
            rec.after_wall_s.append(time.perf_counter() - self._mark[0])
            rec.after_cpu_s.append(time.thread_time() - self._mark[1])
        rec.outcome.append(self._outcome)

    def clear(self) -> None:
        """A fresh record (per closed-loop run)."""
        self.record = WaitRecord()
        if self._stats is not None:
            self._stats._record = self.record


class PhaseTimed:
    """Delegating controller that times ``step`` and (if the inner has it) ``prepare_next``."""

    def __init__(self, inner, pace_s: float | None = None) -> None:
        self.inner = inner
        self.pace_s = pace_s
        self.sample_time_s = inner.sample_time_s
        self.horizon = inner.horizon
        self.name = type(inner).__name__
        self.probe = WaitProbe(inner)
        self.clear()
        if hasattr(inner, "prepare_next"):
            self.prepare_next = self._prepare_next

    def clear(self) -> None:
        self._period_start: float | None = None
        self.cpu_s: list[float] = []
        self.runq_s: list[float] = []  # run-queue wait of the step's thread in the step
        self.gc_s: list[float] = []  # collector CPU time inside the step
        self.gc_generation: list[int] = []  # oldest generation collected in it, -1: none
        self.preempted: list[int] = []  # involuntary context switches in the step
        self.faults: list[int] = []  # minor page faults in the step
        self.prep_cpu_s: list[float] = []
        self.prep_wall_s: list[float] = []
        self.prep_iterations: list[int] = []
        self.probe.clear()

    def reset(self) -> None:
        self.inner.reset()

    def prepare(self, preview, measurement=None):
        prepare = getattr(self.inner, "prepare", None)
        return None if prepare is None else prepare(preview, measurement)

    def step(self, time_s, measurement, preview):
        if self.pace_s is not None:
            self._pace()
        self.probe.begin_step()
        clock = _GCClock()
        gc.callbacks.append(clock)
        runq, (switches, faults) = run_queue_wait_s(), _switches_and_faults()
        start = time.thread_time()
        try:
            result = self.inner.step(time_s, measurement, preview)
        finally:
            self.cpu_s.append(time.thread_time() - start)
            self.probe.end_step()
            self.runq_s.append(run_queue_wait_s() - runq)
            switches_after, faults_after = _switches_and_faults()
            self.preempted.append(switches_after - switches)
            self.faults.append(faults_after - faults)
            gc.callbacks.remove(clock)
            self.gc_s.append(clock.total_s)
            self.gc_generation.append(clock.generation)
        return result

    def _pace(self) -> None:
        """Sleep until this step's period starts (the first step: now)."""
        now = time.perf_counter()
        if self._period_start is None or not self.cpu_s:
            self._period_start = now
            return
        self._period_start += self.pace_s
        if self._period_start > now:
            time.sleep(self._period_start - now)
        else:
            self._period_start = now  # late: the next period counts from here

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
    feedback_runq: np.ndarray | None = None
    feedback_gc: np.ndarray | None = None
    feedback_gc_generation: np.ndarray | None = None
    feedback_preempted: np.ndarray | None = None
    feedback_faults: np.ndarray | None = None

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
        np.asarray(timed.runq_s, dtype=float),
        np.asarray(timed.gc_s, dtype=float),
        np.asarray(timed.gc_generation, dtype=int),
        np.asarray(timed.preempted, dtype=int),
        np.asarray(timed.faults, dtype=int),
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
            f"{its} it., {before}{interference(p, k)}"
        )
    return out


def interference(p: PhaseTimes, k: int) -> str:
    """Step k's run-queue wait and garbage collection, as text ("" when it had neither)."""
    text = ""
    if p.feedback_runq is not None and p.feedback_runq[k] > 0:
        text += f"; waited for a CPU {1e3 * p.feedback_runq[k]:.3f} ms"
    if p.feedback_preempted is not None and p.feedback_preempted[k] > 0:
        text += f"; preempted {p.feedback_preempted[k]}×"
    if p.feedback_faults is not None and p.feedback_faults[k] > 0:
        text += f"; {p.feedback_faults[k]} page faults"
    if p.feedback_gc is not None and p.feedback_gc_generation[k] >= 0:
        gen = p.feedback_gc_generation[k]
        text += f"; GC (generation {gen}) {1e3 * p.feedback_gc[k]:.3f} ms"
    return text


def gc_summary(phases: list[PhaseTimes]) -> str:
    """Steps with a collection inside, the generations and the collector's CPU time in them."""
    gens = np.concatenate([p.feedback_gc_generation for p in phases])
    gcs = np.concatenate([p.feedback_gc for p in phases])
    hit = gens >= 0
    if not hit.any():
        return f"GC inside a step: none in {gens.size} steps"
    return (
        f"GC inside a step: {int(hit.sum())} of {gens.size} steps (generation 2 in "
        f"{int(np.sum(gens == 2))}), collector CPU max {1e3 * gcs.max():.3f} ms"
    )


def verdict(label: str, goal_s: float, wall_max_s: float, cpu_max_s: float) -> str:
    """One line: the max over every step incl. step 0, wall and CPU, against the goal."""
    ms = 1e3

    def word(t: float) -> str:
        return "met" if t <= goal_s else "NOT met"

    return (
        f"goal {label} max incl. step 0 <= {ms * goal_s:g} ms: wall {ms * wall_max_s:.3f} ms "
        f"({word(wall_max_s)}), thread CPU {ms * cpu_max_s:.3f} ms ({word(cpu_max_s)})"
    )


def _spread(values_s: np.ndarray) -> str:
    """median / p99 / p99.9 / max of times [s], in ms."""
    if values_s.size == 0:
        return "none"
    q = np.percentile(values_s, [50, 99, 99.9]) * 1e3
    return f"{q[0]:.3f} / {q[1]:.3f} / {q[2]:.3f} / {1e3 * values_s.max():.3f} ms"


def after_wait_lines(record: WaitRecord, records: list[WaitRecord] | None = None) -> list[str]:
    """The work after the step's wait for IPOPT's solver thread, its wake-up and the
    statistics reads, as text (``records``: several runs pooled instead of ``record``)."""
    runs = [record] if records is None else records
    wall = np.concatenate([np.asarray(r.after_wall_s) for r in runs])
    cpu = np.concatenate([np.asarray(r.after_cpu_s) for r in runs])
    outcome = np.concatenate([np.asarray(r.outcome, dtype=object) for r in runs])
    late = np.concatenate([np.asarray(r.wake_late_s) for r in runs])
    lines = []
    for kind in ("returned", "abandoned", "busy"):
        hit = outcome == kind
        if hit.any():
            lines.append(
                f"after the wait, {kind} ({int(hit.sum())} steps), med/p99/p99.9/max: CPU "
                f"{_spread(cpu[hit])}, wall {_spread(wall[hit])}"
            )
    every = np.isfinite(cpu)
    lines.append(
        f"after the wait, every step ({int(every.sum())}): CPU {_spread(cpu[every])}, wall "
        f"{_spread(wall[every])}; wake-up after a timed-out wait ({late.size}): "
        f"{_spread(late)}"
    )
    scpu = np.concatenate([np.asarray(r.stats_cpu_s) for r in runs])
    faults = np.concatenate([np.asarray(r.stats_faults, dtype=int) for r in runs])
    on_step = np.concatenate([np.asarray(r.stats_on_step_thread, dtype=bool) for r in runs])
    for where, hit in (("the step's thread", on_step), ("the solver thread", ~on_step)):
        if hit.any():
            lines.append(
                f"stats() read on {where}: {int(hit.sum())} reads, CPU {_spread(scpu[hit])}, "
                f"page faults max {int(faults[hit].max())}"
            )
    if not on_step.size:
        lines.append("stats() read: never")
    return lines
