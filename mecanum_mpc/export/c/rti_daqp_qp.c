/*
 * mm_rti_qp.c -- the RTI's QP condensed and solved by DAQP (see mm_rti.c, which calls it):
 * a port of RTICondensing (controllers/nmpc/rti_condensing.py: relinearize, vectors,
 * shift_x0, primal, inequality_duals, active_set), over the index tables of mm_rti_cond.h;
 * its structured LDP and DAQP are in mm_rti_ldp.c. Internal to the library (mm_rti_qp.h);
 * not part of the API.
 */
#include <math.h>
#include <string.h>

#include "mm_rti.h"
#include "mm_rti_cond.h"
#include "mm_rti_qp.h"

#define NX MM_RTI_N_STATES
#define NW MM_RTI_N_W
#define NM MM_RTI_N_ROWS
#define HOR MM_RTI_HORIZON

/* ---- the condensing (nmpc/rti_condensing.py, RTICondensing) --------------------------- */

#define C_MD (C_NV + C_NGEN) /* DAQP's constraints: the simple bounds, then the general rows */
#define C_INF 1e30           /* OSQP's and DAQP's infinity */
#define C_NGEN1 (C_NGEN > 0 ? C_NGEN : 1)
#define C_NBD1 (C_NBD > 0 ? C_NBD : 1)

static double cd_inv_d[(HOR + 1) * NX], cd_inv_coef[C_NBD1];
static double cd_astep[HOR * NX * NX], cd_bstep[HOR * NX * C_NUS];
static double cd_T[C_NXS * C_NDYN], cd_PT[C_NXS * C_NDYN], cd_Hd[C_NDYN * C_NDYN];
static int cd_ptw[C_NXS];
#if C_CROSS
#error "the structured LDP needs a QP without state-input cost terms (the export checks it)"
#endif
static double cd_c[C_NXS], cd_phi[C_NXS * NX];
/* shared with mm_rti_ldp.c (mm_rti_qp.h): H's coupled block, G, f, the bounds, x0 maps */
double mm_rti_cd_hdd[C_NDYN * C_NDYN], mm_rti_cd_G[C_NGEN1 * C_NV], mm_rti_cd_f[C_NV];
double mm_rti_cd_bu[C_MD], mm_rti_cd_bl[C_MD], mm_rti_cd_fx0[C_NV * NX];
double mm_rti_cd_gx0[C_NGEN1 * NX], mm_rti_cd_x[C_NV], mm_rti_cd_lam[C_MD];
static double cd_f0[C_NV], cd_bu0[C_MD], cd_bl0[C_MD], cd_c0[C_NXS], cd_gc[C_NGEN1];
static double cd_gxv[C_GX_NNZ > 0 ? C_GX_NNZ : 1];
static double cd_lam_y[C_MD];
double mm_rti_cd_dw[NW], mm_rti_cd_y[NM];

/* a_nz at a pattern position, the padded zero where the pattern has no entry (pos -1) */
#define AV(a, pos) ((pos) < 0 ? 0.0 : (a)[(pos)])
/* the node of T row i: its columns stop at node * C_NUS (T is block lower triangular) */
#define NODE(i) ((i) / NX)

static double clip_up(double v) { return v < C_INF ? v : C_INF; }
static double clip_low(double v) { return v > -C_INF ? v : -C_INF; }

/* RTICondensing.relinearize: T, H, G, the simple bounds' coefficients, Phi and the x0 maps
 * from A's values. -1: a zero diagonal or a simple bound's coefficient <= 0. */
