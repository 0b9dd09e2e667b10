"""The linearised MPC's QP condensed: the states eliminated, for a dense active-set solver.

The sparse QP of :mod:`~mecanum_mpc.controllers.lmpc.qp_layout`, in the scaled variables OSQP
sees (z̃ = D_c⁻¹·z, rows scaled by D_r, P̃ = D_c·P·D_c; the same q̃, l̃, ũ and the same values
of Ã the OSQP path builds: this module reads them, it derives nothing from the model)::

    min ½·z̃ᵀP̃z̃ + q̃ᵀz̃   s.t.  l̃ <= Ã·z̃ <= ũ,      z̃ = (x̃_0..x̃_N, ũ_0..ũ_{N−1}, s̃_0..s̃_{N−1})

Formulation (task CD's C condensing follows it to the letter):

- **Variables** w = (ũ_0, …, ũ_{N−1}, s̃_0, …, s̃_{N−1}): the layout's columns after the states, in
  the layout's order (n·N voltages, then N slacks when soft; 75 + 25 = 100 for the paper's
  robot at N = 25). The states are eliminated.
- **Equality rows** (init and dynamics, the first nx·(N+1) rows, right-hand side e = l̃ of those
  rows): row block 0 is d_0 ⊙ x̃_0 = e_0, row block k+1 is Ã_k·x̃_k + B̃_k·ũ_k + d_{k+1} ⊙ x̃_{k+1}
  = e_{k+1} (d the scaled diagonal of the ±I blocks, ±1 up to the scaling's rounding). The block
  forward recursion x̃_{k+1} = (e_{k+1} − Ã_k·x̃_k − B̃_k·ũ_k) / d_{k+1} gives

      x̃ = T·ũ + Φ·x̃_0 + t_b,   T (nx·(N+1), n·N) block lower triangular, Φ (nx·(N+1), nx)

  (Φ the free response to the measured state, e_0 = d_0 ⊙ x̃_0; t_b the response to the dynamics
  rows' e_1..e_N, the linearisation's affine terms and the load torque), T and Φ computed at a
  re-linearisation in O(N²) small blocks (:meth:`CondensedQP.relinearize`), t_b when e_1..e_N
  change (a refresh: re-linearisation, load torque), one block recursion.
- **Cost** ½·wᵀHw + fᵀw with H = P̃_ww + Tᵀ·Q̃·T (Q̃ the block-diagonal state part of P̃; P̃ has
  no state–input cross terms, checked) and f = q̃_w + [Tᵀ·q̃_x + Tᵀ·Q̃·(Φ·x̃_0 + t_b) ; 0].
- **Simple bounds** (DAQP's first n_w constraints, one per variable of w): the rows with a single
  entry a on a w column, the voltage rows (ũ_k, row 0 also carrying the rate limit to u_{−1})
  and the slack rows (s̃_k >= 0): l̃_r/a <= w_j <= ũ_r/a (a > 0, checked). A variable without
  such a row is unbounded (±1e30).
- **General rows** G·w within [l̃ − g, ũ − g], every other inequality row in the layout's order
  (friction, rate, current): G = Ã_ix·T + Ã_iw and g = Ã_ix·(Φ·x̃_0 + t_b), Ã_ix and Ã_iw the
  rows' state and w columns.
- Bounds beyond ±1e30 (OSQP's and DAQP's infinity) are clipped to it.

Per step only x̃_0, q̃ and the bounds change (and at a refresh e_1..e_N):
:meth:`CondensedQP.vectors` is four small dense products (f, g) and some slicing. The
solution maps back to the sparse QP's z̃ by :meth:`CondensedQP.primal`, and DAQP's
multipliers to the sparse QP's inequality rows by :meth:`CondensedQP.inequality_duals` (the
sign convention of OSQP's y: > 0 at an upper, < 0 at a lower bound); :meth:`CondensedQP.outcome`
does both when they are read (:mod:`~mecanum_mpc.controllers.lmpc.deferred_plan`): T, Φ and t_b
are new arrays at every re-linearisation and refresh, never written into afterwards.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from mecanum_mpc.controllers.lmpc.deferred_plan import DeferredOutcome, Recovery
from mecanum_mpc.controllers.lmpc.qp_layout import QPLayout

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

__all__ = ["INFINITY", "CondensedQP", "full_hessian"]

INFINITY = 1e30
"""Bounds at or beyond this magnitude are absent (OSQP_INFTY, DAQP_INF)."""


def full_hessian(p: sp.spmatrix) -> FloatArray:
    """The dense symmetric Hessian of a QP's P: OSQP's form is the upper triangle, which is
    mirrored; a full matrix is taken as it is. ValueError if the result is not symmetric."""
    P = sp.csc_matrix(p).toarray()
    full = P + P.T - np.diag(np.diag(P)) if not np.any(np.tril(P, -1)) else P
    if not np.array_equal(full, full.T):
        raise ValueError("P must be symmetric (or its upper triangle)")
    return full


def _positions(layout: QPLayout) -> IntArray:
    """(m, n) index of each structural entry of Ã in ``layout.a_data()``'s order, −1 where
    the pattern has none."""
    pos = np.full((layout.m, layout.n), -1, dtype=np.int64)
    cols = np.repeat(np.arange(layout.n), np.diff(layout.a_indptr))
    pos[layout.a_indices, cols] = np.arange(layout.a_indices.size)
    return pos


class CondensedQP:
    """The condensing of a layout's scaled QP (module docstring), with persistent buffers.

    Parameters
    ----------
    layout : the QP's fixed layout (velocity tracking: a pose layout raises ``ValueError``)
    p_scaled : P̃, the scaled cost matrix as OSQP gets it (its upper triangle, or all of it)

    Attributes
    ----------
    n_w : number of condensed variables (n·N + N soft, n·N hard)
    n_general : number of general rows
    simple_rows : shape (n_w,)  the layout row of each variable's simple bound (−1: none)
    general_rows : shape (n_general,)  the layout rows of G, in order
    H : shape (n_w, n_w)  the condensed Hessian of the last re-linearisation
    G : shape (n_general, n_w)  the general rows of the last re-linearisation
    f, upper, lower : shape (n_w,), (n_w + n_general,) ×2  the last step's vectors (DAQP's
        f, bupper, blower: simple bounds first)
    """

    def __init__(self, layout: QPLayout, p_scaled: sp.spmatrix) -> None:
        if layout.e_cols is not None:
            raise ValueError("the condensed QP supports velocity tracking only (no pose rows)")
        N, nx, nu = layout.horizon, layout.nx, layout.nu
        self.layout = layout
        self.horizon, self.nx, self.nu = N, nx, nu
        self.n_x = nx * (N + 1)
        self.n_u = nu * N
        self.n_w = layout.n - self.n_x
        n_x, n_w = self.n_x, self.n_w
        eq = layout.equality_rows
        if not np.array_equal(eq, np.arange(n_x)) or not np.array_equal(
            layout.x_cols.ravel(), np.arange(n_x)
        ):
            raise ValueError("the layout's states and equality rows must come first")
        if not np.array_equal(layout.u_cols.ravel(), n_x + np.arange(self.n_u)):
            raise ValueError("the layout's voltages must follow its states")
        pos = _positions(layout)
        self._pos_ad = np.stack(
            [pos[layout.rows_dyn[k][:, None], layout.x_cols[k][None, :]] for k in range(N)]
        )
        self._pos_bd = np.stack(
            [pos[layout.rows_dyn[k][:, None], layout.u_cols[k][None, :]] for k in range(N)]
        )
        diag_rows = np.concatenate([layout.rows_init[None], layout.rows_dyn])
        self._pos_d = pos[diag_rows, layout.x_cols]  # (N+1, nx)
        used = np.concatenate([self._pos_ad.ravel(), self._pos_bd.ravel(), self._pos_d.ravel()])
        if np.any(used < 0) or np.count_nonzero(pos[:n_x] >= 0) != used.size:
            raise ValueError("the equality rows must be the init and dynamics blocks alone")
        self._classify_rows(pos)
        self._cost_blocks(p_scaled)
        m_g = self.general_rows.size
        self.n_general = m_g
        self.H = np.zeros((n_w, n_w))
        self.G = np.zeros((m_g, n_w))
        self.f = np.zeros(n_w)
        self.upper = np.zeros(n_w + m_g)
        self.lower = np.zeros(n_w + m_g)
        self._T = np.zeros((N + 1, nx, self.n_u))
        self._phi = np.zeros((N + 1, nx, nx))
        self._tb = np.zeros((N + 1, nx))  # t_0 = 0: x̃_0 is Φ_0·x̃_0
        self._tb_flat = self._tb.reshape(-1)
        self._f_u = np.zeros(self.n_u)
        self._psi_b = np.zeros((N + 1, nx, N * nx))  # t_b = Ψ_b·e_1..N (uniform model)
        self._uniform = False
        self._toeplitz_maps()
        self.upper[:n_w] = INFINITY  # variables without a simple bound
        self.lower[:n_w] = -INFINITY
        self._relinearized = False
        self._base: tuple[FloatArray, ...] | None = None  # keep_base's vectors
        self._recovery: Recovery | None = None  # what a deferred plan is computed from

    def _toeplitz_maps(self) -> None:
        """Gather indices that fill T and Ψ_b of a uniform model from the powers X_m
        (``_recursion_uniform``): T[k, r, j, c] = X[k−1−j, r, nx + c] and Ψ_b[k, r, j, c] =
        X[k−1−j, r, nx + nu + c] for j < k, else the zero slot at the end of X's buffer."""
        N, nx, nu = self.horizon, self.nx, self.nu
        width = 2 * nx + nu
        self._powers_flat = np.zeros((N + 1) * nx * width + 1)  # the last entry stays 0
        self._powers = self._powers_flat[:-1].reshape(N + 1, nx, width)
        k, r, j = np.meshgrid(np.arange(N + 1), np.arange(nx), np.arange(N), indexing="ij")
        m = k - 1 - j
        base = np.where(m >= 0, (np.maximum(m, 0) * nx + r) * width, -1)  # (N+1, nx, N)

        def index(offset: int, cols: int) -> IntArray:
            idx = base[..., None] + offset + np.arange(cols)
            return np.where(base[..., None] >= 0, idx, self._powers_flat.size - 1).ravel()

        self._idx_T = index(nx, nu)
        self._idx_psi = index(nx + nu, nx)

    def _classify_rows(self, pos: IntArray) -> None:
        """Simple-bound rows (one entry, on a w column not yet bounded) and general rows."""
        n_x, n_w, m = self.n_x, self.n_w, self.layout.m
        simple = np.full(n_w, -1, dtype=np.int64)
        general = []
        for r in range(n_x, m):
            cols = np.flatnonzero(pos[r] >= 0)
            if cols.size == 1 and cols[0] >= n_x and simple[cols[0] - n_x] < 0:
                simple[cols[0] - n_x] = r
            else:
                general.append(r)
        self.simple_rows = simple
        self.general_rows = np.asarray(general, dtype=np.int64)
        bounded = simple >= 0
        self._bounded = np.flatnonzero(bounded)
        self._simple_bounded_rows = simple[bounded]
        self._pos_simple = pos[simple[bounded], n_x + self._bounded]
        gen = pos[self.general_rows]
        ix = gen[:, :n_x]
        r_ix, c_ix = np.nonzero(ix >= 0)
        # Ã_ix in CSR with a fixed pattern; its data gathered from a_data at a re-linearisation.
        self._pos_ix = ix[r_ix, c_ix]
        # np.nonzero lists (row, column) in row-major order: CSR's data order.
        indptr = np.searchsorted(r_ix, np.arange(self.general_rows.size + 1))
        self._a_ix = sp.csr_matrix(
            (np.zeros(r_ix.size), c_ix, indptr), shape=(self.general_rows.size, n_x)
        )
        iw = gen[:, n_x:]
        r_iw, c_iw = np.nonzero(iw >= 0)
        self._flat_iw = r_iw * self.n_w + c_iw  # into G's data (C order)
        self._pos_iw = iw[r_iw, c_iw]

    def _cost_blocks(self, p_scaled: sp.spmatrix) -> None:
        """Q̃_k (N+1, nx, nx) and P̃_ww from P̃; no state–w or cross-node state terms."""
        P_full = full_hessian(p_scaled)
        n_x, lay = self.n_x, self.layout
        Q = np.stack([P_full[np.ix_(c, c)] for c in lay.x_cols])
        xx = P_full[:n_x, :n_x].copy()
        for c in lay.x_cols:
            xx[np.ix_(c, c)] = 0.0
        if np.any(xx) or np.any(P_full[:n_x, n_x:]):
            raise ValueError("the condensing needs P̃ block-diagonal in the states, no x–w terms")
        self._Q = Q
        self._p_ww = P_full[n_x:, n_x:].copy()

    # At a re-linearisation -------------------------------------------------------------------
    def relinearize(self, a_data: FloatArray) -> None:
        """T, Φ, H, G and the simple bounds' coefficients from Ã's values (``layout.a_data()``).

        The block forward recursion over the N stages (module docstring; Φ the free response
        to x̃_0); H's state part is one product Tᵀ·(Q̃·T).
        Raises ``ValueError`` when a simple bound's coefficient is not > 0 or a state's
        diagonal entry is zero.
        """
        nx = self.nx
        Ad = a_data[self._pos_ad]  # (N, nx, nx)
        Bd = a_data[self._pos_bd]  # (N, nx, nu)
        d = a_data[self._pos_d]  # (N+1, nx)
        if not np.all(d != 0.0):
            raise ValueError("a state's coefficient in its equality row is zero")
        # New arrays, never written into later: a deferred plan (outcome) reads the old ones.
        self._T, self._phi = np.zeros_like(self._T), np.empty_like(self._phi)
        self._recovery = None
        inv = 1.0 / d
        # −Ã_k/d_{k+1} and −B̃_k/d_{k+1}: x̃_{k+1} = A'_k·x̃_k + B'_k·ũ_k + e_{k+1}/d_{k+1}.
        a_step = -Ad * inv[1:, :, None]
        b_step = -Bd * inv[1:, :, None]
        self._uniform = bool(
            np.all(a_step == a_step[0])
            and np.all(b_step == b_step[0])
            and np.all(inv[1:] == inv[1])
        )
        if self._uniform:
            self._recursion_uniform(a_step[0], b_step[0], inv)
        else:
            self._recursion(a_step, b_step, inv[0])
        self._a_step, self._inv_d = a_step, inv
        n_x, n_u = self.n_x, self.n_u
        T, phi = self._T, self._phi
        Tf = T.reshape(n_x, n_u)
        QT = np.matmul(self._Q, T).reshape(n_x, n_u)
        H = self.H
        H[:] = self._p_ww
        H[:n_u, :n_u] += Tf.T @ QT  # the state cost's share, T'·Q̃·T
        # Symmetric to the last bit (DAQP factorises one triangle); P̃_ww's part is.
        Hu = H[:n_u, :n_u]
        Hu += Hu.T.copy()
        Hu *= 0.5
        self._a_ix.data[:] = a_data[self._pos_ix]
        G = self.G
        G[:, :n_u] = self._a_ix @ Tf
        G[:, n_u:] = 0.0
        G.reshape(-1)[self._flat_iw] += a_data[self._pos_iw]
        coef = a_data[self._pos_simple]
        if not np.all(coef > 0.0):
            raise ValueError("a simple bound's coefficient must be > 0")
        self._inv_coef = 1.0 / coef
        # Per step: x̃ = Tf·ũ + Φ·x̃_0 + t_b, f_u = Tfᵀ·q̃_x + (Q̃T)ᵀ·(Φ·x̃_0 + t_b),
        # g = Ã_ix·(Φ·x̃_0 + t_b); t_b the response to the dynamics rows' e (refresh).
        phi_f = phi.reshape(n_x, nx)
        self._Tf, self._phi_f = Tf, phi_f
        self._QTT, self._TfT = QT.T, Tf.T  # views: BLAS multiplies them transposed
        self._f_x0 = self._QTT @ phi_f
        self._g_x0 = self._a_ix @ phi_f
        self._e_dyn = None  # t_b of the new model is computed at the next vectors()
        self._base = None  # a base of the old model does not shift to the new one
        self._relinearized = True

    def _recursion(self, a_step: FloatArray, b_step: FloatArray, inv0: FloatArray) -> None:
        """T and Φ stage by stage: T_{k+1} = A'_k·T_k + B'_k in block column k, Φ_{k+1} =
        A'_k·Φ_k (full-width products of contiguous blocks: fewer, faster numpy calls than
        the non-zero part alone)."""
        T, phi, nu = self._T, self._phi, self.nu
        phi[0] = np.diag(inv0)
        for k in range(self.horizon):
            np.matmul(a_step[k], T[k], out=T[k + 1])
            T[k + 1, :, k * nu : (k + 1) * nu] = b_step[k]
            np.matmul(a_step[k], phi[k], out=phi[k + 1])

    def _recursion_uniform(self, a_step: FloatArray, b_step: FloatArray, inv: FloatArray) -> None:
        """The same for one model at every stage (a linearisation at the operating point): T
        is block Toeplitz, T_{k,j} = A'^{k−1−j}·B' for j < k, so the N+1 powers
        X_m = A'^m·[diag(1/d_0) | B' | diag(1/d_1)] (by doubling: X_{n..2n−1} = A'^n·X_{0..n−1},
        5 products for N = 25) and two gathers (``_toeplitz_maps``) fill T, Φ and the map Ψ_b of
        e_1..e_N (``_refresh``: one product instead of a recursion)."""
        N, nx, nu = self.horizon, self.nx, self.nu
        X = self._powers
        X[0] = 0.0
        X[0, :, :nx] = np.diag(inv[0])
        X[0, :, nx : nx + nu] = b_step
        X[0, :, nx + nu :] = np.diag(inv[1])
        power, n = a_step, 1
        while n <= N:
            m = min(n, N + 1 - n)
            np.matmul(power, X[:m], out=X[n : n + m])
            n += m
            if n <= N:
                power = power @ power
        self._phi[:] = X[:, :, :nx]
        np.take(self._powers_flat, self._idx_T, out=self._T.reshape(-1))
        np.take(self._powers_flat, self._idx_psi, out=self._psi_b.reshape(-1))

    def _refresh(self, e_dyn: FloatArray) -> None:
        """t_b, the states' response to the dynamics rows' right-hand side e_1..e_N (the
        affine terms: linearisation offset, load torque), and its shares of f and g."""
        N, nx = self.horizon, self.nx
        # A new t_b (t_0 = 0), never written into later (deferred plans read the old one).
        tb = self._tb = np.zeros_like(self._tb)
        self._tb_flat = tb.reshape(-1)
        self._recovery = None
        if self._uniform:
            np.matmul(self._psi_b.reshape(-1, N * nx), e_dyn, out=self._tb_flat)
        else:
            e = e_dyn.reshape(N, nx) * self._inv_d[1:]
            for k in range(N):
                np.matmul(self._a_step[k], tb[k], out=tb[k + 1])
                tb[k + 1] += e[k]
        flat = self._tb_flat
        self._f_b = self._QTT @ flat
        self._g_b = self._a_ix @ flat
        self._e_dyn = e_dyn.tobytes()

    # Per step --------------------------------------------------------------------------------
    def vectors(
        self, q: FloatArray, lo: FloatArray, hi: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """DAQP's f (n_w,), bupper and blower (n_w + n_general,) for the sparse QP's scaled q̃,
        l̃, ũ (written into the persistent ``f``, ``upper``, ``lower``); the equality rows'
        right-hand side is read from l̃ (their l̃ = ũ: the measured state must be set)."""
        if not self._relinearized:
            raise RuntimeError("relinearize must be called before vectors")
        nx, n_x, n_u, n_w = self.nx, self.n_x, self.n_u, self.n_w
        e_dyn = lo[nx:n_x]
        # Bytes compare: ~0.5 µs against ~4 µs for np.array_equal on this path.
        if self._e_dyn is None or e_dyn.tobytes() != self._e_dyn:
            self._refresh(e_dyn)
        x0 = self._x0_seen = lo[:nx]
        self._base = None  # new vectors: an older base no longer describes the rest
        f = self.f
        f_u = self._f_u
        np.matmul(self._TfT, q[:n_x], out=f_u)
        f_u += self._f_b
        f_u += self._f_x0 @ x0
        np.add(q[n_x : n_x + n_u], f_u, out=f[:n_u])
        f[n_u:] = q[n_x + n_u :]
        g = self._g_x0 @ x0
        g += self._g_b
        up, low = self.upper, self.lower
        np.subtract(hi.take(self.general_rows), g, out=up[n_w:])
        np.subtract(lo.take(self.general_rows), g, out=low[n_w:])
        b, srows = self._bounded, self._simple_bounded_rows
        # The simple bounds (the slacks' infinite upper bound divided by its coefficient
        # clipped back to DAQP's infinity); a general row's infinite bound less g stays 1e30.
        up[b] = np.minimum(hi.take(srows) * self._inv_coef, INFINITY)
        low[b] = np.maximum(lo.take(srows) * self._inv_coef, -INFINITY)
        return f, up, low

    def keep_base(self) -> None:
        """Keep the last :meth:`vectors` (f, the general rows' bounds and its x̃_0) as the base
        of :meth:`shift_x0` (the QP prepared at x̂_1 by ``LinearMPC.prepare_next``)."""
        n_u, n_w = self.n_u, self.n_w
        self._base = (
            self.f[:n_u].copy(),
            self.upper[n_w:].copy(),
            self.lower[n_w:].copy(),
            self._x0_seen.copy(),
        )
        # f's and g's sensitivities to x̃_0 stacked: one product per shift.
        self._fg_x0 = np.vstack([self._f_x0, self._g_x0])
        self._fg_shift = np.zeros(n_u + self.n_general)

    def shift_x0(self, lo: FloatArray) -> None:
        """The vectors of the kept base (:meth:`keep_base`) with the initial state of ``lo``
        (its first nx rows, x̃_0·d_0; the rest of the sparse QP's data as at the base): f and
        the general rows' bounds are affine in x̃_0, f = f̄ + (Q̃T)ᵀ·Φ·δ, g = ḡ + Ã_ix·Φ·δ with
        δ = x̃_0 − x̄_0 (one product with nx columns instead of :meth:`vectors`' four with
        n_x); the slacks' f and the simple bounds do not depend on x̃_0 and stay as at the
        base. Equal to :meth:`vectors` of the same data to rounding."""
        if self._base is None:
            raise RuntimeError("keep_base must be called before shift_x0")
        f0, up0, low0, x0_base = self._base
        n_u, n_w = self.n_u, self.n_w
        shift = self._fg_shift
        np.matmul(self._fg_x0, lo[: self.nx] - x0_base, out=shift)
        np.add(f0, shift[:n_u], out=self.f[:n_u])
        g = shift[n_u:]
        np.subtract(up0, g, out=self.upper[n_w:])
        np.subtract(low0, g, out=self.lower[n_w:])

    def primal(self, w: FloatArray, lo: FloatArray) -> FloatArray:
        """The sparse QP's scaled z̃ (n,) of a condensed solution w (n_w,) for the bounds ``lo``
        that :meth:`vectors` last saw: x̃ = T·ũ + Φ·x̃_0 + t_b, then w."""
        return self.primal_of(self.recovery, w, lo[: self.nx])

    def primal_of(self, rec: Recovery, w: FloatArray, x0: FloatArray) -> FloatArray:
        """:meth:`primal` with the condensing ``rec`` of a solve and its x̃_0 (nx,)."""
        z = np.empty(self.layout.n)
        x = z[: self.n_x]
        np.matmul(rec.Tf, w[: self.n_u], out=x)
        x += rec.phi_f @ x0
        x += rec.tb
        z[self.n_x :] = w
        return z

    def inequality_duals(self, lam: FloatArray) -> FloatArray:
        """DAQP's multipliers (n_w + n_general,) as the sparse QP's y (m,) on its inequality
        rows (a simple bound's divided by its coefficient); the equality rows' entries, which
        the condensing eliminates, are 0."""
        return self.duals_of(self.recovery, lam)

    def duals_of(self, rec: Recovery, lam: FloatArray) -> FloatArray:
        """:meth:`inequality_duals` with the simple bounds' coefficients of ``rec``."""
        y = np.zeros(self.layout.m)
        b = self._bounded
        y[self._simple_bounded_rows] = lam[b] * rec.inv_coef
        y[self.general_rows] = lam[self.n_w :]
        return y

    @property
    def recovery(self) -> Recovery:
        """T, Φ, t_b (and their total) and the simple bounds' 1/coefficients of now: what a
        solve's z̃ and y are computed from (:mod:`.deferred_plan`); built once per
        re-linearisation or refresh."""
        rec = self._recovery
        if rec is None:
            total = np.add.reduce(self._T.ravel()) + np.add.reduce(self._phi.ravel())
            total += np.add.reduce(self._tb_flat)
            rec = Recovery(self._Tf, self._phi_f, self._tb_flat, float(total), self._inv_coef)
            self._recovery = rec
        return rec

    def outcome(
        self,
        status: int,
        iterations: int,
        solve_time_s: float,
        w: FloatArray,
        lo: FloatArray,
        lam: FloatArray,
    ) -> DeferredOutcome:
        """A solve's outcome with its z̃ (:meth:`primal` for ``lo``) and y
        (:meth:`inequality_duals` of ``lam``) computed when read (:mod:`.deferred_plan`)."""
        return DeferredOutcome(self, status, iterations, solve_time_s, w, lo[: self.nx].copy(), lam)

    def active_set(self, y: FloatArray) -> NDArray[np.int32]:
        """DAQP's ``sense`` (n_w + n_general,) of the sparse QP's inequality duals y (m,): the
        rows with y < 0 active at their lower bound (DAQP's flags ACTIVE | LOWER = 3), y > 0 at
        the upper (ACTIVE = 1), the others inactive (0)."""
        lam = np.zeros(self.n_w + self.n_general)
        b = self._bounded
        lam[b] = y[self._simple_bounded_rows]
        lam[self.n_w :] = y[self.general_rows]
        sense = np.zeros(lam.size, dtype=np.int32)
        sense[lam < 0.0] = 3
        sense[lam > 0.0] = 1
        return sense
