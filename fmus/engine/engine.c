/* A compiled fixed-step co-simulation engine for FMI 2.0 co-simulation FMUs: a system of instances,
 * parameter values and Real connections, stepped with libcosim's fixed-step algorithm (Jacobi) on an
 * integer-nanosecond clock, without any Python per step. Built as a shared library by
 * nsomo_cosim.fmu.engine and called through ctypes (nsomo_cosim.fmu.engine.run_system).
 *
 * Per step k (t_k = (t0_ns + k h_ns) / 1e9):
 *   every instance: fmi2SetReal of its connected inputs (values taken after step k-1), fmi2DoStep(t_k, t_{k+1} - t_k);
 *   then every recorded output and every connection source is read (fmi2GetReal), as libcosim reads
 *   outputs after the step and applies inputs before the next one.
 * Initialisation: instantiate, setup experiment, parameters (start values), enter initialisation, one
 * transfer of the connections, exit initialisation, the sources read again for the first step.
 *
 * Returns 0, or the 1-based index of the step that failed (steps + 1 for setup) with a message in err. */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

typedef struct {
    void *lib;
    fmi2InstantiateTYPE *instantiate;
    fmi2SetupExperimentTYPE *setup;
    fmi2EnterInitializationModeTYPE *enter_init;
    fmi2ExitInitializationModeTYPE *exit_init;
    fmi2SetRealTYPE *set_real;
    fmi2SetIntegerTYPE *set_integer;
    fmi2SetBooleanTYPE *set_boolean;
    fmi2GetRealTYPE *get_real;
    fmi2DoStepTYPE *do_step;
    fmi2TerminateTYPE *terminate;
    fmi2FreeInstanceTYPE *free_instance;
} Fmu;

static char *msg_buf;
static long msg_len;

static void say(const char *fmt, ...) {
    if (!msg_buf || msg_len <= 0 || msg_buf[0]) return; /* keep the first message */
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg_buf, (size_t)msg_len, fmt, ap);
    va_end(ap);
}

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                   fmi2String message, ...) {
    (void)env; (void)category;
    if (status < fmi2Error) return;
    char text[400];
    va_list ap;
    va_start(ap, message);
    vsnprintf(text, sizeof text, message, ap);
    va_end(ap);
    say("%s: %s", name ? name : "?", text);
}

static void *alloc(size_t n, size_t size) { return calloc(n, size); }

#define SYM(field, name)                                                     \
    do {                                                                     \
        *(void **)(&f->field) = dlsym(f->lib, name);                         \
        if (!f->field) {                                                     \
            say("%s does not export %s", path, name);                        \
            return 1;                                                        \
        }                                                                    \
    } while (0)

static int open_fmu(Fmu *f, const char *path) {
    f->lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!f->lib) {
        say("cannot load %s: %s", path, dlerror());
        return 1;
    }
    SYM(instantiate, "fmi2Instantiate");
    SYM(setup, "fmi2SetupExperiment");
    SYM(enter_init, "fmi2EnterInitializationMode");
    SYM(exit_init, "fmi2ExitInitializationMode");
    SYM(set_real, "fmi2SetReal");
    SYM(set_integer, "fmi2SetInteger");
    SYM(set_boolean, "fmi2SetBoolean");
    SYM(get_real, "fmi2GetReal");
    SYM(do_step, "fmi2DoStep");
    SYM(terminate, "fmi2Terminate");
    SYM(free_instance, "fmi2FreeInstance");
    return 0;
}

/* connection values flow src -> buffer -> dst; the buffer holds the last value read */
static int transfer_read(const Fmu *fmus, const int *inst_fmu, fmi2Component *c, int n_conn, const int *src,
                         const unsigned *src_vr, double *buf) {
    for (int i = 0; i < n_conn; ++i) {
        const fmi2ValueReference vr = src_vr[i];
        if (fmus[inst_fmu[src[i]]].get_real(c[src[i]], &vr, 1, &buf[i]) > fmi2Warning) return 1;
    }
    return 0;
}

static int transfer_write(const Fmu *fmus, const int *inst_fmu, fmi2Component *c, int n_conn, const int *dst,
                          const unsigned *dst_vr, const double *buf) {
    for (int i = 0; i < n_conn; ++i) {
        const fmi2ValueReference vr = dst_vr[i];
        if (fmus[inst_fmu[dst[i]]].set_real(c[dst[i]], &vr, 1, &buf[i]) > fmi2Warning) return 1;
    }
    return 0;
}

/* fmi2EnterInitializationMode (which = 0) or fmi2ExitInitializationMode (1) on every instance */
static int each_instance(const Fmu *fmus, const int *inst_fmu, fmi2Component *c, int n_inst, int which) {
    for (int i = 0; i < n_inst; ++i) {
        const Fmu *f = &fmus[inst_fmu[i]];
        if ((which ? f->exit_init(c[i]) : f->enter_init(c[i])) > fmi2Warning) return 1;
    }
    return 0;
}

