/* fmi2_cs.c -- the FMI 2.0 Co-Simulation layer shared by the native test FMUs (model.h).
 *
 * Written for the swap tests of issue 6 (tests/test_swap_fmus.py): FMUs from "another generator"
 * than pythonfmu, a plain C library with no Python in it. The state machine follows the FMI 2.0
 * co-simulation calling sequence: every call outside its allowed states, every unknown value
 * reference, a fixed parameter or an output set at the wrong time, a non-finite value and a step
 * that does not continue from the last communication point return fmi2Error with a logged
 * message; the instance stays usable.
 *
 * Build (done by the test):
 *     gcc -O2 -shared -fPIC -std=c99 -Wall -Wextra -Werror -I<fmpy>/c-code fmi2_cs.c MODEL.c -lm -o MODEL.so
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "model.h"

enum { S_INSTANTIATED = 1, S_INIT = 2, S_STEP_COMPLETE = 4, S_TERMINATED = 8, S_ERROR = 16 };

typedef struct {
    char *name;
    fmi2CallbackLogger logger;
    fmi2ComponentEnvironment env;
    int logging_on, state;
    double start_time, time;
    double *values, *model_state;
} Instance;

static void log_msg(const Instance *c, fmi2Status status, const char *fmt, ...) {
    char buf[512];
    va_list ap;
    if (!c->logger || (status == fmi2OK && !c->logging_on)) return;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    c->logger(c->env, c->name, status, status == fmi2OK ? "logAll" : "logStatusError", "%s", buf);
}

static fmi2Status fail(Instance *c, const char *fn, const char *msg) {
    log_msg(c, fmi2Error, "%s: %s", fn, msg);
    return fmi2Error;
}

static const char *state_name(int s) {
    switch (s) {
    case S_INSTANTIATED: return "Instantiated";
    case S_INIT: return "InitializationMode";
    case S_STEP_COMPLETE: return "StepComplete";
    case S_TERMINATED: return "Terminated";
    default: return "Error";
    }
}

/* The call is allowed in the states of mask; otherwise log and refuse. */
static int allowed(Instance *c, const char *fn, int mask) {
    if (c->state & mask) return 1;
    log_msg(c, fmi2Error, "%s is not allowed in state %s", fn, state_name(c->state));
    return 0;
}

#define INSTANCE(fn)                                                   \
    Instance *c = (Instance *)component;                               \
    if (!c) return fmi2Error;                                          \
    (void)fn

/* ---------------------------------------------------------------------------------------------- */
const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    Instance tmp = {0};
    (void)fmuResourceLocation;
    (void)visible;
    tmp.name = (char *)(instanceName ? instanceName : "?");
    if (functions) {
        tmp.logger = functions->logger;
        tmp.env = functions->componentEnvironment;
    }
    if (fmuType != fmi2CoSimulation) {
        log_msg(&tmp, fmi2Error, "fmi2Instantiate: only co-simulation is supported (fmuType = %d)", (int)fmuType);
        return NULL;
    }
    if (!fmuGUID || strcmp(fmuGUID, MODEL_GUID) != 0) {
        log_msg(&tmp, fmi2Error, "fmi2Instantiate: expected GUID %s, got %s", MODEL_GUID, fmuGUID ? fmuGUID : "NULL");
        return NULL;
    }
    Instance *c = calloc(1, sizeof *c);
    if (!c) return NULL;
    *c = tmp;
    c->name = malloc(strlen(tmp.name) + 1);
    c->values = calloc(MODEL_N_VARIABLES, sizeof(double));
    c->model_state = calloc(MODEL_N_STATES ? MODEL_N_STATES : 1, sizeof(double));
    if (!c->name || !c->values || !c->model_state) {
        free(c->name);
        free(c->values);
        free(c->model_state);
        free(c);
        return NULL;
    }
    strcpy(c->name, tmp.name);
    c->logging_on = loggingOn ? 1 : 0;
    for (size_t i = 0; i < MODEL_N_VARIABLES; ++i) c->values[i] = MODEL_VARIABLES[i].start;
    c->state = S_INSTANTIATED;
    return c;
}

void fmi2FreeInstance(fmi2Component component) {
    Instance *c = (Instance *)component;
    if (!c) return;
    free(c->name);
    free(c->values);
    free(c->model_state);
    free(c);
}

fmi2Status fmi2SetDebugLogging(fmi2Component component, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    INSTANCE("fmi2SetDebugLogging");
    (void)nCategories;
    (void)categories;
    c->logging_on = loggingOn ? 1 : 0;
    return fmi2OK;
}

