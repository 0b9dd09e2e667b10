"""Nonlinear MPC (IPOPT and RTI) on platforms other than the paper's: n wheels, load transfer,
traction allocation, per-wheel traction (``set_traction``)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mecanum_mpc.controllers.nmpc import NMPCConfig, NMPCSolver, NonlinearMPC
from mecanum_mpc.controllers.tuning import MPCTuning
from mecanum_mpc.signals import Measurement, ReferencePreview

DT = 0.01
N = 25


def untimed(**fields) -> NMPCConfig:
    """A config whose step budget (60 s) a loaded machine cannot exhaust."""
    tuning = fields.pop("tuning", MPCTuning())
    return NMPCConfig(tuning=dataclasses.replace(tuning, step_budget_s=60.0), **fields)


def constant_preview(velocity, n: int = N) -> ReferencePreview:
    t = DT * np.arange(n + 1)
    v = np.tile(np.asarray(velocity, dtype=float), (n + 1, 1))
    return ReferencePreview(time_s=t, body_velocity=v, body_acceleration=np.zeros_like(v))


def at_rest(n_wheels: int) -> Measurement:
    return Measurement(motor_speeds=np.zeros(n_wheels), currents=np.zeros(n_wheels))


# set_traction ------------------------------------------------------------------------------


@pytest.fixture(scope="module", params=[NMPCSolver.RTI, NMPCSolver.IPOPT], ids=["rti", "ipopt"])
def paper_controller(request) -> NonlinearMPC:
    return NonlinearMPC(untimed(solver=request.param))


def _first_efforts(ctl: NonlinearMPC, mu=None) -> tuple[np.ndarray, np.ndarray]:
    """(efforts at the platform's μ, at the assumed μ) of the first voltages from rest towards
    the raw paper step (1, 0.2, 0) m/s, a request far beyond the friction limit."""
    ctl.reset()
    ctl.set_traction(mu)
    res = ctl.step(0.0, at_rest(3), constant_preview((1.0, 0.2, 0.0)))
    x0, w = np.zeros(6), np.zeros(3)
    nominal = np.array(ctl.model.friction_effort_quasi_steady(x0, res.planned_voltages, w))
    return nominal.ravel(), res.predicted_friction_effort[0]


def test_set_traction_bounds_each_wheel_by_its_own_mu(paper_controller):
    ctl = paper_controller
    rti, ocp = ctl._rti, ctl.ocp
    free, _ = _first_efforts(ctl)
    # The step asks for the full traction: some wheel is at the bound b = 1.
    assert np.max(np.abs(free)) > 0.95
    k = int(np.argmax(np.abs(free)))
    mu = np.full(3, 0.8)
    mu[k] = 0.4
    nominal, assumed = _first_efforts(ctl, mu)
    # |F_k| <= μ_k·N_k is |F_k|/(0.8·N_k) <= 0.4/0.8 in the model's own (μ = 0.8) effort.
    assert abs(nominal[k]) <= 0.5 * 1.02
    assert abs(nominal[k]) < 0.6 * abs(free[k])  # the bound moved, not just the report
    # The reported efforts are relative to the assumed μ: F/(μ_i·N) = nominal·0.8/μ_i.
    np.testing.assert_allclose(assumed[k] * mu[k], nominal[k] * 0.8, rtol=0.05, atol=0.02)
    # A parameter of the NLP: nothing was rebuilt.
    assert ctl._rti is rti
    assert ctl.ocp is ocp


def test_set_traction_resets_and_validates(paper_controller):
    ctl = paper_controller
    ctl.set_traction([0.5, 0.6, 0.7])
    np.testing.assert_array_equal(ctl.traction, [0.5, 0.6, 0.7])
    ctl.set_traction(None)
    np.testing.assert_array_equal(ctl.traction, np.full(3, 0.8))
    ctl.set_traction([0.5, 0.6, 0.7])
    ctl.reset()
    np.testing.assert_array_equal(ctl.traction, np.full(3, 0.8))
    for bad in ([0.5, 0.6], [0.5, 0.6, 0.0], [0.5, -0.1, 0.7], [0.5, np.nan, 0.7], "x"):
        with pytest.raises(ValueError, match="traction mu must be 3 finite numbers > 0"):
            ctl.set_traction(bad)
    np.testing.assert_array_equal(ctl.traction, np.full(3, 0.8))  # a bad call changes nothing
