"""``dmservo sweep``: the study spec and its errors, the sample table, one run in-process, and
studies on real Dask clusters (determinism across worker counts, resume, a killed worker, a
sample the FMU refuses)."""
from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dmservo.studies.sweep.spec import StudySpecError, build_spec, design, parse_grid, parse_vary

pytest.importorskip("distributed")
pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")

#: short runs: 2 s of each system is enough for every code path (the metrics after the 5 s
#: disturbance are then nan, which the summary must carry)
STOP_TIME = 2.0
#: the study of the Dask tests: 2 systems x 4 sample ids, one of the choices the FMU refuses
STUDY = dict(systems=["sine_acac", "step_facac"], samples=4, seed=3, stop_time=STOP_TIME,
             vary=["plant.J_m=choice:0.028,-1", "plant.w=uniform:20:60"])
FMU_REFUSES = "FmuInputError: J_m = -1.0 is outside the allowed range"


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
    from dmservo_plant.model import PlantParameters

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


# ----------------------------------------------------------------------------------------------
# Runs through the FMUs
# ----------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def build_dir(built_fmus) -> Path:
    """The session's build folder (FMUs and SSPs)."""
    out = next(iter(built_fmus.values())).parent.parent
    assert (out / "ssp" / "sine_acac.ssp").is_file()
    return out


def _task(system, digest, sample_id=0, **parameters):
    return {"system": system, "digest": digest, "sample_id": sample_id, "parameters": parameters,
            "stop_time": STOP_TIME, "step_size": None, "algorithm": "gauss-seidel", "divergence_bound": 10.0}


@pytest.mark.integration
def test_one_run_in_process_ok_failed_diverged(build_dir):
    from dmservo.studies.sweep import register_ssp, resolve_systems, run_sample

    (sine,) = resolve_systems(["sine_facac"], build_dir)
    register_ssp(sine.digest, sine.data)
    ok = run_sample(_task("sine_facac", sine.digest, **{"plant.w": 40.0}))
    assert ok["status"] == "ok" and ok["reason"] is None
    assert 0 < ok["metrics"]["rms_error_before"] < 0.05 and math.isnan(ok["metrics"]["rms_error_after"])
    failed = run_sample(_task("sine_facac", sine.digest, **{"plant.J_m": -1.0}))
    assert failed["status"] == "failed" and FMU_REFUSES in failed["reason"]
    assert failed["reason"].startswith("SimulationError: component 'plant' failed at t = 0.0 s")
    diverged = run_sample({**_task("sine_facac", sine.digest), "divergence_bound": 1e-3})
    assert diverged["status"] == "diverged"
    assert diverged["reason"].startswith("|theta_m - theta_ref| = ") and "> 0.001 rad at t = " in diverged["reason"]


@pytest.mark.integration
def test_preflight_names_the_offending_item(build_dir, tmp_path):
    from dmservo.studies.sweep import run_study

    spec = build_spec(systems=["sine_acac"], samples=2, vary=["plant.nope=uniform:0:1", "scenario.reference=uniform:0:1",
                                                              "controller.feedforward=choice:maybe"],
                      step_size=0.003)
    with pytest.raises(StudySpecError) as err:
        run_study(spec, tmp_path / "x.parquet", build_dir=build_dir, progress=False, log=lambda m: None)
    p = err.value.problems
    assert "--vary plant.nope=uniform:0.0:1.0: system sine_acac: component 'plant' has no variable 'nope'" in p
    assert any(x.startswith("--vary scenario.reference=uniform:0.0:1.0: system sine_acac: scenario.reference is "
                            "Integer, and uniform draws real numbers") for x in p)
    assert any(x.startswith("--vary controller.feedforward=choice:maybe: system sine_acac: feedforward is Boolean")
               for x in p)
    assert any(x.startswith("--stop-time/--step-size: system sine_acac: stop time - start time = 10.0 s is not a "
                            "whole number of steps of 0.003 s") for x in p)
    assert not (tmp_path / "x.parquet").exists()


def _rows(table) -> list[dict]:
    """The table without its one non-deterministic column."""
    return [{k: v for k, v in r.items() if k != "elapsed_s"} for r in table.to_pylist()]


