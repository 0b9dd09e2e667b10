"""The linearised MPC's per-step time in two source trees, interleaved, on the same inputs.

Records the inputs (time, measurement, preview) of closed loops of the LMPC (paper robot,
dt = 10 ms, ``--horizon`` N, default 25) against the simulator once, with this tree, then replays
them in a fresh process per tree and round, alternating the trees (A B A B ...), so that both
see the same machine load. Each replay steps a new controller through every recorded run
(``reset`` between runs) ``--reps`` times after one warm-up pass and reports, over the steps
after each run's first ``--warmup``: the median, p99 and max wall time of ``step`` (the whole
call, supervision included, as ``ControlResult.step_time_s`` in ``bench_lmpc.py``), the median
thread CPU time, OSQP's own solve time and the step time less it. The replayed voltages of the
two trees are compared as well (the inputs are recorded, so a tree's output cannot change them;
the step budget is the offline one, so no solve is stopped by the clock).

``--phases`` adds, per tree, the median time of each phase of the step (wrappers around the
controller's methods; each adds ~0.3 µs; phases a tree does not have are left out; a
phase listed under two classes is the same code before and after a move).

``--controller rti`` does the same for the NMPC's real-time iteration (default settings, paper
robot, the spin_translate and aggressive closed loops), with its own phases (the RTI sweep, of
which the QP data are the part outside OSQP's update and solve; the parameters; the conclusion).

``--qp-solver daqp|daqp-ldp`` steps the LMPC on DAQP (the QP, or its LDP formed in Python:
``DAQPForm.LDP``), ``--advance`` with ``prepare_next`` after each step (untimed: the rows are
the feedback phase).

Run: ``python benchmarks/compare_trees.py /work/main . [--rounds 4] [--horizon 25]
[--controller lmpc|rti] [--qp-solver osqp|daqp|daqp-ldp] [--advance] [--phases]``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

DT = 0.01
SCENARIOS = {"lmpc": ("figure_eight", "aggressive"), "rti": ("spin_translate", "aggressive")}

# (class path, method, label): the phases of LinearMPC.step that --phases times.
PHASES = (
    ("mecanum_mpc.controllers.supervision:MeasurementSupervisor", "begin", "supervision.begin"),
    ("mecanum_mpc.controllers.lmpc.controller:LinearMPC", "_measured_state", "measured state"),
    ("mecanum_mpc.controllers.lmpc.controller:LinearMPC", "_reference", "reference rows"),
    ("mecanum_mpc.controllers.lmpc.controller:LinearMPC", "_linearize", "linearisation"),
    ("mecanum_mpc.controllers.lmpc.qp_data:LMPCQPData", "cost_vector", "cost vector q"),
    ("mecanum_mpc.controllers.lmpc.qp_data:LMPCQPData", "bounds", "bounds l, u"),
    ("mecanum_mpc.controllers.osqp_workspace:OSQPWorkspace", "set_time_limit", "time limit"),
    ("mecanum_mpc.controllers.osqp_workspace:OSQPWorkspace", "update", "OSQP update"),
    ("mecanum_mpc.controllers.daqp_workspace:DAQPWorkspace", "update", "DAQP vectors (full)"),
    (
        "mecanum_mpc.controllers.daqp_workspace:DAQPWorkspace",
        "update_initial_state",
        "DAQP vectors (x0 shift)",
    ),
    ("mecanum_mpc.controllers.daqp_workspace:DAQPWorkspace", "solve", "DAQP solve call"),
    ("mecanum_mpc.controllers.lmpc.condensed:CondensedQP", "primal", "condensed primal"),
    ("mecanum_mpc.controllers.lmpc.condensed:CondensedQP", "inequality_duals", "condensed duals"),
    ("mecanum_mpc.controllers.lmpc.controller:LinearMPC", "_prepared_for", "prepared check"),
    ("mecanum_mpc.controllers.lmpc.controller:LinearMPC", "_feedback", "feedback path (all)"),
    ("mecanum_mpc.controllers.lmpc.daqp_ldp:DAQPLDPWorkspace", "solve", "DAQP solve call"),
    (
        "mecanum_mpc.controllers.lmpc.daqp_ldp:DAQPLDPWorkspace",
        "update_initial_state",
        "DAQP vectors (x0 shift)",
    ),
    ("mecanum_mpc.controllers.lmpc.controller:LinearMPC", "_warm_start", "warm start"),
    ("mecanum_mpc.controllers.lmpc.solve_chain:SolveChain", "_warm_start", "warm start"),
    ("mecanum_mpc.controllers.osqp_workspace:OSQPWorkspace", "solve", "OSQP solve call"),
    ("mecanum_mpc.controllers.lmpc.qp_data:LMPCQPData", "unpack", "unpack"),
    ("mecanum_mpc.controllers.lmpc.qp_data:LMPCQPData", "predicted_effort", "predicted effort"),
    ("mecanum_mpc.controllers.lmpc.controller:LinearMPC", "_accept", "accept + result"),
    ("mecanum_mpc.controllers.lmpc.solve_chain:SolveChain", "_accept", "accept + result"),
    ("mecanum_mpc.controllers.supervision:MeasurementSupervisor", "finish", "supervision.finish"),
)
# The same for the RTI (--controller rti).
RTI_PHASES = (
    ("mecanum_mpc.controllers.supervision:MeasurementSupervisor", "begin", "supervision.begin"),
    ("mecanum_mpc.controllers.nmpc.controller:NonlinearMPC", "_problem", "parameters p"),
    ("mecanum_mpc.controllers.nmpc.rti:RealTimeIteration", "iterate", "RTI sweep (all)"),
    ("mecanum_mpc.controllers.osqp_workspace:OSQPWorkspace", "update", "OSQP update (A too)"),
    ("mecanum_mpc.controllers.osqp_workspace:OSQPWorkspace", "warm_start", "OSQP warm start"),
    ("mecanum_mpc.controllers.osqp_workspace:OSQPWorkspace", "solve", "OSQP solve call"),
    ("mecanum_mpc.controllers.nmpc.solve_chain:NMPCSolveChain", "conclude", "conclude + result"),
    ("mecanum_mpc.controllers.supervision:MeasurementSupervisor", "finish", "supervision.finish"),
)


def _controller(kind: str, horizon: int, qp_solver: str = "osqp"):
    """The controller the comparison steps (offline budget: no solve stopped by the clock)."""
    from mecanum_mpc.controllers.tuning import OFFLINE_STEP_BUDGET_S, MPCTuning
    from mecanum_mpc.params import PlatformParams

    tuning = MPCTuning(horizon=horizon, sample_time_s=DT, step_budget_s=OFFLINE_STEP_BUDGET_S)
    if kind == "rti":
        from mecanum_mpc.controllers.nmpc import NMPCConfig, NMPCSolver, NonlinearMPC

        return NonlinearMPC(
            NMPCConfig(params=PlatformParams(), tuning=tuning, solver=NMPCSolver.RTI)
        )
    from mecanum_mpc.controllers.lmpc import DAQPForm, LinearMPC, LMPCConfig, QPSolver

    solver = QPSolver.OSQP if qp_solver == "osqp" else QPSolver.DAQP
    form = DAQPForm.LDP if qp_solver == "daqp-ldp" else DAQPForm.QP
    return LinearMPC(
        LMPCConfig(params=PlatformParams(), tuning=tuning, qp_solver=solver, daqp_form=form)
    )


def record(
    path: Path, horizon: int, kind: str = "lmpc", qp_solver: str = "osqp", advance: bool = False
) -> None:
    """Closed loops of this tree's controller; their step inputs as arrays in ``path`` (.npz)."""
    from mecanum_mpc.closed_loop import run_closed_loop
    from mecanum_mpc.params import PlatformParams
    from mecanum_mpc.reference import EnvelopePolicy, generate_reference
    from mecanum_mpc.scenario import load_scenario
    from mecanum_mpc.simulator import PlantConfig, Simulator

    params = PlatformParams()
    ctrl = _controller(kind, horizon, qp_solver)
    arrays: dict[str, np.ndarray] = {}
    for run, name in enumerate(SCENARIOS[kind]):
        rows: list[tuple] = []
        inner = ctrl.step

        def step(t, m, p, rows=rows, inner=inner):
            rows.append((t, m.state, p.time_s, p.body_velocity, p.body_acceleration))
            return inner(t, m, p)

        ctrl.step = step
        ref = generate_reference(load_scenario(name), DT, params, EnvelopePolicy.PASS)
        plant = Simulator(PlantConfig(params=params))
        run_closed_loop(plant, ctrl, ref, scenario=name, advance=advance)
        ctrl.step = inner
        for j, key in enumerate(("t", "x", "pt", "pv", "pa")):
            arrays[f"{run}/{key}"] = np.array([r[j] for r in rows])
    np.savez(path, n_runs=len(SCENARIOS[kind]), **arrays)


