"""The condensed (DAQP) LMPC's plan computed when it is read (``lmpc.deferred_plan``).

A DAQP step hands back the voltages at once and leaves the plan's states (one product with T),
the sparse QP's primal z̃ and its duals y to be computed when read: by the next step's warm
start, ``prepare_next``, a fallback or a reader of ``ControlResult.predicted_states``. The
truths used here:

- a deferred value is the eager one bit for bit: the eager path's own formula
  (``CondensedQP.primal`` of the solve's w at the step's initial state, then ``unpack``),
  evaluated right after the step, against the value read after the controller stepped on
  (re-linearisations, advances and setters in between);
- the recovered plan satisfies the sparse QP's equality rows (init and dynamics) of its step
  to rounding (what the condensing eliminated comes back);
- a record with deferred states compares, copies, replaces and pickles as an eager one;
- the step still refuses a non-finite solve (numerical error, then the fallback chain).
"""

from __future__ import annotations

import dataclasses
import pickle

import numpy as np
import pytest
from advance_cases import DT, held_preview, noisy

from mecanum_mpc.controllers.base import ControlResult, FallbackKind, SolverStatus
from mecanum_mpc.controllers.lmpc import DAQPForm, LinearMPC, LMPCConfig, QPSolver
from mecanum_mpc.controllers.lmpc.deferred_plan import DeferredOutcome, Recovery
from mecanum_mpc.controllers.tuning import OFFLINE_STEP_BUDGET_S, MPCTuning
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.signals import Measurement

HORIZON = 10
STEPS = 16
REST = Measurement(np.zeros(3), np.zeros(3))
FORMS = (DAQPForm.QP, DAQPForm.LDP)


def _controller(form: DAQPForm) -> LinearMPC:
    tuning = MPCTuning(horizon=HORIZON, sample_time_s=DT, step_budget_s=OFFLINE_STEP_BUDGET_S)
    config = LMPCConfig(
        params=PlatformParams(), tuning=tuning, qp_solver=QPSolver.DAQP, daqp_form=form
    )
    return LinearMPC(config)


def _preview(k: int):
    # A reference that changes at k = 6 (a re-linearisation and a full step in between).
    return held_preview(k, HORIZON, (1.0, 0.2, 0.3) if k < 6 else (-0.6, 0.5, -0.8))


def _eager(ctrl: LinearMPC) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The eager path's plan of the step just taken: z̃ = primal(w, l̃) of the condensing now,
    its unpacked states, and y of DAQP's λ (read before anything else runs)."""
    res, _ = ctrl._chain._lazy
    cqp = ctrl._chain.solver.condensed
    z = cqp.primal(res.w, ctrl._data.lo)
    return z, ctrl._data.unpack(z)[0], cqp.inequality_duals(res._lam)


def _run(form: DAQPForm, *, advance: bool, measurements: list[Measurement] | None = None):
    """Closed-loop-like steps: noisy measurements of the plan's prediction (recorded), or the
    given ``measurements`` replayed; without them the eager values of each step are taken
    right after it, with them nothing is read until the end."""
    ctrl = _controller(form)
    read_at_once = measurements is None
    used, results, eager, x = [], [], [], np.zeros(6)
    for k in range(STEPS):
        if read_at_once:
            measurement = noisy(x, seed=k, speed_sigma=0.3) if k else REST
        else:
            measurement = measurements[k]
        used.append(measurement)
        result = ctrl.step(k * DT, measurement, _preview(k))
        assert isinstance(ctrl._chain._lazy[0], DeferredOutcome)
        if read_at_once:
            eager.append(_eager(ctrl))
            x = ctrl.model.measured_channels(result.predicted_states[1])
        results.append(result)
        if k == 9:
            ctrl.set_load_torque(np.full(3, 0.05))  # a refresh of t_b at the next step
        if advance:
            ctrl.prepare_next(result, _preview(k + 1))
    return used, results, eager


@pytest.mark.parametrize("advance", [False, True], ids=["plain", "advance"])
@pytest.mark.parametrize("form", FORMS, ids=lambda f: f.value)
def test_deferred_plan_equals_the_eager_one_whenever_read(form, advance):
    """The eager formula right after each step, the deferred value read at once, and the
    deferred value of a twin read only after all steps: bit for bit the same."""
    measurements, results, eager = _run(form, advance=advance)
    _, late, _ = _run(form, advance=advance, measurements=measurements)
    for (_, states, _), now, later in zip(eager, results, late, strict=True):
        assert np.array_equal(now.voltages, later.voltages)
        assert np.array_equal(states, now.predicted_states)
        assert np.array_equal(states, later.predicted_states)
        assert np.array_equal(now.predicted_friction_effort, later.predicted_friction_effort)
        assert np.array_equal(now.predicted_inputs, later.predicted_inputs)


