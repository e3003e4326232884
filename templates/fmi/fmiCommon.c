/*
 * fmiCommon.c -- the part of the fixed FMI layer shared by FMI 2 and FMI 3:
 * variable-table checks, the fixed-step time base and FMU-state snapshots.
 *
 * Not a template: copied unchanged into every FMU.  Every error returned
 * from here means "call rejected, nothing changed": the instance keeps its
 * interface state and data, and a message naming the problem is logged.
 */
#include <float.h>
#include <math.h>
#include <string.h>

#include "model.h"

static const VariableInfo variableTable[NUM_VARIABLES] = VARIABLE_TABLE;

const char *common_state_name(int state)
{
    switch (state) {
    case STATE_INSTANTIATED: return "Instantiated";
    case STATE_INITIALIZATION: return "InitializationMode";
    case STATE_STEP: return "StepMode";
    case STATE_STEP_FAILED: return "StepFailed";
    case STATE_TERMINATED: return "Terminated";
    case STATE_ERROR: return "Error";
    case STATE_FATAL: return "Fatal";
    default: return "unknown";
    }
}

int common_allowed(ModelInstance *inst, const char *fn, int mask)
{
    if (inst->state & mask) {
        return 1;
    }
    model_log(inst, MODEL_ERROR, "%s: illegal call in state %s", fn,
              common_state_name(inst->state));
    return 0;
}

double model_time(const ModelInstance *inst)
{
    return inst->startTime + (double)inst->nSteps * FIXED_STEP;
}

void common_init_instance(ModelInstance *inst, const char *name)
{
    size_t n = strlen(name);
    memset(inst, 0, sizeof(*inst));
    if (n >= sizeof(inst->instanceName)) {
        n = sizeof(inst->instanceName) - 1;
    }
    memcpy(inst->instanceName, name, n);
    inst->instanceName[n] = '\0';
    inst->state = STATE_INSTANTIATED;
    inst->startTime = 0.0;
    inst->nSteps = 0;
    model_set_start_values(inst);
}

void common_reset_instance(ModelInstance *inst)
{
    char name[sizeof(inst->instanceName)];
    int logging = inst->loggingOn;
    void *env = inst->fmiEnvironment;
    memcpy(name, inst->instanceName, sizeof(name));
    common_init_instance(inst, name);
    inst->loggingOn = logging;
    inst->fmiEnvironment = env;
}

static const VariableInfo *lookup(ModelInstance *inst, const char *fn, unsigned int vr,
                                  VariableType type)
{
    const VariableInfo *v;
    if (vr >= NUM_VARIABLES) {
        model_log(inst, MODEL_ERROR, "%s: unknown value reference %u", fn, vr);
        return NULL;
    }
    v = &variableTable[vr];
    if (v->type != type) {
        model_log(inst, MODEL_ERROR, "%s: value reference %u (%s) has another type", fn, vr,
                  v->name);
        return NULL;
    }
    return v;
}

static ModelStatus check_settable(ModelInstance *inst, const char *fn, const VariableInfo *v)
{
    if (v->kind == KIND_OUTPUT || v->kind == KIND_INDEPENDENT) {
        model_log(inst, MODEL_ERROR, "%s: %s (vr %u) is not settable", fn, v->name, v->vr);
        return MODEL_ERROR;
    }
    if (v->kind == KIND_PARAMETER &&
        !(inst->state & (STATE_INSTANTIATED | STATE_INITIALIZATION))) {
        model_log(inst, MODEL_ERROR,
                  "%s: parameter %s (vr %u) is fixed and cannot be set in state %s", fn,
                  v->name, v->vr, common_state_name(inst->state));
        return MODEL_ERROR;
    }
    return MODEL_OK;
}

#define GETSET_PROLOGUE()                                                      \
    if (nvr > 0 && (vr == NULL || value == NULL)) {                            \
        model_log(inst, MODEL_ERROR, "%s: NULL array argument", fn);           \
        return MODEL_ERROR;                                                    \
    }

ModelStatus common_get_float64(ModelInstance *inst, const char *fn, const unsigned int vr[],
                               size_t nvr, double value[])
{
    size_t i;
    GETSET_PROLOGUE()
    for (i = 0; i < nvr; i++) {
        const VariableInfo *v = lookup(inst, fn, vr[i], TYPE_FLOAT64);
        ModelStatus st;
        if (v == NULL) {
            return MODEL_ERROR;
        }
        if (v->kind == KIND_INDEPENDENT) {
            value[i] = model_time(inst);
            continue;
        }
        st = model_get_float64(inst, vr[i], &value[i]);
        if (st > MODEL_WARNING) {
            return st;
        }
    }
    return MODEL_OK;
}

ModelStatus common_set_float64(ModelInstance *inst, const char *fn, const unsigned int vr[],
                               size_t nvr, const double value[])
{
    size_t i;
    GETSET_PROLOGUE()
    /* validate everything first so that a rejected call changes nothing */
    for (i = 0; i < nvr; i++) {
        const VariableInfo *v = lookup(inst, fn, vr[i], TYPE_FLOAT64);
        if (v == NULL || check_settable(inst, fn, v) != MODEL_OK) {
            return MODEL_ERROR;
        }
        if (!isfinite(value[i])) {
            model_log(inst, MODEL_ERROR, "%s: value of %s (vr %u) is %s; call rejected", fn,
                      v->name, v->vr, isnan(value[i]) ? "NaN" : "infinite");
            return MODEL_ERROR;
        }
    }
    for (i = 0; i < nvr; i++) {
        ModelStatus st = model_set_float64(inst, vr[i], value[i]);
        if (st > MODEL_WARNING) {
            return st;
        }
    }
    return MODEL_OK;
}

