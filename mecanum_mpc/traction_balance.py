"""The traction estimator's per-interval torque balance (:mod:`mecanum_mpc.traction`), built
once from the model, and the buffered call that evaluates it on the per-step path."""

from __future__ import annotations

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from mecanum_mpc.model import Coordinates, PlatformModel

__all__ = ["BufferedCall", "interval_balance"]

FloatArray = NDArray[np.float64]


def interval_balance(model: PlatformModel) -> ca.Function:
    """(φ̄, u, Δi/dt, φ̇_meas, w) -> (F_rigid, F̂, N) over an interval: the mean current
    ī = i_qs(φ̄, u) − (L_A/R_A)·Δi/dt (eq. 18, the model's quasi-steady current), then the
    rolling model's force at the mean state (φ̄, ī), the force of each wheel's own torque
    balance at the measured acceleration, and the loads."""
    n = model.n_wheels
    phi, u, di_dt = ca.SX.sym("phi", n), ca.SX.sym("u", n), ca.SX.sym("di_dt", n)
    phi_dot, w = ca.SX.sym("phi_dot", n), ca.SX.sym("w", n)
    c = model.motor_constants
    tau_e = ca.DM(np.broadcast_to(c.inductance_h / np.asarray(c.resistance_ohm), (n,)).copy())
    cur = model.quasi_steady_current(phi, u) - tau_e * di_dt
    if model.coordinates is Coordinates.MOTOR_SPEEDS:
        qdot = phi
    else:
        qdot = ca.DM(np.linalg.pinv(model.speed_matrix)) @ phi
    x = ca.vertcat(qdot, cur)
    torque = model.motor_torque(x, w)
    j_u = ca.DM(np.broadcast_to(c.drive_inertia_kgm2, (n,)).copy())
    measured = (torque - j_u * phi_dot) / ca.DM(model.contact_levers)
    return ca.Function(
        "traction_balance",
        [phi, u, di_dt, phi_dot, w],
        [model.contact_force(x, w), measured, model.normal_loads_of_state(x, w)],
    )


class BufferedCall:
    """A CasADi Function of n-vectors called through preallocated buffers (no DM conversion:
    about 10 times cheaper per call than ``Function.__call__`` for these small functions)."""

    def __init__(self, function: ca.Function, n: int) -> None:
        self.function = function
        self._args = [np.zeros(n) for _ in range(function.n_in())]
        self._res = [np.zeros(n) for _ in range(function.n_out())]
        self._buffer, self._eval = function.buffer()
        for k, arr in enumerate(self._args):
            self._buffer.set_arg(k, memoryview(arr))
        for k, arr in enumerate(self._res):
            self._buffer.set_res(k, memoryview(arr))

    def __call__(self, *args: NDArray) -> tuple[FloatArray, ...]:
        for buffer, value in zip(self._args, args, strict=True):
            buffer[:] = value
        self._eval()
        return tuple(r.copy() for r in self._res)
