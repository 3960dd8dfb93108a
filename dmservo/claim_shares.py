"""Per claim of the paper, the share of sampled plants on which it holds, from a sweep table.

A ``dmservo sweep`` study that runs an ACAC system of the catalogue and its FACAC twin (the
system of the same scenario and plant regime: ``step_acac`` and ``step_facac``, ...; ``ssp/catalogue.py``) on the same
draws gives, per sample id, one plant seen by both laws.  For each claim that has a per-run
metric (the same metrics as the claims table of ``dmservo paper``, smaller is better) this
counts the plants where FACAC's number is smaller (the claim holds), equal to the printed
digits (a tie) or larger, over the samples where both runs are ``ok``.  "Better robustness" is
a property of the whole set of plants: it compares the worst sine RMS error (and the worst step
deviation) over the sampled plants.

    python -m dmservo.claim_shares results/sweep.parquet

reads only the parquet table (not the sweep's internals) and prints a markdown table.
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path

from dmservo_ssp.catalogue import SYSTEMS

from .paper import DIGITS, _sine_rms_1_10, _verdict

#: (claim, scenario, metric column, description); the value is |column| for signed errors
CLAIMS = (
    ("quicker response", "step", "rise_time", "rise time 10-90 % (s)"),
    ("quicker response", "sine", "max_error_first_second", "max abs e over the first second (rad)"),
    ("higher steady accuracy", "step", "steady_state_error", "abs mean error over the 0.5 s before the disturbance (rad)"),
    ("higher steady accuracy", "sine", "rms_error_before", "RMS error over [1 s, 5 s) (rad)"),
    ("stronger anti-interference", "step", "disturbance_deviation", "max abs e after the 5 N.m step (rad)"),
    ("stronger anti-interference", "sine", "max_error_disturbance_second",
     "max abs e in the second after the 8 N.m step (rad)"),
)
#: the robustness claim: worst value over the plants of a metric
ROBUSTNESS = (("step", "disturbance_deviation", "worst max abs e after the disturbance (rad)"),
              ("sine", "rms_1_10", "worst RMS error over [1 s, 10 s] (rad)"))


def _rows(path: Path) -> list[dict]:
    import pyarrow.parquet as pq

    return pq.read_table(path).to_pylist()


def twins() -> dict[str, str]:
    """{ACAC system: its FACAC twin} of the catalogue: the same scenario in the same plant regime."""
    facac = {(s.scenario, s.regime): s.name for s in SYSTEMS.values() if s.controller == "facac"}
    return {s.name: facac[s.scenario, s.regime] for s in SYSTEMS.values()
            if s.controller == "acac" and (s.scenario, s.regime) in facac}


def _pairs(rows: list[dict]) -> dict[str, dict[int, tuple[dict, dict]]]:
    """{ACAC system: {sample_id: (ACAC row, FACAC row)}} for the samples both ran ok."""
    by = {(r["system"], r["sample_id"]): r for r in rows}
    pairs = twins()
    out: dict[str, dict[int, tuple[dict, dict]]] = {}
    for (system, sid), row in by.items():
        if system not in pairs:
            continue
        twin = by.get((pairs[system], sid))
        if twin is not None and row["status"] == "ok" and twin["status"] == "ok":
            out.setdefault(system, {})[sid] = (row, twin)
    return out


def _value(row: dict, column: str) -> float:
    if column == "rms_1_10":  # as the claims table of dmservo paper, from the [1, 5) and [5, 10] windows
        a, b = _value(row, "rms_error_before"), _value(row, "rms_error_after")
        return math.nan if math.isnan(a) or math.isnan(b) else _sine_rms_1_10(row)
    v = row.get(column)
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return math.nan
    return abs(v) if column == "steady_state_error" else v


def claim_shares(path: Path | str) -> list[dict]:
    """One row per (ACAC system, claim): plants, and how many times the claim holds / ties / fails."""
    out = []
    pairs = twins()
    for system, samples in sorted(_pairs(_rows(Path(path))).items()):
        scenario = SYSTEMS[system].scenario
        for claim, scen, column, what in CLAIMS:
            if scen != scenario:
                continue
            counts = {"holds": 0, "tie": 0, "does not hold": 0}
            for a, f in samples.values():
                counts[_verdict(_value(f, column), _value(a, column))] += 1
            n = len(samples)
            out.append({"systems": f"{system} / {pairs[system]}", "claim": claim,
                        "metric": what, "plants": n, **counts, "share_holds": counts["holds"] / n if n else math.nan})
        for scen, column, what in ROBUSTNESS:
            if scen != scenario:
                continue
            worst_a = max((_value(a, column) for a, _ in samples.values()), default=math.nan)
            worst_f = max((_value(f, column) for _, f in samples.values()), default=math.nan)
            out.append({"systems": f"{system} / {pairs[system]}", "claim": "better robustness",
                        "metric": what, "plants": len(samples), "acac": worst_a, "facac": worst_f,
                        "verdict": _verdict(worst_f, worst_a)})
    return out


def markdown(rows: list[dict]) -> str:
    lines = ["| systems | claim | metric | plants | holds | tie | does not hold | share holding |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if r["claim"] == "better robustness":
            lines.append(f"| {r['systems']} | {r['claim']} | {r['metric']} | {r['plants']} | "
                         f"ACAC {r['acac']:.{DIGITS}g}, FACAC {r['facac']:.{DIGITS}g} | | | **{r['verdict']}** |")
        else:
            lines.append(f"| {r['systems']} | {r['claim']} | {r['metric']} | {r['plants']} | {r['holds']} | {r['tie']} "
                         f"| {r['does not hold']} | {100 * r['share_holds']:.0f} % |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m dmservo.claim_shares", description=__doc__,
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
