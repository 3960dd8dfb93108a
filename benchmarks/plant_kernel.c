/* The plant's integration in C: the comparison point of benchmarks/bench_plant_kernel.py.
 *
 * A line-by-line port of fmus/plant/kernel.py (rhs, event functions, mode switch, Dormand-Prince
 * 5(4) step, continuous extension, Illinois event location, advance loop) for the exact models
 * (backlash_model = friction_model = 0, the plant's defaults), with the same containers: P in
 * the order of kernel.PARAM_NAMES, x[8], modes[4], S = {t, h, t_fail, h_fail},
 * N = {n_steps, n_rejected, n_events}, W the work space.  It exists only to measure how far the
 * plant's own kernel is from compiled C; the plant never uses it.  Built by the benchmark with
 *     gcc -O3 -march=native -ffp-contract=off -shared -fPIC plant_kernel.c -lm
 * (no contraction into FMA, like numba without fastmath: the results agree to the last bits).
 */
#include <math.h>
#include <stdint.h>

enum { P_J_1, P_J_2, P_J_M, P_B_1, P_B_2, P_B_M, P_K_0, P_K_A, P_K_W, P_C_0, P_C_A, P_C_W,
       P_ALPHA, P_W, P_R, P_L, P_C_E, P_K_D, P_F_C, P_F_S, P_OMEGA_S, P_DELTA, P_U_MAX,
       P_R_SMOOTH, P_K_B, P_BACKLASH_MODEL, P_FRICTION_MODEL, N_PARAMS };
enum { TH1, W1, TH2, W2, THM, WM, I1, I2 };
enum { C1, C2, S1, S2 };
enum { W_K = 0, W_XN = 56, W_Y = 64, W_XD = 72, W_GO = 80, W_GN = 84, W_GT = 88, WORK_SIZE = 92 };
enum { OK, ERR_TOO_MANY_STEPS, ERR_NOT_FINITE, ERR_STEP_UNDERFLOW, ERR_TOO_MANY_EVENTS,
       ERR_UNSUPPORTED_MODEL };

#define MAX_STEPS_PER_CALL 1000000
#define MAX_EVENTS_PER_CALL 10000
static const double SAFETY = 0.9, MIN_FACTOR = 0.2, MAX_FACTOR = 5.0;

static const double A21 = 1.0 / 5;
static const double A31 = 3.0 / 40, A32 = 9.0 / 40;
static const double A41 = 44.0 / 45, A42 = -56.0 / 15, A43 = 32.0 / 9;
static const double A51 = 19372.0 / 6561, A52 = -25360.0 / 2187, A53 = 64448.0 / 6561, A54 = -212.0 / 729;
static const double A61 = 9017.0 / 3168, A62 = -355.0 / 33, A63 = 46732.0 / 5247, A64 = 49.0 / 176,
                    A65 = -5103.0 / 18656;
static const double B1 = 35.0 / 384, B3 = 500.0 / 1113, B4 = 125.0 / 192, B5 = -2187.0 / 6784, B6 = 11.0 / 84;
static const double CC2 = 1.0 / 5, CC3 = 3.0 / 10, CC4 = 4.0 / 5, CC5 = 8.0 / 9;
static const double E1 = 71.0 / 57600, E3 = -71.0 / 16695, E4 = 71.0 / 1920, E5 = -17253.0 / 339200,
                    E6 = 22.0 / 525, E7 = -1.0 / 40;
static const double DENSE[28] = {
    1.0, -8048581381.0 / 2820520608, 8663915743.0 / 2820520608, -12715105075.0 / 11282082432,
    0.0, 0.0, 0.0, 0.0,
    0.0, 131558114200.0 / 32700410799, -68118460800.0 / 10900136933, 87487479700.0 / 32700410799,
    0.0, -1754552775.0 / 470086768, 14199869525.0 / 1410260304, -10690763975.0 / 1880347072,
    0.0, 127303824393.0 / 49829197408, -318862633887.0 / 49829197408, 701980252875.0 / 199316789632,
    0.0, -282668133.0 / 205662961, 2019193451.0 / 616988883, -1453857185.0 / 822651844,
    0.0, 40617522.0 / 29380423, -110615467.0 / 29380423, 69997945.0 / 29380423,
};

