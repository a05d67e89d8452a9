/* The paper's 2-DOF arm (eqs. 51-52) as a plant FMU: RK4 with substeps inside doStep,
 * inputs held over the step; optional built-in Section 5 disturbance integrated exactly. */
#ifndef NSOMO_PLANT2DOF_CONFIG_H
#define NSOMO_PLANT2DOF_CONFIG_H

#define MODEL_NAME "nsomo_plant2dof"
#define NJ 2
#define PI_ 3.14159265358979323846

#endif
