"""The paper's four claims judged: when a comparison of ACAC and FACAC can be decided, each
claim's rows and its verdict, and the numbers as the report prints them."""
from __future__ import annotations

import math

import numpy as np

from dmservo.studies.metrics import rise_interval, start_saturation_end
from dmservo.studies.verdict import DIGITS
from dmservo.studies.verdict import verdict as _verdict
from ssp.catalogue import REGIMES

#: the two readings of the reset rule of (16) (the controller's ``ui_literal``)
READINGS = {"literal": {}, "reset": {"ui_literal": False}}
READING_LABELS = {"literal": "(16) literally", "reset": "(16) reset where θr moves"}
READING_TEXT = {"literal": "the paper literally: u_i = 0 while θr holds still, so no integral acts on the step",
                "reset": "the integral acts while θr holds still and is reset to 0 where θr moves"}
CLAIMS = ("quicker response", "higher steady accuracy", "stronger anti-interference", "better robustness")
VERDICTS = ("holds", "does not hold", "tie", "not decidable here")

#: the paper, as the project's copy of its text gives it (no authors or venue survive in it)
CITATION = ("*All-Coefficient Adaptive Control of Dual-Motor Driving Servo System* (the project's copy of the "
            "text names no authors or venue; supported by NSFC grant 61074023), section 4 and Figs. 4-8")


def fmt_value(v) -> str:
    if isinstance(v, str):
        return v
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "—"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    return f"{v:.{DIGITS}g}"


def percent(v) -> str:
    return "—" if v is None or math.isnan(v) else f"{100.0 * v:.1f}"


def same_printed(a: float, b: float) -> bool:
    return fmt_value(a) == fmt_value(b)


def is_cycling(m: dict) -> bool:
    return bool(m.get("limit_cycle", 0.0))


# ----------------------------------------------------------------------------------------------
# When a comparison can be decided
# ----------------------------------------------------------------------------------------------
def decidable(a, f, window: tuple[float, float], instants: tuple[float, float] | None = None) -> tuple[bool, str]:
    """Whether ACAC's run ``a`` and FACAC's ``f`` (arrays ``time``, ``u``, ``saturated``) can decide a
    metric that reads the window [t0, t1] s (``instants``: the times at which each run's value is
    taken, for a maximum), and why.  Not decidable: the applied commands are bit-identical from the
    start to the end of the window (the plant saw the same input, the runs are the same run); the
    value is taken, in both runs, before the commands first differ; or both commands sit on the same
    limit in every sample of the window.  Decidable otherwise, the reason saying where the commands
    first differ."""
    t = np.asarray(a["time"])
    if len(t) != len(f["time"]) or np.any(t != np.asarray(f["time"])):
        raise ValueError("the two runs are not on one time grid")
    ua, uf = np.asarray(a["u"]), np.asarray(f["u"])
    t0, t1 = window
    upto = t <= t1 + 1e-12
    differ = np.nonzero(ua[upto] != uf[upto])[0]
    if len(differ) == 0:
        return False, f"the applied commands are bit-identical over [0, {t1:.3g}] s"
    first = float(t[differ[0]])
    if instants is not None and max(instants) < first:
        return False, (f"the value is taken at {max(instants):.3f} s in both runs, before the commands first differ "
                       f"({first:.3f} s)")
    inside = (t >= t0 - 1e-12) & upto
    sa, sf = np.asarray(a["saturated"])[inside], np.asarray(f["saturated"])[inside]
    if len(sa) and np.all(sa) and np.all(sf) and np.all(np.sign(ua[inside]) == np.sign(uf[inside])):
        return False, f"both commands sit on the same limit throughout [{t0:.3f}, {t1:.3f}] s"
    return True, f"the commands first differ at {first:.3f} s"


def startup_after_saturation(a, f, t_end: float = 1.0) -> dict:
    """The sine's start-up metric: max |e| from the moment both commands have left their start-up
    saturation (the later of the two) to ``t_end`` (s), per run, with the times it is taken at."""
    t = np.asarray(a["time"])
    ts = max(start_saturation_end(a["time"], a["saturated"]), start_saturation_end(f["time"], f["saturated"]))
    w = (t >= ts) & (t < t[0] + t_end)
    out = {"from": ts, "to": t[0] + t_end}
    for key, run in (("acac", a), ("facac", f)):
        e = np.abs(np.asarray(run["e"]))[w]
        i = int(np.argmax(e)) if len(e) else 0
        out[key] = float(e[i]) if len(e) else math.nan
        out[f"{key}_at"] = float(t[w][i]) if len(e) else math.nan
    return out