static inline double dmin(double a, double b) { return b < a ? b : a; }  /* Python's min(a, b) */
static inline double dmax(double a, double b) { return b > a ? b : a; }  /* Python's max(a, b) */

static inline double stiffness(double t, const double *P) { return P[P_K_0] + P[P_K_A] * sin(P[P_K_W] * t); }
static inline double damping(double t, const double *P) { return P[P_C_0] + P[P_C_A] * sin(P[P_C_W] * t); }

static inline double contact_torque(double z, double z_dot, double k, double c, const double *P, int64_t mode)
{
    if (mode > 0) return k * (z - P[P_ALPHA]) + c * z_dot;
    if (mode < 0) return k * (z + P[P_ALPHA]) + c * z_dot;
    return 0.0;
}

static inline void contact_torques(double t, const double *x, const double *P, const int64_t *modes,
                                   double *tau1, double *tau2)
{
    double k = stiffness(t, P), c = damping(t, P);
    *tau1 = contact_torque(x[TH1] - x[THM], x[W1] - x[WM], k, c, P, modes[C1]);
    *tau2 = contact_torque(x[TH2] - x[THM], x[W2] - x[WM], k, c, P, modes[C2]);
}

static inline void rhs(double t, const double *x, double *out, double u, double T_d, const double *P,
                       const int64_t *modes)
{
    double th1 = x[0], w1 = x[1], th2 = x[2], w2 = x[3], thm = x[4], wm = x[5], i1 = x[6], i2 = x[7];
    int64_t m1 = modes[C1], m2 = modes[C2], s1 = modes[S1], s2 = modes[S2];
    double R = P[P_R], L = P[P_L], C_e = P[P_C_E], k_d = P[P_K_D];
    double ub = P[P_R] * P[P_W] / P[P_K_D], U_max = P[P_U_MAX];
    double U1 = dmin(U_max, dmax(-U_max, u + ub)), U2 = dmin(U_max, dmax(-U_max, u - ub));
    double st = sin(P[P_K_W] * t);
    double k = P[P_K_0] + P[P_K_A] * st;
    double c = P[P_C_0] + P[P_C_A] * (P[P_C_W] == P[P_K_W] ? st : sin(P[P_C_W] * t));
    double alpha = P[P_ALPHA];
    double tau1 = m1 != 0 ? k * (th1 - thm - m1 * alpha) + c * (w1 - wm) : 0.0;
    double tau2 = m2 != 0 ? k * (th2 - thm - m2 * alpha) + c * (w2 - wm) : 0.0;
    double F_c = P[P_F_C], dF = P[P_F_S] - F_c, omega_s = P[P_OMEGA_S], delta = P[P_DELTA];
    double dth1, dw1, dth2, dw2;
    if (s1 == 0) {
        dth1 = 0.0;
        dw1 = 0.0;
    } else {
        dth1 = w1;
        double tf1 = s1 * (F_c + dF * exp(-pow(fabs(w1) / omega_s, delta)));
        dw1 = (k_d * i1 - tau1 - tf1 - P[P_B_1] * w1) / P[P_J_1];
    }
    if (s2 == 0) {
        dth2 = 0.0;
        dw2 = 0.0;
    } else {
        dth2 = w2;
        double tf2 = s2 * (F_c + dF * exp(-pow(fabs(w2) / omega_s, delta)));
        dw2 = (k_d * i2 - tau2 - tf2 - P[P_B_2] * w2) / P[P_J_2];
    }
    out[0] = dth1;
    out[1] = dw1;
    out[2] = dth2;
    out[3] = dw2;
    out[4] = wm;
    out[5] = (tau1 + tau2 - P[P_B_M] * wm - T_d) / P[P_J_M];
    out[6] = (U1 - R * i1 - C_e * w1) / L;
    out[7] = (U2 - R * i2 - C_e * w2) / L;
}

