"""When and where the linearised MPC re-linearises its prediction model.

:class:`Linearizer` decides, every step, whether the QP's prediction rows (A_d, B_d and the
friction rows in A, :meth:`~mecanum_mpc.controllers.lmpc.qp_data.LMPCQPData.linearize`) are
rewritten and at which states:

- :attr:`~mecanum_mpc.controllers.lmpc.config.LinearizationMode.OPERATING_POINT`: the whole
  horizon at the measured speeds, only when the body velocity has moved more than
  ``relinearize_threshold`` (any component, [m/s, m/s, rad/s]) since the last linearisation.
- :attr:`~mecanum_mpc.controllers.lmpc.config.LinearizationMode.LTV`: stage by stage along the
  previous plan's states, shifted by one step (node 0 the measurement), every step; at the
  operating point while there is no plan.

A model whose Jacobians do not depend on the speeds (no gyroscopic term, friction rows without
speed terms) is never re-linearised: its rows at rest are exact.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from mecanum_mpc.controllers.lmpc.config import LinearizationMode
from mecanum_mpc.controllers.lmpc.qp_data import LMPCQPData

FloatArray = NDArray[np.float64]

__all__ = ["Linearizer"]


class Linearizer:
    """The re-linearisation policy of the linearised MPC (module docstring).

    Parameters
    ----------
    data : the QP's data buffers (their ``linearize`` writes the rows)
    mode : where to linearise
    speed_map : shape (3, 3)  body velocity ν of the speed coordinates q̇
    threshold : OPERATING_POINT: re-linearise when ν moved more than this  [m/s, m/s, rad/s]
    exact : discretise with the matrix exponential instead of the series
    varying : whether the rows depend on the speeds at all

    Attributes
    ----------
    count : linearisations since ``reset``
    points : shape (N+1, nx)  the states the current rows were linearised at
    """

    def __init__(
        self,
        data: LMPCQPData,
        mode: LinearizationMode,
        speed_map: FloatArray,
        threshold: float,
        *,
        exact: bool,
        varying: bool,
    ) -> None:
        self._data, self._mode, self._speed_map = data, mode, speed_map
        self._threshold, self._exact, self.varying = threshold, exact, varying
        self.horizon, self.nx = data.horizon, data.nx
        self.points = np.zeros((self.horizon + 1, self.nx))  # the data are built at rest
        self.reset()

    def reset(self) -> None:
        """Forget the last operating point (the next step linearises) and the count."""
        self.count = 0
        self._phi_lin: FloatArray | None = None
        self._held = False

    def hold(self) -> None:
        """Keep the rows the QP holds at the next :meth:`update` (once): they were written for
        that step in advance, by ``LinearMPC.prepare_next`` at the state it predicted."""
        self._held = True

    @property
    def held(self) -> bool:
        """Whether the next :meth:`update` keeps the rows (:meth:`hold`)."""
        return self._held

    def release(self) -> None:
        """Undo :meth:`hold` (the advance it was for is void)."""
        self._held = False

    def invalidate(self) -> None:
        """Force a fresh linearisation next step (this step's data were not finite)."""
        self._phi_lin = None
        self._held = False

    def update(self, x0: FloatArray, x_pred: FloatArray | None) -> bool:
        """Refresh the prediction rows in A for the measured state ``x0`` (nx,) and the last
        plan's states ``x_pred`` (N+1, nx) or None; True when A's values changed. After
        :meth:`hold` the rows are kept once (False), whatever ``x0``."""
        if self._held:
            self._held = False
            return False
        if not self.varying:
            if self._phi_lin is None:
                self._phi_lin = x0[:3].copy()
            return False
        N = self.horizon
        if self._mode is LinearizationMode.LTV and x_pred is not None:
            points = np.empty((N + 1, self.nx))
            points[:N] = x_pred[1:]
            points[N] = x_pred[N]
            points[0] = x0
            self._write(points, uniform=None)
            return True
        if self._phi_lin is not None:
            moved = self._speed_map @ (x0[:3] - self._phi_lin)
            if abs(moved).max() <= self._threshold:
                return False
        self._phi_lin = x0[:3].copy()
        points = np.zeros((N + 1, self.nx))
        points[:, :3] = x0[:3]
        self._write(points, uniform=True)
        return True

    def _write(self, points: FloatArray, *, uniform: bool | None) -> None:
        """Write the QP data linearised at ``points`` (N+1, nx) (:meth:`LMPCQPData.linearize`);
        ``uniform``: all rows equal (checked when None)."""
        self.points = points  # diagnostics: where the current QP was built
        self._data.linearize(points, exact=self._exact, uniform=uniform)
        self.count += 1