def _same(a, b) -> bool:
    def norm(x):
        return "nan" if isinstance(x, float) and math.isnan(x) else x
    return [{k: norm(v) for k, v in r.items()} for r in a] == [{k: norm(v) for k, v in r.items()} for r in b]


@pytest.fixture(scope="module")
def reference(build_dir, tmp_path_factory):
    """The study on 1 local worker: (output file, table)."""
    from dmservo.studies.sweep import run_study

    out = tmp_path_factory.mktemp("sweep1") / "study.parquet"
    outcome = run_study(build_spec(**STUDY), out, workers=1, build_dir=build_dir, progress=False, log=lambda m: None)
    assert outcome.workers == 1 and outcome.ran == 8
    return out, outcome.table


@pytest.mark.integration
@pytest.mark.slow
def test_same_table_with_1_and_2_workers(reference, build_dir, tmp_path):
    from dmservo.studies.sweep import run_study

    out1, t1 = reference
    outcome = run_study(build_spec(**STUDY), tmp_path / "two.parquet", workers=2, build_dir=build_dir,
                        progress=False, log=lambda m: None)
    assert outcome.workers == 2
    assert _same(_rows(outcome.table), _rows(t1))
    rows = t1.to_pylist()
    assert [(r["system"], r["sample_id"]) for r in rows] == [(s, i) for s in STUDY["systems"] for i in range(4)]
    refused = [r for r in rows if r["plant.J_m"] == -1.0]
    assert refused and all(r["status"] == "failed" and FMU_REFUSES in r["reason"] for r in refused)
    assert all(r["status"] == "ok" for r in rows if r["plant.J_m"] == 0.028)
    # the summary file and the plot
    summary = json.loads(out1.with_name("study.summary.json").read_text())
    s = summary["systems"]["sine_acac"]
    assert s["runs"] == 4 and s["ok"] + s["failed"] == 4 and s["success_rate"] == s["ok"] / 4
    assert s["metrics"]["rms_error_before"]["n"] == s["ok"]
    assert out1.with_suffix(".png").stat().st_size > 1000


@pytest.mark.integration
@pytest.mark.slow
def test_resume_after_interruptions(reference, build_dir, tmp_path):
    from dmservo.studies.sweep import StudyMismatchError, run_study

    ref_file, ref = reference
    # 1. killed hard after 3 runs were written: only a part file and the meta data are on disk
    out = tmp_path / "resumed.parquet"
    parts = out.with_name(out.name + ".parts")
    parts.mkdir()
    meta = json.loads(pq.read_schema(ref_file).metadata[b"dmservo.studies.sweep"])
    (parts / "meta.json").write_text(json.dumps(meta))
    pq.write_table(ref.slice(0, 3).replace_schema_metadata(None), parts / "part-000001.parquet")
    (parts / ".part-000002.parquet.0123abcd.partial").write_bytes(b"half a file")  # a write cut short
    outcome = run_study(build_spec(**STUDY), out, workers=2, build_dir=build_dir, progress=False, log=lambda m: None)
    assert (outcome.skipped, outcome.ran) == (3, 5)
    assert _same(_rows(outcome.table), _rows(ref)) and not parts.exists()

    # 2. interrupted (Ctrl-C) after the first batch: what is done is kept, the rerun does the rest
    out2 = tmp_path / "ctrl_c.parquet"

    def interrupt(n):
        raise KeyboardInterrupt

    first = run_study(build_spec(**STUDY), out2, workers=2, build_dir=build_dir, progress=False, log=lambda m: None,
                      on_batch=interrupt)
    assert first.interrupted and 1 <= first.table.num_rows < 8
    second = run_study(build_spec(**STUDY), out2, workers=2, build_dir=build_dir, progress=False, log=lambda m: None)
    assert second.skipped == first.table.num_rows and second.ran == 8 - first.table.num_rows
    assert _same(_rows(second.table), _rows(ref))

    # 3. nothing left to do
    third = run_study(build_spec(**STUDY), out2, build_dir=build_dir, progress=False, log=lambda m: None)
    assert (third.ran, third.skipped) == (0, 8)

    # 4. another study on the same file is refused, naming what differs
    with pytest.raises(StudyMismatchError) as err:
        run_study(build_spec(**{**STUDY, "seed": 4, "vary": ["plant.J_m=choice:0.028,-1", "plant.w=uniform:20:61"]}),
                  out2, build_dir=build_dir, progress=False, log=lambda m: None)
    msg = str(err.value)
    assert "holds the results of another study, not resumed" in msg
    assert "seed: 3 there, 4 here" in msg and '"plant.w": "uniform:20.0:60.0"' in msg
    with pytest.raises(StudyMismatchError, match="holds 4 samples, this study asks for 2"):
        run_study(build_spec(**{**STUDY, "samples": 2}), out2, build_dir=build_dir, progress=False, log=lambda m: None)


