"""The RTI's QP condensed: an LTV multiple-shooting QP with the state increments eliminated.

The RTI's QP (:mod:`~mecanum_mpc.controllers.nmpc.rti`) in the OCP's scaled variables, Δ the
step from the linearisation point w̄::

    min ½·ΔᵀPΔ + qᵀΔ   s.t.  l <= A·Δ <= u

with A = [∂g/∂w; select] (the constraint rows, then one row per bounded variable), l = lb − g(w̄)
and u = ub − g(w̄) (this module reads the vectors and A's values the OSQP path builds; it derives
nothing from the model). Formulation (the C export follows it):

- **Variables** v: every column of w that is not a node state, in w's order (stage k's
  voltages then slacks, stage by stage; 150 for the paper's robot at N = 25: 6 per stage).
  The node states' increments Δx_0..Δx_N are eliminated.
- **Equality rows** (the initial-state rows and each interval's continuity rows, identified
  from A's pattern and lb = ub at construction): block 0 is D_0·Δx_0 = e_0, block k+1 is
  A_k·Δx_k + B_k·Δv_k + D_{k+1}·Δx_{k+1} = e_{k+1}, D diagonal (−1 for the continuity rows,
  +1 for the initial rows, in these scaled variables), e = l on those rows (= u). A_k and B_k
  change every step (the Radau step's sensitivities at w̄: LTV), and so the forward recursion
  Δx_{k+1} = A'_k·Δx_k + B'_k·Δv_k + e_{k+1}/D_{k+1} (A'_k = −A_k/D_{k+1}, B'_k = −B_k/D_{k+1})
  gives Δx = T·v + c, T ((N+1)·nx, n_v) block lower triangular (stored on the voltages'
  columns only: the slacks do not enter the dynamics), c the response to e
  (multiple-shooting gaps, the linearisation's residuals and the initial-state row's
  x0 − x̄_0), both per re-linearisation (:meth:`RTICondensing.relinearize`,
  :meth:`RTICondensing.vectors`).
- **Cost** H = P_vv + Tᵀ·P_xx·T + Tᵀ·P_xv + P_vx·T and f = q_v + P_vx·c + Tᵀ·(q_x + P_xx·c)
  (general P; the RTI's has no state–input cross terms, but nothing here assumes it).
- **Simple bounds** (DAQP's first n_v constraints): the rows of bounded variables (voltages,
  slacks), l_r/a <= v_j <= u_r/a (a > 0, checked); v without a bound row gets ±1e30.
- **General rows** G·v within [l − A_x·c, u − A_x·c], every other row (friction, current,
  voltage rate), G = A_x·T + A_v.

x0 enters only the initial rows' e_0 (:func:`~mecanum_mpc.controllers.nmpc.advance.initial_rows`
gives where and how, a map M: δe_rows = −M·δx0); then c = c(x̂0) + Φ·δx0 with Φ the free
response, and f and the general rows' bounds are affine in x0 too:
f = f(x̂0) + (P_vx + Tᵀ·P_xx)·Φ·δx0, bounds − A_x·Φ·δx0 (:meth:`RTICondensing.shift_x0`, the
feedback phase: three small products, exact up to rounding).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from mecanum_mpc.controllers.lmpc.condensed import full_hessian

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

__all__ = ["INFINITY", "RTICondensing"]

INFINITY = 1e30
"""Bounds at or beyond this magnitude are absent (OSQP_INFTY, DAQP_INF)."""


class RTICondensing:
    """The condensing of the RTI's QP (module docstring), with persistent buffers.

    Offers what :class:`~mecanum_mpc.controllers.daqp_workspace.DAQPWorkspace` calls of a
    condensing (``relinearize``, ``vectors``, ``primal``, ``inequality_duals``,
    ``active_set``, ``H``, ``G``, ``f``, ``upper``, ``lower``, ``n_w``, ``n_general``).

    Parameters
    ----------
    a_rows, a_colind : A's pattern (CasADi's row indices and column pointers, CCS)
    shape : (m, n) of A
    p_upper : P, the QP's Hessian (its upper triangle, or all of it), shape (n, n)
    x_index : shape (N + 1, nx)  the node states' columns in w
    equal : shape (m,)  which rows have l = u (the candidates for the equality rows)
    x0_rows, x0_map : where x0 enters the residual g and how (``initial_rows``), or None

    Raises
    ------
    ValueError : the pattern is not a multiple-shooting QP (equality rows other than the
        initial and continuity blocks, a state with no diagonal entry, collocation states)

    Attributes
    ----------
    n_w : condensed variables (the name ``DAQPWorkspace`` expects)
    n_general : general rows
    v_cols : shape (n_w,)  the w column of each condensed variable
    general_rows : shape (n_general,)  A's rows in G, in order
    """

    def __init__(
        self,
        a_rows: IntArray,
        a_colind: IntArray,
        shape: tuple[int, int],
        p_upper: sp.spmatrix,
        x_index: IntArray,
        equal: NDArray[np.bool_],
        x0_rows: IntArray | None = None,
        x0_map: FloatArray | None = None,
    ) -> None:
        m, n = shape
        n_nodes, nx = x_index.shape
        self.horizon, self.nx = n_nodes - 1, nx
        self.m, self.n = m, n
        self._x_flat = x_index.ravel().astype(np.int64)
        is_x = np.zeros(n, dtype=bool)
        is_x[self._x_flat] = True
        self.v_cols = np.flatnonzero(~is_x)
        self.n_w = self.v_cols.size
        self.n_x = self._x_flat.size
        cols = np.repeat(np.arange(n), np.diff(np.asarray(a_colind)))
        rows = np.asarray(a_rows, dtype=np.int64)
        pos = np.full((m, n), -1, dtype=np.int64)  # −1: the padded zero at the end
        pos[rows, cols] = np.arange(rows.size)
        self._nnz = rows.size
        self._a_pad = np.zeros(rows.size + 1)
        self._blocks(pos, x_index, equal)
        self._classify(pos)
        self._cost(p_upper)
        self._x0(x0_rows, x0_map)
        nv, mg, N = self.n_w, self.n_general, self.horizon
        self.H = np.zeros((nv, nv))
        self.G = np.zeros((mg, nv))
        self.f = np.zeros(nv)
        self.upper = np.full(nv + mg, INFINITY)
        self.lower = np.full(nv + mg, -INFINITY)
        self._T = np.zeros((N + 1, nx, self.n_dyn))
        self._f_c_buffer = np.zeros((nv, self.n_x))
        self._f_c = self._f_c_buffer
        self._c = np.zeros((N + 1, nx))
        # Φ's columns: x0's size (the parameters' state, which for the reduced model also
        # holds the currents the nodes do not), not the node state's.
        nx0 = self._x0_e.shape[1] if self.can_shift_x0 else nx
        self._phi = np.zeros((N + 1, nx, nx0))
        self._base = (np.zeros(nv), np.zeros(nv + mg), np.zeros(nv + mg), np.zeros(self.n_x))
        self._relinearized = False

    # Construction ----------------------------------------------------------------------------
    def _blocks(self, pos: IntArray, x_index: IntArray, equal: NDArray[np.bool_]) -> None:
        """The equality rows as blocks: row ``block[j, i]`` is the one whose highest-node state
        entry is x_j[i] (its diagonal); checked to touch only x_{j−1}, v of stage j−1, x_j[i]."""
        N, nx = self.horizon, self.nx
        node_of = np.full(self.n, -1)
        comp_of = np.full(self.n, -1)
        node_of[self._x_flat] = np.repeat(np.arange(N + 1), nx)
        comp_of[self._x_flat] = np.tile(np.arange(nx), N + 1)
        # Stage k's own v columns: those between x_k's and x_{k+1}'s columns in w.
        stage_of_v = np.searchsorted(x_index[:, 0], self.v_cols, side="right") - 1
        block = np.full((N + 1, nx), -1, dtype=np.int64)
        for r in np.flatnonzero(equal):
            c = np.flatnonzero(pos[r] >= 0)
            xs = c[node_of[c] >= 0]
            if xs.size == 0:
                raise ValueError(f"equality row {r} has no state entry")
            j = int(node_of[xs].max())
            top = xs[node_of[xs] == j]
            if top.size != 1 or block[j, comp_of[top[0]]] >= 0:
                raise ValueError(f"equality row {r} is not an initial or continuity row")
            vs = np.searchsorted(self.v_cols, c[node_of[c] < 0])
            if np.any(node_of[xs[node_of[xs] != j]] != j - 1) or np.any(stage_of_v[vs] != j - 1):
                raise ValueError(f"equality row {r} couples more than two neighbouring nodes")
            block[j, comp_of[top[0]]] = r
        if np.any(block < 0):
            raise ValueError(
                "the condensing needs one equality row per node state (multiple shooting; "
                "direct collocation's stage states are not eliminated)"
            )
        self.equality_rows = block
        # Only the v columns the continuity rows reach (the voltages, not the slacks) get a
        # column of T: the others' state response is zero.
        reach = np.any(pos[block[1:].ravel()][:, self.v_cols] >= 0, axis=0)
        self._v_dyn = np.flatnonzero(reach)
        stage_dyn = stage_of_v[self._v_dyn]
        v_per_stage = [np.flatnonzero(stage_dyn == k) for k in range(N)]
        if len({v.size for v in v_per_stage}) != 1:
            raise ValueError("every stage's inputs must enter its continuity rows alike")
        self._v_stage = np.stack(v_per_stage)  # (N, nu) positions in v_dyn
        self.n_dyn = self._v_dyn.size
        self._pos_d = pos[block, x_index]  # (N+1, nx)
        self._pos_a = np.stack([pos[block[k + 1][:, None], x_index[k][None, :]] for k in range(N)])
        dyn_cols = self.v_cols[self._v_dyn]
        self._pos_b = np.stack(
            [pos[block[k + 1][:, None], dyn_cols[self._v_stage[k]][None, :]] for k in range(N)]
        )
        if np.any(self._pos_d < 0):
            raise ValueError("a state has no entry in its own equality row")

    def _classify(self, pos: IntArray) -> None:
        """Simple-bound rows (one entry, on a v column not yet bounded) and general rows."""
        eq = np.zeros(self.m, dtype=bool)
        eq[self.equality_rows.ravel()] = True
        simple = np.full(self.n_w, -1, dtype=np.int64)
        v_of_col = np.full(self.n, -1)
        v_of_col[self.v_cols] = np.arange(self.n_w)
        general = []
        for r in np.flatnonzero(~eq):
            c = np.flatnonzero(pos[r] >= 0)
            if c.size == 1 and v_of_col[c[0]] >= 0 and simple[v_of_col[c[0]]] < 0:
                simple[v_of_col[c[0]]] = r
            else:
                general.append(r)
        self.simple_rows = simple
        self._bounded = np.flatnonzero(simple >= 0)
        self._simple_bounded_rows = simple[self._bounded]
        self._pos_simple = pos[self._simple_bounded_rows, self.v_cols[self._bounded]]
        self.general_rows = np.asarray(general, dtype=np.int64)
        self.n_general = self.general_rows.size
        gen = pos[self.general_rows]
        gx = gen[:, self._x_flat]
        r_x, c_x = np.nonzero(gx >= 0)
        self._pos_gx = gx[r_x, c_x]
        indptr = np.searchsorted(r_x, np.arange(self.n_general + 1))
        self._a_gx = sp.csr_matrix((np.zeros(r_x.size), c_x, indptr), (self.n_general, self.n_x))
        gv = gen[:, self.v_cols]
        r_v, c_v = np.nonzero(gv >= 0)
        self._flat_gv = r_v * self.n_w + c_v  # into G's data (C order)
        self._pos_gv = gv[r_v, c_v]

    def _cost(self, p_upper: sp.spmatrix) -> None:
        full = full_hessian(p_upper)
        x, v = self._x_flat, self.v_cols
        self._p_xx = sp.csr_matrix(full[np.ix_(x, x)])
        self._p_vv = full[np.ix_(v, v)]
        self._p_vx = full[np.ix_(v, x)]
        self._cross = bool(np.any(self._p_vx))

    def _x0(self, rows: IntArray | None, x0_map: FloatArray | None) -> None:
        """Where δx0 enters e_0: ``_x0_comp`` the components of block 0, ``_x0_e`` δe = −M·δx0."""
        self.can_shift_x0 = False
        if rows is None or x0_map is None:
            return
        where = {int(r): i for i, r in enumerate(self.equality_rows[0])}
        if not all(int(r) in where for r in rows):
            return  # x0 reaches rows beyond the initial block: no affine feedback here
        self._x0_comp = np.array([where[int(r)] for r in rows], dtype=np.int64)
        self._x0_e = -np.asarray(x0_map, dtype=float)
        self.can_shift_x0 = True

    # At a re-linearisation -------------------------------------------------------------------
    def relinearize(self, a_data: FloatArray) -> None:
        """T, H, G, the simple bounds' coefficients (and Φ and the x0 sensitivities of f and
        of the general rows' bounds) from A's values (CCS order).

        Raises ``ValueError`` when a state's diagonal entry is zero or a simple bound's
        coefficient is not > 0 (neither happens for the OCP's rows: ±1 and 1)."""
        a = self._a_pad
        a[: self._nnz] = a_data
        d = a[self._pos_d]
        if not np.all(d != 0.0):
            raise ValueError("a state's coefficient in its equality row is zero")
        coef = a[self._pos_simple]
        if not np.all(coef > 0.0):
            raise ValueError("a simple bound's coefficient must be > 0")
        inv = 1.0 / d
        self._inv_d, self._inv_coef = inv, 1.0 / coef
        self._a_step = -a[self._pos_a] * inv[1:, :, None]  # (N, nx, nx)
        b_step = -a[self._pos_b] * inv[1:, :, None]  # (N, nx, nv_s)
        T, N = self._T, self.horizon
        for k in range(N):
            np.matmul(self._a_step[k], T[k], out=T[k + 1])
            T[k + 1][:, self._v_stage[k]] += b_step[k]
        Tf = T.reshape(self.n_x, self.n_dyn)
        PT = self._p_xx @ Tf  # (n_x, n_dyn)
        dyn = self._v_dyn
        H = self.H
        H[:] = self._p_vv
        H[np.ix_(dyn, dyn)] += Tf.T @ PT
        if self._cross:
            PvxT = self._p_vx @ Tf  # (n_v, n_dyn)
            H[:, dyn] += PvxT
            H[dyn, :] += PvxT.T
        H += H.T.copy()  # symmetric to the last bit: DAQP factorises one triangle
        H *= 0.5
        self._a_gx.data[:] = a[self._pos_gx]
        G = self.G
        G[:] = 0.0
        if self.n_general:
            G[:, dyn] = self._a_gx @ Tf
        G.reshape(-1)[self._flat_gv] += a[self._pos_gv]
        self._Tf = Tf
        # f's map of c, (n_v, n_x): T'·P_xx on the dynamic variables' rows, plus P_vx.
        f_c = self._f_c_buffer
        f_c[:] = self._p_vx
        f_c[dyn] += PT.T
        if self.can_shift_x0:
            self._sensitivities()
        self._relinearized = True

    def _sensitivities(self) -> None:
        """Φ = ∂c/∂x0 (the free response of δe_0) and the x0 maps of f and of G's bounds."""
        phi = self._phi
        phi[0] = 0.0
        phi[0, self._x0_comp] = self._x0_e * self._inv_d[0, self._x0_comp, None]
        for k in range(self.horizon):
            np.matmul(self._a_step[k], phi[k], out=phi[k + 1])
        phi_f = phi.reshape(self.n_x, phi.shape[2])
        self._phi_f = phi_f
        self._f_x0 = self._f_c @ phi_f
        self._g_x0 = self._a_gx @ phi_f

    # Per step --------------------------------------------------------------------------------
    def vectors(
        self, q: FloatArray, lo: FloatArray, hi: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """DAQP's f (n_w,), bupper and blower (n_w + n_general,) of the QP's q (n,), l and u
        (m,), written into ``f``, ``upper`` and ``lower``; kept as the base of
        :meth:`shift_x0`. The equality rows' e is read from l."""
        if not self._relinearized:
            raise RuntimeError("relinearize must be called before vectors")
        e = lo[self.equality_rows] * self._inv_d  # (N+1, nx)
        c = self._c
        c[0] = e[0]
        for k in range(self.horizon):
            np.matmul(self._a_step[k], c[k], out=c[k + 1])
            c[k + 1] += e[k + 1]
        cf = c.reshape(-1)
        f, up, low, c_base = self._base
        np.take(q, self.v_cols, out=f)
        f[self._v_dyn] += self._Tf.T @ q[self._x_flat]
        f += self._f_c @ cf
        nv = self.n_w
        gc = self._a_gx @ cf
        gen = self.general_rows
        np.subtract(hi[gen], gc, out=up[nv:])
        np.subtract(lo[gen], gc, out=low[nv:])
        np.minimum(up[nv:], INFINITY, out=up[nv:])
        np.maximum(low[nv:], -INFINITY, out=low[nv:])
        b, srows = self._bounded, self._simple_bounded_rows
        up[:nv] = INFINITY
        low[:nv] = -INFINITY
        up[b] = np.minimum(hi[srows] * self._inv_coef, INFINITY)
        low[b] = np.maximum(lo[srows] * self._inv_coef, -INFINITY)
        c_base[:] = cf
        self.f[:], self.upper[:], self.lower[:] = f, up, low
        return self.f, self.upper, self.lower

    def shift_x0(self, dx0: FloatArray) -> None:
        """The vectors of the last :meth:`vectors` call with x0 moved by ``dx0`` (nx,) in the
        parameters (the feedback phase): f, the general rows' bounds and c, affinely."""
        if not self.can_shift_x0:
            raise RuntimeError("x0 does not enter this QP through the initial rows alone")
        f0, up0, low0, c0 = self._base
        nv = self.n_w
        np.add(f0, self._f_x0 @ dx0, out=self.f)
        g = self._g_x0 @ dx0
        np.subtract(up0[nv:], g, out=self.upper[nv:])
        np.subtract(low0[nv:], g, out=self.lower[nv:])
        np.minimum(self.upper[nv:], INFINITY, out=self.upper[nv:])
        np.maximum(self.lower[nv:], -INFINITY, out=self.lower[nv:])
        np.add(c0, self._phi_f @ dx0, out=self._c.reshape(-1))

    def primal(self, v: FloatArray, lo: FloatArray | None = None) -> FloatArray:
        """The QP's Δ (n,) of a condensed solution v (n_w,): Δx = T·v + c (c of the last
        :meth:`vectors` or :meth:`shift_x0`), then v. ``lo`` is not needed (it is in c)."""
        del lo
        z = np.empty(self.n)
        z[self._x_flat] = self._Tf @ v[self._v_dyn] + self._c.reshape(-1)
        z[self.v_cols] = v
        return z

    def inequality_duals(self, lam: FloatArray) -> FloatArray:
        """DAQP's multipliers (n_w + n_general,) as the QP's y (m,), OSQP's sign convention
        (> 0 at an upper, < 0 at a lower bound); the eliminated equality rows' entries are 0."""
        y = np.zeros(self.m)
        y[self._simple_bounded_rows] = lam[self._bounded] * self._inv_coef
        y[self.general_rows] = lam[self.n_w :]
        return y

    def active_set(self, y: FloatArray) -> NDArray[np.int32]:
        """DAQP's ``sense`` (n_w + n_general,) of the QP's duals y (m,): y < 0 active at the
        lower bound (ACTIVE | LOWER = 3), y > 0 at the upper (ACTIVE = 1), else 0."""
        lam = np.zeros(self.n_w + self.n_general)
        lam[self._bounded] = y[self._simple_bounded_rows]
        lam[self.n_w :] = y[self.general_rows]
        sense = np.zeros(lam.size, dtype=np.int32)
        sense[lam < 0.0] = 3
        sense[lam > 0.0] = 1
        return sense
