/* LinearTwoInertiaPlant.c -- a linear two-inertia drive honouring the plant interface
 * (fmus/INTERFACE.md, "Plant"), as a plant from "another generator" would: no backlash, no
 * friction, no bias. Both motors get the command u and are identical, so the two drive shafts move
 * together (theta_1 = theta_2); each is coupled to the load by a linear spring-damper.
 *
 *     L  di/dt      = u - R i - C_e w_d                  (each motor's armature)
 *     J_d dw_d/dt   = k_d i - tau - b_d w_d               (each driving wheel)
 *     J_m dw_m/dt   = 2 tau - b_m w_m - T_d               (the load)
 *     tau           = k (theta_d - theta_m) + c (w_d - w_m)
 *
 * The mechanical values are the paper's Table 1 (J = 0.185 and 0.028 kg.m2, b = 1.2 and 1.3
 * N.m.s/rad, k = 560 N.m/rad, c = 0.15 N.m.s/rad), the electrical ones those of DualMotorPlant
 * (R = 1 Ohm, L = 5 mH, C_e = 1 V.s/rad, k_d = 1 N.m/A): 1 V is about 1 N.m per motor at stall, the
 * torque scale of our plant. Inputs are held over a communication step, which is integrated by
 * classic RK4 with sub-steps of at most h_max (the fastest time constants are 5 ms electrical and
 * about 30 ms for the shaft resonance, so 0.1 ms is plenty).
 */
#include <math.h>
#include <stdio.h>

#include "model.h"

enum {
    U, T_D, THETA_M, OMEGA_M, THETA_1, THETA_2, OMEGA_1, OMEGA_2, I_1, I_2, TAU_1, TAU_2,
    J_D, J_M, B_D, B_M, K, C, R, L, C_E, K_D, H_MAX, N_VARS
};

const ModelVariable MODEL_VARIABLES[] = {
    [U] = {"u", C_INPUT, V_CONTINUOUS, 0.0},
    [T_D] = {"T_d", C_INPUT, V_CONTINUOUS, 0.0},
    [THETA_M] = {"theta_m", C_OUTPUT, V_CONTINUOUS, 0.0},
    [OMEGA_M] = {"omega_m", C_OUTPUT, V_CONTINUOUS, 0.0},
    [THETA_1] = {"theta_1", C_OUTPUT, V_CONTINUOUS, 0.0},
    [THETA_2] = {"theta_2", C_OUTPUT, V_CONTINUOUS, 0.0},
    [OMEGA_1] = {"omega_1", C_OUTPUT, V_CONTINUOUS, 0.0},
    [OMEGA_2] = {"omega_2", C_OUTPUT, V_CONTINUOUS, 0.0},
    [I_1] = {"i_1", C_OUTPUT, V_CONTINUOUS, 0.0},
    [I_2] = {"i_2", C_OUTPUT, V_CONTINUOUS, 0.0},
    [TAU_1] = {"tau_1", C_OUTPUT, V_CONTINUOUS, 0.0},
    [TAU_2] = {"tau_2", C_OUTPUT, V_CONTINUOUS, 0.0},
    [J_D] = {"J_d", C_PARAMETER, V_FIXED, 0.185},
    [J_M] = {"J_m", C_PARAMETER, V_FIXED, 0.028},
    [B_D] = {"b_d", C_PARAMETER, V_FIXED, 1.2},
    [B_M] = {"b_m", C_PARAMETER, V_FIXED, 1.3},
    [K] = {"k", C_PARAMETER, V_FIXED, 560.0},
    [C] = {"c", C_PARAMETER, V_FIXED, 0.15},
    [R] = {"R", C_PARAMETER, V_FIXED, 1.0},
    [L] = {"L", C_PARAMETER, V_FIXED, 0.005},
    [C_E] = {"C_e", C_PARAMETER, V_FIXED, 1.0},
    [K_D] = {"k_d", C_PARAMETER, V_FIXED, 1.0},
    [H_MAX] = {"h_max", C_PARAMETER, V_FIXED, 1e-4},
};
const size_t MODEL_N_VARIABLES = N_VARS;
const char *const MODEL_GUID = "{5c1e0f43-2a7b-4d0e-9b61-7e3f6a2d1c08}";

