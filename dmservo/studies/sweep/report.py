"""The report of a study: the summary per system (success rate, runs that limit-cycle, median and
95th percentile of each metric over the ok runs), its plain-text tables (with the paired
comparison of ACAC and FACAC, ``dmservo.studies.claim_shares``, where the study has both), and box plots
comparing the systems."""
from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

import numpy as np

from dmservo.fileio import atomic_output
from dmservo.studies.metrics import UNITS
from dmservo.studies.sweep.spec import StudySpec
from dmservo.studies.sweep.systems import OK, STATUSES

#: the metrics shown in the plots, when the systems have them (first the tracking, then the step ones)
PLOT_METRICS = ("rms_error_before", "rms_error_after", "max_error_disturbance_second",
                "settling_time", "overshoot", "disturbance_deviation")


def summarize(table, metrics: dict[str, Sequence[str]]) -> dict:
    """Per system of ``metrics`` ({system: its metric columns}): runs, counts per status, success
    rate, the commonest reasons of the runs not ok, and per metric the number of finite values,
    the median and the 95th percentile over the ok runs."""
    # column by column as numpy arrays (a table of a million rows as Python objects would take GBs)
    system = _strings(table, "system")
    status = _strings(table, "status")
    reason = _strings(table, "reason")
    out = {"systems": {}}
    for name, names in metrics.items():
        mine = system == name
        counts = {s: int(np.count_nonzero(mine & (status == s))) for s in STATUSES}
        runs = int(np.count_nonzero(mine))
        why, n = np.unique(reason[mine & (status != OK)].astype(str), return_counts=True)
        reasons = {str(w): int(k) for w, k in sorted(zip(why, n), key=lambda wk: -wk[1])[:5]}
        ok = mine & (status == OK)
        per_metric = {}
        for m in names:
            values = _floats(table, m)[ok]
            values = values[np.isfinite(values)]
            per_metric[m] = {"n": int(len(values)),
                             "median": float(np.median(values)) if len(values) else math.nan,
                             "p95": float(np.percentile(values, 95)) if len(values) else math.nan}
        cycling = _floats(table, "limit_cycle")[ok] == 1.0  # dmservo.studies.metrics.limit_cycle
        out["systems"][name] = {
            "runs": runs, **counts, "success_rate": counts[OK] / runs if runs else math.nan,
            "limit_cycles": int(np.count_nonzero(cycling)), "reasons": reasons, "metrics": per_metric,
        }
    return out


def _strings(table, name: str) -> np.ndarray:
    """A string column as a numpy object array (None where null)."""
    return np.array(table.column(name).to_pylist(), dtype=object)


def _floats(table, name: str) -> np.ndarray:
    """A float column as a numpy array, nan where null (or where the table has no such column)."""
    if name not in table.column_names:
        return np.full(table.num_rows, math.nan)
    return np.asarray(table.column(name).to_numpy(zero_copy_only=False), dtype=float)


def _g(x: float) -> str:
    return "nan" if x is None or not math.isfinite(x) else f"{x:.4g}"


