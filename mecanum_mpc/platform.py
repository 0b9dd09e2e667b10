"""The description of a planar Mecanum or omni-wheel platform with n >= 3 driven wheels.

A :class:`Platform` is the robot: its body (mass, yaw inertia, CG height, floor friction, supply
voltage) and a tuple of :class:`Wheel` s, each with its own position, drive direction, roller
angle, wheel and gear, and :class:`Motor` (Tab. 2's motor by default). Everything is SI; angles
are radians. The paper's robot is :meth:`Platform.from_params` of ``PlatformParams()``, and the
shipped presets (``mecanum_mpc/platforms/*.toml``) are loaded by :mod:`mecanum_mpc.platform_file`.

Geometry of wheel i (DESIGN.md section 5). The wheel touches the ground at p_i = (x_i, y_i) in
the body frame. For a positive motor speed its hub rolls along d_i = (cos δ_i, sin δ_i), δ_i the
*drive angle*. The axis of the roller in ground contact is r_i = d_i turned counter-clockwise by
the *roller angle* γ_i: r_i = (cos(δ_i + γ_i), sin(δ_i + γ_i)). The free roller absorbs the
contact velocity across r_i and the wheel carries the component along it,

    (R_i/n_i)·φ_i·cos γ_i = v_c,i · r_i,      v_c,i = (v_x − ω·y_i, v_y + ω·x_i),

so a Mecanum wheel has |γ| = 45° and an omni wheel, whose rollers lie along the rim, γ = 0.
(The usual names "45° Mecanum" and "90° omni wheel" measure the roller from the *axle*; here γ
is measured from the rolling direction, which is what makes cos γ the factor above. cos γ = 0,
rollers parallel to the axle, is a wheel that carries nothing and is refused.) A contact force
of the wheel acts along r_i, with the lever R_i·cos γ_i/n_i at the motor shaft.

The paper's robot (``kinematics.py``): ϑ = (30°, 150°, 270°), p_i = L·(cos ϑ_i, sin ϑ_i), axle
ξ_i = ϑ_i + 45°, so δ_i = ξ_i − 90° = ϑ_i − 45° and γ_i = −45° (the roller axes tangential to
the wheel circle).
"""

from __future__ import annotations

import dataclasses
import enum
import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from mecanum_mpc.load_transfer import LoadDistribution, LoadError
from mecanum_mpc.params import G_CM2, KG_CM2, MH, MM, MNM, RPM, PlatformParams
from mecanum_mpc.validation import non_negative_number, positive_number, real_number

FloatArray = NDArray[np.float64]

# Relative tolerance below which a singular value of K counts as zero (a wheel layout that
# cannot produce some body velocity) and |cos γ| counts as zero.
RANK_TOLERANCE = 1e-9


class PlatformError(ValueError):
    """Invalid platform data; ``field`` is the dotted name of the offending field.

    ``str(error)`` reads "<field> <problem>"; the file loader turns it into
    "<file>: key '<key>': <problem>".
    """

    def __init__(self, field_name: str, problem: str) -> None:
        super().__init__(f"{field_name} {problem}")
        self.field = field_name
        self.problem = problem


class RollerType(enum.Enum):
    """What a wheel's roller angle makes of it (|γ| = 45°: Mecanum; γ = 0: omni)."""

    MECANUM = "mecanum"
    OMNI = "omni"
    OTHER = "other"


_KIND = "a real number"  # the wording the platform's messages have always had


def _real(name: str, value: object) -> float:
    return real_number(name, value, PlatformError, kind=_KIND)


def _positive(name: str, value: object) -> float:
    return positive_number(name, value, PlatformError, kind=_KIND)


def _non_negative(name: str, value: object) -> float:
    return non_negative_number(name, value, PlatformError, kind=_KIND)


def _check_fields(obj: object, positive: tuple[str, ...], non_negative: tuple[str, ...]) -> None:
    """Validate and normalise (to float) the named fields of a frozen dataclass."""
    for name in positive:
        object.__setattr__(obj, name, _positive(name, getattr(obj, name)))
    for name in non_negative:
        object.__setattr__(obj, name, _non_negative(name, getattr(obj, name)))


def _nested(prefix: str, error: PlatformError) -> PlatformError:
    return PlatformError(f"{prefix}.{error.field}", error.problem)


