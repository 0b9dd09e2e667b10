"""The localisation sensor: timing, latency, noise, loss and seeding of the world-pose fixes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mecanum_mpc.localisation import LocalisationConfig, LocalisationSensor
from mecanum_mpc.signals import Measurement, PoseMeasurement
from mecanum_mpc.simulator import PlantConfig, Simulator

DT = 0.01
VOLTS = np.array([9.0, -4.0, 3.0])  # translating and turning


def _run(config: PlantConfig, steps: int) -> tuple[list[Measurement], list[np.ndarray]]:
    plant = Simulator(config)
    measurements = [plant.reset()]
    poses = [plant.state.pose.copy()]
    for _ in range(steps):
        measurements.append(plant.step(VOLTS, DT))
        poses.append(plant.state.pose.copy())
    return measurements, poses


def test_ideal_sensor_reports_the_true_pose_at_every_instant():
    ms, poses = _run(PlantConfig(localisation=LocalisationConfig.ideal(), seed=1), 60)
    for k, (m, pose) in enumerate(zip(ms, poses, strict=True)):
        assert m.pose is not None
        assert m.pose.valid
        assert m.pose.time_s == pytest.approx(k * DT, abs=1e-12)
        wrapped = pose.copy()
        wrapped[2] = math.remainder(pose[2], math.tau)
        np.testing.assert_allclose(m.pose.pose, wrapped, atol=1e-15)
    assert abs(poses[-1][2]) > 0.05
    assert np.hypot(*poses[-1][:2]) > 0.01


def test_rate_and_latency_without_noise():
    cfg = LocalisationConfig(
        position_noise_std_m=0.0, heading_noise_std_rad=0.0, loss_probability=0.0
    )  # 20 Hz, 50 ms
    ms, poses = _run(PlantConfig(localisation=cfg, seed=3), 100)
    arrivals = [k for k, m in enumerate(ms) if m.pose is not None]
    assert arrivals == list(range(5, 101, 5))  # every 50 ms, the first 50 ms after t = 0
    for k in arrivals:
        fix = ms[k].pose
        j = round(fix.time_s / DT)
        assert fix.time_s == pytest.approx(k * DT - 0.05, abs=1e-9)  # 50 ms old, stamped so
        np.testing.assert_allclose(fix.pose, poses[j], atol=1e-15)
    assert ms[0].pose is None  # a fix takes its latency to arrive


def test_turning_the_sensor_on_changes_no_other_number():
    plain, _ = _run(PlantConfig(speed_noise_std_rad_s=0.3, seed=5), 30)
    with_fix, _ = _run(
        PlantConfig(speed_noise_std_rad_s=0.3, seed=5, localisation=LocalisationConfig()), 30
    )
    for a, b in zip(plain, with_fix, strict=True):
        np.testing.assert_array_equal(a.motor_speeds, b.motor_speeds)
        assert a.pose is None


def _fixes(config: LocalisationConfig, seed: int, n: int, pose=(1.0, -2.0, 0.5)):
    sensor = LocalisationSensor(config, seed)
    out = []
    for k in range(n):
        fix = sensor.read(k * DT, np.array(pose))
        if fix is not None:
            out.append(fix)
    return out


def test_noise_statistics_and_loss_rate():
    cfg = LocalisationConfig(
        position_noise_std_m=0.01, heading_noise_std_rad=0.02, loss_probability=0.3
    )
    fixes = _fixes(cfg, seed=11, n=10_000)  # 2000 fixes at 20 Hz
    assert len(fixes) == pytest.approx(2000, abs=1)
    lost = np.array([not f.valid for f in fixes])
    # Binomial(2000, 0.3): σ = 20.5
    assert abs(lost.sum() - 600) < 4 * math.sqrt(2000 * 0.3 * 0.7)
    good = np.array([f.pose for f in fixes if f.valid])
    assert np.isnan(np.array([f.pose for f in fixes if not f.valid])).all()
    err = good - [1.0, -2.0, 0.5]
    # Sample σ of ~1400 draws: relative standard error 1/√(2·1400) ≈ 1.9 %
    np.testing.assert_allclose(err.std(axis=0), [0.01, 0.01, 0.02], rtol=0.08)
    np.testing.assert_allclose(err.mean(axis=0), 0.0, atol=4 * 0.02 / math.sqrt(1400))
    assert abs(np.corrcoef(err[:, 0], err[:, 1])[0, 1]) < 0.1
    assert {f.position_std_m for f in fixes} == {0.01}


def test_heading_is_wrapped_and_seeding_repeats():
    cfg = LocalisationConfig(rate_hz=None, latency_s=0.0, loss_probability=0.5)
    a = _fixes(cfg, 2, 50, pose=(0.0, 0.0, 7.0))
    b = _fixes(cfg, 2, 50, pose=(0.0, 0.0, 7.0))
    c = _fixes(cfg, 3, 50, pose=(0.0, 0.0, 7.0))
    good = np.array([f.pose[2] for f in a if f.valid])
    assert np.all(np.abs(good - (7.0 - 2 * math.pi)) < 0.03)
    np.testing.assert_array_equal([f.pose for f in a], [f.pose for f in b])
    assert [f.valid for f in a] != [f.valid for f in c]


def test_latency_longer_than_the_period_keeps_every_fix():
    cfg = LocalisationConfig(rate_hz=50.0, latency_s=0.135, loss_probability=0.0)
    sensor = LocalisationSensor(cfg, 0)
    arrivals = [(k, f) for k in range(200) if (f := sensor.read(k * DT, np.zeros(3)))]
    stamps = [f.time_s for _, f in arrivals]
    np.testing.assert_allclose(np.diff(stamps), 0.02, atol=1e-9)  # none dropped
    for k, f in arrivals:
        assert 0.135 - 1e-9 <= k * DT - f.time_s < 0.135 + DT


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"rate_hz": 0.0}, "rate_hz"),
        ({"position_noise_std_m": -1.0}, "position_noise_std_m"),
        ({"heading_noise_std_rad": float("nan")}, "heading_noise_std_rad"),
        ({"latency_s": -0.01}, "latency_s"),
        ({"loss_probability": 1.5}, "loss_probability"),
        ({"seed_offset": -1}, "seed_offset"),
    ],
)
def test_bad_config_names_the_field(change, field):
    with pytest.raises(ValueError, match=field):
        LocalisationConfig(**change)


def test_bad_records_are_refused():
    with pytest.raises(ValueError, match="localisation"):
        PlantConfig(localisation="20 Hz")
    with pytest.raises(ValueError, match="finite"):
        PoseMeasurement(np.array([0.0, np.nan, 0.0]), 0.0)
    with pytest.raises(ValueError, match="pose"):
        Measurement(np.zeros(3), np.zeros(3), pose=(0.0, 0.0, 0.0))
    lost = PoseMeasurement(np.zeros(3), 1.0, valid=False)
    assert np.isnan(lost.pose).all()
