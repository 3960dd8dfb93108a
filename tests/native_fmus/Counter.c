/* Counter.c -- counts the seconds and ends the simulation when the count reaches 10, as
 * Reference-FMUs' Stair does: an FMU that stops a run legally.
 *
 *     counter(t) = counter(t_0) + floor(t - t_0)     (an Integer output, held between seconds)
 *
 * counter(t_0) is the output's start value, settable before initialization (initial="exact",
 * below 10). The step that reaches t_0 + 10 - counter(t_0) stops there: fmi2DoStep returns
 * fmi2Discard, fmi2Terminated is true and fmi2LastSuccessfulTime is that time (fmi2_cs.c).
 */
#include <math.h>
#include <stdio.h>

#include "model.h"

enum { COUNTER, N_VARS };
#define LAST 10.0 /* the count at which the simulation ends */

const ModelVariable MODEL_VARIABLES[] = {
    [COUNTER] = {"counter", C_OUTPUT, V_DISCRETE, 1.0, .type = T_INTEGER, .initial_exact = 1},
};
const size_t MODEL_N_VARIABLES = N_VARS;
const char *const MODEL_GUID = "{3f1b7d5e-2c48-4a6f-9e0d-8b1c2a7f4e63}";

enum { S_FIRST, N_S }; /* counter(t_0) */
const size_t MODEL_N_STATES = N_S;

int model_check_value(size_t vr, double value, char *msg, size_t n) {
    if (vr == COUNTER && value >= LAST) {
        snprintf(msg, n, "counter = %g: expected a value below %g (the count that ends the simulation)", value, LAST);
        return 1;
    }
    return 0;
}

int model_initialize(double *values, double *state, double start_time, char *msg, size_t n) {
    (void)start_time;
    (void)msg;
    (void)n;
    state[S_FIRST] = values[COUNTER];
    return 0;
}

int model_do_step(double *values, double *state, double start_time, double t, double h, char *msg, size_t n) {
    (void)msg;
    (void)n;
    values[COUNTER] = state[S_FIRST] + floor(t + h - start_time + 1e-9);
    return 0;
}

double model_end_time(const double *values, const double *state, double start_time) {
    (void)values;
    return start_time + LAST - state[S_FIRST];
}
