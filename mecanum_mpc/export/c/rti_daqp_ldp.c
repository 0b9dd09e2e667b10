/*
 * mm_rti_ldp.c -- the RTI's condensed QP handed to DAQP as its least-distance problem, formed
 * with its structure: a port of RTILDPWorkspace (controllers/nmpc/rti_ldp.py: the LDP, its
 * feedback shift and the solve) and of DAQPWorkspace (controllers/daqp_workspace.py:
 * reset_rho, warm_start, the exit-flag map), on the condensing of mm_rti_qp.c. Internal to
 * the library (mm_rti_qp.h); not part of the API.
 *
 * H couples only the voltages (the block D, C_NDYN of them: the columns of T); the slacks S
 * have H = P's diagonal. With H_DD = L L' (L lower), R_D^-1 = L^-T (upper) and r_S = 1/sqrt(h_S)
 * the LDP's variables u = (u_D, u_S) see M = [R^-1; G_D R_D^-1 | G_S r_S] (DAQP's rows: the
 * simple bounds in the condensed variables' order, then the general rows), d = b + [x; G x]
 * with x = H^-1 f, and w = R^-1 u - x. DAQP gets H = I (diagonal: no factorisation of its
 * own), no f, A = M, every row general, and normalises M's rows as it does its own.
 */
#include <math.h>
#include <string.h>

#include "mm_rti.h"
#include "mm_rti_cond.h"
#include "mm_rti_qp.h"
#include "api.h"
#include "utils.h" /* daqp_update_ldp: DAQP declares it there, not in api.h */

#define NX MM_RTI_N_STATES
#define NM MM_RTI_N_ROWS
#define ND C_NDYN
#define NS (C_NV - C_NDYN)
#define NS1 (NS > 0 ? NS : 1)
#define C_MD (C_NV + C_NGEN)
#define C_NGEN1 (C_NGEN > 0 ? C_NGEN : 1)

/* the factor and the LDP of the last re-linearisation; the base of the feedback's shift */
static double ld_L[ND * ND], ld_rinv[ND * ND], ld_rs[NS1], ld_hs[NS1];
static double ld_gd[C_NGEN1 * ND]; /* G's voltage columns, gathered (row-major) */
static int ld_last[C_NGEN1];       /* G_D's row r has no entry from column ld_last[r] on */
static double ld_M[C_MD * C_NV], ld_X[C_NV * NX], ld_K[C_MD * NX], ld_t[ND];
static double ld_x[C_NV], ld_x0[C_NV], ld_bu[C_MD], ld_bl[C_MD], ld_bu0[C_MD], ld_bl0[C_MD];
static double ld_u[C_NV];
static int ld_ok;             /* the last re-linearisation's H was factorised */

/* ---- the LDP (nmpc/rti_ldp.py, RTILDPWorkspace) ---------------------------------------- */

/* H_DD = L L' (row-oriented Cholesky), then R_D^-1 = L^-T; 0 when a pivot is not > 0. */
static int ld_cholesky(void)
{
    int i, j, k;
    for (i = 0; i < ND; ++i) {
        const double *li = ld_L + i * ND;
        for (j = 0; j <= i; ++j) {
            const double *lj = ld_L + j * ND;
            double s = mm_rti_cd_hdd[i * ND + j];
            for (k = 0; k < j; ++k) s -= li[k] * lj[k];
            if (j < i) {
                ld_L[i * ND + j] = s / lj[j];
            } else {
                if (!(s > 0.0)) return 0;
                ld_L[i * ND + i] = sqrt(s);
            }
        }
    }
    /* L^-1 column by column (forward substitution), stored transposed: R_D^-1[j][i] */
    for (j = 0; j < ND; ++j) {
        double *col = ld_rinv + j * ND; /* row j of R_D^-1 = column j of L^-1 */
        memset(col, 0, sizeof(double) * j);
        for (i = j; i < ND; ++i) {
            double s = i == j ? 1.0 : 0.0;
            const double *li = ld_L + i * ND;
            for (k = j; k < i; ++k) s -= li[k] * col[k];
            col[i] = s / li[i];
        }
    }
    /* ld_L := L^-1 by rows (the M product's dot products run along them) */
    for (i = 0; i < ND; ++i)
        for (j = 0; j <= i; ++j) ld_L[i * ND + j] = ld_rinv[j * ND + i];
    return 1;
}

