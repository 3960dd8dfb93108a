/* fmu_loop.c -- an FMU stepped from C (benchmarks/bench_plant_kernel.py): per communication step
 * fmi2SetReal of the inputs, fmi2DoStep, fmi2GetReal of the outputs, nothing else, so that the
 * time is the FMU's own. Returns 0, or 1 + k when the calls of step k failed. */
#include <stddef.h>

typedef int (*set_real_fn)(void *, const unsigned *, size_t, const double *);
typedef int (*get_real_fn)(void *, const unsigned *, size_t, double *);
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