int mm_rti_cd_relinearize(const double *a)
{
    int i, j, k, r, c, e;
    for (i = 0; i < (HOR + 1) * NX; ++i) {
        double d = AV(a, C_POS_D[i]);
        if (d == 0.0) return -1;
        cd_inv_d[i] = 1.0 / d;
    }
    for (i = 0; i < C_NBD; ++i) {
        double v = AV(a, C_B_POS[i]);
        if (!(v > 0.0)) return -1;
        cd_inv_coef[i] = 1.0 / v;
    }
    for (k = 0; k < HOR; ++k)
        for (r = 0; r < NX; ++r) {
            double s = cd_inv_d[(k + 1) * NX + r];
            for (j = 0; j < NX; ++j)
                cd_astep[(k * NX + r) * NX + j] = -AV(a, C_POS_A[(k * NX + r) * NX + j]) * s;
            for (j = 0; j < C_NUS; ++j)
                cd_bstep[(k * NX + r) * C_NUS + j] = -AV(a, C_POS_B[(k * NX + r) * C_NUS + j]) * s;
        }
    /* T_{k+1} = A'_k T_k + B'_k in block column k (T_0 = 0) */
    memset(cd_T, 0, sizeof cd_T);
    for (k = 0; k < HOR; ++k)
        for (r = 0; r < NX; ++r) {
            double *out = cd_T + ((k + 1) * NX + r) * C_NDYN;
            const double *arow = cd_astep + (k * NX + r) * NX;
            for (j = 0; j < NX; ++j) {
                const double aj = arow[j], *in = cd_T + (k * NX + j) * C_NDYN;
                for (c = 0; c < k * C_NUS; ++c) out[c] += aj * in[c];
            }
            for (c = 0; c < C_NUS; ++c) out[k * C_NUS + c] = cd_bstep[(k * NX + r) * C_NUS + c];
        }
    /* PT = P_xx T; row i of PT stops at column cd_ptw[i] (T's rows do, by node) */
    memset(cd_PT, 0, sizeof cd_PT);
    for (i = 0; i < C_NXS; ++i) {
        cd_ptw[i] = 0;
        for (e = C_PXX_PTR[i]; e < C_PXX_PTR[i + 1]; ++e) {
            const double v = C_PXX_VAL[e], *in = cd_T + C_PXX_COL[e] * C_NDYN;
            double *out = cd_PT + i * C_NDYN;
            const int width = NODE(C_PXX_COL[e]) * C_NUS;
            for (c = 0; c < width; ++c) out[c] += v * in[c];
            if (width > cd_ptw[i]) cd_ptw[i] = width;
        }
    }
    /* T' P_xx T, its upper triangle (it is symmetric), then mirrored */
    memset(cd_Hd, 0, sizeof cd_Hd);
    for (i = 0; i < C_NXS; ++i) {
        const double *t = cd_T + i * C_NDYN, *pt = cd_PT + i * C_NDYN;
        const int width = NODE(i) * C_NUS, ptw = cd_ptw[i];
        for (j = 0; j < width; ++j) {
            const double tj = t[j];
            double *h = cd_Hd + j * C_NDYN;
            if (tj == 0.0) continue;
            for (c = j; c < ptw; ++c) h[c] += tj * pt[c];
        }
    }
    for (j = 0; j < C_NDYN; ++j)
        for (c = j + 1; c < C_NDYN; ++c) cd_Hd[c * C_NDYN + j] = cd_Hd[j * C_NDYN + c];
    /* H's coupled block H_DD = P_DD + T' P_xx T, then (H + H')/2; H is P's diagonal on the
     * slacks (mm_rti_ldp.c reads it from C_PSS) */
    memset(mm_rti_cd_hdd, 0, sizeof mm_rti_cd_hdd);
    for (e = 0; e < C_PDD_NNZ; ++e) mm_rti_cd_hdd[C_PDD_FLAT[e]] = C_PDD_VAL[e];
    for (j = 0; j < C_NDYN * C_NDYN; ++j) mm_rti_cd_hdd[j] += cd_Hd[j];
    for (i = 0; i < C_NDYN; ++i)
        for (j = i + 1; j < C_NDYN; ++j) {
            double s = (mm_rti_cd_hdd[i * C_NDYN + j] + mm_rti_cd_hdd[j * C_NDYN + i]) * 0.5;
            mm_rti_cd_hdd[i * C_NDYN + j] = mm_rti_cd_hdd[j * C_NDYN + i] = s;
        }
    /* G = A_gx T + A_gv */
    memset(mm_rti_cd_G, 0, sizeof mm_rti_cd_G);
    for (r = 0; r < C_NGEN; ++r)
        for (e = C_GX_PTR[r]; e < C_GX_PTR[r + 1]; ++e) {
            const double v = a[C_GX_POS[e]], *in = cd_T + C_GX_COL[e] * C_NDYN;
            const int width = C_GX_NODE[e] * C_NUS;
            double *out = mm_rti_cd_G + r * C_NV;
            for (c = 0; c < width; ++c) out[C_V_DYN[c]] += v * in[c];
        }
    for (e = 0; e < C_GV_NNZ; ++e) mm_rti_cd_G[C_GV_FLAT[e]] += a[C_GV_POS[e]];
    /* Phi = dc/dx0 (the free response of the initial rows' x0 map), f's and G's x0 maps */
    memset(cd_phi, 0, sizeof cd_phi);
    for (i = 0; i < C_NX0R; ++i)
        for (j = 0; j < NX; ++j)
            cd_phi[C_X0_COMP[i] * NX + j] = C_X0_E[i * NX + j] * cd_inv_d[C_X0_COMP[i]];
    for (k = 0; k < HOR; ++k)
        for (r = 0; r < NX; ++r)
            for (c = 0; c < NX; ++c) {
                double s = 0.0;
                for (j = 0; j < NX; ++j) s += cd_astep[(k * NX + r) * NX + j] * cd_phi[(k * NX + j) * NX + c];
                cd_phi[((k + 1) * NX + r) * NX + c] = s;
            }
    memset(mm_rti_cd_fx0, 0, sizeof mm_rti_cd_fx0);
    for (i = 0; i < C_NXS; ++i)
        for (c = 0; c < C_NDYN; ++c) {
            const double v = cd_PT[i * C_NDYN + c];
            if (v == 0.0) continue;
            for (j = 0; j < NX; ++j) mm_rti_cd_fx0[C_V_DYN[c] * NX + j] += v * cd_phi[i * NX + j];
        }
    for (i = 0; i < C_NV; ++i)
        for (e = C_PVX_PTR[i]; e < C_PVX_PTR[i + 1]; ++e)
            for (j = 0; j < NX; ++j) mm_rti_cd_fx0[i * NX + j] += C_PVX_VAL[e] * cd_phi[C_PVX_COL[e] * NX + j];
    memset(mm_rti_cd_gx0, 0, sizeof mm_rti_cd_gx0);
    for (r = 0; r < C_NGEN; ++r)
        for (e = C_GX_PTR[r]; e < C_GX_PTR[r + 1]; ++e)
            for (j = 0; j < NX; ++j) mm_rti_cd_gx0[r * NX + j] += a[C_GX_POS[e]] * cd_phi[C_GX_COL[e] * NX + j];
    for (e = 0; e < C_GX_NNZ; ++e) cd_gxv[e] = a[C_GX_POS[e]]; /* A_gx's values, for vectors */
    return 0;
}

