"""The floor under the wheels: friction that varies with place and wheel (a wet strip, a rug).

A :class:`FloorMap` is a base friction coefficient μ, a stack of patches in world coordinates
(axis-aligned :class:`RectanglePatch` es and :class:`DiscPatch` es, each with its own μ; a later
patch lies on top of an earlier one) and optional per-wheel overrides (:class:`WheelFriction`:
that wheel sees its own μ everywhere, e.g. a worn or different tread). Lookups are vectorised:
:meth:`FloorMap.friction_at` takes world points, :meth:`FloorMap.wheel_friction` the body pose
and the wheels' contact points in the body frame. Points on a patch's edge are inside it.

Floor files (``--floor FILE.toml``; shipped examples in ``mecanum_mpc/floors/``). Lengths in
metres in the world frame (X, Y) in which the robot starts at the origin facing +X::

    name = "wet_strip"
    description = "one line"
    friction_coefficient = 0.8     # μ outside every patch, required

    [[patches]]                    # optional, any number, in order: later ones lie on top
    shape = "rectangle"            # "rectangle" or "disc"
    name = "wet strip"             # optional
    friction_coefficient = 0.3
    x_min_m = 0.8                  # rectangle: x_min_m < x_max_m, y_min_m < y_max_m;
    x_max_m = 1.4                  # ±inf (TOML inf) gives strips and half-planes
    y_min_m = -inf
    y_max_m = inf

    [[patches]]
    shape = "disc"
    friction_coefficient = 0.25
    centre_x_m = 2.0               # disc: centre (finite) and radius_m > 0
    centre_y_m = 0.5
    radius_m = 0.4

    [[wheel_overrides]]            # optional: wheel k (0-based, as wheels[k] in the
    wheel_index = 2                # platform file) sees this μ wherever it is
    friction_coefficient = 0.5

Errors (unknown key, missing key, wrong type, μ <= 0 or not finite, an empty or inverted
rectangle, a non-positive radius, an unknown shape, a wheel index given twice, TOML syntax)
raise ``ValueError`` naming the file and the key, in one line ("<file>: key
'patches[1].radius_m': must be > 0, got -0.4"); a file loads completely or not at all. A
wheel index beyond the platform's wheels is reported when the floor is used with it.
"""

from __future__ import annotations

import enum
import numbers
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from mecanum_mpc.toml_files import KeyProblem, check_keys, read_toml, resolve_file
from mecanum_mpc.validation import positive_number, real_number

FloatArray = NDArray[np.float64]

FLOOR_DIR = Path(__file__).resolve().parent / "floors"
"""The shipped example floors, ``<name>.toml``."""


class FloorError(ValueError):
    """Invalid floor data; ``field`` is the dotted key, ``problem`` what is wrong with it."""

    def __init__(self, field_name: str, problem: str) -> None:
        super().__init__(f"{field_name} {problem}")
        self.field = field_name
        self.problem = problem


class PatchShape(enum.Enum):
    """The shape of a floor patch (the file's ``shape`` key)."""

    RECTANGLE = "rectangle"
    DISC = "disc"


def _real(name: str, value: object, *, allow_infinite: bool = False) -> float:
    return real_number(name, value, FloorError, allow_infinite=allow_infinite)


def _friction(name: str, value: object) -> float:
    return positive_number(name, value, FloorError)


def _text(name: str, value: object) -> str:
    if not isinstance(value, str):
        raise FloorError(name, f"must be a string, got {value!r}")
    return value


def _nested(prefix: str, error: FloorError) -> FloorError:
    return FloorError(f"{prefix}.{error.field}", error.problem)


