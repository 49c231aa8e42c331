/* model.h: what a model gives the shared FMI 2.0 co-simulation wrapper (fmi2_wrapper.c).
 * The structure follows the Modelica Reference-FMUs: one small wrapper for every model, and a
 * model file that holds only the model. Variables live in three typed arrays indexed by value
 * reference; the model's generated variable table (model_vars.h) says which is which. */
#ifndef MODEL_H
#define MODEL_H

#include <stddef.h>
#include <stdint.h>

/* causality of each variable, for the wrapper's checks (model_vars.h uses these) */
enum { CAUS_PARAMETER = 0, CAUS_INPUT = 1, CAUS_OUTPUT = 2 };

#include "model_vars.h"

typedef struct ModelData ModelData;

/* the wrapper's logger: category "logError" or "logInfo", printf-style message */
typedef void (*model_log_fn)(void *env, const char *category, const char *fmt, ...);

typedef struct {
    model_log_fn log;
    void *env;
} ModelLog;

size_t model_size(void);
void model_set_defaults(ModelData *m);
double *model_reals(ModelData *m);
int32_t *model_integers(ModelData *m);
int32_t *model_booleans(ModelData *m);
/* before the wrapper reads these real variables: the model brings any it computes only on
 * demand up to date */
void model_prepare_reals(ModelData *m, const uint32_t *vr, size_t n);

/* 0 on success, -1 on error (logged) */
int model_initialize(ModelData *m, double start_time, const ModelLog *log);
int model_do_step(ModelData *m, double time, double h, const ModelLog *log);

#endif