fmi2Status fmi2SetupExperiment(fmi2Component component, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    INSTANCE("fmi2SetupExperiment");
    (void)toleranceDefined;
    (void)tolerance;
    (void)stopTimeDefined;
    (void)stopTime;
    if (!allowed(c, "fmi2SetupExperiment", S_INSTANTIATED)) return fmi2Error;
    if (!isfinite(startTime)) return fail(c, "fmi2SetupExperiment", "startTime is not a finite number");
    c->start_time = c->time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component component) {
    INSTANCE("fmi2EnterInitializationMode");
    if (!allowed(c, "fmi2EnterInitializationMode", S_INSTANTIATED)) return fmi2Error;
    c->state = S_INIT;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component component) {
    char msg[400] = "";
    INSTANCE("fmi2ExitInitializationMode");
    if (!allowed(c, "fmi2ExitInitializationMode", S_INIT)) return fmi2Error;
    if (model_initialize(c->values, c->model_state, c->start_time, msg, sizeof msg))
        return fail(c, "fmi2ExitInitializationMode", msg); /* still in initialization mode: fix and retry */
    c->time = c->start_time;
    c->state = S_STEP_COMPLETE;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component component) {
    INSTANCE("fmi2Terminate");
    if (!allowed(c, "fmi2Terminate", S_STEP_COMPLETE | S_ERROR)) return fmi2Error;
    c->state = S_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component component) {
    INSTANCE("fmi2Reset");
    for (size_t i = 0; i < MODEL_N_VARIABLES; ++i) c->values[i] = MODEL_VARIABLES[i].start;
    memset(c->model_state, 0, (MODEL_N_STATES ? MODEL_N_STATES : 1) * sizeof(double));
    c->start_time = c->time = 0.0;
    c->state = S_INSTANTIATED;
    return fmi2OK;
}

/* ---------------------------------------------------------------------------------------------- */
static int known_vrs(Instance *c, const char *fn, const fmi2ValueReference vr[], size_t nvr) {
    if (nvr && !vr) {
        fail(c, fn, "vr is NULL");
        return 0;
    }
    for (size_t i = 0; i < nvr; ++i)
        if (vr[i] >= MODEL_N_VARIABLES) {
            log_msg(c, fmi2Error, "%s: unknown value reference %u (this FMU has 0..%u)", fn, (unsigned)vr[i],
                    (unsigned)MODEL_N_VARIABLES - 1);
            return 0;
        }
    return 1;
}

fmi2Status fmi2GetReal(fmi2Component component, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    INSTANCE("fmi2GetReal");
    /* FMI 2.0 allows getting values after fmi2Terminate (the final results) */
    if (!allowed(c, "fmi2GetReal", S_INIT | S_STEP_COMPLETE | S_TERMINATED | S_ERROR)) return fmi2Error;
    if (!known_vrs(c, "fmi2GetReal", vr, nvr)) return fmi2Error;
    if (nvr && !value) return fail(c, "fmi2GetReal", "value is NULL");
    for (size_t i = 0; i < nvr; ++i) value[i] = c->values[vr[i]];
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component component, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    char msg[400];
    INSTANCE("fmi2SetReal");
    if (!allowed(c, "fmi2SetReal", S_INSTANTIATED | S_INIT | S_STEP_COMPLETE)) return fmi2Error;
    if (!known_vrs(c, "fmi2SetReal", vr, nvr)) return fmi2Error;
    if (nvr && !value) return fail(c, "fmi2SetReal", "value is NULL");
    for (size_t i = 0; i < nvr; ++i) { /* check all first: a refused call changes nothing */
        const ModelVariable *v = &MODEL_VARIABLES[vr[i]];
        if (v->causality == C_OUTPUT) {
            snprintf(msg, sizeof msg, "%s is an output: it cannot be set", v->name);
            return fail(c, "fmi2SetReal", msg);
        }
        if (v->variability == V_FIXED && c->state == S_STEP_COMPLETE) {
            snprintf(msg, sizeof msg, "%s is a fixed parameter: it can only be set before "
                     "fmi2ExitInitializationMode (got %g during the simulation)", v->name, value[i]);
            return fail(c, "fmi2SetReal", msg);
        }
        if (!isfinite(value[i])) {
            snprintf(msg, sizeof msg, "%s = %g is not a finite number", v->name, value[i]);
            return fail(c, "fmi2SetReal", msg);
        }
        if (model_check_value(vr[i], value[i], msg, sizeof msg)) return fail(c, "fmi2SetReal", msg);
    }
    for (size_t i = 0; i < nvr; ++i) c->values[vr[i]] = value[i];
    return fmi2OK;
}

