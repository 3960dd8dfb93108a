/* DirectFeedthrough.c -- each output is its input at once, for every FMI 2.0 type, as
 * Reference-FMUs' Feedthrough: outputs of direct feedthrough, declared in the ModelStructure
 * (each output depends on its input) and computed on every fmi2Get* after an fmi2Set*:
 *
 *     y(t) = u(t)     for a continuous and a discrete Real, an Integer, a Boolean, a String and
 *                     an Enumeration
 *
 * A master that honours the declaration passes u's value of the same communication point on.
 */
#include <stdio.h>
#include <string.h>

#include "model.h"

enum {
    REAL_CONTINUOUS_IN, REAL_CONTINUOUS_OUT, REAL_DISCRETE_IN, REAL_DISCRETE_OUT, INTEGER_IN, INTEGER_OUT,
    BOOLEAN_IN, BOOLEAN_OUT, STRING_IN, STRING_OUT, ENUMERATION_IN, ENUMERATION_OUT, N_VARS
};
#define START "Set me!"

const ModelVariable MODEL_VARIABLES[] = {
    [REAL_CONTINUOUS_IN] = {"real_continuous_in", C_INPUT, V_CONTINUOUS, 0.0},
    [REAL_CONTINUOUS_OUT] = {"real_continuous_out", C_OUTPUT, V_CONTINUOUS, 0.0},
    [REAL_DISCRETE_IN] = {"real_discrete_in", C_INPUT, V_DISCRETE, 0.0},
    [REAL_DISCRETE_OUT] = {"real_discrete_out", C_OUTPUT, V_DISCRETE, 0.0},
    [INTEGER_IN] = {"integer_in", C_INPUT, V_DISCRETE, 0.0, .type = T_INTEGER},
    [INTEGER_OUT] = {"integer_out", C_OUTPUT, V_DISCRETE, 0.0, .type = T_INTEGER},
    [BOOLEAN_IN] = {"boolean_in", C_INPUT, V_DISCRETE, 0.0, .type = T_BOOLEAN},
    [BOOLEAN_OUT] = {"boolean_out", C_OUTPUT, V_DISCRETE, 0.0, .type = T_BOOLEAN},
    [STRING_IN] = {"string_in", C_INPUT, V_DISCRETE, 0.0, .type = T_STRING, .start_string = START},
    [STRING_OUT] = {"string_out", C_OUTPUT, V_DISCRETE, 0.0, .type = T_STRING, .start_string = START},
    [ENUMERATION_IN] = {"enumeration_in", C_INPUT, V_DISCRETE, 1.0, .type = T_INTEGER},
    [ENUMERATION_OUT] = {"enumeration_out", C_OUTPUT, V_DISCRETE, 1.0, .type = T_INTEGER},
};
const size_t MODEL_N_VARIABLES = N_VARS;
const char *const MODEL_GUID = "{c4e2a9d1-5b7f-4e38-a061-2f9d8c3b7e15}";
const size_t MODEL_N_STATES = 0;

int model_check_value(size_t vr, double value, char *msg, size_t n) {
    if (vr == ENUMERATION_IN && (value < 1.0 || value > 2.0)) {
        snprintf(msg, n, "enumeration_in = %g: expected 1 (Option1) or 2 (Option2)", value);
        return 1;
    }
    return 0;
}

int model_initialize(double *values, double *state, double start_time, char *msg, size_t n) {
    (void)values, (void)state, (void)start_time, (void)msg, (void)n;
    return 0;
}

void model_calculate(double *v, char (*strings)[MODEL_STRING_LEN], double *state) {
    (void)state;
    v[REAL_CONTINUOUS_OUT] = v[REAL_CONTINUOUS_IN];
    v[REAL_DISCRETE_OUT] = v[REAL_DISCRETE_IN];
    v[INTEGER_OUT] = v[INTEGER_IN];
    v[BOOLEAN_OUT] = v[BOOLEAN_IN];
    memcpy(strings[STRING_OUT], strings[STRING_IN], MODEL_STRING_LEN); /* both hold 0-terminated text */
    v[ENUMERATION_OUT] = v[ENUMERATION_IN];
}

int model_do_step(double *values, double *state, double start_time, double t, double h, char *msg, size_t n) {
    (void)values, (void)state, (void)start_time, (void)t, (void)h, (void)msg, (void)n;
    return 0; /* nothing evolves: the outputs follow the inputs (model_calculate) */
}
