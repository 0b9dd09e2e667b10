"""Kinematics against first principles: the contact constraint of a free roller."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mecanum_mpc import kinematics as kin
from mecanum_mpc.params import PlatformParams

P = PlatformParams()
velocities = st.tuples(*(st.floats(-3.0, 3.0, allow_nan=False) for _ in range(3)))


def _unit(angle):
    return np.array([math.cos(angle), math.sin(angle)])


@settings(max_examples=200, deadline=None)
@given(velocities)
def test_contact_point_velocity_along_roller_axis_is_carried_by_the_wheel(u):
    # Independent geometry: wheel i at L·(cos ϑ, sin ϑ); hub rolls along the axle turned by
    # −90°; the contact roller's axis is the rolling direction turned by −45°. The velocity of
    # the ground contact point relative to the hub is the free roller's spin, which is
    # perpendicular to the roller axis: so (v_contact − R·ω_wheel·d)·r = 0.
    vx, vy, wz = u
    phi = kin.inverse_kinematics(P, np.array(u))
    for i, theta in enumerate(P.wheel_angles_rad):
        p = P.platform_radius_m * _unit(theta)
        v_contact = np.array([vx - wz * p[1], vy + wz * p[0]])
        axle = theta + math.radians(45.0)
        d = _unit(axle - math.pi / 2)
        r = _unit(axle - math.pi / 2 - P.roller_angle_rad)
        wheel_speed = phi[i] / P.gear_ratio
        assert np.dot(v_contact - P.wheel_radius_m * wheel_speed * d, r) == pytest.approx(
            0.0, abs=1e-9
        )


def test_reconstructed_eq6_is_the_only_offset_giving_minus_sqrt2_L():
    # Eq. (4) with ξ_i = ϑ_i + δ has third column −√2·L in every row only for δ = 45°.
    theta = np.asarray(P.wheel_angles_rad)
    good = []
    for delta_deg in range(0, 360, 5):
        xi = theta + math.radians(delta_deg)
        r = np.column_stack([np.sin(xi - math.pi / 4), -np.cos(xi - math.pi / 4)])
        p = kin.wheel_positions(P)
        third = math.sqrt(2) * (p[:, 0] * r[:, 1] - p[:, 1] * r[:, 0])
        if np.allclose(third, -math.sqrt(2) * P.platform_radius_m):
            good.append(delta_deg)
    assert good == [45]
    assert np.degrees(kin.wheel_axle_angles(P)) == pytest.approx([75, 195, 315])


def test_g_matrix_matches_printed_eq4():
    xi = kin.wheel_axle_angles(P)
    L = P.platform_radius_m
    printed = np.column_stack(
        [np.sin(xi) - np.cos(xi), -np.sin(xi) - np.cos(xi), -math.sqrt(2) * L * np.ones(3)]
    )
    np.testing.assert_allclose(kin.g_matrix(P), printed, atol=1e-12)


def test_roller_axes_are_tangential():
    # "axes of the rollers perpendicular to the axes towards the centre" (Fig. 3).
    dots = np.sum(kin.roller_axes(P) * kin.wheel_positions(P), axis=1)
    np.testing.assert_allclose(dots, 0.0, atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(velocities)
def test_forward_kinematics_inverts_inverse_kinematics(u):
    u = np.array(u)
    np.testing.assert_allclose(
        kin.forward_kinematics(P, kin.inverse_kinematics(P, u)), u, atol=1e-9
    )


def test_printed_eq13_factor_is_not_the_inverse():
    # The printed factor R/n² would return a velocity n times too small.
    u = np.array([1.0, 0.2, 0.3])
    phi = kin.inverse_kinematics(P, u)
    printed = P.wheel_radius_m / P.gear_ratio**2 * np.linalg.solve(kin.g_matrix(P), phi)
    np.testing.assert_allclose(printed * P.gear_ratio, u, atol=1e-12)


def test_pure_rotation_turns_all_wheels_equally():
    w = 1.3
    phi = kin.inverse_kinematics(P, np.array([0.0, 0.0, w]))
    expected = -math.sqrt(2) * P.platform_radius_m * w * P.gear_ratio / P.wheel_radius_m
    np.testing.assert_allclose(phi, expected)


def test_batch_shapes_and_frame_rotation():
    u = np.random.default_rng(0).normal(size=(5, 3))
    assert kin.inverse_kinematics(P, u).shape == (5, 3)
    w = kin.body_to_world(0.7, u)
    np.testing.assert_allclose(np.linalg.norm(w[:, :2], axis=1), np.linalg.norm(u[:, :2], axis=1))
    np.testing.assert_allclose(kin.world_to_body(0.7, w), u, atol=1e-12)
    np.testing.assert_allclose(
        kin.body_to_world(math.pi / 2, [1.0, 0.0, 0.0]), [0, 1, 0], atol=1e-12
    )