def format_summary(summary: dict) -> str:
    """The summary as the plain-text tables ``dmservo sweep`` prints."""
    lines = []
    runs = summary.get("runs_this_time")
    if runs is not None:
        wall = summary.get("wall_time_s", math.nan)
        lines.append(f"ran {runs} run{'s' if runs != 1 else ''} in {wall:.1f} s on {summary.get('workers', 0)} worker"
                     f"{'s' if summary.get('workers', 0) != 1 else ''}"
                     + (f" ({runs / wall:.2f} runs/s overall)" if runs and wall > 0 else "")
                     + (f"; {summary['skipped']} taken from the earlier run" if summary.get("skipped") else ""))
    lines += ["", f"{'system':<14}{'runs':>6}{'ok':>6}{'failed':>8}{'diverged':>10}{'success':>10}"
              f"{'limit cycle':>13}"]
    for name, s in summary["systems"].items():
        lines.append(f"{name:<14}{s['runs']:>6}{s['ok']:>6}{s['failed']:>8}{s['diverged']:>10}"
                     f"{100 * s['success_rate']:>9.1f}%{s.get('limit_cycles', 0):>13}")
    for name, s in summary["systems"].items():
        for reason, n in s["reasons"].items():
            lines.append(f"  {name}: {n} x {reason}")
    names = list(summary["systems"])
    metrics: list[str] = []
    for v in summary["systems"].values():
        # the limit-cycle detector's own columns are in the table and the JSON; here its count only
        metrics += [m for m in v["metrics"] if m not in metrics and m != "limit_cycle" and not m.startswith("cycle_")]
    head = f"{'metric, ok runs':<36}" + "".join(f"{n + ' median':>20}{'p95':>10}" for n in names)
    lines += ["", head]
    for m in metrics:
        cells = []
        for n in names:
            v = summary["systems"][n]["metrics"].get(m)
            cells.append(f"{'-':>20}{'-':>10}" if v is None else f"{_g(v['median']):>20}{_g(v['p95']):>10}")
        lines.append(f"{m + ' (' + UNITS.get(m, '') + ')':<36}" + "".join(cells))
    if summary.get("paired"):
        from dmservo.studies.claim_shares import format_paired

        lines.append(format_paired(summary["paired"]))
    return "\n".join(lines)


def study_title(spec: StudySpec) -> str:
    """The plots' title: the samples, the seed, what is varied and the grid."""
    varied = ", ".join(f"{v.name} ~ {v.distribution.text()}" for v in spec.vary)
    grid = ", ".join(f"{g.name} in {{{','.join(map(str, g.values))}}}" for g in spec.grid)
    return f"{spec.samples} samples, seed {spec.seed}" + (f"; {varied}" if varied else "") + (f"; {grid}" if grid else "")


def plot_study(table, systems: Sequence[str], path: Path | str, metrics: Sequence[str] = PLOT_METRICS,
               title: str = "") -> Path | None:
    """Box plots (with the runs as dots) of ``metrics`` per system, ok runs only; one panel per
    metric that has data.  PNG; returns the path, or None when no metric has data."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    system = _strings(table, "system")
    ok = _strings(table, "status") == OK
    panels = []
    for m in metrics:
        if m not in table.column_names:
            continue
        column = _floats(table, m)
        data = {}
        for name in systems:
            v = column[ok & (system == name)]
            v = v[np.isfinite(v)]
            if len(v):
                data[name] = v
        if data:
            panels.append((m, data))
    if not panels:
        return None
    n = len(panels)
    ncols = min(n, 3)
    nrows = math.ceil(n / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(3.6 * ncols, 3.3 * nrows + 0.4), squeeze=False,
                             layout="constrained")
    rng = np.random.default_rng(0)  # jitter of the dots only
    for ax, (m, data) in zip(axes.flat, panels):
        names = list(data)
        ax.boxplot([data[k] for k in names], showfliers=False, widths=0.5)
        ax.set_xticks(range(1, len(names) + 1), [f"{k}\n(n = {len(data[k])})" for k in names], fontsize=8)
        for j, k in enumerate(names, 1):
            ax.plot(j + rng.uniform(-0.15, 0.15, len(data[k])), data[k], ".", ms=3, alpha=0.45, color=f"C{j - 1}")
        ax.set_title(f"{m} ({UNITS.get(m, '')})", fontsize=9)
        ax.grid(alpha=0.3, axis="y")
    for ax in list(axes.flat)[n:]:
        ax.set_visible(False)
    if title:
        import textwrap

        fig.suptitle(textwrap.fill(title, width=62 * ncols), fontsize=8)
    path = Path(path)
    try:
        with atomic_output(path, "plot file") as f:
            fig.savefig(f, dpi=100, format="png")  # PNG whatever the name says
    finally:
        plt.close(fig)
    return path