enum { X_THETA_D, X_OMEGA_D, X_THETA_M, X_OMEGA_M, X_I, N_X };
const size_t MODEL_N_STATES = N_X;

int model_check_value(size_t vr, double value, char *msg, size_t n) {
    if (vr >= J_D && value <= 0.0 && vr != B_D && vr != B_M && vr != C) {
        snprintf(msg, n, "%s = %g: expected a value > 0", MODEL_VARIABLES[vr].name, value);
        return 1;
    }
    if ((vr == B_D || vr == B_M || vr == C) && value < 0.0) {
        snprintf(msg, n, "%s = %g: expected a value >= 0", MODEL_VARIABLES[vr].name, value);
        return 1;
    }
    return 0;
}

static void outputs(double *v, const double *x) {
    double tau = v[K] * (x[X_THETA_D] - x[X_THETA_M]) + v[C] * (x[X_OMEGA_D] - x[X_OMEGA_M]);
    v[THETA_M] = x[X_THETA_M];
    v[OMEGA_M] = x[X_OMEGA_M];
    v[THETA_1] = v[THETA_2] = x[X_THETA_D];
    v[OMEGA_1] = v[OMEGA_2] = x[X_OMEGA_D];
    v[I_1] = v[I_2] = x[X_I];
    v[TAU_1] = v[TAU_2] = tau;
}

static void rhs(const double *v, const double *x, double *dx) {
    double tau = v[K] * (x[X_THETA_D] - x[X_THETA_M]) + v[C] * (x[X_OMEGA_D] - x[X_OMEGA_M]);
    dx[X_THETA_D] = x[X_OMEGA_D];
    dx[X_OMEGA_D] = (v[K_D] * x[X_I] - tau - v[B_D] * x[X_OMEGA_D]) / v[J_D];
    dx[X_THETA_M] = x[X_OMEGA_M];
    dx[X_OMEGA_M] = (2.0 * tau - v[B_M] * x[X_OMEGA_M] - v[T_D]) / v[J_M];
    dx[X_I] = (v[U] - v[R] * x[X_I] - v[C_E] * x[X_OMEGA_D]) / v[L];
}

int model_initialize(double *values, double *state, double start_time, char *msg, size_t n) {
    (void)start_time;
    (void)msg;
    (void)n;
    for (int i = 0; i < N_X; ++i) state[i] = 0.0; /* at rest, no current */
    outputs(values, state);
    return 0;
}

int model_do_step(double *values, double *state, double start_time, double t, double h, char *msg, size_t n) {
    double k1[N_X], k2[N_X], k3[N_X], k4[N_X], y[N_X];
    (void)start_time;
    (void)t;
    int steps = (int)ceil(h / values[H_MAX] - 1e-9);
    if (steps < 1) steps = 1;
    if (steps > 100000000) {
        snprintf(msg, n, "communicationStepSize = %g needs %d sub-steps of h_max = %g", h, steps, values[H_MAX]);
        return 1;
    }
    double dt = h / steps;
    for (int s = 0; s < steps; ++s) {
        rhs(values, state, k1);
        for (int i = 0; i < N_X; ++i) y[i] = state[i] + 0.5 * dt * k1[i];
        rhs(values, y, k2);
        for (int i = 0; i < N_X; ++i) y[i] = state[i] + 0.5 * dt * k2[i];
        rhs(values, y, k3);
        for (int i = 0; i < N_X; ++i) y[i] = state[i] + dt * k3[i];
        rhs(values, y, k4);
        for (int i = 0; i < N_X; ++i) state[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    }
    for (int i = 0; i < N_X; ++i)
        if (!isfinite(state[i])) {
            snprintf(msg, n, "the state became non-finite at t = %g s", t + h);
            return 1;
        }
    outputs(values, state);
    return 0;
}
