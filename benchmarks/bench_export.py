"""Per-step time of the generated C LMPC beside the Python LMPC, on the same steps.

Problem: the paper's robot (6 states, 3 voltages), N = 25, dt = 10 ms; |u| <= 24 V on every
stage, the soft friction-effort bound at both ends of every interval, one slack per stage (the
QP size is printed). Both controllers have ``ColdStart.PLAIN`` (so the C project computes
exactly the Python steps, docs/export.md) and a 60 s step budget (the generated OSQP has no
timer).

Method, in one process run: the Python LMPC runs the closed loop against the full simulator
on each scenario (after a short warm-up run); every step's measurement and preview are
recorded, with the Python ``ControlResult.step_time_s`` (the wall time of ``step``) and the
thread CPU time of the call. The exported project, built with its Makefile's flags (-O2),
replays the recorded steps in its example program, which times ``set_reference`` + ``step``
with ``clock_gettime`` in C (wall: CLOCK_MONOTONIC; CPU: CLOCK_PROCESS_CPUTIME_ID, robust to
preemption on the shared machine); its voltages are compared with Python's (they
must agree to 1e-6 V, else the timing would be of other steps). Statistics drop each run's
first ``--warmup`` steps (step 0 is the cold solve after reset, reported apart). Static memory:
``size`` on the static library (data + bss; code and constants apart).

``--qp-solver daqp`` measures the export on DAQP (``mecanum-mpc export --qp-solver daqp``: the
condensed QP, 100 variables and 300 general rows) against the Python LMPC with
``QPSolver.DAQP`` on that controller's own closed loops; ``both`` runs OSQP's rows, then
DAQP's, in one process run.

``--qp-solver daqp --advance``: the feedback/preparation split (``<name>_prepare_next``, the
Python LMPC's ``prepare_next``). The Python DAQP LMPC's closed loop with ``prepare_next`` after
every step is recorded (each phase's wall and thread CPU time) and replayed in C by a driver
built against the project's static library (-O2), which times ``set_reference`` + ``step``
(the feedback phase, what the latency from a measurement to its voltage is) and
``set_reference`` + ``prepare_next`` (the preparation, while the plant moves) apart; the voltages
and the kept preparations must be Python's. Printed: both phases' median/p99/max and their sum
per period, C and Python, the re-linearisations per phase, the feedback steps' DAQP
iterations. ``--repeat R`` replays the C steps R times (each a new process, the same steps)
and takes each step's smallest time: the steps' own cost, without the shared machine's
preemptions.

Run: ``python benchmarks/bench_export.py [--qp-solver osqp|daqp|both] [--scenarios
figure_eight aggressive] [--keep DIR] [--advance [--repeat R]]``.
"""

from __future__ import annotations

import argparse
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from mecanum_mpc.controllers.lmpc import ColdStart, LinearMPC, LMPCConfig, OSQPSettings, QPSolver
from mecanum_mpc.controllers.tuning import MPCTuning
from mecanum_mpc.export import export_controller
from mecanum_mpc.export.project import find_c_compiler
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.reference import EnvelopePolicy, generate_reference
from mecanum_mpc.scenario import load_scenario
from mecanum_mpc.simulator import PlantConfig, Simulator

DT = 0.01
N = 25
PARAMS = PlatformParams()


def config(qp_solver: QPSolver = QPSolver.OSQP) -> LMPCConfig:
    return LMPCConfig(
        params=PARAMS,
        tuning=MPCTuning(horizon=N, sample_time_s=DT, step_budget_s=60.0),
        solver=OSQPSettings(cold_start=ColdStart.PLAIN),
        qp_solver=qp_solver,
    )


