"""`dmservo paper` end to end: it writes every artefact, with the numbers from its runs."""
from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest

pytestmark = [pytest.mark.integration, pytest.mark.slow]

SYSTEMS = [f"{b}{r}" for r in ("", "_preloaded") for b in ("step_acac", "step_facac", "sine_acac", "sine_facac")]
FIGURES = [f"fig{n}{r}" for r in ("", "_preloaded") for n in range(4, 9)] + ["fig_contact", "fig_fmu_vs_inprocess"]
ARTEFACTS = [f"{s}.csv" for s in SYSTEMS] + ["metrics.json", "report.md"] + [
    f"{stem}.{ext}" for stem in FIGURES for ext in ("png", "svg")
]


@pytest.fixture(scope="module")
def paper_dir(built_fmus, tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    build_dir = next(iter(built_fmus.values())).parent.parent
    r = subprocess.run([sys.executable, "-m", "dmservo.cli", "paper", "--out-dir", str(out),
                        "--build-dir", str(build_dir)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "[4/8] sine_facac" in r.stdout and "[8/8] sine_facac_preloaded" in r.stdout  # progress per system
    return out


def test_paper_writes_every_artefact(paper_dir):
    for name in ARTEFACTS:
        assert (paper_dir / name).stat().st_size > 0, name


def test_metrics_and_claims_come_from_the_runs(paper_dir):
    summary = json.loads((paper_dir / "metrics.json").read_text())
    assert set(summary["metrics"]) == set(SYSTEMS)
    claims = summary["claims"]
    assert {c["claim"] for c in claims} == {
        "quicker response", "higher steady accuracy", "stronger anti-interference", "better robustness"}
    # every claim on both figures and in both regimes
    assert {(c["claim"], c["figure"], c["regime"]) for c in claims} == {
        (c, f, r) for c in {x["claim"] for x in claims} for f in ("step (Fig. 4)", "sine (Figs. 5-8)")
        for r in ("alternating", "preloaded")}
    for c in claims:
        a, f = (math.inf if v is None else v for v in (c["acac"], c["facac"]))
        expected = "tie" if f"{a:.4g}" == f"{f:.4g}" else ("holds" if f < a else "does not hold")
        assert c["verdict"] == expected, c
    assert max(summary["fmu_vs_in_process"].values()) <= summary["fmu_layer_tolerance"]
    report = (paper_dir / "report.md").read_text()
    rms = summary["metrics"]["sine_facac"]["rms_error_before"]
    assert f"{rms:.4g}" in report
    for fig in ("fig4.png", "fig8.png", "fig_contact.png", "fig_fmu_vs_inprocess.png"):
        assert f"({fig})" in report


def test_the_default_regime_opens_the_backlash_and_the_preloaded_does_not(paper_dir):
    """Done-when of issue 16: in the default run each gear is out of contact for a visible share
    of the sine scenarios, the report says how much, and alpha changes the result."""
    summary = json.loads((paper_dir / "metrics.json").read_text())
    report = (paper_dir / "report.md").read_text()
    for name in ("sine_acac", "sine_facac"):
        m = summary["metrics"][name]
        assert m["gear_1_out_share"] > 0.01 and m["gear_2_out_share"] > 0.01, (name, m)
        assert f"| {name} | {100 * m['gear_1_out_share']:.1f} | {100 * m['gear_2_out_share']:.1f} |" in report
        p = summary["metrics"][f"{name}_preloaded"]
        assert p["gear_1_out_share"] == p["gear_2_out_share"] == 0.0 and p["contact_changes_1"] == 0
    rb = summary["robustness"]
    assert not rb["alternating"]["alpha x 0.5"]["equals_nominal"]
    assert rb["preloaded"]["alpha x 0.5"]["equals_nominal"]  # flagged, with its reason in the report
    assert "the backlash never opens here" in report


def test_a_csv_has_the_master_columns(paper_dir):
    header = (paper_dir / "sine_facac.csv").read_text().splitlines()[0]
    assert header.split(",")[0].strip('"') == "time"
    assert "plant.theta_m" in header and "controller.u" in header
