"""Discretisation of one control interval of the platform model, for a stiff system.

The electrical pole (≈ −5450 1/s) makes every explicit Runge–Kutta scheme unstable at a control
period of 1–20 ms (RK4 needs |λ·dt| < 2.79, i.e. dt < 0.5 ms). The model is therefore
discretised with one Radau IIA step per control interval: an implicit, L-stable collocation
scheme (stage order d, order 2d − 1) whose stability function tends to 0 as λ·dt → −∞, so the
fast current is damped exactly as it is physically, while the mechanical modes are integrated
to order 2d − 1. Two equivalent transcriptions of it, and a reduced model
(:class:`Discretization`):

- ``COLLOCATION``: the d collocation states of every interval are NLP variables and the
  collocation equations NLP constraints (direct collocation). Sparse, SX, cheap to
  differentiate to second order; the IPOPT default.
- ``RADAU_SHOOTING``: multiple shooting on an implicit Radau step x_{k+1} = F(x_k, u_k) whose
  collocation equations are solved inside the function by Newton's method
  (:func:`casadi.rootfinder`, derivatives by the implicit-function theorem). Fewer NLP
  variables; the real-time iteration's default.

Accuracy at dt = 10 ms (tests/test_nmpc.py, against scipy's Radau at rtol 1e-10): the motor
speeds to 0.1–0.2 % of their change over the interval; the current just after a voltage jump
to |R(λ_e·dt)| ≈ 3.7 % of the jump, R(z) ≈ 2/|z| being the 2-stage Radau IIA damping of the
fast mode where the exact factor is exp(λ_e·dt) ≈ 1e-24, and damped by the same factor again
every further interval. More stages do not help there (R(z) ≈ c_d/|z| with c_d growing); the
constrained quasi-steady efforts (see :mod:`~mecanum_mpc.controllers.nmpc.transcription`) do not
depend on the predicted current at all.

Reduced model (``REDUCED_RK4``). Singular perturbation: with ε = L_A/R_A → 0 the current is
its quasi-steady value i = i_qs(φ, u) = (u − φ/k_n)/R_A, leaving the 3-state mechanical model
J·φ̇ = k_m·i_qs − b·φ − M_w/n − K⁻ᵀ·c(u*). Without the electrical pole it is not stiff (poles
≈ −8, −8, −28 1/s, |λ·dt| ≤ 0.3 at 10 ms), so explicit RK4 at dt is accurate (local error
≈ (λ·dt)⁵/120 ≈ 1e-5). Its error is the neglected lag of the current: after a voltage jump the
real current needs ≈ L_A/R_A to get to i_qs, so the speed change of that interval is
overestimated by ≈ L_A/(R_A·dt) ≈ 1.8 % at dt = 10 ms (measured 1.3–1.6 %, tests/test_nmpc.py),
and by a vanishing amount in intervals without a voltage jump. Predicted currents are i_qs.
"""

from __future__ import annotations

import enum

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from mecanum_mpc.casadi_lock import builds_casadi
from mecanum_mpc.model import N_STATES, PlatformModel

FloatArray = NDArray[np.float64]

NEWTON_RESIDUAL_TOLERANCE = 1e-6
"""Largest collocation residual (∞-norm, states scaled by dt: rad/s and A) of a Radau step
counted as converged. The Newton solve aims at 1e-10 in at most 8 iterations; from the
previous state as the initial guess it converges in 2–4 on this model, so a residual above
1e-6 means it stopped before converging (a far-off guess, or non-finite data) [-]."""


class Discretization(enum.Enum):
    """How each control interval of the stiff model is discretised (see module docstring)."""

    COLLOCATION = "collocation"  # Radau IIA collocation states are NLP variables
    RADAU_SHOOTING = "radau_shooting"  # implicit Radau IIA step solved inside the function
    REDUCED_RK4 = "reduced_rk4"  # currents eliminated (i = i_qs), 3 states, explicit RK4

    @property
    def n_states(self) -> int:
        """Number of states the transcription carries per node (6, or 3 for the reduced)."""
        return 3 if self is Discretization.REDUCED_RK4 else N_STATES