def python_run(ctrl: LinearMPC, scenario: str, steps: int | None) -> dict:
    """Closed loop of the Python LMPC; the recorded inputs and times of every step."""
    ref = generate_reference(load_scenario(scenario), DT, PARAMS, EnvelopePolicy.PASS)
    n = round(ref.duration_s / DT) if steps is None else steps
    plant = Simulator(PlantConfig(params=PARAMS))
    meas = plant.reset()
    ctrl.reset()
    rec = {"meas": [], "v": [], "a": [], "u": [], "wall": [], "cpu": [], "iter": []}
    for k in range(n):
        preview = ref.preview(k, N)
        cpu0 = time.thread_time()
        r = ctrl.step(k * DT, meas, preview)
        rec["cpu"].append(time.thread_time() - cpu0)
        rec["wall"].append(r.step_time_s)
        rec["meas"].append(meas.state.copy())
        rec["v"].append(preview.body_velocity[: N + 1].copy())
        rec["a"].append(preview.body_acceleration[: N + 1].copy())
        rec["u"].append(r.voltages.copy())
        rec["iter"].append(r.iterations)
        meas = plant.step(r.voltages, DT)
    return {k: np.asarray(v) for k, v in rec.items()}


def c_replay(example: Path, runs: list[dict], folder: Path) -> list[tuple[np.ndarray, ...]]:
    """Replay the recorded runs, in order and each after a reset, in the C example (whose
    solver then goes through the same states as Python's): per run (voltages (K, n), wall and
    CPU times of the steps (K,) each [s], whether the step re-linearised (K,))."""
    path = folder / "replay.txt"
    with path.open("w") as f:
        f.write(f"{sum(len(rec['meas']) for rec in runs)}\n")
        for rec in runs:
            for k, (m, v, a) in enumerate(zip(rec["meas"], rec["v"], rec["a"], strict=True)):
                values = " ".join(f"{x:.17g}" for x in np.r_[m, v.ravel(), a.ravel()])
                f.write(f"{int(k == 0)} {values}\n")
    out = subprocess.run([str(example), str(path)], capture_output=True, text=True, check=True)
    rows = np.array([[float(x) for x in line.split()] for line in out.stdout.splitlines()])
    n = runs[0]["u"].shape[1]
    result, start = [], 0
    for rec in runs:
        part = rows[start : start + len(rec["meas"])]
        start += len(rec["meas"])
        result.append((part[:, :n], part[:, -2] * 1e-9, part[:, -1] * 1e-9, part[:, -3] > 0))
    return result


def distribution(samples: np.ndarray) -> str:
    s = np.asarray(samples) * 1e3
    return f"median {np.median(s):7.4f}  p99 {np.percentile(s, 99):7.4f}  max {s.max():7.4f} ms"


def measure(solver: QPSolver, args: argparse.Namespace, folder: Path) -> dict:
    """Export and build the LMPC on ``solver``, run its Python twin's closed loops and replay
    them in C; the per-step samples after the warm-up steps of each run."""
    ctrl = LinearMPC(config(solver))
    label = solver.value.upper()
    t0 = time.perf_counter()
    project = export_controller(ctrl, folder, force=True)
    t1 = time.perf_counter()
    project = project.build()
    t2 = time.perf_counter()
    print(f"[{label}] export {t1 - t0:.1f} s, build (make) {t2 - t1:.1f} s")
    mem = project.static_memory
    if mem is not None:
        what = "OSQP's workspace" if solver is QPSolver.OSQP else "constants"
        heap = "" if solver is QPSolver.OSQP else "; DAQP's workspace on the heap from init"
        print(
            f"[{label}] static memory of lib{project.name}.a: {mem.ram} B read-write (data "
            f"{mem.data} B: {what}; bss {mem.bss} B: the controller's buffers{heap}), "
            f"{mem.text} B code and constants"
        )
    runs = [python_run(ctrl, args.scenarios[0], 30)]  # warm-up run
    runs += [python_run(ctrl, name, args.steps) for name in args.scenarios]
    replayed = c_replay(project.example, runs, folder)
    keys = ("py_wall", "py_cpu", "c_time", "c_cpu", "iters", "relin", "first")
    out = {k: [] for k in keys}
    for name, rec, (u_c, t_c, cpu_c, relin) in zip(
        args.scenarios, runs[1:], replayed[1:], strict=True
    ):
        gap = float(np.max(np.abs(u_c - rec["u"])))
        print(f"[{label}]   {name}: {len(t_c)} steps, max |u_C − u_Python| = {gap:.2e} V")
        if gap > 1e-6:
            raise RuntimeError(f"{name}: the C steps are not the Python steps ({gap} V)")
        w = args.warmup
        out["py_wall"].append(rec["wall"][w:])
        out["py_cpu"].append(rec["cpu"][w:])
        out["c_time"].append(t_c[w:])
        out["c_cpu"].append(cpu_c[w:])
        out["iters"].append(rec["iter"][w:])
        out["relin"].append(relin[w:])
        out["first"].append((rec["wall"][0], t_c[0]))
    first = out.pop("first")
    stats = {k: np.concatenate(v) for k, v in out.items()}
    stats["first"] = first
    return stats


