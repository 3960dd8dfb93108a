"""Performance metrics of the paper's scenarios, from sampled signals (pure numpy).

Used by ``dmservo paper`` (the metrics table and the claims) and by the sweeps.  Every function
takes time in s and signals in their own units (rad, V) as 1-d arrays of equal length, sampled
on any grid (crossing times are linearly interpolated between samples).  A quantity that does
not exist in the data (a response that never reaches 90 %, never settles) is ``nan``.
"""
from __future__ import annotations

import math

import numpy as np

#: the 2 % band of settling times
BAND = 0.02


def _as_arrays(*signals):
    arrays = [np.asarray(s, dtype=float) for s in signals]
    n = len(arrays[0])
    for a in arrays:
        if a.ndim != 1 or len(a) != n:
            raise ValueError(f"signals must be 1-d arrays of one length; got shapes {[x.shape for x in arrays]}")
    if n < 2:
        raise ValueError(f"need at least 2 samples, got {n}")
    if np.any(np.diff(arrays[0]) <= 0):
        raise ValueError("time must be strictly increasing")
    return arrays


def _first_crossing(t, y, level, start):
    """First time >= start at which y reaches level from below (interpolated), or nan."""
    idx = np.nonzero((t >= start) & (y >= level))[0]
    if len(idx) == 0:
        return math.nan
    i = idx[0]
    if i == 0 or t[i - 1] < start or y[i - 1] >= level:
        return float(t[i])
    return float(t[i - 1] + (level - y[i - 1]) * (t[i] - t[i - 1]) / (y[i] - y[i - 1]))


def _entry_time(t, dev, tol, start, stop):
    """Time from which |dev| <= tol for good within [start, stop), or nan if it ends outside."""
    mask = (t >= start) & (t < stop)
    tt, dd = t[mask], np.abs(dev[mask])
    if len(tt) == 0 or dd[-1] > tol:
        return math.nan
    outside = np.nonzero(dd > tol)[0]
    if len(outside) == 0:
        return float(tt[0])
    i = outside[-1]
    # interpolate the last exit from the band between samples i and i+1
    return float(tt[i] + (dd[i] - tol) * (tt[i + 1] - tt[i]) / (dd[i] - dd[i + 1]))


def rise_interval(t, y, reference: float = 1.0, t_step: float = 0.0) -> tuple[float, float]:
    """(t10, t90): when y (rad) first reaches 10 % and 90 % of ``reference`` after t_step (s,
    interpolated; nan where never): the interval the rise time measures."""
    t, y = _as_arrays(t, y)
    s = y / float(reference)
    return _first_crossing(t, s, 0.1, t_step), _first_crossing(t, s, 0.9, t_step)


def step_metrics(t, y, u, reference: float = 1.0, t_step: float = 0.0, t_disturbance: float = 5.0,
                 band: float = BAND) -> dict[str, float]:
    """Metrics of a step response y (rad) to ``reference`` applied at t_step, with a load
    disturbance at t_disturbance, and of the control u (V).

    rise_time: 10 % to 90 % of the reference (s); overshoot: % of the reference;
    settling_time: from t_step into the band for good before the disturbance (s);
    steady_state_error: mean of reference - y over the 0.5 s before the disturbance (rad);
    disturbance_deviation: largest |y - reference| after the disturbance (rad);
    recovery_time: from t_disturbance back into the band for good (s);
    u_max_abs, u_rms: of u over the whole run (V).
    """
    t, y, u = _as_arrays(t, y, u)
    if reference == 0.0:
        raise ValueError("reference must be non-zero for step metrics")
    r = float(reference)
    s = y / r  # normalised response
    before = (t >= t_step) & (t < t_disturbance)
    if not np.any(before):
        raise ValueError(f"no samples between t_step = {t_step} and t_disturbance = {t_disturbance}")
    t10 = _first_crossing(t, s, 0.1, t_step)
    t90 = _first_crossing(t, s, 0.9, t_step)
    tail = before & (t >= t_disturbance - 0.5)
    after = t >= t_disturbance
    tol = band * abs(r)
    settle = _entry_time(t, y - r, tol, t_step, t_disturbance)
    recover = _entry_time(t, y - r, tol, t_disturbance, math.inf)
    return {
        "rise_time": t90 - t10,
        "overshoot": max(0.0, float(np.max(s[before])) - 1.0) * 100.0,
        "settling_time": settle - t_step,
        "steady_state_error": float(np.mean(r - y[tail])) if np.any(tail) else math.nan,
        "disturbance_deviation": float(np.max(np.abs(y[after] - r))) if np.any(after) else math.nan,
        "recovery_time": recover - t_disturbance,
        "u_max_abs": float(np.max(np.abs(u))),
        "u_rms": float(np.sqrt(np.mean(u * u))),
    }


