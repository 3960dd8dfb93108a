/* gil_held.c -- FMI calls made while another thread holds Python's GIL (tests/integration/test_no_interpreter.py).
 *
 * The stepping thread calls dmservo_step_while_held through ctypes.CDLL (the GIL released): it says
 * so (*flag = 5) and waits for *flag == 1. The holding thread waits for that in dmservo_wait_flag
 * (through CDLL too), then calls dmservo_hold_gil through ctypes.PyDLL, which keeps the GIL during
 * the call: it says so (*flag = 1) and holds it until the stepping thread is done (*flag = 3) or
 * timeout_ms have passed (*flag = 2). The stepping thread makes n rounds of fmi2SetReal, fmi2DoStep,
 * fmi2GetReal, fmi2GetInteger and
 * fmi2GetBoolean, and returns n if every call returned while the GIL was still held, -2 if a call
 * had to wait for it (an FMU that enters the interpreter), -1 if the holder never started, or
 * -3 - k when the call of round k failed. A regression fails the test, never hangs it.
 */
#define _POSIX_C_SOURCE 199309L /* nanosleep under -std=c99 */
#include <stddef.h>
#include <time.h>

typedef int (*set_real_fn)(void *, const unsigned *, size_t, const double *);
typedef int (*get_real_fn)(void *, const unsigned *, size_t, double *);
typedef int (*get_int_fn)(void *, const unsigned *, size_t, int *);
typedef int (*do_step_fn)(void *, double, double, int);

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

int dmservo_step_while_held(volatile int *flag, int timeout_ms, void *c, set_real_fn set_real, do_step_fn do_step,
                            get_real_fn get_real, get_int_fn get_integer, get_int_fn get_boolean, int n, double h,
                            const unsigned *vr_in, size_t n_in, const double *u, const unsigned *vr_out,
                            size_t n_out, double *y, const unsigned *vr_int, size_t n_int, int *yi,
                            const unsigned *vr_bool, size_t n_bool, int *yb) {
    int k, waited, held;
    *flag = 5;
    for (waited = 0; *flag != 1 && waited < timeout_ms; waited++) nap();
    if (*flag != 1) return -1;
    for (k = 0; k < n; k++) {
        if ((n_in && set_real(c, vr_in, n_in, u + (size_t)k * n_in)) || do_step(c, k * h, h, 1)
            || get_real(c, vr_out, n_out, y + (size_t)k * n_out)
            || (n_int && get_integer(c, vr_int, n_int, yi + (size_t)k * n_int))
            || (n_bool && get_boolean(c, vr_bool, n_bool, yb + (size_t)k * n_bool))) {
            *flag = 3;
            return -3 - k;
        }
    }
    held = *flag == 1;
    *flag = 3;
    return held ? n : -2;
}
