"""Instructions per feedback and per preparation of the generated DAQP RTI (callgrind).

Deterministic counts for a shared machine, where wall-clock times are noisy (issue 15, the
DAQP RTI's preparation). For each platform of ``--platforms``: the DAQP RTI (default
settings, N = 25, ``RTISettings(qp_solver=DAQP)``) exported and built with its Makefile's flags
(-O2; the vendored DAQP with the wheel's -O3 flags), and a driver (``driver.c``, written here)
that runs the split in closed loop on the controller's own model (the example program's
plant: one Radau step of the model check per sample) along a sinusoidal body-velocity
reference (vx = 0.4·sin(2πt/1.5) m/s, vy = 0.2·cos(2πt/1.1) m/s, ω = 0.8·sin(2πt/2) rad/s, a
preview of the next N samples each step): per sample ``mm_rti_step`` (the feedback phase
after the first) then ``mm_rti_set_reference`` + ``mm_rti_prepare_next``. valgrind's
callgrind counts the instructions inside each of the two calls (``--toggle-collect``), one
run per function; the counts are divided by the number of calls (``--steps``, default 200;
the first step, a cold start, included). ``--functions`` adds the inclusive counts of the
named functions inside the preparation (callgrind_annotate's inclusive view).

Run: ``python benchmarks/callgrind_rti_daqp.py [--platforms kubela2008 mecanum4]
[--steps 200] [--keep DIR]``; needs valgrind, a C compiler and make.
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

from mecanum_mpc.controllers.nmpc import NMPCConfig, NMPCSolver, NonlinearMPC, RTISettings
from mecanum_mpc.controllers.qp_solver import QPSolver
from mecanum_mpc.controllers.tuning import MPCTuning
from mecanum_mpc.export import export_controller
from mecanum_mpc.export.rti_example import MEASUREMENT_C, PLANT_BUFFERS_C, PLANT_STEP_C
from mecanum_mpc.platform_file import resolve_platform

DRIVER = (
    r"""
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "mm_rti.h"
#include "mm_rti_casadi.h"
#include "mm_rti_data.h"
#define NU MM_RTI_N_WHEELS
#define HOR MM_RTI_HORIZON
static double velocity[(HOR + 1) * 3], acceleration[HOR * 3];
static void reference(int k)
{
    int j;
    for (j = 0; j <= HOR; ++j) {
        double t = 0.01 * (k + j);
        velocity[3 * j] = 0.4 * sin(6.283185307179586 * t / 1.5);
        velocity[3 * j + 1] = 0.2 * cos(6.283185307179586 * t / 1.1);
        velocity[3 * j + 2] = 0.8 * sin(6.283185307179586 * t / 2.0);
    }
    for (j = 0; j < HOR; ++j)
        for (int c = 0; c < 3; ++c)
            acceleration[3 * j + c] = (velocity[3 * (j + 1) + c] - velocity[3 * j + c]) / 0.01;
    mm_rti_set_reference(velocity, acceleration);
}
int main(int argc, char **argv)
{
    int steps = argc > 1 ? atoi(argv[1]) : 200, k, i, prepared = 0;
"""
    + PLANT_BUFFERS_C
    + r"""    double measurement[2 * NU];
    mm_rti_result r, p;
    if (mm_rti_init() != MM_RTI_OK) return 1;
    for (k = 0; k < steps; ++k) {
"""
    + MEASUREMENT_C
    + r"""        reference(k);
        if (mm_rti_step(measurement, &r) != MM_RTI_OK) return 2;
"""
    + PLANT_STEP_C
    + r"""        reference(k + 1);
        prepared += mm_rti_prepare_next(&p) == 1;
    }
    printf("steps %d prepared %d last u0 %.6f\n", steps, prepared, r.voltages[0]);
    return 0;
}
"""
)


def controller(platform: str) -> NonlinearMPC:
    rti = RTISettings(qp_solver=QPSolver.DAQP)
    cfg = NMPCConfig(
        params=resolve_platform(platform),
        tuning=MPCTuning(horizon=25, sample_time_s=0.01),
        solver=NMPCSolver.RTI,
        rti=rti,
    )
    return NonlinearMPC(cfg)


def build(platform: str, folder: Path) -> Path:
    """Export, build the static library and link the driver: the driver's path."""
    project = export_controller(controller(platform), folder / "project")
    project.build(jobs=2)
    driver = folder / "driver.c"
    driver.write_text(DRIVER)
    exe = folder / "driver"
    library = next((folder / "project").glob("lib*.a"))
    command = ["cc", "-std=c99", "-O2", f"-I{folder / 'project'}", str(driver), str(library)]
    subprocess.run([*command, "-lm", "-o", str(exe)], check=True)
    return exe


def count(exe: Path, function: str, steps: int, out: Path) -> int:
    """Instructions executed inside ``function`` (inclusive) over the run."""
    command = ["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}"]
    command += ["--collect-atstart=no", f"--toggle-collect={function}", str(exe), str(steps)]
    subprocess.run(
        command,
        check=True,
        capture_output=True,
    )
    text = subprocess.run(
        ["callgrind_annotate", str(out)], check=True, capture_output=True, text=True
    ).stdout
    match = re.search(r"([\d,]+)\s+\(100\.0%\)\s+PROGRAM TOTALS", text)
    return int(match.group(1).replace(",", ""))


def inclusive(out: Path, names: list[str]) -> dict[str, int]:
    """Inclusive counts of ``names`` in the callgrind file ``out``."""
    text = subprocess.run(
        ["callgrind_annotate", "--inclusive=yes", str(out)],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    found = {}
    for name in names:
        match = re.search(rf"^\s*([\d,]+)\s+\([^)]*\)\s+\S*:{re.escape(name)}\b", text, re.M)
        if match:
            found[name] = int(match.group(1).replace(",", ""))
    return found


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--platforms", nargs="+", default=["kubela2008", "mecanum4"])
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--keep", type=Path, default=None)
    parser.add_argument("--functions", nargs="*", default=[])
    args = parser.parse_args()
    if shutil.which("valgrind") is None:
        raise SystemExit("valgrind is not installed")
    root = args.keep or Path(tempfile.mkdtemp(prefix="callgrind_rti_"))
    for platform in args.platforms:
        folder = root / platform
        folder.mkdir(parents=True, exist_ok=True)
        exe = build(platform, folder)
        feedback = count(exe, "mm_rti_step", args.steps, folder / "step.out")
        prep_out = folder / "prepare.out"
        preparation = count(exe, "mm_rti_prepare_next", args.steps, prep_out)
        print(
            f"{platform:10s} steps {args.steps}: per feedback step "
            f"{feedback / args.steps / 1e6:.3f} M instructions, per preparation "
            f"{preparation / args.steps / 1e6:.3f} M"
        )
        for name, value in inclusive(prep_out, args.functions).items():
            print(f"    inside the preparations: {name} {value / args.steps / 1e6:.3f} M per call")
    if args.keep is None:
        shutil.rmtree(root)


if __name__ == "__main__":
    main()
