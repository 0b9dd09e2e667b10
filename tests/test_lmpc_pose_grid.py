"""The pose error on a coarser grid (LMPCConfig.pose_node_stride, lmpc/pose_grid.py).

Expected values come from the fine trapezoidal rows written out independently here (the
dense I ± h·A_e of ``pose_error.error_blocks``, not the complex algebra of pose_grid): the
coarse rows must be those rows with the inner nodes eliminated, so the fine recursion's errors
satisfy them to round-off. Their agreement with the exact planar kinematics is checked in
tests/test_lmpc_pose.py (second order in the perturbation, every stride).
"""

from __future__ import annotations

import numpy as np
import pytest

from mecanum_mpc.controllers.lmpc import LinearMPC, LMPCConfig
from mecanum_mpc.controllers.lmpc.pose_error import error_blocks
from mecanum_mpc.controllers.lmpc.pose_grid import pose_nodes
from mecanum_mpc.controllers.tuning import OFFLINE_STEP_BUDGET_S, MPCTuning, TrackingMode
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.platform_file import resolve_platform
from mecanum_mpc.signals import Measurement, ReferencePreview

DT = 0.01


def _controller(params, stride: int, horizon: int) -> LinearMPC:
    return LinearMPC(
        LMPCConfig(
            params=params,
            track=TrackingMode.POSE,
            pose_node_stride=stride,
            pose_relinearize_threshold=0.0,
            tuning=MPCTuning(horizon=horizon, step_budget_s=OFFLINE_STEP_BUDGET_S),
        )
    )


def _turning_preview(horizon: int) -> ReferencePreview:
    """A reference that accelerates while it turns fast (the blocks differ stage by stage);
    its poses only enter through e_0."""
    t = np.arange(horizon + 1) * DT
    v = np.column_stack([0.6 + 3.0 * t, -0.4 + 2.0 * t, 2.5 - 6.0 * t])
    pose = np.zeros((horizon + 1, 3))
    return ReferencePreview(t, v, np.gradient(v, DT, axis=0), pose)


def _fine_errors(preview, nu, e0, horizon):
    """e_0..e_N of the fine trapezoidal rows (pose_error's module docstring), dense algebra:
    (I − h·A_e,k)·e_{k+1} = (I + h·A_e,k)·e_k + h·(ν_k + ν_{k+1}) − dt·ν̄_r,k."""
    v = preview.body_velocity[: horizon + 1]
    mean = 0.5 * (v[:-1] + v[1:])
    now, nxt = error_blocks(mean, DT)
    e = [np.asarray(e0, dtype=float)]
    for k in range(horizon):
        rhs = -now[k] @ e[-1] + 0.5 * DT * (nu[k] + nu[k + 1]) - DT * mean[k]
        e.append(np.linalg.solve(nxt[k], rhs))
    return np.array(e)


@pytest.mark.parametrize(
    ("platform", "stride", "horizon"),
    [
        ("paper", 2, 25),
        ("paper", 3, 10),
        ("paper", 4, 25),
        ("mecanum4", 2, 25),
        ("paper", 30, 25),  # one stage: e_N from e_0 and every velocity node
    ],
)
def test_coarse_rows_are_the_fine_rows_with_the_inner_nodes_eliminated(platform, stride, horizon):
    """Any velocities off the reference and any e_0: the fine rows' errors at the kept nodes
    satisfy the coarse rows to round-off (a wrong product order or a dropped term in the
    elimination leaves a defect of the size of the error's change, ~1e-3 here)."""
    params = PlatformParams() if platform == "paper" else resolve_platform("mecanum4")
    ctl = _controller(params, stride, horizon)
    preview = _turning_preview(horizon)
    rng = np.random.default_rng(stride)
    nu = preview.body_velocity[: horizon + 1] + rng.normal(0.0, 0.2, (horizon + 1, 3))
    e0 = np.array([0.03, -0.02, 0.08])
    model = ctl.model
    ctl.set_pose(e0)  # the reference pose is 0, so this pose is the error itself
    measurement = Measurement.from_readings(
        model.speed_matrix @ nu[0], np.full(model.n_wheels, 0.3)
    )
    ctl.step(0.0, measurement, preview)
    lay = ctl.layout
    fine = _fine_errors(preview, nu, e0, horizon)
    z = np.zeros(lay.n)
    for k in range(horizon + 1):
        speeds = model.speed_matrix @ nu[k] if model.n_wheels == 3 else nu[k]
        z[lay.x_cols[k][:3]] = speeds
    for j, k in enumerate(lay.pose_nodes):
        z[lay.e_cols[j]] = fine[k]
    residual = (lay.a_matrix() @ (z / lay.col_scale) - ctl._data.lo) / lay.row_scale
    assert np.abs(residual[lay.rows_pose_dyn]).max() < 1e-13
    assert np.abs(np.diff(fine[lay.pose_nodes], axis=0)).max() > 1e-3  # not a trivial case


