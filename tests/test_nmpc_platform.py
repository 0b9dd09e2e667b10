"""Nonlinear MPC (IPOPT and RTI) on platforms other than the paper's: n wheels, load transfer,
traction allocation, per-wheel traction (``set_traction``)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mecanum_mpc.allocation import ForceAllocation
from mecanum_mpc.closed_loop import run_closed_loop
from mecanum_mpc.controllers.nmpc import NMPCConfig, NMPCSolver, NonlinearMPC
from mecanum_mpc.controllers.tuning import MPCTuning
from mecanum_mpc.envelope import capability_envelope
from mecanum_mpc.model import PlatformModel
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.platform_file import resolve_platform
from mecanum_mpc.reference import EnvelopePolicy, SampledReference, generate_reference
from mecanum_mpc.scenario import load_scenario
from mecanum_mpc.signals import Measurement, ReferencePreview
from mecanum_mpc.simulator import PlantConfig, Simulator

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


# Traction allocation (n >= 4) ----------------------------------------------------------------

MECANUM4 = resolve_platform("mecanum4")
LAUNCH_ACCELERATION = 5.0  # m/s², forward, from rest


def _launch_reference(acceleration: float, ramp: int = 12, hold: int = 30) -> SampledReference:
    a = np.zeros((ramp + hold + 1, 3))
    a[:ramp, 0] = acceleration
    v = np.zeros_like(a)
    v[1:, 0] = np.cumsum(a[:-1, 0]) * DT
    return SampledReference(DT, v, a)


def test_launch_needs_internal_forces_by_the_force_lp():
    """The case itself, from the model and the allocation LP alone: accelerating forward at
    5 m/s² unloads the front wheels (CG 0.08 m up) so much that the minimum-norm allocation
    (equal forces) asks more than μ·N of them, while some allocation keeps every wheel within
    μ·N_i (shift force to the rear pair through the internal torques)."""
    model = PlatformModel(MECANUM4)
    v, a, w = np.zeros(3), np.array([LAUNCH_ACCELERATION, 0.0, 0.0]), np.zeros(4)
    _, effort = model.motion_forces(v, a, w)
    loads = np.array(model.motion_normal_loads(v, a)).ravel()
    front = np.array([wh.x_m > 0.0 for wh in MECANUM4.wheels])
    assert np.all(loads[front] < loads[~front])
    assert np.min(np.abs(np.array(effort).ravel()[front])) > 1.05
    mu_n = MECANUM4.friction_coefficient * loads
    lp = ForceAllocation.build(model.contact_matrix, mu_n, np.ones(4))
    body_force = np.array([MECANUM4.mass_kg * LAUNCH_ACCELERATION, 0.0, 0.0])
    assert lp.solve(body_force, np.zeros(4)).peak_friction_effort < 0.95


@pytest.mark.parametrize("solver", [NMPCSolver.RTI, NMPCSolver.IPOPT], ids=["rti", "ipopt"])
def test_launch_uses_internal_torques_and_keeps_every_wheel_within_its_bound(solver):
    ctl = NonlinearMPC(untimed(params=MECANUM4, solver=solver))
    log = run_closed_loop(Simulator(PlantConfig(params=MECANUM4)), ctl, _launch_reference(5.0))
    # On the plant, with its true (load-transferred) normal loads: no wheel beyond μ·N_i.
    assert np.max(np.abs(log.friction_effort_peak)) <= 1.02
    assert ctl.fallback_count == 0
    # The plan carries internal torques: torque combinations that move nothing, taking force
    # off the unloaded front pair (the minimum-norm allocation drives all four equally).
    model = ctl.model
    z = model.internal_torques[:, 0]
    front = np.array([wh.x_m > 0.0 for wh in MECANUM4.wheels])
    k_m = np.array([wh.motor.torque_constant_nm_per_a for wh in MECANUM4.wheels])
    ramp = slice(2, 12)
    torques = log.measured_currents[ramp] * k_m  # the plan's voltages, settled
    internal = torques @ z
    along_front = internal[:, None] * z[None, front]
    mean_torque = np.mean(np.abs(torques), axis=1)
    assert np.all(along_front < 0.0)  # the internal part unloads the front wheels
    # At the LP's limit (every wheel at μ·N_i, as the plan's interval starts are) the forces
    # follow the loads, N_front/N_rear ≈ 0.68 here: an internal part of ≈ 0.19 of the mean
    # torque. Half of that is asked for (the currents are sampled after the back-EMF rise).
    assert np.all(np.abs(along_front[:, 0]) > 0.1 * mean_torque)


# Closed loops on the shipped scenarios that fit each platform's envelope --------------------

OMNI3 = resolve_platform("omni3")
slow = pytest.mark.slow
CLOSED_LOOPS = [
    pytest.param(MECANUM4, NMPCSolver.RTI, "warehouse_aisle", id="mecanum4-rti-warehouse"),
    pytest.param(OMNI3, NMPCSolver.RTI, "paper_step", id="omni3-rti-paper_step"),
    pytest.param(MECANUM4, NMPCSolver.RTI, "square_world", id="mecanum4-rti-square", marks=slow),
    pytest.param(
        MECANUM4, NMPCSolver.IPOPT, "warehouse_aisle", id="mecanum4-ipopt-warehouse", marks=slow
    ),
    pytest.param(
        MECANUM4, NMPCSolver.IPOPT, "square_world", id="mecanum4-ipopt-square", marks=slow
    ),
    pytest.param(OMNI3, NMPCSolver.RTI, "spin_translate", id="omni3-rti-spin", marks=slow),
    pytest.param(OMNI3, NMPCSolver.RTI, "figure_eight", id="omni3-rti-eight", marks=slow),
    pytest.param(OMNI3, NMPCSolver.IPOPT, "paper_step", id="omni3-ipopt-paper_step", marks=slow),
]


def _run_within_limits(platform, solver, shipped):
    """Closed loop on the platform's own plant; asserts traction, fallbacks and voltages."""
    ctl = NonlinearMPC(untimed(params=platform, solver=solver))
    reference = generate_reference(shipped, DT, policy=EnvelopePolicy.PASS)
    log = run_closed_loop(Simulator(PlantConfig(params=platform)), ctl, reference)
    # Between samples, on the plant's true loads (load transfer included).
    assert np.max(np.abs(log.friction_effort_peak)) <= 1.02
    assert ctl.fallback_count == 0
    assert np.max(np.abs(log.planned_voltages)) <= platform.supply_voltage_v * (1.0 + 1e-9)
    assert not np.any(log.clipped)
    return log


