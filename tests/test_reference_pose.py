"""Reference poses: the exact planar kinematics, integrated body-frame poses, previews."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from mecanum_mpc.kinematics import body_to_world, planar_displacement, planar_pose_step
from mecanum_mpc.reference import EnvelopePolicy, SampledReference, generate_reference
from mecanum_mpc.reference_profile import integrate_body_velocity
from mecanum_mpc.scenario import load_scenario

DT = 0.01


def _arc(v: np.ndarray, t: float) -> np.ndarray:
    """The circle in closed form: (X + iY)(t) = (v_x + i·v_y)·(e^{iωt} − 1)/(iω)."""
    z = complex(v[0], v[1]) * (np.exp(1j * v[2] * t) - 1.0) / (1j * v[2])
    return np.array([z.real, z.imag, v[2] * t])


def _ode(pose0: np.ndarray, v: np.ndarray, h: float) -> np.ndarray:
    def rhs(_t, p):
        return [*body_to_world(p[2], v)[:2], v[2]]

    return solve_ivp(rhs, (0.0, h), pose0, rtol=1e-12, atol=1e-13).y[:, -1]


finite = st.floats(-3.0, 3.0, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(st.tuples(finite, finite, finite), st.tuples(finite, finite, finite), st.floats(0.0, 2.0))
def test_pose_step_equals_the_integrated_kinematics(pose, velocity, h):
    pose, v = np.array(pose), np.array(velocity)
    np.testing.assert_allclose(planar_pose_step(pose, v, h), _ode(pose, v, h), atol=1e-9)


def test_small_turn_rate_is_continuous_with_the_straight_line():
    v = np.array([0.7, -0.3, 0.0])
    straight = planar_displacement(v, 2.0)
    np.testing.assert_allclose(straight, [1.4, -0.6, 0.0], atol=1e-15)
    for w in (1e-5, 2e-5, 1e-4 * 0.999, 1e-4 * 1.001):  # on both sides of the series switch
        turning = planar_displacement(np.array([0.7, -0.3, w / 2.0]), 2.0)
        np.testing.assert_allclose(turning, _arc(np.array([0.7, -0.3, w / 2.0]), 2.0), atol=1e-13)


def test_constant_body_velocity_integrates_to_the_circular_arc():
    v = np.array([1.0, 0.2, 0.5])
    n = 401
    pose = integrate_body_velocity(np.tile(v, (n, 1)), DT)
    for k in (1, 100, 400):
        np.testing.assert_allclose(pose[k], _arc(v, k * DT), atol=1e-12)
    ref = SampledReference(DT, np.tile(v, (n, 1))).with_pose()
    np.testing.assert_allclose(ref.pose, pose, atol=0.0)
    assert SampledReference(DT, np.tile(v, (n, 1))).pose is None  # unchanged without asking


def test_body_frame_hold_while_turning_follows_the_arc(tmp_path):
    # A body-frame scenario: ramp to (0.5, 0.2, 0.8), hold 3 s. During the hold the pose is
    # the arc from the pose at the ramp's end, in closed form.
    path = tmp_path / "turning.toml"
    path.write_text(
        'name = "turning"\ndescription = "arc"\nframe = "body"\n'
        + "".join(
            f"[limits.{a}]\nmax_velocity = 2.0\nmax_acceleration = 2.0\nmax_jerk = 10.0\n"
            for a in ("x", "y", "yaw")
        )
        + "[[segments]]\ntarget_velocity = [0.5, 0.2, 0.8]\nhold_s = 3.0\n"
    )
    ref = generate_reference(load_scenario(path), DT, policy=EnvelopePolicy.PASS)
    ramp_end = ref.target_reached_s[0]
    k0 = int(np.ceil(ramp_end / DT)) + 1
    v = np.array([0.5, 0.2, 0.8])
    start = ref.pose[k0]
    for k in (k0 + 1, k0 + 150, ref.n_samples - 1):
        expected = planar_pose_step(start, v, (k - k0) * DT)
        np.testing.assert_allclose(ref.pose[k], expected, atol=1e-9)


def test_world_frame_pose_is_the_profile_and_agrees_with_the_body_velocity():
    ref = generate_reference(load_scenario("spin_translate"), DT, policy=EnvelopePolicy.PASS)
    # θ is the planned heading; the world velocity the body velocity turned by it, which the
    # pose's central differences reproduce (second order).
    world = body_to_world(ref.pose[:, 2], ref.body_velocity)
    rate = (ref.pose[2:] - ref.pose[:-2]) / (2 * DT)
    np.testing.assert_allclose(rate, world[1:-1], atol=5e-4)
    np.testing.assert_allclose(ref.pose[-1, :2], [0.6 * ref.pose[-1, 2] / 1.5, 0.0], atol=1e-9)


def test_preview_carries_the_pose_and_extends_it_past_the_end():
    ref = generate_reference(load_scenario("paper_step"), DT, policy=EnvelopePolicy.PASS)
    last = ref.n_samples - 1
    p = ref.preview(last - 2, 5)
    np.testing.assert_array_equal(p.pose[:3], ref.pose[last - 2 :])
    v_end = ref.body_velocity[-1]  # paper_step ends moving at (1, 0.2, 0)
    assert v_end[0] == pytest.approx(1.0)
    for j in (3, 4, 5):
        expected = ref.pose[last] + (j - 2) * DT * body_to_world(ref.pose[last, 2], v_end)
        expected[2] = ref.pose[last, 2]
        np.testing.assert_allclose(p.pose[j], expected, atol=1e-12)
    np.testing.assert_allclose(ref.pose_at(last + 3), p.pose[5], atol=0.0)
    assert SampledReference(DT, np.zeros((3, 3))).preview(0, 2).pose is None
