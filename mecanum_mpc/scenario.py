"""Reference scenarios: the TOML files in the top-level ``trajectories/`` folder.

A scenario says what velocity the platform should follow, not how: a name, a description, the
kinematic limits Ruckig may use on each axis, the frame the targets are given in, and a list of
segments. :func:`mecanum_mpc.reference.generate_reference` turns it into a sampled jerk-limited
profile.

File format (every key is required; any other key is an error)::

    name = "paper_step"
    description = "Section 3 of the paper: step to (1, 0.2, 0) from rest"
    frame = "body"                  # "body": (v_x, v_y, ω_R); "world": (Ẋ, Ẏ, θ̇)

    [limits.x]                      # first axis: v_x (body) or Ẋ (world)
    max_velocity = 1.2              # [m/s]
    max_acceleration = 1.0          # [m/s²]
    max_jerk = 8.0                  # [m/s³]
    [limits.y]                      # second axis: v_y or Ẏ, same units
    ...
    [limits.yaw]                    # third axis: ω_R = θ̇ [rad/s, rad/s², rad/s³]
    ...

    [[segments]]
    target_velocity = [1.0, 0.2, 0.0]   # [m/s, m/s, rad/s] in ``frame``
    hold_s = 3.0                        # [s]

Segment semantics: the profile starts at rest. Each segment moves, jerk-limited, from the
previous target (at zero acceleration) to its own ``target_velocity`` and then *holds* it for
``hold_s`` seconds after reaching it; a segment therefore lasts (Ruckig transition time +
``hold_s``). ``max_velocity`` bounds the targets (a target above it is an input error); Ruckig's
velocity interface uses ``max_acceleration`` and ``max_jerk``.

Errors (unknown key, missing key, wrong type, non-finite number, non-positive limit, negative
hold, empty segment list, target above its velocity limit, TOML syntax) raise ``ValueError``
naming the file and the offending key; a file either loads completely or not at all.
"""

from __future__ import annotations

import enum
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from mecanum_mpc.messages import plain
from mecanum_mpc.toml_files import check_keys, read_toml, resolve_file
from mecanum_mpc.validation import positive_number, real_number

AXIS_KEYS = ("x", "y", "yaw")
"""Keys of the ``[limits.*]`` tables, in the order of the velocity vector."""

_LIMIT_KEYS = ("max_velocity", "max_acceleration", "max_jerk")
_SEGMENT_KEYS = ("target_velocity", "hold_s")
_TOP_KEYS = ("name", "description", "frame", "limits", "segments")


class TargetFrame(enum.Enum):
    """The frame in which a scenario's target velocities are given.

    BODY: (v_x, v_y, ω_R) in the platform frame, eq. (1). WORLD: (Ẋ, Ẏ, θ̇) in the fixed frame;
    the reference turns them into body-frame velocities along the planned heading θ.
    """

    BODY = "body"
    WORLD = "world"


def _key_error(key: str, problem: str) -> ValueError:
    return ValueError(f"key '{key}': {problem}")


def _check_real(key: str, value: object) -> float:
    return real_number(key, value, _key_error, show=plain)


def _check_positive(key: str, value: object) -> float:
    return positive_number(key, value, _key_error, show=plain)


@dataclass(frozen=True)
class AxisLimits:
    """Kinematic limits of one axis, in the scenario's frame.

    Attributes
    ----------
    max_velocity : bound on |target| [m/s or rad/s]
    max_acceleration : Ruckig's acceleration limit [m/s² or rad/s²]
    max_jerk : Ruckig's jerk limit [m/s³ or rad/s³]
    """

    max_velocity: float
    max_acceleration: float
    max_jerk: float

    def __post_init__(self) -> None:
        for name in _LIMIT_KEYS:
            object.__setattr__(self, name, _check_positive(name, getattr(self, name)))


@dataclass(frozen=True)
class Segment:
    """One leg of a scenario: go to ``target_velocity`` and hold it for ``hold_s``.

    Attributes
    ----------
    target_velocity : tuple of 3 floats  [m/s, m/s, rad/s] in the scenario's frame
    hold_s : time the target is held after the jerk-limited transition reaches it [s], >= 0
    """

    target_velocity: tuple[float, float, float]
    hold_s: float

    def __post_init__(self) -> None:
        target = self.target_velocity
        if isinstance(target, str | bytes) or not isinstance(target, Sequence | np.ndarray):
            raise ValueError(f"key 'target_velocity': must be 3 numbers, got {target!r}")
        if len(target) != 3:
            raise ValueError(f"key 'target_velocity': must hold 3 numbers, got {len(target)}")
        values = tuple(_check_real(f"target_velocity[{k}]", v) for k, v in enumerate(target))
        object.__setattr__(self, "target_velocity", values)
        hold = _check_real("hold_s", self.hold_s)
        if hold < 0.0:
            raise ValueError(f"key 'hold_s': must be >= 0 s, got {plain(hold)}")
        object.__setattr__(self, "hold_s", hold)