def _window(t, e, lo, hi, closed=False):
    mask = (t >= lo) & ((t <= hi) if closed else (t < hi))
    if not np.any(mask):
        return math.nan, math.nan
    w = e[mask]
    return float(np.sqrt(np.mean(w * w))), float(np.max(np.abs(w)))


def tracking_metrics(t, e, t_disturbance: float = 5.0, t_start: float = 1.0, t_end: float = 10.0,
                     u=None) -> dict[str, float]:
    """Metrics of a tracking error e = theta_m - theta_r (rad).

    max |e| over the first second of the run (the start-up, ``max_error_first_second``), RMS
    and max |e| over [t_start, t_disturbance) and [t_disturbance, t_end], and max |e| in the
    second after the disturbance; with u, also max |u| and RMS u (V).
    """
    if u is None:
        t, e = _as_arrays(t, e)
    else:
        t, e, u = _as_arrays(t, e, u)
    rms_before, max_before = _window(t, e, t_start, t_disturbance)
    rms_after, max_after = _window(t, e, t_disturbance, t_end, closed=True)
    _, max_second = _window(t, e, t_disturbance, t_disturbance + 1.0)
    _, max_first = _window(t, e, t[0], t[0] + 1.0)
    out = {
        "max_error_first_second": max_first,
        "rms_error_before": rms_before,
        "max_error_before": max_before,
        "rms_error_after": rms_after,
        "max_error_after": max_after,
        "max_error_disturbance_second": max_second,
    }
    if u is not None:
        out["u_max_abs"] = float(np.max(np.abs(u)))
        out["u_rms"] = float(np.sqrt(np.mean(u * u)))
    return out


def contact_metrics(t, tau_1, tau_2, omega_1, omega_2) -> dict[str, float]:
    """How the backlash and the friction acted, from the plant's sampled outputs.

    A gear is out of contact at a sample where its contact torque is exactly 0 (the plant's
    gap mode: in contact the torque is k(z -+ alpha) + c z_dot, which is 0 only at the instant of
    separation); a motor sticks where its speed is exactly 0 (the stick mode holds omega at 0,
    a sliding motor crosses 0 only at an instant).  Shares are fractions of the samples;
    a change shorter than the sampling step can be missed.

    gear_i_out_share, both_out_share: share of samples with gear i / both gears out of contact
    (both out: the load is free in the gap); contact_changes_i: number of engagements plus
    separations of gear i; flank_crossings_i: how often gear i engages the other flank than the
    one it touched last (it crossed the whole gap 2 alpha); stick_events_i: number of intervals in which motor i sticks (a stick
    that is already there at the first sample counts); stick_share_i: share of samples stuck.
    """
    t, tau_1, tau_2, omega_1, omega_2 = _as_arrays(t, tau_1, tau_2, omega_1, omega_2)
    out1, out2 = tau_1 == 0.0, tau_2 == 0.0
    stuck1, stuck2 = omega_1 == 0.0, omega_2 == 0.0

    def changes(b):
        return int(np.count_nonzero(b[1:] != b[:-1]))

    def onsets(b):
        return int(b[0]) + int(np.count_nonzero(b[1:] & ~b[:-1]))

    def crossings(tau):
        flank = np.sign(tau[tau != 0.0])  # +1 forward flank, -1 backward, at the samples in contact
        return int(np.count_nonzero(flank[1:] != flank[:-1]))

    return {
        "gear_1_out_share": float(np.mean(out1)),
        "gear_2_out_share": float(np.mean(out2)),
        "both_out_share": float(np.mean(out1 & out2)),
        "contact_changes_1": changes(out1),
        "contact_changes_2": changes(out2),
        "flank_crossings_1": crossings(tau_1),
        "flank_crossings_2": crossings(tau_2),
        "stick_events_1": onsets(stuck1),
        "stick_events_2": onsets(stuck2),
        "stick_share_1": float(np.mean(stuck1)),
        "stick_share_2": float(np.mean(stuck2)),
    }


