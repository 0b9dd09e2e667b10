"""The fallbacks shared by the MPCs: a model check of any input that is not an accurate
solve, and a braking law within the friction limit.

Every voltage vector a controller applies without an accurate solve behind it (the next input of
a stored plan, an inaccurate or iteration-capped solve, a solve stopped by the time budget) is
first checked by :class:`InputCheck` against the model from the measured state; when it fails,
:class:`SafeBrake` takes over. :class:`CheckedFallback` is that chain, one implementation for
the linearised MPC, the NMPC (IPOPT) and the real-time iteration.

SafeBrake. It commands a body deceleration a = −ν/τ, scaled by s ∈ [0, 1] so that the
quasi-steady friction effort (the peak the voltage will cause once the current settles, about
1 ms later) is at most ``effort_bound``, and turns it into voltages through the model's own
inverse dynamics (:attr:`PlatformModel.inverse_dynamics`, for any n; for the paper's robot
eqs. 18–19 with i̇ = 0, i = (J·K·a + b·φ + M_w/n + K⁻ᵀ·c(ν))/k_m, u_n = R_A·i + φ/k_n; for
n >= 4 the minimum-norm torques, no internal forces). The law is u(s) = u_hold + s·(u_brake −
u_hold), u_hold the voltages that hold the present velocity (a = 0).

For the paper's robot (CG at floor height) the quasi-steady effort is affine in the voltages
at a fixed state, so along the law it is affine in s and its peak over the wheels,
max_i |e_i(s)|, convex and piecewise linear in s. The brake takes the largest s that keeps it
within the bound; when no s does (a wheel already over the bound, e.g. turning faster than the
floor allows), the s that minimises it, preferring more braking among equals: it brakes
whenever braking lowers the effort. The voltages must lie within ±U_max, and the clip bends
the path, so s is chosen among the clipped voltages (the exact s of the unclipped law and a
grid of 51), each one's effort evaluated by the model itself: with a raised CG the load
transfer makes the effort nonlinear in u, the exact s is then only a candidate and the
evaluated efforts decide. At rest it commands (almost) zero volts.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from mecanum_mpc.casadi_lock import builds_casadi
from mecanum_mpc.controllers.base import FallbackKind
from mecanum_mpc.controllers.discretization import (
    NEWTON_RESIDUAL_TOLERANCE,
    BufferedFunction,
    radau_step_checked,
)
from mecanum_mpc.controllers.tuning import ConstraintSettings
from mecanum_mpc.model import PlatformModel

FloatArray = NDArray[np.float64]

_BRAKE_GRID = 51  # braking shares tried with the ±U_max clip, besides the exact one

PLAN_CHECK_TOLERANCE = 0.02
"""How far a checked input may exceed the friction bound at the measured state [-]. The soft
constraint's own violation at an optimum is ~1e-6; the rest covers plant/model drift over the
steps since a plan was made and the linearisation of the LMPC's prediction."""


