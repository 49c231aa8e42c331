/* fmi2_wrapper.c: a small FMI 2.0 co-simulation wrapper shared by every model (model.h).
 * It keeps the instance's life cycle (instantiated, initialisation, stepping, terminated),
 * checks who may set what and when, routes values by value reference into the model's typed
 * arrays, and logs through the importer's logger. FMU state get/set, directional derivatives
 * and input derivatives are not supported (the model description says so). */
#include <stdarg.h>
#include <stdio.h>
#include <string.h>

#include "fmi2Functions.h"
#include "model.h"

typedef enum { ST_INSTANTIATED, ST_INIT, ST_STEP, ST_TERMINATED, ST_ERROR } State;

typedef struct {
    fmi2CallbackFunctions cb;
    fmi2String name;
    fmi2Boolean logging;
    State state;
    double time;
    double start_time;
    ModelLog log;
    ModelData *model;
    char name_buf[128];
} Instance;

static void wrapper_log(void *env, const char *category, const char *fmt, ...) {
    Instance *inst = (Instance *)env;
    char msg[512], escaped[1024];
    size_t i, j;
    va_list ap;
    const int is_error = strcmp(category, "logError") == 0;
    if (!inst->cb.logger || (!is_error && !inst->logging)) return;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    /* the message goes as the format itself (importers written in other languages often cannot
     * read C varargs), so a literal % is doubled */
    for (i = 0, j = 0; msg[i] && j + 2 < sizeof escaped; ++i) {
        if (msg[i] == '%') escaped[j++] = '%';
        escaped[j++] = msg[i];
    }
    escaped[j] = 0;
    inst->cb.logger(inst->cb.componentEnvironment, inst->name, is_error ? fmi2Error : fmi2OK,
                    category, escaped);
}

static fmi2Status fail(Instance *inst, const char *fmt, const char *what) {
    wrapper_log(inst, "logError", fmt, what);
    return fmi2Error;
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t n,
                               const fmi2String categories[]) {
    (void)n;
    (void)categories;
    ((Instance *)c)->logging = loggingOn;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                              fmi2Boolean loggingOn) {
    Instance *inst;
    (void)fmuResourceLocation;
    (void)visible;
    if (!functions || !functions->allocateMemory || !functions->freeMemory) return NULL;
    inst = (Instance *)functions->allocateMemory(1, sizeof(Instance));
    if (!inst) return NULL;
    inst->cb = *functions;
    strncpy(inst->name_buf, instanceName ? instanceName : "instance", sizeof inst->name_buf - 1);
    inst->name = inst->name_buf;
    inst->logging = loggingOn;
    inst->log.log = wrapper_log;
    inst->log.env = inst;
    if (fmuType != fmi2CoSimulation) {
        wrapper_log(inst, "logError", "only co-simulation is supported");
        functions->freeMemory(inst);
        return NULL;
    }
    if (!fmuGUID || strcmp(fmuGUID, MODEL_GUID) != 0) {
        wrapper_log(inst, "logError", "GUID %s does not match this binary's %s",
                    fmuGUID ? fmuGUID : "(null)", MODEL_GUID);
        functions->freeMemory(inst);
        return NULL;
    }
    inst->model = (ModelData *)functions->allocateMemory(1, model_size());
    if (!inst->model) {
        functions->freeMemory(inst);
        return NULL;
    }
    model_set_defaults(inst->model);
    inst->state = ST_INSTANTIATED;
    return inst;
}

