"""The RTI on DAQP against the RTI on OSQP: voltages and metrics on every shipped scenario.

For each platform (``--platforms``, default the paper robot and mecanum4) and each shipped
scenario (``EnvelopePolicy.PASS``, full duration), one closed loop of the OSQP RTI (the
default ``NMPCConfig(solver=RTI)``) and one of the DAQP RTI (``RTISettings(qp_solver=DAQP)``)
with the feedback/preparation split (its voltages equal the plain DAQP RTI's to ~1e-12 V,
tests/test_rti_daqp.py), both with the offline step budget (nothing stopped by the clock).
Printed per run: max and median |u_DAQP − u_OSQP| over the steps and wheels, the RMS
body-velocity error, the peak demanded friction effort between samples and the fallbacks
of each. DAQP solves each QP exactly, OSQP to eps 1e-4 (RTISettings): the differences are
OSQP's inaccuracy, amplified where the closed loops then diverge.

Run: ``python benchmarks/compare_rti_daqp.py [--platforms kubela2008 mecanum4]
[--duration S]``.
"""

from __future__ import annotations

import argparse

import numpy as np
from threadpoolctl import threadpool_limits

from mecanum_mpc.closed_loop import run_closed_loop
from mecanum_mpc.controllers.nmpc import NMPCConfig, NMPCSolver, NonlinearMPC, RTISettings
from mecanum_mpc.controllers.qp_solver import QPSolver
from mecanum_mpc.controllers.tuning import OFFLINE_STEP_BUDGET_S, MPCTuning
from mecanum_mpc.metrics import compute_metrics
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.platform_file import resolve_platform
from mecanum_mpc.reference import EnvelopePolicy, generate_reference
from mecanum_mpc.scenario import list_scenarios, load_scenario
from mecanum_mpc.simulator import PlantConfig, Simulator

DT = 0.01


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--platforms", nargs="+", default=["kubela2008", "mecanum4"])
    parser.add_argument("--duration", type=float, default=None, help="seconds per run")
    args = parser.parse_args()
    tuning = MPCTuning(step_budget_s=OFFLINE_STEP_BUDGET_S)
    print(
        f"{'platform':10s} {'scenario':16s} {'steps':>5s} {'max|du| V':>9s} {'med|du| V':>9s} "
        f"{'rms OSQP':>8s} {'rms DAQP':>8s} {'um OSQP':>7s} {'um DAQP':>7s} {'fb O/D':>6s}"
    )
    for name in args.platforms:
        params = PlatformParams() if name == "kubela2008" else resolve_platform(name)
        ctrls = {
            qp: NonlinearMPC(
                NMPCConfig(
                    params=params,
                    tuning=tuning,
                    solver=NMPCSolver.RTI,
                    rti=RTISettings(qp_solver=qp),
                )
            )
            for qp in (QPSolver.OSQP, QPSolver.DAQP)
        }
        for scen in list_scenarios():
            ref = generate_reference(load_scenario(scen), DT, params, EnvelopePolicy.PASS)
            logs, mets = {}, {}
            for qp, ctrl in ctrls.items():
                plant = Simulator(PlantConfig(params=params))
                logs[qp] = run_closed_loop(
                    plant,
                    ctrl,
                    ref,
                    duration_s=args.duration,
                    scenario=scen,
                    advance=qp is QPSolver.DAQP,
                )
                mets[qp] = compute_metrics(logs[qp], params)
            du = np.abs(logs[QPSolver.DAQP].applied_voltages - logs[QPSolver.OSQP].applied_voltages)
            o, d = mets[QPSolver.OSQP], mets[QPSolver.DAQP]
            print(
                f"{name:10s} {scen:16s} {du.shape[0]:5d} {du.max():9.2e} {np.median(du):9.2e} "
                f"{np.linalg.norm(o.rms_velocity_error):8.2e} "
                f"{np.linalg.norm(d.rms_velocity_error):8.2e} "
                f"{o.peak_friction_effort:7.4f} {d.peak_friction_effort:7.4f} "
                f"{o.fallback_count:2d}/{d.fallback_count:<2d}",
                flush=True,
            )
    print("rms: norm of the RMS body-velocity error [m/s, m/s, rad/s]; um: peak demanded friction")
    print("effort between samples; fb: fallbacks (OSQP / DAQP)")


if __name__ == "__main__":
    with threadpool_limits(limits=1):
        main()
