/*
 * fmi2Functions.c -- fixed FMI 2.0 co-simulation layer.
 *
 * Not a template: copied unchanged into every FMU and compiled together
 * with fmiCommon.c and the generated model.c/config.h.  Implements the
 * FMI 2.0 call-sequence state machine: a function called in a state where
 * the standard does not allow it returns fmi2Error, logs the reason and
 * leaves the instance unchanged.  Model exchange is not supported.
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <string.h>

#include "fmi2Functions.h"
#include "model.h"

#define ANY_STATE                                                                  \
    (STATE_INSTANTIATED | STATE_INITIALIZATION | STATE_STEP | STATE_STEP_FAILED |  \
     STATE_TERMINATED | STATE_ERROR | STATE_FATAL)
#define MASK_GET                                                                   \
    (STATE_INITIALIZATION | STATE_STEP | STATE_STEP_FAILED | STATE_TERMINATED |    \
     STATE_ERROR)
#define MASK_SET (STATE_INSTANTIATED | STATE_INITIALIZATION | STATE_STEP)
#define MASK_FMUSTATE                                                              \
    (STATE_INSTANTIATED | STATE_INITIALIZATION | STATE_STEP | STATE_STEP_FAILED |  \
     STATE_TERMINATED | STATE_ERROR)
#define MASK_STATUS (STATE_STEP | STATE_STEP_FAILED | STATE_TERMINATED)

/* the instance as allocated here: model instance first, then the callbacks */
typedef struct {
    ModelInstance inst;
    fmi2CallbackFunctions cb;
} Fmi2Instance;

#define CALLBACKS(inst) (&((Fmi2Instance *)(void *)(inst))->cb)

void model_log(ModelInstance *inst, ModelStatus status, const char *fmt, ...)
{
    char buf[1024], esc[2048];
    const fmi2CallbackFunctions *cb = CALLBACKS(inst);
    va_list ap;
    size_t i, j;
    if (cb->logger == NULL) {
        return;
    }
    if (status == MODEL_OK && !inst->loggingOn) {
        return;
    }
    va_start(ap, fmt);
    vsnprintf(buf, sizeof(buf), fmt, ap);
    va_end(ap);
    /* the logger interprets its message as a format string: escape '%' */
    for (i = 0, j = 0; buf[i] != '\0' && j + 2 < sizeof(esc); i++) {
        esc[j++] = buf[i];
        if (buf[i] == '%') {
            esc[j++] = '%';
        }
    }
    esc[j] = '\0';
    cb->logger(cb->componentEnvironment, inst->instanceName, (fmi2Status)status,
               status == MODEL_OK ? "logAll" : (status == MODEL_WARNING ? "logWarning" : "logError"),
               esc);
}

#define BEGIN(fn, mask)                                                        \
    ModelInstance *inst = (ModelInstance *)c;                                  \
    static const char *FN = fn;                                                \
    if (inst == NULL) {                                                        \
        return fmi2Error;                                                      \
    }                                                                          \
    if (!common_allowed(inst, FN, (mask))) {                                   \
        return fmi2Error;                                                      \
    }

/* ---- platform, version, logging ---------------------------------------- */

const char *fmi2GetTypesPlatform(void)
{
    return fmi2TypesPlatform;
}

const char *fmi2GetVersion(void)
{
    return fmi2Version;
}

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[])
{
    BEGIN("fmi2SetDebugLogging", ANY_STATE & ~STATE_FATAL)
    (void)categories;
    (void)nCategories;
    inst->loggingOn = loggingOn ? 1 : 0;
    return fmi2OK;
}

/* ---- creation, destruction, initialization ----------------------------- */

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                              fmi2Boolean loggingOn)
{
    ModelInstance *inst;
    Fmi2Instance *w;
    (void)fmuResourceLocation;
    (void)visible;
    if (functions == NULL || functions->allocateMemory == NULL ||
        functions->freeMemory == NULL) {
        return NULL;
    }
    if (instanceName == NULL || instanceName[0] == '\0') {
        if (functions->logger) {
            functions->logger(functions->componentEnvironment, "?", fmi2Error, "logError",
                              "fmi2Instantiate: missing instance name");
        }
        return NULL;
    }
    if (fmuType != fmi2CoSimulation) {
        if (functions->logger) {
            functions->logger(functions->componentEnvironment, instanceName, fmi2Error,
                              "logError",
                              "fmi2Instantiate: only co-simulation is supported");
        }
        return NULL;
    }
    if (fmuGUID == NULL || strcmp(fmuGUID, INSTANTIATION_TOKEN) != 0) {
        if (functions->logger) {
            functions->logger(functions->componentEnvironment, instanceName, fmi2Error,
                              "logError", "fmi2Instantiate: GUID does not match this FMU");
        }
        return NULL;
    }
    w = (Fmi2Instance *)functions->allocateMemory(1, sizeof(Fmi2Instance));
    if (w == NULL) {
        return NULL;
    }
    w->cb = *functions;
    inst = &w->inst;
    common_init_instance(inst, instanceName);
    inst->loggingOn = loggingOn ? 1 : 0;
    return inst;
}

