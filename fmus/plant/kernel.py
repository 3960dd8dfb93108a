"""The plant's numerical kernel: the equations, the events, the Dormand-Prince integrator and the FMU's step.

The one implementation of the plant's equations; :mod:`fmus.plant.model` documents the physics
(and ``README.md`` why each equation is written as it is), the comments here say what the code
must keep for speed or for the compiler. Written in the subset of Python that compiles to C, no
allocation in the hot path: ``dmservo/build/aot.py`` compiles this file with the types of
``kernel.pxd`` (``docs/plant-kernel.md``); compiled, :meth:`Plant.fmu_step` is ``fmi2DoStep``.

Containers (SI units)
    P      parameters, ``len(PARAM_NAMES)`` floats in the order of :data:`PARAM_NAMES`
           (the integer switches ``backlash_model`` and ``friction_model`` as 0.0 / 1.0)
    x      state ``[theta_1, omega_1, theta_2, omega_2, theta_m, omega_m, i_1, i_2]``
    modes  ``[contact_1, contact_2, slip_1, slip_2]`` (ints, see ``model.py``)
    W      work space of :data:`WORK_SIZE` floats: Runge-Kutta stages, trial states, event values
    S      integrator scalars ``[t, h, t_fail, h_fail]``
    N      counters ``[n_steps, n_rejected, n_events]`` (ints)
"""
from __future__ import annotations

import math

try:  # True only in the module compiled from this file (kernel.pxd)
    import cython
except ImportError:  # plain Python without Cython: the reference
    from types import SimpleNamespace

    cython = SimpleNamespace(compiled=False)

#: True in the compiled module; "python" or the build's record (dmservo/build/aot.py appends
#: BACKEND = "aot (Cython ..." and SOURCE_SHA256 to the compiled copy)
COMPILED = bool(cython.compiled)
BACKEND = "aot" if COMPILED else "python"
_INF = float("inf")


# ----------------------------------------------------------------------------------------------
# Layout
# ----------------------------------------------------------------------------------------------
#: Order of the parameters in P; the fields of ``model.PlantParameters`` in the same order.
PARAM_NAMES = (
    "J_1", "J_2", "J_m", "b_1", "b_2", "b_m", "k_0", "k_a", "k_w", "c_0", "c_a", "c_w",
    "alpha", "w", "R", "L", "C_e", "k_d", "F_c", "F_s", "omega_s", "delta", "U_max", "r", "k_b",
    "backlash_model", "friction_model",
)
(P_J_1, P_J_2, P_J_M, P_B_1, P_B_2, P_B_M, P_K_0, P_K_A, P_K_W, P_C_0, P_C_A, P_C_W,
 P_ALPHA, P_W, P_R, P_L, P_C_E, P_K_D, P_F_C, P_F_S, P_OMEGA_S, P_DELTA, P_U_MAX, P_R_SMOOTH,
 P_K_B, P_BACKLASH_MODEL, P_FRICTION_MODEL) = range(27)
N_PARAMS = 27

TH1, W1, TH2, W2, THM, WM, I1, I2 = range(8)
N_STATES = 8
C1, C2, S1, S2 = range(4)
EXACT = 0.0  # backlash_model / friction_model value of the exact (non-smooth) models

# Work space offsets: K holds the 7 stages k1..k7 (8 floats each), then x_new, the stage
# argument y, the dense-output point, and three sets of 4 event values (start, end, trial).
W_K = 0
W_XN = 56
W_Y = 64
W_XD = 72
W_GO = 80
W_GN = 84
W_GT = 88
WORK_SIZE = 92

# advance() status codes
OK, ERR_TOO_MANY_STEPS, ERR_NOT_FINITE, ERR_STEP_UNDERFLOW, ERR_TOO_MANY_EVENTS = range(5)
# and those of the FMU's step (Plant.fmu_step), which the plant FMU turns into its messages
ERR_NOT_CONTIGUOUS, ERR_STATE_NOT_FINITE, ERR_OUTPUT_NOT_FINITE = 5, 6, 7
#: the FMU's outputs, in the order Plant.bind takes their value references: the states, then tau_1, tau_2
N_OUTPUTS = 10
MAX_STEPS_PER_CALL = 1_000_000
MAX_EVENTS_PER_CALL = 10_000
SAFETY, MIN_FACTOR, MAX_FACTOR = 0.9, 0.2, 5.0