def report(label: str, st: dict, warmup: int) -> None:
    c_time, c_cpu, py_wall, py_cpu = st["c_time"], st["c_cpu"], st["py_wall"], st["py_cpu"]
    it = st["iters"]
    print(f"\n[{label}] per step after {warmup} warm-up steps per run ({c_time.size} steps):")
    print(f"  C (generated)    {distribution(c_time)}")
    print(f"  C cpu            {distribution(c_cpu)}")
    print(f"  Python LMPC wall {distribution(py_wall)}")
    print(f"  Python LMPC cpu  {distribution(py_cpu)}")
    relin = st["relin"]
    if relin.any() and not relin.all():
        print(
            f"  C cpu, the {relin.sum()} re-linearising steps: {distribution(c_cpu[relin])}; "
            f"the others: {distribution(c_cpu[~relin])}"
        )
    print(
        f"  ratio of medians Python/C: wall {np.median(py_wall) / np.median(c_time):.2f}, "
        f"cpu {np.median(py_cpu) / np.median(c_cpu):.2f}"
    )
    print(
        f"  {label} iterations: median {np.median(it):.0f}, p99 {np.percentile(it, 99):.0f}, "
        f"max {it.max()}"
    )
    print(
        "  step 0 (cold solve after reset), Python / C: "
        + ", ".join(f"{1e3 * p:.3f} / {1e3 * c:.3f} ms" for p, c in st["first"])
    )


# The split (--advance) ---------------------------------------------------------------------
SPLIT_DRIVER = r"""
/* Replays recorded steps with the feedback/preparation split: per line a reset flag, the
 * measurement, the preview, a prepare flag and the next preview. Times set_reference + step
 * and set_reference(next) + prepare_next apart (CLOCK_MONOTONIC, CLOCK_PROCESS_CPUTIME_ID). */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <time.h>
#include "@PFX@.h"
#define N @PFXU@_N
#define NU @PFXU@_NU
#define ROWS (3 * (N + 1))
static double ns(const struct timespec *a, const struct timespec *b) {
    return (double)(b->tv_sec - a->tv_sec) * 1e9 + (double)(b->tv_nsec - a->tv_nsec);
}
static int get(FILE *f, double *x, int n) {
    int i;
    for (i = 0; i < n; ++i)
        if (fscanf(f, "%lf", &x[i]) != 1) return 0;
    return 1;
}
int main(int argc, char **argv) {
    static double meas[2 * NU], v[ROWS], a[ROWS], vn[ROWS], an[ROWS];
    @PFX@_result res, prep;
    struct timespec t0, t1, c0, c1, t2, t3, c2, c3;
    long steps, k;
    int i, reset, want, code;
    FILE *f = argc > 1 ? fopen(argv[1], "r") : NULL;
    if (f == NULL || fscanf(f, "%ld", &steps) != 1) return 2;
    @PFX@_init();
    for (k = 0; k < steps; ++k) {
        if (fscanf(f, "%d", &reset) != 1 || !get(f, meas, 2 * NU) || !get(f, v, ROWS) ||
            !get(f, a, ROWS) || fscanf(f, "%d", &want) != 1 || !get(f, vn, ROWS) ||
            !get(f, an, ROWS))
            return 3;
        if (reset) @PFX@_reset();
        clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &c0);
        clock_gettime(CLOCK_MONOTONIC, &t0);
        @PFX@_set_reference(v, a);
        @PFX@_step(meas, &res);
        clock_gettime(CLOCK_MONOTONIC, &t1);
        clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &c1);
        code = -9;
        prep.linearized = 0;
        clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &c2);
        clock_gettime(CLOCK_MONOTONIC, &t2);
        if (want) {
            @PFX@_set_reference(vn, an);
            code = @PFX@_prepare_next(&prep);
        }
        clock_gettime(CLOCK_MONOTONIC, &t3);
        clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &c3);
        for (i = 0; i < NU; ++i) printf("%.17g ", res.voltages[i]);
        printf("%d %d %d %d %.0f %.0f %d %.0f %.0f\n", res.linearized, prep.linearized,
               code, res.iterations, ns(&t0, &t1), ns(&c0, &c1), code == 1 ? 1 : 0,
               ns(&t2, &t3), ns(&c2, &c3));
    }
    return 0;
}
"""


