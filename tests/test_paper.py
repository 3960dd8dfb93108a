"""`dmservo paper` end to end: it writes every artefact, with the numbers from its runs."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

pytestmark = [pytest.mark.integration, pytest.mark.slow]

ARTEFACTS = ["step_acac.csv", "step_facac.csv", "sine_acac.csv", "sine_facac.csv", "metrics.json", "report.md"] + [
    f"{stem}.{ext}" for stem in ("fig4", "fig5", "fig6", "fig7", "fig8", "fig_fmu_vs_inprocess") for ext in ("png", "svg")
]


@pytest.fixture(scope="module")
def paper_dir(built_fmus, tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    build_dir = next(iter(built_fmus.values())).parent.parent
    r = subprocess.run([sys.executable, "-m", "dmservo.cli", "paper", "--out-dir", str(out),
                        "--build-dir", str(build_dir)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "[4/4] sine_facac" in r.stdout  # progress per system
    return out


def test_paper_writes_every_artefact(paper_dir):
    for name in ARTEFACTS:
        assert (paper_dir / name).stat().st_size > 0, name


def test_metrics_and_claims_come_from_the_runs(paper_dir):
    summary = json.loads((paper_dir / "metrics.json").read_text())
    assert set(summary["metrics"]) == {"step_acac", "step_facac", "sine_acac", "sine_facac"}
    assert {c["claim"] for c in summary["claims"]} == {
        "quicker response", "higher steady accuracy", "stronger anti-interference", "better robustness"}
    for c in summary["claims"]:
        assert c["verdict"] == ("holds" if c["facac"] < c["acac"] else "does not hold")
    assert max(summary["fmu_vs_in_process"].values()) <= summary["fmu_layer_tolerance"]
    report = (paper_dir / "report.md").read_text()
    rms = summary["metrics"]["sine_facac"]["rms_error_before"]
    assert f"{rms:.4g}" in report
    for fig in ("fig4.png", "fig8.png", "fig_fmu_vs_inprocess.png"):
        assert f"({fig})" in report


def test_a_csv_has_the_master_columns(paper_dir):
    header = (paper_dir / "sine_facac.csv").read_text().splitlines()[0]
    assert header.split(",")[0].strip('"') == "time"
    assert "plant.theta_m" in header and "controller.u" in header
