"""Load a built RTI project (``make shared``) into Python with ctypes: for the tests that
compare it with the Python controller and for the benchmark.

:class:`GeneratedRTI` calls the C API of ``<name>.h`` (``export/c/rti.h``) and returns its
results as :class:`CStepResult` with the package's enums. The library keeps its controller in
static storage: one :class:`GeneratedRTI` per library file and process.
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mecanum_mpc.controllers.base import FallbackKind, SolverStatus
from mecanum_mpc.signals import Measurement, ReferencePreview

__all__ = ["CStepResult", "GeneratedRTI"]

FloatArray = NDArray[np.float64]

# The C enums (rti.h) in their order.
_STATUS = (
    SolverStatus.SOLVED,
    SolverStatus.SOLVED_INACCURATE,
    SolverStatus.MAX_ITER,
    SolverStatus.INFEASIBLE,
    SolverStatus.NUMERICAL_ERROR,
    SolverStatus.TIME_LIMIT,
)
_FALLBACK = (
    FallbackKind.NONE,
    FallbackKind.SHIFTED_PLAN,
    FallbackKind.CAPPED_SOLVE,
    FallbackKind.SAFE_BRAKE,
)
_ERRORS = {
    -1: "the controller is not initialised",
    -2: "an input is not finite (or a friction coefficient is <= 0)",
    -3: "no reference was set",
    -4: "the solver refused its setup",
}


@dataclass(frozen=True)
class CStepResult:
    """One step of the generated RTI (the fields of ``<name>_result``).

    Attributes
    ----------
    voltages, planned_voltages : shape (n,)  applied (within ±U_max) and before the clip  [V]
    status, fallback : as the Python controller reports them
    iterations, sweeps : OSQP iterations and SQP sweeps of the step
    fallback_count : fallbacks since the last reset
    solve_time_s, step_time_s : QP data + OSQP, and the whole step, measured in C  [s]
    step_cpu_time_s : the whole step in the calling thread's CPU time  [s]
    """

    voltages: FloatArray
    planned_voltages: FloatArray
    status: SolverStatus
    fallback: FallbackKind
    iterations: int
    sweeps: int
    fallback_count: int
    solve_time_s: float
    step_time_s: float
    step_cpu_time_s: float


class GeneratedRTI:
    """The C RTI of a built project, called through ctypes.

    Parameters
    ----------
    library : the shared library (``ExportedProject.shared_library``), kept as ``library``
    n_wheels, horizon : the exported controller's n and N
    name : the API prefix the project was exported with
    """

    def __init__(
        self, library: str | Path, *, n_wheels: int, horizon: int, name: str = "mm_rti"
    ) -> None:
        self.n_wheels, self.horizon = int(n_wheels), int(horizon)
        self.library = Path(library)
        self._lib = ctypes.CDLL(str(library))
        n = self.n_wheels

        class _Result(ctypes.Structure):
            _fields_ = (
                ("voltages", ctypes.c_double * n),
                ("planned_voltages", ctypes.c_double * n),
                ("status", ctypes.c_int),
                ("fallback", ctypes.c_int),
                ("iterations", ctypes.c_int),
                ("sweeps", ctypes.c_int),
                ("fallback_count", ctypes.c_long),
                ("solve_time_s", ctypes.c_double),
                ("step_time_s", ctypes.c_double),
                ("step_cpu_time_s", ctypes.c_double),
            )

        self._result = _Result()
        ptr = ctypes.POINTER(ctypes.c_double)
        self._fn = {}
        for what, args in (
            ("init", []),
            ("reset", []),
            ("set_reference", [ptr, ptr]),
            ("set_load_torque", [ptr]),
            ("set_traction", [ptr]),
            ("step", [ptr, ctypes.POINTER(_Result)]),
            ("prepare", [ptr, ctypes.POINTER(_Result)]),
        ):
            fn = getattr(self._lib, f"{name}_{what}")
            fn.argtypes, fn.restype = args, ctypes.c_int
            self._fn[what] = fn
        # The DAQP export's split (rti_daqp.h): prepare_next, and its static storage.
        self.has_prepare_next = hasattr(self._lib, f"{name}_prepare_next")
        if self.has_prepare_next:
            fn = getattr(self._lib, f"{name}_prepare_next")
            fn.argtypes, fn.restype = [ctypes.POINTER(_Result)], ctypes.c_int
            self._fn["prepare_next"] = fn
            fn = getattr(self._lib, f"{name}_static_bytes")
            fn.argtypes, fn.restype = [], ctypes.c_ulong
            self._fn["static_bytes"] = fn
        self._call("init")

    def _call(self, what: str, *args: object) -> None:
        code = self._fn[what](*args)
        if code != 0:
            raise ValueError(f"{what}: {_ERRORS.get(code, f'error {code}')}")

    @staticmethod
    def _array(values: ArrayLike, size: int, label: str) -> ctypes.Array:
        arr = np.ascontiguousarray(values, dtype=float).ravel()
        if arr.size != size:
            raise ValueError(f"{label} must have {size} numbers, got {arr.size}")
        return (ctypes.c_double * size)(*arr)

    def reset(self) -> None:
        """``<name>_reset``: as ``NonlinearMPC.reset``."""
        self._call("reset")

    def set_reference(self, preview: ReferencePreview) -> None:
        """Rows 0..N of the preview's body velocity and 0..N−1 of its acceleration."""
        n = self.horizon
        v = self._array(preview.body_velocity[: n + 1], 3 * (n + 1), "velocity")
        a = self._array(preview.body_acceleration[:n], 3 * n, "acceleration")
        self._call("set_reference", v, a)

    def set_load_torque(self, load_torque_nm: ArrayLike) -> None:
        """Load torques M_w, shape (n,)  [N·m]."""
        self._call("set_load_torque", self._array(load_torque_nm, self.n_wheels, "load_torque"))

    def set_traction(self, mu: ArrayLike | None) -> None:
        """Friction coefficients, shape (n,), or None for the platform's."""
        arg = None if mu is None else self._array(mu, self.n_wheels, "mu")
        self._call("set_traction", arg)

    def prepare(
        self, preview: ReferencePreview, measurement: Measurement | ArrayLike | None = None
    ) -> CStepResult:
        """``<name>_prepare`` (as ``NonlinearMPC.prepare``): step 0's problem solved ahead,
        for ``preview`` and the expected measurement (None: at rest)."""
        self.set_reference(preview)
        m = None
        if measurement is not None:
            state = measurement.state if isinstance(measurement, Measurement) else measurement
            m = self._array(state, 2 * self.n_wheels, "measurement")
        self._call("prepare", m, ctypes.byref(self._result))
        return self._record()

    def prepare_next(self, preview: ReferencePreview) -> CStepResult | None:
        """``<name>_prepare_next`` (the DAQP export; as ``NonlinearMPC.prepare_next``): the
        next step's QP prepared after this step's voltages were applied, for ``preview``
        (set as the reference). None when nothing was prepared."""
        if not self.has_prepare_next:
            raise ValueError("this library has no prepare_next (the OSQP RTI export)")
        self.set_reference(preview)
        code = self._fn["prepare_next"](ctypes.byref(self._result))
        if code < 0:
            raise ValueError(f"prepare_next: {_ERRORS.get(code, f'error {code}')}")
        return self._record() if code == 1 else None

    def static_bytes(self) -> int:
        """The controller's static storage in bytes (``<name>_static_bytes``, DAQP export)."""
        return int(self._fn["static_bytes"]())

    def step(self, measurement: Measurement | ArrayLike) -> CStepResult:
        """One step from the measured (φ, i), shape (2n,)."""
        state = measurement.state if isinstance(measurement, Measurement) else measurement
        m = self._array(state, 2 * self.n_wheels, "measurement")
        self._call("step", m, ctypes.byref(self._result))
        return self._record()

    def _record(self) -> CStepResult:
        r = self._result
        return CStepResult(
            voltages=np.array(r.voltages[:], dtype=float),
            planned_voltages=np.array(r.planned_voltages[:], dtype=float),
            status=_STATUS[r.status],
            fallback=_FALLBACK[r.fallback],
            iterations=int(r.iterations),
            sweeps=int(r.sweeps),
            fallback_count=int(r.fallback_count),
            solve_time_s=float(r.solve_time_s),
            step_time_s=float(r.step_time_s),
            step_cpu_time_s=float(r.step_cpu_time_s),
        )
