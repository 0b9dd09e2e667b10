"""The linearised MPC's per-step numbers as CasADi functions, for the generated C.

Each function here is the symbolic form of one piece of
:class:`~mecanum_mpc.controllers.lmpc.qp_data.LMPCQPData` and
:class:`~mecanum_mpc.controllers.lmpc.prediction.PredictionModel` in the OPERATING_POINT mode
(one linearisation point for the whole horizon), built from the *same* numbers the Python
controller holds (its identified structure, the series ZOH's stacked blocks, the feed-forward
map, the layout's index maps and scaling), so the generated C computes what the Python step
computes, in the same order of products up to rounding:

- ``<p>_qp_matrix(x_lin, ratio) -> a_data``: A's scaled CSC values of the model linearised at
  x_lin (series ZOH A_d, B_d and the friction rows, :meth:`LMPCQPData.linearize`);
- ``<p>_qp_vectors(x0, v_ref, a_ref, u_prev, w, ratio, x_lin) -> (q, l, u)``
  (:meth:`LMPCQPData.cost_vector`, :meth:`~LMPCQPData.refresh`, :meth:`~LMPCQPData.bounds`);
- ``<p>_warm_shift(z, x0, x_lin, w) -> z⁺``: :meth:`LMPCQPData.shifted_primal`;
- ``<p>_warm_plain(x0, u_prev) -> z``: :meth:`LMPCQPData.initial_primal`;
- ``<p>_check_step(x0, u, w) -> (x1, residual, e0, e1)``: the model check's Radau step and
  the efforts it bounds (:class:`~mecanum_mpc.controllers.fallback.InputCheck`);
- ``<p>_brake_ends`` and ``<p>_brake_efforts``: the braking law's two model evaluations
  (:class:`~mecanum_mpc.controllers.fallback.SafeBrake`).

Arrays cross as flat vectors: ``v_ref``, ``a_ref`` row-major (N+1, 3).
"""

from __future__ import annotations

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from mecanum_mpc.controllers.discretization import radau_step_checked

FloatArray = NDArray[np.float64]

__all__ = ["lmpc_functions"]


def _dm(a: FloatArray) -> ca.DM:
    return ca.DM(np.atleast_2d(np.asarray(a, dtype=float)))


def _rowmajor(v: ca.SX, rows: int, cols: int) -> ca.SX:
    """A flat row-major vector as a (rows, cols) matrix."""
    return ca.reshape(v, cols, rows).T


def _bilinear(x: ca.SX, half_map: FloatArray) -> ca.SX:
    """:func:`~mecanum_mpc.controllers.lmpc.structure.bilinear` of one state (column)."""
    nx = x.numel()
    prod = ca.vertcat(*[x[j] * x[c] for j in range(3) for c in range(nx)])
    return ca.mtimes(_dm(half_map).T, prod)


class _Model:
    """The linearisation at one point x_lin (symbolic), as LMPCQPData.linearize has it."""

    def __init__(self, ctrl: object, x_lin: ca.SX, ratio: ca.SX) -> None:
        pred, rows = ctrl.prediction, ctrl._rows
        nx = ctrl.nx
        phi = x_lin[:3]
        mono = ca.vertcat(phi, *[phi[j] * phi[m] for j in range(3) for m in range(3)])
        flat = _dm(pred._series0).T + ca.mtimes(_dm(pred._series).T, mono)
        blocks = _rowmajor(flat, nx, 2 * nx)
        self.Ad, gamma = blocks[:, :nx], blocks[:, nx:]
        self.Bd = ca.mtimes(gamma, _dm(pred.B))
        self.Bwd = ca.mtimes(gamma, _dm(pred.Bw))
        affine = _dm(pred.c0).T - _bilinear(x_lin, pred._half_bilinear)
        self.cd = ca.mtimes(gamma, affine)
        # Friction parts: D (n, nx), const (n,) each; then the rows per sign (combine).
        parts = []
        for p in rows.parts:
            D = _dm(p.D0) + sum(phi[j] * _dm(p.Dphi[j]) for j in range(3))
            const = _dm(p.e0).T - _bilinear(x_lin, p._half_bilinear)
            parts.append((D, const))
        if not rows.load_transfer:
            self.fric_D, self.fric_c = [parts[0][0]], [parts[0][1]]
        else:
            (df, cf), (dl, cl) = parts
            k = rows.bound * ratio
            self.fric_D, self.fric_c = [], []
            for sign in (-1.0, 1.0):
                ks = sign * k
                self.fric_D.append(df + ca.repmat(ks, 1, nx) * dl)
                self.fric_c.append(cf + ks * cl)

    def input_matrix(self, rows: object, ratio: ca.SX) -> list[ca.SX]:
        """∂row/∂u per sign (:meth:`FrictionRows.input_matrix`)."""
        return _signed_matrices(rows, ratio, "Eu")

    def load_matrix(self, rows: object, ratio: ca.SX) -> list[ca.SX]:
        """∂row/∂w per sign (:meth:`FrictionRows.load_matrix`)."""
        return _signed_matrices(rows, ratio, "Ew")