#define NO_SUCH_TYPE(fn, T, qual)                                                                         \
    fmi2Status fn(fmi2Component component, const fmi2ValueReference vr[], size_t nvr, qual T value[]) {  \
        INSTANCE(#fn);                                                                                     \
        (void)value;                                                                                       \
        if (nvr == 0) return fmi2OK;                                                                       \
        log_msg(c, fmi2Error, "%s: unknown value reference %u (this FMU has Real variables only)", #fn,    \
                (unsigned)(vr ? vr[0] : 0));                                                               \
        return fmi2Error;                                                                                  \
    }
NO_SUCH_TYPE(fmi2GetInteger, fmi2Integer, )
NO_SUCH_TYPE(fmi2GetBoolean, fmi2Boolean, )
NO_SUCH_TYPE(fmi2GetString, fmi2String, )
NO_SUCH_TYPE(fmi2SetInteger, fmi2Integer, const)
NO_SUCH_TYPE(fmi2SetBoolean, fmi2Boolean, const)
NO_SUCH_TYPE(fmi2SetString, fmi2String, const)

/* ---------------------------------------------------------------------------------------------- */
fmi2Status fmi2DoStep(fmi2Component component, fmi2Real t, fmi2Real h, fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    char msg[400] = "";
    INSTANCE("fmi2DoStep");
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!allowed(c, "fmi2DoStep", S_STEP_COMPLETE)) return fmi2Error;
    if (!isfinite(h) || h <= 0.0) {
        snprintf(msg, sizeof msg, "communicationStepSize = %g: expected a finite number > 0", h);
        return fail(c, "fmi2DoStep", msg);
    }
    if (!isfinite(t) || fabs(t - c->time) > 1e-9 * fmax(1.0, fabs(t))) {
        snprintf(msg, sizeof msg, "currentCommunicationPoint = %.17g: expected the last communication point %.17g",
                 t, c->time);
        return fail(c, "fmi2DoStep", msg);
    }
    if (model_do_step(c->values, c->model_state, c->start_time, t, h, msg, sizeof msg)) {
        c->state = S_ERROR;
        return fail(c, "fmi2DoStep", msg);
    }
    c->time = t + h;
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component component) {
    INSTANCE("fmi2CancelStep");
    return fail(c, "fmi2CancelStep", "fmi2DoStep never returns fmi2Pending here");
}

/* ---------------------------------------------------------------------------------------------- */
#define NOT_SUPPORTED(fn, ...)                                                                      \
    fmi2Status fn(fmi2Component component, __VA_ARGS__) {                                           \
        INSTANCE(#fn);                                                                              \
        return fail(c, #fn, "not supported by this FMU (see the capability flags in modelDescription.xml)"); \
    }
NOT_SUPPORTED(fmi2GetFMUstate, fmi2FMUstate *s)
NOT_SUPPORTED(fmi2SetFMUstate, fmi2FMUstate s)
NOT_SUPPORTED(fmi2FreeFMUstate, fmi2FMUstate *s)
NOT_SUPPORTED(fmi2SerializedFMUstateSize, fmi2FMUstate s, size_t *n)
NOT_SUPPORTED(fmi2SerializeFMUstate, fmi2FMUstate s, fmi2Byte b[], size_t n)
NOT_SUPPORTED(fmi2DeSerializeFMUstate, const fmi2Byte b[], size_t n, fmi2FMUstate *s)
NOT_SUPPORTED(fmi2GetDirectionalDerivative, const fmi2ValueReference u[], size_t nu, const fmi2ValueReference z[],
              size_t nz, const fmi2Real dv[], fmi2Real dz[])
NOT_SUPPORTED(fmi2SetRealInputDerivatives, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer order[],
              const fmi2Real value[])
NOT_SUPPORTED(fmi2GetRealOutputDerivatives, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer order[],
              fmi2Real value[])
NOT_SUPPORTED(fmi2GetStatus, const fmi2StatusKind s, fmi2Status *value)
NOT_SUPPORTED(fmi2GetIntegerStatus, const fmi2StatusKind s, fmi2Integer *value)
NOT_SUPPORTED(fmi2GetStringStatus, const fmi2StatusKind s, fmi2String *value)

fmi2Status fmi2GetRealStatus(fmi2Component component, const fmi2StatusKind s, fmi2Real *value) {
    INSTANCE("fmi2GetRealStatus");
    if (s == fmi2LastSuccessfulTime && value) {
        *value = c->time;
        return fmi2OK;
    }
    return fail(c, "fmi2GetRealStatus", "only fmi2LastSuccessfulTime is provided");
}

fmi2Status fmi2GetBooleanStatus(fmi2Component component, const fmi2StatusKind s, fmi2Boolean *value) {
    INSTANCE("fmi2GetBooleanStatus");
    if (s == fmi2Terminated && value) {
        *value = fmi2False;
        return fmi2OK;
    }
    return fail(c, "fmi2GetBooleanStatus", "only fmi2Terminated is provided");
}
