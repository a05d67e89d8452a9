/* The model of a Modelica class (fmus/modelica/NsomoCosim.mo) as FMI 2.0 co-simulation: explicit Euler at the
 * communication step of the CasADi function (der(x), y) = f(t, x, u, p) that nsomo_cosim.modelica generates
 * from the class through pymoca.
 *
 *   outputs at t_k:  y_k = g(t_k, x_k, u_k, p)
 *   doStep(t_k, h):  x_{k+1} = x_k + h f(t_k, x_k, u_k, p)
 *
 * A state listed in MO_X_FROM_U starts, at the first evaluation, at the input it names (the observers'
 * p_hat_0 = p_0, as the hand-written observer FMU and the Python observers do); the others start at 0. */
#include <math.h>
#include <string.h>

#include "config.h"
#include "glue.h"

#define ST_X(i) (m->st[(i)])
#define ST_XD(i) (m->st[NX + (i)])
#define ST_INITIALISED (m->st[2 * NX])

static casadi_int iw[MO_SZ_IW > 0 ? MO_SZ_IW : 1];
static casadi_real w[MO_SZ_W > 0 ? MO_SZ_W : 1];

void model_reset(ModelInstance *m) { (void)m; }

fmi2Status model_exit_init(ModelInstance *m) {
    (void)m;
    return fmi2OK;
}

fmi2Status model_update_outputs(ModelInstance *m) {
    double u[NU > 0 ? NU : 1], p[NP > 0 ? NP : 1], y[NY > 0 ? NY : 1], x[NX > 0 ? NX : 1], t = m->time;
    for (int i = 0; i < NU; ++i) {
        u[i] = m->r[MO_VR_U[i]];
        if (!isfinite(u[i])) {
            glue_log(m, fmi2Error, "logStatusError", "input %s is NaN or infinite", REAL_VARS[MO_VR_U[i]].name);
            return fmi2Error;
        }
    }
    for (int i = 0; i < NP; ++i) p[i] = MO_VR_P[i] >= 0 ? m->r[MO_VR_P[i]] : MO_P_FIXED[i];
    for (int i = 0; i < NX; ++i) x[i] = ST_INITIALISED ? ST_X(i) : (MO_X_FROM_U[i] >= 0 ? u[MO_X_FROM_U[i]] : 0.0);
    const casadi_real *arg[MO_SZ_ARG > 4 ? MO_SZ_ARG : 4] = {&t, x, u, p};
    casadi_real xd[NX > 0 ? NX : 1];
    casadi_real *res[MO_SZ_RES > 2 ? MO_SZ_RES : 2] = {xd, y};
    if (MO_RHS(arg, res, iw, w, 0) != 0) {
        glue_log(m, fmi2Error, "logStatusError", "the model's function failed");
        return fmi2Error;
    }
    for (int i = 0; i < NY; ++i) {
        if (!isfinite(y[i])) {
            glue_log(m, fmi2Error, "logStatusError", "output %s is not finite", REAL_VARS[MO_VR_Y[i]].name);
            return fmi2Error;
        }
        m->r[MO_VR_Y[i]] = y[i];
    }
    for (int i = 0; i < NX; ++i) {
        ST_XD(i) = xd[i];
        if (!ST_INITIALISED) ST_X(i) = x[i];
    }
    return fmi2OK;
}

fmi2Status model_do_step(ModelInstance *m, double t, double h) {
    (void)t;
    ST_INITIALISED = 1.0;
    for (int i = 0; i < NX; ++i) {
        ST_X(i) = ST_X(i) + h * ST_XD(i);
        if (MO_VR_X[i] >= 0) m->r[MO_VR_X[i]] = ST_X(i);
    }
    return fmi2OK;
}
