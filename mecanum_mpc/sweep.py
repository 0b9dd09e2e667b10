"""Monte-Carlo robustness sweeps: many closed loops over mismatch × scenarios × controllers.

Each run is a :class:`~mecanum_mpc.benchmark.RunSpec` (small, frozen, picklable) and is run by
:func:`run_case`, a module-level function: on a local ``ProcessPoolExecutor`` by default, on a
Dask cluster (``run_sweep(cases, distributed.Client(address))``, which reports workers that die)
or through any ``concurrent.futures.Executor``. Multi-threaded workers are safe: CasADi graph
construction holds one process-wide lock (:mod:`mecanum_mpc.casadi_lock`). Results come back
as :class:`CaseResult` records of scalars, not logs, so that thousands of runs stay cheap to
ship.

What a sweep reports per controller, its table and its CSV rows:
:mod:`mecanum_mpc.sweep_summary`.
"""

from __future__ import annotations

import dataclasses
import gc
import itertools
import math
import sys
import uuid
import warnings
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from mecanum_mpc.benchmark import PlantOptions, RunSpec, controller_label, run_one, wheel_count
from mecanum_mpc.casadi_lock import casadi_construction
from mecanum_mpc.controllers.qp_solver import QPSolver
from mecanum_mpc.controllers.registry import ControllerKind, ControllerOptions
from mecanum_mpc.controllers.tuning import OFFLINE_STEP_BUDGET_S, ConstraintSettings, TrackingMode
from mecanum_mpc.faults import FaultKind
from mecanum_mpc.floor import FloorMap
from mecanum_mpc.imu import IMUConfig
from mecanum_mpc.localisation import LocalisationConfig
from mecanum_mpc.metrics import VOLTAGE_RATIO_TOLERANCE
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.platform import Platform

if TYPE_CHECKING:
    from distributed import Client as DaskClient

# A run counts as violating the friction limit when its between-sample demanded effort exceeds
# 1 by more than the simulator's peak-detection accuracy (2 %, see the simulator tests).
FRICTION_VIOLATION_TOLERANCE = 0.02


