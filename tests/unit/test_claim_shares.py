"""``dmservo claim-shares``: per claim, the share of sampled plants on which it holds,
from a sweep table written here by hand (no sweep runs)."""
from __future__ import annotations

import math

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from dmservo.studies.claim_shares import claim_shares, format_paired, main, paired_metrics, plot_paired, twins
from ssp.catalogue import SYSTEMS


def test_each_acac_system_of_the_catalogue_has_its_facac_twin():
    pairs = twins()
    assert set(pairs) == {n for n, s in SYSTEMS.items() if s.controller == "acac"}
    for acac, facac in pairs.items():
        a, f = SYSTEMS[acac], SYSTEMS[facac]
        assert (f.controller, f.scenario, f.regime) == ("facac", a.scenario, a.regime)


def _row(system, sample_id, status="ok", **metrics):
    base = {"rms_error_before": 0.1, "rms_error_after": 0.2, "max_error_first_second": 0.5,
            "max_error_disturbance_second": 0.3}
    return {"system": system, "sample_id": sample_id, "status": status, **base, **metrics}


def test_shares_count_the_plants_where_facac_is_smaller(tmp_path):
    rows = [
        _row("sine_acac", 0, rms_error_before=0.10), _row("sine_facac", 0, rms_error_before=0.05),  # holds
        _row("sine_acac", 1, rms_error_before=0.10), _row("sine_facac", 1, rms_error_before=0.20),  # does not
        _row("sine_acac", 2, rms_error_before=0.10), _row("sine_facac", 2, rms_error_before=0.100001),  # tie
        _row("sine_acac", 3), _row("sine_facac", 3, status="failed"),  # not a pair: one run failed
        _row("step_facac", 0),  # no ACAC twin in the table
    ]
    path = tmp_path / "sweep.parquet"
    pq.write_table(pa.Table.from_pylist(rows), path)
    out = {r["claim"] + " / " + r["metric"]: r for r in claim_shares(path)}
    accuracy = out["higher steady accuracy / RMS error over [1 s, 5 s) (rad)"]
    assert accuracy["systems"] == "sine_acac / sine_facac"
    assert (accuracy["plants"], accuracy["holds"], accuracy["does not hold"], accuracy["tie"]) == (3, 1, 1, 1)
    assert accuracy["share_holds"] == pytest.approx(1 / 3)
    robust = out["better robustness / worst RMS error over [1 s, 10 s] (rad)"]
    # worst over the plants of the RMS error over [1, 10] s from the 4 s and 5 s windows
    assert robust["acac"] == pytest.approx(math.sqrt((0.10 ** 2 * 4 + 0.2 ** 2 * 5) / 9))
    assert robust["facac"] == pytest.approx(math.sqrt((0.20 ** 2 * 4 + 0.2 ** 2 * 5) / 9))
    assert robust["verdict"] == "does not hold"
    assert not any(r["systems"].startswith("step") for r in out.values())


def test_a_table_without_pairs_says_so(tmp_path, capsys):
    path = tmp_path / "sweep.parquet"
    pq.write_table(pa.Table.from_pylist([_row("sine_facac", 0)]), path)
    assert main([str(path)]) == 1
    assert "no ACAC/FACAC pair" in capsys.readouterr().out


def test_plants_that_limit_cycle_or_whose_runs_are_identical_are_counted_apart(tmp_path):
    rows = [
        _row("sine_acac", 0, rms_error_before=0.10, limit_cycle=0.0),
        _row("sine_facac", 0, rms_error_before=0.05, limit_cycle=0.0),  # FACAC better
        _row("sine_acac", 1, rms_error_before=0.10, limit_cycle=1.0),
        _row("sine_facac", 1, rms_error_before=0.05, limit_cycle=0.0),  # ACAC cycles: left out
        _row("sine_acac", 2, limit_cycle=0.0), _row("sine_facac", 2, limit_cycle=0.0),  # identical runs
        _row("sine_acac", 3, rms_error_before=0.10, limit_cycle=0.0),
        _row("sine_facac", 3, rms_error_before=0.20, limit_cycle=0.0),  # FACAC worse
    ]
    path = tmp_path / "sweep.parquet"
    pq.write_table(pa.Table.from_pylist(rows), path)
    out = {r["claim"] + " / " + r["metric"]: r for r in claim_shares(path)}
    accuracy = out["higher steady accuracy / RMS error over [1 s, 5 s) (rad)"]
    assert (accuracy["plants"], accuracy["cycling"], accuracy["identical"]) == (4, 1, 1)
    assert (accuracy["holds"], accuracy["does not hold"], accuracy["tie"]) == (1, 1, 0)
    robust = out["better robustness / worst RMS error over [1 s, 10 s] (rad)"]
    assert (robust["acac_held"], robust["facac_held"], robust["verdict"]) == (3, 4, "holds")

    table = pq.read_table(path)
    paired = {r["metric"]: r for r in paired_metrics(table)}
    assert paired["rms_error_before"]["better"] == 1 and paired["rms_error_before"]["compared"] == 2
    assert "limit_cycle" not in paired  # the detector's columns are not compared
    text = format_paired(list(paired.values()))
    assert "sine_acac / sine_facac" in text and "on 1 of 2" in text
    png = plot_paired(table, tmp_path / "paired.png", metrics=("rms_error_before",))
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
