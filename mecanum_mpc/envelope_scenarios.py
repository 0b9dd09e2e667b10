"""What the capability envelope says of a scenario: its demand, the worst case, a check, a clip.

A scenario is checked along its actual profile: the Ruckig reference it plans, sampled every
``PROFILE_CHECK_DT_S`` (1 ms), in the body frame along the planned heading
(:meth:`~EnvelopeScenarios.demand`, what :meth:`~EnvelopeScenarios.check` judges);
:meth:`~EnvelopeScenarios.worst_case_demand` bounds it over the vertices of the boxes its
limits allow, with no planning; :meth:`~EnvelopeScenarios.clip` scales a scenario into the
envelope. The reasoning is in :mod:`mecanum_mpc.envelope`'s docstring.

:class:`EnvelopeScenarios` is a base of :class:`~mecanum_mpc.envelope.CapabilityEnvelope`: its
methods judge scenarios with the envelope's point evaluations (``peak_friction_effort``,
``peak_voltage``, ``friction_effort``, ``voltage``) and budgets (``friction_usage``,
``voltage_usage``, ``params``); it is not meant to be used alone.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from mecanum_mpc import kinematics
from mecanum_mpc.envelope_matrices import inertial_acceleration
from mecanum_mpc.envelope_scaling import largest_scale, scaled_scenario
from mecanum_mpc.reference_profile import sample_profile
from mecanum_mpc.scenario import Scenario, TargetFrame

if TYPE_CHECKING:
    from mecanum_mpc.reference_profile import Reference

FloatArray = NDArray[np.float64]

__all__ = ["HEADING_GRID", "PROFILE_CHECK_DT_S", "Demand", "EnvelopeScenarios"]

PROFILE_CHECK_DT_S = 1e-3
"""Sample time [s] of the profile a scenario's fit is checked along."""

HEADING_GRID = np.linspace(0.0, 2.0 * np.pi, 360, endpoint=False)
"""Headings [rad] at which a turning world-frame scenario is checked (1° apart)."""

_SIGNS = np.array(list(itertools.product((-1.0, 1.0), repeat=3)))  # (8, 3) box vertices


@dataclass(frozen=True)
class Demand:
    """Peak constraint use of a scenario or a reference.

    Attributes
    ----------
    friction_effort : max |u_m,i| [-] (the constraint is <= 1)
    voltage_v : max |u_i| [V] (the constraint is <= U_max)
    friction_time_s, voltage_time_s : when along the profile each peak occurs [s]; NaN for a
        worst case over the limits, which has no time
    """

    friction_effort: float
    voltage_v: float
    friction_time_s: float = float("nan")
    voltage_time_s: float = float("nan")


