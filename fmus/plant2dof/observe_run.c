/* The paper's Section 5 measurement chain and observers over a recorded 2-DOF run, for one noise member of a
 * batch, in one pass: nsomo_cosim.blocks.Sensor (q, dq and tau plus noise times its bound, quantised where a
 * resolution is set), nsomo_cosim.blocks.ModelTerms (p and beta of the measured state, by the plant's own
 * plant2dof_terms of model.c, with the observer model's constants) and one ObserverBlock per observer instance
 * (the observer FMU's update, through the function pointers of fmus/observer/log_run.c, as the Panda's compiled
 * loop steps it). The same operations in the same order as those blocks, so the same residuals; what it saves
 * is the signals between them. Built into the plant's native library by nsomo_cosim.fmu.native and called
 * through ctypes by nsomo_cosim.fmu.native.observe_2dof.
 *
 * k: {a, b, d, g1, g2} of eq. (52); q, dq, tau: (N, 2), the recorded run (shared by the batch); noise: (N, 3, 2),
 * this member's unit draws (q, dq, tau); bounds and res: (3, 2); h: (N - 1), the steps; instances: n_obs
 * observer instances, fresh; out: n_obs arrays (N, B, 2) one after the other, of which this call writes member b.
 * Returns 0, 1 + k * n_obs + o when observer o refused sample k (its message is in the buffer the caller gave the
 * observer library's native_log_to in this thread), or -1 when out of memory. */
#include <math.h>
#include <stddef.h>
#include <stdlib.h>

#include "config.h"

typedef int (*residual_fn)(void *, const double *, const double *, const double *, const double *, double *);
typedef int (*advance_fn)(void *, double);

static double measure(double x, double e, double bound, double res) {
    const double y = x + e * bound;
    return res > 0 ? nearbyint(y / res) * res : y; /* numpy.round: to nearest, ties to even */
}

long nsomo_2dof_observe(long N, const double *k, const double *q, const double *dq, const double *tau,
                        const double *noise, const double *bounds, const double *res, const double *h, int n_obs,
                        void *const *instances, residual_fn residual, advance_fn advance, long B, long b,
                        double *out) {
    /* the measured torque and the model terms of every sample (N x 6: tau, p, beta), then each observer over
     * them in turn: one observer's code at a time, as the blocks run (interleaving three updates per sample
     * measured 1.6 x slower) */
    double *meas = malloc(sizeof(double) * 6 * (size_t)N);
    if (!meas) return -1;
    for (long i = 0; i < N; ++i) {
        const double *e = noise + 6 * i;
        double *m = meas + 6 * i, qm[2], dqm[2];
        for (int j = 0; j < 2; ++j) {
            qm[j] = measure(q[2 * i + j], e[j], bounds[j], res[j]);
            dqm[j] = measure(dq[2 * i + j], e[2 + j], bounds[2 + j], res[2 + j]);
            m[j] = measure(tau[2 * i + j], e[4 + j], bounds[4 + j], res[4 + j]);
        }
        plant2dof_terms(k, qm[0], qm[1], dqm[0], dqm[1], m + 2, m + 4);
    }
    for (int o = 0; o < n_obs; ++o) {
        double *dst = out + ((long)o * N * B + b) * 2;
        for (long i = 0; i < N; ++i, dst += 2 * B) {
            const double *m = meas + 6 * i;
            if (residual(instances[o], m, m + 2, m + 4, NULL, dst) ||
                (i + 1 < N && advance(instances[o], h[i]))) {
                free(meas);
                return 1 + i * n_obs + o;
            }
        }
    }
    free(meas);
    return 0;
}