void fmi2FreeInstance(fmi2Component c) {
    Instance *inst = (Instance *)c;
    if (!inst) return;
    inst->cb.freeMemory(inst->model);
    inst->cb.freeMemory(inst);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined,
                               fmi2Real tolerance, fmi2Real startTime,
                               fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    Instance *inst = (Instance *)c;
    (void)toleranceDefined;
    (void)tolerance;
    (void)stopTimeDefined;
    (void)stopTime;
    if (inst->state != ST_INSTANTIATED)
        return fail(inst, "%s: only after fmi2Instantiate", "fmi2SetupExperiment");
    inst->start_time = startTime;
    inst->time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    Instance *inst = (Instance *)c;
    if (inst->state != ST_INSTANTIATED)
        return fail(inst, "%s: only after fmi2Instantiate", "fmi2EnterInitializationMode");
    inst->state = ST_INIT;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    Instance *inst = (Instance *)c;
    if (inst->state != ST_INIT)
        return fail(inst, "%s: not in initialisation mode", "fmi2ExitInitializationMode");
    if (model_initialize(inst->model, inst->start_time, &inst->log) != 0) {
        inst->state = ST_ERROR;
        return fmi2Error;
    }
    inst->state = ST_STEP;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) {
    ((Instance *)c)->state = ST_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c) {
    Instance *inst = (Instance *)c;
    model_set_defaults(inst->model);
    inst->state = ST_INSTANTIATED;
    inst->time = inst->start_time = 0;
    return fmi2OK;
}

/* -- values ------------------------------------------------------------------------------- */

static fmi2Status check_vrs(Instance *inst, const fmi2ValueReference vr[], size_t n,
                            size_t count, const char *what) {
    size_t k;
    if (n && !vr) return fail(inst, "%s: no value references", what);
    for (k = 0; k < n; ++k) {
        if (vr[k] >= count) {
            wrapper_log(inst, "logError", "%s: unknown value reference %u", what,
                        (unsigned)vr[k]);
            return fmi2Error;
        }
    }
    return fmi2OK;
}

/* parameters: before initialisation is done; inputs: any time before termination */
static fmi2Status check_settable(Instance *inst, const signed char *causality,
                                 const char *const *names, const fmi2ValueReference vr[],
                                 size_t n) {
    size_t k;
    for (k = 0; k < n; ++k) {
        const int cz = causality[vr[k]];
        if (cz == CAUS_OUTPUT) {
            wrapper_log(inst, "logError", "%s is an output and cannot be set", names[vr[k]]);
            return fmi2Error;
        }
        if (cz == CAUS_PARAMETER && inst->state != ST_INSTANTIATED && inst->state != ST_INIT) {
            wrapper_log(inst, "logError", "parameter %s can only be set before initialisation",
                        names[vr[k]]);
            return fmi2Error;
        }
    }
    if (inst->state == ST_TERMINATED || inst->state == ST_ERROR)
        return fail(inst, "%s: the instance is terminated or in error", "set");
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                       fmi2Real value[]) {
    Instance *inst = (Instance *)c;
    const double *r = model_reals(inst->model);
    size_t k;
    if (check_vrs(inst, vr, n, MODEL_NR, "fmi2GetReal") != fmi2OK) return fmi2Error;
    model_prepare_reals(inst->model, vr, n);
    for (k = 0; k < n; ++k) value[k] = r[vr[k]];
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                          fmi2Integer value[]) {
    Instance *inst = (Instance *)c;
    const int32_t *v = model_integers(inst->model);
    size_t k;
    if (check_vrs(inst, vr, n, MODEL_NI, "fmi2GetInteger") != fmi2OK) return fmi2Error;
    for (k = 0; k < n; ++k) value[k] = v[vr[k]];
    return fmi2OK;
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                          fmi2Boolean value[]) {
    Instance *inst = (Instance *)c;
    const int32_t *v = model_booleans(inst->model);
    size_t k;
    if (check_vrs(inst, vr, n, MODEL_NB, "fmi2GetBoolean") != fmi2OK) return fmi2Error;
    for (k = 0; k < n; ++k) value[k] = v[vr[k]] ? fmi2True : fmi2False;
    return fmi2OK;
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                         fmi2String value[]) {
    (void)vr;
    (void)value;
    if (n == 0) return fmi2OK;
    return fail((Instance *)c, "%s: the model has no string variables", "fmi2GetString");
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                       const fmi2Real value[]) {
    Instance *inst = (Instance *)c;
    double *r = model_reals(inst->model);
    size_t k;
    if (check_vrs(inst, vr, n, MODEL_NR, "fmi2SetReal") != fmi2OK ||
        check_settable(inst, model_real_causality, model_real_names, vr, n) != fmi2OK)
        return fmi2Error;
    for (k = 0; k < n; ++k) r[vr[k]] = value[k];
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                          const fmi2Integer value[]) {
    Instance *inst = (Instance *)c;
    int32_t *v = model_integers(inst->model);
    size_t k;
    if (check_vrs(inst, vr, n, MODEL_NI, "fmi2SetInteger") != fmi2OK ||
        check_settable(inst, model_integer_causality, model_integer_names, vr, n) != fmi2OK)
        return fmi2Error;
    for (k = 0; k < n; ++k) v[vr[k]] = value[k];
    return fmi2OK;
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                          const fmi2Boolean value[]) {
    Instance *inst = (Instance *)c;
    int32_t *v = model_booleans(inst->model);
    size_t k;
    if (check_vrs(inst, vr, n, MODEL_NB, "fmi2SetBoolean") != fmi2OK ||
        check_settable(inst, model_boolean_causality, model_boolean_names, vr, n) != fmi2OK)
        return fmi2Error;
    for (k = 0; k < n; ++k) v[vr[k]] = value[k] ? 1 : 0;
    return fmi2OK;
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                         const fmi2String value[]) {
    (void)vr;
    (void)value;
    if (n == 0) return fmi2OK;
    return fail((Instance *)c, "%s: the model has no string variables", "fmi2SetString");
}