def python_split_run(ctrl: LinearMPC, scenario: str, steps: int | None) -> dict:
    """:func:`python_run` with ``prepare_next`` after every step but the last (as
    ``run_closed_loop(advance=True)``): both phases' wall (``step_time_s``) and CPU times."""
    ref = generate_reference(load_scenario(scenario), DT, PARAMS, EnvelopePolicy.PASS)
    n = round(ref.duration_s / DT) if steps is None else steps
    plant = Simulator(PlantConfig(params=PARAMS))
    meas = plant.reset()
    ctrl.reset()
    keys = ("meas", "v", "a", "vn", "an", "want", "u", "wall", "cpu", "p_wall", "p_cpu", "kept")
    rec = {k: [] for k in keys}
    for k in range(n):
        preview = ref.preview(k, N)
        cpu0 = time.thread_time()
        r = ctrl.step(k * DT, meas, preview)
        cpu1 = time.thread_time()
        nxt = ref.preview(k + 1, N)
        want = k + 1 < n
        adv = ctrl.prepare_next(r, nxt) if want else None
        cpu2 = time.thread_time()
        for key, value in (
            ("meas", meas.state.copy()),
            ("v", preview.body_velocity[: N + 1].copy()),
            ("a", preview.body_acceleration[: N + 1].copy()),
            ("vn", nxt.body_velocity[: N + 1].copy()),
            ("an", nxt.body_acceleration[: N + 1].copy()),
            ("want", want),
            ("u", r.voltages.copy()),
            ("wall", r.step_time_s),
            ("cpu", cpu1 - cpu0),
            ("p_wall", 0.0 if adv is None else adv.step_time_s),
            ("p_cpu", cpu2 - cpu1 if want else 0.0),
            ("kept", adv is not None),
        ):
            rec[key].append(value)
        meas = plant.step(r.voltages, DT)
    return {k: np.asarray(v) for k, v in rec.items()}