@dataclass(frozen=True)
class Scenario:
    """A named reference scenario (see the module docstring for the file format).

    Attributes
    ----------
    name, description : text
    limits : 3 :class:`AxisLimits`, for axes (x, y, yaw) of ``frame``
    frame : :class:`TargetFrame` of the targets
    segments : non-empty tuple of :class:`Segment`, driven in order from rest
    source : the file it was loaded from, ``None`` when built in code
    """

    name: str
    description: str
    limits: tuple[AxisLimits, AxisLimits, AxisLimits]
    frame: TargetFrame
    segments: tuple[Segment, ...]
    source: Path | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise ValueError(f"key 'name': must be a non-empty string, got {self.name!r}")
        if not isinstance(self.description, str):
            raise ValueError(f"key 'description': must be a string, got {self.description!r}")
        if not isinstance(self.frame, TargetFrame):
            raise ValueError(f"key 'frame': must be a TargetFrame, got {self.frame!r}")
        limits = tuple(self.limits)
        if len(limits) != 3 or not all(isinstance(lim, AxisLimits) for lim in limits):
            raise ValueError("key 'limits': must be 3 AxisLimits (x, y, yaw)")
        object.__setattr__(self, "limits", limits)
        segments = tuple(self.segments)
        if not segments:
            raise ValueError("key 'segments': must hold at least one segment")
        if not all(isinstance(seg, Segment) for seg in segments):
            raise ValueError("key 'segments': every entry must be a Segment")
        object.__setattr__(self, "segments", segments)
        vmax = self.max_velocity
        for j, seg in enumerate(segments):
            for k in range(3):
                if abs(seg.target_velocity[k]) > vmax[k]:
                    raise ValueError(
                        f"key 'segments[{j}].target_velocity': component {k} = "
                        f"{plain(seg.target_velocity[k])} exceeds "
                        f"limits.{AXIS_KEYS[k]}.max_velocity = {plain(vmax[k])}"
                    )

    @property
    def max_velocity(self) -> NDArray[np.float64]:
        """Velocity limits, shape (3,)  [m/s, m/s, rad/s]."""
        return np.array([lim.max_velocity for lim in self.limits])

    @property
    def max_acceleration(self) -> NDArray[np.float64]:
        """Acceleration limits, shape (3,)  [m/s², m/s², rad/s²]."""
        return np.array([lim.max_acceleration for lim in self.limits])

    @property
    def max_jerk(self) -> NDArray[np.float64]:
        """Jerk limits, shape (3,)  [m/s³, m/s³, rad/s³]."""
        return np.array([lim.max_jerk for lim in self.limits])

    @property
    def targets(self) -> NDArray[np.float64]:
        """All segment targets, shape (n_segments, 3)  [m/s, m/s, rad/s] in ``frame``."""
        return np.array([seg.target_velocity for seg in self.segments])

    @property
    def label(self) -> str:
        """The name and, when loaded from a file, the file: for error messages."""
        return f"'{self.name}'" + (f" ({self.source})" if self.source is not None else "")


# Locating the shipped scenarios --------------------------------------------------------------
def _scenario_dir_candidates() -> list[Path]:
    here = Path(__file__).resolve().parent
    # Source checkout / editable install: the top-level folder beside the package. Installed
    # wheel: the data-files copy under the installation prefix (pyproject
    # [tool.setuptools.data-files] "share/mecanum_mpc/trajectories").
    prefixes = [Path(sys.prefix), Path(sys.base_prefix)]
    try:
        import site

        prefixes.append(Path(site.getuserbase()))
    except (ImportError, AttributeError):  # pragma: no cover - stripped-down interpreters
        pass
    return [here.parent / "trajectories"] + [
        prefix / "share" / "mecanum_mpc" / "trajectories" for prefix in prefixes
    ]


def _find_scenario_dir() -> Path:
    candidates = _scenario_dir_candidates()
    for candidate in candidates:
        if candidate.is_dir() and any(candidate.glob("*.toml")):
            return candidate
    return candidates[0]