class SafeBrake:
    """Braking law within the friction limit, for any platform (see module docstring).

    Parameters
    ----------
    model : the controller's model (any n)
    time_constant_s : τ of the commanded exponential deceleration  [s]
    effort_bound : target peak |u_m| while braking  [-], in (0, 1]
    """

    def __init__(
        self, model: PlatformModel, *, time_constant_s: float = 0.3, effort_bound: float = 0.8
    ) -> None:
        if not (np.isfinite(time_constant_s) and time_constant_s > 0.0):
            raise ValueError(f"time_constant_s must be > 0, got {time_constant_s!r}")
        if not (np.isfinite(effort_bound) and 0.0 < effort_bound <= 1.0):
            raise ValueError(f"effort_bound must lie in (0, 1], got {effort_bound!r}")
        self.model = model
        self.time_constant_s = time_constant_s
        self.effort_bound = effort_bound
        self._grid = np.linspace(0.0, 1.0, _BRAKE_GRID)
        self._ends, self._efforts = _brake_functions(model, time_constant_s, _BRAKE_GRID + 1)
        # μ_model/μ_assumed per wheel: the effort F/(μ·N) against the traction a controller
        # assumes (set_traction) is the model's effort times this; ones = the model's own μ.
        self.traction_scale = np.ones(model.n_wheels)

    def voltages(self, state: NDArray, load_torque: NDArray | None = None) -> FloatArray:
        """Braking voltages, shape (n,)  [V], within ±U_max (see :meth:`plan`)."""
        return self.plan(state, load_torque)

    def plan(self, state: NDArray, load_torque: NDArray | None = None) -> FloatArray:
        """The braking law, shape (n,)  [V], within ±U_max by construction (the share s is
        chosen among clipped voltages), so it is also what ``planned_voltages`` reports.

        Parameters
        ----------
        state : shape (3 + n,)  the model's state x = (q̇, i): (φ, i) [rad/s, A] for the
            paper's robot, (ν, i) [m/s, m/s, rad/s, A] for n >= 4 (``model.coordinates``)
        load_torque : shape (n,)  [N·m], default zero

        Zero volts where the law is not finite (a non-physical state).
        """
        model = self.model
        x = np.asarray(state, dtype=float)
        if x.shape != (model.n_states,):
            raise ValueError(
                f"SafeBrake: state must have shape ({model.n_states},) in the model's "
                f"coordinates ({model.coordinates.value}, then currents), got {x.shape}"
            )
        n = model.n_wheels
        w = np.zeros(n) if load_torque is None else np.asarray(load_torque, dtype=float)
        if w.shape != (n,):
            raise ValueError(f"SafeBrake: load_torque must have shape ({n},), got {w.shape}")
        with np.errstate(all="ignore"):
            u = self._law(x, w)
        return u if np.all(np.isfinite(u)) else np.zeros(n)

    def _law(self, x: FloatArray, w: FloatArray) -> FloatArray:
        n = self.model.n_wheels
        hold, brake, e_hold, e_brake = self._ends(x, w)
        scale = self.traction_scale
        e_hold, e_brake = e_hold * scale, e_brake * scale
        # The exact share for the unclipped law (exact where the effort is affine in u), and a
        # grid: the ±U_max clip bends the path.
        exact = braking_scale(e_hold, e_brake - e_hold, self.effort_bound)
        shares = np.sort(np.r_[self._grid, exact])
        u_max = self.model.supply_voltage_v
        candidates = np.clip(hold + shares[:, None] * (brake - hold), -u_max, u_max)
        # Row-major candidates are the column-major nonzeros of U (n, shares), and back.
        efforts = self._efforts(x, candidates, w)[0].reshape(shares.size, n) * scale
        peak = np.max(np.abs(efforts), axis=1)
        if not np.all(np.isfinite(peak)):
            return np.full(n, np.nan)  # a non-physical state: plan() answers 0 V
        within = np.flatnonzero(peak <= self.effort_bound * (1.0 + 1e-12))
        if within.size:
            return candidates[within[-1]]
        best = np.flatnonzero(peak <= peak.min() * (1.0 + 1e-12))
        return candidates[best[-1]]


@builds_casadi
def _brake_functions(
    model: PlatformModel, time_constant_s: float, n_candidates: int
) -> tuple[BufferedFunction, BufferedFunction]:
    """The brake's two model evaluations, built once from the model's own functions.

    ends(x, w) -> (u_hold, u_brake, e_hold, e_brake): the voltages of a = 0 and a = −ν/τ from
    :attr:`PlatformModel.inverse_dynamics` at ν = body_velocity(x), and their quasi-steady
    efforts at x. efforts(x, U, w) -> the quasi-steady efforts of the columns of U, shape
    (n, n_candidates).
    """
    n = model.n_wheels
    x, w = ca.SX.sym("x", model.n_states), ca.SX.sym("w", n)
    nu = model.body_velocity(x)
    hold = model.inverse_dynamics(nu, ca.DM.zeros(3), w)[2]
    brake = model.inverse_dynamics(nu, -nu / time_constant_s, w)[2]
    effort = model.friction_effort_quasi_steady
    ends = ca.Function(
        "safe_brake_ends", [x, w], [hold, brake, effort(x, hold, w), effort(x, brake, w)]
    )
    voltages = ca.SX.sym("U", n, n_candidates)
    mapped = effort.map(n_candidates)(
        ca.repmat(x, 1, n_candidates), voltages, ca.repmat(w, 1, n_candidates)
    )
    efforts = ca.Function("safe_brake_efforts", [x, voltages, w], [mapped])
    return BufferedFunction(ends), BufferedFunction(efforts)


@np.errstate(all="ignore")  # a tiny delta divides to ±inf, which the comparisons handle
def braking_scale(base: NDArray, delta: NDArray, bound: float) -> float:
    """The braking share s ∈ [0, 1] for efforts e(s) = base + s·delta (one entry per wheel).

    The largest s with max |e(s)| <= bound; when there is none, the largest minimiser of
    max |e(s)| over [0, 1] (a convex piecewise-linear function, so its minimum lies at 0, 1 or
    where two of the lines ±e_i cross).
    """
    base, delta = np.asarray(base, dtype=float), np.asarray(delta, dtype=float)
    if not (np.all(np.isfinite(base)) and np.all(np.isfinite(delta))):
        return 0.0
    low, high = 0.0, 1.0
    for b0, d in zip(base, delta, strict=True):
        if d == 0.0:
            if abs(b0) > bound:
                low, high = 1.0, 0.0  # this wheel cannot get within the bound
            continue
        ends = sorted(((-bound - b0) / d, (bound - b0) / d))
        low, high = max(low, ends[0]), min(high, ends[1])
    if low <= high:
        return float(high)
    lines = np.concatenate([np.c_[base, delta], np.c_[-base, -delta]])
    candidates = [0.0, 1.0]
    for i in range(len(lines)):
        for j in range(i + 1, len(lines)):
            slope = lines[i, 1] - lines[j, 1]
            if slope != 0.0:
                s = (lines[j, 0] - lines[i, 0]) / slope
                if 0.0 < s < 1.0:
                    candidates.append(float(s))
    s_all = np.asarray(candidates)
    peak = np.max(np.abs(base[:, None] + delta[:, None] * s_all[None, :]), axis=0)
    best = np.flatnonzero(peak <= peak.min() * (1.0 + 1e-12) + 1e-15)
    return float(s_all[best].max())