def c_split_replay(project, runs: list[dict], folder: Path, repeat: int) -> list[np.ndarray]:
    """Build the split driver against the project's static library and replay the runs (each
    after a reset); per run the rows: voltages (n), feedback re-linearised, preparation
    re-linearised, prepare code, iterations, feedback wall and CPU [ns], kept, preparation
    wall and CPU [ns]. With ``repeat`` > 1 the replay runs that often (each a new process, the
    same steps) and each step's four times are the smallest of its repeats: the step's own
    cost without the shared machine's preemptions and cache evictions."""
    name = project.name
    source = folder / "split_replay.c"
    source.write_text(SPLIT_DRIVER.replace("@PFXU@", name.upper()).replace("@PFX@", name))
    exe = folder / "split_replay"
    lib = project.directory / f"lib{name}.a"
    cmd = [find_c_compiler(), "-std=c99", "-O2", f"-I{project.directory}", str(source)]
    subprocess.run([*cmd, str(lib), "-lm", "-o", str(exe)], check=True)
    path = folder / "split_replay.txt"
    with path.open("w") as f:
        f.write(f"{sum(len(rec['meas']) for rec in runs)}\n")
        for rec in runs:
            for k in range(len(rec["meas"])):
                parts = (rec["meas"][k], rec["v"][k].ravel(), rec["a"][k].ravel())
                nxt = (rec["vn"][k].ravel(), rec["an"][k].ravel())
                f.write(f"{int(k == 0)} {' '.join(f'{x:.17g}' for x in np.concatenate(parts))}")
                f.write(f" {int(rec['want'][k])} ")
                f.write(" ".join(f"{x:.17g}" for x in np.concatenate(nxt)) + "\n")
    reps = []
    for _ in range(repeat):
        out = subprocess.run([str(exe), str(path)], capture_output=True, text=True, check=True)
        reps.append(
            np.array([[float(x) for x in line.split()] for line in out.stdout.splitlines()])
        )
    rows = reps[0]
    if repeat > 1:  # the same deterministic steps each time: their times, the smallest
        n = runs[0]["u"].shape[1]
        times = [n + 4, n + 5, n + 7, n + 8]
        same = np.ones(rows.shape[1], dtype=bool)
        same[times] = False
        if not all(np.array_equal(r[:, same], rows[:, same]) for r in reps):
            raise RuntimeError("the C replays differ")
        rows[:, times] = np.min([r[:, times] for r in reps], axis=0)
    result, start = [], 0
    for rec in runs:
        result.append(rows[start : start + len(rec["meas"])])
        start += len(rec["meas"])
    return result


