"""The pose estimator's written-out float arithmetic against the module docstring's equations in
plain matrix form (a second implementation: F, G, Q, the Kalman gain and the Joseph update as
3 × 3 arrays, the pose step by the vectorised kinematics)."""

from __future__ import annotations

import dataclasses

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from mecanum_mpc.kinematics import planar_pose_step, speed_matrix
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.platform_file import resolve_platform
from mecanum_mpc.pose_estimator import (
    FixOutcome,
    PoseEstimate,
    PoseEstimator,
    PoseEstimatorConfig,
)
from mecanum_mpc.signals import IMUReading, Measurement, PoseMeasurement

PLATFORMS = {"paper": PlatformParams(), "mecanum4": resolve_platform("mecanum4")}


def _predict(pose, cov, v, v_cov, h, r):
    """P ← F·P·Fᵀ + G·(Σ_ν + diag(r·ν)²·(1 s)/h)·Gᵀ and the exact pose step (docstring)."""
    new = planar_pose_step(pose[None], v[None], np.array([h]))[0]  # the array path
    dx, dy = new[0] - pose[0], new[1] - pose[1]
    F = np.array([[1.0, 0.0, -dy], [0.0, 1.0, dx], [0.0, 0.0, 1.0]])
    c, s = np.cos(pose[2]), np.sin(pose[2])
    turn = 0.5 * v[2] * h
    local = h * np.array([[1.0, -turn, -0.5 * h * v[1]], [turn, 1.0, 0.5 * h * v[0]]])
    G = np.zeros((3, 3))
    G[:2] = np.array([[c, -s], [s, c]]) @ local
    G[2, 2] = h
    Q = G @ (v_cov + np.diag((r * v) ** 2 / h)) @ G.T
    return new, F @ cov @ F.T + Q


def _correct(pose, cov, z, sp, sh):
    R = np.diag([sp**2, sp**2, sh**2])
    d = z - pose
    d[2] = np.remainder(d[2] + np.pi, 2 * np.pi) - np.pi
    S = cov + R
    K = cov @ np.linalg.inv(S)
    eye = np.eye(3)
    return pose + K @ d, (eye - K) @ cov @ (eye - K).T + K @ R @ K.T, d @ np.linalg.solve(S, d)


def _sample(n, speeds, imu_rate):
    imu = None if imu_rate is None else IMUReading(imu_rate, np.zeros(2), 0.0)
    return Measurement(np.array(speeds[:n]), np.zeros(n), imu=imu)


finite = st.floats(-30.0, 30.0)


@settings(max_examples=25, deadline=None)
@given(
    name=st.sampled_from(sorted(PLATFORMS)),
    pose=st.tuples(st.floats(-5, 5), st.floats(-5, 5), st.floats(-7, 7)),
    speeds=st.tuples(*[st.lists(finite, min_size=4, max_size=4)] * 3),
    imu=st.one_of(st.none(), st.floats(-3, 3)),
    std=st.tuples(st.floats(1e-3, 0.05), st.floats(1e-3, 0.05), st.floats(1e-4, 0.1)),
    offset=st.tuples(st.floats(-0.03, 0.03), st.floats(-0.03, 0.03), st.floats(-0.05, 0.05)),
    h=st.floats(0.002, 0.05),
)
def test_predict_and_late_fix_match_the_matrix_equations(name, pose, speeds, imu, std, offset, h):
    platform = PLATFORMS[name]
    n = speed_matrix(platform).shape[0]
    cfg = PoseEstimatorConfig(initial_position_std_m=std[0], initial_heading_std_rad=std[2])
    est = PoseEstimator(platform, cfg)
    p0 = np.array(pose)
    est.reset(p0)
    ms = [_sample(n, s, imu) for s in speeds]
    k_pinv = np.linalg.pinv(speed_matrix(platform))
    sigma_v = cfg.speed_noise_std_rad_s**2 * k_pinv @ k_pinv.T
    vs = [k_pinv @ m.motor_speeds for m in ms]
    if imu is not None and cfg.use_imu:  # the gyroscope replaces the wheels' ω
        sigma_v[2, :] = sigma_v[:, 2] = 0.0
        sigma_v[2, 2] = cfg.yaw_rate_noise_std_rad_s**2
        for v in vs:
            v[2] = imu
    # Expected: two predictions at the mean velocities, then a fix stamped inside the second
    # interval (at 1.5 h): the second interval split there, the update, the rest replayed.
    cov0 = np.diag([std[0] ** 2, std[0] ** 2, std[2] ** 2])
    mean1, mean2 = 0.5 * (vs[0] + vs[1]), 0.5 * (vs[1] + vs[2])
    p1, c1 = _predict(p0, cov0, mean1, sigma_v, h, cfg.relative_drift_std)
    ps, cs = _predict(p1, c1, mean2, sigma_v, 0.5 * h, cfg.relative_drift_std)
    z = ps + np.array(offset)
    pf, cf, gate = _correct(ps, cs, z, std[1], std[1])
    p2, c2 = _predict(pf, cf, mean2, sigma_v, 0.5 * h, cfg.relative_drift_std)

    est.update(0.0, ms[0])
    got1 = est.update(h, ms[1])
    assert set(vars(got1)) == {f.name for f in dataclasses.fields(PoseEstimate)}
    np.testing.assert_allclose(got1.pose, p1, rtol=0, atol=1e-12)
    np.testing.assert_allclose(got1.covariance, c1, rtol=1e-9, atol=1e-12 * np.abs(c1).max())
    fix = PoseMeasurement(z, 1.5 * h, True, std[1], std[1])
    got2 = est.update(
        2 * h, Measurement(ms[2].motor_speeds, ms[2].currents, pose=fix, imu=ms[2].imu)
    )
    if gate > cfg.gate:  # the gate's decision, from the matrix form
        assert got2.fix is FixOutcome.REJECTED
        p2, c2 = _predict(p1, c1, mean2, sigma_v, h, cfg.relative_drift_std)
    else:
        assert got2.fix is FixOutcome.APPLIED
    np.testing.assert_allclose(got2.pose, p2, rtol=0, atol=1e-12)
    np.testing.assert_allclose(
        got2.covariance, 0.5 * (c2 + c2.T), rtol=1e-8, atol=1e-12 * np.abs(c2).max()
    )
