/*
 * mm_rti.c -- the RTI step on DAQP (see mm_rti.h), a port of the Python controller with
 * RTISettings(qp_solver=DAQP): NonlinearMPC.step / _solve_rti / _conclude / _accept /
 * _fall_back (controllers/nmpc/controller.py, solve_chain.py), CondensedRealTimeIteration
 * (nmpc/rti_condensed.py: iterate, prepare, the feedback phase), RTICondensing
 * (nmpc/rti_condensing.py), RTILDPWorkspace (nmpc/rti_ldp.py: mm_rti_ldp.c), prepare_next
 * (nmpc/advance.py), InputCheck and SafeBrake (controllers/fallback.py). The model's
 * equations are not re-derived here: they are the CasADi functions of the controller,
 * generated into mm_rti_casadi.c; the condensing's index tables are in mm_rti_cond.h.
 * The control flow outside the QP is the OSQP export's (export/c/rti.c), line by line.
 */
#define _POSIX_C_SOURCE 199309L

#include "mm_rti.h"

#include <math.h>
#include <string.h>
#include <time.h>

#include "mm_rti_casadi.h"
#include "mm_rti_data.h"
#include "mm_rti_qp.h"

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
    int last_accepted;        /* the last step applied its own plan (prepare_next may run) */
    double x1[NX];            /* that plan's predicted state at the next sample */
    int have_advance;         /* a QP prepared by mm_rti_prepare_next (_Advance) */
    double adv_w[NW];
    double adv_p[NP];
} S;

/* Scratch of one step. */
static double x0[NX], p[NP], grad[NW], a_nz[NNZ], residual[NM], l_qp[NM], u_qp[NM], newton;
static double zero_y[NM];
static iterate_t it_a, it_b;

@RTI_SHARED_CHECKS@

/* ---- the SQP iterate (CondensedRealTimeIteration.iterate) ------------------------------ */

/* RealTimeIteration._result: the new iterate w + dw of a DAQP solve (exit flag). */
static void result_of(const double *w_lin, int flag, int iterations, double start, iterate_t *out)
{
    int i, finite;
    double s = 0.0;
    out->has_y = 1;
    out->iterations = iterations;
    if (flag == -100) { /* DAQP refused the update: not solved */
        out->status = MM_RTI_NUMERICAL_ERROR;
        memcpy(out->w, w_lin, sizeof out->w);
        memset(out->y, 0, sizeof out->y);
        out->solve_time_s = now_s() - start;
        return;
    }
    out->status = mm_rti_map_status(flag);
    mm_rti_cd_primal_duals();
    for (i = 0; i < NW; ++i) s += mm_rti_cd_dw[i];
    finite = isfinite(s);
    if ((out->status == MM_RTI_SOLVED || out->status == MM_RTI_SOLVED_INACCURATE) && !finite)
        out->status = MM_RTI_NUMERICAL_ERROR;
    for (i = 0; i < NW; ++i) out->w[i] = finite ? w_lin[i] + mm_rti_cd_dw[i] : w_lin[i];
    memcpy(out->y, mm_rti_cd_y, sizeof out->y);
    out->solve_time_s = now_s() - start;
}

/* RealTimeIteration._uses_advance: the prepared QP if this iterate is the one it was
 * prepared for (the same w and parameters but x0); dropped either way. */
static int uses_advance(const double *w_lin)
{
    int i, same = S.have_advance;
    S.have_advance = 0;
    for (i = 0; same && i < NW; ++i) same = S.adv_w[i] == w_lin[i];
    for (i = MM_RTI_N_X0; same && i < NP; ++i) same = S.adv_p[i] == p[i];
    return same;
}

