"""``dmservo paper``: reproduce Figures 4-8 of the paper, measure, and check its claims.

Runs the paper's four systems in the regime of Assumption 1 (the plant's defaults: the gears
separate and re-engage, ``fmus/plant/README.md``) and the same four in the preloaded regime
(``*_preloaded``: w = 50 N.m per motor, the gears never open) through the FMUs with the
co-simulation master, writes their CSVs, the figures (PNG and SVG), ``metrics.json`` and
``report.md``: the metrics side by side, how the backlash and the friction acted, the claims on
both figures and in both regimes, the study of "quicker response", the robustness variants, the
in-process check that the FMU layer adds nothing, and how the choices the paper leaves open
change the metrics.  Nothing in the report is typed in: every number comes from these runs.
"""
from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Callable

import numpy as np

from dmservo_ssp import catalogue
from dmservo_ssp.catalogue import REGIME_LABELS, REGIMES, SYSTEMS

from . import closed_loop
from .build import ensure_built
from .fileio import jsonable, write_atomic
from .metrics import GEAR_SIGNALS, system_metrics


def system_name(base: str, regime: str) -> str:
    """The catalogue's system ``base`` (e.g. ``sine_facac``) in ``regime``."""
    return catalogue.variant(base, regime).name

#: in-process versus co-simulation, rad: the same code on the same grid, so only rounding differs
FMU_LAYER_TOLERANCE = 1e-9
#: significant digits of the report; results equal to this many digits are a tie
DIGITS = 4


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
            "T_d": _column(d, "scenario.T_d"),
            **{g: _column(d, f"plant.{g}") for g in GEAR_SIGNALS},
        }
        runs[name]["e"] = runs[name]["theta_m"] - runs[name]["theta_ref"]
        runs[name]["parameters"] = {c: {v: r.value for v, r in vals.items()} for c, vals in result.parameters.items()}
        progress(f"[{i}/{len(SYSTEMS)}] {name}: {result.rows} rows in {time.perf_counter() - t0:.2f} s "
                 f"-> {out_dir / (name + '.csv')}")
    return runs


def in_process_check(runs) -> dict[str, float]:
    """max |theta_m(co-simulation) - theta_m(in-process)| per system, same parameters and grid."""
    out = {}
    for name, run in runs.items():
        params = run["parameters"]
        h = float(np.median(np.diff(run["time"])))
        ref = closed_loop.run(name, plant=params.get("plant"), controller=params.get("controller"),
                              scenario=params.get("scenario"),
                              stop_time=float(run["time"][-1]), base_step=h)
        if len(ref["time"]) != len(run["time"]) or np.abs(ref["time"] - run["time"]).max() > 1e-9:
            raise RuntimeError(f"{name}: the in-process grid does not match the co-simulation's")
        run["theta_m_in_process"] = ref["theta_m"]
        out[name] = float(np.abs(ref["theta_m"] - run["theta_m"]).max())
    return out


# ----------------------------------------------------------------------------------------------
# Claims and studies (in-process: many quick runs of the pure modules)
# ----------------------------------------------------------------------------------------------
def _regime_plant(regime: str) -> dict:
    from dmservo_plant.model import REGIMES as PLANT_REGIMES, PlantParameters

    import dataclasses

    base = dataclasses.asdict(PlantParameters(**PLANT_REGIMES[regime]))
    return {k: v for k, v in base.items() if isinstance(v, float)}


#: plant variants: parameter -> factor on the regime's value
ROBUSTNESS_CASES = {
    "nominal": {},
    "J_m x 0.7": {"J_m": 0.7},
    "J_m x 1.5": {"J_m": 1.5},
    "alpha x 0.5": {"alpha": 0.5},
    "alpha x 1.5": {"alpha": 1.5},
    "k_0 x 0.7": {"k_0": 0.7},
    "friction x 3": {"F_c": 3.0, "F_s": 3.0},
    "bias w x 0.5": {"w": 0.5},
    "bias w x 2": {"w": 2.0},
}


def _run(base: str, regime: str, plant=None, controller=None, scenario=None, base_step=0.001):
    """One in-process run of a paper system; returns its metrics (system_metrics)."""
    name = system_name(base, regime)
    r = closed_loop.run(name, plant=plant, controller=controller, scenario=scenario, base_step=base_step)
    return system_metrics(r, {**catalogue.system(name).parameters["scenario"], **(scenario or {})})