/* M's general rows r0..r0+3 (fewer at the end): M_D[r][j] = sum_{a <= j, a < last} G_D[r][a]
 * L^-1[j][a], four rows and two columns a sweep (R_D^-1 = L^-T; G_D block lower triangular in
 * time: its rows stop at ld_last). */
static void ld_m_block(int r0, int rows)
{
    const double *g0 = ld_gd + r0 * ND, *g1 = g0 + (rows > 1) * ND;
    const double *g2 = g0 + (rows > 2 ? 2 : 0) * ND, *g3 = g0 + (rows > 3 ? 3 : 0) * ND;
    double *m0 = ld_M + (C_NV + r0) * C_NV;
    int last = 0, i, j, a;
    for (i = 0; i < rows; ++i) last = ld_last[r0 + i] > last ? ld_last[r0 + i] : last;
    for (j = 0; j < ND; j += 2) {
        const int two = j + 1 < ND;
        const double *l0 = ld_L + j * ND, *l1 = ld_L + (j + two) * ND;
        const int stop = j + 1 < last ? j + 1 : last; /* a <= j, a < last */
        double s00 = 0, s10 = 0, s20 = 0, s30 = 0, s01 = 0, s11 = 0, s21 = 0, s31 = 0;
        for (a = 0; a < stop; ++a) {
            const double x0 = l0[a], x1 = l1[a];
            s00 += g0[a] * x0; s01 += g0[a] * x1;
            s10 += g1[a] * x0; s11 += g1[a] * x1;
            s20 += g2[a] * x0; s21 += g2[a] * x1;
            s30 += g3[a] * x0; s31 += g3[a] * x1;
        }
        if (two && j + 1 < last) { /* column j+1's last term, a = j+1 */
            const double x1 = l1[j + 1];
            s01 += g0[j + 1] * x1; s11 += g1[j + 1] * x1;
            s21 += g2[j + 1] * x1; s31 += g3[j + 1] * x1;
        }
        m0[j] = s00;
        if (rows > 1) m0[C_NV + j] = s10;
        if (rows > 2) m0[2 * C_NV + j] = s20;
        if (rows > 3) m0[3 * C_NV + j] = s30;
        if (two) {
            m0[j + 1] = s01;
            if (rows > 1) m0[C_NV + j + 1] = s11;
            if (rows > 2) m0[2 * C_NV + j + 1] = s21;
            if (rows > 3) m0[3 * C_NV + j + 1] = s31;
        }
    }
}

/* out = H^-1 rhs, rhs and out (C_NV x cols, row-major) in the condensed variables' order. */
static void ld_solve_h(const double *rhs, double *out, int cols)
{
    int a, b, c;
    for (c = 0; c < cols; ++c) {
        for (b = 0; b < ND; ++b) ld_t[b] = 0.0;
        for (a = 0; a < ND; ++a) { /* t = R_D^-T rhs_D */
            const double r = rhs[C_V_DYN[a] * cols + c], *row = ld_rinv + a * ND;
            if (r == 0.0) continue;
            for (b = a; b < ND; ++b) ld_t[b] += r * row[b];
        }
        for (a = 0; a < ND; ++a) { /* x_D = R_D^-1 t */
            const double *row = ld_rinv + a * ND;
            double s = 0.0;
            for (b = a; b < ND; ++b) s += row[b] * ld_t[b];
            out[C_V_DYN[a] * cols + c] = s;
        }
        for (b = 0; b < NS; ++b) out[C_V_DIAG[b] * cols + c] = rhs[C_V_DIAG[b] * cols + c] / ld_hs[b];
    }
}

