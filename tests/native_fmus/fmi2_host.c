/* fmi2_host.c -- a minimal FMI 2.0 co-simulation host in C, as a partner's tool would be: it
 * dlopens the FMU's binary, with no libpython linked or preloaded (tests/interop/test_c_host.py).
 *
 *     fmi2_host BINARY RESOURCE_URI GUID STEP N_STEPS N_IN N_OUT VR_IN... VR_OUT...
 *
 * Reads N_IN input values per step from stdin (the values at t_k, set before the step), steps
 * N_STEPS times from t = 0 with t_k = k * STEP, and prints "t y1 ... yN_OUT" (%.17g) at t = 0 and
 * after every step. Log messages go to stderr; FMI2_HOST_LOGGING_ON set in the environment
 * instantiates with loggingOn. The host has SIGINT, SIGPIPE and SIGXFSZ handlers of its own (Python's
 * own start would ignore SIGPIPE and SIGXFSZ and take SIGINT), and exits with 7 if instantiating the
 * FMU, which may start Python in the process, replaced one. Exit codes: 2 usage, 3 dlopen, 4 dlsym,
 * 5 fmi2Instantiate, 6 another FMI call failed, 7 the signal handlers replaced.
 */
#define _XOPEN_SOURCE 700 /* sigaction, SIGXFSZ */
#include <dlfcn.h>
#include <signal.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                   fmi2String message, ...) {
    va_list ap;
    (void)env;
    fprintf(stderr, "[%s] %s (status %d): ", category, name, (int)status);
    va_start(ap, message);
    vfprintf(stderr, message, ap);
    va_end(ap);
    fputc('\n', stderr);
}

static void host_handler(int signum) { (void)signum; }

/* 1 if the handler of signum is still host_handler */
static int handler_kept(int signum) {
    struct sigaction now;
    return sigaction(signum, NULL, &now) == 0 && now.sa_handler == host_handler;
}

#define NEED(var, type, name)                                                              \
    type *var = (type *)dlsym(lib, name);                                                  \
    if (!var) {                                                                            \
        fprintf(stderr, "fmi2_host: %s lacks %s\n", argv[1], name);                        \
        return 4;                                                                          \
    }
#define CHECK(call)                                                                        \
    if ((call) > fmi2Warning) {                                                            \
        fprintf(stderr, "fmi2_host: %s failed\n", #call);                                  \
        return 6;                                                                          \
    }

int main(int argc, char **argv) {
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    void *lib;
    fmi2Component c;
    double h, t = 0.0;
    long n, k;
    int n_in, n_out, i;
    fmi2ValueReference *vr_in, *vr_out;
    fmi2Real *u, *y;
    if (argc < 8) {
        fprintf(stderr, "usage: %s BINARY RESOURCE_URI GUID STEP N_STEPS N_IN N_OUT VR_IN... VR_OUT...\n", argv[0]);
        return 2;
    }
    h = atof(argv[4]);
    n = atol(argv[5]);
    n_in = atoi(argv[6]);
    n_out = atoi(argv[7]);
    if (argc != 8 + n_in + n_out) {
        fprintf(stderr, "fmi2_host: expected %d value references\n", n_in + n_out);
        return 2;
    }
    vr_in = calloc((size_t)n_in + 1, sizeof *vr_in);
    vr_out = calloc((size_t)n_out + 1, sizeof *vr_out);
    u = calloc((size_t)n_in + 1, sizeof *u);
    y = calloc((size_t)n_out + 1, sizeof *y);
    for (i = 0; i < n_in; i++) vr_in[i] = (fmi2ValueReference)atol(argv[8 + i]);
    for (i = 0; i < n_out; i++) vr_out[i] = (fmi2ValueReference)atol(argv[8 + n_in + i]);

    if (!(lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL))) {
        fprintf(stderr, "fmi2_host: %s\n", dlerror());
        return 3;
    }
    {
        NEED(instantiate, fmi2InstantiateTYPE, "fmi2Instantiate")
        NEED(setup, fmi2SetupExperimentTYPE, "fmi2SetupExperiment")
        NEED(enter, fmi2EnterInitializationModeTYPE, "fmi2EnterInitializationMode")
        NEED(exit_, fmi2ExitInitializationModeTYPE, "fmi2ExitInitializationMode")
        NEED(set_real, fmi2SetRealTYPE, "fmi2SetReal")
        NEED(get_real, fmi2GetRealTYPE, "fmi2GetReal")
        NEED(do_step, fmi2DoStepTYPE, "fmi2DoStep")
        NEED(terminate, fmi2TerminateTYPE, "fmi2Terminate")
        NEED(free_instance, fmi2FreeInstanceTYPE, "fmi2FreeInstance")
        fmi2Boolean logging_on = getenv("FMI2_HOST_LOGGING_ON") ? fmi2True : fmi2False;
        struct sigaction own;
        memset(&own, 0, sizeof own);
        own.sa_handler = host_handler;
        sigemptyset(&own.sa_mask);
        if (sigaction(SIGINT, &own, NULL) || sigaction(SIGPIPE, &own, NULL) || sigaction(SIGXFSZ, &own, NULL)) return 2;
        if (!(c = instantiate("host", fmi2CoSimulation, argv[3], argv[2], &cb, fmi2False, logging_on))) {
            fprintf(stderr, "fmi2_host: fmi2Instantiate returned NULL\n");
            return 5;
        }
        if (!handler_kept(SIGINT) || !handler_kept(SIGPIPE) || !handler_kept(SIGXFSZ)) {
            fprintf(stderr, "fmi2_host: fmi2Instantiate replaced the host's signal handlers\n");
            return 7;
        }
        CHECK(setup(c, fmi2False, 0.0, 0.0, fmi2False, 0.0))
        CHECK(enter(c))
        CHECK(exit_(c))
        CHECK(get_real(c, vr_out, (size_t)n_out, y))
        printf("%.17g", t);
        for (i = 0; i < n_out; i++) printf(" %.17g", y[i]);
        printf("\n");
        for (k = 0; k < n; k++) {
            for (i = 0; i < n_in; i++)
                if (scanf("%lf", &u[i]) != 1) {
                    fprintf(stderr, "fmi2_host: stdin ended at step %ld\n", k);
                    return 2;
                }
            if (n_in) CHECK(set_real(c, vr_in, (size_t)n_in, u))
            t = (double)k * h;
            CHECK(do_step(c, t, h, fmi2True))
            CHECK(get_real(c, vr_out, (size_t)n_out, y))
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
