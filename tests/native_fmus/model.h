/* model.h -- what a model of tests/native_fmus provides to the shared FMI 2.0 layer (fmi2_cs.c).
 *
 * As in modelica/Reference-FMUs, a model is its equations only (model table, start values,
 * parameter check, one communication step); the FMI state machine, the checks of every call and
 * the logging are shared. Every Real, Integer (and Enumeration) and Boolean value lives in one
 * array of doubles indexed by value reference, a String in an array of fixed-size buffers, and
 * the model keeps whatever else it needs in its own state array.
 */
#ifndef NATIVE_FMUS_MODEL_H
#define NATIVE_FMUS_MODEL_H

#include <stddef.h>

typedef enum { C_PARAMETER, C_INPUT, C_OUTPUT } Causality;
typedef enum { V_FIXED, V_TUNABLE, V_CONTINUOUS, V_DISCRETE } Variability;
typedef enum { T_REAL, T_INTEGER, T_BOOLEAN, T_STRING } VariableType; /* an Enumeration is T_INTEGER */

/* The longest String value, with its terminating 0. */
#define MODEL_STRING_LEN 256

typedef struct {
    const char *name;
    Causality causality;
    Variability variability;
    double start;
    VariableType type;        /* T_REAL when left out */
    const char *start_string; /* a T_STRING's start value */
    int initial_exact;        /* an output with initial="exact": set before initialization, like a parameter */
} ModelVariable;

/* The variables, indexed by value reference (0 .. MODEL_N_VARIABLES-1): must match
 * modelDescription.xml. */
extern const ModelVariable MODEL_VARIABLES[];
extern const size_t MODEL_N_VARIABLES;
extern const size_t MODEL_N_STATES;  /* size of the model's own state array */
extern const char *const MODEL_GUID;

/* Each returns 0 when all is well, otherwise writes a message ("<what>: expected ..., got ...")
 * into msg and returns non-zero; the FMI layer then returns fmi2Error and logs it. */

/* A value for variable vr is about to be set (range checks). */
int model_check_value(size_t vr, double value, char *msg, size_t n);
/* At fmi2ExitInitializationMode: checks across parameters, initial state and outputs. */
int model_initialize(double *values, double *state, double start_time, char *msg, size_t n);
/* One communication step [t, t + h] with the inputs held; outputs at t + h. */
int model_do_step(double *values, double *state, double start_time, double t, double h, char *msg, size_t n);

/* Optional (the layer has defaults): */
/* The outputs of direct feedthrough from the inputs, called by every fmi2Get* after an fmi2Set*
 * (and after each step), as Reference-FMUs' calculateValues. Default: nothing. */
void model_calculate(double *values, char (*strings)[MODEL_STRING_LEN], double *state);
/* The time at which the model ends the simulation (after fmi2ExitInitializationMode): the step
 * that reaches it stops there and fmi2DoStep returns fmi2Discard with fmi2Terminated true and
 * fmi2LastSuccessfulTime at it, as Reference-FMUs' Stair does. Default: never (INFINITY). */
double model_end_time(const double *values, const double *state, double start_time);

#endif
