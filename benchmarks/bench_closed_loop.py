"""Closed-loop benchmark: every shipped scenario × every controller, in one process.

Run: python benchmarks/bench_closed_loop.py [--out DIR] [--horizon N] [--dt S]

The same code as ``mecanum-mpc bench`` (mecanum_mpc.benchmark.run_matrix): each controller
(PI, LMPC, NMPC-IPOPT, NMPC-RTI; N = 25, dt = 10 ms by default) runs every scenario against the
full simulator; the table reports tracking errors, peak voltage and friction effort against
their limits, slip, fallbacks, per-step solve and step times (median, p99) and the real-time
factor. Timings are per control step, over every step of every run; the machine is shared, so
compare controllers within one run of this script.
"""

from __future__ import annotations

import sys

from mecanum_mpc.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "--out", "bench", *sys.argv[1:]]))
