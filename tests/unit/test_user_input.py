"""What a user types and hands over is read strictly, with bounds, and refused in one line naming
the thing: one grammar of numbers and Booleans everywhere (``orchestrator/literals.py``), bounded
reads of study files and input tables, non-regular files refused, worker counts within reason,
archives with duplicate entries, result files a plot cannot read, and a study's record that is not
one.  Pure modules: no FMU is built."""
from __future__ import annotations

import json
import os
import zipfile

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from dmservo.cli import _record_names, make_parser
from dmservo.studies.sweep import spec as study_spec
from dmservo.studies.sweep.spec import StudySpecError, build_spec, parse_grid, parse_vary, workers_problem
from orchestrator.archive import ArchiveError, check_archive, read_member
from orchestrator.inputs import read_signals
from orchestrator.modeldescription import VariableInfo
from orchestrator.parameters import convert, parse_assignment

#: what Python's float() and int() take and the grammar refuses: a digit separator, digits of
#: another script (Arabic-Indic three), blanks around, a full-width digit
LENIENT = ["1_0", "\u0663", " 5", "5 ", "\uff15"]
REAL = VariableInfo("alpha", 0, "Real", "parameter", "fixed")
INTEGER = VariableInfo("n", 1, "Integer", "parameter", "fixed")
BOOLEAN = VariableInfo("feedforward", 2, "Boolean", "parameter", "fixed")
INPUTS = {"u": VariableInfo("u", 0, "Real", "input", "continuous"),
          "T_d": VariableInfo("T_d", 1, "Real", "input", "continuous")}


# -- one grammar -----------------------------------------------------------------------------------
@pytest.fixture
def literals():
    from orchestrator import literals

    return literals


@pytest.mark.parametrize("text", LENIENT)
def test_what_float_and_int_take_leniently_is_no_number_here(text, literals):
    with pytest.raises(ValueError, match="is not a number such as"):
        literals.parse_real(text)
    with pytest.raises(ValueError, match="is not a whole number such as"):
        literals.parse_integer(text)


@pytest.mark.parametrize("text, value", [("0.3", 0.3), ("-2", -2.0), ("+1.5e-3", 1.5e-3), (".5", 0.5), ("5.", 5.0),
                                         ("-1e300", -1e300), ("1E3", 1000.0)])
def test_the_usual_numbers_are_numbers(text, value, literals):
    assert literals.parse_real(text) == value


@pytest.mark.parametrize("text", ["True", "TRUE", " true", "yes", "2"])
def test_a_boolean_is_true_false_1_or_0(text, literals):
    assert [literals.parse_boolean(t) for t in ("true", "false", "1", "0")] == [True, False, True, False]
    with pytest.raises(ValueError, match=r"is not a Boolean \(true, false, 1 or 0\)"):
        literals.parse_boolean(text)


@pytest.mark.parametrize("text", LENIENT + ["True"])
def test_param_values_follow_the_grammar(text):
    for var in (REAL, INTEGER, BOOLEAN):
        with pytest.raises(ValueError, match=f"{var.name} is {var.type}: "):
            convert(var, text)
    assert convert(REAL, "0.3") == 0.3 and convert(INTEGER, "-3") == -3 and convert(BOOLEAN, "false") is False


def test_a_param_value_keeps_its_blanks_so_that_the_grammar_sees_them():
    assert parse_assignment("plant.alpha= 5") == ("plant", "alpha", " 5")
    with pytest.raises(ValueError, match="' 5' is not a number"):
        convert(REAL, parse_assignment("plant.alpha= 5")[2])


@pytest.mark.parametrize("text", ["1_0", "\u0663", "True"])
def test_vary_and_grid_values_follow_the_grammar(text):
    # a choice or grid item that is no number of the grammar stays a text: a Real, Integer or
    # Boolean variable then refuses it by name (the sweep's preflight)
    assert parse_vary(f"plant.alpha=choice:{text},0.5").distribution.args == (text, 0.5)
    assert parse_grid(f"plant.k_0={text},500").values == (text, 500)
    with pytest.raises(StudySpecError, match=r"LOW '1_0' is not a number \(expected a number such as"):
        parse_vary("plant.alpha=uniform:1_0:20")
    with pytest.raises(StudySpecError, match=r"HIGH ' 5' is not a number"):
        parse_vary("plant.alpha=uniform:1: 5")