@pytest.mark.parametrize("form", FORMS, ids=lambda f: f.value)
def test_deferred_warm_start_equals_the_eager_one(form):
    """The chain's z̃ and y, computed when the next step (or a reader) needs them, are the
    eager path's of that solve."""
    ctrl = _controller(form)
    measurement = REST
    for k in range(8):
        # Each step's warm start settles the previous solve's values (a read), then replaces
        # them; those of this step, read now, equal their eager formula.
        ctrl.step(k * DT, measurement, _preview(k))
        z, states, y = _eager(ctrl)
        assert np.array_equal(ctrl._chain.z_ws, z)
        assert np.array_equal(ctrl._chain.y_ws, y)
        assert np.array_equal(ctrl._chain.x_pred, states)
        measurement = noisy(ctrl.model.measured_channels(states[1]), seed=k, speed_sigma=0.3)


@pytest.mark.parametrize("form", FORMS, ids=lambda f: f.value)
def test_recovered_plan_satisfies_the_equality_rows(form):
    """Init and dynamics rows of the step's scaled sparse QP hold for the recovered z̃."""
    ctrl = _controller(form)
    measurement = REST
    for k in range(8):
        result = ctrl.step(k * DT, measurement, _preview(k))
        res, _ = ctrl._chain._lazy
        eq = ctrl.layout.equality_rows
        lo = ctrl._data.lo[eq].copy()
        residual = ctrl.layout.a_matrix()[eq] @ res.x - lo
        assert np.abs(residual).max() <= 1e-9 * max(1.0, np.abs(lo).max())
        measurement = noisy(ctrl.model.measured_channels(result.predicted_states[1]), seed=k)


@pytest.mark.parametrize("form", FORMS, ids=lambda f: f.value)
def test_deferred_states_are_the_chains_plan(form):
    """``prepare_next`` recognises the last QP step's plan by identity: the record's states and
    the chain's stored plan are one array, also in the supervisor's copy of the record."""
    ctrl = _controller(form)
    result = ctrl.step(0.0, REST, _preview(0))
    assert result.predicted_states is ctrl._chain.x_pred
    assert ctrl.prepare_next(result, _preview(1)) is not None


def test_deferred_record_compares_copies_and_pickles_as_an_eager_one():
    ctrl = _controller(DAQPForm.LDP)
    first = ctrl.step(0.0, REST, _preview(0))
    x1 = ctrl.model.measured_channels(first.predicted_states[1])
    result = ctrl.step(DT, noisy(x1, seed=3, speed_sigma=0.3), _preview(1))
    unread = pickle.loads(pickle.dumps(result))  # pickled before anything was read
    states = result.predicted_states
    eager = ControlResult(
        **{f.name: getattr(result, f.name) for f in dataclasses.fields(ControlResult)}
    )
    assert np.array_equal(unread.predicted_states, states)
    assert np.array_equal(unread.predicted_friction_effort, result.predicted_friction_effort)
    assert np.array_equal(dataclasses.replace(result, iterations=7).predicted_states, states)
    assert repr(eager).partition("(")[2] == repr(result).partition("(")[2]  # fields alike
    assert np.array_equal(dataclasses.asdict(result)["predicted_states"], states)


@pytest.mark.parametrize("form", FORMS, ids=lambda f: f.value)
def test_a_non_finite_solve_is_refused(form):
    """A solve whose w is not finite is a numerical error: the step falls back."""
    ctrl = _controller(form)
    ctrl.step(0.0, REST, _preview(0))
    solver = ctrl._chain.solver
    inner = solver.solve

    def poisoned():
        res = inner()
        res.w[0] = np.nan
        return res

    solver.solve = poisoned
    result = ctrl.step(DT, REST, _preview(1))
    assert result.status is SolverStatus.NUMERICAL_ERROR
    assert result.fallback is not FallbackKind.NONE
    assert np.all(np.abs(result.voltages) <= ctrl.model.supply_voltage_v)


def test_non_finite_condensing_data_make_the_solution_non_finite():
    """The finiteness test covers T, Φ and t_b, of which the states are an affine image."""
    ctrl = _controller(DAQPForm.QP)
    ctrl.step(0.0, REST, _preview(0))
    res, _ = ctrl._chain._lazy
    assert res.finite()
    rec = res._recovery
    res._recovery = Recovery(rec.Tf, rec.phi_f, rec.tb, float("inf"), rec.inv_coef)
    assert not res.finite()