static inline void contact_gaps(double z, double z_dot, double k, double c, double alpha,
                                double *g_pos, double *g_neg)
{
    double cz = c * z_dot / k;
    *g_pos = z - alpha + (cz < 0.0 ? cz : 0.0);
    *g_neg = -(z + alpha) + (cz > 0.0 ? -cz : 0.0);
}

static void event_values(double t, const double *x, const double *P, const int64_t *modes, double *g)
{
    double k = stiffness(t, P), c = damping(t, P), alpha = P[P_ALPHA];
    double thm = x[THM], wm = x[WM];
    for (int j = 0; j < 2; j++) {
        double g_pos, g_neg;
        contact_gaps(x[2 * j] - thm, x[2 * j + 1] - wm, k, c, alpha, &g_pos, &g_neg);
        int64_t m = modes[C1 + j];
        g[j] = m > 0 ? g_pos : (m < 0 ? g_neg : -dmax(g_pos, g_neg));
    }
    int have_taus = 0;
    double tau1 = 0.0, tau2 = 0.0;
    for (int j = 0; j < 2; j++) {
        int64_t s = modes[S1 + j];
        if (s != 0) {
            g[2 + j] = s * x[2 * j + 1];
        } else {
            if (!have_taus) {
                contact_torques(t, x, P, modes, &tau1, &tau2);
                have_taus = 1;
            }
            g[2 + j] = P[P_F_S] - fabs(P[P_K_D] * x[I1 + j] - (j == 0 ? tau1 : tau2));
        }
    }
}

static void switch_mode(double t, double *x, const double *P, int64_t *modes, int which)
{
    if (which < 2) {
        int j = which;
        if (modes[C1 + j] != 0) {
            modes[C1 + j] = 0;
        } else {
            double g_pos, g_neg;
            contact_gaps(x[2 * j] - x[THM], x[2 * j + 1] - x[WM], stiffness(t, P), damping(t, P),
                         P[P_ALPHA], &g_pos, &g_neg);
            modes[C1 + j] = g_pos >= g_neg ? 1 : -1;
        }
    } else {
        int j = which - 2;
        double tau1, tau2;
        contact_torques(t, x, P, modes, &tau1, &tau2);
        double net = P[P_K_D] * x[I1 + j] - (j == 0 ? tau1 : tau2);
        int64_t s = modes[S1 + j];
        x[2 * j + 1] = 0.0;
        /* Karnopp: sticks if its speed reached 0 and friction holds the torque; else slides
           (on) in the direction of the torque (kernel.switch_mode) */
        if (s != 0 && fabs(net) < P[P_F_S])
            modes[S1 + j] = 0;
        else
            modes[S1 + j] = net > 0.0 ? 1 : -1;
    }
}

static double dopri_step(double t, const double *x, double h, double u, double T_d, const double *P,
                         const int64_t *modes, double rtol, double atol, double *W)
{
    double *K = W + W_K, *y = W + W_Y, *xn = W + W_XN;
    double a21 = h * A21;
    for (int i = 0; i < 8; i++) y[i] = x[i] + a21 * K[i];
    rhs(t + CC2 * h, y, K + 8, u, T_d, P, modes);
    double a31 = h * A31, a32 = h * A32;
    for (int i = 0; i < 8; i++) y[i] = x[i] + a31 * K[i] + a32 * K[8 + i];
    rhs(t + CC3 * h, y, K + 16, u, T_d, P, modes);
    double a41 = h * A41, a42 = h * A42, a43 = h * A43;
    for (int i = 0; i < 8; i++) y[i] = x[i] + a41 * K[i] + a42 * K[8 + i] + a43 * K[16 + i];
    rhs(t + CC4 * h, y, K + 24, u, T_d, P, modes);
    double a51 = h * A51, a52 = h * A52, a53 = h * A53, a54 = h * A54;
    for (int i = 0; i < 8; i++) y[i] = x[i] + a51 * K[i] + a52 * K[8 + i] + a53 * K[16 + i] + a54 * K[24 + i];
    rhs(t + CC5 * h, y, K + 32, u, T_d, P, modes);
    double a61 = h * A61, a62 = h * A62, a63 = h * A63, a64 = h * A64, a65 = h * A65;
    for (int i = 0; i < 8; i++)
        y[i] = x[i] + a61 * K[i] + a62 * K[8 + i] + a63 * K[16 + i] + a64 * K[24 + i] + a65 * K[32 + i];
    rhs(t + h, y, K + 40, u, T_d, P, modes);
    double b1 = h * B1, b3 = h * B3, b4 = h * B4, b5 = h * B5, b6 = h * B6;
    for (int i = 0; i < 8; i++)
        xn[i] = x[i] + b1 * K[i] + b3 * K[16 + i] + b4 * K[24 + i] + b5 * K[32 + i] + b6 * K[40 + i];
    rhs(t + h, xn, K + 48, u, T_d, P, modes);
    double e1 = h * E1, e3 = h * E3, e4 = h * E4, e5 = h * E5, e6 = h * E6, e7 = h * E7;
    double acc = 0.0;
    for (int i = 0; i < 8; i++) {
        double r = (e1 * K[i] + e3 * K[16 + i] + e4 * K[24 + i] + e5 * K[32 + i] + e6 * K[40 + i] + e7 * K[48 + i])
                   / (atol + rtol * dmax(fabs(x[i]), fabs(xn[i])));
        acc += r * r;
    }
    return sqrt(acc / 8);
}