@dataclass(frozen=True)
class RectanglePatch:
    """An axis-aligned rectangle of the world, x_min <= X <= x_max, y_min <= Y <= y_max [m].

    Bounds may be ±inf (a strip or a half-plane). ``friction_coefficient`` is its μ [-].
    """

    x_min_m: float
    x_max_m: float
    y_min_m: float
    y_max_m: float
    friction_coefficient: float
    name: str = ""

    @property
    def shape(self) -> PatchShape:
        """:attr:`PatchShape.RECTANGLE`."""
        return PatchShape.RECTANGLE

    def __post_init__(self) -> None:
        for key in ("x_min_m", "x_max_m", "y_min_m", "y_max_m"):
            object.__setattr__(self, key, _real(key, getattr(self, key), allow_infinite=True))
        for low, high in (("x_min_m", "x_max_m"), ("y_min_m", "y_max_m")):
            if not getattr(self, low) < getattr(self, high):
                raise FloorError(
                    high, f"must exceed {low} = {getattr(self, low)!r}, got {getattr(self, high)!r}"
                )
        mu = _friction("friction_coefficient", self.friction_coefficient)
        object.__setattr__(self, "friction_coefficient", mu)
        _text("name", self.name)

    def contains(self, x: NDArray, y: NDArray) -> NDArray[np.bool_]:
        """Whether world points (X, Y) [m] (broadcast arrays) lie in the rectangle (edges in)."""
        return (x >= self.x_min_m) & (x <= self.x_max_m) & (y >= self.y_min_m) & (y <= self.y_max_m)


@dataclass(frozen=True)
class DiscPatch:
    """A disc of the world, (X − X_c)² + (Y − Y_c)² <= r² [m]; ``friction_coefficient`` its μ."""

    centre_x_m: float
    centre_y_m: float
    radius_m: float
    friction_coefficient: float
    name: str = ""

    @property
    def shape(self) -> PatchShape:
        """:attr:`PatchShape.DISC`."""
        return PatchShape.DISC

    def __post_init__(self) -> None:
        for key in ("centre_x_m", "centre_y_m", "radius_m"):
            object.__setattr__(self, key, _real(key, getattr(self, key)))
        if self.radius_m <= 0.0:
            raise FloorError("radius_m", f"must be > 0, got {self.radius_m!r}")
        mu = _friction("friction_coefficient", self.friction_coefficient)
        object.__setattr__(self, "friction_coefficient", mu)
        _text("name", self.name)

    def contains(self, x: NDArray, y: NDArray) -> NDArray[np.bool_]:
        """Whether world points (X, Y) [m] (broadcast arrays) lie in the disc (edge in)."""
        return (x - self.centre_x_m) ** 2 + (y - self.centre_y_m) ** 2 <= self.radius_m**2


Patch = RectanglePatch | DiscPatch


@dataclass(frozen=True)
class WheelFriction:
    """Wheel ``wheel_index`` (0-based, the platform's order) sees μ = ``friction_coefficient``
    wherever it is (a worn or different tread), instead of the floor's."""

    wheel_index: int
    friction_coefficient: float

    def __post_init__(self) -> None:
        k = self.wheel_index
        if isinstance(k, bool) or not isinstance(k, numbers.Integral) or k < 0:
            raise FloorError("wheel_index", f"must be an integer >= 0, got {k!r}")
        object.__setattr__(self, "wheel_index", int(k))
        mu = _friction("friction_coefficient", self.friction_coefficient)
        object.__setattr__(self, "friction_coefficient", mu)


