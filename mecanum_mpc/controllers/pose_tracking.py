"""Pose tracking: a pose-tracking MPC fed by the pose estimator, as one controller.

:class:`PoseTrackingController` is itself a :class:`~mecanum_mpc.controllers.base.Controller`.
Each step it updates a :class:`~mecanum_mpc.pose_estimator.PoseEstimator` with the raw
measurement (wheel odometry, and the localisation fix when one arrived,
``Measurement.pose``; with no localisation sensor, odometry alone), hands the estimated pose to
the pose-tracking controller (``set_pose``), then lets the wrapped controller act.

Composition. The wrapper is the outermost layer: the estimator needs the raw measurement, with
its fixes, which the load-torque filter (:class:`~mecanum_mpc.controllers.offset_free.
OffsetFreeController`) does not pass on. The controller that takes the pose is found along the
wrapped chain (each wrapper's ``controller`` attribute): the first with ``set_pose``.

Start. ``reset`` resets the wrapped controller, and the estimator on the next step at the
reference's initial pose (``preview.pose[0]`` of the first step, at that step's time): the
robot is taken to start where its task starts.

Preparation (issue 11). :meth:`PoseTrackingController.prepare`, called after ``reset`` before
the clock starts (``run_closed_loop``), does step 0's pose estimate as step 0 will (the
estimator restarted at ``preview.pose[0]`` at the preview's first time, updated with the
expected sample and its fix), hands that pose on with ``set_pose``, then forwards the inner
``prepare``; step 0 restarts the estimator and repeats the same update, so it meets the
prepared problem. ``prepare_next`` is *not* forwarded: both MPCs' advance refuses pose
tracking (the pose of the next sample is not predicted there; ``LinearMPC.prepare_next``,
``NonlinearMPC.prepare_next`` return None), so the wrapper has no ``prepare_next`` and with
``advance=True`` its steps are plain ones.
"""

from __future__ import annotations

import time

import numpy as np
from numpy.typing import NDArray

from mecanum_mpc.controllers.base import Controller, ControlResult
from mecanum_mpc.pose_estimator import PoseEstimate, PoseEstimator
from mecanum_mpc.signals import Measurement, ReferencePreview

__all__ = ["PoseTrackingController", "pose_taker"]


def pose_taker(controller: Controller) -> Controller | None:
    """The first controller along the ``controller`` chain of wrappers with ``set_pose``."""
    current: object | None = controller
    seen: set[int] = set()
    while current is not None and id(current) not in seen:
        seen.add(id(current))
        if callable(getattr(current, "set_pose", None)):
            return current  # type: ignore[return-value]
        current = getattr(current, "controller", None)
    return None


