"""The closed loop: plant × controller × reference → a log of every step.

The loop reads like the sentence it is::

    result = controller.step(t, y, reference.preview(k, controller.horizon))
    y = plant.step(result.voltages, reference.dt)

Row k of the log belongs to the control interval [t_k, t_k + dt], t_k = k·dt: the reference,
measurement and true state at t_k, the voltages held over the interval, and the plant's report
of the interval (end values at t_k + dt, peaks over the interval). The state after the last
step is ``final_state``.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from mecanum_mpc.controllers.base import Controller, ControlResult
from mecanum_mpc.pose_estimator import PoseEstimator
from mecanum_mpc.signals import ReferencePreview
from mecanum_mpc.simulator import PlantState, Simulator

FloatArray = NDArray[np.float64]
LOG_FORMAT_VERSION = 3
_READABLE_VERSIONS = (2, 3)  # format 2 had no supervision columns: filled as all-normal


class ReferenceLike(Protocol):
    """What the loop needs of a reference (mecanum_mpc.reference.Reference provides it)."""

    dt: float
    duration_s: float
    time_s: FloatArray
    body_velocity: FloatArray

    def preview(self, k: int, horizon: int) -> ReferencePreview: ...


# (field name, trailing shape, dtype) of the per-step arrays, in file order. In shapes, "n" is
# the number of wheels, "2n" the measurement channels and "x" the plant state size 6 + 2n.
_COLUMNS: tuple[tuple[str, tuple[int | str, ...], str], ...] = (
    ("time_s", (), "f8"),
    ("reference_body_velocity", (3,), "f8"),
    ("reference_pose", (3,), "f8"),
    ("measured_motor_speeds", ("n",), "f8"),
    ("measured_currents", ("n",), "f8"),
    ("true_state", ("x",), "f8"),
    ("planned_voltages", ("n",), "f8"),
    ("commanded_voltages", ("n",), "f8"),
    ("applied_voltages", ("n",), "f8"),
    ("clipped", ("n",), "?"),
    ("current_limited", ("n",), "?"),
    ("friction_effort_end", ("n",), "f8"),
    ("friction_effort_peak", ("n",), "f8"),
    ("demanded_friction_effort_end", ("n",), "f8"),
    ("demanded_friction_effort_peak", ("n",), "f8"),
    ("predicted_friction_effort", ("n",), "f8"),
    ("slip_velocity_end", ("n",), "f8"),
    ("slip_velocity_peak", ("n",), "f8"),
    ("normal_loads_end_n", ("n",), "f8"),
    ("friction_coefficient_end", ("n",), "f8"),
    ("electrical_energy_j", (), "f8"),
    ("friction_dissipation_j", (), "f8"),
    ("solve_time_s", (), "f8"),
    ("step_time_s", (), "f8"),
    ("plant_time_s", (), "f8"),
    ("iterations", (), "i8"),
    ("status", (), "U32"),
    ("fallback", (), "U32"),
    ("measurement_valid", ("2n",), "?"),
    ("measurement_status", (), "U16"),
    ("mode", (), "U16"),
    ("detected_fault", (), "U16"),
    ("estimated_pose", (3,), "f8"),
    ("estimated_friction", ("n",), "f8"),
    ("traction_confidence", ("n",), "f8"),
    ("friction_bound", ("n",), "f8"),
    ("traction_bound_n", ("n",), "f8"),
    ("traction_slipping", ("n",), "?"),
)


def _shape(spec: tuple[int | str, ...], n_wheels: int) -> tuple[int, ...]:
    """A column's trailing shape for n wheels."""
    sizes = {"n": n_wheels, "2n": 2 * n_wheels, "x": 6 + 2 * n_wheels}
    return tuple(sizes[d] if isinstance(d, str) else d for d in spec)


# The columns with the paper robot's shapes (n = 3).
_ARRAYS = tuple((name, _shape(spec, 3), dtype) for name, spec, dtype in _COLUMNS)


