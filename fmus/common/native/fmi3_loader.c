/* fmi3_loader.c -- the FMI 3.0 FMUs' binaries/x86_64-linux/<model>.so: makes sure Python is in the
 * process, then forwards every FMI 3.0 call to the wrapper (fmi3_python.so, shipped next to it).
 *
 * The FMI 3.0 edition of fmi2_loader.c, which this file includes for everything but the FMI
 * functions: the same search for a libpython in a C host, the same trust rules for what it finds,
 * the same record of the build's Python (here fmi3_python.txt) and one wrapper per build in a
 * process (dmservo_fmi3_python_id). See fmi2_loader.c and fmus/common/README.md.
 *
 * Build (done by dmservo.build.native.compile_fmi3_loader):
 *     gcc -O2 -shared -fPIC -std=c99 -Wall -Wextra -Werror -fvisibility=hidden \
 *         -DDMSERVO_WRAPPER_ID='"<id>"' -I<fmpy>/c-code fmi3_loader.c \
 *         -o fmi3_loader.so -ldl -pthread
 */
#define WRAPPER_FILE "fmi3_python.so"
#define RECORD_FILE "fmi3_python.txt"
#define WRAPPER_ID_SYMBOL "dmservo_fmi3_python_id"
#define START_AS_SYMBOL "dmservo_fmi3_python_start_as"
#define LOADER_RESOLVE resolve_fmi3

static int resolve_fmi3(void *h, const char *wrapper);

#include "fmi2_loader.c"
#include "fmi3Functions.h"

/* the wrapper's functions, resolved once (besides the instantiation functions, which are below) */
#define FMI3_FUNCTIONS(X) \
    X(SetDebugLogging) X(EnterInitializationMode) X(ExitInitializationMode) X(EnterEventMode) X(Terminate) X(Reset) \
    X(GetFloat32) X(GetFloat64) X(GetInt8) X(GetUInt8) X(GetInt16) X(GetUInt16) X(GetInt32) X(GetUInt32) X(GetInt64) \
    X(GetUInt64) X(GetBoolean) X(GetString) X(GetBinary) X(GetClock) X(SetFloat32) X(SetFloat64) X(SetInt8) \
    X(SetUInt8) X(SetInt16) X(SetUInt16) X(SetInt32) X(SetUInt32) X(SetInt64) X(SetUInt64) X(SetBoolean) \
    X(SetString) X(SetBinary) X(SetClock) X(GetNumberOfVariableDependencies) X(GetVariableDependencies) \
    X(GetFMUState) X(SetFMUState) X(FreeFMUState) X(SerializedFMUStateSize) X(SerializeFMUState) \
    X(DeserializeFMUState) X(GetDirectionalDerivative) X(GetAdjointDerivative) X(EnterConfigurationMode) \
    X(ExitConfigurationMode) X(GetIntervalDecimal) X(GetIntervalFraction) X(GetShiftDecimal) X(GetShiftFraction) \
    X(SetIntervalDecimal) X(SetIntervalFraction) X(SetShiftDecimal) X(SetShiftFraction) X(EvaluateDiscreteStates) \
    X(UpdateDiscreteStates) X(EnterContinuousTimeMode) X(CompletedIntegratorStep) X(SetTime) X(SetContinuousStates) \
    X(GetContinuousStateDerivatives) X(GetEventIndicators) X(GetContinuousStates) X(GetNominalsOfContinuousStates) \
    X(GetNumberOfEventIndicators) X(GetNumberOfContinuousStates) X(EnterStepMode) X(GetOutputDerivatives) X(DoStep) \
    X(ActivateModelPartition)

static struct {
    fmi3InstantiateCoSimulationTYPE *InstantiateCoSimulation;
    fmi3InstantiateModelExchangeTYPE *InstantiateModelExchange;
    fmi3FreeInstanceTYPE *FreeInstance;
#define FIELD(name) fmi3##name##TYPE *name;
    FMI3_FUNCTIONS(FIELD)
#undef FIELD
} api3;