def _sine_rms_1_10(m: dict) -> float:
    """RMS error over [1, 10] s from the two windows [1, 5) and [5, 10] (4 s and 5 s long)."""
    return math.sqrt((m["rms_error_before"] ** 2 * 4 + m["rms_error_after"] ** 2 * 5) / 9)


def _same(a: float, b: float) -> bool:
    return _fmt(a) == _fmt(b)


def robustness(regime: str, base_step: float = 0.001) -> dict[str, dict]:
    """Per plant variant of the regime: the sine RMS error over [1, 10] s, the step settling time
    and largest deviation after the disturbance, for ACAC and FACAC, the sine's contact shares,
    and whether the variant equals the nominal to all printed digits (with the reason)."""
    base = _regime_plant(regime)
    out = {}
    for case, factors in ROBUSTNESS_CASES.items():
        plant = {k: base[k] * f for k, f in factors.items()}
        row: dict = {"plant": plant}
        for variant in ("acac", "facac"):
            sine = _run(f"sine_{variant}", regime, plant=plant, base_step=base_step)
            step = _run(f"step_{variant}", regime, plant=plant, base_step=base_step)
            row[f"{variant}_sine_rms"] = _sine_rms_1_10(sine)
            row[f"{variant}_step_settling"] = step["settling_time"]
            row[f"{variant}_step_deviation"] = step["disturbance_deviation"]
            if variant == "facac":
                row["sine_gear_1_out_share"] = sine["gear_1_out_share"]
                row["sine_gear_2_out_share"] = sine["gear_2_out_share"]
                row["step_gear_out_share"] = max(step["gear_1_out_share"], step["gear_2_out_share"])
                row["flank_crossings"] = sum(m[f"flank_crossings_{i}"] for m in (sine, step) for i in (1, 2))
        out[case] = row
    nominal = out["nominal"]
    keys = [k for k in nominal if k.startswith(("acac_", "facac_"))]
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


def _verdict(facac: float, acac: float) -> str:
    """FACAC better (smaller), worse, or a tie at the printed digits; nan (never reached) is worst."""
    fa = math.inf if facac is None or math.isnan(facac) else facac
    ac = math.inf if acac is None or math.isnan(acac) else acac
    if fa == ac or _same(fa, ac):
        return "tie"
    return "holds" if fa < ac else "does not hold"


def claims(metrics: dict[str, dict[str, float]], robust: dict[str, dict[str, dict]]) -> list[dict]:
    """The paper's four claims, on the step figure and on the sine figures, in each regime:
    a metric (smaller is better), ACAC's and FACAC's numbers, and a verdict from them."""
    rows = []
    for regime in REGIMES:
        a, f = metrics[system_name("step_acac", regime)], metrics[system_name("step_facac", regime)]
        sa, sf = metrics[system_name("sine_acac", regime)], metrics[system_name("sine_facac", regime)]
        rb = robust[regime]
        n = len(rb)
        spec = [
            ("quicker response", "step (Fig. 4)", "rise time 10-90 % (s)", a["rise_time"], f["rise_time"]),
            ("quicker response", "sine (Figs. 5-8)", "max abs e over the first second (s < 1), the start-up (rad)",
             sa["max_error_first_second"], sf["max_error_first_second"]),
            ("higher steady accuracy", "step (Fig. 4)", "abs mean error over the 0.5 s before the disturbance (rad)",
             abs(a["steady_state_error"]), abs(f["steady_state_error"])),
            ("higher steady accuracy", "sine (Figs. 5-8)", "RMS error over [1 s, 5 s) (rad)",
             sa["rms_error_before"], sf["rms_error_before"]),
            ("stronger anti-interference", "step (Fig. 4)", "max abs e after the 5 N.m step (rad)",
             a["disturbance_deviation"], f["disturbance_deviation"]),
            ("stronger anti-interference", "sine (Figs. 5-8)", "max abs e in the second after the 8 N.m step (rad)",
             sa["max_error_disturbance_second"], sf["max_error_disturbance_second"]),
            ("better robustness", "step (Fig. 4)", f"worst max abs e after the disturbance across {n} plant variants (rad)",
             max(r["acac_step_deviation"] for r in rb.values()), max(r["facac_step_deviation"] for r in rb.values())),
            ("better robustness", "sine (Figs. 5-8)", f"worst RMS error over [1, 10] s across {n} plant variants (rad)",
             max(r["acac_sine_rms"] for r in rb.values()), max(r["facac_sine_rms"] for r in rb.values())),
        ]
        for claim, figure, metric, va, vf in spec:
            rows.append({"claim": claim, "figure": figure, "regime": regime, "metric": metric,
                         "acac": va, "facac": vf, "verdict": _verdict(vf, va)})
    return rows


