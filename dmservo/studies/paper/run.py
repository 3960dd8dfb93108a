"""Running for ``dmservo paper``: the systems through the FMUs, the in-process check of the FMU
layer, and the in-process studies (robustness, quicker response, open choices, margins)."""
from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from dmservo.studies import closed_loop, margins
from dmservo.studies.metrics import GEAR_SIGNALS, system_metrics
from dmservo.studies.paper.claims import FIGURE_LABELS, READINGS, STEP_VARIANTS, is_cycling, same_printed, step_claims
from dmservo.studies.verdict import verdict as _verdict
from ssp import catalogue
from ssp.catalogue import REGIMES, SYSTEMS

#: in-process versus co-simulation, rad: the same code on the same grid (the same compiled modules,
#: dmservo/build/aot.py), so at most rounding could differ
FMU_LAYER_TOLERANCE = 1e-9
#: where the loop amplifies rounding, the tolerance is what it does to a perturbation of this size
#: of theta_m(0) (rad, a few hundred ulps near 0), times SENSITIVITY_FACTOR
SENSITIVITY_PERTURBATION = 1e-14
SENSITIVITY_FACTOR = 10.0
#: the in-process studies run on the systems' own 1 ms grid (the FMU runs'), so their numbers and
#: the paper figures' are read alike; the margin map, with many more runs, on the 10 ms sample grid
STUDY_STEP = catalogue.BASE_STEP


def system_name(base: str, regime: str) -> str:
    """The catalogue's system ``base`` (e.g. ``sine_facac``) in ``regime``."""
    return catalogue.variant(base, regime).name


# ----------------------------------------------------------------------------------------------
# Running
# ----------------------------------------------------------------------------------------------
def _column(data: np.ndarray, name: str) -> np.ndarray:
    if name not in data.dtype.names:
        raise RuntimeError(f"the co-simulation result has no column {name!r}")
    return np.asarray(data[name], dtype=float)


def run_systems(ssps: dict[str, Path], out_dir: Path, progress) -> dict[str, dict[str, np.ndarray]]:
    from orchestrator import simulate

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


def regime_plant(regime: str) -> dict:
    import dataclasses

    from fmus.plant.model import REGIMES as PLANT_REGIMES
    from fmus.plant.model import PlantParameters

    base = dataclasses.asdict(PlantParameters(**PLANT_REGIMES[regime]))
    return {k: v for k, v in base.items() if isinstance(v, float)}


def scenario_values(name: str, scenario=None) -> dict:
    return {**catalogue.system(name).parameters["scenario"], **(scenario or {})}


def run_in_process(base: str, regime: str, plant=None, controller=None, scenario=None, base_step=STUDY_STEP):
    """One in-process run of a paper system: (Trajectories, its metrics)."""
    name = system_name(base, regime)
    r = closed_loop.run(name, plant=plant, controller=controller, scenario=scenario, base_step=base_step)
    return r, system_metrics(r, scenario_values(name, scenario))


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
    base = regime_plant(regime)
    controller = READINGS[reading]
    out = {}
    for case, factors in ROBUSTNESS_CASES.items():
        plant = {k: base[k] * f for k, f in factors.items()}
        row: dict = {"plant": plant}
        kept = {}
        for scenario in ("sine", "step"):
            pair = {}
            for variant in ("acac", "facac"):
                r, m = run_in_process(f"{scenario}_{variant}", regime, plant=plant, controller=controller)
                pair[variant] = r
                row[f"{variant}_{scenario}_cycles"] = is_cycling(m)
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
        row["equals_nominal"] = case != "nominal" and all(same_printed(row[k], nominal[k]) for k in keys)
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
                r, m = run_in_process(f"step_{variant}", regime, controller={**controller, **READINGS[reading]},
                            scenario=scenario)
                got[variant] = (r, m)
                for key in ("rise_time", "settling_time", "overshoot", "u_max_abs", "limit_cycle"):
                    row[f"{regime}_{variant}_{key}"] = m[key]
            (a, ma), (f, mf) = got["acac"], got["facac"]
            sc = scenario_values(system_name("step_acac", regime), scenario)
            rise = step_claims(a, f, ma, mf, sc)[0]
            row[f"{regime}_decidable"], row[f"{regime}_why"] = rise[4], rise[5]
            row[f"{regime}_verdict"] = (_verdict(mf["rise_time"], ma["rise_time"]) if rise[4] and not (is_cycling(ma) or is_cycling(mf))
                                        else "not decidable here")
            if keep:
                row.setdefault("pair", {})[regime] = (a, f, ma, mf, sc, "step")
        out.append(row)
    return out


def open_choices(base_step: float = STUDY_STEP) -> dict[str, list[dict]]:
    """How the metrics move when one open choice moves (the others at their defaults, default regime)."""
    from dmservo.studies.ts_study import parameters_for
    from fmus.controller.law import RLS_GUARD_NONE, RLS_GUARD_TRACE

    def row(label, plant=None, controller=None):
        out = {"value": label}
        for variant in ("acac", "facac"):
            sr, sm = run_in_process(f"step_{variant}", "alternating", plant=plant, controller=controller, base_step=base_step)
            wr, wm = run_in_process(f"sine_{variant}", "alternating", plant=plant, controller=controller, base_step=base_step)
            out[f"{variant}_settling_time"] = sm["settling_time"]
            out[f"{variant}_overshoot"] = sm["overshoot"]
            out[f"{variant}_e_end"] = float(sr["e"][-1])
            out[f"{variant}_rms_error"] = wm["rms_error_before"]
            out[f"{variant}_rms_error_after"] = wm["rms_error_after"]
            out[f"{variant}_cycles"] = [s for s, m in (("step", sm), ("sine", wm)) if is_cycling(m)]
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
    """:mod:`dmservo.studies.margins` for the project's defaults and the alternative set of free choices:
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
        r, m = run_in_process(SYSTEMS[name].base, regime, controller=READINGS["reset"])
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
                by[FIGURE_LABELS[scenario]] = (ra, rf, ma, mf, scenario_values(a), scenario)
            for row in quicker_rows[reading]:
                if row["case"] in STEP_VARIANTS:
                    by[row["case"]] = row["pair"][regime]
            pairs[regime, reading] = by
    return pairs
