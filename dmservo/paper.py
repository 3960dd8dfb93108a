"""``dmservo paper``: reproduce Figures 4-8 of the paper, measure, and check its claims.

Runs the four systems through the FMUs with the co-simulation master, writes their CSVs, the
figures (PNG and SVG), ``metrics.json`` and ``report.md`` (metrics table, claims table, the
in-process check that the FMU layer adds nothing, and how the choices the paper leaves open
change the metrics).  Nothing in the report is typed in: every number comes from these runs.
"""
from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from . import closed_loop
from .fileio import jsonable, write_atomic
from .metrics import step_metrics, tracking_metrics

SYSTEMS = ("step_acac", "step_facac", "sine_acac", "sine_facac")
T_DISTURBANCE = 5.0  # s, both scenarios of section 4
#: in-process versus co-simulation, rad: the same code on the same grid, so only rounding differs
FMU_LAYER_TOLERANCE = 1e-9


# ----------------------------------------------------------------------------------------------
# Running
# ----------------------------------------------------------------------------------------------
def ensure_built(build_dir: Path, progress: Callable[[str], None]) -> dict[str, Path]:
    """The packed SSPs of the four systems, building FMUs and SSPs if any is missing."""
    ssps = {name: build_dir / "ssp" / f"{name}.ssp" for name in SYSTEMS}
    if not all(p.exists() for p in ssps.values()):
        from .build import build_all

        progress(f"building the FMUs and SSPs into {build_dir} ...")
        build_all(build_dir)
    missing = [str(p) for p in ssps.values() if not p.exists()]
    if missing:
        raise RuntimeError(f"the build did not produce {', '.join(missing)}")
    return ssps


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
        }
        runs[name]["e"] = runs[name]["theta_m"] - runs[name]["theta_ref"]
        runs[name]["parameters"] = {c: {v: r.value for v, r in vals.items()} for c, vals in result.parameters.items()}
        progress(f"[{i}/{len(SYSTEMS)}] {name}: {result.rows} rows in {time.perf_counter() - t0:.2f} s "
                 f"-> {out_dir / (name + '.csv')}")
    return runs


def scenario_metrics(scenario: Mapping[str, Any], run: dict[str, np.ndarray]) -> dict[str, float]:
    """The paper's metrics of ``run`` for what its scenario is, not what its system is called:
    ``scenario`` holds the scenario component's parameter values (ServoScenario's names; at least
    ``reference``).  A step reference (0) gets the step metrics of the step from ``theta_0`` to
    ``theta_0 + step_amplitude`` at ``step_time``, a sum of sines (1) the tracking metrics; both
    measure the disturbance from ``disturbance_time``."""
    from dmservo_scenario.signals import SINES, STEP

    kind = scenario.get("reference")
    t_d = float(scenario.get("disturbance_time", T_DISTURBANCE))
    if kind == STEP and not isinstance(kind, bool):
        level = float(scenario.get("theta_0", 0.0)) + float(scenario.get("step_amplitude", 1.0))
        return step_metrics(run["time"], run["theta_m"], run["u"], reference=level,
                            t_step=float(scenario.get("step_time", 0.0)), t_disturbance=t_d)
    if kind == SINES and not isinstance(kind, bool):
        return tracking_metrics(run["time"], run["e"], t_disturbance=t_d, u=run["u"])
    raise ValueError(f"scenario.reference = {kind!r}: expected {STEP} (step) or {SINES} (sum of sines)")


def scenario_metric_names(reference: int) -> list[str]:
    """The keys :func:`scenario_metrics` returns for the reference kind ``reference``."""
    t = np.linspace(0.0, 10.0, 1001)
    y = 1.0 - np.exp(-5.0 * t)
    run = {"time": t, "theta_ref": np.ones_like(t), "theta_m": y, "u": np.zeros_like(t), "e": y - 1.0}
    return list(scenario_metrics({"reference": reference}, run))


def system_metrics(name: str, run: dict[str, np.ndarray]) -> dict[str, float]:
    """The metrics of one of the paper's runs (``run_systems``), chosen by its scenario's values."""
    from dmservo_scenario.signals import ScenarioParameters

    d = ScenarioParameters()
    scenario = {"reference": d.reference, "theta_0": d.theta_0, "step_amplitude": d.step_amplitude,
                "step_time": d.step_time, "disturbance_time": d.disturbance_time}
    scenario.update(run.get("parameters", {}).get("scenario", {}))
    return scenario_metrics(scenario, run)