SCENARIO_DIR: Path = _find_scenario_dir()
"""Folder of the shipped scenario files (the repository's ``trajectories/``)."""


def list_scenarios() -> tuple[str, ...]:
    """Names of the shipped scenarios (file stems in :data:`SCENARIO_DIR`), sorted."""
    return tuple(sorted(p.stem for p in SCENARIO_DIR.glob("*.toml")))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a shipped scenario by name, or a user's TOML file by path.

    Parameters
    ----------
    name_or_path : a name from :func:`list_scenarios`, or a path to a ``.toml`` file.

    Raises
    ------
    ValueError
        Unknown name, missing file, TOML syntax error, or any invalid content; the message
        names the file and the offending key.
    """
    path = resolve_file(name_or_path, SCENARIO_DIR, "scenario", list_scenarios)
    data = read_toml(path, "scenario")
    try:
        return _parse(data, path)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None


def _check_keys(table: Mapping[str, object], allowed: tuple[str, ...], where: str) -> None:
    """Every key of a scenario table is required (:func:`~mecanum_mpc.toml_files.check_keys`)."""
    check_keys(table, allowed, (), where, missing_hint=_misplaced)


def _misplaced(table: Mapping[str, object], key: str) -> str:
    """Where a missing key went instead, if TOML put it into a table: a key written after a
    ``[table]`` header belongs to that table (``segments = []`` below ``[limits.yaw]`` is
    ``limits.yaw.segments``)."""
    for name, value in table.items():
        if not isinstance(value, Mapping):
            continue
        if key in value:
            empty = " (it is empty, too: a scenario needs at least one [[segments]] table)"
            return (
                f": it is inside [{name}] (in TOML a key after a [table] header belongs to "
                f"that table); move '{key} = ...' above the first [table] header"
                + (empty if key == "segments" and value[key] == [] else "")
            )
        found = _misplaced(value, key)
        if found:
            return found.replace("inside [", f"inside [{name}.", 1)
    return ""


def _check_table(value: object, key: str) -> Mapping[str, object]:
    if not isinstance(value, Mapping):
        raise ValueError(f"key '{key}': must be a table, got {value!r}")
    return value


def _parse(data: Mapping[str, object], path: Path) -> Scenario:
    _check_keys(data, _TOP_KEYS, "")
    for key in ("name", "description"):
        if not isinstance(data[key], str):
            raise ValueError(f"key '{key}': must be a string, got {data[key]!r}")
    if not data["name"].strip():
        raise ValueError("key 'name': must not be empty")
    frames = {frame.value: frame for frame in TargetFrame}
    if data["frame"] not in frames:
        raise ValueError(f"key 'frame': must be one of {sorted(frames)}, got {data['frame']!r}")

    limits_table = _check_table(data["limits"], "limits")
    _check_keys(limits_table, AXIS_KEYS, "limits")
    limits = []
    for axis in AXIS_KEYS:
        table = _check_table(limits_table[axis], f"limits.{axis}")
        _check_keys(table, _LIMIT_KEYS, f"limits.{axis}")
        values = {k: _check_positive(f"limits.{axis}.{k}", table[k]) for k in _LIMIT_KEYS}
        limits.append(AxisLimits(**values))

    raw_segments = data["segments"]
    if not isinstance(raw_segments, list):
        raise ValueError(f"key 'segments': must be an array of tables, got {raw_segments!r}")
    if not raw_segments:
        raise ValueError("key 'segments': must hold at least one segment, got none")
    segments = []
    for j, raw in enumerate(raw_segments):
        where = f"segments[{j}]"
        table = _check_table(raw, where)
        _check_keys(table, _SEGMENT_KEYS, where)
        target = table["target_velocity"]
        if not isinstance(target, list) or len(target) != 3:
            raise ValueError(
                f"key '{where}.target_velocity': must be an array of 3 numbers, got {target!r}"
            )
        values = [_check_real(f"{where}.target_velocity[{k}]", v) for k, v in enumerate(target)]
        hold = _check_real(f"{where}.hold_s", table["hold_s"])
        if hold < 0.0:
            raise ValueError(f"key '{where}.hold_s': must be >= 0 s, got {plain(hold)}")
        segments.append(Segment(target_velocity=tuple(values), hold_s=hold))

    return Scenario(
        name=data["name"],
        description=data["description"],
        limits=tuple(limits),
        frame=frames[data["frame"]],
        segments=tuple(segments),
        source=path,
    )
