"""Closed-loop runs described by data: scenario × controller × plant, and their summary tables.

One :class:`RunSpec` says everything about a run (it is small, frozen and picklable, so a
process pool or a Dask cluster can run it); :func:`run_one` runs it; :func:`run_matrix` runs
scenarios × controllers in one process, so that their timings are comparable. The command
line (``mecanum-mpc run``, ``bench``, ``sweep``) and the scripts in ``benchmarks/`` use this
module and nothing else. The summary tables of the outcomes (their columns and labels) are
:mod:`mecanum_mpc.benchmark_tables`, whose names are re-exported here.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from threadpoolctl import threadpool_limits

from mecanum_mpc.benchmark_tables import (
    CONSOLE_COLUMNS,
    CONSOLE_LEGEND,
    CONSOLE_OMITTED,
    SUMMARY_COLUMNS,
    Column,
    controller_label,
    csv_table,
    markdown_table,
    platform_label,
    table_rows,
    text_table,
    wheel_count,
)
from mecanum_mpc.closed_loop import ClosedLoopLog, run_closed_loop
from mecanum_mpc.controllers.base import Controller, ControlResult
from mecanum_mpc.controllers.registry import ControllerKind, ControllerOptions, make_controller
from mecanum_mpc.faults import FaultKind, default_faults
from mecanum_mpc.floor import FloorMap
from mecanum_mpc.imu import IMUConfig
from mecanum_mpc.localisation import LocalisationConfig
from mecanum_mpc.metrics import ClosedLoopMetrics, compute_metrics
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.platform import Platform
from mecanum_mpc.pose_estimator import PoseEstimator
from mecanum_mpc.reference import EnvelopePolicy, generate_reference
from mecanum_mpc.scenario import load_scenario
from mecanum_mpc.signals import Measurement, ReferencePreview
from mecanum_mpc.simulator import PlantConfig, Simulator

# The tables' names moved to benchmark_tables; re-exported so that imports from here keep working.
__all__ = [
    "CONSOLE_COLUMNS",
    "CONSOLE_LEGEND",
    "CONSOLE_OMITTED",
    "NOISE_CURRENT_STD_A",
    "NOISE_SPEED_QUANTUM_RAD_S",
    "NOISE_SPEED_STD_RAD_S",
    "SUMMARY_COLUMNS",
    "Column",
    "CpuTimed",
    "PlantOptions",
    "PlatformLike",
    "RunOutcome",
    "RunSpec",
    "controller_label",
    "csv_table",
    "markdown_table",
    "platform_label",
    "run_matrix",
    "run_one",
    "table_rows",
    "text_table",
    "wheel_count",
]

PlatformLike = PlatformParams | Platform
"""What a run is built on: the paper's ``PlatformParams`` or any :class:`Platform`."""

# Measurement noise when a run asks for it: an encoder of 4096 counts/rev read at 10 ms gives
# a speed quantum of 2π/4096/0.01 ≈ 0.15 rad/s; 0.3 rad/s and 20 mA of white noise on top.
NOISE_SPEED_STD_RAD_S = 0.3
NOISE_SPEED_QUANTUM_RAD_S = 0.15
NOISE_CURRENT_STD_A = 0.02


