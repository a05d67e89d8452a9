/* The observer FMU: GM (eq. 14), SOMO (eq. 15), NSOMO (eqs. 17-18) of the external joint
 * torque, with the TVDT threshold (eqs. 44-46), detection (eq. 49) and isolation (eq. 50).
 * The number of joints NJ and the variable table come from the generated variables.h. */
#ifndef NSOMO_OBSERVER_CONFIG_H
#define NSOMO_OBSERVER_CONFIG_H

#define MODEL_NAME "nsomo_observer"

#define OBS_GM 1
#define OBS_SOMO 2
#define OBS_NSOMO 3

/* the parameter 'discretization' */
#define DISC_EULER 0
#define DISC_IMPLICIT 1
#define DISC_EXACT 2
#define DISC_TUSTIN 3

/* the parameter 'quadrature': how tau, beta, rho enter the momentum over a step */
#define QUAD_RECTANGLE 0
#define QUAD_HELD_TORQUE 1 /* tau held, beta and rho trapezoidal */
#define QUAD_TRAPEZOID 2

/* model-internal state slots read outside model.c (the bench harness): NSOMO implicit/exact iteration counts of the
 * last output, over all joints and the most on one joint */
#define ST_INDEX_ITER_SUM (4 * NJ + 2)
#define ST_INDEX_ITER_MAX (4 * NJ + 3)

#define N_THETA 5 /* regressor W = [|ddq|, dq^2, |q|, exp(-gamma dq^2), sgn|dq|], eq. (44) */

#endif