# Dormand-Prince 5(4) (Hairer, Norsett, Wanner, Solving ODE I, 2nd ed., II.5)
A21 = 1.0 / 5
A31, A32 = 3.0 / 40, 9.0 / 40
A41, A42, A43 = 44.0 / 45, -56.0 / 15, 32.0 / 9
A51, A52, A53, A54 = 19372.0 / 6561, -25360.0 / 2187, 64448.0 / 6561, -212.0 / 729
A61, A62, A63, A64, A65 = 9017.0 / 3168, -355.0 / 33, 46732.0 / 5247, 49.0 / 176, -5103.0 / 18656
B1, B3, B4, B5, B6 = 35.0 / 384, 500.0 / 1113, 125.0 / 192, -2187.0 / 6784, 11.0 / 84
CC2, CC3, CC4, CC5 = 1.0 / 5, 3.0 / 10, 4.0 / 5, 8.0 / 9
E1, E3, E4, E5, E6, E7 = 71.0 / 57600, -71.0 / 16695, 71.0 / 1920, -17253.0 / 339200, 22.0 / 525, -1.0 / 40
# Continuous extension (scipy RK45's P matrix), flat: row s (stage k1..k7), column q (theta^(q+1)).
DENSE = (
    1.0, -8048581381.0 / 2820520608, 8663915743.0 / 2820520608, -12715105075.0 / 11282082432,
    0.0, 0.0, 0.0, 0.0,
    0.0, 131558114200.0 / 32700410799, -68118460800.0 / 10900136933, 87487479700.0 / 32700410799,
    0.0, -1754552775.0 / 470086768, 14199869525.0 / 1410260304, -10690763975.0 / 1880347072,
    0.0, 127303824393.0 / 49829197408, -318862633887.0 / 49829197408, 701980252875.0 / 199316789632,
    0.0, -282668133.0 / 205662961, 2019193451.0 / 616988883, -1453857185.0 / 822651844,
    0.0, 40617522.0 / 29380423, -110615467.0 / 29380423, 69997945.0 / 29380423,
)


# ----------------------------------------------------------------------------------------------
# Elements (model.py explains each)
# ----------------------------------------------------------------------------------------------
def stiffness(t, P):
    """k(t) = k_0 + k_a sin(k_w t), N.m/rad."""
    return P[P_K_0] + P[P_K_A] * math.sin(P[P_K_W] * t)


def damping(t, P):
    """c(t) = c_0 + c_a sin(c_w t), N.m.s/rad."""
    return P[P_C_0] + P[P_C_A] * math.sin(P[P_C_W] * t)


def contact_torque(z, z_dot, k, c, P, mode):
    """Gear contact torque through the backlash, N.m (exact dead zone in ``mode``, or eq. 9)."""
    alpha = P[P_ALPHA]
    if P[P_BACKLASH_MODEL] == EXACT:
        if mode > 0:
            return k * (z - alpha) + c * z_dot
        if mode < 0:
            return k * (z + alpha) + c * z_dot
        return 0.0
    r = P[P_R_SMOOTH]
    th = math.tanh(0.5 * r * z)
    return k * (z - 4.0 * alpha * th) + c * z_dot * (1.0 - 2.0 * r * alpha * (1.0 - th * th))


def stribeck_level(omega, P):
    """F_c + (F_s - F_c) exp(-(|omega|/omega_s)^delta), N.m."""
    F_c = P[P_F_C]
    return F_c + (P[P_F_S] - F_c) * math.exp(-((abs(omega) / P[P_OMEGA_S]) ** P[P_DELTA]))


def friction_torque(omega, P, slip):
    """Stribeck friction in slip mode ``slip`` (exact) or eq. (10) (smooth), N.m."""
    if P[P_FRICTION_MODEL] == EXACT:
        return slip * stribeck_level(omega, P)
    return stribeck_level(omega, P) * (2.0 / math.pi) * math.atan(P[P_K_B] * omega)


def bias_voltage(P):
    """R w / k_d: the voltage at which a motor at rest holds the bias torque w, V."""
    return P[P_R] * P[P_W] / P[P_K_D]


def drive_voltages(u, P):
    """(U_1, U_2) = u -+ the bias voltage, each clamped to +-U_max, V."""
    ub = bias_voltage(P)
    U_max = P[P_U_MAX]
    return min(U_max, max(-U_max, u + ub)), min(U_max, max(-U_max, u - ub))