def radau_collocation(degree: int) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Radau IIA collocation on [0, 1]: points τ, derivative matrix C and end weights D.

    Returns
    -------
    tau : shape (d + 1,)  τ_0 = 0 then the d Radau points (τ_d = 1)
    C : shape (d + 1, d + 1)  dℓ_j/dτ at τ_r: ẋ(τ_r)·h ≈ Σ_j C[j, r]·X_j
    D : shape (d + 1,)  ℓ_j(1): x(1) = Σ_j D[j]·X_j (for Radau D = e_d)
    """
    if degree < 1 or degree > 9:
        raise ValueError(f"collocation degree must be in 1..9, got {degree!r}")
    tau = np.append(0.0, ca.collocation_points(degree, "radau"))
    C = np.zeros((degree + 1, degree + 1))
    D = np.zeros(degree + 1)
    for j in range(degree + 1):
        basis = np.poly1d([1.0])
        for r in range(degree + 1):
            if r != j:
                basis *= np.poly1d([1.0, -tau[r]]) / (tau[j] - tau[r])
        D[j] = basis(1.0)
        deriv = np.polyder(basis)
        for r in range(degree + 1):
            C[j, r] = deriv(tau[r])
    return tau, C, D


def _radau_newton(model: PlatformModel, dt: float, degree: int) -> tuple:
    """The collocation residual of one Radau IIA step and the Newton solver of its stages.

    Returns the SX symbols (v, x, u, w), the residual function R(v, (x, u, w)) whose root v
    are the d stage states, the rootfinder v = solver(v_0, (x, u, w)) and the end weights D.
    """
    if not (np.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt must be a positive finite time in s, got {dt!r}")
    _, C, D = radau_collocation(degree)
    ns, nu = model.n_states, model.n_inputs
    x = ca.SX.sym("x", ns)
    u = ca.SX.sym("u", nu)
    w = ca.SX.sym("w", model.n_disturbances)
    v = ca.SX.sym("v", ns * degree)
    pts = [x] + [v[ns * r : ns * (r + 1)] for r in range(degree)]
    res = []
    for r in range(1, degree + 1):
        slope = sum(C[j, r] * pts[j] for j in range(degree + 1))
        res.append(slope - dt * model.ode(pts[r], u, w))
    residual = ca.vertcat(*res)
    fn = ca.Function("radau_residual", [v, ca.vertcat(x, u, w)], [residual])
    solver = ca.rootfinder(
        "radau_newton",
        "fast_newton",
        fn,
        {"abstol": 1e-10, "abstolStep": 1e-12, "max_iter": 8, "error_on_fail": False},
    )
    return (v, x, u, w), fn, solver, D


def _radau_end(D: FloatArray, x: ca.MX, v: ca.MX) -> ca.MX:
    ns = x.numel()
    ends = [x] + [v[ns * r : ns * (r + 1)] for r in range(len(D) - 1)]
    return sum(D[j] * ends[j] for j in range(len(D)))


def _mx_symbols(model: PlatformModel) -> tuple[ca.MX, ca.MX, ca.MX]:
    """MX symbols of one interval's state, voltages and load torques, sized by the model."""
    return (
        ca.MX.sym("x", model.n_states),
        ca.MX.sym("u", model.n_inputs),
        ca.MX.sym("w", model.n_disturbances),
    )


@builds_casadi
def radau_step(model: PlatformModel, dt: float, degree: int = 3) -> ca.Function:
    """One implicit Radau IIA step of ``model.ode``: F(x, u, w) -> x(t + dt).

    The d collocation states solve Σ_j C[j, r]·X_j = dt·f(X_r, u, w), r = 1..d, by Newton's
    method started from X_r = x. Derivatives follow from the implicit-function theorem.
    """
    _, _, solver, D = _radau_newton(model, dt, degree)
    xm, um, wm = _mx_symbols(model)
    vsol = solver(ca.repmat(xm, degree, 1), ca.vertcat(xm, um, wm))
    x_next = _radau_end(D, xm, vsol)
    return ca.Function("radau_step", [xm, um, wm], [x_next], ["x", "u", "w"], ["x_next"])


