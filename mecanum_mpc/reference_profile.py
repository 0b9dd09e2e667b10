"""Jerk-limited velocity profiles of scenarios, with Ruckig's velocity interface, sampled.

Each segment of a :class:`~mecanum_mpc.scenario.Scenario` is one Ruckig problem in the
*velocity* control interface: from the previous target velocity at zero acceleration to the
segment's target at zero acceleration, under the scenario's per-axis acceleration and jerk limits.
The three axes are phase-synchronised (``Synchronization.Phase``, which Ruckig turns into time
synchronisation when phase synchronisation is impossible): every axis starts and finishes its
transition together, and for a transition from rest the velocity moves along a straight line.
Ruckig's analytic trajectory is evaluated at the sample instants (no step-by-step drift) and
also integrates the positions, so the planned heading θ is exact.

World-frame scenarios give (Ẋ, Ẏ, θ̇). The body-frame reference along the planned heading is

    v_b = R(θ)ᵀ·v_w,      v̇_b = R(θ)ᵀ·a_w + ω_R·(v_by, −v_bx),

the second term because the body frame turns (its sum with the gyroscopic term ω_R × v_b is the
world acceleration, so the wheels still push m·a_w). For body-frame scenarios the Ruckig
acceleration is already the body-frame derivative.

This module plans and samples; it knows nothing of the capability envelope, which judges a
scenario by the profile planned here (:mod:`mecanum_mpc.envelope` imports this module, never
the other way). :func:`mecanum_mpc.reference.generate_reference` applies the envelope policy
and then samples here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import ruckig
from numpy.typing import NDArray

from mecanum_mpc.kinematics import body_to_world, planar_pose_step
from mecanum_mpc.messages import plain
from mecanum_mpc.scenario import Scenario, TargetFrame
from mecanum_mpc.signals import ReferencePreview

FloatArray = NDArray[np.float64]

MAX_REFERENCE_SAMPLES = 1_000_000
"""The most samples :func:`generate_reference` makes (10⁴ s at dt = 10 ms, about 2.8 h).

