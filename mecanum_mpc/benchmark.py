"""Closed-loop runs described by data: scenario × controller × plant, and their summary tables.

One :class:`RunSpec` says everything about a run (it is small, frozen and picklable, so a
process pool or a Dask cluster can run it); :func:`run_one` runs it; :func:`run_matrix` runs
scenarios × controllers in one process, so that their timings are comparable. The command
line (``mecanum-mpc run``, ``bench``, ``sweep``) and the scripts in ``benchmarks/`` use this
module and nothing else.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field

from threadpoolctl import threadpool_limits

from mecanum_mpc.closed_loop import ClosedLoopLog, run_closed_loop
from mecanum_mpc.controllers.base import Controller, ControlResult
from mecanum_mpc.controllers.qp_solver import QPSolver
from mecanum_mpc.controllers.registry import ControllerKind, ControllerOptions, make_controller
from mecanum_mpc.controllers.tuning import TrackingMode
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


def controller_label(spec: RunSpec) -> str:
    """``kind`` or ``kind+offset-free`` (``+traction``, ``+pose``, ``+daqp``) for a run (what
    summaries and plots group by)."""
    suffix = "+offset-free" if spec.options.offset_free else ""
    suffix += "+traction" if spec.options.adaptive_traction else ""
    suffix += "+pose" if spec.options.track is TrackingMode.POSE else ""
    has_qp = spec.controller in (ControllerKind.LMPC, ControllerKind.NMPC_RTI)
    suffix += "+daqp" if has_qp and spec.options.qp_solver is QPSolver.DAQP else ""
    return spec.controller.value + suffix


def wheel_count(params: PlatformParams | Platform) -> int:
    """n: the paper's ``PlatformParams`` have three wheels."""
    return params.n_wheels if isinstance(params, Platform) else 3


def platform_label(params: PlatformParams | Platform) -> str | None:
    """How summaries, tables and figures name the platform: None for the paper's
    ``PlatformParams`` (whose output stays as it always was), else ``"mecanum4, 4 wheels"``."""
    if isinstance(params, Platform):
        return f"{params.name}, {params.n_wheels} wheels"
    return None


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


# Tables ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Column:
    """A column of the summary table: header, how to get the value, how to print it, and a
    two-line header for the console table (``short``; default: the header)."""

    header: str
    value: Callable[[RunOutcome], float | int | str]
    fmt: str = "{:.3g}"
    short: tuple[str, str] | None = None


def _mm_or_dash(metres: float) -> str:
    """[mm] to one decimal, or "–" for a run without the quantity (NaN)."""
    return "–" if math.isnan(metres) else f"{1e3 * metres:.1f}"


def _ms(seconds: float) -> float:
    return 1e3 * seconds


SUMMARY_COLUMNS: tuple[Column, ...] = (
    Column("scenario", lambda o: o.metrics.scenario, "{}", ("scenario", "")),
    Column("controller", lambda o: controller_label(o.spec), "{}", ("ctrl", "")),
    Column(
        "RMS e_vx [mm/s]",
        lambda o: 1e3 * o.metrics.rms_velocity_error[0],
        "{:.2f}",
        ("e_vx", "mm/s"),
    ),
    Column(
        "RMS e_vy [mm/s]",
        lambda o: 1e3 * o.metrics.rms_velocity_error[1],
        "{:.2f}",
        ("e_vy", "mm/s"),
    ),
    Column(
        "RMS e_ω [mrad/s]",
        lambda o: 1e3 * o.metrics.rms_velocity_error[2],
        "{:.2f}",
        ("e_ω", "mrad/s"),
    ),
    Column(
        "peak drift [mm]",
        lambda o: 1e3 * o.metrics.peak_position_drift_m,
        "{:.1f}",
        ("drift", "peak"),
    ),
    Column(
        "final drift [mm]",
        lambda o: 1e3 * o.metrics.final_position_drift_m,
        "{:.1f}",
        ("drift", "final"),
    ),
    Column(
        "peak heading error [mrad]",
        lambda o: 1e3 * o.metrics.peak_heading_drift_rad,
        "{:.1f}",
        ("head", "mrad"),
    ),
    Column(
        "peak path error [mm]",
        lambda o: 1e3 * o.metrics.peak_path_error_m,
        "{:.1f}",
        ("path", "mm"),
    ),
    Column(
        "peak estimate error [mm]",
        lambda o: _mm_or_dash(o.metrics.peak_estimate_error_m),
        "{}",
        ("est.", "mm"),
    ),
    Column(
        "RMS path error [mm]",
        lambda o: 1e3 * o.metrics.rms_path_error_m,
        "{:.1f}",
        ("path", "RMS mm"),
    ),
    # The plan before any guard or clip: the applied voltage is clipped and cannot show it.
    Column(
        "peak planned |u_n|/U_max",
        lambda o: o.metrics.peak_planned_voltage_ratio,
        "{:.3f}",
        ("plan |u|", "/U_max"),
    ),
    Column("steps clipped", lambda o: o.metrics.steps_clipped, "{}", ("clip", "steps")),
    Column("peak |u_m|", lambda o: o.metrics.peak_friction_effort, "{:.3f}", ("|u_m|", "peak")),
    Column(
        "steps |u_m|>1",
        lambda o: o.metrics.steps_friction_effort_above_1,
        "{}",
        ("|u_m|>1", "steps"),
    ),
    Column("peak slip [mm/s]", lambda o: 1e3 * o.metrics.peak_slip_m_s, "{:.2f}", ("slip", "mm/s")),
    Column("steps slipping", lambda o: o.metrics.steps_slipping, "{}", ("slip", "steps")),
    Column("fallbacks", lambda o: o.metrics.fallback_count, "{}", ("fall-", "backs")),
    Column(
        "solve median [ms]",
        lambda o: _ms(o.metrics.solve_time_median_s),
        "{:.3f}",
        ("solve", "p50 ms"),
    ),
    Column(
        "solve p99 [ms]", lambda o: _ms(o.metrics.solve_time_p99_s), "{:.3f}", ("solve", "p99 ms")
    ),
    Column(
        "step median [ms]",
        lambda o: _ms(o.metrics.step_time_median_s),
        "{:.3f}",
        ("step", "p50 ms"),
    ),
    Column(
        "step max incl. step 0 [ms]",
        lambda o: _ms(o.metrics.step_time_max_s),
        "{:.3f}",
        ("step", "max ms"),
    ),
    Column("real-time factor", lambda o: o.metrics.real_time_factor, "{:.1f}", ("real-", "time x")),
)

