/* plant_replay.c: replays a torque log through the plant FMU's binary, for callgrind
 * (tools/count_plant.py builds and runs it). Usage:
 *   plant_replay BINARY GUID DIR N VR_Q0... VR_TAU... VR_PAYLOAD
 * DIR holds q0.bin (N doubles) and tau.bin (K x N doubles, row-major); the payload is
 * released (the free scenario's setting), 1 ms communication steps. */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>

#include "fmi2Functions.h"

#define MAXN 16

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                   fmi2String category, fmi2String message, ...) {
    va_list args;
    (void)env, (void)name, (void)status, (void)category;
    va_start(args, message);
    vfprintf(stderr, message, args);
    va_end(args);
    fputc('\n', stderr);
}

static double *read_doubles(const char *dir, const char *name, long *count) {
    char path[1024];
    FILE *f;
    long size;
    double *data;
    snprintf(path, sizeof path, "%s/%s", dir, name);
    f = fopen(path, "rb");
    if (!f) return NULL;
    fseek(f, 0, SEEK_END);
    size = ftell(f);
    fseek(f, 0, SEEK_SET);
    data = malloc((size_t)size);
    if (data && fread(data, 1, (size_t)size, f) != (size_t)size) data = NULL;
    fclose(f);
    *count = size / (long)sizeof(double);
    return data;
}

#define SYM(type, name) type *name = (type *)dlsym(lib, #name)

int main(int argc, char **argv) {
    fmi2ValueReference vr_q0[MAXN], vr_tau[MAXN], vr_payload;
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    fmi2Boolean off = fmi2False;
    long count, k, steps;
    double *q0, *tau, t = 0;
    void *lib;
    int n, i;
    fmi2Component c;
    if (argc < 5 || (n = atoi(argv[4])) < 1 || n > MAXN || argc != 6 + 2 * n) {
        fprintf(stderr, "usage: plant_replay BINARY GUID DIR N VR_Q0... VR_TAU... VR_PAYLOAD\n");
        return 2;
    }
    for (i = 0; i < n; ++i) {
        vr_q0[i] = (fmi2ValueReference)atol(argv[5 + i]);
        vr_tau[i] = (fmi2ValueReference)atol(argv[5 + n + i]);
    }
    vr_payload = (fmi2ValueReference)atol(argv[5 + 2 * n]);
    if (!(lib = dlopen(argv[1], RTLD_NOW))) {
        fprintf(stderr, "%s\n", dlerror());
        return 1;
    }
    q0 = read_doubles(argv[3], "q0.bin", &count);
    tau = read_doubles(argv[3], "tau.bin", &steps);
    if (!q0 || !tau || count != n) {
        fprintf(stderr, "%s: q0.bin or tau.bin missing or of the wrong size\n", argv[3]);
        return 1;
    }
    {
        SYM(fmi2InstantiateTYPE, fmi2Instantiate);
        SYM(fmi2SetupExperimentTYPE, fmi2SetupExperiment);
        SYM(fmi2EnterInitializationModeTYPE, fmi2EnterInitializationMode);
        SYM(fmi2ExitInitializationModeTYPE, fmi2ExitInitializationMode);
        SYM(fmi2SetRealTYPE, fmi2SetReal);
        SYM(fmi2SetBooleanTYPE, fmi2SetBoolean);
        SYM(fmi2DoStepTYPE, fmi2DoStep);
        c = fmi2Instantiate("plant", fmi2CoSimulation, argv[2], "", &cb, fmi2False, fmi2False);
        if (!c || fmi2SetupExperiment(c, fmi2False, 0, 0, fmi2False, 0) != fmi2OK ||
            fmi2EnterInitializationMode(c) != fmi2OK ||
            fmi2SetReal(c, vr_q0, (size_t)n, q0) != fmi2OK ||
            fmi2SetBoolean(c, &vr_payload, 1, &off) != fmi2OK ||
            fmi2ExitInitializationMode(c) != fmi2OK)
            return 1;
        for (k = 0; k < steps / n; ++k) {
            if (fmi2SetReal(c, vr_tau, (size_t)n, tau + n * k) != fmi2OK ||
                fmi2DoStep(c, t, 1e-3, fmi2True) != fmi2OK)
                return 1;
            t += 1e-3;
        }
    }
    printf("%ld steps\n", steps / n);
    return 0;
}
