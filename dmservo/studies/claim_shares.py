"""ACAC against FACAC plant by plant, from a sweep table: per claim and per metric, on how many of
the sampled plants FACAC is better.

A ``dmservo sweep`` study that runs an ACAC system of the catalogue and its FACAC twin (the
system of the same scenario and plant regime: ``step_acac`` and ``step_facac``, ...;
``ssp/catalogue.py``) on the same draws gives, per sample id, one plant seen by both laws.  A
plant is compared when both runs are ``ok``; of those, a plant where either run limit-cycles
(its ``limit_cycle`` column, ``dmservo.studies.metrics.limit_cycle``) is counted apart, as is a plant
whose two runs are identical in every metric (the two laws acted alike there, as on the paper's
step: nothing to decide).  On the others each metric (smaller is better) gives FACAC better,
worse, or a tie (equal to the printed digits).  "Better robustness" is a property of the whole
set of plants: the plants each law holds without a limit cycle, then the worst sine RMS error
(and the worst step deviation) over the plants where neither cycles.

    dmservo claim-shares results/sweep.parquet

reads only the parquet table (not the sweep's internals) and prints a markdown table per claim;
``dmservo sweep`` prints :func:`format_paired` and draws :func:`plot_paired` for every study
with such a pair.
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Sequence

import numpy as np

from dmservo.studies.metrics import UNITS
from dmservo.studies.verdict import DIGITS
from dmservo.studies.verdict import verdict as _verdict
from ssp.catalogue import SYSTEMS

#: (claim, scenario, metric column, description); the value is |column| for signed errors
CLAIMS = (
    ("quicker response", "step", "rise_time", "rise time 10-90 % (s)"),
    ("quicker response", "sine", "max_error_startup", "max abs e from the end of the start-up saturation to 1 s (rad)"),
    ("higher steady accuracy", "step", "steady_state_error", "abs mean error over the 0.5 s before the disturbance (rad)"),
    ("higher steady accuracy", "sine", "rms_error_before", "RMS error over [1 s, 5 s) (rad)"),
    ("stronger anti-interference", "step", "disturbance_deviation", "max abs e after the 5 N.m step (rad)"),
    ("stronger anti-interference", "sine", "max_error_disturbance_second",
     "max abs e in the second after the 8 N.m step (rad)"),
)
#: the robustness claim: worst value over the plants of a metric
ROBUSTNESS = (("step", "disturbance_deviation", "worst max abs e after the disturbance (rad)"),
              ("sine", "rms_1_10", "worst RMS error over [1 s, 10 s] (rad)"))
#: metric columns that describe the limit-cycle detector, not performance: not compared
DETECTOR_COLUMNS = ("limit_cycle", "cycle_period", "cycle_correlation", "cycle_peak_to_peak", "cycle_saturated_share",
                    "cycle_reversals", "cycle_reference_reversals", "cycle_window_start")
#: the metrics of the paired scatter plot, when the table has them
PAIRED_PLOT = ("max_error_startup", "rms_error_before", "rms_error_after", "max_error_disturbance_second",
               "disturbance_deviation", "settling_time")
COUNTS = ("better", "worse", "tie")


def twins() -> dict[str, str]:
    """{ACAC system: its FACAC twin} of the catalogue: the same scenario in the same plant regime."""
    facac = {(s.scenario, s.regime): s.name for s in SYSTEMS.values() if s.controller == "facac"}
    return {s.name: facac[s.scenario, s.regime] for s in SYSTEMS.values()
            if s.controller == "acac" and (s.scenario, s.regime) in facac}


# -- the table as numpy columns (a study of a million rows is never made into Python dicts) --------
def _columns(table) -> dict[str, np.ndarray]:
    out = {}
    for name in table.column_names:
        col = table.column(name)
        if name in ("system", "status"):
            out[name] = np.array(col.to_pylist(), dtype=object)
        elif name == "sample_id":
            out[name] = np.asarray(col.to_numpy(zero_copy_only=False), dtype=np.int64)
        else:
            try:
                out[name] = np.asarray(col.to_numpy(zero_copy_only=False), dtype=float)
            except (TypeError, ValueError):
                continue  # strings (the reason) and other non-numbers
    return out


def _value(cols: dict[str, np.ndarray], column: str, idx: np.ndarray) -> np.ndarray:
    """The values of a metric at rows ``idx``: |x| for the signed steady-state error, the RMS
    over [1, 10] s from its two windows for ``rms_1_10``, nan where the table has no such column."""
    if column == "rms_1_10":
        a, b = _value(cols, "rms_error_before", idx), _value(cols, "rms_error_after", idx)
        return np.sqrt((a ** 2 * 4 + b ** 2 * 5) / 9)
    if column not in cols:
        return np.full(len(idx), math.nan)
    v = cols[column][idx]
    return np.abs(v) if column == "steady_state_error" else v


def pairs(cols: dict[str, np.ndarray]) -> list[dict]:
    """Per ACAC/FACAC pair of systems in the table: the sample ids both ran ok, the row indices of
    each, which plants limit-cycle with either law, and which are identical in every metric."""
    if not {"system", "sample_id", "status"} <= set(cols):
        return []
    present = set(cols["system"].tolist())
    # the performance metrics (dmservo.studies.metrics), not the parameters, the detector or the run's bookkeeping
    metrics = [c for c in cols if c in UNITS and c not in DETECTOR_COLUMNS]
    out = []
    for acac, facac in twins().items():
        if acac not in present or facac not in present:
            continue
        ok = cols["status"] == "ok"
        ia = np.nonzero((cols["system"] == acac) & ok)[0]
        iF = np.nonzero((cols["system"] == facac) & ok)[0]
        ids, pa, pf = np.intersect1d(cols["sample_id"][ia], cols["sample_id"][iF], return_indices=True)
        if len(ids) == 0:
            continue
        ia, iF = ia[pa], iF[pf]
        cyc = {k: (cols["limit_cycle"][i] == 1.0) if "limit_cycle" in cols else np.zeros(len(i), bool)
               for k, i in (("acac", ia), ("facac", iF))}
        same = np.ones(len(ids), bool)
        for m in metrics:
            a, f = cols[m][ia], cols[m][iF]
            same &= (a == f) | (np.isnan(a) & np.isnan(f))
        present_metrics = [m for m in metrics if np.any(np.isfinite(cols[m][ia])) or np.any(np.isfinite(cols[m][iF]))]
        out.append({"acac": acac, "facac": facac, "ids": ids, "ia": ia, "if": iF, "cycles_acac": cyc["acac"],
                    "cycles_facac": cyc["facac"], "identical": same, "scenario": SYSTEMS[acac].scenario,
                    "metrics": present_metrics})
    return out


def _compare(a: np.ndarray, f: np.ndarray) -> dict[str, int]:
    """How many entries FACAC's ``f`` is smaller (better), larger, or equal at the printed digits."""
    out = dict.fromkeys(COUNTS, 0)
    for x, y in zip(a.tolist(), f.tolist()):
        v = _verdict(y, x)
        out[{"holds": "better", "does not hold": "worse", "tie": "tie"}[v]] += 1
    return out