static void iterate(const double *w_lin, const double *y_warm, iterate_t *out)
{
    double start = now_s();
    int i, finite, flag, iterations = 0;
    if (uses_advance(w_lin)) {
        /* _feedback: f and the general bounds moved by dx0, solved from the kept working set */
        double dx[MM_RTI_N_X0];
        for (i = 0; i < MM_RTI_N_X0; ++i) dx[i] = p[i] - S.adv_p[i];
        mm_rti_cd_shift_x0(dx);
        mm_rti_ws_shift_x0(dx);
        flag = mm_rti_ws_solve(&iterations);
        result_of(w_lin, flag, iterations, start, out);
        return;
    }
    cs_arg[0] = w_lin; cs_arg[1] = p;
    cs_res[0] = grad; cs_res[1] = a_nz; cs_res[2] = residual; cs_res[3] = &newton;
    finite = mm_rti_qp_data(cs_arg, cs_res, cs_iw, cs_w, mem_qp) == 0;
    finite = finite && isfinite(sum(a_nz, NNZ) + sum(residual, NG));
    out->has_y = 1;
    if (!(finite && newton <= MM_RTI_NEWTON_TOL) || mm_rti_cd_relinearize(a_nz) < 0) {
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
    mm_rti_cd_vectors(grad, l_qp, u_qp);
    mm_rti_ws_update(1);
    mm_rti_ws_warm_start(y_warm ? y_warm : zero_y);
    flag = mm_rti_ws_solve(&iterations);
    result_of(w_lin, flag, iterations, start, out);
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
    /* prepare_next's x1: ocp.states(sol.w)[1], the plan's state at the next sample */
    S.last_accepted = kind == MM_RTI_FALLBACK_NONE;
    for (i = 0; i < NX; ++i) S.x1[i] = sol->w[STAGE + i] * mm_rti_x_scale[i];
}

static void fall_back(const iterate_t *sol, int keep_iterate, mm_rti_result *r)
{
    int shifted = 0;
    S.fallback_count++;
    S.last_accepted = 0;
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
    S.last_accepted = S.have_advance = 0;
    S.plan_age = 0;
    S.fallback_count = 0;
    /* CondensedRealTimeIteration.reset: DAQP's working set dropped (cold next solve). */
    mm_rti_ws_reset();
    for (i = 0; i < NU; ++i) {
        S.u_prev[i] = 0.0;
        S.load[i] = 0.0;
        S.mu[i] = mm_rti_mu_nominal[i];
        S.traction_scale[i] = mm_rti_mu_nominal[i] / S.mu[i];
    }
    return MM_RTI_OK;
}

/* DAQPWorkspace's construction: DAQP set up once (its workspace allocated here, never in a
 * step) on the QP at w (the QP at rest; any finite data would do: every plain iterate gives
 * DAQP its H and G again) with its settings, then cold. */
static int daqp_first_setup(const double *w)
{
    int i;
    cs_arg[0] = w; cs_arg[1] = p;
    cs_res[0] = grad; cs_res[1] = a_nz; cs_res[2] = residual; cs_res[3] = &newton;
    if (mm_rti_qp_data(cs_arg, cs_res, cs_iw, cs_w, mem_qp) || mm_rti_cd_relinearize(a_nz) < 0)
        return -1;
    for (i = 0; i < NB; ++i) residual[NG + i] = w[mm_rti_bounded[i]];
    for (i = 0; i < NM; ++i) {
        l_qp[i] = mm_rti_lower[i] - residual[i];
        u_qp[i] = mm_rti_upper[i] - residual[i];
    }
    mm_rti_cd_vectors(grad, l_qp, u_qp);
    return mm_rti_qp_setup();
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
    memset(x0, 0, sizeof x0);
    memset(S.ref_v, 0, sizeof S.ref_v);
    memset(S.ref_a, 0, sizeof S.ref_a);
    pack_parameters();
    initial_guess(x0, S.u_prev, rest->w);
    if (daqp_first_setup(rest->w) < 0) {
        S.initialised = 0;
        return MM_RTI_ERR_SOLVER;
    }
    /* NonlinearMPC._prepare: one QP at rest, zero state, reference and voltages. */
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
    S.last_accepted = 0;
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

/* ---- the feedback/preparation split (nmpc/advance.py, prepare_next) -------------------- */

/* model.measured_channels: the sensor channels (phi, i) a model state shows. */
static void measured_channels(const double *x, double *m)
{
#if MM_RTI_BODY_COORDINATES
    int r, c;
    for (r = 0; r < NU; ++r) {
        double s = 0.0;
        for (c = 0; c < 3; ++c) s += mm_rti_speed_matrix[r * 3 + c] * x[c];
        m[r] = s;
    }
    memcpy(m + NU, x + 3, sizeof(double) * NU);
#else
    memcpy(m, x, sizeof(double) * NX);
#endif
}

int mm_rti_prepare_next(mm_rti_result *result)
{
    double start = now_s(), cpu_start = cpu_s(), channels[2 * NU], s;
    iterate_t *sol = &it_a;
    int i, usable_prep;
    if (!S.initialised) return MM_RTI_ERR_NOT_INITIALISED;
    if (!S.have_reference) return MM_RTI_ERR_NO_REFERENCE;
    if (!result) return MM_RTI_ERR_BAD_INPUT;
    S.have_advance = 0; /* drop_advance */
    if (!S.last_accepted || !S.have_guess) {
        memset(result, 0, sizeof *result);
        result->status = MM_RTI_SOLVED;
        result->fallback_count = S.fallback_count;
        result->step_time_s = now_s() - start;
        result->step_cpu_time_s = cpu_s() - cpu_start;
        return MM_RTI_OK;
    }
    /* The predicted state read back as a measurement, then the next step's parameters. */
    measured_channels(S.x1, channels);
    measured_state(channels);
    pack_parameters();
    /* RealTimeIteration.prepare: the QP with PREPARE_ITERATION_FACTOR times DAQP's cap */
    mm_rti_ws_prepare_cap(1);
    iterate(S.w_guess, S.have_lam ? S.lam : NULL, sol);
    mm_rti_ws_prepare_cap(0);
    s = sum(sol->w, NW) + sum(sol->y, NM);
    usable_prep = (sol->status == MM_RTI_SOLVED || sol->status == MM_RTI_SOLVED_INACCURATE ||
                   capped(sol->status)) && isfinite(s);
    if (usable_prep) {
        memcpy(S.adv_w, S.w_guess, sizeof S.adv_w);
        memcpy(S.adv_p, p, sizeof S.adv_p);
        S.have_advance = 1;
    }
    for (i = 0; i < NU; ++i) result->planned_voltages[i] = sol->w[NX + i] * mm_rti_u_scale[i];
    guard(result->planned_voltages, result->voltages);
    result->status = sol->status;
    result->fallback = MM_RTI_FALLBACK_NONE;
    result->iterations = sol->iterations;
    result->sweeps = 1;
    result->fallback_count = S.fallback_count;
    result->solve_time_s = sol->solve_time_s;
    result->step_time_s = now_s() - start;
    result->step_cpu_time_s = cpu_s() - cpu_start;
    return usable_prep ? MM_RTI_PREPARED : MM_RTI_OK;
}

unsigned long mm_rti_static_bytes(void)
{
    return (unsigned long)(sizeof S + sizeof cs_arg + sizeof cs_res + sizeof cs_iw + sizeof cs_w +
                           sizeof x0 + sizeof p + sizeof grad + sizeof a_nz + sizeof residual +
                           sizeof l_qp + sizeof u_qp + sizeof zero_y + sizeof it_a + sizeof it_b) +
           mm_rti_qp_static_bytes();
}
