/* 2-DOF plant FMU: eq. (51)-(52), classical RK4 with `substeps` substeps per doStep and the
 * inputs held over the step. With disturbance.paper the Section 5 torque
 * [a sin(w t), a sgn(sin(w t))] is applied inside the integrator and every substep is split at
 * its jumps t = m pi / w, as plants/two_link.py does (same operations, same order). */
#include <math.h>
#include <stdlib.h>

#include "config.h"
#include "glue.h"

#define S_Q1 (m->st[0])
#define S_Q2 (m->st[1])
#define S_V1 (m->st[2])
#define S_V2 (m->st[3])
#define S_TAU1 (m->st[4]) /* the last applied torque, for the ddq output */
#define S_TAU2 (m->st[5])
#define S_CMD1 (m->st[6]) /* the built-in controller's command at the current time */
#define S_CMD2 (m->st[7])

typedef struct { double a, b, d, g1, g2; } Consts;

static Consts consts(const ModelInstance *m) {
    const double m1 = m->r[VR_M1], m2 = m->r[VR_M2], rc1 = m->r[VR_RC1], rc2 = m->r[VR_RC2], r1 = m->r[VR_R1];
    const double g = m->r[VR_G];
    Consts c;
    c.a = m1 * (rc1 * rc1) + m2 * ((r1 * r1) + (rc2 * rc2));
    c.b = m2 * r1 * rc2;
    c.d = m2 * (rc2 * rc2);
    c.g1 = (m1 * rc1 + m2 * r1) * g;
    c.g2 = m2 * rc2 * g;
    return c;
}

static void rhs(const Consts *k, double q1, double q2, double v1, double v2, double t1, double t2, double *a1,
                double *a2) {
    const double c2 = cos(q2), s2 = sin(q2);
    const double m11 = k->a + 2.0 * k->b * c2;
    const double m12 = k->d + k->b * c2;
    const double m22 = k->d;
    const double c0 = k->b * s2;
    const double g2 = k->g2 * cos(q1 + q2);
    const double r1 = t1 + c0 * v2 * (2.0 * v1 + v2) - k->g1 * cos(q1) - g2;
    const double r2 = t2 - c0 * v1 * v1 - g2;
    const double det = m11 * m22 - m12 * m12;
    *a1 = (m22 * r1 - m12 * r2) / det;
    *a2 = (m11 * r2 - m12 * r1) / det;
}

static void dist(const ModelInstance *m, double t, double tref, double *d1, double *d2) {
    if (!m->bv[BX_DIST_PAPER]) {
        *d1 = *d2 = 0.0;
        return;
    }
    const double A = m->r[VR_DISTURBANCE_AMPLITUDE], w = m->r[VR_DISTURBANCE_OMEGA];
    *d1 = A * sin(w * t + 0.0) + 0.0;
    const double x = sin(w * tref);
    *d2 = A * ((x > 0) - (x < 0));
}

/* PD + gravity compensation, as nsomo_cosim.blocks.PDGravityController (same operation order) */
static void command(ModelInstance *m, const Consts *k) {
    if (!m->bv[BX_CTRL_ENABLED]) {
        S_CMD1 = S_CMD2 = 0.0;
        return;
    }
    const double A = m->r[VR_TRAJ_A], w = m->r[VR_TRAJ_W], t = m->time;
    const double arg = w * t + 0.0;
    const double qd = A * sin(arg) + 0.0, dqd = A * w * cos(arg);
    const double g2 = k->g2 * cos(S_Q1 + S_Q2);
    const double g1 = k->g1 * cos(S_Q1) + g2;
    S_CMD1 = g1 + m->r[VR_KP + 0] * (qd - S_Q1) + m->r[VR_KD + 0] * (dqd - S_V1);
    S_CMD2 = g2 + m->r[VR_KP + 1] * (qd - S_Q2) + m->r[VR_KD + 1] * (dqd - S_V2);
}

/* p = M(q) dq and beta = g(q) - C^T(q, dq) dq of eq. (52), from the constants k = {a, b, d, g1, g2} of consts()
 * (nsomo_cosim.robot_model.TwoLinkArm.terms: the same operations in the same order) */
void plant2dof_terms(const double *k, double q1, double q2, double v1, double v2, double *p, double *beta) {
    const double c2 = cos(q2);
    const double m11 = k[0] + 2.0 * k[1] * c2, m12 = k[2] + k[1] * c2;
    const double c0 = k[1] * sin(q2);
    const double g2 = k[4] * cos(q1 + q2);
    p[0] = m11 * v1 + m12 * v2;
    p[1] = m12 * v1 + k[2] * v2;
    beta[0] = k[3] * cos(q1) + g2;
    beta[1] = g2 - (-c0 * v1 * (v1 + v2));
}

static void outputs(ModelInstance *m) {
    const Consts k = consts(m);
    const double q1 = S_Q1, q2 = S_Q2, v1 = S_V1, v2 = S_V2;
    const double kk[5] = {k.a, k.b, k.d, k.g1, k.g2};
    double d1, d2, a1, a2;
    dist(m, m->time, m->time, &d1, &d2);
    rhs(&k, q1, q2, v1, v2, S_TAU1 + d1, S_TAU2 + d2, &a1, &a2);
    m->r[VR_Q + 0] = q1;
    m->r[VR_Q + 1] = q2;
    m->r[VR_DQ + 0] = v1;
    m->r[VR_DQ + 1] = v2;
    m->r[VR_DDQ + 0] = a1;
    m->r[VR_DDQ + 1] = a2;
    plant2dof_terms(kk, q1, q2, v1, v2, m->r + VR_P, m->r + VR_BETA);
    m->r[VR_TAU_EXT + 0] = d1;
    m->r[VR_TAU_EXT + 1] = d2;
    command(m, &k);
    m->r[VR_TAU_CMD + 0] = S_CMD1;
    m->r[VR_TAU_CMD + 1] = S_CMD2;
}

