"""The condensed QP of the linearised MPC, as index tables for the generated C (``--qp-solver
daqp``).

The C controller keeps the sparse QP of the OSQP path (the same CasADi-generated A values, q,
l and u: :mod:`.lmpc_numerics`) and condenses it itself. This module fixes, at export time
and from the layout's sparsity pattern, *which* entries the condensing touches, so that the C
loops run over known index lists only:

- the state columns x̃ (nx·(N+1)) are eliminated through the equality rows (init and
  dynamics): each equality row has one *pivot* state (x̃_0,j for the init rows, x̃_{k+1},j for
  the dynamics rows) and otherwise earlier states and inputs, so x̃ = T·w̃ + t by forward
  substitution row by row, T (nx·(N+1), n_T) dense with a known column extent per row
  (x̃_k depends on ũ_0 … ũ_{k−1} only);
- the decision vector of the condensed QP is w̃ = (ũ_0, …, ũ_{N−1}, s_0, …, s_{N−1}): the
  non-state columns of z̃ in their QP order;
- H = P_ww + P_wx·T + Tᵀ·P_xw + Tᵀ·P_xx·T and f = q_w + Tᵀ(P_xx·t + q_x) + P_wx·t;
- rows without a state entry and with one w̃ entry (the voltage rows, the slack rows) are
  simple bounds of that variable (DAQP's first ms = n constraints, ±1e30 where none); every
  other inequality row (friction, rate, current) is a general row G = A_x·T + A_w with bounds
  l − A_x·t, u − A_x·t.

The values come from the C step's A (its CSC data, so the tables hold *positions* in it: the
``a`` indices below) and from q, l, u; T, H and G are recomputed when A changes (a
re-linearisation or a traction change with load transfer), t, f and the bound shifts every
step. The formulation is the prototype's (issue 15; ``/work/wt/_brief/proto/daqp_try.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from mecanum_mpc.export.project import c_array

IntArray = NDArray[np.int64]
FloatArray = NDArray[np.float64]

__all__ = ["CondensedTables", "condensed_tables"]


@dataclass(frozen=True)
class CondensedTables:
    """Index tables of the condensing (see the module docstring). ``*_p`` are CSR row
    pointers into the parallel lists that follow them.

    Attributes
    ----------
    x_col : (nxs,) z̃ column of each state variable (elimination order)
    w_col : (nw,) z̃ column of each condensed variable
    n_t : columns of T (the w̃ that appear in the equality rows, a prefix of w̃)
    eq_row : (nxs,) the equality row whose pivot is state p
    eq_piv : (nxs,) A-data position of that pivot
    eq_off_p, eq_off_x, eq_off_a : its earlier-state entries (state index, A position)
    eq_w_p, eq_w_w, eq_w_a : its w̃ entries (w̃ index, A position)
    t_ext : (nxs,) T's row p is zero from column t_ext[p] on
    pxx_p, pxx_j, pxx_v : P_xx (full symmetric) in CSR
    pt_ext : (nxs,) the extent of row p of P_xx·T
    pxw_p, pxw_w, pxw_v : P_xw in CSR over the states
    pww_i, pww_j, pww_v : P_ww's entries (full symmetric)
    g_row : (ng,) the general rows
    g_x_p, g_x_x, g_x_a : their state entries; g_w_p, g_w_w, g_w_a : their w̃ entries
    b_row, b_a : (nw,) each variable's simple-bound row and its A position (-1: none)
    """

    x_col: IntArray
    w_col: IntArray
    n_t: int
    eq_row: IntArray
    eq_piv: IntArray
    eq_off_p: IntArray
    eq_off_x: IntArray
    eq_off_a: IntArray
    eq_w_p: IntArray
    eq_w_w: IntArray
    eq_w_a: IntArray
    t_ext: IntArray
    pxx_p: IntArray
    pxx_j: IntArray
    pxx_v: FloatArray
    pt_ext: IntArray
    pxw_p: IntArray
    pxw_w: IntArray
    pxw_v: FloatArray
    pww_i: IntArray
    pww_j: IntArray
    pww_v: FloatArray
    g_row: IntArray
    g_x_p: IntArray
    g_x_x: IntArray
    g_x_a: IntArray
    g_w_p: IntArray
    g_w_w: IntArray
    g_w_a: IntArray
    b_row: IntArray
    b_a: IntArray

    @property
    def nxs(self) -> int:
        return int(self.x_col.size)

    @property
    def nw(self) -> int:
        return int(self.w_col.size)

    @property
    def ng(self) -> int:
        return int(self.g_row.size)

    def c_lines(self) -> list[str]:
        """The tables as C constants (``C_CD_*``) and sizes."""
        lines = [
            f"#define C_NXS {self.nxs}",
            f"#define C_NW {self.nw}",
            f"#define C_NT {self.n_t}",
            f"#define C_NG {self.ng}",
        ]
        for name, value in self.__dict__.items():
            if name == "n_t":
                continue
            arr = np.asarray(value)
            integer = arr.dtype.kind in "iu"
            ctype = "int" if integer else "double"
            body = c_array(arr.tolist() or [0], integer=integer, per_line=16 if integer else 4)
            lines.append(f"static const {ctype} C_CD_{name.upper()}[] = {{{body}}};")
        return lines


def _csr(lists: list[list[tuple[int, int]]]) -> tuple[IntArray, IntArray, IntArray]:
    ptr = np.cumsum([0] + [len(x) for x in lists]).astype(np.int64)
    flat = [e for x in lists for e in x]
    first = np.array([e[0] for e in flat], dtype=np.int64)
    second = np.array([e[1] for e in flat], dtype=np.int64)
    return ptr, first, second


def condensed_tables(layout: object, p_upper: sp.spmatrix) -> CondensedTables:
    """The condensing's tables for ``layout`` (a :class:`~mecanum_mpc.controllers.lmpc.
    qp_layout.QPLayout`) and its scaled cost matrix (upper triangle, OSQP's form).

    Raises ``ValueError`` when the pattern is not one the forward substitution handles (an
    equality row without a pivot state after its other states, or a state in no equality
    row): the export refuses such a layout rather than generate a wrong elimination.
    """
    n, m = layout.n, layout.m
    x_col = np.asarray(layout.x_cols, dtype=np.int64).ravel()
    is_x = np.zeros(n, bool)
    is_x[x_col] = True
    w_col = np.flatnonzero(~is_x).astype(np.int64)
    x_of = np.full(n, -1, np.int64)
    x_of[x_col] = np.arange(x_col.size)
    w_of = np.full(n, -1, np.int64)
    w_of[w_col] = np.arange(w_col.size)
    # Row-wise entries of A with their CSC data position.
    indptr, indices = np.asarray(layout.a_indptr), np.asarray(layout.a_indices)
    by_row: list[list[tuple[int, int]]] = [[] for _ in range(m)]
    for col in range(n):
        for pos in range(indptr[col], indptr[col + 1]):
            by_row[int(indices[pos])].append((col, pos))
    eq_rows = np.r_[np.asarray(layout.rows_init).ravel(), np.asarray(layout.rows_dyn).ravel()]
    nxs = x_col.size
    if eq_rows.size != nxs:
        raise ValueError("condensing: the equality rows do not match the state columns")
    piv_row = np.full(nxs, -1, np.int64)
    piv_pos = np.full(nxs, -1, np.int64)
    off: list[list[tuple[int, int]]] = [[] for _ in range(nxs)]
    wen: list[list[tuple[int, int]]] = [[] for _ in range(nxs)]
    for r in eq_rows:
        xs = [(int(x_of[c]), pos) for c, pos in by_row[r] if x_of[c] >= 0]
        p, pos = max(xs)
        if piv_row[p] >= 0:
            raise ValueError(f"condensing: state {p} is the pivot of two equality rows")
        piv_row[p], piv_pos[p] = r, pos
        off[p] = [e for e in xs if e[0] != p]
        wen[p] = [(int(w_of[c]), pos) for c, pos in by_row[r] if w_of[c] >= 0]
    if (piv_row < 0).any():
        raise ValueError("condensing: a state column is no equality row's pivot")
    # T's column extent per state (forward in pivot order: earlier states come first).
    t_ext = np.zeros(nxs, np.int64)
    for p in range(nxs):
        ext = max([t_ext[c] for c, _ in off[p]] + [w + 1 for w, _ in wen[p]] + [0])
        t_ext[p] = ext
    n_t = int(t_ext.max()) if nxs else 0
    # The cost, full symmetric, split into the state and condensed blocks.
    P = sp.csc_matrix(p_upper)
    full = (P + P.T - sp.diags(P.diagonal())).tocsr()
    pxx = full[x_col][:, x_col].tocsr()
    pxx.sort_indices()
    pxw = full[x_col][:, w_col].tocsr()
    pxw.sort_indices()
    pww = full[w_col][:, w_col].tocoo()
    pt_ext = np.array(
        [
            max([t_ext[j] for j in pxx.indices[pxx.indptr[i] : pxx.indptr[i + 1]]] + [0])
            for i in range(nxs)
        ],
        dtype=np.int64,
    )
    # Inequality rows: simple bounds or general rows.
    eq_set = {int(r) for r in eq_rows}
    b_row = np.full(w_col.size, -1, np.int64)
    b_a = np.full(w_col.size, -1, np.int64)
    g_rows, g_x, g_w = [], [], []
    for r in range(m):
        if r in eq_set:
            continue
        xs = [(int(x_of[c]), pos) for c, pos in by_row[r] if x_of[c] >= 0]
        ws = [(int(w_of[c]), pos) for c, pos in by_row[r] if w_of[c] >= 0]
        if not xs and len(ws) == 1 and b_row[ws[0][0]] < 0:
            b_row[ws[0][0]], b_a[ws[0][0]] = r, ws[0][1]
            continue
        g_rows.append(r)
        g_x.append(xs)
        g_w.append(ws)
    eq_off_p, eq_off_x, eq_off_a = _csr(off)
    eq_w_p, eq_w_w, eq_w_a = _csr(wen)
    g_x_p, g_x_x, g_x_a = _csr(g_x)
    g_w_p, g_w_w, g_w_a = _csr(g_w)
    return CondensedTables(
        x_col=x_col,
        w_col=w_col,
        n_t=n_t,
        eq_row=piv_row,
        eq_piv=piv_pos,
        eq_off_p=eq_off_p,
        eq_off_x=eq_off_x,
        eq_off_a=eq_off_a,
        eq_w_p=eq_w_p,
        eq_w_w=eq_w_w,
        eq_w_a=eq_w_a,
        t_ext=t_ext,
        pxx_p=pxx.indptr.astype(np.int64),
        pxx_j=pxx.indices.astype(np.int64),
        pxx_v=pxx.data.astype(float),
        pt_ext=pt_ext,
        pxw_p=pxw.indptr.astype(np.int64),
        pxw_w=pxw.indices.astype(np.int64),
        pxw_v=pxw.data.astype(float),
        pww_i=pww.row.astype(np.int64),
        pww_j=pww.col.astype(np.int64),
        pww_v=pww.data.astype(float),
        g_row=np.asarray(g_rows, dtype=np.int64),
        g_x_p=g_x_p,
        g_x_x=g_x_x,
        g_x_a=g_x_a,
        g_w_p=g_w_p,
        g_w_w=g_w_w,
        g_w_a=g_w_a,
        b_row=b_row,
        b_a=b_a,
    )