def _signed_matrices(rows: object, ratio: ca.SX, name: str) -> list[ca.SX]:
    """The rows' matrix ``name`` (Eu or Ew): as it is at constant loads; with load transfer,
    one per row of the pair F − b·μ_i·N_i(a) and F + b·μ_i·N_i(a)."""
    if not rows.load_transfer:
        return [_dm(getattr(rows.parts[0], name))]
    f, ell = rows.parts
    k = rows.bound * ratio
    n = ratio.numel()
    return [
        _dm(getattr(f, name)) + ca.repmat(s * k, 1, n) * _dm(getattr(ell, name))
        for s in (-1.0, 1.0)
    ]


def _matrix_function(ctrl: object, prefix: str) -> ca.Function:
    lay, rows = ctrl.layout, ctrl._rows
    N, nx, nu = ctrl.horizon, ctrl.nx, ctrl.nu
    x_lin, ratio = ca.SX.sym("x_lin", nx), ca.SX.sym("ratio", nu)
    mod = _Model(ctrl, x_lin, ratio)
    vals = [ca.SX(float(v)) for v in lay.coo_values]

    def put(sl: slice, shape: tuple[int, ...], value_of) -> None:
        for flat, idx in enumerate(np.ndindex(*shape)):
            vals[sl.start + flat] = value_of(idx)

    put(lay.slot_ad, (N, nx, nx), lambda i: mod.Ad[i[1], i[2]])
    put(lay.slot_bd, (N, nx, nu), lambda i: mod.Bd[i[1], i[2]])
    n_end, cols = len(lay.friction_ends), list(lay.effort_columns)
    S = len(mod.fric_D)
    put(
        lay.slot_friction,
        (N, n_end, lay.n_sign, nu, len(cols)),
        lambda i: mod.fric_D[min(i[2], S - 1)][i[3], cols[i[4]]],
    )
    eu = mod.input_matrix(rows, ratio)
    put(
        lay.slot_friction_u,
        (N, n_end, lay.n_sign, nu, nu),
        lambda i: eu[min(i[2], len(eu) - 1)][i[3], i[4]],
    )
    factor = lay._factor
    a_data = ca.vertcat(*[vals[p] * float(factor[k]) for k, p in enumerate(lay.perm)])
    return ca.Function(f"{prefix}_qp_matrix", [x_lin, ratio], [a_data], ["x_lin", "ratio"], ["a"])