/* RTICondensing.vectors: c, f and the bounds of the QP's q, l, u (kept as the feedback's base). */
void mm_rti_cd_vectors(const double *q, const double *lo, const double *hi)
{
    int i, j, k, r, c, e;
    for (i = 0; i < NX; ++i) cd_c[i] = lo[C_EQ_ROWS[i]] * cd_inv_d[i];
    for (k = 0; k < HOR; ++k)
        for (r = 0; r < NX; ++r) {
            double s = 0.0;
            for (j = 0; j < NX; ++j) s += cd_astep[(k * NX + r) * NX + j] * cd_c[k * NX + j];
            i = (k + 1) * NX + r;
            cd_c[i] = s + lo[C_EQ_ROWS[i]] * cd_inv_d[i];
        }
    for (i = 0; i < C_NV; ++i) cd_f0[i] = q[C_V_COLS[i]];
    for (c = 0; c < C_NDYN; ++c) {
        double s = 0.0, t = 0.0;
        for (i = 0; i < C_NXS; ++i) {
            s += cd_T[i * C_NDYN + c] * q[C_X_FLAT[i]];
            t += cd_PT[i * C_NDYN + c] * cd_c[i];
        }
        cd_f0[C_V_DYN[c]] += s;
        cd_f0[C_V_DYN[c]] += t;
    }
    for (i = 0; i < C_NV; ++i)
        for (e = C_PVX_PTR[i]; e < C_PVX_PTR[i + 1]; ++e) cd_f0[i] += C_PVX_VAL[e] * cd_c[C_PVX_COL[e]];
    for (r = 0; r < C_NGEN; ++r) {
        double s = 0.0;
        for (e = C_GX_PTR[r]; e < C_GX_PTR[r + 1]; ++e) s += cd_gxv[e] * cd_c[C_GX_COL[e]];
        cd_gc[r] = s;
        cd_bu0[C_NV + r] = clip_up(hi[C_G_ROW[r]] - s);
        cd_bl0[C_NV + r] = clip_low(lo[C_G_ROW[r]] - s);
    }
    for (i = 0; i < C_NV; ++i) { cd_bu0[i] = C_INF; cd_bl0[i] = -C_INF; }
    for (i = 0; i < C_NBD; ++i) {
        cd_bu0[C_B_IDX[i]] = clip_up(hi[C_B_ROW[i]] * cd_inv_coef[i]);
        cd_bl0[C_B_IDX[i]] = clip_low(lo[C_B_ROW[i]] * cd_inv_coef[i]);
    }
    memcpy(cd_c0, cd_c, sizeof cd_c);
    memcpy(mm_rti_cd_f, cd_f0, sizeof mm_rti_cd_f);
    memcpy(mm_rti_cd_bu, cd_bu0, sizeof mm_rti_cd_bu);
    memcpy(mm_rti_cd_bl, cd_bl0, sizeof mm_rti_cd_bl);
}