def paired_metrics(table, metrics: Sequence[str] | None = None) -> list[dict]:
    """Per pair and metric: the plants both ran ok, those where either cycles (left out), those
    whose runs are identical (left out), and on the rest FACAC better / worse / tie."""
    cols = _columns(table)
    out = []
    for p in pairs(cols):
        fair = ~(p["cycles_acac"] | p["cycles_facac"] | p["identical"])
        for m in (metrics or p["metrics"]):
            a, f = _value(cols, m, p["ia"])[fair], _value(cols, m, p["if"])[fair]
            both = ~(np.isnan(a) & np.isnan(f))
            out.append({"systems": f"{p['acac']} / {p['facac']}", "metric": m, "plants": len(p["ids"]),
                        "cycling": int(np.count_nonzero(p["cycles_acac"] | p["cycles_facac"])),
                        "cycling_acac": int(np.count_nonzero(p["cycles_acac"])),
                        "cycling_facac": int(np.count_nonzero(p["cycles_facac"])),
                        "identical": int(np.count_nonzero(p["identical"] & ~(p["cycles_acac"] | p["cycles_facac"]))),
                        "compared": int(np.count_nonzero(both)), **_compare(a[both], f[both])})
    return out


def format_paired(rows: list[dict]) -> str:
    """The plain-text table ``dmservo sweep`` prints: per pair and metric, FACAC better on N of M plants."""
    if not rows:
        return ""
    lines = ["", "ACAC against FACAC on the same plants (compared: both ok, neither limit-cycles, the runs not identical)",
             f"{'systems':<26}{'metric':<34}{'plants':>7}{'cycling':>9}{'identical':>10}  FACAC better"]
    for r in rows:
        lines.append(f"{r['systems']:<26}{r['metric'] + ' (' + UNITS.get(r['metric'], '') + ')':<34}{r['plants']:>7}"
                     f"{r['cycling']:>9}{r['identical']:>10}  on {r['better']} of {r['compared']} "
                     f"(worse {r['worse']}, tie {r['tie']})")
    return "\n".join(lines)


