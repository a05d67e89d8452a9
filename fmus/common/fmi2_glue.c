/* Shared FMI 2.0 co-simulation glue for the nsomo-cosim FMUs.
 *
 * It owns the FMI state machine, value-reference dispatch with causality and range
 * checks, logging, and FMU state save/restore; the model (model.c) only computes.
 * Every refused call returns fmi2Error, logs a message naming the variable or the
 * call, and (as FMI 2.0 section 2.1.3 requires) puts the instance in its error
 * state, from which only fmi2Reset, fmi2SetFMUstate, fmi2Terminate and
 * fmi2FreeInstance are accepted. A refused value is never stored.
 */
#include <math.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "config.h"
#include "glue.h"

#define VR_INT0 (N_REAL)
#define VR_BOOL0 (N_REAL + N_INT)
#define N_VARS (N_REAL + N_INT + N_BOOL)

static const char *state_name(MachineState s) {
    switch (s) {
    case ST_INSTANTIATED: return "instantiated";
    case ST_INIT: return "initialization mode";
    case ST_STEP: return "step mode";
    case ST_TERMINATED: return "terminated";
    default: return "error";
    }
}

void glue_log(ModelInstance *m, fmi2Status status, const char *category, const char *fmt, ...) {
    if (!m || !m->callbacks || !m->callbacks->logger) return;
    if (status == fmi2OK && !m->loggingOn) return;
    char buf[1024];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    for (char *c = buf; *c; ++c)
        if (*c == '%') *c = ' '; /* the logger treats the message as a format string */
    m->callbacks->logger(m->callbacks->componentEnvironment, m->instanceName, status, category, buf);
}

static fmi2Status fail(ModelInstance *m, const char *fmt, ...) {
    char buf[900];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    glue_log(m, fmi2Error, "logStatusError", "%s", buf);
    m->state = ST_ERROR;
    return fmi2Error;
}

static int vr_in(fmi2ValueReference vr, unsigned lo, unsigned hi) { return vr >= lo && vr < hi; }

static const VarInfo *var_info(fmi2ValueReference vr) {
    if (vr < VR_INT0) return &REAL_VARS[vr];
#if N_INT > 0
    if (vr < VR_BOOL0) return &INT_VARS[vr - VR_INT0];
#endif
#if N_BOOL > 0
    if (vr < N_VARS) return &BOOL_VARS[vr - VR_BOOL0];
#endif
    return NULL;
}

static void set_start_values(ModelInstance *m) {
    for (int i = 0; i < N_REAL; ++i) m->r[i] = REAL_VARS[i].start;
#if N_INT > 0
    for (int i = 0; i < N_INT; ++i) m->iv[i] = (int)INT_VARS[i].start;
#endif
#if N_BOOL > 0
    for (int i = 0; i < N_BOOL; ++i) m->bv[i] = (int)BOOL_VARS[i].start;
#endif
    memset(m->st, 0, sizeof m->st);
    m->dirty = 1;
    model_reset(m);
}

/* the value check of one variable; returns NULL or the reason */
static const char *rule_violation(const VarInfo *v, double x) {
    if (!isfinite(x)) return "is NaN or infinite";
    switch (v->rule) {
    case RULE_POSITIVE: return x > 0 ? NULL : "must be > 0";
    case RULE_OPEN_UNIT: return (x > 0 && x < 1) ? NULL : "must lie in the open interval (0, 1)";
    case RULE_NONNEG: return x >= 0 ? NULL : "must be >= 0";
    case RULE_RANGE: return (x >= v->min && x <= v->max) ? NULL : "is out of its range";
    default: return NULL;
    }
}

/* may this variable be set now? */
static const char *set_refusal(const ModelInstance *m, const VarInfo *v) {
    if (v->causality == CAUS_OUTPUT) return "is an output and cannot be set";
    if (v->causality == CAUS_LOCAL) return "is a local variable and cannot be set";
    if (v->causality == CAUS_PARAMETER && m->state != ST_INSTANTIATED && m->state != ST_INIT)
        return "is a fixed parameter and can only be set before initialization ends";
    if (m->state != ST_INSTANTIATED && m->state != ST_INIT && m->state != ST_STEP)
        return "cannot be set in this state";
    return NULL;
}

#define CHECK_INSTANCE(c)                                                                                   \
    ModelInstance *m = (ModelInstance *)(c);                                                                \
    if (!m) return fmi2Error;

#define REFUSE_IN_ERROR(fn)                                                                                 \
    if (m->state == ST_ERROR) {                                                                             \
        glue_log(m, fmi2Error, "logStatusError", "%s refused: the instance is in its error state (call "     \
                 "fmi2Reset, fmi2SetFMUstate or fmi2FreeInstance)", fn);                                    \
        return fmi2Error;                                                                                   \
    }

