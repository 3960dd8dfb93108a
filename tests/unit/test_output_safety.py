"""A result never replaces what the run reads, nor another result, and a failed write says which
file it was for and leaves nothing behind (``orchestrator/fileio.py``, ``observers.py``,
``master.py``, the sweep's file names).  Pure modules and in-process fakes: no FMU is built."""
from __future__ import annotations

import os

import pytest

from fakes import Fake
from orchestrator import Master, fileio
from orchestrator.fileio import AtomicOutput, write_atomic
from orchestrator.observers import CsvWriter, result_writer

#: the error a failed write raises (an OSError whose message names the destination)
WriteError = getattr(fileio, "WriteError", OSError)


def inputs_problem(outputs, inputs):
    return fileio.inputs_problem(outputs, inputs)

needs_dev_full = pytest.mark.skipif(not os.path.exists("/dev/full"), reason="no /dev/full here")


def test_an_output_that_is_an_input_is_found_through_links_and_other_names(tmp_path):
    ssp = tmp_path / "v.ssp"
    ssp.write_bytes(b"PK")
    hard = tmp_path / "hard.csv"
    os.link(ssp, hard)
    soft = tmp_path / "soft.csv"
    soft.symlink_to(ssp)
    for output in (ssp, hard, soft, tmp_path / "sub" / ".." / "v.ssp"):
        (tmp_path / "sub").mkdir(exist_ok=True)
        why = inputs_problem({"--output-file": output}, {"SSP_OR_FMU": ssp})
        assert why is not None and why.startswith(f"--output-file {output} is the same file as SSP_OR_FMU"), why
        assert why.endswith("it would be replaced; choose another name")
    assert inputs_problem({"--output-file": tmp_path / "new.csv"}, {"SSP_OR_FMU": ssp}) is None


def test_a_file_of_an_input_folder_is_an_input(tmp_path):
    folder = tmp_path / "system"
    (folder / "resources").mkdir(parents=True)
    fmu = folder / "resources" / "plant.fmu"
    fmu.write_bytes(b"PK")
    why = inputs_problem({"--output-file": fmu}, {"SSP_OR_FMU": folder})
    assert why == f"--output-file {fmu} is the same file as SSP_OR_FMU: it would be replaced; choose another name"


def test_two_outputs_of_one_name_are_refused(tmp_path):
    why = inputs_problem({"--output-file": tmp_path / "r.csv", "--plot-output": tmp_path / "x" / ".." / "r.csv"}, {})
    assert why is not None and "is the same file as --output-file" in why


def test_a_result_named_as_a_figure_or_as_an_input_is_refused_before_the_run(tmp_path):
    with pytest.raises(ValueError, match=r"output file r.png: a figure's name; the result is a table"):
        result_writer("r.png")
    ssp = tmp_path / "v.ssp"
    ssp.write_bytes(b"PK")
    with pytest.raises(ValueError, match="output file .*v.ssp is the same file as the system"):
        result_writer(ssp, {"the system": ssp})
    assert ssp.read_bytes() == b"PK"


@needs_dev_full
def test_a_failed_write_names_the_destination_not_its_temporary_file(tmp_path):
    out = AtomicOutput("/dev/full")
    with out.open("wb") as f:
        f.write(b"time\n0\n")
    with pytest.raises(WriteError) as info:
        out.commit()
    assert str(info.value) == "cannot write output file /dev/full: No space left on device"
    with pytest.raises(WriteError, match="^cannot write figure /dev/full: No space left on device$"):
        write_atomic("/dev/full", b"x" * 10, "figure")


def _plant_and_writer(calls):
    plant = Fake("plant", inputs={"u": 0.0}, outputs={"y": 0.0}, step=lambda t, h, v: {"y": v["u"] * 2}, calls=calls)
    source = Fake("source", outputs={"u": 1.0}, calls=calls)
    return [source, plant], [("source.u", "plant.u")]