@pytest.mark.integration
@pytest.mark.slow
def test_a_killed_worker_loses_nothing(reference, build_dir, tmp_path):
    """An existing cluster by address (--scheduler); one of its worker processes is killed mid-study."""
    from dask.distributed import Client, LocalCluster

    from dmservo.studies.sweep import run_study

    _, ref = reference
    killed = []
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster, \
            Client(cluster) as client:
        pids = list(client.run(os.getpid).values())

        def kill_one(n_written):
            if not killed:
                os.kill(pids[0], signal.SIGKILL)  # the worker process itself, not its nanny
                killed.append(n_written)

        outcome = run_study(build_spec(**STUDY), tmp_path / "k.parquet", scheduler=cluster.scheduler_address,
                            build_dir=build_dir, progress=False, log=lambda m: None, on_batch=kill_one)
        # the scheduler took tasks back from the dead worker and ran them elsewhere
        taken_back = client.run_on_scheduler(lambda dask_scheduler: [
            str(t[0]) for t in dask_scheduler.transition_log
            if str(t[0]).startswith("dmservo-sample-") and t[1] == "processing" and t[2] in ("released", "waiting")])
    assert killed and killed[0] < 8 and taken_back
    keys = [(r["system"], r["sample_id"]) for r in outcome.table.to_pylist()]
    assert len(keys) == len(set(keys)) == 8
    assert _same(_rows(outcome.table), _rows(ref))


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


@pytest.mark.integration
@pytest.mark.slow
def test_cli_study_file(build_dir, tmp_path):
    spec = tmp_path / "study.toml"
    spec.write_text('systems = ["sine_facac"]\nsamples = 2\nseed = 1\nstop_time = 1.0\nworkers = 1\n'
                    '[vary]\n"plant.w" = "uniform:30:50"\n')
    r = _dmservo("sweep", "--spec", str(spec), "--output-file", str(tmp_path / "s.parquet"), "--build-dir",
                 str(build_dir), "--no-progress")
    assert r.returncode == 0, r.stderr
    assert "study: 1 system (sine_facac) x 2 sample ids = 2 runs, seed 1" in r.stdout
    assert re.search(r"^sine_facac +2 +2 +0 +0 +100\.0% +0$", r.stdout, re.M), r.stdout
    assert pq.read_table(tmp_path / "s.parquet").num_rows == 2


@pytest.mark.integration
@pytest.mark.slow
def test_cli_ctrl_c_keeps_what_is_done_and_the_rerun_resumes(build_dir, tmp_path):
    import time

    out = tmp_path / "i.parquet"
    args = [sys.executable, "-m", "dmservo.cli", "sweep", "--system", "sine_facac", "--samples", "40", "--vary",
            "plant.w=uniform:30:60", "--stop-time", str(STOP_TIME), "--output-file", str(out), "--build-dir",
            str(build_dir), "--no-progress", "--no-plot", "--workers", "1"]
    # SIGINT back to its default in the child: a CI shell may start us with it ignored
    p = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    parts = out.with_name(out.name + ".parts")
    deadline = time.monotonic() + 120
    while not list(parts.glob("part-*.parquet")) and time.monotonic() < deadline and p.poll() is None:
        time.sleep(0.05)
    p.send_signal(signal.SIGINT)
    stdout, _ = p.communicate(timeout=60)
    assert p.returncode == 130, stdout
    m = re.search(r"interrupted: (\d+) of 40 runs stored; rerun the same command to resume", stdout)
    assert m, stdout
    kept = int(m.group(1))
    assert 1 <= kept < 40 and pq.read_table(out).num_rows == kept
    r = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert f"{kept} already in {out}, {40 - kept} to run" in r.stdout
    keys = pq.read_table(out, columns=["sample_id"]).column("sample_id").to_pylist()
    assert sorted(keys) == list(range(40))