# Defaults of the columns a format-2 log lacks (every channel read, normal operation).
_V2_DEFAULTS = {
    "measurement_valid": True,
    "measurement_status": "valid",
    "mode": "normal",
    "detected_fault": "none",
    # Added within format 3 (the plant's true loads and floor); NaN in logs written before.
    "normal_loads_end_n": np.nan,
    "friction_coefficient_end": np.nan,
    "estimated_pose": np.nan,  # added with the pose estimator (NaN: none ran)
    # Added with the traction log (NaN/False: no adaptive traction ran).
    "estimated_friction": np.nan,
    "traction_confidence": np.nan,
    "friction_bound": np.nan,
    "traction_bound_n": np.nan,
    "traction_slipping": False,
}
# The optional columns, listed last in the record: filled with their defaults when absent.
_OPTIONAL = (
    "normal_loads_end_n",
    "friction_coefficient_end",
    "estimated_pose",
    "estimated_friction",
    "traction_confidence",
    "friction_bound",
    "traction_bound_n",
    "traction_slipping",
)
_META = ("controller_name", "dt_s", "scenario", "seed", "loop_wall_time_s")


@dataclass(frozen=True, eq=False)
class ClosedLoopLog:
    """Every step of a closed-loop run, one row per control interval (K rows).

    Per-wheel columns have n entries (n = :attr:`n_wheels`, 3 for the paper's robot; shapes
    below say 3 and 12 for it, read n and 6 + 2n for another platform).

    Attributes
    ----------
    time_s : (K,) [s]  start of each interval
    reference_body_velocity : (K, 3) [m/s, m/s, rad/s]  preview row 0
    reference_pose : (K, 3) [m, m, rad]  the reference's own pose, NaN if it has none
    measured_motor_speeds, measured_currents : (K, 3) [rad/s], [A]  what the controller saw
        (NaN where a channel was lost)
    true_state : (K, 12)  true plant state at time_s (PlantState.as_vector layout)
    planned_voltages : (K, 3) [V]  the controller's own plan before any guard or clip
        (ControlResult.planned_voltages, else its voltages)
    commanded_voltages : (K, 3) [V]  the controller's output
    applied_voltages : (K, 3) [V]  what the driver applied (after delay and ±U_max clip)
    clipped, current_limited : (K, 3) bool
    friction_effort_end, friction_effort_peak : (K, 3) [-]  used traction F/(μN), |·| <= 1
    demanded_friction_effort_end, demanded_friction_effort_peak : (K, 3) [-]  traction the
        drive torques ask for under the rolling assumption (> 1: more than the floor gives)
    predicted_friction_effort : (K, 3) [-]  the controller's own prediction for its first
        input (row 0 of ControlResult.predicted_friction_effort), NaN if it gives none
    slip_velocity_end, slip_velocity_peak : (K, 3) [m/s]
    normal_loads_end_n : (K, 3) [N]  the plant's true normal loads at t_k + dt (load transfer);
        NaN if not recorded (optional fields, listed last)
    friction_coefficient_end : (K, 3) [-]  the floor's true μ under each wheel at t_k + dt
    estimated_pose : (K, 3) [m, m, rad]  the pose estimator's (X, Y, θ) at time_s, NaN when
        none ran (``run_closed_loop(pose_estimator=...)``)
    estimated_friction : (K, 3) [-]  μ̂, the traction estimator's friction under each wheel
        behind step k (from the interval that ended at time_s, ``ControlResult.traction``;
        held over a lost sample); NaN without adaptive traction
    traction_confidence : (K, 3) [-]  the estimate's confidence in [0, 1] (tested share of μ̂)
    friction_bound : (K, 3) [-]  the μ the controller applied in step k: μ̂, the lower
        regrip bound under a wheel found slipping (TractionTuning.regrip_margin), or the
        cautious launch's cap where the plan asked for more (TractionTuning.launch_on_demand)
    traction_bound_n : (K, 3) [N]  friction_bound_i·N_i, the force bound at the interval's
        model loads; NaN when the sample was not evaluated
    traction_slipping : (K, 3) bool  wheels the estimator found slipping over the interval
    electrical_energy_j, friction_dissipation_j : (K,) [J]  per interval
    solve_time_s, step_time_s : (K,) [s]  as reported by the controller
    plant_time_s : (K,) [s]  wall time of plant.step
    iterations : (K,) int
    status : (K,) str  SolverStatus values
    fallback : (K,) str  FallbackKind values
    measurement_valid : (K, 6) bool  which channels (ω_1..3, i_1..3) of the sample arrived
    measurement_status : (K,) str  MeasurementStatus values (the controller's verdict)
    mode : (K,) str  OperatingMode values
    detected_fault : (K,) str  SensorFault values
    final_state : (12,)  true state after the last interval
    controller_name, scenario : str
    dt_s : control period [s]
    seed : the plant's noise seed (None if unseeded)
    loop_wall_time_s : wall time of the whole loop [s]
    """

    time_s: FloatArray
    reference_body_velocity: FloatArray
    reference_pose: FloatArray
    measured_motor_speeds: FloatArray
    measured_currents: FloatArray
    true_state: FloatArray
    planned_voltages: FloatArray
    commanded_voltages: FloatArray
    applied_voltages: FloatArray
    clipped: NDArray[np.bool_]
    current_limited: NDArray[np.bool_]
    friction_effort_end: FloatArray
    friction_effort_peak: FloatArray
    demanded_friction_effort_end: FloatArray
    demanded_friction_effort_peak: FloatArray
    predicted_friction_effort: FloatArray
    slip_velocity_end: FloatArray
    slip_velocity_peak: FloatArray
    electrical_energy_j: FloatArray
    friction_dissipation_j: FloatArray
    solve_time_s: FloatArray
    step_time_s: FloatArray
    plant_time_s: FloatArray
    iterations: NDArray[np.int64]
    status: NDArray[np.str_]
    fallback: NDArray[np.str_]
    measurement_valid: NDArray[np.bool_]
    measurement_status: NDArray[np.str_]
    mode: NDArray[np.str_]
    detected_fault: NDArray[np.str_]
    final_state: FloatArray
    controller_name: str
    dt_s: float
    scenario: str
    seed: int | None
    loop_wall_time_s: float
    normal_loads_end_n: FloatArray | None = None
    friction_coefficient_end: FloatArray | None = None
    estimated_pose: FloatArray | None = None
    estimated_friction: FloatArray | None = None
    traction_confidence: FloatArray | None = None
    friction_bound: FloatArray | None = None
    traction_bound_n: FloatArray | None = None
    traction_slipping: NDArray[np.bool_] | None = None

    def __post_init__(self) -> None:
        n = np.shape(self.time_s)[0] if np.ndim(self.time_s) == 1 else -1
        speeds = np.shape(self.measured_motor_speeds)
        wheels = speeds[1] if len(speeds) == 2 and speeds[1] >= 3 else 3
        for name in _OPTIONAL:
            if getattr(self, name) is None:  # optional: its default when not recorded
                size = 3 if name == "estimated_pose" else wheels
                object.__setattr__(self, name, np.full((max(n, 0), size), _V2_DEFAULTS[name]))
        for name, spec, dtype in _COLUMNS:
            shape = _shape(spec, wheels)
            arr = np.asarray(getattr(self, name), dtype=dtype)
            if arr.shape != (n, *shape):
                raise ValueError(f"{name} must have shape {(n, *shape)}, got {arr.shape}")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        final = np.asarray(self.final_state, dtype=float)
        if final.shape != (6 + 2 * wheels,):
            raise ValueError(f"final_state must have shape ({6 + 2 * wheels},), got {final.shape}")
        object.__setattr__(self, "final_state", final)

    @property
    def n_wheels(self) -> int:
        """n, the number of wheels (per-wheel columns)."""
        return self.measured_motor_speeds.shape[1]

    @property
    def n_steps(self) -> int:
        """K, the number of control intervals."""
        return self.time_s.shape[0]

    @property
    def duration_s(self) -> float:
        """Simulated time K·dt [s]."""
        return self.n_steps * self.dt_s

    @property
    def true_body_velocity(self) -> FloatArray:
        """(K, 3) true (v_x, v_y, ω_R) at time_s."""
        n = self.n_wheels
        return self.true_state[:, 2 * n : 2 * n + 3]

    @property
    def true_pose(self) -> FloatArray:
        """(K, 3) true (X, Y, θ) at time_s."""
        n = self.n_wheels
        return self.true_state[:, 2 * n + 3 : 2 * n + 6]

    def save(self, path: str | Path) -> Path:
        """Write a ``.npz`` (arrays, plus the metadata as JSON); returns the path written."""
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_suffix(path.suffix + ".npz")
        meta = {name: getattr(self, name) for name in _META}
        meta["format_version"] = LOG_FORMAT_VERSION
        arrays = {name: getattr(self, name) for name, _, _ in _COLUMNS}
        np.savez(path, final_state=self.final_state, metadata=np.array(json.dumps(meta)), **arrays)
        return path

    @classmethod
    def load(cls, path: str | Path) -> ClosedLoopLog:
        """Read a log written by :meth:`save` (no pickles involved)."""
        with np.load(Path(path), allow_pickle=False) as data:
            meta = json.loads(str(data["metadata"]))
            if meta.get("format_version") not in _READABLE_VERSIONS:
                raise ValueError(f"{path}: unsupported log format {meta.get('format_version')!r}")
            n = data["time_s"].shape[0]
            wheels = data["measured_motor_speeds"].shape[1]
            arrays = {
                name: data[name]
                if name in data.files
                else np.full((n, *_shape(spec, wheels)), _V2_DEFAULTS[name], dtype=dtype)
                for name, spec, dtype in _COLUMNS
            }
            final = data["final_state"]
        return cls(final_state=final, **arrays, **{name: meta[name] for name in _META})


