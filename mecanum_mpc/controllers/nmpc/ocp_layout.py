"""Where the blocks of the tracking OCP sit in the NLP's variable and constraint vectors.

The variable vector of :class:`~mecanum_mpc.controllers.nmpc.transcription.TrackingOCP` is
stage-major: stage k = (x_k, u_k, s_k[, collocation states]), then x_N; the constraint vector
is the initial condition followed by uniform stage blocks. That layout makes the shift of a
previous solution (warm start) a slice. The variables are scaled (:func:`variable_scales`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mecanum_mpc.model import Coordinates, PlatformModel

__all__ = [
    "OCPLayout",
    "shift_constraints_dual",
    "shift_primal",
    "shift_variables_dual",
    "stage_major_layout",
    "variable_scales",
]


@dataclass(frozen=True)
class OCPLayout:
    """Where the blocks sit in the NLP vectors (all index arrays into w or g).

    Attributes
    ----------
    horizon : N
    n_states : states per node (the model's 3 + n, or 3 for the reduced model)
    stage_size : number of variables per stage (x_k, u_k, s_k, collocation states)
    stage_constraints : number of constraint rows per stage
    x_index : shape (N + 1, n_states)  indices of the scaled states in w
    u_index : shape (N, n)  indices of the scaled voltages in w (n wheels)
    s_index : shape (N, n)  indices of the friction slacks in w (empty in hard mode)
    """

    horizon: int
    n_states: int
    stage_size: int
    stage_constraints: int
    x_index: NDArray[np.int64]
    u_index: NDArray[np.int64]
    s_index: NDArray[np.int64]

    @property
    def n_w(self) -> int:
        """Number of NLP variables."""
        return self.horizon * self.stage_size + self.n_states

    @property
    def n_g(self) -> int:
        """Number of constraint rows (initial condition + stages)."""
        return self.n_states + self.horizon * self.stage_constraints


def stage_major_layout(
    horizon: int,
    n_states: int,
    stage_size: int,
    stage_constraints: int,
    n_slacks: int,
    n_inputs: int = 3,
) -> OCPLayout:
    """The stage-major layout: stage k's block starts at k·stage_size with (x_k, u_k, s_k).

    Parameters
    ----------
    horizon : N
    n_states : states per node (the model's 3 + n, or 3 for the reduced model)
    stage_size : variables per stage, collocation states included
    stage_constraints : constraint rows per stage
    n_slacks : friction slacks per stage (n in soft mode, 0 in hard mode)
    n_inputs : voltages per stage, n (3 for the paper's robot)
    """
    n, nx = horizon, n_states
    base = np.arange(n + 1)[:, None] * stage_size
    x_index = base + np.arange(nx)[None, :]
    u_index = base[:n] + nx + np.arange(n_inputs)[None, :]
    s_index = base[:n] + nx + n_inputs + np.arange(n_slacks)[None, :]
    return OCPLayout(n, nx, stage_size, stage_constraints, x_index, u_index, s_index)


def shift_primal(layout: OCPLayout, w: NDArray, n_collocation: int = 0) -> NDArray:
    """Move a solution one stage ahead; the last stage repeats (x_N held, u_{N−1} held).

    ``n_collocation``: collocation states at the end of each stage (direct collocation), set
    to copies of x_N in the repeated stage.
    """
    lay, nx = layout, layout.n_states
    m = lay.stage_size
    out = np.empty_like(w)
    out[: (lay.horizon - 1) * m] = w[m : lay.horizon * m]
    last = w[(lay.horizon - 1) * m : lay.horizon * m].copy()
    last[:nx] = w[-nx:]
    if n_collocation:
        last[m - n_collocation :] = np.tile(w[-nx:], n_collocation // nx)
    out[(lay.horizon - 1) * m : lay.horizon * m] = last
    out[-nx:] = w[-nx:]
    return out


def shift_variables_dual(layout: OCPLayout, lam_w: NDArray) -> NDArray:
    """Shift bound multipliers like the primal, the last stage repeated."""
    m = layout.stage_size
    out = np.empty_like(lam_w)
    out[: (layout.horizon - 1) * m] = lam_w[m : layout.horizon * m]
    out[(layout.horizon - 1) * m :] = lam_w[(layout.horizon - 1) * m :]
    return out


def shift_constraints_dual(layout: OCPLayout, lam_g: NDArray) -> NDArray:
    """Shift constraint multipliers by one stage block; the initial-condition rows stay."""
    nx, m = layout.n_states, layout.stage_constraints
    out = np.empty_like(lam_g)
    out[:nx] = lam_g[:nx]
    body = lam_g[nx:]
    out[nx : nx + (layout.horizon - 1) * m] = body[m:]
    out[nx + (layout.horizon - 1) * m :] = body[(layout.horizon - 1) * m :]
    return out


def variable_scales(model: PlatformModel) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Scales of the state (q̇, i) and the voltages in w, shapes (3 + n,), (n,): w holds SI
    values divided by them, so that IPOPT and OSQP see O(1) numbers.

    Motor speeds by the no-load speed U_max·k_n, body velocity component j by the smallest
    U_max·k_n,i/|K_ij| (where its first wheel reaches no-load speed), currents by the stall
    current U_max/R_A, voltages by U_max.
    """
    n, u_max = model.n_wheels, model.supply_voltage_v
    c = model.motor_constants
    k_n = np.broadcast_to(np.asarray(c.speed_constant_rad_per_vs, dtype=float), (n,))
    r_a = np.broadcast_to(np.asarray(c.resistance_ohm, dtype=float), (n,))
    if model.coordinates is Coordinates.MOTOR_SPEEDS:
        speed = u_max * k_n
    else:
        K = np.abs(model.speed_matrix)
        with np.errstate(divide="ignore"):
            speed = np.min((u_max * k_n)[:, None] / K, axis=0)
    return np.r_[speed, u_max / r_a], np.full(n, u_max)
