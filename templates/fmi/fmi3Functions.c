/*
 * fmi3Functions.c -- fixed FMI 3.0 co-simulation layer.
 *
 * Not a template: copied unchanged into every FMU and compiled together
 * with fmiCommon.c and the generated model.c/config.h.  Implements the
 * FMI 3.0 co-simulation call-sequence state machine without event mode:
 * Instantiated -> InitializationMode -> StepMode -> Terminated.  A function
 * called in a state where the standard does not allow it, or a feature this
 * FMU does not provide (model exchange, scheduled execution, clocks,
 * configuration mode, event mode, derivatives), returns fmi3Error, logs the
 * reason and leaves the instance unchanged.
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "model.h"

/* many entry points below only reject the call and ignore their arguments */
#if defined(__GNUC__)
#pragma GCC diagnostic ignored "-Wunused-parameter"
#endif

#define ANY_STATE                                                                  \
    (STATE_INSTANTIATED | STATE_INITIALIZATION | STATE_STEP | STATE_STEP_FAILED |  \
     STATE_TERMINATED | STATE_ERROR | STATE_FATAL)
#define MASK_GET (STATE_INITIALIZATION | STATE_STEP | STATE_TERMINATED | STATE_ERROR)
#define MASK_SET (STATE_INSTANTIATED | STATE_INITIALIZATION | STATE_STEP)
#define MASK_FMUSTATE                                                              \
    (STATE_INSTANTIATED | STATE_INITIALIZATION | STATE_STEP | STATE_TERMINATED |   \
     STATE_ERROR)

typedef struct {
    ModelInstance inst;
    fmi3LogMessageCallback logMessage;
} Fmi3Instance;

void model_log(ModelInstance *inst, ModelStatus status, const char *fmt, ...)
{
    char buf[1024];
    Fmi3Instance *w = (Fmi3Instance *)(void *)inst;
    va_list ap;
    if (w->logMessage == NULL) {
        return;
    }
    if (status == MODEL_OK && !inst->loggingOn) {
        return;
    }
    va_start(ap, fmt);
    vsnprintf(buf, sizeof(buf), fmt, ap);
    va_end(ap);
    w->logMessage(inst->fmiEnvironment, (fmi3Status)status,
                  status == MODEL_OK ? "logAll" : (status == MODEL_WARNING ? "logWarning" : "logError"),
                  buf);
}

#define BEGIN(fn, mask)                                                        \
    ModelInstance *inst = (ModelInstance *)instance;                           \
    static const char *FN = fn;                                                \
    if (inst == NULL) {                                                        \
        return fmi3Error;                                                      \
    }                                                                          \
    if (!common_allowed(inst, FN, (mask))) {                                   \
        return fmi3Error;                                                      \
    }

#define REJECT(fn, why)                                                        \
    BEGIN(fn, ANY_STATE)                                                       \
    model_log(inst, MODEL_ERROR, "%s: %s", FN, why);                           \
    return fmi3Error;

#define CHECK_NVALUES()                                                        \
    if (nValues != nValueReferences) {                                         \
        model_log(inst, MODEL_ERROR,                                           \
                  "%s: nValues (%lu) must equal nValueReferences (%lu) for "   \
                  "scalar variables",                                          \
                  FN, (unsigned long)nValues, (unsigned long)nValueReferences); \
        return fmi3Error;                                                      \
    }

/* ---- version, logging, instantiation ----------------------------------- */

const char *fmi3GetVersion(void)
{
    return fmi3Version;
}

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[])
{
    BEGIN("fmi3SetDebugLogging", ANY_STATE & ~STATE_FATAL)
    inst->loggingOn = loggingOn ? 1 : 0;
    return fmi3OK;
}

static void log_early(fmi3LogMessageCallback logMessage, fmi3InstanceEnvironment env,
                      const char *msg)
{
    if (logMessage != NULL) {
        logMessage(env, fmi3Error, "logError", msg);
    }
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName,
                                          fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible,
                                          fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage)
{
    log_early(logMessage, instanceEnvironment,
              "fmi3InstantiateModelExchange: only co-simulation is supported");
    return NULL;
}