@dataclass(frozen=True)
class PlantOptions:
    """How the simulated robot differs from the controller's model (all off by default).

    Attributes
    ----------
    payload_kg : extra mass at the centre [kg]
    friction_coefficient : the floor's true μ [-], None = the controller's; with ``floor``,
        the floor's μ outside its patches (patches and wheel overrides keep theirs)
    load_torque_nm : constant load torques M_w at the wheels [N·m]
        (one per wheel of the platform, n; None, the default, is none)
    noise : encoder-like speed noise and current noise (levels: module constants)
    delay : one-sample actuation delay
    seed : noise seed
    current_limit_a : driver current limit [A], None = none
    faults : injected plant faults (:func:`mecanum_mpc.faults.default_faults`: wheel 0, the
        dropout from the start, the others from mid-run); ``solver-stall`` is a controller
        setting (ControllerOptions.step_budget_s) and is refused here
    localisation : the robot's localisation sensor (``--localisation``:
        :meth:`LocalisationConfig.typical`), None = none; with one, a
        :class:`~mecanum_mpc.pose_estimator.PoseEstimator` runs beside the controller and its
        error is reported
    floor : the true floor map (``--floor``), None = uniform
    imu : an IMU on the robot (``--imu``: :meth:`IMUConfig.typical`), None = none
    """

    payload_kg: float = 0.0
    friction_coefficient: float | None = None
    load_torque_nm: tuple[float, ...] | None = None
    noise: bool = False
    delay: bool = False
    seed: int | None = 0
    current_limit_a: float | None = None
    faults: tuple[FaultKind, ...] = ()
    localisation: LocalisationConfig | None = None
    floor: FloorMap | None = None
    imu: IMUConfig | None = None

    def __post_init__(self) -> None:
        if self.localisation is not None and not isinstance(self.localisation, LocalisationConfig):
            raise ValueError(
                f"localisation must be a LocalisationConfig, got {self.localisation!r}"
            )
        if self.floor is not None and not isinstance(self.floor, FloorMap):
            raise ValueError(f"floor must be a FloorMap or None, got {self.floor!r}")
        if not all(isinstance(f, FaultKind) and f.in_plant for f in self.faults):
            raise ValueError(
                f"faults must be plant FaultKinds (solver-stall is a controller setting), "
                f"got {self.faults!r}"
            )
        if not (math.isfinite(self.payload_kg) and self.payload_kg >= 0.0):
            raise ValueError(f"payload_kg must be >= 0 kg, got {self.payload_kg!r}")
        mu = self.friction_coefficient
        if mu is not None and not (math.isfinite(mu) and mu > 0.0):
            raise ValueError(f"friction_coefficient must be > 0, got {mu!r}")

    def plant_config(
        self, params: PlatformParams | Platform, duration_s: float | None = None
    ) -> PlantConfig:
        """The simulator's configuration around the nominal ``params`` (the paper's
        ``PlatformParams`` or any ``Platform``); ``duration_s`` [s] is the run's length, which
        places the mid-run faults (required when there are any)."""
        if self.faults and duration_s is None:
            raise ValueError("plant_config needs the run's duration_s to place its faults")
        true = params.with_payload(self.payload_kg) if self.payload_kg else params
        floor = self.floor
        if floor is not None and self.friction_coefficient is not None:
            floor = dataclasses.replace(floor, friction_coefficient=self.friction_coefficient)
        elif self.friction_coefficient is not None:
            true = true.replace(friction_coefficient=self.friction_coefficient)
        return PlantConfig(
            params=true,
            load_torque_nm=None if self.load_torque_nm is None else tuple(self.load_torque_nm),
            speed_noise_std_rad_s=NOISE_SPEED_STD_RAD_S if self.noise else 0.0,
            speed_quantum_rad_s=NOISE_SPEED_QUANTUM_RAD_S if self.noise else 0.0,
            current_noise_std_a=NOISE_CURRENT_STD_A if self.noise else 0.0,
            actuation_delay_steps=1 if self.delay else 0,
            seed=self.seed,
            current_limit_a=self.current_limit_a,
            faults=default_faults(self.faults, duration_s) if self.faults else (),
            localisation=self.localisation,
            floor=floor,
            imu=self.imu,
        )


@dataclass(frozen=True)
class RunSpec:
    """One closed-loop run.

    Attributes
    ----------
    scenario : shipped scenario name or path to a TOML file
    controller : which controller
    options : controller settings (dt, horizon, weights, constraints)
    plant : mismatch and disturbances of the simulated robot
    duration_s : simulated time [s], None = the scenario's duration
    policy : what to do when the scenario exceeds the capability envelope (of ``params``)
    params : the platform, nominal: what the controller believes and what the plant is built
        around (``plant`` adds the mismatch); the paper's ``PlatformParams()`` by default, or
        any :class:`~mecanum_mpc.platform.Platform` (it pickles, for pools and Dask)
    advance : the closed loop's ``advance`` (``--advance``): prepare each next step after its
        voltage is applied (:func:`~mecanum_mpc.closed_loop.run_closed_loop`); off by default
    """

    scenario: str
    controller: ControllerKind
    options: ControllerOptions = field(default_factory=ControllerOptions)
    plant: PlantOptions = field(default_factory=PlantOptions)
    duration_s: float | None = None
    policy: EnvelopePolicy = EnvelopePolicy.PASS
    params: PlatformParams | Platform = field(default_factory=PlatformParams)
    advance: bool = False


