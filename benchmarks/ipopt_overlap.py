"""What preparing the checked fallback during IPOPT's call costs an accepted step (issue 11).

Two IPOPT controllers (N = 25, dt = 10 ms, the paper robot, offline budget so that every call
runs to IPOPT's own end and every step is the same deterministic computation in both), stepped
alternately in one process on the same measurements (the first one's one-step predictions, a
reference from ``--scenario``): ``overlap`` is the controller as built (the checked fallback
prepared on the step's thread while the call runs, the returned iterate's check and
warm-start shift made on the solver thread), ``after`` has both switched off on the instance
(the fallback chosen and the iterate checked and shifted on the step's thread after the call,
as before issue 11's item 1). Per variant: step wall time and thread CPU time (median / p99),
the work after the wait (:class:`phase_timing.WaitProbe`); the paired difference of the step
wall time (the same problem in both, one after the other), and whether the voltages are the
same bit for bit (they must be).

Run: ``python benchmarks/ipopt_overlap.py [--scenario paper_step] [--steps 200]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from phase_timing import WaitProbe
from threadpoolctl import threadpool_limits

from mecanum_mpc.controllers.nmpc import NMPCConfig, NMPCSolver, NonlinearMPC
from mecanum_mpc.controllers.tuning import OFFLINE_STEP_BUDGET_S, MPCTuning
from mecanum_mpc.reference import EnvelopePolicy, generate_reference
from mecanum_mpc.scenario import load_scenario

DT = 0.01


def _controller(overlap: bool, first_iterate: bool = True) -> NonlinearMPC:
    tuning = MPCTuning(step_budget_s=OFFLINE_STEP_BUDGET_S)
    ctrl = NonlinearMPC(NMPCConfig(solver=NMPCSolver.IPOPT, tuning=tuning))
    if not first_iterate:  # the fallback prepared at once after the hand-over
        ctrl._chain.thread.wait_first_iterate = lambda until: None
    if not overlap:
        ctrl._chain._prepare_fallback = lambda x0, w: None  # chosen after the wait instead
        ctrl._chain.thread_check = None  # the returned iterate checked on the step's thread
    return ctrl


def _spread(values: list[float]) -> str:
    v = np.asarray(values) * 1e3
    v = v[np.isfinite(v)]
    return f"{np.median(v):.3f} / {np.percentile(v, 99):.3f} ms"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="paper_step")
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--warmup", type=int, default=10)
    args = parser.parse_args()
    ref = generate_reference(load_scenario(args.scenario), DT, policy=EnvelopePolicy.PASS)
    steps = min(args.steps, ref.n_samples - ctrl_horizon() - 1)
    variants = {
        "overlap": _controller(True),
        "at once": _controller(True, first_iterate=False),
        "after": _controller(False),
    }
    probes = {name: WaitProbe(ctrl) for name, ctrl in variants.items()}
    wall: dict[str, list[float]] = {name: [] for name in variants}
    call: dict[str, list[float]] = {name: [] for name in variants}
    cpu: dict[str, list[float]] = {name: [] for name in variants}
    same = True
    x = np.zeros(6)
    for ctrl in variants.values():
        ctrl.prepare(ref.preview(0, ctrl.horizon))
    for k in range(steps):
        results = {}
        for name, ctrl in variants.items():
            probes[name].begin_step()
            w0, c0 = time.perf_counter(), time.thread_time()
            results[name] = ctrl.step(k * DT, x, ref.preview(k, ctrl.horizon))
            c1, w1 = time.thread_time(), time.perf_counter()
            probes[name].end_step()
            if k >= args.warmup:
                wall[name].append(w1 - w0)
                call[name].append(results[name].solve_time_s)
                cpu[name].append(c1 - c0)
        same &= all(
            np.array_equal(results["overlap"].voltages, r.voltages) for r in results.values()
        )
        predicted = results["overlap"].predicted_states
        if predicted is not None:
            x = predicted[1]
    print(f"IPOPT, N = 25, offline budget, {args.scenario}, {steps - args.warmup} steps each")
    for name in variants:
        after = probes[name].record.after_cpu_s[args.warmup :]
        print(
            f"{name:8s} step wall median / p99 {_spread(wall[name])}, thread CPU "
            f"{_spread(cpu[name])}, after the wait CPU {_spread(after)}"
        )
    for name in ("overlap", "at once"):
        for label, series in (("step wall", wall), ("IPOPT call", call)):
            diff = (np.asarray(series[name]) - np.asarray(series["after"])) * 1e3
            q = np.percentile(diff, [25, 50, 75])
            print(
                f"paired {label} difference {name} − after (the same problem): median "
                f"{q[1]:+.3f} ms (quartiles {q[0]:+.3f} / {q[2]:+.3f})"
            )
    print(f"voltages bit-identical: {same}")
    for ctrl in variants.values():
        ctrl.close()


def ctrl_horizon() -> int:
    return MPCTuning().horizon


if __name__ == "__main__":
    with threadpool_limits(limits=1):
        main()
