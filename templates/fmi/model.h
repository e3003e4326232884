/*
 * model.h -- interface between the fixed FMI layer (fmi2Functions.c,
 * fmi3Functions.c) and one generated model (model.c + config.h).
 *
 * This file is not a template: it is copied unchanged into every FMU.
 *
 * The FMI layer owns the instance, the call-sequence state machine, time
 * (kept as an integer count of internal steps of length FIXED_STEP), the
 * value-reference table checks and FMU-state handling.  The model only
 * implements start values, initialization, one internal step and the
 * getters/setters of its variables.  All model data live in the
 * pointer-free struct ModelData (defined in config.h), so an FMU state is
 * a byte copy of it.
 */
#ifndef RCRID_FMI_MODEL_H
#define RCRID_FMI_MODEL_H

#include <stddef.h>

#include "config.h"

/* status codes, numerically identical to fmi2Status / fmi3Status */
typedef enum {
    MODEL_OK = 0,
    MODEL_WARNING = 1,
    MODEL_DISCARD = 2,
    MODEL_ERROR = 3,
    MODEL_FATAL = 4
} ModelStatus;

/* kinds of variables, used by the FMI layer to decide when a set is legal */
typedef enum {
    KIND_PARAMETER = 1,  /* causality=parameter, variability=fixed */
    KIND_INPUT = 2,      /* causality=input */
    KIND_OUTPUT = 3,     /* causality=output (never settable) */
    KIND_INDEPENDENT = 4 /* time, value reference 0 (never settable) */
} VariableKind;

typedef enum {
    TYPE_FLOAT64 = 1,
    TYPE_INT32 = 2
} VariableType;

typedef struct {
    unsigned int vr;     /* equals the index in VARIABLE_TABLE */
    VariableType type;
    VariableKind kind;
    const char *name;
} VariableInfo;

/* interface states (bit mask), shared by FMI 2 and FMI 3 */
typedef enum {
    STATE_INSTANTIATED = 1 << 0,
    STATE_INITIALIZATION = 1 << 1,
    STATE_STEP = 1 << 2,          /* fmi2 stepComplete / fmi3 Step Mode */
    STATE_STEP_FAILED = 1 << 3,   /* a doStep returned an error */
    STATE_TERMINATED = 1 << 4,
    STATE_ERROR = 1 << 5,
    STATE_FATAL = 1 << 6
} ModelState;

typedef struct ModelInstance ModelInstance;

struct ModelInstance {
    /* owned by the FMI layer */
    char instanceName[128];
    int state;                       /* one ModelState bit */
    int loggingOn;
    double startTime;
    unsigned long long nSteps;       /* time = startTime + nSteps * FIXED_STEP */
    int stopTimeDefined;             /* set by fmi2SetupExperiment / fmi3EnterInitializationMode */
    double stopTime;                 /* doStep past it is an error (FMI 2.0.5 / 3.0.2) */
    void *fmiEnvironment;            /* FMI 3 instanceEnvironment (FMI 2: unused) */
    /* owned by the model */
    ModelData data;
};

/* ---- implemented by the FMI layer ------------------------------------ */
/* The FMI layer allocates a wrapper whose first member is the ModelInstance
 * and which also holds the importer's callbacks (copied at instantiation). */

/* log a message through the importer's logger; printf-style format */
void model_log(ModelInstance *inst, ModelStatus status, const char *fmt, ...)
#if defined(__GNUC__)
    __attribute__((format(printf, 3, 4)))
#endif
    ;

/* time of the current communication point, startTime + nSteps * FIXED_STEP */
double model_time(const ModelInstance *inst);

/* ---- implemented once in fmiCommon.c, used by both FMI layers -------- */

const char *common_state_name(int state);
/* 1 if inst->state is in mask, else log an illegal-call message and 0 */
int common_allowed(ModelInstance *inst, const char *fn, int mask);
void common_init_instance(ModelInstance *inst, const char *name);
/* back to start values, keeping name, logging flag and environment */
void common_reset_instance(ModelInstance *inst);
ModelStatus common_get_float64(ModelInstance *inst, const char *fn, const unsigned int vr[],
                               size_t nvr, double value[]);
ModelStatus common_set_float64(ModelInstance *inst, const char *fn, const unsigned int vr[],
                               size_t nvr, const double value[]);
ModelStatus common_get_int32(ModelInstance *inst, const char *fn, const unsigned int vr[],
                             size_t nvr, int value[]);
ModelStatus common_set_int32(ModelInstance *inst, const char *fn, const unsigned int vr[],
                             size_t nvr, const int value[]);
/* reject unknown value references for types without variables */
ModelStatus common_no_variables(ModelInstance *inst, const char *fn, size_t nvr);
ModelStatus common_do_step(ModelInstance *inst, const char *fn, double t, double dt);

/* FMU state: a pointer-free snapshot of time and ModelData */
typedef struct {
    char token[64];
    unsigned long long size;
    double startTime;
    unsigned long long nSteps;
    ModelData data;
} SavedState;

void common_save_state(const ModelInstance *inst, SavedState *s);
void common_restore_state(ModelInstance *inst, const SavedState *s);
/* check a serialized byte string; returns MODEL_OK and fills s, or logs */
ModelStatus common_deserialize(ModelInstance *inst, const char *fn, const unsigned char *bytes,
                               size_t size, SavedState *s);

/* ---- implemented by model.c ------------------------------------------ */

/* set all variables to their start values (instantiate and reset) */
void model_set_start_values(ModelInstance *inst);

/* called by exitInitializationMode: check parameters, derive quantities */
ModelStatus model_exit_initialization(ModelInstance *inst);

/* advance by exactly n internal steps of FIXED_STEP; n >= 1 */
ModelStatus model_do_steps(ModelInstance *inst, unsigned long long n);

ModelStatus model_get_float64(ModelInstance *inst, unsigned int vr, double *value);
ModelStatus model_set_float64(ModelInstance *inst, unsigned int vr, double value);
ModelStatus model_get_int32(ModelInstance *inst, unsigned int vr, int *value);
ModelStatus model_set_int32(ModelInstance *inst, unsigned int vr, int value);

#endif /* RCRID_FMI_MODEL_H */
