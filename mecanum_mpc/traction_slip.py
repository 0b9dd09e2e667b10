"""Which wheels slip: the traction estimator's slip evidence and its attribution to wheels.

Three sources of slip evidence (DESIGN.md section 5):

1. **Motor dynamics** (every platform; the primary detector). Each wheel's torque balance is
   J_u,i·φ̇_i = τ_i − a_i·F_i (the model's). While the wheels roll the model ties φ̇ to the
   platform's inertia; a slipping wheel's contact force saturates at μ_i·N_i, and the rest of
   its torque spins up its own small inertia J_u,i. Over the interval [t_{k−1}, t_k] the
   estimator compares the measured wheel acceleration Δφ/dt with the model's φ̇ at the
   interval's mean state, in force units:

       D_i = J_u,i·(Δφ_i/dt − φ̇_model,i)/a_i = F_rigid,i − F̂_i   [N],

   the force the rolling model says wheel i carries minus what its own torque balance says it
   carried: the traction deficit. With the paper robot's J_u = 7.1·10⁻⁶ kg·m² and
   a = 3.1 mm, an encoder noise of 0.3 rad/s gives D a noise of about 0.1 N, against
   μN = 20–52 N, while a deficit of 1 N spins the wheel up by 4.3 rad/s (13 mm/s of slip) per
   10 ms: the small inertia makes slip loud. The mean current over the interval is exact from
   eq. (18), ī = (u − φ̄/k_n)/R_A − (L_A/R_A)·(i_k − i_{k−1})/dt (the model's quasi-steady
   current of the held voltage at the mean speed, less the part the inductance stored).
   A wheel slips when its deficit along the force's direction exceeds
   ``TractionTuning.slip_acceleration_threshold_m_s2``·m_eff,i, or when its slip velocity
   estimated from the deficits,

       ŝ_i ← λ·ŝ_i + d(F_rigid,i − F̂_i)·dt/m_eff,i,   m_eff,i = J_u,i/a_i²,  λ = exp(−dt/τ),

   read along the force's direction (d: a dead band of ``slip_deadband_m_s2``·m_eff,i), exceeds
   ``slip_speed_threshold_m_s``: a deficit D over dt changes the slip velocity by D·dt/m_eff
   (the wheel's torque balance at the contact), so ŝ follows a slip that grows slowly or
   persists at the limit (the motor-dynamics test sees only changes). The dead band keeps
   the noise and small model biases out (it applies only to deficits that drive ŝ away from
   0: a regripping wheel's deficits bring it back in full); the leak τ forgets the rest.
   **Creep** (three wheels only): the same integral without the dead band, the creep speed,
   flags a wheel that rides its bound (uses at least ``probe_usage`` of the bound handed
   on) once it exceeds ``creep_speed_threshold_m_s``. A demand that rises slowly through μ
   under a bound that is too high makes a slip that creeps up by less than the dead band
   per sample (0.2–0.3 m/s² was measured: the RTI on ``aggressive`` at μ 0.45 with the
   raised CG crept to 0.14 m/s unseen); only a wheel at its limit can slip, and a wheel far
   from its bound is left out, which keeps the model's small biases out (at most 7 mm/s of
   creep speed on a riding wheel on the nominal floor of issue 13's grid). With n >= 4 the
   rigid-motion test sees a creep, and the rolling model's biases would add up here.
2. **Rigid motion** (n >= 4): wheel speeds that no rigid motion explains,
   :func:`~mecanum_mpc.kinematics.rigid_motion_residual`. It sees a slip as a level (the
   speed offset a spinning wheel keeps) rather than a change, but only in the n − 3
   directions of the residual, so it rarely says which wheel: when its norm exceeds
   ``rigid_threshold_rad_s`` it halves the motor-dynamics thresholds of every wheel
   (corroboration), and if the motor dynamics then find no wheel, the residual accuses the
   one wheel whose slip would explain it, along its force, and that uses most of its limit:
   its bound, or the least μ a slip on this floor has measured if that is lower (a wheel
   under a bound it never tested slips at the floor's μ, well below the bound).
3. **IMU** (when the measurement carries one; :mod:`mecanum_mpc.traction_imu`): the wheels'
   claim of the sensor's acceleration against the accelerometer, and the wheels' yaw rate
   against the gyroscope, each less a bias estimate (learnt fast at rest, slowly while
   nothing slips). A mismatch beyond ``imu_threshold_m_s2`` or ``gyro_threshold_rad_s``
   corroborates like the rigid-motion test, and the gyroscope's residual, a velocity-level
   signal, accuses the one wheel whose slip alone explains it (along its force, riding its
   bound) when the motor dynamics found none: on three wheels the only test that sees a
   slip that neither grows nor shrinks.

:class:`SlipAttribution` is a base of :class:`~mecanum_mpc.traction.TractionEstimator`, which
turns the slips found here into per-wheel friction bounds (:mod:`mecanum_mpc.traction`); it is
not meant to be used alone.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from mecanum_mpc import kinematics
from mecanum_mpc.signals import Measurement
from mecanum_mpc.traction_imu import ImuCheck

if TYPE_CHECKING:
    from mecanum_mpc.model import PlatformModel
    from mecanum_mpc.traction_bounds import FrictionBounds, TractionTuning
    from mecanum_mpc.traction_imu import ImuSlipTest

__all__ = ["SlipAttribution"]

FloatArray = NDArray[np.float64]


class SlipAttribution:
    """The slip tests of :class:`~mecanum_mpc.traction.TractionEstimator` (module docstring).

    They read the estimator's fixed quantities, set in its constructor: the wheels' effective
    masses m_eff = J_u/a² (``_mass``) [kg], levers a (``_levers``) [m], drive inertias J_u
    (``_j_u``) [kg·m²], contact matrix E (``_E``), rolling inertia M_b + Σ m_j·E_jᵀE_j
    (``_inertia``), K⁺ (``_pinv``), diag(I − K·K⁺) (``_projector``), the slip memory's decay
    λ (``_leak``) and whether the creep test runs (``_creep_test``); its friction bounds
    (``_bounds``) and IMU test (``_imu``); and the state they update: ŝ (``_slip_speed``), the
    creep speed (``_creep``) [m/s] and the rigid-motion residual (``_residual``) [rad/s].
    """

    model: PlatformModel
    tuning: TractionTuning
    n_wheels: int
    sample_time_s: float
    _mass: FloatArray
    _levers: FloatArray
    _j_u: FloatArray
    _E: FloatArray
    _inertia: FloatArray
    _pinv: FloatArray
    _projector: FloatArray
    _leak: float
    _creep_test: bool
    _bounds: FrictionBounds
    _imu: ImuSlipTest
    _slip_speed: FloatArray
    _creep: FloatArray
    _residual: FloatArray

    def _attribute(
        self,
        phi_dot: FloatArray,
        deficit: FloatArray,
        direction: FloatArray,
        used: FloatArray,
        scale: float,
        riding: NDArray[np.bool_],
    ) -> tuple[NDArray[np.bool_], FloatArray]:
        """Which wheels slip: the fewest that explain the deficits (module docstring).

        Greedy: the wheel with the largest evidence joins the slipping set S, the body's
        acceleration is recomputed with S's forces as measured (rather than rolling), and the
        remaining wheels' deficits with it; until no wheel outside S shows evidence. Evidence:
        the deficit, the dead-banded slip speed ŝ, and for a wheel that rides its bound
        (``riding``) the creep speed (ŝ without the dead band).
        Returns (S as a mask, the signed deficits under S [N]).
        """
        t, n = self.tuning, self.n_wheels
        slipping = np.zeros(n, dtype=bool)
        signed = deficit
        eligible = used >= t.min_slip_friction
        nu_dot_rigid = self._pinv @ (phi_dot - deficit * self._levers / self._j_u)
        for _ in range(n):
            speed = self._integrate(signed) * direction
            score = np.maximum(
                signed * direction / (t.slip_acceleration_threshold_m_s2 * self._mass),
                speed / t.slip_speed_threshold_m_s,
            )
            if self._creep_test:
                creep = self._integrate(signed, deadband=False) * direction
                score = np.maximum(
                    score, np.where(riding, creep / t.creep_speed_threshold_m_s, -np.inf)
                )
            score[slipping | ~eligible] = -np.inf
            k = int(np.argmax(score))
            if score[k] <= scale:
                break
            slipping[k] = True
            signed = self._deficits_given(slipping, nu_dot_rigid, phi_dot)
        return slipping, signed

    def _integrate(self, deficit: FloatArray, *, deadband: bool = True) -> FloatArray:
        """ŝ after this interval's deficits [m/s]; a regrip brings it back to 0, not past.

        ``deadband=False``: the creep speed instead (its own state, every deficit counted).
        """
        previous = self._leak * (self._slip_speed if deadband else self._creep)
        drive = self._beyond(deficit) if deadband else deficit
        speed = previous + drive * self.sample_time_s / self._mass
        crossed = (previous != 0.0) & (np.sign(speed) != np.sign(previous))
        return np.where(crossed, 0.0, speed)

    def _beyond(self, deficit: FloatArray) -> FloatArray:
        """The deficits that move ŝ [N]: all of one that brings ŝ back towards 0 (a wheel
        regripping), only the part beyond the dead band of one that drives it away."""
        band = self.tuning.slip_deadband_m_s2 * self._mass  # [N] per wheel
        away = np.sign(deficit) * np.maximum(np.abs(deficit) - band, 0.0)
        return np.where(deficit * self._slip_speed < 0.0, deficit, away)

    def _deficits_given(
        self, slipping: NDArray[np.bool_], nu_dot_rigid: FloatArray, phi_dot: FloatArray
    ) -> FloatArray:
        """Signed deficits when the wheels in ``slipping`` carry what they measured [N].

        The body obeys (M_b + Σ_rolling m_j·E_jᵀE_j)·ν̇ = (what the rolling wheels' torques
        give) + Σ_slipping E_iᵀ·F̂_i; relative to the all-rolling model's ν̇₀ this is
        A_S·ν̇_S = A·ν̇₀ − Σ_S m_i·a_i·E_iᵀ·φ̇_i (F̂_i = τ_i/a_i − m_i·a_i·φ̇_i).
        """
        E, m, a = self._E, self._mass, self._levers
        rows = np.flatnonzero(slipping)
        drop = (E[rows].T * m[rows]) @ E[rows]
        rhs = self._inertia @ nu_dot_rigid - (E[rows].T * (m[rows] * a[rows])) @ phi_dot[rows]
        nu_dot = np.linalg.solve(self._inertia - drop, rhs)
        rolling_phi_dot = (E @ nu_dot) / a
        return m * a * (phi_dot - rolling_phi_dot)

    def _rigid_evidence(self, now: Measurement) -> bool:
        if self.n_wheels == 3:
            return False
        self._residual = kinematics.rigid_motion_residual(self.model.platform, now.motor_speeds)
        return bool(np.linalg.norm(self._residual) > self.tuning.rigid_threshold_rad_s)

    def _suspect(
        self, imu: ImuCheck | None, rigid_flag: bool, direction: FloatArray, used: FloatArray
    ) -> int | None:
        """The one wheel a velocity-level residual accuses when the motor dynamics found none:
        the rigid-motion residual (n >= 4), else the gyroscope's (:mod:`traction_imu`)."""
        eligible = used >= self.tuning.min_slip_friction
        suspect = None
        if rigid_flag:
            speed = self._levers * self._residual / self._projector
            suspect = self._accused(speed * direction, used, eligible, floor=True)
        if suspect is None and imu is not None and imu.gyro_evidence:
            speed = self._imu.gyro_slip_speeds(imu)
            suspect = self._accused(np.nan_to_num(speed, nan=0.0) * direction, used, eligible)
        return suspect

    def _accused(
        self,
        speed: FloatArray,
        used: FloatArray,
        eligible: NDArray[np.bool_],
        *,
        floor: bool = False,
    ) -> int | None:
        """The one wheel whose slip alone explains a residual, or None.

        ``speed`` [m/s] is each wheel's single-wheel explanation read along its force. If only
        wheel i slips, by δ_i [rad/s], the rigid-motion residual is P·e_i·δ_i (P = I − K·K⁺),
        so its least-squares δ_i = r_i/P_ii; the gyroscope's residual is (K⁺)_{ω,i}·δ_i. The
        slip velocity a_i·δ_i must point along the wheel's force and exceed the slip-speed
        threshold. On a symmetric platform several wheels fit equally well; the one that uses
        most of its bound is taken, and only a wheel that uses at least ``probe_usage`` of it
        (a slip that creeps while probing rides the bound; a fast one the motor dynamics catch).
        ``floor``: the limit is the lower of the bound and the least μ any wheel's last slip
        measured (:meth:`FrictionBounds.floor_friction`). A wheel under a bound it never
        tested (never cut, or probed up while idle) slips at the floor's μ, below its bound,
        while a wheel riding a cut bound may roll: on mecanum4's one-dimensional residual
        the bound alone accused the rolling wheel (bench_floor.py --closed-loop --platform
        mecanum4 --scenarios aggressive: at μ 0.3 wheel 1, probed to 0.43 while idle, crept
        for 9 samples while wheel 0, riding its cut bound of 0.29, was cut to 0.15: 19 → 8
        slipping steps; at μ 0.45 a creep at 6–10 mm/s for 25 samples, the neighbour cut).
        """
        t = self.tuning
        limit = self._bounds.friction
        if floor:
            limit = np.minimum(limit, self._bounds.floor_friction())
        at_bound = used >= t.probe_usage * limit  # a slow slip rides its bound
        fits = eligible & at_bound & (speed > t.slip_speed_threshold_m_s)
        if not fits.any():
            return None
        share = np.where(fits, used / limit, -np.inf)
        return int(np.argmax(share))