@pytest.mark.integration
@pytest.mark.slow
def test_ctrl_c_at_a_terminal_stops_the_study_as_an_interrupt(build_dir, tmp_path):
    """A terminal's Ctrl-C reaches the whole process group, workers too: the
    study stops as interrupted, nothing is stored as failed, no worker prints a traceback."""
    import time

    out = tmp_path / "g.parquet"
    args = [sys.executable, "-m", "dmservo.cli", "sweep", "--system", "sine_facac", "--samples", "40", "--vary",
            "plant.w=uniform:30:60", "--stop-time", str(STOP_TIME), "--output-file", str(out), "--build-dir",
            str(build_dir), "--no-progress", "--no-plot", "--workers", "2"]
    p = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    parts = out.with_name(out.name + ".parts")
    deadline = time.monotonic() + 120
    while not list(parts.glob("part-*.parquet")) and time.monotonic() < deadline and p.poll() is None:
        time.sleep(0.05)
    os.killpg(p.pid, signal.SIGINT)
    stdout, _ = p.communicate(timeout=60)
    assert p.returncode == 130, stdout
    assert "Traceback" not in stdout and "KeyboardInterrupt" not in stdout, stdout
    assert re.search(r"interrupted: \d+ of 40 runs stored; rerun the same command to resume", stdout), stdout
    assert set(pq.read_table(out, columns=["status"]).column("status").to_pylist()) == {"ok"}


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


# ----------------------------------------------------------------------------------------------
# Hardening: metrics by scenario, no plot claimed, interrupts, clusters without
# workers or without dmservo, integers beyond 32 bits
# ----------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def one_worker():
    """A client of a LocalCluster with one worker process (shared by the tests below)."""
    from dask.distributed import Client, LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster, \
            Client(cluster, set_as_default=False) as client:
        yield client


@pytest.mark.integration
def test_metrics_follow_the_scenario_not_the_file_name(build_dir, tmp_path, one_worker):
    from dmservo.studies.sweep import run_study

    renamed = tmp_path / "stepper_sine.ssp"  # a sine system whose name says step
    renamed.write_bytes((build_dir / "ssp" / "sine_facac.ssp").read_bytes())
    out = run_study(build_spec(systems=[str(renamed)], stop_time=STOP_TIME), tmp_path / "a.parquet", client=one_worker,
                    build_dir=build_dir, progress=False, log=lambda m: None)
    (row,) = out.table.to_pylist()
    assert row["status"] == "ok" and 0 < row["rms_error_before"] < 0.05
    assert "overshoot" not in row and "settling_time" not in row
    # the scenario varied: each run gets the metrics of its own reference
    out = run_study(build_spec(systems=["sine_facac"], grid=["scenario.reference=0,1"], stop_time=6.0),
                    tmp_path / "b.parquet", client=one_worker, build_dir=build_dir, progress=False, log=lambda m: None)
    step, sines = out.table.to_pylist()
    assert (step["scenario.reference"], sines["scenario.reference"]) == (0, 1)
    assert step["overshoot"] is not None and step["rms_error_before"] is None
    assert sines["rms_error_before"] is not None and sines["overshoot"] is None
    assert set(out.summary["systems"]["sine_facac"]["metrics"]) >= {"overshoot", "rms_error_before"}


