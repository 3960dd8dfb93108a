/* fmi3_cs.c -- the FMI 3.0 Co-Simulation layer of the native test FMUs (model.h), beside fmi2_cs.c.
 *
 * The same models, the same equations, exported as FMI 3.0: an FMU of "another generator" with
 * which the master's FMI 3.0 adapter is tested against fmpy, and a model built both ways gives an
 * FMI 2.0 and an FMI 3.0 FMU that must run alike. A model's Real is a Float64, its Integer an
 * Int32, its Boolean a Boolean, its String a String; the independent variable time has value
 * reference MODEL_N_VARIABLES (FMI 3.0 requires one). The state machine is FMI 3.0's for
 * co-simulation without Event Mode: Instantiated, InitializationMode, StepMode, Terminated;
 * a call outside its states, an unknown value reference or one of another type, a fixed
 * parameter set during the steps, a non-finite value and a step that does not continue from the
 * last communication point return fmi3Error with a logged message. A model that ends the
 * simulation (model_end_time) makes the step that reaches that time stop there and return
 * fmi3OK with terminateSimulation true and lastSuccessfulTime at it (as Reference-FMUs do).
 * Instantiated with eventModeUsed or earlyReturnAllowed it refuses (it has neither).
 *
 * For the tests of the master's checks of fmi3DoStep's outputs, compiled with
 *   -DFMI3_TEST_EARLY_RETURN  every step returns earlyReturn = true halfway (not allowed),
 *   -DFMI3_TEST_EVENT         every step returns eventHandlingNeeded = true (not allowed).
 *
 * Build (done by the test):
 *     gcc -O2 -shared -fPIC -std=c99 -Wall -Wextra -Werror -I<fmpy>/c-code fmi3_cs.c MODEL.c -lm -o MODEL.so
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "model.h"

enum { S_INSTANTIATED = 1, S_INIT = 2, S_STEP = 4, S_TERMINATED = 8, S_ERROR = 16 };
#define M_GET (S_INIT | S_STEP | S_TERMINATED | S_ERROR)
#define TIME_VR ((fmi3ValueReference)MODEL_N_VARIABLES)

typedef struct {
    char *name;
    fmi3LogMessageCallback logger;
    fmi3InstanceEnvironment env;
    int logging_on, state, dirty;
    double start_time, time;
    double *values, *model_state;
    char (*strings)[MODEL_STRING_LEN];
} Instance;

/* The defaults of model.h's optional functions (as fmi2_cs.c has them). */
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

static void log_msg(const Instance *c, fmi3Status status, const char *fmt, ...) {
    char buf[512];
    va_list ap;
    if (!c->logger || (status == fmi3OK && !c->logging_on)) return;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    c->logger(c->env, status, status == fmi3OK ? "logAll" : "logStatusError", buf);
}

static fmi3Status fail(Instance *c, const char *fn, const char *msg) {
    log_msg(c, fmi3Error, "%s: %s", fn, msg);
    return fmi3Error;
}

static const char *state_name(int s) {
    switch (s) {
    case S_INSTANTIATED: return "Instantiated";
    case S_INIT: return "InitializationMode";
    case S_STEP: return "StepMode";
    case S_TERMINATED: return "Terminated";
    default: return "Error";
    }
}

static int allowed(Instance *c, const char *fn, int mask) {
    if (c->state & mask) return 1;
    log_msg(c, fmi3Error, "%s is not allowed in state %s", fn, state_name(c->state));
    return 0;
}

#define INSTANCE(fn)                                                   \
    Instance *c = (Instance *)instance;                                \
    if (!c) return fmi3Error;                                          \
    (void)fn

