"""The NMPC's friction rows and input weighting for any platform (n wheels, any CG height).

Friction rows. Each interval end contributes one block of rows per wheel, written in the
quasi-steady current of the interval's voltage (see
:mod:`~mecanum_mpc.controllers.nmpc.transcription` for why both ends bound the interval), with
μ_i the friction coefficient assumed under wheel i (``NonlinearMPC.set_traction``; the
platform's μ by default) and b the bound of :class:`ConstraintSettings` (1, or 1 − margin):

- **Equal loads** (CG at floor height and wheels centred on it: the paper's robot, any
  ``LoadDistribution.uniform``): the effort rows of the paper robot's NMPC, unchanged,
  −b <= e_i·μ/μ_i <= b with e = ``model.friction_effort_quasi_steady`` (F/(μ·m·g/n), eq. 35).
  At the platform's own μ the factor μ/μ_i is exactly 1.0, so the paper robot's numbers are
  bit for bit today's.
- **Load transfer** (CG height > 0): |F_i| <= b·μ_i·N_i(a) as two linear inequalities and
  N_i >= 0, from ``model.friction_bound_quasi_steady`` (evaluated at μ = 0, where its rows are
  F and −N), each divided by μ_i·N_i,0 (the load at rest) so that the rows and their slack are
  in effort units: q_i − b·ℓ_i <= s_i, q_i + b·ℓ_i >= −s_i and ℓ_i >= 0, with q = F/(μ_i·N_0)
  and ℓ = N/N_0. At rest (N = N_0) the first two are the effort rows above. The lift row is
  hard, without the slack: at zero slack the two friction rows imply it (their sum is
  N >= 0), the presets lift a wheel only far beyond their traction (mecanum4 at ≈ 29 m/s²),
  and sharing the friction slack made OSQP slow: on mecanum4's warehouse_aisle 33 % of the
  RTI's QPs stopped at the 100-iteration cap with it, none without (median 20 either way).

Input weighting (n >= 4, traction allocation). The voltage cost r·|u − u_ff|² measures the
voltages from the feed-forward u_ff of ``model.inverse_dynamics``, whose torques are the
minimum-norm ones (no internal forces). Weighted in full it would pin the n − 3 internal
torque combinations (``model.internal_torques``, which move nothing) at zero, i.e. fight the
one freedom that lets the optimiser take force off a wheel near its limit (say, a front wheel
unloaded by load transfer) and give it to one with margin. The cost therefore splits u − u_ff
into its internal part (the voltages that drive internal torques at a fixed speed, Δτ =
k_m/R_A·Δu, orthonormal basis Z_u) and the rest, and prices the internal part with only a
share ε of r (``NMPCConfig.internal_voltage_weight``, default 0.01): enough to make the
optimum unique (no drift along a flat direction, and no current wasted in wheels pushing
against each other while the friction rows are slack), light enough that the friction rows
and the tracking cost decide as soon as a wheel nears its bound. The rate cost ρ·|Δu|² stays
whole: it smooths the voltages (internal ripple is current too), it does not pin a level.
For n = 3 there is no internal part and the cost is r·|u − u_ff|² as it was.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from mecanum_mpc.controllers.tuning import ConstraintMode, ConstraintSettings
from mecanum_mpc.model import PlatformModel

FloatArray = NDArray[np.float64]

__all__ = ["FrictionRows", "internal_voltage_basis", "voltage_weight_root"]


def internal_voltage_basis(model: PlatformModel) -> FloatArray:
    """Z_u, shape (n, n − 3), orthonormal: voltage changes that drive only internal torques.

    At a fixed speed a voltage step Δu settles to the current Δi = Δu/R_A and the torque
    Δτ = k_m·Δi; it moves nothing when Δτ lies in the span of ``model.internal_torques``.
    """
    z_torque = np.asarray(model.internal_torques, dtype=float)
    if z_torque.shape[1] == 0:
        return z_torque
    c = model.motor_constants
    n = model.n_wheels
    k_m = np.broadcast_to(np.asarray(c.torque_constant_nm_per_a, dtype=float), (n,))
    r_a = np.broadcast_to(np.asarray(c.resistance_ohm, dtype=float), (n,))
    basis, _ = np.linalg.qr((r_a / k_m)[:, None] * z_torque)
    return basis


def voltage_weight_root(model: PlatformModel, share: float) -> FloatArray | None:
    """M with Mᵀ·M = (I − Z_u·Z_uᵀ) + share·Z_u·Z_uᵀ, shape (n, n); ``None`` for n = 3.

    √r·M·(u − u_ff) is the residual of the voltage cost (module docstring).
    """
    z = internal_voltage_basis(model)
    if z.shape[1] == 0:
        return None
    n = model.n_wheels
    return np.eye(n) - (1.0 - np.sqrt(share)) * (z @ z.T)


class FrictionRows:
    """The friction rows of one interval end and the efforts reported with them.

    Parameters
    ----------
    model : the controller's model
    constraints : the bound b, soft or hard, and whether the rows bound anything
    """

    def __init__(self, model: PlatformModel, constraints: ConstraintSettings) -> None:
        self.model = model
        self.soft = constraints.friction_mode is ConstraintMode.SOFT
        self.limited = constraints.friction_limit
        # Without the friction limit (a counterfactual) the rows stay, unbounded.
        self.bound = constraints.friction_bound if constraints.friction_limit else np.inf
        self.load_transfer = not model.load_distribution.uniform
        self.mu_nominal = float(model.nominal_p[1])
        # At μ = 0 the model's bound rows (F − μ·N, −F − μ·N, −N) are (F, −F, −N).
        p_free = np.array(model.nominal_p, dtype=float)
        p_free[1] = 0.0
        self._p_free = ca.DM(p_free)
        self._static_loads = np.asarray(model.normal_loads, dtype=float)

    def effort(self, x, u, load, traction, *, quasi_steady: bool):
        """F_i/(μ_i·N_i): the model's effort at μ_i instead of its μ, shape (n,)  [-]."""
        m = self.model
        if quasi_steady:
            e = m.friction_effort_quasi_steady(x, u, load)
        else:
            e = m.friction_effort(x, load)
        # Exactly 1.0 at the platform's own μ: the paper robot's expressions are unchanged.
        return e * (self.mu_nominal / traction)

    def rows(self, x, u, load, traction, slack, *, quasi_steady: bool) -> tuple:
        """(rows, lower, upper) of one interval end (module docstring); ``slack`` (n,) or None."""
        if not self.load_transfer:
            e = self.effort(x, u, load, traction, quasi_steady=quasi_steady)
            return self._effort_rows(e, slack)
        m = self.model
        if quasi_steady:
            force, _, lift = m.friction_bound_quasi_steady_param(x, u, load, self._p_free)
        else:
            force, _, lift = m.friction_bound_param(x, load, self._p_free)
        n0 = ca.DM(self._static_loads)
        q = force / (traction * n0)
        share = -lift / n0
        b = self.bound if self.limited else 1.0
        n = m.n_wheels
        inf = np.full(n, np.inf)
        zero = np.zeros(n)
        s = 0.0 if slack is None else slack
        rows = [q - b * share - s, q + b * share + s, share]  # lift row hard (see module)
        if self.limited:
            return rows, [-inf, zero, zero], [zero, inf, inf]
        return rows, [-inf, -inf, -inf], [inf, inf, inf]

    def _effort_rows(self, e, slack) -> tuple:
        n, b = self.model.n_wheels, self.bound
        if slack is not None:
            # |e| <= b + s as two one-sided rows: e − s <= b and e + s >= −b.
            return (
                [e - slack, e + slack],
                [np.full(n, -np.inf), np.full(n, -b)],
                [np.full(n, b), np.full(n, np.inf)],
            )
        return [e], [np.full(n, -b)], [np.full(n, b)]