class PoseTrackingController:
    """``controller`` given the pose estimated by ``pose_estimator`` (module docstring).

    Parameters
    ----------
    controller : a pose-tracking controller (``set_pose``), possibly behind wrappers
    pose_estimator : the EKF of odometry and localisation fixes, on the controller's platform

    Attributes
    ----------
    last_estimate : the pose estimate of the last step (None before the first)

    Raises
    ------
    ValueError : nothing along ``controller``'s chain takes a pose, or the estimator has
        another number of wheels
    """

    def __init__(self, controller: Controller, pose_estimator: PoseEstimator) -> None:
        if not isinstance(pose_estimator, PoseEstimator):
            raise ValueError(f"pose_estimator must be a PoseEstimator, got {pose_estimator!r}")
        target = pose_taker(controller)
        if target is None or not getattr(target, "tracks_pose", True):
            name = getattr(controller, "name", type(controller).__name__)
            raise ValueError(
                f"{name} does not track the pose (no set_pose along its chain, or its "
                "track is VELOCITY): build the MPC with track=TrackingMode.POSE (LMPCConfig, "
                "NMPCConfig)"
            )
        wheels = getattr(target, "n_wheels", pose_estimator.n_wheels)
        if wheels != pose_estimator.n_wheels:
            raise ValueError(
                f"pose estimator has {pose_estimator.n_wheels} wheels, the controller {wheels}"
            )
        self.controller = controller
        self.pose_estimator = pose_estimator
        self._target = target
        self.sample_time_s = controller.sample_time_s
        self.horizon = controller.horizon
        self.name = f"{getattr(controller, 'name', type(controller).__name__)}+pose"
        self.reset()

    def reset(self) -> None:
        """Reset the wrapped controller; the estimator restarts at the next step's reference
        pose (module docstring)."""
        self.controller.reset()
        self._started = False
        self.last_estimate: PoseEstimate | None = None

    @property
    def fallback_count(self) -> int:
        """The wrapped controller's fallbacks since ``reset``."""
        return int(getattr(self.controller, "fallback_count", 0))

    def step(
        self, time_s: float, measurement: Measurement, preview: ReferencePreview
    ) -> ControlResult:
        """Estimate the pose, hand it on, then step the wrapped controller."""
        start = time.perf_counter()
        if not isinstance(measurement, Measurement):
            raise ValueError(
                f"measurement must be a Measurement (odometry and fixes), got {measurement!r}"
            )
        if not self._started:
            self._restart(time_s, preview)
            self._started = True
        estimate = self.pose_estimator.update(time_s, measurement)
        self.last_estimate = estimate
        self._target.set_pose(estimate.pose)
        result = self.controller.step(time_s, measurement, preview)
        # The step time includes the estimator's update.
        return _with_step_time(result, max(result.step_time_s, time.perf_counter() - start))

    def prepare(
        self, preview: ReferencePreview, measurement: Measurement | NDArray | None = None
    ) -> ControlResult | None:
        """Prepare the wrapped controller's step 0 at the pose step 0 will estimate.

        For the step right after ``reset`` (module docstring): the estimator is restarted at
        the preview's first pose and time and updated with ``measurement`` (its fix included),
        that pose set on the pose-tracking controller, then the wrapped ``prepare`` runs.
        Step 0 restarts the estimator as without preparation (``last_estimate`` stays None).

        Parameters
        ----------
        preview : the reference rows 0..N of step 0, with its poses
        measurement : the expected step-0 sample, a :class:`Measurement` or its channels
            (φ, i), shape (2n,)  [rad/s, A]; None: at rest

        Returns
        -------
        The wrapped ``prepare``'s result, or None when the wrapped controller has none

        Raises
        ------
        ValueError : a preview without poses, a measurement of the wrong type or shape
        """
        inner = getattr(self.controller, "prepare", None)
        if inner is None:
            return None
        sample = self._expected_sample(measurement)
        t0 = float(preview.time_s[0])
        self._restart(t0, preview)
        self._target.set_pose(self.pose_estimator.update(t0, sample).pose)
        return inner(preview, measurement)

    def _restart(self, time_s: float, preview: ReferencePreview) -> None:
        """The estimator restarted at the reference's first pose (module docstring)."""
        if preview.pose is None:
            raise ValueError("pose tracking needs a reference with poses (ReferencePreview.pose)")
        self.pose_estimator.reset(preview.pose[0], time_s=time_s)

    def _expected_sample(self, measurement: Measurement | NDArray | None) -> Measurement:
        """``measurement`` as a Measurement of the estimator's platform (None: at rest)."""
        if isinstance(measurement, Measurement):
            return measurement
        n = self.pose_estimator.n_wheels
        x = np.zeros(2 * n) if measurement is None else np.asarray(measurement, dtype=float)
        if x.shape != (2 * n,):
            raise ValueError(
                f"measurement must be a Measurement or {2 * n} channels (φ, i), got shape {x.shape}"
            )
        return Measurement(motor_speeds=x[:n], currents=x[n:])


def _with_step_time(result: ControlResult, step_time_s: float) -> ControlResult:
    """``result`` with another step time, its other fields shared as they are.

    Not ``dataclasses.replace``: that reads every field, so it would evaluate a
    :class:`~mecanum_mpc.controllers.base.DeferredEffortResult`'s friction effort (a
    diagnostic, 15–35 µs) inside the timed step. The copy keeps it deferred.
    """
    out = object.__new__(type(result))
    out.__dict__.update(result.__dict__)
    out.__dict__["step_time_s"] = float(step_time_s)
    return out