/* R_D^-1, r_S, M and the feedback's maps X = H^-1 f_x0, K = [X; G X - g_x0]; 0: no factor. */
static int ld_factor(void)
{
    int i, r, a, b, j;
    for (b = 0; b < NS; ++b) {
        ld_hs[b] = C_PSS[b];
        if (!(ld_hs[b] > 0.0)) return 0;
        ld_rs[b] = 1.0 / sqrt(ld_hs[b]);
    }
    if (!ld_cholesky()) return 0;
    /* the simple rows: variable C_V_DYN[a] is u_D's row a of R_D^-1, C_V_DIAG[b] r_S[b] */
    for (a = 0; a < ND; ++a) memcpy(ld_M + C_V_DYN[a] * C_NV + a, ld_rinv + a * ND + a,
                                    sizeof(double) * (ND - a));
    for (b = 0; b < NS; ++b) ld_M[C_V_DIAG[b] * C_NV + ND + b] = ld_rs[b];
    /* the general rows: G_D R_D^-1, G_S r_S */
    for (r = 0; r < C_NGEN; ++r) {
        const double *g = mm_rti_cd_G + r * C_NV;
        int last = ND;
        for (a = 0; a < ND; ++a) ld_gd[r * ND + a] = g[C_V_DYN[a]];
        while (last > 0 && ld_gd[r * ND + last - 1] == 0.0) --last;
        ld_last[r] = last;
        for (b = 0; b < NS; ++b) ld_M[(C_NV + r) * C_NV + ND + b] = g[C_V_DIAG[b]] * ld_rs[b];
    }
    for (r = 0; r < C_NGEN; r += 4) ld_m_block(r, C_NGEN - r < 4 ? C_NGEN - r : 4);
    ld_solve_h(mm_rti_cd_fx0, ld_X, NX);
    memcpy(ld_K, ld_X, sizeof ld_X);
    /* G X - g_x0 = G_D X_D - g_x0: X is zero on the slacks (f's x0 map is, H is diagonal there) */
    for (r = 0; r < C_NGEN; ++r) {
        double k[NX];
        const double *g = ld_gd + r * ND;
        for (j = 0; j < NX; ++j) k[j] = -mm_rti_cd_gx0[r * NX + j];
        for (a = 0; a < ld_last[r]; ++a) {
            const double ga = g[a], *xa = ld_X + C_V_DYN[a] * NX;
            for (j = 0; j < NX; ++j) k[j] += ga * xa[j];
        }
        for (b = 0; b < NS; ++b) {
            const double gb = mm_rti_cd_G[r * C_NV + C_V_DIAG[b]], *xb = ld_X + C_V_DIAG[b] * NX;
            if (gb == 0.0) continue;
            for (j = 0; j < NX; ++j) k[j] += gb * xb[j];
        }
        memcpy(ld_K + (C_NV + r) * NX, k, sizeof k);
    }
    return 1;
}

/* x = H^-1 f and the LDP's bounds b + [x; G x], kept as the base of the shift. */
static void ld_vectors(void)
{
    int i, r;
    ld_solve_h(mm_rti_cd_f, ld_x, 1);
    for (i = 0; i < C_NV; ++i) {
        ld_bu[i] = mm_rti_cd_bu[i] + ld_x[i];
        ld_bl[i] = mm_rti_cd_bl[i] + ld_x[i];
    }
    for (r = 0; r < C_NGEN; ++r) {
        const double *g = mm_rti_cd_G + r * C_NV;
        double s = 0.0;
        for (i = 0; i < C_NV; ++i) s += g[i] * ld_x[i];
        ld_bu[C_NV + r] = mm_rti_cd_bu[C_NV + r] + s;
        ld_bl[C_NV + r] = mm_rti_cd_bl[C_NV + r] + s;
    }
    memcpy(ld_x0, ld_x, sizeof ld_x);
    memcpy(ld_bu0, ld_bu, sizeof ld_bu);
    memcpy(ld_bl0, ld_bl, sizeof ld_bl);
}

/* RTILDPWorkspace.shift_x0 (after mm_rti_cd_shift_x0): x and the bounds moved by dx. */
void mm_rti_ws_shift_x0(const double *dx)
{
    int i, j;
    if (!ld_ok) return;
    for (i = 0; i < C_MD; ++i) {
        double s = 0.0;
        for (j = 0; j < NX; ++j) s += ld_K[i * NX + j] * dx[j];
        ld_bu[i] = ld_bu0[i] + s;
        ld_bl[i] = ld_bl0[i] + s;
    }
    for (i = 0; i < C_NV; ++i) {
        double s = 0.0;
        for (j = 0; j < NX; ++j) s += ld_X[i * NX + j] * dx[j];
        ld_x[i] = ld_x0[i] + s;
    }
}

