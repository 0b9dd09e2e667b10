"""Per-step time of the generated C RTI beside the Python RTI, on the same steps.

Problem: NonlinearMPC with the RTI solver, default settings (N = 25, dt = 10 ms, Radau
shooting with 2 stages, |u| <= U_max hard, the soft friction-effort bound at both ends of
every interval; QP sizes printed), on each platform of ``--platforms`` (default the paper
robot kubela2008 and mecanum4). Both controllers get a 10 s step budget: the generated OSQP
has no timer, and with the 8 ms default the Python controller's OSQP time limit stops some
cold-start QPs on this shared machine, after which the two would no longer compute the same
steps (see tests/test_export_rti.py).

Method, in one process run: the Python RTI runs the closed loop against the full simulator
(after a short warm-up run); at every step the C RTI (the exported project built with its
Makefile's flags, -O2, loaded with ctypes) gets the same measurement and preview. The C time
is measured inside ``mm_rti_step`` with ``clock_gettime(CLOCK_MONOTONIC)`` (the whole step:
parameter vector, QP data, OSQP update and solve, shifts, checks; not ctypes), the Python
time is ``ControlResult.step_time_s`` (the whole ``step`` call); both also in the calling
thread's CPU time (C: ``CLOCK_THREAD_CPUTIME_ID`` in the step, Python: ``time.thread_time``
around it), which leaves out the time a busy machine's scheduler takes away. Voltages are
compared step by step; the gap is printed per scenario (a long run of capped QPs, each
solved only to ~0.1 V in u_0, can amplify rounding differences until one QP stops at
another iteration; OSQP's adaptive ρ then differs in the two workspaces for the rest of the
process, see docs/export.md), and a gap above 1 V aborts (the timing would be of other
steps). Statistics drop each run's first
``--warmup`` steps (step 0, the cold start with its SQP sweeps, is reported apart). Static
memory: ``size`` on the static library (data + bss read-write; code and constants apart).

``--qp-solver daqp`` (issue 15): the RTI with its QP condensed and solved by DAQP, in Python
(``RTISettings(qp_solver=DAQP)``) and in C (``export --qp-solver daqp``); with ``--advance``
both run the feedback/preparation split (Python ``prepare_next``, C ``mm_rti_prepare_next``
after each voltage, timed the same way): the step columns are then the feedback phase
(measurement to voltage), and the preparation and the sum of both per period are printed
beside them, with the controller's static storage and the heap DAQP allocates in init.

Run: ``python benchmarks/bench_export_rti.py [--scenarios paper_step spin_translate
aggressive] [--platforms kubela2008 mecanum4] [--keep DIR] [--qp-solver daqp [--advance]]``.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from mecanum_mpc.controllers.nmpc import NMPCConfig, NMPCSolver, NonlinearMPC, RTISettings
from mecanum_mpc.controllers.qp_solver import QPSolver
from mecanum_mpc.controllers.tuning import MPCTuning
from mecanum_mpc.export import export_controller
from mecanum_mpc.export.rti_ctypes import GeneratedRTI
from mecanum_mpc.platform_file import resolve_platform
from mecanum_mpc.reference import EnvelopePolicy, SampledReference, generate_reference
from mecanum_mpc.scenario import load_scenario
from mecanum_mpc.simulator import PlantConfig, Simulator

DT = 0.01
N = 25
RAW_STEP = "raw_paper_step"


def _reference(name: str, params: object) -> object:
    if name == RAW_STEP:
        return SampledReference.step((1.0, 0.2, 0.0), DT, 1.5)
    return generate_reference(load_scenario(name), DT, params, EnvelopePolicy.PASS)


def lockstep(
    ctrl: NonlinearMPC, gen: GeneratedRTI, reference: object, params: object, advance: bool = False
) -> dict:
    """Closed loop on the Python voltages, the C RTI on the same inputs; times of each. With
    ``advance`` step 0 is prepared before the loop (``prepare``, as ``run_closed_loop`` does)
    and both prepare the next step after each voltage (``prepare_next``); its times are
    recorded per step (0 where nothing was prepared)."""
    n = round(reference.duration_s / DT)
    plant = Simulator(PlantConfig(params=params))
    meas = plant.reset()
    ctrl.reset()
    gen.reset()
    rec = {"py": [], "c": [], "py_cpu": [], "c_cpu": [], "gap": [], "same": [], "iter": []}
    rec.update({"py_prep": [], "c_prep": [], "py_prep_cpu": [], "c_prep_cpu": [], "prep_it": []})
    if advance:  # step 0 prepared before the clock starts, as run_closed_loop does
        first = reference.preview(0, N)
        ctrl.prepare(first, meas)
        gen.prepare(first, meas)
    for k in range(n):
        preview = reference.preview(k, N)
        cpu0 = time.thread_time()
        r = ctrl.step(k * DT, meas, preview)
        rec["py_cpu"].append(time.thread_time() - cpu0)
        gen.set_reference(preview)
        c = gen.step(meas)
        rec["py"].append(r.step_time_s)
        rec["c"].append(c.step_time_s)
        rec["c_cpu"].append(c.step_cpu_time_s)
        rec["gap"].append(float(np.max(np.abs(r.voltages - c.voltages))))
        rec["same"].append((r.status, r.fallback) == (c.status, c.fallback))
        rec["iter"].append(c.iterations)
        if advance:
            upcoming = reference.preview(k + 1, N)
            cpu0 = time.thread_time()
            pp = ctrl.prepare_next(r, upcoming)
            rec["py_prep_cpu"].append(time.thread_time() - cpu0)
            cp = gen.prepare_next(upcoming)
            rec["py_prep"].append(0.0 if pp is None else pp.step_time_s)
            rec["c_prep"].append(0.0 if cp is None else cp.step_time_s)
            rec["c_prep_cpu"].append(0.0 if cp is None else cp.step_cpu_time_s)
            rec["prep_it"].append(-1 if cp is None else cp.iterations)
        meas = plant.step(r.voltages, DT)
    return {k: np.asarray(v) for k, v in rec.items()}


def _heap_in_use() -> int | None:
    """Bytes of heap in use (glibc's mallinfo2, uordblks); None where it is not glibc."""
    import ctypes

    class _Info(ctypes.Structure):
        _fields_ = [
            (f, ctypes.c_size_t)
            for f in (
                "arena",
                "ordblks",
                "smblks",
                "hblks",
                "hblkhd",
                "usmblks",
                "fsmblks",
                "uordblks",
                "fordblks",
                "keepcost",
            )
        ]

    try:
        fn = ctypes.CDLL("libc.so.6").mallinfo2
    except (OSError, AttributeError):
        return None
    fn.restype = _Info
    info = fn()
    return int(info.uordblks + info.hblkhd)


def distribution(samples: np.ndarray) -> str:
    s = np.asarray(samples) * 1e3
    return f"median {np.median(s):7.4f}  p99 {np.percentile(s, 99):7.4f}  max {s.max():7.4f} ms"


def run_platform(name: str, args: argparse.Namespace, folder: Path) -> None:
    params = resolve_platform(name)
    config = NMPCConfig(
        params=params,
        solver=NMPCSolver.RTI,
        tuning=MPCTuning(horizon=N, sample_time_s=DT, step_budget_s=10.0),
        rti=RTISettings(qp_solver=QPSolver(args.qp_solver)),
    )
    if args.advance and args.qp_solver != "daqp":
        raise SystemExit("--advance needs --qp-solver daqp (the OSQP export has no split)")
    ctrl = NonlinearMPC(config)
    n_var, n_rows = ctrl._rti.qp_size
    print(
        f"\n{name}: {ctrl.n_wheels} wheels, N = {N}, dt = {DT * 1e3:g} ms: QP {n_var} "
        f"variables, {n_rows} rows, nnz(A) = {ctrl._rti.nnz_constraint_jacobian}"
    )
    t0 = time.perf_counter()
    project = export_controller(ctrl, folder, force=True)
    t1 = time.perf_counter()
    project = project.build(shared=True)
    t2 = time.perf_counter()
    print(f"  export {t1 - t0:.1f} s, build (make, -O2) {t2 - t1:.1f} s")
    mem = project.static_memory
    if mem is not None:
        print(
            f"  static memory of lib{project.name}.a: {mem.ram} B read-write (data {mem.data} B:"
            f" OSQP's workspace; bss {mem.bss} B: the controller's and CasADi's work arrays), "
            f"{mem.text} B code and constants"
        )
    heap0 = _heap_in_use()
    gen = GeneratedRTI(project.shared_library, n_wheels=ctrl.n_wheels, horizon=N)
    heap1 = _heap_in_use()
    if gen.has_prepare_next:
        heap = "" if heap0 is None else f"; heap in use grew by {heap1 - heap0} B over "
        heap += "loading the library and mm_rti_init (glibc mallinfo2: DAQP's workspace)"
        print(
            f"  static storage of the controller (mm_rti_static_bytes): {gen.static_bytes()} B"
            + heap
        )
    lockstep(ctrl, gen, _reference(args.scenarios[0], params), params, args.advance)  # warm-up
    py, c, py_cpu, c_cpu, first, iters = [], [], [], [], [], []
    phases = {key: [] for key in ("py_prep", "c_prep", "py_prep_cpu", "c_prep_cpu", "prep_it")}
    worst = {"c": 0.0, "c_cpu": 0.0, "c_sum": 0.0, "c_sum_cpu": 0.0}
    for scen in args.scenarios:
        rec = lockstep(ctrl, gen, _reference(scen, params), params, args.advance)
        worst["c"] = max(worst["c"], float(rec["c"].max()))
        worst["c_cpu"] = max(worst["c_cpu"], float(rec["c_cpu"].max()))
        if args.advance:
            # a period: this step's feedback, then the preparation of the next one
            worst["c_sum"] = max(worst["c_sum"], float((rec["c"] + rec["c_prep"]).max()))
            both = rec["c_cpu"] + rec["c_prep_cpu"]
            worst["c_sum_cpu"] = max(worst["c_sum_cpu"], float(both.max()))
            for key in phases:
                phases[key].append(rec[key][args.warmup :])
        gap, differ = float(rec["gap"].max()), int(np.sum(~rec["same"]))
        close = int(np.sum(rec["gap"] <= 1e-6))
        print(
            f"  {scen}: {rec['c'].size} steps, max |u_C - u_Python| = {gap:.2e} V "
            f"({close} steps within 1e-6 V), status or fallback differs in {differ} steps"
        )
        if gap > 1.0:
            # Far beyond the capped QPs' own inexactness (RTISettings): not the same steps.
            raise RuntimeError(f"{scen}: the C steps are not the Python steps ({gap} V)")
        w = args.warmup
        py.append(rec["py"][w:])
        c.append(rec["c"][w:])
        py_cpu.append(rec["py_cpu"][w:])
        c_cpu.append(rec["c_cpu"][w:])
        iters.append(rec["iter"][w:])
        first.append((rec["py"][0], rec["c"][0]))
    py_all, c_all, it = (np.concatenate(x) for x in (py, c, iters))
    py_cpu_all, c_cpu_all = np.concatenate(py_cpu), np.concatenate(c_cpu)
    phase = "feedback" if args.advance else "step"
    solver = "DAQP" if args.qp_solver == "daqp" else "OSQP"
    print(
        f"  per {phase} after {args.warmup} warm-up steps per run ({c_all.size} steps), "
        f"QP solver {solver}{', with the split' if args.advance else ''}:"
    )
    print(f"    C RTI (generated) wall {distribution(c_all)}")
    print(f"    C RTI (generated) cpu  {distribution(c_cpu_all)}")
    print(f"    Python RTI        wall {distribution(py_all)}")
    print(f"    Python RTI        cpu  {distribution(py_cpu_all)}")
    print(
        f"    C {phase} max incl. step 0 and the warm-up steps: wall {1e3 * worst['c']:.4f} ms, "
        f"cpu {1e3 * worst['c_cpu']:.4f} ms"
    )
    if args.advance:
        pp, cp, ppc, cpc, pit = (
            np.concatenate(phases[k])
            for k in ("py_prep", "c_prep", "py_prep_cpu", "c_prep_cpu", "prep_it")
        )
        kept = pit >= 0
        print(f"    preparation ({int(kept.sum())} of {kept.size} steps prepared):")
        print(f"      C RTI (generated) wall {distribution(cp[kept])}")
        print(f"      C RTI (generated) cpu  {distribution(cpc[kept])}")
        print(f"      Python RTI        wall {distribution(pp[kept])}")
        print(f"      Python RTI        cpu  {distribution(ppc[kept])}")
        print(f"    C feedback + preparation per period: wall {distribution(c_all + cp)}")
        print(f"    C feedback + preparation per period: cpu  {distribution(c_cpu_all + cpc)}")
        print(
            f"    C period max incl. step 0: wall {1e3 * worst['c_sum']:.4f} ms, cpu "
            f"{1e3 * worst['c_sum_cpu']:.4f} ms (period {1e3 * DT:g} ms); preparation DAQP "
            f"iterations median {np.median(pit[kept]):.0f}, max {pit[kept].max()}"
        )
    print(
        f"    ratio of medians Python/C: wall {np.median(py_all) / np.median(c_all):.2f}, "
        f"cpu {np.median(py_cpu_all) / np.median(c_cpu_all):.2f}"
    )
    print(
        f"    {solver} iterations: median {np.median(it):.0f}, p99 {np.percentile(it, 99):.0f}, "
        f"max {it.max()}"
    )
    print(
        "    step 0 (cold start, SQP sweeps), Python / C: "
        + ", ".join(f"{1e3 * p:.3f} / {1e3 * q:.3f} ms" for p, q in first)
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--scenarios", nargs="+", default=["paper_step", "spin_translate", "aggressive", RAW_STEP]
    )
    parser.add_argument("--platforms", nargs="+", default=["kubela2008", "mecanum4"])
    parser.add_argument("--warmup", type=int, default=10, help="steps dropped per run")
    parser.add_argument("--keep", type=Path, default=None, help="keep the projects here")
    parser.add_argument(
        "--qp-solver",
        choices=("osqp", "daqp"),
        default="osqp",
        help="the RTI's QP solver, in Python and in C: osqp (default) or daqp (condensed)",
    )
    parser.add_argument(
        "--advance",
        action="store_true",
        help="with daqp: the feedback/preparation split (prepare_next) in both",
    )
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = args.keep or Path(tmp)
        for name in args.platforms:
            run_platform(name, args, root / f"rti_{name}")


if __name__ == "__main__":
    with threadpool_limits(limits=1):
        main()
