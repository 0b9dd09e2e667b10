"""The plant's description: its true platform, contact law, driver, disturbances and sensors.

:class:`PlantConfig` is what :class:`~mecanum_mpc.simulator.Simulator` is built from (an
immutable description, validated here, before any CasADi function is built); model mismatch is
a plant built on other parameters than the controller's. :mod:`mecanum_mpc.simulator`
re-exports it.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from mecanum_mpc._plant_integrator import IntegratorSettings
from mecanum_mpc.faults import FaultSpec
from mecanum_mpc.floor import FloorMap
from mecanum_mpc.imu import IMUConfig
from mecanum_mpc.localisation import LocalisationConfig
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.plant_state import DEFAULT_SLIP_VELOCITY_SCALE_M_S, vector
from mecanum_mpc.platform import Platform

__all__ = ["PlantConfig"]


def _nonnegative(name: str, value: object) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    if value < 0.0:
        raise ValueError(f"{name} must be >= 0, got {value!r}")


@dataclass(frozen=True)
class PlantConfig:
    """Description of the plant: its true parameters, contact law, driver and disturbances.

    Model mismatch is expressed by giving the plant other ``params`` than the controller's
    (see :meth:`with_payload` and :meth:`with_friction_coefficient`).

    Attributes
    ----------
    params : the TRUE platform: the paper's ``PlatformParams`` (default) or any ``Platform``
        with n >= 3 wheels (:meth:`from_platform`); :attr:`platform` is it as a Platform.
    slip_velocity_scale_m_s : s0 of the contact law F = −μN·tanh(s/s0) [m/s]
        (:mod:`mecanum_mpc.simulator`).
    current_limit_a : driver current limit I_max [A], or None for none.
    load_torque_nm : constant load torques M_w at the wheels [N·m] (eq. 21), opposing φ > 0,
        one per wheel (n); None (default) is zero.
    speed_noise_std_rad_s : standard deviation of white noise on the measured motor speeds.
    speed_quantum_rad_s : encoder resolution; measured speeds are rounded to multiples of it
        (0 = no quantisation).
    current_noise_std_a : standard deviation of white noise on the measured currents [A].
    actuation_delay_steps : 0, or 1 to apply each command one control period late (the
        first period after ``reset`` applies 0 V).
    seed : seed of the noise generator and of the fault draws (re-seeded at every ``reset``);
        None = fresh entropy.
    integrator : grid and solver settings of the stiff integrator.
    faults : injected sensor and actuator faults (:mod:`mecanum_mpc.faults`); none by default;
        each fault's wheel must exist (index < n).
    floor : the true floor (μ per wheel from the pose, :mod:`mecanum_mpc.floor`), or None
        (default) for the platform's own uniform μ. When set it replaces that μ.
    localisation : a localisation system's world-pose fixes (:mod:`mecanum_mpc.localisation`,
        in ``Measurement.pose``), or None (default) for none.
    imu : an inertial sensor on the robot (:mod:`mecanum_mpc.imu`; its samples arrive in
        ``Measurement.imu``), or None (default) for none.
    """

    params: PlatformParams | Platform = field(default_factory=PlatformParams)
    slip_velocity_scale_m_s: float = DEFAULT_SLIP_VELOCITY_SCALE_M_S
    current_limit_a: float | None = None
    load_torque_nm: tuple[float, ...] | None = None
    speed_noise_std_rad_s: float = 0.0
    speed_quantum_rad_s: float = 0.0
    current_noise_std_a: float = 0.0
    actuation_delay_steps: int = 0
    seed: int | None = None
    integrator: IntegratorSettings = field(default_factory=IntegratorSettings)
    faults: tuple[FaultSpec, ...] = ()
    floor: FloorMap | None = None
    localisation: LocalisationConfig | None = None
    imu: IMUConfig | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.params, PlatformParams | Platform):
            raise ValueError(
                f"params must be a PlatformParams or a Platform, got {type(self.params).__name__}"
            )
        n = self.n_wheels
        s0 = self.slip_velocity_scale_m_s
        _nonnegative("slip_velocity_scale_m_s", s0)
        if s0 == 0.0:
            raise ValueError("slip_velocity_scale_m_s must be > 0 m/s")
        if self.current_limit_a is not None:
            _nonnegative("current_limit_a", self.current_limit_a)
            if self.current_limit_a == 0.0:
                raise ValueError("current_limit_a must be > 0 A (or None)")
        load = np.zeros(n) if self.load_torque_nm is None else self.load_torque_nm
        object.__setattr__(self, "load_torque_nm", tuple(vector("load_torque_nm", load, n)))
        for name in ("speed_noise_std_rad_s", "speed_quantum_rad_s", "current_noise_std_a"):
            _nonnegative(name, getattr(self, name))
        if self.actuation_delay_steps not in (0, 1) or isinstance(self.actuation_delay_steps, bool):
            raise ValueError(
                f"actuation_delay_steps must be 0 or 1, got {self.actuation_delay_steps!r}"
            )
        seed = self.seed
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int)):
            raise ValueError(f"seed must be an int or None, got {self.seed!r}")
        if not isinstance(self.integrator, IntegratorSettings):
            raise ValueError("integrator must be an IntegratorSettings")
        faults = tuple(self.faults) if isinstance(self.faults, list | tuple) else None
        if faults is None or not all(isinstance(f, FaultSpec) for f in faults):
            raise ValueError(f"faults must be a tuple of FaultSpec, got {self.faults!r}")
        for k, f in enumerate(faults):
            if f.wheel >= n:
                raise ValueError(
                    f"faults[{k}] ({f.kind.value}) acts on wheel {f.wheel}, but the platform "
                    f"has {n} wheels (0..{n - 1})"
                )
        object.__setattr__(self, "faults", faults)
        if self.floor is not None:
            if not isinstance(self.floor, FloorMap):
                raise ValueError(f"floor must be a FloorMap or None, got {self.floor!r}")
            positions = np.array([[w.x_m, w.y_m] for w in self.platform.wheels])
            self.floor.wheel_friction(np.zeros(3), positions)  # wheel overrides exist?
        if self.localisation is not None and not isinstance(self.localisation, LocalisationConfig):
            raise ValueError(
                f"localisation must be a LocalisationConfig or None, got {self.localisation!r}"
            )
        if self.imu is not None and not isinstance(self.imu, IMUConfig):
            raise ValueError(f"imu must be an IMUConfig or None, got {self.imu!r}")

    @classmethod
    def from_platform(cls, platform: Platform | PlatformParams, **changes: object) -> PlantConfig:
        """The plant of ``platform`` (its true description), other fields as ``changes``."""
        return cls(params=platform, **changes)

    @property
    def platform(self) -> Platform:
        """The true platform as a :class:`Platform` (the paper's robot converted)."""
        prm = self.params
        return prm if isinstance(prm, Platform) else _paper_platform(prm)

    @property
    def n_wheels(self) -> int:
        """n, the true platform's number of wheels."""
        return 3 if isinstance(self.params, PlatformParams) else self.params.n_wheels

    def with_payload(self, payload_kg: float, payload_yaw_inertia_kgm2: float = 0.0) -> PlantConfig:
        """Copy whose true platform carries an extra payload (see PlatformParams.with_payload)."""
        return _replace(self, params=self.params.with_payload(payload_kg, payload_yaw_inertia_kgm2))

    def with_friction_coefficient(self, mu: float) -> PlantConfig:
        """Copy whose true floor has friction coefficient μ [-] (the platform's μ; a floor map,
        when set, is replaced by none so that μ is what the plant sees)."""
        return _replace(self, params=self.params.replace(friction_coefficient=mu), floor=None)


@lru_cache(maxsize=32)
def _paper_platform(params: PlatformParams) -> Platform:
    return Platform.from_params(params)


def _replace(config: PlantConfig, **changes: object) -> PlantConfig:
    return dataclasses.replace(config, **changes)