A reference is sampled and stored whole, and a closed loop steps through every sample. Without
a bound a mistaken ``hold_s = 1e6`` asks for 10⁸ samples: the CLI then hung with no output
(``scenarios --only`` reached 4.8 GB in 30 s). At the bound sampling takes about 1 s and
0.35 GB here, and the closed loop on it hours; the shipped scenarios need a few thousand."""


@dataclass(frozen=True, eq=False)
class Reference:
    """A sampled reference profile; sample k is at ``time_s[k] = k·dt``.

    After ``duration_s`` the final sample is held (zero acceleration).

    Attributes
    ----------
    scenario : the scenario actually planned (clipped if the policy clipped it)
    dt : sample time [s]
    duration_s : length of the continuous profile [s]
    time_s : ndarray, shape (K,)  [s], K = ceil(duration_s/dt) + 1
    body_velocity : ndarray, shape (K, 3)  [m/s, m/s, rad/s]  (v_x, v_y, ω_R)
    body_acceleration : ndarray, shape (K, 3)  [m/s², m/s², rad/s²]  d/dt of body_velocity
        (the derivative of the body-frame components, not the inertial acceleration)
    pose : ndarray, shape (K, 3)  [m, m, rad]  world (X, Y, θ) from integrating the profile,
        starting at the origin with θ = 0
    profile_velocity : ndarray, shape (K, 3)  the velocity in the scenario's own frame, the
        quantity Ruckig's limits apply to (equal to body_velocity for body-frame scenarios)
    profile_acceleration : ndarray, shape (K, 3)  its time derivative
    target_reached_s : ndarray, shape (n_segments,)  [s]  when each segment's target is reached
    """

    scenario: Scenario
    dt: float
    duration_s: float
    time_s: FloatArray
    body_velocity: FloatArray
    body_acceleration: FloatArray
    pose: FloatArray
    profile_velocity: FloatArray
    profile_acceleration: FloatArray
    target_reached_s: FloatArray

    def __post_init__(self) -> None:
        for name in (
            "time_s",
            "body_velocity",
            "body_acceleration",
            "pose",
            "profile_velocity",
            "profile_acceleration",
            "target_reached_s",
        ):
            getattr(self, name).flags.writeable = False

    @property
    def n_samples(self) -> int:
        """K, the number of samples."""
        return self.time_s.shape[0]

    def preview(self, k: int, horizon: int) -> ReferencePreview:
        """Rows k..k+horizon of the reference (what an MPC with horizon N = ``horizon`` needs).

        Rows past the last sample repeat it, with zero acceleration; times keep stepping by dt.

        Parameters
        ----------
        k : sample index of "now", >= 0 (may lie past the end)
        horizon : N >= 0; the preview has N + 1 rows

        The preview carries the reference pose of each row (``ReferencePreview.pose``); past
        the end it follows the held velocity (:func:`extend_pose`).
        """
        return _preview(self.dt, self.body_velocity, self.body_acceleration, k, horizon, self.pose)

    def pose_at(self, k: int) -> FloatArray:
        """The reference pose of sample ``k`` >= 0, shape (3,) [m, m, rad]; past the last
        sample the final velocity is held and the pose follows it (:func:`extend_pose`)."""
        return extend_pose(self.pose, self.body_velocity[-1], self.dt, np.array([k]))[0]


@dataclass(frozen=True, eq=False)
class SampledReference:
    """A reference given directly as samples: a test signal, a logged run, your own planner.

    It offers what the closed loop and the controllers need of a :class:`Reference`
    (``dt``, ``duration_s``, ``time_s``, ``body_velocity``, ``preview``), with the same
    preview semantics: past the last sample it is held, with zero acceleration.

    Attributes
    ----------
    dt : sample time [s]
    body_velocity : ndarray, shape (K, 3)  [m/s, m/s, rad/s]
    body_acceleration : ndarray, shape (K, 3)  [m/s², m/s², rad/s²]; ``None`` means zero
        (no feed-forward of acceleration)
    pose : ndarray, shape (K, 3)  [m, m, rad], or ``None`` when the reference has none
    time_s : shape (K,)  [s], k·dt (derived);  duration_s : (K − 1)·dt [s] (derived)
    """

    dt: float
    body_velocity: FloatArray
    body_acceleration: FloatArray | None = None
    pose: FloatArray | None = None
    time_s: FloatArray = field(init=False, repr=False)
    duration_s: float = field(init=False)

    def __post_init__(self) -> None:
        if not (isinstance(self.dt, int | float) and math.isfinite(self.dt) and self.dt > 0.0):
            raise ValueError(f"dt must be a positive time in s, got {self.dt!r}")
        v = np.array(self.body_velocity, dtype=float)
        if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] < 1:
            raise ValueError(f"body_velocity must have shape (K, 3), got {v.shape}")
        a = (
            np.zeros_like(v)
            if self.body_acceleration is None
            else np.array(self.body_acceleration, dtype=float)
        )
        arrays = {"body_velocity": v, "body_acceleration": a}
        if self.pose is not None:
            arrays["pose"] = np.array(self.pose, dtype=float)
        for name, arr in arrays.items():
            if arr.shape != v.shape or not np.all(np.isfinite(arr)):
                raise ValueError(f"{name} must be finite with shape {v.shape}, got {arr.shape}")
            arr.flags.writeable = False
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "time_s", self.dt * np.arange(v.shape[0]))
        object.__setattr__(self, "duration_s", self.dt * (v.shape[0] - 1))

    @classmethod
    def step(
        cls, velocity: NDArray, dt: float, duration_s: float, *, start_s: float = 0.0
    ) -> SampledReference:
        """Zero until ``start_s``, then ``velocity`` [m/s, m/s, rad/s], sampled over
        ``duration_s`` (round(duration_s/dt) + 1 samples): an unshaped velocity step."""
        time_s = dt * np.arange(round(duration_s / dt) + 1)
        on = time_s >= start_s - 1e-12
        return cls(dt, on[:, None] * np.asarray(velocity, dtype=float))

    def with_pose(self, start: NDArray | None = None) -> SampledReference:
        """A copy whose ``pose`` is its body velocity integrated from ``start`` (default the
        origin, heading 0) by :func:`integrate_body_velocity`."""
        pose = integrate_body_velocity(self.body_velocity, self.dt, start)
        return SampledReference(self.dt, self.body_velocity, self.body_acceleration, pose)

    def preview(self, k: int, horizon: int) -> ReferencePreview:
        """Rows k..k+horizon, as :meth:`Reference.preview` (with poses when it has one)."""
        return _preview(self.dt, self.body_velocity, self.body_acceleration, k, horizon, self.pose)


def integrate_body_velocity(
    body_velocity: NDArray, dt: float, start: NDArray | None = None
) -> FloatArray:
    """World pose of body velocities sampled every ``dt`` [s], shape (K, 3) [m, m, rad].

    Each interval is one exact step of the planar kinematics
    (:func:`~mecanum_mpc.kinematics.planar_pose_step`) at the mean of its two samples: exact
    for a constant body velocity (the circular arc), second order in ``dt`` otherwise.

    Parameters
    ----------
    body_velocity : shape (K, 3)  [m/s, m/s, rad/s]
    dt : sample time [s]
    start : pose at sample 0, shape (3,) (default the origin, heading 0)
    """
    v = np.asarray(body_velocity, dtype=float)
    pose = np.empty_like(v)
    pose[0] = np.zeros(3) if start is None else np.asarray(start, dtype=float)
    mean = 0.5 * (v[1:] + v[:-1])
    for k in range(v.shape[0] - 1):
        pose[k + 1] = planar_pose_step(pose[k], mean[k], dt)
    return pose


def extend_pose(pose: FloatArray, final_velocity: NDArray, dt: float, rows: NDArray) -> FloatArray:
    """Poses of sample indices ``rows`` (>= 0), shape (len(rows), 3) [m, m, rad]: the
    sampled ``pose`` (K, 3) where it exists, past its end the last pose moved on at the held
    ``final_velocity`` [m/s, m/s, rad/s] by the exact planar kinematics."""
    last = pose.shape[0] - 1
    rows = np.asarray(rows)
    out = pose[np.minimum(rows, last)].copy()
    past = rows > last
    if past.any():
        out[past] = planar_pose_step(pose[last], final_velocity, dt * (rows[past] - last))
    return out


def _preview(
    dt: float,
    velocity: FloatArray,
    acceleration: FloatArray,
    k: int,
    horizon: int,
    pose: FloatArray | None = None,
) -> ReferencePreview:
    """Rows k..k+horizon of sampled (velocity, acceleration, pose); past the end the last
    velocity is held with zero acceleration (and the pose follows it)."""
    if isinstance(k, bool) or not isinstance(k, int | np.integer) or k < 0:
        raise ValueError(f"k must be an integer >= 0, got {k!r}")
    if isinstance(horizon, bool) or not isinstance(horizon, int | np.integer) or horizon < 0:
        raise ValueError(f"horizon must be an integer >= 0, got {horizon!r}")
    last = velocity.shape[0] - 1
    rows = np.arange(k, k + horizon + 1)
    idx = np.minimum(rows, last)
    held = acceleration[idx]
    held[rows > last] = 0.0
    poses = None if pose is None else extend_pose(pose, velocity[last], dt, rows)
    return ReferencePreview(
        time_s=rows * dt, body_velocity=velocity[idx], body_acceleration=held, pose=poses
    )


@dataclass(frozen=True)
class _Leg:
    """One planned segment: Ruckig transition of length ``ramp_s``, then a hold."""

    start_s: float
    ramp_s: float
    hold_s: float
    trajectory: ruckig.Trajectory
    start_position: FloatArray
    end_position: FloatArray  # at the end of the ramp
    target: FloatArray


def sample_profile(
    scenario: Scenario, dt: float, max_samples: int = MAX_REFERENCE_SAMPLES
) -> Reference:
    """Plan ``scenario`` with Ruckig and sample it every ``dt`` seconds (``dt`` > 0, checked by
    the caller), as it is: no envelope check.

    Raises
    ------
    ValueError
        Ruckig rejects a segment, or the reference would have more than ``max_samples``
        samples (the message names the scenario, its file and the segment or key).
    """
    legs = _plan(scenario)
    _check_length(scenario, legs, float(dt), max_samples)
    return _sample(scenario, float(dt), legs)


def _plan(scenario: Scenario) -> list[_Leg]:
    """One Ruckig velocity-interface problem per segment, chained from rest."""
    otg = ruckig.Ruckig(3)
    velocity = np.zeros(3)
    position = np.zeros(3)
    start = 0.0
    legs = []
    for j, seg in enumerate(scenario.segments):
        inp = ruckig.InputParameter(3)
        inp.control_interface = ruckig.ControlInterface.Velocity
        inp.synchronization = ruckig.Synchronization.Phase
        inp.current_position = position.tolist()
        inp.current_velocity = velocity.tolist()
        inp.current_acceleration = [0.0, 0.0, 0.0]
        inp.target_velocity = list(seg.target_velocity)
        inp.target_acceleration = [0.0, 0.0, 0.0]
        inp.max_velocity = scenario.max_velocity.tolist()
        inp.max_acceleration = scenario.max_acceleration.tolist()
        inp.max_jerk = scenario.max_jerk.tolist()
        trajectory = ruckig.Trajectory(3)
        try:
            result = otg.calculate(inp, trajectory)
        except (ruckig.RuckigError, ValueError) as exc:
            # The bindings raise ValueError for result codes their enum lacks ("-101 is not a
            # valid Result.": the transition would outlast Ruckig's numerical duration limit).
            raise ValueError(_ruckig_failure(scenario, j, str(exc))) from None
        if result not in (ruckig.Result.Working, ruckig.Result.Finished):
            raise ValueError(_ruckig_failure(scenario, j, f"{result.name} ({int(result.value)})"))
        ramp = float(trajectory.duration)
        end_pos, _, _ = trajectory.at_time(ramp)
        target = np.asarray(seg.target_velocity, dtype=float)
        end_position = np.asarray(end_pos, dtype=float)
        legs.append(_Leg(start, ramp, seg.hold_s, trajectory, position, end_position, target))
        position = end_position + target * seg.hold_s
        velocity = target
        start += ramp + seg.hold_s
    return legs


# Ruckig's result codes (ruckig/result.hpp), for the ones its Python enum does not name.
_RUCKIG_CODES = {
    -100: "invalid input",
    -101: "the transition would last longer than Ruckig's numerical limit",
    -102: "positional limits violated",
    -104: "a limit is zero",
    -110: "the transition's duration could not be computed",
    -111: "the axes could not be synchronised",
}


def _ruckig_failure(scenario: Scenario, j: int, what: str) -> str:
    code = next((c for c in _RUCKIG_CODES if what.startswith(str(c))), None)
    reason = f"Ruckig error {code}: {_RUCKIG_CODES[code]}" if code is not None else what
    return (
        f"scenario {scenario.label}: segment {j} (key 'segments[{j}]'): Ruckig cannot plan the "
        f"transition to target_velocity = {plain(scenario.segments[j].target_velocity)} "
        f"under max_acceleration = {plain(scenario.max_acceleration)} and max_jerk = "
        f"{plain(scenario.max_jerk)} ({reason}); raise the [limits.*] values"
    )


def _check_length(scenario: Scenario, legs: list[_Leg], dt: float, max_samples: int) -> None:
    """Refuse a reference of more than ``max_samples`` samples, naming the key that makes it
    long (a hold, or a transition under tiny limits) before any memory is used."""
    duration = legs[-1].start_s + legs[-1].ramp_s + legs[-1].hold_s
    samples = _n_steps(duration, dt) + 1
    if samples <= max_samples:
        return
    j = max(range(len(legs)), key=lambda k: legs[k].ramp_s + legs[k].hold_s)
    leg = legs[j]
    culprit = (
        f"segments[{j}].hold_s = {plain(leg.hold_s)} s"
        if leg.hold_s >= leg.ramp_s
        else f"the transition of segments[{j}], {plain(leg.ramp_s)} s under the [limits.*]"
    )
    raise ValueError(
        f"scenario {scenario.label}: lasts {plain(duration)} s, which at dt = {plain(dt)} s is "
        f"{samples:.3g} samples, more than the {max_samples:.3g} a reference may have; "
        f"the longest part is {culprit}"
    )


def _n_steps(duration: float, dt: float) -> int:
    """Sample intervals covering ``duration`` (the reference has one sample more)."""
    return max(math.ceil(duration / dt - 1e-9), 0)


def _evaluate(legs: list[_Leg], times: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Position, velocity and acceleration of the planned profile, each (len(times), 3)."""
    starts = np.array([leg.start_s for leg in legs])
    pos = np.empty((times.size, 3))
    vel = np.empty((times.size, 3))
    acc = np.zeros((times.size, 3))
    which = np.clip(np.searchsorted(starts, times, side="right") - 1, 0, len(legs) - 1)
    for j, leg in enumerate(legs):
        rows = np.flatnonzero(which == j)
        tau = times[rows] - leg.start_s
        ramp = tau < leg.ramp_s
        for n, t in zip(rows[ramp], tau[ramp], strict=True):
            pos[n], vel[n], acc[n] = leg.trajectory.at_time(max(float(t), 0.0))
        # Holding (also past the end of the last segment: the final target is kept), in one
        # vectorised step: a long hold costs no Python loop.
        held, tau_held = rows[~ramp], tau[~ramp]
        vel[held] = leg.target
        pos[held] = leg.end_position + leg.target * (tau_held - leg.ramp_s)[:, None]
    return pos, vel, acc