def _max_at(run, lo: float, hi: float, level: float | None = None) -> float:
    """The time at which |e| (or |theta_m - level|) is largest in [lo, hi)."""
    t = np.asarray(run["time"])
    w = (t >= lo) & (t < hi)
    dev = np.abs(np.asarray(run["theta_m"]) - level) if level is not None else np.abs(np.asarray(run["e"]))
    return float(t[w][int(np.argmax(dev[w]))])


# ----------------------------------------------------------------------------------------------
# The claims
# ----------------------------------------------------------------------------------------------
#: step variants on which the feedforward acts (it acts on reference changes: the paper's unit
#: step gives it one sample, where the command is clamped anyway); label -> scenario overrides
SMALL_STEP = 0.02  # rad: the first command is about 1800 V per rad of step, so 0.02 rad stays below 50 V
STEP_VARIANTS = {
    f"step of {SMALL_STEP} rad (below saturation)": {"step_amplitude": SMALL_STEP},
    "rate-limited step, 5 rad/s to 1 rad": {"step_rate": 5.0},
    "rate-limited step, 2 rad/s to 1 rad": {"step_rate": 2.0},
}


def step_claims(a, f, ma, mf, sc) -> list[tuple]:
    """(claim, metric, ACAC, FACAC, decidable, why) of a step pair."""
    level = sc.get("theta_0", 0.0) + sc["step_amplitude"]
    t_step, t_d = sc.get("step_time", 0.0), sc["disturbance_time"]
    t_end = float(a["time"][-1])
    ra, rf = rise_interval(a["time"], a["theta_m"], level, t_step), rise_interval(f["time"], f["theta_m"], level, t_step)
    lo, hi = np.nanmin([ra[0], rf[0]]), np.nanmax([ra[1], rf[1]])
    rise = decidable(a, f, (lo, hi if math.isfinite(hi) else t_d))
    steady = decidable(a, f, (t_d - 0.5, t_d))
    dist = decidable(a, f, (t_d, t_end), (_max_at(a, t_d, math.inf, level), _max_at(f, t_d, math.inf, level)))
    return [("quicker response", "rise time 10-90 % (s)", ma["rise_time"], mf["rise_time"], *rise),
            ("higher steady accuracy", "abs mean error over the 0.5 s before the disturbance (rad)",
             abs(ma["steady_state_error"]), abs(mf["steady_state_error"]), *steady),
            ("stronger anti-interference", f"max abs e after the {sc['disturbance']:g} N.m step (rad)",
             ma["disturbance_deviation"], mf["disturbance_deviation"], *dist)]


def _sine_claims(a, f, ma, mf, sc) -> list[tuple]:
    t_d = sc["disturbance_time"]
    s = startup_after_saturation(a, f)
    start = decidable(a, f, (s["from"], s["to"]), (s["acac_at"], s["facac_at"]))
    steady = decidable(a, f, (1.0, t_d))
    dist = decidable(a, f, (t_d, t_d + 1.0), (_max_at(a, t_d, t_d + 1.0), _max_at(f, t_d, t_d + 1.0)))
    return [("quicker response", f"max abs e from the end of the start-up saturation ({s['from']:.2f} s) to 1 s (rad)",
             s["acac"], s["facac"], *start),
            ("higher steady accuracy", "RMS error over [1 s, 5 s) (rad)", ma["rms_error_before"], mf["rms_error_before"],
             *steady),
            ("stronger anti-interference", f"max abs e in the second after the {sc['disturbance']:g} N.m step (rad)",
             ma["max_error_disturbance_second"], mf["max_error_disturbance_second"], *dist)]


def _claim_row(claim, figure, metric, regime, reading, va, vf, ok, why, cycles=(False, False)) -> dict:
    if any(cycles):
        who = " and ".join(n for n, c in zip(("ACAC", "FACAC"), cycles) if c)
        ok, why = False, f"{who} limit-cycles here: the metric does not measure tracking"
    return {"claim": claim, "figure": figure, "metric": metric, "regime": regime, "reading": reading,
            "acac": va, "facac": vf, "verdict": _verdict(vf, va) if ok else "not decidable here", "why": why}


def claims(pairs: dict, robust: dict) -> list[dict]:
    """The paper's four claims on every pair of runs: ``pairs[(regime, reading)][label]`` = (ACAC
    run, FACAC run, ACAC metrics, FACAC metrics, scenario values, scenario kind); ``robust``: the
    robustness study per (regime, reading).  A metric (smaller is better), the two numbers, and a
    verdict only where the comparison is decidable (:func:`decidable`), else "not decidable here"."""
    rows = []
    for (regime, reading), by_label in pairs.items():
        for label, (a, f, ma, mf, sc, kind) in by_label.items():
            spec = step_claims(a, f, ma, mf, sc) if kind == "step" else _sine_claims(a, f, ma, mf, sc)
            for claim, metric, va, vf, ok, why in spec:
                rows.append(_claim_row(claim, label, metric, regime, reading, va, vf, ok, why, (is_cycling(ma), is_cycling(mf))))
        rb = robust[regime, reading]
        for scenario, column, what in (("step", "step_deviation", "max abs e after the disturbance"),
                                       ("sine", "sine_rms", "RMS error over [1, 10] s")):
            r = robustness_verdict(rb, scenario, column)
            rows.append({"claim": "better robustness", "figure": FIGURE_LABELS[scenario], "regime": regime,
                         "reading": reading,
                         "metric": f"variants held without a limit cycle (of {r['n']}), then the worst {what} (rad) "
                                   f"over the {r['common']} where neither cycles",
                         "acac": r["acac"], "facac": r["facac"], "acac_held": r["acac_held"],
                         "facac_held": r["facac_held"], "verdict": r["verdict"], "why": r["why"]})
    return rows