def measure_split(args: argparse.Namespace, folder: Path) -> None:
    """The DAQP export with the split against the Python DAQP LMPC with ``prepare_next`` on
    the same steps (the Python closed loop recorded, replayed in C; voltages to 1e-6 V)."""
    ctrl = LinearMPC(config(QPSolver.DAQP))
    project = export_controller(ctrl, folder, force=True).build()
    runs = [python_split_run(ctrl, args.scenarios[0], 30)]  # warm-up run
    runs += [python_split_run(ctrl, name, args.steps) for name in args.scenarios]
    replayed = c_split_replay(project, runs, folder, args.repeat)
    n, w = ctrl.nu, args.warmup
    cols = {"fb_relin": n, "prep_relin": n + 1, "fb_wall": n + 4, "fb_cpu": n + 5}
    cols |= {"kept": n + 6, "p_wall": n + 7, "p_cpu": n + 8, "fb_iter": n + 3}
    st = {k: [] for k in (*cols, "py_wall", "py_cpu", "py_p_wall", "py_p_cpu", "py_kept")}
    for name, rec, rows in zip(args.scenarios, runs[1:], replayed[1:], strict=True):
        gap = float(np.max(np.abs(rows[:, :n] - rec["u"])))
        kept_same = np.array_equal(rows[:, n + 6] > 0, rec["kept"])
        print(f"[DAQP split] {name}: {len(rows)} steps, max |u_C − u_Python| = {gap:.2e} V")
        if gap > 1e-6 or not kept_same:
            raise RuntimeError(f"{name}: the C split is not the Python split ({gap} V)")
        for k, c in cols.items():
            st[k].append(rows[w:, c] * (1e-9 if "wall" in k or "cpu" in k else 1.0))
        for k, src in (("py_wall", "wall"), ("py_cpu", "cpu"), ("py_p_wall", "p_wall")):
            st[k].append(rec[src][w:])
        st["py_p_cpu"].append(rec["p_cpu"][w:])
        st["py_kept"].append(rec["kept"][w:])
    s = {k: np.concatenate(v) for k, v in st.items()}
    size = s["fb_cpu"].size
    prepared = np.r_[False, s["kept"][:-1] > 0]  # the step after a kept preparation
    how = f", C times the per-step min of {args.repeat} replays" if args.repeat > 1 else ""
    print(f"\n[DAQP split] per step after {w} warm-up steps per run ({size} steps{how}):")
    print(f"  C feedback cpu       {distribution(s['fb_cpu'])}")
    print(f"  C feedback wall      {distribution(s['fb_wall'])}")
    print(f"  C preparation cpu    {distribution(s['p_cpu'])}")
    print(f"  C preparation wall   {distribution(s['p_wall'])}")
    print(f"  C sum per period cpu {distribution(s['fb_cpu'] + s['p_cpu'])}")
    print(f"  Python feedback cpu  {distribution(s['py_cpu'])}")
    print(f"  Python feedback wall {distribution(s['py_wall'])}")
    print(f"  Python prep. cpu     {distribution(s['py_p_cpu'])}")
    print(f"  Python sum cpu       {distribution(s['py_cpu'] + s['py_p_cpu'])}")
    print(
        f"  kept preparations {int(s['kept'].sum())} of {size}; re-linearisations: "
        f"{int(s['prep_relin'].sum())} in the preparations, {int(s['fb_relin'].sum())} in "
        f"feedback steps (C feedback cpu of the steps on a prepared plan: "
        f"{distribution(s['fb_cpu'][prepared])})"
    )
    it, worst = s["fb_iter"], np.argsort(s["fb_cpu"])[-5:][::-1]
    print(
        f"  C feedback DAQP iterations: median {np.median(it):.0f}, p99 "
        f"{np.percentile(it, 99):.0f}, max {it.max():.0f}; the 5 slowest feedback steps: "
        + ", ".join(f"{1e3 * s['fb_cpu'][k]:.3f} ms ({it[k]:.0f} it.)" for k in worst)
    )
    print(
        f"  ratio of medians Python/C, feedback cpu: "
        f"{np.median(s['py_cpu']) / np.median(s['fb_cpu']):.1f}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", nargs="+", default=["figure_eight", "aggressive"])
    parser.add_argument("--warmup", type=int, default=5, help="steps dropped per run")
    parser.add_argument("--steps", type=int, default=None, help="steps per run (default all)")
    parser.add_argument("--keep", type=Path, default=None, help="keep the project(s) here")
    parser.add_argument(
        "--qp-solver",
        choices=("osqp", "daqp", "both"),
        default="osqp",
        help="the LMPC's QP solver (both: OSQP's rows, then DAQP's, in one run)",
    )
    parser.add_argument(
        "--advance",
        action="store_true",
        help="DAQP only: the feedback/preparation split (prepare_next) in C and in Python",
    )
    parser.add_argument(
        "--repeat",
        type=int,
        default=1,
        help="with --advance: replay the C steps this often, each step's smallest time",
    )
    args = parser.parse_args()
    if args.advance:
        if args.qp_solver != "daqp":
            parser.error("--advance needs --qp-solver daqp (the OSQP export has no split)")
        with tempfile.TemporaryDirectory() as tmp:
            measure_split(args, (args.keep or Path(tmp)) / "lmpc_daqp_split")
        return
    solvers = [QPSolver.OSQP, QPSolver.DAQP] if args.qp_solver == "both" else [
        QPSolver(args.qp_solver)
    ]  # fmt: skip
    lay = LinearMPC(config()).layout
    print(
        f"paper robot, N = {N}, dt = {DT * 1e3:g} ms: {lay.n} variables, {lay.m} rows, "
        f"nnz(A) = {lay.a_indices.size} (DAQP: the states eliminated, "
        f"{lay.n - lay.x_cols.size} variables)"
    )
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for solver in solvers:
            base = args.keep or Path(tmp)
            folder = base / f"lmpc_{solver.value}"
            results[solver] = measure(solver, args, folder)
    for solver, st in results.items():
        report(solver.value.upper(), st, args.warmup)


if __name__ == "__main__":
    with threadpool_limits(limits=1):
        main()