def _vectors_function(ctrl: object, prefix: str) -> ca.Function:
    lay, data, rows = ctrl.layout, ctrl._data, ctrl._rows
    N, nx, nu = ctrl.horizon, ctrl.nx, ctrl.nu
    x0, u_prev = ca.SX.sym("x0", nx), ca.SX.sym("u_prev", nu)
    v_flat, a_flat = ca.SX.sym("v_ref", 3 * (N + 1)), ca.SX.sym("a_ref", 3 * (N + 1))
    w, ratio, x_lin = ca.SX.sym("w", nu), ca.SX.sym("ratio", nu), ca.SX.sym("x_lin", nx)
    mod = _Model(ctrl, x_lin, ratio)
    V, A = _rowmajor(v_flat, N + 1, 3), _rowmajor(a_flat, N + 1, 3)

    def feats(k: int) -> ca.SX:  # (1, 15): (v, a, v⊗v) of preview row k
        v = V[k, :]
        return ca.horzcat(v, A[k, :], *[v[j] * v[m] for j in range(3) for m in range(3)])

    # Cost vector (LMPCQPData.cost_vector).
    q = [ca.SX(0.0) for _ in range(lay.n)]
    if lay.s_cols is not None:
        price = ctrl.config.tuning.constraints.friction_l1_penalty
        for c in lay.s_cols:
            q[int(c)] = ca.SX(price * float(lay.col_scale[c]))
    ff_const = _dm(data._ff_g0) + ca.mtimes(w.T, _dm(data._ff_gw))  # (1, nx + 2n)
    q_ff_const = ff_const[:, data._cols_u] * _dm(data._q_voltage)
    q_term_const = ca.mtimes(ff_const[:, :nx], _dm(data._q_t).T)
    for k in range(1, N):
        row = ca.mtimes(V[k, :], _dm(data._q_velocity))
        for j in range(nx):
            q[nx * k + j] = row[j]
    u0 = int(lay.u_cols[0, 0])
    for k in range(N):
        row = ca.mtimes(feats(k), _dm(data._q_ff_map)) + q_ff_const
        if k == 0:
            row = row + _dm(data._q_rate) * u_prev.T
        for j in range(nu):
            q[u0 + nu * k + j] = row[j]
    last = ca.mtimes(feats(N), _dm(data._q_terminal_map)) + q_term_const
    for j in range(nx):
        q[nx * N + j] = last[j]
    # Bounds (LMPCQPData.refresh, .bounds).
    lo = [ca.SX(float(v)) for v in data.lo]
    hi = [ca.SX(float(v)) for v in data.hi]
    for j in range(nx):
        lo[j] = hi[j] = x0[j] * float(data._rs_init[j])
    rhs = -(mod.cd + ca.mtimes(mod.Bwd, w))
    for k in range(N):
        for j in range(nx):
            r = nx + nx * k + j
            lo[r] = hi[r] = rhs[j] * float(data._rs_dyn[nx * k + j])
    lm = mod.load_matrix(rows, ratio)
    S = len(mod.fric_c)
    const = [mod.fric_c[s] + ca.mtimes(lm[min(s, len(lm) - 1)], w) for s in range(S)]
    cons = ctrl.config.tuning.constraints
    if not cons.friction_limit:
        upper, lower = ca.DM.ones(nu) * 1e30, -ca.DM.ones(nu) * 1e30
    elif rows.load_transfer:
        upper = lower = ca.DM.zeros(nu)
    else:
        upper, lower = rows.bound * ratio, -rows.bound * ratio
    n_end = len(lay.friction_ends)
    for flat, (_k, _e, i) in enumerate(np.ndindex(N, n_end, nu)):
        r_up, r_lo = int(data._ir_fric_upper[flat]), int(data._ir_fric_lower[flat])
        hi[r_up] = (upper[i] - const[0][i]) * float(data._rs_fric_upper[flat])
        lo[r_lo] = (lower[i] - const[-1][i]) * float(data._rs_fric_lower[flat])
    if data._rate_step is not None:
        umax, step = data._u_max, data._rate_step
        for j, r in enumerate(np.atleast_1d(data._ir_u0)):
            rs = float(np.atleast_1d(data._rs_u0)[j])
            lo[int(r)] = ca.fmax(-umax, u_prev[j] - step) * rs
            hi[int(r)] = ca.fmin(umax, u_prev[j] + step) * rs
    return ca.Function(
        f"{prefix}_qp_vectors",
        [x0, v_flat, a_flat, u_prev, w, ratio, x_lin],
        [ca.vertcat(*q), ca.vertcat(*lo), ca.vertcat(*hi)],
        ["x0", "v_ref", "a_ref", "u_prev", "w", "ratio", "x_lin"],
        ["q", "l", "u"],
    )


