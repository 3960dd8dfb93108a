"""``dmservo sweep``: the study spec and its errors, the sample table, one run in-process, and
studies on real Dask clusters (determinism across worker counts, resume, a killed worker, a
sample the FMU refuses)."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from dmservo.studies.sweep.spec import StudySpecError, build_spec, design, parse_grid, parse_vary

pytest.importorskip("distributed")
pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")

#: short runs: 2 s of each system is enough for every code path (the metrics after the 5 s
#: disturbance are then nan, which the summary must carry)
STOP_TIME = 2.0


# ----------------------------------------------------------------------------------------------
# The spec (no FMU, no Dask)
# ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("text, says", [
    ("plant.alpha", "no NAME="),
    ("plant.alpha=", "no distribution given"),
    ("alpha=uniform:0:1", "'alpha' is not component.variable"),
    ("plant.alpha=uniform:0.6:0.2", "uniform needs LOW < HIGH, got LOW = 0.6, HIGH = 0.2"),
    ("plant.alpha=uniform:0.2", "uniform takes 2 numbers uniform:LOW:HIGH, got 1"),
    ("plant.alpha=uniform:a:1", "LOW 'a' is not a number"),
    ("plant.alpha=normal:0.5:0", "normal needs STD > 0, got 0.0"),
    ("plant.alpha=loguniform:0:1", "loguniform needs 0 < LOW"),
    ("plant.alpha=gauss:0:1", "unknown distribution 'gauss'"),
    ("plant.alpha=choice:", "choice needs one or more comma-separated values"),
    ("plant.alpha=choice:1,,2", "choice needs one or more comma-separated values"),
])
def test_bad_vary_names_the_item_and_the_expected_forms(text, says):
    with pytest.raises(StudySpecError) as err:
        parse_vary(text)
    msg = str(err.value)
    assert msg.startswith(f"--vary {text!r}: ")
    assert says in msg
    assert "expected NAME=uniform:LOW:HIGH | NAME=loguniform:LOW:HIGH | NAME=normal:MEAN:STD | NAME=choice:V1,V2,..." in msg


@pytest.mark.parametrize("text, says", [
    ("plant.k_0", "no NAME="),
    ("plant.k_0=", "needs one or more comma-separated values"),
    ("plant.k_0=1,1", "a value is listed twice"),
])
def test_bad_grid(text, says):
    with pytest.raises(StudySpecError, match="expected NAME=V1,V2") as err:
        parse_grid(text)
    assert str(err.value).startswith(f"--grid {text!r}: ") and says in str(err.value)


def test_every_problem_at_once():
    with pytest.raises(StudySpecError) as err:
        build_spec(systems=["sine_acac", "sine_acac"], vary=["plant.a=uniform:1:0", "plant.b=normal:0:1"],
                   grid=["plant.b=1,2"], seed=-1, stop_time=-2.0)
    p = err.value.problems
    assert any(x.startswith("--vary 'plant.a=uniform:1:0'") for x in p)
    assert "--samples N is required with --vary (the number of random draws)" in p
    assert any("a system is listed twice" in x for x in p)
    assert "seed = -1: expected an integer >= 0" in p
    assert "stop_time = -2.0: expected a number of seconds > 0" in p
    assert "--grid plant.b: plant.b is already given by --vary; give each parameter once" in p
    assert str(err.value).startswith(f"{len(p)} problems in the study:")


def test_values_parse_to_their_types():
    assert parse_vary("c.x=choice:1,2.5,true,abc").distribution.args == (1, 2.5, True, "abc")
    assert parse_grid("c.x=500,560").values == (500, 560)
    assert parse_vary("c.x=normal:0.028:0.003").distribution.text() == "normal:0.028:0.003"


def test_study_file_says_the_same_as_the_options(tmp_path):
    f = tmp_path / "study.toml"
    f.write_text('systems = ["sine_acac", "sine_facac"]\nsamples = 5\nseed = 7\nstop_time = 2.0\n'
                 '[vary]\n"plant.alpha" = "uniform:0.2:0.6"\n"plant.J_m" = "normal:0.028:0.003"\n'
                 '[grid]\n"plant.k_0" = [500, 560]\n')
    from_file = build_spec(spec_file=f)
    from_options = build_spec(systems=["sine_acac", "sine_facac"], samples=5, seed=7, stop_time=2.0,
                              vary=["plant.J_m=normal:0.028:0.003", "plant.alpha=uniform:0.2:0.6"],
                              grid=["plant.k_0=500,560"])
    assert from_file.identity() == from_options.identity()
    assert design(from_file) == [{**r} for r in design(from_options)]
    # options beat the file
    assert build_spec(spec_file=f, seed=8, vary=["plant.alpha=uniform:0.3:0.4"]).identity()["vary"]["plant.alpha"] \
        == "uniform:0.3:0.4"


@pytest.mark.parametrize("content, says", [
    ('samples = 2\nsystem = ["x"]\n', "unknown key system; expected some of systems, samples"),
    ('samples = 2\n[vary]\n"plant.alpha" = "uniform:0.6:0.2"\n', "[vary] 'plant.alpha=uniform:0.6:0.2': uniform needs LOW < HIGH"),
    ('samples = 2\n[vary]\n"plant.alpha" = 0.3\n', "[vary] plant.alpha = 0.3: expected a string such as \"uniform:0.2:0.6\""),
    ('[grid]\n"plant.k_0" = 5\n', "[grid] plant.k_0 = 5: expected a non-empty list of values"),
    ('samples = = 2\n', "not valid TOML"),
    ('workers = "two"\n', 'workers = \'two\': expected a whole number >= 1 of local worker processes'),
    ('workers = 1.5\n', "workers = 1.5: expected a whole number >= 1 of local worker processes"),
    ('workers = -2\n', "workers = -2: expected a whole number >= 1 of local worker processes, got -2"),
    ('workers = true\n', "workers = True: expected a whole number >= 1"),
    ('scheduler = 5\n', "scheduler = 5: expected the address of a Dask scheduler (a string)"),
    ('output_file = 5\n', "output_file = 5: expected a file name (a string)"),
])
def test_bad_study_file(tmp_path, content, says):
    f = tmp_path / "study.toml"
    f.write_text(content)
    with pytest.raises(StudySpecError) as err:
        build_spec(spec_file=f, systems=["sine_acac"])
    assert says in str(err.value) and str(f) in str(err.value)


def test_a_binary_study_file_is_named(tmp_path):
    f = tmp_path / "study.toml"
    f.write_bytes(b"samples = 2\n\x89PNG\r\n\x1a\n\x00\xff")
    with pytest.raises(StudySpecError) as err:
        build_spec(spec_file=f, systems=["sine_acac"])
    assert str(err.value).startswith(f"--spec {f}: not a text file (UTF-8 TOML expected; byte ")
    with pytest.raises(StudySpecError, match=f"--spec {tmp_path}: cannot be read: Is a directory"):
        build_spec(spec_file=tmp_path, systems=["sine_acac"])


@pytest.mark.parametrize("text, says", [
    ("plant.J_m=uniform:-1e308:1e308", "uniform needs HIGH - LOW to be a finite number, got 1e+308 - -1e+308 = inf"),
    ("plant.J_m=normal:0:1e307", "normal:0.0:1e+307: |MEAN| + 40 STD is not a finite number"),
])
def test_distributions_whose_draws_would_overflow_are_refused(text, says):
    with pytest.raises(StudySpecError) as err:
        parse_vary(text)
    assert says in str(err.value)


def test_an_absurd_number_of_samples_is_refused_at_once():
    from dmservo.studies.sweep.spec import MAX_RUNS

    with pytest.raises(StudySpecError) as err:
        build_spec(systems=["a", "b"], samples=99999999999999999999999, vary=["p.a=uniform:0:1"], grid=["p.k=1,2"])
    assert err.value.problems == [
        "samples = 99999999999999999999999: the study would have 4e+23 runs (99999999999999999999999 samples x 2 grid "
        f"point(s) x 2 system(s)); at most {MAX_RUNS} runs per study: split it into studies with other seeds or output "
        "files"]
    assert build_spec(systems=["a"], samples=MAX_RUNS, vary=["p.a=uniform:0:1"]).n_ids == MAX_RUNS


def test_the_design_is_computed_per_row_without_listing_every_id():
    """A study at the limit: its design holds the draws (8 bytes per sample), not a row per id."""
    from dmservo.studies.sweep.spec import MAX_RUNS, Design

    spec = build_spec(systems=["s"], samples=MAX_RUNS // 4, seed=5, vary=["p.a=uniform:0:1", "p.c=choice:1,2"],
                      grid=["p.k=1,2", "p.f=true,false"])
    d = Design(spec)
    assert len(d) == MAX_RUNS
    small = build_spec(systems=["s"], samples=3, seed=5, vary=["p.a=uniform:0:1", "p.c=choice:1,2"],
                       grid=["p.k=1,2", "p.f=true,false"])
    assert [d[i] for i in range(12)] == design(small)  # the first draws do not depend on N
    assert d[MAX_RUNS - 1]["p.k"] == 2 and d[MAX_RUNS - 1]["p.f"] is False
    with pytest.raises(IndexError):
        d[MAX_RUNS]


def test_the_table_depends_on_seed_name_and_index_only():
    a = design(build_spec(systems=["s"], samples=50, seed=1, vary=["p.a=uniform:0:1", "p.b=normal:0:1"]))
    b = design(build_spec(systems=["s"], samples=5, seed=1, vary=["p.b=normal:0:1", "p.a=uniform:0:1",
                                                                     "p.c=choice:1,2"]))
    assert [{k: r[k] for k in ("p.a", "p.b")} for r in a[:5]] == [{k: r[k] for k in ("p.a", "p.b")} for r in b]
    c = design(build_spec(systems=["s"], samples=5, seed=2, vary=["p.a=uniform:0:1"]))
    assert [r["p.a"] for r in c] != [r["p.a"] for r in a[:5]]
    assert all(0 <= r["p.a"] < 1 for r in a)


def test_grid_ids_are_sample_major():
    spec = build_spec(systems=["s"], samples=2, seed=0, vary=["p.a=uniform:0:1"], grid=["p.k=1,2,3", "p.f=true,false"])
    rows = design(spec)
    assert spec.n_ids == len(rows) == 12
    assert [(r["p.k"], r["p.f"]) for r in rows[:6]] == [(1, True), (1, False), (2, True), (2, False), (3, True), (3, False)]
    assert len({r["p.a"] for r in rows[:6]}) == 1 and rows[6]["p.a"] != rows[0]["p.a"]
    assert build_spec(systems=["s"], grid=["p.k=1,2"]).samples == 1


# -- one drawn factor scaling several parameters ----------------------------------------------------
def test_a_scale_parses_to_one_factor_column_and_its_parameters():
    v = parse_vary("plant.F_c, plant.F_s=scale:uniform:0.5:2")
    assert (v.name, v.targets, v.sets, v.text()) == ("scale(plant.F_c,plant.F_s)", ("plant.F_c", "plant.F_s"),
                                                     ("plant.F_c", "plant.F_s"), "scale:uniform:0.5:2.0")
    spec = build_spec(systems=["s"], samples=3, vary=["plant.F_c,plant.F_s=scale:uniform:0.5:2", "plant.J_m=uniform:0.02:0.03"])
    assert spec.names == ["scale(plant.F_c,plant.F_s)", "plant.J_m"] and spec.scaled == ["plant.F_c", "plant.F_s"]
    assert spec.identity()["vary"] == {"plant.J_m": "uniform:0.02:0.03", "scale(plant.F_c,plant.F_s)": "scale:uniform:0.5:2.0"}
    from dmservo.studies.sweep.spec import parameter_kinds

    assert parameter_kinds(spec) == {"scale(plant.F_c,plant.F_s)": "float", "plant.J_m": "float", "plant.F_c": "float",
                                     "plant.F_s": "float"}
    assert parse_vary("plant.J_m=scale:choice:1,2").targets == ("plant.J_m",)  # one parameter, scaled


@pytest.mark.parametrize("text, says", [
    ("plant.F_c,plant.F_s=uniform:1:2", "several parameters share one draw only as a scale: "
                                        "plant.F_c,plant.F_s=scale:uniform:1:2"),
    ("plant.F_c,plant.F_c=scale:uniform:1:2", "a parameter is listed twice"),
    ("plant.F_c,F_s=scale:uniform:1:2", "'F_s' is not component.variable"),
    ("plant.F_c,plant.F_s=scale:uniform:0:2", "a scale needs factors > 0: uniform needs LOW > 0, got 0.0"),
    ("plant.F_c,plant.F_s=scale:normal:1:0.2", "a scale needs factors > 0: normal needs MEAN >= 10 STD, got normal:1.0:0.2"),
    ("plant.F_c,plant.F_s=scale:choice:1,-1", "a scale's choice needs numbers > 0"),
    ("plant.F_c,plant.F_s=scale:choice:1,true", "a scale's choice needs numbers > 0"),
    ("plant.F_c,plant.F_s=scale:", "no distribution given"),
])
def test_a_bad_scale_is_named_with_the_reason(text, says):
    with pytest.raises(StudySpecError) as err:
        parse_vary(text)
    assert str(err.value).startswith(f"--vary {text!r}: ") and says in str(err.value)
    assert "NAME1,NAME2,...=scale:DISTRIBUTION" in str(err.value)


def test_a_scaled_parameter_is_given_once():
    with pytest.raises(StudySpecError) as err:
        build_spec(systems=["s"], samples=2, vary=["plant.F_c,plant.F_s=scale:uniform:0.5:2", "plant.F_s=uniform:1:2"])
    assert err.value.problems == ["--vary plant.F_s: plant.F_s is already given by --vary; give each parameter once"]
    with pytest.raises(StudySpecError, match="--grid plant.F_c: plant.F_c is already given by --vary"):
        build_spec(systems=["s"], samples=2, vary=["plant.F_c,plant.F_s=scale:uniform:0.5:2"], grid=["plant.F_c=1,2"])


def test_a_scale_in_the_study_file_and_an_option_that_replaces_it(tmp_path):
    f = tmp_path / "study.toml"
    f.write_text('systems = ["sine_facac"]\nsamples = 4\n[vary]\n"plant.F_c,plant.F_s" = "scale:loguniform:0.5:2"\n'
                 '"plant.J_m" = "normal:0.028:0.003"\n')
    spec = build_spec(spec_file=f)
    assert spec == build_spec(systems=["sine_facac"], samples=4,
                              vary=["plant.F_c,plant.F_s=scale:loguniform:0.5:2", "plant.J_m=normal:0.028:0.003"])
    # an option for one of the scaled parameters replaces the file's scale of both
    replaced = build_spec(spec_file=f, vary=["plant.F_s=uniform:1.5:2"])
    assert sorted(replaced.identity()["vary"]) == ["plant.F_s", "plant.J_m"] and replaced.scaled == []


def test_a_scale_keeps_f_s_above_f_c_in_every_sample():
    """The plant refuses F_s < F_c: scaled together from the plant's own values, every draw holds,
    also where independent draws of the same ranges would cross."""
    from dmservo.studies.sweep.spec import applied
    from fmus.plant.model import PlantParameters

    nominal = {"plant.F_c": PlantParameters().F_c, "plant.F_s": PlantParameters().F_s}
    assert nominal["plant.F_s"] > nominal["plant.F_c"] > 0
    for dist in ("uniform:0.25:4", "loguniform:0.1:10", "normal:1:0.1", "choice:0.5,1,3"):
        spec = build_spec(systems=["s"], samples=1000, seed=11, vary=[f"plant.F_c,plant.F_s=scale:{dist}"])
        rows = [applied(spec, r, nominal) for r in design(spec)]
        factors = [r["scale(plant.F_c,plant.F_s)"] for r in design(spec)]
        assert all(set(r) == {"plant.F_c", "plant.F_s"} for r in rows)
        assert all(r["plant.F_s"] >= r["plant.F_c"] > 0 for r in rows), dist
        assert all(r["plant.F_c"] == nominal["plant.F_c"] * f for r, f in zip(rows, factors))
        assert len(set(factors)) > 2
    independent = build_spec(systems=["s"], samples=1000, seed=11, vary=["plant.F_c=uniform:0.25:4", "plant.F_s=uniform:0.375:6"])
    assert any(r["plant.F_s"] < r["plant.F_c"] for r in design(independent))  # what the scale avoids


def _task(system, digest, sample_id=0, **parameters):
    return {"system": system, "digest": digest, "sample_id": sample_id, "parameters": parameters,
            "stop_time": STOP_TIME, "step_size": None, "algorithm": "gauss-seidel", "divergence_bound": 10.0}


# ----------------------------------------------------------------------------------------------
# The command line
# ----------------------------------------------------------------------------------------------
def _dmservo(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "dmservo.cli", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=300)


@pytest.mark.parametrize("args, says", [
    (["--workers", "-1"], "--workers -1: expected a whole number >= 1 of local worker processes, got -1"),
    (["--workers", "0"], "--workers 0: expected a whole number >= 1 of local worker processes, got 0"),
    (["--scheduler", "notaurl"], "--scheduler notaurl: not a scheduler address (missing port number in address "
                                 "'notaurl'); expected e.g. tcp://host:8786"),
    (["--scheduler", "tcp://no-such-host.invalid:8786"], "--scheduler tcp://no-such-host.invalid:8786: cannot resolve "
                                                         "its host"),
    (["--samples", "99999999999999999999999"], "samples = 99999999999999999999999: the study would have 1e+23 runs"),
    (["--vary", "plant.J_m=uniform:-1e308:1e308"], "uniform needs HIGH - LOW to be a finite number"),
])
def test_cli_bad_options_are_one_line_before_anything_runs(tmp_path, args, says):
    r = _dmservo("sweep", "--system", "sine_acac", "--build-dir", str(tmp_path / "never-built"),
                 "--output-file", str(tmp_path / "x.parquet"), *(["--samples", "2"] if "--samples" not in args else []),
                 *args)
    assert r.returncode == 1, r.stdout
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("dmservo sweep: error: ") and says in lines[0], r.stderr
    assert not (tmp_path / "never-built").exists() and list(tmp_path.iterdir()) == []


def test_cli_bad_vary_is_one_clear_error():
    r = _dmservo("sweep", "--system", "sine_acac", "--samples", "2", "--vary", "plant.alpha=uniform:0.6:0.2")
    assert r.returncode == 1
    assert r.stderr.strip().splitlines() == [
        "dmservo sweep: error: --vary 'plant.alpha=uniform:0.6:0.2': uniform needs LOW < HIGH, got LOW = 0.6, "
        "HIGH = 0.2; expected NAME=uniform:LOW:HIGH | NAME=loguniform:LOW:HIGH | NAME=normal:MEAN:STD | "
        "NAME=choice:V1,V2,... | NAME1,NAME2,...=scale:DISTRIBUTION"]


def test_one_writer_per_output_file(tmp_path):
    from dmservo.studies.sweep import ResultStore, StudyBusyError

    a, b = ResultStore(tmp_path / "x.parquet", None, {}), ResultStore(tmp_path / "x.parquet", None, {})
    a.lock()
    with pytest.raises(StudyBusyError, match="is being written by another dmservo sweep"):
        b.lock()
    a.unlock()
    b.lock()
    b.unlock()
    assert list(tmp_path.iterdir()) == []


LOCK_STRESS = """
import fcntl, os, sys, time
from dmservo.studies.sweep import ResultStore, StudyBusyError
out, marker, n = sys.argv[1], sys.argv[2], int(sys.argv[3])
_flock = fcntl.flock
def slow_flock(fd, op):  # a process preempted between opening the lock file and locking it
    time.sleep(0.001)
    return _flock(fd, op)
