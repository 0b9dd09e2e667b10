"""The DAQP RTI's closed-loop voltages of two source trees (issue 15, task R2: the LDP's form).

For the paper robot (``PlatformParams()``) and mecanum4, the scenarios of ``--scenarios``
(``EnvelopePolicy.PASS``, ``--duration`` seconds each) and the DAQP RTI
(``RTISettings(qp_solver=DAQP)``, the offline step budget: nothing stopped by the clock)
without and with the feedback/preparation split (``run_closed_loop(advance=...)``), one closed
loop per tree in a fresh process. Prints per run the largest |Δu| of the commanded voltages,
whether every status and DAQP iteration count is equal, and the largest iteration count (an
iteration cap that binds would make capped iterates differ beyond rounding).

Run: ``python benchmarks/compare_rti_daqp_trees.py /work/main . [--duration 4]
[--scenarios paper_step aggressive spin_translate]``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from compare_voltages import record_trees  # the sibling script's: a fresh process per tree


def record(out: Path, duration_s: float, scenarios: list[str]) -> None:
    """This process's tree: the DAQP RTI's voltages, statuses and iterations into ``out``."""
    from threadpoolctl import threadpool_limits

    from mecanum_mpc.closed_loop import run_closed_loop
    from mecanum_mpc.controllers.nmpc import NMPCConfig, NMPCSolver, NonlinearMPC, RTISettings
    from mecanum_mpc.controllers.qp_solver import QPSolver
    from mecanum_mpc.controllers.tuning import OFFLINE_STEP_BUDGET_S, MPCTuning
    from mecanum_mpc.params import PlatformParams
    from mecanum_mpc.platform_file import resolve_platform
    from mecanum_mpc.reference import EnvelopePolicy, generate_reference
    from mecanum_mpc.scenario import load_scenario
    from mecanum_mpc.simulator import PlantConfig, Simulator

    res: dict[str, np.ndarray] = {}
    tuning = MPCTuning(step_budget_s=OFFLINE_STEP_BUDGET_S)
    with threadpool_limits(limits=1):
        for name in ("kubela2008", "mecanum4"):
            params = PlatformParams() if name == "kubela2008" else resolve_platform(name)
            rti = RTISettings(qp_solver=QPSolver.DAQP)
            cfg = NMPCConfig(params=params, tuning=tuning, solver=NMPCSolver.RTI, rti=rti)
            ctrl = NonlinearMPC(cfg)
            for advance in (False, True):
                for scen in scenarios:
                    ref = generate_reference(load_scenario(scen), 0.01, params, EnvelopePolicy.PASS)
                    plant = Simulator(PlantConfig(params=params))
                    duration = min(duration_s, ref.duration_s)
                    log = run_closed_loop(plant, ctrl, ref, duration_s=duration, advance=advance)
                    key = f"{name}/{scen}/{'split' if advance else 'plain'}"
                    res[key + "/u"] = np.asarray(log.commanded_voltages)
                    res[key + "/status"] = np.asarray(log.status).astype(str)
                    res[key + "/iterations"] = np.asarray(log.iterations)
    np.savez(out, **res)


def compare(a: dict, b: dict) -> None:
    for key in sorted(k for k in a if k.endswith("/u")):
        run = key[: -len("/u")]
        du = float(np.max(np.abs(a[key] - b[key])))
        same = np.array_equal(a[run + "/status"], b[run + "/status"]) and np.array_equal(
            a[run + "/iterations"], b[run + "/iterations"]
        )
        print(
            f"{run:36s} steps {a[key].shape[0]:4d}  max|du| {du:.2e} V  statuses and "
            f"iterations equal: {same}  max iterations {int(a[run + '/iterations'].max())}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("trees", nargs=2, type=Path, help="two source trees: before, after")
    parser.add_argument("--duration", type=float, default=4.0, help="seconds per closed loop")
    parser.add_argument(
        "--scenarios", nargs="+", default=["paper_step", "aggressive", "spin_translate"]
    )
    args = parser.parse_args()
    data = record_trees(Path(__file__), args.trees, [str(args.duration), ",".join(args.scenarios)])
    compare(data[0], data[1])


if __name__ == "__main__":
    if len(sys.argv) == 5 and sys.argv[1] == "_record":
        record(Path(sys.argv[2]), float(sys.argv[3]), sys.argv[4].split(","))
    else:
        main()
