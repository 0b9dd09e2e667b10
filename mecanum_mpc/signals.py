"""Typed records of the signals that flow around the closed loop.

The closed loop reads ``u = controller.step(t, y, preview)`` then ``y = plant.step(u, dt)``;
``y`` is a :class:`Measurement` and ``preview`` a :class:`ReferencePreview`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

N_CHANNELS = 6
"""Channels of a measurement of the paper's robot: three encoder speeds, three currents."""


def _channels(name: str, value: NDArray) -> NDArray[np.float64]:
    arr = np.array(value, dtype=float)  # a copy: lost channels are overwritten below
    if arr.ndim != 1 or arr.shape[0] < 3:
        raise ValueError(f"{name} must have shape (n,) with n >= 3 wheels, got {arr.shape}")
    return arr


@dataclass(frozen=True)
class Measurement:
    """What the robot measures at a sample instant.

    One encoder speed and one armature current per wheel, n wheels (3 for the paper's robot).
    A lost or invalid reading is carried explicitly, never as an exception: ``valid`` marks
    the channels that were read, in the order (ω_1, …, ω_n, i_1, …, i_n), and a lost
    channel holds NaN. Every reading marked valid must be finite; a sensor driver that gets
    NaN/inf from its hardware builds the sample with :meth:`from_readings`, which marks such
    channels lost. Controllers (:mod:`mecanum_mpc.controllers.supervision`) predict lost
    channels with their model.

    Attributes
    ----------
    motor_speeds : ndarray, shape (n,)  [rad/s]  encoder speeds ω_1..ω_n (NaN where lost)
    currents : ndarray, shape (n,)  [A]  armature currents i_1..i_n (NaN where lost)
    valid : ndarray of bool, shape (2n,), or None (= all valid)  which channels were read
    pose : the localisation fix that arrived at this instant (:class:`PoseMeasurement`, which
        carries its own time stamp), or None when none arrived or the robot has no such sensor
    imu : the inertial sensor's latest sample (:class:`IMUReading`), or None when the robot
        has no IMU; controllers that do not use it ignore it

    Construction raises ``ValueError`` for a wrong shape, or a non-finite value in a channel
    marked valid.
    """

    motor_speeds: NDArray[np.float64]
    currents: NDArray[np.float64]
    valid: NDArray[np.bool_] | None = None
    pose: PoseMeasurement | None = None
    imu: IMUReading | None = None

    def __post_init__(self) -> None:
        speeds = _channels("motor_speeds", self.motor_speeds)
        currents = _channels("currents", self.currents)
        n = speeds.shape[0]
        if currents.shape != (n,):
            raise ValueError(
                f"currents must have one entry per wheel, shape ({n},), got {currents.shape}"
            )
        if self.valid is None:
            mask = np.ones(2 * n, dtype=bool)
        else:
            mask = np.array(self.valid, dtype=bool)
            if mask.shape != (2 * n,):
                raise ValueError(f"valid must have shape ({2 * n},), got {mask.shape}")
        values = np.concatenate((speeds, currents))
        bad = mask & ~np.isfinite(values)
        if bad.any():
            names = ", ".join(channel_names(n)[k] for k in np.flatnonzero(bad))
            raise ValueError(
                f"measurement channels {names} are marked valid but not finite "
                f"({values[bad].tolist()}); mark them lost (Measurement.from_readings)"
            )
        speeds[~mask[:n]] = np.nan
        currents[~mask[n:]] = np.nan
        mask.setflags(write=False)
        if self.imu is not None and not isinstance(self.imu, IMUReading):
            raise ValueError(f"imu must be an IMUReading or None, got {self.imu!r}")
        object.__setattr__(self, "motor_speeds", speeds)
        object.__setattr__(self, "currents", currents)
        object.__setattr__(self, "valid", mask)
        if self.pose is not None and not isinstance(self.pose, PoseMeasurement):
            raise ValueError(f"pose must be a PoseMeasurement or None, got {self.pose!r}")

    @classmethod
    def from_readings(cls, motor_speeds: NDArray, currents: NDArray) -> Measurement:
        """A sample whose non-finite readings are marked lost (what a sensor driver builds)."""
        speeds = _channels("motor_speeds", motor_speeds)
        amps = _channels("currents", currents)
        return cls(speeds, amps, np.isfinite(np.concatenate((speeds, amps))))

    @classmethod
    def lost(cls, n_wheels: int = 3) -> Measurement:
        """A sample of which nothing arrived, from a platform of ``n_wheels`` wheels."""
        nan = np.full(n_wheels, np.nan)
        return cls(nan, nan, np.zeros(2 * n_wheels, dtype=bool))

    @property
    def n_wheels(self) -> int:
        """n, the number of wheels (encoder and current channels each)."""
        return self.motor_speeds.shape[0]

    @property
    def state(self) -> NDArray[np.float64]:
        """The measured channels (ω, i), shape (2n,)  [rad/s, A]; NaN where lost.

        For the paper's robot (n = 3) this is the model state x = (φ, i); for n >= 4 the
        model's state is (ν, i) and the controllers map the speeds through the kinematics.
        """
        return np.concatenate([self.motor_speeds, self.currents])

    @property
    def complete(self) -> bool:
        """Every channel was read."""
        return bool(self.valid.all())