void model_reset(ModelInstance *m) { (void)m; }

fmi2Status model_exit_init(ModelInstance *m) {
    S_Q1 = m->r[VR_Q0 + 0];
    S_Q2 = m->r[VR_Q0 + 1];
    S_V1 = m->r[VR_DQ0 + 0];
    S_V2 = m->r[VR_DQ0 + 1];
    S_TAU1 = S_TAU2 = 0.0;
    outputs(m);
    return fmi2OK;
}

fmi2Status model_update_outputs(ModelInstance *m) {
    (void)m; /* no direct feedthrough: outputs are set at initialisation and after each step */
    return fmi2OK;
}

static int cmp(const void *a, const void *b) {
    const double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

fmi2Status model_do_step(ModelInstance *m, double t, double h) {
    const double tau1 = (S_CMD1 + m->r[VR_TAU + 0]) + m->r[VR_TAU_EXT_IN + 0];
    const double tau2 = (S_CMD2 + m->r[VR_TAU + 1]) + m->r[VR_TAU_EXT_IN + 1];
    if (!isfinite(tau1) || !isfinite(tau2)) {
        glue_log(m, fmi2Error, "logStatusError", "input tau or tau_ext_in is NaN or infinite at t = %g", t);
        return fmi2Error;
    }
    const int ns = m->iv[IX_SUBSTEPS];
    const double t_end = t + h;
    /* the substep grid (numpy.linspace) plus the disturbance's jumps in (t, t_end) */
    int cap = ns + 1 + 64, n = 0;
    double *grid = (double *)malloc(sizeof(double) * cap);
    if (!grid) return fmi2Error;
    const double step = (t_end - t) / ns;
    for (int i = 0; i < ns; ++i) grid[n++] = i * step + t;
    grid[n++] = t_end;
    if (m->bv[BX_DIST_PAPER]) {
        const double period = PI_ / m->r[VR_DISTURBANCE_OMEGA];
        for (double mm = floor(t / period) + 1; mm * period < t_end && n < cap; mm += 1)
            if (mm * period > t) grid[n++] = mm * period;
    }
    qsort(grid, n, sizeof(double), cmp);
    const Consts k = consts(m);
    double q1 = S_Q1, q2 = S_Q2, v1 = S_V1, v2 = S_V2;
    for (int i = 0; i + 1 < n; ++i) {
        const double a = grid[i], b = grid[i + 1];
        if (b == a) continue; /* duplicates of a set */
        const double dt = b - a;
        if (dt <= 1e-15) continue;
        const double mid = 0.5 * (a + b);
        double d0a, d0b, dma, dmb, d1a, d1b;
        dist(m, a, mid, &d0a, &d0b);
        dist(m, mid, mid, &dma, &dmb);
        dist(m, b, mid, &d1a, &d1b);
        const double e0a = tau1 + d0a, e0b = tau2 + d0b, ema = tau1 + dma, emb = tau2 + dmb;
        const double e1a = tau1 + d1a, e1b = tau2 + d1b;
        const double hd = 0.5 * dt;
        double a1, a2, b1, b2, c1, c2, dd1, dd2;
        rhs(&k, q1, q2, v1, v2, e0a, e0b, &a1, &a2);
        rhs(&k, q1 + hd * v1, q2 + hd * v2, v1 + hd * a1, v2 + hd * a2, ema, emb, &b1, &b2);
        rhs(&k, q1 + hd * (v1 + hd * a1), q2 + hd * (v2 + hd * a2), v1 + hd * b1, v2 + hd * b2, ema, emb, &c1, &c2);
        const double w1 = v1 + hd * b1, w2 = v2 + hd * b2;
        rhs(&k, q1 + dt * w1, q2 + dt * w2, v1 + dt * c1, v2 + dt * c2, e1a, e1b, &dd1, &dd2);
        const double s6 = dt / 6.0;
        const double nq1 = q1 + s6 * (v1 + 2 * (v1 + hd * a1) + 2 * w1 + (v1 + dt * c1));
        const double nq2 = q2 + s6 * (v2 + 2 * (v2 + hd * a2) + 2 * w2 + (v2 + dt * c2));
        v1 = v1 + s6 * (a1 + 2 * b1 + 2 * c1 + dd1);
        v2 = v2 + s6 * (a2 + 2 * b2 + 2 * c2 + dd2);
        q1 = nq1;
        q2 = nq2;
    }
    free(grid);
    if (!isfinite(q1) || !isfinite(q2) || !isfinite(v1) || !isfinite(v2)) {
        glue_log(m, fmi2Error, "logStatusError", "the state diverged at t = %g", t_end);
        return fmi2Error;
    }
    S_Q1 = q1;
    S_Q2 = q2;
    S_V1 = v1;
    S_V2 = v2;
    S_TAU1 = tau1;
    S_TAU2 = tau2;
    m->time = t_end; /* for the outputs; the glue sets it again */
    outputs(m);
    return fmi2OK;
}