@dataclass(frozen=True)
class Motor:
    """A DC motor, eqs. (18)–(19); defaults are Tab. 2 in SI units.

    Attributes
    ----------
    inductance_h : L_A [H] (0.28 mH).
    resistance_ohm : R_A [Ω] (1.53 Ω).
    speed_constant_rad_per_vs : k_n [rad/(s·V)] (240 rpm/V); back-EMF = ω/k_n.
    torque_constant_nm_per_a : k_m [N·m/A] (39.8 mNm/A).
    damping_nms : b, viscous damping at the shaft [N·m·s] (0.0461 mNm·s); may be zero.
    rotor_inertia_kgm2 : J_M [kg·m²] (32.9 g·cm²).
    """

    inductance_h: float = 0.28 * MH
    resistance_ohm: float = 1.53
    speed_constant_rad_per_vs: float = 240.0 * RPM
    torque_constant_nm_per_a: float = 39.8 * MNM
    damping_nms: float = 0.0461 * MNM
    rotor_inertia_kgm2: float = 32.9 * G_CM2

    def __post_init__(self) -> None:
        _check_fields(
            self,
            ("inductance_h", "resistance_ohm", "speed_constant_rad_per_vs"),
            ("damping_nms", "rotor_inertia_kgm2"),
        )
        object.__setattr__(
            self,
            "torque_constant_nm_per_a",
            _positive("torque_constant_nm_per_a", self.torque_constant_nm_per_a),
        )


def _roller_angle_problem(gamma: float) -> str:
    """Why γ is refused, with the convention spelled out (the usual "90° omni wheel" is γ = 0)."""
    degrees = math.degrees(gamma)
    convention = (
        "γ is measured from the wheel's rolling direction, not from its axle: an omni wheel "
        "(rollers along the rim, the usual '90° omni wheel') is γ = 0 and a Mecanum wheel "
        "γ = ±45° (roller_angle_deg = 0 or ±45 in a platform file)"
    )
    if abs(math.cos(gamma)) < RANK_TOLERANCE:
        return (
            f"is {degrees:g}°, so cos γ = 0: rollers parallel to the axle, the wheel carries "
            f"nothing; {convention}"
        )
    return f"must lie in (−90°, 90°), got {degrees:g}°; {convention}"


@dataclass(frozen=True)
class Wheel:
    """One driven wheel: where it is, which way it rolls, its rollers, gear and motor.

    Attributes
    ----------
    x_m, y_m : contact point p_i in the body frame [m].
    drive_angle_rad : δ_i, direction d_i = (cos δ, sin δ) in which the hub rolls for a
        positive motor speed [rad].
    roller_angle_rad : γ_i, the contact roller's axis r_i is d_i turned counter-clockwise by
        γ_i [rad], in (−π/2, π/2): ±π/4 Mecanum, 0 omni.
    wheel_radius_m : R_i [m].
    gear_ratio : n_i, motor speed / wheel speed [-].
    wheel_inertia_kgm2 : J_w about the axle [kg·m²].
    gear_inertia_kgm2 : J_g, wheel side as in eq. (9) [kg·m²].
    motor : the wheel's :class:`Motor`.
    """

    x_m: float
    y_m: float
    drive_angle_rad: float
    roller_angle_rad: float
    wheel_radius_m: float = 61.0 * MM
    gear_ratio: float = 14.0
    wheel_inertia_kgm2: float = 7.44 * KG_CM2
    gear_inertia_kgm2: float = 0.8 * G_CM2
    motor: Motor = field(default_factory=Motor)

    def __post_init__(self) -> None:
        for name in ("x_m", "y_m", "drive_angle_rad"):
            object.__setattr__(self, name, _real(name, getattr(self, name)))
        gamma = _real("roller_angle_rad", self.roller_angle_rad)
        if abs(math.cos(gamma)) < RANK_TOLERANCE or not -math.pi / 2 < gamma < math.pi / 2:
            raise PlatformError("roller_angle_rad", _roller_angle_problem(gamma))
        object.__setattr__(self, "roller_angle_rad", gamma)
        _check_fields(
            self, ("wheel_radius_m", "gear_ratio"), ("wheel_inertia_kgm2", "gear_inertia_kgm2")
        )
        if not isinstance(self.motor, Motor):
            raise PlatformError("motor", f"must be a Motor, got {self.motor!r}")

    @property
    def position(self) -> FloatArray:
        """p_i, shape (2,) [m]."""
        return np.array([self.x_m, self.y_m])

    @property
    def rolling_direction(self) -> FloatArray:
        """d_i, shape (2,) [-]."""
        return np.array([math.cos(self.drive_angle_rad), math.sin(self.drive_angle_rad)])

    @property
    def roller_axis(self) -> FloatArray:
        """r_i, shape (2,) [-]: also the direction of the contact force."""
        angle = self.drive_angle_rad + self.roller_angle_rad
        return np.array([math.cos(angle), math.sin(angle)])

    @property
    def contact_lever_m(self) -> float:
        """R_i·cos γ_i / n_i [m]: contact velocity along r_i per motor speed, and the motor
        torque per unit contact force."""
        return self.wheel_radius_m * math.cos(self.roller_angle_rad) / self.gear_ratio

    @property
    def drive_inertia_kgm2(self) -> float:
        """J_u,i = J_M + (J_w + J_g)/n², eq. (9), referred to the motor shaft [kg·m²]."""
        return (
            self.motor.rotor_inertia_kgm2
            + (self.wheel_inertia_kgm2 + self.gear_inertia_kgm2) / self.gear_ratio**2
        )

    @property
    def roller_type(self) -> RollerType:
        """MECANUM for |γ| = 45°, OMNI for γ = 0 (to 1e-9 rad), else OTHER."""
        gamma = abs(self.roller_angle_rad)
        if abs(gamma - math.pi / 4) < 1e-9:
            return RollerType.MECANUM
        if gamma < 1e-9:
            return RollerType.OMNI
        return RollerType.OTHER