def test_a_study_files_strings_follow_the_grammar(tmp_path):
    f = tmp_path / "study.toml"
    f.write_text('samples = 2\n[vary]\n"plant.alpha" = "uniform:0.2:\u0663"\n')
    with pytest.raises(StudySpecError, match=r"\[vary\] 'plant.alpha=uniform:0.2:\u0663': HIGH '\u0663' is not a number"):
        build_spec(spec_file=f, systems=["sine_acac"])


@pytest.mark.parametrize("argv, attr, value", [
    (["simulate", "x.ssp", "--start-time", "-1e300"], "start_time", -1e300),
    (["simulate", "x.ssp", "--start-time", "-2.5E-3"], "start_time", -2.5e-3),
    (["simulate", "x.ssp", "--stop-time", "1e3"], "stop_time", 1000.0),
    (["sweep", "--samples", "12"], "samples", 12),
])
def test_number_options_take_the_grammars_numbers_also_negative_with_an_exponent(argv, attr, value):
    assert getattr(make_parser().parse_args(argv), attr) == value


@pytest.mark.parametrize("argv", [["simulate", "x.ssp", "--stop-time", "1_0"], ["sweep", "--samples", " 5"],
                                  ["sweep", "--workers", "\u0663"], ["simulate", "x.ssp", "--step-size", "0x1"]])
def test_number_options_refuse_lenient_numbers(argv, capsys):
    with pytest.raises(SystemExit) as info:
        make_parser().parse_args(argv)
    assert info.value.code == 2
    assert f"argument {argv[-2]}: {argv[-1]!r} is not a" in capsys.readouterr().err


# -- input tables ----------------------------------------------------------------------------------
def test_an_input_table_with_a_byte_order_mark_is_read(tmp_path):
    f = tmp_path / "in.csv"
    f.write_bytes("\ufefftime,u\n0,1\n1,2.5\n".encode("utf-8"))
    times, signals = read_signals(f, INPUTS)
    assert times.tolist() == [0.0, 1.0] and signals["u"].tolist() == [1.0, 2.5]


@pytest.mark.parametrize("cell", LENIENT[:4])
def test_an_input_table_cell_follows_the_grammar(tmp_path, cell):
    f = tmp_path / "in.csv"
    f.write_text(f"time,u\n0,1\n1,{cell}\n")
    with pytest.raises(ValueError, match=f"in.csv:3: expected numbers, got {cell!r} in column 'u'"):
        read_signals(f, INPUTS)


@pytest.mark.parametrize("path, says", [("/dev/zero", "is not a regular file, expected a CSV file"),
                                        (".", "is a folder, expected a CSV file")])
def test_an_input_table_that_is_no_regular_file_is_refused_without_reading_it(path, says):
    with pytest.raises(ValueError, match=says):
        read_signals(path, INPUTS)


def test_an_input_table_is_read_a_row_at_a_time(tmp_path):
    import tracemalloc

    f = tmp_path / "big.csv"
    n = 50_000
    with open(f, "w") as out:
        out.write("time,u,T_d\n")
        out.writelines(f"{k * 1e-3!r},{float(np.sin(k * 1e-3))!r},{k % 7 * 0.25!r}\n" for k in range(n))
    text = f.stat().st_size
    tracemalloc.start()
    times, signals = read_signals(f, INPUTS)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert len(times) == n and signals["T_d"][-1] == (n - 1) % 7 * 0.25
    # the values as doubles (3 x 8 bytes a row), not the rows' text as lists of strings (about 10x the file)
    assert peak < 3 * 8 * n * 2.5, (peak, text)


# -- study files, workers --------------------------------------------------------------------------
def test_a_study_file_that_is_no_regular_file_is_refused_without_reading_it():
    with pytest.raises(StudySpecError, match="--spec /dev/zero: cannot be read: not a regular file"):
        build_spec(spec_file="/dev/zero", systems=["sine_acac"])


