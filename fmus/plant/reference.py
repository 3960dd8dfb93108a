"""Reference simulator of the plant: scipy's solve_ivp with located mode-switching events.

Independent of the FMU's integrator (:mod:`fmus.plant.integrator`): it shares only the
equations of :mod:`fmus.plant.model` (whose arithmetic is the kernel's, compiled when numba
is available).  Inputs are held constant over given intervals, as a
co-simulation master holds them over a communication step.
"""
from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

from .model import PlantParameters, initial_modes, make_event_values, make_rhs, switch_mode

#: Tolerances the plant's accuracy requirement is (rtol <= 1e-10, atol <= 1e-12).
RTOL = 1e-10
ATOL = 1e-12
MAX_EVENTS_PER_INTERVAL = 10_000
#: s: how long after the start of a mode a function on its surface is looked at, the FMU's
#: integrator's default event tolerance (``PlantIntegrator(event_tol=...)``).
EVENT_RESOLUTION = 1e-12


def simulate(
    p: PlantParameters,
    x0,
    times,
    u_values,
    T_d_values,
    rtol: float = RTOL,
    atol: float = ATOL,
    method: str = "DOP853",
    return_events: bool = False,
):
    """States at ``times`` (shape (len(times), 8)) with u_values[k], T_d_values[k] held on
    [times[k], times[k+1]).

    Each event (contact, separation, stick, slip) is located by solve_ivp's root finder on
    its dense output, the mode is switched (``model.switch_mode``, the kernel's), and
    integration restarts there.
    """
    times = np.asarray(times, dtype=float)
    if times.ndim != 1 or len(times) < 2 or np.any(np.diff(times) <= 0):
        raise ValueError("times must be a strictly increasing 1-d sequence of at least 2 instants")
    if len(u_values) < len(times) - 1 or len(T_d_values) < len(times) - 1:
        raise ValueError("u_values and T_d_values need one value per interval of times")
    x = [float(v) for v in x0]
    modes = initial_modes(times[0], x, p)
    out = np.empty((len(times), len(x)))
    out[0] = x
    events = []
    entered = None  # the function the current mode was entered on (on its surface at the switch)

    def events_of(g, skip=()):
        def make_event(j):
            def ev(tt, y):
                return g(tt, y)[j]

            ev.terminal = True
            ev.direction = -1
            return ev

        return [make_event(j) for j in range(4) if j not in skip]

    for k in range(len(times) - 1):
        t, t_end = float(times[k]), float(times[k + 1])
        u, T_d = float(u_values[k]), float(T_d_values[k])
        n_events = 0
        while t < t_end:
            fun = make_rhs(p, modes, u, T_d)
            g = make_event_values(p, modes)
            g0 = g(t, x)
            # The same event semantics as the FMU's integrator (kernel.locate): a function
            # through its surface at the start (a contact switch moved the torque on a stuck
            # motor above F_s) switches at once; one on its surface (the one the mode was
            # entered on, or exactly 0) switches only when it comes back to it after leaving it
            # on its valid side, so it is looked at EVENT_RESOLUTION after the start.
            which = next((j for j in range(4) if g0[j] < 0.0 and j != entered), None)
            on_surface = [j for j in range(4) if j == entered or g0[j] == 0.0]
            entered = None
            if which is None and on_surface:
                t1 = min(t + EVENT_RESOLUTION, t_end)
                skip = set(on_surface)
                kept = [j for j in range(4) if j not in skip]
                sol = _solve(fun, t, t1, x, method, rtol, atol, events_of(g, skip))
                x, t = list(sol.y[:, -1]), float(sol.t[-1])
                if sol.status == 1:
                    which = kept[next(i for i, te in enumerate(sol.t_events) if len(te))]
                else:
                    g1 = g(t, x)
                    which = next((j for j in on_surface if g1[j] <= 0.0), None)
                    if which is None:
                        continue  # all left on their valid side: detected as usual from here
            if which is None:
                sol = _solve(fun, t, t_end, x, method, rtol, atol, events_of(g))
                x, t = list(sol.y[:, -1]), float(sol.t[-1])
                if sol.status != 1:
                    break
                which = next(j for j, te in enumerate(sol.t_events) if len(te))
            modes, x = switch_mode(t, x, p, modes, which)
            entered = which
            events.append((t, which, modes))
            n_events += 1
            if n_events > MAX_EVENTS_PER_INTERVAL:
                raise RuntimeError(f"more than {MAX_EVENTS_PER_INTERVAL} events in [{times[k]}, {t_end}]")
        out[k + 1] = x
    return (out, events) if return_events else out


def _solve(fun, t0, t1, x, method, rtol, atol, events):
    sol = solve_ivp(fun, (t0, t1), x, method=method, rtol=rtol, atol=atol, events=events)
    if sol.status == -1:
        raise RuntimeError(f"reference integration failed at t = {t0}: {sol.message}")
    return sol