@dataclass(frozen=True)
class FloorMap:
    """A floor: base μ, patches on top of it (later over earlier), per-wheel overrides.

    Attributes
    ----------
    name : short identifier (a shipped floor's file stem).
    description : one line.
    friction_coefficient : μ outside every patch [-], > 0.
    patches : tuple of :class:`RectanglePatch` / :class:`DiscPatch`, in stacking order.
    wheel_overrides : tuple of :class:`WheelFriction`, at most one per wheel.

    Validation raises :class:`FloorError` (a ``ValueError``) naming the field.
    """

    name: str = "uniform"
    description: str = ""
    friction_coefficient: float = 0.8
    patches: tuple[Patch, ...] = ()
    wheel_overrides: tuple[WheelFriction, ...] = ()

    def __post_init__(self) -> None:
        if not _text("name", self.name).strip():
            raise FloorError("name", f"must be a non-empty string, got {self.name!r}")
        _text("description", self.description)
        mu = _friction("friction_coefficient", self.friction_coefficient)
        object.__setattr__(self, "friction_coefficient", mu)
        patches = tuple(self.patches)
        for k, patch in enumerate(patches):
            if not isinstance(patch, RectanglePatch | DiscPatch):
                raise FloorError(f"patches[{k}]", f"must be a patch, got {patch!r}")
        object.__setattr__(self, "patches", patches)
        overrides = tuple(self.wheel_overrides)
        seen: set[int] = set()
        for k, override in enumerate(overrides):
            if not isinstance(override, WheelFriction):
                raise FloorError(
                    f"wheel_overrides[{k}]", f"must be a WheelFriction, got {override!r}"
                )
            if override.wheel_index in seen:
                raise FloorError(
                    f"wheel_overrides[{k}].wheel_index",
                    f"repeats wheel {override.wheel_index} (one override per wheel)",
                )
            seen.add(override.wheel_index)
        object.__setattr__(self, "wheel_overrides", overrides)

    @classmethod
    def uniform(cls, friction_coefficient: float, name: str = "uniform") -> FloorMap:
        """A floor of one μ everywhere (what ``--mu`` describes)."""
        return cls(
            name=name,
            description=f"uniform, μ = {friction_coefficient:g}",
            friction_coefficient=friction_coefficient,
        )

    @property
    def is_uniform(self) -> bool:
        """True when every wheel sees the base μ everywhere (no patches, no overrides)."""
        return not self.patches and not self.wheel_overrides

    @property
    def friction_range(self) -> tuple[float, float]:
        """(lowest, highest) μ anywhere on the floor or under any overridden wheel [-]."""
        values = [self.friction_coefficient]
        values += [p.friction_coefficient for p in self.patches]
        values += [o.friction_coefficient for o in self.wheel_overrides]
        return min(values), max(values)

    def friction_at(self, x: NDArray | float, y: NDArray | float) -> FloatArray:
        """μ of the floor at world points (X, Y) [m], broadcast arrays of any shape [-].

        The topmost patch containing a point decides; outside all patches the base μ.
        """
        x, y = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
            raise ValueError("floor lookup: world coordinates must be finite")
        mu = np.full(x.shape, self.friction_coefficient)
        for patch in self.patches:
            mu = np.where(patch.contains(x, y), patch.friction_coefficient, mu)
        return mu

    def wheel_friction(self, pose: NDArray, wheel_positions_m: NDArray) -> FloatArray:
        """μ under each wheel for body pose(s), with the per-wheel overrides applied.

        Parameters
        ----------
        pose : shape (3,) or (k, 3)  [m, m, rad]: (X, Y, θ) of the body origin in the world.
        wheel_positions_m : shape (n, 2) [m]: the contact points p_i in the body frame.

        Returns
        -------
        μ : shape (n,) or (k, n) [-].
        """
        points = contact_points(pose, wheel_positions_m)
        mu = self.friction_at(points[..., 0], points[..., 1])
        n = points.shape[-2]
        for k, override in enumerate(self.wheel_overrides):
            if override.wheel_index >= n:
                raise ValueError(
                    f"floor {self.name!r}: key 'wheel_overrides[{k}].wheel_index': wheel "
                    f"{override.wheel_index} does not exist, the platform has {n} wheels "
                    f"(0..{n - 1})"
                )
            mu[..., override.wheel_index] = override.friction_coefficient
        return mu


def contact_points(pose: NDArray, wheel_positions_m: NDArray) -> FloatArray:
    """World coordinates of the contact points: P + R(θ)·p_i.

    pose : shape (3,) or (k, 3) [m, m, rad]; wheel_positions_m : shape (n, 2) [m].
    Returns shape (n, 2) or (k, n, 2) [m].
    """
    pose = np.asarray(pose, dtype=float)
    p = np.asarray(wheel_positions_m, dtype=float)
    if pose.shape[-1:] != (3,) or pose.ndim > 2:
        raise ValueError(f"pose must have shape (3,) or (k, 3), got {pose.shape}")
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"wheel_positions_m must have shape (n, 2), got {p.shape}")
    c, s = np.cos(pose[..., 2])[..., None], np.sin(pose[..., 2])[..., None]
    x = pose[..., 0:1] + c * p[:, 0] - s * p[:, 1]
    y = pose[..., 1:2] + s * p[:, 0] + c * p[:, 1]
    return np.stack([x, y], axis=-1)