static int resolve_fmi3(void *h, const char *wrapper) {
#define RESOLVE(name)                                                                               \
    if (!(api3.name = (fmi3##name##TYPE *)dlsym(h, "fmi3" #name))) {                                \
        snprintf(failure, sizeof failure, "the wrapper %s lacks fmi3" #name, wrapper);              \
        return 0;                                                                                   \
    }
    RESOLVE(InstantiateCoSimulation)
    RESOLVE(InstantiateModelExchange)
    RESOLVE(FreeInstance)
    FMI3_FUNCTIONS(RESOLVE)
#undef RESOLVE
    return 1;
}

const char *fmi3GetVersion(void) { return fmi3Version; }

/* Loads Python and the wrapper on the first instantiation; 1 when they are there. Logs why not. */
static int ready(const char *fn, fmi3String instanceName, fmi3InstanceEnvironment env, fmi3LogMessageCallback log) {
    int ok, first = 0, searched;
    char skipped[sizeof notes], why[sizeof failure], msg[sizeof failure + 1024];
    (void)instanceName;
    pthread_mutex_lock(&load_lock);
    if (!(ok = loaded)) ok = loaded = first = load();
    snprintf(skipped, sizeof skipped, "%s", first ? notes : "");
    snprintf(why, sizeof why, "%s", ok ? "" : failure);
    searched = no_python;
    pthread_mutex_unlock(&load_lock);
    if (!ok) {
        if (!log) return 0;
        if (searched)
            snprintf(msg, sizeof msg, "%s: this FMU runs its model in Python inside the importing process, and no "
                     "usable Python (" WANTED ", with its shared library) was found. Searched:%s\n"
                     "Install a Python " MIN_VERSION " or newer with its shared library (Debian: apt-get install "
                     "libpython3.X for the python3.X installed, e.g. libpython3.11; a source or pyenv build: configure "
                     "--enable-shared; the FMU brings every package it needs), or set DMSERVO_PYTHON to such a python "
                     "executable (DMSERVO_LIBPYTHON to its libpython if it lives elsewhere).", fn, why);
        else
            snprintf(msg, sizeof msg, "%s: %s", fn, why);
        log(env, fmi3Error, "logStatusError", msg);
        return 0;
    }
    if (skipped[0] && log) { /* a candidate refused for trust: the host hears why another was used */
        snprintf(msg, sizeof msg, "%s: %s", fn, skipped);
        log(env, fmi3Warning, "logStatusWarning", msg);
    }
    return 1;
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                         fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment, fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate) {
    if (!ready("fmi3InstantiateCoSimulation", instanceName, instanceEnvironment, logMessage)) return NULL;
    return api3.InstantiateCoSimulation(instanceName, instantiationToken, resourcePath, visible, loggingOn,
                                        eventModeUsed, earlyReturnAllowed, requiredIntermediateVariables,
                                        nRequiredIntermediateVariables, instanceEnvironment, logMessage,
                                        intermediateUpdate);
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage) {
    if (!ready("fmi3InstantiateModelExchange", instanceName, instanceEnvironment, logMessage)) return NULL;
    return api3.InstantiateModelExchange(instanceName, instantiationToken, resourcePath, visible, loggingOn,
                                         instanceEnvironment, logMessage);
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken,
                                               fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                               fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3LogMessageCallback logMessage, fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption,
                                               fmi3UnlockPreemptionCallback unlockPreemption) {
    (void)instanceName, (void)instantiationToken, (void)resourcePath, (void)visible, (void)loggingOn;
    (void)clockUpdate, (void)lockPreemption, (void)unlockPreemption;
    if (logMessage)
        logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                   "fmi3InstantiateScheduledExecution: this FMU offers Co-Simulation (the plant also Model Exchange), "
                   "not Scheduled Execution");
    return NULL;
}

void fmi3FreeInstance(fmi3Instance c) {
    if (api3.FreeInstance) api3.FreeInstance(c);
}

/* Every other call needs an instance, which only the wrapper makes: before a successful
 * instantiation api3 is empty and the call is an error (there is nothing to log it to). */
#define CALL(name, ...) return api3.name ? api3.name(__VA_ARGS__) : fmi3Error

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories, const fmi3String
    categories[]) {
    CALL(SetDebugLogging, instance, loggingOn, nCategories, categories);
}
fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
    fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    CALL(EnterInitializationMode, instance, toleranceDefined, tolerance, startTime, stopTimeDefined, stopTime);
}
fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) { CALL(ExitInitializationMode, instance); }
fmi3Status fmi3EnterEventMode(fmi3Instance instance) { CALL(EnterEventMode, instance); }
fmi3Status fmi3Terminate(fmi3Instance instance) { CALL(Terminate, instance); }
fmi3Status fmi3Reset(fmi3Instance instance) { CALL(Reset, instance); }
fmi3Status fmi3GetFloat32(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t
    nValueReferences, fmi3Float32 values[], size_t nValues) {
    CALL(GetFloat32, instance, valueReferences, nValueReferences, values, nValues);
}
fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t
    nValueReferences, fmi3Float64 values[], size_t nValues) {
    CALL(GetFloat64, instance, valueReferences, nValueReferences, values, nValues);
}
fmi3Status fmi3GetInt8(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
    fmi3Int8 values[], size_t nValues) {
    CALL(GetInt8, instance, valueReferences, nValueReferences, values, nValues);
}
fmi3Status fmi3GetUInt8(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
    fmi3UInt8 values[], size_t nValues) {
    CALL(GetUInt8, instance, valueReferences, nValueReferences, values, nValues);
}
fmi3Status fmi3GetInt16(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
    fmi3Int16 values[], size_t nValues) {
    CALL(GetInt16, instance, valueReferences, nValueReferences, values, nValues);
}
fmi3Status fmi3GetUInt16(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
    fmi3UInt16 values[], size_t nValues) {
    CALL(GetUInt16, instance, valueReferences, nValueReferences, values, nValues);
}
fmi3Status fmi3GetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
    fmi3Int32 values[], size_t nValues) {
    CALL(GetInt32, instance, valueReferences, nValueReferences, values, nValues);
}
fmi3Status fmi3GetUInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
    fmi3UInt32 values[], size_t nValues) {
    CALL(GetUInt32, instance, valueReferences, nValueReferences, values, nValues);
}
fmi3Status fmi3GetInt64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
    fmi3Int64 values[], size_t nValues) {
    CALL(GetInt64, instance, valueReferences, nValueReferences, values, nValues);
}
fmi3Status fmi3GetUInt64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
    fmi3UInt64 values[], size_t nValues) {
    CALL(GetUInt64, instance, valueReferences, nValueReferences, values, nValues);
}
fmi3Status fmi3GetBoolean(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t
    nValueReferences, fmi3Boolean values[], size_t nValues) {
    CALL(GetBoolean, instance, valueReferences, nValueReferences, values, nValues);
}
fmi3Status fmi3GetString(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
    fmi3String values[], size_t nValues) {
    CALL(GetString, instance, valueReferences, nValueReferences, values, nValues);
}
fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
    size_t valueSizes[], fmi3Binary values[], size_t nValues) {
    CALL(GetBinary, instance, valueReferences, nValueReferences, valueSizes, values, nValues);
}
fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
    fmi3Clock values[]) {
    CALL(GetClock, instance, valueReferences, nValueReferences, values);
}
fmi3Status fmi3SetFloat32(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t
    nValueReferences, const fmi3Float32 values[], size_t nValues) {
    CALL(SetFloat32, instance, valueReferences, nValueReferences, values, nValues);
}
fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t
    nValueReferences, const fmi3Float64 values[], size_t nValues) {
    CALL(SetFloat64, instance, valueReferences, nValueReferences, values, nValues);
}
fmi3Status fmi3SetInt8(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
    const fmi3Int8 values[], size_t nValues) {
    CALL(SetInt8, instance, valueReferences, nValueReferences, values, nValues);
}
fmi3Status fmi3SetUInt8(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
    const fmi3UInt8 values[], size_t nValues) {
    CALL(SetUInt8, instance, valueReferences, nValueReferences, values, nValues);
}
fmi3Status fmi3SetInt16(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
    const fmi3Int16 values[], size_t nValues) {
    CALL(SetInt16, instance, valueReferences, nValueReferences, values, nValues);
}
fmi3Status fmi3SetUInt16(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
    const fmi3UInt16 values[], size_t nValues) {
    CALL(SetUInt16, instance, valueReferences, nValueReferences, values, nValues);
}
fmi3Status fmi3SetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
    const fmi3Int32 values[], size_t nValues) {
    CALL(SetInt32, instance, valueReferences, nValueReferences, values, nValues);
}
fmi3Status fmi3SetUInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
    const fmi3UInt32 values[], size_t nValues) {
    CALL(SetUInt32, instance, valueReferences, nValueReferences, values, nValues);
}
fmi3Status fmi3SetInt64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
    const fmi3Int64 values[], size_t nValues) {
    CALL(SetInt64, instance, valueReferences, nValueReferences, values, nValues);
}
fmi3Status fmi3SetUInt64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
    const fmi3UInt64 values[], size_t nValues) {
    CALL(SetUInt64, instance, valueReferences, nValueReferences, values, nValues);
}
fmi3Status fmi3SetBoolean(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t
    nValueReferences, const fmi3Boolean values[], size_t nValues) {
    CALL(SetBoolean, instance, valueReferences, nValueReferences, values, nValues);
}
fmi3Status fmi3SetString(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
    const fmi3String values[], size_t nValues) {
    CALL(SetString, instance, valueReferences, nValueReferences, values, nValues);
}
fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
    const size_t valueSizes[], const fmi3Binary values[], size_t nValues) {
    CALL(SetBinary, instance, valueReferences, nValueReferences, valueSizes, values, nValues);
}
fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
    const fmi3Clock values[]) {
    CALL(SetClock, instance, valueReferences, nValueReferences, values);
}
fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference valueReference, size_t*
    nDependencies) {
    CALL(GetNumberOfVariableDependencies, instance, valueReference, nDependencies);
}
fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent, size_t
    elementIndicesOfDependent[], fmi3ValueReference independents[], size_t elementIndicesOfIndependents[],
    fmi3DependencyKind dependencyKinds[], size_t nDependencies) {
    CALL(GetVariableDependencies, instance, dependent, elementIndicesOfDependent, independents, elementIndicesOfIndependents, dependencyKinds, nDependencies);
}
fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState* FMUState) { CALL(GetFMUState, instance, FMUState); }
fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState) { CALL(SetFMUState, instance, FMUState); }
fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState* FMUState) {
    CALL(FreeFMUState, instance, FMUState);
}
fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t* size) {
    CALL(SerializedFMUStateSize, instance, FMUState, size);
}
fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState, fmi3Byte serializedState[], size_t
    size) {
    CALL(SerializeFMUState, instance, FMUState, serializedState, size);
}
fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[], size_t size,
    fmi3FMUState* FMUState) {
    CALL(DeserializeFMUState, instance, serializedState, size, FMUState);
}
fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t
    nUnknowns, const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
    fmi3Float64 sensitivity[], size_t nSensitivity) {
    CALL(GetDirectionalDerivative, instance, unknowns, nUnknowns, knowns, nKnowns, seed, nSeed, sensitivity, nSensitivity);
}
fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
    const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[], size_t nSeed, fmi3Float64
    sensitivity[], size_t nSensitivity) {
    CALL(GetAdjointDerivative, instance, unknowns, nUnknowns, knowns, nKnowns, seed, nSeed, sensitivity, nSensitivity);
}
fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance) { CALL(EnterConfigurationMode, instance); }
fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance) { CALL(ExitConfigurationMode, instance); }
fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t
    nValueReferences, fmi3Float64 intervals[], fmi3IntervalQualifier qualifiers[]) {
    CALL(GetIntervalDecimal, instance, valueReferences, nValueReferences, intervals, qualifiers);
}
fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t
    nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[], fmi3IntervalQualifier qualifiers[]) {
    CALL(GetIntervalFraction, instance, valueReferences, nValueReferences, counters, resolutions, qualifiers);
}
fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t
    nValueReferences, fmi3Float64 shifts[]) {
    CALL(GetShiftDecimal, instance, valueReferences, nValueReferences, shifts);
}
fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t
    nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[]) {
    CALL(GetShiftFraction, instance, valueReferences, nValueReferences, counters, resolutions);
}
fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t
    nValueReferences, const fmi3Float64 intervals[]) {
    CALL(SetIntervalDecimal, instance, valueReferences, nValueReferences, intervals);
}
fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t
    nValueReferences, const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]) {
    CALL(SetIntervalFraction, instance, valueReferences, nValueReferences, counters, resolutions);
}
fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t
    nValueReferences, const fmi3Float64 shifts[]) {
    CALL(SetShiftDecimal, instance, valueReferences, nValueReferences, shifts);
}
fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t
    nValueReferences, const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]) {
    CALL(SetShiftFraction, instance, valueReferences, nValueReferences, counters, resolutions);
}
fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance) { CALL(EvaluateDiscreteStates, instance); }
fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean* discreteStatesNeedUpdate, fmi3Boolean*
    terminateSimulation, fmi3Boolean* nominalsOfContinuousStatesChanged, fmi3Boolean*
    valuesOfContinuousStatesChanged, fmi3Boolean* nextEventTimeDefined, fmi3Float64* nextEventTime) {
    CALL(UpdateDiscreteStates, instance, discreteStatesNeedUpdate, terminateSimulation, nominalsOfContinuousStatesChanged, valuesOfContinuousStatesChanged, nextEventTimeDefined, nextEventTime);
}
fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance) { CALL(EnterContinuousTimeMode, instance); }
fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
    fmi3Boolean* enterEventMode, fmi3Boolean* terminateSimulation) {
    CALL(CompletedIntegratorStep, instance, noSetFMUStatePriorToCurrentPoint, enterEventMode, terminateSimulation);
}
fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time) { CALL(SetTime, instance, time); }
fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 continuousStates[], size_t
    nContinuousStates) {
    CALL(SetContinuousStates, instance, continuousStates, nContinuousStates);
}
fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[], size_t
    nContinuousStates) {
    CALL(GetContinuousStateDerivatives, instance, derivatives, nContinuousStates);
}
fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[], size_t nEventIndicators) {
    CALL(GetEventIndicators, instance, eventIndicators, nEventIndicators);
}
fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 continuousStates[], size_t nContinuousStates) {
    CALL(GetContinuousStates, instance, continuousStates, nContinuousStates);
}
fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[], size_t
    nContinuousStates) {
    CALL(GetNominalsOfContinuousStates, instance, nominals, nContinuousStates);
}
fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t* nEventIndicators) {
    CALL(GetNumberOfEventIndicators, instance, nEventIndicators);
}
fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t* nContinuousStates) {
    CALL(GetNumberOfContinuousStates, instance, nContinuousStates);
}
fmi3Status fmi3EnterStepMode(fmi3Instance instance) { CALL(EnterStepMode, instance); }
fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t
    nValueReferences, const fmi3Int32 orders[], fmi3Float64 values[], size_t nValues) {
    CALL(GetOutputDerivatives, instance, valueReferences, nValueReferences, orders, values, nValues);
}
fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint, fmi3Float64
    communicationStepSize, fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean* eventHandlingNeeded,
    fmi3Boolean* terminateSimulation, fmi3Boolean* earlyReturn, fmi3Float64* lastSuccessfulTime) {
    CALL(DoStep, instance, currentCommunicationPoint, communicationStepSize, noSetFMUStatePriorToCurrentPoint, eventHandlingNeeded, terminateSimulation, earlyReturn, lastSuccessfulTime);
}
fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference, fmi3Float64
    activationTime) {
    CALL(ActivateModelPartition, instance, clockReference, activationTime);
}
