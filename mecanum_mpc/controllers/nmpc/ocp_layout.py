"""Where the blocks of the tracking OCP sit in the NLP's variable and constraint vectors.

The variable vector of :class:`~mecanum_mpc.controllers.nmpc.transcription.TrackingOCP` is
stage-major: stage k = (x_k, u_k, s_k[, collocation states]), then x_N; the constraint vector
is the initial condition followed by uniform stage blocks. That layout makes the shift of a
previous solution (warm start) a slice.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["OCPLayout", "stage_major_layout"]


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