/* -- not supported ------------------------------------------------------------------------ */

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s) {
    (void)s;
    return fail((Instance *)c, "%s is not supported", "fmi2GetFMUstate");
}
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) {
    (void)s;
    return fail((Instance *)c, "%s is not supported", "fmi2SetFMUstate");
}
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s) {
    (void)s;
    return fail((Instance *)c, "%s is not supported", "fmi2FreeFMUstate");
}
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *n) {
    (void)s;
    (void)n;
    return fail((Instance *)c, "%s is not supported", "fmi2SerializedFMUstateSize");
}
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n) {
    (void)s;
    (void)b;
    (void)n;
    return fail((Instance *)c, "%s is not supported", "fmi2SerializeFMUstate");
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n,
                                   fmi2FMUstate *s) {
    (void)b;
    (void)n;
    (void)s;
    return fail((Instance *)c, "%s is not supported", "fmi2DeSerializeFMUstate");
}
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[],
                                        size_t nu, const fmi2ValueReference z[], size_t nz,
                                        const fmi2Real dv[], fmi2Real dz[]) {
    (void)u;
    (void)nu;
    (void)z;
    (void)nz;
    (void)dv;
    (void)dz;
    return fail((Instance *)c, "%s is not supported", "fmi2GetDirectionalDerivative");
}
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                       size_t n, const fmi2Integer order[],
                                       const fmi2Real value[]) {
    (void)vr;
    (void)n;
    (void)order;
    (void)value;
    return fail((Instance *)c, "%s is not supported", "fmi2SetRealInputDerivatives");
}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                        size_t n, const fmi2Integer order[], fmi2Real value[]) {
    (void)vr;
    (void)n;
    (void)order;
    (void)value;
    return fail((Instance *)c, "%s is not supported", "fmi2GetRealOutputDerivatives");
}

/* -- stepping ----------------------------------------------------------------------------- */

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    Instance *inst = (Instance *)c;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (inst->state != ST_STEP)
        return fail(inst, "%s: not initialised, terminated or in error", "fmi2DoStep");
    if (model_do_step(inst->model, currentCommunicationPoint, communicationStepSize,
                      &inst->log) != 0) {
        return fmi2Error; /* the state is left as it was before the step */
    }
    inst->time = currentCommunicationPoint + communicationStepSize;
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    return fail((Instance *)c, "%s: steps are synchronous", "fmi2CancelStep");
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    (void)s;
    (void)c;
    *value = fmi2OK;
    return fmi2OK;
}
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    Instance *inst = (Instance *)c;
    if (s == fmi2LastSuccessfulTime) {
        *value = inst->time;
        return fmi2OK;
    }
    return fmi2Discard;
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    (void)c;
    (void)s;
    (void)value;
    return fmi2Discard;
}
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    (void)c;
    if (s == fmi2Terminated) {
        *value = fmi2False;
        return fmi2OK;
    }
    return fmi2Discard;
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    (void)c;
    (void)s;
    (void)value;
    return fmi2Discard;
}
