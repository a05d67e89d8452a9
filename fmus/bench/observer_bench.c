/* The observer update alone (no FMI call): model_update_outputs + model_do_step of observer/model.c on a
 * ModelInstance, NJ joints. Prints one line per observer (GM, SOMO, NSOMO):
 * "<observer> <ns per step of repeat 1> ... <ns per step of repeat 5> <last output>".
 * Built and run by `nsomo-cosim bench`. */
#include <stdio.h>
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

int main(int argc, char **argv) {
    long steps = argc > 1 ? atol(argv[1]) : 2000000;
    static ModelInstance m;
    for (int obs = 1; obs <= 3; ++obs) {
        memset(&m, 0, sizeof m);
        for (int i = 0; i < N_REAL; ++i) m.r[i] = REAL_VARS[i].start;
        m.iv[IX_OBSERVER] = obs;
        double ns[5];
        for (int rep = 0; rep < 5; ++rep) {
            double t0 = now();
            for (long k = 0; k < steps; ++k) {
                for (int i = 0; i < NJ; ++i) {
                    m.r[VR_P + i] = 1e-3 * (double)((k + i) % 97);
                    m.r[VR_TAU + i] = 0.5;
                    m.r[VR_BETA + i] = 0.2;
                }
                model_update_outputs(&m);
                model_do_step(&m, 0.0, 1e-3);
            }
            ns[rep] = (now() - t0) / steps * 1e9;
        }
        printf("%s %.2f %.2f %.2f %.2f %.2f %.6g\n", obs == 1 ? "GM" : (obs == 2 ? "SOMO" : "NSOMO"), ns[0], ns[1],
               ns[2], ns[3], ns[4], m.r[VR_TAU_EXT]);
    }
    return 0;
}
