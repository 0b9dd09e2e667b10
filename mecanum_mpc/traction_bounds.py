"""The per-wheel friction bound a traction estimator hands on: measured, held, probed.

:class:`TractionTuning` holds every threshold and rate of :mod:`mecanum_mpc.traction`;
:class:`FrictionBounds` is the bound's policy (the module docstring of
:mod:`mecanum_mpc.traction`, "The bound"): the measured μ less a margin after a slip, the
least value within one slip, the proven traction as a floor, and cautious probing with a hold
that doubles while the floor stays the same; what is handed on (:meth:`FrictionBounds.bound`)
follows the probing in steps and drops to a regrip bound under a slipping wheel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import NDArray

__all__ = ["FrictionBounds", "TractionTuning"]

FloatArray = NDArray[np.float64]

# TractionTuning's on/off fields
_SWITCHES = ("shared_floor_hold", "launch_on_demand", "floor_prior")


@dataclass(frozen=True)
class TractionTuning:
    """Thresholds and rates of the traction estimator (SI units; module docstring).

    Attributes
    ----------
    slip_acceleration_threshold_m_s2 : the slip acceleration D/m_eff that flags a slip at once
        [m/s²] (a threshold in the slip's own units, so it means the same on every platform:
        m_eff is 0.75 kg on the paper robot, 2.3 kg on mecanum4). 1.34 m/s² is a deficit of
        1 N on the paper robot: 10 times its noise at 0.3 rad/s of encoder noise, 2–5 % of
        its μN on the floors of issue 13, a slip that grows by 13 mm/s per 10 ms.
    slip_speed_threshold_m_s : estimated slip velocity ŝ that flags a slip [m/s] (module
        docstring: the deficits integrated, which catches a slip that grows slowly or
        persists); its noise is about a·σ_encoder ≈ 1 mm/s on the paper robot
    slip_memory_s : time constant of ŝ's leak [s]: forgets what model mismatch accumulated
    slip_deadband_m_s2 : slip accelerations within ±this do not drive ŝ away from 0 [m/s²]:
        most of the noise (0.13 m/s² on the paper robot) and the small biases of the rolling
        model on a redundant platform (≈ 0.2 m/s² on mecanum4 at full voltage) stay out,
        while a slip that creeps by 4 mm/s per 10 ms (seen when probing overshoots μ) adds up
    min_slip_friction : a flagged wheel must carry at least this |F̂|/N [-]; a wheel carrying
        less cannot be at a friction limit unless the floor is ice (μ < 0.1, out of scope),
        so such a flag is noise
    margin : the bound handed on after a slip is (1 − margin)·measured μ [-]
    regrip_margin : the largest cut of the regrip bound [-]: while a wheel is found slipping,
        the bound handed on is (1 − c)·measured μ with c in [margin, regrip_margin] (0: no
        regrip bound). A spinning wheel regrips only when the floor's μN exceeds what its
        torque asks: its slip velocity falls by (μN − F)/m_eff per second. Riding
        (1 − margin)·μ that is margin·μN/m_eff, 0.2 m/s per s on the paper robot at μ = 0.3
        (a slip of 0.2 m/s lasts 1 s: 10 % of an aggressive run). With ``regrip_time_s`` > 0
        (the default) c = m_eff·ŝ/(regrip_time_s·μN), the cut that stops the estimated slip ŝ
        within regrip_time_s, so a fast slip (the launch's, a floor change) is cut hard and a
        probe's small one barely; with ``regrip_time_s`` = 0, c = regrip_margin (gated on
        ``regrip_speed_m_s``). Measured (bench_floor.py --grid, issue 13's section of
        BENCHMARKS.md): 0.3 with regrip_time_s 0.01 s takes the launch slip at μ 0.3 from 14
        to 5–6 samples and the RTI's settled slip at μ 0.3 with the raised CG away; 0.5 cut
        one more sample but raised the peak entering the wet strip (the cut moves the demand
        onto a wheel not yet found on it: 134 → 227 mm/s); a fixed 0.3 cut once made the
        attribution accuse rolling wheels (``aggressive`` at μ 0.35 on the wet strip, before
        the creep test: two wheels handed μ ≈ 0.1 for seconds, 2 m off)
    regrip_time_s : the time within which the regrip bound is to stop the estimated slip [s]
        (0: the fixed cut ``regrip_margin``); 0.01 s = one sample of the grid's controllers
    regrip_speed_m_s : the regrip bound applies only while the wheel's estimated slip speed ŝ
        exceeds this [m/s] (0: under every slipping wheel): a fast slip is unambiguous, while a
        small one is where the attribution can be wrong
    probe_hold_s : no probing for this long after a wheel's slip, at first [s]
    probe_hold_max_s : the longest hold, reached by doubling on the same floor [s]
    shared_floor_hold : a wheel whose slip measures the μ another wheel's last slip measured
        (within ``same_floor_tolerance``) takes the longest such hold, doubled: the floor is
        one already found, and probing it again from the first hold pays its slip again
        (bench_floor.py --grid: on uniform floors at μ 0.3–0.45 every wheel otherwise pays a
        first probe after 0.5 s, 2–4 slipping samples each)
    floor_prior : the floor prior (:meth:`FrictionBounds.prior_bound`): a slip's measured μ
        becomes a ceiling on the bound of every other wheel that has not proven more, which
        the wheel then probes up as after a slip of its own (its hold, then
        ``probe_rate_per_s`` or ``idle_rate_per_s``, in ``probe_step`` steps). Why: until a
        wheel slips itself its μ̂ rests on nothing but the platform's μ, while the wheels of a
        rigid robot stand within its footprint (0.39 m apart on the paper robot, at most
        0.56 m on mecanum4), inside the floor patches a slip is likely to have found (a
        wet strip, a rug); a bound is a low quantile of what the floor may be, not its mean,
        so the floor one wheel found is the bound under a wheel that knows no better. A wheel
        that carried more without slipping has proven another floor and keeps its own
        bound. The cost falls where only some wheels are on a patch: the dry ones are held
        to the wet μ until their probing lifts the prior (the wet cells of bench_floor.py
        --grid)
    same_floor_tolerance : relative difference of two slips' μ within which the floor counts
        as unchanged [-]
    probe_rate_per_s : relative growth of μ̂ per second while the wheel uses >=
        ``probe_usage`` of its bound without slipping [1/s]: 0.3/s brings a bound from 0.29
        back to 0.8 in 3.4 s of use
    idle_rate_per_s : relative growth of μ̂ per second otherwise [1/s]
    probe_step : the bound handed on follows μ̂'s probing growth in steps of this relative
        size [-] (μ̂ itself grows at the rates above; a cut is handed on at once; 0: the
        ramp itself). Why steps: on three wheels a steady slip is invisible (the
        speeds fit a rigid motion), and a slipping wheel settles within τ_m = J_u/(k_m/(k_n·R_A)
        + b) = 6.6 ms at a slip of a²·ΔF/(k_m/(k_n·R_A) + b) = 9 mm/s per newton ΔF it is asked
        beyond μN (paper robot). A bound that ramps past μ at 0.3 %/step asks ever more without a
        change the motor dynamics can see (deficit ≈ m_eff·ṡ ≈ 0), so the slip creeps up past
        10 mm/s unseen. A raise of 8 % asks up to 0.08·μN = 1.6–4.2 N at once (μ = 0.3–0.8):
        the slip's onset in that interval shows a deficit of about half of it, which the
        slip-speed test flags (≥ 1.3 N overshoot, 11 mm/s of settled slip), and an overshoot
        too small to flag settles below 10 mm/s.
    probe_usage : share of the bound above which the bound counts as tested [-]
    rigid_threshold_rad_s : norm of the rigid-motion residual that corroborates a slip (n >= 4)
        [rad/s]; 2 rad/s is 6 mm/s of slip at the paper robot's wheel
    imu_threshold_m_s2 : wheels-vs-IMU acceleration mismatch that corroborates a slip [m/s²]
    imu_bias_gain : per-sample gain of the IMU's bias trackers while the robot moves and no
        wheel slips [-] (:mod:`mecanum_mpc.traction_imu`)
    gyro_threshold_rad_s : wheels-vs-gyroscope yaw-rate mismatch that corroborates a slip
        [rad/s]; 0.012 rad/s is 8 mm/s of slip on one of the paper robot's wheels, 7 times
        the residual's noise from 0.3 rad/s of encoder noise (:mod:`mecanum_mpc.traction_imu`)
    imu_rest_bias_gain : per-sample gain of the bias trackers while the robot stands still [-]
    rest_speed_rad_s : every motor slower than this at both ends of an interval: at rest [rad/s]
        (3 mm/s at the paper robot's wheel, over 3 σ of 0.3 rad/s encoder noise)
    launch_slip_m_s : the cautious launch's design slip [m/s] (0: no cautious launch). The
        first interval on an unknown floor slips before any sample can show it: a wheel asked
        ΔF beyond μN from rest spins up with its own time constant τ_m = J_u/c (c =
        k_m/(k_n·R_A) + b) to a slip of a²·ΔF/c·(1 − exp(−dt/τ_m)) by the first sample
        (6.9 mm/s per newton on the paper robot, 1.9 on mecanum4). The launch bound is
        μ_0,i = ``launch_floor_friction`` + Δ_i, Δ_i = launch_slip/(that slip per newton·N_i
        at rest) (at 0.1 m/s: 0.52 on the paper robot; above the platform's μ, so no cautious
        launch, on mecanum4). On demand (``launch_on_demand``, the default) it is a cap that
        rises with the traction proven, handed on only where the plan asks for more; fixed,
        the bound starts there and probes up by ``launch_step``
    launch_on_demand : the launch bound as a cap (:meth:`FrictionBounds.launch_bound`):
        max(proven μ, ``launch_floor_friction``) + Δ_i, handed on by the controller wrapper
        only under a wheel its last plan asks more of (a demand that rises by less than Δ_i
        per sample is never touched: on the nominal floor only ``aggressive``'s launch from
        rest, 0.79·N, is held, for 1–3 samples). False: the fixed launch bound (it cost the
        fast reversal 17–24 % of its nominal tracking: its launch asks 0.52–0.57·N over
        several samples)
    proof_memory_s : time constant over which a traction proven without slipping fades from
        the cap [s] (0: never; the cap then ends once it reaches the platform's μ). The floor
        a wheel proved is the floor where it was: with the proof fading, a wheel whose demand
        jumps after a lull (its neighbour's bound was cut, say) is held to what it proved
        lately plus Δ_i. Measured: entering the wet strip at μ 0.3 with the raised CG, 196 →
        85 mm/s
    launch_floor_friction : the least floor μ the cautious launch is designed for [-]
    launch_step : while a wheel is still on its launch bound, each sample in which it carries
        at least ``probe_usage`` of it without slipping raises it by this share at once [-],
        until the platform's μ (0.52 → 0.63 → 0.75 → 0.8: three samples of a launch at the
        limit); a slip ends the launch (the measured μ and the usual probing take over)
    creep_speed_threshold_m_s : the creep test's threshold [m/s] (0: off): the slip velocity
        integrated from the deficits WITHOUT the dead band (so that a slip creeping up by less
        than ``slip_deadband_m_s2`` adds up), counted only for a wheel that rides its bound
        (uses at least ``probe_usage`` of the bound handed on: a creep happens at the friction
        limit under a bound that is too high). Measured on issue 13's grid at μ = 0.8 (noise
        on, no slip): at most 7 mm/s on a riding wheel (bench_floor.py --grid); a creep of
        0.28 m/s² (the RTI at μ 0.45 with the raised CG) reaches 12 mm/s within 70 ms
    """

    slip_acceleration_threshold_m_s2: float = 1.34
    slip_speed_threshold_m_s: float = 0.006
    slip_memory_s: float = 0.5
    slip_deadband_m_s2: float = 0.25
    min_slip_friction: float = 0.1
    margin: float = 0.05
    regrip_margin: float = 0.3
    regrip_speed_m_s: float = 0.0
    probe_hold_s: float = 0.5
    probe_hold_max_s: float = 8.0
    same_floor_tolerance: float = 0.1
    probe_rate_per_s: float = 0.3
    idle_rate_per_s: float = 0.15
    probe_step: float = 0.16
    probe_usage: float = 0.8
    rigid_threshold_rad_s: float = 2.0
    imu_threshold_m_s2: float = 1.5
    imu_bias_gain: float = 0.01
    gyro_threshold_rad_s: float = 0.012
    imu_rest_bias_gain: float = 0.1
    rest_speed_rad_s: float = 1.0
    creep_speed_threshold_m_s: float = 0.012
    launch_slip_m_s: float = 0.1
    launch_floor_friction: float = 0.3
    launch_step: float = 0.2
    shared_floor_hold: bool = True
    regrip_time_s: float = 0.01
    launch_on_demand: bool = True
    proof_memory_s: float = 0.5
    floor_prior: bool = True

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in _SWITCHES:
                if not isinstance(value, bool):
                    raise ValueError(
                        f"TractionTuning.{f.name} must be True or False, got {value!r}"
                    )
                continue
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"TractionTuning.{f.name} must be a number, got {value!r}")
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"TractionTuning.{f.name} must be finite and >= 0, got {value!r}")
        positive = (
            "slip_acceleration_threshold_m_s2",
            "rigid_threshold_rad_s",
            "imu_threshold_m_s2",
            "gyro_threshold_rad_s",
        )
        for name in positive:
            if getattr(self, name) == 0.0:
                raise ValueError(f"TractionTuning.{name} must be > 0")
        for name in (
            "margin",
            "regrip_margin",
            "probe_usage",
            "imu_bias_gain",
            "imu_rest_bias_gain",
            "min_slip_friction",
        ):
            if getattr(self, name) >= 1.0:
                raise ValueError(f"TractionTuning.{name} must be < 1, got {getattr(self, name)!r}")


class FrictionBounds:
    """μ̂ under each of n wheels, starting at (and never above) ``nominal`` [-].

    Attributes
    ----------
    friction : μ̂, shape (n,) [-]
    """

    def bound(self) -> FloatArray:
        """The friction coefficient to hand on, shape (n,) [-]: μ̂ as last released by a
        probing step (``TractionTuning.probe_step``); less under a wheel that slipped in the
        last sample (``regrip_margin``) until it regrips."""
        t = self.tuning
        cut = max(t.regrip_margin, t.margin)
        if t.regrip_time_s > 0.0:
            # The cut that stops the estimated slip within regrip_time_s, at least the margin.
            cut = np.clip(self._regrip_cut, t.margin, max(t.regrip_margin, t.margin))
        regrip = self.friction * (1.0 - cut) / (1.0 - t.margin)
        return np.where(self._regripping, regrip, self._released)

    def __init__(
        self, n: int, nominal: float, tuning: TractionTuning, launch: FloatArray | None = None
    ) -> None:
        self.nominal = float(nominal)
        self.tuning = tuning
        # The cautious launch bound per wheel (TractionTuning.launch_slip_m_s), or none.
        start = np.full(n, self.nominal) if launch is None else np.asarray(launch, dtype=float)
        self._on_demand = launch is not None and tuning.launch_on_demand
        # On demand, μ̂ starts at the platform's μ and the launch is a cap (launch_bound).
        self._launch_start = np.minimum(start, self.nominal)
        self.friction = np.full(n, self.nominal) if self._on_demand else self._launch_start.copy()
        self._launch = self._launch_start < self.nominal  # still in the cautious launch
        self._tested = np.zeros(n)  # traction proven since the last slip [-]
        self._proven = np.zeros(n)  # the same, fading with TractionTuning.proof_memory_s [-]
        self._since_slip = np.full(n, math.inf)
        self._hold = np.full(n, tuning.probe_hold_s)
        self._slip_friction = np.full(n, np.nan)  # μ measured at each wheel's last slip
        self._slipped = np.zeros(n, dtype=bool)
        self._regripping = np.zeros(n, dtype=bool)
        self._regrip_cut = np.zeros(n)  # the relative cut each slipping wheel needs [-]
        self._released = self.friction.copy()  # μ̂ as last handed on in a probing step
        # The floor prior (TractionTuning.floor_prior): its ramp, what it hands on, its clock.
        self._prior = np.full(n, math.inf)
        self._prior_released = np.full(n, math.inf)
        self._prior_since = np.zeros(n)

    def update(
        self,
        slipping: NDArray[np.bool_],
        used: FloatArray,
        dt: float,
        slip_speed: FloatArray | None = None,
        regrip_cut: FloatArray | None = None,
    ) -> None:
        """One sample: ``slipping`` wheels measured μ = ``used`` (|F̂|/N); the others carried
        ``used`` without slipping, over ``dt`` [s]. ``slip_speed``: ŝ along each wheel's force
        [m/s], for the regrip bound's gate (None: every slipping wheel is fast).
        ``regrip_cut``: shape (n,), the share of its measured μ by which each slipping wheel's
        ask must fall below μN to stop its slip within ``regrip_time_s`` [-] (used only with
        ``regrip_time_s`` > 0; None: none beyond the margin)."""
        t = self.tuning
        if regrip_cut is not None:
            self._regrip_cut = np.asarray(regrip_cut, dtype=float)
        measured = np.minimum((1.0 - t.margin) * used, self.nominal)
        # Within one slip (consecutive slip steps) the least measured value holds: a step in
        # which the wheel rolled part of the time under-reads μ, which is the safe side. But
        # a wheel carries μN only if it is asked for it: one that carried less than
        # probe_usage of the bound it was handed (its regrip bound, say, after the demand
        # moved to the other wheels) measured what it was asked, not the floor.
        continuing = slipping & self._slipped
        asked = used >= t.probe_usage * self.bound()
        reading = slipping & ~(continuing & ~asked)
        self.friction = np.where(
            continuing & asked,
            np.minimum(self.friction, measured),
            np.where(reading, measured, self.friction),
        )
        self._tested = np.where(reading, np.minimum(used, self.nominal), self._tested)
        self._tested = np.where(slipping, self._tested, np.maximum(self._tested, used))
        if t.proof_memory_s > 0.0:
            fade = math.exp(-dt / t.proof_memory_s)
            kept = np.maximum(self._proven * fade, np.minimum(used, self.nominal))
            self._proven = np.where(reading, np.minimum(used, self.nominal), kept)
        self._slipped = slipping.copy()
        fast = True if slip_speed is None else slip_speed > t.regrip_speed_m_s
        self._regripping = slipping & fast
        self._update_hold(slipping & ~continuing, used)
        self._since_slip = np.where(slipping, 0.0, self._since_slip + dt)
        probing = (~slipping) & (self._since_slip >= self._hold)
        # The wheel tests the bound it was handed (the released step, below μ̂ while probing).
        tested = used >= t.probe_usage * np.minimum(self.friction, self._released)
        rate = np.where(tested, t.probe_rate_per_s, t.idle_rate_per_s)
        raised = self.friction * (1.0 + np.where(probing, rate * dt, 0.0))
        # A traction carried without slipping is proven (to the estimate's accuracy, so less
        # the same margin as a measured μ): never assume less.
        floor = (1.0 - t.margin) * self._tested
        raised = np.where(slipping, raised, np.maximum(raised, floor))
        self.friction = np.minimum(raised, self.nominal)
        # Probing is handed on in steps (TractionTuning.probe_step): a cut passes at once.
        step = self.friction >= self._released * (1.0 + t.probe_step)
        release = (self.friction < self._released) | step | (self.friction == self.nominal)
        self._released = np.where(release, self.friction, self._released)
        self._update_launch(slipping, tested)
        if t.floor_prior:
            self._update_prior(slipping, used, dt)

    def prior_bound(self) -> FloatArray:
        """The floor prior per wheel, shape (n,) [-] (``TractionTuning.floor_prior``): the μ
        another wheel's slip measured, as probed up since, under a wheel that had proven less;
        inf where there is none. The controller wrapper hands on the lower of it and
        :meth:`bound`."""
        return self._prior_released.copy()

    def _update_prior(self, slipping: NDArray[np.bool_], used: FloatArray, dt: float) -> None:
        """Set the floor prior from this sample's slips, then probe it (as μ̂ is probed)."""
        t = self.tuning
        proven = (1.0 - t.margin) * self._tested
        # A wheel's own slip measures its own floor: its prior ends.
        self._prior = np.where(slipping, math.inf, self._prior)
        if slipping.any():
            found = float(np.min(self.friction[slipping]))
            handed = np.minimum(self.friction, self._prior_released)
            new = ~slipping & (handed > found) & (proven < found)
            self._prior = np.where(new, found, self._prior)
            self._prior_released = np.where(new, found, self._prior_released)
            self._prior_since = np.where(new, 0.0, self._prior_since)
        self._prior_since = self._prior_since + dt
        probing = ~slipping & (self._prior_since >= self._hold)
        tested = used >= t.probe_usage * self._prior_released
        rate = np.where(tested, t.probe_rate_per_s, t.idle_rate_per_s)
        raised = self._prior * (1.0 + np.where(probing, rate * dt, 0.0))
        self._prior = np.maximum(raised, proven)
        step = self._prior >= self._prior_released * (1.0 + t.probe_step)
        release = step | (self._prior < self._prior_released)
        self._prior_released = np.where(release, self._prior, self._prior_released)
        # Probed up to the wheel's own μ̂ (or its own slip): the prior says nothing more.
        done = ~np.isfinite(self._prior) | (self._prior_released >= self.friction)
        self._prior = np.where(done, math.inf, self._prior)
        self._prior_released = np.where(done, math.inf, self._prior_released)

    def launch_bound(self) -> FloatArray:
        """The on-demand launch's cap per wheel, shape (n,) [-]; inf for a wheel out of its
        launch, or without the on-demand launch (``TractionTuning.launch_on_demand``).

        A wheel that carried μ_t without slipping has μ >= μ_t; one not yet tested is assumed
        on at least ``launch_floor_friction`` (μ_f). Asked up to max(μ_t, μ_f) + Δ_i, with
        Δ_i = μ_0,i − μ_f the launch's design margin (the traction beyond μN that spins the
        wheel up to ``launch_slip_m_s`` within one interval), it slips by at most that much
        before a sample can show it. So the cap rises as fast as the wheel proves its grip.
        """
        if not self._on_demand:
            return np.full(self.friction.shape, np.inf)
        t = self.tuning
        proven = self._proven if t.proof_memory_s > 0.0 else self._tested
        cap = self._launch_start + np.maximum(proven - t.launch_floor_friction, 0.0)
        return np.where(self._launch, np.minimum(cap, self.nominal), np.inf)

    def _update_launch(self, slipping: NDArray[np.bool_], tested: NDArray[np.bool_]) -> None:
        """The cautious launch (``TractionTuning.launch_slip_m_s``): a wheel that carried its
        launch bound without slipping gets ``launch_step`` more at once; a slip ends it.
        On demand (:meth:`launch_bound`) the cap follows the tested traction instead, and the
        launch ends once it reaches the platform's μ."""
        t = self.tuning
        if not (self._on_demand and self.tuning.proof_memory_s > 0.0):
            self._launch &= ~slipping
        if self._on_demand:
            # With a fading proof the cap stays on; without, it ends at the platform's μ.
            if self.tuning.proof_memory_s <= 0.0:
                self._launch &= self.launch_bound() < self.nominal
            return
        # The probing above grew μ̂ a little; the launch bound is its own (last released).
        base = np.where(self._launch, self._released, self.friction)
        raised = np.minimum(base * (1.0 + t.launch_step), self.nominal)
        launch_raise = self._launch & tested
        grown = np.where(launch_raise, raised, base)
        self.friction = np.where(self._launch, grown, self.friction)
        self._released = np.where(self._launch, grown, self._released)
        self._launch &= self.friction < self.nominal

    def _update_hold(self, onset: NDArray[np.bool_], used: FloatArray) -> None:
        """At a slip's first step: double the hold on the same floor, reset it on a new one."""
        t = self.tuning
        previous = self._slip_friction
        same = np.abs(used - previous) <= t.same_floor_tolerance * previous  # False for NaN
        while_probing = self._since_slip >= self._hold
        doubled = np.minimum(2.0 * self._hold, t.probe_hold_max_s)
        hold = np.where(same & while_probing, doubled, np.where(same, self._hold, t.probe_hold_s))
        if t.shared_floor_hold:
            # A wheel that finds the μ another wheel's last slip measured pays a slip on a
            # floor already found: it takes the longest such wheel's hold, doubled.
            others = np.abs(used[:, None] - previous[None, :]) <= (
                t.same_floor_tolerance * previous[None, :]
            )
            np.fill_diagonal(others, False)
            inherited = np.max(np.where(others, self._hold[None, :], 0.0), axis=1)
            shared = np.minimum(2.0 * inherited, t.probe_hold_max_s)
            hold = np.where(others.any(axis=1), np.maximum(hold, shared), hold)
        self._hold = np.where(onset, hold, self._hold)
        self._slip_friction = np.where(onset, used, self._slip_friction)

    def floor_friction(self) -> float:
        """The least μ any wheel's last slip measured [-] (inf before any slip)."""
        known = self._slip_friction[np.isfinite(self._slip_friction)]
        return float(known.min()) if known.size else math.inf

    def confidence(self) -> FloatArray:
        """The tested share of each bound, in [0, 1] [-]."""
        return np.clip((1.0 - self.tuning.margin) * self._tested / self.friction, 0.0, 1.0)
