"""``dmservo sweep``: the study spec and its errors, the sample table, one run in-process, and
studies on real Dask clusters (determinism across worker counts, resume, a killed worker, a
sample the FMU refuses).

On the built FMUs; the tests that build nothing are in ``tests/unit/test_sweep.py``.
"""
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
from test_sweep import STOP_TIME, _dmservo, _task, pq  # noqa: F401 (fixtures)

from dmservo.studies.sweep.spec import StudySpecError, build_spec

#: the study of the Dask tests: 2 systems x 4 sample ids, one of the choices the FMU refuses
STUDY = dict(systems=["sine_acac", "step_facac"], samples=4, seed=3, stop_time=STOP_TIME,
             vary=["plant.J_m=choice:0.028,-1", "plant.w=uniform:20:60"])


FMU_REFUSES = "FmuInputError: J_m = -1.0 is outside the allowed range"


# ----------------------------------------------------------------------------------------------
# Runs through the FMUs
# ----------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def build_dir(built_fmus) -> Path:
    """The session's build folder (FMUs and SSPs)."""
    out = next(iter(built_fmus.values())).parent.parent
    assert (out / "ssp" / "sine_acac.ssp").is_file()
    return out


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
    from orchestrator import modeldescription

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
