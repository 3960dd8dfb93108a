"""``dmservo paper``: reproduce Figures 4-8 of the paper, measure, and judge its claims.

Runs the paper's four systems in the regime of Assumption 1 (the plant's defaults: the gears
separate and re-engage, ``fmus/plant/README.md``) and the same four in the preloaded regime
(``*_preloaded``: w = 50 N.m per motor, the gears never open) through the FMUs with the
co-simulation master, writes their CSVs, the figures (PNG and SVG), ``metrics.json`` and
``report.md``.  The report opens with a summary (the paper, its four claims, a verdict each) and
then gives the evidence: a claim is judged only where the two controllers acted differently (a
comparison of bit-identical commands is "not decidable here", with the reason), on the paper's
figures and on labelled variants where the feedforward acts, under both readings of (16) and in
both regimes; every run says whether it limit-cycles (``dmservo.metrics.limit_cycle``) and where
and why its error is largest; the stability margin over the unknowns the cycles depend on
(``dmservo.margins``); the estimator guard's activity per system; the robustness variants; the
in-process check that the FMU layer adds nothing; and the open choices.  Nothing in the report is
typed in: every number comes from these runs.
"""
from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Callable

import numpy as np

from dmservo_controller.law import AcacParameters
from dmservo_fmu_common.spec import quoted
from dmservo_ssp import catalogue
from dmservo_ssp.catalogue import REGIME_LABELS, REGIMES, SYSTEMS

from . import closed_loop, margins
from .build import ensure_built
from .fileio import jsonable, write_atomic
from .metrics import GEAR_SIGNALS, largest_error, rise_interval, start_saturation_end, system_metrics
from .verdict import DIGITS
from .verdict import verdict as _verdict

#: in-process versus co-simulation, rad: the same code on the same grid (the same compiled modules,
#: dmservo/aot.py), so at most rounding could differ
FMU_LAYER_TOLERANCE = 1e-9
#: where the loop amplifies rounding, the tolerance is what it does to a perturbation of this size
#: of theta_m(0) (rad, a few hundred ulps near 0), times SENSITIVITY_FACTOR
SENSITIVITY_PERTURBATION = 1e-14
SENSITIVITY_FACTOR = 10.0
#: the in-process studies run on the systems' own 1 ms grid (the FMU runs'), so their numbers and
#: the paper figures' are read alike; the margin map, with many more runs, on the 10 ms sample grid
STUDY_STEP = catalogue.BASE_STEP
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


def system_name(base: str, regime: str) -> str:
    """The catalogue's system ``base`` (e.g. ``sine_facac``) in ``regime``."""
    return catalogue.variant(base, regime).name


def _fmt(v) -> str:
    if isinstance(v, str):
        return v
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "—"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    return f"{v:.{DIGITS}g}"


#: the law's defaults, quoted in the report
_LAW = AcacParameters()


def _pct(v) -> str:
    return "—" if v is None or math.isnan(v) else f"{100.0 * v:.1f}"


def _same(a: float, b: float) -> bool:
    return _fmt(a) == _fmt(b)


def _cyc(m: dict) -> bool:
    return bool(m.get("limit_cycle", 0.0))


# ----------------------------------------------------------------------------------------------
# Running
# ----------------------------------------------------------------------------------------------
def _column(data: np.ndarray, name: str) -> np.ndarray:
    if name not in data.dtype.names:
        raise RuntimeError(f"the co-simulation result has no column {name!r}")
    return np.asarray(data[name], dtype=float)


def run_systems(ssps: dict[str, Path], out_dir: Path, progress) -> dict[str, dict[str, np.ndarray]]:
    from dmservo_orchestrator import simulate

    runs = {}
    for i, name in enumerate(SYSTEMS, 1):
        t0 = time.perf_counter()
        result = simulate(ssps[name], output_file=out_dir / f"{name}.csv")
        d = result.data
        runs[name] = {
            "time": _column(d, "time"),
            "theta_ref": _column(d, "scenario.theta_ref"),
            "theta_m": _column(d, "plant.theta_m"),
            "u": _column(d, "controller.u"),
            "saturated": _column(d, "controller.saturated") != 0.0,
            "T_d": _column(d, "scenario.T_d"),
            **{g: _column(d, f"plant.{g}") for g in GEAR_SIGNALS},
        }
        runs[name]["e"] = runs[name]["theta_m"] - runs[name]["theta_ref"]
        runs[name]["parameters"] = {c: {v: r.value for v, r in vals.items()} for c, vals in result.parameters.items()}
        progress(f"[{i}/{len(SYSTEMS)}] {name}: {result.rows} rows in {time.perf_counter() - t0:.2f} s "
                 f"-> {out_dir / (name + '.csv')}")
    return runs


def in_process_check(runs) -> dict[str, dict[str, float]]:
    """Per system: ``difference``, max |theta_m(co-simulation) - theta_m(in-process)| (rad, same
    parameters and grid); ``sensitivity``, max |theta_m| difference the in-process loop itself makes
    of a SENSITIVITY_PERTURBATION of theta_m(0) (how much this loop amplifies rounding); and the
    ``tolerance`` the difference is held to, FMU_LAYER_TOLERANCE or SENSITIVITY_FACTOR times the
    sensitivity where that is larger.  Each run also gets the in-process controller's RLS counters
    (``run["estimator"]``)."""
    out = {}
    for name, run in runs.items():
        params = run["parameters"]
        h = float(np.median(np.diff(run["time"])))
        kw = dict(controller=params.get("controller"), scenario=params.get("scenario"),
                  stop_time=float(run["time"][-1]), base_step=h)
        ref = closed_loop.run(name, plant=params.get("plant"), **kw)
        if len(ref["time"]) != len(run["time"]) or np.abs(ref["time"] - run["time"]).max() > 1e-9:
            raise RuntimeError(f"{name}: the in-process grid does not match the co-simulation's")
        plant = dict(params.get("plant") or {})
        plant["theta_m_0"] = float(plant.get("theta_m_0", 0.0)) + SENSITIVITY_PERTURBATION
        moved = closed_loop.run(name, plant=plant, **kw)
        run["theta_m_in_process"] = ref["theta_m"]
        run["estimator"] = ref.estimator
        sensitivity = float(np.abs(moved["theta_m"] - ref["theta_m"]).max())
        out[name] = {"difference": float(np.abs(ref["theta_m"] - run["theta_m"]).max()), "sensitivity": sensitivity,
                     "tolerance": max(FMU_LAYER_TOLERANCE, SENSITIVITY_FACTOR * sensitivity)}
    return out


def _regime_plant(regime: str) -> dict:
    import dataclasses

    from dmservo_plant.model import REGIMES as PLANT_REGIMES
    from dmservo_plant.model import PlantParameters

    base = dataclasses.asdict(PlantParameters(**PLANT_REGIMES[regime]))
    return {k: v for k, v in base.items() if isinstance(v, float)}


def _scenario(name: str, scenario=None) -> dict:
    return {**catalogue.system(name).parameters["scenario"], **(scenario or {})}


def _run(base: str, regime: str, plant=None, controller=None, scenario=None, base_step=STUDY_STEP):
    """One in-process run of a paper system: (Trajectories, its metrics)."""
    name = system_name(base, regime)
    r = closed_loop.run(name, plant=plant, controller=controller, scenario=scenario, base_step=base_step)
    return r, system_metrics(r, _scenario(name, scenario))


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


