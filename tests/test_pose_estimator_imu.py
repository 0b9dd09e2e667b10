"""The pose estimator takes the yaw rate from the IMU where the robot has one."""

from __future__ import annotations

import numpy as np

from mecanum_mpc import imu
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.pose_estimator import PoseEstimator, PoseEstimatorConfig
from mecanum_mpc.simulator import PlantConfig, Simulator

DT = 0.01


def test_the_gyro_keeps_the_heading_when_the_wheels_slip():
    # Full voltage from rest on a slippery floor: the wheels spin far faster than the body
    # turns, so the wheels' ω overstates the turn; an ideal gyroscope measures the body.
    params = PlatformParams().replace(friction_coefficient=0.2)
    plant = Simulator(PlantConfig(params=params, imu=imu.IMUConfig(rate_hz=100.0)))
    m = plant.reset()
    wheels = PoseEstimator(params, PoseEstimatorConfig(use_imu=False))
    gyro = PoseEstimator(params)
    errors = {"wheels": [], "gyro": []}
    for k in range(100):
        assert m.imu is not None
        for name, est in (("wheels", wheels), ("gyro", gyro)):
            errors[name].append(est.update(k * DT, m).pose[2] - plant.state.pose[2])
        m = plant.step(np.array([24.0, 24.0, 24.0]), DT)
    assert plant.history[5].slip_velocity_peak.max() > 0.05  # it does slip
    wheel_error, gyro_error = np.abs(errors["wheels"]).max(), np.abs(errors["gyro"]).max()
    assert wheel_error > 0.05
    assert gyro_error < 0.02 * wheel_error