def _wrap_phases(acc: dict[str, float], phases: tuple[tuple[str, str, str], ...]) -> None:
    import importlib

    for where, name, label in phases:
        module, cls_name = where.split(":")
        try:
            cls = getattr(importlib.import_module(module), cls_name)
        except ModuleNotFoundError:  # a module the other tree does not have
            continue
        if not hasattr(cls, name):
            continue
        inner = getattr(cls, name)

        def timed(*a, _inner=inner, _label=label, **k):
            t0 = time.perf_counter()
            out = _inner(*a, **k)
            acc[_label] = acc.get(_label, 0.0) + time.perf_counter() - t0
            return out

        setattr(cls, name, timed)


def worker(
    inputs: Path,
    out: Path,
    reps: int,
    warmup: int,
    phases: bool,
    kind: str = "lmpc",
    qp_solver: str = "osqp",
    advance: bool = False,
) -> None:
    """Replay the recorded inputs into this process's tree (its PYTHONPATH); with ``advance``
    ``prepare_next`` after each step with the next recorded preview (untimed: the rows are
    the feedback phase)."""
    from threadpoolctl import threadpool_limits

    from mecanum_mpc.signals import Measurement, ReferencePreview

    data = np.load(inputs)
    runs = []
    for r in range(int(data["n_runs"])):
        t, x, pt, pv, pa = (data[f"{r}/{k}"] for k in ("t", "x", "pt", "pv", "pa"))
        n = x.shape[1] // 2
        runs.append(
            [
                (
                    float(t[k]),
                    Measurement(x[k, :n], x[k, n:]),
                    ReferencePreview(pt[k], pv[k], pa[k]),
                )
                for k in range(t.shape[0])
            ]
        )
    ctrl = _controller(kind, runs[0][0][2].horizon, qp_solver)
    table = RTI_PHASES if kind == "rti" else PHASES
    acc: dict[str, float] = {}
    if phases:
        _wrap_phases(acc, table)
    wall, cpu, osqp, per_phase, volts = [], [], [], [], []
    with threadpool_limits(limits=1):
        for rep in range(reps + 1):
            for run in runs:
                ctrl.reset()
                for k, (t, m, p) in enumerate(run):
                    acc.clear()
                    c0, w0 = time.thread_time(), time.perf_counter()
                    res = ctrl.step(t, m, p)
                    w1, c1 = time.perf_counter(), time.thread_time()
                    if rep == 0:
                        volts.append(res.voltages)
                    elif k >= warmup:
                        wall.append(w1 - w0)
                        cpu.append(c1 - c0)
                        osqp.append(res.solve_time_s)
                        per_phase.append(dict(acc))
                    if advance and k + 1 < len(run):
                        ctrl.prepare_next(res, run[k + 1][2])
    labels = [label for _, _, label in table if any(label in d for d in per_phase)]
    summary = {
        "wall": wall,
        "cpu": cpu,
        "osqp": osqp,
        "phases": {lab: float(np.median([d.get(lab, 0.0) for d in per_phase])) for lab in labels},
    }
    out.write_text(json.dumps(summary))
    np.save(out.with_suffix(".npy"), np.array(volts))


