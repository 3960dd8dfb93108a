"""``report.md`` of ``dmservo paper``, section by section, from the runs' numbers."""
from __future__ import annotations

import math
from pathlib import Path

from dmservo.fileio import write_atomic
from dmservo.studies import margins
from dmservo.studies.paper.claims import CITATION, READING_LABELS, READING_TEXT, READINGS, fmt_value, is_cycling, percent
from dmservo.studies.paper.run import FMU_LAYER_TOLERANCE, SENSITIVITY_FACTOR, SENSITIVITY_PERTURBATION, regime_plant, system_name
from dmservo.studies.verdict import DIGITS
from fmus.common.spec import quoted
from fmus.controller.law import AcacParameters
from ssp import catalogue
from ssp.catalogue import REGIME_LABELS, REGIMES, SYSTEMS

#: the law's defaults, quoted in the report
_LAW = AcacParameters()


# ----------------------------------------------------------------------------------------------
# The report
# ----------------------------------------------------------------------------------------------
CONTACT_COLUMNS = (("gear_1_out_share", "gear 1 out of contact (%)", percent),
                   ("gear_2_out_share", "gear 2 out of contact (%)", percent),
                   ("both_out_share", "both out, load free (%)", percent),
                   ("contact_changes_1", "contact changes gear 1", fmt_value),
                   ("contact_changes_2", "contact changes gear 2", fmt_value),
                   ("flank_crossings_1", "gap crossings gear 1", fmt_value),
                   ("flank_crossings_2", "gap crossings gear 2", fmt_value),
                   ("stick_events_1", "stick events motor 1", fmt_value),
                   ("stick_events_2", "stick events motor 2", fmt_value),
                   ("stick_share_1", "motor 1 stuck (%)", percent),
                   ("stick_share_2", "motor 2 stuck (%)", percent))
#: the limit-cycle detector's values, shown in their own table rather than the metrics tables
CYCLE_KEYS = ("limit_cycle", "cycle_period", "cycle_correlation", "cycle_peak_to_peak", "cycle_saturated_share",
              "cycle_reversals", "cycle_reference_reversals", "cycle_window_start")


def _cycle_cell(cycles: bool, period: float | None = None) -> str:
    if not cycles:
        return "no"
    return "**cycles**" + ("" if period is None or math.isnan(period) else f" ({period:.3f} s)")


def _pair_cell(a, f) -> str:
    a, f = fmt_value(a), fmt_value(f)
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
                    va = f"{c['acac_held']} held; {fmt_value(c['acac'])}"
                    vf = f"{c['facac_held']} held; {fmt_value(c['facac'])}"
                else:
                    va, vf = fmt_value(c["acac"]), fmt_value(c["facac"])
                lines.append(f"| {c['claim']} | {c['figure']} | {c['metric']} | {va} | {vf} | **{c['verdict']}** "
                             f"| {c['why']} |")
            lines.append("")
    return lines


def figures_section() -> list[str]:
    """The section "Figures (Assumption 1 regime)"."""
    lines = []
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

    return lines


