/* The observer update alone (no FMI call): model_update_outputs + model_do_step of observer/model.c on a
 * ModelInstance, NJ joints, for every observer and discretisation. Prints one line per pair:
 * "<observer> <discretization> <input> <ns/step, repeat 1> ... <repeat 5> <max ns/step> <mean iterations per joint>
 *  <most iterations on one joint> <last output>".
 * "NSOMO floor" is the explicit NSOMO's arithmetic alone on plain arrays (the NRL, eq. 18, and the momentum
 * update, with the gains' constants hoisted: no FMI instance, input check, detection or state slots), on the same
 * inputs: the floor the FMU's update is measured against.
 * Inputs: "typical" (a 97-sample sawtooth of the momentum, 1e-3 N.m.s steps) and, for the implicit and exact NSOMO, "wide"
 * (momentum errors log-uniform over 1e-12 .. 1e3 N.m.s, random signs: every regime of the root finder).
 * Built and run by `nsomo-cosim bench`. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "config.h"
#include "glue.h"

void glue_log(ModelInstance *m, fmi2Status status, const char *category, const char *fmt, ...) {
    (void)m; (void)status; (void)category; (void)fmt;
}

static double now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + 1e-9 * ts.tv_nsec;
}

#define N_WIDE 4096
static double wide[N_WIDE];

static void run(int obs, int disc, const char *oname, const char *dname, int use_wide, long steps) {
    static ModelInstance m;
    memset(&m, 0, sizeof m);
    for (int i = 0; i < N_REAL; ++i) m.r[i] = REAL_VARS[i].start;
    m.iv[IX_OBSERVER] = obs;
    m.iv[IX_DISCRETIZATION] = disc;
    if (model_exit_init(&m) != fmi2OK) exit(1); /* as the FMU's initialisation ends */
    double ns[5], worst = 0.0, iters = 0.0, most = 0.0;
    const double h = 1e-3;
    for (int rep = 0; rep < 5; ++rep) {
        double t0 = now(), tk = t0;
        for (long k = 0; k < steps; ++k) {
            for (int i = 0; i < NJ; ++i) {
                /* the wide input sets p so that p - p^ is the drawn error (p^ as it stands) */
                m.r[VR_P + i] = use_wide ? m.r[VR_P_HAT + i] + wide[(k * NJ + i) % N_WIDE] : 1e-3 * (double)((k + i) % 97);
                m.r[VR_TAU + i] = 0.5;
                m.r[VR_BETA + i] = 0.2;
            }
            model_update_outputs(&m);
            model_do_step(&m, 0.0, h);
            if (rep == 4) {
                iters += m.st[ST_INDEX_ITER_SUM];
                if (m.st[ST_INDEX_ITER_MAX] > most) most = m.st[ST_INDEX_ITER_MAX];
                if ((k & 1023) == 1023) { /* the slowest block of 1024 steps */
                    const double t1 = now();
                    if ((t1 - tk) / 1024 > worst) worst = (t1 - tk) / 1024;
                    tk = t1;
                }
            }
        }
        ns[rep] = (now() - t0) / steps * 1e9;
    }
    printf("%s %s %s %.2f %.2f %.2f %.2f %.2f %.2f %.3f %.0f %.6g\n", oname, dname, use_wide ? "wide" : "typical",
           ns[0], ns[1], ns[2], ns[3], ns[4], worst * 1e9, iters / ((double)steps * NJ), most, m.r[VR_TAU_EXT]);
}

static void run_floor(long steps) {
    double k[NJ], mu[NJ], omu[NJ], nal[NJ], be[NJ], k2[NJ], phat[NJ], rho[NJ], out[NJ] = {0.0};
    double p[NJ], tau[NJ], beta[NJ];
    for (int i = 0; i < NJ; ++i) {
        k[i] = REAL_VARS[VR_NSOMO_K + i].start;
        mu[i] = REAL_VARS[VR_NSOMO_MU + i].start;
        omu[i] = 1.0 - mu[i];
        nal[i] = -REAL_VARS[VR_NSOMO_ALPHA + i].start;
        be[i] = REAL_VARS[VR_NSOMO_BETA + i].start;
        k2[i] = REAL_VARS[VR_NSOMO_K2 + i].start;
        phat[i] = 0.0;
        rho[i] = 0.0;
    }
    double ns[5];
    const double h = 1e-3;
    for (int rep = 0; rep < 5; ++rep) {
        const double t0 = now();
        for (long s = 0; s < steps; ++s) {
            for (int i = 0; i < NJ; ++i) {
                p[i] = 1e-3 * (double)((s + i) % 97);
                tau[i] = 0.5;
                beta[i] = 0.2;
            }
            for (int i = 0; i < NJ; ++i) {
                const double pt = p[i] - phat[i], a = fabs(pt);
                const double g = k[i] / (mu[i] + omu[i] * exp(nal[i] * a));
                const double ab = a > 0.0 ? exp(be[i] * log(a)) : 1.0;
                const double u = g * (a / ab + k2[i] * (a * ab)) * ((pt > 0) - (pt < 0));
                out[i] = u;
                phat[i] += h * (tau[i] - beta[i] + u - rho[i]);
            }
        }
        ns[rep] = (now() - t0) / steps * 1e9;
    }
    printf("NSOMO floor typical %.2f %.2f %.2f %.2f %.2f %.2f 0.000 0 %.6g\n", ns[0], ns[1], ns[2], ns[3], ns[4], 0.0,
           out[0]);
}

int main(int argc, char **argv) {
    long steps = argc > 1 ? atol(argv[1]) : 2000000;
    unsigned long long s = 88172645463325252ull; /* xorshift64 */
    for (int j = 0; j < N_WIDE; ++j) {
        s ^= s << 13; s ^= s >> 7; s ^= s << 17;
        const double u = (double)(s >> 11) / 9007199254740992.0;
        wide[j] = ((s & 1) ? 1.0 : -1.0) * pow(10.0, -12.0 + 15.0 * u);
    }
    run(OBS_GM, DISC_EULER, "GM", "euler", 0, steps);
    run(OBS_GM, DISC_EXACT, "GM", "exact", 0, steps);
    run(OBS_GM, DISC_TUSTIN, "GM", "tustin", 0, steps);
    run(OBS_SOMO, DISC_EULER, "SOMO", "euler", 0, steps);
    run(OBS_SOMO, DISC_IMPLICIT, "SOMO", "implicit", 0, steps);
    run_floor(steps);
    run(OBS_NSOMO, DISC_EULER, "NSOMO", "euler", 0, steps);
    run_floor(steps);
    run(OBS_NSOMO, DISC_IMPLICIT, "NSOMO", "implicit", 0, steps);
    run(OBS_NSOMO, DISC_IMPLICIT, "NSOMO", "implicit", 1, steps);
    run(OBS_NSOMO, DISC_EXACT, "NSOMO", "exact", 0, steps);
    run(OBS_NSOMO, DISC_EXACT, "NSOMO", "exact", 1, steps);
    return 0;
}
