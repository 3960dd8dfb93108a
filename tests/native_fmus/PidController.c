/* PidController.c -- a plain sampled PID controller honouring the controller interface
 * (fmus/INTERFACE.md, "Controller": inputs theta_ref, theta_m in rad, output u in V), as a
 * controller from "another generator" would, in place of AcacController.
 *
 * At each sample instant t_k = t_0 + k Ts (counted, not accumulated) it reads the inputs and
 * publishes at once, for [t_k, t_k + Ts):
 *
 *     err(k) = theta_ref(k) - theta_m(k)
 *     u(k)   = clamp(k_p err(k) + I(k) + k_d (err(k) - err(k-1)) / Ts, +-u_max)
 *     I(k)   = I(k-1) + k_i Ts err(k), not integrated while saturated in the same direction
 *
 * (conditional integration against windup; err(-1) = err(0): no derivative kick). The output u
 * is declared discrete, so a master that honours variability (the project's Gauss-Seidel) passes
 * it on at once, like the ACAC controller's. A communication step must not cross a sample
 * instant (the same timing contract as AcacController), otherwise fmi2DoStep returns fmi2Error.
 */
#include <math.h>
#include <stdio.h>

#include "model.h"

enum { THETA_REF, THETA_M, U, E, TS, K_P, K_I, K_DD, U_MAX, N_VARS };

const ModelVariable MODEL_VARIABLES[] = {
    [THETA_REF] = {"theta_ref", C_INPUT, V_CONTINUOUS, 0.0},
    [THETA_M] = {"theta_m", C_INPUT, V_CONTINUOUS, 0.0},
    [U] = {"u", C_OUTPUT, V_DISCRETE, 0.0},
    [E] = {"e", C_OUTPUT, V_DISCRETE, 0.0},
    [TS] = {"Ts", C_PARAMETER, V_FIXED, 0.01},
    [K_P] = {"k_p", C_PARAMETER, V_TUNABLE, 300.0},
    [K_I] = {"k_i", C_PARAMETER, V_TUNABLE, 1500.0},
    [K_DD] = {"k_d", C_PARAMETER, V_TUNABLE, 12.0},
    [U_MAX] = {"u_max", C_PARAMETER, V_TUNABLE, 50.0},
};
const size_t MODEL_N_VARIABLES = N_VARS;
const char *const MODEL_GUID = "{9a4d7c21-6e0b-4f83-a5d2-1b8c3e7f0a64}";

enum { S_K, S_INTEGRAL, S_ERR_PREV, N_S }; /* next sample index, I(k-1), err(k-1) */
const size_t MODEL_N_STATES = N_S;

int model_check_value(size_t vr, double value, char *msg, size_t n) {
    if ((vr == TS || vr == U_MAX) && value <= 0.0) {
        snprintf(msg, n, "%s = %g: expected a value > 0", MODEL_VARIABLES[vr].name, value);
        return 1;
    }
    if ((vr == K_P || vr == K_I || vr == K_DD) && value < 0.0) {
        snprintf(msg, n, "%s = %g: expected a value >= 0", MODEL_VARIABLES[vr].name, value);
        return 1;
    }
    return 0;
}

int model_initialize(double *values, double *state, double start_time, char *msg, size_t n) {
    (void)start_time;
    (void)msg;
    (void)n;
    state[S_K] = 0.0;
    state[S_INTEGRAL] = 0.0;
    state[S_ERR_PREV] = NAN; /* no sample yet */
    values[U] = 0.0;
    values[E] = 0.0;
    return 0;
}

static int near(double a, double b) { return fabs(a - b) <= 1e-9 * fmax(1.0, fabs(b)); }

int model_do_step(double *v, double *state, double start_time, double t, double h, char *msg, size_t n) {
    double t_k = start_time + state[S_K] * v[TS];
    if (near(t, t_k)) { /* a sample instant: compute u(k) from the inputs at t_k, publish at once */
        double err = v[THETA_REF] - v[THETA_M];
        double prev = isnan(state[S_ERR_PREV]) ? err : state[S_ERR_PREV];
        double integral = state[S_INTEGRAL] + v[K_I] * v[TS] * err;
        double u = v[K_P] * err + integral + v[K_DD] * (err - prev) / v[TS];
        if (u > v[U_MAX] || u < -v[U_MAX]) {
            if (u * err > 0.0) integral = state[S_INTEGRAL]; /* saturated and the error pushes on: hold I */
            u = v[K_P] * err + integral + v[K_DD] * (err - prev) / v[TS];
            u = fmax(-v[U_MAX], fmin(v[U_MAX], u));
        }
        v[U] = u;
        v[E] = -err; /* e = theta_m - theta_ref, as AcacController */
        state[S_INTEGRAL] = integral;
        state[S_ERR_PREV] = err;
        state[S_K] += 1.0;
        t_k = start_time + state[S_K] * v[TS];
    } else if (t > t_k) {
        snprintf(msg, n, "the step from t = %.17g s passed the sample instant %.17g s without stopping on it", t, t_k);
        return 1;
    }
    if (t + h > t_k && !near(t + h, t_k)) {
        snprintf(msg, n, "communicationStepSize = %g from t = %.17g s crosses the sample instant %.17g s "
                 "(Ts = %g s): use steps of Ts/N", h, t, t_k, v[TS]);
        return 1;
    }
    return 0;
}
