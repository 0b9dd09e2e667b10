"""The CasADi model against independent physics: energy, wheel torque balance, Newton in the
world frame, symmetry of the inertia matrix, and the printed eqs. (15)–(17)."""

import math

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mecanum_mpc import kinematics as kin
from mecanum_mpc.model import PlatformModel
from mecanum_mpc.open_loop import simulate_voltage_step
from mecanum_mpc.params import PlatformParams

P = PlatformParams()
MODEL = PlatformModel(P)
LINEAR_MODEL = PlatformModel(P, gyroscopic=False)
RNG = np.random.default_rng(1)
finite = st.floats(-1.0, 1.0, allow_nan=False)
states = st.tuples(*(finite for _ in range(12)))


def _state(sample):
    s = np.asarray(sample)
    return np.r_[400.0 * s[:3], 10.0 * s[3:6]], 24.0 * s[6:9], 0.5 * s[9:12]


def _printed_eq15_17(p):
    n, R, L, m, JR = p.gear_ratio, p.wheel_radius_m, p.platform_radius_m, p.mass_kg, p.yaw_inertia
    diag = p.drive_inertia_kgm2 + 4 * m * R**2 / (18 * n**2) + JR * R**2 / (18 * L**2 * n**2)
    eq16 = JR * R**2 / (18 * L**2 * n**2) - 2 * m * R**2 / (18 * n**2)
    eq17 = 2 * m * R**2 / (18 * n**2) - JR * R**2 / (18 * L**2 * n**2)
    return diag, eq16, eq17


def test_inertia_matrix_is_symmetric_positive_definite_with_equal_off_diagonals():
    J = MODEL.inertia_matrix
    np.testing.assert_allclose(J, J.T, rtol=0, atol=1e-18)
    assert np.all(np.linalg.eigvalsh(J) > 0)
    off = J[~np.eye(3, dtype=bool)]
    np.testing.assert_allclose(off, off[0], rtol=1e-12)


def test_inertia_matrix_against_printed_equations():
    # Diagonal: eq. (15) holds. Off-diagonal: eq. (16) holds; eq. (17) as printed has the
    # opposite sign (and both lists of index pairs are incomplete: all six entries are equal).
    J = MODEL.inertia_matrix
    diag, eq16, eq17 = _printed_eq15_17(P)
    np.testing.assert_allclose(np.diag(J), diag, rtol=1e-12)
    np.testing.assert_allclose(J[0, 1], eq16, rtol=1e-12)
    np.testing.assert_allclose(J[0, 2], -eq17, rtol=1e-12)
    assert not np.isclose(J[0, 2], eq17)


@settings(max_examples=50, deadline=None)
@given(st.tuples(finite, finite, finite))
def test_quadratic_form_equals_kinetic_energy_of_eqs_8_to_12(u):
    u = 2.0 * np.asarray(u)
    phi = kin.inverse_kinematics(P, u)
    direct = (
        0.5 * P.drive_inertia_kgm2 * np.sum(phi**2)
        + 0.5 * P.mass_kg * (u[0] ** 2 + u[1] ** 2)
        + 0.5 * P.yaw_inertia * u[2] ** 2
    )
    J = MODEL.inertia_matrix
    assert 0.5 * phi @ J @ phi == pytest.approx(direct, rel=1e-12)
    assert float(MODEL.kinetic_energy(np.r_[phi, 0, 0, 0])) == pytest.approx(direct, rel=1e-12)


@settings(max_examples=50, deadline=None)
@given(states)
def test_power_balance_gyroscopic_terms_do_no_work(sample):
    # dE_k/dt = φ·(k_m·i − b·φ − M_w/n): the body-frame terms move energy between axes only.
    x, u, w = _state(sample)
    phi, i = x[:3], x[3:]
    shaft_power = phi @ (P.torque_constant_nm_per_a * i - P.damping_nms * phi - w / P.gear_ratio)
    for model in (MODEL, LINEAR_MODEL):
        phi_dot = np.asarray(model.ode(x, u, w)).ravel()[:3]
        assert phi @ model.inertia_matrix @ phi_dot == pytest.approx(
            shaft_power, rel=1e-9, abs=1e-9
        )


@settings(max_examples=50, deadline=None)
@given(states)
def test_contact_force_from_the_wheel_torque_balance(sample):
    # Second route to F: each drive obeys J_u·φ̇ = k_m·i − b·φ − M_w/n − (R·cos α/n)·F, where
    # R·cos α·F is the torque of a force along the roller axis (not the paper's F·R, eq. 36).
    x, u, w = _state(sample)
    phi, i = x[:3], x[3:]
    phi_dot = np.asarray(MODEL.ode(x, u, w)).ravel()[:3]
    drive = P.torque_constant_nm_per_a * i - P.damping_nms * phi - w / P.gear_ratio
    arm = P.wheel_radius_m * math.cos(P.roller_angle_rad) / P.gear_ratio
    force = (drive - P.drive_inertia_kgm2 * phi_dot) / arm
    np.testing.assert_allclose(
        np.asarray(MODEL.contact_force(x, w)).ravel(), force, rtol=1e-8, atol=1e-8
    )
    effort = np.asarray(MODEL.friction_effort(x, w)).ravel()
    np.testing.assert_allclose(
        effort, force / (P.friction_coefficient * P.mass_kg * 9.81 / 3), rtol=1e-8, atol=1e-10
    )