/* ---------------------------------------------------------------- common functions */
const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    CHECK_INSTANCE(c);
    (void)nCategories;
    (void)categories;
    m->loggingOn = loggingOn ? 1 : 0;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    (void)fmuResourceLocation;
    (void)visible;
    if (!functions) return NULL;
    ModelInstance tmp;
    memset(&tmp, 0, sizeof tmp);
    tmp.callbacks = functions;
    snprintf(tmp.instanceName, sizeof tmp.instanceName, "%s", instanceName ? instanceName : "?");
    if (!instanceName || !*instanceName) {
        glue_log(&tmp, fmi2Error, "logStatusError", "fmi2Instantiate: missing instance name");
        return NULL;
    }
    if (fmuType != fmi2CoSimulation) {
        glue_log(&tmp, fmi2Error, "logStatusError", "fmi2Instantiate: %s supports co-simulation only",
                 MODEL_NAME);
        return NULL;
    }
    if (!fmuGUID || strcmp(fmuGUID, MODEL_GUID) != 0) {
        glue_log(&tmp, fmi2Error, "logStatusError", "fmi2Instantiate: GUID %s does not match %s",
                 fmuGUID ? fmuGUID : "(null)", MODEL_GUID);
        return NULL;
    }
    ModelInstance *m = (ModelInstance *)calloc(1, sizeof(ModelInstance));
    if (!m) return NULL;
    *m = tmp;
    m->loggingOn = loggingOn ? 1 : 0;
    set_start_values(m);
    m->state = ST_INSTANTIATED;
    return m;
}

void fmi2FreeInstance(fmi2Component c) {
    if (c) free(c);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    CHECK_INSTANCE(c);
    (void)toleranceDefined;
    (void)tolerance;
    (void)stopTimeDefined;
    (void)stopTime;
    REFUSE_IN_ERROR("fmi2SetupExperiment");
    if (m->state != ST_INSTANTIATED) return fail(m, "fmi2SetupExperiment: not allowed in %s", state_name(m->state));
    if (!isfinite(startTime)) return fail(m, "fmi2SetupExperiment: startTime is not finite");
    m->time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    CHECK_INSTANCE(c);
    REFUSE_IN_ERROR("fmi2EnterInitializationMode");
    if (m->state != ST_INSTANTIATED)
        return fail(m, "fmi2EnterInitializationMode: not allowed in %s", state_name(m->state));
    m->state = ST_INIT;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    CHECK_INSTANCE(c);
    REFUSE_IN_ERROR("fmi2ExitInitializationMode");
    if (m->state != ST_INIT)
        return fail(m, "fmi2ExitInitializationMode: not allowed in %s (call fmi2EnterInitializationMode)",
                    state_name(m->state));
    for (fmi2ValueReference vr = 0; vr < N_VARS; ++vr) { /* every parameter, again */
        const VarInfo *v = var_info(vr);
        if (v->causality != CAUS_PARAMETER) continue;
        double x = vr < VR_INT0 ? m->r[vr] : (vr < VR_BOOL0 ? m->iv[vr - VR_INT0] : m->bv[vr - VR_BOOL0]);
        const char *why = rule_violation(v, x);
        if (why) return fail(m, "parameter %s = %g %s", v->name, x, why);
    }
    if (model_exit_init(m) != fmi2OK) {
        m->state = ST_ERROR;
        return fmi2Error;
    }
    m->state = ST_STEP;
    m->dirty = 1;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) {
    CHECK_INSTANCE(c);
    if (m->state != ST_STEP && m->state != ST_INIT && m->state != ST_ERROR)
        return fail(m, "fmi2Terminate: not allowed in %s", state_name(m->state));
    m->state = ST_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c) {
    CHECK_INSTANCE(c);
    double t = 0.0;
    m->time = t;
    set_start_values(m);
    m->state = ST_INSTANTIATED;
    return fmi2OK;
}

/* ---------------------------------------------------------------- get / set */
static fmi2Status ensure_outputs(ModelInstance *m) {
    if (m->dirty && (m->state == ST_STEP || m->state == ST_INIT)) {
        fmi2Status s = model_update_outputs(m);
        if (s != fmi2OK) {
            m->state = ST_ERROR;
            return s;
        }
        m->dirty = 0;
    }
    return fmi2OK;
}

