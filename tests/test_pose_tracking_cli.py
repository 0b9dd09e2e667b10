"""``--track pose|velocity`` and ``ControllerOptions.track`` (issue 14)."""

from __future__ import annotations

import re

import numpy as np
import pytest

from mecanum_mpc.controllers.nmpc import NonlinearMPC
from mecanum_mpc.controllers.pose_tracking import PoseTrackingController, pose_taker
from mecanum_mpc.controllers.registry import ControllerOptions, make_controller
from mecanum_mpc.controllers.tuning import TrackingMode
from mecanum_mpc.params import PlatformParams


@pytest.mark.parametrize("kind", ["pi"])
def test_track_pose_refused_for_controllers_without_a_pose_mode(kind, capsys):
    from mecanum_mpc.cli import main

    status = main(["run", "--controller", kind, "--track", "pose", "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2
    assert len(err) == 1
    assert "nmpc and nmpc-rti" in err[0]
    assert kind in err[0]


def test_unknown_track_is_an_argument_error(capsys):
    from mecanum_mpc.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["run", "--track", "position"])
    assert exc.value.code == 2
    assert "choose velocity, pose" in capsys.readouterr().err


def test_options_track_validated():
    with pytest.raises(ValueError, match="track must be a TrackingMode"):
        ControllerOptions(track="pose")


def test_make_controller_pose_wraps_outermost_and_reaches_the_nmpc():
    options = ControllerOptions(track=TrackingMode.POSE, offset_free=True)
    ctl = make_controller("nmpc-rti", PlatformParams(), options)
    assert isinstance(ctl, PoseTrackingController)
    inner = pose_taker(ctl)
    assert isinstance(inner, NonlinearMPC)
    assert inner.tracks_pose
    inner.set_pose([1.0, 2.0, 3.0])
    velocity = make_controller("nmpc-rti", PlatformParams(), ControllerOptions())
    assert isinstance(velocity, NonlinearMPC)
    assert not velocity.tracks_pose


@pytest.mark.slow
def test_run_track_pose_removes_the_drift(capsys):
    """The CLI's pose-tracking run of the loaded paper_step ends within millimetres, the
    velocity-tracking one drifts (tests/test_pose_tracking_closed_loop.py: ~0.8 m)."""
    from mecanum_mpc.cli import main

    args = ["run", "--controller", "nmpc-rti", "--payload", "5", "--load-torque", "0.3", "0.3"]
    args += ["0.3", "--quiet"]
    drift = {}
    for track in ("velocity", "pose"):
        assert main([*args, "--track", track]) == 0
        out = capsys.readouterr().out
        found = re.search(r"position drift, peak / final\s+[\d.]+ / ([\d.]+) (mm|m)\b", out)
        assert found, out
        drift[track] = float(found[1]) * (1e-3 if found[2] == "mm" else 1.0)
    assert drift["velocity"] > 0.5
    assert drift["pose"] < 5e-3
    assert np.isfinite(list(drift.values())).all()


def test_sweep_grid_track():
    from mecanum_mpc.controllers.registry import ControllerKind
    from mecanum_mpc.sweep import SweepGrid, controller_label

    with pytest.raises(ValueError, match="not pi"):
        SweepGrid(controllers=(ControllerKind.NMPC_RTI, ControllerKind.PI), track=TrackingMode.POSE)
    grid = SweepGrid(controllers=(ControllerKind.NMPC_RTI,), track=TrackingMode.POSE)
    (case,) = grid.cases()
    assert case.options.track is TrackingMode.POSE
    assert controller_label(case) == "nmpc-rti+pose"


def test_bench_and_sweep_take_track(capsys):
    from mecanum_mpc.cli import main

    for command in ("bench", "sweep"):
        with pytest.raises(SystemExit):
            main([command, "--help"])
        assert "--track" in capsys.readouterr().out