@dataclass(frozen=True)
class Platform:
    """A planar platform of n >= 3 driven Mecanum or omni wheels (SI units).

    Attributes
    ----------
    name : short identifier (a preset's file stem).
    description : one line.
    wheels : tuple of n >= 3 :class:`Wheel`.
    mass_kg : m, the whole robot [kg].
    yaw_inertia_kgm2 : J_R, body yaw inertia about the centre of gravity [kg·m²].
    cg_height_m : h, height of the centre of gravity above the floor [m]; 0 is the paper's case
        (no load transfer). The wheel positions are relative to the centre of gravity, which
        sets the normal loads (:attr:`load_distribution`, :mod:`mecanum_mpc.load_transfer`).
    friction_coefficient : μ, wheel–floor Coulomb friction [-].
    supply_voltage_v : U_max [V].
    gravity_m_per_s2 : g [m/s²].

    Validation raises :class:`PlatformError` (a ``ValueError``) naming the field for numbers
    that are not physical, fewer than three wheels, cos γ = 0, and a wheel layout whose
    kinematics have rank < 3 (the platform cannot move in every direction), contact points on
    one line, and a centre of gravity outside the wheels (a wheel unloaded at rest).
    """

    name: str
    description: str
    wheels: tuple[Wheel, ...]
    mass_kg: float
    yaw_inertia_kgm2: float
    cg_height_m: float = 0.0
    friction_coefficient: float = 0.8
    supply_voltage_v: float = 24.0
    gravity_m_per_s2: float = 9.81

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise PlatformError("name", f"must be a non-empty string, got {self.name!r}")
        if not isinstance(self.description, str):
            raise PlatformError("description", f"must be a string, got {self.description!r}")
        wheels = tuple(self.wheels)
        if len(wheels) < 3:
            raise PlatformError(
                "wheels", f"must hold at least 3 wheels to move in 3 directions, got {len(wheels)}"
            )
        for k, wheel in enumerate(wheels):
            if not isinstance(wheel, Wheel):
                raise PlatformError(f"wheels[{k}]", f"must be a Wheel, got {wheel!r}")
        object.__setattr__(self, "wheels", wheels)
        _check_fields(
            self,
            (
                "mass_kg",
                "yaw_inertia_kgm2",
                "friction_coefficient",
                "supply_voltage_v",
                "gravity_m_per_s2",
            ),
            ("cg_height_m",),
        )
        self._check_rank()
        try:
            self.load_distribution  # noqa: B018 -- validates the support
        except LoadError as exc:
            raise PlatformError("wheels", str(exc)) from None

    def _check_rank(self) -> None:
        from mecanum_mpc import kinematics  # kinematics reads Platform; imported here, not above

        K = kinematics.speed_matrix(self)
        _, sigma, vt = np.linalg.svd(K)
        rank = int(np.sum(sigma > RANK_TOLERANCE * sigma[0]))
        if rank < 3:
            lost = np.array2string(vt[-1], precision=3, suppress_small=True)
            raise PlatformError(
                "wheels",
                f"give kinematics of rank {rank} < 3: the platform cannot move in every "
                f"direction (no wheel turns for the body velocity (v_x, v_y, ω) ∝ {lost})",
            )

    # Sizes and summaries ----------------------------------------------------------------
    @property
    def n_wheels(self) -> int:
        """n, the number of driven wheels."""
        return len(self.wheels)

    @property
    def roller_types(self) -> tuple[RollerType, ...]:
        """Each wheel's :class:`RollerType`."""
        return tuple(w.roller_type for w in self.wheels)

    @property
    def roller_summary(self) -> str:
        """'mecanum', 'omni' or 'mixed'/'other': what the wheels are, for listings."""
        kinds = set(self.roller_types)
        if len(kinds) == 1:
            return kinds.pop().value
        return "mixed"

    @property
    def load_distribution(self) -> LoadDistribution:
        """The normal loads' dependence on the acceleration (:mod:`mecanum_mpc.load_transfer`)."""
        positions = np.array([[w.x_m, w.y_m] for w in self.wheels])
        return LoadDistribution.of(positions, self.cg_height_m, self.gravity_m_per_s2)

    @property
    def normal_loads_n(self) -> FloatArray:
        """N_i at rest, shape (n,) [N]: m·g/n when the wheels are centred on the CG (eq. 33)."""
        return self.load_distribution.normal_loads(self.mass_kg)

    def normal_loads_at(self, acceleration: NDArray) -> FloatArray:
        """N_i under the inertial acceleration a of the CG, shape (2,) or (k, 2) [m/s²] in body
        axes: shape (n,) or (k, n) [N]; negative entries are wheels that lift."""
        return self.load_distribution.normal_loads(self.mass_kg, acceleration)

    def replace(self, **changes: object) -> Platform:
        """Copy with some fields changed (validated like a new object)."""
        return dataclasses.replace(self, **changes)

    def with_payload(self, payload_kg: float, payload_yaw_inertia_kgm2: float = 0.0) -> Platform:
        """Copy carrying an extra payload at the centre of gravity [kg, kg·m²], both >= 0.

        The payload sits at the CG, so the CG height stays (a payload on top would raise it:
        give ``replace(cg_height_m=...)`` as well).
        """
        payload_kg = _non_negative("payload_kg", payload_kg)
        payload_j = _non_negative("payload_yaw_inertia_kgm2", payload_yaw_inertia_kgm2)
        return self.replace(
            mass_kg=self.mass_kg + payload_kg, yaw_inertia_kgm2=self.yaw_inertia_kgm2 + payload_j
        )

    # The paper's robot --------------------------------------------------------------------
    @classmethod
    def from_params(cls, params: PlatformParams, name: str = "kubela2008") -> Platform:
        """The platform that ``params`` describes (the paper's three-wheel geometry).

        Wheel i at L·(cos ϑ_i, sin ϑ_i), drive angle δ_i = ξ_i − 90° = ϑ_i + α − 90° and roller
        angle γ_i = −α (the roller axes tangential to the wheel circle, ``kinematics.py``).
        """
        motor = Motor(
            inductance_h=params.inductance_h,
            resistance_ohm=params.resistance_ohm,
            speed_constant_rad_per_vs=params.speed_constant_rad_per_vs,
            torque_constant_nm_per_a=params.torque_constant_nm_per_a,
            damping_nms=params.damping_nms,
            rotor_inertia_kgm2=params.motor_inertia_kgm2,
        )
        alpha = params.roller_angle_rad
        wheels = tuple(
            Wheel(
                x_m=params.platform_radius_m * math.cos(theta),
                y_m=params.platform_radius_m * math.sin(theta),
                drive_angle_rad=theta + alpha - math.pi / 2,
                roller_angle_rad=-alpha,
                wheel_radius_m=params.wheel_radius_m,
                gear_ratio=params.gear_ratio,
                wheel_inertia_kgm2=params.wheel_inertia_kgm2,
                gear_inertia_kgm2=params.gear_inertia_kgm2,
                motor=motor,
            )
            for theta in params.wheel_angles_rad
        )
        return cls(
            name=name,
            description="Kubela, Pochylý, Knoflíček (2008): three Mecanum wheels at 120°",
            wheels=wheels,
            mass_kg=params.mass_kg,
            yaw_inertia_kgm2=params.yaw_inertia,
            friction_coefficient=params.friction_coefficient,
            supply_voltage_v=params.supply_voltage_v,
            gravity_m_per_s2=params.gravity_m_per_s2,
        )

    def to_params(self, rtol: float = 1e-9) -> PlatformParams:
        """The :class:`PlatformParams` of a platform of the paper's kind.

        The paper's kind: three identical drives on a circle, each with roller angle −α and the
        roller axis tangential to the circle (``from_params`` of the result reproduces this
        platform to ``rtol``). Anything else raises ``ValueError`` saying why; then use the
        platform itself (``PlatformModel(platform)``).
        """
        first = self.wheels[0]
        if self.n_wheels != 3:
            raise ValueError(
                f"platform {self.name!r} has {self.n_wheels} wheels; PlatformParams describes "
                "only the paper's three-wheel robot"
            )
        same = ("wheel_radius_m", "gear_ratio", "wheel_inertia_kgm2", "gear_inertia_kgm2")
        for wheel in self.wheels[1:]:
            if wheel.motor != first.motor or any(
                getattr(wheel, k) != getattr(first, k) for k in same
            ):
                raise ValueError(
                    f"platform {self.name!r} has wheels with different drives or motors; "
                    "PlatformParams holds one drive for all three"
                )
        radius = float(np.hypot(first.x_m, first.y_m))
        try:
            params = PlatformParams(
                mass_kg=self.mass_kg,
                platform_radius_m=radius,
                wheel_radius_m=first.wheel_radius_m,
                motor_inertia_kgm2=first.motor.rotor_inertia_kgm2,
                wheel_inertia_kgm2=first.wheel_inertia_kgm2,
                gear_inertia_kgm2=first.gear_inertia_kgm2,
                gear_ratio=first.gear_ratio,
                inductance_h=first.motor.inductance_h,
                resistance_ohm=first.motor.resistance_ohm,
                speed_constant_rad_per_vs=first.motor.speed_constant_rad_per_vs,
                torque_constant_nm_per_a=first.motor.torque_constant_nm_per_a,
                damping_nms=first.motor.damping_nms,
                friction_coefficient=self.friction_coefficient,
                gravity_m_per_s2=self.gravity_m_per_s2,
                yaw_inertia_kgm2=self.yaw_inertia_kgm2,
                supply_voltage_v=self.supply_voltage_v,
                wheel_angles_rad=tuple(
                    math.atan2(w.y_m, w.x_m) % (2 * math.pi) for w in self.wheels
                ),
                roller_angle_rad=-first.roller_angle_rad,
            )
        except ValueError as exc:
            raise ValueError(
                f"platform {self.name!r} is not of the paper's kind ({exc}); PlatformParams "
                "cannot describe it"
            ) from None
        if self.cg_height_m != 0.0 or not _close(Platform.from_params(params), self, rtol):
            raise ValueError(
                f"platform {self.name!r} is not of the paper's kind (wheels on one circle, "
                "roller axes tangential to it, CG height 0); PlatformParams cannot describe it"
            )
        return params


