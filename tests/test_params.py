"""Parameters: unit conversions from independent arithmetic, validation, variants."""

import dataclasses
import math

import pytest

from mecanum_mpc.params import PlatformParams

POSITIVE = [
    "mass_kg",
    "platform_radius_m",
    "wheel_radius_m",
    "motor_inertia_kgm2",
    "wheel_inertia_kgm2",
    "gear_inertia_kgm2",
    "gear_ratio",
    "inductance_h",
    "resistance_ohm",
    "speed_constant_rad_per_vs",
    "torque_constant_nm_per_a",
    "friction_coefficient",
    "supply_voltage_v",
    "yaw_inertia_kgm2",
]


def test_table2_in_si():
    p = PlatformParams()
    gram, cm, minute = 1e-3, 1e-2, 60.0
    assert p.motor_inertia_kgm2 == pytest.approx(32.9 * gram * cm**2)
    assert p.wheel_inertia_kgm2 == pytest.approx(7.44 * cm**2)
    assert p.gear_inertia_kgm2 == pytest.approx(0.8 * gram * cm**2)
    assert p.wheel_radius_m == pytest.approx(0.061)
    assert p.inductance_h == pytest.approx(0.28e-3)
    assert p.speed_constant_rad_per_vs == pytest.approx(240 * 2 * math.pi / minute)
    assert p.torque_constant_nm_per_a == pytest.approx(0.0398)
    assert p.damping_nms == pytest.approx(0.0461e-3)


def test_ideal_motor_constants_agree():
    # For an ideal DC motor, back-EMF constant 1/k_n and torque constant k_m coincide in SI.
    p = PlatformParams()
    assert p.back_emf_constant_vs_per_rad == pytest.approx(p.torque_constant_nm_per_a, rel=2e-3)


def test_defaults_for_what_the_paper_leaves_out():
    p = PlatformParams()
    assert p.yaw_inertia == pytest.approx(0.5 * 20.0 * 0.225**2)  # uniform disc
    assert p.supply_voltage_v == 24.0
    assert [math.degrees(a) for a in p.wheel_angles_rad] == pytest.approx([30, 150, 270])
    assert math.degrees(p.roller_angle_rad) == pytest.approx(45.0)
    assert p.normal_load_n == pytest.approx(20 * 9.81 / 3)
    assert p.electrical_time_constant_s == pytest.approx(0.28e-3 / 1.53)


@pytest.mark.parametrize("field", POSITIVE)
@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf])
def test_invalid_values_name_the_field(field, bad):
    with pytest.raises(ValueError, match=field):
        PlatformParams(**{field: bad})


@pytest.mark.parametrize("bad", [-1e-6, math.nan])
def test_damping_may_be_zero_but_not_negative(bad):
    assert PlatformParams(damping_nms=0.0).damping_nms == 0.0
    with pytest.raises(ValueError, match="damping_nms"):
        PlatformParams(damping_nms=bad)


def test_geometry_validation():
    with pytest.raises(ValueError, match="wheel_angles_rad"):
        PlatformParams(wheel_angles_rad=(0.0, 0.0, 1.0))
    with pytest.raises(ValueError, match="wheel_angles_rad"):
        PlatformParams(wheel_angles_rad=(0.0, 1.0))
    with pytest.raises(ValueError, match="roller_angle_rad"):
        PlatformParams(roller_angle_rad=math.pi / 2)
    with pytest.raises(ValueError, match="mass_kg"):
        PlatformParams(mass_kg="20")


def test_frozen_and_replace_validates():
    p = PlatformParams()
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.mass_kg = 1.0
    assert p.replace(friction_coefficient=0.5).friction_coefficient == 0.5
    with pytest.raises(ValueError, match="friction_coefficient"):
        p.replace(friction_coefficient=-0.5)


def test_payload_adds_mass_and_keeps_platform_inertia():
    p = PlatformParams()
    q = p.with_payload(5.0, payload_yaw_inertia_kgm2=0.1)
    assert q.mass_kg == pytest.approx(25.0)
    assert q.yaw_inertia == pytest.approx(p.yaw_inertia + 0.1)
    assert q.normal_load_n == pytest.approx(25.0 * 9.81 / 3)
    with pytest.raises(ValueError, match="payload_kg"):
        p.with_payload(-1.0)