def runs_section(metrics, largest, estimator) -> list[str]:
    """The section "The runs: metrics, limit cycles, largest errors, the estimator"."""
    lines = []
    lines += ["## The runs: metrics, limit cycles, largest errors, the estimator", "",
              "### Metrics, both regimes side by side", ""]
    for scenario in ("step", "sine"):
        names = [system_name(f"{scenario}_{v}", r) for r in REGIMES for v in ("acac", "facac")]
        keys = [k for k in metrics[names[0]] if k not in {c for c, _, _ in CONTACT_COLUMNS} and k not in CYCLE_KEYS]
        lines += ["| metric | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
        for k in keys:
            lines.append(f"| {k} | " + " | ".join(fmt_value(metrics[n][k]) for n in names) + " |")
        lines.append("| limit cycle | " + " | ".join(_cycle_cell(is_cycling(metrics[n]), metrics[n]["cycle_period"])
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
        lines.append(f"| {name} | {fmt_value(abs(le['e']))} | {le['time']:.3f} | {le['why']} |")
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
        lines.append(f"| {name} | {est['updates']} | {est['unexcited']} | {percent(est['unexcited'] / est['updates'])} % |")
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

    return lines


def limit_cycles_section(metrics) -> list[str]:
    """The section "Limit cycles"."""
    lines = []
    lines += ["## Limit cycles", "",
              "A run ends a phase in a sustained oscillation when, over the last 3 s before the disturbance (from 1 s "
              "on) or the last 3 s of the run, the command sits on its limit in at least 25 % of the samples, the error "
              "swings by at least 0.04 rad peak to peak, and the saturated command reverses from one limit to the other "
              "at least 6 times more often than the reference reverses its direction (README, \"Limit cycles\"; "
              "`dmservo.studies.metrics.limit_cycle`). Its period is the autocorrelation peak of e. Every table of this report "
              "marks such a run **cycles**. The paper systems:", "",
              "| system | limit cycle | period (s) | e peak to peak (rad) | saturated share | command reversals "
              "| reference reversals | window from (s) |", "|---|---|---|---|---|---|---|---|"]
    for name, m in metrics.items():
        lines.append(f"| {name} | {_cycle_cell(is_cycling(m))} | {fmt_value(m['cycle_period']) if is_cycling(m) else '—'} "
                     f"| {fmt_value(m['cycle_peak_to_peak'])} "
                     f"| {percent(m['cycle_saturated_share'])} % | {fmt_value(int(m['cycle_reversals']))} "
                     f"| {fmt_value(int(m['cycle_reference_reversals']))} | {fmt_value(m['cycle_window_start'])} |")
    lines += ["", "![limit cycles](fig_limit_cycles.png)", "",
              "*Two step variants that limit-cycle (bias w × 0.5 and J_m × 1.5) against the nominal step, which "
              "settles: the error and the command from 1.5 to 3 s.*", ""]

    return lines


def quicker_response_section(quicker) -> list[str]:
    """The section "Quicker response"."""
    lines = []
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
            cells += [fmt_value(q[f"{r}_acac_rise_time"]), fmt_value(q[f"{r}_facac_rise_time"]),
                      fmt_value(q[f"{r}_acac_u_max_abs"]), fmt_value(q[f"{r}_facac_u_max_abs"]),
                      f"**cycles** ({', '.join(cyc)})" if cyc else "no", f"**{verdict}**"]
        lines.append(f"| {q['case']} | " + " | ".join(cells) + " |")
    lines += ["", "Settling time (2 %, s) and overshoot (%) of the same runs, Assumption 1 regime:", "",
              "| case | ACAC settling | FACAC settling | ACAC overshoot | FACAC overshoot | limit cycle |",
              "|---|---|---|---|---|---|"]
    for q in quicker:
        cyc = [c.upper() for c in ("acac", "facac") if q[f"alternating_{c}_limit_cycle"]]
        lines.append(f"| {q['case']} | {fmt_value(q['alternating_acac_settling_time'])} "
                     f"| {fmt_value(q['alternating_facac_settling_time'])} | {fmt_value(q['alternating_acac_overshoot'])} "
                     f"| {fmt_value(q['alternating_facac_overshoot'])} | {'**cycles** (' + ', '.join(cyc) + ')' if cyc else 'no'} |")

    return lines


def robustness_section(robust) -> list[str]:
    """The section "Robustness: plant variants"."""
    lines = []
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
            lines.append(f"| {case} | {fmt_value(row['acac_sine_rms'])} | {fmt_value(row['facac_sine_rms'])} | {cyc['sine']} "
                         f"| {fmt_value(row['acac_step_deviation'])} | {fmt_value(row['facac_step_deviation'])} | {cyc['step']} "
                         f"| {fmt_value(row['step_commands_identical'])} "
                         f"| {percent(row['sine_gear_1_out_share'])} / {percent(row['sine_gear_2_out_share'])} | {flag} |")
        lines.append("")

    return lines


def fmu_layer_section(fmu_check) -> list[str]:
    """The section "The FMU layer adds nothing"."""
    lines = []
    lines += ["## The FMU layer adds nothing", "",
              "The same closed loops, run in-process from the pure plant, controller and scenario modules "
              "(`dmservo/studies/closed_loop.py`, same parameters, same grid, same order), against the co-simulation "
              "of the FMUs. At most rounding could differ (both run the same models compiled ahead of time, "
              f"`dmservo/build/aot.py`). Tolerance {FMU_LAYER_TOLERANCE:g} rad, or, where the loop amplifies rounding, "
              f"{SENSITIVITY_FACTOR:g} times what the in-process loop itself makes of a {SENSITIVITY_PERTURBATION:g} "
              "rad change of θm(0) (its sensitivity, measured here).", "",
              "| system | max abs θm difference (rad) | sensitivity to a "
              f"{SENSITIVITY_PERTURBATION:g} rad start (rad) | tolerance (rad) | within tolerance |",
              "|---|---|---|---|---|"]
    for name, d in fmu_check.items():
        lines.append(f"| {name} | {d['difference']:.3g} | {d['sensitivity']:.3g} | {d['tolerance']:.3g} "
                     f"| {'yes' if d['difference'] <= d['tolerance'] else 'NO'} |")
    lines += ["", "![FMU vs in-process](fig_fmu_vs_inprocess.png)", ""]
    return lines


def open_choices_section(choices) -> list[str]:
    """The section "What the paper leaves open"."""
    lines = []
    lines += ["## What the paper leaves open", "",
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
            lines.append(f"| {fmt_value(r['value'])} | {_pair_cell(r['acac_settling_time'], r['facac_settling_time'])} "
                         f"| {_pair_cell(r['acac_overshoot'], r['facac_overshoot'])} "
                         f"| {_pair_cell(r['acac_e_end'], r['facac_e_end'])} "
                         f"| {_pair_cell(r['acac_rms_error'], r['facac_rms_error'])} "
                         f"| {_pair_cell(r['acac_rms_error_after'], r['facac_rms_error_after'])} "
                         f"| {_cycles_of(r)} | {un['step']} / {un['sine']} "
                         f"| {percent(r['facac_sine_gear_1_out_share'])} / {percent(r['facac_sine_gear_2_out_share'])} "
                         f"/ {percent(r['facac_sine_both_out_share'])} |")
        lines.append("")
    lines.append("A cell \"a / b\" is ACAC / FACAC; one number: both agree to the printed digits.")
    return lines


def regimes_section() -> list[str]:
    """The two plant regimes and the gains both controllers share."""
    from fmus.plant.model import REGIMES as PLANT_REGIMES

    return [
        "Two plant regimes (`fmus/plant/README.md`, \"The regime of Assumption 1\"): **Assumption 1** (the "
        "default; systems `step_acac`, ...: a bias of w = "
        f"{regime_plant('alternating')['w']:g} N·m per motor, below what the scenarios pass through the gears, so "
        "the gears leave their flanks in turn) and **preloaded** (systems `*_preloaded`: "
        + ", ".join(f"{k} = {v:g}" for k, v in PLANT_REGIMES["preloaded"].items())
        + "; the bias exceeds every torque of the scenarios and the backlash never opens). Both controllers use the "
        f"same η = {quoted(_LAW.eta)} and k_i = {_LAW.k_i_plus:g}; only k_f = {_LAW.k_f:g} is added for FACAC, as in "
        "the paper.", ""]


def report(out_dir: Path, metrics, claim_rows, summaries, fmu_check, robust, quicker, choices, margin,
           largest, estimator, wall: dict) -> str:
    """``out_dir/report.md``, section by section; returns its text."""
    lines = ["# ACAC and FACAC of the dual-motor servo: the paper's figures, measured", ""]
    lines += summary_section(summaries, wall)
    lines += regimes_section()
    lines += claims_section(claim_rows)
    lines += figures_section()
    lines += runs_section(metrics, largest, estimator)
    lines += limit_cycles_section(metrics)
    lines += stability_section(margin)
    lines += quicker_response_section(quicker)
    lines += robustness_section(robust)
    lines += fmu_layer_section(fmu_check)
    lines += open_choices_section(choices)
    text = "\n".join(lines) + "\n"
    write_atomic(out_dir / "report.md", text)
    return text


def stability_section(margin) -> list[str]:
    lines = ["## The stability margin", "",
             "Where the loops limit-cycle, over the unknowns the cycles depend on: the bias w and the load inertia J_m "
             "(plant) and the command limit u_max (controller), each scaled from its value in a set of free choices, "
             "for ACAC and FACAC; a point cycles when the step or the sine scenario does (`dmservo/studies/margins.py`: "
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