static fmi2Status check_get(ModelInstance *m, const char *fn, const fmi2ValueReference vr[], size_t nvr,
                            fmi2ValueReference lo, fmi2ValueReference hi, const char *type) {
    REFUSE_IN_ERROR(fn);
    if (nvr > 0 && !vr) return fail(m, "%s: value-reference array is NULL", fn);
    for (size_t i = 0; i < nvr; ++i)
        if (!vr_in(vr[i], lo, hi)) return fail(m, "%s: unknown %s value reference %u", fn, type, vr[i]);
    if (m->state == ST_INSTANTIATED) {
        for (size_t i = 0; i < nvr; ++i) {
            const VarInfo *v = var_info(vr[i]);
            if (v->causality == CAUS_OUTPUT || v->causality == CAUS_LOCAL)
                return fail(m, "%s: %s cannot be read before fmi2EnterInitializationMode", fn, v->name);
        }
    }
    return ensure_outputs(m);
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    CHECK_INSTANCE(c);
    fmi2Status s = check_get(m, "fmi2GetReal", vr, nvr, 0, VR_INT0, "Real");
    if (s != fmi2OK) return s;
    for (size_t i = 0; i < nvr; ++i) value[i] = m->r[vr[i]];
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    CHECK_INSTANCE(c);
    fmi2Status s = check_get(m, "fmi2GetInteger", vr, nvr, VR_INT0, VR_BOOL0, "Integer");
    if (s != fmi2OK) return s;
    for (size_t i = 0; i < nvr; ++i) value[i] = m->iv[vr[i] - VR_INT0];
    return fmi2OK;
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    CHECK_INSTANCE(c);
    fmi2Status s = check_get(m, "fmi2GetBoolean", vr, nvr, VR_BOOL0, N_VARS, "Boolean");
    if (s != fmi2OK) return s;
    for (size_t i = 0; i < nvr; ++i) value[i] = m->bv[vr[i] - VR_BOOL0] ? fmi2True : fmi2False;
    return fmi2OK;
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    CHECK_INSTANCE(c);
    (void)vr;
    (void)value;
    REFUSE_IN_ERROR("fmi2GetString");
    if (nvr > 0) return fail(m, "fmi2GetString: this FMU has no String variables");
    return fmi2OK;
}

/* check every value first, then store: a refused call stores nothing */
#define SET_BODY(FN, LO, HI, TYPE, STORE)                                                                   \
    CHECK_INSTANCE(c);                                                                                      \
    REFUSE_IN_ERROR(FN);                                                                                    \
    if (nvr > 0 && (!vr || !value)) return fail(m, "%s: NULL array", FN);                                   \
    for (size_t i = 0; i < nvr; ++i) {                                                                      \
        if (!vr_in(vr[i], (LO), (HI))) return fail(m, "%s: unknown %s value reference %u", FN, TYPE, vr[i]); \
        const VarInfo *v = var_info(vr[i]);                                                                 \
        const char *why = set_refusal(m, v);                                                                \
        if (why) return fail(m, "%s: %s %s (in %s)", FN, v->name, why, state_name(m->state));             \
        why = rule_violation(v, (double)value[i]);                                                          \
        if (why) return fail(m, "%s: %s = %g %s", FN, v->name, (double)value[i], why);                    \
    }                                                                                                       \
    for (size_t i = 0; i < nvr; ++i) { STORE; }                                                             \
    if (nvr > 0) m->dirty = 1;                                                                              \
    return fmi2OK;

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    SET_BODY("fmi2SetReal", 0, VR_INT0, "Real", m->r[vr[i]] = value[i])
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]) {
    SET_BODY("fmi2SetInteger", VR_INT0, VR_BOOL0, "Integer", m->iv[vr[i] - VR_INT0] = value[i])
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[]) {
    SET_BODY("fmi2SetBoolean", VR_BOOL0, N_VARS, "Boolean", m->bv[vr[i] - VR_BOOL0] = value[i] ? 1 : 0)
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    CHECK_INSTANCE(c);
    (void)vr;
    (void)value;
    REFUSE_IN_ERROR("fmi2SetString");
    if (nvr > 0) return fail(m, "fmi2SetString: this FMU has no String variables");
    return fmi2OK;
}

/* ---------------------------------------------------------------- FMU state */
#define STATE_BYTES (offsetof(ModelInstance, callbacks))

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    CHECK_INSTANCE(c);
    REFUSE_IN_ERROR("fmi2GetFMUstate");
    if (!FMUstate) return fail(m, "fmi2GetFMUstate: NULL pointer");
    ModelInstance *s = *FMUstate ? (ModelInstance *)*FMUstate : (ModelInstance *)calloc(1, sizeof(ModelInstance));
    if (!s) return fail(m, "fmi2GetFMUstate: out of memory");
    memcpy(s, m, STATE_BYTES);
    *FMUstate = s;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    CHECK_INSTANCE(c);
    if (!FMUstate) return fail(m, "fmi2SetFMUstate: NULL state");
    memcpy(m, FMUstate, STATE_BYTES);
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    CHECK_INSTANCE(c);
    if (FMUstate && *FMUstate) {
        free(*FMUstate);
        *FMUstate = NULL;
    }
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    CHECK_INSTANCE(c);
    (void)FMUstate;
    (void)size;
    return fail(m, "fmi2SerializedFMUstateSize: canSerializeFMUstate is false");
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte s[], size_t size) {
    CHECK_INSTANCE(c);
    (void)FMUstate;
    (void)s;
    (void)size;
    return fail(m, "fmi2SerializeFMUstate: canSerializeFMUstate is false");
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte s[], size_t size, fmi2FMUstate *FMUstate) {
    CHECK_INSTANCE(c);
    (void)s;
    (void)size;
    (void)FMUstate;
    return fail(m, "fmi2DeSerializeFMUstate: canSerializeFMUstate is false");
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    CHECK_INSTANCE(c);
    (void)vUnknown_ref; (void)nUnknown; (void)vKnown_ref; (void)nKnown; (void)dvKnown; (void)dvUnknown;
    return fail(m, "fmi2GetDirectionalDerivative: providesDirectionalDerivative is false");
}