# ----------------------------------------------------------------------------------------------
# Limit cycles and the largest error
# ----------------------------------------------------------------------------------------------
#: The limit-cycle detector (README, "Limit cycles").  A phase of a run *ends in a sustained
#: oscillation* when, over its last CYCLE_WINDOW s, all three hold: the command sits on its limit
#: in at least CYCLE_SATURATED_SHARE of the samples; the error swings by at least
#: CYCLE_PEAK_TO_PEAK peak to peak; and the saturated command reverses (from one limit to the
#: other) at least 2 CYCLE_MIN_PERIODS times more often than the reference reverses its
#: direction.  The last test is what tells a self-sustained bang-bang oscillation from a
#: command that saturates because the reference asks for more (a small u_max on the sine: the
#: command then reverses with the reference, about as often as it does).  The phases: before the
#: disturbance (the window ending at it, starting CYCLE_TRANSIENT after the start at the
#: earliest) and the end of the run.  The oscillation's period is the lag of the first peak of
#: the error's autocorrelation (mean removed, unbiased) after its lag-0 lobe that reaches
#: CYCLE_CORRELATION (a periodic cycle); where none does it is irregular (period nan).
CYCLE_WINDOW = 3.0  # s
CYCLE_TRANSIENT = 1.0  # s
CYCLE_SATURATED_SHARE = 0.25
CYCLE_MIN_PERIODS = 3
CYCLE_PEAK_TO_PEAK = 0.04  # rad: twice the 2 % band of a unit step
CYCLE_CORRELATION = 0.5


def _reversals(x: np.ndarray) -> int:
    """How often the sign of the non-zero entries of x changes."""
    s = np.signbit(x[x != 0.0])
    return int(np.count_nonzero(s[1:] != s[:-1]))


def _cycle_in(t, e, u, sat, r) -> dict[str, float]:
    """The detector over one window (arrays of its samples)."""
    pp = float(np.ptp(e))
    share = float(np.mean(sat))
    bang = _reversals(u[sat])  # the saturated command, from one limit to the other
    turns = _reversals(np.diff(r))  # the reference's reversals of direction
    period = corr = math.nan
    x = e - np.mean(e)
    n = len(x)
    energy = float(np.dot(x, x))
    if n >= 4 * CYCLE_MIN_PERIODS and energy > 0.0:
        full = np.correlate(x, x, mode="full")[n - 1:]
        acf = (full / np.arange(n, 0, -1)) / (energy / n)  # unbiased: acf(0) = 1
        last = n // CYCLE_MIN_PERIODS
        below = np.nonzero(acf[1:last + 1] < 0.0)[0]
        if len(below):  # the lag-0 lobe ends where acf first turns negative; the next peak is the period
            start = below[0] + 1
            rest = acf[start:last + 1]
            above = np.nonzero(rest >= CYCLE_CORRELATION)[0]
            if len(above):  # the first lobe above the threshold, and its highest point
                i0 = above[0]
                gaps = np.nonzero(rest[i0:] < CYCLE_CORRELATION)[0]
                i1 = i0 + (gaps[0] if len(gaps) else len(rest) - i0)
                lag = start + i0 + int(np.argmax(rest[i0:i1]))
                period, corr = float(lag * np.median(np.diff(t))), float(acf[lag])
            elif len(rest):
                corr = float(np.max(rest))
    cycles = (share >= CYCLE_SATURATED_SHARE and pp >= CYCLE_PEAK_TO_PEAK
              and bang >= turns + 2 * CYCLE_MIN_PERIODS)
    return {"limit_cycle": 1.0 if cycles else 0.0, "cycle_period": period, "cycle_correlation": corr,
            "cycle_peak_to_peak": pp, "cycle_saturated_share": share, "cycle_reversals": float(bang),
            "cycle_reference_reversals": float(turns), "cycle_window_start": float(t[0])}


