"""The nonlinear MPC's pose input: the robot's pose and the reference headings' branch.

:class:`PoseInput` holds the world pose (X, Y, θ) given by ``NonlinearMPC.set_pose`` for the
next step and turns it, with the preview's poses, into the pose OCP's initial state and
reference rows. Headings are angles on any branch: the reference headings are unwrapped along
the preview and kept on last step's branch (the warm start's headings are on it), and the
robot's heading is moved onto the reference's branch, so that θ − θ_ref is the wrapped heading
error (:mod:`~mecanum_mpc.controllers.nmpc.pose_state`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from mecanum_mpc.controllers.nmpc.pose_state import unwrap_onto
from mecanum_mpc.signals import ReferencePreview

FloatArray = NDArray[np.float64]

__all__ = ["PoseInput"]


class PoseInput:
    """The pose held for the next step of a pose-tracking NMPC (module docstring).

    Parameters
    ----------
    horizon : N, the OCP's reference rows are 0..N
    name : the controller's label, for error messages

    Attributes
    ----------
    pose : shape (3,)  [m, m, rad]  the robot's world pose for the next step, or None
    ref_heading : θ_ref of last step's preview row 0 on its branch  [rad], or None
    """

    def __init__(self, horizon: int, name: str) -> None:
        self.horizon, self.name = horizon, name
        self.reset()

    def reset(self) -> None:
        """Forget the pose and the headings' branch."""
        self.pose: FloatArray | None = None
        self.ref_heading: float | None = None

    def augment(self, x0: FloatArray, preview: ReferencePreview) -> tuple[FloatArray, FloatArray]:
        """(x0 with the pose appended, reference poses of rows 0..N) for the pose OCP.

        Raises ``ValueError`` without a pose (``set_pose``) or without the preview's poses.
        """
        if self.pose is None:
            raise ValueError(f"{self.name} tracks the pose: call set_pose before every step")
        if preview.pose is None:
            raise ValueError("pose tracking needs a reference with poses (ReferencePreview.pose)")
        ref = preview.pose[: self.horizon + 1].copy()
        ref[:, 2] = np.unwrap(ref[:, 2])
        if self.ref_heading is not None:
            # Stay on last step's branch: the warm start's headings are on it.
            turns = np.round((self.ref_heading - ref[0, 2]) / (2.0 * np.pi))
            ref[:, 2] += 2.0 * np.pi * turns
        self.ref_heading = float(ref[0, 2])
        pose = self.pose.copy()
        pose[2] = unwrap_onto(pose[2], ref[0, 2])
        return np.concatenate([x0, pose]), ref
