/* fmi2_cs.c -- the FMI 2.0 Co-Simulation layer shared by the native test FMUs (model.h).
 *
 * FMUs from "another generator" than pythonfmu, a plain C library with no Python in it, for the
 * swap tests (tests/integration/test_swap_fmus.py) and the foreign-style FMUs (tests/interop/test_foreign_fmus.py).
 * The state machine follows the FMI 2.0 co-simulation calling sequence: every call outside its
 * allowed states, every unknown value reference or one of another type, a fixed parameter or an
 * output set at the wrong time, a non-finite value and a step that does not continue from the
 * last communication point return fmi2Error with a logged message; the instance stays usable. A
 * model that ends the simulation (model_end_time) makes the step that reaches that time return
 * fmi2Discard, with fmi2Terminated and fmi2LastSuccessfulTime saying so (FMI 2.0, 4.2.3).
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

enum { S_INSTANTIATED = 1, S_INIT = 2, S_STEP_COMPLETE = 4, S_TERMINATED = 8, S_ERROR = 16, S_STEP_FAILED = 32 };
#define M_GET (S_INIT | S_STEP_COMPLETE | S_TERMINATED | S_ERROR | S_STEP_FAILED)

typedef struct {
    char *name;
    fmi2CallbackLogger logger;
    fmi2ComponentEnvironment env;
    int logging_on, state, dirty, terminated;
    double start_time, time;
    double *values, *model_state;
    char (*strings)[MODEL_STRING_LEN];
} Instance;

/* The defaults of model.h's optional functions. */
__attribute__((weak)) void model_calculate(double *values, char (*strings)[MODEL_STRING_LEN], double *state) {
    (void)values;
    (void)strings;
    (void)state;
}

__attribute__((weak)) double model_end_time(const double *values, const double *state, double start_time) {
    (void)values;
    (void)state;
    (void)start_time;
    return INFINITY;
}

static void start_values(Instance *c) {
    for (size_t i = 0; i < MODEL_N_VARIABLES; ++i) {
        c->values[i] = MODEL_VARIABLES[i].start;
        c->strings[i][0] = 0;
        if (MODEL_VARIABLES[i].start_string)
            snprintf(c->strings[i], MODEL_STRING_LEN, "%s", MODEL_VARIABLES[i].start_string);
    }
    c->dirty = 1;
}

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
    case S_STEP_FAILED: return "StepFailed";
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
    c->strings = calloc(MODEL_N_VARIABLES, sizeof *c->strings);
    if (!c->name || !c->values || !c->model_state || !c->strings) {
        free(c->name);
        free(c->values);
        free(c->model_state);
        free(c->strings);
        free(c);
        return NULL;
    }
    strcpy(c->name, tmp.name);
    c->logging_on = loggingOn ? 1 : 0;
    start_values(c);
    c->state = S_INSTANTIATED;
    return c;
}

void fmi2FreeInstance(fmi2Component component) {
    Instance *c = (Instance *)component;
    if (!c) return;
    free(c->name);
    free(c->values);
    free(c->model_state);
    free(c->strings);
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
    c->dirty = 1;
    c->state = S_STEP_COMPLETE;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component component) {
    INSTANCE("fmi2Terminate");
    if (!allowed(c, "fmi2Terminate", S_STEP_COMPLETE | S_ERROR | S_STEP_FAILED)) return fmi2Error;
    c->state = S_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component component) {
    INSTANCE("fmi2Reset");
    start_values(c);
    memset(c->model_state, 0, (MODEL_N_STATES ? MODEL_N_STATES : 1) * sizeof(double));
    c->start_time = c->time = 0.0;
    c->terminated = 0;
    c->state = S_INSTANTIATED;
    return fmi2OK;
}

/* ---------------------------------------------------------------------------------------------- */
static const char *const TYPE_NAMES[] = {"Real", "Integer", "Boolean", "String"};

/* Every vr is known and of the type the function handles. */
static int known_vrs(Instance *c, const char *fn, const fmi2ValueReference vr[], size_t nvr, VariableType type) {
    if (nvr && !vr) {
        fail(c, fn, "vr is NULL");
        return 0;
    }
    for (size_t i = 0; i < nvr; ++i) {
        if (vr[i] >= MODEL_N_VARIABLES) {
            log_msg(c, fmi2Error, "%s: unknown value reference %u (this FMU has 0..%u)", fn, (unsigned)vr[i],
                    (unsigned)MODEL_N_VARIABLES - 1);
            return 0;
        }
        if (MODEL_VARIABLES[vr[i]].type != type) {
            log_msg(c, fmi2Error, "%s: value reference %u (%s) is a %s variable", fn, (unsigned)vr[i],
                    MODEL_VARIABLES[vr[i]].name, TYPE_NAMES[MODEL_VARIABLES[vr[i]].type]);
            return 0;
        }
    }
    return 1;
}

/* The outputs as of the inputs last set (the model computes them on demand). */
static void calculate(Instance *c) {
    if (c->dirty) {
        model_calculate(c->values, c->strings, c->model_state);
        c->dirty = 0;
    }
}

static fmi2Status get_values(Instance *c, const char *fn, const fmi2ValueReference vr[], size_t nvr, VariableType type,
                             void *value) {
    /* FMI 2.0 allows getting values after fmi2Terminate (the final results) and after a failed step */
    if (!allowed(c, fn, M_GET)) return fmi2Error;
    if (!known_vrs(c, fn, vr, nvr, type)) return fmi2Error;
    if (nvr && !value) return fail(c, fn, "value is NULL");
    calculate(c);
    for (size_t i = 0; i < nvr; ++i) {
        const double v = c->values[vr[i]];
        switch (type) {
        case T_REAL: ((fmi2Real *)value)[i] = v; break;
        case T_INTEGER: ((fmi2Integer *)value)[i] = (fmi2Integer)v; break;
        case T_BOOLEAN: ((fmi2Boolean *)value)[i] = v != 0.0 ? fmi2True : fmi2False; break;
        case T_STRING: ((fmi2String *)value)[i] = c->strings[vr[i]]; break;
        }
    }
    return fmi2OK;
}