/* RTICondensing.shift_x0: the last vectors with x0 moved by dx (the feedback phase). */
void mm_rti_cd_shift_x0(const double *dx)
{
    int i, j, r;
    for (i = 0; i < C_NV; ++i) {
        double s = 0.0;
        for (j = 0; j < NX; ++j) s += mm_rti_cd_fx0[i * NX + j] * dx[j];
        mm_rti_cd_f[i] = cd_f0[i] + s;
    }
    for (r = 0; r < C_NGEN; ++r) {
        double s = 0.0;
        for (j = 0; j < NX; ++j) s += mm_rti_cd_gx0[r * NX + j] * dx[j];
        mm_rti_cd_bu[C_NV + r] = clip_up(cd_bu0[C_NV + r] - s);
        mm_rti_cd_bl[C_NV + r] = clip_low(cd_bl0[C_NV + r] - s);
    }
    for (i = 0; i < C_NXS; ++i) {
        double s = 0.0;
        for (j = 0; j < NX; ++j) s += cd_phi[i * NX + j] * dx[j];
        cd_c[i] = cd_c0[i] + s;
    }
}

/* RTICondensing.primal and .inequality_duals: the QP's step dw and duals y of DAQP's x, lam. */
void mm_rti_cd_primal_duals(void)
{
    int i, c;
    for (i = 0; i < C_NXS; ++i) {
        double s = 0.0;
        const int width = NODE(i) * C_NUS;
        for (c = 0; c < width; ++c) s += cd_T[i * C_NDYN + c] * mm_rti_cd_x[C_V_DYN[c]];
        mm_rti_cd_dw[C_X_FLAT[i]] = s + cd_c[i];
    }
    for (i = 0; i < C_NV; ++i) mm_rti_cd_dw[C_V_COLS[i]] = mm_rti_cd_x[i];
    memset(mm_rti_cd_y, 0, sizeof mm_rti_cd_y);
    for (i = 0; i < C_NBD; ++i) mm_rti_cd_y[C_B_ROW[i]] = mm_rti_cd_lam[C_B_IDX[i]] * cd_inv_coef[i];
    for (i = 0; i < C_NGEN; ++i) mm_rti_cd_y[C_G_ROW[i]] = mm_rti_cd_lam[C_NV + i];
}

/* RTICondensing.active_set: DAQP's sense of the QP's duals y. */
void mm_rti_cd_active_set(const double *y, int *sense)
{
    int i;
    for (i = 0; i < C_MD; ++i) cd_lam_y[i] = 0.0;
    for (i = 0; i < C_NBD; ++i) cd_lam_y[C_B_IDX[i]] = y[C_B_ROW[i]];
    for (i = 0; i < C_NGEN; ++i) cd_lam_y[C_NV + i] = y[C_G_ROW[i]];
    for (i = 0; i < C_MD; ++i) sense[i] = cd_lam_y[i] < 0.0 ? 3 : (cd_lam_y[i] > 0.0 ? 1 : 0);
}

unsigned long mm_rti_cd_static_bytes(void)
{
    return (unsigned long)(sizeof cd_inv_d + sizeof cd_inv_coef + sizeof cd_astep +
                           sizeof cd_bstep + sizeof cd_T + sizeof cd_PT + sizeof cd_Hd + sizeof cd_ptw +
                           sizeof cd_c + sizeof cd_phi + sizeof mm_rti_cd_fx0 +
                           sizeof mm_rti_cd_gx0 + sizeof mm_rti_cd_hdd + sizeof mm_rti_cd_G +
                           sizeof mm_rti_cd_f + sizeof mm_rti_cd_bu + sizeof mm_rti_cd_bl +
                           sizeof cd_f0 + sizeof cd_bu0 + sizeof cd_bl0 + sizeof cd_c0 +
                           sizeof cd_gc + sizeof cd_gxv + sizeof mm_rti_cd_x +
                           sizeof mm_rti_cd_lam + sizeof mm_rti_cd_dw + sizeof mm_rti_cd_y +
                           sizeof cd_lam_y);
}
