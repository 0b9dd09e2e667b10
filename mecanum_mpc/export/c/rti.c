/*
 * mm_rti.c -- the RTI step (see mm_rti.h), a line-by-line port of the Python controller:
 * NonlinearMPC.step / _solve_rti / _conclude / _accept / _fall_back (controllers/nmpc/
 * controller.py), RealTimeIteration.iterate (nmpc/rti.py), InputCheck and SafeBrake
 * (controllers/fallback.py). The model's equations are not re-derived here: they are the
 * CasADi functions of the controller, generated into mm_rti_casadi.c.
 */
#define _POSIX_C_SOURCE 199309L

#include "mm_rti.h"

#include <math.h>
#include <string.h>
#include <time.h>

#include "mm_rti_casadi.h"
#include "mm_rti_data.h"
#include "osqp.h"
#include "mm_rti_workspace.h"

#define NU MM_RTI_N_WHEELS
#define NX MM_RTI_N_STATES
#define NW MM_RTI_N_W
#define NP MM_RTI_N_P
#define NG MM_RTI_N_G
#define NM MM_RTI_N_ROWS
#define NB MM_RTI_N_BOUNDED
#define NNZ MM_RTI_NNZ_A
#define HOR MM_RTI_HORIZON
#define STAGE MM_RTI_STAGE_SIZE
#define NSHARE (MM_RTI_BRAKE_GRID + 1)

/* CasADi work arrays, shared by the generated functions (called one at a time). */
static const casadi_real *cs_arg[MM_RTI_SZ_ARG];
static casadi_real *cs_res[MM_RTI_SZ_RES];
static casadi_int cs_iw[MM_RTI_SZ_IW > 0 ? MM_RTI_SZ_IW : 1];
static casadi_real cs_w[MM_RTI_SZ_W > 0 ? MM_RTI_SZ_W : 1];
static int mem_qp, mem_step, mem_eqs, mem_eff, mem_ends, mem_beff;

/* One SQP iterate (RTIResult / _Solution). */
typedef struct {
    double w[NW];
    double y[NM];
    int has_y;
    int status;
    int iterations;
    double solve_time_s;
} iterate_t;

static struct {
    int initialised;
    int have_reference;
    double ref_v[(HOR + 1) * 3];
    double ref_a[HOR * 3];
    double load[NU];
    double mu[NU];
    double traction_scale[NU]; /* mu_nominal / mu, for the check and the brake */
    double u_prev[NU];
    double w_guess[NW];
    int have_guess;
    double lam[NM];
    int have_lam;
    double plan[HOR * NU];
    int have_plan;
    int plan_age;
    long fallback_count;
    int offline;              /* inside mm_rti_prepare: no step budget */
    int have_prepared;        /* mm_rti_prepare's solution is step 0's (w_guess, lam) */
    int prepared_status;
    double prepared_p[NP];
} S;

/* Scratch of one step. */
static double x0[NX], p[NP], grad[NW], a_nz[NNZ], residual[NM], l_qp[NM], u_qp[NM], newton;
static double zero_w[NW], zero_y[NM];
static iterate_t it_a, it_b;

@RTI_SHARED_CHECKS@

/* ---- the SQP iterate (RealTimeIteration.iterate) ---------------------------------------- */

static int map_status(OSQPInt status)
{
    switch (status) {
    case OSQP_SOLVED: return MM_RTI_SOLVED;
    case OSQP_SOLVED_INACCURATE: return MM_RTI_SOLVED_INACCURATE;
    case OSQP_MAX_ITER_REACHED: return MM_RTI_MAX_ITER;
    case OSQP_PRIMAL_INFEASIBLE:
    case OSQP_PRIMAL_INFEASIBLE_INACCURATE:
    case OSQP_DUAL_INFEASIBLE:
    case OSQP_DUAL_INFEASIBLE_INACCURATE: return MM_RTI_INFEASIBLE;
    case OSQP_TIME_LIMIT_REACHED: return MM_RTI_TIME_LIMIT;
    default: return MM_RTI_NUMERICAL_ERROR;
    }
}

#ifdef MM_RTI_PROFILE
/* Time spent in the parts of iterate() since mm_rti_init  [s]: QP data, OSQP vector
 * update, matrix update (re-scaling and refactorisation), solve; and the call count. */
double mm_rti_profile[5];
#define PROFILE(slot, t0) (mm_rti_profile[slot] += now_s() - (t0), (t0) = now_s())
#define PROFILE_RESET(t0) ((t0) = now_s())
#else
#define PROFILE(slot, t0) ((void)0)
#define PROFILE_RESET(t0) ((void)0)
#endif

