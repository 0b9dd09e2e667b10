"""The pose estimator: odometry and delayed fixes, against the simulator's true pose."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mecanum_mpc.localisation import LocalisationConfig
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.platform_file import resolve_platform
from mecanum_mpc.pose_estimator import FixOutcome, PoseEstimator, PoseEstimatorConfig
from mecanum_mpc.signals import Measurement, PoseMeasurement
from mecanum_mpc.simulator import PlantConfig, Simulator

DT = 0.01
PAPER = PlatformParams()
MECANUM4 = resolve_platform("mecanum4")
# Ramped up over 1 s (the wheels roll, no slip), then a second command: translating and turning.
PAPER_VOLTS = (np.array([9.0, -4.0, 3.0]), np.array([-2.0, 7.0, 5.0]))
M4_VOLTS = (np.array([6.0, -3.0, 4.0, 5.0]), np.array([-4.0, 5.0, -2.0, 6.0]))


def _volts(t: float, volts) -> np.ndarray:
    first, second = volts
    if t < 1.5:
        return min(t, 1.0) * first
    return first + min(t - 1.5, 1.0) * (second - first)


def _run(config: PlantConfig, steps: int, volts=PAPER_VOLTS):
    """(times, measurements, true poses) of an open-loop run, one per control instant."""
    plant = Simulator(config)
    ms, poses = [plant.reset()], [plant.state.pose.copy()]
    for k in range(steps - 1):
        ms.append(plant.step(_volts(k * DT, volts), DT))
        poses.append(plant.state.pose.copy())
    return DT * np.arange(steps), ms, np.array(poses)


def _estimate(platform, config, times, ms, pose0=None):
    est = PoseEstimator(platform, config)
    est.reset(pose0)
    return [est.update(t, m) for t, m in zip(times, ms, strict=True)], est


@pytest.mark.parametrize(("platform", "volts"), [(PAPER, PAPER_VOLTS), (MECANUM4, M4_VOLTS)])
def test_ideal_sensor_gives_the_true_pose(platform, volts):
    cfg = PlantConfig(params=platform, localisation=LocalisationConfig.ideal(), seed=0)
    times, ms, truth = _run(cfg, 250, volts)
    out, _ = _estimate(platform, PoseEstimatorConfig(), times, ms)
    np.testing.assert_allclose([e.pose for e in out], truth, atol=1e-9)
    assert all(e.fix is FixOutcome.APPLIED for e in out)
    assert np.abs(np.diff(truth[:, 2])).sum() > 0.2  # it turned


@pytest.mark.parametrize(("platform", "volts"), [(PAPER, PAPER_VOLTS), (MECANUM4, M4_VOLTS)])
def test_odometry_alone_follows_the_rolling_robot(platform, volts):
    # No fixes, no noise, rolling wheels: the odometry's error is the contact law's rolling
    # slip, s0·atanh(u_m) <= 1 mm/s, far below 1 % of the distance travelled.
    times, ms, truth = _run(PlantConfig(params=platform), 300, volts)
    out, _ = _estimate(platform, PoseEstimatorConfig(), times, ms)
    error = np.array([e.pose for e in out]) - truth
    travelled = np.sum(np.hypot(*np.diff(truth[:, :2], axis=0).T))
    assert travelled > 0.3
    assert np.hypot(error[:, 0], error[:, 1]).max() < 0.005 * travelled
    assert np.abs(error[:, 2]).max() < 0.005 * np.abs(np.diff(truth[:, 2])).sum()


def test_one_lost_wheel_of_four_is_covered_by_least_squares():
    times, ms, truth = _run(PlantConfig(params=MECANUM4), 200, M4_VOLTS)
    valid = np.ones(8, dtype=bool)
    valid[1] = False
    lossy = [Measurement(m.motor_speeds, m.currents, valid) for m in ms]
    out, _ = _estimate(MECANUM4, PoseEstimatorConfig(), times, lossy)
    # Rolling wheels satisfy the rigid-motion relation, so three wheels give ν too; each
    # wheel's own rolling slip (a few mm/s at ~0.3 m/s) is no longer averaged out: ~1 %.
    error = np.array([e.pose for e in out]) - truth
    travelled = np.sum(np.hypot(*np.diff(truth[:, :2], axis=0).T))
    assert np.hypot(error[:, 0], error[:, 1]).max() < 0.02 * travelled
    assert np.abs(error[:, 2]).max() < 0.02 * np.abs(np.diff(truth[:, 2])).sum()


def test_a_late_fix_is_applied_at_its_own_time():
    # The same fix, given at its time stamp to one filter and 50 ms later to another, leaves
    # both with the same estimate from then on (the buffer replays the odometry exactly).
    times, ms, truth = _run(PlantConfig(speed_noise_std_rad_s=0.3, seed=4), 120)
    fix = PoseMeasurement(truth[60] + [0.004, -0.003, 0.006], times[60], True, 0.005, 0.005)
    on_time = list(ms)
    on_time[60] = dataclasses.replace(ms[60], pose=fix)
    late = list(ms)
    late[65] = dataclasses.replace(ms[65], pose=fix)
    a, _ = _estimate(PAPER, PoseEstimatorConfig(), times, on_time)
    b, _ = _estimate(PAPER, PoseEstimatorConfig(), times, late)
    assert b[65].fix is FixOutcome.APPLIED
    for k in range(65, 120):
        np.testing.assert_allclose(b[k].pose, a[k].pose, atol=1e-12)
        np.testing.assert_allclose(b[k].covariance, a[k].covariance, atol=1e-15)
    assert np.abs(a[64].pose - b[64].pose).max() > 1e-4  # before it arrived, they differ


def test_latency_compensation_beats_ignoring_the_delay_on_a_turning_run():
    ratios = []
    for seed in range(3):
        cfg = PlantConfig(speed_noise_std_rad_s=0.3, seed=seed, localisation=LocalisationConfig())
        times, ms, truth = _run(cfg, 300)
        errors = []
        for compensate in (True, False):
            out, _ = _estimate(
                PAPER, PoseEstimatorConfig(latency_compensation=compensate), times, ms
            )
            e = np.array([x.pose for x in out])[50:] - truth[50:]
            errors.append(np.sqrt(np.mean(e[:, 0] ** 2 + e[:, 1] ** 2)))
        ratios.append(errors[0] / errors[1])
        # A 50 ms old fix of a robot turning at ~1 rad/s and moving at ~0.5 m/s is some
        # 25 mm and 50 mrad behind: applied as now, it drags the estimate back.
        assert errors[0] < 0.010
    assert max(ratios) < 0.5


def test_covariance_is_consistent_over_seeds():
    # NEES = eᵀP⁻¹e is χ²(3) for a consistent filter: averaged over 16 seeds its mean is 3
    # and 95 % of its values lie in χ²(48)/16's [2.05, 4.20]. The odometry model matches the
    # simulated robot's (its rolling slip: r = 3e-4 instead of a real robot's 1e-2).
    config = PoseEstimatorConfig(relative_drift_std=3e-4)
    nees, nees_default = [], []
    for seed in range(16):
        plant = PlantConfig(
            speed_noise_std_rad_s=0.3,
            speed_quantum_rad_s=0.15,
            seed=seed,
            localisation=LocalisationConfig(),
        )
        times, ms, truth = _run(plant, 200)
        for cfg, store in ((config, nees), (PoseEstimatorConfig(), nees_default)):
            out, _ = _estimate(PAPER, cfg, times, ms)
            e = np.array([x.pose for x in out]) - truth
            P = np.array([x.covariance for x in out])
            store.append(np.einsum("ki,kij,kj->k", e, np.linalg.pinv(P), e)[10:])
    mean = np.mean(nees, axis=0)
    assert 2.2 < mean.mean() < 3.8
    assert np.mean((mean > 2.05) & (mean < 4.20)) > 0.75
    assert np.mean(nees_default) < 3.0  # the default noise model is conservative here


def test_lost_fixes_grow_the_covariance_and_odometry_bounds_the_error():
    cfg = PlantConfig(
        speed_noise_std_rad_s=0.3, seed=2, localisation=LocalisationConfig(loss_probability=0.0)
    )
    times, ms, truth = _run(cfg, 300)
    cut = 100  # fixes until 1 s, then none arrive
    outage = [m if k < cut else dataclasses.replace(m, pose=None) for k, m in enumerate(ms)]
    out, _ = _estimate(PAPER, PoseEstimatorConfig(), times, outage)
    trace = np.array([np.trace(x.covariance) for x in out])
    assert np.all(np.diff(trace[cut + 10 :]) > 0.0)  # it only grows (fixes in flight first)
    assert trace[-1] > 10 * trace[cut]
    error = np.array([x.pose for x in out]) - truth
    sigma = np.sqrt(np.array([np.diag(x.covariance) for x in out]))
    assert np.all(np.abs(error[cut:]) < 3.0 * sigma[cut:] + 1e-4)
    # Lost fixes leave the estimate to the odometry alone: marked lost, it is the same.
    lost = PlantConfig(
        speed_noise_std_rad_s=0.3, seed=2, localisation=LocalisationConfig(loss_probability=1.0)
    )
    _, lost_ms, _ = _run(lost, 300)
    none = [dataclasses.replace(m, pose=None) for m in lost_ms]
    a, _ = _estimate(PAPER, PoseEstimatorConfig(), times, lost_ms)
    b, _ = _estimate(PAPER, PoseEstimatorConfig(), times, none)
    np.testing.assert_array_equal([x.pose for x in a], [x.pose for x in b])
    assert {x.fix for x in a} == {FixOutcome.NONE, FixOutcome.LOST}


def test_outliers_are_gated_and_a_persistent_offset_is_taken_after_three():
    times, ms, truth = _run(PlantConfig(), 200)
    fixes = list(ms)
    for k in range(20, 200, 5):
        offset = [0.5, 0.0, 0.0] if k == 40 or k >= 100 else [0.0, 0.0, 0.0]
        fix = PoseMeasurement(truth[k] + offset, times[k], True, 0.005, 0.005)
        fixes[k] = dataclasses.replace(ms[k], pose=fix)
    out, est = _estimate(PAPER, PoseEstimatorConfig(), times, fixes)
    assert out[40].fix is FixOutcome.REJECTED
    assert abs(out[45].pose[0] - truth[45, 0]) < 1e-3  # the outlier left no trace
    assert [out[k].fix for k in (100, 105, 110, 115)] == [FixOutcome.REJECTED] * 3 + [
        FixOutcome.APPLIED
    ]
    assert abs(out[-1].pose[0] - truth[-1, 0] - 0.5) < 0.01  # it follows the fixes now
    assert est.fixes_rejected == 4


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="relative_drift_std"):
        PoseEstimatorConfig(relative_drift_std=-1.0)
    with pytest.raises(ValueError, match="gate"):
        PoseEstimatorConfig(gate=0.0)
    with pytest.raises(ValueError, match="max_rejections"):
        PoseEstimatorConfig(max_rejections=-1)
    with pytest.raises(ValueError, match="platform"):
        PoseEstimator("mecanum4")
    est = PoseEstimator(PAPER)
    with pytest.raises(ValueError, match="3 wheels"):
        est.update(0.0, Measurement(np.zeros(4), np.zeros(4)))
    with pytest.raises(ValueError, match="reset time"):
        est.update(0.5, Measurement(np.zeros(3), np.zeros(3)))
    est.update(0.0, Measurement(np.zeros(3), np.zeros(3)))
    est.update(0.01, Measurement(np.zeros(3), np.zeros(3)))
    with pytest.raises(ValueError, match="before the last"):
        est.update(0.0, Measurement(np.zeros(3), np.zeros(3)))
    with pytest.raises(ValueError, match="pose"):
        est.reset(pose=[0.0, np.nan, 0.0])