@dataclass(frozen=True)
class SweepGrid:
    """A full-factorial sweep: every combination of the listed values.

    Attributes
    ----------
    scenarios, controllers : what to run
    payloads_kg : extra payload of the true robot [kg]
    friction_coefficients : the true floor's μ [-] (the controllers believe the nominal 0.8)
    load_torques_nm : constant load torques at the wheels [N·m], each one per wheel (n), or
        None for none (the default: one case without load torque, on any platform)
    friction_margins : the MPCs' friction bound is 1 − margin [-]
    offset_free : run each controller plain (False) and/or behind the load-torque Kalman
        filter (True, :class:`~mecanum_mpc.controllers.offset_free.OffsetFreeController`)
    adaptive_traction : run each MPC with its fixed friction bound (False) and/or with the
        bound from the traction estimator (True); the PI baseline always without
    floor : the true floor map of every run, None = uniform (``friction_coefficients`` then
        give its μ outside the patches; None in that list keeps the floor's own)
    imu : the robot carries this IMU in every run (None = none)
    seeds : noise seeds (with ``noise``)
    noise : encoder-like speed and current noise on
    horizon, sample_time_s : MPC horizon [-] and control period [s]
    duration_s : simulated time per run [s], None = each scenario's own
    faults : plant faults injected in every run (:class:`~mecanum_mpc.benchmark.PlantOptions`)
    localisation : the robot's localisation sensor in every run (a pose estimator then runs
        beside each controller), None = none
    step_budget_s : the MPCs' step budget [s], None = ``OFFLINE_STEP_BUDGET_S`` (a sweep is an
        offline study: its results must not depend on the machine's load; the
        ``solver-stall`` fault sets it far too small)
    params : the platform of every run, nominal (controllers' model and plant; the mismatch
        comes on top): the paper's ``PlatformParams()`` by default, or any ``Platform``
    track : what every MPC tracks (``--track``): VELOCITY (default) or POSE (nmpc and
        nmpc-rti only: ValueError for a grid with other controllers)
    advance : every run's closed loop prepares each next step after its voltage is applied
        (``--advance``, :attr:`~mecanum_mpc.benchmark.RunSpec.advance`); off by default
    qp_solver : the LMPC's and the RTI's QP solver (``--qp-solver``): OSQP (default) or DAQP
    """

    scenarios: tuple[str, ...] = ("paper_step",)
    controllers: tuple[ControllerKind, ...] = (ControllerKind.PI, ControllerKind.LMPC)
    payloads_kg: tuple[float, ...] = (0.0,)
    friction_coefficients: tuple[float, ...] = (0.8,)
    load_torques_nm: tuple[tuple[float, ...] | None, ...] = (None,)
    friction_margins: tuple[float, ...] = (0.0,)
    offset_free: tuple[bool, ...] = (False,)
    adaptive_traction: tuple[bool, ...] = (False,)
    floor: FloorMap | None = None
    imu: IMUConfig | None = None
    seeds: tuple[int, ...] = (0,)
    noise: bool = False
    horizon: int = 25
    sample_time_s: float = 0.01
    duration_s: float | None = None
    faults: tuple[FaultKind, ...] = ()
    localisation: LocalisationConfig | None = None
    step_budget_s: float | None = None
    params: PlatformParams | Platform = field(default_factory=PlatformParams)
    track: TrackingMode = TrackingMode.VELOCITY
    advance: bool = False
    qp_solver: QPSolver = QPSolver.OSQP

    def __post_init__(self) -> None:
        pose_capable = (ControllerKind.LMPC, ControllerKind.NMPC, ControllerKind.NMPC_RTI)
        if self.track is TrackingMode.POSE and any(k not in pose_capable for k in self.controllers):
            others = ", ".join(k.value for k in self.controllers if k not in pose_capable)
            raise ValueError(
                f"--track pose is supported by lmpc, nmpc and nmpc-rti, not {others} (the pi "
                "baseline has no pose mode)"
            )
        for name in (f.name for f in dataclasses.fields(self)):
            value = getattr(self, name)
            if isinstance(value, tuple) and not value and name != "faults":
                raise ValueError(f"SweepGrid.{name} must list at least one value")
        n = wheel_count(self.params)
        for load in self.load_torques_nm:
            # Here, not in a worker after the sweep has started.
            if load is not None and len(load) != n:
                raise ValueError(
                    f"SweepGrid.load_torques_nm must hold {n} values per case, one per wheel, "
                    f"got {tuple(load)!r}"
                )

    def cases(self) -> list[RunSpec]:
        """Every combination as a RunSpec (scenario-major order, reproducible); the PI
        baseline, which has no friction constraint and takes no load estimate, only at the
        first friction margin and the first ``offset_free`` value."""
        combos = itertools.product(
            self.scenarios,
            self.controllers,
            self.payloads_kg,
            self.friction_coefficients,
            self.load_torques_nm,
            self.friction_margins,
            self.offset_free,
            self.adaptive_traction,
            self.seeds,
        )
        return [
            RunSpec(
                scenario=scenario,
                controller=kind,
                options=ControllerOptions(
                    sample_time_s=self.sample_time_s,
                    horizon=self.horizon,
                    constraints=ConstraintSettings(friction_margin=margin),
                    offset_free=bool(free),
                    adaptive_traction=bool(adapt) and kind is not ControllerKind.PI,
                    # None: an offline study, whose results must not depend on how loaded
                    # the machine is (the solver-stall fault sets a small budget).
                    step_budget_s=(
                        OFFLINE_STEP_BUDGET_S if self.step_budget_s is None else self.step_budget_s
                    ),
                    track=self.track,
                    qp_solver=self.qp_solver,
                ),
                plant=PlantOptions(
                    payload_kg=payload,
                    friction_coefficient=mu,
                    load_torque_nm=None if load is None else tuple(load),
                    noise=self.noise,
                    seed=seed,
                    faults=self.faults,
                    localisation=self.localisation,
                    floor=self.floor,
                    imu=self.imu,
                ),
                duration_s=self.duration_s,
                params=self.params,
                advance=self.advance,
            )
            for scenario, kind, payload, mu, load, margin, free, adapt, seed in combos
            # The PI baseline has no friction constraint and no disturbance input: run it once.
            if not (
                kind is ControllerKind.PI
                and (
                    margin != self.friction_margins[0]
                    or free != self.offset_free[0]
                    or adapt != self.adaptive_traction[0]
                )
            )
        ]


def random_cases(
    base: SweepGrid,
    n_samples: int,
    *,
    payload_range_kg: tuple[float, float] = (0.0, 10.0),
    friction_range: tuple[float, float] = (0.4, 0.9),
    load_torque_range_nm: tuple[float, float] = (-0.3, 0.3),
    seed: int = 0,
) -> list[RunSpec]:
    """``n_samples`` random mismatches (uniform in the ranges), each run with every scenario ×
    controller × friction margin of ``base``; the same ``seed`` gives the same cases."""
    if n_samples < 1:
        raise ValueError(f"n_samples must be >= 1, got {n_samples!r}")
    rng = np.random.default_rng(seed)
    cases: list[RunSpec] = []
    for k in range(n_samples):
        grid = dataclasses.replace(
            base,
            payloads_kg=(float(rng.uniform(*payload_range_kg)),),
            friction_coefficients=(float(rng.uniform(*friction_range)),),
            load_torques_nm=(
                tuple(
                    float(v) for v in rng.uniform(*load_torque_range_nm, wheel_count(base.params))
                ),
            ),
            seeds=(seed * 100_003 + k,),
        )
        cases.extend(grid.cases())
    return cases


