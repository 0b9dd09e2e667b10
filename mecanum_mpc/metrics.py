"""Closed-loop metrics from a :class:`mecanum_mpc.closed_loop.ClosedLoopLog`.

Tracking error is the TRUE body velocity minus the reference at each sample instant t_k.
Constraint metrics are taken where a violation can show: the controller's own plan before any
guard or clip (``planned_voltages``: the applied voltages are clipped by the driver and the
commanded ones by the controller's last guard, so |u_n|/U_max > 1 can only appear in the
plan), the steps where the driver clipped, and the between-sample peak of the friction effort
the drive torques demanded under the rolling assumption (> 1 means a wheel was asked for more
traction than μN_i; the traction actually used is ≤ 1 by the tanh law and shows nothing).
A wheel counts as slipping in an interval when its slip-velocity peak exceeds
``slip_threshold_m_s`` (default 1 cm/s = 10·s0 of the default plant, where the contact force
is saturated: tanh(10) = 1 − 4·10⁻⁹).

Pose errors are the TRUE pose minus the reference pose at the same instant (position: the
distance [m]; heading: wrapped to (−π, π] [rad]). The path-following error is the distance of
the true position from the reference *path*, the polyline through every reference position,
wherever along it (:func:`distance_to_path`): a robot on the path but late has a position
error and no path error.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from mecanum_mpc.closed_loop import ClosedLoopLog
from mecanum_mpc.kinematics import body_to_world
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.platform import Platform

FloatArray = NDArray[np.float64]
DEFAULT_SLIP_THRESHOLD_M_S = 0.01
VOLTAGE_RATIO_TOLERANCE = 1.0 + 1e-3
"""|planned u|/U_max above this counts as a plan beyond the supply [-]. The solvers hold the
bound |u| <= U_max to their primal tolerance (OSQP: eps_abs + eps_rel·|row| in the
controllers' scaled variables), measured ≤ 1.2e-4 relative on the aggressive scenario; a plan
without the bound goes 3 % over there."""
_AXES = ("vx", "vy", "wz")


class PoseReference(enum.Enum):
    """What the pose drift was measured against."""

    REFERENCE_POSE = "reference_pose"  # the reference's own pose (logged)
    INTEGRATED_VELOCITY = "integrated_velocity"  # the reference velocity integrated here


@dataclass(frozen=True, eq=False)
class ClosedLoopMetrics:
    """Summary of one closed-loop run.

    Attributes
    ----------
    rms_velocity_error, peak_velocity_error : (3,) [m/s, m/s, rad/s]
    peak_position_drift_m, final_position_drift_m : |(X, Y) − reference| [m]
    final_heading_drift_rad : θ − θ_ref at the last sample [rad]
    pose_reference : what the drift is measured against
    peak_voltage_ratio : max |applied u_n|/U_max [-]
    steps_voltage_above_1 : intervals with an applied |u_n| > U_max (0 unless the driver failed)
    peak_commanded_voltage_ratio : max |commanded u_n|/U_max [-]
    peak_planned_voltage_ratio : max |planned u_n|/U_max, the controller's output before any
        guard or clip [-]
    steps_planned_voltage_above_1 : intervals whose plan asked some wheel for more than U_max
    steps_clipped : intervals in which the driver clipped some wheel
    peak_friction_effort : max between-sample demanded |u_m| [-]
    steps_friction_effort_above_1 : intervals with demanded |u_m| > 1 at some wheel
    peak_traction_used : max |F/(μN)| actually transmitted [-] (<= 1)
    peak_slip_m_s : max slip-velocity peak [m/s]
    steps_slipping : intervals with a slip peak above ``slip_threshold_m_s`` at some wheel
    slip_threshold_m_s : the threshold used [m/s]
    electrical_energy_j, friction_dissipation_j : totals over the run [J]
    solve_time_median_s, solve_time_p99_s, solve_time_max_s : controller solve times [s]
    step_time_median_s, step_time_p99_s : controller step times [s]
    step_time_max_s : the longest controller step, step 0 included [s]
    plant_time_median_s : simulator step time [s]
    fallback_count : steps whose voltages came from a fallback
    samples_lost : samples of which some channel was lost
    steps_predicting : steps on a partly or wholly predicted state (OperatingMode.PREDICTING)
    steps_degraded : steps braking, stopping or on a model-replaced sensor (any mode other
        than normal and predicting)
    detected_fault : the last fault the controller reported ("none" if none)
    real_time_factor : simulated time / wall time of the loop [-]
    n_steps : number of control intervals
    controller_name, scenario : from the log
    peak_heading_drift_rad : max |θ − θ_ref| over the run [rad]
    peak_path_error_m, rms_path_error_m, final_path_error_m : distance of the true (X, Y) from
        the reference path (module docstring): peak, RMS over the samples, at the end [m]
    peak_estimate_error_m, final_estimate_error_m : distance of the pose estimator's (X, Y)
        from the true position, peak and at the end [m]; NaN when no estimator ran
    peak_estimate_heading_error_rad : max |θ_estimated − θ| [rad]; NaN likewise
    """

    rms_velocity_error: FloatArray
    peak_velocity_error: FloatArray
    peak_position_drift_m: float
    final_position_drift_m: float
    final_heading_drift_rad: float
    pose_reference: PoseReference
    peak_voltage_ratio: float
    steps_voltage_above_1: int
    peak_commanded_voltage_ratio: float
    peak_planned_voltage_ratio: float
    steps_planned_voltage_above_1: int
    steps_clipped: int
    peak_friction_effort: float
    steps_friction_effort_above_1: int
    peak_traction_used: float
    peak_slip_m_s: float
    steps_slipping: int
    slip_threshold_m_s: float
    electrical_energy_j: float
    friction_dissipation_j: float
    solve_time_median_s: float
    solve_time_p99_s: float
    solve_time_max_s: float
    step_time_median_s: float
    step_time_p99_s: float
    step_time_max_s: float
    plant_time_median_s: float
    fallback_count: int
    samples_lost: int
    steps_predicting: int
    steps_degraded: int
    detected_fault: str
    real_time_factor: float
    n_steps: int
    controller_name: str
    scenario: str
    peak_heading_drift_rad: float
    peak_path_error_m: float
    rms_path_error_m: float
    final_path_error_m: float
    peak_estimate_error_m: float
    final_estimate_error_m: float
    peak_estimate_heading_error_rad: float

    def as_row(self) -> dict[str, float | int | str]:
        """Flat dict of scalars for tables (vectors split per axis: vx, vy, wz)."""
        row: dict[str, float | int | str] = {
            "controller": self.controller_name,
            "scenario": self.scenario,
        }
        for name, value in self.__dict__.items():
            if name in ("controller_name", "scenario"):
                continue
            if isinstance(value, np.ndarray):
                for axis, item in zip(_AXES, value, strict=True):
                    row[f"{name}_{axis}"] = float(item)
            elif isinstance(value, enum.Enum):
                row[name] = value.value
            else:
                row[name] = value
        return row


def compute_metrics(
    log: ClosedLoopLog,
    params: PlatformParams | Platform,
    *,
    slip_threshold_m_s: float = DEFAULT_SLIP_THRESHOLD_M_S,
) -> ClosedLoopMetrics:
    """Metrics of a run; ``params`` supplies U_max (use the plant's, the true one: a
    PlatformParams or any Platform; per-wheel reductions run over the log's n wheels).

    Pose drift: against the logged reference pose when the log has one (re-anchored at the
    true initial pose, so a run that starts elsewhere is not charged for it); otherwise
    against the reference body velocity integrated here (trapezoidal, from the true initial
    pose).
    """
    if not (np.isfinite(slip_threshold_m_s) and slip_threshold_m_s > 0.0):
        raise ValueError(f"slip_threshold_m_s must be > 0, got {slip_threshold_m_s!r}")
    if log.n_steps == 0:
        raise ValueError("the log has no steps")
    error = log.true_body_velocity - log.reference_body_velocity
    ref_pose, pose_reference = _reference_pose(log)
    drift = log.true_pose - ref_pose
    position = np.hypot(drift[:, 0], drift[:, 1])
    heading = np.angle(np.exp(1j * drift[:, 2]))  # wrapped to (−π, π]
    path = distance_to_path(log.true_pose[:, :2], ref_pose[:, :2])
    u_max = params.supply_voltage_v
    applied = np.abs(log.applied_voltages) / u_max
    commanded = np.abs(log.commanded_voltages) / u_max
    planned = np.abs(log.planned_voltages) / u_max
    demanded = np.abs(log.demanded_friction_effort_peak)
    slip = np.abs(log.slip_velocity_peak)
    return ClosedLoopMetrics(
        rms_velocity_error=np.sqrt(np.mean(error**2, axis=0)),
        peak_velocity_error=np.max(np.abs(error), axis=0),
        peak_position_drift_m=float(position.max()),
        final_position_drift_m=float(position[-1]),
        final_heading_drift_rad=float(heading[-1]),
        pose_reference=pose_reference,
        peak_voltage_ratio=float(applied.max()),
        steps_voltage_above_1=int(np.any(applied > 1.0, axis=1).sum()),
        peak_commanded_voltage_ratio=float(commanded.max()),
        # NaN (a non-finite plan) counts as above the limit: it is not a voltage at all.
        peak_planned_voltage_ratio=float(np.max(np.where(np.isnan(planned), np.inf, planned))),
        steps_planned_voltage_above_1=int(
            np.any(~(planned <= VOLTAGE_RATIO_TOLERANCE), axis=1).sum()
        ),
        steps_clipped=int(np.any(log.clipped, axis=1).sum()),
        peak_friction_effort=float(demanded.max()),
        steps_friction_effort_above_1=int(np.any(demanded > 1.0, axis=1).sum()),
        peak_traction_used=float(np.abs(log.friction_effort_peak).max()),
        peak_slip_m_s=float(slip.max()),
        steps_slipping=int(np.any(slip > slip_threshold_m_s, axis=1).sum()),
        slip_threshold_m_s=float(slip_threshold_m_s),
        electrical_energy_j=float(log.electrical_energy_j.sum()),
        friction_dissipation_j=float(log.friction_dissipation_j.sum()),
        solve_time_median_s=float(np.median(log.solve_time_s)),
        solve_time_p99_s=float(np.percentile(log.solve_time_s, 99)),
        solve_time_max_s=float(log.solve_time_s.max()),
        step_time_median_s=float(np.median(log.step_time_s)),
        step_time_p99_s=float(np.percentile(log.step_time_s, 99)),
        step_time_max_s=float(log.step_time_s.max()),
        plant_time_median_s=float(np.median(log.plant_time_s)),
        fallback_count=int(np.sum(log.fallback != "none")),
        samples_lost=int(np.sum(~log.measurement_valid.all(axis=1))),
        steps_predicting=int(np.sum(log.mode == "predicting")),
        steps_degraded=int(np.sum((log.mode != "normal") & (log.mode != "predicting"))),
        detected_fault=str(log.detected_fault[-1]),
        real_time_factor=(
            log.duration_s / log.loop_wall_time_s if log.loop_wall_time_s > 0 else float("inf")
        ),
        n_steps=log.n_steps,
        controller_name=log.controller_name,
        scenario=log.scenario,
        peak_heading_drift_rad=float(np.abs(heading).max()),
        peak_path_error_m=float(path.max()),
        rms_path_error_m=float(np.sqrt(np.mean(path**2))),
        final_path_error_m=float(path[-1]),
        **_estimate_errors(log),
    )


def _estimate_errors(log: ClosedLoopLog) -> dict[str, float]:
    """Peak and final error of the logged pose estimate (NaN without one)."""
    if not np.all(np.isfinite(log.estimated_pose)):
        nan = float("nan")
        return dict.fromkeys(
            ("peak_estimate_error_m", "final_estimate_error_m", "peak_estimate_heading_error_rad"),
            nan,
        )
    error = log.estimated_pose - log.true_pose
    distance = np.hypot(error[:, 0], error[:, 1])
    return {
        "peak_estimate_error_m": float(distance.max()),
        "final_estimate_error_m": float(distance[-1]),
        "peak_estimate_heading_error_rad": float(np.abs(np.angle(np.exp(1j * error[:, 2]))).max()),
    }


def anchored_reference_pose(log: ClosedLoopLog) -> FloatArray:
    """The reference pose the drift is measured against, shape (K, 3) [m, m, rad]: the logged
    reference pose moved and turned to start at the true initial pose (or, without one, the
    reference velocity integrated from there)."""
    return _reference_pose(log)[0]


def _reference_pose(log: ClosedLoopLog) -> tuple[FloatArray, PoseReference]:
    start = log.true_pose[0]
    if np.all(np.isfinite(log.reference_pose)):
        ref = log.reference_pose
        turn = start[2] - ref[0, 2]
        shifted = body_to_world(turn, ref - ref[0])
        shifted[:, 2] = ref[:, 2] - ref[0, 2]
        return shifted + start, PoseReference.REFERENCE_POSE
    return integrate_reference_pose(log.reference_body_velocity, log.dt_s, start), (
        PoseReference.INTEGRATED_VELOCITY
    )


def integrate_reference_pose(
    body_velocity: NDArray, dt: float, start: NDArray | None = None
) -> FloatArray:
    """World pose of a body-velocity sequence sampled every ``dt``, shape (K, 3).

    θ by the trapezoidal rule, then (X, Y) by the trapezoidal rule on Rot(θ)·(v_x, v_y).
    """
    v = np.asarray(body_velocity, dtype=float)
    start = np.zeros(3) if start is None else np.asarray(start, dtype=float)
    theta = start[2] + np.concatenate([[0.0], np.cumsum(0.5 * dt * (v[1:, 2] + v[:-1, 2]))])
    world = body_to_world(theta, v)
    xy = np.concatenate(
        [np.zeros((1, 2)), np.cumsum(0.5 * dt * (world[1:, :2] + world[:-1, :2]), axis=0)]
    )
    return np.column_stack([xy + start[:2], theta])


def distance_to_path(points: NDArray, path: NDArray) -> FloatArray:
    """Distance of each point from a polyline, shape (K,) [m].

    Parameters
    ----------
    points : shape (K, 2)  [m]  e.g. the robot's (X, Y) at each sample
    path : shape (M, 2)  [m]  the polyline's vertices in order (M >= 1), e.g. the reference
        positions; repeated vertices (a robot standing still) are allowed

    The exact distance to the nearest point of any segment. A k-d tree of the vertices
    limits the search: a segment of length ℓ that comes within d of a point has an end within
    d + ℓ/2, so with d_v the nearest vertex's distance only segments with an end within
    d_v + ℓ_max/2 can be nearer.
    """
    q = np.asarray(points, dtype=float)
    v = np.asarray(path, dtype=float)
    if q.ndim != 2 or q.shape[1] != 2 or v.ndim != 2 or v.shape[1] != 2 or v.shape[0] < 1:
        raise ValueError(
            f"points must be (K, 2) and path (M, 2) with M >= 1, got {q.shape}, {v.shape}"
        )
    tree = cKDTree(v)
    nearest, _ = tree.query(q)
    if v.shape[0] == 1:
        return nearest
    start, end = v[:-1], v[1:]
    step = end - start
    length2 = np.einsum("ij,ij->i", step, step)
    reach = nearest + 0.5 * math.sqrt(float(length2.max())) + 1e-12
    out = nearest.copy()
    last = v.shape[0] - 2
    for k, candidates in enumerate(tree.query_ball_point(q, reach)):
        idx = np.asarray(candidates)
        seg = np.unique(np.clip(np.concatenate([idx - 1, idx]), 0, last))
        rel = q[k] - start[seg]
        t = np.clip(
            np.einsum("ij,ij->i", rel, step[seg]) / np.maximum(length2[seg], 1e-300), 0.0, 1.0
        )
        gap = rel - t[:, None] * step[seg]
        out[k] = min(out[k], float(np.sqrt(np.einsum("ij,ij->i", gap, gap).min())))
    return out
