"""Prediction model of the linearised MPC: the CasADi model's exact polynomial structure.

The platform model (:mod:`mecanum_mpc.model`, any n >= 3 wheels) has the state x = (q̇, i) of
size nx = 3 + n, q̇ = φ (motor speeds) for the paper's robot and q̇ = ν (body velocity) for
n >= 4 (``model.coordinates``). It is affine in the currents, voltages and load torques and at
most quadratic in q̇: the only nonlinearity is the gyroscopic force
c(ν) = m_R·(−ω_R·v_y, ω_R·v_x, 0), bilinear in the body velocity ν = S·q̇ (S = K⁻¹ or I). The
same holds for the quasi-steady friction effort (eq. 35 with the current of eq. 18 at rest,
i = (u_n − φ/k_n)/R_A), for the friction effort at the sample instants, and with load transfer
for the contact forces and normal loads of the friction bound (:mod:`.structure`). Therefore

    ∂f/∂x (q̇) = A_0 + Σ_j q̇_j·A_j,      f(x0, u0) − A(q̇0)·x0 − B·u0 = c_0 − ½·(A(q̇0) − A_0)·x0,

exactly, with A_0, A_j and c_0 identified once from the :class:`~mecanum_mpc.linear.Linearizer`
(and checked at a random point, so that a future non-polynomial model fails loudly instead of
being linearised wrongly). A CasADi call costs ~80 µs here; the identified structure turns every
per-step linearisation into a few small numpy products.

Feed-forward. The model's :attr:`~mecanum_mpc.model.PlatformModel.inverse_dynamics` (body
velocity v, acceleration a, load torque w -> state, currents, voltages; minimum-norm torques for
n >= 4) is exactly affine in the monomials (v, a, v⊗v) and in w; :meth:`PredictionModel.
feedforward_map` identifies that map once from its derivatives, so the feed-forward of a whole
preview is one product.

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
product of the monomials (q̇, q̇⊗q̇) with stacked nx×2nx blocks, numpy only. It is exact without
the gyroscopic term; with it the error is third order in dt·|A(φ) − A_0| (≈ dt·ω_R, 0.03 at
3 rad/s and 10 ms): ~5e-6 relative, far below the solver tolerance.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from mecanum_mpc.casadi_lock import builds_casadi
from mecanum_mpc.controllers.lmpc.structure import (
    EffortStructure,
    FrictionRows,
    bilinear,
    half_bilinear_map,
    identify_structure,
)
from mecanum_mpc.linear import AffineModel, DiscreteAffineModel, Linearizer, discretize_zoh
from mecanum_mpc.model import Coordinates, PlatformModel

FloatArray = NDArray[np.float64]

# Identification steps of q̇: the Jacobians are affine in q̇, so any step is exact up to
# round-off; the paper's motor speeds [rad/s] and the body velocity [m/s, rad/s].
_ID_STEP = 100.0
_ID_STEP_BODY = 1.0
_STRUCTURE_RTOL = 1e-7
N_MONOMIALS = 15  # (v, a, v⊗v) of the feed-forward map


class PredictionModel:
    """The model's exact structure, identified once; see the module docstring.

    Parameters
    ----------
    model : the controller's CasADi model (any n; nx = ``model.n_states``)
    dt : control period  [s]
    friction_bound : b = 1 − margin, the friction rows' bound  [-]

    Attributes
    ----------
    A0 : (nx, nx), Aphi : (3, nx, nx), B : (nx, n), Bw : (nx, n), c0 : (nx,)   continuous-
        time structure, ẋ = A(q̇0)·x + B·u + Bw·w + c (Bw constant: the load torque enters
        eq. (19) linearly through the constant inertia matrix)
    rows_qs : the friction rows at the quasi-steady current (the between-sample peak)
    rows_sample : the friction rows at the sample instants (actual current)
    velocity_map : S, shape (3, nx): the body velocity ν = S·x of a state
    """

    @builds_casadi
    def __init__(self, model: PlatformModel, dt: float, friction_bound: float = 1.0) -> None:
        if not (np.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt must be a positive finite time in s, got {dt!r}")
        self.model = model
        self.dt = float(dt)
        self.nx, self.nu = model.n_states, model.n_inputs
        body = model.coordinates is Coordinates.BODY_VELOCITY
        self._step = _ID_STEP_BODY if body else _ID_STEP
        self._lin = Linearizer(model)
        s = model.symbols
        self.velocity_map = np.array(
            ca.Function("S", [s.x], [ca.jacobian(model.body_velocity(s.x), s.x)])(np.zeros(self.nx))
        )
        zero_u = np.zeros(self.nu)
        base = self._lin(np.zeros(self.nx), zero_u)
        self.A0, self.B, self.Bw, self.c0 = base.A, base.B, base.Bw, base.c
        self.Aphi = np.stack(
            [(self._lin(self._phi_point(j), zero_u).A - self.A0) / self._step for j in range(3)]
        )
        self._half_bilinear = half_bilinear_map(self.Aphi)
        self.rows_qs = FrictionRows(self._friction_parts(quasi_steady=True), friction_bound)
        self.rows_sample = FrictionRows(self._friction_parts(quasi_steady=False), friction_bound)
        self._build_feedforward()
        self._check_structure()
        self._build_discretisation()

    @property
    def effort_qs(self) -> EffortStructure:
        """The quasi-steady effort's structure (CG at floor height only, see :mod:`.structure`)."""
        return self._effort_of(self.rows_qs)

    @property
    def effort_sample(self) -> EffortStructure:
        """The sample-instant effort's structure (CG at floor height only)."""
        return self._effort_of(self.rows_sample)

    @staticmethod
    def _effort_of(rows: FrictionRows) -> EffortStructure:
        if rows.load_transfer:
            raise ValueError("with load transfer the effort is a ratio: use the rows' parts")
        return rows.parts[0]

    def _phi_point(self, j: int) -> FloatArray:
        x = np.zeros(self.nx)
        x[j] = self._step
        return x

    def _friction_parts(self, *, quasi_steady: bool) -> tuple[EffortStructure, ...]:
        """(e,) or, with load transfer, (f, ℓ): see :mod:`.structure`."""
        m, s = self.model, self.model.symbols
        step = self._step
        if m.load_distribution.cg_height_m == 0.0:
            effort = (
                m.friction_effort_quasi_steady(s.x, s.u, s.w)
                if quasi_steady
                else m.friction_effort(s.x, s.w)
            )
            return (identify_structure(s.x, s.u, s.w, effort, step),)
        bound = (
            m.friction_bound_quasi_steady(s.x, s.u, s.w)
            if quasi_steady
            else m.friction_bound(s.x, s.w)
        )
        upper, lift = bound[0], bound[2]
        mu = float(m.nominal_p[1])
        scale = ca.DM(mu * m.normal_loads)  # μ·N_i at rest [N]: rows in effort units
        loads = -lift
        force = upper + mu * loads  # upper = F − μ·N
        return (
            identify_structure(s.x, s.u, s.w, force / scale, step),
            identify_structure(s.x, s.u, s.w, mu * loads / scale, step),
        )

    def _check_structure(self) -> None:
        """Compare the identified structure with CasADi at a random operating point."""
        rng = np.random.default_rng(0)
        n, m = self.nu, self.model
        speed = 3.0 if m.coordinates is Coordinates.BODY_VELOCITY else 400.0
        x = np.r_[rng.uniform(-speed, speed, 3), rng.uniform(-5.0, 5.0, n)]
        u = rng.uniform(-20.0, 20.0, n)
        w = rng.uniform(-1.0, 1.0, n)
        ref = self._lin(x, u, w)
        A = self.continuous_jacobian(x[None, :3])[0]
        c = self.affine_term(x[None])[0]
        checks = [
            ("ode Jacobian", A, ref.A),
            ("ode affine term", c, ref.c),
            ("input matrix", ref.B, self.B),
            ("load-torque matrix", ref.Bw, self.Bw),
        ]
        mu0 = float(m.nominal_p[1])
        for rows, want in (
            (self.rows_qs, m.friction_bound_quasi_steady(x, u, w)),
            (self.rows_sample, m.friction_bound(x, w)),
        ):
            got = [p.value(x[None], u[None], w)[0] for p in rows.parts]
            upper, lift = (np.array(want[k]).ravel() for k in (0, 2))
            # upper = F − μ·N and lift = −N (the model's bound): f = F/(μ·N_0), ℓ = N/N_0.
            checks.append(("friction force", got[0], (upper - mu0 * lift) / (mu0 * m.normal_loads)))
            if rows.load_transfer:
                checks.append(("normal load", got[1], -lift / m.normal_loads))
        v, a = rng.normal(size=3), rng.normal(size=3)
        feats = monomials(v[None], a[None])
        checks.append(
            (
                "inverse dynamics",
                (feats @ self._ff_G + self._ff_g0 + w @ self._ff_gw)[0],
                np.concatenate([np.array(o).ravel() for o in m.inverse_dynamics(v, a, w)]),
            )
        )
        for name, got, want in checks:
            scale = max(1.0, float(np.max(np.abs(want))))
            if not np.allclose(got, want, rtol=_STRUCTURE_RTOL, atol=_STRUCTURE_RTOL * scale):
                raise ValueError(
                    f"the model's {name} is not affine in (i, u, w) and quadratic in q̇; "
                    "the linearised MPC's prediction structure does not apply"
                )

    # Continuous time ---------------------------------------------------------------------
    def continuous_jacobian(self, phi: FloatArray) -> FloatArray:
        """∂f/∂x at speeds ``phi`` (M, 3) (q̇): shape (M, nx, nx)."""
        return self.A0 + (phi @ self.Aphi.reshape(3, -1)).reshape(-1, self.nx, self.nx)

    def affine_term(self, x_lin: FloatArray) -> FloatArray:
        """c of ẋ ≈ A(q̇0)·x + B·u + c at the states ``x_lin`` (M, nx): shape (M, nx).

        c = c_0 − ½·(A(q̇0) − A_0)·x0 (the quadratic part's Euler identity, module docstring).
        """
        return self.c0 - bilinear(x_lin, self._half_bilinear)

    def affine_model(self, x_lin: FloatArray) -> AffineModel:
        """The :class:`AffineModel` at one state x_lin (nx,); ẋ = A·x + B·u + Bw·w + c."""
        x = np.asarray(x_lin, dtype=float)[None]
        return AffineModel(
            A=self.continuous_jacobian(x[:, :3])[0],
            B=self.B,
            Bw=self.Bw,
            c=self.affine_term(x)[0],
        )

    # Feed-forward --------------------------------------------------------------------------
    def _build_feedforward(self) -> None:
        """Identify (x, i, u) = f @ G + g0 + w @ Gw from the model's inverse dynamics."""
        v, a, w = ca.SX.sym("v", 3), ca.SX.sym("a", 3), ca.SX.sym("w", self.nu)
        out = ca.vertcat(*self.model.inverse_dynamics(v, a, w))
        hessians = [ca.hessian(out[k], v)[0] for k in range(out.numel())]
        fn = ca.Function(
            "feedforward_structure",
            [v, a, w],
            [out, ca.jacobian(out, v), ca.jacobian(out, a), ca.jacobian(out, w), *hessians],
        )
        zero = np.zeros(3)
        g0, jv, ja, jw, *hs = (np.array(r) for r in fn(zero, zero, np.zeros(self.nu)))
        # v⊗v index 3·j + l carries ½·∂²out/∂v_j∂v_l (the monomial and its twin share it).
        quad = np.stack([0.5 * h.reshape(9) for h in hs], axis=1)
        self._ff_G = np.vstack([jv.T, ja.T, quad])
        self._ff_g0 = g0.ravel()
        self._ff_gw = jw.T

    def feedforward_map(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """:attr:`PlatformModel.inverse_dynamics` as one affine map of monomials.

        With the monomials f = (v, a, v⊗v) of a body velocity and acceleration (15 per row,
        :func:`monomials`) and the load torque w::

            (x, i, u) = f @ G + g0 + w @ Gw

        exactly (checked at a random point at construction).

        Returns
        -------
        G (15, nx + 2n), g0 (nx + 2n,), Gw (n, nx + 2n); columns (state x [rad/s or m/s,
        rad/s; A], currents [A], voltages [V])
        """
        return self._ff_G, self._ff_g0, self._ff_gw

    # Discrete time -----------------------------------------------------------------------
    def discretize_exact(self, x_lin: FloatArray) -> DiscreteAffineModel:
        """Exact ZOH of the model linearised at x_lin (nx,) (one matrix exponential)."""
        return discretize_zoh(self.affine_model(x_lin), self.dt)

    def _build_discretisation(self) -> None:
        nx = self.nx
        n = 2 * nx
        M = np.zeros((n, n))
        M[:nx, :nx] = self.A0 * self.dt
        M[:nx, nx:] = np.eye(nx) * self.dt
        deltas = []
        for j in range(3):
            E = np.zeros_like(M)
            E[:nx, :nx] = self.Aphi[j] * self.dt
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
        # Rows: monomials (q̇_1, q̇_2, q̇_3, q̇_1q̇_1, q̇_1q̇_2, …, q̇_3q̇_3); columns: [A_d | Γ].
        self._series0 = base[:nx, :].ravel()
        self._series = np.stack([blk[:nx, :].ravel() for blk in first + second])

    def discretize_series(self, x_lin: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Second-order series ZOH at the states ``x_lin`` (M, nx) (see module docstring).

        Returns Ad (M, nx, nx), Bd (M, nx, n), cd (M, nx) (no load torque).
        """
        Ad, Bd, _, cd = self.discretize_series_with_load(x_lin)
        return Ad, Bd, cd

    def discretize_series_with_load(
        self, x_lin: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """:meth:`discretize_series` plus the load-torque input matrix.

        Returns Ad (M, nx, nx), Bd (M, nx, n), Bwd (M, nx, n), cd (M, nx); a load torque w
        held over the interval adds Bwd·w to the affine term (Bwd = Γ·Bw, as Bd = Γ·B).
        """
        nx = self.nx
        phi = x_lin[:, :3]
        mono = np.concatenate([phi, (phi[:, :, None] * phi[:, None, :]).reshape(-1, 9)], axis=1)
        blocks = (self._series0 + mono @ self._series).reshape(-1, nx, 2 * nx)
        Ad, Gamma = blocks[:, :, :nx], blocks[:, :, nx:]
        Bd = Gamma @ self.B
        Bwd = Gamma @ self.Bw
        cd = np.einsum("mij,mj->mi", Gamma, self.affine_term(x_lin))
        return Ad, Bd, Bwd, cd


def monomials(v: FloatArray, a: FloatArray) -> FloatArray:
    """The feed-forward monomials (v, a, v⊗v) of rows v, a (M, 3): shape (M, 15)."""
    m = v.shape[0]
    return np.concatenate([v, a, (v[:, :, None] * v[:, None, :]).reshape(m, 9)], axis=1)