SMALL_STEP = 0.02  # rad: the first command is about 1800 V per rad of step, so 0.02 rad stays below 50 V
#: the "quicker response" study: (label, scenario overrides, controller overrides); the step's
#: height is the scenario's step_amplitude
QUICKER_CASES = (
    ("the law as written (u_max = 50 V)", {}, {}),
    ("the law as written, no saturation (u_max = 1e6 V)", {}, {"u_max": 1e6}),
    (f"a step small enough not to saturate ({SMALL_STEP} rad)", {"step_amplitude": SMALL_STEP}, {}),
    ("a smoothed step: ramp at 5 rad/s to 1 rad", {"step_rate": 5.0}, {}),
    ("a smoothed step: ramp at 20 rad/s to 1 rad", {"step_rate": 20.0}, {}),
    ("g0_hat(0) = 1.25e-4 rad/V", {}, {"g0_0": 1.25e-4}),
    ("g0_hat(0) = 5e-4 rad/V", {}, {"g0_0": 5e-4}),
    ("g0_hat(0) = 1e-3 rad/V", {}, {"g0_0": 1e-3}),
    ("u_max = 25 V", {}, {"u_max": 25.0}),
    ("u_max = 100 V", {}, {"u_max": 100.0}),
    ("u_max = 200 V", {}, {"u_max": 200.0}),
    ("u_max = 350 V", {}, {"u_max": 350.0}),
)


def quicker_response(base_step: float = 0.001) -> list[dict]:
    """Step-response speed of ACAC and FACAC under the variants of QUICKER_CASES, both regimes."""
    out = []
    for label, scenario, controller in QUICKER_CASES:
        row: dict = {"case": label}
        for regime in REGIMES:
            for variant in ("acac", "facac"):
                m = _run(f"step_{variant}", regime, controller=controller, scenario=scenario,
                         base_step=base_step)
                for key in ("rise_time", "settling_time", "overshoot", "u_max_abs"):
                    row[f"{regime}_{variant}_{key}"] = m[key]
            row[f"{regime}_verdict"] = _verdict(row[f"{regime}_facac_rise_time"], row[f"{regime}_acac_rise_time"])
        out.append(row)
    return out


def open_choices(base_step: float = 0.01) -> dict[str, list[dict]]:
    """How the metrics move when one open choice moves (the others at their defaults, default regime)."""
    from .ts_study import parameters_for

    def row(label, plant=None, controller=None):
        out = {"value": label}
        h = (controller or {}).get("Ts", base_step)  # one plant call per sample: the fastest exact grid
        for variant in ("acac", "facac"):
            sm = _run(f"step_{variant}", "alternating", plant=plant, controller=controller, base_step=h)
            wm = _run(f"sine_{variant}", "alternating", plant=plant, controller=controller, base_step=h)
            out[f"{variant}_settling_time"] = sm["settling_time"]
            out[f"{variant}_overshoot"] = sm["overshoot"]
            out[f"{variant}_rms_error"] = wm["rms_error_before"]
        for key in ("gear_1_out_share", "gear_2_out_share", "both_out_share"):
            out[f"facac_sine_{key}"] = wm[key]  # on the 10 ms grid of these runs
        return out

    def law_for(Ts):
        import dataclasses

        return {k: v for k, v in dataclasses.asdict(parameters_for(Ts)).items() if k != "feedforward"}

    return {
        "reading of the golden-section recursion (15)": [
            row("fed with the applied share (anti-windup, default)", controller={"gs_literal": False}),
            row("fed with its unsaturated value (the paper literally)", controller={"gs_literal": True})],
        "sample period Ts (s)": [row(Ts, controller=law_for(Ts)) for Ts in (0.005, 0.01, 0.02)],
        "saturation u_max (V)": [row(v, controller={"u_max": v}) for v in (25.0, 50.0, 100.0)],
        "bias torque w (N.m)": [row(v, plant={"w": v}) for v in (2.5, 4.0, 5.0, 6.0, 8.0, 10.0, 50.0)],
        "friction F_c, F_s (N.m)": [row(f"{fc:g}, {1.5 * fc:g}", plant={"F_c": fc, "F_s": 1.5 * fc})
                                    for fc in (0.5, 1.0, 3.0)],
    }