class EnvelopeScenarios:
    """The scenario half of :class:`~mecanum_mpc.envelope.CapabilityEnvelope` (module doc)."""

    def demand(self, scenario: Scenario) -> Demand:
        """Peak constraint use along the scenario's own Ruckig profile (sampled every
        ``PROFILE_CHECK_DT_S``): what :meth:`check` judges and the commands print."""
        velocity, acceleration, time_s = _check_profile(scenario)
        return self._profile_peaks(velocity, acceleration, time_s)

    def worst_case_demand(self, scenario: Scenario) -> Demand:
        """Worst case over the velocities and accelerations the scenario's limits allow: an
        upper bound of :meth:`demand` that needs no planning (see the module docstring)."""
        return self._worst_case(
            scenario.frame, scenario.targets, scenario.max_acceleration, _headings(scenario)
        )

    def profile_demand(self, reference: Reference) -> Demand:
        """Peak constraint use along a sampled reference (what that profile itself needs)."""
        return self._profile_peaks(
            reference.body_velocity, reference.body_acceleration, reference.time_s
        )

    def _profile_peaks(self, v: NDArray, a: NDArray, time_s: NDArray) -> Demand:
        effort = self.peak_friction_effort(v, a)
        k_f = int(np.argmax(effort))
        if self._fixed:
            volts = self.peak_voltage(v, a, effort)
            k_u = int(np.argmax(volts))
            voltage = float(volts[k_u])
        else:
            k_u, voltage = self._peak_voltage_screened(v, a, effort)
        return Demand(
            friction_effort=float(effort[k_f]),
            voltage_v=voltage,
            friction_time_s=float(time_s[k_f]),
            voltage_time_s=float(time_s[k_u]),
        )

    def _peak_voltage_screened(self, v: NDArray, a: NDArray, effort: NDArray) -> tuple[int, float]:
        """(sample, value) of the largest :meth:`peak_voltage` along a profile, bisecting only
        where it can matter: a sample whose upper bound (the voltage without internal forces,
        where those forces keep the friction budget) is below the largest lower bound (the
        voltage with no friction bound) cannot hold the peak."""
        mat = self.matrices
        u0 = a @ mat.free_acceleration_voltage.T + v @ mat.free_velocity_voltage.T
        body_force = inertial_acceleration(v, a) * mat.body_mass
        lower = self.allocation.least_voltage_without_friction(body_force, u0)
        cap = np.maximum(self.friction_usage, effort * (1.0 + 1e-9))
        plain_ok = np.max(np.abs(self.friction_effort(v, a)), axis=-1) <= cap
        upper = np.where(plain_ok, np.max(np.abs(self.voltage(v, a)), axis=-1), np.inf)
        # Where no internal force is needed the two bounds are equal, up to rounding (the
        # peak's own sample could otherwise drop out and leave no candidate at all).
        candidates = np.flatnonzero(upper >= np.max(lower) * (1.0 - 1e-9))
        limits = self._limits(inertial_acceleration(v, a)[candidates])
        volts = self.allocation.least_peak_voltage(
            body_force[candidates], u0[candidates], cap[candidates], limits
        )
        k = int(np.argmax(volts))
        return int(candidates[k]), float(volts[k])

    def check(self, scenario: Scenario) -> list[str]:
        """Violations of the envelope along the scenario's profile, one sentence each; empty
        when the scenario fits."""
        d = self.demand(scenario)
        violations = []
        if d.friction_effort > self.friction_usage:
            violations.append(
                f"friction: its profile needs |u_m| = {d.friction_effort:.3g} "
                f"> {self.friction_usage:.3g} at t = {d.friction_time_s:.2f} s "
                f"(accelerations up to {_fmt(scenario.max_acceleration)}, centripetal term "
                f"included)"
            )
        u_lim = self.voltage_usage * self.params.supply_voltage_v
        if d.voltage_v > u_lim:
            violations.append(
                f"voltage: its profile needs {d.voltage_v:.3g} V > {u_lim:.3g} V "
                f"({self.voltage_usage:.0%} of U_max) at t = {d.voltage_time_s:.2f} s"
            )
        return violations

    def fits(self, scenario: Scenario) -> bool:
        """True when :meth:`check` finds nothing."""
        return not self.check(scenario)

    def clip(self, scenario: Scenario, *, velocity_share: float = 0.75) -> Scenario:
        """The scenario scaled into the envelope; returned unchanged when it already fits.

        1. If its targets alone (zero acceleration, over the box of velocities they span, at
           every heading for a turning world-frame scenario) use more than ``velocity_share``
           of the friction or voltage budget, all targets and velocity limits are scaled by one
           common factor until they use exactly that share.
        2. The acceleration limits are scaled by the largest common factor <= 1 whose profile
           fits (:meth:`check`), found by bisection between the factor the limits-based worst
           case allows (which always fits) and 1.

        Jerk limits are kept. Uniform factors keep the scenario's shape (directions, ratios).
        """
        if not 0.0 < velocity_share < 1.0:
            raise ValueError(f"velocity_share must lie in (0, 1), got {velocity_share!r}")
        if self.fits(scenario):
            return scenario
        headings = _headings(scenario)
        targets, a_max = scenario.targets, scenario.max_acceleration
        budget = np.array([self.friction_usage, self.voltage_usage * self.params.supply_voltage_v])

        def within(scale_v: float, scale_a: float, share: float) -> bool:
            d = self._worst_case(scenario.frame, scale_v * targets, scale_a * a_max, headings)
            return bool(np.all(np.array([d.friction_effort, d.voltage_v]) <= share * budget))

        s_v = 1.0
        if not within(1.0, 0.0, velocity_share):
            s_v = largest_scale(lambda s: within(s, 0.0, velocity_share))
        bound = largest_scale(lambda s: within(s_v, s, 1.0))
        if bound <= 0.0:
            raise ValueError(f"scenario {scenario.label}: cannot be clipped into the envelope")
        s_a = largest_scale(
            lambda s: self.fits(scaled_scenario(scenario, s_v, s)), lower=bound, iterations=14
        )
        # The bound's 1° heading grid may miss a world-frame peak by ~1e-4: shave until it fits.
        for _ in range(20):
            if self.fits(scaled_scenario(scenario, s_v, s_a)):
                break
            s_a *= 0.999
        note = f" [clipped: velocities x{s_v:.3f}, accelerations x{s_a:.3f}]"
        clipped = scaled_scenario(scenario, s_v, s_a)
        return dataclasses.replace(clipped, description=scenario.description + note)

    # Internals ------------------------------------------------------------------------------
    def _worst_case(
        self, frame: TargetFrame, targets: FloatArray, a_max: FloatArray, headings: FloatArray
    ) -> Demand:
        lo = np.minimum(targets.min(axis=0), 0.0)
        hi = np.maximum(targets.max(axis=0), 0.0)
        v_vertices = np.where(_SIGNS > 0, hi, lo)  # (8, 3) corners of the velocity box
        # An axis whose target never changes from rest is never accelerated by Ruckig.
        moves = np.any(np.diff(np.vstack([np.zeros(3), targets]), axis=0) != 0.0, axis=0)
        a_vertices = _SIGNS * np.where(moves, a_max, 0.0)  # (8, 3)
        v = np.repeat(v_vertices, len(a_vertices), axis=0)
        a = np.tile(a_vertices, (len(v_vertices), 1))
        if frame is TargetFrame.WORLD:
            # Rotate every (v, a) corner into the body frame at every heading; the body frame
            # turns, so v̇_b gains ω_R·(v_by, −v_bx).
            theta = np.repeat(headings, len(v))
            v = kinematics.body_to_world(-theta, np.tile(v, (len(headings), 1)))
            a = kinematics.body_to_world(-theta, np.tile(a, (len(headings), 1)))
            a[:, 0] += v[:, 2] * v[:, 1]
            a[:, 1] -= v[:, 2] * v[:, 0]
        effort = self.peak_friction_effort(v, a)
        return Demand(
            friction_effort=float(np.max(effort)),
            voltage_v=float(np.max(self.peak_voltage(v, a, effort))),
        )


def _headings(scenario: Scenario) -> FloatArray:
    # A world-frame scenario that never turns keeps its initial heading θ = 0.
    if scenario.frame is TargetFrame.WORLD and np.any(scenario.targets[:, 2] != 0.0):
        return HEADING_GRID
    return np.zeros(1)


@functools.lru_cache(maxsize=64)
def _check_profile(scenario: Scenario) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Body velocity (K, 3), body acceleration (K, 3) and time (K,) of the scenario's Ruckig
    profile every ``PROFILE_CHECK_DT_S`` (planned once per scenario; scenarios are frozen)."""
    reference = sample_profile(scenario, PROFILE_CHECK_DT_S)
    return reference.body_velocity, reference.body_acceleration, reference.time_s


def _fmt(values: NDArray) -> str:
    return "(" + ", ".join(f"{v:.3g}" for v in values) + ")"
