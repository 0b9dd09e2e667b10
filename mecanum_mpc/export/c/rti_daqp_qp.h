/*
 * mm_rti_qp.h -- internal to the generated RTI on DAQP: the condensing (mm_rti_qp.c) and the
 * structured LDP on DAQP's workspace (mm_rti_ldp.c) as mm_rti.c calls them. Not part of the
 * API (mm_rti.h).
 */
#ifndef MM_RTI_QP_H
#define MM_RTI_QP_H

#include "mm_rti_config.h"

/* RTICondensing: T, H, G, Phi and the x0 maps from A's values (-1: a zero diagonal or a
 * simple bound's coefficient <= 0); c, f and the bounds of the QP's q, l, u; the last
 * vectors moved by dx0 (the feedback phase); the QP's step and duals of DAQP's solution. */
int mm_rti_cd_relinearize(const double *a);
void mm_rti_cd_vectors(const double *q, const double *lo, const double *hi);
void mm_rti_cd_shift_x0(const double *dx);
void mm_rti_cd_primal_duals(void);
extern double mm_rti_cd_dw[MM_RTI_N_W];   /* the QP's step of the last solve */
extern double mm_rti_cd_y[MM_RTI_N_ROWS]; /* its duals on the QP's rows (equality rows 0) */
/* The condensing's results mm_rti_ldp.c reads: H's coupled block (C_NDYN^2), G (C_NGEN x
 * C_NV), f, the bounds (C_NV + C_NGEN), the x0 maps of f and of G's bounds (x nx), and the
 * condensed solution and multipliers mm_rti_ldp.c writes. */
extern double mm_rti_cd_hdd[], mm_rti_cd_G[], mm_rti_cd_f[], mm_rti_cd_bu[], mm_rti_cd_bl[];
extern double mm_rti_cd_fx0[], mm_rti_cd_gx0[], mm_rti_cd_x[], mm_rti_cd_lam[];
void mm_rti_cd_active_set(const double *y, int *sense);
unsigned long mm_rti_cd_static_bytes(void);

/* RTILDPWorkspace: set-up (once, in init), the update after mm_rti_cd_vectors (relinearized:
 * the LDP factorised anew), the feedback's shift by dx0 (after mm_rti_cd_shift_x0),
 * reset_rho, warm_start, solve (DAQP's exit flag, or -100 when DAQP refused the update), the
 * status map, the iteration cap (preparing: the preparation's larger one). */
int mm_rti_qp_setup(void);
void mm_rti_ws_update(int relinearized);
void mm_rti_ws_shift_x0(const double *dx);
void mm_rti_ws_reset(void);
void mm_rti_ws_warm_start(const double *y);
int mm_rti_ws_solve(int *iterations);
int mm_rti_map_status(int flag);
void mm_rti_ws_prepare_cap(int preparing);
unsigned long mm_rti_qp_static_bytes(void);

#endif