def contact_torques(t, x, xo, P, modes):
    """(tau_1, tau_2), N.m, at the state x[xo:xo+8]."""
    k = stiffness(t, P)
    c = damping(t, P)
    thm = x[xo + THM]
    wm = x[xo + WM]
    return (contact_torque(x[xo + TH1] - thm, x[xo + W1] - wm, k, c, P, modes[C1]),
            contact_torque(x[xo + TH2] - thm, x[xo + W2] - wm, k, c, P, modes[C2]))


# ----------------------------------------------------------------------------------------------
# Right-hand side
# ----------------------------------------------------------------------------------------------
def rhs(t, x, xo, out, oo, u, T_d, P, modes):
    """out[oo:oo+8] = dx/dt at the state x[xo:xo+8] in ``modes``, inputs u (V) and T_d (N.m).

    The hot path: the exact contact and friction torques are inlined (the expressions of
    :func:`contact_torque` and :func:`friction_torque`).
    """
    th1 = x[xo]
    w1 = x[xo + 1]
    th2 = x[xo + 2]
    w2 = x[xo + 3]
    thm = x[xo + 4]
    wm = x[xo + 5]
    i1 = x[xo + 6]
    i2 = x[xo + 7]
    m1 = modes[C1]
    m2 = modes[C2]
    s1 = modes[S1]
    s2 = modes[S2]
    R = P[P_R]
    L = P[P_L]
    C_e = P[P_C_E]
    k_d = P[P_K_D]
    U1, U2 = drive_voltages(u, P)
    st = math.sin(P[P_K_W] * t)
    k = P[P_K_0] + P[P_K_A] * st
    c = P[P_C_0] + P[P_C_A] * (st if P[P_C_W] == P[P_K_W] else math.sin(P[P_C_W] * t))
    if P[P_BACKLASH_MODEL] == EXACT:
        alpha = P[P_ALPHA]
        tau1 = k * (th1 - thm - m1 * alpha) + c * (w1 - wm) if m1 != 0 else 0.0
        tau2 = k * (th2 - thm - m2 * alpha) + c * (w2 - wm) if m2 != 0 else 0.0
    else:
        tau1 = contact_torque(th1 - thm, w1 - wm, k, c, P, m1)
        tau2 = contact_torque(th2 - thm, w2 - wm, k, c, P, m2)
    exact_f = P[P_FRICTION_MODEL] == EXACT
    F_c = P[P_F_C]
    dF = P[P_F_S] - F_c
    omega_s = P[P_OMEGA_S]
    delta = P[P_DELTA]
    if exact_f and s1 == 0:  # motor 1 sticks: omega_1 is held at 0
        dth1 = 0.0
        dw1 = 0.0
    else:
        dth1 = w1
        if exact_f:
            tf1 = s1 * (F_c + dF * math.exp(-((abs(w1) / omega_s) ** delta)))
        else:
            tf1 = friction_torque(w1, P, s1)
        dw1 = (k_d * i1 - tau1 - tf1 - P[P_B_1] * w1) / P[P_J_1]
    if exact_f and s2 == 0:
        dth2 = 0.0
        dw2 = 0.0
    else:
        dth2 = w2
        if exact_f:
            tf2 = s2 * (F_c + dF * math.exp(-((abs(w2) / omega_s) ** delta)))
        else:
            tf2 = friction_torque(w2, P, s2)
        dw2 = (k_d * i2 - tau2 - tf2 - P[P_B_2] * w2) / P[P_J_2]
    out[oo] = dth1
    out[oo + 1] = dw1
    out[oo + 2] = dth2
    out[oo + 3] = dw2
    out[oo + 4] = wm
    out[oo + 5] = (tau1 + tau2 - P[P_B_M] * wm - T_d) / P[P_J_M]
    out[oo + 6] = (U1 - R * i1 - C_e * w1) / L
    out[oo + 7] = (U2 - R * i2 - C_e * w2) / L


# ----------------------------------------------------------------------------------------------
# Events and mode switches
# ----------------------------------------------------------------------------------------------
def contact_gaps(z, z_dot, k, c, alpha):
    """(g+, g-): forward contact iff g+ > 0, backward iff g- > 0, rad (see model.event_values)."""
    cz = c * z_dot / k
    g_pos = z - alpha + (cz if cz < 0.0 else 0.0)
    g_neg = -(z + alpha) + (-cz if cz > 0.0 else 0.0)
    return g_pos, g_neg


