"""The floor OSQP sets under the linearised MPC's step: its calls alone, on the step's own data.

Steps the LMPC (paper robot, dt = 10 ms, ``--horizon`` N, default 25, offline step budget) through
the figure_eight and aggressive closed loops against the simulator and records every call it
makes on its OSQP workspace (``reset_rho``, ``update`` with A's values when they changed,
``warm_start``, ``solve``) with their arguments. Then it replays that call sequence alone, in
order, on the same workspace, ``--reps`` times: the same C computations as in the steps (the
iterations are checked to be the same), without the controller's Python around them. Printed,
over the steps after each run's first ``--warmup``: the median step time of the controller
(``ControlResult.step_time_s``, as ``bench_lmpc.py``, and thread CPU), the median time of
``solve()`` alone and of all the step's OSQP calls alone, and what the step spends outside them.

Issue 15's goal for the Python LMPC (median step <= 0.10 ms in ``bench_lmpc.py``) cannot be met
while the ``solve()`` alone takes that long.

Run: ``python benchmarks/osqp_floor.py [--horizon 25] [--reps 3]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from threadpoolctl import threadpool_limits

from mecanum_mpc.closed_loop import run_closed_loop
from mecanum_mpc.controllers.lmpc import LinearMPC, LMPCConfig
from mecanum_mpc.controllers.osqp_workspace import OSQPWorkspace
from mecanum_mpc.controllers.tuning import OFFLINE_STEP_BUDGET_S, MPCTuning
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.reference import EnvelopePolicy, generate_reference
from mecanum_mpc.scenario import load_scenario
from mecanum_mpc.simulator import PlantConfig, Simulator

DT = 0.01
SCENARIOS = ("figure_eight", "aggressive")


class _Recording:
    """Wraps a workspace's per-step methods; keeps (name, copied args) per call, and per
    step (between two ``solve`` calls) the index of its first call."""

    def __init__(self, ws: OSQPWorkspace) -> None:
        self.calls: list[tuple[str, tuple]] = []
        self.iterations: list[int] = []
        for name in ("reset_rho", "update", "warm_start", "solve"):
            inner = getattr(ws, name)
            setattr(ws, name, self._wrap(name, inner))

    def _wrap(self, name, inner):
        def call(*args):
            self.calls.append((name, tuple(None if a is None else np.array(a) for a in args)))
            out = inner(*args)
            if name == "solve":
                self.iterations.append(out.iterations)
            return out

        return call


def _replay(ws: OSQPWorkspace, calls: list[tuple[str, tuple]]) -> tuple[list, list, list]:
    """The recorded calls on the bare workspace: per solve, (time of solve(), time of the
    step's calls since the last solve, iterations)."""
    solve_t, step_t, iters = [], [], []
    since = 0.0
    for name, args in calls:
        method = getattr(OSQPWorkspace, name)
        t0 = time.perf_counter()
        out = method(ws, *args)
        dt = time.perf_counter() - t0
        if name == "solve":
            solve_t.append(dt)
            step_t.append(since + dt)
            iters.append(out.iterations)
            since = 0.0
        elif name != "reset_rho":
            since += dt
    return solve_t, step_t, iters


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--horizon", type=int, default=25)
    parser.add_argument("--reps", type=int, default=3, help="replays of the OSQP calls")
    parser.add_argument("--warmup", type=int, default=10, help="steps dropped per run")
    args = parser.parse_args()
    params = PlatformParams()
    tuning = MPCTuning(horizon=args.horizon, sample_time_s=DT, step_budget_s=OFFLINE_STEP_BUDGET_S)
    ctrl = LinearMPC(LMPCConfig(params=params, tuning=tuning))
    refs = [
        generate_reference(load_scenario(name), DT, params, EnvelopePolicy.PASS)
        for name in SCENARIOS
    ]
    with threadpool_limits(limits=1):
        run_closed_loop(Simulator(PlantConfig(params=params)), ctrl, refs[0], duration_s=0.3)
        rec = _Recording(ctrl._solver)
        logs, keep = [], []
        for name, ref in zip(SCENARIOS, refs, strict=True):
            log = run_closed_loop(Simulator(PlantConfig(params=params)), ctrl, ref, scenario=name)
            logs.append(log)
            # One solve per step after the first (prepare's and step 0's solves come first):
            # the last ones are the steps after the warm-up.
            total, n = len(rec.iterations), log.step_time_s.size
            keep += list(range(total - (n - args.warmup), total))
        ws = ctrl._solver
        for name in ("reset_rho", "update", "warm_start", "solve"):
            delattr(ws, name)  # back to the class's methods
        replays = [_replay(ws, rec.calls) for _ in range(args.reps)]
    step = np.concatenate([log.step_time_s[args.warmup :] for log in logs])
    own = np.concatenate([log.solve_time_s[args.warmup :] for log in logs])
    keep = np.asarray(keep)
    same = all(np.array_equal(np.asarray(r[2]), rec.iterations) for r in replays)
    solve_alone = np.concatenate([np.asarray(r[0])[keep] for r in replays])
    calls_alone = np.concatenate([np.asarray(r[1])[keep] for r in replays])
    lay = ctrl.layout
    print(
        f"N = {args.horizon}: {lay.n} variables, {lay.m} rows, nnz(A) = {lay.a_indices.size}; "
        f"{step.size} steps after warm-up ({', '.join(SCENARIOS)}); {args.reps} replays; "
        f"iterations of the replays {'equal' if same else 'DIFFERENT from'} the steps'"
    )
    us = 1e6
    print(f"  controller step            median {np.median(step) * us:7.1f} µs")
    print(f"  OSQP's own solve_time      median {np.median(own) * us:7.1f} µs (in the steps)")
    print(f"  solve() alone              median {np.median(solve_alone) * us:7.1f} µs")
    print(
        f"  all OSQP calls alone       median {np.median(calls_alone) * us:7.1f} µs "
        "(update, warm start, solve)"
    )
    print(
        f"  step − OSQP calls (medians) {(np.median(step) - np.median(calls_alone)) * us:6.1f}"
        " µs outside OSQP"
    )


if __name__ == "__main__":
    main()