def test_newton_in_the_world_frame_while_turning():
    # Integrate while translating and turning; the world-frame acceleration (finite differences
    # of the rotated body velocity) must equal the sum of the contact forces rotated to world.
    x0, _ = MODEL.steady_state(np.array([1.0, 0.3, 2.0]))
    resp = simulate_voltage_step(
        MODEL, np.array([6.0, -3.0, -15.0]), 0.3, initial_state=x0, output_step_s=1e-4
    )
    t, v = resp.time_s, resp.body_velocity
    theta = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:, 2] + v[:-1, 2]) * np.diff(t))])
    v_world = kin.body_to_world(theta, v)
    k = np.arange(1000, 2900, 100)
    a_world = (v_world[k + 1, :2] - v_world[k - 1, :2]) / (t[k + 1] - t[k - 1])[:, None]
    r = kin.roller_axes(P)
    for j, kk in enumerate(k):
        F = np.asarray(MODEL.contact_force(resp.states[kk], np.zeros(3))).ravel()
        force_world = kin.body_to_world(theta[kk], np.r_[F @ r, 0.0])[:2]
        np.testing.assert_allclose(P.mass_kg * a_world[j], force_world, rtol=2e-3, atol=2e-3)


def test_steady_state_holds_velocity_including_turning():
    for model in (MODEL, LINEAR_MODEL):
        for u_body in ([1.0, 0.2, 0.0], [0.5, -0.4, 1.5], [0.0, 0.0, -2.0]):
            x, u = model.steady_state(np.array(u_body))
            np.testing.assert_allclose(
                np.asarray(model.ode(x, u, np.zeros(3))).ravel(), 0.0, atol=1e-9
            )
            np.testing.assert_allclose(
                np.asarray(model.body_velocity(x)).ravel(), u_body, atol=1e-12
            )


def test_turning_needs_centripetal_traction():
    # Constant body velocity while turning: the contact forces supply m·ω×v.
    v, w = np.array([1.0, 0.0, 1.5]), np.zeros(3)
    x, _ = MODEL.steady_state(v)
    F = np.asarray(MODEL.contact_force(x, w)).ravel()
    net = kin.contact_matrix(P).T @ F
    np.testing.assert_allclose(net, [0.0, P.mass_kg * 1.5 * 1.0, 0.0], atol=1e-9)
    x_lin, _ = LINEAR_MODEL.steady_state(v)
    np.testing.assert_allclose(
        np.asarray(LINEAR_MODEL.contact_force(x_lin, w)).ravel(), 0.0, atol=1e-9
    )


def test_symbolic_parameters_match_a_model_built_with_those_values():
    x, u, w = _state(RNG.uniform(-1, 1, 12))
    for change in ({"mass_kg": 27.0}, {"friction_coefficient": 0.4}, {"yaw_inertia_kgm2": 0.9}):
        other = PlatformModel(P.replace(**change))
        p = other.nominal_p
        np.testing.assert_allclose(MODEL.ode_param(x, u, w, p), other.ode(x, u, w), rtol=1e-10)
        np.testing.assert_allclose(
            MODEL.friction_effort_param(x, w, p), other.friction_effort(x, w), rtol=1e-10
        )


def test_quasi_steady_effort_is_where_the_effort_settles_after_a_voltage_change():
    x0, u0 = MODEL.steady_state(np.array([0.8, 0.1, 0.0]))
    u1 = u0 + np.array([3.0, -2.0, 1.0])
    predicted = np.asarray(MODEL.friction_effort_quasi_steady(x0, u1, np.zeros(3))).ravel()
    resp = simulate_voltage_step(MODEL, u1, 0.002, initial_state=x0, output_step_s=1e-5)
    # After ~11 electrical time constants the current has settled; φ has barely moved.
    np.testing.assert_allclose(resp.friction_effort[-1], predicted, rtol=0.02, atol=0.01)


def test_functions_accept_symbolic_arguments():
    x = ca.MX.sym("x", 6)
    u = ca.MX.sym("u", 3)
    expr = MODEL.friction_effort_quasi_steady(x, u, ca.DM.zeros(3))
    assert expr.shape == (3, 1)
    jac = ca.Function("j", [x, u], [ca.jacobian(expr, u)])
    assert np.all(np.isfinite(np.asarray(jac(np.ones(6), np.ones(3)))))