# Floor files ---------------------------------------------------------------------------------
_TOP_REQUIRED = ("name", "description", "friction_coefficient")
_TOP_OPTIONAL = ("patches", "wheel_overrides")
_PATCH_KEYS = {
    PatchShape.RECTANGLE: ("x_min_m", "x_max_m", "y_min_m", "y_max_m"),
    PatchShape.DISC: ("centre_x_m", "centre_y_m", "radius_m"),
}
_PATCH_CLASS = {PatchShape.RECTANGLE: RectanglePatch, PatchShape.DISC: DiscPatch}


def list_floors() -> tuple[str, ...]:
    """Names of the shipped floors (file stems in :data:`FLOOR_DIR`), sorted."""
    return tuple(sorted(p.stem for p in FLOOR_DIR.glob("*.toml")))


def resolve_floor(name_or_path: str | Path) -> FloorMap:
    """A shipped floor by name (:func:`list_floors`) or a floor file by path (``NAME|FILE.toml``).

    Raises ``ValueError`` naming the file and key (unknown name, missing file, invalid content).
    """
    return load_floor(resolve_file(name_or_path, FLOOR_DIR, "floor", list_floors))


def load_floor(path: str | Path) -> FloorMap:
    """Load a floor file (format in the module docstring); errors name the file and the key."""
    path = Path(path)
    data = read_toml(path, "floor")
    try:
        return _parse(data)
    except FloorError as exc:
        raise ValueError(f"{path}: key '{exc.field}': {exc.problem}") from None


def _floor_key_error(problem: KeyProblem, key: str, detail: str) -> FloorError:
    return FloorError(key, f"is {problem.value}{detail}")


def _check_keys(
    table: Mapping[str, object], required: tuple[str, ...], optional: tuple[str, ...], where: str
) -> None:
    check_keys(table, required, optional, where, error=_floor_key_error)


def _tables(data: Mapping[str, object], key: str) -> list[Mapping[str, object]]:
    raw = data.get(key, [])
    if not isinstance(raw, list) or not all(isinstance(t, Mapping) for t in raw):
        raise FloorError(key, f"must be an array of tables ([[{key}]]), got {raw!r}")
    return raw


def _parse(data: Mapping[str, object]) -> FloorMap:
    _check_keys(data, _TOP_REQUIRED, _TOP_OPTIONAL, "")
    patches = [_patch(table, f"patches[{k}]") for k, table in enumerate(_tables(data, "patches"))]
    overrides = []
    for k, table in enumerate(_tables(data, "wheel_overrides")):
        where = f"wheel_overrides[{k}]"
        _check_keys(table, ("wheel_index", "friction_coefficient"), (), where)
        try:
            overrides.append(WheelFriction(**table))
        except FloorError as exc:
            raise _nested(where, exc) from None
    return FloorMap(
        name=_text("name", data["name"]),
        description=_text("description", data["description"]),
        friction_coefficient=data["friction_coefficient"],
        patches=tuple(patches),
        wheel_overrides=tuple(overrides),
    )


def _patch(table: Mapping[str, object], where: str) -> Patch:
    if "shape" not in table:
        raise FloorError(f"{where}.shape", 'is missing ("rectangle" or "disc")')
    shapes = {s.value: s for s in PatchShape}
    if table["shape"] not in shapes:
        raise FloorError(
            f"{where}.shape", f"must be one of {sorted(shapes)}, got {table['shape']!r}"
        )
    shape = shapes[table["shape"]]
    _check_keys(table, ("shape", "friction_coefficient", *_PATCH_KEYS[shape]), ("name",), where)
    values = {k: v for k, v in table.items() if k != "shape"}
    try:
        return _PATCH_CLASS[shape](**values)
    except FloorError as exc:
        raise _nested(where, exc) from None