/* May variable vr be set now to value (a number; text for a String)? */
static int settable(Instance *c, const char *fn, fmi2ValueReference vr, double value, const char *text) {
    char msg[400];
    const ModelVariable *v = &MODEL_VARIABLES[vr];
    if (v->causality == C_OUTPUT && !(v->initial_exact && (c->state & (S_INSTANTIATED | S_INIT)))) {
        snprintf(msg, sizeof msg, v->initial_exact ? "%s is an output with initial=\"exact\": it can only be set "
                 "before fmi2ExitInitializationMode" : "%s is an output: it cannot be set", v->name);
        fail(c, fn, msg);
        return 0;
    }
    if (v->variability == V_FIXED && c->state == S_STEP_COMPLETE) {
        snprintf(msg, sizeof msg, "%s is a fixed parameter: it can only be set before "
                 "fmi2ExitInitializationMode (got %g during the simulation)", v->name, value);
        fail(c, fn, msg);
        return 0;
    }
    if (text) {
        if (strlen(text) >= MODEL_STRING_LEN) {
            snprintf(msg, sizeof msg, "%s: a text of %zu bytes, expected fewer than %d", v->name, strlen(text),
                     MODEL_STRING_LEN);
            fail(c, fn, msg);
            return 0;
        }
        return 1;
    }
    if (!isfinite(value)) {
        snprintf(msg, sizeof msg, "%s = %g is not a finite number", v->name, value);
        fail(c, fn, msg);
        return 0;
    }
    if (model_check_value(vr, value, msg, sizeof msg)) {
        fail(c, fn, msg);
        return 0;
    }
    return 1;
}

static fmi2Status set_values(Instance *c, const char *fn, const fmi2ValueReference vr[], size_t nvr, VariableType type,
                             const void *value) {
    if (!allowed(c, fn, S_INSTANTIATED | S_INIT | S_STEP_COMPLETE)) return fmi2Error;
    if (!known_vrs(c, fn, vr, nvr, type)) return fmi2Error;
    if (nvr && !value) return fail(c, fn, "value is NULL");
    for (size_t i = 0; i < nvr; ++i) { /* check all first: a refused call changes nothing */
        double v = 0.0;
        const char *text = NULL;
        switch (type) {
        case T_REAL: v = ((const fmi2Real *)value)[i]; break;
        case T_INTEGER: v = ((const fmi2Integer *)value)[i]; break;
        case T_BOOLEAN: v = ((const fmi2Boolean *)value)[i] ? 1.0 : 0.0; break;
        case T_STRING:
            text = ((const fmi2String *)value)[i];
            if (!text) return fail(c, fn, "a String value is NULL");
            break;
        }
        if (!settable(c, fn, vr[i], v, text)) return fmi2Error;
    }
    for (size_t i = 0; i < nvr; ++i) {
        switch (type) {
        case T_REAL: c->values[vr[i]] = ((const fmi2Real *)value)[i]; break;
        case T_INTEGER: c->values[vr[i]] = ((const fmi2Integer *)value)[i]; break;
        case T_BOOLEAN: c->values[vr[i]] = ((const fmi2Boolean *)value)[i] ? 1.0 : 0.0; break;
        case T_STRING: snprintf(c->strings[vr[i]], MODEL_STRING_LEN, "%s", ((const fmi2String *)value)[i]); break;
        }
    }
    c->dirty = 1;
    return fmi2OK;
}

#define VALUE_FUNCTIONS(Name, T, TYPE)                                                                          \
    fmi2Status fmi2Get##Name(fmi2Component component, const fmi2ValueReference vr[], size_t nvr, T value[]) {       \
        INSTANCE("fmi2Get" #Name);                                                                            \
        return get_values(c, "fmi2Get" #Name, vr, nvr, TYPE, value);                                          \
    }                                                                                                          \
    fmi2Status fmi2Set##Name(fmi2Component component, const fmi2ValueReference vr[], size_t nvr, const T value[]) { \
        INSTANCE("fmi2Set" #Name);                                                                            \
        return set_values(c, "fmi2Set" #Name, vr, nvr, TYPE, value);                                          \
    }
VALUE_FUNCTIONS(Real, fmi2Real, T_REAL)
VALUE_FUNCTIONS(Integer, fmi2Integer, T_INTEGER)
VALUE_FUNCTIONS(Boolean, fmi2Boolean, T_BOOLEAN)
VALUE_FUNCTIONS(String, fmi2String, T_STRING)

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
    const double end = model_end_time(c->values, c->model_state, c->start_time);
    const int ends = t + h >= end - 1e-9 * fmax(1.0, fabs(end));
    if (ends) h = fmax(0.0, end - t); /* the step stops where the model ends the simulation */
    if (h > 0.0 && model_do_step(c->values, c->model_state, c->start_time, t, h, msg, sizeof msg)) {
        c->state = S_ERROR;
        return fail(c, "fmi2DoStep", msg);
    }
    c->dirty = 1;
    if (ends) {
        c->time = t + h;
        c->terminated = 1;
        c->state = S_STEP_FAILED;
        log_msg(c, fmi2OK, "fmi2DoStep: the model ends the simulation at t = %.17g s", c->time);
        return fmi2Discard;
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
        *value = c->terminated ? fmi2True : fmi2False;
        return fmi2OK;
    }
    return fail(c, "fmi2GetBooleanStatus", "only fmi2Terminated is provided");
}
