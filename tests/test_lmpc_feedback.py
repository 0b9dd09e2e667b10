"""The LMPC's feedback phase of a prepared step (``LinearMPC.prepare_next`` then ``step``).

After an accurate advance the next step finds the QP it needs in the solver but for the
measured initial state, when the preview rows, the last voltage, the load torques, the
traction and the held rows are the advance's; it then writes x_0 only
(``SolveChain.run_prepared``: DAQP's f and general bounds moved affinely by δx_0, OSQP's
vectors as before). The truths used here:

- the full step (the path taken without that check) builds the same QP from scratch, so a twin
  controller forced onto it gives the same voltages: OSQP bit for bit (the same vectors reach
  OSQP), DAQP to rounding (1e-9 V: f and the bounds are affine in x_0, summed in another order);
- the condensed QP's vectors (and its LDP's, ``daqp_ldp``) are affine in x̃_0 (a property of
  the elimination), so the shift equals a fresh update at any x_0, to rounding; the LDP formed
  here and DAQP's own LDP (DAQP given H and f) give the same plan (a second method);
- anything the advance did not see (another preview, load torque, traction, a reset, a
  ``prepare``) sends the step down the full path, with the twin's result bit for bit;
- the step's checks stay: the supervisor judges the sample (a lost channel is predicted and
  reported, a time going backwards raises).
"""

from __future__ import annotations

import numpy as np
import pytest
from advance_cases import DT, held_preview, noisy

from mecanum_mpc.controllers.base import SolverStatus
from mecanum_mpc.controllers.lmpc import DAQPForm, LinearMPC, LMPCConfig, QPSolver
from mecanum_mpc.controllers.tuning import OFFLINE_STEP_BUDGET_S, MPCTuning
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.signals import Measurement

HORIZON = 10
STEPS = 25
# (QP solver, what DAQP is given): OSQP, DAQP on the QP, DAQP on the LDP formed here.
SOLVERS = (
    (QPSolver.OSQP, DAQPForm.QP),
    (QPSolver.DAQP, DAQPForm.QP),
    (QPSolver.DAQP, DAQPForm.LDP),
)
# DAQP: the shifted f and bounds differ from a fresh condensing by rounding only.
DAQP_TOL_V = 1e-9
REST = Measurement(np.zeros(3), np.zeros(3))


def _controller(solver: QPSolver, form: DAQPForm = DAQPForm.QP) -> LinearMPC:
    tuning = MPCTuning(horizon=HORIZON, sample_time_s=DT, step_budget_s=OFFLINE_STEP_BUDGET_S)
    config = LMPCConfig(params=PlatformParams(), tuning=tuning, qp_solver=solver, daqp_form=form)
    return LinearMPC(config)


def _ids(case: tuple[QPSolver, DAQPForm]) -> str:
    solver, form = case
    return solver.value if solver is QPSolver.OSQP else f"{solver.value}-{form.value}"


class _Twins:
    """A controller with the feedback phase and a twin that always takes the full step (its
    prepared record dropped after every ``prepare_next``), stepped on the same inputs."""

    def __init__(self, case: tuple[QPSolver, DAQPForm]) -> None:
        self.fast, self.full = _controller(*case), _controller(*case)
        self.solver = case[0]
        self.fast_steps = 0
        inner = self.fast._chain.run_prepared

        def counted(*args):
            self.fast_steps += 1
            return inner(*args)

        self.fast._chain.run_prepared = counted

    def step(self, k: int, measurement: Measurement, preview=None):
        preview = held_preview(k, HORIZON) if preview is None else preview
        a = self.fast.step(k * DT, measurement, preview)
        b = self.full.step(k * DT, measurement, preview)
        return a, b

    def prepare_next(self, k: int, a, b, preview=None) -> None:
        preview = held_preview(k + 1, HORIZON) if preview is None else preview
        pa = self.fast.prepare_next(a, preview)
        pb = self.full.prepare_next(b, preview)
        self.full._fast = None
        assert (pa is None) == (pb is None)

    def assert_same(self, a, b) -> None:
        assert a.status is b.status
        assert a.fallback is b.fallback
        if self.solver is QPSolver.OSQP:
            np.testing.assert_array_equal(a.voltages, b.voltages)
            np.testing.assert_array_equal(a.predicted_states, b.predicted_states)
            assert a.iterations == b.iterations
        else:
            np.testing.assert_allclose(a.voltages, b.voltages, rtol=0.0, atol=DAQP_TOL_V)


