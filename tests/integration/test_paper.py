"""`dmservo paper` end to end: it writes every artefact, with the numbers from its runs.

The checks are against numbers the test finds itself: metrics recomputed from the CSVs the job
wrote, verdicts checked by a rule of their own, the report's tables read back and compared with
``metrics.json``.
"""
from __future__ import annotations

import csv
import json
import math
import re
import struct
import subprocess
import sys

import numpy as np
import pytest
from lxml import etree

from ssp.catalogue import REGIME_LABELS, REGIMES, SYSTEMS, variant

pytestmark = [pytest.mark.integration, pytest.mark.slow]

FIGURES = ([f"fig{n}{r}" for r in ("", "_preloaded") for n in range(4, 9)]
           + ["fig_step_variants", "fig_limit_cycles", "fig_margin", "fig_contact", "fig_fmu_vs_inprocess"])
#: the metric of each claim on the paper's figures (smaller is better): (scenario, metric, taken as |x|);
#: the sine's start-up metric is read after the saturation, so it is checked apart
CLAIM_METRICS = {
    ("quicker response", "step"): ("rise_time", False),
    ("higher steady accuracy", "step"): ("steady_state_error", True),
    ("higher steady accuracy", "sine"): ("rms_error_before", False),
    ("stronger anti-interference", "step"): ("disturbance_deviation", False),
    ("stronger anti-interference", "sine"): ("max_error_disturbance_second", False),
}
#: better robustness: the worst over the plant variants of the robustness table's column
ROBUSTNESS_COLUMNS = {"step": "step_deviation", "sine": "sine_rms"}
FIGURE_SCENARIO = {"Fig. 4 (unit step)": "step", "Figs. 5-8 (sine)": "sine"}