def _step_claims(a, f, ma, mf, sc) -> list[tuple]:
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
            spec = _step_claims(a, f, ma, mf, sc) if kind == "step" else _sine_claims(a, f, ma, mf, sc)
            for claim, metric, va, vf, ok, why in spec:
                rows.append(_claim_row(claim, label, metric, regime, reading, va, vf, ok, why, (_cyc(ma), _cyc(mf))))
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
            nums = "" if default is None else (f"; defaults: FACAC {_fmt(default['facac'])}, ACAC {_fmt(default['acac'])}"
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


# ----------------------------------------------------------------------------------------------
# Studies (in-process: many quick runs of the pure modules)
# ----------------------------------------------------------------------------------------------
#: plant variants: parameter -> factor on the regime's value
ROBUSTNESS_CASES = {
    "nominal": {},
    **{f"{name} x {factor:g}": {name: factor}
       for name, factor in (("J_m", 0.7), ("J_m", 1.25), ("J_m", 1.5), ("alpha", 0.5), ("alpha", 1.5), ("k_0", 0.7))},
    "friction x 3": {"F_c": 3.0, "F_s": 3.0},
    **{f"bias w x {factor:g}": {"w": factor} for factor in (0.5, 0.7, 2.0)},
}


def _sine_rms_1_10(m: dict) -> float:
    """RMS error over [1, 10] s from the two windows [1, 5) and [5, 10] (4 s and 5 s long)."""
    return math.sqrt((m["rms_error_before"] ** 2 * 4 + m["rms_error_after"] ** 2 * 5) / 9)


def robustness(regime: str, reading: str = "literal", keep: set | None = None) -> dict[str, dict]:
    """Per plant variant of the regime, under a reading of (16): the sine RMS error over [1, 10] s,
    the step settling time and largest deviation after the disturbance, whether each run
    limit-cycles, for ACAC and FACAC; whether the two commands are bit-identical; the sine's contact
    shares; and whether the variant equals the nominal to all printed digits (with the reason).
    ``keep``: variant names whose step runs are kept in the row (``runs``) for the figures."""
    base = _regime_plant(regime)
    controller = READINGS[reading]
    out = {}
    for case, factors in ROBUSTNESS_CASES.items():
        plant = {k: base[k] * f for k, f in factors.items()}
        row: dict = {"plant": plant}
        kept = {}
        for scenario in ("sine", "step"):
            pair = {}
            for variant in ("acac", "facac"):
                r, m = _run(f"{scenario}_{variant}", regime, plant=plant, controller=controller)
                pair[variant] = r
                row[f"{variant}_{scenario}_cycles"] = _cyc(m)
                row[f"{variant}_{scenario}_cycle_period"] = m["cycle_period"]
                row[f"{variant}_{scenario}_cycle_peak_to_peak"] = m["cycle_peak_to_peak"]
                if scenario == "sine":
                    row[f"{variant}_sine_rms"] = _sine_rms_1_10(m)
                else:
                    row[f"{variant}_step_settling"] = m["settling_time"]
                    row[f"{variant}_step_deviation"] = m["disturbance_deviation"]
                if variant == "facac":
                    if scenario == "sine":
                        row["sine_gear_1_out_share"] = m["gear_1_out_share"]
                        row["sine_gear_2_out_share"] = m["gear_2_out_share"]
                    else:
                        row["step_gear_out_share"] = max(m["gear_1_out_share"], m["gear_2_out_share"])
                    row.setdefault("flank_crossings", 0)
                    row["flank_crossings"] += m["flank_crossings_1"] + m["flank_crossings_2"]
            row[f"{scenario}_commands_identical"] = bool(np.array_equal(pair["acac"]["u"], pair["facac"]["u"]))
            if keep and case in keep and scenario == "step":
                kept = {k: {s: np.asarray(v[s]) for s in ("time", "e", "u", "theta_m")} for k, v in pair.items()}
        if kept:
            row["runs"] = kept
        out[case] = row
    nominal = out["nominal"]
    keys = [k for k in nominal if k.startswith(("acac_", "facac_")) and not k.endswith(("_cycles", "_period", "_to_peak"))]
    for case, row in out.items():
        row["equals_nominal"] = case != "nominal" and all(_same(row[k], nominal[k]) for k in keys)
        row["why"] = _why_equal(case, row, nominal) if row["equals_nominal"] else ""
    return out


def _why_equal(case: str, row: dict, nominal: dict) -> str:
    never_open = all(r[k] == 0.0 for r in (row, nominal)
                     for k in ("sine_gear_1_out_share", "sine_gear_2_out_share", "step_gear_out_share"))
    if never_open and ("alpha" in case or "bias" in case):
        return "the backlash never opens here (no gear leaves its flank in either run), so alpha and w do not enter"
    if never_open:
        return "the backlash never opens here; this parameter changes nothing the printed metrics see"
    if "alpha" in case and row["flank_crossings"] == 0 and nominal["flank_crossings"] == 0:
        return ("a gear that leaves its flank re-engages the same flank (no gear crosses the gap in either run), "
                "and the dynamics depend on z - alpha only: the width of the gap does not enter")
    return "no mechanism identified: the printed metrics do not see this parameter"


#: the "quicker response" study: (label, scenario overrides, controller overrides); the step's
#: height is the scenario's step_amplitude
QUICKER_CASES = (
    ("the law as written (u_max = 50 V)", {}, {}),
    ("the law as written, no saturation (u_max = 1e6 V)", {}, {"u_max": 1e6}),
    *((label, over, {}) for label, over in STEP_VARIANTS.items()),
    ("rate-limited step, 20 rad/s to 1 rad (the command saturates throughout the ramp)", {"step_rate": 20.0}, {}),
    ("g0_hat(0) = 1.25e-4 rad/V", {}, {"g0_0": 1.25e-4}),
    ("g0_hat(0) = 5e-4 rad/V", {}, {"g0_0": 5e-4}),
    ("g0_hat(0) = 1e-3 rad/V", {}, {"g0_0": 1e-3}),
    ("u_max = 25 V", {}, {"u_max": 25.0}),
    ("u_max = 100 V", {}, {"u_max": 100.0}),
    ("u_max = 200 V", {}, {"u_max": 200.0}),
    ("u_max = 350 V", {}, {"u_max": 350.0}),
)


def quicker_response(reading: str = "literal", cases=QUICKER_CASES, keep: bool = False) -> list[dict]:
    """Step-response speed of ACAC and FACAC under the variants of QUICKER_CASES, both regimes, with
    the decidability of the comparison of rise times and whether a run limit-cycles.  ``keep``: the
    rows hold their runs and metrics (``pair``), which the claims reuse."""
    out = []
    for label, scenario, controller in cases:
        row: dict = {"case": label}
        for regime in REGIMES:
            got = {}
            for variant in ("acac", "facac"):
                r, m = _run(f"step_{variant}", regime, controller={**controller, **READINGS[reading]},
                            scenario=scenario)
                got[variant] = (r, m)
                for key in ("rise_time", "settling_time", "overshoot", "u_max_abs", "limit_cycle"):
                    row[f"{regime}_{variant}_{key}"] = m[key]
            (a, ma), (f, mf) = got["acac"], got["facac"]
            sc = _scenario(system_name("step_acac", regime), scenario)
            rise = _step_claims(a, f, ma, mf, sc)[0]
            row[f"{regime}_decidable"], row[f"{regime}_why"] = rise[4], rise[5]
            row[f"{regime}_verdict"] = (_verdict(mf["rise_time"], ma["rise_time"]) if rise[4] and not (_cyc(ma) or _cyc(mf))
                                        else "not decidable here")
            if keep:
                row.setdefault("pair", {})[regime] = (a, f, ma, mf, sc, "step")
        out.append(row)
    return out


def open_choices(base_step: float = STUDY_STEP) -> dict[str, list[dict]]:
    """How the metrics move when one open choice moves (the others at their defaults, default regime)."""
    from dmservo_controller.law import RLS_GUARD_NONE, RLS_GUARD_TRACE

    from .ts_study import parameters_for

    def row(label, plant=None, controller=None):
        out = {"value": label}
        for variant in ("acac", "facac"):
            sr, sm = _run(f"step_{variant}", "alternating", plant=plant, controller=controller, base_step=base_step)
            wr, wm = _run(f"sine_{variant}", "alternating", plant=plant, controller=controller, base_step=base_step)
            out[f"{variant}_settling_time"] = sm["settling_time"]
            out[f"{variant}_overshoot"] = sm["overshoot"]
            out[f"{variant}_e_end"] = float(sr["e"][-1])
            out[f"{variant}_rms_error"] = wm["rms_error_before"]
            out[f"{variant}_rms_error_after"] = wm["rms_error_after"]
            out[f"{variant}_cycles"] = [s for s, m in (("step", sm), ("sine", wm)) if _cyc(m)]
            out[f"{variant}_unexcited"] = {"step": sr.estimator["unexcited"], "sine": wr.estimator["unexcited"]}
        for key in ("gear_1_out_share", "gear_2_out_share", "both_out_share"):
            out[f"facac_sine_{key}"] = wm[key]
        return out

    def law_for(Ts):
        import dataclasses

        return {k: v for k, v in dataclasses.asdict(parameters_for(Ts)).items() if k != "feedforward"}

    trace = {"rls_guard": RLS_GUARD_TRACE}
    return {
        "reading of the golden-section recursion (15)": [
            row("fed with the applied share (anti-windup, default)", controller={"gs_literal": False}),
            row("fed with its unsaturated value (the paper literally)", controller={"gs_literal": True})],
        "reading of the reset rule of the logical integral (16)": [
            row("literally: u_i = 0 while θr holds still (default)", controller={"ui_literal": True}),
            row("the integral acts while θr holds still, reset where θr moves", controller={"ui_literal": False}),
            row("no reset rule (a plain logical integral)", controller={"ui_reset": False})],
        "estimator (RLS covariance guard)": [
            row("the paper's RLS, no forgetting in unexcited updates (default)"),
            row("the paper's RLS as written, no guard", controller={"rls_guard": RLS_GUARD_NONE}),
            row("constant trace, trace P = 10 (before this change)", controller={**trace, "P_trace_max": 10.0})],
        "forgetting factor λ, the paper's RLS with its guard (default)": [
            row(lam, controller={"lambda_rls": lam}) for lam in (0.95, 0.97, 0.99, 1.0)],
        "forgetting factor λ, constant trace 10": [
            row(lam, controller={**trace, "lambda_rls": lam}) for lam in (0.95, 0.97, 0.99)],
        "sample period Ts (s)": [row(Ts, controller=law_for(Ts)) for Ts in (0.005, 0.01, 0.02)],
        "saturation u_max (V)": [row(v, controller={"u_max": v}) for v in (25.0, 35.0, 50.0, 100.0)],
        "bias torque w (N.m)": [row(v, plant={"w": v}) for v in (2.5, 4.0, 5.0, 6.0, 8.0, 10.0, 50.0)],
        "friction F_c, F_s (N.m)": [row(f"{fc:g}, {1.5 * fc:g}", plant={"F_c": fc, "F_s": fc * 1.5})
                                    for fc in (0.5, 1.0, 3.0)],
    }


def margin_study(progress) -> dict:
    """:mod:`dmservo.margins` for the project's defaults and the alternative set of free choices:
    the distances to the boundary per unknown and controller, and the (w, J_m) grid of the defaults."""
    t0 = time.perf_counter()
    out = {"sets": {}, "resolution": margins.RESOLUTION, "wanted": margins.MARGIN_WANTED}
    for key, choices in margins.FREE_CHOICES.items():
        rows = margins.distances(choices)
        out["sets"][key] = {"label": choices.label, "plant": dict(choices.plant), "controller": dict(choices.controller),
                            "distances": rows, "runs": sum(r["runs"] for r in rows)}
        out["workers"] = margins.workers(len(rows))
        progress(f"margin, {choices.label}: " + "; ".join(
            f"{r['controller']} {r['unknown']} {r['direction']} "
            + ("none" if r["factor"] is None else f"x{r['factor']:.3g}") for r in rows if r["factor"] is not None))
    out["grid"] = margins.grid(margins.FREE_CHOICES["defaults"])
    n_grid = len(out["grid"]["w"]) * len(out["grid"]["J_m"]) * len(out["grid"]["u_max"]) * 2 * len(margins.SCENARIOS)
    out["runs"] = sum(s["runs"] for s in out["sets"].values()) + n_grid
    out["wall_s"] = time.perf_counter() - t0
    return out


def second_reading_runs(regime: str) -> dict[str, tuple]:
    """The paper's systems of ``regime`` in-process (1 ms, as the FMU runs) under the other reading of (16)."""
    out = {}
    for name in catalogue.names(regime):
        r, m = _run(SYSTEMS[name].base, regime, controller=READINGS["reset"])
        out[name] = (r, m)
    return out


def paper_pairs(runs, metrics, second: dict, quicker_rows: dict) -> dict:
    """{(regime, reading): {label: (ACAC run, FACAC run, ACAC metrics, FACAC metrics, scenario, kind)}}:
    the paper's two figures (FMU runs for the default reading, in-process for the other) and the
    step variants of the quicker-response study where the feedforward acts."""
    pairs = {}
    for regime in REGIMES:
        for reading in READINGS:
            by = {}
            for scenario in ("step", "sine"):
                a, f = system_name(f"{scenario}_acac", regime), system_name(f"{scenario}_facac", regime)
                if reading == "literal":
                    ra, rf, ma, mf = runs[a], runs[f], metrics[a], metrics[f]
                else:
                    (ra, ma), (rf, mf) = second[regime][a], second[regime][f]
                by[FIGURE_LABELS[scenario]] = (ra, rf, ma, mf, _scenario(a), scenario)
            for row in quicker_rows[reading]:
                if row["case"] in STEP_VARIANTS:
                    by[row["case"]] = row["pair"][regime]
            pairs[regime, reading] = by
    return pairs


# ----------------------------------------------------------------------------------------------
# Figures
# ----------------------------------------------------------------------------------------------
def figures(runs, out_dir: Path, extra: dict) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []

    def save(fig, stem):
        for ext in ("png", "svg"):
            fig.savefig(out_dir / f"{stem}.{ext}", dpi=120, bbox_inches="tight")
        plt.close(fig)
        written.append(stem)

    def mark(ax, t_d, label=True):
        ax.axvline(t_d, color="0.4", ls=":", lw=1)
        if label:
            ymin, ymax = ax.get_ylim()
            ax.text(t_d, ymax, " disturbance", va="top", ha="left", fontsize=7, color="0.3")

    def zoom(ax, t, ys, lo, hi, title):
        w = (t >= lo) & (t <= hi)
        for y, kw in ys:
            ax.plot(t[w], y[w], **kw)
        ax.set_xlim(lo, hi)
        ax.set_title(title, fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)

    def shade_free(ax, run, lo, hi):
        """Grey where both gears are out of contact (the load free in the gap)."""
        t = run["time"]
        free = (run["tau_1"] == 0.0) & (run["tau_2"] == 0.0) & (t >= lo) & (t <= hi)
        if free.any():
            ax.fill_between(t, 0, 1, where=free, transform=ax.get_xaxis_transform(), color="0.85", lw=0,
                            label="both gears out")

    t_d = catalogue.STEP["disturbance_time"]
    for regime in REGIMES:
        sfx = "" if regime == "alternating" else f"_{regime}"
        tag = f" — {REGIME_LABELS[regime]} regime"
        na, nf = system_name("step_acac", regime), system_name("step_facac", regime)
        sa, sf = runs[na], runs[nf]
        identical = bool(np.array_equal(sa["u"], sf["u"]))
        fig = plt.figure(figsize=(8, 6.2), layout="constrained")
        gs = fig.add_gridspec(2, 2, height_ratios=(1.2, 1))
        ax = fig.add_subplot(gs[0, :])
        t = sa["time"]
        ax.plot(t, sa["theta_ref"], "k--", lw=1, label="reference θr")
        ax.plot(t, sa["theta_m"], lw=1.6, label=f"{na} (ACAC)")
        ax.plot(t, sf["theta_m"], lw=1, ls=(0, (4, 3)), label=f"{nf} (FACAC)")
        ax.set(xlabel="time t (s)", ylabel="load angle θm (rad)",
               title=f"Fig. 4: unit-step response, 5 N·m load disturbance at 5 s{tag}")
        mark(ax, t_d)
        ax.legend(loc="lower right", fontsize=8)
        ax.grid(alpha=0.3)
        if identical:
            ax.text(0.5, 0.35, "ACAC and FACAC commands are bit-identical:\nthe two curves are one",
                    transform=ax.transAxes, ha="center", fontsize=8, color="0.25",
                    bbox=dict(fc="white", ec="0.7", alpha=0.9))
        series = [(sa["theta_ref"], dict(color="k", ls="--", lw=1)), (sa["theta_m"], dict(lw=1.6, color="C0")),
                  (sf["theta_m"], dict(lw=1, ls=(0, (4, 3)), color="C1"))]
        zoom(fig.add_subplot(gs[1, 0]), t, series, 0.0, 0.4, "the rise, 0-0.4 s")
        ax2 = fig.add_subplot(gs[1, 1])
        zoom(ax2, t, series[1:], t_d - 0.05, t_d + 1.0, "the second after the disturbance")
        mark(ax2, t_d, label=False)
        save(fig, f"fig4{sfx}")

        for variant, (f_resp, f_err) in (("acac", ("fig5", "fig6")), ("facac", ("fig7", "fig8"))):
            sine = system_name(f"sine_{variant}", regime)
            run = runs[sine]
            label = variant.upper()
            t = run["time"]
            fig = plt.figure(figsize=(8, 5.6), layout="constrained")
            gs = fig.add_gridspec(2, 2, height_ratios=(1.2, 1))
            ax = fig.add_subplot(gs[0, :])
            ax.plot(t, run["theta_ref"], "k--", lw=1, label="reference θr = sin 2πt + sin 0.5πt")
            ax.plot(t, run["theta_m"], label=f"θm, {sine} ({label})")
            ax.set(xlabel="time t (s)", ylabel="angle (rad)",
                   title=f"{'Fig. 5' if variant == 'acac' else 'Fig. 7'}: tracking ({label}), 8 N·m at 5 s{tag}")
            mark(ax, t_d)
            ax.legend(loc="lower left", fontsize=8)
            ax.grid(alpha=0.3)
            series = [(run["theta_ref"], dict(color="k", ls="--", lw=1)), (run["theta_m"], dict(color="C0"))]
            zoom(fig.add_subplot(gs[1, 0]), t, series, 0.0, 1.0, "the start-up, 0-1 s")
            ax2 = fig.add_subplot(gs[1, 1])
            zoom(ax2, t, series, t_d - 0.05, t_d + 1.0, "the second after the disturbance")
            mark(ax2, t_d, label=False)
            save(fig, f"{f_resp}{sfx}")

            le = extra["largest"][sine]
            fig = plt.figure(figsize=(8, 5.6), layout="constrained")
            gs = fig.add_gridspec(2, 3, height_ratios=(1.2, 1))
            ax = fig.add_subplot(gs[0, :])
            ax.plot(t, run["e"], color="C3", lw=0.8, label=f"e, {sine}")
            ax.plot([le["time"]], [le["e"]], "kv", ms=6, label=f"largest after 1 s: {abs(le['e']):.3g} rad")
            ax.set(xlabel="time t (s)", ylabel="tracking error e = θm − θr (rad)",
                   title=f"{'Fig. 6' if variant == 'acac' else 'Fig. 8'}: tracking error ({label}){tag}")
            mark(ax, t_d)
            ax.legend(loc="upper left", fontsize=7)
            ax.grid(alpha=0.3)
            series = [(run["e"], dict(color="C3", lw=1))]
            zoom(fig.add_subplot(gs[1, 0]), t, series, 0.0, 1.0, "the start-up, 0-1 s")
            ax2 = fig.add_subplot(gs[1, 1])
            zoom(ax2, t, series, t_d - 0.05, t_d + 1.0, "the second after the disturbance")
            mark(ax2, t_d, label=False)
            ax3 = fig.add_subplot(gs[1, 2])
            lo, hi = le["time"] - 0.15, le["time"] + 0.15
            zoom(ax3, t, series, lo, hi, "the largest error (grey: both gears out)")
            shade_free(ax3, run, lo, hi)
            save(fig, f"{f_err}{sfx}")

    # the step variants where the feedforward acts: ACAC against FACAC, command and angle
    fig, axes = plt.subplots(2, len(STEP_VARIANTS), figsize=(9.5, 5.2), layout="constrained", squeeze=False)
    for j, label in enumerate(STEP_VARIANTS):
        a, f, *_ = extra["pairs"][REGIMES[0], "literal"][label]
        t = np.asarray(a["time"])
        w = t <= 0.6
        ax = axes[0, j]
        ax.plot(t[w], np.asarray(a["theta_ref"])[w], "k--", lw=1, label="θr")
        ax.plot(t[w], np.asarray(a["theta_m"])[w], lw=1.6, label="ACAC")
        ax.plot(t[w], np.asarray(f["theta_m"])[w], lw=1, ls=(0, (4, 3)), label="FACAC")
        ax.set_title(label, fontsize=8)
        ax.set_ylabel("θm (rad)", fontsize=8)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        ax = axes[1, j]
        ax.plot(t[w], np.asarray(a["u"])[w], lw=1.4, label="ACAC")
        ax.plot(t[w], np.asarray(f["u"])[w], lw=1, ls=(0, (4, 3)), label="FACAC")
        ax.set(xlabel="time t (s)")
        ax.set_ylabel("command u (V)", fontsize=8)
        ax.grid(alpha=0.3)
    fig.suptitle("Step variants where the feedforward acts (Assumption 1 regime, (16) literally)", fontsize=9)
    save(fig, "fig_step_variants")

    # the two known limit cycles, and the nominal step that settles
    fig, axes = plt.subplots(2, 1, figsize=(8, 5), sharex=True, layout="constrained")
    rb = extra["robust"][REGIMES[0], "literal"]
    for case, color in (("bias w x 0.5", "C3"), ("J_m x 1.5", "C4"), ("nominal", "C0")):
        run = rb[case]["runs"]["acac"]
        t = run["time"]
        w = (t >= 1.5) & (t <= 3.0)
        per = rb[case]["acac_step_cycle_period"]
        lab = f"{case}: " + (f"limit cycle, period {per:.3f} s" if rb[case]["acac_step_cycles"] else "settles")
        axes[0].plot(t[w], run["e"][w], color=color, lw=1, label=lab)
        axes[1].plot(t[w], run["u"][w], color=color, lw=0.8)
    axes[0].set(ylabel="e (rad)", title="step_acac: two variants that limit-cycle and the nominal (Assumption 1)")
    axes[0].legend(fontsize=7, loc="upper right")
    axes[1].set(xlabel="time t (s)", ylabel="command u (V)")
    for ax in axes:
        ax.grid(alpha=0.3)
    save(fig, "fig_limit_cycles")

    # the stability margin over (w, J_m) at three u_max, ACAC and FACAC
    g = extra["margins"]["grid"]
    n_u = len(g["u_max"])
    fig, axes = plt.subplots(n_u, 2, figsize=(8.5, 3.1 * n_u), layout="constrained", squeeze=False)
    defaults = margins.FREE_CHOICES["defaults"]
    alt = margins.FREE_CHOICES["alternative"]
    w0, j0, u0 = (defaults.nominal(k) for k in ("w", "J_m", "u_max"))
    colours = {(): "#d8ecd8", ("step",): "#f4b6b6", ("sine",): "#f6d49a", ("step", "sine"): "#d46a6a"}
    from matplotlib.patches import Patch

    for i, fu in enumerate(g["u_max"]):
        for j, controller in enumerate(catalogue.CONTROLLERS):
            ax = axes[i, j]
            cells = g["cells"][f"{fu:g}/{controller}"]
            for yi, fj in enumerate(g["J_m"]):
                for xi, fw in enumerate(g["w"]):
                    ax.add_patch(plt.Rectangle((xi - 0.5, yi - 0.5), 1, 1, color=colours[tuple(cells[yi][xi])], lw=0))
            ax.set_xticks(range(len(g["w"])), [f"{w0 * f:g}" for f in g["w"]], fontsize=7)
            ax.set_yticks(range(len(g["J_m"])), [f"{j0 * f:.3g}" for f in g["J_m"]], fontsize=7)
            ax.set_xlim(-0.5, len(g["w"]) - 0.5)
            ax.set_ylim(-0.5, len(g["J_m"]) - 0.5)
            ax.set_xlabel("bias w (N·m)", fontsize=8)
            ax.set_ylabel("load inertia J_m (kg·m²)", fontsize=8)
            ax.set_title(f"{controller.upper()}, u_max = {u0 * fu:g} V", fontsize=9)
            if fu == 1.0:
                ax.plot(g["w"].index(1.0), g["J_m"].index(1.0), "k*", ms=12, label="nominal (defaults)")
                ax.legend(fontsize=7, loc="upper right")
            if abs(u0 * fu - alt.nominal("u_max")) < 1e-9:
                ax.plot(g["w"].index(1.0), g["J_m"].index(1.0), "b*", ms=12, label=alt.label)
                ax.legend(fontsize=7, loc="upper right")
    fig.legend(handles=[Patch(color=c, label={(): "no limit cycle", ("step",): "the step cycles",
                                              ("sine",): "the sine cycles", ("step", "sine"): "both cycle"}[k])
                        for k, c in colours.items()], loc="outside lower center", ncol=4, fontsize=8)
    fig.suptitle("Where the loops limit-cycle (Assumption 1 regime, in-process on the 10 ms grid)", fontsize=10)
    save(fig, "fig_margin")

    # the gear torques: where the backlash opens (tau_i = 0) in the two regimes
    fig, axes = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    for ax, regime in zip(axes, REGIMES):
        run = runs[system_name("sine_facac", regime)]
        ax.plot(run["time"], run["tau_1"], lw=0.8, label="τ1 (gear 1, biased forward)")
        ax.plot(run["time"], run["tau_2"], lw=0.8, label="τ2 (gear 2, biased backward)")
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set(ylabel="contact torque (N·m)", title=f"sine_facac, {REGIME_LABELS[regime]} regime")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper left")
    axes[-1].set(xlabel="time t (s)")
    save(fig, "fig_contact")

    fig, ax = plt.subplots(figsize=(7, 3.2))
    for name, run in runs.items():
        if "theta_m_in_process" in run:
            diff = np.abs(run["theta_m"] - run["theta_m_in_process"])
            ax.semilogy(run["time"], np.maximum(diff, 1e-18), label=name, lw=1)
    ax.axhline(FMU_LAYER_TOLERANCE, color="k", ls="--", lw=1, label="1e-9 rad")
    ax.set(xlabel="time t (s)", ylabel="|θm FMU − θm in-process| (rad)",
           title="The FMU layer adds nothing: co-simulation vs pure modules (1e-18 = identical)")
    ax.legend(fontsize=7, ncol=3)
    ax.grid(alpha=0.3)
    save(fig, "fig_fmu_vs_inprocess")
    return written


# ----------------------------------------------------------------------------------------------
# The report
# ----------------------------------------------------------------------------------------------
CONTACT_COLUMNS = (("gear_1_out_share", "gear 1 out of contact (%)", _pct),
                   ("gear_2_out_share", "gear 2 out of contact (%)", _pct),
                   ("both_out_share", "both out, load free (%)", _pct),
                   ("contact_changes_1", "contact changes gear 1", _fmt),
                   ("contact_changes_2", "contact changes gear 2", _fmt),
                   ("flank_crossings_1", "gap crossings gear 1", _fmt),
                   ("flank_crossings_2", "gap crossings gear 2", _fmt),
                   ("stick_events_1", "stick events motor 1", _fmt),
                   ("stick_events_2", "stick events motor 2", _fmt),
                   ("stick_share_1", "motor 1 stuck (%)", _pct),
                   ("stick_share_2", "motor 2 stuck (%)", _pct))
#: the limit-cycle detector's values, shown in their own table rather than the metrics tables
CYCLE_KEYS = ("limit_cycle", "cycle_period", "cycle_correlation", "cycle_peak_to_peak", "cycle_saturated_share",
              "cycle_reversals", "cycle_reference_reversals", "cycle_window_start")


def _cycle_cell(cycles: bool, period: float | None = None) -> str:
    if not cycles:
        return "no"
    return "**cycles**" + ("" if period is None or math.isnan(period) else f" ({period:.3f} s)")


def _pair_cell(a, f) -> str:
    a, f = _fmt(a), _fmt(f)
    return a if a == f else f"{a} / {f}"


def _cycles_of(r: dict) -> str:
    cells = [f"{c.upper()}: {', '.join(r[f'{c}_cycles'])}" for c in ("acac", "facac") if r[f"{c}_cycles"]]
    return "**" + "; ".join(cells) + "**" if cells else "none"


def summary_section(summaries, wall) -> list[str]:
    lines = ["## Summary", "",
             f"The paper: {CITATION}. Its claim (section 4): *\"system has faster response speed, smaller tracking "
             "error, stronger anti-jamming capability and stronger robustness when FACAC method is used\"* — four claims "
             f"of FACAC (feedforward, k_f = {_LAW.k_f:g}) over ACAC, each judged below on the paper's step figure (Fig. 4), its sine "
             "figures (Figs. 5-8) and labelled step variants where the feedforward acts, in two plant regimes and under "
             "both readings of (16); a comparison counts only where the two controllers' applied commands differ and "
             "neither run limit-cycles.", ""]
    for s in summaries:
        lines.append(f"- **{s['claim']}: {s['verdict']}** — {s['line']}.")
    lines += ["", "Each figure or variant is compared in both regimes and under both readings of (16) (four "
              "comparisons); the metrics and every comparison are in \"The claims, comparison by comparison\"."]
    lines += ["", f"Made by `dmservo paper` in {wall['total']:.0f} s (co-simulation of the {len(SYSTEMS)} SSP systems "
              f"{wall['cosim']:.1f} s; in-process studies {wall['studies']:.1f} s, of which the stability margin "
              f"{wall['margins']:.1f} s; figures {wall['figures']:.1f} s). Every number below comes from these runs.", ""]
    return lines


def claims_section(claim_rows) -> list[str]:
    lines = ["## The claims, comparison by comparison", "",
             "Each metric is smaller-is-better (robustness: first more variants held without a limit cycle). A claim "
             f"**holds** when FACAC's number is smaller, **does not hold** when larger, is a **tie** when both agree to "
             f"the {DIGITS} printed digits, and is **not decidable here** where the two runs cannot differ in what the "
             "metric reads: the applied commands are bit-identical over its window, or its value is taken before the "
             "commands first differ, or both commands sit on the same limit throughout, or a run limit-cycles. The two "
             "readings of (16): " + "; ".join(f"*{READING_LABELS[k]}*: {v}" for k, v in READING_TEXT.items())
             + ". Paper figures: the FMU runs (1 ms grid) for the literal reading, the same systems in-process on the "
             "same grid for the other; step variants and robustness: in-process, 1 ms grid.", ""]
    for regime in REGIMES:
        for reading in READINGS:
            lines += [f"### {REGIME_LABELS[regime]} regime, {READING_LABELS[reading]}", "",
                      "| claim | figure or variant | metric | ACAC | FACAC | verdict | why |",
                      "|---|---|---|---|---|---|---|"]
            for c in claim_rows:
                if c["regime"] != regime or c["reading"] != reading:
                    continue
                if c["claim"] == "better robustness":
                    va = f"{c['acac_held']} held; {_fmt(c['acac'])}"
                    vf = f"{c['facac_held']} held; {_fmt(c['facac'])}"
                else:
                    va, vf = _fmt(c["acac"]), _fmt(c["facac"])
                lines.append(f"| {c['claim']} | {c['figure']} | {c['metric']} | {va} | {vf} | **{c['verdict']}** "
                             f"| {c['why']} |")
            lines.append("")
    return lines


def report(out_dir: Path, metrics, claim_rows, summaries, fmu_check, robust, quicker, choices, margin,
           largest, estimator, second, wall: dict) -> str:
    from dmservo_plant.model import REGIMES as PLANT_REGIMES

    lines = ["# ACAC and FACAC of the dual-motor servo: the paper's figures, measured", ""]
    lines += summary_section(summaries, wall)
    lines += [
        "Two plant regimes (`fmus/plant/README.md`, \"The regime of Assumption 1\"): **Assumption 1** (the "
        "default; systems `step_acac`, ...: a bias of w = "
        f"{_regime_plant('alternating')['w']:g} N·m per motor, below what the scenarios pass through the gears, so "
        "the gears leave their flanks in turn) and **preloaded** (systems `*_preloaded`: "
        + ", ".join(f"{k} = {v:g}" for k, v in PLANT_REGIMES["preloaded"].items())
        + "; the bias exceeds every torque of the scenarios and the backlash never opens). Both controllers use the "
        f"same η = {quoted(_LAW.eta)} and k_i = {_LAW.k_i_plus:g}; only k_f = {_LAW.k_f:g} is added for FACAC, as in "
        "the paper.", ""]
    lines += claims_section(claim_rows)

    lines += ["## Figures (Assumption 1 regime)", "",
              "One figure per run, each named in its legend; Fig. 4 holds the two step runs, whose commands are "
              "bit-identical (the figure says so where they are).", ""]
    captions = {
        "fig4": "Fig. 4 — unit-step response of step_acac and step_facac, 5 N·m disturbance at 5 s; below: the rise "
                "and the second after the disturbance",
        "fig5": "Fig. 5 — sine_acac tracking sin 2πt + sin 0.5πt, 8 N·m at 5 s; below: the start-up and the second "
                "after the disturbance",
        "fig6": "Fig. 6 — sine_acac tracking error; below: the start-up, the second after the disturbance, the "
                "largest error",
        "fig7": "Fig. 7 — sine_facac tracking; below as Fig. 5",
        "fig8": "Fig. 8 — sine_facac tracking error; below as Fig. 6",
    }
    for stem, cap in captions.items():
        lines += [f"![{cap}]({stem}.png)", "", f"*{cap}*", ""]
    lines += ["The same figures in the preloaded regime: "
              + ", ".join(f"[{stem}_preloaded]({stem}_preloaded.png)" for stem in captions) + ".", "",
              "![step variants](fig_step_variants.png)", "",
              "*The step variants where the feedforward acts: a step below saturation and two rate-limited steps, "
              "ACAC against FACAC (step_acac / step_facac with the scenario changed, in-process).*", ""]

    lines += ["## The runs: metrics, limit cycles, largest errors, the estimator", "",
              "### Metrics, both regimes side by side", ""]
    for scenario in ("step", "sine"):
        names = [system_name(f"{scenario}_{v}", r) for r in REGIMES for v in ("acac", "facac")]
        keys = [k for k in metrics[names[0]] if k not in {c for c, _, _ in CONTACT_COLUMNS} and k not in CYCLE_KEYS]
        lines += ["| metric | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
        for k in keys:
            lines.append(f"| {k} | " + " | ".join(_fmt(metrics[n][k]) for n in names) + " |")
        lines.append("| limit cycle | " + " | ".join(_cycle_cell(_cyc(metrics[n]), metrics[n]["cycle_period"])
                                                   for n in names) + " |")
        lines.append("")
    lines += ["Units: times in s, overshoot in %, angles and errors in rad, u in V. Every table of this report but "
              "the stability margin reads its runs on the systems' 1 ms grid (the FMU runs, or the same systems "
              "in-process), so a number that appears in two tables is the same number; the margin map runs on the "
              "10 ms sample grid.", ""]

    lines += ["### The largest error of each run, and why", "",
              "The largest |e| after the first second (the start-up), with the state at that instant: which gears are "
              "in contact (τi = 0: out of contact), whether the load was free in the gap just before, the command and "
              "the reference's speed.", "",
              "| system | largest abs e after 1 s (rad) | at (s) | why |", "|---|---|---|---|"]
    for name, le in largest.items():
        lines.append(f"| {name} | {_fmt(abs(le['e']))} | {le['time']:.3f} | {le['why']} |")
    lines.append("")

    lines += ["### The estimator: where its guard acted", "",
              f"The default estimator is the paper's RLS (λ = {_LAW.lambda_rls:g}) with one guard against covariance "
              "windup: in an update whose regressor did not move (|θm(k−1) − θm(k−2)| < "
              f"{quoted(_LAW.excitation_dy)} rad and |u(k−1) − u(k−2)| < {quoted(_LAW.excitation_du)} V) "
              "the forgetting is held off (λ = 1); elsewhere the update is the paper's "
              "(`fmus/controller/README.md`, \"The estimator\"). Counted in the in-process run of each system (the "
              "same run as the FMU's, below):", "",
              "| system | RLS updates | guard acted (no forgetting) | share |", "|---|---|---|---|"]
    for name, est in estimator.items():
        lines.append(f"| {name} | {est['updates']} | {est['unexcited']} | {_pct(est['unexcited'] / est['updates'])} % |")
    lines.append("")

    lines += ["### How the backlash and the friction acted", "",
              "From the plant's outputs at every 1 ms communication point: a gear is out of contact where its "
              "contact torque is exactly 0 (the gap mode), a motor sticks where its speed is exactly 0 (the stick "
              "mode); a contact change is an engagement or a separation, a stick event the start of a stuck "
              "interval (a motor at rest at t = 0 counts one).", "",
              "| system | " + " | ".join(h for _, h, _ in CONTACT_COLUMNS) + " |",
              "|---|" + "---|" * len(CONTACT_COLUMNS)]
    for name, m in metrics.items():
        lines.append(f"| {name} | " + " | ".join(f(m.get(k, math.nan)) for k, _, f in CONTACT_COLUMNS) + " |")
    lines += ["", "![contact torques](fig_contact.png)", "",
              "*The gear contact torques of sine_facac in both regimes: τi = 0 is a gear out of contact.*", ""]

    lines += ["## Limit cycles", "",
              "A run ends a phase in a sustained oscillation when, over the last 3 s before the disturbance (from 1 s "
              "on) or the last 3 s of the run, the command sits on its limit in at least 25 % of the samples, the error "
              "swings by at least 0.04 rad peak to peak, and the saturated command reverses from one limit to the other "
              "at least 6 times more often than the reference reverses its direction (README, \"Limit cycles\"; "
              "`dmservo.metrics.limit_cycle`). Its period is the autocorrelation peak of e. Every table of this report "
              "marks such a run **cycles**. The paper systems:", "",
              "| system | limit cycle | period (s) | e peak to peak (rad) | saturated share | command reversals "
              "| reference reversals | window from (s) |", "|---|---|---|---|---|---|---|---|"]
    for name, m in metrics.items():
        lines.append(f"| {name} | {_cycle_cell(_cyc(m))} | {_fmt(m['cycle_period']) if _cyc(m) else '—'} "
                     f"| {_fmt(m['cycle_peak_to_peak'])} "
                     f"| {_pct(m['cycle_saturated_share'])} % | {_fmt(int(m['cycle_reversals']))} "
                     f"| {_fmt(int(m['cycle_reference_reversals']))} | {_fmt(m['cycle_window_start'])} |")
    lines += ["", "![limit cycles](fig_limit_cycles.png)", "",
              "*Two step variants that limit-cycle (bias w × 0.5 and J_m × 1.5) against the nominal step, which "
              "settles: the error and the command from 1.5 to 3 s.*", ""]

    lines += stability_section(margin)

    lines += ["## \"Quicker response\": the step under the law's variants", "",
              "FACAC adds k_f·(θr(k) − θr(k−1)): for an ideal step one impulse of k_f·1 rad = "
              f"{_LAW.k_f:g} V at the first "
              "sample, where the golden-section term alone asks for about 0.38·f̂1/(ĝ0 + η) ≈ 1650 V and the command "
              "is clamped to u_max either way. Rise time 10-90 % of the step's height (s), and max |u| (V); "
              "in-process, 1 ms grid, (16) literally:", "",
              "| case | " + " | ".join(f"{REGIME_LABELS[r]}: ACAC rise | FACAC rise | ACAC max abs u | FACAC max abs u "
                                      f"| limit cycle | verdict" for r in REGIMES) + " |",
              "|---|" + "---|" * (6 * len(REGIMES))]
    for q in quicker:
        cells = []
        for r in REGIMES:
            verdict = q[f"{r}_verdict"]
            if verdict == "not decidable here":
                verdict += ": a run limit-cycles" if q[f"{r}_decidable"] else f": {q[f'{r}_why']}"
            cyc = [c.upper() for c in ("acac", "facac") if q[f"{r}_{c}_limit_cycle"]]
            cells += [_fmt(q[f"{r}_acac_rise_time"]), _fmt(q[f"{r}_facac_rise_time"]),
                      _fmt(q[f"{r}_acac_u_max_abs"]), _fmt(q[f"{r}_facac_u_max_abs"]),
                      f"**cycles** ({', '.join(cyc)})" if cyc else "no", f"**{verdict}**"]
        lines.append(f"| {q['case']} | " + " | ".join(cells) + " |")
    lines += ["", "Settling time (2 %, s) and overshoot (%) of the same runs, Assumption 1 regime:", "",
              "| case | ACAC settling | FACAC settling | ACAC overshoot | FACAC overshoot | limit cycle |",
              "|---|---|---|---|---|---|"]
    for q in quicker:
        cyc = [c.upper() for c in ("acac", "facac") if q[f"alternating_{c}_limit_cycle"]]
        lines.append(f"| {q['case']} | {_fmt(q['alternating_acac_settling_time'])} "
                     f"| {_fmt(q['alternating_facac_settling_time'])} | {_fmt(q['alternating_acac_overshoot'])} "
                     f"| {_fmt(q['alternating_facac_overshoot'])} | {'**cycles** (' + ', '.join(cyc) + ')' if cyc else 'no'} |")

    lines += ["", "## Robustness: plant variants", "",
              "Each variant scales the regime's value of one parameter (friction: F_c and F_s). Sine RMS error over "
              "[1, 10] s and step max abs e after the disturbance (rad); whether each run limit-cycles; the share of "
              "the sine run with gear 1 / gear 2 out of contact (FACAC). In-process, 1 ms grid. The robustness claim "
              "counts per controller the variants held without a limit cycle and compares the error only over the "
              "variants where neither cycles. A variant whose numbers equal the nominal ones to all printed digits is "
              "flagged, with the reason.", ""]
    for (regime, reading), rb in robust.items():
        lines += [f"### {REGIME_LABELS[regime]} regime, {READING_LABELS[reading]}", "",
                  "| plant variant | ACAC sine RMS | FACAC sine RMS | sine limit cycle (ACAC / FACAC) | ACAC step dev. "
                  "| FACAC step dev. | step limit cycle (ACAC / FACAC) | step commands identical "
                  "| gear 1 / 2 out, sine (%) | equals nominal |", "|---|---|---|---|---|---|---|---|---|---|"]
        for case, row in rb.items():
            flag = f"**yes**: {row['why']}" if row["equals_nominal"] else "no"
            cyc = {s: " / ".join(_cycle_cell(row[f"{c}_{s}_cycles"], row[f"{c}_{s}_cycle_period"])
                                 for c in ("acac", "facac")) for s in ("sine", "step")}
            lines.append(f"| {case} | {_fmt(row['acac_sine_rms'])} | {_fmt(row['facac_sine_rms'])} | {cyc['sine']} "
                         f"| {_fmt(row['acac_step_deviation'])} | {_fmt(row['facac_step_deviation'])} | {cyc['step']} "
                         f"| {_fmt(row['step_commands_identical'])} "
                         f"| {_pct(row['sine_gear_1_out_share'])} / {_pct(row['sine_gear_2_out_share'])} | {flag} |")
        lines.append("")

    lines += ["## The FMU layer adds nothing", "",
              "The same closed loops, run in-process from the pure plant, controller and scenario modules "
              "(`dmservo/closed_loop.py`, same parameters, same grid, same order), against the co-simulation "
              "of the FMUs. At most rounding could differ (both run the same models compiled ahead of time, "
              f"`dmservo/aot.py`). Tolerance {FMU_LAYER_TOLERANCE:g} rad, or, where the loop amplifies rounding, "
              f"{SENSITIVITY_FACTOR:g} times what the in-process loop itself makes of a {SENSITIVITY_PERTURBATION:g} "
              "rad change of θm(0) (its sensitivity, measured here).", "",
              "| system | max abs θm difference (rad) | sensitivity to a "
              f"{SENSITIVITY_PERTURBATION:g} rad start (rad) | tolerance (rad) | within tolerance |",
              "|---|---|---|---|---|"]
    for name, d in fmu_check.items():
        lines.append(f"| {name} | {d['difference']:.3g} | {d['sensitivity']:.3g} | {d['tolerance']:.3g} "
                     f"| {'yes' if d['difference'] <= d['tolerance'] else 'NO'} |")
    lines += ["", "![FMU vs in-process](fig_fmu_vs_inprocess.png)", "",
              "## What the paper leaves open", "",
              "The paper gives no sample period, motor constants, friction levels, bias reading, saturation, "
              "anti-windup, covariance guard, or which reading of (16)'s reset rule it means. Each table moves one "
              "choice (the others at their defaults, Assumption 1 regime, in-process on the 1 ms grid) and shows the "
              "step settling time (2 %), overshoot and final error e(10 s), the sine RMS error over [1 s, 5 s) and "
              "[5 s, 10 s], the runs that limit-cycle, and the updates in which the estimator's excitation guard acted "
              "(step / sine, ACAC).", ""]
    for title, rows in choices.items():
        lines += [f"### {title}", "",
                  "| value | settling (s) | overshoot (%) | e(10 s) (rad) | sine RMS 1-5 s (rad) | sine RMS 5-10 s (rad) "
                  "| limit cycles | guard acted, step / sine | FACAC sine: gear 1 / gear 2 / both out (%) |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for r in rows:
            un = r["acac_unexcited"]
            lines.append(f"| {_fmt(r['value'])} | {_pair_cell(r['acac_settling_time'], r['facac_settling_time'])} "
                         f"| {_pair_cell(r['acac_overshoot'], r['facac_overshoot'])} "
                         f"| {_pair_cell(r['acac_e_end'], r['facac_e_end'])} "
                         f"| {_pair_cell(r['acac_rms_error'], r['facac_rms_error'])} "
                         f"| {_pair_cell(r['acac_rms_error_after'], r['facac_rms_error_after'])} "
                         f"| {_cycles_of(r)} | {un['step']} / {un['sine']} "
                         f"| {_pct(r['facac_sine_gear_1_out_share'])} / {_pct(r['facac_sine_gear_2_out_share'])} "
                         f"/ {_pct(r['facac_sine_both_out_share'])} |")
        lines.append("")
    lines.append("A cell \"a / b\" is ACAC / FACAC; one number: both agree to the printed digits.")
    text = "\n".join(lines) + "\n"
    write_atomic(out_dir / "report.md", text)
    return text


def stability_section(margin) -> list[str]:
    lines = ["## The stability margin", "",
             "Where the loops limit-cycle, over the unknowns the cycles depend on: the bias w and the load inertia J_m "
             "(plant) and the command limit u_max (controller), each scaled from its value in a set of free choices, "
             "for ACAC and FACAC; a point cycles when the step or the sine scenario does (`dmservo/margins.py`: "
             f"in-process, 10 ms grid; each unknown alone from the nominal point outwards, a coarse scan and then "
             f"bisection to {100 * margin['resolution']:g} %). The paper's gains are not touched. Distance to the "
             "boundary, per unknown, direction and controller (the factor at which the loop first cycles, and which "
             "scenario; \"none\" where it does not within the scan):", "",
             "| free choices | controller | unknown (nominal) | down: cycles at | distance | up: cycles at | distance "
             f"| within {100 * margin['wanted']:.0f} % |", "|---|---|---|---|---|---|---|---|"]
    for key, s in margin["sets"].items():
        by = {(r["controller"], r["unknown"], r["direction"]): r for r in s["distances"]}
        for controller in catalogue.CONTROLLERS:
            for unknown in margins.UNKNOWNS:
                cells = []
                near = False
                for direction in ("down", "up"):
                    r = by[controller, unknown, direction]
                    if r["factor"] is None:
                        cells += [f"none down to x{r['last_scanned']:g}" if direction == "down"
                                  else f"none up to x{r['last_scanned']:g}", "—"]
                    else:
                        cells += [f"x{r['factor']:.3g} = {r['factor'] * r['nominal_value']:.4g} ({', '.join(r['scenarios'])})",
                                  f"{100 * r['distance']:.0f} %"]
                        near = near or r["within_wanted"]
                nom = by[controller, unknown, "down"]["nominal_value"]
                lines.append(f"| {s['label']} | {controller.upper()} | {unknown} ({nom:g}) | " + " | ".join(cells)
                             + f" | {'**yes**' if near else 'no'} |")
    d = margin["sets"]["defaults"]
    near = sorted({(r["unknown"], r["controller"]) for r in d["distances"] if r["within_wanted"]})
    alt = margin["sets"]["alternative"]
    alt_near = [r for r in alt["distances"] if r["within_wanted"]]
    lines += ["", ("**The project's defaults put the nominal point within "
                   f"{100 * margin['wanted']:.0f} % of the boundary** along "
                   + ", ".join(f"{u} ({c.upper()})" for u, c in near)
                   + f"; {alt['label']} keeps every unknown at least {100 * margin['wanted']:.0f} % from it"
                   + ("." if not alt_near else f" except {', '.join(r['unknown'] for r in alt_near)}.")
                   if near else f"The defaults keep the nominal point at least {100 * margin['wanted']:.0f} % from the "
                   "boundary along every unknown."),
              f"({margin['runs']} runs in {margin['wall_s']:.1f} s on {margin['workers']} processes.)", "",
              "![stability margin](fig_margin.png)", "",
              "*The (w, J_m) plane at three command limits, ACAC and FACAC: where the step, the sine or both "
              "limit-cycle. Black star: the nominal point of the defaults; blue star: the alternative free choices.*", ""]
    return lines


def run_paper(out_dir: Path, build_dir: Path = Path("build"), progress: Callable[[str], None] = print) -> dict:
    """The whole job; returns what ``metrics.json`` holds."""
    t_all = time.perf_counter()
    out_dir.mkdir(parents=True, exist_ok=True)
    ssps = ensure_built(build_dir, progress)
    t0 = time.perf_counter()
    runs = run_systems(ssps, out_dir, progress)
    wall_cosim = time.perf_counter() - t0
    metrics = {name: system_metrics(run) for name, run in runs.items()}
    t1 = time.perf_counter()
    progress("in-process check of the FMU layer ...")
    fmu_check = in_process_check(runs)
    estimator = {name: run["estimator"] for name, run in runs.items()}
    largest = {name: largest_error(run, t_disturbance=catalogue.system(name).parameters["scenario"]["disturbance_time"])
               for name, run in runs.items()}
    progress("the other reading of (16), the step variants, robustness and the open choices (in-process) ...")
    second = {regime: second_reading_runs(regime) for regime in REGIMES}
    quicker_rows = {reading: quicker_response(reading, keep=True) if reading == "literal" else
                    quicker_response(reading, [c for c in QUICKER_CASES if c[0] in STEP_VARIANTS], keep=True)
                    for reading in READINGS}
    robust = {(regime, reading): robustness(regime, reading, keep={"nominal", "bias w x 0.5", "J_m x 1.5"})
              for regime in REGIMES for reading in READINGS}
    choices = open_choices()
    progress("the stability margin (in-process) ...")
    margin = margin_study(progress)
    wall_studies = time.perf_counter() - t1
    pairs = paper_pairs(runs, metrics, second, quicker_rows)
    claim_rows = claims(pairs, robust)
    summaries = claim_summary(claim_rows)
    t2 = time.perf_counter()
    written = figures(runs, out_dir, {"largest": largest, "pairs": pairs, "robust": robust, "margins": margin})
    wall_figures = time.perf_counter() - t2
    quicker = quicker_rows["literal"]
    for q in quicker:
        q.pop("pair", None)
    for row in quicker_rows["reset"]:
        row.pop("pair", None)
    for rb in robust.values():
        for row in rb.values():
            row.pop("runs", None)
    second_metrics = {name: m for regime in REGIMES for name, (_, m) in second[regime].items()}
    wall = {"cosimulation": wall_cosim, "studies": wall_studies, "margins": margin["wall_s"], "figures": wall_figures}
    wall["total"] = time.perf_counter() - t_all
    summary = {"paper": CITATION, "claims_summary": summaries,
               "metrics": metrics, "largest_error": largest, "estimator_guard": estimator,
               "claims": claim_rows, "metrics_reading_reset": second_metrics, "fmu_vs_in_process": fmu_check,
               "fmu_layer_tolerance": FMU_LAYER_TOLERANCE,
               "robustness": {f"{regime}/{reading}": rb for (regime, reading), rb in robust.items()},
               "quicker_response": quicker, "quicker_response_reading_reset": quicker_rows["reset"],
               "open_choices": choices, "margins": margin, "wall_time_s": wall, "figures": written}
    write_atomic(out_dir / "metrics.json", json.dumps(jsonable(summary), indent=2) + "\n")
    report(out_dir, metrics, claim_rows, summaries, fmu_check, robust, quicker, choices, margin, largest, estimator,
           second_metrics, {"cosim": wall_cosim, "studies": wall_studies, "margins": margin["wall_s"],
                            "figures": wall_figures, "total": wall["total"]})
    for s in summaries:
        progress(f"claim '{s['claim']}': {s['verdict']} ({s['holds']} of {s['decided']} decidable comparisons hold, "
                 f"{s['does not hold']} do not, {s['tie']} tie; {s['of'] - s['decided']} not decidable)")
    for name in SYSTEMS:
        m = metrics[name]
        progress(f"{name}: gear 1 out {_pct(m['gear_1_out_share'])} %, gear 2 out {_pct(m['gear_2_out_share'])} %, "
                 f"both {_pct(m['both_out_share'])} %, limit cycle {'yes' if _cyc(m) else 'no'}, "
                 f"estimator guard acted in {estimator[name]['unexcited']} of {estimator[name]['updates']} updates")
    worst = max(fmu_check, key=lambda n: fmu_check[n]["difference"] / fmu_check[n]["tolerance"])
    w = fmu_check[worst]
    progress(f"FMU vs in-process: max |Δθm| = {max(d['difference'] for d in fmu_check.values()):.3g} rad; nearest to its "
             f"tolerance: {worst}, {w['difference']:.3g} of {w['tolerance']:.3g} rad")
    progress(f"wrote {out_dir / 'report.md'}, {out_dir / 'metrics.json'}, {len(written)} figures, {len(runs)} CSVs "
             f"in {wall['total']:.0f} s")
    if w["difference"] > w["tolerance"]:
        raise RuntimeError(f"{worst}: the co-simulation and the in-process loop differ by {w['difference']:.3g} rad "
                           f"(> {w['tolerance']:.3g}): see {out_dir / 'report.md'}")
    return summary
