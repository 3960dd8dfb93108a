"""``dmservo simulate`` and ``dmservo plot`` for everyday work, on the built FMUs:
Parquet against CSV, --record, the plot's axes and labels, no progress bar off a terminal, and one
FMU run alone against its FMI cross-check reference."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dmservo import __version__

pytestmark = pytest.mark.integration

#: the cross-check band (tests/interop/test_compliance.py, tests/interop/test_c_host.py)
ATOL = RTOL = 1e-9


@pytest.fixture(scope="module")
def build_dir(built_fmus) -> Path:
    return next(iter(built_fmus.values())).parent.parent


def dmservo(*args: str, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "dmservo.cli", *args], capture_output=True, text=True,
                          timeout=300, **kw)


def test_parquet_and_csv_of_the_same_run_hold_the_same_bits_and_parquet_the_run(build_dir, tmp_path):
    import pandas as pd
    import pyarrow.parquet as pq

    ssp = build_dir / "ssp" / "sine_facac.ssp"
    for name in ("r.csv", "r.parquet"):
        r = dmservo("simulate", str(ssp), "--stop-time", "0.5", "--param", "plant.alpha=0.3",
                    "--output-file", str(tmp_path / name))
        assert r.returncode == 0, r.stderr
    import pyarrow.csv as pacsv

    from_csv = pacsv.read_csv(tmp_path / "r.csv").to_pandas()  # an exact float parser (fast_float)
    from_parquet = pd.read_parquet(tmp_path / "r.parquet")
    assert list(from_csv.columns) == list(from_parquet.columns) and from_csv.columns[0] == "time"
    assert len(from_csv) == 501
    for c in from_csv.columns:
        a, b = from_csv[c].to_numpy(), from_parquet[c].to_numpy()
        if b.dtype.kind == "f":
            assert a.dtype.kind == "f" and np.array_equal(a.view(np.int64), b.view(np.int64)), c
        else:  # the Integer and Boolean outputs (CSV: 0/1 for a Boolean): the same values
            assert np.array_equal(a.astype(np.int64), b.astype(np.int64)), c
    # Parquet keeps each output's FMI type
    assert from_parquet["controller.saturated"].dtype == bool and from_parquet["controller.n_samples"].dtype.kind == "i"
    # the row at t holds the outputs of the step that ended at t: the samples at 0, 10, ..., 490 ms
    assert from_parquet["controller.n_samples"].iloc[-1] == 50
    schema = pq.read_schema(tmp_path / "r.parquet")
    meta = json.loads(schema.metadata[b"dmservo"])
    assert meta["algorithm"] == "gauss-seidel" and meta["step_size"] == 0.001 and meta["stop_time"] == 0.5
    assert len(meta["source_sha256"]) == 64
    assert meta["parameters"]["plant.alpha"] == {"value": 0.3, "origin": "command line"}
    assert meta["units"]["plant.theta_m"] == "rad" and meta["units"]["controller.u"] == "V"
    assert schema.field("plant.theta_m").metadata[b"unit"] == b"rad"


def test_record_picks_the_columns_in_the_order_given(build_dir, tmp_path):
    ssp = build_dir / "ssp" / "step_facac.ssp"
    out = tmp_path / "r.csv"
    r = dmservo("simulate", str(ssp), "--stop-time", "0.1", "--record", "plant.theta_m,controller.u",
                "--record", "scenario.theta_ref", "--output-file", str(out))
    assert r.returncode == 0, r.stderr
    assert out.read_text().splitlines()[0] == "time,plant.theta_m,controller.u,scenario.theta_ref"
    r = dmservo("simulate", str(ssp), "--stop-time", "0.1", "--record", "plant.nope", "--output-file", str(out))
    assert r.returncode == 1 and "Traceback" not in r.stderr and "cannot record 'plant.nope'" in r.stderr, r.stderr
    r = dmservo("simulate", str(ssp), "--record", "plant.theta_m,,", "--output-file", str(out))
    assert r.returncode == 1 and "--record" in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_no_progress_bar_off_a_terminal(build_dir, tmp_path):
    # off a terminal the bar is never made (on one it shows after 2 s: tests/unit/test_result_files.py)
    r = dmservo("simulate", str(build_dir / "ssp" / "sine_facac.ssp"), "--stop-time", "3",
                "--output-file", str(tmp_path / "r.csv"))
    assert r.returncode == 0 and r.stderr == "", r.stderr
    with open(tmp_path / "r.csv") as f:
        header, *rows = f.read().splitlines()
    # the summary says what was written: 3 s at 1 ms, time and every output connector
    assert len(rows) == 3001 and f"{len(rows)} rows x {len(header.split(','))} columns" in r.stdout, r.stdout
    r = dmservo("simulate", str(build_dir / "ssp" / "sine_facac.ssp"), "--stop-time", "0.1", "-q",
                "--output-file", str(tmp_path / "r.csv"))
    assert r.returncode == 0 and r.stderr == "" and r.stdout == "", r.stdout + r.stderr


def test_the_plot_has_one_axis_per_signal_with_units_in_the_labels(build_dir, tmp_path, monkeypatch):
    from dmservo import plot

    ssp = build_dir / "ssp" / "sine_facac.ssp"
    out = tmp_path / "r.parquet"
    assert dmservo("simulate", str(ssp), "--stop-time", "0.2", "--output-file", str(out)).returncode == 0
    figures = []
    real = plot.figure
    monkeypatch.setattr(plot, "figure", lambda *a, **k: figures.append(real(*a, **k)) or figures[-1])
    written = plot.plot_result(out, output=tmp_path / "f.svg")
    assert written == tmp_path / "f.svg" and (tmp_path / "f.svg").read_text().lstrip().startswith("<?xml")
    axes = figures[-1].axes
    assert [a.get_ylabel() for a in axes] == ["scenario.theta_ref [rad]", "plant.theta_m [rad]", "controller.e [rad]",
                                             "controller.u [V]"]
    assert axes[-1].get_xlabel() == "time [s]"
    # a CSV has no units unless the system is given
    csv = tmp_path / "r.csv"
    assert dmservo("simulate", str(ssp), "--stop-time", "0.2", "--output-file", str(csv)).returncode == 0
    plot.plot_result(csv, ["plant.omega_m", "plant.i_1"], output=tmp_path / "g.png")
    assert [a.get_ylabel() for a in figures[-1].axes] == ["plant.omega_m", "plant.i_1"]
    plot.plot_result(csv, ["plant.omega_m", "plant.i_1"], output=tmp_path / "g.png", units_from=ssp)
    assert [a.get_ylabel() for a in figures[-1].axes] == ["plant.omega_m [rad/s]", "plant.i_1 [A]"]
    # the command line writes the file
    r = dmservo("plot", str(csv), "plant.theta_m", "--ssp", str(ssp), "--output", str(tmp_path / "h.png"))
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "h.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    r = dmservo("plot", str(csv), "plant.nope", "--output", str(tmp_path / "h.png"))
    assert r.returncode == 1 and "no column 'plant.nope'" in r.stderr and "Traceback" not in r.stderr


def test_simulate_plot_output_writes_the_figure_after_the_run(build_dir, tmp_path):
    r = dmservo("simulate", str(build_dir / "ssp" / "step_acac.ssp"), "--stop-time", "0.2",
                "--output-file", str(tmp_path / "r.csv"), "--plot-output", str(tmp_path / "r.png"))
    assert r.returncode == 0, r.stderr
    png = (tmp_path / "r.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and png[12:16] == b"IHDR"
    width, height = int.from_bytes(png[16:20], "big"), int.from_bytes(png[20:24], "big")
    assert width > 400 and height > 300, (width, height)  # a figure of the default signals, not an empty canvas
    assert (tmp_path / "r.csv").stat().st_mtime_ns <= (tmp_path / "r.png").stat().st_mtime_ns  # after the run


@pytest.mark.parametrize("settings", ["the _ref.opt's", "none: the DefaultExperiment's"])
@pytest.mark.parametrize("model", ["DualMotorPlant", "AcacController", "ServoScenario"])
def test_one_fmu_alone_reproduces_its_cross_check_reference(build_dir, tmp_path, model, settings):
    from fmpy.util import read_csv, read_ref_opt_file

    folder = build_dir / "cross-check" / "fmus" / "2.0" / "cs" / "linux64" / "dmservo" / __version__ / model
    opts = read_ref_opt_file(str(folder / f"{model}_ref.opt"))
    out = tmp_path / "r.csv"
    args = ["simulate", str(folder / f"{model}.fmu"), "--output-file", str(out)]
    if settings == "the _ref.opt's":
        args += ["--start-time", repr(opts["StartTime"]), "--stop-time", repr(opts["StopTime"]),
                 "--step-size", repr(opts["StepSize"])]
    in_csv = folder / f"{model}_in.csv"
    if in_csv.exists():
        args += ["--input-file", str(in_csv)]
    ref = read_csv(str(folder / f"{model}_ref.csv"))
    args += ["--record", ",".join(ref.dtype.names[1:])]
    r = dmservo(*args)
    assert r.returncode == 0, r.stderr
    got = read_csv(str(out))
    assert got.dtype.names == ref.dtype.names and len(got) == len(ref)
    assert np.allclose(got["time"], ref["time"], rtol=0, atol=1e-12)
    for name in ref.dtype.names[1:]:
        diff = np.abs(got[name] - ref[name])
        assert (diff <= ATOL + RTOL * np.abs(ref[name])).all(), f"{model}.{name}: max |diff| {diff.max():.3g}"


def test_one_fmu_with_a_constant_input_and_bad_options(build_dir, tmp_path):
    fmu = build_dir / "fmus" / "DualMotorPlant.fmu"
    out = tmp_path / "r.csv"
    r = dmservo("simulate", str(fmu), "--stop-time", "0.05", "--step-size", "0.01", "--param", "u=100",
                "--record", "omega_m", "--output-file", str(out))
    assert r.returncode == 0, r.stderr
    rows = np.loadtxt(out, delimiter=",", skiprows=1)
    assert rows.shape == (6, 2) and rows[-1, 1] > 0  # the motor turns under a constant command
    for bad, fragment in [(["--param", "nope=1"], "no variable 'nope'"),
                          (["--input-file", str(tmp_path / "missing.csv")], "missing.csv"),
                          (["--algorithm", "jacobi"], "no coupling")]:
        r = dmservo("simulate", str(fmu), "--stop-time", "0.05", "--step-size", "0.01", *bad, "--output-file", str(out))
        assert r.returncode == 1 and fragment in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_the_plant_runs_as_model_exchange_on_its_held_inputs(build_dir):
    """The Model Exchange cross-check case (held inputs, its _ref.opt's RelTol) run by fmpy's CVODE
    meets the co-simulation reference, as fmusim does (docs/other-tools.md); the first 0.3 s, the
    backlash crossed there."""
    from fmpy import simulate_fmu
    from fmpy.util import read_csv, read_ref_opt_file

    folder = build_dir / "cross-check" / "fmus" / "2.0" / "me" / "linux64" / "dmservo" / __version__ / "DualMotorPlant"
    opts = read_ref_opt_file(str(folder / "DualMotorPlant_ref.opt"))
    ref = read_csv(str(folder / "DualMotorPlant_ref.csv"))
    assert opts["RelTol"] == 1e-10 and (folder / "README.md").read_text().startswith("# DualMotorPlant")
    r = simulate_fmu(str(folder / "DualMotorPlant.fmu"), fmi_type="ModelExchange", solver="CVode",
                     relative_tolerance=opts["RelTol"], stop_time=0.3, output_interval=opts["StepSize"],
                     input=read_csv(str(folder / "DualMotorPlant_in.csv")), output=["theta_m"])
    at = {round(t, 9): v for t, v in zip(r["time"], r["theta_m"])}  # the last row at a time given twice
    diffs = [abs(at[round(t, 9)] - v) for t, v in zip(ref["time"], ref["theta_m"]) if t <= 0.3 + 1e-9]
    assert len(diffs) == 31 and max(diffs) < 5e-8
