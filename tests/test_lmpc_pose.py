"""Pose tracking in the LMPC (issue 14): the linearised path-frame error dynamics in the QP,
the equivalence with velocity tracking when the pose costs nothing, invariances and the
interface.

Expected values come from the exact planar kinematics (kinematics.planar_pose_step, finely
sub-stepped), from the order of the neglected terms (a defect that is second order in the
perturbation shrinks fourfold when it is halved), from geometry and from symmetry.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from mecanum_mpc.controllers.lmpc import LinearMPC, LMPCConfig
from mecanum_mpc.controllers.lmpc.pose_error import limited, measured_error
from mecanum_mpc.controllers.pose_tracking import PoseTrackingController
from mecanum_mpc.controllers.tuning import (
    OFFLINE_STEP_BUDGET_S,
    MPCTuning,
    TrackingMode,
    TrackingWeights,
)
from mecanum_mpc.kinematics import body_to_world, planar_pose_step
from mecanum_mpc.model import PlatformModel
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.platform_file import resolve_platform
from mecanum_mpc.pose_estimator import PoseEstimator
from mecanum_mpc.signals import Measurement, ReferencePreview

DT = 0.01
# Offline budget: no first (cold) solve is cut short by a busy machine's clock.
OFFLINE = MPCTuning(step_budget_s=OFFLINE_STEP_BUDGET_S)


def _preview(velocity: np.ndarray, start_pose: np.ndarray | None = None) -> ReferencePreview:
    """A preview of the body velocities ``velocity`` (N+1, 3), its poses integrated exactly
    (piecewise-linear velocity, :func:`_integrate`), its accelerations by differences."""
    n = velocity.shape[0]
    accel = np.gradient(velocity, DT, axis=0)
    pose = _integrate(np.zeros(3) if start_pose is None else start_pose, velocity)
    return ReferencePreview(np.arange(n) * DT, velocity, accel, pose)


def _integrate(start: np.ndarray, velocity: np.ndarray, substeps: int = 200) -> np.ndarray:
    """World poses at the nodes of a body velocity linear in time between the nodes
    (shape (K, 3)), by the exact constant-velocity arc over each of ``substeps`` sub-intervals
    at the sub-interval's mid value (second order in dt/substeps)."""
    poses = [np.asarray(start, dtype=float)]
    h = DT / substeps
    for k in range(velocity.shape[0] - 1):
        p = poses[-1]
        for j in range(substeps):
            s = (j + 0.5) / substeps
            p = planar_pose_step(p, (1 - s) * velocity[k] + s * velocity[k + 1], h)
        poses.append(p)
    return np.array(poses)


def _state_of(model: PlatformModel, nu: np.ndarray) -> np.ndarray:
    """A model state (q̇, i) whose body velocity is ν (n = 3: φ = K·ν; n >= 4: q̇ = ν)."""
    q = model.speed_matrix @ nu if model.n_wheels == 3 else nu
    return np.concatenate([q, np.full(model.n_wheels, 0.3)])


def _measurement(model: PlatformModel, nu: np.ndarray) -> Measurement:
    """Motor speeds φ = K·ν and currents of 0.3 A on every wheel."""
    return Measurement.from_readings(model.speed_matrix @ nu, np.full(model.n_wheels, 0.3))