@pytest.mark.parametrize(("platform", "solver", "scenario"), CLOSED_LOOPS)
def test_closed_loop_on_a_scenario_that_fits(platform, solver, scenario):
    shipped = load_scenario(scenario)
    assert capability_envelope(platform).fits(shipped)  # the premise: a request it can meet
    log = _run_within_limits(platform, solver, shipped)
    # It tracks: a reference inside the envelope is followed to within a few cm/s.
    error = log.true_body_velocity - log.reference_body_velocity
    assert np.max(np.abs(error[:, :2])) < 0.05


@slow
@pytest.mark.parametrize(
    ("platform", "solver"),
    [(MECANUM4, NMPCSolver.RTI), (MECANUM4, NMPCSolver.IPOPT), (OMNI3, NMPCSolver.RTI)],
    ids=["mecanum4-rti", "mecanum4-ipopt", "omni3-rti"],
)
def test_aggressive_stays_graceful(platform, solver):
    """Beyond both limits (friction and, on mecanum4, voltage): the plan stays within them."""
    shipped = load_scenario("aggressive")
    assert not capability_envelope(platform).fits(shipped)
    _run_within_limits(platform, solver, shipped)


# Symmetry and reduction ---------------------------------------------------------------------


def _mirror_reference(velocity: np.ndarray) -> SampledReference:
    return SampledReference(DT, velocity, np.gradient(velocity, DT, axis=0))


