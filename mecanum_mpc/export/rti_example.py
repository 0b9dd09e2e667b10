"""The example program of an exported RTI project (``example.c``).

It runs the generated controller in closed loop on the controller's own model (the model
check's Radau step, generated beside it) for a step reference, and prints the statuses and
the per-step time measured in C (clock_gettime): median, p99 and max.
"""

from __future__ import annotations

from pathlib import Path

# The parts of a closed loop on the controller's own model that ``example.c`` and the
# benchmarks' drivers (benchmarks/callgrind_rti_daqp.py) share, with the default prefix
# ``mm_rti`` (write_example renames it): the model check's buffers and the plant state x
# (declarations in main), the measurement of x (φ = K·ν for n >= 4, then i) and one Radau
# step of the model check under the result r's voltages (statements in the step loop).
PLANT_BUFFERS_C = r"""    static const casadi_real *arg[MM_RTI_SZ_ARG];
    static casadi_real *res[MM_RTI_SZ_RES], w[MM_RTI_SZ_W > 0 ? MM_RTI_SZ_W : 1];
    static casadi_int iw[MM_RTI_SZ_IW > 0 ? MM_RTI_SZ_IW : 1];
    double x[MM_RTI_N_STATES] = {0}, x_next[MM_RTI_N_STATES], load[NU] = {0}, residual;
"""
MEASUREMENT_C = r"""#if MM_RTI_BODY_COORDINATES
        /* The plant state is (nu, i); the measured motor speeds are K nu. */
        for (i = 0; i < NU; ++i) {
            int j;
            measurement[i] = 0.0;
            for (j = 0; j < 3; ++j) measurement[i] += mm_rti_speed_matrix[3 * i + j] * x[j];
            measurement[NU + i] = x[3 + i];
        }
#else
        memcpy(measurement, x, sizeof measurement);
#endif
"""
PLANT_STEP_C = r"""        arg[0] = x; arg[1] = r.voltages; arg[2] = load;
        res[0] = x_next; res[1] = &residual;
        if (mm_rti_check_step(arg, res, iw, w, 0)) return 3;
        memcpy(x, x_next, sizeof x);
"""

_EXAMPLE = (
    r"""/* example.c -- the exported RTI in closed loop on its own model (mecanum-mpc).
 *
 * usage: ./example [steps] [vx m/s] [vy m/s] [omega rad/s]
 * The plant is the controller's model, one Radau IIA step per sample (the model check's
 * step); the reference is a step to (vx, vy, omega) held over the horizon.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "mm_rti.h"
#include "mm_rti_casadi.h"
#include "mm_rti_data.h"

#define NU MM_RTI_N_WHEELS
#define HOR MM_RTI_HORIZON

static int by_value(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

int main(int argc, char **argv)
{
    int steps = argc > 1 ? atoi(argv[1]) : 300, k, i, counts[6] = {0}, fallbacks = 0;
    double target[3] = {argc > 2 ? atof(argv[2]) : 0.3, argc > 3 ? atof(argv[3]) : 0.0,
                        argc > 4 ? atof(argv[4]) : 0.0};
    static double velocity[(HOR + 1) * 3], acceleration[HOR * 3];
"""
    + PLANT_BUFFERS_C
    + r"""    double measurement[2 * NU], *times;
    mm_rti_result r;
    if (steps < 1) steps = 1;
    times = (double *)malloc(sizeof(double) * (size_t)steps);
    if (!times || mm_rti_init() != MM_RTI_OK) return 1;
    for (k = 0; k <= HOR; ++k) memcpy(velocity + 3 * k, target, sizeof target);
    mm_rti_set_reference(velocity, acceleration);
    for (k = 0; k < steps; ++k) {
"""
    + MEASUREMENT_C
    + r"""        if (mm_rti_step(measurement, &r) != MM_RTI_OK) return 2;
        times[k] = r.step_time_s;
        counts[r.status]++;
        fallbacks += r.fallback != MM_RTI_FALLBACK_NONE;
"""
    + PLANT_STEP_C
    + r"""    }
    printf("last voltages [V]:");
    for (i = 0; i < NU; ++i) printf(" %.4f", r.voltages[i]);
    printf("\nstatuses: solved %d, inaccurate %d, max_iter %d, infeasible %d, "
           "numerical %d; fallbacks %d\n",
           counts[0], counts[1], counts[2], counts[3], counts[4], fallbacks);
    qsort(times, (size_t)steps, sizeof(double), by_value);
    printf("step time [ms]: median %.4f, p99 %.4f, max %.4f over %d steps\n",
           1e3 * times[steps / 2], 1e3 * times[(int)(0.99 * (steps - 1))],
           1e3 * times[steps - 1], steps);
    free(times);
    return 0;
}
"""
)


def write_example(directory: Path, name: str) -> str:
    """Write ``example.c`` for the API prefix ``name``; returns its file name."""
    text = _EXAMPLE.replace("mm_rti", name).replace("MM_RTI", name.upper())
    (directory / "example.c").write_text(text)
    return "example.c"