/* ---- DAQP (controllers/daqp_workspace.py, DAQPWorkspace) ------------------------------- */

static DAQPProblem s_qp;
static DAQPWorkspace s_work;
static double s_eye[C_NV * C_NV]; /* DAQP's H: the identity, read at its setup only */
static int s_sense[C_MD];
static int s_daqp_ready, ws_matrices, ws_explicit;

/* RTILDPWorkspace.update after mm_rti_cd_vectors: a re-linearisation factorised (DAQP gets
 * the new M at the next solve), then the LDP's vectors. */
void mm_rti_ws_update(int relinearized)
{
    if (relinearized) ws_matrices = ld_ok = ld_factor();
    if (ld_ok) ld_vectors();
}

/* DAQPWorkspace.reset_rho: the next solve starts from no active constraint. */
void mm_rti_ws_reset(void)
{
    memset(s_sense, 0, sizeof s_sense);
    ws_explicit = 1;
}

/* DAQPWorkspace.warm_start: the active set of y (SHIFTED, or y all zero: cold) or DAQP's
 * own working set (KEPT); COLD always cold. */
void mm_rti_ws_warm_start(const double *y)
{
    int i, any = 0;
    for (i = 0; i < NM; ++i)
        if (y[i] != 0.0) any = 1;
    if (C_DAQP_WARM == 1 || !any) {
        mm_rti_cd_active_set(y, s_sense);
        ws_explicit = 1;
    } else if (C_DAQP_WARM == 2) {
        mm_rti_ws_reset();
    }
}

int mm_rti_map_status(int flag)
{
    switch (flag) {
    case DAQP_EXIT_OPTIMAL: return MM_RTI_SOLVED;
    case DAQP_EXIT_SOFT_OPTIMAL: return MM_RTI_SOLVED_INACCURATE;
    case DAQP_EXIT_ITERLIMIT: return MM_RTI_MAX_ITER;
    case DAQP_EXIT_TIMELIMIT: return MM_RTI_TIME_LIMIT;
    case DAQP_EXIT_INFEASIBLE:
    case DAQP_EXIT_UNBOUNDED: return MM_RTI_INFEASIBLE;
    default: return MM_RTI_NUMERICAL_ERROR;
    }
}

static int daqp_solve_once(int *iterations)
{
    DAQPResult res;
    memset(&res, 0, sizeof res);
    res.x = ld_u;
    res.lam = mm_rti_cd_lam;
    daqp_solve(&res, &s_work);
    *iterations += res.iter;
    return res.exitflag;
}

/* The condensed solution w = R^-1 u - x of DAQP's u. */
static void ld_primal(void)
{
    int a, b;
    for (a = 0; a < ND; ++a) {
        const double *row = ld_rinv + a * ND;
        double s = 0.0;
        for (b = a; b < ND; ++b) s += row[b] * ld_u[b];
        mm_rti_cd_x[C_V_DYN[a]] = s - ld_x[C_V_DYN[a]];
    }
    for (b = 0; b < NS; ++b) mm_rti_cd_x[C_V_DIAG[b]] = ld_rs[b] * ld_u[ND + b] - ld_x[C_V_DIAG[b]];
}

/* RTILDPWorkspace.solve: DAQP gets the LDP's bounds (M after a re-linearisation, the working
 * set when one was set); a working set it cannot factor (exit -6) is dropped and the solve
 * repeated cold. Returns DAQP's exit flag (-100: DAQP refused the update; DAQP's non-convex
 * flag, nothing solved, when the last H could not be factorised). */
