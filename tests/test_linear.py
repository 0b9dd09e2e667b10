"""Linear state space: the paper's matrices equal the CasADi Jacobian at rest; exact ZOH."""

import control
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from mecanum_mpc.linear import (
    AffineModel,
    Linearizer,
    discretize_zoh,
    paper_poles,
    paper_statespace_system,
)
from mecanum_mpc.model import PlatformModel
from mecanum_mpc.params import PlatformParams

P = PlatformParams()


@pytest.mark.parametrize("gyroscopic", [True, False])
def test_paper_state_space_equals_jacobian_at_rest(gyroscopic):
    model = PlatformModel(P, gyroscopic=gyroscopic)
    lin = Linearizer(model)(np.zeros(6), np.zeros(3))
    sys = paper_statespace_system(model)
    np.testing.assert_allclose(lin.A, sys.A, rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(lin.Bw, sys.B[:, :3], rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(lin.B, sys.B[:, 3:], rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(lin.c, 0.0, atol=1e-12)


def test_jacobian_against_finite_differences_while_turning():
    model = PlatformModel(P)
    x0, u0 = model.steady_state(np.array([1.0, -0.5, 2.0]))
    lin = Linearizer(model)(x0, u0)
    h = 1e-4
    for j in range(6):
        dx = np.zeros(6)
        dx[j] = h * max(1.0, abs(x0[j]))
        fd = (
            np.asarray(model.ode(x0 + dx, u0, np.zeros(3)))
            - np.asarray(model.ode(x0 - dx, u0, np.zeros(3)))
        ).ravel() / (2 * dx[j])
        np.testing.assert_allclose(lin.A[:, j], fd, rtol=1e-5, atol=1e-6)
    # The affine model reproduces f at the operating point.
    np.testing.assert_allclose(
        lin.A @ x0 + lin.B @ u0 + lin.c,
        np.asarray(model.ode(x0, u0, np.zeros(3))).ravel(),
        atol=1e-8,
    )


def test_poles_split_into_electrical_and_mechanical():
    poles = np.sort(paper_poles(P).real)
    assert np.all(np.abs(paper_poles(P).imag) < 1e-9)
    electrical, mechanical = poles[:3], poles[3:]
    # Electrical poles near −R_A/L_A; mechanical ones near the singular-perturbation limit
    # eig(−J⁻¹·(b + k_m/(k_n·R_A))).
    np.testing.assert_allclose(electrical, -P.resistance_ohm / P.inductance_h, rtol=0.01)
    J = PlatformModel(P).inertia_matrix
    gain = P.damping_nms + P.torque_constant_nm_per_a / (
        P.speed_constant_rad_per_vs * P.resistance_ohm
    )
    reduced = np.sort(np.linalg.eigvals(-np.linalg.solve(J, gain * np.eye(3))).real)
    np.testing.assert_allclose(mechanical, reduced, rtol=0.02)


def test_zoh_matches_python_control_and_integration():
    model = PlatformModel(P)
    x0, u0 = model.steady_state(np.array([0.7, 0.2, 1.0]))
    lin = Linearizer(model)(x0, u0)
    dt = 0.01
    d = discretize_zoh(lin, dt)
    sys = control.ss(lin.A, np.hstack([lin.B, lin.Bw]), np.eye(6), 0)
    sd = control.sample_system(sys, dt, method="zoh")
    np.testing.assert_allclose(d.Ad, sd.A, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(np.hstack([d.Bd, d.Bwd]), sd.B, rtol=1e-8, atol=1e-10)
    # Second method for the affine term: integrate ẋ = A x + B u + c over dt.
    xs, us = x0 + 1.0, u0 - 2.0
    sol = solve_ivp(
        lambda t, x: lin.A @ x + lin.B @ us + lin.c,
        (0, dt),
        xs,
        method="Radau",
        rtol=1e-11,
        atol=1e-11,
    )
    np.testing.assert_allclose(d.Ad @ xs + d.Bd @ us + d.cd, sol.y[:, -1], rtol=1e-7, atol=1e-7)


def test_exact_discretisation_is_stable_where_euler_is_not():
    lin = Linearizer(PlatformModel(P))(np.zeros(6), np.zeros(3))
    dt = 0.01
    assert np.max(np.abs(np.linalg.eigvals(discretize_zoh(lin, dt).Ad))) < 1.0
    assert np.max(np.abs(np.linalg.eigvals(np.eye(6) + dt * lin.A))) > 1.0


@pytest.mark.parametrize("dt", [0.0, -1.0, np.nan])
def test_bad_sample_time(dt):
    lin = AffineModel(A=np.zeros((6, 6)), B=np.zeros((6, 3)), Bw=np.zeros((6, 3)), c=np.zeros(6))
    with pytest.raises(ValueError, match="dt"):
        discretize_zoh(lin, dt)