/* ---------------------------------------------------------------- co-simulation */
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    CHECK_INSTANCE(c);
    (void)vr; (void)nvr; (void)order; (void)value;
    return fail(m, "fmi2SetRealInputDerivatives: canInterpolateInputs is false");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    CHECK_INSTANCE(c);
    (void)vr; (void)nvr; (void)order; (void)value;
    return fail(m, "fmi2GetRealOutputDerivatives: maxOutputDerivativeOrder is 0");
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    CHECK_INSTANCE(c);
    (void)noSetFMUStatePriorToCurrentPoint;
    REFUSE_IN_ERROR("fmi2DoStep");
    if (m->state != ST_STEP)
        return fail(m, "fmi2DoStep: not allowed in %s (initialise first: fmi2EnterInitializationMode, "
                    "fmi2ExitInitializationMode)", state_name(m->state));
    double t = currentCommunicationPoint, h = communicationStepSize;
    if (!isfinite(t) || !isfinite(h) || !(h > 0))
        return fail(m, "fmi2DoStep: communicationStepSize must be finite and > 0 (got %g at t = %g)", h, t);
    if (fabs(t - m->time) > 1e-9 * fmax(1.0, fabs(t)))
        return fail(m, "fmi2DoStep: currentCommunicationPoint %.17g is not the FMU's time %.17g", t, m->time);
    fmi2Status s = ensure_outputs(m);
    if (s != fmi2OK) return s;
    s = model_do_step(m, t, h);
    if (s == fmi2Discard) return s; /* refused without a change of state: the master may retry a smaller step */
    if (s != fmi2OK) {
        m->state = ST_ERROR;
        return s;
    }
    m->time = t + h;
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    CHECK_INSTANCE(c);
    return fail(m, "fmi2CancelStep: doStep is synchronous");
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    if (!c) return fmi2Error;
    if (s == fmi2DoStepStatus && value) {
        *value = fmi2OK;
        return fmi2OK;
    }
    return fmi2Discard;
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    CHECK_INSTANCE(c);
    if (s == fmi2LastSuccessfulTime && value) {
        *value = m->time;
        return fmi2OK;
    }
    return fmi2Discard;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    (void)c; (void)s; (void)value;
    return fmi2Discard;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    if (!c) return fmi2Error;
    if (s == fmi2Terminated && value) {
        *value = fmi2False;
        return fmi2OK;
    }
    return fmi2Discard;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    (void)c; (void)s; (void)value;
    return fmi2Discard;
}

/* ---------------------------------------------------------------- model exchange: not supported */
#define ME_UNSUPPORTED(name) { CHECK_INSTANCE(c); return fail(m, name ": this FMU is co-simulation only"); }
fmi2Status fmi2EnterEventMode(fmi2Component c) ME_UNSUPPORTED("fmi2EnterEventMode")
fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *e) { (void)e; ME_UNSUPPORTED("fmi2NewDiscreteStates") }
fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) ME_UNSUPPORTED("fmi2EnterContinuousTimeMode")
fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean a, fmi2Boolean *b, fmi2Boolean *d) {
    (void)a; (void)b; (void)d; ME_UNSUPPORTED("fmi2CompletedIntegratorStep") }
fmi2Status fmi2SetTime(fmi2Component c, fmi2Real t) { (void)t; ME_UNSUPPORTED("fmi2SetTime") }
fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx) {
    (void)x; (void)nx; ME_UNSUPPORTED("fmi2SetContinuousStates") }
fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real d[], size_t nx) { (void)d; (void)nx; ME_UNSUPPORTED("fmi2GetDerivatives") }
fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real e[], size_t ni) {
    (void)e; (void)ni; ME_UNSUPPORTED("fmi2GetEventIndicators") }
fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    (void)x; (void)nx; ME_UNSUPPORTED("fmi2GetContinuousStates") }
fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    (void)x; (void)nx; ME_UNSUPPORTED("fmi2GetNominalsOfContinuousStates") }