int mm_rti_ws_solve(int *iterations)
{
    int mask = DAQP_UPDATE_d, explicit = ws_explicit, flag, i;
    *iterations = 0;
    if (!ld_ok) {
        for (i = 0; i < C_NV; ++i) mm_rti_cd_x[i] = NAN;
        memset(mm_rti_cd_lam, 0, sizeof(double) * C_MD);
        return DAQP_EXIT_NONCONVEX;
    }
    if (ws_matrices) mask |= DAQP_UPDATE_M;
    if (C_DAQP_WARM == 2 && !explicit) {
        memset(s_sense, 0, sizeof s_sense);
        explicit = 1;
    }
    if (explicit) {
        s_qp.sense = s_sense;
        mask |= DAQP_UPDATE_sense;
    } else if (ws_matrices) {
        s_qp.sense = s_work.sense; /* daqp.Model.update without sense: DAQP's state is kept */
        mask |= DAQP_UPDATE_sense;
    }
    ws_matrices = ws_explicit = 0;
    if (daqp_update_ldp(mask, &s_work, &s_qp) < 0) return -100;
    flag = daqp_solve_once(iterations);
    if (flag == DAQP_EXIT_OVERDETERMINED_INITIAL && explicit) {
        memset(s_sense, 0, sizeof s_sense);
        s_qp.sense = s_sense;
        if (daqp_update_ldp(DAQP_UPDATE_sense, &s_work, &s_qp) < 0) return -100;
        flag = daqp_solve_once(iterations);
    }
    ld_primal();
    return flag;
}

/* DAQP set up once (setup_daqp_main: its workspace allocated here, never in a step) on the
 * LDP of the condensed QP of the last mm_rti_cd_relinearize / mm_rti_cd_vectors, with the
 * controller's DAQPSettings, then cold (RTILDPWorkspace's construction). -1: H could not be
 * factorised or DAQP refused the setup. */
int mm_rti_qp_setup(void)
{
    double c_time = 0.0;
    int i;
    if (s_daqp_ready) {
        free_daqp_workspace(&s_work);
        free_daqp_ldp(&s_work);
        s_daqp_ready = 0;
    }
    if (!(ld_ok = ld_factor())) return -1;
    ld_vectors();
    memset(&s_work, 0, sizeof s_work);
    memset(s_sense, 0, sizeof s_sense);
    for (i = 0; i < C_NV; ++i) s_eye[i * C_NV + i] = 1.0;
    s_qp.n = C_NV;
    s_qp.m = C_MD;
    s_qp.ms = 0;
    s_qp.H = s_eye;
    s_qp.f = NULL;
    s_qp.A = ld_M;
    s_qp.bupper = ld_bu;
    s_qp.blower = ld_bl;
    s_qp.sense = s_sense;
    s_qp.break_points = NULL;
    s_qp.nh = 0;
    s_qp.problem_type = 0;
    allocate_daqp_settings(&s_work);
    if (setup_daqp_main(&s_qp, &s_work, &c_time, 0) < 0) return -1;
    s_work.settings->iter_limit = C_DAQP_ITER_LIMIT;
    s_work.settings->primal_tol = C_DAQP_PRIMAL_TOL;
    s_work.settings->dual_tol = C_DAQP_DUAL_TOL;
    s_work.settings->eps_prox = C_DAQP_EPS_PROX;
    s_daqp_ready = 1;
    ws_matrices = 0;
    mm_rti_ws_reset();
    return 0;
}

/* DAQP's iteration cap (DAQPWorkspace.update_settings(max_iter=...)): the preparation's
 * C_PREPARE_FACTOR times the controller's, or the controller's. */
void mm_rti_ws_prepare_cap(int preparing)
{
    s_work.settings->iter_limit = C_DAQP_ITER_LIMIT * (preparing ? C_PREPARE_FACTOR : 1);
}

unsigned long mm_rti_qp_static_bytes(void)
{
    return mm_rti_cd_static_bytes() +
           (unsigned long)(sizeof ld_L + sizeof ld_rinv + sizeof ld_rs + sizeof ld_hs + sizeof ld_gd +
                           sizeof ld_last +
                           sizeof ld_M + sizeof ld_X + sizeof ld_K + sizeof ld_t + sizeof ld_x +
                           sizeof ld_x0 + sizeof ld_bu + sizeof ld_bl + sizeof ld_bu0 +
                           sizeof ld_bl0 + sizeof ld_u + sizeof s_qp +
                           sizeof s_work + sizeof s_eye + sizeof s_sense);
}