@pytest.mark.parametrize("solver", SOLVERS, ids=_ids)
def test_feedback_phase_equals_the_full_step_on_recorded_steps(solver):
    """A friction-limited step reference (bounds active), measurements off the prediction by
    sensor-like noise: every step after the first takes the feedback phase, with the full
    step's voltages (OSQP: bit for bit; DAQP: to rounding)."""
    twins = _Twins(solver)
    x = np.zeros(6)
    for k in range(STEPS):
        a, b = twins.step(k, noisy(x, seed=k, speed_sigma=0.3) if k else REST)
        twins.assert_same(a, b)
        assert a.status is SolverStatus.SOLVED
        twins.prepare_next(k, a, b)
        x = a.predicted_states[1]
    assert twins.fast_steps == STEPS - 1


@pytest.mark.parametrize("solver", SOLVERS, ids=_ids)
def test_measurement_equal_to_the_prediction_takes_the_advance_solve(solver):
    """Measured exactly x̂_1: the QP is the advance's, so the step takes its solve (no
    iteration), as the full step does when all its data are the prepared ones."""
    twins = _Twins(solver)
    a, b = twins.step(0, REST)
    twins.prepare_next(0, a, b)
    exact = twins.fast.model.measured_channels(a.predicted_states[1])
    n = twins.fast.nu
    a, b = twins.step(1, Measurement(exact[:n], exact[n:]))
    assert twins.fast_steps == 1
    assert a.iterations == b.iterations == 0
    np.testing.assert_array_equal(a.voltages, b.voltages)


def _stale_load(ctrl: LinearMPC) -> None:
    ctrl.set_load_torque([0.01, -0.02, 0.0])


def _stale_traction(ctrl: LinearMPC) -> None:
    ctrl.set_traction([0.5, 0.5, 0.5])


STALE = {"load torque": _stale_load, "traction": _stale_traction}


@pytest.mark.parametrize("solver", SOLVERS, ids=_ids)
@pytest.mark.parametrize("change", list(STALE), ids=str)
def test_a_setter_between_advance_and_step_takes_the_full_step(solver, change):
    twins = _Twins(solver)
    a, b = twins.step(0, REST)
    twins.prepare_next(0, a, b)
    for ctrl in (twins.fast, twins.full):
        STALE[change](ctrl)
    m = noisy(a.predicted_states[1], seed=1)
    a, b = twins.step(1, m)
    assert twins.fast_steps == 0
    np.testing.assert_array_equal(a.voltages, b.voltages)
    # The advances go on: the next step is prepared again.
    twins.prepare_next(1, a, b)
    a, b = twins.step(2, noisy(a.predicted_states[1], seed=2))
    assert twins.fast_steps == 1
    twins.assert_same(a, b)


@pytest.mark.parametrize("solver", SOLVERS, ids=_ids)
def test_setters_with_the_same_values_keep_the_feedback_phase(solver):
    """A wrapper that sets the load torques and traction every step (offset-free, adaptive
    traction) with unchanged values changes no number of the QP: the feedback phase, with the
    full step's voltages."""
    twins = _Twins(solver)
    a, b = twins.step(0, REST)
    twins.prepare_next(0, a, b)
    for ctrl in (twins.fast, twins.full):
        ctrl.set_load_torque(ctrl.load_torque)
        ctrl.set_traction(ctrl.traction)
    a, b = twins.step(1, noisy(a.predicted_states[1], seed=1))
    assert twins.fast_steps == 1
    twins.assert_same(a, b)