ModelStatus common_get_int32(ModelInstance *inst, const char *fn, const unsigned int vr[],
                             size_t nvr, int value[])
{
    size_t i;
    GETSET_PROLOGUE()
    for (i = 0; i < nvr; i++) {
        ModelStatus st;
        if (lookup(inst, fn, vr[i], TYPE_INT32) == NULL) {
            return MODEL_ERROR;
        }
        st = model_get_int32(inst, vr[i], &value[i]);
        if (st > MODEL_WARNING) {
            return st;
        }
    }
    return MODEL_OK;
}

ModelStatus common_set_int32(ModelInstance *inst, const char *fn, const unsigned int vr[],
                             size_t nvr, const int value[])
{
    size_t i;
    GETSET_PROLOGUE()
    for (i = 0; i < nvr; i++) {
        const VariableInfo *v = lookup(inst, fn, vr[i], TYPE_INT32);
        if (v == NULL || check_settable(inst, fn, v) != MODEL_OK) {
            return MODEL_ERROR;
        }
    }
    for (i = 0; i < nvr; i++) {
        ModelStatus st = model_set_int32(inst, vr[i], value[i]);
        if (st > MODEL_WARNING) {
            return st;
        }
    }
    return MODEL_OK;
}

ModelStatus common_no_variables(ModelInstance *inst, const char *fn, size_t nvr)
{
    if (nvr > 0) {
        model_log(inst, MODEL_ERROR, "%s: this FMU has no variables of this type", fn);
        return MODEL_ERROR;
    }
    return MODEL_OK;
}

ModelStatus common_do_step(ModelInstance *inst, const char *fn, double t, double dt)
{
    const double h = FIXED_STEP;
    double now = model_time(inst), nd, tol;
    unsigned long long n;
    ModelStatus st;
    if (!isfinite(t) || !isfinite(dt)) {
        model_log(inst, MODEL_ERROR, "%s: non-finite communication point or step size", fn);
        return MODEL_ERROR;
    }
    if (!(dt > 0.0)) {
        model_log(inst, MODEL_ERROR, "%s: communication step size %.17g must be positive", fn,
                  dt);
        return MODEL_ERROR;
    }
    tol = 1e-6 * h + 8.0 * DBL_EPSILON * fabs(now);
    if (fabs(t - now) > tol) {
        model_log(inst, MODEL_ERROR,
                  "%s: currentCommunicationPoint %.17g does not match the FMU time %.17g", fn, t,
                  now);
        return MODEL_ERROR;
    }
    nd = floor(dt / h + 0.5);
    if (nd < 1.0 || fabs(dt - nd * h) > 1e-6 * h + 8.0 * DBL_EPSILON * dt || nd > 1e15) {
        model_log(inst, MODEL_ERROR,
                  "%s: communication step size %.17g is not a positive integer multiple of "
                  "the internal step %.17g s",
                  fn, dt, h);
        return MODEL_ERROR;
    }
    n = (unsigned long long)nd;
    if (inst->stopTimeDefined && now + dt > inst->stopTime + tol) {
        model_log(inst, MODEL_ERROR,
                  "%s: a step of %.17g s from %.17g s passes the stop time %.17g s", fn, dt,
                  now, inst->stopTime);
        return MODEL_ERROR;
    }
    if (MAX_STEPS_PER_DOSTEP > 0 && n > (unsigned long long)MAX_STEPS_PER_DOSTEP) {
        model_log(inst, MODEL_ERROR,
                  "%s: communication step size %.17g must equal the fixed step %.17g s", fn, dt,
                  h * (double)MAX_STEPS_PER_DOSTEP);
        return MODEL_ERROR;
    }
    st = model_do_steps(inst, n);
    if (st > MODEL_WARNING) {
        inst->state = STATE_ERROR;
        return st;
    }
    inst->nSteps += n;
    return st;
}

void common_save_state(const ModelInstance *inst, SavedState *s)
{
    memset(s, 0, sizeof(*s));
    strncpy(s->token, INSTANTIATION_TOKEN, sizeof(s->token) - 1);
    s->size = (unsigned long long)sizeof(*s);
    s->startTime = inst->startTime;
    s->nSteps = inst->nSteps;
    memcpy(&s->data, &inst->data, sizeof(ModelData));
}

void common_restore_state(ModelInstance *inst, const SavedState *s)
{
    inst->startTime = s->startTime;
    inst->nSteps = s->nSteps;
    memcpy(&inst->data, &s->data, sizeof(ModelData));
}

ModelStatus common_deserialize(ModelInstance *inst, const char *fn, const unsigned char *bytes,
                               size_t size, SavedState *s)
{
    char token[64];
    if (bytes == NULL || size != sizeof(SavedState)) {
        model_log(inst, MODEL_ERROR, "%s: serialized state has %lu bytes, expected %lu", fn,
                  (unsigned long)size, (unsigned long)sizeof(SavedState));
        return MODEL_ERROR;
    }
    memcpy(s, bytes, sizeof(SavedState));
    memset(token, 0, sizeof(token));
    strncpy(token, INSTANTIATION_TOKEN, sizeof(token) - 1);
    if (memcmp(token, s->token, sizeof(token)) != 0 || s->size != sizeof(SavedState)) {
        model_log(inst, MODEL_ERROR, "%s: serialized state belongs to another FMU", fn);
        return MODEL_ERROR;
    }
    return MODEL_OK;
}
