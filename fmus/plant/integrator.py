"""The plant's integrator: adaptive Dormand-Prince 5(4) with located mode-switching events.

It runs inside the FMU's do_step, so that the outputs do not depend on the master's
communication step: steps are chosen by the local error estimate (rtol, atol), not by the
communication step; a step that would pass a communication point is shortened to end on it,
and the step size the error control proposed is kept for the next communication step.

Events (gear contact and separation, stick and slip, see :mod:`dmservo_plant.model`) are
detected at the end of each accepted step, located on the step's 4th-order continuous
extension by the Illinois method to ``event_tol`` in time, and the integration restarts at the
event in the new mode.  The Dormand-Prince tableau is the standard one (Hairer, Norsett,
Wanner, Solving ODE I, 2nd ed., II.5), the dense output the one of scipy's RK45.
"""
from __future__ import annotations

import math

from .model import PlantParameters, event_values, initial_modes, make_rhs, switch_mode

# Dormand-Prince 5(4) coefficients
A21 = 1 / 5
A31, A32 = 3 / 40, 9 / 40
A41, A42, A43 = 44 / 45, -56 / 15, 32 / 9
A51, A52, A53, A54 = 19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729
A61, A62, A63, A64, A65 = 9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656
B1, B3, B4, B5, B6 = 35 / 384, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84
C2, C3, C4, C5 = 1 / 5, 3 / 10, 4 / 5, 8 / 9
E1, E3, E4, E5, E6, E7 = 71 / 57600, -71 / 16695, 71 / 1920, -17253 / 339200, 22 / 525, -1 / 40
# continuous extension (scipy RK45's P matrix), rows k1..k7, columns theta^1..theta^4
P = (
    (1.0, -8048581381 / 2820520608, 8663915743 / 2820520608, -12715105075 / 11282082432),
    (0.0, 0.0, 0.0, 0.0),
    (0.0, 131558114200 / 32700410799, -68118460800 / 10900136933, 87487479700 / 32700410799),
    (0.0, -1754552775 / 470086768, 14199869525 / 1410260304, -10690763975 / 1880347072),
    (0.0, 127303824393 / 49829197408, -318862633887 / 49829197408, 701980252875 / 199316789632),
    (0.0, -282668133 / 205662961, 2019193451 / 616988883, -1453857185 / 822651844),
    (0.0, 40617522 / 29380423, -110615467 / 29380423, 69997945 / 29380423),
)

SAFETY, MIN_FACTOR, MAX_FACTOR = 0.9, 0.2, 5.0
MAX_STEPS_PER_CALL = 1_000_000
MAX_EVENTS_PER_CALL = 10_000


class IntegrationError(RuntimeError):
    """The plant could not be integrated over a communication step (the message says why)."""