@dataclass(frozen=True)
class IMUReading:
    """One sample of a planar inertial measurement unit (:mod:`mecanum_mpc.imu`).

    Attributes
    ----------
    yaw_rate_rad_s : gyroscope, the body's yaw rate ω_R plus bias and noise [rad/s]
    specific_force_m_s2 : ndarray, shape (2,)  [m/s²]  accelerometer, the planar specific force
        at the IMU's mounting point in body axes (x, y), bias and noise included; on a level
        floor gravity is normal to the plane, so this is the point's inertial acceleration
    sample_time_s : plant time at which this sample was taken [s]
    new_sample : True when the sample was taken at this measurement instant, False when it is
        the previous one held (an IMU slower than the control loop)
    """

    yaw_rate_rad_s: float
    specific_force_m_s2: NDArray[np.float64]
    sample_time_s: float
    new_sample: bool = True

    def __post_init__(self) -> None:
        force = np.array(self.specific_force_m_s2, dtype=float)
        if force.shape != (2,) or not np.all(np.isfinite(force)):
            raise ValueError(f"specific_force_m_s2 must be 2 finite numbers, got {force!r}")
        rate = float(self.yaw_rate_rad_s)
        if not (np.isfinite(rate) and np.isfinite(self.sample_time_s)):
            raise ValueError(
                f"yaw_rate_rad_s and sample_time_s must be finite, got {rate!r}, "
                f"{self.sample_time_s!r}"
            )
        force.setflags(write=False)
        object.__setattr__(self, "specific_force_m_s2", force)
        object.__setattr__(self, "yaw_rate_rad_s", rate)
        object.__setattr__(self, "sample_time_s", float(self.sample_time_s))
        object.__setattr__(self, "new_sample", bool(self.new_sample))


def channel_names(n_wheels: int) -> tuple[str, ...]:
    """Names of the 2n channels of a measurement: omega_1..omega_n, i_1..i_n."""
    wheels = range(1, n_wheels + 1)
    return tuple(f"omega_{k}" for k in wheels) + tuple(f"i_{k}" for k in wheels)


@dataclass(frozen=True)
class ReferencePreview:
    """The reference over a controller's horizon, sampled at its control period.

    Row k is the reference at ``time_s[k] = t + k·dt``, k = 0..N (row 0 is now).

    Attributes
    ----------
    time_s : ndarray, shape (N+1,)  [s]
    body_velocity : ndarray, shape (N+1, 3)  [m/s, m/s, rad/s]  (v_x, v_y, ω_R) in the body frame
    body_acceleration : ndarray, shape (N+1, 3)  [m/s², m/s², rad/s²]  its time derivative
    pose : ndarray, shape (N+1, 3)  [m, m, rad]  the reference's world pose (X, Y, θ) of each
        row, or None when the reference has none
    """

    time_s: NDArray[np.float64]
    body_velocity: NDArray[np.float64]
    body_acceleration: NDArray[np.float64]
    pose: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        t = np.asarray(self.time_s, dtype=float)
        v = np.asarray(self.body_velocity, dtype=float)
        a = np.asarray(self.body_acceleration, dtype=float)
        n = t.shape[0] if t.ndim == 1 else -1
        if n < 1 or v.shape != (n, 3) or a.shape != (n, 3):
            raise ValueError(
                "ReferencePreview needs time_s (N+1,), body_velocity and body_acceleration "
                f"(N+1, 3); got {t.shape}, {v.shape}, {a.shape}"
            )
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(v)) and np.all(np.isfinite(a))):
            raise ValueError("ReferencePreview must be finite")
        object.__setattr__(self, "time_s", t)
        object.__setattr__(self, "body_velocity", v)
        object.__setattr__(self, "body_acceleration", a)
        if self.pose is not None:
            pose = np.asarray(self.pose, dtype=float)
            if pose.shape != (n, 3) or not np.all(np.isfinite(pose)):
                raise ValueError(f"ReferencePreview.pose must be finite, shape ({n}, 3)")
            object.__setattr__(self, "pose", pose)

    @property
    def horizon(self) -> int:
        """N, the number of steps ahead (rows − 1)."""
        return self.time_s.shape[0] - 1


@dataclass(frozen=True)
class PoseMeasurement:
    """One fix of a localisation system (:mod:`mecanum_mpc.localisation`): the world pose the
    robot had at ``time_s``, delivered later (its latency), or a fix that was lost.

    Attributes
    ----------
    pose : ndarray, shape (3,)  [m, m, rad]  measured (X, Y, θ), θ wrapped to (−π, π]; NaN
        when the fix was lost
    time_s : plant time the pose describes (the sample instant, not the arrival) [s]
    valid : False for a fix the system lost (``pose`` is then NaN)
    position_std_m : the system's stated noise of X and Y (each) [m]
    heading_std_rad : the system's stated noise of θ [rad]
    """

    pose: NDArray[np.float64]
    time_s: float
    valid: bool = True
    position_std_m: float = 0.0
    heading_std_rad: float = 0.0

    def __post_init__(self) -> None:
        pose = np.array(self.pose, dtype=float)
        if pose.shape != (3,):
            raise ValueError(f"PoseMeasurement.pose must have shape (3,), got {pose.shape}")
        valid = bool(self.valid)
        if valid and not np.all(np.isfinite(pose)):
            raise ValueError(f"a valid PoseMeasurement must be finite, got {pose.tolist()}")
        stds = (self.time_s, self.position_std_m, self.heading_std_rad)
        if not all(np.isfinite(v) for v in stds) or min(stds[1:]) < 0.0:
            raise ValueError(
                "PoseMeasurement.time_s must be finite and its standard deviations finite "
                f">= 0, got {stds}"
            )
        if not valid:
            pose[:] = np.nan
        pose.setflags(write=False)
        object.__setattr__(self, "pose", pose)
        object.__setattr__(self, "valid", valid)
        for name in ("time_s", "position_std_m", "heading_std_rad"):
            object.__setattr__(self, name, float(getattr(self, name)))
