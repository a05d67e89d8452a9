/* The observer FMU: GM (eq. 14), SOMO (eq. 15), NSOMO (eqs. 17-18) of the external joint
 * torque, with the TVDT threshold (eqs. 44-46), detection (eq. 49) and isolation (eq. 50).
 * The number of joints NJ and the variable table come from the generated variables.h. */
#ifndef NSOMO_OBSERVER_CONFIG_H
#define NSOMO_OBSERVER_CONFIG_H

#define MODEL_NAME "nsomo_observer"

/* The observer, discretisation and quadrature numbers (OBS_*, DISC_*, QUAD_*), the quadrature weights, the
 * discretisations each observer accepts and the gain layout of the whole-log runs are generated into variables.h
 * from the observer table (nsomo_cosim.observer_params.OBSERVER_TABLE), with the variable table. */

/* model-internal state slots read outside model.c (the bench harness): NSOMO implicit/exact iteration counts of the
 * last output, over all joints and the most on one joint */
#define ST_INDEX_ITER_SUM (4 * NJ + 2)
#define ST_INDEX_ITER_MAX (4 * NJ + 3)

/* NSOMO exact: the NRL's tabulated reaching-time function per joint (nsomo_cosim.reaching_laws.NRLTable), kept in
 * the instance outside the FMU state (it follows from the parameters, and carries those it was built for) */
#define NRL_TAB_M 96 /* as NRL_TABLE_INTERVALS and NRL_TABLE_DEGREE there */
#define NRL_TAB_P 12
typedef struct {
    double key[4]; /* mu, alpha, beta, k2 it was built for (all 0: not built) */
    double mu, alpha, beta, k2, r, y_lo, y_hi, w, C_top;
    double c[NRL_TAB_M][NRL_TAB_P + 1]; /* I on interval j in powers of x in [-1, 1] */
    double lo[NRL_TAB_M], hi[NRL_TAB_M], dlo[NRL_TAB_M], dhi[NRL_TAB_M]; /* I and dI/dy at its ends */
} NrlTable;
/* NSOMO implicit: per joint a table of the root ln|e+| against ln|p~| for one step h, a first guess within 1e-7
 * (cubic Hermite on NRL_GUESS_N nodes), built once a step has repeated NRL_GUESS_AFTER times; C only (the Python
 * copy starts from its warm start or the bracket, the same roots to round-off) */
#define NRL_GUESS_N 1024
#define NRL_GUESS_AFTER 3
typedef struct {
    double key[6]; /* h, k, mu, alpha, beta, k2 it was built for (h = 0: not built) */
    double x0, inv_dx, dx;
    double z[NRL_GUESS_N], dz[NRL_GUESS_N]; /* the root and d ln|e+| / d ln|p~| at x0 + j dx */
} NrlGuess;
#define MODEL_EXTRA NrlTable nrl[NJ]; NrlGuess guess[NJ]; double guess_h; int guess_seen;

#define N_THETA 5 /* regressor W = [|ddq|, dq^2, |q|, exp(-gamma dq^2), sgn|dq|], eq. (44) */

#endif