@pytest.mark.integration
def test_a_scale_multiplies_each_systems_own_values(build_dir, tmp_path, one_worker):
    from dmservo.studies.sweep import run_study

    spec = build_spec(systems=["sine_facac", "sine_facac_preloaded"], samples=3, seed=4, stop_time=0.5,
                      vary=["plant.F_c,plant.F_s=scale:uniform:0.5:2", "plant.w=scale:uniform:0.8:1.2"])
    out = run_study(spec, tmp_path / "s.parquet", client=one_worker, build_dir=build_dir, progress=False,
                    log=lambda m: None)
    rows = out.table.to_pylist()
    assert len(rows) == 6 and all(r["status"] == "ok" for r in rows)
    w0 = {"sine_facac": 5.0, "sine_facac_preloaded": 50.0}  # the plant's default and the preloaded regime's
    for r in rows:
        f, g = r["scale(plant.F_c,plant.F_s)"], r["scale(plant.w)"]
        assert r["plant.F_c"] == 1.0 * f and r["plant.F_s"] == 1.5 * f and r["plant.F_s"] >= r["plant.F_c"]
        assert r["plant.w"] == w0[r["system"]] * g
    # both systems ran the same factors (common random numbers)
    by_id = {}
    for r in rows:
        by_id.setdefault(r["sample_id"], set()).add(r["scale(plant.F_c,plant.F_s)"])
    assert all(len(v) == 1 for v in by_id.values())


@pytest.mark.integration
def test_a_scale_of_what_cannot_be_scaled_is_refused_before_running(build_dir, tmp_path):
    from dmservo.studies.sweep import run_study

    spec = build_spec(systems=["sine_facac"], samples=2, vary=["plant.F_c,plant.Fs=scale:uniform:0.5:2",
                                                               "plant.backlash_model,plant.k_a=scale:uniform:0.5:2",
                                                               "plant.theta_m_0=scale:uniform:0.5:2"])
    with pytest.raises(StudySpecError) as err:
        run_study(spec, tmp_path / "x.parquet", build_dir=build_dir, progress=False, log=lambda m: None)
    assert err.value.problems == [
        "--vary plant.F_c,plant.Fs=scale:uniform:0.5:2.0: system sine_facac: component 'plant' has no variable 'Fs'; "
        "did you mean 'F_s'?",
        "--vary plant.backlash_model,plant.k_a=scale:uniform:0.5:2.0: system sine_facac: plant.backlash_model is "
        "Integer: a scale multiplies Reals",
        "--vary plant.theta_m_0=scale:uniform:0.5:2.0: system sine_facac: plant.theta_m_0 is 0.0 in this system, so a "
        "scale would leave it there",
    ]
    assert not (tmp_path / "x.parquet").exists()


@pytest.mark.integration
def test_each_row_says_whether_its_run_limit_cycles_and_pairs_are_compared(build_dir, tmp_path, one_worker):
    """The limit-cycle column (the detector of dmservo.studies.metrics) on a known cycle, the step with bias
    w x 0.5, and on the nominal step; ACAC and FACAC on the same plants are compared pair by pair."""
    from dmservo.studies.sweep import run_study

    said = []
    out = run_study(build_spec(systems=["step_acac", "step_facac"], grid=["plant.w=2.5,5"], step_size=0.01),
                    tmp_path / "c.parquet", client=one_worker, build_dir=build_dir, progress=False, log=said.append)
    rows = {(r["system"], r["plant.w"]): r for r in out.table.to_pylist()}
    for system in ("step_acac", "step_facac"):
        assert rows[system, 2.5]["limit_cycle"] == 1.0 and rows[system, 2.5]["cycle_period"] == pytest.approx(0.28, abs=0.02)
        assert rows[system, 5.0]["limit_cycle"] == 0.0
        assert out.summary["systems"][system]["limit_cycles"] == 1
    paired = {r["metric"]: r for r in out.summary["paired"]}
    # one plant cycles (left out); on the other the two laws' runs are identical (the paper's step)
    assert (paired["settling_time"]["plants"], paired["settling_time"]["cycling"], paired["settling_time"]["identical"]) == (2, 1, 1)
    assert any("FACAC better" in m for m in said)
    assert (tmp_path / "c.paired.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.integration
def test_no_plot_is_claimed_when_none_was_written(build_dir, tmp_path, one_worker):
    from dmservo.studies.sweep import run_study

    said = []
    out = run_study(build_spec(systems=["sine_acac"], grid=["plant.J_m=-1"], stop_time=STOP_TIME),
                    tmp_path / "f.parquet", client=one_worker, build_dir=build_dir, progress=False, log=said.append)
    assert [r["status"] for r in out.table.to_pylist()] == ["failed"]
    assert out.plot_file is None and not (tmp_path / "f.png").exists()
    assert "no plot: no run is ok" in said
    assert not any("; plot: " in m for m in said)


@pytest.mark.integration
def test_an_interrupt_in_a_worker_is_not_stored_as_a_failed_run(build_dir, tmp_path, monkeypatch):
    """Worker threads in this process, so that the run can be interrupted from here."""
    from dask.distributed import Client, LocalCluster

    import dmservo.studies.sweep as sweep
    from dmservo.studies.sweep import worker

    real = worker.run_sample

    def interrupted_at_2(task):
        if task["sample_id"] == 2:
            raise KeyboardInterrupt
        return real(task)

    spec = build_spec(systems=["sine_acac"], samples=4, seed=3, vary=["plant.w=uniform:20:60"], stop_time=1.0)
    out = tmp_path / "i.parquet"
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=":0") as cluster, \
            Client(cluster, set_as_default=False) as client:
        monkeypatch.setattr(worker, "run_sample", interrupted_at_2)  # what run_task calls
        first = sweep.run_study(spec, out, client=client, build_dir=build_dir, progress=False, log=lambda m: None)
        monkeypatch.setattr(worker, "run_sample", real)
        rows = first.table.to_pylist()
        assert first.interrupted and 2 not in [r["sample_id"] for r in rows]
        assert all(r["status"] == "ok" for r in rows)
        second = sweep.run_study(spec, out, client=client, build_dir=build_dir, progress=False, log=lambda m: None)
    assert not second.interrupted and second.ran == 4 - len(rows)
    assert sorted(r["sample_id"] for r in second.table.to_pylist()) == [0, 1, 2, 3]