static void iterate(const double *w_lin, const double *y_warm, iterate_t *out)
{
    double start = now_s(), s, t0 = start;
    (void)t0;
    const OSQPFloat *dw;
    int i, finite;
    cs_arg[0] = w_lin; cs_arg[1] = p;
    cs_res[0] = grad; cs_res[1] = a_nz; cs_res[2] = residual; cs_res[3] = &newton;
    finite = mm_rti_qp_data(cs_arg, cs_res, cs_iw, cs_w, mem_qp) == 0;
    finite = finite && isfinite(sum(a_nz, NNZ) + sum(residual, NG));
    PROFILE(0, t0);
    out->has_y = 1;
    if (!(finite && newton <= MM_RTI_NEWTON_TOL)) {
        memcpy(out->w, w_lin, sizeof out->w);
        memset(out->y, 0, sizeof out->y);
        out->status = MM_RTI_NUMERICAL_ERROR;
        out->iterations = 0;
        out->solve_time_s = 0.0;
        return;
    }
    for (i = 0; i < NB; ++i) residual[NG + i] = w_lin[mm_rti_bounded[i]];
    for (i = 0; i < NM; ++i) {
        l_qp[i] = mm_rti_lower[i] - residual[i];
        u_qp[i] = mm_rti_upper[i] - residual[i];
    }
    PROFILE_RESET(t0);
    if (osqp_update_data_vec(&mm_rti_solver, grad, l_qp, u_qp) || (PROFILE(1, t0), 0) ||
        osqp_update_data_mat(&mm_rti_solver, OSQP_NULL, OSQP_NULL, 0, a_nz, OSQP_NULL, NNZ)) {
        out->status = MM_RTI_NUMERICAL_ERROR; /* OSQP refused the data: not solved */
        memcpy(out->w, w_lin, sizeof out->w);
        memset(out->y, 0, sizeof out->y);
        out->iterations = 0;
        out->solve_time_s = now_s() - start;
        return;
    }
    PROFILE(2, t0);
    osqp_warm_start(&mm_rti_solver, zero_w, y_warm ? y_warm : zero_y);
    osqp_solve(&mm_rti_solver);
    PROFILE(3, t0);
#ifdef MM_RTI_PROFILE
    mm_rti_profile[4] += 1.0;
#endif
    out->status = map_status(mm_rti_solver.info->status_val);
    out->iterations = (int)mm_rti_solver.info->iter;
    dw = mm_rti_solver.solution->x;
    s = 0.0;
    for (i = 0; i < NW; ++i) s += dw[i];
    finite = isfinite(s);
    if ((out->status == MM_RTI_SOLVED || out->status == MM_RTI_SOLVED_INACCURATE) && !finite)
        out->status = MM_RTI_NUMERICAL_ERROR;
    for (i = 0; i < NW; ++i) out->w[i] = finite ? w_lin[i] + dw[i] : w_lin[i];
    memcpy(out->y, mm_rti_solver.solution->y, sizeof out->y);
    out->solve_time_s = now_s() - start;
}

@RTI_SHARED_FLOW@

static void accept(const iterate_t *sol, int status, int kind, mm_rti_result *r)
{
    int k, i;
    for (k = 0; k < HOR; ++k)
        for (i = 0; i < NU; ++i)
            S.plan[k * NU + i] = sol->w[k * STAGE + NX + i] * mm_rti_u_scale[i];
    memcpy(r->planned_voltages, S.plan, sizeof(double) * NU);
    guard(S.plan, r->voltages);
    S.have_plan = 1;
    S.plan_age = 0;
    keep_warm_start(sol);
    if (kind != MM_RTI_FALLBACK_NONE) S.fallback_count++;
    memcpy(S.u_prev, r->voltages, sizeof S.u_prev);
    r->status = status;
    r->fallback = kind;
}

static void fall_back(const iterate_t *sol, int keep_iterate, mm_rti_result *r)
{
    int shifted = 0;
    S.fallback_count++;
    if (S.have_plan && S.plan_age + 1 < HOR) {
        const double *candidate = S.plan + (S.plan_age + 1) * NU;
        if (check_input(x0, candidate)) {
            memcpy(r->planned_voltages, candidate, sizeof(double) * NU);
            shifted = 1;
        }
    }
    if (!shifted) brake_plan(x0, r->planned_voltages);
    if (shifted) S.plan_age++;
    else S.have_plan = 0;
    if (keep_iterate) {
        keep_warm_start(sol);
    } else if (shifted) {
        if (S.have_guess) shift_primal(S.w_guess, S.w_guess);
        if (S.have_lam) shift_duals(S.lam, S.lam);
    } else {
        S.have_guess = S.have_lam = 0;
    }
    guard(r->planned_voltages, r->voltages);
    memcpy(S.u_prev, r->voltages, sizeof S.u_prev);
    r->status = sol->status;
    r->fallback = shifted ? MM_RTI_FALLBACK_SHIFTED_PLAN : MM_RTI_FALLBACK_SAFE_BRAKE;
}

