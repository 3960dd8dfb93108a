/* gil_held3.c -- FMI 3.0 calls made while another thread holds Python's GIL (tests/integration/test_fmi3_editions.py).
 *
 * gil_held.c for the FMI 3.0 signatures: the stepping thread (ctypes.CDLL, the GIL released) says
 * so (*flag = 5) and waits for the holder (*flag == 1, set inside a ctypes.PyDLL call that keeps the
 * GIL); then n rounds of fmi3SetFloat64, fmi3DoStep, fmi3GetFloat64, fmi3GetInt32 and
 * fmi3GetBoolean. Returns n if every call returned while the GIL was still held, -2 if one had to
 * wait for it, -1 if the holder never started, -3 - k when a call of round k failed.
 */
#define _POSIX_C_SOURCE 199309L /* nanosleep under -std=c99 */
#include <stdbool.h>
#include <stddef.h>
#include <time.h>

typedef int (*set_f64_fn)(void *, const unsigned *, size_t, const double *, size_t);
typedef int (*get_f64_fn)(void *, const unsigned *, size_t, double *, size_t);
typedef int (*get_i32_fn)(void *, const unsigned *, size_t, int *, size_t);
typedef int (*get_bool_fn)(void *, const unsigned *, size_t, bool *, size_t);
typedef int (*do_step_fn)(void *, double, double, bool, bool *, bool *, bool *, double *);

static void nap(void) {
    struct timespec ts = {0, 1000000}; /* 1 ms */
    nanosleep(&ts, NULL);
}

int dmservo_wait_flag(volatile int *flag, int value, int timeout_ms) {
    int waited;
    for (waited = 0; *flag != value && waited < timeout_ms; waited++) nap();
    return *flag == value;
}

void dmservo_hold_gil(volatile int *flag, int timeout_ms) {
    int waited;
    *flag = 1;
    for (waited = 0; *flag == 1 && waited < timeout_ms; waited++) nap();
    if (*flag == 1) *flag = 2;
}

int dmservo_step3_while_held(volatile int *flag, int timeout_ms, void *c, set_f64_fn set_f64, do_step_fn do_step,
                             get_f64_fn get_f64, get_i32_fn get_i32, get_bool_fn get_bool, int n, double h,
                             const unsigned *vr_in, size_t n_in, const double *u, const unsigned *vr_out, size_t n_out,
                             double *y, const unsigned *vr_int, size_t n_int, int *yi, const unsigned *vr_bool,
                             size_t n_bool, bool *yb) {
    int k, waited, held;
    bool event, terminate, early;
    double last;
    *flag = 5;
    for (waited = 0; *flag != 1 && waited < timeout_ms; waited++) nap();
    if (*flag != 1) return -1;
    for (k = 0; k < n; k++) {
        if ((n_in && set_f64(c, vr_in, n_in, u + (size_t)k * n_in, n_in))
            || do_step(c, k * h, h, true, &event, &terminate, &early, &last)
            || get_f64(c, vr_out, n_out, y + (size_t)k * n_out, n_out)
            || (n_int && get_i32(c, vr_int, n_int, yi + (size_t)k * n_int, n_int))
            || (n_bool && get_bool(c, vr_bool, n_bool, yb + (size_t)k * n_bool, n_bool))) {
            *flag = 3;
            return -3 - k;
        }
    }
    held = *flag == 1;
    *flag = 3;
    return held ? n : -2;
}
