"""``dmservo paper``: reproduce Figures 4-8 of the paper, measure, and judge its claims.

Runs the paper's four systems in the regime of Assumption 1 (the plant's defaults: the gears
separate and re-engage, ``fmus/plant/README.md``) and the same four in the preloaded regime
(``*_preloaded``: w = 50 N.m per motor, the gears never open) through the FMUs with the
co-simulation master, writes their CSVs, the figures (PNG and SVG), ``metrics.json`` and
``report.md``.  The report opens with a summary (the paper, its four claims, a verdict each) and
then gives the evidence: a claim is judged only where the two controllers acted differently (a
comparison of bit-identical commands is "not decidable here", with the reason), on the paper's
figures and on labelled variants where the feedforward acts, under both readings of (16) and in
both regimes; every run says whether it limit-cycles (``dmservo.studies.metrics.limit_cycle``) and where
and why its error is largest; the stability margin over the unknowns the cycles depend on
(``dmservo.studies.margins``); the estimator guard's activity per system; the robustness variants; the
in-process check that the FMU layer adds nothing; and the open choices.  Nothing in the report is
typed in: every number comes from these runs.
"""
from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Callable

from dmservo.build import ensure_built
from dmservo.fileio import jsonable, write_atomic
from dmservo.studies.metrics import largest_error, system_metrics
from dmservo.studies.paper.claims import CITATION, READINGS, STEP_VARIANTS, claim_summary, claims, is_cycling, percent
from dmservo.studies.paper.figures import figures
from dmservo.studies.paper.report import report
from dmservo.studies.paper.run import (
    FMU_LAYER_TOLERANCE,
    QUICKER_CASES,
    in_process_check,
    margin_study,
    open_choices,
    paper_pairs,
    quicker_response,
    robustness,
    run_systems,
    second_reading_runs,
)
from ssp import catalogue
from ssp.catalogue import REGIMES, SYSTEMS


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
           {"cosim": wall_cosim, "studies": wall_studies, "margins": margin["wall_s"],
                            "figures": wall_figures, "total": wall["total"]})
    for s in summaries:
        progress(f"claim '{s['claim']}': {s['verdict']} ({s['holds']} of {s['decided']} decidable comparisons hold, "
                 f"{s['does not hold']} do not, {s['tie']} tie; {s['of'] - s['decided']} not decidable)")
    for name in SYSTEMS:
        m = metrics[name]
        progress(f"{name}: gear 1 out {percent(m['gear_1_out_share'])} %, gear 2 out {percent(m['gear_2_out_share'])} %, "
                 f"both {percent(m['both_out_share'])} %, limit cycle {'yes' if is_cycling(m) else 'no'}, "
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