def test_run_sample_lets_an_interrupt_through(monkeypatch):
    import dmservo.studies.sweep as sweep
    from dmservo.studies.sweep import worker

    def interrupted(digest):
        raise KeyboardInterrupt

    monkeypatch.setattr(worker, "system_folder", interrupted)  # what run_sample calls
    with pytest.raises(KeyboardInterrupt):
        sweep.run_sample(_task("sine_acac", "0" * 64))
    assert sweep.run_task(_task("sine_acac", "0" * 64))["status"] == sweep.INTERRUPTED


@pytest.mark.integration
def test_a_cluster_without_workers_is_an_error_not_a_hang(build_dir, tmp_path, monkeypatch):
    from dask.distributed import Client, LocalCluster

    import dmservo.studies.sweep as sweep
    from dmservo.studies.sweep import execution

    monkeypatch.setattr(execution, "WAIT_FOR_WORKERS_S", 0.5)  # what check_workers reads
    with LocalCluster(n_workers=0, processes=True, dashboard_address=":0") as cluster, \
            Client(cluster, set_as_default=False) as client:
        with pytest.raises(RuntimeError, match=r"the Dask cluster has no worker \(waited 0.5 s\); start workers"):
            sweep.run_study(build_spec(systems=["sine_acac"], stop_time=STOP_TIME), tmp_path / "w.parquet",
                            client=client, build_dir=build_dir, progress=False, log=lambda m: None)


WORKER_WITHOUT_DMSERVO = """
import sys
sys.modules["dmservo"] = None  # as if it were not installed: import dmservo fails
from distributed.cli.dask_worker import main
sys.argv = ["dask worker", sys.argv[1], "--nthreads", "1", "--no-nanny", "--no-dashboard"]
main()
"""