def run_closed_loop(
    plant: Simulator,
    controller: Controller,
    reference: ReferenceLike,
    *,
    duration_s: float | None = None,
    initial_state: PlantState | None = None,
    progress: Callable[[float], None] | None = None,
    scenario: str | None = None,
    pose_estimator: PoseEstimator | None = None,
    advance: bool = False,
) -> ClosedLoopLog:
    """Run ``controller`` against ``plant`` along ``reference`` and log every step.

    Parameters
    ----------
    plant : the simulator (reset here to ``initial_state``)
    controller : any Controller (reset here, then ``prepare(preview, measurement)`` called
        before the clock starts if it has one); its sample time must equal ``reference.dt``
    reference : sampled reference with ``dt``, ``duration_s``, ``body_velocity`` and
        ``preview(k, horizon)``; its ``pose`` and ``scenario.name`` are logged when present
    duration_s : simulated time [s], default ``reference.duration_s``; K = ceil(duration/dt)
        steps (past the reference's end its last sample is held)
    initial_state : plant state at t = 0, default at rest
    progress : called with the completed fraction (0..1] about a hundred times per run
    scenario : name stored in the log, default the reference's scenario name
    pose_estimator : a :class:`~mecanum_mpc.pose_estimator.PoseEstimator` run beside the
        controller on every measurement (reset at the true initial pose, which the robot is
        taken to know), its estimate logged in ``estimated_pose``; None = none
    advance : after each step's voltage is applied, call the controller's
        ``prepare_next(result, next preview)`` if it has one (the preparation phase of a
        feedback/preparation split: the next step's QP solved at the predicted state,
        :mod:`~mecanum_mpc.controllers.lmpc.advance`); off by default

    Returns
    -------
    ClosedLoopLog
    """
    dt = float(reference.dt)
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"reference.dt must be a positive time in s, got {reference.dt!r}")
    if not math.isclose(controller.sample_time_s, dt, rel_tol=1e-9):
        raise ValueError(
            f"controller sample time {controller.sample_time_s!r} s differs from the "
            f"reference's dt {dt!r} s"
        )
    duration = reference.duration_s if duration_s is None else duration_s
    if not (math.isfinite(duration) and duration > 0.0):
        raise ValueError(f"duration_s must be a positive time in s, got {duration!r}")
    n = max(1, math.ceil(duration / dt - 1e-9))
    horizon = int(controller.horizon)
    ref_pose = getattr(reference, "pose", None)
    if scenario is None:
        scenario = str(getattr(getattr(reference, "scenario", None), "name", ""))

    wheels = plant.n_wheels
    rows: dict[str, Any] = {
        name: np.zeros((n, *_shape(spec, wheels)), dtype=dtype) for name, spec, dtype in _COLUMNS
    }
    measurement = plant.reset(initial_state)
    controller.reset()
    if pose_estimator is not None:
        pose_estimator.reset(plant.state.pose)
    prepare = getattr(controller, "prepare", None)
    if prepare is not None:
        # Step 0's problem solved before the clock starts, from the measurement the robot
        # stands at (at rest if a channel is lost): step 0 is then a warm step.
        known = bool(np.isfinite(measurement.state).all())
        prepare(reference.preview(0, horizon), measurement if known else None)
    prepare_next = getattr(controller, "prepare_next", None) if advance else None
    report_every = max(1, n // 100)
    loop_start = time.perf_counter()
    for k in range(n):
        t = k * dt
        preview = reference.preview(k, horizon)
        rows["time_s"][k] = t
        rows["reference_body_velocity"][k] = preview.body_velocity[0]
        # The preview's pose follows the held velocity past the reference's end.
        rows["reference_pose"][k] = (
            preview.pose[0]
            if preview.pose is not None
            else ref_pose[min(k, len(ref_pose) - 1)]
            if ref_pose is not None
            else np.nan
        )
        rows["measured_motor_speeds"][k] = measurement.motor_speeds
        rows["measured_currents"][k] = measurement.currents
        rows["measurement_valid"][k] = measurement.valid
        rows["true_state"][k] = plant.state_vector
        rows["estimated_pose"][k] = (
            np.nan if pose_estimator is None else pose_estimator.update(t, measurement).pose
        )

        result = controller.step(t, measurement, preview)
        if not isinstance(result, ControlResult):
            raise ValueError(
                f"controller.step must return a ControlResult, got {type(result).__name__}"
            )
        plant_start = time.perf_counter()
        measurement = plant.step(result.voltages, dt)
        rows["plant_time_s"][k] = time.perf_counter() - plant_start
        _record(rows, k, result, plant)
        if prepare_next is not None and k + 1 < n:
            prepare_next(result, reference.preview(k + 1, horizon))
        if progress is not None and ((k + 1) % report_every == 0 or k + 1 == n):
            progress((k + 1) / n)
    wall = time.perf_counter() - loop_start
    return ClosedLoopLog(
        **rows,
        final_state=plant.state_vector,
        controller_name=str(getattr(controller, "name", type(controller).__name__)),
        dt_s=dt,
        scenario=scenario,
        seed=plant.config.seed,
        loop_wall_time_s=wall,
    )


def _record(rows: dict[str, Any], k: int, result: ControlResult, plant: Simulator) -> None:
    report = plant.last_step
    planned = result.voltages if result.planned_voltages is None else result.planned_voltages
    rows["planned_voltages"][k] = planned
    rows["commanded_voltages"][k] = report.commanded_voltages
    rows["applied_voltages"][k] = report.applied_voltages
    rows["clipped"][k] = report.clipped
    rows["current_limited"][k] = report.current_limited
    rows["friction_effort_end"][k] = report.friction_effort_end
    rows["friction_effort_peak"][k] = report.friction_effort_peak
    rows["demanded_friction_effort_end"][k] = report.demanded_friction_effort_end
    rows["demanded_friction_effort_peak"][k] = report.demanded_friction_effort_peak
    rows["slip_velocity_end"][k] = report.slip_velocity_end
    rows["slip_velocity_peak"][k] = report.slip_velocity_peak
    rows["normal_loads_end_n"][k] = report.normal_loads_end_n
    rows["friction_coefficient_end"][k] = report.friction_coefficient_end
    rows["electrical_energy_j"][k] = report.electrical_energy_j
    rows["friction_dissipation_j"][k] = report.friction_dissipation_j
    predicted = result.predicted_friction_effort
    rows["predicted_friction_effort"][k] = (
        predicted[0]
        if predicted is not None and np.shape(predicted)[-1:] == (plant.n_wheels,)
        else np.nan
    )
    rows["solve_time_s"][k] = result.solve_time_s
    rows["step_time_s"][k] = result.step_time_s
    rows["iterations"][k] = result.iterations
    rows["status"][k] = result.status.value
    rows["fallback"][k] = result.fallback.value
    rows["measurement_status"][k] = result.measurement_status.value
    rows["mode"][k] = result.mode.value
    rows["detected_fault"][k] = result.detected_fault.value
    _record_traction(rows, k, result)


def _record_traction(rows: dict[str, Any], k: int, result: ControlResult) -> None:
    """The traction estimate behind step k's bound (NaN/False without one)."""
    estimate = result.traction
    if estimate is None:
        rows["estimated_friction"][k] = rows["traction_confidence"][k] = np.nan
        rows["friction_bound"][k] = rows["traction_bound_n"][k] = np.nan
        return
    rows["estimated_friction"][k] = estimate.friction
    rows["traction_confidence"][k] = estimate.confidence
    rows["friction_bound"][k] = estimate.bound
    rows["traction_bound_n"][k] = estimate.bound * estimate.normal_loads_n
    rows["traction_slipping"][k] = estimate.slipping
