"""Polynomial structure of the friction constraints of the linearised MPC, identified once.

Every friction quantity the LMPC bounds is affine in the currents, voltages and load torques
and at most quadratic in the generalised velocity q̇ (φ for the paper's robot, ν for n >= 4;
see :mod:`~mecanum_mpc.controllers.lmpc.prediction`): :class:`EffortStructure` holds such a
vector, e(x, u, w) = D(q̇)·x + E_u·u + E_w·w + const(q̇), D(q̇) = D_0 + Σ_j q̇_j·D_j.

:class:`FrictionRows` turns the model's friction bound into the QP's two rows per wheel:

- CG at floor height (the paper's robot): the normal loads are constant, so the bound is
  |e_i| <= b·ρ_i on the effort e = F/(μ·N) of the model's
  :attr:`~mecanum_mpc.model.PlatformModel.friction_effort_quasi_steady` (ρ_i = μ_i/μ the
  traction the controller assumes, b the friction bound): one structure, μ_i in the bounds.
- CG above the floor (load transfer): N_i(a) depends on the accelerations, the effort is a
  ratio, and the bound is linear only as |F_i| <= b·μ_i·N_i(a). With F and N from the model's
  :attr:`~mecanum_mpc.model.PlatformModel.friction_bound_quasi_steady` (upper = F − μN,
  lift = −N), normalised by μ·N_i at rest, f = F/(μ·N_0) and ℓ = N/N_0, the rows are
  f − b·ρ·ℓ <= 0 and f + b·ρ·ℓ >= 0. Their sum gives ℓ >= 0, so N_i >= 0 (no wheel lifts)
  needs no row of its own (with the soft constraint, ℓ >= −s/(b·ρ) with the slack s priced).
  μ_i is then in the rows' coefficients, and a change of μ rewrites those values of A.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import casadi as ca
import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

__all__ = ["EffortStructure", "FrictionRows", "identify_structure"]


def half_bilinear_map(per_q: FloatArray) -> FloatArray:
    """H with ½·Σ_j q̇_j·(per_q[j] @ x) = (q̇ ⊗ x) @ H, for per_q of shape (3, r, nx)."""
    return 0.5 * per_q.transpose(0, 2, 1).reshape(3 * per_q.shape[2], per_q.shape[1])


def bilinear(x: FloatArray, half_map: FloatArray) -> FloatArray:
    """½·Σ_j q̇_j·(per_q[j] @ x) for states x (M, nx), see :func:`half_bilinear_map`."""
    return (x[:, :3, None] * x[:, None, :]).reshape(x.shape[0], -1) @ half_map


@dataclass(frozen=True)
class EffortStructure:
    """A vector e(x, u, w) = D(q̇)·x + E_u·u + E_w·w + const(q̇), D(q̇) = D_0 + Σ_j q̇_j·D_j.

    Shapes (r rows, nx = 3 + n states, n inputs): D0 (r, nx), Dphi (3, r, nx) (index j
    first), Eu (r, n), e0 (r,) the value at x = u = w = 0, Ew (r, n) the constant load-torque
    Jacobian (the load torque enters the accelerations, and through them the contact forces
    and loads, linearly with a constant coefficient).
    """

    D0: FloatArray
    Dphi: FloatArray
    Eu: FloatArray
    e0: FloatArray
    Ew: FloatArray

    @property
    def state_columns(self) -> tuple[int, ...]:
        """State components e depends on (the others have zero Jacobian everywhere)."""
        used = np.any(self.D0 != 0.0, axis=0) | np.any(self.Dphi != 0.0, axis=(0, 1))
        return tuple(int(j) for j in np.flatnonzero(used))

    @functools.cached_property
    def _dphi_flat(self) -> FloatArray:
        return self.Dphi.reshape(3, -1)

    @functools.cached_property
    def _half_bilinear(self) -> FloatArray:
        return half_bilinear_map(self.Dphi)

    def jacobian(self, phi: FloatArray) -> FloatArray:
        """∂e/∂x at the speeds ``phi`` of shape (M, 3): shape (M, r, nx)."""
        return self.D0 + (phi @ self._dphi_flat).reshape(-1, *self.D0.shape)

    def linearize(self, x_lin: FloatArray) -> tuple[FloatArray, FloatArray]:
        """First-order Taylor expansion at the states ``x_lin`` (M, nx).

        Returns (D (M, r, nx), const (M, r)) with e ≈ D·x + E_u·u + const. The quadratic part
        Q(q̇) satisfies ∂Q/∂q̇(q̇0)·q̇0 = 2·Q(q̇0), hence const = e0 − ½·(D(q̇0) − D0)·x0.
        """
        D = self.jacobian(x_lin[:, :3])
        return D, self.e0 - bilinear(x_lin, self._half_bilinear)

    def value(self, x: FloatArray, u: FloatArray, w: FloatArray | None = None) -> FloatArray:
        """Exact value at states (M, nx), inputs (M, n) and load torques (n,) or (M, n)
        (default zero): shape (M, r)."""
        # e(x, u, w) = e0 + D0·x + Eu·u + Ew·w + Q(q̇), with Q(q̇) = ½·(D(q̇) − D0)·x.
        e = self.e0 + x @ self.D0.T + u @ self.Eu.T + bilinear(x, self._half_bilinear)
        return e if w is None else e + np.asarray(w, dtype=float) @ self.Ew.T


def identify_structure(x: ca.SX, u: ca.SX, w: ca.SX, expr: ca.SX, step: float) -> EffortStructure:
    """The :class:`EffortStructure` of ``expr``(x, u, w), from its Jacobians at x = u = w = 0
    and at q̇ = step·e_j (exact for an expression of that structure; checked by the caller)."""
    fn = ca.Function(
        "structure_jac",
        [x, u, w],
        [expr, ca.jacobian(expr, x), ca.jacobian(expr, u), ca.jacobian(expr, w)],
    )
    nx, nu, nw = x.numel(), u.numel(), w.numel()

    def at(j: int | None) -> list[FloatArray]:
        x0 = np.zeros(nx)
        if j is not None:
            x0[j] = step
        return [np.array(v) for v in fn(x0, np.zeros(nu), np.zeros(nw))]

    e0, d0, eu, ew = at(None)
    dphi = np.stack([(at(j)[1] - d0) / step for j in range(3)])
    return EffortStructure(D0=d0, Dphi=dphi, Eu=eu, e0=e0.ravel(), Ew=ew)


class FrictionRows:
    """The friction rows of the QP for one kind of bound (see module docstring).

    Parameters
    ----------
    parts : (e,) for a constant-load effort, or (f, ℓ) for the force and load under load
        transfer, each an :class:`EffortStructure` of n rows
    bound : b, the friction bound 1 − margin  [-]

    Attributes
    ----------
    load_transfer : the rows are f ∓ b·ρ·ℓ (True) or the effort e (False)
    n_sign : 2 (an upper and a lower row with their own coefficients) or 1 (one two-sided row)
    state_columns : states any row depends on
    """

    def __init__(self, parts: tuple[EffortStructure, ...], bound: float) -> None:
        if len(parts) not in (1, 2):
            raise ValueError(f"FrictionRows takes one or two structures, got {len(parts)}")
        self.parts = parts
        self.load_transfer = len(parts) == 2
        self.n_sign = 2 if self.load_transfer else 1
        self.bound = float(bound)
        cols = set().union(*(p.state_columns for p in parts))
        self.state_columns = tuple(sorted(cols))
        self.n_rows = parts[0].e0.shape[0]

    def _signs(self, ratio: FloatArray) -> FloatArray:
        """k_s per sign and wheel, shape (2, n): f + k_s·ℓ is row s."""
        k = self.bound * np.asarray(ratio, dtype=float)
        return np.stack([-k, k])

    def linearize(self, x_lin: FloatArray) -> list[tuple[FloatArray, FloatArray]]:
        """Each part's (D (M, n, nx), const (M, n)) at the states ``x_lin`` (M, nx)."""
        return [p.linearize(x_lin) for p in self.parts]

    def combine(
        self, parts: list[tuple[FloatArray, FloatArray]], ratio: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """Rows' (D (..., S, n, nx), const (..., S, n)) from the parts' linearisations
        (D (..., n, nx), const (..., n) each): the sign axis S goes before the wheels."""
        if not self.load_transfer:
            D, const = parts[0]
            return D[..., None, :, :], const[..., None, :]
        (df, cf), (dl, cl) = parts
        k = self._signs(ratio)  # (2, n)
        D = df[..., None, :, :] + k[:, :, None] * dl[..., None, :, :]
        return D, cf[..., None, :] + k * cl[..., None, :]

    def input_matrix(self, ratio: FloatArray) -> FloatArray:
        """∂row/∂u per sign, shape (S, n, n) (constant for this model)."""
        if not self.load_transfer:
            return self.parts[0].Eu[None]
        f, ell = self.parts
        return f.Eu[None] + self._signs(ratio)[:, :, None] * ell.Eu[None]

    def load_matrix(self, ratio: FloatArray) -> FloatArray:
        """∂row/∂w per sign, shape (S, n, n)."""
        if not self.load_transfer:
            return self.parts[0].Ew[None]
        f, ell = self.parts
        return f.Ew[None] + self._signs(ratio)[:, :, None] * ell.Ew[None]

    def bounds(self, ratio: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(upper of the first row, lower of the last row), shape (n,) each: ±b·ρ for the
        effort, 0 for the load-transfer rows (whose μ is in the coefficients)."""
        if self.load_transfer:
            zero = np.zeros(self.n_rows)
            return zero, zero
        per_wheel = self.bound * np.asarray(ratio, dtype=float)
        return per_wheel, -per_wheel

    def efforts(self, values: list[list[FloatArray]], ratio: FloatArray) -> list[FloatArray]:
        """F/(μ_i·N_i) against the assumed μ_i from the parts' values, ``values[part][end]``
        of shape (..., n) each: one array per end."""
        if not self.load_transfer:
            return [v / ratio for v in values[0]]  # ratio > 0
        with np.errstate(divide="ignore", invalid="ignore"):  # a lifted wheel: N = 0
            return [f / (ratio * ell) for f, ell in zip(values[0], values[1], strict=True)]