def _sample(scenario: Scenario, dt: float, legs: list[_Leg]) -> Reference:
    duration = legs[-1].start_s + legs[-1].ramp_s + legs[-1].hold_s
    n_steps = _n_steps(duration, dt)
    # Half-steps as well, for Simpson's rule on the body-frame pose.
    fine_t = 0.5 * dt * np.arange(2 * n_steps + 1)
    fine_pos, fine_vel, fine_acc = _evaluate(legs, fine_t)
    time_s = fine_t[::2]
    pos, vel, acc = fine_pos[::2], fine_vel[::2], fine_acc[::2]

    if scenario.frame is TargetFrame.WORLD:
        heading = pos[:, 2]
        body_velocity = body_to_world(-heading, vel)
        body_acceleration = body_to_world(-heading, acc)
        omega = vel[:, 2]
        body_acceleration[:, 0] += omega * body_velocity[:, 1]
        body_acceleration[:, 1] -= omega * body_velocity[:, 0]
        pose = pos.copy()
    else:
        body_velocity, body_acceleration = vel, acc
        world_rate = body_to_world(fine_pos[:, 2], fine_vel)[:, :2]
        increments = dt / 6.0 * (world_rate[:-2:2] + 4.0 * world_rate[1::2] + world_rate[2::2])
        pose = np.empty((n_steps + 1, 3))
        pose[0, :2] = 0.0
        pose[1:, :2] = np.cumsum(increments, axis=0)
        pose[:, 2] = pos[:, 2]

    reached = np.array([leg.start_s + leg.ramp_s for leg in legs])
    return Reference(
        scenario=scenario,
        dt=dt,
        duration_s=duration,
        time_s=time_s,
        body_velocity=body_velocity,
        body_acceleration=body_acceleration,
        pose=pose,
        profile_velocity=vel,
        profile_acceleration=acc,
        target_reached_s=reached,
    )
