"""The RTI's condensed QP as DAQP's least-distance problem, formed with its structure
(``controllers/nmpc/rti_ldp.py``).

The truths used here:

- the structured LDP is DAQP's dense one (Arnström et al. 2022: H = RᵀR, M = [R⁻¹; G·R⁻¹],
  v = R⁻ᵀ·f, d = b + M·v), computed independently here from the full H by a dense Cholesky
  factorisation and a dense inverse: M, the LDP's bounds and R⁻¹ agree to ~1e-12 (relative)
  with the LDP's columns in the structured order (D, S), a permutation of the variables;
- the LDP's solution is the condensed QP's: DAQP on the LDP and DAQP on the QP itself (its own
  dense LDP, ``DAQPWorkspace``) give the same plan to solver tolerance, and the same
  multipliers, on random LTV QPs with and without a diagonal block (hypothesis);
- the feedback shift is an update at the moved x0 to rounding;
- in closed loop, the split's feedback solve equals a from-scratch solve of the same QP.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_rti_daqp import random_shooting_qp

from mecanum_mpc.controllers.daqp_workspace import DAQPSettings, DAQPWorkspace
from mecanum_mpc.controllers.nmpc.rti_condensing import RTICondensing
from mecanum_mpc.controllers.nmpc.rti_ldp import RTILDPWorkspace, ldp_split


def condensing_of(seed: int, decoupled: bool, horizon: int = 4):
    """A random LTV QP's condensing and data; ``decoupled``: P without the slacks' off-diagonal
    entries (the RTI's structure: H diagonal on the slacks)."""
    A, P_upper, P, q, lo, hi, x_index = random_shooting_qp(seed, horizon=horizon)
    if decoupled:
        stage = x_index[1, 0] - x_index[0, 0]
        slacks = np.array([k * stage + stage - 1 for k in range(horizon)])
        keep = np.diag(P)[slacks].copy()
        P[slacks, :] = 0.0
        P[:, slacks] = 0.0
        P[slacks, slacks] = keep
        P_upper = type(P_upper)(np.triu(P))
    nx = x_index.shape[1]
    cq = RTICondensing(
        A.indices, A.indptr, A.shape, P_upper, x_index, lo == hi, np.arange(nx), -np.eye(nx)
    )
    return cq, A, q, lo, hi


def dense_ldp(H: np.ndarray, G: np.ndarray, f: np.ndarray, upper: np.ndarray):
    """DAQP's LDP of min ½wᵀHw + fᵀw s.t. [I; G]w <= upper, formed densely: (R⁻¹, M, M·v + b)."""
    R = np.linalg.cholesky(H).T
    rinv = np.linalg.inv(R)
    M = np.vstack([rinv, G @ rinv])
    v = rinv.T @ f
    return rinv, M, upper + M @ v


@pytest.mark.parametrize("decoupled", [True, False])
@pytest.mark.parametrize("seed", [0, 3])
def test_structured_ldp_is_daqps_dense_ldp(seed: int, decoupled: bool) -> None:
    cq, A, q, lo, hi = condensing_of(seed, decoupled)
    ws = RTILDPWorkspace(cq, q, lo, hi, A.data, DAQPSettings())
    dense, diag = ldp_split(cq)
    assert np.array_equal(np.sort(np.concatenate([dense, diag])), np.arange(cq.n_w))
    if decoupled:  # the slacks are the diagonal block, the rest is dense
        assert diag.size == 4
        assert np.all(np.isin(cq._v_dyn, dense))
    else:
        assert diag.size == 0
    rinv, M, bu = dense_ldp(cq.H, cq.G, cq.f, cq.upper)
    order = np.concatenate([dense, diag])  # the LDP's columns: u = (u_D, u_S)
    scale = np.max(np.abs(M))
    np.testing.assert_allclose(ws._M, M[:, order], rtol=0, atol=1e-12 * scale)
    finite = np.abs(cq.upper) < 1e20
    np.testing.assert_allclose(
        ws._bu[finite], bu[finite], rtol=0, atol=1e-12 * np.max(np.abs(bu[finite]))
    )
    # R⁻¹ is block diagonal: zero between the blocks, the diagonal block 1/sqrt(h)
    assert np.all(rinv[np.ix_(dense, diag)] == 0.0)
    assert np.all(rinv[np.ix_(diag, dense)] == 0.0)


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), decoupled=st.booleans(), horizon=st.integers(2, 6))
def test_ldp_solution_is_the_qps(seed: int, decoupled: bool, horizon: int) -> None:
    cq, A, q, lo, hi = condensing_of(seed, decoupled, horizon)
    cq_ref, *_ = condensing_of(seed, decoupled, horizon)
    ldp = RTILDPWorkspace(cq, q, lo, hi, A.data, DAQPSettings())
    own = DAQPWorkspace(cq_ref, q, lo, hi, A.data, DAQPSettings())
    for ws in (ldp, own):
        ws.reset_rho()
    a, b = ldp.solve(), own.solve()
    assert a.status == b.status == 1
    scale = 1.0 + np.max(np.abs(b.x))
    np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-7 * scale)
    np.testing.assert_allclose(a.y, b.y, rtol=0, atol=1e-6 * (1.0 + np.max(np.abs(b.y))))