CONSOLE_OMITTED = (
    "peak drift [mm]",
    "peak heading error [mrad]",
    "peak estimate error [mm]",
    "RMS path error [mm]",
    "peak slip [mm/s]",
    "step median [ms]",
    "steps clipped",
    "step max incl. step 0 [ms]",
)
"""Columns of the Markdown table the console table leaves out, to fit about 120 columns."""

CONSOLE_COLUMNS: tuple[Column, ...] = tuple(
    c for c in SUMMARY_COLUMNS if c.header not in CONSOLE_OMITTED
)

CONSOLE_LEGEND = (
    "e_vx, e_vy, e_ω: RMS of true minus reference body velocity; drift: distance of the robot\n"
    "from the reference position at the end; path: its peak distance from the reference path\n"
    "(anywhere along it); plan |u|/U_max: peak planned voltage (before any\n"
    "clip) over the supply; |u_m|: peak friction effort F/(μN) between samples (> 1: more\n"
    "traction asked than the floor gives); slip steps: intervals with a wheel slipping faster\n"
    "than 10 mm/s; solve: controller time per step; real-time x: simulated time / wall time.\n"
    "All columns, peak drift included, are in table.md and table.csv; definitions in the README."
)


def table_rows(
    outcomes: Iterable[RunOutcome], columns: Sequence[Column] = SUMMARY_COLUMNS
) -> list[list[str]]:
    """Formatted cells, one row per outcome."""
    return [[c.fmt.format(c.value(o)) for c in columns] for o in outcomes]


def markdown_table(
    outcomes: Iterable[RunOutcome], columns: Sequence[Column] = SUMMARY_COLUMNS
) -> str:
    """The summary as a Markdown table."""

    def cell(text: str) -> str:
        return text.replace("|", "\\|")  # a bare | would split the cell

    header = "| " + " | ".join(cell(c.header) for c in columns) + " |"
    rule = "|" + "|".join("---" for _ in columns) + "|"
    body = ["| " + " | ".join(cell(v) for v in row) + " |" for row in table_rows(outcomes, columns)]
    return "\n".join([header, rule, *body]) + "\n"


def text_table(outcomes: Iterable[RunOutcome], columns: Sequence[Column] = CONSOLE_COLUMNS) -> str:
    """The summary as aligned plain text for a terminal, with two-line headers (about 120
    characters wide with the default columns)."""
    heads = [c.short or (c.header, "") for c in columns]
    rows = [[h[0] for h in heads], [h[1] for h in heads], *table_rows(outcomes, columns)]
    widths = [max(len(r[k]) for r in rows) for k in range(len(columns))]
    lines = [
        " ".join(
            cell.ljust(w) if k < 2 else cell.rjust(w)
            for k, (cell, w) in enumerate(zip(r, widths, strict=True))
        ).rstrip()
        for r in rows
    ]
    lines.insert(2, " ".join("-" * w for w in widths))
    return "\n".join(lines) + "\n"


def csv_table(outcomes: Iterable[RunOutcome]) -> str:
    """Every metric (unformatted, SI units) as CSV, one row per outcome; a ``platform``
    column (name) for runs on any other platform than the paper's ``PlatformParams``."""
    rows = [
        o.metrics.as_row()
        | {"controller": controller_label(o.spec)}
        | ({"platform": o.spec.params.name} if isinstance(o.spec.params, Platform) else {})
        for o in outcomes
    ]
    if not rows:
        return ""
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(rows[0]))
    writer.writeheader()
    writer.writerows(rows)
    return buffer.getvalue()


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
