"""Platform files: a :class:`~mecanum_mpc.platform.Platform` from TOML, and the shipped presets.

The presets live inside the package, in ``mecanum_mpc/platforms/*.toml`` (package data, so an
installed toolkit carries them). :func:`resolve_platform` takes a preset name or a path.

File format (angles in degrees, everything else SI; ``#`` comments say where numbers come from)::

    name = "mecanum4"
    description = "one line"

    [body]
    mass_kg = 20.0                 # m, required
    yaw_inertia_kgm2 = 0.76        # J_R about the CG, required
    friction_coefficient = 0.8     # μ, required
    supply_voltage_v = 24.0        # U_max, required
    cg_height_m = 0.0              # h, optional (0)
    gravity_m_per_s2 = 9.81        # g, optional (9.81)

    [drive]                        # every wheel's drive unless the wheel says otherwise
    wheel_radius_m = 0.0475
    gear_ratio = 25.84
    wheel_inertia_kgm2 = 1.1e-3
    gear_inertia_kgm2 = 8e-8

    [motor]                        # optional; each key optional, defaults Tab. 2 (the paper)
    inductance_h = 2.8e-4
    resistance_ohm = 1.53
    speed_constant_rad_per_vs = 25.13
    torque_constant_nm_per_a = 0.0398
    damping_nms = 4.61e-5
    rotor_inertia_kgm2 = 3.29e-6

    [[wheels]]                     # one table per wheel, n >= 3
    x_m = 0.235                    # contact point [m]
    y_m = 0.15
    drive_angle_deg = 0.0          # δ: hub rolls along (cos δ, sin δ) for positive φ
    roller_angle_deg = -45.0       # γ: roller axis = rolling direction turned by γ (CCW)
    # optional: any [drive] key, and a [wheels.motor] table overriding [motor] keys

Errors (unknown key, missing key, wrong type, a number that is not physical, a wheel layout
that cannot move in every direction, cos γ = 0, TOML syntax) raise ``ValueError`` naming the
file and the key, in one line; a file loads completely or not at all.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping
from dataclasses import fields
from pathlib import Path

from mecanum_mpc.platform import Motor, Platform, PlatformError, Wheel
from mecanum_mpc.toml_files import check_keys as _check_keys
from mecanum_mpc.toml_files import read_toml, resolve_file

PLATFORM_DIR = Path(__file__).resolve().parent / "platforms"
"""The shipped presets, ``<name>.toml``."""

DEFAULT_PLATFORM = "kubela2008"
"""The paper's robot; equal (to rounding) to ``Platform.from_params(PlatformParams())``."""

_TOP_REQUIRED = ("name", "description", "body", "drive", "wheels")
_BODY_REQUIRED = ("mass_kg", "yaw_inertia_kgm2", "friction_coefficient", "supply_voltage_v")
_BODY_OPTIONAL = ("cg_height_m", "gravity_m_per_s2")
_DRIVE_KEYS = ("wheel_radius_m", "gear_ratio", "wheel_inertia_kgm2", "gear_inertia_kgm2")
_MOTOR_KEYS = tuple(f.name for f in fields(Motor))
_WHEEL_REQUIRED = ("x_m", "y_m", "drive_angle_deg", "roller_angle_deg")
# The dataclasses hold radians; the file holds degrees: map a field back to its key.
_FIELD_TO_KEY = {"drive_angle_rad": "drive_angle_deg", "roller_angle_rad": "roller_angle_deg"}


def list_platforms() -> tuple[str, ...]:
    """Names of the shipped presets (file stems in :data:`PLATFORM_DIR`), sorted."""
    return tuple(sorted(p.stem for p in PLATFORM_DIR.glob("*.toml")))


def resolve_platform(name_or_path: str | Path) -> Platform:
    """A preset by name (:func:`list_platforms`) or a platform file by path (``NAME|FILE.toml``).

    Raises
    ------
    ValueError
        Unknown name, missing file, TOML syntax error or invalid content; the message names the
        file and the offending key.
    """
    return load_platform(resolve_file(name_or_path, PLATFORM_DIR, "platform", list_platforms))


