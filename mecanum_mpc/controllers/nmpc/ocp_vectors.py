"""The tracking OCP's per-step numeric side: pack p, guess w, shift a solution, read a plan.

No symbolic work: plain NumPy on the vectors of the NLP that
:class:`~mecanum_mpc.controllers.nmpc.transcription.TrackingOCP` built once (its variable
vector w, stage-major in the layout :class:`~mecanum_mpc.controllers.nmpc.ocp_layout.OCPLayout`
describes, and its parameter vector p, whose blocks its class docstring lists).

:class:`OCPVectors` is a base of :class:`~mecanum_mpc.controllers.nmpc.transcription.TrackingOCP`
and reads what its constructor sets; it is not meant to be used alone.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from mecanum_mpc.controllers.discretization import BufferedFunction, Discretization
from mecanum_mpc.controllers.nmpc.ocp_layout import (
    OCPLayout,
    shift_constraints_dual,
    shift_primal,
    shift_variables_dual,
)
from mecanum_mpc.motor import quasi_steady_current

if TYPE_CHECKING:
    import casadi as ca

    from mecanum_mpc.controllers.nmpc.friction import FrictionRows
    from mecanum_mpc.model import PlatformModel

__all__ = ["OCPVectors"]

FloatArray = NDArray[np.float64]


class OCPVectors:
    """Packing, initial guess, warm-start shifts and the plan's read-out of a tracking OCP.

    Reads the OCP's model, discretisation and Radau degree, its sizes (``n_inputs``; ``nx``
    states per node, ``n_full`` of the full model), scales (``x_scale``, ``u_scale``), the
    p-block ``pose_ref_slice`` with ``pose``, its friction rows (``friction``, for the nominal
    μ), its ``layout``, K (``_k``, ``None`` for the paper robot's φ coordinates) and its
    compiled effort function (``_effort_eval``).
    """

    model: PlatformModel
    discretization: Discretization
    degree: int
    n_inputs: int
    nx: int
    n_full: int
    x_scale: FloatArray
    u_scale: FloatArray
    pose: bool
    pose_ref_slice: slice
    friction: FrictionRows
    layout: OCPLayout
    _k: ca.DM | None
    _effort_eval: BufferedFunction

    def parameters(
        self,
        x0: FloatArray,
        v_ref: FloatArray,
        a_ref: FloatArray,
        u_prev: FloatArray,
        load_torque: FloatArray | None = None,
        traction: FloatArray | None = None,
        pose_ref: FloatArray | None = None,
    ) -> FloatArray:
        """Pack p.

        Parameters
        ----------
        x0 : shape (3 + n,)  measured state in the model's coordinates  [rad/s or m/s, A]
        v_ref : shape (N + 1, 3)  reference body velocity, rows k = 0..N  [m/s, m/s, rad/s]
        a_ref : shape (N, 3)  its derivative, rows k = 0..N−1  [m/s², m/s², rad/s²]
        u_prev : shape (n,)  last applied voltages  [V]
        load_torque : shape (n,)  M_w held over the horizon  [N·m], default zero
        traction : shape (n,)  μ assumed under each wheel  [-], default the platform's μ
        pose_ref : shape (N + 1, 3)  reference world poses (X, Y, θ), rows k = 0..N, θ on the
            branch of x0's heading  [m, m, rad]; pose tracking only (then x0 ends with the
            pose, shape (3 + n + 3,)), default all zero
        """
        n = self.n_inputs
        load = np.zeros(n) if load_torque is None else np.ravel(load_torque)
        mu = np.full(n, self.friction.mu_nominal) if traction is None else np.ravel(traction)
        parts = [np.ravel(x0), np.ravel(v_ref), np.ravel(a_ref), np.ravel(u_prev), load, mu]
        if self.pose:
            size = self.pose_ref_slice.stop - self.pose_ref_slice.start
            parts.append(np.zeros(size) if pose_ref is None else np.ravel(pose_ref))
        elif pose_ref is not None:
            raise ValueError("pose_ref needs a pose-tracking OCP (pose=True)")
        return np.concatenate(parts)

    def initial_guess(self, x0: FloatArray, u: FloatArray) -> FloatArray:
        """w with every state (and collocation state) at x0 and every input at u, no slack."""
        lay, nx = self.layout, self.nx
        w = np.zeros(lay.n_w)
        xs = np.asarray(x0, dtype=float) / self.x_scale
        stage = np.zeros(lay.stage_size)
        stage[:nx] = xs[:nx]
        stage[nx : nx + self.n_inputs] = np.asarray(u, dtype=float) / self.u_scale
        if self.discretization is Discretization.COLLOCATION:
            stage[lay.stage_size - self.n_full * self.degree :] = np.tile(xs, self.degree)
        w[: lay.horizon * lay.stage_size] = np.tile(stage, lay.horizon)
        w[-nx:] = xs[:nx]
        return w

    def shift_primal(self, w: FloatArray) -> FloatArray:
        """Move a solution one stage ahead; the last stage repeats (x_N held, u_{N−1} held)."""
        collocation = self.discretization is Discretization.COLLOCATION
        return shift_primal(self.layout, w, self.n_full * self.degree if collocation else 0)

    def shift_variables_dual(self, lam_w: FloatArray) -> FloatArray:
        """Shift bound multipliers like the primal, the last stage repeated."""
        return shift_variables_dual(self.layout, lam_w)

    def shift_constraints_dual(self, lam_g: FloatArray) -> FloatArray:
        """Shift constraint multipliers by one stage block; the initial-condition rows stay."""
        return shift_constraints_dual(self.layout, lam_g)

    def states(self, w: FloatArray, x0: FloatArray | None = None) -> FloatArray:
        """Predicted states x_0..x_N, shape (N + 1, 3 + n)  [rad/s or m/s, A].

        For the reduced model the currents are the quasi-steady ones of the voltage applied
        from each node (of u_{N−1} at x_N), and row 0 takes the measured ``x0`` when given.
        """
        x = w[self.layout.x_index] * self.x_scale[: self.nx]
        if self.nx == self.n_full:
            return x
        u = self.inputs(w)
        u_node = np.vstack([u, u[-1:]])
        phi = x if self._k is None else x @ self.model.speed_matrix.T
        current = quasi_steady_current(self.model.platform, phi, u_node)
        full = np.hstack([x, current])
        if x0 is not None:
            full[0] = x0
        return full

    def inputs(self, w: FloatArray) -> FloatArray:
        """Planned voltages u_0..u_{N−1}, shape (N, n)  [V]."""
        return w[self.layout.u_index] * self.u_scale

    def peak_efforts(self, w: FloatArray, p: FloatArray) -> FloatArray:
        """Constrained friction efforts per interval, the larger-magnitude end, shape (N, n)
        (F_i/(μ_i·N_i) at the assumed traction μ_i)."""
        flat = self._effort_eval(w, p)[0]
        e = flat.reshape(-1, self.layout.horizon).T  # CasADi stores column-major
        n = self.n_inputs
        if e.shape[1] == n:
            return e
        a, b = e[:, :n], e[:, n:]
        return np.where(np.abs(a) >= np.abs(b), a, b)
