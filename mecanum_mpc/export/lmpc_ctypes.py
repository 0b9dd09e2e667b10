"""The generated LMPC's shared library, loaded with ctypes (tests and benchmarks).

:class:`GeneratedLMPC` calls the C API of an exported and built project (``make shared``)
with numpy arrays: the same measurement and preview a :class:`~mecanum_mpc.controllers.
lmpc.LinearMPC` takes, and a :class:`GeneratedResult` with the C step's outputs. One library
file is one controller instance (its state is static in the library): load each project once.
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from mecanum_mpc.controllers.base import FallbackKind, SolverStatus

FloatArray = NDArray[np.float64]

__all__ = ["GeneratedDAQPLMPC", "GeneratedLMPC", "GeneratedResult"]

STATUSES = (
    SolverStatus.SOLVED,
    SolverStatus.SOLVED_INACCURATE,
    SolverStatus.MAX_ITER,
    SolverStatus.INFEASIBLE,
    SolverStatus.NUMERICAL_ERROR,
    SolverStatus.TIME_LIMIT,
)
FALLBACKS = (
    FallbackKind.NONE,
    FallbackKind.SHIFTED_PLAN,
    FallbackKind.CAPPED_SOLVE,
    FallbackKind.SAFE_BRAKE,
)


@dataclass(frozen=True)
class GeneratedResult:
    """One C step: voltages (n,) [V], planned (n,) [V], status, fallback, iterations,
    fallback_count, linearized, the C return code."""

    voltages: FloatArray
    planned: FloatArray
    status: SolverStatus
    fallback: FallbackKind
    iterations: int
    fallback_count: int
    linearized: bool
    code: int


class GeneratedLMPC:
    """ctypes front of ``lib<name>.so`` of an exported LMPC.

    Parameters
    ----------
    library : the shared library (``ExportedProject.shared_library``)
    name : the project's API prefix
    horizon, n_wheels : N and n of the exported controller
    """

    def __init__(self, library: str | Path, name: str, horizon: int, n_wheels: int) -> None:
        self._lib = ctypes.CDLL(str(library))
        self.horizon, self.n = horizon, n_wheels
        n = n_wheels

        class _Result(ctypes.Structure):
            _fields_ = [
                ("voltages", ctypes.c_double * n),
                ("planned", ctypes.c_double * n),
                ("status", ctypes.c_int),
                ("fallback", ctypes.c_int),
                ("iterations", ctypes.c_int),
                ("fallback_count", ctypes.c_int),
                ("linearized", ctypes.c_int),
            ]

        self._result = _Result()
        dbl = ctypes.POINTER(ctypes.c_double)
        self._fn = {
            k: getattr(self._lib, f"{name}_{k}")
            for k in (
                "init",
                "reset",
                "set_reference",
                "set_load_torque",
                "set_traction",
                "step",
                "update_solver_budget",
                "static_bytes",
            )
        }
        self._fn["set_reference"].argtypes = [dbl, dbl]
        self._fn["set_load_torque"].argtypes = [dbl]
        self._fn["set_traction"].argtypes = [dbl]
        self._fn["step"].argtypes = [dbl, ctypes.POINTER(_Result)]
        self._fn["update_solver_budget"].argtypes = [ctypes.c_int, ctypes.c_double, ctypes.c_double]
        self._fn["static_bytes"].restype = ctypes.c_ulong
        self._fn["reset"].restype = None
        self._fn["init"]()

    @staticmethod
    def _ptr(a: FloatArray) -> ctypes._Pointer:
        return a.ctypes.data_as(ctypes.POINTER(ctypes.c_double))

    def reset(self) -> None:
        self._fn["reset"]()

    def set_load_torque(self, w: FloatArray) -> int:
        return int(self._fn["set_load_torque"](self._ptr(np.ascontiguousarray(w, dtype=float))))

    def set_traction(self, mu: FloatArray | None) -> int:
        if mu is None:
            return int(self._fn["set_traction"](None))
        return int(self._fn["set_traction"](self._ptr(np.ascontiguousarray(mu, dtype=float))))

    def update_solver_budget(self, max_iter: int = 0, eps_abs: float = 0.0, eps_rel: float = 0.0):
        return int(self._fn["update_solver_budget"](max_iter, eps_abs, eps_rel))

    @property
    def static_bytes(self) -> int:
        return int(self._fn["static_bytes"]())

    def step(self, measurement: FloatArray, velocity: FloatArray, acceleration: FloatArray):
        """One C step from the channels (φ, i) (2n,) and preview rows 0..N (N+1, 3) each."""
        rows = self.horizon + 1
        v = np.ascontiguousarray(velocity[:rows], dtype=float)
        a = np.ascontiguousarray(acceleration[:rows], dtype=float)
        m = np.ascontiguousarray(measurement, dtype=float)
        code = self._fn["set_reference"](self._ptr(v), self._ptr(a))
        if code == 0:
            code = self._fn["step"](self._ptr(m), ctypes.byref(self._result))
        return self._record(code)

    def _record(self, code: int) -> GeneratedResult:
        r = self._result
        return GeneratedResult(
            voltages=np.array(r.voltages[:]),
            planned=np.array(r.planned[:]),
            status=STATUSES[r.status],
            fallback=FALLBACKS[r.fallback],
            iterations=int(r.iterations),
            fallback_count=int(r.fallback_count),
            linearized=bool(r.linearized),
            code=int(code),
        )


class GeneratedDAQPLMPC(GeneratedLMPC):
    """:class:`GeneratedLMPC` of a ``--qp-solver daqp`` export, with its test accessors.

    Parameters
    ----------
    library, name : as :class:`GeneratedLMPC`
    controller : the exported :class:`~mecanum_mpc.controllers.lmpc.LinearMPC` (or one of
        the same configuration): the sizes of its sparse and condensed QPs
    """

    def __init__(self, library: str | Path, name: str, controller: object) -> None:
        from mecanum_mpc.export.lmpc_condense import condensed_tables

        lay = controller.layout
        super().__init__(library, name, controller.horizon, controller.nu)
        tables = condensed_tables(lay, lay.scale_p(controller._cost_matrix()))
        self.sizes = {
            "nv": lay.n,
            "nc": lay.m,
            "nnz": lay.perm.size,
            "nw": tables.nw,
            "ng": tables.ng,
            "nxs": tables.nxs,
        }
        dbl = ctypes.POINTER(ctypes.c_double)
        for k in ("condensed", "sparse"):
            fn = getattr(self._lib, f"{name}_{k}")
            fn.restype = None
            self._fn[k] = fn
        self._fn["condensed"].argtypes = [dbl] * 6
        self._fn["sparse"].argtypes = [dbl] * 4
        self._fn["prepare_next"] = self._lib[f"{name}_prepare_next"]
        self._fn["prepare_next"].argtypes = [ctypes.c_void_p]

    def prepare_next(self, velocity: FloatArray, acceleration: FloatArray) -> GeneratedResult:
        """The preparation phase (``<name>_prepare_next``) after the last step's voltages were
        applied, with the next step's preview rows 0..N (N+1, 3) each. ``code`` is 1 when the
        next step is prepared, 0 when nothing was (the other fields are then this step's)."""
        rows = self.horizon + 1
        v = np.ascontiguousarray(velocity[:rows], dtype=float)
        a = np.ascontiguousarray(acceleration[:rows], dtype=float)
        code = self._fn["set_reference"](self._ptr(v), self._ptr(a))
        if code == 0:
            code = self._fn["prepare_next"](ctypes.byref(self._result))
        return self._record(code)

    def condensed(self) -> dict[str, FloatArray]:
        """The condensed QP DAQP was last given: H (nw, nw), f (nw,), G (ng, nw), bu and bl
        (nw + ng,), t (nxs,)."""
        nw, ng, nxs = (self.sizes[k] for k in ("nw", "ng", "nxs"))
        out = {
            "H": np.zeros((nw, nw)),
            "f": np.zeros(nw),
            "G": np.zeros((max(ng, 1), nw)),
            "bu": np.zeros(nw + ng),
            "bl": np.zeros(nw + ng),
            "t": np.zeros(nxs),
        }
        self._fn["condensed"](*(self._ptr(out[k]) for k in ("H", "f", "G", "bu", "bl", "t")))
        out["G"] = out["G"][:ng]
        return out

    def sparse(self) -> dict[str, FloatArray]:
        """The sparse QP of the last step: q (n,), l and u (m,), A's CSC values (nnz,)."""
        n, m, nnz = (self.sizes[k] for k in ("nv", "nc", "nnz"))
        out = {"q": np.zeros(n), "l": np.zeros(m), "u": np.zeros(m), "a": np.zeros(nnz)}
        self._fn["sparse"](*(self._ptr(out[k]) for k in ("q", "l", "u", "a")))
        return out
