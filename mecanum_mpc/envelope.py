"""The platform's capability envelope: what the friction and voltage limits let a reference ask.

Friction (eqs. 33–35 with the roller-axis contact force, see :mod:`mecanum_mpc.model`). While
the wheels roll, the contact forces follow from the body's equation of motion
M_b·(v̇_b + ω_R × v_b) = Eᵀ·F, so the friction effort is linear in the *inertial* acceleration:

    u_m = A·(v̇_b + ω_R × v_b),     A = E⁻ᵀ·M_b / (μ·N),     ω_R × v_b = ω_R·(−v_y, v_x, 0).

The centripetal part ω_R × v_b is why turning eats traction (DESIGN.md): at speed, less of the
friction budget is left for accelerating.

Voltage (eqs. 18–19 at the quasi-steady current, i.e. with i̇ = 0 since L_A/R_A ≈ 0.18 ms):

    u = (R_A/k_m)·(J·K·v̇_b + b·K·v_b + K⁻ᵀ·c(v_b)) + K·v_b/k_n,    c = m·ω_R·(−v_y, v_x, 0),

with J the inertia matrix the model derives from the kinetic energy (eq. 14) and K = (n/R)·G.
The acceleration term is the margin for acceleration current on top of the steady state.

Four or more wheels (:mod:`mecanum_mpc.allocation`). The body's equations fix only three
combinations of the n contact forces; internal forces are free. The friction demand is then the
least peak effort of any allocation, min_F max_i |F_i|/(μN_i) s.t. Eᵀ·F = M_b·a_in, exact and
vectorised through the facets of the force zonotope; the voltage demand is the least peak
voltage among the allocations within the friction budget (friction first: a slipping wheel
loses the motion). So a motion fits iff both demands are within their budgets, the joint LP's
answer. For n = 3 both reduce to the determinate formulas above (the same code).

Scenarios (:mod:`mecanum_mpc.envelope_scenarios`, whose methods the envelope inherits). A
scenario is checked along its actual profile: the Ruckig reference it plans, sampled every
``PROFILE_CHECK_DT_S`` (1 ms, far finer than any control period, so the check does not depend
on the caller's dt), in the body frame along the planned heading. That is what the reference
will ask of the wheels. A reference that fits keeps |u_m| <= ``friction_usage`` and
|u| <= ``voltage_usage``·U_max, leaving the rest to feedback.

:meth:`CapabilityEnvelope.worst_case_demand` gives a bound that needs no planning: the worst
case its limits allow, every velocity between rest and its targets (Ruckig's velocity interface
moves each axis monotonically between targets) combined with every acceleration within its per-
axis limits (zero on an axis whose target never leaves zero, which Ruckig never accelerates).
Both u_m and u are multilinear in those quantities (for n >= 4: convex functions of multilinear
ones, at a fixed friction cap), so the worst case lies on the vertices of the boxes; world-frame
scenarios are also taken at every heading (a 1° grid) unless they never turn. It is an upper
bound of the profile's demand, often a loose one (the profile rarely reaches its velocity and
acceleration limits at once).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mecanum_mpc.allocation import Allocation, ForceAllocation
from mecanum_mpc.envelope_matrices import (
    EnvelopeMatrices,
    inertial_acceleration,
    max_volume_box,
)
from mecanum_mpc.envelope_scenarios import (
    HEADING_GRID,
    PROFILE_CHECK_DT_S,
    Demand,
    EnvelopeScenarios,
)
from mecanum_mpc.envelope_scenarios import _check_profile as _check_profile
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.platform import Platform

FloatArray = NDArray[np.float64]

# The scenario judgement moved to envelope_scenarios; re-exported so that imports from here keep
# working (``_check_profile`` too: the benchmarks time it and the tests clear its cache).
__all__ = [
    "HEADING_GRID",
    "PROFILE_CHECK_DT_S",
    "CapabilityEnvelope",
    "Demand",
    "capability_envelope",
]


@dataclass(frozen=True, eq=False)
class CapabilityEnvelope(EnvelopeScenarios):
    """Accelerations and speeds the platform can always deliver; build with :meth:`from_params`.

    Attributes
    ----------
    params : the platform: the paper's :class:`PlatformParams` or any :class:`Platform`
    friction_usage : share of the friction limit a reference may use, in (0, 1]
    voltage_usage : share of U_max a reference may use, in (0, 1]
    effort_matrix : A, shape (n, 3)  [1/(m/s²), 1/(m/s²), 1/(rad/s²)]: u_m = A·(v̇_b + ω_R × v_b)
    acceleration_voltage : shape (n, 3)  [V per (m/s², m/s², rad/s²)]: (R_A/k_m)·J·K
    velocity_voltage : shape (n, 3)  [V per (m/s, m/s, rad/s)]: (R_A·b/k_m + 1/k_n)·K
    gyroscopic_voltage : shape (n, 2)  [V per m/s²]: (R_A/k_m)·m·K⁻ᵀ[:, :2], times ω_R·(−v_y, v_x)
    planar_acceleration_m_s2 : largest |a| reachable in every planar direction, from rest with
        α = 0, within ``friction_usage`` [m/s²]
    angular_acceleration_rad_s2 : largest |α| from rest with a = 0, within ``friction_usage``
        [rad/s²]
    acceleration_box : shape (3,)  [m/s², m/s², rad/s²]: the largest-volume per-axis box
        (|a_x|, |a_y|, |α|) every combination of which keeps |u_m| <= ``friction_usage`` at rest
        (usable directly as Ruckig's ``max_acceleration`` for a scenario that does not turn at
        speed; the centripetal term needs its own share, see :meth:`check`)
    speed_limit : shape (3,)  [m/s, m/s, rad/s]: speed of each axis alone at which the
        steady-state voltage reaches U_max (where the voltage limit bites)
    planar_speed_m_s : steady speed reachable in every planar direction (ω_R = 0) at U_max [m/s]
    usable_speed : shape (3,)  [m/s, m/s, rad/s]: speed of each axis alone that still leaves
        room for any acceleration in ``acceleration_box`` within ``voltage_usage``·U_max
    matrices : every fixed matrix (:class:`~mecanum_mpc.envelope_matrices.EnvelopeMatrices`),
        among them ``effort_facets`` (P, 3): the least peak friction effort any force
        allocation reaches is max_p |effort_facets_p · (v̇_b + ω_R × v_b)|
        (:mod:`mecanum_mpc.allocation`) at constant loads; for n = 3 it is ``effort_matrix``
    friction_rows : H, shape (R, 3), for a :class:`Platform` (``None`` for the paper's
        params): the inertial accelerations within ``friction_usage`` of some allocation are
        H·a_in <= 1, load transfer (CG height h > 0) and N_i >= 0 included. The friction
        summaries come from H; with load transfer the efforts use the loads N(a_in) of each
        sample (:mod:`mecanum_mpc.load_transfer`)

    For n >= 4 wheels ``effort_matrix`` and the voltage matrices describe the allocation
    without internal forces (the minimum-norm forces F = E⁺ᵀ·M_b·(v̇_b + ω_R × v_b)). The
    friction summaries (accelerations, box) use ``effort_facets`` and are exact for the best
    allocation; the voltage summaries (speeds) use the allocation without internal forces, a
    conservative bound (internal forces can only lower the least peak voltage). What
    :meth:`check` judges, :meth:`demand`, is the LP along the profile.
    """

    params: PlatformParams
    friction_usage: float
    voltage_usage: float
    effort_matrix: FloatArray
    acceleration_voltage: FloatArray
    velocity_voltage: FloatArray
    gyroscopic_voltage: FloatArray
    planar_acceleration_m_s2: float
    angular_acceleration_rad_s2: float
    acceleration_box: FloatArray
    speed_limit: FloatArray
    planar_speed_m_s: float
    usable_speed: FloatArray
    matrices: EnvelopeMatrices
    friction_rows: FloatArray | None = None

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, np.ndarray):
                value.flags.writeable = False

    # Construction ---------------------------------------------------------------------------
    @classmethod
    def from_params(
        cls,
        params: PlatformParams | None = None,
        *,
        friction_usage: float = 0.8,
        voltage_usage: float = 0.85,
    ) -> CapabilityEnvelope:
        """The envelope of the paper's robot (or any :class:`PlatformParams`).

        Parameters
        ----------
        params : platform (default :class:`PlatformParams()`)
        friction_usage : share of μ·N a reference may use, in (0, 1]
        voltage_usage : share of U_max a reference may use, in (0, 1]
        """
        return cls.from_platform(
            params or PlatformParams(), friction_usage=friction_usage, voltage_usage=voltage_usage
        )

    @classmethod
    def from_platform(
        cls,
        platform: Platform | PlatformParams,
        *,
        friction_usage: float = 0.8,
        voltage_usage: float = 0.85,
    ) -> CapabilityEnvelope:
        """Derive the envelope of any platform of n >= 3 wheels from the model's matrices.

        For the paper's :class:`PlatformParams` the matrices are those of its 6-state model,
        eqs. (14)–(19), unchanged; for a :class:`Platform` they follow DESIGN.md section 5 and
        the friction and voltage demands of n >= 4 wheels come from the traction-allocation LP
        (:mod:`mecanum_mpc.allocation`).
        """
        for name, value in (("friction_usage", friction_usage), ("voltage_usage", voltage_usage)):
            if isinstance(value, bool) or not isinstance(value, float | int):
                raise ValueError(f"{name} must be a number in (0, 1], got {value!r}")
            if not (math.isfinite(value) and 0.0 < value <= 1.0):
                raise ValueError(f"{name} must lie in (0, 1], got {value!r}")
        mat = EnvelopeMatrices.of(platform)
        A, A_facets, V_a, V_v = (
            mat.effort,
            mat.effort_facets,
            mat.acceleration_voltage,
            mat.velocity_voltage,
        )
        f = float(friction_usage)
        if mat.loads is None:  # the paper's PlatformParams: its formulas as always
            rows = None
            W = np.abs(A_facets)
            planar_acc = f / float(np.max(np.linalg.norm(A_facets[:, :2], axis=1)))
            angular_acc = f / float(np.max(W[:, 2]))
            box = max_volume_box(W, f)
        else:  # the friction polytope H·a_in <= 1, load transfer included
            rows = mat.friction_rows(f)
            planar_acc = 1.0 / float(np.max(np.linalg.norm(rows[:, :2], axis=1)))
            angular_acc = 1.0 / float(np.max(np.abs(rows[:, 2])))
            box = max_volume_box(np.abs(rows), 1.0)
        u_max = platform.supply_voltage_v
        speed_limit = u_max / np.max(np.abs(V_v), axis=0)
        planar_speed = u_max / float(np.max(np.linalg.norm(V_v[:, :2], axis=1)))
        headroom = voltage_usage * u_max - np.abs(V_a) @ box
        with np.errstate(divide="ignore"):
            usable = np.min(np.where(V_v != 0, headroom[:, None] / np.abs(V_v), np.inf), axis=0)
        return cls(
            params=platform,
            friction_usage=f,
            voltage_usage=float(voltage_usage),
            effort_matrix=A,
            acceleration_voltage=V_a,
            velocity_voltage=V_v,
            gyroscopic_voltage=mat.gyroscopic_voltage,
            planar_acceleration_m_s2=planar_acc,
            angular_acceleration_rad_s2=angular_acc,
            acceleration_box=box,
            speed_limit=speed_limit,
            planar_speed_m_s=planar_speed,
            usable_speed=np.maximum(usable, 0.0),
            matrices=mat,
            friction_rows=rows,
        )

    @property
    def n_wheels(self) -> int:
        """n, the platform's number of wheels."""
        return self.effort_matrix.shape[0]

    @property
    def effort_facets(self) -> FloatArray:
        """shape (P, 3): least peak effort = max_p |effort_facets_p·(v̇_b + ω_R × v_b)|."""
        return self.matrices.effort_facets

    @property
    def allocation(self) -> ForceAllocation:
        """The traction-allocation LP's fixed matrices."""
        return self.matrices.allocation

    @property
    def determinate(self) -> bool:
        """True for n = 3, where the body's equations fix the contact forces."""
        return self.n_wheels == 3

    @property
    def _fixed(self) -> bool:
        """Determinate forces on constant loads: the efforts and voltages are linear maps."""
        return self.determinate and self.matrices.uniform_loads

    def _limits(self, inertial: NDArray) -> FloatArray | None:
        return self.matrices.friction_limits(inertial)

    # Point evaluations ----------------------------------------------------------------------
    def friction_effort(self, body_velocity: NDArray, body_acceleration: NDArray) -> FloatArray:
        """u_m while rolling, shape (..., n) [-] from v_b, v̇_b of shape (..., 3); for n >= 4
        the allocation without internal forces (see :meth:`peak_friction_effort`)."""
        inertial = inertial_acceleration(body_velocity, body_acceleration)
        limits = self._limits(inertial)
        if limits is None:
            return inertial @ self.effort_matrix.T
        # effort_matrix is at the static loads: rescale to the loads of each sample.
        return (inertial @ self.effort_matrix.T) * self.allocation.friction_limit_n / limits

    def peak_friction_effort(
        self, body_velocity: NDArray, body_acceleration: NDArray
    ) -> FloatArray:
        """The least max_i |u_m,i| of any force allocation, shape (...,) [-].

        For n = 3 the forces are determined and this is max_i |:meth:`friction_effort`|; for
        n >= 4 it is the allocation LP's value (exact, by its facets).
        """
        if self._fixed:
            return np.max(np.abs(self.friction_effort(body_velocity, body_acceleration)), axis=-1)
        inertial = inertial_acceleration(body_velocity, body_acceleration)
        limits = self._limits(inertial)
        if limits is None:
            return np.max(np.abs(inertial @ self.effort_facets.T), axis=-1)
        return self.allocation.least_peak_effort(inertial * self.matrices.body_mass, limits)

    def peak_voltage(
        self,
        body_velocity: NDArray,
        body_acceleration: NDArray,
        friction_effort: NDArray | None = None,
    ) -> FloatArray:
        """The least max_i |u_i| [V] of the force allocations within the friction budget,
        shape (...,).

        The budget is ``friction_usage``, or the least peak effort where that is larger
        (``friction_effort`` may pass :meth:`peak_friction_effort`, computed already). Friction
        comes first because a wheel that slips loses the motion, a voltage short of its demand
        only the tracking; so the motion fits iff both peaks are within their budgets. For
        n = 3 this is max_i |:meth:`voltage`|.
        """
        if self._fixed:
            return np.max(np.abs(self.voltage(body_velocity, body_acceleration)), axis=-1)
        v = np.asarray(body_velocity, dtype=float)
        a = np.asarray(body_acceleration, dtype=float)
        if friction_effort is None:
            friction_effort = self.peak_friction_effort(v, a)
        mat = self.matrices
        u0 = a @ mat.free_acceleration_voltage.T + v @ mat.free_velocity_voltage.T
        # A hair above the least effort: at exactly e* the force box may shrink to a point.
        cap = np.maximum(self.friction_usage, friction_effort * (1.0 + 1e-9))
        inertial = inertial_acceleration(v, a)
        return self.allocation.least_peak_voltage(
            inertial * mat.body_mass, u0, cap, self._limits(inertial)
        )

    def allocate(self, body_velocity: NDArray, body_acceleration: NDArray) -> Allocation:
        """The contact forces of one motion by the allocation LPs (``scipy.optimize.linprog``,
        HiGHS): least peak friction effort first, then the least peak voltage within the
        friction budget. ``body_velocity``, ``body_acceleration`` of shape (3,)."""
        v = np.asarray(body_velocity, dtype=float).reshape(3)
        a = np.asarray(body_acceleration, dtype=float).reshape(3)
        mat = self.matrices
        u0 = mat.free_acceleration_voltage @ a + mat.free_velocity_voltage @ v
        inertial = inertial_acceleration(v, a)
        limits = self._limits(inertial)
        return self.allocation.solve(inertial * mat.body_mass, u0, self.friction_usage, limits)

    def voltage(self, body_velocity: NDArray, body_acceleration: NDArray) -> FloatArray:
        """Motor voltages at the quasi-steady current, shape (..., n) [V], no load torque; for
        n >= 4 the allocation without internal forces (see :meth:`peak_voltage`)."""
        v = np.asarray(body_velocity, dtype=float)
        a = np.asarray(body_acceleration, dtype=float)
        turn = np.stack([-v[..., 2] * v[..., 1], v[..., 2] * v[..., 0]], axis=-1)
        return (
            a @ self.acceleration_voltage.T
            + v @ self.velocity_voltage.T
            + turn @ self.gyroscopic_voltage.T
        )

    def planar_acceleration_limit(
        self, direction_rad: NDArray | float, body_velocity: NDArray | None = None
    ) -> FloatArray:
        """Largest |v̇_b| along each planar direction (α = 0) within ``friction_usage`` [m/s²].

        Parameters
        ----------
        direction_rad : direction(s) of the body-frame acceleration [rad]
        body_velocity : shape (3,)  [m/s, m/s, rad/s], default rest. While turning, the
            centripetal term ω_R × v_b uses part of the friction budget; the result is 0 in
            directions where nothing is left.
        """
        d = np.atleast_1d(np.asarray(direction_rad, dtype=float))
        unit = np.stack([np.cos(d), np.sin(d)], axis=-1)
        v = np.zeros(3) if body_velocity is None else np.asarray(body_velocity, dtype=float)
        if self.friction_rows is not None:
            return _room_along(self.friction_rows, inertial_acceleration(v, np.zeros(3)), unit)
        # Rows of effort_facets (the wheels for n = 3): |row·a_in| <= f for every row.
        offset = (
            inertial_acceleration(v, np.zeros(3)) @ self.effort_facets.T
        )  # what turning already uses
        gain = unit @ self.effort_facets[:, :2].T  # (directions, P): effort per m/s² along d
        f = self.friction_usage
        with np.errstate(divide="ignore", invalid="ignore"):
            room = np.where(gain > 0, (f - offset) / gain, (-f - offset) / gain)
        room = np.where(gain == 0, np.where(np.abs(offset) <= f, np.inf, -np.inf), room)
        return np.maximum(np.min(room, axis=-1), 0.0)

    def planar_speed_limit(self, direction_rad: NDArray | float) -> FloatArray:
        """Steady speed along each planar direction (ω_R = 0) at which |u| reaches U_max [m/s]."""
        d = np.atleast_1d(np.asarray(direction_rad, dtype=float))
        unit = np.stack([np.cos(d), np.sin(d)], axis=-1)
        per_volt = np.max(np.abs(unit @ self.velocity_voltage[:, :2].T), axis=-1)
        return self.params.supply_voltage_v / per_volt

    def usable_planar_speed(self, direction_rad: NDArray | float) -> FloatArray:
        """Speed along each planar direction (ω_R = 0) that leaves room for every acceleration
        in ``acceleration_box`` within ``voltage_usage``·U_max [m/s] (0 if none is left)."""
        d = np.atleast_1d(np.asarray(direction_rad, dtype=float))
        unit = np.stack([np.cos(d), np.sin(d)], axis=-1)
        headroom = self._voltage_headroom()
        per_volt = np.abs(unit @ self.velocity_voltage[:, :2].T)  # (n, 3)
        with np.errstate(divide="ignore"):
            speed = np.where(per_volt > 0, headroom / per_volt, np.inf)
        return np.maximum(np.min(speed, axis=-1), 0.0)

    def _voltage_headroom(self) -> FloatArray:
        """Per motor: voltage budget left after the worst acceleration current of the box [V]."""
        budget = self.voltage_usage * self.params.supply_voltage_v
        return budget - np.abs(self.acceleration_voltage) @ self.acceleration_box


def _room_along(rows: FloatArray, start: FloatArray, unit: FloatArray) -> FloatArray:
    """Largest r >= 0 with rows·(start + r·(unit, 0)) <= 1, per direction (0 if none)."""
    offset = rows @ start  # (R,)
    gain = unit @ rows[:, :2].T  # (directions, R)
    with np.errstate(divide="ignore", invalid="ignore"):
        room = np.where(gain > 0, (1.0 - offset) / gain, np.inf)
    room = np.where((gain <= 0) & (offset > 1.0), -np.inf, room)
    return np.maximum(np.min(room, axis=-1), 0.0)


@functools.lru_cache(maxsize=16)
def capability_envelope(params: PlatformParams | Platform | None = None) -> CapabilityEnvelope:
    """The default-margin envelope of ``params`` (a :class:`Platform` or the paper's
    :class:`PlatformParams`, default ``PlatformParams()``), built once per platform."""
    return CapabilityEnvelope.from_platform(params or PlatformParams())