def start_saturation_end(t, saturated, within: float = 1.0) -> float:
    """The end of a run's start-up saturation (s): the first sample after its first saturated one
    at which the command is not saturated; the run's start when it does not saturate in its first
    ``within`` s (the first sample may hold a controller's start values, before its first step)."""
    t = np.asarray(t, dtype=float)
    sat = np.asarray(saturated) != 0
    first = np.nonzero(sat & (t < t[0] + within))[0]
    if len(first) == 0:
        return float(t[0])
    free = np.nonzero(~sat[first[0]:])[0]
    return float(t[first[0] + free[0]]) if len(free) else math.nan


def startup_error(t, e, saturated, t_from: float | None = None, span: float = 1.0) -> float:
    """The start-up error read where the controller can act on it: max |e| (rad) from the end of
    the start-up saturation (or ``t_from``, s) to ``span`` s after the start; the start-up while
    the command is clamped is the same for any law that saturates there."""
    t, e = _as_arrays(t, e)
    lo = start_saturation_end(t, saturated, span) if t_from is None else t_from
    w = (t >= lo) & (t < t[0] + span)
    return float(np.max(np.abs(e[w]))) if np.any(w) else math.nan


def saturated_from_command(u) -> np.ndarray:
    """Where a run's command is saturated, read from the command alone: the samples at which |u|
    is at its largest value in the run (to 1e-12).  For a controller that clamps at +-u_max that
    is where it clamps, whenever it clamps at all (else a few samples at its peak: too few to
    count as saturated for :func:`limit_cycle`).  For a run whose controller has no ``saturated``
    output (another tool's controller FMU, a sweep that records only u)."""
    a = np.abs(np.asarray(u, dtype=float))
    peak = float(np.max(a)) if len(a) else 0.0
    return (a >= peak * (1.0 - 1e-12)) & (peak > 0.0)


def limit_cycle(t, e, u, saturated, theta_ref, t_disturbance: float | None = None) -> dict[str, float]:
    """The detector above on a run: time t (s), error e (rad), command u (V), ``saturated`` (bool
    per sample, the controller's flag), the reference theta_ref (rad), the disturbance time (s;
    None: the end of the run is the one phase).  Returns ``limit_cycle`` (1.0 when a phase ends in
    a sustained oscillation, else 0.0) and, for the first such phase (else the end of the run),
    ``cycle_period`` (s; nan: irregular or none), ``cycle_correlation`` (the autocorrelation
    peak), ``cycle_peak_to_peak`` (rad), ``cycle_saturated_share`` (1), ``cycle_reversals`` and
    ``cycle_reference_reversals`` (counts) and ``cycle_window_start`` (s: where its window starts)."""
    t, e, u, r = _as_arrays(t, e, u, theta_ref)
    sat = np.asarray(saturated, dtype=float) != 0.0
    if sat.shape != t.shape:
        raise ValueError(f"saturated must have the shape of t {t.shape}, got {sat.shape}")
    span = float(t[-1] - t[0])
    width = CYCLE_WINDOW if span >= 2 * CYCLE_WINDOW else span / 2
    windows = []
    if t_disturbance is not None:
        start = max(t[0] + CYCLE_TRANSIENT, t_disturbance - width)
        if t_disturbance - start >= CYCLE_TRANSIENT and t_disturbance <= t[-1]:
            windows.append((t >= start) & (t < t_disturbance))
    windows.append(t >= t[-1] - width)
    found = [_cycle_in(t[w], e[w], u[w], sat[w], r[w]) for w in windows if np.count_nonzero(w) >= 2]
    return next((f for f in found if f["limit_cycle"]), found[-1])


#: the largest error is looked for after the start-up, from this time on (s)
LARGEST_ERROR_FROM = 1.0
#: a both-gears-out episode that ended this long before the largest error is named as its cause (s)
RECENT_FREE_FLIGHT = 0.1


def _interval_around(mask: np.ndarray, i: int) -> tuple[int, int]:
    """The run of True in ``mask`` that holds index ``i``: (first, last) indices."""
    a = i
    while a > 0 and mask[a - 1]:
        a -= 1
    b = i
    while b + 1 < len(mask) and mask[b + 1]:
        b += 1
    return a, b