void fmi2FreeInstance(fmi2Component c)
{
    ModelInstance *inst = (ModelInstance *)c;
    fmi2CallbackFreeMemory freeMemory;
    if (inst == NULL) {
        return;
    }
    freeMemory = CALLBACKS(inst)->freeMemory;
    freeMemory(inst);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined,
                               fmi2Real tolerance, fmi2Real startTime,
                               fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    BEGIN("fmi2SetupExperiment", STATE_INSTANTIATED)
    (void)toleranceDefined;
    (void)tolerance;
    if (!isfinite(startTime)) {
        model_log(inst, MODEL_ERROR, "%s: start time is not finite", FN);
        return fmi2Error;
    }
    if (stopTimeDefined && !(stopTime >= startTime)) {
        model_log(inst, MODEL_ERROR, "%s: stop time %.17g is before start time %.17g", FN,
                  stopTime, startTime);
        return fmi2Error;
    }
    inst->startTime = startTime;
    inst->nSteps = 0;
    inst->stopTimeDefined = stopTimeDefined ? 1 : 0;
    inst->stopTime = stopTimeDefined ? stopTime : 0.0;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    BEGIN("fmi2EnterInitializationMode", STATE_INSTANTIATED)
    inst->state = STATE_INITIALIZATION;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    ModelStatus st;
    BEGIN("fmi2ExitInitializationMode", STATE_INITIALIZATION)
    st = model_exit_initialization(inst);
    if (st > MODEL_WARNING) {
        return (fmi2Status)st;
    }
    inst->state = STATE_STEP;
    return (fmi2Status)st;
}

fmi2Status fmi2Terminate(fmi2Component c)
{
    BEGIN("fmi2Terminate", STATE_STEP | STATE_STEP_FAILED | STATE_ERROR)
    inst->state = STATE_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c)
{
    BEGIN("fmi2Reset", ANY_STATE & ~STATE_FATAL)
    common_reset_instance(inst);
    return fmi2OK;
}

/* ---- getting and setting variables ------------------------------------- */

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                       fmi2Real value[])
{
    BEGIN("fmi2GetReal", MASK_GET)
    return (fmi2Status)common_get_float64(inst, FN, vr, nvr, value);
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Integer value[])
{
    BEGIN("fmi2GetInteger", MASK_GET)
    return (fmi2Status)common_get_int32(inst, FN, vr, nvr, value);
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Boolean value[])
{
    BEGIN("fmi2GetBoolean", MASK_GET)
    (void)vr;
    (void)value;
    return (fmi2Status)common_no_variables(inst, FN, nvr);
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         fmi2String value[])
{
    BEGIN("fmi2GetString", MASK_GET)
    (void)vr;
    (void)value;
    return (fmi2Status)common_no_variables(inst, FN, nvr);
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                       const fmi2Real value[])
{
    BEGIN("fmi2SetReal", MASK_SET)
    return (fmi2Status)common_set_float64(inst, FN, vr, nvr, value);
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Integer value[])
{
    BEGIN("fmi2SetInteger", MASK_SET)
    return (fmi2Status)common_set_int32(inst, FN, vr, nvr, value);
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Boolean value[])
{
    BEGIN("fmi2SetBoolean", MASK_SET)
    (void)vr;
    (void)value;
    return (fmi2Status)common_no_variables(inst, FN, nvr);
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         const fmi2String value[])
{
    BEGIN("fmi2SetString", MASK_SET)
    (void)vr;
    (void)value;
    return (fmi2Status)common_no_variables(inst, FN, nvr);
}

