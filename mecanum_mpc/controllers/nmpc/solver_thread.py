"""IPOPT's calls on a dedicated solver thread, so that a step returns within its budget.

An IPOPT call cannot be stopped before its first iteration check (CasADi's call, IPOPT's
set-up, MUMPS's analysis, the first evaluations and factorisation), nor inside a long or
preempted iteration: :class:`~mecanum_mpc.controllers.nmpc.solvers.IterationDeadline` acts only
between iterations. So the step does not make the call itself: :class:`IpoptThread` runs it on
a thread of its own and the step waits for it at most until its deadline. CasADi's Python
bindings release the GIL inside a call, and numeric evaluation of built Functions is
thread-safe (each concurrent call checks out its own work memory; what is not thread-safe,
graph construction and freeing, never happens on this thread: see
:mod:`mecanum_mpc.casadi_lock`), so the step's model check and fallback run while the call goes
on.

The step hands the call over (:meth:`IpoptThread.submit`), prepares its checked fallback while
the call runs, and then waits for the result (:meth:`IpoptThread.result`). What the step needs
of IPOPT's statistics (return status, iterations) is read here, on the solver thread, before
the result is handed back: from the iteration callback when it stopped the call (status
``User_Requested_Stop``, its own count of iterations), else from the call's ``stats()`` (a
dictionary of some 30 entries, ≈ 70 µs, once per 1000 calls measured at ≈ 3 ms with ≈ 930
page faults on the step's thread: never read there).

A call the step stopped waiting for is *abandoned*: its iteration callback is told to stop at
the next iteration check (:meth:`IterationDeadline.abort`), and the step takes the checked
fallback. Until the call has returned the thread is busy, and the steps in between do not wait
for it (that would move the overrun into them): they fall back too. What the abandoned call
returns is collected by the first step that finds the thread free (:meth:`IpoptThread.collect`)
and used only as that step's warm start, after
:class:`~mecanum_mpc.controllers.nmpc.solve_chain.NMPCSolveChain` has checked it (module
docstring there).

One thread per controller, started at construction (its first call, the solve at rest of
``NonlinearMPC._prepare``, pays the thread's first-use costs), a daemon, stopped by
:meth:`IpoptThread.close` (``NonlinearMPC.close``, its context manager, or a finaliser when the
controller is collected).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from mecanum_mpc.controllers.base import SolverStatus
from mecanum_mpc.controllers.nmpc.solvers import IterationDeadline, _Solution, ipopt_status
from mecanum_mpc.controllers.nmpc.transcription import TrackingOCP

FloatArray = NDArray[np.float64]

__all__ = ["IpoptThread"]

_JOIN_TIMEOUT_S = 30.0
"""How long :meth:`IpoptThread.close` waits for an aborted call to return [s]: it stops at its
next iteration check, so this is never reached unless IPOPT hangs inside one iteration."""


class IpoptThread:
    """One IPOPT call at a time on a dedicated daemon thread, waited for with a deadline.

    Parameters
    ----------
    solver : IPOPT's function (built with ``deadline`` as its iteration callback)
    ocp : the transcribed NLP (bounds, sizes)
    deadline : IPOPT's iteration callback; armed by :meth:`solve` before the call is handed
        over, aborted when the step gives up on it
    name : the thread's name

    Attributes
    ----------
    abandoned : calls the steps stopped waiting for, since construction
    returned_at : ``time.perf_counter()`` [s] when the last call's result was ready
    """

    def __init__(
        self, solver: ca.Function, ocp: TrackingOCP, deadline: IterationDeadline, name: str
    ) -> None:
        self._ocp, self._deadline = ocp, deadline
        # CasADi's buffer interface: the call reads and writes these arrays in place, one C
        # call with the GIL released. A plain ``solver(x0=...)`` converts its inputs, outputs
        # and ``stats()`` through many small binding calls, each of which gives the GIL up
        # and waits for it again: with the step's thread busy in Python after an abandoned
        # call, every wait was up to the 5 ms switch interval, and an aborted call took
        # 40–90 ms to come back instead of 1–4 ms. Now only the iteration callback and the
        # return take the GIL; the statistics are read on this thread (_statistics).
        self._buffer, self._eval = solver.buffer()
        self._in = {name: np.zeros(solver.nnz_in(i)) for i, name in enumerate(solver.name_in())}
        self._out = {name: np.zeros(solver.nnz_out(i)) for i, name in enumerate(solver.name_out())}
        for i, name in enumerate(solver.name_in()):
            self._buffer.set_arg(i, memoryview(self._in[name]))
        for i, name in enumerate(solver.name_out()):
            self._buffer.set_res(i, memoryview(self._out[name]))
        self._cond = threading.Condition(threading.Lock())
        self._job = False  # a call handed over, not yet started
        self._solution: _Solution | None = None  # the last call's, made on this thread
        self._after: Callable[[_Solution], _Solution] | None = None  # see submit
        self._pending = False  # submitted, its result not yet asked for
        self._started = False  # the submitted call has been taken up by the thread
        self._running = False  # a call handed over and not yet returned
        self._orphan = False  # the running (or returned, uncollected) call was abandoned
        self._closed = False
        self.abandoned = 0
        self.returned_at = 0.0
        deadline.on_first = self._notify
        self._thread = threading.Thread(target=self._serve, name=name, daemon=True)
        self._thread.start()

    # The thread ----------------------------------------------------------------------------
    def _serve(self) -> None:
        cond = self._cond
        while True:
            with cond:
                while not self._job and not self._closed:
                    cond.wait()
                if not self._job:
                    return  # closed
                self._job = False
                self._started = True  # submit waits for this before the step runs Python
                cond.notify_all()
            failed = False
            start = time.perf_counter()
            try:
                self._eval()
            except Exception:  # a failed solve for the collecting step; the thread goes on
                failed = True
            solution = self._solution_of(failed, time.perf_counter() - start)
            with cond:
                self._solution, self._running = solution, False
                self.returned_at = time.perf_counter()
                cond.notify_all()

    def _solution_of(self, failed: bool, elapsed_s: float) -> _Solution:
        """The returned call's solution record, made on this thread: outputs copied, status
        and iterations (:meth:`_statistics`), then what the step's ``after`` concludes from
        it (not for an abandoned call: nobody waits for that). An exception inside the call
        is a ``NUMERICAL_ERROR`` without an iterate (the checked fallback follows; ``strict``
        raises there)."""
        out = self._out
        if failed:
            nan = np.full_like(out["x"], np.nan)
            return _Solution(nan, None, None, SolverStatus.NUMERICAL_ERROR, 0, elapsed_s)
        status, iterations = self._statistics()
        sol = _Solution(
            out["x"].copy(),
            out["lam_x"].copy(),
            out["lam_g"].copy(),
            status,
            iterations,
            elapsed_s,
        )
        with self._cond:
            after = None if self._orphan else self._after
        if after is None:
            return sol
        try:
            return after(sol)
        except Exception:  # the step concludes the plain record itself
            return sol

    def _statistics(self) -> tuple[SolverStatus, int]:
        """The returned call's status and iterations, read on this thread: the iteration
        callback's when it stopped the call (no ``stats()`` needed), else ``stats()``'s."""
        deadline = self._deadline
        if deadline.stopped:
            return SolverStatus.TIME_LIMIT, deadline.iterations  # User_Requested_Stop
        try:
            stats = self._buffer.stats()
        except Exception:  # no statistics: a failed solve, as an exception inside the call
            return SolverStatus.NUMERICAL_ERROR, deadline.iterations
        return ipopt_status(stats.get("return_status", "")), int(stats.get("iter_count", 0))

    # The step's side -----------------------------------------------------------------------
    @property
    def busy(self) -> bool:
        """Whether a call is running (an abandoned one, between steps)."""
        return self._running

    @property
    def alive(self) -> bool:
        """Whether the thread is running (False after :meth:`close`)."""
        return self._thread.is_alive()

    def solve(
        self,
        guess: FloatArray,
        p: FloatArray,
        lam_w: FloatArray | None,
        lam_g: FloatArray | None,
        *,
        stop_before: float = math.inf,
        wait_until: float = math.inf,
        after: Callable[[_Solution], _Solution] | None = None,
    ) -> _Solution | None:
        """:meth:`submit` then :meth:`result`: IPOPT from ``guess`` and the duals on the
        thread, None if it had not returned at ``wait_until`` (then abandoned)."""
        self.submit(
            guess, p, lam_w, lam_g, stop_before=stop_before, after=after, start_by=wait_until
        )
        return self.result(wait_until)

    def submit(
        self,
        guess: FloatArray,
        p: FloatArray,
        lam_w: FloatArray | None,
        lam_g: FloatArray | None,
        *,
        stop_before: float = math.inf,
        after: Callable[[_Solution], _Solution] | None = None,
        start_by: float = math.inf,
    ) -> None:
        """Hand IPOPT from ``guess`` and the duals (zero if None) to the thread, and return
        once the thread has taken the call up (at the latest at ``start_by``,
        ``time.perf_counter()`` [s]).

        Why wait for that: the thread needs the GIL to leave its wait and enter the call; a
        step that went on in Python at once (its fallback) would hold the GIL and delay the
        call's start by its whole length (Python hands the GIL over to a waiting thread only
        when the holder blocks, or after the 5 ms switch interval): measured +0.25 ms median
        per step. Inside the call the GIL is free until IPOPT's first iteration callback.

        ``stop_before``: the iteration callback stops the call before an iteration that
        would end after it (``time.perf_counter()`` [s]). ``after``: run on this thread on
        the call's solution record before it is handed back (the step's conclusions that
        depend on the answer: its model check, the shifted warm start), unless the call was
        abandoned by then. The thread must be free (:attr:`busy` False and the last
        abandoned call collected); :meth:`result` follows.
        """
        if self._running or self._orphan or self._pending:
            raise RuntimeError("IpoptThread.submit: the previous call has not been collected")
        if self._closed:
            raise RuntimeError("IpoptThread.submit: the solver thread is closed")
        ocp, arg = self._ocp, self._in
        arg["x0"][:], arg["p"][:] = guess, p
        arg["lbx"][:], arg["ubx"][:], arg["lbg"][:], arg["ubg"][:] = (
            ocp.lbw,
            ocp.ubw,
            ocp.lbg,
            ocp.ubg,
        )
        _set_or_zero(arg["lam_x0"], lam_w)
        _set_or_zero(arg["lam_g0"], lam_g)
        # Armed here, before the hand-over, so that an abort cannot come before the arming.
        self._deadline.arm(stop_before)
        cond = self._cond
        with cond:
            self._after, self._started = after, False
            self._job = self._running = self._pending = True
            cond.notify_all()
            timeout = None if math.isinf(start_by) else max(start_by - time.perf_counter(), 0.0)
            cond.wait_for(lambda: self._started, timeout)

    def result(self, wait_until: float = math.inf) -> _Solution | None:
        """The submitted call's solution, waited for at most until ``wait_until``
        (``time.perf_counter()`` [s]); None if it had not returned then: it is abandoned
        (told to stop at its next iteration check, collected later by :meth:`collect`)."""
        cond = self._cond
        with cond:
            if not self._pending:
                raise RuntimeError("IpoptThread.result: no call was submitted")
            self._pending = False
            timeout = None if math.isinf(wait_until) else max(wait_until - time.perf_counter(), 0.0)
            cond.wait_for(lambda: not self._running, timeout)
            if self._running:
                self._orphan = True
                self.abandoned += 1
                self._deadline.abort()
                return None
        return self._take()

    def _notify(self) -> None:
        """Wake the step waiting in :meth:`wait_first_iterate` (on this thread, in IPOPT's
        first iteration callback)."""
        with self._cond:
            self._cond.notify_all()

    def wait_first_iterate(self, until: float) -> None:
        """Wait until the submitted call has reached IPOPT's first iteration callback (or has
        returned), at most until ``until`` (``time.perf_counter()`` [s]).

        Why: the callback needs the GIL, and a step running Python beside the call (its
        fallback) holds it; Python hands the GIL to a waiting thread only when the holder
        blocks (or after the 5 ms switch interval), so the callback would wait for all of it.
        IPOPT reaches its first callback after its set-up and first evaluations; the next one
        comes an iteration later, the widest gap of the call.
        """
        deadline = self._deadline
        with self._cond:
            timeout = max(until - time.perf_counter(), 0.0)
            self._cond.wait_for(lambda: deadline.calls > 0 or not self._running, timeout)

    def wait(self, until: float) -> bool:
        """Wait for a running call at most until ``until`` (``time.perf_counter()`` [s]);
        whether the thread is free of it."""
        with self._cond:
            timeout = max(until - time.perf_counter(), 0.0)
            return self._cond.wait_for(lambda: not self._running, timeout)

    def collect(self) -> _Solution | None:
        """The result of the last abandoned call once it has returned (then the thread is
        free), else None (still running, or nothing abandoned)."""
        with self._cond:
            if not self._orphan or self._running:
                return None
            self._orphan = False
        return self._take()

    def settle(self) -> _Solution | None:
        """Abort a running call and wait for it (outside any step: ``reset``, ``prepare``);
        its result, if one was abandoned, else None."""
        with self._cond:
            if self._pending:  # submitted, its result never asked for: as abandoned
                self._pending, self._orphan = False, True
            if self._running:
                self._deadline.abort()
                self._cond.wait_for(lambda: not self._running, _JOIN_TIMEOUT_S)
            if not self._orphan:
                return None
            self._orphan = False
        return self._take()

    def _take(self) -> _Solution:
        """The returned call's solution record, as the thread made it (:meth:`_solution_of`)."""
        sol, self._solution = self._solution, None
        if sol is None:  # pragma: no cover - every returned call leaves one
            raise RuntimeError("IpoptThread: a returned call left no solution")
        return sol

    def close(self) -> None:
        """Abort a running call, stop the thread and wait for it to end (idempotent)."""
        with self._cond:
            self._closed = True
            if self._running:
                self._deadline.abort()
            self._cond.notify_all()
        if self._thread is not threading.current_thread():
            self._thread.join(_JOIN_TIMEOUT_S)


def _set_or_zero(target: FloatArray, value: FloatArray | None) -> None:
    if value is None:
        target.fill(0.0)
    else:
        target[:] = value