def largest_error(run, t_from: float = LARGEST_ERROR_FROM, t_disturbance: float | None = None) -> dict:
    """Where and why a run's error is largest after the start-up (t >= t_from): its time (s),
    value e (rad), the contact state of each gear (from ``tau_1``, ``tau_2``: 0 is out of contact),
    whether the command was saturated, the command (V), the reference's speed (rad/s), the last
    interval in which both gears were out (the load free in the gap) if it holds the instant or
    ended less than RECENT_FREE_FLIGHT before it, and ``why``: all of it in one sentence.
    ``run`` holds ``time``, ``e``, ``theta_ref``, ``u``, ``saturated`` and the gear torques."""
    t, e = _as_arrays(run["time"], run["e"])
    after = np.nonzero(t >= t_from)[0]
    if len(after) == 0:
        return {"time": math.nan, "e": math.nan, "why": f"the run ends before {t_from:g} s"}
    i = int(after[np.argmax(np.abs(e[after]))])
    out: dict = {"time": float(t[i]), "e": float(e[i])}
    speed = np.gradient(np.asarray(run["theta_ref"], dtype=float), t)
    out["reference_speed"] = float(speed[i])
    u = np.asarray(run["u"], dtype=float)
    out["u"] = float(u[i])
    out["saturated"] = bool(np.asarray(run["saturated"])[i]) if "saturated" in run else None
    parts = [f"|e| = {abs(e[i]):.4g} rad at t = {t[i]:.3f} s"]
    if t_disturbance is not None and t[i] >= t_disturbance:
        parts.append(f"{t[i] - t_disturbance:.3f} s after the disturbance")
    if "tau_1" in run and "tau_2" in run:
        out1, out2 = np.asarray(run["tau_1"]) == 0.0, np.asarray(run["tau_2"]) == 0.0
        out["gear_1_in_contact"], out["gear_2_in_contact"] = not out1[i], not out2[i]
        free = out1 & out2
        episode = None
        if free[i]:
            episode = _interval_around(free, i)
            parts.append(f"both gears out of contact, the load free in the gap since {t[episode[0]]:.3f} s")
        else:
            recent = np.nonzero(free[:i + 1] & (t[:i + 1] >= t[i] - RECENT_FREE_FLIGHT))[0]
            if len(recent):
                episode = _interval_around(free, int(recent[-1]))
                a, b = episode
                gear = 1 if not out1[b + 1] else 2
                parts.append(f"gear {gear} re-engaged at {t[b + 1]:.3f} s, {t[i] - t[b + 1]:.3f} s earlier, after the "
                             f"load was free in the gap for {t[b + 1] - t[a]:.3f} s")
            elif out1[i] or out2[i]:
                gone = 1 if out1[i] else 2
                a, _ = _interval_around(out1 if gone == 1 else out2, i)
                parts.append(f"held by gear {3 - gone} alone, gear {gone} out of contact since {t[a]:.3f} s")
            else:
                parts.append("both gears in contact")
        if episode is not None:
            out["free_from"], out["free_to"] = float(t[episode[0]]), float(t[min(episode[1] + 1, len(t) - 1)])
    if out["saturated"] is not None:
        parts.append(f"command saturated at {u[i]:+.4g} V" if out["saturated"] else f"command {u[i]:+.4g} V, not saturated")
    parts.append(f"reference moving at {speed[i]:+.3g} rad/s" if abs(speed[i]) > 1e-9 else "reference at rest")
    out["why"] = "; ".join(parts)
    return out


# ----------------------------------------------------------------------------------------------
# The metrics of a run of one of the project's systems, chosen by what its scenario is
# (``dmservo paper`` and ``dmservo sweep`` both measure their runs with these)
# ----------------------------------------------------------------------------------------------
#: the plant outputs that ``contact_metrics`` reads: gear contact torques (N.m), motor speeds (rad/s)
GEAR_SIGNALS = ("tau_1", "tau_2", "omega_1", "omega_2")