static void dense(const double *x, double h, double theta, double *W)
{
    const double *K = W + W_K;
    double c[7] = {0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0};
    double th = theta;
    for (int q = 0; q < 4; q++) {
        for (int s = 0; s < 7; s++) c[s] += DENSE[4 * s + q] * th;
        th *= theta;
    }
    for (int i = 0; i < 8; i++)
        W[W_XD + i] = x[i] + h * (c[0] * K[i] + c[1] * K[8 + i] + c[2] * K[16 + i] + c[3] * K[24 + i]
                                  + c[4] * K[32 + i] + c[5] * K[40 + i] + c[6] * K[48 + i]);
}

static double locate(double t, const double *x, double h, const double *P, const int64_t *modes,
                     double event_tol, double *W, int *which)
{
    double best_theta = 2.0;
    int best_j = -1;
    for (int j = 0; j < 4; j++) {
        if (!(W[W_GN + j] < 0.0)) continue;
        double a = 0.0, b = 1.0, ga = W[W_GO + j], theta = 0.0;
        event_values(t + h, W + W_XN, P, modes, W + W_GT);
        double gb = W[W_GT + j];
        double tol = event_tol / h;
        if (ga == 0.0) { /* entered on its surface: look just past the start (kernel.locate) */
            a = tol < 1.0 ? tol : 1.0;
            dense(x, h, a, W);
            event_values(t + a * h, W + W_XD, P, modes, W + W_GT);
            ga = W[W_GT + j];
            theta = a;
        }
        /* ga < 0: through its surface at the start, theta = 0 */
        if (ga > 0.0) {
            int side = 0;
            for (int it = 0; it < 100; it++) {
                if (b - a <= tol) break;
                double m = b - gb * (b - a) / (gb - ga);
                if (!(a < m && m < b)) m = 0.5 * (a + b);
                dense(x, h, m, W);
                event_values(t + m * h, W + W_XD, P, modes, W + W_GT);
                double gm = W[W_GT + j];
                if (gm > 0.0) {
                    a = m;
                    ga = gm;
                    if (side == -1) gb *= 0.5;
                    side = -1;
                } else {
                    b = m;
                    gb = gm;
                    if (side == 1) ga *= 0.5;
                    side = 1;
                }
            }
            theta = b;
        }
        if (best_j < 0 || theta < best_theta) {
            best_theta = theta;
            best_j = j;
        }
    }
    *which = best_j;
    if (best_theta >= 1.0) {
        for (int i = 0; i < 8; i++) W[W_XD + i] = W[W_XN + i];
        return t + h;
    }
    dense(x, h, best_theta, W);
    return t + best_theta * h;
}