@builds_casadi
def radau_step_checked(model: PlatformModel, dt: float, degree: int = 2) -> ca.Function:
    """:func:`radau_step` with the convergence of its Newton solve: F(x, u, w) -> (x⁺, r).

    ``fast_newton`` runs with ``error_on_fail=False`` (a failed solve must not raise inside an
    NLP or a control step), so it returns its last iterate whether or not it converged. r is
    the ∞-norm of the collocation residual at the stages it returned  [rad/s, A] (the residual
    is dt·ẋ-scaled states); the step is trustworthy when r <= :data:`NEWTON_RESIDUAL_TOLERANCE`.
    """
    _, residual, solver, D = _radau_newton(model, dt, degree)
    xm, um, wm = _mx_symbols(model)
    z = ca.vertcat(xm, um, wm)
    vsol = solver(ca.repmat(xm, degree, 1), z)
    outputs = [_radau_end(D, xm, vsol), ca.norm_inf(residual(vsol, z))]
    return ca.Function(
        "radau_step_checked", [xm, um, wm], outputs, ["x", "u", "w"], ["x_next", "residual"]
    )


@builds_casadi
def radau_steps_jacobian(model: PlatformModel, dt: float, degree: int, count: int) -> ca.Function:
    """``count`` independent :func:`radau_step` calls with their Jacobians, solved together.

    F(X, U, W) -> (X_next, J, r): X (nx, c), U (nu, c), W (nw, c) column k for interval k
    (c = ``count``; nx = 6, nu = nw = 3 for the paper's robot, the model's sizes otherwise);
    X_next (nx, c); J (nx·c, nx + nu) with rows nx·k.. = ∂x_next,k/∂(x_k, u_k); r the ∞-norm of the
    collocation residual at the returned stages (the Newton solve does not raise when it fails
    to converge, so the caller checks r against :data:`NEWTON_RESIDUAL_TOLERANCE`).

    The stages of all intervals are one block-diagonal Newton system (one sparse
    factorisation per iteration for all of them, converged to the same residual tolerance as
    :func:`radau_step`), and the Jacobian follows from the implicit-function theorem at that
    root, ∂v_k/∂(x_k, u_k) = −R_v⁻¹·R_(x,u), as one block-diagonal solve with the nine
    directions of every interval stacked. That is what differentiating ``radau_step.map(n)``
    computes, but CasADi's derivative of the mapped step re-enters the Newton solve and
    factorises per interval and direction block: at N = 25, d = 2 ≈ 550 µs for step and
    Jacobian that way, ≈ 260 µs with one factorisation per interval, ≈ 190 µs batched. The
    solve uses CasADi's own sparse QR (as fast as csparse here, and it code-generates).
    """
    if not (np.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt must be a positive finite time in s, got {dt!r}")
    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        raise ValueError(f"count must be an integer >= 1, got {count!r}")
    _, C, D = radau_collocation(degree)
    ns, nu, nw = model.n_states, model.n_inputs, model.n_disturbances
    m = ns * degree
    X = ca.SX.sym("x", ns, count)
    U = ca.SX.sym("u", nu, count)
    W = ca.SX.sym("w", nw, count)
    V = ca.SX.sym("v", m, count)
    residuals, sensitivities = [], []
    for k in range(count):
        pts = [X[:, k]] + [V[ns * r : ns * (r + 1), k] for r in range(degree)]
        res = ca.vertcat(
            *[
                sum(C[j, r] * pts[j] for j in range(degree + 1))
                - dt * model.ode(pts[r], U[:, k], W[:, k])
                for r in range(1, degree + 1)
            ]
        )
        residuals.append(res)
        sensitivities.append(ca.jacobian(res, ca.vertcat(X[:, k], U[:, k])))
    v, z = ca.vec(V), ca.vertcat(ca.vec(X), ca.vec(U), ca.vec(W))
    residual = ca.vertcat(*residuals)
    residual_fn = ca.Function("radau_residuals", [v, z], [residual])
    solver = ca.rootfinder(
        "radau_newton_batch",
        "fast_newton",
        residual_fn,
        {"abstol": 1e-10, "abstolStep": 1e-12, "max_iter": 8, "error_on_fail": False},
    )
    jacobians = ca.Function(
        "radau_residual_jacobians", [v, z], [ca.jacobian(residual, v), ca.vertcat(*sensitivities)]
    )
    xm = ca.MX.sym("x", ns, count)
    um = ca.MX.sym("u", nu, count)
    wm = ca.MX.sym("w", nw, count)
    zm = ca.vertcat(ca.vec(xm), ca.vec(um), ca.vec(wm))
    vsol = solver(ca.vec(ca.repmat(xm, degree, 1)), zm)
    r_v, r_xu = jacobians(vsol, zm)
    dv = -ca.solve(r_v, r_xu, "qr")  # CasADi's own sparse QR: code-generates for ``jit``

    def stage_rows(r: int) -> list[int]:  # rows of stage r (1..d) of every interval
        return [m * k + ns * (r - 1) + i for k in range(count) for i in range(ns)]

    x_next = D[0] * ca.vec(xm) + sum(D[r] * vsol[stage_rows(r)] for r in range(1, degree + 1))
    eye = ca.repmat(ca.DM.eye(ns + nu)[:ns, :], count, 1)
    jac = D[0] * eye + sum(D[r] * dv[stage_rows(r), :] for r in range(1, degree + 1))
    return ca.Function(
        "radau_steps_jacobian",
        [xm, um, wm],
        [ca.reshape(x_next, ns, count), jac, ca.norm_inf(residual_fn(vsol, zm))],
        ["x", "u", "w"],
        ["x_next", "jac_xu", "residual"],
    )


@builds_casadi
def reduced_rk4_step(model: PlatformModel, dt: float, substeps: int = 1) -> ca.Function:
    """One RK4 step of the reduced (quasi-steady-current) model: F(q̇, u, w) -> q̇(t + dt).

    q̇ = φ for the paper's robot (the argument keeps its name ``phi``), ν for n >= 4.

    Parameters
    ----------
    model : the platform model (its ``ode`` with the current replaced by i_qs)
    dt : interval [s]
    substeps : RK4 steps per interval
    """
    if not (np.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt must be a positive finite time in s, got {dt!r}")
    phi = ca.SX.sym("phi", 3)
    u = ca.SX.sym("u", model.n_inputs)
    w = ca.SX.sym("w", model.n_disturbances)
    zero_current = ca.SX.zeros(model.n_inputs)

    def rate(speeds: ca.SX) -> ca.SX:
        # The model's quasi-steady current at the motor speeds of q̇ (φ = q̇ for n = 3).
        current = model.quasi_steady_current(
            model.motor_speeds(ca.vertcat(speeds, zero_current)), u
        )
        return model.ode(ca.vertcat(speeds, current), u, w)[:3]

    h = dt / substeps
    y = phi
    for _ in range(substeps):
        k1 = rate(y)
        k2 = rate(y + 0.5 * h * k1)
        k3 = rate(y + 0.5 * h * k2)
        k4 = rate(y + h * k3)
        y = y + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("reduced_rk4_step", [phi, u, w], [y], ["phi", "u", "w"], ["phi_next"])


class BufferedFunction:
    """Evaluate a dense-output :class:`casadi.Function` through fixed numpy buffers.

    Avoids the DM conversions of a normal call (≈ 50–100 µs for NLP-sized vectors); outputs
    are the nonzeros in CasADi's column-major order, copied on return.
    """

    def __init__(self, function: ca.Function) -> None:
        self.function = function
        self._args = [np.zeros(function.nnz_in(i)) for i in range(function.n_in())]
        self._res = [np.zeros(function.nnz_out(i)) for i in range(function.n_out())]
        self._buffer, self._eval = function.buffer()
        for i, arr in enumerate(self._args):
            self._buffer.set_arg(i, memoryview(arr))
        for i, arr in enumerate(self._res):
            self._buffer.set_res(i, memoryview(arr))

    def __call__(self, *args: FloatArray) -> list[FloatArray]:
        for dst, src in zip(self._args, args, strict=True):
            dst[:] = np.ravel(src)
        self._eval()
        return [r.copy() for r in self._res]