def test_the_grid_counts_back_from_the_horizon():
    for horizon, stride in ((25, 1), (25, 2), (25, 3), (24, 4), (10, 3), (3, 7), (1, 2)):
        nodes = pose_nodes(horizon, stride)
        gaps = np.diff(nodes)
        assert nodes[0] == 0
        assert nodes[-1] == horizon
        assert np.all(gaps[1:] == stride)
        assert 1 <= gaps[0] <= stride
    np.testing.assert_array_equal(pose_nodes(25, 2), [0, 1, *range(3, 26, 2)])
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="pose_node_stride"):
            LMPCConfig(pose_node_stride=bad)


@pytest.mark.parametrize("stride", [1, 2, 3])
def test_kept_nodes_carry_the_weight_of_the_nodes_around_them(stride):
    """The pose cost on the kept nodes is the fine sum Σ_{k=1}^{N} e_kᵀ·W_p·e_k with the
    eliminated errors interpolated, lumped on the kept nodes: the weights add up to N (a
    constant error costs what it costs on the fine grid) and their first moment is the fine
    grid's, Σ_j w_j·g_j = Σ_k k (the rule is exact for an error linear in time; a
    right-endpoint rule is not). P stays block-diagonal in the errors (no fill)."""
    ctl = _controller(PlatformParams(), stride, 25)
    lay = ctl.layout
    P = ctl._cost_matrix().toarray()
    w = ctl.config.tuning.weights
    cols = lay.e_cols[:, 0]
    per_node = np.diag(P)[cols] / (2.0 * w.position[0])
    assert per_node.sum() == pytest.approx(25.0, rel=1e-12)
    assert per_node @ lay.pose_nodes == pytest.approx(25 * 26 / 2, rel=1e-12)
    assert per_node[0] == 0.0  # e_0 is fixed by the measurement
    heading = np.diag(P)[lay.e_cols[:, 2]] / (2.0 * w.heading)
    np.testing.assert_allclose(heading, per_node, rtol=1e-12)
    off = P[np.ix_(cols, cols)] - np.diag(np.diag(P)[cols])
    assert not off.any()
    if stride == 1:
        np.testing.assert_array_equal(per_node[1:], 1.0)


def test_the_plan_is_rebuilt_at_every_node():
    """predicted_pose_error keeps its (N+1, 3) shape on a coarser grid: the kept nodes are
    the QP's, the others satisfy the fine rows with the plan's velocities."""
    ctl = _controller(PlatformParams(), 2, 25)
    preview = _turning_preview(25)
    ctl.set_pose(np.array([0.02, 0.01, -0.03]))
    measurement = Measurement.from_readings(
        ctl.model.speed_matrix @ preview.body_velocity[0], np.full(3, 0.3)
    )
    ctl.step(0.0, measurement, preview)
    plan = ctl.predicted_pose_error
    assert plan.shape == (26, 3)
    nu = ctl._chain.x_pred @ ctl.prediction.velocity_map.T
    fine = _fine_errors(preview, nu, plan[0], 25)
    # The fine recursion from e_0 meets the QP's kept nodes to the solver's tolerance.
    np.testing.assert_allclose(fine, plan, rtol=0.0, atol=2e-4)
