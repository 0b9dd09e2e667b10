"""A planar IMU on the simulated robot: a gyroscope (yaw rate) and a two-axis accelerometer.

The sensor measures the plant's TRUE motion (not the wheels'), which is what makes it a slip
sensor: a slipping wheel spins without moving the body.

True values at a sample instant, from the plant state y and its derivative ẏ (the plant ODE,
:attr:`mecanum_mpc.simulator.Simulator.ode`), with ν = (v_x, v_y, ω) the body-frame velocity
of the body origin (the CG) and p = (p_x, p_y) the mounting point in body axes [m]:

    gyro  = ω,
    accel = a_O + ω̇·(−p_y, p_x) − ω²·(p_x, p_y),   a_O = (v̇_x − ω·v_y, v̇_y + ω·v_x),

the rigid-body acceleration of the point p in the rotating body frame. On a level floor
gravity is normal to the plane, so the planar specific force an accelerometer reads equals
this inertial acceleration.

Errors, per axis, each seeded (:attr:`IMUConfig.seed_offset` keeps the stream apart from the
plant's encoder noise, so turning the IMU on changes no other number):

    reading = true + bias + white noise,   bias_k = bias_{k−1} + walk·√Δt·N(0, 1),

with the bias starting at its configured constant at ``reset``. The IMU has its own period
1/``rate_hz``: the simulator reads it at the control instants, taking a new sample at the
first instant at or after each of its sample times and otherwise handing on the previous one
with ``new_sample`` False (a sensor faster than the loop delivers a fresh sample every step;
its extra samples would be averaged or dropped by a real driver and are not simulated).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mecanum_mpc.signals import IMUReading

__all__ = ["IMUConfig", "IMUSensor", "rigid_point_acceleration"]


def _check(name: str, value: object, *, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"IMUConfig.{name} must be a finite number, got {value!r}")
    if positive and value <= 0.0:
        raise ValueError(f"IMUConfig.{name} must be > 0, got {value!r}")
    if not positive and name.endswith("_std") and value < 0.0:
        raise ValueError(f"IMUConfig.{name} must be >= 0, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class IMUConfig:
    """The IMU of the simulated robot (``PlantConfig.imu``). Noise off by default.

    Attributes
    ----------
    rate_hz : sample rate [Hz] (module docstring: held between samples)
    mounting_point_m : (p_x, p_y), the sensor's position in body axes from the body origin [m]
    gyro_noise_std : white noise on each yaw-rate sample [rad/s]
    accel_noise_std : white noise on each axis of each acceleration sample [m/s²]
    gyro_bias_rad_s : the gyroscope's bias at reset [rad/s]
    accel_bias_m_s2 : the accelerometer's bias at reset, (x, y) [m/s²]
    gyro_bias_walk_std : random walk of the gyro bias [rad/s/√s]; 0 = constant bias
    accel_bias_walk_std : random walk of each accelerometer bias [m/s²/√s]; 0 = constant
    seed_offset : added to the plant's seed for the IMU's own generator [-]
    """

    rate_hz: float = 100.0
    mounting_point_m: tuple[float, float] = (0.0, 0.0)
    gyro_noise_std: float = 0.0
    accel_noise_std: float = 0.0
    gyro_bias_rad_s: float = 0.0
    accel_bias_m_s2: tuple[float, float] = (0.0, 0.0)
    gyro_bias_walk_std: float = 0.0
    accel_bias_walk_std: float = 0.0
    seed_offset: int = 7919

    def __post_init__(self) -> None:
        _check("rate_hz", self.rate_hz, positive=True)
        for name in ("gyro_noise_std", "accel_noise_std", "gyro_bias_walk_std"):
            _check(name, getattr(self, name))
        _check("accel_bias_walk_std", self.accel_bias_walk_std)
        _check("gyro_bias_rad_s", self.gyro_bias_rad_s)
        for name in ("mounting_point_m", "accel_bias_m_s2"):
            value = getattr(self, name)
            if not (isinstance(value, tuple | list) and len(value) == 2):
                raise ValueError(f"IMUConfig.{name} must be two numbers, got {value!r}")
            object.__setattr__(self, name, tuple(_check(name, v) for v in value))
        offset = self.seed_offset
        if isinstance(offset, bool) or not isinstance(offset, int) or offset < 0:
            raise ValueError(f"IMUConfig.seed_offset must be an integer >= 0, got {offset!r}")

    @classmethod
    def typical(cls, rate_hz: float = 100.0) -> IMUConfig:
        """A MEMS IMU of the consumer class (what a small robot carries), at ``rate_hz``.

        Per-sample white noise at 100 Hz from noise densities of 0.005 °/s/√Hz (gyro) and
        150 µg/√Hz (accelerometer) over a 50 Hz bandwidth: 6.2·10⁻⁴ rad/s and 0.010 m/s²;
        turn-on biases 0.005 rad/s and 0.05 m/s², bias instability as a slow random walk.
        """
        return cls(
            rate_hz=rate_hz,
            gyro_noise_std=6.2e-4,
            accel_noise_std=0.010,
            gyro_bias_rad_s=0.005,
            accel_bias_m_s2=(0.05, -0.03),
            gyro_bias_walk_std=1.0e-4,
            accel_bias_walk_std=1.0e-3,
        )


def rigid_point_acceleration(
    body_velocity: NDArray, body_acceleration: NDArray, point_m: NDArray
) -> NDArray[np.float64]:
    """Inertial acceleration of the body point ``point_m`` in body axes (module docstring).

    body_velocity : (v_x, v_y, ω) [m/s, m/s, rad/s]; body_acceleration : its time derivative
    in the body frame (ν̇) [m/s², m/s², rad/s²]; point_m : (p_x, p_y) [m]. Returns shape (2,)
    [m/s²].
    """
    vx, vy, w = (float(v) for v in body_velocity)
    ax, ay, dw = (float(v) for v in body_acceleration)
    px, py = (float(v) for v in point_m)
    return np.array([ax - w * vy - dw * py - w * w * px, ay + w * vx + dw * px - w * w * py])


class IMUSensor:
    """The IMU's state: its generator, its biases and the held sample (module docstring).

    Parameters
    ----------
    config : the sensor
    seed : the plant's seed (None: fresh entropy)
    """

    def __init__(self, config: IMUConfig, seed: int | None) -> None:
        self.config = config
        self._period = 1.0 / config.rate_hz
        stream = None if seed is None else seed + config.seed_offset
        self._rng = np.random.default_rng(stream)
        self._gyro_bias = config.gyro_bias_rad_s
        self._accel_bias = np.array(config.accel_bias_m_s2, dtype=float)
        self._point = np.array(config.mounting_point_m, dtype=float)
        self._next_time = 0.0
        self._last_time: float | None = None
        self._held: IMUReading | None = None

    def due(self, time_s: float) -> bool:
        """Whether a new sample is taken at ``time_s`` [s]."""
        return self._held is None or time_s >= self._next_time - 1e-9 * self._period

    def hold(self) -> IMUReading:
        """The previous sample, marked as held (call only after a first sample)."""
        if self._held is None:
            raise RuntimeError("IMUSensor.hold before the first sample")
        return IMUReading(
            self._held.yaw_rate_rad_s,
            self._held.specific_force_m_s2,
            self._held.sample_time_s,
            new_sample=False,
        )

    def sample(
        self, time_s: float, body_velocity: NDArray, body_acceleration: NDArray
    ) -> IMUReading:
        """A new sample at ``time_s`` of the true motion (ν, ν̇) [SI] with bias and noise."""
        cfg = self.config
        if self._last_time is not None:
            root = math.sqrt(max(time_s - self._last_time, 0.0))
            if cfg.gyro_bias_walk_std > 0.0:
                self._gyro_bias += cfg.gyro_bias_walk_std * root * self._rng.standard_normal()
            if cfg.accel_bias_walk_std > 0.0:
                self._accel_bias += cfg.accel_bias_walk_std * root * self._rng.standard_normal(2)
        gyro = float(body_velocity[2]) + self._gyro_bias
        accel = rigid_point_acceleration(body_velocity, body_acceleration, self._point)
        accel = accel + self._accel_bias
        if cfg.gyro_noise_std > 0.0:
            gyro += cfg.gyro_noise_std * self._rng.standard_normal()
        if cfg.accel_noise_std > 0.0:
            accel += cfg.accel_noise_std * self._rng.standard_normal(2)
        self._last_time = time_s
        while self._next_time <= time_s + 1e-9 * self._period:
            self._next_time += self._period
        self._held = IMUReading(gyro, accel, time_s, new_sample=True)
        return self._held

    @property
    def biases(self) -> tuple[float, NDArray[np.float64]]:
        """The current (gyro [rad/s], accelerometer (2,) [m/s²]) biases (for tests)."""
        return self._gyro_bias, self._accel_bias.copy()