def event_values(t, x, xo, P, modes, g, go):
    """g[go:go+4] = the event functions of ``modes`` at the state x[xo:xo+8] (> 0: mode valid)."""
    g[go] = 1.0
    g[go + 1] = 1.0
    g[go + 2] = 1.0
    g[go + 3] = 1.0
    if P[P_BACKLASH_MODEL] == EXACT:
        k = stiffness(t, P)
        c = damping(t, P)
        alpha = P[P_ALPHA]
        thm = x[xo + THM]
        wm = x[xo + WM]
        for j in range(2):
            g_pos, g_neg = contact_gaps(x[xo + 2 * j] - thm, x[xo + 2 * j + 1] - wm, k, c, alpha)
            m = modes[C1 + j]
            if m > 0:
                g[go + j] = g_pos
            elif m < 0:
                g[go + j] = g_neg
            else:
                g[go + j] = -max(g_pos, g_neg)
    if P[P_FRICTION_MODEL] == EXACT:
        have_taus = False
        tau1 = 0.0
        tau2 = 0.0
        for j in range(2):
            s = modes[S1 + j]
            if s != 0:
                g[go + 2 + j] = s * x[xo + 2 * j + 1]
            else:
                if not have_taus:
                    tau1, tau2 = contact_torques(t, x, xo, P, modes)
                    have_taus = True
                tau = tau1 if j == 0 else tau2
                g[go + 2 + j] = P[P_F_S] - abs(P[P_K_D] * x[xo + I1 + j] - tau)


def switch_mode(t, x, xo, P, modes, which):
    """Switch ``modes`` (and zero the speed of a motor that sticks or reverses) after event
    function ``which`` (0..3) reached zero at the state x[xo:xo+8], in place."""
    if which < 2:
        j = which
        if modes[C1 + j] != 0:
            modes[C1 + j] = 0
        else:
            g_pos, g_neg = contact_gaps(x[xo + 2 * j] - x[xo + THM], x[xo + 2 * j + 1] - x[xo + WM],
                                        stiffness(t, P), damping(t, P), P[P_ALPHA])
            modes[C1 + j] = 1 if g_pos >= g_neg else -1
    else:
        j = which - 2
        tau1, tau2 = contact_torques(t, x, xo, P, modes)
        net = P[P_K_D] * x[xo + I1 + j] - (tau1 if j == 0 else tau2)
        s = modes[S1 + j]
        x[xo + 2 * j + 1] = 0.0
        if s != 0 and abs(net) < P[P_F_S]:
            modes[S1 + j] = 0  # its speed reached 0 and friction holds the torque on it: sticks
        else:
            # breaks away, or reaches 0 while sliding and friction cannot hold it: slides (on)
            # in the direction of the torque.  Not -s: at a genuine zero crossing the two agree,
            # and where they do not the motor would be sent against the torque (README.md)
            modes[S1 + j] = 1 if net > 0.0 else -1


def initial_modes(t, x, xo, P, modes):
    """modes = the mode consistent with the state x[xo:xo+8] at time t, in place."""
    k = stiffness(t, P)
    c = damping(t, P)
    for j in range(2):
        g_pos, g_neg = contact_gaps(x[xo + 2 * j] - x[xo + THM], x[xo + 2 * j + 1] - x[xo + WM],
                                    k, c, P[P_ALPHA])
        modes[C1 + j] = 1 if g_pos > 0 else (-1 if g_neg > 0 else 0)
    tau1, tau2 = contact_torques(t, x, xo, P, modes)
    for j in range(2):
        w = x[xo + 2 * j + 1]
        if w != 0.0:
            modes[S1 + j] = 1 if w > 0 else -1
        else:
            net = P[P_K_D] * x[xo + I1 + j] - (tau1 if j == 0 else tau2)
            modes[S1 + j] = 0 if abs(net) < P[P_F_S] else (1 if net >= 0 else -1)