def test_a_study_file_is_read_with_a_bound(tmp_path):
    MAX_STUDY_FILE_BYTES = getattr(study_spec, "MAX_STUDY_FILE_BYTES", 1 << 20)
    f = tmp_path / "study.toml"
    f.write_text("samples = 2\n" + "# padding\n" * (MAX_STUDY_FILE_BYTES // 10 + 1))
    with pytest.raises(StudySpecError, match=f"more than {MAX_STUDY_FILE_BYTES} bytes, too large for a study file"):
        build_spec(spec_file=f, systems=["sine_acac"])


def test_a_deeply_nested_study_file_is_named_not_a_recursion_error(tmp_path):
    f = tmp_path / "study.toml"
    f.write_text("samples = " + "[" * 5000 + "]" * 5000 + "\n")
    with pytest.raises(StudySpecError, match=f"--spec {f}: not a study file: its arrays or tables are nested too deeply"):
        build_spec(spec_file=f, systems=["sine_acac"])


def test_many_unknown_keys_make_a_short_message(tmp_path):
    f = tmp_path / "study.toml"
    f.write_text("".join(f"k{i} = 1\n" for i in range(20_000)))
    with pytest.raises(StudySpecError) as info:
        build_spec(spec_file=f, systems=["sine_acac"])
    assert "unknown keys k0, k1, k10, k100, k1000, k10000, k10001, k10002, k10003, k10004 and 19990 more" in str(info.value)
    assert len(str(info.value)) < 500


def test_many_problems_make_a_bounded_message(tmp_path):
    f = tmp_path / "study.toml"
    f.write_text("samples = 2\n[vary]\n" + "".join(f'"c.v{i}" = "uniform:2:1"\n' for i in range(500)))
    with pytest.raises(StudySpecError) as info:
        build_spec(spec_file=f, systems=["sine_acac"])
    assert len(info.value.problems) == 500 and str(info.value).endswith("... and 480 more")
    assert str(info.value).count("\n") == 21


def test_problems_of_a_study_file_are_labelled_with_the_file_not_the_options(tmp_path):
    f = tmp_path / "study.toml"
    f.write_text('[vary]\n"plant.w" = "uniform:5:75"\n[grid]\n"plant.w" = [10, 20]\n')
    with pytest.raises(StudySpecError) as info:
        build_spec(spec_file=f, systems=["sine_acac"])
    problems = info.value.problems
    assert f"{f}: samples = N is required with [vary] (the number of random draws), or give --samples N" in problems
    assert f"{f}: [grid] plant.w: plant.w is already given by {f}: [vary]; give each parameter once" in problems
    assert not any(p.startswith(("--vary", "--grid")) or "--vary (" in p for p in problems), problems


def test_worker_counts_far_above_the_cores_are_refused_with_the_limit():
    WORKERS_PER_CORE, cores = getattr(study_spec, "WORKERS_PER_CORE", 4), lambda: len(os.sched_getaffinity(0))
    limit = WORKERS_PER_CORE * cores()
    assert workers_problem(limit) is None
    why = workers_problem(1_000_000)
    assert why == (f"at most {limit} local worker processes here ({WORKERS_PER_CORE} per core, {cores()} "
                   f"core{'s' if cores() != 1 else ''}); for more, start a Dask cluster and give --scheduler ADDRESS")
    assert workers_problem(limit + 1) is not None


def test_a_study_file_asking_for_a_million_workers_is_refused(tmp_path):
    f = tmp_path / "study.toml"
    f.write_text("workers = 1000000\n")
    with pytest.raises(StudySpecError, match="workers = 1000000: at most"):
        build_spec(spec_file=f, systems=["sine_acac"])


def test_an_output_recorded_twice_is_named():
    with pytest.raises(ValueError, match=r"--record: plant.theta_m named more than once; record each output once"):
        _record_names(["plant.theta_m,controller.u", "plant.theta_m"])


# -- archives with two entries of one name ---------------------------------------------------------
def test_an_archive_with_a_duplicated_entry_is_refused_by_name(tmp_path):
    import warnings

    fmu = tmp_path / "dup.fmu"
    with warnings.catch_warnings(), zipfile.ZipFile(fmu, "w") as zf:
        warnings.simplefilter("ignore")  # zipfile warns about the duplicate it is asked to write
        zf.writestr("modelDescription.xml", b"<fmiModelDescription guid='a'/>")
        zf.writestr("resources/x.txt", b"x")
        zf.writestr("modelDescription.xml", b"<fmiModelDescription guid='b'/>")
    says = "the entry 'modelDescription.xml' occurs more than once; an archive with two entries of one name is ambiguous"
    with pytest.raises(ArchiveError, match=says):
        check_archive(fmu)
    with pytest.raises(ArchiveError, match=says):
        read_member(fmu, "modelDescription.xml")


# -- result files that dmservo plot reads ----------------------------------------------------------
def test_plot_names_what_is_wrong_with_a_result_file(tmp_path):
    from dmservo.plot import read_result

    dup = tmp_path / "dup.csv"
    dup.write_text("time,plant.theta_m,plant.theta_m\n0,1,2\n")
    with pytest.raises(ValueError, match=r"the column 'plant.theta_m' occur more than once"):
        read_result(dup)
    header = tmp_path / "header.csv"
    header.write_text("time,plant.theta_m\n")
    with pytest.raises(ValueError, match=r"header.csv: no rows \(only the header time,plant.theta_m\)"):
        read_result(header)
    text_time = tmp_path / "t.parquet"
    pq.write_table(pa.table({"time": ["0", "1"], "plant.theta_m": [0.0, 1.0]}), text_time)
    with pytest.raises(ValueError, match="its time column holds string, expected numbers"):
        read_result(text_time)
    bad_meta = tmp_path / "m.parquet"
    pq.write_table(pa.table({"time": [0.0], "u": [1.0]}).replace_schema_metadata({b"dmservo": b'{"units": [1, 2]}'}),
                   bad_meta)
    with pytest.raises(ValueError, match="its dmservo metadata is not what dmservo simulate writes"):
        read_result(bad_meta)
    with pytest.raises(ValueError, match=f"result file {tmp_path}: is a folder, expected a result"):
        read_result(tmp_path)
    with pytest.raises(ValueError, match="result file /dev/zero: is not a regular file"):
        read_result("/dev/zero")


def test_plot_says_a_result_has_no_numeric_column_rather_than_an_empty_list(tmp_path):
    from dmservo.plot import plot_result

    f = tmp_path / "r.csv"
    f.write_text("time,plant.mode\n0,a\n1,b\n")
    with pytest.raises(ValueError, match=r"\(it has: no numeric column besides time\)"):
        plot_result(f, output=tmp_path / "r.png")


# -- a study's record --------------------------------------------------------------------------------
@pytest.mark.parametrize("change, says", [
    ({"identity": 5}, "identity is 5, expected a JSON object"),
    ({"samples": "x"}, 'samples is "x", expected a JSON int'),
    ({"ssp_sha256": None}, "ssp_sha256 is null, expected a JSON object"),
    ({"ssp_sha256": {"s": 3}}, "ssp_sha256 of s is 3, expected a SHA-256"),
    ({"columns": {}}, "columns is {}, expected a JSON list"),
])
def test_a_meta_json_of_the_wrong_shape_is_named_not_a_type_error(tmp_path, change, says):
    from test_sweep import _store

    out = tmp_path / "s.parquet"
    store = _store(out)
    store.start()
    record = json.loads((store.parts / "meta.json").read_text())
    record.update(change)
    (store.parts / "meta.json").write_text(json.dumps(record))
    with pytest.raises(ValueError) as info:
        _store(out).check()
    assert str(info.value).startswith(f"{store.parts / 'meta.json'}: not a valid record") and says in str(info.value)


def test_a_part_files_record_of_the_wrong_shape_is_named(tmp_path):
    from test_sweep import _store

    out = tmp_path / "s.parquet"
    store = _store(out)
    store.start()
    store.append([{"system": "s", "sample_id": 0, "status": "ok", "reason": "", "max_abs_e": 0.0, "elapsed_s": 1.0}])
    (store.parts / "meta.json").unlink()
    part = next(store.parts.glob("part-*.parquet"))
    pq.write_table(pq.read_table(part).replace_schema_metadata({b"dmservo.studies.sweep": b'{"format": 1}'}), part)
    with pytest.raises(ValueError, match=rf"{part}: its record of the study that wrote it is not valid"):
        _store(out).check()
    os.unlink(part)