fcntl.flock = slow_flock
store = ResultStore(out, None, {})
taken = overlaps = 0
while taken < n:
    try:
        store.lock()
    except StudyBusyError:
        time.sleep(0.0005)
        continue
    taken += 1
    try:
        os.close(os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
    except FileExistsError:
        overlaps += 1  # another process holds the lock too
    else:
        time.sleep(0.0002)
        os.unlink(marker)
    store.unlock()
print(overlaps)
"""


def test_the_output_lock_has_one_holder_under_contention(tmp_path):
    """4 processes x 150 acquisitions each: never two holders at once (the lock file is removed
    at each unlock while others have it open, about to lock it)."""
    args = [str(tmp_path / "x.parquet"), str(tmp_path / "holder"), "150"]
    procs = [subprocess.Popen([sys.executable, "-c", LOCK_STRESS, *args], stdout=subprocess.PIPE, text=True)
             for _ in range(4)]
    overlaps = [int(p.communicate(timeout=600)[0]) for p in procs]
    assert all(p.returncode == 0 for p in procs)
    assert overlaps == [0, 0, 0, 0]
    assert list(tmp_path.iterdir()) == []


# ----------------------------------------------------------------------------------------------
# The result store on resuming: damaged or missing files (no FMU, no Dask)
# ----------------------------------------------------------------------------------------------
def _store(out: Path, seed: int = 0):
    from dmservo.studies.sweep import FORMAT, ResultStore, table_schema
    from dmservo.studies.sweep.spec import identity_json

    spec = build_spec(systems=["s"], samples=4, seed=seed, vary=["p.a=uniform:0:1"])
    schema = table_schema(spec, ["m"])
    meta = {"format": FORMAT, "identity": spec.identity(), "samples": spec.samples, "ssp_sha256": {"s": "0" * 64},
            "columns": schema.names}
    meta["fingerprint"] = identity_json(meta)
    return ResultStore(out, schema, meta)


def _rows_of(ids):
    return [{"system": "s", "sample_id": i, "p.a": 0.5, "status": "ok", "reason": None, "max_abs_e": 0.1,
             "m": 1.0, "elapsed_s": 0.0} for i in ids]


def test_a_corrupt_part_is_set_aside_and_its_runs_redone(tmp_path, caplog):
    out = tmp_path / "x.parquet"
    store = _store(out)
    store.start()
    store.append(_rows_of([0, 1]))
    bad = store.parts / "part-000002.parquet"
    bad.write_bytes(b"PAR1 not really")
    again = _store(out)
    again.check()
    with caplog.at_level("WARNING", logger="dmservo.studies.sweep"):
        assert again.done() == {("s", 0), ("s", 1)}
    aside = tmp_path / "x.parquet.parts-corrupt" / "part-000002.parquet"
    assert aside.read_bytes() == b"PAR1 not really" and not bad.exists()
    assert f"{bad} cannot be read" in caplog.text and f"set aside as {aside}; its runs are run again" in caplog.text
    again.start()
    again.append(_rows_of([2, 3]))
    assert again.consolidate(["s"]).column("sample_id").to_pylist() == [0, 1, 2, 3]


def test_a_part_cut_short_is_removed_and_a_failed_write_leaves_no_part(tmp_path, monkeypatch):
    out = tmp_path / "x.parquet"
    store = _store(out)
    store.start()
    store.append(_rows_of([0]))
    cut_short = store.parts / ".part-000002.parquet.0123abcd.partial"  # its writer was killed
    cut_short.write_bytes(b"PAR1 half a file")
    again = _store(out)
    again.check()
    again.start()
    assert sorted(p.name for p in again.parts.iterdir()) == ["meta.json", "part-000001.parquet"]

    def disk_full(table, where, **kwargs):
        Path(where).write_bytes(b"PAR1 half")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(pq, "write_table", disk_full)
    with pytest.raises(OSError, match="No space left on device"):
        again.append(_rows_of([1]))
    monkeypatch.undo()
    assert sorted(p.name for p in again.parts.iterdir()) == ["meta.json", "part-000001.parquet"]
    assert again.done() == {("s", 0)}
    again.append(_rows_of([1]))
    assert again.consolidate(["s"]).column("sample_id").to_pylist() == [0, 1]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.parquet"]


def test_a_corrupt_meta_json_is_named(tmp_path):
    from dmservo.studies.sweep import StudyMismatchError

    out = tmp_path / "x.parquet"
    store = _store(out)
    store.start()
    store.append(_rows_of([0]))
    (store.parts / "meta.json").write_bytes(b"\x00\xff{garbage")
    with pytest.raises(StudyMismatchError) as err:
        _store(out).check()
    assert str(err.value).startswith(f"{store.parts / 'meta.json'}: not a valid record of the study")
    assert "delete it to check against the part files' own record" in str(err.value)


def test_a_deleted_meta_json_still_checks_the_study(tmp_path):
    from dmservo.studies.sweep import StudyMismatchError

    out = tmp_path / "x.parquet"
    store = _store(out, seed=1)
    store.start()
    store.append(_rows_of([0, 1]))
    (store.parts / "meta.json").unlink()
    with pytest.raises(StudyMismatchError, match="seed: 1 there, 2 here"):
        _store(out, seed=2).check()
    same = _store(out, seed=1)
    same.check()  # the same study resumes from its parts' own record
    assert same.done() == {("s", 0), ("s", 1)}
    # parts that carry no record at all (written by hand, or by an older version) are refused
    pq.write_table(pq.read_table(store.parts / "part-000001.parquet").replace_schema_metadata(None),
                   store.parts / "part-000001.parquet")
    with pytest.raises(StudyMismatchError, match=r"holds part files but no meta\.json: cannot check that they belong"):
        _store(out, seed=1).check()


def test_run_sample_lets_an_interrupt_through(monkeypatch):
    import dmservo.studies.sweep as sweep
    from dmservo.studies.sweep import worker

    def interrupted(digest):
        raise KeyboardInterrupt

    monkeypatch.setattr(worker, "system_folder", interrupted)  # what run_sample calls
    with pytest.raises(KeyboardInterrupt):
        sweep.run_sample(_task("sine_acac", "0" * 64))
    assert sweep.run_task(_task("sine_acac", "0" * 64))["status"] == sweep.INTERRUPTED