@needs_dev_full
def test_a_result_that_cannot_be_written_frees_every_component_and_names_the_file():
    """Before, the writer's failure at the end of a good run skipped the freeing: each FMU's
    temporary folder stayed behind."""
    components, links = _plant_and_writer(None)
    writer = CsvWriter("/dev/full")
    master = Master(components, links, stop_time=0.01, step_size=0.001, observers=[writer], keep_in_memory=False)
    with pytest.raises(WriteError, match="^cannot write output file /dev/full: No space left on device$"):
        master.run()
    assert all(c.freed for c in components)


def test_a_result_that_fails_while_the_rows_come_is_named_and_frees_everything(tmp_path, monkeypatch):
    import errno

    import orchestrator.observers as observers

    components, links = _plant_and_writer(None)
    writer = CsvWriter(tmp_path / "r.csv")
    real = CsvWriter._write_block

    def full(self, block, floats):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(observers, "BLOCK_ROWS", 4)
    monkeypatch.setattr(CsvWriter, "_write_block", full)
    master = Master(components, links, stop_time=0.05, step_size=0.001, observers=[writer], keep_in_memory=False)
    with pytest.raises(WriteError, match=f"^cannot write output file {tmp_path / 'r.csv'}: No space left on device$"):
        master.run()
    monkeypatch.setattr(CsvWriter, "_write_block", real)
    assert all(c.freed for c in components)
    assert list(tmp_path.iterdir()) == []  # no result, no temporary file


_PARQUET = "the study's table is a Parquet file: give a name ending in .parquet or .pq"
_PNG = "the box plots are a PNG image: give a name ending in .png"


@pytest.mark.parametrize("output, plot, refused, says", [
    ("t.png", None, "--output-file t.png", _PARQUET),
    ("x.csv", None, "--output-file x.csv", _PARQUET),
    ("s.parquet", "s.txt", "--plot-file s.txt", _PNG),
    ("s.parquet", "s.parquet", "--plot-file s.parquet", _PNG),
])
def test_the_sweeps_file_names_must_fit_what_is_written(tmp_path, output, plot, refused, says):
    from dmservo.studies.sweep import run_study
    from dmservo.studies.sweep.spec import StudySpecError, build_spec

    option, name = refused.split()
    with pytest.raises(StudySpecError) as info:
        run_study(build_spec(systems=["sine_acac"]), tmp_path / output, plot_file=tmp_path / plot if plot else None,
                  build_dir=tmp_path / "never-built", log=lambda m: None)
    assert str(info.value) == f"{option} {tmp_path / name}: {says}"
    assert list(tmp_path.iterdir()) == []  # nothing built, nothing written


def test_a_sweep_output_that_is_a_system_is_refused(tmp_path):
    from dmservo.studies.sweep import run_study
    from dmservo.studies.sweep.spec import StudySpecError, build_spec

    ssp = tmp_path / "sine.ssp"
    ssp.write_bytes(b"PK")
    table = tmp_path / "t.parquet"
    os.link(ssp, table)  # the same file under a name that passes the name check
    with pytest.raises(StudySpecError, match=f"--output-file {table} is the same file as --system sine"):
        run_study(build_spec(systems=[str(ssp)]), table, build_dir=tmp_path, log=lambda m: None)
    assert ssp.read_bytes() == b"PK"


def test_no_plot_says_why_when_ok_runs_have_no_plotted_metric():
    import pyarrow as pa

    from dmservo.studies.sweep.execution import no_plot_reason

    nan = float("nan")
    failed = pa.table({"system": ["a"], "status": ["failed"], "overshoot": [nan], "u_rms": [nan]})
    assert no_plot_reason(failed, ["overshoot", "u_rms"]) == "no plot: no run is ok"
    ok = pa.table({"system": ["a"], "status": ["ok"], "overshoot": [nan], "u_rms": [3.0]})
    assert no_plot_reason(ok, ["overshoot", "u_rms"]) == ("no plot: none of the plotted metrics (overshoot) has a "
                                                          "finite value in an ok run")
