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
    ``run`` holds arrays ``time`` (s), ``theta_m``, ``e`` (rad) and ``u`` (V)."""
    from dmservo_scenario.signals import SINES, STEP, ScenarioParameters

    d = ScenarioParameters()
    kind = scenario.get("reference")
    t_d = float(scenario.get("disturbance_time", d.disturbance_time))
    # a Boolean is no reference kind, although True == 1
    if kind == STEP and not isinstance(kind, bool):
        level = float(scenario.get("theta_0", d.theta_0)) + float(scenario.get("step_amplitude", d.step_amplitude))
        return step_metrics(run["time"], run["theta_m"], run["u"], reference=level,
                            t_step=float(scenario.get("step_time", d.step_time)), t_disturbance=t_d)
    if kind == SINES and not isinstance(kind, bool):
        return tracking_metrics(run["time"], run["e"], t_disturbance=t_d, u=run["u"])
    raise ValueError(f"scenario.reference = {kind!r}: expected {STEP} (step) or {SINES} (sum of sines)")


#: The unit of every metric this module computes (step, tracking and contact metrics), for the
#: tables and plots that show them: "1" for a share of samples, "count" for a number of events
UNITS: dict[str, str] = {
    "rise_time": "s", "overshoot": "%", "settling_time": "s", "steady_state_error": "rad",
    "disturbance_deviation": "rad", "recovery_time": "s",
    "max_error_first_second": "rad", "rms_error_before": "rad", "max_error_before": "rad",
    "rms_error_after": "rad", "max_error_after": "rad", "max_error_disturbance_second": "rad",
    "u_max_abs": "V", "u_rms": "V",
    "gear_1_out_share": "1", "gear_2_out_share": "1", "both_out_share": "1",
    "contact_changes_1": "count", "contact_changes_2": "count", "flank_crossings_1": "count",
    "flank_crossings_2": "count", "stick_events_1": "count", "stick_events_2": "count",
    "stick_share_1": "1", "stick_share_2": "1",
}


def scenario_metric_names(reference: int) -> list[str]:
    """The keys :func:`scenario_metrics` returns for the reference kind ``reference``."""
    # the names only: any run the metrics accept will do
    t = np.linspace(0.0, 10.0, 1001)
    y = 1.0 - np.exp(-5.0 * t)
    run = {"time": t, "theta_ref": np.ones_like(t), "theta_m": y, "u": np.zeros_like(t), "e": y - 1.0}
    return list(scenario_metrics({"reference": reference}, run))


def system_metrics(run, scenario=None) -> dict[str, float]:
    """The metrics of one run of a system, chosen by its scenario's values (ServoScenario's
    defaults, under the parameters ``run`` recorded (``run["parameters"]["scenario"]``, as
    ``dmservo paper`` keeps them), under ``scenario``), and how the backlash and friction acted
    when ``run`` holds the plant's :data:`GEAR_SIGNALS`."""
    from dmservo_scenario.signals import ScenarioParameters

    d = ScenarioParameters()
    values = {"reference": d.reference, "theta_0": d.theta_0, "step_amplitude": d.step_amplitude,
              "step_time": d.step_time, "disturbance_time": d.disturbance_time}
    values.update(run.get("parameters", {}).get("scenario", {}))
    values.update(scenario or {})
    out = scenario_metrics(values, run)
    if all(g in run for g in GEAR_SIGNALS):
        out.update(contact_metrics(run["time"], *(run[g] for g in GEAR_SIGNALS)))
    return out