long nsomo_engine_run(int n_fmus, const char **libs, const char **guids, const char **resources, int n_inst,
                      const int *inst_fmu, const char **inst_names, int n_par, const int *par_inst,
                      const unsigned *par_vr, const int *par_type, const double *par_val, int n_conn,
                      const int *c_src, const unsigned *c_src_vr, const int *c_dst, const unsigned *c_dst_vr,
                      int n_rec, const int *rec_inst, const unsigned *rec_vr, long long t0_ns, long long h_ns,
                      long steps, int record_start, double *out, char *err, long errlen) {
    msg_buf = err;
    msg_len = errlen;
    if (err && errlen > 0) err[0] = '\0';
    const long setup_failed = steps + 1;
    long rc = 0;
    Fmu *fmus = calloc((size_t)n_fmus, sizeof *fmus);
    fmi2Component *c = calloc((size_t)n_inst, sizeof *c);
    double *buf = calloc((size_t)(n_conn > 0 ? n_conn : 1), sizeof *buf);
    const fmi2CallbackFunctions cb = {logger, alloc, free, NULL, NULL};
    if (!fmus || !c || !buf) {
        say("out of memory");
        rc = setup_failed;
        goto done;
    }
    for (int i = 0; i < n_fmus; ++i)
        if (open_fmu(&fmus[i], libs[i])) {
            rc = setup_failed;
            goto done;
        }
    const double t0 = (double)t0_ns / 1e9;
    for (int i = 0; i < n_inst; ++i) {
        const Fmu *f = &fmus[inst_fmu[i]];
        c[i] = f->instantiate(inst_names[i], fmi2CoSimulation, guids[inst_fmu[i]], resources[inst_fmu[i]], &cb,
                              fmi2False, fmi2False);
        if (!c[i] || f->setup(c[i], fmi2False, 0.0, t0, fmi2False, 0.0) > fmi2Warning) {
            say("%s: instantiation failed", inst_names[i]);
            rc = setup_failed;
            goto done;
        }
    }
    for (int i = 0; i < n_par; ++i) {
        const Fmu *f = &fmus[inst_fmu[par_inst[i]]];
        const fmi2ValueReference vr = par_vr[i];
        fmi2Status s;
        if (par_type[i] == 0) {
            s = f->set_real(c[par_inst[i]], &vr, 1, &par_val[i]);
        } else {
            const int v = (int)par_val[i];
            s = par_type[i] == 1 ? f->set_integer(c[par_inst[i]], &vr, 1, &v)
                                 : f->set_boolean(c[par_inst[i]], &vr, 1, &v);
        }
        if (s > fmi2Warning) {
            say("%s: setting parameter (value reference %u) failed", inst_names[par_inst[i]], vr);
            rc = setup_failed;
            goto done;
        }
    }
    /* enter initialisation, transfer once, exit; then the outputs as initialisation left them (a model may
     * compute them only when it exits initialisation) */
    if (each_instance(fmus, inst_fmu, c, n_inst, 0) ||
        transfer_read(fmus, inst_fmu, c, n_conn, c_src, c_src_vr, buf) ||
        transfer_write(fmus, inst_fmu, c, n_conn, c_dst, c_dst_vr, buf) ||
        each_instance(fmus, inst_fmu, c, n_inst, 1) ||
        transfer_read(fmus, inst_fmu, c, n_conn, c_src, c_src_vr, buf)) {
        rc = setup_failed;
        goto done;
    }
    if (record_start) { /* row 0: the outputs at t0, as initialisation left them; then one row after each step */
        for (int r = 0; r < n_rec; ++r) {
            const fmi2ValueReference vr = rec_vr[r];
            if (fmus[inst_fmu[rec_inst[r]]].get_real(c[rec_inst[r]], &vr, 1, &out[r]) > fmi2Warning) {
                rc = setup_failed;
                goto done;
            }
        }
        out += n_rec;
    }
    for (long k = 0; k < steps; ++k) {
        const double tk = (double)(t0_ns + k * h_ns) / 1e9, tk1 = (double)(t0_ns + (k + 1) * h_ns) / 1e9;
        if (transfer_write(fmus, inst_fmu, c, n_conn, c_dst, c_dst_vr, buf)) {
            rc = k + 1;
            goto done;
        }
        for (int i = 0; i < n_inst; ++i)
            if (fmus[inst_fmu[i]].do_step(c[i], tk, tk1 - tk, fmi2True) > fmi2Warning) {
                say("%s: fmi2DoStep failed at t = %.9g s", inst_names[i], tk);
                rc = k + 1;
                goto done;
            }
        for (int r = 0; r < n_rec; ++r) {
            const fmi2ValueReference vr = rec_vr[r];
            if (fmus[inst_fmu[rec_inst[r]]].get_real(c[rec_inst[r]], &vr, 1, &out[k * n_rec + r]) > fmi2Warning) {
                rc = k + 1;
                goto done;
            }
        }
        if (transfer_read(fmus, inst_fmu, c, n_conn, c_src, c_src_vr, buf)) {
            rc = k + 1;
            goto done;
        }
    }
done:
    if (c)
        for (int i = 0; i < n_inst; ++i)
            if (c[i]) {
                fmus[inst_fmu[i]].terminate(c[i]);
                fmus[inst_fmu[i]].free_instance(c[i]);
            }
    if (fmus)
        for (int i = 0; i < n_fmus; ++i)
            if (fmus[i].lib) dlclose(fmus[i].lib);
    free(fmus);
    free(c);
    free(buf);
    if (rc && err && errlen > 0 && !err[0]) say("the FMU call failed (step %ld)", rc);
    return rc;
}