class PlantIntegrator:
    """Integrates the plant state from ``t`` to a communication point with inputs held.

    Everything it holds (``t``, ``x``, ``modes``, ``h``) is plain floats and ints, saved and
    restored by :meth:`save`/:meth:`load` for the FMU state.
    """

    def __init__(self, p: PlantParameters, x0, t0: float, rtol: float = 1e-9, atol: float = 1e-11,
                 h_max: float = 0.01, event_tol: float = 1e-12, u0: float = 0.0, T_d0: float = 0.0):
        self.p = p
        self.rtol = rtol
        self.atol = atol
        self.h_max = h_max
        self.event_tol = event_tol
        self.t = float(t0)
        self.x = [float(v) for v in x0]
        self.modes = initial_modes(self.t, self.x, u0, T_d0, p)
        self.h = min(h_max, 1e-4)
        self.n_steps = 0
        self.n_rejected = 0
        self.n_events = 0

    # -- state --------------------------------------------------------------------------------
    def save(self) -> dict:
        return {"t": self.t, "x": list(self.x), "modes": list(self.modes), "h": self.h,
                "n_steps": self.n_steps, "n_rejected": self.n_rejected, "n_events": self.n_events}

    def load(self, s: dict) -> None:
        self.t = float(s["t"])
        self.x = [float(v) for v in s["x"]]
        self.modes = tuple(int(m) for m in s["modes"])
        self.h = float(s["h"])
        self.n_steps = int(s["n_steps"])
        self.n_rejected = int(s["n_rejected"])
        self.n_events = int(s["n_events"])

    # -- integration --------------------------------------------------------------------------
    def advance(self, t_end: float, u: float, T_d: float) -> None:
        """Integrate from ``self.t`` to ``t_end`` with u (V) and T_d (N.m) held constant."""
        p = self.p
        rtol, atol = self.rtol, self.atol
        t, x, modes = self.t, self.x, self.modes
        h = min(self.h, self.h_max)
        f = self._rhs(modes, u, T_d)
        k1 = f(t, x)
        g_old = event_values(t, x, u, T_d, p, modes)
        steps = events = 0
        span = max(abs(t_end), 1.0)
        while t_end - t > 1e-15 * span:
            steps += 1
            if steps > MAX_STEPS_PER_CALL:
                raise IntegrationError(f"more than {MAX_STEPS_PER_CALL} steps between t = {self.t} and {t_end}")
            last = h >= t_end - t
            hs = t_end - t if last else h
            x_new, k7, err, ks = self._dopri_step(f, t, x, k1, hs, rtol, atol)
            if not math.isfinite(err):
                raise IntegrationError(f"the plant state became non-finite at t = {t} (step {hs})")
            factor = MAX_FACTOR if err == 0.0 else min(MAX_FACTOR, max(MIN_FACTOR, SAFETY * err ** -0.2))
            if err > 1.0:
                self.n_rejected += 1
                h = hs * max(MIN_FACTOR, factor)
                if h < 1e-14 * span:
                    raise IntegrationError(f"step size underflow at t = {t}: the plant is too stiff for rtol = {rtol}")
                continue
            t_new = t_end if last else t + hs
            g_new = event_values(t_new, x_new, u, T_d, p, modes)
            hit = [j for j in range(4) if g_new[j] < 0.0]
            if hit:
                t_ev, x_ev, which = self._locate(t, x, hs, ks, x_new, modes, u, T_d, g_old, hit)
                events += 1
                if events > MAX_EVENTS_PER_CALL:
                    raise IntegrationError(f"more than {MAX_EVENTS_PER_CALL} mode switches near t = {t_ev} (chattering)")
                modes, x = switch_mode(t_ev, x_ev, u, T_d, p, modes, which)
                t = t_ev
                f = self._rhs(modes, u, T_d)
                k1 = f(t, x)
                g_old = event_values(t, x, u, T_d, p, modes)
                # the event shortened this step, not the error control: keep the proposal h
                continue
            # a step shortened to hit t_end keeps the step size the error control wanted
            if not (last and hs < h):
                h = min(self.h_max, hs * factor)
            t, x, k1, g_old = t_new, x_new, k7, g_new
        self.t, self.x, self.modes, self.h = t_end, x, modes, h
        self.n_steps += steps
        self.n_events += events

    def _rhs(self, modes, u, T_d):
        return make_rhs(self.p, modes, u, T_d)

    @staticmethod
    def _dopri_step(f, t, x, k1, h, rtol, atol):
        a21 = h * A21
        y = [xi + a21 * a for xi, a in zip(x, k1)]
        k2 = f(t + C2 * h, y)
        a31, a32 = h * A31, h * A32
        y = [xi + a31 * a + a32 * b for xi, a, b in zip(x, k1, k2)]
        k3 = f(t + C3 * h, y)
        a41, a42, a43 = h * A41, h * A42, h * A43
        y = [xi + a41 * a + a42 * b + a43 * c for xi, a, b, c in zip(x, k1, k2, k3)]
        k4 = f(t + C4 * h, y)
        a51, a52, a53, a54 = h * A51, h * A52, h * A53, h * A54
        y = [xi + a51 * a + a52 * b + a53 * c + a54 * d for xi, a, b, c, d in zip(x, k1, k2, k3, k4)]
        k5 = f(t + C5 * h, y)
        a61, a62, a63, a64, a65 = h * A61, h * A62, h * A63, h * A64, h * A65
        y = [xi + a61 * a + a62 * b + a63 * c + a64 * d + a65 * e
             for xi, a, b, c, d, e in zip(x, k1, k2, k3, k4, k5)]
        k6 = f(t + h, y)
        b1, b3, b4, b5, b6 = h * B1, h * B3, h * B4, h * B5, h * B6
        x_new = [xi + b1 * a + b3 * c + b4 * d + b5 * e + b6 * g
                 for xi, a, c, d, e, g in zip(x, k1, k3, k4, k5, k6)]
        k7 = f(t + h, x_new)
        e1, e3, e4, e5, e6, e7 = h * E1, h * E3, h * E4, h * E5, h * E6, h * E7
        acc = 0.0
        for xi, xn, a, c, d, e, g, q in zip(x, x_new, k1, k3, k4, k5, k6, k7):
            r = (e1 * a + e3 * c + e4 * d + e5 * e + e6 * g + e7 * q) / (atol + rtol * max(abs(xi), abs(xn)))
            acc += r * r
        return x_new, k7, math.sqrt(acc / len(x)), (k1, k2, k3, k4, k5, k6, k7)

    @staticmethod
    def _dense(x, h, ks, theta):
        """State at t + theta*h on the step's continuous extension (4th order)."""
        coeffs = []
        for row in P:
            c, th = 0.0, theta
            for q in row:
                c += q * th
                th *= theta
            coeffs.append(c)
        return [xi + h * sum(cj * kj[i] for cj, kj in zip(coeffs, ks)) for i, xi in enumerate(x)]

    def _locate(self, t, x, h, ks, x_new, modes, u, T_d, g_old, hit):
        """Earliest zero of the event functions in ``hit`` on [t, t+h]: (t_event, x_event, index).

        Illinois (modified regula falsi) on each function's values along the continuous
        extension; the returned point is on the far side of the zero (g <= 0), to tolerance.
        """
        p = self.p
        best = None
        for j in hit:
            a, b = 0.0, 1.0
            ga, gb = g_old[j], event_values(t + h, x_new, u, T_d, p, modes)[j]
            if ga <= 0.0:
                # already at (or through) the switching surface at the step start
                cand = (0.0, j)
            else:
                side = 0
                tol = self.event_tol / h
                for _ in range(100):
                    if b - a <= tol:
                        break
                    m = b - gb * (b - a) / (gb - ga)
                    if not (a < m < b):
                        m = 0.5 * (a + b)
                    gm = event_values(t + m * h, self._dense(x, h, ks, m), u, T_d, p, modes)[j]
                    if gm > 0.0:
                        a, ga = m, gm
                        if side == -1:
                            gb *= 0.5
                        side = -1
                    else:
                        b, gb = m, gm
                        if side == 1:
                            ga *= 0.5
                        side = 1
                cand = (b, j)
            if best is None or cand[0] < best[0]:
                best = cand
        theta, j = best
        if theta >= 1.0:
            return t + h, list(x_new), j
        return t + theta * h, self._dense(x, h, ks, theta), j