fmi3Instance fmi3InstantiateCoSimulation(
    fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
    fmi3Boolean visible, fmi3Boolean loggingOn, fmi3Boolean eventModeUsed,
    fmi3Boolean earlyReturnAllowed, const fmi3ValueReference requiredIntermediateVariables[],
    size_t nRequiredIntermediateVariables, fmi3InstanceEnvironment instanceEnvironment,
    fmi3LogMessageCallback logMessage, fmi3IntermediateUpdateCallback intermediateUpdate)
{
    Fmi3Instance *w;
    if (instanceName == NULL || instanceName[0] == '\0') {
        log_early(logMessage, instanceEnvironment,
                  "fmi3InstantiateCoSimulation: missing instance name");
        return NULL;
    }
    if (instantiationToken == NULL || strcmp(instantiationToken, INSTANTIATION_TOKEN) != 0) {
        log_early(logMessage, instanceEnvironment,
                  "fmi3InstantiateCoSimulation: instantiation token does not match this FMU");
        return NULL;
    }
    if (eventModeUsed) {
        log_early(logMessage, instanceEnvironment,
                  "fmi3InstantiateCoSimulation: this FMU has no event mode (hasEventMode=false)");
        return NULL;
    }
    if (nRequiredIntermediateVariables > 0) {
        log_early(logMessage, instanceEnvironment,
                  "fmi3InstantiateCoSimulation: intermediate variable access is not provided");
        return NULL;
    }
    w = (Fmi3Instance *)calloc(1, sizeof(Fmi3Instance));
    if (w == NULL) {
        log_early(logMessage, instanceEnvironment, "fmi3InstantiateCoSimulation: out of memory");
        return NULL;
    }
    common_init_instance(&w->inst, instanceName);
    w->inst.fmiEnvironment = instanceEnvironment;
    w->inst.loggingOn = loggingOn ? 1 : 0;
    w->logMessage = logMessage;
    return w;
}

fmi3Instance fmi3InstantiateScheduledExecution(
    fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
    fmi3Boolean visible, fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
    fmi3LogMessageCallback logMessage, fmi3ClockUpdateCallback clockUpdate,
    fmi3LockPreemptionCallback lockPreemption, fmi3UnlockPreemptionCallback unlockPreemption)
{
    log_early(logMessage, instanceEnvironment,
              "fmi3InstantiateScheduledExecution: only co-simulation is supported");
    return NULL;
}

void fmi3FreeInstance(fmi3Instance instance)
{
    free(instance);
}

/* ---- initialization, termination, reset --------------------------------- */

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined,
                                       fmi3Float64 tolerance, fmi3Float64 startTime,
                                       fmi3Boolean stopTimeDefined, fmi3Float64 stopTime)
{
    BEGIN("fmi3EnterInitializationMode", STATE_INSTANTIATED)
    if (!isfinite(startTime)) {
        model_log(inst, MODEL_ERROR, "%s: start time is not finite", FN);
        return fmi3Error;
    }
    if (stopTimeDefined && !(stopTime >= startTime)) {
        model_log(inst, MODEL_ERROR, "%s: stop time %.17g is before start time %.17g", FN,
                  stopTime, startTime);
        return fmi3Error;
    }
    inst->startTime = startTime;
    inst->nSteps = 0;
    inst->stopTimeDefined = stopTimeDefined ? 1 : 0;
    inst->stopTime = stopTimeDefined ? stopTime : 0.0;
    inst->state = STATE_INITIALIZATION;
    return fmi3OK;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance)
{
    ModelStatus st;
    BEGIN("fmi3ExitInitializationMode", STATE_INITIALIZATION)
    st = model_exit_initialization(inst);
    if (st > MODEL_WARNING) {
        return (fmi3Status)st;
    }
    inst->state = STATE_STEP;
    return (fmi3Status)st;
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance)
{
    REJECT("fmi3EnterEventMode", "this FMU has no event mode")
}

fmi3Status fmi3Terminate(fmi3Instance instance)
{
    BEGIN("fmi3Terminate", STATE_STEP | STATE_ERROR)
    inst->state = STATE_TERMINATED;
    return fmi3OK;
}

fmi3Status fmi3Reset(fmi3Instance instance)
{
    BEGIN("fmi3Reset", ANY_STATE & ~STATE_FATAL)
    common_reset_instance(inst);
    return fmi3OK;
}

/* ---- getting and setting variables --------------------------------------- */

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, fmi3Float64 values[], size_t nValues)
{
    BEGIN("fmi3GetFloat64", MASK_GET)
    CHECK_NVALUES()
    return (fmi3Status)common_get_float64(inst, FN, valueReferences, nValueReferences, values);
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, const fmi3Float64 values[], size_t nValues)
{
    BEGIN("fmi3SetFloat64", MASK_SET)
    CHECK_NVALUES()
    return (fmi3Status)common_set_float64(inst, FN, valueReferences, nValueReferences, values);
}

