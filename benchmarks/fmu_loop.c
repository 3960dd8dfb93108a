/* fmu_loop.c -- FMUs called from C (benchmarks/bench_plant_kernel.py, benchmarks/bench_fmu_calls.py),
 * so that a time is the FMU's own, with no interpreter of the caller's between the calls.
 *
 * dmservo_fmu_loop: per communication step fmi2SetReal of the inputs, fmi2DoStep, fmi2GetReal of
 * the outputs. dmservo_fmu_calls: n calls of one kind alone (0 fmi2DoStep, 1 fmi2SetReal of the
 * inputs, 2 fmi2GetReal of the outputs, 3 fmi2GetInteger, 4 fmi2GetBoolean), the steps contiguous
 * from t0. Each returns 0, or 1 + k when call k failed. */
#include <stddef.h>

typedef int (*set_real_fn)(void *, const unsigned *, size_t, const double *);
typedef int (*get_real_fn)(void *, const unsigned *, size_t, double *);
typedef int (*get_int_fn)(void *, const unsigned *, size_t, int *);
typedef int (*do_step_fn)(void *, double, double, int);

int dmservo_fmu_loop(void *c, set_real_fn set_real, do_step_fn do_step, get_real_fn get_real, int n, double h,
                     const unsigned *vr_in, size_t n_in, const double *u, const unsigned *vr_out, size_t n_out,
                     double *y) {
    int k;
    for (k = 0; k < n; k++)
        if (set_real(c, vr_in, n_in, u + (size_t)k * n_in) || do_step(c, k * h, h, 1)
            || get_real(c, vr_out, n_out, y + (size_t)k * n_out))
            return 1 + k;
    return 0;
}

int dmservo_fmu_calls(void *c, int kind, void *fn, int n, double t0, double h, const unsigned *vr, size_t nvr,
                      double *values, int *ints) {
    int k, s = 0;
    for (k = 0; k < n && !s; k++) {
        switch (kind) {
        case 0: s = ((do_step_fn)fn)(c, t0 + k * h, h, 1); break;
        case 1: s = ((set_real_fn)fn)(c, vr, nvr, values); break;
        case 2: s = ((get_real_fn)fn)(c, vr, nvr, values); break;
        default: s = ((get_int_fn)fn)(c, vr, nvr, ints);
        }
    }
    return s ? k : 0;
}