# ----------------------------------------------------------------------------------------------
# Dormand-Prince 5(4) with located events
# ----------------------------------------------------------------------------------------------
def dopri_step(t, x, h, u, T_d, P, modes, rtol, atol, W):
    """One Dormand-Prince step of size h from (t, x), k1 in W's stage 1.

    Leaves the stages k1..k7 in W[W_K:W_K+56], x(t+h) in W[W_XN:W_XN+8], and returns the
    RMS error estimate relative to atol + rtol*|x| (accept when <= 1).
    """
    a21 = h * A21
    for i in range(8):
        W[W_Y + i] = x[i] + a21 * W[W_K + i]
    rhs(t + CC2 * h, W, W_Y, W, W_K + 8, u, T_d, P, modes)
    a31 = h * A31
    a32 = h * A32
    for i in range(8):
        W[W_Y + i] = x[i] + a31 * W[W_K + i] + a32 * W[W_K + 8 + i]
    rhs(t + CC3 * h, W, W_Y, W, W_K + 16, u, T_d, P, modes)
    a41 = h * A41
    a42 = h * A42
    a43 = h * A43
    for i in range(8):
        W[W_Y + i] = x[i] + a41 * W[W_K + i] + a42 * W[W_K + 8 + i] + a43 * W[W_K + 16 + i]
    rhs(t + CC4 * h, W, W_Y, W, W_K + 24, u, T_d, P, modes)
    a51 = h * A51
    a52 = h * A52
    a53 = h * A53
    a54 = h * A54
    for i in range(8):
        W[W_Y + i] = (x[i] + a51 * W[W_K + i] + a52 * W[W_K + 8 + i] + a53 * W[W_K + 16 + i]
                      + a54 * W[W_K + 24 + i])
    rhs(t + CC5 * h, W, W_Y, W, W_K + 32, u, T_d, P, modes)
    a61 = h * A61
    a62 = h * A62
    a63 = h * A63
    a64 = h * A64
    a65 = h * A65
    for i in range(8):
        W[W_Y + i] = (x[i] + a61 * W[W_K + i] + a62 * W[W_K + 8 + i] + a63 * W[W_K + 16 + i]
                      + a64 * W[W_K + 24 + i] + a65 * W[W_K + 32 + i])
    rhs(t + h, W, W_Y, W, W_K + 40, u, T_d, P, modes)
    b1 = h * B1
    b3 = h * B3
    b4 = h * B4
    b5 = h * B5
    b6 = h * B6
    for i in range(8):
        W[W_XN + i] = (x[i] + b1 * W[W_K + i] + b3 * W[W_K + 16 + i] + b4 * W[W_K + 24 + i]
                       + b5 * W[W_K + 32 + i] + b6 * W[W_K + 40 + i])
    rhs(t + h, W, W_XN, W, W_K + 48, u, T_d, P, modes)
    e1 = h * E1
    e3 = h * E3
    e4 = h * E4
    e5 = h * E5
    e6 = h * E6
    e7 = h * E7
    acc = 0.0
    for i in range(8):
        r = ((e1 * W[W_K + i] + e3 * W[W_K + 16 + i] + e4 * W[W_K + 24 + i] + e5 * W[W_K + 32 + i]
              + e6 * W[W_K + 40 + i] + e7 * W[W_K + 48 + i])
             / (atol + rtol * max(abs(x[i]), abs(W[W_XN + i]))))
        acc += r * r
    return math.sqrt(acc / 8)


def dense(x, h, theta, W):
    """W[W_XD:W_XD+8] = the state at t + theta*h on the last step's continuous extension."""
    c0 = 0.0
    c1 = 0.0
    c2 = 0.0
    c3 = 0.0
    c4 = 0.0
    c5 = 0.0
    c6 = 0.0
    th = theta
    for q in range(4):
        c0 += DENSE[q] * th
        c1 += DENSE[4 + q] * th
        c2 += DENSE[8 + q] * th
        c3 += DENSE[12 + q] * th
        c4 += DENSE[16 + q] * th
        c5 += DENSE[20 + q] * th
        c6 += DENSE[24 + q] * th
        th *= theta
    for i in range(8):
        W[W_XD + i] = x[i] + h * (c0 * W[W_K + i] + c1 * W[W_K + 8 + i] + c2 * W[W_K + 16 + i]
                                  + c3 * W[W_K + 24 + i] + c4 * W[W_K + 32 + i]
                                  + c5 * W[W_K + 40 + i] + c6 * W[W_K + 48 + i])


