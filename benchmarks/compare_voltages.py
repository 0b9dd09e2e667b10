"""Closed-loop voltages of two source trees: every shipped scenario × platform × MPC.

For each platform preset (the paper robot ``PlatformParams()``, ``mecanum4``, ``omni3``), each
shipped scenario (``EnvelopePolicy.PASS``) and each of LMPC (operating point), LMPC (LTV) and
NMPC-RTI, one closed loop of ``--duration`` seconds against the simulator, in a fresh process
per tree, with the offline step budget (so that no solve is stopped by the clock and the runs
are deterministic). Prints every run whose applied voltages or predicted friction efforts
differ by more than ``--tol`` or whose statuses differ, and the largest differences.

``--ipopt`` adds NMPC-IPOPT (slow: a few minutes) to every platform and scenario.

Run: ``python benchmarks/compare_voltages.py /work/main . [--duration 2.0] [--ipopt]``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np


def record(out: Path, duration_s: float, ipopt: bool = False) -> None:
    """This process's tree: the closed loops' voltages, efforts and statuses into ``out``."""
    from threadpoolctl import threadpool_limits

    from mecanum_mpc.closed_loop import run_closed_loop
    from mecanum_mpc.controllers.lmpc import LinearizationMode, LinearMPC, LMPCConfig
    from mecanum_mpc.controllers.registry import ControllerKind, ControllerOptions, make_controller
    from mecanum_mpc.controllers.tuning import OFFLINE_STEP_BUDGET_S
    from mecanum_mpc.params import PlatformParams
    from mecanum_mpc.platform_file import resolve_platform
    from mecanum_mpc.reference import EnvelopePolicy, generate_reference
    from mecanum_mpc.scenario import list_scenarios, load_scenario
    from mecanum_mpc.simulator import PlantConfig, Simulator

    opts = ControllerOptions(step_budget_s=OFFLINE_STEP_BUDGET_S)
    platforms = {
        "paper": PlatformParams(),
        "mecanum4": resolve_platform("mecanum4"),
        "omni3": resolve_platform("omni3"),
    }
    res: dict[str, np.ndarray] = {}
    with threadpool_limits(limits=1):
        for pname, params in platforms.items():
            ltv = LMPCConfig(params=params, tuning=opts.tuning, linearization=LinearizationMode.LTV)
            ctrls = {
                "lmpc": make_controller(ControllerKind.LMPC, params, opts),
                "lmpc-ltv": LinearMPC(ltv),
                "nmpc-rti": make_controller(ControllerKind.NMPC_RTI, params, opts),
            }
            if ipopt:
                ctrls["nmpc-ipopt"] = make_controller(ControllerKind.NMPC, params, opts)
            for sname in list_scenarios():
                ref = generate_reference(load_scenario(sname), 0.01, params, EnvelopePolicy.PASS)
                for cname, ctrl in ctrls.items():
                    plant = Simulator(PlantConfig(params=params))
                    log = run_closed_loop(plant, ctrl, ref, duration_s=duration_s, scenario=sname)
                    key = f"{pname}/{sname}/{cname}"
                    res[key + "/u"] = np.asarray(log.applied_voltages)
                    res[key + "/effort"] = np.asarray(log.predicted_friction_effort)
                    res[key + "/status"] = np.asarray(log.status).astype(str)
    np.savez(out, **res)


def compare(a: dict, b: dict, tol: float) -> None:
    worst: dict[str, float] = {}
    for key in sorted(a):
        if key not in b:
            print(f"{key}: missing in the second tree")
            continue
        if key.endswith("/status"):
            if not np.array_equal(a[key], b[key]):
                print(f"{key}: statuses differ")
            continue
        x, y = a[key], b[key]
        same_nan = np.array_equal(np.isnan(x), np.isnan(y))
        d = float(np.nanmax(np.abs(x - y))) if x.size and not np.all(np.isnan(x)) else 0.0
        kind = key.rsplit("/", 1)[1]
        worst[kind] = max(worst.get(kind, 0.0), d)
        if d > tol or not same_nan:
            print(f"{key}: max difference {d:.3g} (NaN pattern equal: {same_nan})")
    runs = len([k for k in a if k.endswith("/u")])
    print(
        f"{runs} closed loops; largest differences: "
        + ", ".join(f"{k} {v:.3g}" for k, v in worst.items())
    )


def record_trees(script: Path, trees: list[Path], args: list[str]) -> list[dict[str, np.ndarray]]:
    """Each tree's record: ``script _record OUT *args`` in a fresh process of that tree
    (PYTHONPATH and the working directory the tree, one OpenMP thread), its arrays loaded."""
    with tempfile.TemporaryDirectory() as tmp:
        data = []
        for i, tree in enumerate(trees):
            out = Path(tmp) / f"{i}.npz"
            env = dict(os.environ, PYTHONPATH=str(tree.resolve()), OMP_NUM_THREADS="1")
            cmd = [sys.executable, str(script.resolve()), "_record", str(out), *args]
            subprocess.run(cmd, env=env, cwd=tree, check=True)
            with np.load(out) as f:
                data.append({k: f[k] for k in f.files})
    return data


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("trees", nargs=2, type=Path, help="two source trees: before, after")
    parser.add_argument("--duration", type=float, default=2.0, help="seconds per closed loop")
    parser.add_argument("--tol", type=float, default=1e-9, help="report differences above [V]")
    parser.add_argument("--ipopt", action="store_true", help="NMPC-IPOPT too (slow)")
    args = parser.parse_args()
    extra = ["ipopt"] if args.ipopt else []
    data = record_trees(Path(__file__), args.trees, [str(args.duration), *extra])
    compare(data[0], data[1], args.tol)


if __name__ == "__main__":
    if len(sys.argv) in (4, 5) and sys.argv[1] == "_record":
        record(Path(sys.argv[2]), float(sys.argv[3]), ipopt=sys.argv[4:] == ["ipopt"])
    else:
        main()