/* ---- FMU state ----------------------------------------------------------- */

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    const fmi2CallbackFunctions *cb;
    SavedState *s;
    BEGIN("fmi2GetFMUstate", MASK_FMUSTATE)
    if (FMUstate == NULL) {
        model_log(inst, MODEL_ERROR, "%s: NULL state pointer", FN);
        return fmi2Error;
    }
    cb = CALLBACKS(inst);
    s = (SavedState *)*FMUstate;
    if (s == NULL) {
        s = (SavedState *)cb->allocateMemory(1, sizeof(SavedState));
        if (s == NULL) {
            model_log(inst, MODEL_ERROR, "%s: out of memory", FN);
            return fmi2Error;
        }
    }
    common_save_state(inst, s);
    *FMUstate = s;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate)
{
    BEGIN("fmi2SetFMUstate", MASK_FMUSTATE)
    if (FMUstate == NULL) {
        model_log(inst, MODEL_ERROR, "%s: NULL state", FN);
        return fmi2Error;
    }
    common_restore_state(inst, (const SavedState *)FMUstate);
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    const fmi2CallbackFunctions *cb;
    BEGIN("fmi2FreeFMUstate", MASK_FMUSTATE)
    if (FMUstate == NULL) {
        model_log(inst, MODEL_ERROR, "%s: NULL state pointer", FN);
        return fmi2Error;
    }
    cb = CALLBACKS(inst);
    if (*FMUstate != NULL) {
        cb->freeMemory(*FMUstate);
        *FMUstate = NULL;
    }
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size)
{
    BEGIN("fmi2SerializedFMUstateSize", MASK_FMUSTATE)
    if (FMUstate == NULL || size == NULL) {
        model_log(inst, MODEL_ERROR, "%s: NULL argument", FN);
        return fmi2Error;
    }
    *size = sizeof(SavedState);
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[],
                                 size_t size)
{
    BEGIN("fmi2SerializeFMUstate", MASK_FMUSTATE)
    if (FMUstate == NULL || serializedState == NULL) {
        model_log(inst, MODEL_ERROR, "%s: NULL argument", FN);
        return fmi2Error;
    }
    if (size < sizeof(SavedState)) {
        model_log(inst, MODEL_ERROR, "%s: buffer of %lu bytes is too small (%lu needed)", FN,
                  (unsigned long)size, (unsigned long)sizeof(SavedState));
        return fmi2Error;
    }
    memcpy(serializedState, FMUstate, sizeof(SavedState));
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate)
{
    const fmi2CallbackFunctions *cb;
    SavedState tmp;
    BEGIN("fmi2DeSerializeFMUstate", MASK_FMUSTATE)
    if (FMUstate == NULL) {
        model_log(inst, MODEL_ERROR, "%s: NULL state pointer", FN);
        return fmi2Error;
    }
    if (common_deserialize(inst, FN, (const unsigned char *)serializedState, size, &tmp) !=
        MODEL_OK) {
        return fmi2Error;
    }
    cb = CALLBACKS(inst);
    if (*FMUstate == NULL) {
        *FMUstate = cb->allocateMemory(1, sizeof(SavedState));
        if (*FMUstate == NULL) {
            model_log(inst, MODEL_ERROR, "%s: out of memory", FN);
            return fmi2Error;
        }
    }
    memcpy(*FMUstate, &tmp, sizeof(SavedState));
    return fmi2OK;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[],
                                        size_t nUnknown, const fmi2ValueReference vKnown_ref[],
                                        size_t nKnown, const fmi2Real dvKnown[],
                                        fmi2Real dvUnknown[])
{
    BEGIN("fmi2GetDirectionalDerivative", ANY_STATE)
    (void)vUnknown_ref;
    (void)nUnknown;
    (void)vKnown_ref;
    (void)nKnown;
    (void)dvKnown;
    (void)dvUnknown;
    model_log(inst, MODEL_ERROR, "%s: directional derivatives are not provided", FN);
    return fmi2Error;
}

/* ---- co-simulation ------------------------------------------------------- */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                       size_t nvr, const fmi2Integer order[],
                                       const fmi2Real value[])
{
    BEGIN("fmi2SetRealInputDerivatives", ANY_STATE)
    (void)vr;
    (void)nvr;
    (void)order;
    (void)value;
    model_log(inst, MODEL_ERROR, "%s: inputs are held constant (canInterpolateInputs=false)",
              FN);
    return fmi2Error;
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                        size_t nvr, const fmi2Integer order[],
                                        fmi2Real value[])
{
    BEGIN("fmi2GetRealOutputDerivatives", ANY_STATE)
    (void)vr;
    (void)nvr;
    (void)order;
    (void)value;
    model_log(inst, MODEL_ERROR, "%s: output derivatives are not provided", FN);
    return fmi2Error;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    BEGIN("fmi2DoStep", STATE_STEP)
    (void)noSetFMUStatePriorToCurrentPoint;
    return (fmi2Status)common_do_step(inst, FN, currentCommunicationPoint,
                                      communicationStepSize);
}

fmi2Status fmi2CancelStep(fmi2Component c)
{
    BEGIN("fmi2CancelStep", STATE_STEP)
    model_log(inst, MODEL_ERROR, "%s: doStep is synchronous; nothing to cancel", FN);
    return fmi2Error;
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value)
{
    BEGIN("fmi2GetStatus", MASK_STATUS)
    (void)s;
    (void)value;
    model_log(inst, MODEL_ERROR, "%s: no asynchronous status available", FN);
    return fmi2Error;
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value)
{
    BEGIN("fmi2GetRealStatus", MASK_STATUS)
    if (s != fmi2LastSuccessfulTime || value == NULL) {
        model_log(inst, MODEL_ERROR, "%s: only fmi2LastSuccessfulTime is available", FN);
        return fmi2Error;
    }
    *value = model_time(inst);
    return fmi2OK;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value)
{
    BEGIN("fmi2GetIntegerStatus", MASK_STATUS)
    (void)s;
    (void)value;
    model_log(inst, MODEL_ERROR, "%s: no integer status available", FN);
    return fmi2Error;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value)
{
    BEGIN("fmi2GetBooleanStatus", MASK_STATUS)
    if (s != fmi2Terminated || value == NULL) {
        model_log(inst, MODEL_ERROR, "%s: only fmi2Terminated is available", FN);
        return fmi2Error;
    }
    *value = fmi2False;
    return fmi2OK;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value)
{
    BEGIN("fmi2GetStringStatus", MASK_STATUS)
    (void)s;
    (void)value;
    model_log(inst, MODEL_ERROR, "%s: no string status available", FN);
    return fmi2Error;
}
