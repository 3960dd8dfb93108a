/* fmi3_host.c -- a minimal FMI 3.0 co-simulation host in C, with no libpython linked or preloaded
 * (tests/interop/test_fmi3_c_host.py): fmi2_host.c for FMI 3.0.
 *
 *     fmi3_host BINARY RESOURCE_PATH TOKEN STEP N_STEPS N_IN N_OUT VR_IN... VR_OUT...
 *
 * Reads N_IN Float64 input values per step from stdin (the values at t_k, set before the step),
 * steps N_STEPS times from t = 0 with t_k = k * STEP, and prints "t y1 ... yN_OUT" (%.17g) at t = 0
 * and after every step. Log messages go to stderr. Exit codes: 2 usage, 3 dlopen, 4 dlsym,
 * 5 fmi3InstantiateCoSimulation, 6 another FMI call failed.
 */
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>

#include "fmi3Functions.h"

static void logger(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category, fmi3String message) {
    (void)env;
    fprintf(stderr, "[%s] (status %d): %s\n", category, (int)status, message);
}

#define NEED(var, type, name)                                                              \
    type *var = (type *)dlsym(lib, name);                                                  \
    if (!var) {                                                                            \
        fprintf(stderr, "fmi3_host: %s lacks %s\n", argv[1], name);                        \
        return 4;                                                                          \
    }
#define CHECK(call)                                                                        \
    if ((call) > fmi3Warning) {                                                            \
        fprintf(stderr, "fmi3_host: %s failed\n", #call);                                  \
        return 6;                                                                          \
    }

int main(int argc, char **argv) {
    void *lib;
    fmi3Instance c;
    double h, last;
    long n, k;
    int n_in, n_out, i;
    fmi3Boolean event, terminate_, early;
    fmi3ValueReference *vr_in, *vr_out;
    fmi3Float64 *u, *y;
    if (argc < 8) {
        fprintf(stderr, "usage: %s BINARY RESOURCE_PATH TOKEN STEP N_STEPS N_IN N_OUT VR_IN... VR_OUT...\n", argv[0]);
        return 2;
    }
    h = atof(argv[4]);
    n = atol(argv[5]);
    n_in = atoi(argv[6]);
    n_out = atoi(argv[7]);
    if (argc != 8 + n_in + n_out) {
        fprintf(stderr, "fmi3_host: expected %d value references\n", n_in + n_out);
        return 2;
    }
    vr_in = calloc((size_t)n_in + 1, sizeof *vr_in);
    vr_out = calloc((size_t)n_out + 1, sizeof *vr_out);
    u = calloc((size_t)n_in + 1, sizeof *u);
    y = calloc((size_t)n_out + 1, sizeof *y);
    for (i = 0; i < n_in; i++) vr_in[i] = (fmi3ValueReference)atol(argv[8 + i]);
    for (i = 0; i < n_out; i++) vr_out[i] = (fmi3ValueReference)atol(argv[8 + n_in + i]);

    if (!(lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL))) {
        fprintf(stderr, "fmi3_host: %s\n", dlerror());
        return 3;
    }
    {
        NEED(instantiate, fmi3InstantiateCoSimulationTYPE, "fmi3InstantiateCoSimulation")
        NEED(enter, fmi3EnterInitializationModeTYPE, "fmi3EnterInitializationMode")
        NEED(exit_, fmi3ExitInitializationModeTYPE, "fmi3ExitInitializationMode")
        NEED(set_f64, fmi3SetFloat64TYPE, "fmi3SetFloat64")
        NEED(get_f64, fmi3GetFloat64TYPE, "fmi3GetFloat64")
        NEED(do_step, fmi3DoStepTYPE, "fmi3DoStep")
        NEED(terminate, fmi3TerminateTYPE, "fmi3Terminate")
        NEED(free_instance, fmi3FreeInstanceTYPE, "fmi3FreeInstance")
        if (!(c = instantiate("host", argv[3], argv[2], fmi3False, fmi3False, fmi3False, fmi3False, NULL, 0, NULL,
                              logger, NULL))) {
            fprintf(stderr, "fmi3_host: fmi3InstantiateCoSimulation returned NULL\n");
            return 5;
        }
        CHECK(enter(c, fmi3False, 0.0, 0.0, fmi3False, 0.0))
        CHECK(exit_(c))
        CHECK(get_f64(c, vr_out, (size_t)n_out, y, (size_t)n_out))
        printf("%.17g", 0.0);
        for (i = 0; i < n_out; i++) printf(" %.17g", y[i]);
        printf("\n");
        for (k = 0; k < n; k++) {
            for (i = 0; i < n_in; i++)
                if (scanf("%lf", &u[i]) != 1) {
                    fprintf(stderr, "fmi3_host: stdin ended at step %ld\n", k);
                    return 2;
                }
            if (n_in) CHECK(set_f64(c, vr_in, (size_t)n_in, u, (size_t)n_in))
            CHECK(do_step(c, (double)k * h, h, fmi3True, &event, &terminate_, &early, &last))
            CHECK(get_f64(c, vr_out, (size_t)n_out, y, (size_t)n_out))
            printf("%.17g", (double)(k + 1) * h);
            for (i = 0; i < n_out; i++) printf(" %.17g", y[i]);
            printf("\n");
        }
        CHECK(terminate(c))
        free_instance(c);
    }
    free(vr_in);
    free(vr_out);
    free(u);
    free(y);
    return 0;
}