@pytest.mark.parametrize("solver", SOLVERS, ids=_ids)
def test_another_preview_takes_the_full_step(solver):
    """The step's preview rows differ from those the advance was prepared with (one entry, by
    1e-12 m/s): q is not the prepared one, so the full step."""
    twins = _Twins(solver)
    a, b = twins.step(0, REST)
    twins.prepare_next(0, a, b)
    preview = held_preview(1, HORIZON)
    preview.body_velocity[HORIZON, 0] += 1e-12
    a, b = twins.step(1, noisy(a.predicted_states[1], seed=1), preview)
    assert twins.fast_steps == 0
    np.testing.assert_array_equal(a.voltages, b.voltages)


@pytest.mark.parametrize("solver", SOLVERS, ids=_ids)
def test_reset_or_prepare_after_the_advance_drops_it(solver):
    twins = _Twins(solver)
    a, b = twins.step(0, REST)
    twins.prepare_next(0, a, b)
    twins.fast.reset()
    twins.full.reset()
    a, b = twins.step(0, REST)
    assert twins.fast_steps == 0
    np.testing.assert_array_equal(a.voltages, b.voltages)
    twins.prepare_next(0, a, b)
    for ctrl in (twins.fast, twins.full):
        ctrl.prepare(held_preview(1, HORIZON))
    a, b = twins.step(1, noisy(a.predicted_states[1], seed=1))
    assert twins.fast_steps == 0
    np.testing.assert_array_equal(a.voltages, b.voltages)


def test_supervision_stays_on_the_feedback_phase():
    """A lost current channel on a prepared step: predicted by the supervisor and reported,
    the step takes the feedback phase on the predicted state, as the full step; a time going
    backwards still raises."""
    twins = _Twins((QPSolver.DAQP, DAQPForm.QP))
    a, b = twins.step(0, REST)
    twins.prepare_next(0, a, b)
    m = noisy(a.predicted_states[1], seed=1)
    lost = Measurement(m.motor_speeds, m.currents, np.array([True] * 4 + [False, True]))
    a, b = twins.step(1, lost)
    assert twins.fast_steps == 1
    assert a.measurement_status is b.measurement_status
    assert a.measurement_status.value != "valid"
    twins.assert_same(a, b)
    twins.prepare_next(1, a, b)
    with pytest.raises(ValueError, match="backwards"):
        twins.fast.step(0.0, m, held_preview(2, HORIZON))


def _prepared_daqp(form: DAQPForm = DAQPForm.LDP) -> LinearMPC:
    ctrl = _controller(QPSolver.DAQP, form)
    result = ctrl.step(0.0, REST, held_preview(0, HORIZON))
    ctrl.prepare_next(result, held_preview(1, HORIZON))
    return ctrl


def test_ldp_shift_is_a_fresh_update_at_the_new_state():
    """The LDP's v and bounds are affine in x̃_0: the kept base moved by δ equals a full
    update at x̃_0 + δ (random δ of the states' scale), to rounding."""
    ctrl = _prepared_daqp()
    ws, data = ctrl._chain.solver, ctrl._data
    q, lo, hi = data.q.copy(), data.lo.copy(), data.hi.copy()
    rng = np.random.default_rng(3)
    nx = ctrl.nx
    for _ in range(3):
        lo2, hi2 = lo.copy(), hi.copy()
        x0 = rng.normal(0.0, [5, 5, 5, 1, 1, 1])
        lo2[:nx] = hi2[:nx] = x0 * ctrl.layout.row_scale[:nx]
        ws.update_initial_state(q, lo2, hi2)
        shifted = [ws._v.copy(), ws._bu.copy(), ws._bl.copy()]
        ws.update(q, lo2, hi2, None)
        fresh = [ws._v, ws._bu, ws._bl]
        for s, f in zip(shifted, fresh, strict=True):
            np.testing.assert_allclose(s, f, rtol=1e-12, atol=1e-12)
        ws.update(q, lo, hi, None)
        ws.keep_vectors()