/* ---------------------------------------------------------------------------------------------- */
const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                         fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate) {
    Instance tmp = {0};
    (void)resourcePath;
    (void)visible;
    (void)requiredIntermediateVariables;
    (void)intermediateUpdate;
    tmp.name = (char *)(instanceName ? instanceName : "?");
    tmp.logger = logMessage;
    tmp.env = instanceEnvironment;
    if (!instantiationToken || strcmp(instantiationToken, MODEL_GUID) != 0) {
        log_msg(&tmp, fmi3Error, "fmi3InstantiateCoSimulation: expected instantiationToken %s, got %s", MODEL_GUID,
                instantiationToken ? instantiationToken : "NULL");
        return NULL;
    }
    if (eventModeUsed || earlyReturnAllowed || nRequiredIntermediateVariables) {
        log_msg(&tmp, fmi3Error, "fmi3InstantiateCoSimulation: this FMU has no Event Mode, early return or "
                "intermediate variables (hasEventMode, mightReturnEarlyFromDoStep, providesIntermediateUpdate "
                "are false)");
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

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage) {
    (void)instanceName, (void)instantiationToken, (void)resourcePath, (void)visible, (void)loggingOn;
    if (logMessage) logMessage(instanceEnvironment, fmi3Error, "logStatusError", "only co-simulation is supported");
    return NULL;
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken,
                                               fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                               fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3LogMessageCallback logMessage, fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption,
                                               fmi3UnlockPreemptionCallback unlockPreemption) {
    (void)instanceName, (void)instantiationToken, (void)resourcePath, (void)visible, (void)loggingOn;
    (void)clockUpdate, (void)lockPreemption, (void)unlockPreemption;
    if (logMessage) logMessage(instanceEnvironment, fmi3Error, "logStatusError", "only co-simulation is supported");
    return NULL;
}

void fmi3FreeInstance(fmi3Instance instance) {
    Instance *c = (Instance *)instance;
    if (!c) return;
    free(c->name);
    free(c->values);
    free(c->model_state);
    free(c->strings);
    free(c);
}

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[]) {
    INSTANCE("fmi3SetDebugLogging");
    (void)nCategories;
    (void)categories;
    c->logging_on = loggingOn ? 1 : 0;
    return fmi3OK;
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    INSTANCE("fmi3EnterInitializationMode");
    (void)toleranceDefined;
    (void)tolerance;
    (void)stopTimeDefined;
    (void)stopTime;
    if (!allowed(c, "fmi3EnterInitializationMode", S_INSTANTIATED)) return fmi3Error;
    if (!isfinite(startTime)) return fail(c, "fmi3EnterInitializationMode", "startTime is not a finite number");
    c->start_time = c->time = startTime;
    c->state = S_INIT;
    return fmi3OK;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    char msg[400] = "";
    INSTANCE("fmi3ExitInitializationMode");
    if (!allowed(c, "fmi3ExitInitializationMode", S_INIT)) return fmi3Error;
    if (model_initialize(c->values, c->model_state, c->start_time, msg, sizeof msg))
        return fail(c, "fmi3ExitInitializationMode", msg);
    c->time = c->start_time;
    c->dirty = 1;
    c->state = S_STEP; /* without Event Mode: straight to Step Mode */
    return fmi3OK;
}

fmi3Status fmi3Terminate(fmi3Instance instance) {
    INSTANCE("fmi3Terminate");
    if (!allowed(c, "fmi3Terminate", S_STEP | S_ERROR)) return fmi3Error;
    c->state = S_TERMINATED;
    return fmi3OK;
}

fmi3Status fmi3Reset(fmi3Instance instance) {
    INSTANCE("fmi3Reset");
    start_values(c);
    memset(c->model_state, 0, (MODEL_N_STATES ? MODEL_N_STATES : 1) * sizeof(double));
    c->start_time = c->time = 0.0;
    c->state = S_INSTANTIATED;
    return fmi3OK;
}

/* ---------------------------------------------------------------------------------------------- */
static const char *const TYPE_NAMES[] = {"Float64", "Int32", "Boolean", "String"};

