"""Prediction model of the linearised MPC: the CasADi model's exact polynomial structure.

The platform model (:mod:`mecanum_mpc.model`) is affine in the currents, voltages and load
torques and at most quadratic in the motor speeds φ: the only nonlinearity is the gyroscopic
force c(u*) = m_R·(−ω_R·v_y, ω_R·v_x, 0), bilinear in the body velocity u* = K⁻¹·φ. The same
holds for the quasi-steady friction effort (eq. 35 with the current of eq. 18 at rest,
i = (u_n − φ/k_n)/R_A) and for the friction effort at the sample instants. Therefore

    ∂f/∂x (φ) = A_0 + Σ_j φ_j·A_j,      f(x0, u0) − A(φ0)·x0 − B·u0 = c_0 − ½·(A(φ0) − A_0)·x0,

exactly, with A_0, A_j and c_0 identified once from the :class:`~mecanum_mpc.linear.Linearizer`
(and checked at a random point, so that a future non-polynomial model fails loudly instead of
being linearised wrongly). A CasADi call costs ~80 µs here; the identified structure turns every
per-step linearisation into a few small numpy products.

Discretisation. :meth:`PredictionModel.discretize_exact` is the exact zero-order hold of
:func:`~mecanum_mpc.linear.discretize_zoh` (one scipy matrix exponential, ~50 µs, but LAPACK
inside it: with a multi-threaded OpenBLAS on a busy machine single calls were measured at
4–8 ms). The per-step path uses :meth:`PredictionModel.discretize_series` instead, the Taylor
expansion of the exact ZOH in the gyroscopic part of the Jacobian, to second order, with the
first and second Fréchet derivatives of the matrix exponential computed once at rest
(block-triangular exponentials, Van Loan):

    exp(M0 + Δ) = exp(M0) + L1(Δ) + L2(Δ, Δ) + O(|Δ|³),    Δ = Σ_j φ_j·Δ_j,
    M = [[A·dt, I·dt], [0, 0]]  ->  exp(M) = [[A_d, Γ], [0, I]],    B_d = Γ·B,   c_d = Γ·c(φ),

L1 the (1,2) block of exp([[M0, Δ], [0, M0]]) and L2 the (1,3) block of
exp([[M0, Δ, 0], [0, M0, Δ], [0, 0, M0]]) (the Dyson series' second term). Per step this is one
product of the monomials (φ, φ⊗φ) with stacked 12×12 blocks, numpy only. It is exact without
the gyroscopic term; with it the error is third order in dt·|A(φ) − A_0| (≈ dt·ω_R, 0.03 at
3 rad/s and 10 ms): ~5e-6 relative, far below the solver tolerance.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import casadi as ca
import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from mecanum_mpc.casadi_lock import builds_casadi
from mecanum_mpc.linear import AffineModel, DiscreteAffineModel, Linearizer, discretize_zoh
from mecanum_mpc.model import PlatformModel

FloatArray = NDArray[np.float64]

_ID_STEP = 100.0  # rad/s; the Jacobians are affine in φ, so any step is exact up to round-off
_STRUCTURE_RTOL = 1e-7


@dataclass(frozen=True)
class EffortStructure:
    """A friction effort e(x, u, w) = D(φ)·x + E_u·u + E_w·w + const(φ), D(φ) = D_0 + Σ_j φ_j·D_j.

    Shapes: D0 (3, 6), Dphi (3, 3, 6) (index j first), Eu (3, 3), e0 (3,) the value at
    x = u = w = 0, Ew (3, 3) the constant load-torque Jacobian (the load torque enters the
    accelerations, and through them the contact forces, linearly with a constant coefficient).
    """

    D0: FloatArray
    Dphi: FloatArray
    Eu: FloatArray
    e0: FloatArray
    Ew: FloatArray

    @property
    def state_columns(self) -> tuple[int, ...]:
        """State components the effort depends on (the others have zero Jacobian everywhere)."""
        used = np.any(self.D0 != 0.0, axis=0) | np.any(self.Dphi != 0.0, axis=(0, 1))
        return tuple(int(j) for j in np.flatnonzero(used))

    @functools.cached_property
    def _dphi_flat(self) -> FloatArray:
        return self.Dphi.reshape(3, -1)

    @functools.cached_property
    def _half_bilinear(self) -> FloatArray:
        return _half_bilinear_map(self.Dphi)

    def jacobian(self, phi: FloatArray) -> FloatArray:
        """∂e/∂x at the speeds ``phi`` of shape (M, 3): shape (M, 3, 6)."""
        return self.D0 + (phi @ self._dphi_flat).reshape(-1, *self.D0.shape)

    def linearize(self, x_lin: FloatArray) -> tuple[FloatArray, FloatArray]:
        """First-order Taylor expansion at the states ``x_lin`` (M, 6).

        Returns (D (M, 3, 6), const (M, 3)) with e ≈ D·x + E_u·u + const. The quadratic part
        Q(φ) satisfies ∂Q/∂φ(φ0)·φ0 = 2·Q(φ0), hence const = e0 − ½·(D(φ0) − D0)·x0.
        """
        D = self.jacobian(x_lin[:, :3])
        return D, self.e0 - _bilinear(x_lin, self._half_bilinear)

    def value(self, x: FloatArray, u: FloatArray, w: FloatArray | None = None) -> FloatArray:
        """Exact effort at states (M, 6), inputs (M, 3) and load torques (3,) or (M, 3)
        (default zero): shape (M, 3)."""
        # e(x, u, w) = e0 + D0·x + Eu·u + Ew·w + Q(φ), with Q(φ) = ½·(D(φ) − D0)·x.
        e = self.e0 + x @ self.D0.T + u @ self.Eu.T + _bilinear(x, self._half_bilinear)
        return e if w is None else e + np.asarray(w, dtype=float) @ self.Ew.T


def _half_bilinear_map(per_phi: FloatArray) -> FloatArray:
    """H with ½·Σ_j φ_j·(per_phi[j] @ x) = (φ ⊗ x) @ H, for per_phi of shape (3, r, 6)."""
    return 0.5 * per_phi.transpose(0, 2, 1).reshape(3 * per_phi.shape[2], per_phi.shape[1])


def _bilinear(x: FloatArray, half_map: FloatArray) -> FloatArray:
    """½·Σ_j φ_j·(per_phi[j] @ x) for states x (M, 6), see :func:`_half_bilinear_map`."""
    return (x[:, :3, None] * x[:, None, :]).reshape(x.shape[0], -1) @ half_map


class PredictionModel:
    """The model's exact structure, identified once; see the module docstring.

    Parameters
    ----------
    model : the controller's CasADi model
    dt : control period  [s]

    Attributes
    ----------
    A0 : (6, 6), Aphi : (3, 6, 6), B : (6, 3), Bw : (6, 3), c0 : (6,)   continuous-time
        structure, ẋ = A(φ0)·x + B·u + Bw·w + c (Bw constant: the load torque enters eq. (19)
        linearly through the constant inertia matrix)
    effort_qs : quasi-steady friction effort (the between-sample peak), see :class:`EffortStructure`
    effort_sample : friction effort at the sample instants (actual current)
    """

    @builds_casadi
    def __init__(self, model: PlatformModel, dt: float) -> None:
        if not (np.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt must be a positive finite time in s, got {dt!r}")
        self.model = model
        self.dt = float(dt)
        self._lin = Linearizer(model)
        zero3 = np.zeros(3)
        base = self._lin(np.zeros(6), zero3)
        self.A0, self.B, self.Bw, self.c0 = base.A, base.B, base.Bw, base.c
        self.Aphi = np.stack(
            [(self._lin(self._phi_point(j), zero3).A - self.A0) / _ID_STEP for j in range(3)]
        )
        self._half_bilinear = _half_bilinear_map(self.Aphi)
        s = model.symbols
        qs = model.friction_effort_quasi_steady(s.x, s.u, s.w)
        self.effort_qs = self._identify_effort(self._lin.friction_effort, ca.jacobian(qs, s.w))
        sample = model.friction_effort(s.x, s.w)
        sample_jac = ca.Function(
            "sample_effort_jac", [s.x, s.u, s.w], [sample, ca.jacobian(sample, s.x), s.u * 0]
        )

        def sample_fn(x: FloatArray, u: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
            value, dx, _ = (np.array(v) for v in sample_jac(x, u, zero3))
            return value.ravel(), dx, np.zeros((3, 3))

        self.effort_sample = self._identify_effort(sample_fn, ca.jacobian(sample, s.w))
        self._check_structure()
        self._build_discretisation()
        self._build_inverse_dynamics()

    @staticmethod
    def _phi_point(j: int) -> FloatArray:
        x = np.zeros(6)
        x[j] = _ID_STEP
        return x

    def _identify_effort(self, fn, w_jacobian: ca.SX) -> EffortStructure:
        e0, d0, eu = fn(np.zeros(6), np.zeros(3))
        dphi = np.stack(
            [(fn(self._phi_point(j), np.zeros(3))[1] - d0) / _ID_STEP for j in range(3)]
        )
        s = self.model.symbols
        ew_fn = ca.Function("effort_w_jac", [s.x, s.u, s.w], [w_jacobian])
        ew = np.array(ew_fn(np.zeros(6), np.zeros(3), np.zeros(3)))
        return EffortStructure(D0=d0, Dphi=dphi, Eu=eu, e0=e0, Ew=ew)

    def _check_structure(self) -> None:
        """Compare the identified structure with CasADi at a random operating point."""
        rng = np.random.default_rng(0)
        x = np.r_[rng.uniform(-400.0, 400.0, 3), rng.uniform(-5.0, 5.0, 3)]
        u = rng.uniform(-20.0, 20.0, 3)
        w = rng.uniform(-1.0, 1.0, 3)
        ref = self._lin(x, u, w)
        A = self.continuous_jacobian(x[None, :3])[0]
        c = self.affine_term(x[None])[0]
        e_ref = self._lin.friction_effort(x, u, w)[0]
        e_id = self.effort_qs.value(x[None], u[None], w)[0]
        e_sample = np.array(self.model.friction_effort(x, w)).ravel()
        checks = (
            ("sample friction effort", self.effort_sample.value(x[None], u[None], w)[0], e_sample),
            ("ode Jacobian", A, ref.A),
            ("ode affine term", c, ref.c),
            ("input matrix", ref.B, self.B),
            ("load-torque matrix", ref.Bw, self.Bw),
            ("quasi-steady friction effort", e_id, e_ref),
        )
        for name, got, want in checks:
            scale = max(1.0, float(np.max(np.abs(want))))
            if not np.allclose(got, want, rtol=_STRUCTURE_RTOL, atol=_STRUCTURE_RTOL * scale):
                raise ValueError(
                    f"the model's {name} is not affine in (i, u, w) and quadratic in φ; "
                    "the linearised MPC's prediction structure does not apply"
                )

    # Continuous time ---------------------------------------------------------------------
    def continuous_jacobian(self, phi: FloatArray) -> FloatArray:
        """∂f/∂x at speeds ``phi`` (M, 3): shape (M, 6, 6)."""
        return self.A0 + (phi @ self.Aphi.reshape(3, -1)).reshape(-1, 6, 6)

    def affine_term(self, x_lin: FloatArray) -> FloatArray:
        """c of ẋ ≈ A(φ0)·x + B·u + c at the states ``x_lin`` (M, 6): shape (M, 6).

        c = c_0 − ½·(A(φ0) − A_0)·x0 (the quadratic part's Euler identity, module docstring).
        """
        return self.c0 - _bilinear(x_lin, self._half_bilinear)

    def affine_model(self, x_lin: FloatArray) -> AffineModel:
        """The :class:`AffineModel` at one state x_lin (6,); ẋ = A·x + B·u + Bw·w + c."""
        x = np.asarray(x_lin, dtype=float)[None]
        return AffineModel(
            A=self.continuous_jacobian(x[:, :3])[0],
            B=self.B,
            Bw=self.Bw,
            c=self.affine_term(x)[0],
        )

    def inverse_dynamics(
        self, phi: FloatArray, phi_dot: FloatArray, load_torque: FloatArray | None = None
    ) -> tuple[FloatArray, FloatArray]:
        """Currents and voltages that produce the motor accelerations ``phi_dot`` at ``phi``.

        Solves the mechanical rows of ẋ = A_0·x + Q(φ) + B·u + Bw·w + c_0 for the currents
        and the electrical rows with i̇ = 0 (the current settles within ~1 ms) for the voltages.

        Parameters
        ----------
        phi, phi_dot : shape (M, 3)  [rad/s, rad/s²]
        load_torque : shape (3,)  [N·m], w held over all rows (default zero)

        Returns
        -------
        currents (M, 3) [A], voltages (M, 3) [V]
        """
        c = self.c0 if load_torque is None else self.c0 + self.Bw @ load_torque
        quad = (phi[:, :, None] * phi[:, None, :]).reshape(-1, 9) @ self._quad_mech
        rhs = phi_dot - phi @ self._mech_phi_t - quad - c[:3]
        currents = rhs @ self._mech_i_inv_t
        elec_rhs = -(phi @ self._elec_phi_t) - currents @ self._elec_i_t - c[3:]
        voltages = elec_rhs @ self._elec_u_inv_t
        return currents, voltages

    def feedforward_map(
        self, speed_matrix: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """:meth:`inverse_dynamics` of body velocities as one affine map of monomials.

        With φ = K·v and φ̇ = K·a the inverse dynamics are exactly affine in the monomials
        f = (v, a, v⊗v) (15 per row) and in the load torque w::

            (i, u) = f @ G + g0 + w @ Gw

        so the per-step feed-forward of a whole preview is one product.

        Parameters
        ----------
        speed_matrix : K, shape (3, 3), φ = K·v

        Returns
        -------
        G (15, 6), g0 (6,), Gw (3, 6); columns (currents [A], voltages [V])
        """
        K = np.asarray(speed_matrix, dtype=float)
        mit = self._mech_i_inv_t
        g_i = np.vstack(
            [
                -K.T @ self._mech_phi_t @ mit,
                K.T @ mit,
                -np.kron(K, K).T @ self._quad_mech @ mit,
            ]
        )
        g0_i = -self.c0[:3] @ mit
        gw_i = -self.Bw[:3].T @ mit
        eut, eit = self._elec_u_inv_t, self._elec_i_t
        phi_part = np.vstack([K.T @ self._elec_phi_t, np.zeros((12, 3))])
        g_u = -(phi_part + g_i @ eit) @ eut
        g0_u = -(self.c0[3:] + g0_i @ eit) @ eut
        gw_u = -(self.Bw[3:].T + gw_i @ eit) @ eut
        return np.hstack([g_i, g_u]), np.r_[g0_i, g0_u], np.hstack([gw_i, gw_u])

    def _build_inverse_dynamics(self) -> None:
        # Q(φ)_a = ½·Σ_jb φ_j·A_j[a, b]·φ_b as one product with the outer product φ⊗φ.
        self._quad_mech = 0.5 * self.Aphi[:, :3, :3].transpose(0, 2, 1).reshape(9, 3)
        self._mech_phi_t = self.A0[:3, :3].T.copy()
        self._mech_i_inv_t = np.linalg.inv(self.A0[:3, 3:]).T
        self._elec_phi_t = self.A0[3:, :3].T.copy()
        self._elec_i_t = self.A0[3:, 3:].T.copy()
        self._elec_u_inv_t = np.linalg.inv(self.B[3:]).T

    # Discrete time -----------------------------------------------------------------------
    def discretize_exact(self, x_lin: FloatArray) -> DiscreteAffineModel:
        """Exact ZOH of the model linearised at x_lin (6,) (one matrix exponential)."""
        return discretize_zoh(self.affine_model(x_lin), self.dt)

    def _build_discretisation(self) -> None:
        n = 2 * 6
        M = np.zeros((n, n))
        M[:6, :6] = self.A0 * self.dt
        M[:6, 6:] = np.eye(6) * self.dt
        deltas = []
        for j in range(3):
            E = np.zeros_like(M)
            E[:6, :6] = self.Aphi[j] * self.dt
            deltas.append(E)
        zero = np.zeros_like(M)
        first = [scipy.linalg.expm(np.block([[M, E], [zero, M]]))[:n, n:] for E in deltas]
        second = [
            scipy.linalg.expm(np.block([[M, Ej, zero], [zero, M, El], [zero, zero, M]]))[
                :n, 2 * n :
            ]
            for Ej in deltas
            for El in deltas
        ]
        base = scipy.linalg.expm(M)
        # Rows: monomials (φ_1, φ_2, φ_3, φ_1φ_1, φ_1φ_2, …, φ_3φ_3); columns: [A_d | Γ] flattened.
        self._series0 = base[:6, :].ravel()
        self._series = np.stack([blk[:6, :].ravel() for blk in first + second])

    def discretize_series(self, x_lin: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Second-order series ZOH at the states ``x_lin`` (M, 6) (see module docstring).

        Returns Ad (M, 6, 6), Bd (M, 6, 3), cd (M, 6) (no load torque).
        """
        Ad, Bd, _, cd = self.discretize_series_with_load(x_lin)
        return Ad, Bd, cd

    def discretize_series_with_load(
        self, x_lin: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """:meth:`discretize_series` plus the load-torque input matrix.

        Returns Ad (M, 6, 6), Bd (M, 6, 3), Bwd (M, 6, 3), cd (M, 6); a load torque w held over
        the interval adds Bwd·w to the affine term (Bwd = Γ·Bw, as Bd = Γ·B).
        """
        phi = x_lin[:, :3]
        monomials = np.concatenate(
            [phi, (phi[:, :, None] * phi[:, None, :]).reshape(-1, 9)], axis=1
        )
        blocks = (self._series0 + monomials @ self._series).reshape(-1, 6, 12)
        Ad, Gamma = blocks[:, :, :6], blocks[:, :, 6:]
        Bd = Gamma @ self.B
        Bwd = Gamma @ self.Bw
        cd = np.einsum("mij,mj->mi", Gamma, self.affine_term(x_lin))
        return Ad, Bd, Bwd, cd