def locate(t, x, h, P, modes, event_tol, W):
    """Earliest zero on [t, t+h] of the event functions negative at the step's end.

    Illinois (modified regula falsi) on each function along the continuous extension, to
    event_tol in time; the point returned is on the far side of the zero (g <= 0).  Returns
    (t_event, index) and leaves the state at the event in W[W_XD:W_XD+8].

    A function that is exactly 0 at the step start was entered on its surface (a motor that
    breaks away or reverses starts its slip mode at omega = 0): only a return to the surface
    after leaving it on the valid side is an event, so it is bracketed from event_tol past the
    start; if it is not positive there it left on the invalid side, and the event is put there
    (not at the start, where the same switch would be taken again at the same instant: the
    chattering of README.md, "Stick/slip at a reversal").
    """
    best_theta = 2.0
    best_j = -1
    for j in range(4):
        if not W[W_GN + j] < 0.0:
            continue
        a = 0.0
        b = 1.0
        theta = 0.0
        ga = W[W_GO + j]
        event_values(t + h, W, W_XN, P, modes, W, W_GT)
        gb = W[W_GT + j]
        tol = event_tol / h
        if ga == 0.0:  # on its surface at the start (also -0.0): look just past it
            a = tol if tol < 1.0 else 1.0
            dense(x, h, a, W)
            event_values(t + a * h, W, W_XD, P, modes, W, W_GT)
            ga = W[W_GT + j]
            theta = a
        # ga < 0: through its surface at the start, theta = 0: a switch of the other element
        # moved it there (a gear's engagement changed the torque on its stuck motor above F_s)
        if ga > 0.0:
            side = 0
            for _ in range(100):
                if b - a <= tol:
                    break
                m = b - gb * (b - a) / (gb - ga)
                if not (a < m < b):
                    m = 0.5 * (a + b)
                dense(x, h, m, W)
                event_values(t + m * h, W, W_XD, P, modes, W, W_GT)
                gm = W[W_GT + j]
                if gm > 0.0:
                    a = m
                    ga = gm
                    if side == -1:
                        gb *= 0.5
                    side = -1
                else:
                    b = m
                    gb = gm
                    if side == 1:
                        ga *= 0.5
                    side = 1
            theta = b
        if best_j < 0 or theta < best_theta:
            best_theta = theta
            best_j = j
    if best_theta >= 1.0:
        for i in range(8):
            W[W_XD + i] = W[W_XN + i]
        return t + h, best_j
    dense(x, h, best_theta, W)
    return t + best_theta * h, best_j


def advance(t_end, u, T_d, P, rtol, atol, h_max, event_tol, S, x, modes, N, W, xc, mc):
    """Integrate from S[0] to t_end with u (V) and T_d (N.m) held; returns a status code.

    Steps are chosen by the error estimate; a step that would pass t_end is shortened to end
    on it and the step size the error control proposed is kept (S[1]) for the next call.
    Events are detected at the end of each accepted step, located, the mode is switched and
    the integration restarts there.  On success x, modes, S[0:2] and the counters N are
    updated; on failure x, modes and S[0:2] are left as they were, S[2] holds the time and
    S[3] the step size of the failure.  ``xc`` (8 floats) and ``mc`` (4 ints) are its scratch:
    the state and the modes while it integrates.
    """
    t = S[0]
    h = min(S[1], h_max)
    for i in range(8):
        xc[i] = x[i]
    for j in range(4):
        mc[j] = modes[j]
    rhs(t, xc, 0, W, W_K, u, T_d, P, mc)
    event_values(t, xc, 0, P, mc, W, W_GO)
    steps = 0
    events = 0
    span = max(abs(t_end), 1.0)
    while t_end - t > 1e-15 * span:
        steps += 1
        S[2] = t
        if steps > MAX_STEPS_PER_CALL:
            return ERR_TOO_MANY_STEPS
        last = h >= t_end - t
        hs = t_end - t if last else h
        S[3] = hs
        err = dopri_step(t, xc, hs, u, T_d, P, mc, rtol, atol, W)
        if not math.isfinite(err):
            return ERR_NOT_FINITE
        if err == 0.0:
            factor = MAX_FACTOR
        else:
            factor = min(MAX_FACTOR, max(MIN_FACTOR, SAFETY * err ** -0.2))
        if err > 1.0:
            N[1] += 1
            h = hs * max(MIN_FACTOR, factor)
            if h < 1e-14 * span:
                return ERR_STEP_UNDERFLOW
            continue
        t_new = t_end if last else t + hs
        event_values(t_new, W, W_XN, P, mc, W, W_GN)
        if W[W_GN] < 0.0 or W[W_GN + 1] < 0.0 or W[W_GN + 2] < 0.0 or W[W_GN + 3] < 0.0:
            t_ev, which = locate(t, xc, hs, P, mc, event_tol, W)
            events += 1
            if events > MAX_EVENTS_PER_CALL:
                S[2] = t_ev
                return ERR_TOO_MANY_EVENTS
            for i in range(8):
                xc[i] = W[W_XD + i]
            switch_mode(t_ev, xc, 0, P, mc, which)
            t = t_ev
            rhs(t, xc, 0, W, W_K, u, T_d, P, mc)
            event_values(t, xc, 0, P, mc, W, W_GO)
            # the event shortened this step, not the error control: keep the proposal h
            continue
        # a step shortened to hit t_end keeps the step size the error control wanted
        if not (last and hs < h):
            h = min(h_max, hs * factor)
        t = t_new
        for i in range(8):
            xc[i] = W[W_XN + i]
            W[W_K + i] = W[W_K + 48 + i]  # FSAL: k7 of this step is k1 of the next
        for j in range(4):
            W[W_GO + j] = W[W_GN + j]
    for i in range(8):
        x[i] = xc[i]
    for j in range(4):
        modes[j] = mc[j]
    S[0] = t_end
    S[1] = h
    N[0] += steps
    N[2] += events
    return OK