def in_process_check(runs) -> dict[str, float]:
    """max |theta_m(co-simulation) - theta_m(in-process)| per system, same parameters and grid."""
    out = {}
    for name, run in runs.items():
        params = run["parameters"]
        h = float(np.median(np.diff(run["time"])))
        ref = closed_loop.run(name, plant=params.get("plant"), controller=params.get("controller"),
                              scenario=_scenario_values(params.get("scenario", {})),
                              stop_time=float(run["time"][-1]), base_step=h)
        if len(ref["time"]) != len(run["time"]) or np.abs(ref["time"] - run["time"]).max() > 1e-9:
            raise RuntimeError(f"{name}: the in-process grid does not match the co-simulation's")
        run["theta_m_in_process"] = ref["theta_m"]
        out[name] = float(np.abs(ref["theta_m"] - run["theta_m"]).max())
    return out


def _scenario_values(values: dict) -> dict:
    """FMU parameter names of ServoScenario -> ScenarioParameters fields."""
    from dmservo_scenario.signals import ScenarioParameters, Sine

    base = ScenarioParameters()
    plain = {k: v for k, v in values.items() if not k.startswith("sine_")}
    sines = []
    for j, s in enumerate(base.sines, 1):
        sines.append(Sine(values.get(f"sine_{j}_amplitude", s.amplitude), values.get(f"sine_{j}_omega", s.omega),
                          values.get(f"sine_{j}_phase", s.phase)))
    return {**plain, "sines": tuple(sines)}


# ----------------------------------------------------------------------------------------------
# Claims and the choices the paper leaves open (in-process: hundreds of quick runs)
# ----------------------------------------------------------------------------------------------
ROBUSTNESS_CASES = {
    "nominal": {},
    "J_m x 0.7": {"J_m": 0.028 * 0.7},
    "J_m x 1.5": {"J_m": 0.028 * 1.5},
    "alpha x 0.5": {"alpha": 0.25},
    "alpha x 1.5": {"alpha": 0.75},
    "k_0 x 0.7": {"k_0": 560.0 * 0.7},
    "friction x 3": {"F_c": 3.0, "F_s": 4.5},
    "bias w x 0.5": {"w": 25.0},
}


def robustness(base_step: float = 0.01) -> dict[str, dict[str, float]]:
    """Sine tracking RMS error over [1, 10] s for ACAC and FACAC under plant perturbations."""
    out = {}
    for case, plant in ROBUSTNESS_CASES.items():
        row = {}
        for variant in ("acac", "facac"):
            r = closed_loop.run(f"sine_{variant}", plant=plant, base_step=base_step)
            m = tracking_metrics(r["time"], r["e"])
            row[variant] = math.sqrt((m["rms_error_before"] ** 2 * 4 + m["rms_error_after"] ** 2 * 5) / 9)
        out[case] = row
    return out


def claims(metrics: dict[str, dict[str, float]], robust: dict[str, dict[str, float]]) -> list[dict]:
    """The paper's four claims, each with a metric, the numbers, and a verdict."""
    a, f = metrics["step_acac"], metrics["step_facac"]
    sa, sf = metrics["sine_acac"], metrics["sine_facac"]
    worst_a = max(r["acac"] for r in robust.values())
    worst_f = max(r["facac"] for r in robust.values())

    def verdict(facac, acac):
        return "holds" if facac < acac else "does not hold"

    return [
        {"claim": "quicker response", "metric": "step rise time 10-90 % (s)",
         "acac": a["rise_time"], "facac": f["rise_time"], "verdict": verdict(f["rise_time"], a["rise_time"])},
        {"claim": "higher steady accuracy", "metric": "sine tracking RMS error over [1 s, 5 s) (rad)",
         "acac": sa["rms_error_before"], "facac": sf["rms_error_before"],
         "verdict": verdict(sf["rms_error_before"], sa["rms_error_before"])},
        {"claim": "stronger anti-interference", "metric": "sine: max |e| in the second after the 8 N.m step (rad)",
         "acac": sa["max_error_disturbance_second"], "facac": sf["max_error_disturbance_second"],
         "verdict": verdict(sf["max_error_disturbance_second"], sa["max_error_disturbance_second"])},
        {"claim": "better robustness",
         "metric": f"sine: worst RMS error over [1, 10] s across {len(robust)} plant variants (rad)",
         "acac": worst_a, "facac": worst_f, "verdict": verdict(worst_f, worst_a)},
    ]


