/* The paper's 2-DOF arm (eqs. 51-52) as a plant FMU: RK4 with substeps inside doStep,
 * inputs held over the step; optional built-in Section 5 disturbance integrated exactly. */
#ifndef NSOMO_PLANT2DOF_CONFIG_H
#define NSOMO_PLANT2DOF_CONFIG_H

#define MODEL_NAME "nsomo_plant2dof"
#define NJ 2
#define PI_ 3.14159265358979323846

/* the model terms p and beta of eq. (52) (model.c), for the native libraries beside the FMU */
void plant2dof_terms(const double *k, double q1, double q2, double v1, double v2, double *p, double *beta);

#endif
