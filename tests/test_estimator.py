"""Load-torque Kalman filter: convergence from a wrong prior on data from a stiff integration."""

import casadi as ca
import numpy as np
import pytest

from mecanum_mpc.estimator import EstimatorTuning, LoadTorqueEstimator
from mecanum_mpc.model import PlatformModel
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.signals import Measurement

DT = 0.01
MODEL = PlatformModel(PlatformParams())


def _plant():
    s = MODEL.symbols
    dae = {"x": s.x, "p": ca.vertcat(s.u, s.w), "ode": MODEL.ode(s.x, s.u, s.w)}
    return ca.integrator("plant", "cvodes", dae, 0.0, DT, {"abstol": 1e-10, "reltol": 1e-9})


def _run(load, steps, *, noise=True, prior=None, seed=0):
    plant, rng = _plant(), np.random.default_rng(seed)
    est = LoadTorqueEstimator(MODEL, DT)
    est.reset(np.zeros(6), prior)
    x, history = np.zeros(6), []
    for k in range(steps):
        u = np.array([6.0 * np.sin(0.02 * k), 3.0, -4.0])
        x = np.asarray(plant(x0=x, p=np.r_[u, load])["xf"]).ravel()
        scale = 1.0 if noise else 0.0
        y = Measurement(
            x[:3] + scale * rng.normal(0, 0.5, 3), x[3:] + scale * rng.normal(0, 0.05, 3)
        )
        history.append((est.update(y, u), x))
    return history


def test_converges_to_constant_load_torque_from_wrong_prior():
    load = np.array([0.3, -0.2, 0.1])  # N·m at the wheels, ~5 % of the stall torque
    history = _run(load, 300, prior=np.array([-0.5, 0.5, -0.5]))
    final = np.array([h[0].load_torque for h in history[-50:]])
    # Tolerance: 3σ of the steady-state estimate, which the filter itself reports.
    sigma = np.sqrt(np.diag(history[-1][0].covariance)[6:])
    np.testing.assert_allclose(final.mean(axis=0), load, atol=3 * sigma.max() + 0.01)


def test_without_noise_the_state_estimate_matches_the_plant():
    history = _run(np.array([0.2, 0.2, -0.3]), 200, noise=False)
    est, x = history[-1]
    np.testing.assert_allclose(est.state, x, rtol=1e-3, atol=1e-3)
    np.testing.assert_allclose(est.load_torque, [0.2, 0.2, -0.3], atol=5e-3)


def test_covariance_stays_symmetric_positive_definite():
    history = _run(np.zeros(3), 100)
    P = history[-1][0].covariance
    np.testing.assert_allclose(P, P.T, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(P) > 0)


def test_bad_inputs():
    est = LoadTorqueEstimator(MODEL, DT)
    y = Measurement(np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match="held_voltages"):
        est.update(y, np.array([np.nan, 0.0, 0.0]))
    with pytest.raises(ValueError, match="sample_time_s"):
        LoadTorqueEstimator(MODEL, 0.0)
    with pytest.raises(ValueError, match="load_torque_walk_std"):
        EstimatorTuning(load_torque_walk_std=-1.0)
    with pytest.raises(ValueError, match="finite"):
        Measurement(np.array([np.inf, 0, 0]), np.zeros(3))