def load_platform(path: str | Path) -> Platform:
    """Load a platform file (see the module docstring for the format)."""
    path = Path(path)
    data = read_toml(path, "platform")
    try:
        return _parse(data)
    except PlatformError as exc:
        key = exc.field
        for name, file_key in _FIELD_TO_KEY.items():
            key = key.replace(name, file_key)
        raise ValueError(f"{path}: key '{key}': {exc.problem}") from None
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None


def _table(value: object, key: str) -> Mapping[str, object]:
    if not isinstance(value, Mapping):
        raise ValueError(f"key '{key}': must be a table, got {value!r}")
    return value


def _number(key: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"key '{key}': must be a number, got {value!r}")
    return float(value)


def _numbers(table: Mapping[str, object], where: str) -> dict[str, float]:
    return {k: _number(f"{where}.{k}", v) for k, v in table.items()}


def _motor(table: Mapping[str, object], where: str, base: Motor) -> Motor:
    _check_keys(table, (), _MOTOR_KEYS, where)
    values = {f.name: getattr(base, f.name) for f in fields(Motor)}
    values.update(_numbers(table, where))
    try:
        return Motor(**values)
    except PlatformError as exc:
        raise PlatformError(f"{where}.{exc.field}", exc.problem) from None


def _parse(data: Mapping[str, object]) -> Platform:
    _check_keys(data, _TOP_REQUIRED, ("motor",), "")
    for key in ("name", "description"):
        if not isinstance(data[key], str):
            raise ValueError(f"key '{key}': must be a string, got {data[key]!r}")

    body = _table(data["body"], "body")
    _check_keys(body, _BODY_REQUIRED, _BODY_OPTIONAL, "body")
    body_values = _numbers(body, "body")

    drive = _table(data["drive"], "drive")
    _check_keys(drive, _DRIVE_KEYS, (), "drive")
    drive_values = _numbers(drive, "drive")

    motor = _motor(_table(data.get("motor", {}), "motor"), "motor", Motor())

    raw_wheels = data["wheels"]
    if not isinstance(raw_wheels, list):
        raise ValueError(f"key 'wheels': must be an array of tables, got {raw_wheels!r}")
    wheels = [_wheel(raw, f"wheels[{k}]", drive_values, motor) for k, raw in enumerate(raw_wheels)]
    return Platform(
        name=data["name"], description=data["description"], wheels=tuple(wheels), **body_values
    )


def _wheel(raw: object, where: str, drive: dict[str, float], motor: Motor) -> Wheel:
    table = _table(raw, where)
    _check_keys(table, _WHEEL_REQUIRED, (*_DRIVE_KEYS, "motor"), where)
    own_motor = (
        _motor(_table(table["motor"], f"{where}.motor"), f"{where}.motor", motor)
        if "motor" in table
        else motor
    )
    values = _numbers({k: v for k, v in table.items() if k != "motor"}, where)
    for angle in ("drive_angle_deg", "roller_angle_deg"):
        if not math.isfinite(values[angle]):
            raise ValueError(f"key '{where}.{angle}': must be finite, got {values[angle]!r}")
    merged = {**drive, **{k: values[k] for k in _DRIVE_KEYS if k in values}}
    try:
        return Wheel(
            x_m=values["x_m"],
            y_m=values["y_m"],
            drive_angle_rad=math.radians(values["drive_angle_deg"]),
            roller_angle_rad=math.radians(values["roller_angle_deg"]),
            motor=own_motor,
            **merged,
        )
    except PlatformError as exc:
        # A key of [drive] that the wheel inherits is named as the file has it.
        name = exc.field
        owner = where if name not in drive or name in values else "drive"
        raise PlatformError(f"{owner}.{name}", exc.problem) from None
