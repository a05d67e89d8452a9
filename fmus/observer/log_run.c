/* Whole-log observer runs in compiled code: the FMU's own update (model.c) stepped over a recorded series
 * for a batch of instances, without the FMI calls. Built as a shared library by nsomo_cosim.fmu.native and
 * called through ctypes by nsomo_cosim.observers.run_observer(..., backend="c").
 *
 * Arrays are C-ordered float64: tau, p, beta and out are (N, B, NJ); gains is (B, N_GAIN_ROWS, NJ) with the
 * rows of GAIN_ROW_VRS (generated from the observer table: K, T, Q, k, k2, mu, alpha, beta); h and subs are (N - 1): the step to the next sample and the number of
 * equal sub-steps it is crossed in (1, or more across a gap: the inputs held, p interpolated linearly,
 * as run_observer does in Python). rho, the known internal disturbance, is (N, B, NJ) or NULL (zero).
 *
 * Returns 0, or 1 + the sample index at which the update refused (NaN or inf input, a diverged state, an
 * unstable explicit step) with the model's message in err. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "config.h"
#include "glue.h"

int nsomo_log_joints(void) { return NJ; }

/* An instance from its start values, observer, discretisation, quadrature and residual kind, and its gains
 * (N_GAIN_ROWS rows of NJ: K, T, Q, k, k2, mu, alpha, beta), through the model's own initialisation. */
static fmi2Status init_instance(ModelInstance *m, int observer, int discretization, int quadrature, int full_residual,
                                const double *gains) {
    static const int rows[N_GAIN_ROWS] = GAIN_ROW_VRS;
    memset(m, 0, sizeof *m);
    for (int i = 0; i < N_REAL; ++i) m->r[i] = REAL_VARS[i].start;
    for (int i = 0; i < N_INT; ++i) m->iv[i] = (int)INT_VARS[i].start;
    for (int i = 0; i < N_BOOL; ++i) m->bv[i] = (int)BOOL_VARS[i].start;
    m->iv[IX_OBSERVER] = observer;
    m->iv[IX_DISCRETIZATION] = discretization;
    m->iv[IX_QUADRATURE] = quadrature;
    m->bv[BX_SOMO_FULL] = full_residual;
    for (int g = 0; g < N_GAIN_ROWS; ++g)
        for (int i = 0; i < NJ; ++i) m->r[rows[g] + i] = gains[g * NJ + i];
    return model_exit_init(m);
}

long nsomo_run_log(long N, long B, int observer, int discretization, int quadrature, int full_residual,
                   const double *gains,
                   const double *h, const int *subs, const double *tau, const double *p, const double *beta,
                   const double *rho, double *out, char *err, long errlen) {
    native_log_to(err, errlen);
    ModelInstance *m = malloc(sizeof *m);
    if (!m) {
        snprintf(err, (size_t)errlen, "out of memory");
        return 1;
    }
    for (long b = 0; b < B; ++b) {
        if (init_instance(m, observer, discretization, quadrature, full_residual, gains + b * N_GAIN_ROWS * NJ) != fmi2OK) {
            free(m);
            return 1;
        }
        for (long k = 0; k < N; ++k) {
            const long o = (k * B + b) * NJ;
            for (int i = 0; i < NJ; ++i) {
                m->r[VR_TAU + i] = tau[o + i];
                m->r[VR_P + i] = p[o + i];
                m->r[VR_BETA + i] = beta[o + i];
                m->r[VR_RHO + i] = rho ? rho[o + i] : 0.0;
            }
            if (model_update_outputs(m) != fmi2OK) {
                free(m);
                return k + 1;
            }
            for (int i = 0; i < NJ; ++i) out[o + i] = m->r[VR_TAU_EXT + i];
            if (k + 1 == N) break;
            const int ms = subs[k];
            const double hs = h[k] / ms;
            const long o1 = o + B * NJ;
            for (int s = 1; s < ms; ++s) { /* only across gaps: hold the inputs, interpolate the momentum */
                if (model_do_step(m, 0.0, hs) != fmi2OK) {
                    free(m);
                    return k + 1;
                }
                for (int i = 0; i < NJ; ++i) m->r[VR_P + i] = p[o + i] + ((double)s / ms) * (p[o1 + i] - p[o + i]);
                if (model_update_outputs(m) != fmi2OK) {
                    free(m);
                    return k + 1;
                }
            }
            if (model_do_step(m, 0.0, hs) != fmi2OK) {
                free(m);
                return k + 1;
            }
        }
    }
    free(m);
    return 0;
}

/* One observer instance as an object, for a compiled loop that steps it with a plant (the Panda's loop reads these
 * functions' addresses): created with its gains (N_GAIN_ROWS rows of NJ, as nsomo_run_log takes one instance's),
 * then per sample its residual from the inputs (the FMU's model_update_outputs; rho NULL for none) and the step to the next
 * sample (model_do_step). The model's messages go to err, which must outlive the instance. */
void *nsomo_observer_new(int observer, int discretization, int quadrature, int full_residual, const double *gains,
                         char *err, long errlen) {
    native_log_to(err, errlen);
    ModelInstance *m = malloc(sizeof *m);
    if (!m) {
        snprintf(err, (size_t)errlen, "out of memory");
        return NULL;
    }
    if (init_instance(m, observer, discretization, quadrature, full_residual, gains) != fmi2OK) {
        free(m);
        return NULL;
    }
    return m;
}

int nsomo_observer_residual(void *instance, const double *tau, const double *p, const double *beta, const double *rho,
                            double *out) {
    ModelInstance *m = instance;
    for (int i = 0; i < NJ; ++i) {
        m->r[VR_TAU + i] = tau[i];
        m->r[VR_P + i] = p[i];
        m->r[VR_BETA + i] = beta[i];
        m->r[VR_RHO + i] = rho ? rho[i] : 0.0;
    }
    if (model_update_outputs(m) != fmi2OK) return 1;
    for (int i = 0; i < NJ; ++i) out[i] = m->r[VR_TAU_EXT + i];
    return 0;
}

int nsomo_observer_advance(void *instance, double h) { return model_do_step(instance, 0.0, h) != fmi2OK; }

void nsomo_observer_free(void *instance) { free(instance); }