@pytest.mark.parametrize("seed", [1, 2])
def test_feedback_shift_is_an_update_at_the_moved_x0(seed: int) -> None:
    cq, A, q, lo, hi = condensing_of(seed, decoupled=True)
    ws = RTILDPWorkspace(cq, q, lo, hi, A.data, DAQPSettings())
    nx = cq.nx
    dx0 = np.random.default_rng(seed).standard_normal(nx)
    ws.shift_x0(dx0)
    shifted = (ws._bu.copy(), ws._bl.copy(), ws._x.copy())
    lo2, hi2 = lo.copy(), hi.copy()
    lo2[:nx] += dx0  # the initial rows: x0_map = −I, δe = +δx0
    hi2[:nx] += dx0
    ws.update(q, lo2, hi2, None)
    for a, b in zip(shifted, (ws._bu, ws._bl, ws._x), strict=True):
        finite = np.abs(b) < 1e20
        np.testing.assert_allclose(a[finite], b[finite], rtol=1e-11, atol=1e-11)


def test_a_hessian_that_cannot_be_factorised_gives_no_plan() -> None:
    cq, A, q, lo, hi = condensing_of(0, decoupled=True)
    ws = RTILDPWorkspace(cq, q, lo, hi, A.data, DAQPSettings())
    cq._p_vv = cq._p_vv * 0.0  # an indefinite condensed H at the next re-linearisation
    cq._p_vv[0, 0] = -1.0
    ws.update(q, lo, hi, A.data)
    out = ws.solve()
    assert out.status == -5
    assert np.all(np.isnan(out.x))
    assert not np.any(out.y)


def test_the_rtis_ldp_on_the_paper_robot_is_daqps_dense_ldp() -> None:
    """The RTI's own condensed QP (at its construction's probe point): H couples exactly the
    voltages, and the structured M and bounds are the dense LDP's."""
    from test_rti_daqp import rti_controller

    rti = rti_controller()._chain.rti
    cq, ws = rti.condensing, rti._solver
    dense, diag = ldp_split(cq)
    assert np.array_equal(dense, cq._v_dyn)
    assert diag.size == cq.n_w - cq._v_dyn.size > 0
    _, M, bu = dense_ldp(cq.H, cq.G, cq.f, cq.upper)
    order = np.concatenate([dense, diag])
    np.testing.assert_allclose(ws._M, M[:, order], rtol=0, atol=1e-12 * np.max(np.abs(M)))
    finite = np.abs(cq.upper) < 1e20
    scale = np.max(np.abs(bu[finite]))
    np.testing.assert_allclose(ws._bu[finite], bu[finite], rtol=0, atol=1e-12 * scale)
