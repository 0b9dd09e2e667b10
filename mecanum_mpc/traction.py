"""Traction estimation: which wheels slip, and how much friction each one has under it.

The controllers are built for a floor of friction μ (the platform's); the true floor may give
less, and differently under each wheel (:mod:`mecanum_mpc.floor`). The floor's μ shows only
where the traction is used up: a wheel that rolls proves only that μ_i >= |F_i|/N_i, a wheel
that slips carries F_i = ±μ_i·N_i and so measures μ_i. :class:`TractionEstimator` finds the
slipping wheels each sample and turns what they carry into a per-wheel bound μ̂_i for the
controller (:class:`~mecanum_mpc.controllers.adaptive_traction.AdaptiveTractionController`).

Slip evidence: motor dynamics, rigid motion and the IMU (:mod:`mecanum_mpc.traction_slip`,
which finds the slipping wheels each sample).

The bound. Each wheel keeps μ̂_i (start: the platform's μ, the most it ever hands on; with
the fixed cautious launch, ``launch_on_demand`` False, a launch bound derived from the first
interval's slip physics and probed up by ``launch_step`` per sample that tests it):

- on a slip step, μ̂_i = (1 − ``margin``)·|F̂_i|/N_i, the measured μ backed off so that the
  controller, which rides its bound, stays below the true limit (N_i from the model's loads at
  the interval's state, load transfer included); F̂_i here takes the slipping wheel's mean
  speed from its own fast dynamics (a free wheel settles in a few ms, so the average of the
  two samples would misjudge its back-EMF: by up to 80 % at 24 V), and within one slip the
  least value holds;
- while no slip is seen, cautious probing: after a hold without slip, μ̂_i grows by
  ``probe_rate_per_s`` (a share of itself per second) while the wheel uses at least
  ``probe_usage`` of its bound (the bound is being tested and holds), by ``idle_rate_per_s``
  otherwise. The hold starts at ``probe_hold_s``; a slip found while probing that measures
  the same μ as the wheel's previous slip (within ``same_floor_tolerance``) says the floor
  has not changed and doubles it (up to ``probe_hold_max_s``), so that a uniformly slippery
  floor is probed ever more rarely; a slip on a different μ resets it (a new floor), and a
  wheel that finds the μ another wheel's last slip measured takes that wheel's hold, doubled
  (``shared_floor_hold``). A traction used without slipping is a proven lower bound, and μ̂_i
  is never below it (less the same margin).

What the controller is handed (``TractionEstimate.bound``) is μ̂ with two changes, both for
the slips the motor dynamics cannot see or stop quickly (and two more, the floor prior and
the launch cap, that the controller wrapper applies):

- probing is handed on in steps of ``probe_step`` (16 %): μ̂ ramps, the bound stays until μ̂
  is a step above it, then jumps to μ̂ (a cut passes at once). On three wheels a slip that
  settles is invisible, and a bound that ramps past μ lets a slip creep up past 10 mm/s
  without a change to see; a step asks its whole overshoot at once, and the onset shows;
- while a wheel is found slipping the bound under it is (1 − c)·measured μ, c =
  m_eff·ŝ/(``regrip_time_s``·μN) clipped to [``margin``, ``regrip_margin``]: asked (1 − c)·μN
  the wheel loses slip speed at c·μN/m_eff, so the estimated slip ŝ stops within
  regrip_time_s (a fast slip is cut hard, a probe's small one by the margin);
- the floor prior (``floor_prior``): beside the bound each wheel may have a ceiling,
  ``TractionEstimate.floor_prior``, the least μ another wheel's slip measured, set under a
  wheel that had proven less and probed up from there as after a slip of its own; the
  wrapper hands on the lower of the two. Until a wheel slips itself its μ̂ is only the
  platform's μ, while the wheels of a rigid robot stand on one floor patch far more often
  than not (they are within the robot's footprint): on the paper robot's ``aggressive`` at
  μ 0.3, wheel 0 otherwise meets the floor the two others had measured at the launch by
  slipping twice, a second later;
- the cautious launch on demand (``launch_slip_m_s`` > 0, ``launch_on_demand``): beside the
  bound each wheel has a cap, ``TractionEstimate.launch_bound`` = max(μ proven lately,
  ``launch_floor_friction``) + Δ_i, Δ_i the traction beyond μN that spins a wheel up by
  ``launch_slip_m_s`` within one interval; the wrapper hands the cap on instead of the bound
  under a wheel whose coming interval the last plan asks more of. A sudden demand (the
  launch from rest, a wheel loaded when its neighbour is cut) then slips at most that much
  before a sample shows it; a demand that rises smoothly is never touched.

Confidence: μ_tested,i / μ̂_i in [0, 1], where μ_tested is the traction the wheel has proven
since its last slip (the slip's measured μ, then the largest |F̂|/N it carried without
slipping): 1 when the whole bound has been tested, lower while it rests on probing.

A sample with a lost channel (or the first after one) is not evaluated: the estimate is held
and marked ``evaluated = False``.

Limits (measured, see benchmarks/bench_floor.py --grid). On three wheels without an IMU a
slip that neither grows nor shrinks is invisible (the speeds fit a rigid motion, and the
torques then fit the measured accelerations): ŝ forgets it at the leak's rate, so such a wheel
counts as rolling once its bound has been cut. A slip that creeps (a deficit inside the dead
band, as when the demand itself rises slowly through μ below an untested bound) is found
late or not at all by the creep test (the gyroscope sees it at its full size). The first
interval on an unknown floor slips before any sample can show it: on the paper robot's
``aggressive`` launch at μ = 0.3 the slip reaches 0.25 m/s within those 10 ms without the
cautious launch (0.10 m/s under its cap, ``launch_slip_m_s`` = 0.1). On mecanum4 the rolling model
carries biases of about 0.2 m/s² in slip acceleration at full voltage, which sets the dead
band.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mecanum_mpc.casadi_lock import builds_casadi
from mecanum_mpc.model import PlatformModel
from mecanum_mpc.signals import Measurement
from mecanum_mpc.traction_balance import BufferedCall, interval_balance
from mecanum_mpc.traction_bounds import FrictionBounds, TractionTuning
from mecanum_mpc.traction_imu import ImuSlipTest
from mecanum_mpc.traction_slip import SlipAttribution

__all__ = ["TractionEstimate", "TractionEstimator", "TractionTuning"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class TractionEstimate:
    """What the estimator concluded at one sample. Arrays shape (n,), one entry per wheel.

    Attributes
    ----------
    time_s : the sample's time [s]
    friction : μ̂, the friction coefficient estimated under each wheel [-]
    bound : the friction coefficient the controller is to assume under each wheel [-]: μ̂,
        or the regrip bound (1 − regrip_margin)·measured μ under a wheel found slipping
    confidence : the tested share of μ̂, in [0, 1] [-] (module docstring)
    slipping : the wheels found slipping over the last interval
    traction_deficit_n : D along each wheel's force direction [N] (> 0: carries less than the
        rolling model says); NaN when not evaluated
    contact_force_n : F̂, what each wheel carried by its own torque balance [N]; NaN likewise
    normal_loads_n : N_i, the model's normal loads at the interval's mean state (load transfer
        included) [N]; μ̂_i·N_i is the force bound handed on at that state; NaN likewise
    slip_speed_m_s : ŝ along each wheel's force direction, the slip velocity estimated from
        the deficits [m/s]
    motor_evidence : wheels whose deficit alone exceeded the threshold
    rigid_motion_evidence : the rigid-motion residual exceeded its threshold (n >= 4)
    imu_evidence : the IMU disagreed with the wheels; None without an IMU sample pair
    evaluated : False when the sample (or the one before) had lost channels: estimate held
    launch_bound : the on-demand launch's cap under each wheel [-] (inf: none; the wrapper
        hands it on instead of ``bound`` where the plan is about to ask for more,
        :class:`~mecanum_mpc.controllers.adaptive_traction.AdaptiveTractionController`)
    floor_prior : the floor prior under each wheel [-] (inf: none): the μ another wheel's slip
        measured, as probed up since, under a wheel that had proven less
        (``TractionTuning.floor_prior``); the wrapper hands on the lower of it and ``bound``
    """

    time_s: float
    friction: FloatArray
    bound: FloatArray
    confidence: FloatArray
    slipping: NDArray[np.bool_]
    traction_deficit_n: FloatArray
    contact_force_n: FloatArray
    normal_loads_n: FloatArray
    slip_speed_m_s: FloatArray
    motor_evidence: NDArray[np.bool_]
    rigid_motion_evidence: bool
    imu_evidence: bool | None
    evaluated: bool
    launch_bound: FloatArray
    floor_prior: FloatArray


class TractionEstimator(SlipAttribution):
    """Slip detection and per-wheel friction estimate from encoders, currents and an IMU.

    Parameters
    ----------
    model : the controller's model (what it believes of the robot; its μ is the most the
        estimator ever hands on)
    sample_time_s : period between measurements [s]
    tuning : thresholds and rates
    imu_mounting_point_m : where the IMU sits in body axes, (p_x, p_y) [m] (as its
        :class:`~mecanum_mpc.imu.IMUConfig` says)
    """

    @builds_casadi
    def __init__(
        self,
        model: PlatformModel,
        sample_time_s: float,
        tuning: TractionTuning | None = None,
        *,
        imu_mounting_point_m: tuple[float, float] = (0.0, 0.0),
    ) -> None:
        if not (isinstance(sample_time_s, int | float) and math.isfinite(sample_time_s)):
            raise ValueError(f"sample_time_s must be a positive time in s, got {sample_time_s!r}")
        if sample_time_s <= 0.0:
            raise ValueError(f"sample_time_s must be > 0 s, got {sample_time_s!r}")
        if tuning is not None and not isinstance(tuning, TractionTuning):
            raise ValueError(f"tuning must be a TractionTuning, got {tuning!r}")
        self.model = model
        self.sample_time_s = float(sample_time_s)
        self.tuning = tuning or TractionTuning()
        self.n_wheels = n = model.n_wheels
        self.nominal_friction = float(model.platform.friction_coefficient)
        c = model.motor_constants
        self._levers = np.asarray(model.contact_levers, dtype=float)
        j_u = np.broadcast_to(c.drive_inertia_kgm2, (n,))
        self._mass = j_u / self._levers**2  # m_eff = J_u/a² [kg]
        self._j_u = np.asarray(j_u, dtype=float)
        back_emf = np.asarray(c.torque_constant_nm_per_a) / (
            np.asarray(c.speed_constant_rad_per_vs) * np.asarray(c.resistance_ohm)
        )
        self._spin_tau = self._j_u / (back_emf + np.asarray(c.damping_nms))
        self._spin_decay = np.exp(-self.sample_time_s / self._spin_tau)
        self._E = np.asarray(model.contact_matrix, dtype=float)
        body = model.platform
        m_b = np.diag([body.mass_kg, body.mass_kg, body.yaw_inertia_kgm2])
        # The rolling platform's inertia in body coordinates, M_b + Σ m_j·E_jᵀ·E_j (= the
        # model's M_b + Kᵀ·J_u·K, since E_j = a_j·K_j).
        self._inertia = m_b + (self._E.T * self._mass) @ self._E
        self._leak = math.exp(-self.sample_time_s / self.tuning.slip_memory_s)
        # The creep test is for three wheels: with more, the rigid-motion residual sees a slip
        # at the velocity level, and the rolling model's biases (≈ 0.2 m/s² on mecanum4) would
        # add up in an integrator without the dead band.
        self._creep_test = n == 3 and self.tuning.creep_speed_threshold_m_s > 0.0
        self._pinv = np.linalg.pinv(model.speed_matrix)
        # Diagonal of P = I − K·K⁺, the projector onto speeds no rigid motion explains.
        self._projector = np.diag(np.eye(n) - model.speed_matrix @ self._pinv).copy()
        self._residual = np.zeros(n)
        point = np.asarray(imu_mounting_point_m, dtype=float)
        if point.shape != (2,) or not np.all(np.isfinite(point)):
            raise ValueError(f"imu_mounting_point_m must be 2 finite numbers, got {point!r}")
        self._imu = ImuSlipTest(self._pinv, self._levers, point, self.tuning)
        self._balance = BufferedCall(interval_balance(model), n)
        self._launch = self._launch_bounds()
        self.reset()

    def _launch_bounds(self) -> FloatArray | None:
        """μ_0 per wheel for the cautious launch (TractionTuning.launch_slip_m_s), or None.

        The slip a wheel reaches in the first interval per newton it is asked beyond μN, from
        rest: a²/c·(1 − exp(−dt/τ_m)) [m/s per N] (its own first-order dynamics), at the
        loads at rest N_i.
        """
        t, n = self.tuning, self.n_wheels
        if t.launch_slip_m_s <= 0.0:
            return None
        zero = np.zeros(n)
        loads_at_rest = self._balance(zero, zero, zero, zero, zero)[2]
        damping = self._j_u / self._spin_tau  # c = k_m/(k_n·R_A) + b [N·m·s]
        per_newton = self._levers**2 / damping * (1.0 - self._spin_decay)
        return t.launch_floor_friction + t.launch_slip_m_s / (per_newton * loads_at_rest)

    def reset(self) -> None:
        """Forget everything: the platform's μ under every wheel, untested."""
        n = self.n_wheels
        self._bounds = FrictionBounds(n, self.nominal_friction, self.tuning, self._launch)
        self._slip_speed = np.zeros(n)
        self._creep = np.zeros(n)
        self._previous: Measurement | None = None
        self._imu.reset()
        self._last = self._held_estimate(0.0, np.zeros(n, dtype=bool))

    @property
    def friction(self) -> FloatArray:
        """The current μ̂ (n,) [-] (a copy)."""
        return self._bounds.friction.copy()

    @property
    def last_estimate(self) -> TractionEstimate:
        """The most recent estimate (a held one before the first evaluated sample)."""
        return self._last

    def update(
        self,
        time_s: float,
        measurement: Measurement,
        held_voltages: NDArray,
        load_torque_nm: NDArray | None = None,
    ) -> TractionEstimate:
        """Evaluate the interval that ended at ``measurement``.

        Parameters
        ----------
        time_s : the sample's time [s]
        measurement : the new sample (its IMU reading is used when present)
        held_voltages : shape (n,) [V], the voltages applied over the interval that just ended
        load_torque_nm : shape (n,) [N·m], load torques believed at the wheels (e.g. an
            offset-free filter's estimate); default zero. A load torque is indistinguishable
            from contact force in a wheel's torque balance, so it is taken off F̂.
        """
        n = self.n_wheels
        if not isinstance(measurement, Measurement) or measurement.n_wheels != n:
            raise ValueError(
                f"measurement must be a Measurement of {n} wheels, got {measurement!r}"
            )
        u = np.asarray(held_voltages, dtype=float)
        if u.shape != (n,) or not np.all(np.isfinite(u)):
            raise ValueError(f"held_voltages must be {n} finite numbers, got {held_voltages!r}")
        w = np.zeros(n) if load_torque_nm is None else np.asarray(load_torque_nm, dtype=float)
        if w.shape != (n,) or not np.all(np.isfinite(w)):
            raise ValueError(f"load_torque_nm must be {n} finite numbers, got {load_torque_nm!r}")
        previous, self._previous = self._previous, measurement
        if previous is None or not (previous.complete and measurement.complete):
            self._last = self._held_estimate(time_s, np.zeros(n, dtype=bool))
            return self._last
        self._last = self._evaluate(time_s, previous, measurement, u, w)
        return self._last

    # Internals --------------------------------------------------------------------------
    def _evaluate(
        self, time_s: float, before: Measurement, now: Measurement, u: FloatArray, w: FloatArray
    ) -> TractionEstimate:
        t, dt = self.tuning, self.sample_time_s
        phi_mean = 0.5 * (before.motor_speeds + now.motor_speeds)
        phi_dot = (now.motor_speeds - before.motor_speeds) / dt
        di_dt = (now.currents - before.currents) / dt
        rigid, carried, loads = self._balance(phi_mean, u, di_dt, phi_dot, w)
        direction = np.sign(rigid)
        used = np.abs(carried) / np.maximum(loads, 1e-9)
        rigid_flag = self._rigid_evidence(now)
        imu = self._imu.check(before, now, phi_dot)
        imu_flag = None if imu is None else imu.evidence
        scale = 0.5 if rigid_flag or imu_flag else 1.0
        # Riding what is handed on (the floor prior included: the wrapper applies it).
        handed = np.minimum(self._bounds.bound(), self._bounds.prior_bound())
        riding = used >= t.probe_usage * handed
        slipping, signed = self._attribute(phi_dot, rigid - carried, direction, used, scale, riding)
        if not slipping.any():
            suspect = self._suspect(imu, rigid_flag, direction, used)
            if suspect is not None:
                slipping[suspect] = True
        # Signed, so that the encoder noise telescopes; read along the force's direction.
        self._slip_speed = self._integrate(signed)
        # A flag consumes the creep evidence: the bound is cut on it, and a creep that goes on
        # under the new bound must add up again (otherwise the memory of one slip would flag
        # the wheel again at each sample, and each cut to what it carries would ratchet its
        # bound down).
        self._creep = np.where(slipping, 0.0, self._integrate(signed, deadband=False))
        slip_speed = self._slip_speed * direction
        deficit = signed * direction
        onset = t.slip_acceleration_threshold_m_s2 * self._mass  # [N] per wheel
        motor = (deficit > onset) | (slip_speed > t.slip_speed_threshold_m_s)
        if slipping.any():
            spun = self._slipping_force(before, now, u, w)
            used = np.where(slipping, np.abs(spun) / np.maximum(loads, 1e-9), used)
            carried = np.where(slipping, spun, carried)
        self._bounds.update(slipping, used, dt, slip_speed, self._regrip_cut(slip_speed, carried))
        if not slipping.any() and imu is not None:
            self._imu.track_biases(before, now, imu)
        return TractionEstimate(
            time_s=float(time_s),
            friction=self._bounds.friction.copy(),
            bound=self._bounds.bound(),
            confidence=self._bounds.confidence(),
            slipping=slipping,
            traction_deficit_n=deficit,
            contact_force_n=carried,
            normal_loads_n=loads,
            slip_speed_m_s=slip_speed,
            motor_evidence=motor,
            rigid_motion_evidence=rigid_flag,
            imu_evidence=imu_flag,
            evaluated=True,
            launch_bound=self._bounds.launch_bound(),
            floor_prior=self._bounds.prior_bound(),
        )

    def _slipping_force(
        self, before: Measurement, now: Measurement, u: FloatArray, w: FloatArray
    ) -> FloatArray:
        """F̂ of a wheel that slipped through the interval [N] (module docstring, the bound).

        Its speed then follows its own first-order dynamics, J_u·φ̇ = k_m·(u − φ/k_n)/R_A −
        b·φ − M_w/n_g − a·μN, of time constant τ_m = J_u/(k_m/(k_n·R_A) + b) (6.8 ms on the
        paper robot, shorter than dt): its mean speed is that of the exponential through both
        samples, not their average, and the mean current follows from it exactly (eq. 18).
        """
        dt = self.sample_time_s
        phi0, phi1 = before.motor_speeds, now.motor_speeds
        decay = self._spin_decay
        settled = (phi1 - phi0 * decay) / (1.0 - decay)
        mean = settled + (phi0 - settled) * self._spin_tau * (1.0 - decay) / dt
        di_dt = (now.currents - before.currents) / dt
        return self._balance(mean, u, di_dt, (phi1 - phi0) / dt, w)[1]

    def _regrip_cut(self, slip_speed: FloatArray, carried: FloatArray) -> FloatArray | None:
        """The relative cut below μN that stops each wheel's slip ŝ within τ_r [-].

        A slipping wheel asked (1 − c)·μN loses slip speed at c·μN/m_eff (its own torque
        balance at the contact), so c = m_eff·ŝ/(τ_r·μN), with μN = |F̂| as it carried.
        None when ``TractionTuning.regrip_time_s`` is 0 (off).
        """
        tau = self.tuning.regrip_time_s
        if tau <= 0.0:
            return None
        force = np.maximum(np.abs(carried), 1e-9)
        return self._mass * np.maximum(slip_speed, 0.0) / (tau * force)

    def _held_estimate(self, time_s: float, slipping: NDArray[np.bool_]) -> TractionEstimate:
        nan = np.full(self.n_wheels, np.nan)
        none = np.zeros(self.n_wheels, dtype=bool)
        return TractionEstimate(
            time_s=float(time_s),
            friction=self._bounds.friction.copy(),
            bound=self._bounds.bound(),
            confidence=self._bounds.confidence(),
            slipping=slipping,
            traction_deficit_n=nan,
            contact_force_n=nan.copy(),
            normal_loads_n=nan.copy(),
            slip_speed_m_s=self._slip_speed.copy() if hasattr(self, "_slip_speed") else nan,
            motor_evidence=none,
            rigid_motion_evidence=False,
            imu_evidence=None,
            evaluated=False,
            launch_bound=self._bounds.launch_bound(),
            floor_prior=self._bounds.prior_bound(),
        )
