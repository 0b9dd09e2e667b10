"""The condensed LMPC's plan recovered when it is read, not in the step that solved it.

A DAQP solve of the condensed QP (:mod:`~mecanum_mpc.controllers.lmpc.condensed`) gives the
condensed variables w (the scaled voltages and slacks) and DAQP's multipliers λ. The voltage
applied now is w's first n entries; the sparse QP's primal z̃ = (x̃_0..x̃_N, w), whose states
x̃ = T·ũ + Φ·x̃_0 + t_b are one product with the (nx·(N+1)) × (n·N) matrix T, and its duals
y (λ scattered onto the sparse QP's rows) are needed only later: by the next step's warm
start (the preparation phase, with ``LinearMPC.prepare_next``), by a fallback, or by a caller
reading ``ControlResult.predicted_states``. :class:`DeferredOutcome` is a solve outcome
(the fields of :class:`~mecanum_mpc.controllers.osqp_workspace.SolveOutcome`) whose ``x`` and
``y`` are computed on first read, by the very code of the eager path
(:meth:`CondensedQP.primal`, :meth:`CondensedQP.inequality_duals`), from what it holds: w, λ,
a copy of x̃_0 and the condensing's T, Φ, t_b and coefficients of that solve. The condensing
replaces those arrays at a re-linearisation or a new right-hand side, it never writes into
them, so a deferred value is the eager one bit for bit, whenever it is read (issue 15: ≈ 10
µs of the LMPC's feedback step at N = 25).

Finiteness. The eager step tested Σz̃ (states and w). Here the step tests Σw and the total of
T, Φ and t_b (summed once per re-linearisation or right-hand side, off the per-step path):
x̃ is an affine image of the voltages in w, with finite coefficients and a finite x̃_0, so it
is finite as long as the product does not overflow (|x̃| > 1e308 with |ũ| bounded by U_max in
an accepted solve).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from numpy.typing import NDArray

from mecanum_mpc.controllers.daqp_workspace import DAQPWorkspace
from mecanum_mpc.controllers.osqp_workspace import SolveOutcome

if TYPE_CHECKING:
    from mecanum_mpc.controllers.lmpc.condensed import CondensedQP
    from mecanum_mpc.controllers.lmpc.qp_data import LMPCQPData

FloatArray = NDArray[np.float64]

__all__ = [
    "CondensedDAQPWorkspace",
    "DeferredOutcome",
    "PlanStates",
    "Recovery",
    "finite_solution",
]


class Recovery(NamedTuple):
    """What a condensed solve's z̃ and y are computed from (never written into afterwards):
    T (n_x, n_u), Φ (n_x, nx), t_b (n_x,), their total (finite or not) and the simple bounds'
    1/coefficients of the condensing at the solve."""

    Tf: FloatArray
    phi_f: FloatArray
    tb: FloatArray
    data_total: float
    inv_coef: FloatArray


class DeferredOutcome:
    """A solve outcome of the condensed QP whose ``x`` (z̃, (n,)) and ``y`` ((m,)) are computed
    on first read (module docstring); ``status``, ``iterations``, ``solve_time_s`` and the
    condensed solution ``w`` (n_w,) are plain. The same fields as ``SolveOutcome``."""

    __slots__ = ("_cqp", "_lam", "_recovery", "_x", "_x0", "_y", "iterations", "solve_time_s")
    __slots__ += ("status", "w")

    def __init__(
        self,
        cqp: CondensedQP,
        status: int,
        iterations: int,
        solve_time_s: float,
        w: FloatArray,
        x0: FloatArray,
        lam: FloatArray,
    ) -> None:
        self.status, self.iterations, self.solve_time_s = status, iterations, solve_time_s
        self.w = w
        self._cqp, self._x0, self._lam = cqp, x0, lam
        self._recovery = cqp.recovery
        self._x: FloatArray | None = None
        self._y: FloatArray | None = None

    @property
    def x(self) -> FloatArray:
        """The sparse QP's scaled primal z̃ (n,), computed once."""
        if self._x is None:
            self._x = self._cqp.primal_of(self._recovery, self.w, self._x0)
        return self._x

    @property
    def y(self) -> FloatArray:
        """The sparse QP's duals y (m,) of DAQP's λ, computed once."""
        if self._y is None:
            self._y = self._cqp.duals_of(self._recovery, self._lam)
        return self._y

    def finite(self) -> bool:
        """Whether z̃ is finite: Σw and the condensing's data (module docstring)."""
        return math.isfinite(np.add.reduce(self.w)) and math.isfinite(self._recovery.data_total)

    def _replace(self, **fields: int | float) -> DeferredOutcome:
        """A copy with ``fields`` (iterations, solve_time_s) replaced; the same z̃ and y
        objects (computed once for both)."""
        self.x, self.y  # noqa: B018 (computed here so that both copies share them)
        out = object.__new__(DeferredOutcome)
        for name in DeferredOutcome.__slots__:
            setattr(out, name, getattr(self, name))
        for name, value in fields.items():
            setattr(out, name, value)
        return out


def finite_solution(res: SolveOutcome | DeferredOutcome) -> bool:
    """Whether a solve's primal is finite (one reduction; any NaN/inf or an overflow fails)."""
    if type(res) is DeferredOutcome:
        return res.finite()
    return math.isfinite(np.add.reduce(res.x))  # ndarray.sum without its wrapper


class CondensedDAQPWorkspace(DAQPWorkspace):
    """:class:`DAQPWorkspace` on the LMPC's condensed QP with the plan deferred: ``solve``
    returns a :class:`DeferredOutcome` (the same numbers, computed when read)."""

    def solve(self) -> DeferredOutcome:
        """Hand DAQP the data of the last update (and the warm start) and solve (as
        :meth:`DAQPWorkspace.solve`); z̃ and y are computed when read."""
        cqp = self.condensed
        data: dict[str, NDArray] = {"f": cqp.f, "bupper": cqp.upper, "blower": cqp.lower}
        if self._matrices:
            data["H"], data["A"] = cqp.H, cqp.G
        x, flag, iterations, solve_time, lam = self._solve_daqp(data)
        return cqp.outcome(flag, iterations, solve_time, x, self._lo, lam)


class PlanStates:
    """The planned states x_pred (N+1, nx) of a deferred solve, computed on the first call
    (``LMPCQPData.unpack`` of its z̃, as the eager path) and the same object on every call:
    the chain's stored plan and the result's ``predicted_states`` are one array."""

    __slots__ = ("_data", "_res", "_value")

    def __init__(self, data: LMPCQPData, res: DeferredOutcome) -> None:
        self._data, self._res = data, res
        self._value: FloatArray | None = None

    def __call__(self) -> FloatArray:
        if self._value is None:
            self._value = self._data.unpack(self._res.x)[0]
            self._data = self._res = None  # type: ignore[assignment]
        return self._value