fmi3Status fmi3GetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, fmi3Int32 values[], size_t nValues)
{
    BEGIN("fmi3GetInt32", MASK_GET)
    CHECK_NVALUES()
    return (fmi3Status)common_get_int32(inst, FN, valueReferences, nValueReferences, values);
}

fmi3Status fmi3SetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, const fmi3Int32 values[], size_t nValues)
{
    BEGIN("fmi3SetInt32", MASK_SET)
    CHECK_NVALUES()
    return (fmi3Status)common_set_int32(inst, FN, valueReferences, nValueReferences, values);
}

/* types without variables in this FMU: only empty calls succeed */
#define NO_VARIABLES_GET(name, T)                                                        \
    fmi3Status name(fmi3Instance instance, const fmi3ValueReference valueReferences[],   \
                    size_t nValueReferences, T values[], size_t nValues)                 \
    {                                                                                    \
        BEGIN(#name, MASK_GET)                                                           \
        return (fmi3Status)common_no_variables(inst, FN, nValueReferences);              \
    }
#define NO_VARIABLES_SET(name, T)                                                        \
    fmi3Status name(fmi3Instance instance, const fmi3ValueReference valueReferences[],   \
                    size_t nValueReferences, const T values[], size_t nValues)           \
    {                                                                                    \
        BEGIN(#name, MASK_SET)                                                           \
        return (fmi3Status)common_no_variables(inst, FN, nValueReferences);              \
    }

NO_VARIABLES_GET(fmi3GetFloat32, fmi3Float32)
NO_VARIABLES_GET(fmi3GetInt8, fmi3Int8)
NO_VARIABLES_GET(fmi3GetUInt8, fmi3UInt8)
NO_VARIABLES_GET(fmi3GetInt16, fmi3Int16)
NO_VARIABLES_GET(fmi3GetUInt16, fmi3UInt16)
NO_VARIABLES_GET(fmi3GetUInt32, fmi3UInt32)
NO_VARIABLES_GET(fmi3GetInt64, fmi3Int64)
NO_VARIABLES_GET(fmi3GetUInt64, fmi3UInt64)
NO_VARIABLES_GET(fmi3GetBoolean, fmi3Boolean)
NO_VARIABLES_GET(fmi3GetString, fmi3String)
NO_VARIABLES_SET(fmi3SetFloat32, fmi3Float32)
NO_VARIABLES_SET(fmi3SetInt8, fmi3Int8)
NO_VARIABLES_SET(fmi3SetUInt8, fmi3UInt8)
NO_VARIABLES_SET(fmi3SetInt16, fmi3Int16)
NO_VARIABLES_SET(fmi3SetUInt16, fmi3UInt16)
NO_VARIABLES_SET(fmi3SetUInt32, fmi3UInt32)
NO_VARIABLES_SET(fmi3SetInt64, fmi3Int64)
NO_VARIABLES_SET(fmi3SetUInt64, fmi3UInt64)
NO_VARIABLES_SET(fmi3SetBoolean, fmi3Boolean)
NO_VARIABLES_SET(fmi3SetString, fmi3String)

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                         size_t nValueReferences, size_t valueSizes[], fmi3Binary values[],
                         size_t nValues)
{
    BEGIN("fmi3GetBinary", MASK_GET)
    return (fmi3Status)common_no_variables(inst, FN, nValueReferences);
}

fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                         size_t nValueReferences, const size_t valueSizes[],
                         const fmi3Binary values[], size_t nValues)
{
    BEGIN("fmi3SetBinary", MASK_SET)
    return (fmi3Status)common_no_variables(inst, FN, nValueReferences);
}

fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, fmi3Clock values[])
{
    REJECT("fmi3GetClock", "this FMU has no clocks")
}

fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, const fmi3Clock values[])
{
    REJECT("fmi3SetClock", "this FMU has no clocks")
}

/* ---- dependencies, FMU state, derivatives --------------------------------- */

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance,
                                               fmi3ValueReference valueReference,
                                               size_t *nDependencies)
{
    REJECT("fmi3GetNumberOfVariableDependencies", "variable dependencies are not provided")
}

fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent,
                                       size_t elementIndicesOfDependent[],
                                       fmi3ValueReference independents[],
                                       size_t elementIndicesOfIndependents[],
                                       fmi3DependencyKind dependencyKinds[],
                                       size_t nDependencies)
{
    REJECT("fmi3GetVariableDependencies", "variable dependencies are not provided")
}

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState)
{
    SavedState *s;
    BEGIN("fmi3GetFMUState", MASK_FMUSTATE)
    if (FMUState == NULL) {
        model_log(inst, MODEL_ERROR, "%s: NULL state pointer", FN);
        return fmi3Error;
    }
    s = (SavedState *)*FMUState;
    if (s == NULL) {
        s = (SavedState *)calloc(1, sizeof(SavedState));
        if (s == NULL) {
            model_log(inst, MODEL_ERROR, "%s: out of memory", FN);
            return fmi3Error;
        }
    }
    common_save_state(inst, s);
    *FMUState = s;
    return fmi3OK;
}

fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState)
{
    BEGIN("fmi3SetFMUState", MASK_FMUSTATE)
    if (FMUState == NULL) {
        model_log(inst, MODEL_ERROR, "%s: NULL state", FN);
        return fmi3Error;
    }
    common_restore_state(inst, (const SavedState *)FMUState);
    return fmi3OK;
}

fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState)
{
    BEGIN("fmi3FreeFMUState", MASK_FMUSTATE)
    if (FMUState == NULL) {
        model_log(inst, MODEL_ERROR, "%s: NULL state pointer", FN);
        return fmi3Error;
    }
    free(*FMUState);
    *FMUState = NULL;
    return fmi3OK;
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState,
                                      size_t *size)
{
    BEGIN("fmi3SerializedFMUStateSize", MASK_FMUSTATE)
    if (FMUState == NULL || size == NULL) {
        model_log(inst, MODEL_ERROR, "%s: NULL argument", FN);
        return fmi3Error;
    }
    *size = sizeof(SavedState);
    return fmi3OK;
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState,
                                 fmi3Byte serializedState[], size_t size)
{
    BEGIN("fmi3SerializeFMUState", MASK_FMUSTATE)
    if (FMUState == NULL || serializedState == NULL) {
        model_log(inst, MODEL_ERROR, "%s: NULL argument", FN);
        return fmi3Error;
    }
    if (size < sizeof(SavedState)) {
        model_log(inst, MODEL_ERROR, "%s: buffer of %lu bytes is too small (%lu needed)", FN,
                  (unsigned long)size, (unsigned long)sizeof(SavedState));
        return fmi3Error;
    }
    memcpy(serializedState, FMUState, sizeof(SavedState));
    return fmi3OK;
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[],
                                   size_t size, fmi3FMUState *FMUState)
{
    SavedState tmp;
    BEGIN("fmi3DeserializeFMUState", MASK_FMUSTATE)
    if (FMUState == NULL) {
        model_log(inst, MODEL_ERROR, "%s: NULL state pointer", FN);
        return fmi3Error;
    }
    if (common_deserialize(inst, FN, serializedState, size, &tmp) != MODEL_OK) {
        return fmi3Error;
    }
    if (*FMUState == NULL) {
        *FMUState = calloc(1, sizeof(SavedState));
        if (*FMUState == NULL) {
            model_log(inst, MODEL_ERROR, "%s: out of memory", FN);
            return fmi3Error;
        }
    }
    memcpy(*FMUState, &tmp, sizeof(SavedState));
    return fmi3OK;
}

fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance,
                                        const fmi3ValueReference unknowns[], size_t nUnknowns,
                                        const fmi3ValueReference knowns[], size_t nKnowns,
                                        const fmi3Float64 seed[], size_t nSeed,
                                        fmi3Float64 sensitivity[], size_t nSensitivity)
{
    REJECT("fmi3GetDirectionalDerivative", "directional derivatives are not provided")
}

fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[],
                                    size_t nUnknowns, const fmi3ValueReference knowns[],
                                    size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
                                    fmi3Float64 sensitivity[], size_t nSensitivity)
{
    REJECT("fmi3GetAdjointDerivative", "adjoint derivatives are not provided")
}

/* ---- configuration mode, clocks, discrete states: not provided ----------- */

fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance)
{
    REJECT("fmi3EnterConfigurationMode", "this FMU has no structural parameters")
}

fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance)
{
    REJECT("fmi3ExitConfigurationMode", "this FMU has no structural parameters")
}

fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance,
                                  const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, fmi3Float64 intervals[],
                                  fmi3IntervalQualifier qualifiers[])
{
    REJECT("fmi3GetIntervalDecimal", "this FMU has no clocks")
}

fmi3Status fmi3GetIntervalFraction(fmi3Instance instance,
                                   const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, fmi3UInt64 counters[],
                                   fmi3UInt64 resolutions[], fmi3IntervalQualifier qualifiers[])
{
    REJECT("fmi3GetIntervalFraction", "this FMU has no clocks")
}

fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, fmi3Float64 shifts[])
{
    REJECT("fmi3GetShiftDecimal", "this FMU has no clocks")
}

fmi3Status fmi3GetShiftFraction(fmi3Instance instance,
                                const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, fmi3UInt64 counters[],
                                fmi3UInt64 resolutions[])
{
    REJECT("fmi3GetShiftFraction", "this FMU has no clocks")
}

fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance,
                                  const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, const fmi3Float64 intervals[])
{
    REJECT("fmi3SetIntervalDecimal", "this FMU has no clocks")
}

fmi3Status fmi3SetIntervalFraction(fmi3Instance instance,
                                   const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, const fmi3UInt64 counters[],
                                   const fmi3UInt64 resolutions[])
{
    REJECT("fmi3SetIntervalFraction", "this FMU has no clocks")
}

fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, const fmi3Float64 shifts[])
{
    REJECT("fmi3SetShiftDecimal", "this FMU has no clocks")
}

fmi3Status fmi3SetShiftFraction(fmi3Instance instance,
                                const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, const fmi3UInt64 counters[],
                                const fmi3UInt64 resolutions[])
{
    REJECT("fmi3SetShiftFraction", "this FMU has no clocks")
}

fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance)
{
    REJECT("fmi3EvaluateDiscreteStates", "this FMU has no event mode")
}

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation,
                                    fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged,
                                    fmi3Boolean *nextEventTimeDefined,
                                    fmi3Float64 *nextEventTime)
{
    REJECT("fmi3UpdateDiscreteStates", "this FMU has no event mode")
}

/* ---- model exchange: not provided ----------------------------------------- */

fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance)
{
    REJECT("fmi3EnterContinuousTimeMode", "model exchange is not supported")
}

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance,
                                       fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode,
                                       fmi3Boolean *terminateSimulation)
{
    REJECT("fmi3CompletedIntegratorStep", "model exchange is not supported")
}

fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time)
{
    REJECT("fmi3SetTime", "model exchange is not supported")
}

fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 continuousStates[],
                                   size_t nContinuousStates)
{
    REJECT("fmi3SetContinuousStates", "model exchange is not supported")
}

fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[],
                                             size_t nContinuousStates)
{
    REJECT("fmi3GetContinuousStateDerivatives", "model exchange is not supported")
}

fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[],
                                  size_t nEventIndicators)
{
    REJECT("fmi3GetEventIndicators", "model exchange is not supported")
}

fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 continuousStates[],
                                   size_t nContinuousStates)
{
    REJECT("fmi3GetContinuousStates", "model exchange is not supported")
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[],
                                             size_t nContinuousStates)
{
    REJECT("fmi3GetNominalsOfContinuousStates", "model exchange is not supported")
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *nEventIndicators)
{
    REJECT("fmi3GetNumberOfEventIndicators", "model exchange is not supported")
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *nContinuousStates)
{
    REJECT("fmi3GetNumberOfContinuousStates", "model exchange is not supported")
}

/* ---- co-simulation ---------------------------------------------------------- */

fmi3Status fmi3EnterStepMode(fmi3Instance instance)
{
    /* Step Mode is entered from Event Mode only, which this FMU does not have */
    REJECT("fmi3EnterStepMode", "illegal call: this FMU has no event mode; "
                                "exitInitializationMode enters Step Mode directly")
}

fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance,
                                    const fmi3ValueReference valueReferences[],
                                    size_t nValueReferences, const fmi3Int32 orders[],
                                    fmi3Float64 values[], size_t nValues)
{
    REJECT("fmi3GetOutputDerivatives", "output derivatives are not provided")
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint,
                      fmi3Float64 communicationStepSize,
                      fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation,
                      fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime)
{
    ModelStatus st;
    BEGIN("fmi3DoStep", STATE_STEP)
    if (eventHandlingNeeded == NULL || terminateSimulation == NULL || earlyReturn == NULL ||
        lastSuccessfulTime == NULL) {
        model_log(inst, MODEL_ERROR, "%s: NULL output argument", FN);
        return fmi3Error;
    }
    *eventHandlingNeeded = fmi3False;
    *terminateSimulation = fmi3False;
    *earlyReturn = fmi3False;
    st = common_do_step(inst, FN, currentCommunicationPoint, communicationStepSize);
    *lastSuccessfulTime = model_time(inst);
    return (fmi3Status)st;
}

/* ---- scheduled execution: not provided ---------------------------------------- */

fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference,
                                      fmi3Float64 activationTime)
{
    REJECT("fmi3ActivateModelPartition", "scheduled execution is not supported")
}
