/*
 * mm_rti_qp.h -- internal to the generated RTI on DAQP: the condensing and DAQP's workspace
 * (mm_rti_qp.c) as mm_rti.c calls them. Not part of the API (mm_rti.h).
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

/* DAQPWorkspace: set-up (once, in init), reset_rho, warm_start, solve (DAQP's exit flag, or
 * -100 when DAQP refused the update), the status map, the iteration cap (preparing: the
 * preparation's larger one). */
int mm_rti_qp_setup(void);
void mm_rti_ws_reset(void);
void mm_rti_ws_warm_start(const double *y);
void mm_rti_ws_matrices_changed(void);
int mm_rti_ws_solve(int *iterations);
int mm_rti_map_status(int flag);
void mm_rti_ws_prepare_cap(int preparing);
unsigned long mm_rti_qp_static_bytes(void);

#endif
