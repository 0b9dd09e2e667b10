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

from mecanum_mpc.model import N_INPUTS

__all__ = ["OCPLayout", "stage_major_layout"]


@dataclass(frozen=True)
class OCPLayout:
    """Where the blocks sit in the NLP vectors (all index arrays into w or g).

    Attributes
    ----------
    horizon : N
    n_states : states per node (6, or 3 for the reduced model)
    stage_size : number of variables per stage (x_k, u_k, s_k, collocation states)
    stage_constraints : number of constraint rows per stage
    x_index : shape (N + 1, n_states)  indices of the scaled states in w
    u_index : shape (N, 3)  indices of the scaled voltages in w
    s_index : shape (N, 3)  indices of the friction slacks in w (empty in hard mode)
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
    horizon: int, n_states: int, stage_size: int, stage_constraints: int, n_slacks: int
) -> OCPLayout:
    """The stage-major layout: stage k's block starts at k·stage_size with (x_k, u_k, s_k).

    Parameters
    ----------
    horizon : N
    n_states : states per node (6, or 3 for the reduced model)
    stage_size : variables per stage, collocation states included
    stage_constraints : constraint rows per stage
    n_slacks : friction slacks per stage (3 in soft mode, 0 in hard mode)
    """
    n, nx = horizon, n_states
    base = np.arange(n + 1)[:, None] * stage_size
    x_index = base + np.arange(nx)[None, :]
    u_index = base[:n] + nx + np.arange(N_INPUTS)[None, :]
    s_index = base[:n] + nx + N_INPUTS + np.arange(n_slacks)[None, :]
    return OCPLayout(n, nx, stage_size, stage_constraints, x_index, u_index, s_index)