static int advance(double t_end, double u, double T_d, const double *P, double rtol, double atol,
                   double h_max, double event_tol, double *S, double *x, int64_t *modes, int64_t *N,
                   double *W)
{
    if (P[P_BACKLASH_MODEL] != 0.0 || P[P_FRICTION_MODEL] != 0.0) return ERR_UNSUPPORTED_MODEL;
    double t = S[0], h = dmin(S[1], h_max);
    double xc[8];
    int64_t mc[4];
    for (int i = 0; i < 8; i++) xc[i] = x[i];
    for (int j = 0; j < 4; j++) mc[j] = modes[j];
    rhs(t, xc, W + W_K, u, T_d, P, mc);
    event_values(t, xc, P, mc, W + W_GO);
    long steps = 0, events = 0;
    double span = dmax(fabs(t_end), 1.0);
    while (t_end - t > 1e-15 * span) {
        steps++;
        S[2] = t;
        if (steps > MAX_STEPS_PER_CALL) return ERR_TOO_MANY_STEPS;
        int last = h >= t_end - t;
        double hs = last ? t_end - t : h;
        S[3] = hs;
        double err = dopri_step(t, xc, hs, u, T_d, P, mc, rtol, atol, W);
        if (!isfinite(err)) return ERR_NOT_FINITE;
        double factor = err == 0.0 ? MAX_FACTOR : dmin(MAX_FACTOR, dmax(MIN_FACTOR, SAFETY * pow(err, -0.2)));
        if (err > 1.0) {
            N[1]++;
            h = hs * dmax(MIN_FACTOR, factor);
            if (h < 1e-14 * span) return ERR_STEP_UNDERFLOW;
            continue;
        }
        double t_new = last ? t_end : t + hs;
        event_values(t_new, W + W_XN, P, mc, W + W_GN);
        if (W[W_GN] < 0.0 || W[W_GN + 1] < 0.0 || W[W_GN + 2] < 0.0 || W[W_GN + 3] < 0.0) {
            int which;
            double t_ev = locate(t, xc, hs, P, mc, event_tol, W, &which);
            events++;
            if (events > MAX_EVENTS_PER_CALL) {
                S[2] = t_ev;
                return ERR_TOO_MANY_EVENTS;
            }
            for (int i = 0; i < 8; i++) xc[i] = W[W_XD + i];
            switch_mode(t_ev, xc, P, mc, which);
            t = t_ev;
            rhs(t, xc, W + W_K, u, T_d, P, mc);
            event_values(t, xc, P, mc, W + W_GO);
            continue;
        }
        if (!(last && hs < h)) h = dmin(h_max, hs * factor);
        t = t_new;
        for (int i = 0; i < 8; i++) {
            xc[i] = W[W_XN + i];
            W[W_K + i] = W[W_K + 48 + i];
        }
        for (int j = 0; j < 4; j++) W[W_GO + j] = W[W_GN + j];
    }
    for (int i = 0; i < 8; i++) x[i] = xc[i];
    for (int j = 0; j < 4; j++) modes[j] = mc[j];
    S[0] = t_end;
    S[1] = h;
    N[0] += steps;
    N[2] += events;
    return OK;
}

/* Exported with a prefix (and the internal calls bound to the static functions), so that no
 * symbol of another library loaded in the process can interpose. */
int dmservo_c_advance(double t_end, double u, double T_d, const double *P, double rtol, double atol,
                      double h_max, double event_tol, double *S, double *x, int64_t *modes, int64_t *N,
                      double *W)
{
    return advance(t_end, u, T_d, P, rtol, atol, h_max, event_tol, S, x, modes, N, W);
}

/* n communication steps of H with u[k], T_d[k] held; theta_m at each end into out[k]. */
int dmservo_c_run(int n, double H, const double *u, const double *T_d, const double *P, double rtol,
                  double atol, double h_max, double event_tol, double *S, double *x, int64_t *modes,
                  int64_t *N, double *W, double *out)
{
    for (int k = 0; k < n; k++) {
        int status = advance((k + 1) * H, u[k], T_d[k], P, rtol, atol, h_max, event_tol, S, x, modes, N, W);
        if (status != OK) return status;
        out[k] = x[THM];
    }
    return OK;
}