# ----------------------------------------------------------------------------------------------
# The plant's state, and the FMU's step on it
# ----------------------------------------------------------------------------------------------
def floats(n):
    """``n`` zeros: a C array (owned by the caller) in the compiled module, a list as Python."""
    if cython.compiled:
        return _new_doubles(n)
    return [0.0] * n


def ints(n):
    if cython.compiled:
        return _new_int64s(n)
    return [0] * n


class Plant:
    """The integrator's state in the kernel's containers (``P``, ``x``, ``modes``, ``S``, ``N``)
    and its scratch, with the tolerances; :meth:`advance_to` integrates.  Bound to an FMU's
    values (:meth:`bind`), :meth:`fmu_step` is the FMU's ``fmi2DoStep``: the compiled module
    publishes it to the native wrapper, which calls it without the interpreter.

    The containers are not visible from Python (C arrays when compiled): their items are read and
    written through the accessors, which check the index."""

    def __init__(self):
        self.P = floats(N_PARAMS)
        self.x = floats(N_STATES)
        self.modes = ints(4)
        self.S = floats(4)
        self.N = ints(3)
        self.W = floats(WORK_SIZE)
        self.xc = floats(N_STATES)
        self.mc = ints(4)
        self.dx = floats(N_STATES)
        self.g = floats(4)
        self.vr_out = ints(N_OUTPUTS)
        if not cython.compiled:
            self.V = None
        self.vr_u = -1
        self.vr_T_d = -1
        self.rtol = 1e-8
        self.atol = 1e-10
        self.h_max = 0.01
        self.event_tol = 1e-12

    def __dealloc__(self):  # the compiled Plant only
        _free(self.P)
        _free(self.x)
        _free(self.modes)
        _free(self.S)
        _free(self.N)
        _free(self.W)
        _free(self.xc)
        _free(self.mc)
        _free(self.dx)
        _free(self.g)
        _free(self.vr_out)

    # -- the containers' items ------------------------------------------------------------------
    def parameter(self, i):
        _index(i, N_PARAMS)
        return self.P[i]

    def set_parameters(self, values):
        """P = ``values`` (:data:`N_PARAMS` floats in the order of :data:`PARAM_NAMES`)."""
        if len(values) != N_PARAMS:
            raise ValueError(f"expected {N_PARAMS} parameters, got {len(values)}")
        for i in range(N_PARAMS):
            self.P[i] = float(values[i])

    def state(self, i):
        _index(i, N_STATES)
        return self.x[i]

    def set_state(self, i, value):
        _index(i, N_STATES)
        self.x[i] = float(value)

    def mode(self, j):
        _index(j, 4)
        return self.modes[j]

    def set_mode(self, j, value):
        _index(j, 4)
        self.modes[j] = int(value)

    def scalar(self, i):
        """S[i]: t, h, the time and the step size of a failure."""
        _index(i, 4)
        return self.S[i]

    def set_scalar(self, i, value):
        _index(i, 4)
        self.S[i] = float(value)

    def counter(self, i):
        """N[i]: steps, rejected steps, events."""
        _index(i, 3)
        return self.N[i]

    def set_counter(self, i, value):
        _index(i, 3)
        self.N[i] = int(value)

    # -- what the kernel computes at the state ----------------------------------------------------
    def advance_to(self, t_end, u, T_d):
        """:func:`advance` from S[0] to ``t_end`` with u (V) and T_d (N.m) held; its status code."""
        return advance(t_end, u, T_d, self.P, self.rtol, self.atol, self.h_max, self.event_tol, self.S, self.x,
                       self.modes, self.N, self.W, self.xc, self.mc)

    def init_modes(self):
        """modes = those consistent with the state at S[0] (:func:`initial_modes`)."""
        initial_modes(self.S[0], self.x, 0, self.P, self.modes)

    def torques(self):
        """(tau_1, tau_2), N.m, at the state."""
        return contact_torques(self.S[0], self.x, 0, self.P, self.modes)

    def derivatives(self, u, T_d):
        """dx/dt at (S[0], x) in the modes, a list (:func:`rhs`)."""
        rhs(self.S[0], self.x, 0, self.dx, 0, u, T_d, self.P, self.modes)
        return [self.dx[i] for i in range(N_STATES)]

    def event_indicators(self):
        """The event functions of the modes at (S[0], x), a list (:func:`event_values`)."""
        event_values(self.S[0], self.x, 0, self.P, self.modes, self.g, 0)
        return [self.g[j] for j in range(4)]

    def switch(self, which):
        """:func:`switch_mode` of event function ``which`` at (S[0], x), counted in N[2]."""
        _index(which, 4)
        switch_mode(self.S[0], self.x, 0, self.P, self.modes, which)
        self.N[2] += 1

    # -- the FMU ----------------------------------------------------------------------------------
    def bind(self, values, inputs, outputs):
        """Step on an FMU's values (``fmus.common.values.Values``): read u and T_d at the value
        references ``inputs``, write the states and tau_1, tau_2 at ``outputs`` (:data:`N_OUTPUTS`
        value references, the states in their order first)."""
        if len(inputs) != 2 or len(outputs) != N_OUTPUTS:
            raise ValueError(f"Plant.bind: expected 2 inputs and {N_OUTPUTS} outputs, got {len(inputs)} and "
                             f"{len(outputs)}")
        for vr in (*inputs, *outputs):
            values.real_value(vr)  # IndexError unless it holds a Real
        self.vr_u = inputs[0]
        self.vr_T_d = inputs[1]
        for i in range(N_OUTPUTS):
            self.vr_out[i] = outputs[i]
        if cython.compiled:
            fast = cython.cast(cython.pointer(dmservo_fast),
                               PyCapsule_GetPointer(values.capsule, DMSERVO_FAST_CAPSULE))
            if fast.version != DMSERVO_FAST_VERSION:
                raise ValueError(f"Plant.bind: the values are of version {fast.version}, this kernel steps on "
                                 f"version {DMSERVO_FAST_VERSION}")
            self.V = fast.real
            fast.model = cython.cast(cython.p_void, self)
            fast.do_step = _plant_step
        else:
            self.V = values.real
        values.model = self

    def publish(self):
        """The outputs from the state (the states, then tau_1, tau_2) into the bound values: 0, or
        ERR_STATE_NOT_FINITE (nothing written) or ERR_OUTPUT_NOT_FINITE (written)."""
        x = self.x
        for i in range(N_STATES):
            if not math.isfinite(x[i]):
                return ERR_STATE_NOT_FINITE
        V = self.V
        out = self.vr_out
        for i in range(N_STATES):
            V[out[i]] = x[i]
        tau1, tau2 = contact_torques(self.S[0], x, 0, self.P, self.modes)
        V[out[8]] = tau1
        V[out[9]] = tau2
        if not (math.isfinite(tau1) and math.isfinite(tau2)):
            return ERR_OUTPUT_NOT_FINITE
        return OK

    def fmu_step(self, t, h):
        """The FMU's step from t by h (s), with u and T_d as the bound values hold them: the
        contiguity check, :func:`advance` and :meth:`publish`; 0 or an ERR_ code (the plant FMU
        says what it means: ``DualMotorPlant._step_error``)."""
        S = self.S
        if abs(t - S[0]) > 1e-9 * max(1.0, abs(S[0])):  # a skipped or repeated step
            return ERR_NOT_CONTIGUOUS
        V = self.V
        status = advance(t + h, V[self.vr_u], V[self.vr_T_d], self.P, self.rtol, self.atol, self.h_max,
                         self.event_tol, S, self.x, self.modes, self.N, self.W, self.xc, self.mc)
        if status != OK:
            return status
        return self.publish()


def _index(i, n):
    if not 0 <= i < n:
        raise IndexError(f"index {i!r} is not in 0..{n - 1}")


def _plant_step(model, t, h):
    # the wrapper's fmi2DoStep (compiled only): what SpecSlave.do_step refuses goes to Python
    if not (0.0 < h < _INF and -_INF < t < _INF):
        return DMSERVO_DECLINED
    return cython.cast(Plant, model).fmu_step(t, h)
