"""A localisation system on the simulated robot: world-pose fixes, slower than the loop, late.

What a camera with fiducials, a motion-capture system or a lidar matcher gives a mobile robot:
the world pose (X, Y, θ), at its own rate (default 20 Hz, well below the 100 Hz control
loop), with Gaussian noise, a latency (default 50 ms: the fix describes the pose the robot had
50 ms before it arrives, and carries that time stamp) and occasional loss.

Timing. The simulator reads the sensor at the control instants. A fix is taken at the first
instant at or after each of its sample times j/``rate_hz`` (the true pose then, plus noise) and
delivered at the first instant at or after its sample time + ``latency_s``, in
``Measurement.pose`` (:class:`~mecanum_mpc.signals.PoseMeasurement`), once; at every other
instant ``Measurement.pose`` is None. A lost fix is delivered all the same, marked invalid, so
that a consumer knows it missed one. Should two fixes fall due at the same instant (a latency
that is not a multiple of the period), the newer is delivered and the older dropped.

Noise: X and Y each N(0, σ_p²), θ N(0, σ_θ²), independent; the delivered heading is wrapped
to (−π, π]. Its own generator, seeded from the plant's seed plus :attr:`seed_offset`, so that
turning the sensor on changes no other random number of the run; the noise is drawn for a lost
fix as well, so the loss probability does not shift the noise of the fixes that arrive.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mecanum_mpc.signals import PoseMeasurement

__all__ = ["LocalisationConfig", "LocalisationSensor"]

_EPS_S = 1e-9  # control instants are sums of dt: compare times with this slack


def _number(name: str, value: object, *, low: float = 0.0, high: float = math.inf) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"LocalisationConfig.{name} must be a finite number, got {value!r}")
    if not low <= value <= high:
        raise ValueError(f"LocalisationConfig.{name} must be in [{low:g}, {high:g}], got {value!r}")


@dataclass(frozen=True)
class LocalisationConfig:
    """The localisation sensor of the simulated robot (``PlantConfig.localisation``).

    The defaults (:meth:`typical`) are those of a ceiling camera reading a fiducial on the
    robot: 20 Hz, 5 mm and 5 mrad of noise, 50 ms of latency (exposure, transfer, detection),
    5 % of the fixes lost (occlusion).

    Attributes
    ----------
    rate_hz : fixes per second [Hz], or None for a fix at every control instant
    position_noise_std_m : σ_p, the noise of X and of Y (each) [m]
    heading_noise_std_rad : σ_θ, the noise of θ [rad]
    latency_s : age of a fix when it arrives [s] (>= 0)
    loss_probability : chance that a fix is lost [-], in [0, 1]
    seed_offset : added to the plant's seed for the sensor's own generator [-]
    """

    rate_hz: float | None = 20.0
    position_noise_std_m: float = 0.005
    heading_noise_std_rad: float = 0.005
    latency_s: float = 0.05
    loss_probability: float = 0.05
    seed_offset: int = 104_729

    def __post_init__(self) -> None:
        if self.rate_hz is not None:
            _number("rate_hz", self.rate_hz)
            if self.rate_hz <= 0.0:
                raise ValueError(f"LocalisationConfig.rate_hz must be > 0 Hz, got {self.rate_hz!r}")
        _number("position_noise_std_m", self.position_noise_std_m)
        _number("heading_noise_std_rad", self.heading_noise_std_rad)
        _number("latency_s", self.latency_s)
        _number("loss_probability", self.loss_probability, high=1.0)
        offset = self.seed_offset
        if isinstance(offset, bool) or not isinstance(offset, int) or offset < 0:
            raise ValueError(
                f"LocalisationConfig.seed_offset must be an integer >= 0, got {offset!r}"
            )

    @classmethod
    def typical(cls) -> LocalisationConfig:
        """The default sensor (class docstring): what ``--localisation`` turns on."""
        return cls()

    @classmethod
    def ideal(cls) -> LocalisationConfig:
        """The true pose at every control instant: no noise, no latency, no loss (for tests)."""
        return cls(
            rate_hz=None,
            position_noise_std_m=0.0,
            heading_noise_std_rad=0.0,
            latency_s=0.0,
            loss_probability=0.0,
        )


class LocalisationSensor:
    """The sensor's state over a run: next sample time, fixes in flight, its generator.

    Parameters
    ----------
    config : the sensor
    seed : the plant's seed (None = fresh entropy)
    """

    def __init__(self, config: LocalisationConfig, seed: int | None) -> None:
        if not isinstance(config, LocalisationConfig):
            raise ValueError(f"config must be a LocalisationConfig, got {config!r}")
        self.config = config
        self._rng = np.random.default_rng(None if seed is None else seed + config.seed_offset)
        self._next_sample_s = 0.0
        self._in_flight: deque[tuple[float, PoseMeasurement]] = deque()

    def read(self, time_s: float, true_pose: NDArray) -> PoseMeasurement | None:
        """Called at each control instant with the true pose (X, Y, θ) [m, m, rad]; returns
        the fix that arrives now, or None (module docstring)."""
        cfg = self.config
        if time_s + _EPS_S >= self._next_sample_s:
            self._in_flight.append((time_s + cfg.latency_s, self._sample(time_s, true_pose)))
            if cfg.rate_hz is None:
                self._next_sample_s = time_s
            else:
                period = 1.0 / cfg.rate_hz
                while self._next_sample_s <= time_s + _EPS_S:
                    self._next_sample_s += period
        arrived = None
        while self._in_flight and self._in_flight[0][0] <= time_s + _EPS_S:
            arrived = self._in_flight.popleft()[1]  # an older fix due now is dropped
        return arrived

    def _sample(self, time_s: float, true_pose: NDArray) -> PoseMeasurement:
        cfg = self.config
        noise = self._rng.standard_normal(3)
        lost = self._rng.random() < cfg.loss_probability
        pose = np.array(true_pose, dtype=float)
        pose[:2] += cfg.position_noise_std_m * noise[:2]
        pose[2] = math.remainder(pose[2] + cfg.heading_noise_std_rad * noise[2], math.tau)
        return PoseMeasurement(
            pose=pose,
            time_s=time_s,
            valid=not lost,
            position_std_m=cfg.position_noise_std_m,
            heading_std_rad=cfg.heading_noise_std_rad,
        )