def open_choices(base_step: float = 0.01) -> dict[str, list[dict]]:
    """How the metrics move when one open choice moves (the others at their defaults)."""
    from dmservo_controller.ts_study import parameters_for

    def row(label, plant=None, controller=None):
        out = {"value": label}
        h = (controller or {}).get("Ts", base_step)  # one plant call per sample: the fastest exact grid
        for variant in ("acac", "facac"):
            s = closed_loop.run(f"step_{variant}", plant=plant, controller=controller, base_step=h)
            sm = step_metrics(s["time"], s["theta_m"], s["u"])
            w = closed_loop.run(f"sine_{variant}", plant=plant, controller=controller, base_step=h)
            wm = tracking_metrics(w["time"], w["e"])
            out[f"{variant}_settling_time"] = sm["settling_time"]
            out[f"{variant}_overshoot"] = sm["overshoot"]
            out[f"{variant}_rms_error"] = wm["rms_error_before"]
        return out

    def law_for(Ts):
        import dataclasses

        return {k: v for k, v in dataclasses.asdict(parameters_for(Ts)).items() if k != "feedforward"}

    return {
        "sample period Ts (s)": [row(Ts, controller=law_for(Ts)) for Ts in (0.005, 0.01, 0.02)],
        "saturation u_max (V)": [row(v, controller={"u_max": v}) for v in (25.0, 50.0, 100.0)],
        "bias torque w (N.m)": [row(v, plant={"w": v}) for v in (1.0, 10.0, 50.0)],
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

    def mark(ax):
        ax.axvline(T_DISTURBANCE, color="0.4", ls=":", lw=1)
        ymin, ymax = ax.get_ylim()
        ax.text(T_DISTURBANCE, ymax, " disturbance", va="top", ha="left", fontsize=8, color="0.3")

    fig, ax = plt.subplots(figsize=(7, 3.6))
    t = runs["step_acac"]["time"]
    ax.plot(t, runs["step_acac"]["theta_ref"], "k--", lw=1, label="reference θr")
    ax.plot(t, runs["step_acac"]["theta_m"], label="ACAC")
    ax.plot(t, runs["step_facac"]["theta_m"], label="FACAC", ls="-.")
    ax.set(xlabel="time t (s)", ylabel="load angle θm (rad)",
           title="Fig. 4: unit-step response, 5 N·m load disturbance at 5 s")
    mark(ax)
    ax.legend(loc="lower right")
    ax.grid(alpha=0.3)
    save(fig, "fig4")

    for variant, (f_resp, f_err) in (("acac", ("fig5", "fig6")), ("facac", ("fig7", "fig8"))):
        run = runs[f"sine_{variant}"]
        label = variant.upper()
        fig, ax = plt.subplots(figsize=(7, 3.6))
        ax.plot(run["time"], run["theta_ref"], "k--", lw=1, label="reference θr = sin 2πt + sin 0.5πt")
        ax.plot(run["time"], run["theta_m"], label=f"θm ({label})")
        ax.set(xlabel="time t (s)", ylabel="angle (rad)",
               title=f"{'Fig. 5' if variant == 'acac' else 'Fig. 7'}: tracking ({label}), 8 N·m at 5 s")
        mark(ax)
        ax.legend(loc="lower left", fontsize=8)
        ax.grid(alpha=0.3)
        save(fig, f_resp)
        fig, ax = plt.subplots(figsize=(7, 3.2))
        ax.plot(run["time"], run["e"], color="C3", lw=1)
        ax.set(xlabel="time t (s)", ylabel="tracking error e = θm − θr (rad)",
               title=f"{'Fig. 6' if variant == 'acac' else 'Fig. 8'}: tracking error ({label})")
        mark(ax)
        ax.grid(alpha=0.3)
        save(fig, f_err)

    fig, ax = plt.subplots(figsize=(7, 3.2))
    for name, run in runs.items():
        if "theta_m_in_process" in run:
            diff = np.abs(run["theta_m"] - run["theta_m_in_process"])
            ax.semilogy(run["time"], np.maximum(diff, 1e-18), label=name, lw=1)
    ax.axhline(FMU_LAYER_TOLERANCE, color="k", ls="--", lw=1, label="tolerance")
    ax.set(xlabel="time t (s)", ylabel="|θm FMU − θm in-process| (rad)",
           title="The FMU layer adds nothing: co-simulation vs pure modules (1e-18 = identical)")
    ax.legend(fontsize=8, ncol=3)
    ax.grid(alpha=0.3)
    save(fig, "fig_fmu_vs_inprocess")
    return written


def _fmt(v) -> str:
    if isinstance(v, str):
        return v
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "—"
    return f"{v:.4g}"


def report(out_dir: Path, metrics, claim_rows, fmu_check, robust, choices, wall: dict) -> str:
    lines = [
        "# ACAC and FACAC of the dual-motor servo: the paper's figures, measured",
        "",
        "Made by `dmservo paper`; every number below comes from the runs of that command "
        f"(co-simulation of the four SSP systems: {wall['cosim']:.1f} s; studies in-process: {wall['studies']:.1f} s).",
        "Both controllers use the same η = 1.8e-4 and k_i = 85; only k_f = 115 is added for FACAC, as in the paper.",
        "",
        "## Figures",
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
    lines += ["## Metrics", "", "| system | metric | value |", "|---|---|---|"]
    for name, m in metrics.items():
        for k, v in m.items():
            lines.append(f"| {name} | {k} | {_fmt(v)} |")
    lines += ["", "Units: times in s, overshoot in %, angles and errors in rad, u in V.", "",
              "## The paper's claims", "",
              "| claim | metric | ACAC | FACAC | verdict |", "|---|---|---|---|---|"]
    for c in claim_rows:
        lines.append(f"| {c['claim']} | {c['metric']} | {_fmt(c['acac'])} | {_fmt(c['facac'])} | **{c['verdict']}** |")
    if metrics["step_acac"]["rise_time"] == metrics["step_facac"]["rise_time"]:
        lines += ["", "The two step responses coincide: FACAC's feedforward k_f·(θr(k) − θr(k−1)) acts only at the "
                  "sample where the step happens, and there both controllers' commands are at the saturation "
                  f"±u_max (max |u| = {_fmt(metrics['step_acac']['u_max_abs'])} V for ACAC, "
                  f"{_fmt(metrics['step_facac']['u_max_abs'])} V for FACAC); see the u_max table below."]
    lines += ["", "A claim holds when FACAC's number is strictly smaller. Robustness plant variants "
              "(sine RMS error over [1, 10] s, rad):", "", "| plant variant | ACAC | FACAC |", "|---|---|---|"]
    for case, row in robust.items():
        lines.append(f"| {case} | {_fmt(row['acac'])} | {_fmt(row['facac'])} |")
    lines += ["", "## The FMU layer adds nothing", "",
              "The same closed loops, run in-process from the pure plant, controller and scenario modules "
              "(`dmservo/closed_loop.py`, same parameters, same grid, same order), against the co-simulation "
              f"of the FMUs. Tolerance {FMU_LAYER_TOLERANCE:g} rad.", "",
              "| system | max abs θm difference (rad) | within tolerance |", "|---|---|---|"]
    for name, d in fmu_check.items():
        lines.append(f"| {name} | {d:.3g} | {'yes' if d <= FMU_LAYER_TOLERANCE else 'NO'} |")
    lines += ["", "![FMU vs in-process](fig_fmu_vs_inprocess.png)", "",
              "## What the paper leaves open", "",
              "The paper gives no sample period, motor constants, friction levels, bias reading or saturation. "
              "Each table moves one choice (the others at their defaults, in-process runs) and shows the step "
              "settling time (2 %), the step overshoot and the sine RMS error over [1 s, 5 s).", ""]
    for title, rows in choices.items():
        lines += [f"### {title}", "",
                  "| value | ACAC settling (s) | FACAC settling (s) | ACAC overshoot (%) | FACAC overshoot (%) "
                  "| ACAC sine RMS (rad) | FACAC sine RMS (rad) |", "|---|---|---|---|---|---|---|"]
        for r in rows:
            lines.append(f"| {_fmt(r['value'])} | {_fmt(r['acac_settling_time'])} | {_fmt(r['facac_settling_time'])} "
                         f"| {_fmt(r['acac_overshoot'])} | {_fmt(r['facac_overshoot'])} "
                         f"| {_fmt(r['acac_rms_error'])} | {_fmt(r['facac_rms_error'])} |")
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
    metrics = {name: system_metrics(name, run) for name, run in runs.items()}
    t1 = time.perf_counter()
    progress("in-process check of the FMU layer ...")
    fmu_check = in_process_check(runs)
    progress("robustness variants and the open choices (in-process) ...")
    robust = robustness()
    choices = open_choices()
    wall_studies = time.perf_counter() - t1
    claim_rows = claims(metrics, robust)
    written = figures(runs, out_dir)
    summary = {"metrics": metrics, "claims": claim_rows, "fmu_vs_in_process": fmu_check,
               "fmu_layer_tolerance": FMU_LAYER_TOLERANCE, "robustness": robust, "open_choices": choices,
               "wall_time_s": {"cosimulation": wall_cosim, "studies": wall_studies}, "figures": written}
    write_atomic(out_dir / "metrics.json", json.dumps(jsonable(summary), indent=2) + "\n")
    report(out_dir, metrics, claim_rows, fmu_check, robust, choices,
           {"cosim": wall_cosim, "studies": wall_studies})
    for c in claim_rows:
        progress(f"claim '{c['claim']}': {c['verdict']} (ACAC {_fmt(c['acac'])}, FACAC {_fmt(c['facac'])})")
    worst = max(fmu_check.values())
    progress(f"FMU vs in-process: max |Δθm| = {worst:.3g} rad (tolerance {FMU_LAYER_TOLERANCE:g})")
    progress(f"wrote {out_dir / 'report.md'}, {out_dir / 'metrics.json'}, {len(written)} figures, 4 CSVs")
    if worst > FMU_LAYER_TOLERANCE:
        raise RuntimeError(f"the co-simulation and the in-process loop differ by {worst:.3g} rad "
                           f"(> {FMU_LAYER_TOLERANCE:g}): see {out_dir / 'report.md'}")
    return summary