def _pose_defect(params, delta: float, stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """The QP's pose rows evaluated on an exact trajectory: a robot started off the reference
    by δ·(1, −0.6, 0.8) [m, m, rad] and moving at the reference velocity plus δ·(…) [m/s, rad/s].
    ``stride``: the pose error kept every ``stride`` nodes (LMPCConfig.pose_node_stride), a
    stage row then spans up to ``stride`` intervals.

    Returns (defect of every stage row (M, 3) [m, m, rad], change of the exact error over each
    stage (M, 3)).
    """
    n = 10
    ctl = LinearMPC(
        LMPCConfig(
            params=params,
            track=TrackingMode.POSE,
            pose_relinearize_threshold=0.0,
            pose_node_stride=stride,
            tuning=MPCTuning(horizon=n, step_budget_s=OFFLINE_STEP_BUDGET_S),
        )
    )
    t = np.arange(n + 1) * DT
    # A reference that accelerates while it turns (the blocks vary from stage to stage).
    v_ref = np.column_stack([0.6 + 2.0 * t, 0.3 - 1.5 * t, 1.2 + 4.0 * t])
    ref_start = np.array([1.0, -2.0, 0.7])
    preview = _preview(v_ref, ref_start)
    v_robot = v_ref + delta * np.column_stack([np.full(n + 1, 1.5), 40.0 * t, -2.0 + 0 * t])
    robot = _integrate(ref_start + delta * np.array([1.0, -0.6, 0.8]), v_robot)
    exact = np.array([measured_error(p, r) for p, r in zip(robot, preview.pose, strict=True)])

    model = ctl.model
    ctl.set_pose(robot[0])
    ctl.step(0.0, _measurement(model, v_robot[0]), preview)
    lay = ctl.layout
    z = np.zeros(lay.n)
    nodes = lay.pose_nodes
    for k in range(n + 1):
        z[lay.x_cols[k]] = _state_of(model, v_robot[k])
    for j, k in enumerate(nodes):
        z[lay.e_cols[j]] = exact[k]
    residual = (lay.a_matrix() @ (z / lay.col_scale) - ctl._data.lo) / lay.row_scale
    assert residual[lay.rows_pose_init] == pytest.approx(np.zeros(3), abs=1e-15)
    return residual[lay.rows_pose_dyn], np.diff(exact[nodes], axis=0)


@pytest.mark.parametrize("stride", [1, 2, 3])
@pytest.mark.parametrize("platform", ["paper", "mecanum4"])
def test_pose_rows_match_the_exact_planar_kinematics_to_second_order(platform, stride):
    """The linearised, trapezoidal pose-error rows hold on the exact motion up to terms of
    second order in the perturbation: the defect shrinks ~4× when the perturbation is
    halved (a wrong first-order term, e.g. a sign of A_e, would leave a defect ∝ δ·dt that
    halves), and it is a small fraction of the error's own change per stage. On a coarser
    grid (stride 2: e_{k+2} from e_k and ν_k..ν_{k+2}; stride 3 at N = 10: a first stage of
    one interval, then three) the same holds stage by stage, the bound growing with the
    stage's length."""
    params = PlatformParams() if platform == "paper" else resolve_platform("mecanum4")
    big, change = _pose_defect(params, 0.02, stride)
    small, _ = _pose_defect(params, 0.01, stride)
    worst_big, worst_small = np.abs(big).max(), np.abs(small).max()
    assert 3.3 < worst_big / worst_small < 4.7
    assert worst_big < 0.03 * np.abs(change).max()
    # Second-order size: dt·(|e_θ|·|v − v_r| + ½·e_θ²·|v|) with e_θ, |v − v_r| ~ δ, per interval.
    assert worst_big < 5 * stride * DT * 0.02**2 * (1 + 2.0)


@pytest.mark.parametrize("stride", [1, 2, 3])
def test_pose_rows_are_exact_on_the_reference(stride):
    """A robot on the reference (zero error, the reference's velocity) satisfies the rows
    exactly, whatever the reference does: the rows carry the reference's own motion."""
    defect, _ = _pose_defect(PlatformParams(), 0.0, stride)
    assert np.abs(defect).max() < 1e-12


def _case(params, *, on_reference: bool):
    model = PlatformModel(params)
    n = 25
    t = np.arange(n + 1) * DT
    v_ref = np.column_stack([0.4 + 1.0 * t, -0.2 + 0.5 * t, 0.8 - 1.0 * t])
    preview = _preview(v_ref, np.array([0.5, 0.2, -1.0]))
    pose = preview.pose[0] + (0.0 if on_reference else np.array([0.01, -0.02, 0.03]))
    return _measurement(model, np.array([0.35, -0.15, 0.9])), preview, pose


def test_nil_pose_weights_give_the_velocity_modes_input():
    """With zero position and heading weights the pose error costs nothing: the QP's optimum
    in (x, u) is the velocity mode's, whatever the pose error (both first steps are solved to
    OSQP's cold-start accuracy, 1e-6)."""
    params = PlatformParams()
    measurement, preview, pose = _case(params, on_reference=False)
    velocity = LinearMPC(LMPCConfig(params=params, tuning=OFFLINE))
    nil = TrackingWeights(position=(0.0, 0.0), heading=0.0)
    pose_ctl = LinearMPC(
        LMPCConfig(
            params=params,
            track=TrackingMode.POSE,
            tuning=MPCTuning(weights=nil, step_budget_s=OFFLINE_STEP_BUDGET_S),
        )
    )
    pose_ctl.set_pose(pose)
    u_velocity = velocity.step(0.0, measurement, preview).voltages
    u_pose = pose_ctl.step(0.0, measurement, preview).voltages
    np.testing.assert_allclose(u_pose, u_velocity, rtol=0.0, atol=2e-3)
    # ... and with the default weights the same pose error does change the input.
    weighted = LinearMPC(LMPCConfig(params=params, track=TrackingMode.POSE, tuning=OFFLINE))
    weighted.set_pose(pose)
    assert np.abs(weighted.step(0.0, measurement, preview).voltages - u_velocity).max() > 0.1


def test_planned_pose_error_starts_at_the_measured_one():
    params = PlatformParams()
    measurement, preview, pose = _case(params, on_reference=False)
    ctl = LinearMPC(LMPCConfig(params=params, track=TrackingMode.POSE, tuning=OFFLINE))
    ctl.set_pose(pose)
    ctl.step(0.0, measurement, preview)
    plan = ctl.predicted_pose_error
    assert plan.shape == (26, 3)
    np.testing.assert_allclose(plan[0], measured_error(pose, preview.pose[0]), atol=1e-6)
    # The plan brings the error back: the last node is closer than the first.
    assert np.linalg.norm(plan[-1]) < 0.5 * np.linalg.norm(plan[0])


def test_large_errors_are_limited_along_their_direction():
    """The QP is given at most 50 mm and 0.1 rad (LMPCConfig.pose_error_limit): a 0.3 m,
    0.5 rad error enters as 50 mm in the same direction and 0.1 rad; small ones unchanged."""
    e = np.array([0.18, -0.24, -0.5])
    np.testing.assert_allclose(limited(e, (0.05, 0.1)), [0.03, -0.04, -0.1], atol=1e-15)
    small = np.array([0.01, 0.02, 0.05])
    np.testing.assert_array_equal(limited(small, (0.05, 0.1)), small)
    np.testing.assert_array_equal(limited(e, None), e)
    params = PlatformParams()
    measurement, preview, _ = _case(params, on_reference=True)
    pose = preview.pose[0] + body_to_world(preview.pose[0, 2], e)
    ctl = LinearMPC(LMPCConfig(params=params, track=TrackingMode.POSE, tuning=OFFLINE))
    ctl.set_pose(pose)
    ctl.step(0.0, measurement, preview)
    np.testing.assert_allclose(ctl.predicted_pose_error[0], [0.03, -0.04, -0.1], atol=1e-6)
    for bad in ((0.05,), (0.0, 0.1), (0.05, math.nan)):
        with pytest.raises(ValueError, match="pose_error_limit"):
            LMPCConfig(pose_error_limit=bad)


def test_rigid_motion_of_the_world_and_heading_branch_change_nothing():
    """The same task turned by 2.4 rad and moved by (3, −2) m, and the pose given with θ + 2π,
    give the same voltages (the error dynamics do not depend on θ_ref; round-off only)."""
    params = PlatformParams()
    measurement, preview, pose = _case(params, on_reference=False)
    turn, shift = 2.4, np.array([3.0, -2.0])

    def moved(p: np.ndarray) -> np.ndarray:
        out = np.array(p, dtype=float)
        out[..., :2] = shift + body_to_world(np.full(out.shape[:-1], turn), out)[..., :2]
        out[..., 2] += turn
        return out

    rotated = ReferencePreview(
        preview.time_s, preview.body_velocity, preview.body_acceleration, moved(preview.pose)
    )
    volts = []
    for ref, p in (
        (preview, pose),
        (rotated, moved(pose)),
        (preview, pose + np.array([0, 0, 2 * math.pi])),
    ):
        ctl = LinearMPC(LMPCConfig(params=params, track=TrackingMode.POSE, tuning=OFFLINE))
        ctl.set_pose(p)
        volts.append(ctl.step(0.0, measurement, ref).voltages)
    np.testing.assert_allclose(volts[1], volts[0], rtol=0.0, atol=1e-6)
    np.testing.assert_allclose(volts[2], volts[0], rtol=0.0, atol=1e-6)


def test_measured_error_geometry():
    """Along the reference's heading is along-track, to its left cross-track; the distance is
    kept and the heading error wrapped into [−π, π)."""
    ref = np.array([1.0, 2.0, math.pi / 3])
    ahead = ref + np.array([0.1 * math.cos(ref[2]), 0.1 * math.sin(ref[2]), 0.0])
    left = ref + np.array([-0.1 * math.sin(ref[2]), 0.1 * math.cos(ref[2]), 0.0])
    np.testing.assert_allclose(measured_error(ahead, ref), [0.1, 0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(measured_error(left, ref), [0.0, 0.1, 0.0], atol=1e-15)
    rng = np.random.default_rng(3)
    for _ in range(50):
        p, r = rng.uniform(-5, 5, 3), rng.uniform(-5, 5, 3)
        e = measured_error(p + np.array([0, 0, 2 * math.pi * rng.integers(-3, 4)]), r)
        assert math.hypot(e[0], e[1]) == pytest.approx(math.hypot(*(p - r)[:2]), rel=1e-12)
        assert -math.pi <= e[2] < math.pi
        assert math.cos(e[2]) == pytest.approx(math.cos(p[2] - r[2]), abs=1e-12)


def test_pattern_is_fixed_and_the_workspace_built_once():
    params = PlatformParams()
    measurement, preview, pose = _case(params, on_reference=False)
    ctl = LinearMPC(
        LMPCConfig(
            params=params,
            track=TrackingMode.POSE,
            pose_relinearize_threshold=0.0,
            tuning=OFFLINE,
        )
    )
    indices, indptr = ctl.layout.a_indices.copy(), ctl.layout.a_indptr.copy()
    writes = ctl._pose_rows.write_count
    for k in range(5):
        ctl.set_pose(pose)
        shifted = ReferencePreview(
            preview.time_s,
            preview.body_velocity * (1 + 0.1 * k),
            preview.body_acceleration,
            preview.pose,
        )
        ctl.step(k * DT, measurement, shifted)
    assert ctl._pose_rows.write_count > writes
    assert ctl.setup_count == 1
    np.testing.assert_array_equal(ctl.layout.a_indices, indices)
    np.testing.assert_array_equal(ctl.layout.a_indptr, indptr)


def test_interface_errors():
    with pytest.raises(ValueError, match="track must be a TrackingMode"):
        LMPCConfig(track="pose")
    for bad in (-0.1, math.nan, math.inf):
        with pytest.raises(ValueError, match="pose_relinearize_threshold"):
            LMPCConfig(pose_relinearize_threshold=bad)
    ctl = LinearMPC(LMPCConfig(track=TrackingMode.POSE))
    assert ctl.tracks_pose
    for bad in ([0.0, 0.0], [0.0, np.nan, 0.0], "abc", [1.0, 2.0, np.inf]):
        with pytest.raises(ValueError, match="pose must be 3 finite"):
            ctl.set_pose(bad)
    measurement, preview, _ = _case(PlatformParams(), on_reference=True)
    with pytest.raises(ValueError, match="set_pose"):
        ctl.step(0.0, measurement, preview)
    ctl.set_pose([0.0, 0.0, 0.0])
    no_pose = ReferencePreview(preview.time_s, preview.body_velocity, preview.body_acceleration)
    with pytest.raises(ValueError, match="reference with poses"):
        ctl.step(0.0, measurement, no_pose)
    ctl.reset()  # forgets the pose
    with pytest.raises(ValueError, match="set_pose"):
        ctl.step(0.0, measurement, preview)
    velocity = LinearMPC(LMPCConfig())
    assert not velocity.tracks_pose
    with pytest.raises(ValueError, match="tracks the velocity"):
        velocity.set_pose([0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="does not track the pose"):
        PoseTrackingController(velocity, PoseEstimator(PlatformParams()))
    wrapped = PoseTrackingController(ctl, PoseEstimator(PlatformParams()))
    assert wrapped.name.endswith("+pose")


def test_make_controller_builds_the_pose_lmpc_behind_its_wrappers():
    """--track pose with lmpc (and the load-torque filter): the pose tracker outermost, the
    pose-tracking LMPC found along the chain; velocity tracking stays the plain LMPC."""
    from mecanum_mpc.controllers.pose_tracking import pose_taker
    from mecanum_mpc.controllers.registry import ControllerOptions, make_controller

    options = ControllerOptions(track=TrackingMode.POSE, offset_free=True)
    ctl = make_controller("lmpc", PlatformParams(), options)
    assert isinstance(ctl, PoseTrackingController)
    inner = pose_taker(ctl)
    assert isinstance(inner, LinearMPC)
    assert inner.tracks_pose
    velocity = make_controller("lmpc", PlatformParams(), ControllerOptions())
    assert isinstance(velocity, LinearMPC)
    assert not velocity.tracks_pose


@pytest.mark.slow
def test_cli_run_track_pose_with_the_lmpc(capsys):
    """``run --controller lmpc --track pose`` on the loaded paper_step ends within millimetres
    (the velocity-tracking LMPC drifts ~0.8 m on it: test_lmpc_pose_closed_loop)."""
    import re

    from mecanum_mpc.cli import main

    args = ["run", "--controller", "lmpc", "--track", "pose", "--payload", "5"]
    assert main([*args, "--load-torque", "0.3", "0.3", "0.3", "--quiet"]) == 0
    out = capsys.readouterr().out
    found = re.search(r"position drift, peak / final\s+[\d.]+ / ([\d.]+) (mm|m)\b", out)
    assert found, out
    assert float(found[1]) * (1e-3 if found[2] == "mm" else 1.0) < 5e-3


def test_the_c_export_refuses_the_pose_mode():
    """The generated C LMPC has no pose rows: a pose-tracking LMPC is refused by name."""
    from mecanum_mpc.export.lmpc import check_exportable

    with pytest.raises(ValueError, match="track POSE"):
        check_exportable(LinearMPC(LMPCConfig(track=TrackingMode.POSE)))
    check_exportable(LinearMPC(LMPCConfig()))  # velocity tracking: exportable
