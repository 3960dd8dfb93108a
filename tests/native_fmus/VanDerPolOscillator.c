/* VanDerPolOscillator.c -- the Van der Pol oscillator, as Reference-FMUs' VanDerPol: two
 * states that are outputs with initial="exact", so that a master sets their start before
 * initialization (FMI 2.0 allows it for initial="exact" and "approx", whatever the causality).
 *
 *     x0' = x1,   x1' = mu (1 - x0^2) x1 - x0       (x0, x1 dimensionless; mu a fixed parameter)
 *
 * Each communication step is integrated by classic Runge-Kutta in equal substeps of at most
 * 10 ms (the count rounded up).
 */
#include <math.h>
#include <stdio.h>

#include "model.h"

enum { X0, X1, MU, N_VARS };

const ModelVariable MODEL_VARIABLES[] = {
    [X0] = {"x0", C_OUTPUT, V_CONTINUOUS, 2.0, .initial_exact = 1},
    [X1] = {"x1", C_OUTPUT, V_CONTINUOUS, 0.0, .initial_exact = 1},
    [MU] = {"mu", C_PARAMETER, V_FIXED, 1.0},
};
const size_t MODEL_N_VARIABLES = N_VARS;
const char *const MODEL_GUID = "{8d2f6a4c-1e9b-4c57-b3a0-7e5d9f2c6b18}";
const size_t MODEL_N_STATES = 0;

int model_check_value(size_t vr, double value, char *msg, size_t n) {
    if (vr == MU && value < 0.0) {
        snprintf(msg, n, "mu = %g: expected a value >= 0", value);
        return 1;
    }
    return 0;
}

int model_initialize(double *values, double *state, double start_time, char *msg, size_t n) {
    (void)values, (void)state, (void)start_time, (void)msg, (void)n;
    return 0;
}

static void derivatives(double mu, const double x[2], double dx[2]) {
    dx[0] = x[1];
    dx[1] = mu * (1.0 - x[0] * x[0]) * x[1] - x[0];
}

int model_do_step(double *v, double *state, double start_time, double t, double h, char *msg, size_t n) {
    (void)state, (void)start_time, (void)t, (void)msg, (void)n;
    const int substeps = (int)ceil(h / 0.01 - 1e-9);
    const double dt = h / substeps;
    double x[2] = {v[X0], v[X1]};
    for (int i = 0; i < substeps; ++i) {
        double k1[2], k2[2], k3[2], k4[2], y[2];
        derivatives(v[MU], x, k1);
        for (int j = 0; j < 2; ++j) y[j] = x[j] + 0.5 * dt * k1[j];
        derivatives(v[MU], y, k2);
        for (int j = 0; j < 2; ++j) y[j] = x[j] + 0.5 * dt * k2[j];
        derivatives(v[MU], y, k3);
        for (int j = 0; j < 2; ++j) y[j] = x[j] + dt * k3[j];
        derivatives(v[MU], y, k4);
        for (int j = 0; j < 2; ++j) x[j] += dt / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j]);
    }
    v[X0] = x[0];
    v[X1] = x[1];
    return 0;
}