def test_mirrored_request_gives_mirrored_voltages_on_mecanum4():
    """Mirroring the platform in its x axis (y → −y) swaps left and right wheels (the X
    arrangement is its own mirror image): (v_x, v_y, ω) → (v_x, −v_y, −ω) must give the
    voltages with FL ↔ FR and RL ↔ RR swapped."""
    t = DT * np.arange(121)
    ramp = np.clip(t / 0.6, 0.0, 1.0)
    velocity = np.c_[0.3 * ramp, 0.2 * ramp, 0.8 * ramp]
    mirrored = velocity * np.array([1.0, -1.0, -1.0])
    positions = np.array([(w.x_m, w.y_m) for w in MECANUM4.wheels])
    swap = [
        int(np.flatnonzero(np.all(np.isclose(positions, (x, -y)), axis=1))[0]) for x, y in positions
    ]
    assert swap != list(range(4))
    runs = []
    for request in (velocity, mirrored):
        # A fresh controller each: OSQP's adapted ρ outlives ``reset`` and, in the internal
        # direction the cost hardly curves, moves a later run's voltages by up to ≈ 0.06 V.
        ctl = NonlinearMPC(untimed(params=MECANUM4, solver=NMPCSolver.RTI))
        plant = Simulator(PlantConfig(params=MECANUM4))
        runs.append(run_closed_loop(plant, ctl, _mirror_reference(request)).commanded_voltages)
    first, second = runs
    assert np.max(np.abs(first)) > 3.0  # a real request, not a trivial zero
    np.testing.assert_allclose(second[:, swap], first, atol=1e-6)


@pytest.mark.parametrize("solver", [NMPCSolver.RTI, NMPCSolver.IPOPT], ids=["rti", "ipopt"])
def test_paper_robot_as_a_platform_gives_the_paper_robots_voltages(solver):
    """kubela2008 given as a Platform (per-wheel arrays) against PlatformParams() (scalars): the
    same robot, so the same closed loop up to rounding."""
    reference = generate_reference(load_scenario("paper_step"), DT, policy=EnvelopePolicy.PASS)
    runs = []
    for params in (PlatformParams(), resolve_platform("kubela2008")):
        ctl = NonlinearMPC(untimed(params=params, solver=solver))
        plant = Simulator(PlantConfig())
        runs.append(run_closed_loop(plant, ctl, reference, duration_s=0.8).commanded_voltages)
    assert np.max(np.abs(runs[0])) > 5.0
    np.testing.assert_allclose(runs[1], runs[0], atol=1e-6)


def test_sizes_and_inputs_follow_the_platform():
    ctl = NonlinearMPC(untimed(params=MECANUM4, solver=NMPCSolver.RTI))
    assert ctl.model.n_states == 7
    assert ctl.ocp.layout.u_index.shape == (N, 4)
    ctl.set_load_torque([0.1, 0.2, 0.3, 0.4])
    np.testing.assert_array_equal(ctl.load_torque, [0.1, 0.2, 0.3, 0.4])
    with pytest.raises(ValueError, match="load_torque_nm must be 4 finite numbers"):
        ctl.set_load_torque([0.1, 0.2, 0.3])
    with pytest.raises(ValueError, match="traction mu must be 4 finite numbers > 0"):
        ctl.set_traction([0.8, 0.8, 0.8])
    ctl.reset()
    res = ctl.step(0.0, at_rest(4), constant_preview((0.2, 0.0, 0.0)))
    assert res.voltages.shape == (4,)
    assert res.predicted_states.shape == (N + 1, 7)
    assert res.predicted_friction_effort.shape == (N, 4)
    with pytest.raises(ValueError, match="params must be a PlatformParams or Platform"):
        NMPCConfig(params="mecanum4")
    with pytest.raises(ValueError, match="internal_voltage_weight must lie in"):
        NMPCConfig(internal_voltage_weight=2.0)