def _warm_functions(ctrl: object, prefix: str) -> list[ca.Function]:
    lay, data = ctrl.layout, ctrl._data
    N, nx, nu = ctrl.horizon, ctrl.nx, ctrl.nu
    z_prev, x0 = ca.SX.sym("z", lay.n), ca.SX.sym("x0", nx)
    w, x_lin, u_prev = ca.SX.sym("w", nu), ca.SX.sym("x_lin", nx), ca.SX.sym("u_prev", nu)
    ratio = ca.SX.zeros(nu)  # the dynamics do not depend on it
    mod = _Model(ctrl, x_lin, ratio)
    z = [z_prev[int(i)] for i in lay.z_shift]
    sx, su = data._x_scale, data._u_scale
    for j in range(nx):
        z[j] = x0[j] / float(sx[j])
    xp0, up0 = data._x_cols_prev.start, data._u_cols_last.start
    x_prev = ca.vertcat(*[z[xp0 + j] * float(sx[j]) for j in range(nx)])
    u_last = ca.vertcat(*[z[up0 + j] * float(su[j]) for j in range(nu)])
    rhs_last = -(mod.cd + ca.mtimes(mod.Bwd, w))
    x_n = ca.mtimes(mod.Ad, x_prev) + ca.mtimes(mod.Bd, u_last) - rhs_last
    for j in range(nx):
        z[nx * N + j] = x_n[j] / float(sx[j])
    shift = ca.Function(
        f"{prefix}_warm_shift",
        [z_prev, x0, x_lin, w],
        [ca.vertcat(*z)],
        ["z", "x0", "x_lin", "w"],
        ["z_next"],
    )
    zp = [ca.SX(0.0) for _ in range(lay.n)]
    for k in range(N + 1):
        for j in range(nx):
            zp[int(lay.x_cols[k, j])] = x0[j] / float(lay.col_scale[lay.x_cols[k, j]])
    for k in range(N):
        for j in range(nu):
            zp[int(lay.u_cols[k, j])] = u_prev[j] / float(lay.col_scale[lay.u_cols[k, j]])
    plain = ca.Function(f"{prefix}_warm_plain", [x0, u_prev], [ca.vertcat(*zp)])
    return [shift, plain]


def _fallback_functions(ctrl: object, prefix: str) -> list[ca.Function]:
    model = ctrl.model
    n = model.n_wheels
    x, u, w = (ca.MX.sym(s, k) for s, k in (("x", model.n_states), ("u", n), ("w", n)))
    step = radau_step_checked(model, ctrl.sample_time_s, 2)
    x1, residual = step(x, u, w)
    if ctrl.config.tuning.constraints.between_samples:
        e0 = model.friction_effort_quasi_steady(x, u, w)
        e1 = model.friction_effort_quasi_steady(x1, u, w)
    else:
        e0 = e1 = model.friction_effort(x1, w)
    check = ca.Function(
        f"{prefix}_check_step",
        [x, u, w],
        [x1, residual, e0, e1],
        ["x0", "u", "w"],
        ["x1", "residual", "e0", "e1"],
    )
    ends = ctrl.brake._ends.function
    efforts = ctrl.brake._efforts.function
    return [
        check,
        _renamed(ends, f"{prefix}_brake_ends"),
        _renamed(efforts, f"{prefix}_brake_efforts"),
    ]


def _renamed(f: ca.Function, name: str) -> ca.Function:
    args = [ca.MX.sym(f"a{i}", f.sparsity_in(i)) for i in range(f.n_in())]
    out = f(*args)
    return ca.Function(name, args, list(out) if isinstance(out, (list, tuple)) else [out])


def lmpc_functions(ctrl: object, prefix: str) -> list[ca.Function]:
    """Every CasADi function the generated LMPC calls (see the module docstring)."""
    return [
        _matrix_function(ctrl, prefix),
        _vectors_function(ctrl, prefix),
        *_warm_functions(ctrl, prefix),
        *_fallback_functions(ctrl, prefix),
    ]