@RTI_SHARED_STEP@

/* ---- setup and inputs ------------------------------------------------------------------ */

int mm_rti_reset(void)
{
    int i;
    if (!S.initialised) return MM_RTI_ERR_NOT_INITIALISED;
    S.have_guess = S.have_lam = S.have_plan = S.have_prepared = 0;
    S.plan_age = 0;
    S.fallback_count = 0;
    /* RealTimeIteration.reset: OSQP's adapted rho back to its setup value. */
    if (osqp_update_rho(&mm_rti_solver, MM_RTI_OSQP_RHO)) return MM_RTI_ERR_SOLVER;
    for (i = 0; i < NU; ++i) {
        S.u_prev[i] = 0.0;
        S.load[i] = 0.0;
        S.mu[i] = mm_rti_mu_nominal[i];
        S.traction_scale[i] = mm_rti_mu_nominal[i] / S.mu[i];
    }
    return MM_RTI_OK;
}

int mm_rti_init(void)
{
    iterate_t *rest = &it_a;
    if (S.initialised) return MM_RTI_OK;
    mm_rti_qp_data_incref(); mem_qp = mm_rti_qp_data_checkout();
    mm_rti_check_step_incref(); mem_step = mm_rti_check_step_checkout();
    mm_rti_effort_qs_incref(); mem_eqs = mm_rti_effort_qs_checkout();
    mm_rti_effort_incref(); mem_eff = mm_rti_effort_checkout();
    mm_rti_brake_ends_incref(); mem_ends = mm_rti_brake_ends_checkout();
    mm_rti_brake_efforts_incref(); mem_beff = mm_rti_brake_efforts_checkout();
    if (mem_qp < 0 || mem_step < 0 || mem_eqs < 0 || mem_eff < 0 || mem_ends < 0 || mem_beff < 0)
        return MM_RTI_ERR_SOLVER;
    S.initialised = 1;
    mm_rti_reset();
    /* NonlinearMPC._prepare: one QP at rest, zero state, reference and voltages. */
    memset(x0, 0, sizeof x0);
    memset(S.ref_v, 0, sizeof S.ref_v);
    memset(S.ref_a, 0, sizeof S.ref_a);
    pack_parameters();
    initial_guess(x0, S.u_prev, rest->w);
    iterate(rest->w, NULL, &it_b);
    return MM_RTI_OK;
}

@RTI_SHARED_INPUTS@

int mm_rti_prepare(const double *measurement, mm_rti_result *result)
{
    static const double rest[2 * NU];
    double start = now_s(), cpu_start = cpu_s();
    iterate_t *sol;
    int sweeps, i, finite;
    if (!S.initialised) return MM_RTI_ERR_NOT_INITIALISED;
    if (!S.have_reference) return MM_RTI_ERR_NO_REFERENCE;
    if (!result || (measurement && !all_finite(measurement, 2 * NU))) return MM_RTI_ERR_BAD_INPUT;
    S.have_guess = S.have_lam = S.have_plan = S.have_prepared = 0;
    S.plan_age = 0;
    measured_state(measurement ? measurement : rest);
    pack_parameters();
    S.offline = 1;
    sol = solve_rti(start, &sweeps);
    S.offline = 0;
    for (i = 0; i < NU; ++i) result->planned_voltages[i] = sol->w[NX + i] * mm_rti_u_scale[i];
    guard(result->planned_voltages, result->voltages);
    finite = isfinite(sum(sol->w, NW));
    if (finite && (sol->status == MM_RTI_SOLVED || sol->status == MM_RTI_SOLVED_INACCURATE ||
                   capped(sol->status))) {
        /* Step 0's own iterate, unshifted, is its warm start; a fallback there takes
         * input 0 of this plan (plan_age -1). */
        int k;
        memcpy(S.w_guess, sol->w, sizeof S.w_guess);
        S.have_guess = 1;
        S.have_lam = sol->has_y;
        if (sol->has_y) memcpy(S.lam, sol->y, sizeof S.lam);
        for (k = 0; k < HOR; ++k)
            for (i = 0; i < NU; ++i)
                S.plan[k * NU + i] = sol->w[k * STAGE + NX + i] * mm_rti_u_scale[i];
        S.have_plan = 1;
        S.plan_age = -1;
        S.have_prepared = 1;
        S.prepared_status = sol->status;
        memcpy(S.prepared_p, p, sizeof p);
    }
    result->status = sol->status;
    result->fallback = MM_RTI_FALLBACK_NONE;
    result->iterations = sol->iterations;
    result->sweeps = sweeps;
    result->fallback_count = S.fallback_count;
    result->solve_time_s = sol->solve_time_s;
    result->step_time_s = now_s() - start;
    result->step_cpu_time_s = cpu_s() - cpu_start;
    return MM_RTI_OK;
}