static int known_vrs(Instance *c, const char *fn, const fmi3ValueReference vr[], size_t nvr, VariableType type,
                     size_t nValues, int getting) {
    if (nvr && !vr) {
        fail(c, fn, "valueReferences is NULL");
        return 0;
    }
    if (nValues != nvr) { /* every variable is a scalar */
        log_msg(c, fmi3Error, "%s: nValues = %zu, expected %zu (scalars only)", fn, nValues, nvr);
        return 0;
    }
    for (size_t i = 0; i < nvr; ++i) {
        if (vr[i] == TIME_VR && type == T_REAL && getting) continue;
        if (vr[i] >= MODEL_N_VARIABLES) {
            log_msg(c, fmi3Error, "%s: unknown value reference %u", fn, (unsigned)vr[i]);
            return 0;
        }
        if (MODEL_VARIABLES[vr[i]].type != type) {
            log_msg(c, fmi3Error, "%s: value reference %u (%s) is a %s variable", fn, (unsigned)vr[i],
                    MODEL_VARIABLES[vr[i]].name, TYPE_NAMES[MODEL_VARIABLES[vr[i]].type]);
            return 0;
        }
    }
    return 1;
}

static void calculate(Instance *c) {
    if (c->dirty) {
        model_calculate(c->values, c->strings, c->model_state);
        c->dirty = 0;
    }
}

static fmi3Status get_values(Instance *c, const char *fn, const fmi3ValueReference vr[], size_t nvr,
                             VariableType type, void *value, size_t nValues) {
    if (!allowed(c, fn, M_GET)) return fmi3Error;
    if (!known_vrs(c, fn, vr, nvr, type, nValues, 1)) return fmi3Error;
    if (nvr && !value) return fail(c, fn, "values is NULL");
    calculate(c);
    for (size_t i = 0; i < nvr; ++i) {
        const double v = vr[i] == TIME_VR ? c->time : c->values[vr[i]];
        switch (type) {
        case T_REAL: ((fmi3Float64 *)value)[i] = v; break;
        case T_INTEGER: ((fmi3Int32 *)value)[i] = (fmi3Int32)v; break;
        case T_BOOLEAN: ((fmi3Boolean *)value)[i] = v != 0.0; break;
        case T_STRING: ((fmi3String *)value)[i] = c->strings[vr[i]]; break;
        }
    }
    return fmi3OK;
}