def plot_paired(table, path: Path | str, metrics: Sequence[str] = PAIRED_PLOT, title: str = "") -> Path | None:
    """Paired scatter plots: per pair and metric, ACAC's value (x) against FACAC's (y) on each plant,
    the diagonal, plants where either law limit-cycles in red crosses.  PNG; None when no pair."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dmservo.fileio import atomic_output

    cols = _columns(table)
    panels = []
    for p in pairs(cols):
        for m in metrics:
            if m in cols:
                a, f = _value(cols, m, p["ia"]), _value(cols, m, p["if"])
                if np.any(np.isfinite(a) & np.isfinite(f)):
                    panels.append((p, m, a, f))
    if not panels:
        return None
    ncols = min(len(panels), 3)
    nrows = math.ceil(len(panels) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(3.6 * ncols, 3.4 * nrows + 0.4), squeeze=False,
                             layout="constrained")
    for ax, (p, m, a, f) in zip(axes.flat, panels):
        cyc = p["cycles_acac"] | p["cycles_facac"]
        fin = np.isfinite(a) & np.isfinite(f)
        ax.plot(a[fin & ~cyc], f[fin & ~cyc], ".", ms=4, alpha=0.6, label="plant")
        if np.any(fin & cyc):
            ax.plot(a[fin & cyc], f[fin & cyc], "x", color="C3", ms=5, label="limit cycle (either law)")
        lo, hi = float(np.min([a[fin].min(), f[fin].min()])), float(np.max([a[fin].max(), f[fin].max()]))
        ax.plot([lo, hi], [lo, hi], "k--", lw=0.8, label="FACAC = ACAC")
        fair = fin & ~cyc & ~p["identical"]
        better = int(np.count_nonzero(f[fair] < a[fair]))
        ax.set_title(f"{p['acac'].replace('_acac', '')}: {m} ({UNITS.get(m, '')})\nFACAC below the diagonal on "
                     f"{better} of {int(np.count_nonzero(fair))}", fontsize=8)
        ax.set_xlabel("ACAC", fontsize=8)
        ax.set_ylabel("FACAC", fontsize=8)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6)
    for ax in list(axes.flat)[len(panels):]:
        ax.set_visible(False)
    if title:
        import textwrap

        fig.suptitle(textwrap.fill(title, width=62 * ncols), fontsize=8)
    path = Path(path)
    try:
        with atomic_output(path, "paired plot file") as fh:
            fig.savefig(fh, dpi=100, format="png")
    finally:
        plt.close(fig)
    return path


def claim_shares(path: Path | str) -> list[dict]:
    """One row per (ACAC system, claim): plants, how many cycle or are identical (left out), and on
    the others how many times the claim holds / ties / fails; robustness: per law the plants held
    without a limit cycle, and the worst value over the plants where neither cycles."""
    import pyarrow.parquet as pq

    cols = _columns(pq.read_table(path))
    out = []
    for p in pairs(cols):
        cyc = p["cycles_acac"] | p["cycles_facac"]
        fair = ~(cyc | p["identical"])
        systems = f"{p['acac']} / {p['facac']}"
        for claim, scen, column, what in CLAIMS:
            if scen != p["scenario"]:
                continue
            c = _compare(_value(cols, column, p["ia"])[fair], _value(cols, column, p["if"])[fair])
            n = int(np.count_nonzero(fair))
            out.append({"systems": systems, "claim": claim, "metric": what, "plants": len(p["ids"]),
                        "cycling": int(np.count_nonzero(cyc)), "identical": int(np.count_nonzero(p["identical"] & ~cyc)),
                        "holds": c["better"], "tie": c["tie"], "does not hold": c["worse"],
                        "share_holds": c["better"] / n if n else math.nan})
        for scen, column, what in ROBUSTNESS:
            if scen != p["scenario"]:
                continue
            held = {k: int(np.count_nonzero(~p[f"cycles_{k}"])) for k in ("acac", "facac")}
            common = ~cyc
            worst = {k: float(np.nanmax(_value(cols, column, p["i" + ("a" if k == "acac" else "f")])[common]))
                     if np.any(common) else math.nan for k in ("acac", "facac")}
            if held["facac"] != held["acac"]:
                verdict = "holds" if held["facac"] > held["acac"] else "does not hold"
            elif np.all(p["identical"]):
                verdict = "not decidable here"
            else:
                verdict = _verdict(worst["facac"], worst["acac"])
            out.append({"systems": systems, "claim": "better robustness", "metric": what, "plants": len(p["ids"]),
                        "acac_held": held["acac"], "facac_held": held["facac"], "acac": worst["acac"],
                        "facac": worst["facac"], "verdict": verdict})
    return out


def markdown(rows: list[dict]) -> str:
    lines = ["| systems | claim | metric | plants | limit cycle (left out) | identical runs (left out) | FACAC better "
             "(holds) | tie | does not hold | share holding |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if r["claim"] == "better robustness":
            lines.append(f"| {r['systems']} | {r['claim']} | {r['metric']} | {r['plants']} | held without a cycle: "
                         f"ACAC {r['acac_held']}, FACAC {r['facac_held']} | | worst where neither cycles: ACAC "
                         f"{r['acac']:.{DIGITS}g}, FACAC {r['facac']:.{DIGITS}g} | | | **{r['verdict']}** |")
        else:
            share = "—" if math.isnan(r["share_holds"]) else f"{100 * r['share_holds']:.0f} %"
            lines.append(f"| {r['systems']} | {r['claim']} | {r['metric']} | {r['plants']} | {r['cycling']} "
                         f"| {r['identical']} | {r['holds']} | {r['tie']} | {r['does not hold']} | {share} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="dmservo claim-shares", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("table", help="the parquet table of a dmservo sweep with ACAC and FACAC systems")
    args = ap.parse_args(argv)
    rows = claim_shares(args.table)
    if not rows:
        print(f"{args.table}: no ACAC/FACAC pair of systems with ok runs on the same samples")
        return 1
    print(markdown(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