def test_ldp_solve_equals_daqp_on_the_qp():
    """The LDP formed here and DAQP's own (given H and f) are the same problem: the same plan
    to DAQP's tolerance (a second method: DAQP factorising H itself)."""
    from mecanum_mpc.controllers.daqp_workspace import DAQPSettings, DAQPWorkspace

    ctrl = _prepared_daqp()
    ws, data = ctrl._chain.solver, ctrl._data
    own = DAQPWorkspace(ws.condensed, data.q, data.lo, data.hi, ctrl._a_sent, DAQPSettings())
    own.reset_rho()
    ws.reset_rho()
    for k, x0 in enumerate(np.random.default_rng(5).normal(0.0, [8, 8, 8, 1, 1, 1], (4, 6))):
        lo, hi = data.initial_state(x0)
        ws.update(data.q, lo, hi, None)
        a = ws.solve()
        own.update(data.q, lo, hi, None)
        b = own.solve()
        assert a.status == b.status == 1, k
        lay = ctrl.layout
        np.testing.assert_allclose(a.x * lay.col_scale, b.x * lay.col_scale, rtol=0, atol=1e-6)


def test_condensed_shift_is_a_fresh_condensing_at_the_new_state():
    """The QP form: f and the bounds of the condensed QP are affine in x̃_0, the base moved by
    δ equals ``vectors`` at x̃_0 + δ, to rounding."""
    ctrl = _prepared_daqp(DAQPForm.QP)
    cqp, data = ctrl._chain.solver.condensed, ctrl._data
    q, lo, hi = data.q.copy(), data.lo.copy(), data.hi.copy()
    cqp.vectors(q, lo, hi)
    cqp.keep_base()
    rng = np.random.default_rng(4)
    nx = ctrl.nx
    for _ in range(3):
        lo2, hi2 = lo.copy(), hi.copy()
        lo2[:nx] = hi2[:nx] = rng.normal(0.0, [5, 5, 5, 1, 1, 1]) * ctrl.layout.row_scale[:nx]
        cqp.shift_x0(lo2)
        shifted = [cqp.f.copy(), cqp.upper.copy(), cqp.lower.copy()]
        fresh = cqp.vectors(q, lo2, hi2)
        for s, f in zip(shifted, fresh, strict=True):
            np.testing.assert_allclose(s, f, rtol=1e-12, atol=1e-12)
        cqp.vectors(q, lo, hi)
        cqp.keep_base()


def test_the_prepared_paths_refuse_without_a_base():
    ctrl = _controller(QPSolver.DAQP, DAQPForm.LDP)
    data = ctrl._data
    lo, hi = data.bounds(np.zeros(6), np.zeros(3))
    with pytest.raises(RuntimeError, match="advance"):
        ctrl._chain.run_prepared(0.0, np.zeros(6), np.zeros(3), data.q, lo, hi, 0.0)
    with pytest.raises(RuntimeError, match="keep_vectors"):
        ctrl._chain.solver.update_initial_state(data.q, lo, hi)


def test_ldp_without_a_factorisation_falls_back():
    """An H whose Cholesky factorisation failed leaves no model: the solve reports a numerical
    error and the chain falls back (the next input of the plan), within the voltage limit."""
    from mecanum_mpc.controllers.base import FallbackKind

    ctrl = _controller(QPSolver.DAQP, DAQPForm.LDP)
    first = ctrl.step(0.0, REST, held_preview(0, HORIZON))
    assert first.fallback is FallbackKind.NONE
    ws = ctrl._chain.solver
    ws.condensed.H[0, 0] = -1.0  # not positive definite
    assert not ws._factor()
    # At rest again: no re-linearisation, which would factorise anew.
    result = ctrl.step(DT, REST, held_preview(1, HORIZON))
    assert result.status is SolverStatus.NUMERICAL_ERROR
    assert result.fallback is not FallbackKind.NONE
    assert np.all(np.abs(result.voltages) <= ctrl.model.supply_voltage_v)