# ----------------------------------------------------------------------------------------------
# Figures and report
# ----------------------------------------------------------------------------------------------
def figures(runs, out_dir: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []

    def save(fig, stem):
        for ext in ("png", "svg"):
            fig.savefig(out_dir / f"{stem}.{ext}", dpi=130, bbox_inches="tight")
        plt.close(fig)
        written.append(stem)

    def mark(ax, name):
        t_d = catalogue.system(name).parameters["scenario"]["disturbance_time"]
        ax.axvline(t_d, color="0.4", ls=":", lw=1)
        ymin, ymax = ax.get_ylim()
        ax.text(t_d, ymax, " disturbance", va="top", ha="left", fontsize=8, color="0.3")

    for regime in REGIMES:
        sfx = "" if regime == "alternating" else f"_{regime}"
        tag = f" — {REGIME_LABELS[regime]} regime"
        fig, ax = plt.subplots(figsize=(7, 3.6))
        step_acac = system_name("step_acac", regime)
        sa, sf = runs[step_acac], runs[system_name("step_facac", regime)]
        ax.plot(sa["time"], sa["theta_ref"], "k--", lw=1, label="reference θr")
        ax.plot(sa["time"], sa["theta_m"], label="ACAC")
        ax.plot(sf["time"], sf["theta_m"], label="FACAC", ls="-.")
        ax.set(xlabel="time t (s)", ylabel="load angle θm (rad)",
               title=f"Fig. 4: unit-step response, 5 N·m load disturbance at 5 s{tag}")
        mark(ax, step_acac)
        ax.legend(loc="lower right")
        ax.grid(alpha=0.3)
        save(fig, f"fig4{sfx}")

        for variant, (f_resp, f_err) in (("acac", ("fig5", "fig6")), ("facac", ("fig7", "fig8"))):
            sine = system_name(f"sine_{variant}", regime)
            run = runs[sine]
            label = variant.upper()
            fig, ax = plt.subplots(figsize=(7, 3.6))
            ax.plot(run["time"], run["theta_ref"], "k--", lw=1, label="reference θr = sin 2πt + sin 0.5πt")
            ax.plot(run["time"], run["theta_m"], label=f"θm ({label})")
            ax.set(xlabel="time t (s)", ylabel="angle (rad)",
                   title=f"{'Fig. 5' if variant == 'acac' else 'Fig. 7'}: tracking ({label}), 8 N·m at 5 s{tag}")
            mark(ax, sine)
            ax.legend(loc="lower left", fontsize=8)
            ax.grid(alpha=0.3)
            save(fig, f"{f_resp}{sfx}")
            fig, ax = plt.subplots(figsize=(7, 3.2))
            ax.plot(run["time"], run["e"], color="C3", lw=1)
            ax.set(xlabel="time t (s)", ylabel="tracking error e = θm − θr (rad)",
                   title=f"{'Fig. 6' if variant == 'acac' else 'Fig. 8'}: tracking error ({label}){tag}")
            mark(ax, sine)
            ax.grid(alpha=0.3)
            save(fig, f"{f_err}{sfx}")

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
    ax.axhline(FMU_LAYER_TOLERANCE, color="k", ls="--", lw=1, label="tolerance")
    ax.set(xlabel="time t (s)", ylabel="|θm FMU − θm in-process| (rad)",
           title="The FMU layer adds nothing: co-simulation vs pure modules (1e-18 = identical)")
    ax.legend(fontsize=7, ncol=3)
    ax.grid(alpha=0.3)
    save(fig, "fig_fmu_vs_inprocess")
    return written


def _fmt(v) -> str:
    if isinstance(v, str):
        return v
    if isinstance(v, bool):
        return "yes" if v else "no"
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "—"
    if isinstance(v, int):
        return str(v)
    return f"{v:.{DIGITS}g}"


def _pct(v) -> str:
    return "—" if v is None or math.isnan(v) else f"{100.0 * v:.1f}"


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


def report(out_dir: Path, metrics, claim_rows, fmu_check, robust, quicker, choices, wall: dict) -> str:
    from dmservo_plant.model import REGIMES as PLANT_REGIMES

    lines = [
        "# ACAC and FACAC of the dual-motor servo: the paper's figures, measured",
        "",
        "Made by `dmservo paper`; every number below comes from the runs of that command "
        f"(co-simulation of the {len(metrics)} SSP systems: {wall['cosim']:.1f} s; studies in-process: "
        f"{wall['studies']:.1f} s). Both controllers use the same η = 1.8e-4 and k_i = 85; only k_f = 115 is "
        "added for FACAC, as in the paper.",
        "",
        "Two plant regimes (`fmus/plant/README.md`, \"The regime of Assumption 1\"): **Assumption 1** (the "
        "default; systems `step_acac`, ...: a bias of w = "
        f"{_regime_plant('alternating')['w']:g} N·m per motor, below what the scenarios pass through the gears, so "
        "the gears leave their flanks in turn) and **preloaded** (systems `*_preloaded`: "
        + ", ".join(f"{k} = {v:g}" for k, v in PLANT_REGIMES["preloaded"].items())
        + "; the bias exceeds every torque of the scenarios and the backlash never opens).",
        "",
        "## Figures (Assumption 1 regime)",
        "",
    ]
    captions = {
        "fig4": "Fig. 4 — unit-step response of ACAC and FACAC, 5 N·m disturbance at 5 s",
        "fig5": "Fig. 5 — ACAC tracking sin 2πt + sin 0.5πt, 8 N·m at 5 s",
        "fig6": "Fig. 6 — ACAC tracking error",
        "fig7": "Fig. 7 — FACAC tracking",
        "fig8": "Fig. 8 — FACAC tracking error",
    }
    for stem, cap in captions.items():
        lines += [f"![{cap}]({stem}.png)", "", f"*{cap}*", ""]
    lines += ["The same figures in the preloaded regime: "
              + ", ".join(f"[{stem}_preloaded]({stem}_preloaded.png)" for stem in captions) + ".", "",
              "![contact torques](fig_contact.png)", "",
              "*The gear contact torques of sine_facac in both regimes: τi = 0 is a gear out of contact.*", "",
              "## How the backlash and the friction acted", "",
              "From the plant's outputs at every 1 ms communication point: a gear is out of contact where its "
              "contact torque is exactly 0 (the gap mode), a motor sticks where its speed is exactly 0 (the stick "
              "mode); a contact change is an engagement or a separation, a stick event the start of a stuck "
              "interval (a motor at rest at t = 0 counts one).", "",
              "| system | " + " | ".join(h for _, h, _ in CONTACT_COLUMNS) + " |",
              "|---|" + "---|" * len(CONTACT_COLUMNS)]
    for name, m in metrics.items():
        lines.append(f"| {name} | " + " | ".join(f(m.get(k, math.nan)) for k, _, f in CONTACT_COLUMNS) + " |")
    lines += ["", "## Metrics, both regimes side by side", ""]
    for scenario in ("step", "sine"):
        names = [system_name(f"{scenario}_{v}", r) for r in REGIMES for v in ("acac", "facac")]
        keys = [k for k in metrics[names[0]] if k not in {c for c, _, _ in CONTACT_COLUMNS}]
        lines += ["| metric | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
        for k in keys:
            lines.append(f"| {k} | " + " | ".join(_fmt(metrics[n][k]) for n in names) + " |")
        lines.append("")
    lines += ["Units: times in s, overshoot in %, angles and errors in rad, u in V.", "",
              "## The paper's claims, on both figures and in both regimes", "",
              f"Each metric is smaller-is-better; a claim **holds** when FACAC's number is smaller, **does not hold** "
              f"when it is larger, and is a **tie** when both agree to the {DIGITS} printed digits.", "",
              "| claim | figure | metric | regime | ACAC | FACAC | verdict |", "|---|---|---|---|---|---|---|"]
    for c in claim_rows:
        lines.append(f"| {c['claim']} | {c['figure']} | {c['metric']} | {REGIME_LABELS[c['regime']]} "
                     f"| {_fmt(c['acac'])} | {_fmt(c['facac'])} | **{c['verdict']}** |")
    lines += ["", "## \"Quicker response\": the step under the law's variants", "",
              "FACAC adds k_f·(θr(k) − θr(k−1)): for an ideal step one impulse of k_f·1 rad = 115 V at the first "
              "sample, where the golden-section term alone asks for about 0.38·f̂1/(ĝ0 + η) ≈ 1650 V and the command "
              "is clamped to u_max either way. Rise time 10-90 % of the step's height (s), and max |u| (V):", "",
              "| case | " + " | ".join(f"{REGIME_LABELS[r]}: ACAC rise | FACAC rise | ACAC max abs u | FACAC max abs u "
                                      f"| verdict" for r in REGIMES) + " |",
              "|---|" + "---|" * (5 * len(REGIMES))]
    for q in quicker:
        cells = []
        for r in REGIMES:
            cells += [_fmt(q[f"{r}_acac_rise_time"]), _fmt(q[f"{r}_facac_rise_time"]),
                      _fmt(q[f"{r}_acac_u_max_abs"]), _fmt(q[f"{r}_facac_u_max_abs"]), f"**{q[f'{r}_verdict']}**"]
        lines.append(f"| {q['case']} | " + " | ".join(cells) + " |")
    lines += ["", "Settling time (2 %, s) and overshoot (%) of the same runs, Assumption 1 regime:", "",
              "| case | ACAC settling | FACAC settling | ACAC overshoot | FACAC overshoot |", "|---|---|---|---|---|"]
    for q in quicker:
        lines.append(f"| {q['case']} | {_fmt(q['alternating_acac_settling_time'])} "
                     f"| {_fmt(q['alternating_facac_settling_time'])} | {_fmt(q['alternating_acac_overshoot'])} "
                     f"| {_fmt(q['alternating_facac_overshoot'])} |")
    lines += ["", "## Robustness: plant variants", "",
              "Each variant scales the regime's value of one parameter (friction: F_c and F_s). Sine RMS error over "
              "[1, 10] s and step max abs e after the disturbance (rad), share of the sine run with gear 1 / gear 2 "
              "out of contact (FACAC). A variant whose numbers equal the nominal ones to all printed digits is "
              "flagged, with the reason.", ""]
    for regime in REGIMES:
        lines += [f"### {REGIME_LABELS[regime]} regime", "",
                  "| plant variant | ACAC sine RMS | FACAC sine RMS | ACAC step dev. | FACAC step dev. "
                  "| gear 1 / 2 out, sine (%) | equals nominal |", "|---|---|---|---|---|---|---|"]
        for case, row in robust[regime].items():
            flag = f"**yes**: {row['why']}" if row["equals_nominal"] else "no"
            lines.append(f"| {case} | {_fmt(row['acac_sine_rms'])} | {_fmt(row['facac_sine_rms'])} "
                         f"| {_fmt(row['acac_step_deviation'])} | {_fmt(row['facac_step_deviation'])} "
                         f"| {_pct(row['sine_gear_1_out_share'])} / {_pct(row['sine_gear_2_out_share'])} | {flag} |")
        lines.append("")
    lines += ["## The FMU layer adds nothing", "",
              "The same closed loops, run in-process from the pure plant, controller and scenario modules "
              "(`dmservo/closed_loop.py`, same parameters, same grid, same order), against the co-simulation "
              f"of the FMUs. Tolerance {FMU_LAYER_TOLERANCE:g} rad.", "",
              "| system | max abs θm difference (rad) | within tolerance |", "|---|---|---|"]
    for name, d in fmu_check.items():
        lines.append(f"| {name} | {d:.3g} | {'yes' if d <= FMU_LAYER_TOLERANCE else 'NO'} |")
    lines += ["", "![FMU vs in-process](fig_fmu_vs_inprocess.png)", "",
              "## What the paper leaves open", "",
              "The paper gives no sample period, motor constants, friction levels, bias reading, saturation or "
              "anti-windup. Each table moves one choice (the others at their defaults, Assumption 1 regime, "
              "in-process runs at one plant call per sample) and shows the step settling time (2 %), the step "
              "overshoot and the sine RMS error over [1 s, 5 s).", ""]
    for title, rows in choices.items():
        lines += [f"### {title}", "",
                  "| value | ACAC settling (s) | FACAC settling (s) | ACAC overshoot (%) | FACAC overshoot (%) "
                  "| ACAC sine RMS (rad) | FACAC sine RMS (rad) | FACAC sine: gear 1 / gear 2 / both out (%) |",
                  "|---|---|---|---|---|---|---|---|"]
        for r in rows:
            lines.append(f"| {_fmt(r['value'])} | {_fmt(r['acac_settling_time'])} | {_fmt(r['facac_settling_time'])} "
                         f"| {_fmt(r['acac_overshoot'])} | {_fmt(r['facac_overshoot'])} "
                         f"| {_fmt(r['acac_rms_error'])} | {_fmt(r['facac_rms_error'])} "
                         f"| {_pct(r['facac_sine_gear_1_out_share'])} / {_pct(r['facac_sine_gear_2_out_share'])} "
                         f"/ {_pct(r['facac_sine_both_out_share'])} |")
        lines.append("")
    text = "\n".join(lines) + "\n"
    write_atomic(out_dir / "report.md", text)
    return text


def run_paper(out_dir: Path, build_dir: Path = Path("build"), progress: Callable[[str], None] = print) -> dict:
    """The whole job; returns what ``metrics.json`` holds."""
    out_dir.mkdir(parents=True, exist_ok=True)
    ssps = ensure_built(build_dir, progress)
    t0 = time.perf_counter()
    runs = run_systems(ssps, out_dir, progress)
    wall_cosim = time.perf_counter() - t0
    metrics = {name: system_metrics(run) for name, run in runs.items()}
    t1 = time.perf_counter()
    progress("in-process check of the FMU layer ...")
    fmu_check = in_process_check(runs)
    progress("robustness variants, the quicker-response study and the open choices (in-process) ...")
    robust = {regime: robustness(regime) for regime in REGIMES}
    quicker = quicker_response()
    choices = open_choices()
    wall_studies = time.perf_counter() - t1
    claim_rows = claims(metrics, robust)
    written = figures(runs, out_dir)
    summary = {"metrics": metrics, "claims": claim_rows, "fmu_vs_in_process": fmu_check,
               "fmu_layer_tolerance": FMU_LAYER_TOLERANCE, "robustness": robust, "quicker_response": quicker,
               "open_choices": choices, "wall_time_s": {"cosimulation": wall_cosim, "studies": wall_studies},
               "figures": written}
    write_atomic(out_dir / "metrics.json", json.dumps(jsonable(summary), indent=2) + "\n")
    report(out_dir, metrics, claim_rows, fmu_check, robust, quicker, choices,
           {"cosim": wall_cosim, "studies": wall_studies})
    for c in claim_rows:
        progress(f"claim '{c['claim']}' on the {c['figure']}, {c['regime']}: {c['verdict']} "
                 f"(ACAC {_fmt(c['acac'])}, FACAC {_fmt(c['facac'])})")
    for name in SYSTEMS:
        m = metrics[name]
        progress(f"{name}: gear 1 out {_pct(m['gear_1_out_share'])} %, gear 2 out {_pct(m['gear_2_out_share'])} %, "
                 f"both {_pct(m['both_out_share'])} %, contact changes {m['contact_changes_1']}/{m['contact_changes_2']}, "
                 f"stick events {m['stick_events_1']}/{m['stick_events_2']}")
    worst = max(fmu_check.values())
    progress(f"FMU vs in-process: max |Δθm| = {worst:.3g} rad (tolerance {FMU_LAYER_TOLERANCE:g})")
    progress(f"wrote {out_dir / 'report.md'}, {out_dir / 'metrics.json'}, {len(written)} figures, {len(runs)} CSVs")
    if worst > FMU_LAYER_TOLERANCE:
        raise RuntimeError(f"the co-simulation and the in-process loop differ by {worst:.3g} rad "
                           f"(> {FMU_LAYER_TOLERANCE:g}): see {out_dir / 'report.md'}")
    return summary
