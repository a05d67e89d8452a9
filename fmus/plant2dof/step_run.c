/* The 2-DOF plant FMU's own integrator (model.c) called per communication step from Python, without the
 * FMI calls: plants/two_link.py's TwoLinkPlant steps a batch of B arms through it (backend "c"), the same RK4,
 * substeps and splitting at the Section 5 disturbance's jumps as the FMU. Built as a shared library by
 * nsomo_cosim.fmu.native and called through ctypes.
 *
 * params: m1 m2 rc1 rc2 r1 g a w (eq. 52 and the disturbance); x (B, 4) = q1 q2 dq1 dq2, in and out; tau (B, 2)
 * held over the step (input tau plus tau_ext_in); out (B, 12) after the step = q dq ddq p beta tau_ext.
 * Returns 0, or 1 + the batch index that failed (non-finite input, diverged state) with the message in err. */
#include <string.h>

#include "config.h"
#include "glue.h"

long nsomo_plant_step(const double *params, int substeps, int dist_paper, long B, double t, double h,
                      const double *tau, double *x, double *out, char *err, long errlen) {
    static const int vr[8] = {VR_M1, VR_M2, VR_RC1, VR_RC2, VR_R1, VR_G, VR_DISTURBANCE_AMPLITUDE,
                              VR_DISTURBANCE_OMEGA};
    static const int outs[6] = {VR_Q, VR_DQ, VR_DDQ, VR_P, VR_BETA, VR_TAU_EXT};
    native_log_to(err, errlen);
    ModelInstance m;
    memset(&m, 0, sizeof m);
    for (int i = 0; i < N_REAL; ++i) m.r[i] = REAL_VARS[i].start;
    for (int i = 0; i < 8; ++i) m.r[vr[i]] = params[i];
    m.iv[IX_SUBSTEPS] = substeps;
    m.bv[BX_DIST_PAPER] = dist_paper;
    m.bv[BX_CTRL_ENABLED] = 0;
    for (long b = 0; b < B; ++b) {
        double *xb = x + 4 * b;
        m.st[0] = xb[0];
        m.st[1] = xb[1];
        m.st[2] = xb[2];
        m.st[3] = xb[3];
        m.st[6] = m.st[7] = 0.0; /* no built-in controller command */
        for (int i = 0; i < NJ; ++i) {
            m.r[VR_TAU + i] = tau[2 * b + i];
            m.r[VR_TAU_EXT_IN + i] = 0.0;
        }
        m.time = t;
        if (model_do_step(&m, t, h) != fmi2OK) return b + 1;
        xb[0] = m.st[0];
        xb[1] = m.st[1];
        xb[2] = m.st[2];
        xb[3] = m.st[3];
        for (int k = 0; k < 6; ++k)
            for (int i = 0; i < NJ; ++i) out[12 * b + 2 * k + i] = m.r[outs[k] + i];
    }
    return 0;
}