@dataclass(frozen=True)
class CaseResult:
    """The scalars a sweep keeps of one run.

    Attributes
    ----------
    spec : the run
    rms_velocity_error : (v_x, v_y, ω_R) RMS errors [m/s, m/s, rad/s]
    tracking_error : √(mean over time of |e_v|²) of the planar velocity error [m/s]
    peak_voltage_ratio : max applied |u_n|/U_max [-]
    peak_friction_effort : max between-sample demanded |u_m| [-]
    peak_slip_m_s : max slip velocity [m/s]
    steps_slipping : intervals with slip above the metrics' threshold
    fallback_count : steps whose voltages came from a fallback
    peak_planned_voltage_ratio : max |planned u_n|/U_max, before any guard or clip [-]
    steps_clipped : intervals in which the driver clipped some wheel
    final_position_drift_m, peak_path_error_m : pose errors (ClosedLoopMetrics) [m]
    peak_estimate_error_m : the pose estimator's peak position error [m], None without one
    """

    spec: RunSpec
    rms_velocity_error: tuple[float, float, float]
    tracking_error: float
    peak_voltage_ratio: float
    peak_friction_effort: float
    peak_slip_m_s: float
    steps_slipping: int
    fallback_count: int
    peak_planned_voltage_ratio: float = 0.0
    steps_clipped: int = 0
    final_position_drift_m: float = math.nan
    peak_path_error_m: float = math.nan
    peak_estimate_error_m: float | None = None

    @property
    def label(self) -> str:
        """The controller as the tables name it: ``lmpc``, ``lmpc+offset-free``."""
        return controller_label(self.spec)

    @property
    def voltage_violation(self) -> bool:
        """The controller planned a voltage above U_max, or the driver had to clip one (the
        applied voltage is clipped, so it cannot show this)."""
        return self.peak_planned_voltage_ratio > VOLTAGE_RATIO_TOLERANCE or self.steps_clipped > 0

    @property
    def friction_violation(self) -> bool:
        """The between-sample friction effort exceeded 1 (beyond detection accuracy)."""
        return self.peak_friction_effort > 1.0 + FRICTION_VIOLATION_TOLERANCE

    @property
    def slipped(self) -> bool:
        """Some wheel slipped above the metrics' threshold."""
        return self.steps_slipping > 0


def by_controller_and_margin(result: CaseResult) -> str:
    """Group key for :func:`summarize`: the controller, and its friction margin when > 0."""
    margin = result.spec.options.constraints.friction_margin
    return result.label if margin == 0.0 else f"{result.label}, margin {margin:g}"


def run_case(spec: RunSpec) -> CaseResult:
    """Run one sweep case (module level, so process pools and Dask workers can call it).

    The whole case holds the CasADi lock: freeing CasADi objects (the case's controller and
    plant, when it ends) races with graph construction in another thread just as construction
    does, so on a multi-threaded worker the cases of one process run one at a time.
    """
    with casadi_construction():
        m = run_one(spec).metrics
        gc.collect()  # reference cycles holding CasADi objects are freed here, under the lock
    rms = tuple(float(v) for v in m.rms_velocity_error)
    return CaseResult(
        spec=spec,
        rms_velocity_error=rms,
        tracking_error=math.hypot(rms[0], rms[1]),
        peak_voltage_ratio=float(m.peak_voltage_ratio),
        peak_friction_effort=float(m.peak_friction_effort),
        peak_slip_m_s=float(m.peak_slip_m_s),
        steps_slipping=int(m.steps_slipping),
        fallback_count=int(m.fallback_count),
        peak_planned_voltage_ratio=float(m.peak_planned_voltage_ratio),
        steps_clipped=int(m.steps_clipped),
        final_position_drift_m=float(m.final_position_drift_m),
        peak_path_error_m=float(m.peak_path_error_m),
        peak_estimate_error_m=(
            None if math.isnan(m.peak_estimate_error_m) else float(m.peak_estimate_error_m)
        ),
    )