@pytest.mark.integration
@pytest.mark.slow
def test_a_worker_without_dmservo_is_named(build_dir, tmp_path):
    from dask.distributed import Client, LocalCluster

    from dmservo.studies.sweep import run_study

    with LocalCluster(n_workers=0, processes=True, dashboard_address=":0") as cluster, \
            Client(cluster, set_as_default=False) as client:
        worker = subprocess.Popen([sys.executable, "-c", WORKER_WITHOUT_DMSERVO, cluster.scheduler_address],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            client.wait_for_workers(1, timeout=120)
            with pytest.raises(RuntimeError) as err:
                run_study(build_spec(systems=["sine_acac"], stop_time=STOP_TIME), tmp_path / "n.parquet",
                          scheduler=cluster.scheduler_address, build_dir=build_dir, progress=False, log=lambda m: None)
        finally:
            worker.terminate()
            worker.wait(timeout=60)
    msg = str(err.value)
    assert msg.startswith("dmservo must be installed on every Dask worker, in the same version as here")
    assert "not installed on tcp://" in msg and "\n" not in msg


@pytest.mark.integration
def test_integers_beyond_32_bits_are_refused_before_running(build_dir, tmp_path):
    """The sweep checks its values with the orchestrator's parameter resolution (``convert``)."""
    from dmservo.studies.sweep import run_study
    from dmservo_orchestrator import modeldescription

    if not hasattr(modeldescription, "integer_range_problem"):
        pytest.skip("needs the orchestrator's fmi2Integer range check (parameters.convert)")
    for how, value in ((dict(grid=["scenario.reference=4294967296"]), 4294967296),
                       (dict(samples=2, vary=["scenario.reference=choice:0,-2147483649"]), -2147483649)):
        with pytest.raises(StudySpecError) as err:
            run_study(build_spec(systems=["sine_acac"], stop_time=STOP_TIME, **how), tmp_path / "r.parquet",
                      build_dir=build_dir, progress=False, log=lambda m: None)
        (problem,) = err.value.problems
        assert problem.startswith(f"{'--grid' if 'grid' in how else '--vary'} scenario.reference=")
        assert "system sine_acac: " in problem and f"{value} is outside the range of fmi2Integer" in problem, problem
        assert not (tmp_path / "r.parquet").exists()


@pytest.mark.integration
@pytest.mark.slow
def test_a_killed_workers_files_are_removed(build_dir, tmp_path, monkeypatch):
    """Workers keep every file in their scratch folder; one killed mid-study leaves its FMU
    folders there, and the worker that replaces it removes them; a dead worker's folder from an
    earlier study is removed too, a live one's is kept."""
    import fcntl

    from dask.distributed import Client, LocalCluster

    from dmservo.studies.sweep import SCRATCH_PREFIX, run_study

    shared = tmp_path / "tmp"
    shared.mkdir()
    shared.chmod(0o1777)
    monkeypatch.setenv("TMPDIR", str(shared))  # the worker processes inherit it
    root = shared / f"{SCRATCH_PREFIX}-{os.getuid()}"
    root.mkdir(mode=0o700)
    dead = root / "w999999-earlier"
    (dead / "tmp" / "dmservo_fmu_plant_x").mkdir(parents=True)
    (dead / ".alive").write_text("")
    alive = root / "w999998-alive"
    alive.mkdir()
    fd = os.open(alive / ".alive", os.O_RDWR | os.O_CREAT)
    fcntl.flock(fd, fcntl.LOCK_EX)
    killed = []
    try:
        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster, \
                Client(cluster, set_as_default=False) as client:
            pids = list(client.run(os.getpid).values())

            def kill_one(n_written):
                if not killed:
                    folders = list(root.glob(f"w{pids[0]}-*"))
                    os.kill(pids[0], signal.SIGKILL)
                    killed.append(folders)
                    # the nanny's new worker cleans up when the study's plugin is set up on it: wait
                    # for it here, while the study runs (on a loaded machine the study could end first)
                    for _ in range(600):
                        try:
                            now = set(client.run(os.getpid).values())
                        except Exception:  # noqa: BLE001 - the dying worker is still listed
                            now = set()
                        if len(now) == 2 and pids[0] not in now:
                            break
                        time.sleep(0.2)

            outcome = run_study(build_spec(**STUDY), tmp_path / "k.parquet", client=client, build_dir=build_dir,
                                progress=False, log=lambda m: None, on_batch=kill_one)
            assert outcome.table.num_rows == 8
            client.wait_for_workers(2, timeout=120)  # the nanny's new worker: its start cleans up
            client.run(lambda: None)  # and its plugins are set up
            assert killed and killed[0] and not any(f.exists() for f in killed[0]), "the killed worker's files stay"
            assert not dead.exists() and alive.is_dir()
        # the cluster closed: its workers removed their own folders
        assert sorted(p.name for p in root.iterdir()) == [alive.name]
        assert not [p for p in shared.iterdir() if p != root], list(shared.iterdir())
    finally:
        os.close(fd)