def scenario_metrics(scenario, run) -> dict[str, float]:
    """The paper's metrics of ``run`` for what its scenario is, not what its system is called:
    ``scenario`` holds the scenario component's parameter values (ServoScenario's names; at least
    ``reference``, the others default to ServoScenario's).  A step reference (0) gets the step
    metrics of the step from ``theta_0`` to ``theta_0 + step_amplitude`` at ``step_time``, a sum of
    sines (1) the tracking metrics; both measure the disturbance from ``disturbance_time``.
    ``run`` holds arrays ``time`` (s), ``theta_m``, ``e`` (rad) and ``u`` (V); with the
    controller's ``saturated`` flag and ``theta_ref`` too, the limit-cycle detector's values
    (:func:`limit_cycle`) are added, and for the sines ``max_error_startup`` (:func:`startup_error`)."""
    from fmus.scenario.signals import SINES, STEP, ScenarioParameters

    d = ScenarioParameters()
    kind = scenario.get("reference")
    t_d = float(scenario.get("disturbance_time", d.disturbance_time))
    # a Boolean is no reference kind, although True == 1
    if kind == STEP and not isinstance(kind, bool):
        level = float(scenario.get("theta_0", d.theta_0)) + float(scenario.get("step_amplitude", d.step_amplitude))
        out = step_metrics(run["time"], run["theta_m"], run["u"], reference=level,
                           t_step=float(scenario.get("step_time", d.step_time)), t_disturbance=t_d)
    elif kind == SINES and not isinstance(kind, bool):
        out = tracking_metrics(run["time"], run["e"], t_disturbance=t_d, u=run["u"])
    else:
        raise ValueError(f"scenario.reference = {kind!r}: expected {STEP} (step) or {SINES} (sum of sines)")
    if "saturated" in run:
        if kind == SINES:
            out["max_error_startup"] = startup_error(run["time"], run["e"], run["saturated"])
        out.update(limit_cycle(run["time"], run["e"], run["u"], run["saturated"], run["theta_ref"], t_disturbance=t_d))
    return out


#: The unit of every metric this module computes (step, tracking and contact metrics), for the
#: tables and plots that show them: "1" for a share of samples, "count" for a number of events
UNITS: dict[str, str] = {
    "rise_time": "s", "overshoot": "%", "settling_time": "s", "steady_state_error": "rad",
    "disturbance_deviation": "rad", "recovery_time": "s",
    "max_error_first_second": "rad", "max_error_startup": "rad", "rms_error_before": "rad", "max_error_before": "rad",
    "rms_error_after": "rad", "max_error_after": "rad", "max_error_disturbance_second": "rad",
    "u_max_abs": "V", "u_rms": "V",
    "gear_1_out_share": "1", "gear_2_out_share": "1", "both_out_share": "1",
    "contact_changes_1": "count", "contact_changes_2": "count", "flank_crossings_1": "count",
    "flank_crossings_2": "count", "stick_events_1": "count", "stick_events_2": "count",
    "stick_share_1": "1", "stick_share_2": "1",
    "limit_cycle": "1", "cycle_period": "s", "cycle_correlation": "1", "cycle_peak_to_peak": "rad",
    "cycle_saturated_share": "1", "cycle_reversals": "count", "cycle_reference_reversals": "count",
    "cycle_window_start": "s",
}


def scenario_metric_names(reference: int) -> list[str]:
    """The keys :func:`scenario_metrics` returns for the reference kind ``reference``."""
    # the names only: any run the metrics accept will do
    t = np.linspace(0.0, 10.0, 1001)
    y = 1.0 - np.exp(-5.0 * t)
    run = {"time": t, "theta_ref": np.ones_like(t), "theta_m": y, "u": np.zeros_like(t), "e": y - 1.0,
           "saturated": np.zeros(len(t), dtype=bool)}
    return list(scenario_metrics({"reference": reference}, run))


def system_metrics(run, scenario=None) -> dict[str, float]:
    """The metrics of one run of a system, chosen by its scenario's values (ServoScenario's
    defaults, under the parameters ``run`` recorded (``run["parameters"]["scenario"]``, as
    ``dmservo paper`` keeps them), under ``scenario``), and how the backlash and friction acted
    when ``run`` holds the plant's :data:`GEAR_SIGNALS`."""
    from fmus.scenario.signals import ScenarioParameters

    d = ScenarioParameters()
    values = {"reference": d.reference, "theta_0": d.theta_0, "step_amplitude": d.step_amplitude,
              "step_time": d.step_time, "disturbance_time": d.disturbance_time}
    values.update(run.get("parameters", {}).get("scenario", {}))
    values.update(scenario or {})
    out = scenario_metrics(values, run)
    if all(g in run for g in GEAR_SIGNALS):
        out.update(contact_metrics(run["time"], *(run[g] for g in GEAR_SIGNALS)))
    return out