def run_sweep(
    cases: Sequence[RunSpec],
    executor: Executor | DaskClient | None = None,
    *,
    max_workers: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    on_worker_lost: Callable[[WorkerLoss], None] | None = None,
) -> list[CaseResult]:
    """Run ``cases`` and return their results in order.

    Parameters
    ----------
    cases : the runs
    executor : ``None``: a local process pool of ``max_workers`` processes (default: all
        cores). A ``distributed.Client``: its cluster, with lost workers reported (below).
        Any other ``concurrent.futures.Executor`` (a thread pool, ``client.get_executor()``):
        used as it is, with no loss reporting. Threads are safe: CasADi construction holds
        :mod:`mecanum_mpc.casadi_lock`.
    progress : ``progress(done, total)`` is called as results arrive (in case order), for a
        progress bar
    on_worker_lost : called with a :class:`WorkerLoss` whenever a Dask worker dies during
        the sweep (Dask then reruns its runs elsewhere); ``None``: a ``RuntimeWarning``.

    Raises
    ------
    SweepWorkerError
        A local pool process died (the pool cannot go on), or Dask gave up on a run after it
        killed too many workers (``distributed.scheduler.allowed-failures``).
    """
    cases = list(cases)
    if _is_dask_client(executor):
        return _run_on_dask(cases, executor, on_worker_lost, progress)
    if executor is not None:
        return _collect(executor.map(run_case, cases), len(cases), progress)
    results: list[CaseResult] = []
    try:
        with ProcessPoolExecutor(max_workers=max_workers) as pool:
            return _collect(pool.map(run_case, cases), len(cases), progress, results)
    except BrokenProcessPool:
        raise SweepWorkerError(
            f"a worker process of the local pool died abruptly (a crash or out of memory) "
            f"after {len(results)} of {len(cases)} runs had come back; run {len(results)} "
            f"({_describe(cases[len(results)])}) was among those lost"
        ) from None


def _collect(
    results: Iterable[CaseResult],
    total: int,
    progress: Callable[[int, int], None] | None,
    out: list[CaseResult] | None = None,
) -> list[CaseResult]:
    """The results in order into ``out`` (so that a caller sees how far they got)."""
    out = [] if out is None else out
    for result in results:
        out.append(result)
        if progress is not None:
            progress(len(out), total)
    return out


class SweepWorkerError(RuntimeError):
    """A worker died during a sweep and the sweep could not finish (see :func:`run_sweep`)."""


@dataclass(frozen=True)
class WorkerLoss:
    """A Dask worker that died during a sweep.

    Attributes
    ----------
    worker : its address
    runs : indices (into the sweep's cases) of the runs it was running or held results of;
        Dask reruns them on the remaining workers
    """

    worker: str
    runs: tuple[int, ...]

    def message(self, cases: Sequence[RunSpec]) -> str:
        """One line for the user."""
        what = ", ".join(f"{k} ({_describe(cases[k])})" for k in self.runs[:3])
        more = f" and {len(self.runs) - 3} more" if len(self.runs) > 3 else ""
        runs = f"; Dask reruns run {what}{more}" if self.runs else "; none of its runs was lost"
        return f"Dask worker {self.worker} died{runs}"


def _describe(spec: RunSpec) -> str:
    return f"{controller_label(spec)} on {spec.scenario}"


def _is_dask_client(executor: object) -> bool:
    if executor is None or "distributed" not in sys.modules:
        return False
    from distributed import Client

    return isinstance(executor, Client)


def _run_on_dask(
    cases: list[RunSpec],
    client: DaskClient,
    on_worker_lost: Callable[[WorkerLoss], None] | None,
    progress: Callable[[int, int], None] | None,
) -> list[CaseResult]:
    """The cases as Dask tasks under keys of our own, so that the scheduler's
    ``remove-worker`` events (topic ``all``) say which runs a dead worker took with it."""
    from distributed.scheduler import KilledWorker

    prefix = f"mecanum-run-{uuid.uuid4().hex[:12]}-"
    keys = [f"{prefix}{k}" for k in range(len(cases))]

    def report(loss: WorkerLoss) -> None:
        if on_worker_lost is not None:
            on_worker_lost(loss)
        else:
            warnings.warn(loss.message(cases), RuntimeWarning, stacklevel=2)

    def on_event(event: tuple[float, object]) -> None:
        msg = event[1]
        if not isinstance(msg, dict) or msg.get("action") != "remove-worker":
            return
        if msg.get("expected"):  # retired or scaled down on purpose: not a loss
            return
        lost = set(msg.get("processing-tasks", ())) | set(msg.get("lost-computed-tasks", ()))
        runs = sorted(int(str(key)[len(prefix) :]) for key in lost if str(key).startswith(prefix))
        report(WorkerLoss(str(msg.get("worker", "?")), tuple(runs)))

    client.subscribe_topic("all", on_event)
    try:
        futures = client.map(run_case, cases, key=keys, pure=False)
        try:
            return _collect((f.result() for f in futures), len(cases), progress)
        except KilledWorker as exc:
            raise SweepWorkerError(
                f"Dask gave up on a run after the workers running it died: {exc}"
            ) from None
    finally:
        client.unsubscribe_topic("all")