static int settable(Instance *c, const char *fn, fmi3ValueReference vr, double value, const char *text) {
    char msg[400];
    const ModelVariable *v = &MODEL_VARIABLES[vr];
    if (v->causality == C_OUTPUT && !(v->initial_exact && (c->state & (S_INSTANTIATED | S_INIT)))) {
        snprintf(msg, sizeof msg, v->initial_exact ? "%s is an output with initial=\"exact\": it can only be set "
                 "before fmi3ExitInitializationMode" : "%s is an output: it cannot be set", v->name);
        fail(c, fn, msg);
        return 0;
    }
    if (v->variability == V_FIXED && c->state == S_STEP) {
        snprintf(msg, sizeof msg, "%s is a fixed parameter: it can only be set before "
                 "fmi3ExitInitializationMode (got %g during the simulation)", v->name, value);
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

static fmi3Status set_values(Instance *c, const char *fn, const fmi3ValueReference vr[], size_t nvr,
                             VariableType type, const void *value, size_t nValues) {
    if (!allowed(c, fn, S_INSTANTIATED | S_INIT | S_STEP)) return fmi3Error;
    if (!known_vrs(c, fn, vr, nvr, type, nValues, 0)) return fmi3Error;
    if (nvr && !value) return fail(c, fn, "values is NULL");
    for (size_t i = 0; i < nvr; ++i) { /* check all first: a refused call changes nothing */
        double v = 0.0;
        const char *text = NULL;
        switch (type) {
        case T_REAL: v = ((const fmi3Float64 *)value)[i]; break;
        case T_INTEGER: v = ((const fmi3Int32 *)value)[i]; break;
        case T_BOOLEAN: v = ((const fmi3Boolean *)value)[i] ? 1.0 : 0.0; break;
        case T_STRING:
            text = ((const fmi3String *)value)[i];
            if (!text) return fail(c, fn, "a String value is NULL");
            break;
        }
        if (!settable(c, fn, vr[i], v, text)) return fmi3Error;
    }
    for (size_t i = 0; i < nvr; ++i) {
        switch (type) {
        case T_REAL: c->values[vr[i]] = ((const fmi3Float64 *)value)[i]; break;
        case T_INTEGER: c->values[vr[i]] = ((const fmi3Int32 *)value)[i]; break;
        case T_BOOLEAN: c->values[vr[i]] = ((const fmi3Boolean *)value)[i] ? 1.0 : 0.0; break;
        case T_STRING: snprintf(c->strings[vr[i]], MODEL_STRING_LEN, "%s", ((const fmi3String *)value)[i]); break;
        }
    }
    c->dirty = 1;
    return fmi3OK;
}

#define VALUE_FUNCTIONS(Name, T, TYPE)                                                                        \
    fmi3Status fmi3Get##Name(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, T values[],   \
                             size_t nValues) {                                                              \
        INSTANCE("fmi3Get" #Name);                                                                          \
        return get_values(c, "fmi3Get" #Name, vr, nvr, TYPE, values, nValues);                              \
    }                                                                                                        \
    fmi3Status fmi3Set##Name(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const T values[], \
                             size_t nValues) {                                                              \
        INSTANCE("fmi3Set" #Name);                                                                          \
        return set_values(c, "fmi3Set" #Name, vr, nvr, TYPE, values, nValues);                              \
    }
VALUE_FUNCTIONS(Float64, fmi3Float64, T_REAL)
VALUE_FUNCTIONS(Int32, fmi3Int32, T_INTEGER)
VALUE_FUNCTIONS(Boolean, fmi3Boolean, T_BOOLEAN)
VALUE_FUNCTIONS(String, fmi3String, T_STRING)

/* The types no model here has: every value reference is unknown to them. */
#define NO_VALUES(Name, T)                                                                                    \
    fmi3Status fmi3Get##Name(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, T values[],   \
                             size_t nValues) {                                                              \
        INSTANCE("fmi3Get" #Name);                                                                          \
        (void)vr, (void)values, (void)nValues;                                                              \
        return nvr ? fail(c, "fmi3Get" #Name, "this FMU has no variable of this type") : fmi3OK;            \
    }                                                                                                        \
    fmi3Status fmi3Set##Name(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const T values[], \
                             size_t nValues) {                                                              \
        INSTANCE("fmi3Set" #Name);                                                                          \
        (void)vr, (void)values, (void)nValues;                                                              \
        return nvr ? fail(c, "fmi3Set" #Name, "this FMU has no variable of this type") : fmi3OK;            \
    }
NO_VALUES(Float32, fmi3Float32)
NO_VALUES(Int8, fmi3Int8)
NO_VALUES(UInt8, fmi3UInt8)
NO_VALUES(Int16, fmi3Int16)
NO_VALUES(UInt16, fmi3UInt16)
NO_VALUES(UInt32, fmi3UInt32)
NO_VALUES(Int64, fmi3Int64)
NO_VALUES(UInt64, fmi3UInt64)

/* ---------------------------------------------------------------------------------------------- */
fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 t, fmi3Float64 h, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn,
                      fmi3Float64 *lastSuccessfulTime) {
    char msg[400] = "";
    INSTANCE("fmi3DoStep");
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!eventHandlingNeeded || !terminateSimulation || !earlyReturn || !lastSuccessfulTime)
        return fail(c, "fmi3DoStep", "an output argument is NULL");
    *eventHandlingNeeded = fmi3False;
    *terminateSimulation = fmi3False;
    *earlyReturn = fmi3False;
    *lastSuccessfulTime = c->time;
    if (!allowed(c, "fmi3DoStep", S_STEP)) return fmi3Error;
    if (!isfinite(h) || h <= 0.0) {
        snprintf(msg, sizeof msg, "communicationStepSize = %g: expected a finite number > 0", h);
        return fail(c, "fmi3DoStep", msg);
    }
    if (!isfinite(t) || fabs(t - c->time) > 1e-9 * fmax(1.0, fabs(t))) {
        snprintf(msg, sizeof msg, "currentCommunicationPoint = %.17g: expected the last communication point %.17g",
                 t, c->time);
        return fail(c, "fmi3DoStep", msg);
    }
    const double end = model_end_time(c->values, c->model_state, c->start_time);
    const int ends = t + h >= end - 1e-9 * fmax(1.0, fabs(end));
    if (ends) h = fmax(0.0, end - t);
#ifdef FMI3_TEST_EARLY_RETURN
    h /= 2;
    *earlyReturn = fmi3True;
#endif
    if (h > 0.0 && model_do_step(c->values, c->model_state, c->start_time, t, h, msg, sizeof msg)) {
        c->state = S_ERROR;
        return fail(c, "fmi3DoStep", msg);
    }
    c->dirty = 1;
    c->time = t + h;
    *lastSuccessfulTime = c->time;
#ifdef FMI3_TEST_EVENT
    *eventHandlingNeeded = fmi3True;
#endif
    if (ends) {
        *terminateSimulation = fmi3True;
        log_msg(c, fmi3OK, "fmi3DoStep: the model ends the simulation at t = %.17g s", c->time);
    }
    return fmi3OK;
}

/* ---------------------------------------------------------------------------------------------- */
#define NOT_SUPPORTED(fn, ...)                                                                      \
    fmi3Status fn(fmi3Instance instance, __VA_ARGS__) {                                             \
        INSTANCE(#fn);                                                                              \
        return fail(c, #fn, "not supported by this FMU (see the capability flags in modelDescription.xml)"); \
    }
#define NOT_SUPPORTED0(fn)                                                                          \
    fmi3Status fn(fmi3Instance instance) {                                                          \
        INSTANCE(#fn);                                                                              \
        return fail(c, #fn, "not supported by this FMU (no Event Mode, Model Exchange or Configuration Mode)"); \
    }
NOT_SUPPORTED0(fmi3EnterEventMode)
NOT_SUPPORTED0(fmi3EnterConfigurationMode)
NOT_SUPPORTED0(fmi3ExitConfigurationMode)
NOT_SUPPORTED0(fmi3EvaluateDiscreteStates)
NOT_SUPPORTED0(fmi3EnterContinuousTimeMode)
NOT_SUPPORTED0(fmi3EnterStepMode)
NOT_SUPPORTED(fmi3GetBinary, const fmi3ValueReference vr[], size_t nvr, size_t sizes[], fmi3Binary values[], size_t n)
NOT_SUPPORTED(fmi3SetBinary, const fmi3ValueReference vr[], size_t nvr, const size_t sizes[], const fmi3Binary values[],
              size_t n)
NOT_SUPPORTED(fmi3GetClock, const fmi3ValueReference vr[], size_t nvr, fmi3Clock values[])
NOT_SUPPORTED(fmi3SetClock, const fmi3ValueReference vr[], size_t nvr, const fmi3Clock values[])
NOT_SUPPORTED(fmi3GetNumberOfVariableDependencies, fmi3ValueReference vr, size_t *n)
NOT_SUPPORTED(fmi3GetVariableDependencies, fmi3ValueReference dependent, size_t e[], fmi3ValueReference independents[],
              size_t ei[], fmi3DependencyKind kinds[], size_t n)
NOT_SUPPORTED(fmi3GetFMUState, fmi3FMUState *s)
NOT_SUPPORTED(fmi3SetFMUState, fmi3FMUState s)
NOT_SUPPORTED(fmi3FreeFMUState, fmi3FMUState *s)
NOT_SUPPORTED(fmi3SerializedFMUStateSize, fmi3FMUState s, size_t *size)
NOT_SUPPORTED(fmi3SerializeFMUState, fmi3FMUState s, fmi3Byte b[], size_t size)
NOT_SUPPORTED(fmi3DeserializeFMUState, const fmi3Byte b[], size_t size, fmi3FMUState *s)
NOT_SUPPORTED(fmi3GetDirectionalDerivative, const fmi3ValueReference u[], size_t nu, const fmi3ValueReference k[],
              size_t nk, const fmi3Float64 seed[], size_t ns, fmi3Float64 sens[], size_t nsens)
NOT_SUPPORTED(fmi3GetAdjointDerivative, const fmi3ValueReference u[], size_t nu, const fmi3ValueReference k[],
              size_t nk, const fmi3Float64 seed[], size_t ns, fmi3Float64 sens[], size_t nsens)
NOT_SUPPORTED(fmi3GetIntervalDecimal, const fmi3ValueReference vr[], size_t n, fmi3Float64 i[], fmi3IntervalQualifier q[])
NOT_SUPPORTED(fmi3GetIntervalFraction, const fmi3ValueReference vr[], size_t n, fmi3UInt64 counters[], fmi3UInt64 r[],
              fmi3IntervalQualifier q[])
NOT_SUPPORTED(fmi3GetShiftDecimal, const fmi3ValueReference vr[], size_t n, fmi3Float64 s[])
NOT_SUPPORTED(fmi3GetShiftFraction, const fmi3ValueReference vr[], size_t n, fmi3UInt64 counters[], fmi3UInt64 r[])
NOT_SUPPORTED(fmi3SetIntervalDecimal, const fmi3ValueReference vr[], size_t n, const fmi3Float64 i[])
NOT_SUPPORTED(fmi3SetIntervalFraction, const fmi3ValueReference vr[], size_t n, const fmi3UInt64 counters[], const fmi3UInt64 r[])
NOT_SUPPORTED(fmi3SetShiftDecimal, const fmi3ValueReference vr[], size_t n, const fmi3Float64 s[])
NOT_SUPPORTED(fmi3SetShiftFraction, const fmi3ValueReference vr[], size_t n, const fmi3UInt64 counters[], const fmi3UInt64 r[])
NOT_SUPPORTED(fmi3UpdateDiscreteStates, fmi3Boolean *a, fmi3Boolean *b, fmi3Boolean *d, fmi3Boolean *e, fmi3Boolean *f,
              fmi3Float64 *g)
NOT_SUPPORTED(fmi3CompletedIntegratorStep, fmi3Boolean a, fmi3Boolean *b, fmi3Boolean *d)
NOT_SUPPORTED(fmi3SetTime, fmi3Float64 t)
NOT_SUPPORTED(fmi3SetContinuousStates, const fmi3Float64 x[], size_t n)
NOT_SUPPORTED(fmi3GetContinuousStateDerivatives, fmi3Float64 dx[], size_t n)
NOT_SUPPORTED(fmi3GetEventIndicators, fmi3Float64 z[], size_t n)
NOT_SUPPORTED(fmi3GetContinuousStates, fmi3Float64 x[], size_t n)
NOT_SUPPORTED(fmi3GetNominalsOfContinuousStates, fmi3Float64 x[], size_t n)
NOT_SUPPORTED(fmi3GetNumberOfEventIndicators, size_t *n)
NOT_SUPPORTED(fmi3GetNumberOfContinuousStates, size_t *n)
NOT_SUPPORTED(fmi3GetOutputDerivatives, const fmi3ValueReference vr[], size_t nvr, const fmi3Int32 o[], fmi3Float64 v[],
              size_t n)
NOT_SUPPORTED(fmi3ActivateModelPartition, fmi3ValueReference clock, fmi3Float64 t)