def _close(a: Platform, b: Platform, rtol: float) -> bool:
    """Same wheels and body to a relative tolerance (angles compared as unit vectors)."""
    body = ("mass_kg", "yaw_inertia_kgm2", "friction_coefficient", "supply_voltage_v")
    if any(not math.isclose(getattr(a, k), getattr(b, k), rel_tol=rtol) for k in body):
        return False
    scale = max(float(np.hypot(w.x_m, w.y_m)) for w in a.wheels)
    for wa, wb in zip(a.wheels, b.wheels, strict=True):
        if not np.allclose(wa.position, wb.position, rtol=0.0, atol=rtol * scale):
            return False
        for vec in ("rolling_direction", "roller_axis"):
            if not np.allclose(getattr(wa, vec), getattr(wb, vec), rtol=0.0, atol=rtol):
                return False
        scalars = ("wheel_radius_m", "gear_ratio", "drive_inertia_kgm2")
        if any(not math.isclose(getattr(wa, k), getattr(wb, k), rel_tol=rtol) for k in scalars):
            return False
        if wa.motor != wb.motor and not all(
            math.isclose(getattr(wa.motor, k), getattr(wb.motor, k), rel_tol=rtol)
            for k in Motor.__dataclass_fields__
        ):
            return False
    return True


def platforms_close(a: Platform, b: Platform, rtol: float = 1e-12) -> bool:
    """True when two platforms have the same wheels, drives and body to ``rtol``.

    Angles are compared through their unit vectors, so δ and δ + 2π are the same platform.
    """
    return a.n_wheels == b.n_wheels and _close(a, b, rtol)