FIGURE_LABELS = {"step": "Fig. 4 (unit step)", "sine": "Figs. 5-8 (sine)"}


def robustness_verdict(rb: dict, scenario: str, column: str) -> dict:
    """Robustness on one scenario: per controller the variants it holds without a limit cycle;
    then the worst error over the variants where neither cycles; decidable only where some variant
    gives the two controllers different commands."""
    n = len(rb)
    held = {c: sum(not row[f"{c}_{scenario}_cycles"] for row in rb.values()) for c in ("acac", "facac")}
    common = [row for row in rb.values() if not row[f"acac_{scenario}_cycles"] and not row[f"facac_{scenario}_cycles"]]
    worst = {c: max((row[f"{c}_{column}"] for row in common), default=math.nan) for c in ("acac", "facac")}
    out = {"n": n, "common": len(common), "acac_held": held["acac"], "facac_held": held["facac"],
           "acac": worst["acac"], "facac": worst["facac"]}
    if all(row[f"{scenario}_commands_identical"] for row in rb.values()):
        out.update(verdict="not decidable here",
                   why=f"in every variant the two commands are bit-identical (ACAC and FACAC hold {held['acac']} of {n} "
                       "without a cycle alike)")
    elif held["facac"] != held["acac"]:
        out.update(verdict="holds" if held["facac"] > held["acac"] else "does not hold",
                   why=f"FACAC holds {held['facac']} of {n} variants without a limit cycle, ACAC {held['acac']}")
    elif not common:
        out.update(verdict="not decidable here", why="every variant limit-cycles with one controller at least")
    else:
        out.update(verdict=_verdict(worst["facac"], worst["acac"]),
                   why=f"both hold {held['acac']} of {n} variants without a limit cycle; the worst error over those is "
                       "compared")
    return out


def claim_summary(rows: list[dict]) -> list[dict]:
    """Per claim, one verdict over every decidable comparison (all regimes, readings, figures and
    variants): holds / does not hold where they agree, mixed where not, not decidable where none
    is; and its reason in one line: per figure or variant how many of its comparisons hold (with
    the numbers of the defaults: regime of Assumption 1, (16) literally), and where and why it is
    not decidable."""
    out = []
    for claim in CLAIMS:
        mine = [r for r in rows if r["claim"] == claim]
        decided = [r for r in mine if r["verdict"] != "not decidable here"]
        counts = {v: sum(r["verdict"] == v for r in decided) for v in ("holds", "does not hold", "tie")}
        if not decided:
            verdict = "not decidable here"
        elif counts["holds"] == len(decided):
            verdict = "holds"
        elif counts["does not hold"] == len(decided):
            verdict = "does not hold"
        else:
            verdict = "mixed"
        labels = list(dict.fromkeys(r["figure"] for r in mine))
        parts, undecided = [], []
        for label in labels:
            rs = [r for r in mine if r["figure"] == label]
            dec = [r for r in rs if r["verdict"] != "not decidable here"]
            if not dec:
                undecided.append((label, rs[0]["why"]))
                continue
            h, d, t = (sum(r["verdict"] == v for r in dec) for v in ("holds", "does not hold", "tie"))
            default = next((r for r in dec if r["regime"] == REGIMES[0] and r["reading"] == "literal"), None)
            nums = "" if default is None else (f"; defaults: FACAC {fmt_value(default['facac'])}, ACAC {fmt_value(default['acac'])}"
                                               if claim != "better robustness" else f"; defaults: {default['why']}")
            rest = f", {len(rs) - len(dec)} not decidable" if len(dec) < len(rs) else ""
            metric = (default or dec[0])["metric"]
            parts.append(f"{label}, {metric}: {h} hold, {d} do not, {t} tie{rest}{nums}")
        line = "; ".join(parts)
        if undecided:
            line += ("; " if line else "") + "not decidable on " + "; ".join(f"{label} ({why})" for label, why in undecided)
        out.append({"claim": claim, "verdict": verdict, "decided": len(decided), "of": len(mine), **counts,
                    "line": line})
    return out