@dataclass(frozen=True, eq=False)
class RunOutcome:
    """A finished run: what was asked, the full log, its metrics, and the simulated robot's
    true parameters (what its limits are to be judged and drawn against)."""

    spec: RunSpec
    log: ClosedLoopLog
    metrics: ClosedLoopMetrics
    build_time_s: float
    plant_params: PlatformParams | Platform


def run_one(spec: RunSpec, progress: Callable[[float], None] | None = None) -> RunOutcome:
    """Build the reference, the plant and the controller of ``spec`` and run the loop.

    Raises ``ValueError`` for a scenario that does not load or does not fit the envelope
    under ``EnvelopePolicy.ERROR``.
    """
    with threadpool_limits(limits=1):  # small matrices: BLAS threads only cost time
        return _run_one(spec, progress)


def _run_one(spec: RunSpec, progress: Callable[[float], None] | None) -> RunOutcome:
    scenario = load_scenario(spec.scenario)
    reference = generate_reference(
        scenario, spec.options.sample_time_s, spec.params, policy=spec.policy
    )
    duration = reference.duration_s if spec.duration_s is None else spec.duration_s
    plant_config = spec.plant.plant_config(spec.params, duration)
    start = time.perf_counter()
    controller = make_controller(spec.controller, spec.params, spec.options)
    build = time.perf_counter() - start
    log = run_closed_loop(
        Simulator(plant_config),
        controller,
        reference,
        duration_s=spec.duration_s,
        progress=progress,
        scenario=scenario.name,
        # The estimate the pose-tracking controllers are to use, on the nominal model.
        pose_estimator=None if plant_config.localisation is None else PoseEstimator(spec.params),
        advance=spec.advance,
    )
    true = plant_config.params
    return RunOutcome(spec, log, compute_metrics(log, true), build, true)


def run_matrix(
    scenarios: Sequence[str],
    controllers: Sequence[ControllerKind],
    *,
    options: ControllerOptions | None = None,
    plant: PlantOptions | None = None,
    duration_s: float | None = None,
    params: PlatformParams | Platform | None = None,
    advance: bool = False,
    on_start: Callable[[RunSpec, int, int], None] | None = None,
    progress: Callable[[float], None] | None = None,
    on_done: Callable[[RunOutcome], None] | None = None,
) -> list[RunOutcome]:
    """Every scenario with every controller, in this process (timings comparable), on the
    platform ``params`` (default: the paper's ``PlatformParams()``); ``advance`` is the
    closed loop's (:attr:`RunSpec.advance`).

    ``on_start(spec, k, total)`` is called before run k (0-based) of ``total``;
    ``progress(runs_done)`` with the runs finished so far, fractions of the current one
    included (about a hundred calls per run); ``on_done(outcome)`` after each run.
    """
    specs = [
        RunSpec(
            scenario=name,
            controller=kind,
            options=options or ControllerOptions(),
            plant=plant or PlantOptions(),
            duration_s=duration_s,
            params=PlatformParams() if params is None else params,
            advance=advance,
        )
        for name in scenarios
        for kind in controllers
    ]
    outcomes = []
    for k, spec in enumerate(specs):
        if on_start is not None:
            on_start(spec, k, len(specs))
        within = None if progress is None else (lambda f, k=k: progress(k + f))
        outcome = run_one(spec, progress=within)
        outcomes.append(outcome)
        if on_done is not None:
            on_done(outcome)
    return outcomes


class CpuTimed:
    """Delegating controller that also records the thread CPU time of every ``step`` [s].

    On a shared machine the wall-clock p99 mostly measures preemption by other processes; the
    CPU time of the calling thread does not count the time it was descheduled. The benchmark
    scripts wrap the controller they time in it.
    """

    def __init__(self, inner: Controller) -> None:
        self.inner = inner
        self.sample_time_s = inner.sample_time_s
        self.horizon = inner.horizon
        self.name = type(inner).__name__
        self.cpu_s: list[float] = []

    def reset(self) -> None:
        self.inner.reset()

    def prepare(self, preview: ReferencePreview, measurement: Measurement | None = None) -> None:
        """The inner controller's ``prepare`` (before the clock starts: not recorded)."""
        prepare = getattr(self.inner, "prepare", None)
        if prepare is not None:
            prepare(preview, measurement)

    def step(
        self, time_s: float, measurement: Measurement, preview: ReferencePreview
    ) -> ControlResult:
        start = time.thread_time()
        result = self.inner.step(time_s, measurement, preview)
        self.cpu_s.append(time.thread_time() - start)
        return result
