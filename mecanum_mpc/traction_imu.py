"""The IMU as a slip sensor for the traction estimator: accelerometer and gyroscope tests.

The IMU measures the body's true motion; the wheels claim a motion that holds only while
every wheel rolls. Their disagreement is slip evidence (:mod:`mecanum_mpc.traction`, source 3):

- **Accelerometer** (an acceleration-level test): the wheels' claim of the sensor's mean
  acceleration over the interval (their mean body velocity and acceleration through
  :func:`~mecanum_mpc.imu.rigid_point_acceleration`) against the mean of the accelerometer's
  samples at both ends, less a bias estimate. A mismatch beyond
  ``TractionTuning.imu_threshold_m_s2`` corroborates.
- **Gyroscope** (a velocity-level test, the one that sees a creep). The wheels' yaw rate is
  ω_w = (K⁺·φ)_ω; with wheel i slipping by s_i [m/s] along its rolling direction its speed
  carries s_i/a_i beyond the rolling speed (a_i the contact lever), so

      r = ω_w − (gyro − b_g) = Σ_i (K⁺)_{ω,i}·s_i/a_i   (+ noise),

  both as the mean of the interval's two ends: a slip that neither grows nor shrinks,
  which the motor dynamics cannot see on three wheels, shows at its full size. One wheel
  alone would explain r with s_i = a_i·r/(K⁺)_{ω,i} (:meth:`ImuSlipTest.gyro_slip_speeds`).
  On the paper robot (K⁺)_{ω,i} = −4.56·10⁻³ for every wheel and a = 3.08 mm: 10 mm/s of
  slip on one wheel is a yaw-rate residual of 0.0148 rad/s (0.013 measured in the closed
  loop, where the slip between samples peaks above its value at the samples), against a
  noise of 0.0017 rad/s from 0.3 rad/s of encoder noise (‖(K⁺)_ω‖·σ/√2) and 6·10⁻⁴ rad/s of
  a consumer gyroscope. A residual beyond ``TractionTuning.gyro_threshold_rad_s``
  corroborates, and the estimator accuses the one wheel whose single-wheel slip is along
  its force and rides its bound (as for the rigid-motion residual).

Biases. Both sensors carry a turn-on bias and a slow walk. Each bias estimate follows its
residual while no wheel is found slipping and the residual is inside its threshold (a slip
is not absorbed): at ``imu_bias_gain`` per sample while the robot moves, at the larger
``imu_rest_bias_gain`` while it stands still (every wheel slower than ``rest_speed_rad_s``
at both ends of the interval: no wheel can slip, and the gyroscope reads its bias alone).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mecanum_mpc.imu import rigid_point_acceleration
from mecanum_mpc.signals import Measurement
from mecanum_mpc.traction_bounds import TractionTuning

__all__ = ["ImuCheck", "ImuSlipTest"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class ImuCheck:
    """One interval's IMU test (None: no new IMU sample at both ends).

    Attributes
    ----------
    accel_residual_m_s2 : shape (2,), the wheels' claim less the accelerometer, less its bias
        estimate [m/s²]
    yaw_rate_residual_rad_s : r, the wheels' yaw rate less the gyroscope's, less its bias
        estimate [rad/s]
    accel_evidence : |accel residual| beyond ``imu_threshold_m_s2``
    gyro_evidence : |r| beyond ``gyro_threshold_rad_s``
    """

    accel_residual_m_s2: FloatArray
    yaw_rate_residual_rad_s: float
    accel_evidence: bool
    gyro_evidence: bool

    @property
    def evidence(self) -> bool:
        """Either sensor disagrees with the wheels."""
        return self.accel_evidence or self.gyro_evidence


class ImuSlipTest:
    """The IMU's two tests and their bias estimates (module docstring).

    Parameters
    ----------
    speed_pinv : K⁺, shape (3, n), body velocity from motor speeds [m/s, m/s, rad/s per rad/s]
    levers : a_i, shape (n,), each wheel's contact lever (slip speed per motor speed) [m]
    mounting_point_m : (p_x, p_y), the IMU's position in body axes [m]
    tuning : the estimator's thresholds and gains
    """

    def __init__(
        self,
        speed_pinv: FloatArray,
        levers: FloatArray,
        mounting_point_m: FloatArray,
        tuning: TractionTuning,
    ) -> None:
        self._pinv = np.asarray(speed_pinv, dtype=float)
        self._levers = np.asarray(levers, dtype=float)
        self._point = np.asarray(mounting_point_m, dtype=float)
        self.tuning = tuning
        yaw_row = self._pinv[2]
        # A wheel whose speed does not enter the yaw rate cannot explain a residual.
        self._slip_per_residual = np.where(
            np.abs(yaw_row) > 1e-12, self._levers / np.where(yaw_row == 0.0, 1.0, yaw_row), np.nan
        )
        self.reset()

    def reset(self) -> None:
        """Forget both bias estimates."""
        self.accel_bias = np.zeros(2)
        self.gyro_bias = 0.0

    def check(self, before: Measurement, now: Measurement, phi_dot: FloatArray) -> ImuCheck | None:
        """Both tests over the interval [before, now]; None without a new IMU sample pair.

        phi_dot : shape (n,), the measured motor accelerations over the interval [rad/s²]
        """
        if before.imu is None or now.imu is None or not now.imu.new_sample:
            return None
        velocity = self._pinv @ (0.5 * (before.motor_speeds + now.motor_speeds))
        claim = rigid_point_acceleration(velocity, self._pinv @ phi_dot, self._point)
        measured = 0.5 * (before.imu.specific_force_m_s2 + now.imu.specific_force_m_s2)
        accel = claim - measured - self.accel_bias
        # Mean of both ends, as for the accelerometer: √2 less noise, half a sample of lag.
        wheels = float(self._pinv[2] @ (0.5 * (before.motor_speeds + now.motor_speeds)))
        gyro = 0.5 * (before.imu.yaw_rate_rad_s + now.imu.yaw_rate_rad_s)
        yaw = wheels - (gyro - self.gyro_bias)
        t = self.tuning
        return ImuCheck(
            accel_residual_m_s2=accel,
            yaw_rate_residual_rad_s=yaw,
            accel_evidence=bool(np.linalg.norm(accel) > t.imu_threshold_m_s2),
            gyro_evidence=bool(abs(yaw) > t.gyro_threshold_rad_s),
        )

    def gyro_slip_speeds(self, check: ImuCheck) -> FloatArray:
        """s_i = a_i·r/(K⁺)_{ω,i}: the slip of wheel i alone that explains the yaw-rate
        residual, shape (n,) [m/s] along the wheel's rolling direction (NaN: no yaw lever)."""
        return self._slip_per_residual * check.yaw_rate_residual_rad_s

    def track_biases(self, before: Measurement, now: Measurement, check: ImuCheck) -> None:
        """Follow both biases after an interval in which no wheel was found slipping.

        The residuals held the bias estimates' errors; each moves by its gain, and only while
        inside its threshold (a slip the tests did not attribute is not absorbed).
        """
        t = self.tuning
        rest = t.rest_speed_rad_s
        at_rest = bool(
            np.all(np.abs(before.motor_speeds) < rest) and np.all(np.abs(now.motor_speeds) < rest)
        )
        gain = t.imu_rest_bias_gain if at_rest else t.imu_bias_gain
        if not check.accel_evidence:
            self.accel_bias = self.accel_bias + gain * check.accel_residual_m_s2
        if not check.gyro_evidence:
            # r = ω_w − gyro + b̂ = (b̂ − b) + noise: b̂ moves against r.
            self.gyro_bias -= gain * check.yaw_rate_residual_rad_s