def _run_tree(tree: Path, args: argparse.Namespace, inputs: Path, out: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree), OMP_NUM_THREADS="1")
    cmd = [sys.executable, str(Path(__file__).resolve()), "_worker", str(inputs), str(out)]
    cmd += ["--reps", str(args.reps), "--warmup", str(args.warmup), "--controller", args.controller]
    cmd += ["--phases"] if args.phases else []
    cmd += ["--qp-solver", args.qp_solver] + (["--advance"] if args.advance else [])
    subprocess.run(cmd, env=env, cwd=tree, check=True)
    return json.loads(out.read_text())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("trees", nargs=2, type=Path, help="two source trees: before, after")
    parser.add_argument("--rounds", type=int, default=4, help="A/B alternations")
    parser.add_argument("--reps", type=int, default=2, help="replays per process")
    parser.add_argument("--warmup", type=int, default=10, help="steps dropped per run")
    parser.add_argument("--horizon", type=int, default=25)
    parser.add_argument("--phases", action="store_true", help="median per phase")
    parser.add_argument("--controller", choices=("lmpc", "rti"), default="lmpc")
    parser.add_argument(
        "--qp-solver",
        choices=("osqp", "daqp", "daqp-ldp"),
        default="osqp",
        help="LMPC: OSQP, DAQP, or DAQP given the LDP (DAQPForm.LDP)",
    )
    parser.add_argument(
        "--advance", action="store_true", help="LMPC: prepare_next after each step (untimed)"
    )
    args = parser.parse_args()
    trees = [t.resolve() for t in args.trees]
    with tempfile.TemporaryDirectory() as tmp:
        inputs = Path(tmp) / "inputs.npz"
        record(inputs, args.horizon, args.controller, args.qp_solver, args.advance)
        pooled = {tree: {"wall": [], "cpu": [], "osqp": []} for tree in trees}
        ratios, phases = [], {}
        for r in range(args.rounds):
            medians = []
            for i, tree in enumerate(trees):
                res = _run_tree(tree, args, inputs, Path(tmp) / f"{i}.json")
                for key in ("wall", "cpu", "osqp"):
                    pooled[tree][key] += res[key]
                medians.append(np.median(res["wall"]))
                phases.setdefault(tree, []).append(res["phases"])
            ratios.append(medians[1] / medians[0])
            print(f"round {r}: median step {medians[0] * 1e6:.1f} -> {medians[1] * 1e6:.1f} µs")
        volts = [np.load(Path(tmp) / f"{i}.npy") for i in range(2)]
    print(
        f"\n{args.controller}, N = {args.horizon}, {len(volts[0])} recorded steps, paper robot, "
        "dt = 10 ms"
    )
    # ControlResult.solve_time_s: OSQP's own time (LMPC), the whole sweep (RTI: QP data and OSQP).
    solver = "RTI sweep" if args.controller == "rti" else "OSQP's own"
    for tree in trees:
        p = {k: np.asarray(v) * 1e6 for k, v in pooled[tree].items()}
        print(
            f"{tree}\n  step median {np.median(p['wall']):7.1f}  p99 "
            f"{np.percentile(p['wall'], 99):7.1f}  max {p['wall'].max():7.0f} µs ({p['wall'].size}"
            f" steps); cpu median {np.median(p['cpu']):7.1f} µs; {solver} median "
            f"{np.median(p['osqp']):7.1f} µs; step − that median "
            f"{np.median(p['wall'] - p['osqp']):7.1f} µs"
        )
        if args.phases:
            for label in phases[tree][0]:
                values = [ph.get(label, 0.0) * 1e6 for ph in phases[tree]]
                print(
                    f"    {label:22s} median {np.median(values):6.1f} µs "
                    f"(rounds {min(values):.1f}–{max(values):.1f})"
                )
    print(
        "ratio of median step times (after/before) per round: "
        + ", ".join(f"{r:.2f}" for r in ratios)
    )
    diff = float(np.max(np.abs(volts[0] - volts[1])))
    print(f"max |Δu| between the trees' replayed voltages: {diff:.3g} V")


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "_worker":
        w = argparse.ArgumentParser()
        w.add_argument("cmd")
        w.add_argument("inputs", type=Path)
        w.add_argument("out", type=Path)
        w.add_argument("--reps", type=int, default=2)
        w.add_argument("--warmup", type=int, default=10)
        w.add_argument("--phases", action="store_true")
        w.add_argument("--controller", default="lmpc")
        w.add_argument("--qp-solver", default="osqp")
        w.add_argument("--advance", action="store_true")
        a = w.parse_args()
        worker(a.inputs, a.out, a.reps, a.warmup, a.phases, a.controller, a.qp_solver, a.advance)
    else:
        main()