class InputCheck:
    """Whether holding a voltage vector over the next interval keeps the bounds on the model.

    From the measured state x0 it takes one Radau IIA step of the model (2 stages, its Newton
    solve checked for convergence) and requires |u| <= U_max, and |u_m| <= bound + tolerance
    where the controller's problem constrains it: at the quasi-steady current at x0 and at the
    predicted end state (``between_samples``), or at the end state with its predicted current
    (constraint at the sample instants only). Without a friction constraint in the problem
    (``friction_constrained=False``) only the voltage and the model step are checked.

    Parameters
    ----------
    model : the controller's model
    sample_time_s : control period  [s]
    constraints : the controller's constraint settings (the bound and where it applies)
    friction_constrained : whether the controller's problem bounds the friction effort
    tolerance : allowed excess over the friction bound  [-]
    """

    def __init__(
        self,
        model: PlatformModel,
        sample_time_s: float,
        constraints: ConstraintSettings,
        *,
        friction_constrained: bool = True,
        tolerance: float = PLAN_CHECK_TOLERANCE,
    ) -> None:
        if not (np.isfinite(tolerance) and tolerance >= 0.0):
            raise ValueError(f"tolerance must be finite and >= 0, got {tolerance!r}")
        self._u_max = model.supply_voltage_v
        self._n_inputs = model.n_inputs
        self._step = BufferedFunction(radau_step_checked(model, sample_time_s, 2))
        self._effort_qs = BufferedFunction(model.friction_effort_quasi_steady)
        self._effort = BufferedFunction(model.friction_effort)
        self._between = constraints.between_samples
        self._friction = friction_constrained
        self.limit = constraints.friction_bound + tolerance
        # μ_model/μ_assumed per wheel (see SafeBrake.traction_scale); ones = the model's μ.
        self.traction_scale = np.ones(model.n_wheels)

    def __call__(self, x0: NDArray, u: NDArray, load_torque: NDArray) -> bool:
        """True when ``u`` (n,) [V] held from ``x0`` (3 + n,) keeps the bounds (see class)."""
        u = np.asarray(u, dtype=float)
        if u.shape != (self._n_inputs,) or not np.all(np.isfinite(u)):
            return False
        if np.max(np.abs(u)) > self._u_max * (1.0 + 1e-9):
            return False
        x1, residual = self._step(x0, u, load_torque)
        if not (np.all(np.isfinite(x1)) and residual[0] <= NEWTON_RESIDUAL_TOLERANCE):
            return False
        if not self._friction:
            return True
        if self._between:
            efforts = [self._effort_qs(x, u, load_torque)[0] for x in (x0, x1)]
        else:
            efforts = [self._effort(x1, load_torque)[0]]
        scale = self.traction_scale
        return all(
            np.all(np.isfinite(e)) and np.max(np.abs(e * scale)) <= self.limit for e in efforts
        )


@dataclass(frozen=True)
class FallbackChoice:
    """What the fallback chain produced.

    Attributes
    ----------
    planned : shape (n,)  [V]  the raw output (before the ±U_max clip)
    kind : SHIFTED_PLAN (the candidate passed the check) or SAFE_BRAKE
    """

    planned: FloatArray
    kind: FallbackKind


class CheckedFallback:
    """The fallback chain of every MPC: a checked candidate, else :class:`SafeBrake`.

    Parameters
    ----------
    check : the model check
    brake : the braking law
    """

    def __init__(self, check: InputCheck, brake: SafeBrake) -> None:
        self.check = check
        self.brake = brake

    def choose(
        self, x0: NDArray, load_torque: NDArray, candidate: NDArray | None
    ) -> FallbackChoice:
        """``candidate`` (the stored plan's next input, shape (n,) [V], or None) when it passes
        the check from the measured state ``x0``; otherwise the brake."""
        if candidate is not None and self.check(x0, candidate, load_torque):
            return FallbackChoice(np.array(candidate, dtype=float), FallbackKind.SHIFTED_PLAN)
        return FallbackChoice(self.brake.plan(x0, load_torque), FallbackKind.SAFE_BRAKE)

    def set_traction_scale(self, scale: NDArray) -> None:
        """μ_model/μ_assumed per wheel, shape (n,) [-], for the check and the brake: both then
        bound the effort against the traction the controller assumes (its ``set_traction``)."""
        self.check.traction_scale = self.brake.traction_scale = np.array(scale, dtype=float)