@pytest.fixture(scope="module")
def paper_dir(built_fmus, tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    build_dir = next(iter(built_fmus.values())).parent.parent
    r = subprocess.run([sys.executable, "-m", "dmservo.cli", "paper", "--out-dir", str(out),
                        "--build-dir", str(build_dir)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    for i, name in enumerate(SYSTEMS, 1):  # progress per system, in the catalogue's order
        assert f"[{i}/{len(SYSTEMS)}] {name}: " in r.stdout, r.stdout
    return out


@pytest.fixture(scope="module")
def summary(paper_dir):
    return json.loads((paper_dir / "metrics.json").read_text())


@pytest.fixture(scope="module")
def report(paper_dir):
    return (paper_dir / "report.md").read_text()


def read_csv(path) -> dict[str, np.ndarray]:
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    values = np.array(rows[1:], dtype=float)
    return {name: values[:, i] for i, name in enumerate(rows[0])}


def _number(v) -> float:
    return math.inf if v is None or (isinstance(v, float) and math.isnan(v)) else float(v)


# -- the artefacts ---------------------------------------------------------------------------------
def test_each_csv_is_the_whole_run_of_its_system(paper_dir, ssp_outputs):
    for name, s in SYSTEMS.items():
        d = read_csv(paper_dir / f"{name}.csv")
        assert list(d) == ["time", *ssp_outputs[name]], name  # every output connector, in the SSD's order
        n = round(s.stop_time / s.base_step)
        np.testing.assert_allclose(d["time"], np.arange(n + 1) * s.base_step, rtol=0, atol=1e-12)


@pytest.fixture(scope="module")
def ssp_outputs(built_fmus) -> dict[str, list[str]]:
    from orchestrator.archive import unpacked_ssp
    from orchestrator.structure import read_system_structure

    ssp_dir = next(iter(built_fmus.values())).parent.parent / "ssp"
    out = {}
    for name in SYSTEMS:
        with unpacked_ssp(ssp_dir / f"{name}.ssp") as ssd:
            structure, _ = read_system_structure(ssd)
        out[name] = [f"{c.name}.{k.name}" for c in structure.components for k in c.connectors.values()
                     if k.kind == "output"]
    return out


def test_every_figure_is_an_image(paper_dir, summary):
    assert sorted(summary["figures"]) == sorted(FIGURES)
    for stem in FIGURES:
        png = (paper_dir / f"{stem}.png").read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and png[12:16] == b"IHDR", stem
        width, height = struct.unpack(">II", png[16:24])
        assert width > 400 and height > 200, (stem, width, height)  # a figure, not an empty canvas
        svg = etree.parse(str(paper_dir / f"{stem}.svg")).getroot()
        assert etree.QName(svg).localname == "svg"
        assert len(svg.findall(".//{http://www.w3.org/2000/svg}path")) > 10, stem  # it has drawn lines


# -- the numbers -----------------------------------------------------------------------------------
def test_the_metrics_are_those_of_the_written_runs(paper_dir, summary):
    """A few metrics of every system recomputed here from its CSV (the CSV holds the shortest
    round-trip repr of each number, so the values are the run's, bit for bit)."""
    for name, s in SYSTEMS.items():
        m = summary["metrics"][name]
        d = read_csv(paper_dir / f"{name}.csv")
        t, theta_m, u = d["time"], d["plant.theta_m"], d["controller.u"]
        sc = s.parameters["scenario"]
        t_d = sc["disturbance_time"]
        assert m["u_max_abs"] == np.abs(u).max(), name
        if s.scenario == "step":
            level = sc.get("theta_0", 0.0) + sc["step_amplitude"]
            assert m["disturbance_deviation"] == np.abs(theta_m[t >= t_d] - level).max(), name
            tail = (t >= t_d - 0.5) & (t < t_d)
            assert m["steady_state_error"] == pytest.approx(math.fsum(level - theta_m[tail]) / tail.sum(), rel=1e-12)
        else:
            e = theta_m - d["scenario.theta_ref"]
            before = (t >= 1.0) & (t < t_d)
            assert m["rms_error_before"] == pytest.approx(math.sqrt(math.fsum(e[before] ** 2) / before.sum()),
                                                          rel=1e-12), name
            assert m["max_error_first_second"] == np.abs(e[t < t[0] + 1.0]).max(), name
        for gear in (1, 2):
            out = d[f"plant.tau_{gear}"] == 0.0
            assert m[f"gear_{gear}_out_share"] == out.mean(), name
            assert m[f"contact_changes_{gear}"] == np.count_nonzero(out[1:] != out[:-1]), name
    for name, d in summary["fmu_vs_in_process"].items():
        assert d["difference"] <= d["tolerance"], name
        assert d["tolerance"] == max(summary["fmu_layer_tolerance"], 10 * d["sensitivity"]), name


def _allowed_verdicts(acac, facac) -> set[str]:
    """Smaller is better.  The report calls a tie what agrees to 4 significant digits: two numbers
    that print alike differ by less than 1e-3 of the larger; beyond that only the sign counts."""
    a, f = _number(acac), _number(facac)
    if a == f:
        return {"tie"}
    better = "holds" if f < a else "does not hold"
    if math.isinf(a) or math.isinf(f) or abs(a - f) >= 1e-3 * max(abs(a), abs(f)):
        return {better}
    return {"tie", better}


def test_each_claim_compares_the_right_numbers_and_its_verdict_follows_from_them(paper_dir, summary):
    """Every comparison on a paper figure reads the numbers of metrics.json, is "not decidable
    here" exactly where the two CSVs hold bit-identical commands (Fig. 4), and otherwise has the
    verdict its numbers give; nowhere a tie of identical commands."""
    claims = summary["claims"]
    seen = set()
    for c in claims:
        assert c["verdict"] in ("holds", "does not hold", "tie", "not decidable here"), c
        assert c["why"], c
        scenario = FIGURE_SCENARIO.get(c["figure"])
        seen.add((c["claim"], c["figure"], c["regime"], c["reading"]))
        if c["verdict"] != "not decidable here":
            if c["claim"] == "better robustness" and c["acac_held"] != c["facac_held"]:
                # first the variants each law holds without a limit cycle
                assert c["verdict"] == ("holds" if c["facac_held"] > c["acac_held"] else "does not hold"), c
            else:
                assert c["verdict"] in _allowed_verdicts(c["acac"], c["facac"]), c
        if scenario is None:
            continue
        if c["claim"] == "better robustness":
            rows = summary["robustness"][f"{c['regime']}/{c['reading']}"].values()
            col = ROBUSTNESS_COLUMNS[scenario]
            free = [r for r in rows if not r[f"acac_{scenario}_cycles"] and not r[f"facac_{scenario}_cycles"]]
            assert [c["acac"], c["facac"]] == [max(r[f"{ctrl}_{col}"] for r in free) for ctrl in ("acac", "facac")]
            assert c["acac_held"] == sum(not r[f"acac_{scenario}_cycles"] for r in rows)
            continue
        if c["reading"] != "literal" or (c["claim"], scenario) not in CLAIM_METRICS:
            continue
        key, absolute = CLAIM_METRICS[c["claim"], scenario]
        expected = []
        for ctrl in ("acac", "facac"):
            v = summary["metrics"][variant(f"{scenario}_{ctrl}", c["regime"]).name][key]
            expected.append(abs(v) if absolute else v)
        assert [c["acac"], c["facac"]] == expected, c
        a, f = (read_csv(paper_dir / f"{variant(f'{scenario}_{ctrl}', c['regime']).name}.csv")["controller.u"]
                for ctrl in ("acac", "facac"))
        if np.array_equal(a, f):
            assert c["verdict"] == "not decidable here" and "bit-identical" in c["why"], c
    claim_names = {k[0] for k in CLAIM_METRICS} | {"better robustness"}
    for regime in REGIMES:
        for reading in ("literal", "reset"):
            for claim in claim_names:
                for figure in FIGURE_SCENARIO:
                    assert (claim, figure, regime, reading) in seen
    # the feedforward acts on the variants: somewhere each claim but robustness is decided on a step
    for claim in claim_names - {"better robustness"}:
        assert any(c["claim"] == claim and c["figure"] not in FIGURE_SCENARIO and c["verdict"] != "not decidable here"
                   for c in claims), claim


def test_the_sine_start_up_is_read_after_the_saturation(paper_dir, summary):
    for regime in REGIMES:
        row = next(c for c in summary["claims"] if c["claim"] == "quicker response" and c["regime"] == regime
                   and c["reading"] == "literal" and c["figure"] == "Figs. 5-8 (sine)")
        t_from = float(re.search(r"saturation \(([0-9.]+) s\)", row["metric"]).group(1))
        assert t_from > 0.0
        for ctrl in ("acac", "facac"):
            d = read_csv(paper_dir / f"{variant(f'sine_{ctrl}', regime).name}.csv")
            t = d["time"]
            w = (t >= t_from - 0.005) & (t < 1.0)
            e = np.abs(d["plant.theta_m"] - d["scenario.theta_ref"])
            assert row[ctrl] <= e[w].max() + 1e-12 and not d["controller.saturated"][(t >= t_from + 0.005) & (t < t_from + 0.01)].all()


def test_limit_cycles_are_marked_and_kept_out_of_the_robustness_error(summary, report):
    rb = summary["robustness"]["alternating/literal"]
    for case, period in (("bias w x 0.5", 0.28), ("J_m x 1.5", 0.20)):
        row = rb[case]
        assert row["acac_step_cycles"] and row["facac_step_cycles"], case
        assert row["acac_step_cycle_period"] == pytest.approx(period, abs=0.02)
        assert re.search(rf"\| {re.escape(case)} \|.*\*\*cycles\*\*", report), case
    assert not rb["nominal"]["acac_step_cycles"] and not rb["nominal"]["facac_sine_cycles"]
    for name, m in summary["metrics"].items():
        assert m["limit_cycle"] == 0.0, name  # the paper's systems themselves settle and track
    for title, rows in summary["open_choices"].items():
        if title == "saturation u_max (V)":
            assert "step" in next(r for r in rows if r["value"] == 100.0)["acac_cycles"]


def test_the_estimator_guard_acts_on_the_steps_at_rest_and_never_in_the_sines(summary, report):
    for name, est in summary["estimator_guard"].items():
        if SYSTEMS[name].scenario == "sine":
            assert est["unexcited"] == 0, name
        else:
            assert est["unexcited"] > 0.5 * est["updates"], name
        assert re.search(rf"\| {name} \| {est['updates']} \| {est['unexcited']} \|", report), name
    titles = set(summary["open_choices"])
    assert {"estimator (RLS covariance guard)", "reading of the reset rule of the logical integral (16)"} <= titles
    assert any(t.startswith("forgetting factor λ") for t in titles)


def test_the_margin_map_states_the_nominal_distance_per_unknown_and_controller(summary, report):
    sets = summary["margins"]["sets"]
    for key in ("defaults", "alternative"):
        rows = sets[key]["distances"]
        assert {(r["controller"], r["unknown"], r["direction"]) for r in rows} == {
            (c, u, d) for c in ("acac", "facac") for u in ("w", "J_m", "u_max") for d in ("down", "up")}
        for r in rows:
            assert r["nominal_cycles"] == []
            if r["factor"] is not None:
                assert r["within_wanted"] == (r["distance"] < 0.30)
    near = [r for r in sets["defaults"]["distances"] if r["within_wanted"]]
    assert near and "within 30 % of the boundary" in report
    assert not any(r["within_wanted"] for r in sets["alternative"]["distances"])
    assert "(fig_margin.png)" in report


def test_each_runs_largest_error_is_named(summary, report):
    for name, le in summary["largest_error"].items():
        assert le["time"] >= 1.0 and le["why"].startswith("|e| = "), name
        assert f"| {name} | " in report
    sine = summary["largest_error"]["sine_facac"]
    assert "gear" in sine["why"] and ("saturated" in sine["why"] or "not saturated" in sine["why"])


def test_the_report_opens_with_the_summary(report, summary):
    lines = report.splitlines()
    assert lines[0].startswith("# ") and lines[2] == "## Summary"
    head = "\n".join(lines[:20])
    assert "All-Coefficient Adaptive Control of Dual-Motor Driving Servo System" in head
    for s in summary["claims_summary"]:
        assert f"- **{s['claim']}: {s['verdict']}** — " in head


def _table_rows(report: str, header: str) -> list[list[str]]:
    """The cells of the rows of the markdown table whose header line starts with ``header``."""
    lines = report.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(header))
    rows = []
    for line in lines[start + 2:]:
        if not line.startswith("|"):
            break
        rows.append([cell.strip() for cell in line.strip().strip("|").split("|")])
    return rows


def _printed(cell: str, value) -> bool:
    """The report's cell shows ``value`` to its 4 significant digits (— for a missing number)."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return cell == "—"
    return float(cell) == pytest.approx(value, rel=5e-4, abs=1e-300)


def test_the_reports_tables_are_the_numbers_of_metrics_json(summary, report):
    rows = []
    for regime in REGIMES:
        for reading in ("(16) literally", "(16) reset where θr moves"):
            lines = report.splitlines()
            start = lines.index(f"### {REGIME_LABELS[regime]} regime, {reading}")
            rows += _table_rows("\n".join(lines[start:]), "| claim | figure or variant | metric | ACAC | FACAC |")
    assert len(rows) == len(summary["claims"])
    for cells, c in zip(rows, summary["claims"]):
        assert cells[:3] == [c["claim"], c["figure"], c["metric"]]
        if c["claim"] != "better robustness":
            assert _printed(cells[3], c["acac"]) and _printed(cells[4], c["facac"]), (cells, c)
        assert cells[5] == f"**{c['verdict']}**"
    for scenario in ("step", "sine"):
        names = [n for n, s in SYSTEMS.items() if s.scenario == scenario]
        rows = _table_rows(report, "| metric | " + " | ".join(names) + " |")
        assert rows, scenario
        for key, *cells in rows:
            for name, cell in zip(names, cells, strict=True):
                if key == "limit cycle":  # the detector's verdict, in words
                    assert cell.startswith("**cycles**" if summary["metrics"][name]["limit_cycle"] else "no")
                    continue
                assert _printed(cell, summary["metrics"][name][key]), (name, key, cell)
    fmu = _table_rows(report, "| system | max abs θm difference (rad) |")
    assert [r[0] for r in fmu] == list(SYSTEMS)
    for name, cell, _, _, ok in fmu:
        assert float(cell) == pytest.approx(summary["fmu_vs_in_process"][name]["difference"], rel=5e-3, abs=1e-300)
        assert ok == "yes"
    for fig in ("fig4.png", "fig8.png", "fig_contact.png", "fig_fmu_vs_inprocess.png"):
        assert f"({fig})" in report


# -- what the runs show ----------------------------------------------------------------------------
def test_the_default_regime_opens_the_backlash_and_the_preloaded_does_not(summary, report):
    """The regime of Assumption 1 shows: in the default run each gear is out of contact for a visible share
    of the sine scenarios, the report says how much, and alpha changes the result."""
    contact = {r[0]: r[1:] for r in _table_rows(report, "| system | gear 1 out of contact (%) |")}
    for controller in ("acac", "facac"):
        name = variant(f"sine_{controller}", "alternating").name
        m = summary["metrics"][name]
        assert m["gear_1_out_share"] > 0.01 and m["gear_2_out_share"] > 0.01, (name, m)
        assert [float(x) for x in contact[name][:2]] == pytest.approx(
            [100 * m["gear_1_out_share"], 100 * m["gear_2_out_share"]], abs=0.05)
        p = summary["metrics"][variant(f"sine_{controller}", "preloaded").name]
        assert p["gear_1_out_share"] == p["gear_2_out_share"] == 0.0 and p["contact_changes_1"] == 0
    rb = summary["robustness"]
    assert not rb["alternating/literal"]["alpha x 0.5"]["equals_nominal"]
    assert rb["preloaded/literal"]["alpha x 0.5"]["equals_nominal"]  # flagged, with its reason in the report
    assert re.search(r"\| alpha x 0\.5 \|.*\| \*\*yes\*\*: the backlash never opens here", report)
