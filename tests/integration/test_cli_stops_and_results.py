"""``dmservo simulate`` and ``dmservo sweep`` on the built FMUs and SSPs: what they write never
replaces what they read; a failed write names its file and leaves no FMU folder; SIGHUP and SIGQUIT
stop a run as SIGTERM does (everything cleaned up, exit 128 + N), SIGTERM stops a sweep as Ctrl-C
does; Ctrl-C works while the sweep's cluster starts; a full stdout after a written result is no
failure; a serialized FMU state whose FMI state disagrees with its phase is refused.
"""
from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import fmi2Error

from fmu_harness import HAVE_NATIVE_WRAPPER, LoggedSlave, unpack

pytestmark = pytest.mark.integration
needs_dev_full = pytest.mark.skipif(not os.path.exists("/dev/full"), reason="no /dev/full here")


@pytest.fixture(scope="module")
def build_dir(built_fmus) -> Path:
    return next(iter(built_fmus.values())).parent.parent


def dmservo(*args: str, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "dmservo.cli", *args], capture_output=True, text=True, timeout=300,
                          **kw)


def one_line_error(r: subprocess.CompletedProcess, fragment: str) -> None:
    assert r.returncode == 1, r.stdout + r.stderr
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert fragment in r.stderr, r.stderr


# -- what is written never replaces what is read ------------------------------------------------------
def test_an_output_file_that_is_the_ssp_is_refused_and_the_ssp_kept(build_dir, tmp_path):
    ssp = tmp_path / "v.ssp"
    ssp.write_bytes((build_dir / "ssp" / "step_facac.ssp").read_bytes())
    before = ssp.read_bytes()
    r = dmservo("simulate", str(ssp), "--stop-time", "0.01", "--output-file", str(ssp))
    one_line_error(r, f"--output-file {ssp} is the same file as SSP_OR_FMU: it would be replaced")
    link = tmp_path / "link.csv"
    link.symlink_to(ssp)
    one_line_error(dmservo("simulate", str(ssp), "--stop-time", "0.01", "--output-file", str(link)),
                   "is the same file as SSP_OR_FMU")
    assert ssp.read_bytes() == before


def test_an_output_file_that_is_the_fmu_or_its_input_table_is_refused(build_dir, tmp_path):
    fmu = tmp_path / "plant.fmu"
    fmu.write_bytes((build_dir / "fmus" / "DualMotorPlant.fmu").read_bytes())
    table = tmp_path / "in.csv"
    table.write_text("time,u\n0,1\n1,2\n")
    args = ("simulate", str(fmu), "--stop-time", "0.02", "--step-size", "0.01")
    one_line_error(dmservo(*args, "--output-file", str(fmu)), f"--output-file {fmu} is the same file as SSP_OR_FMU")
    one_line_error(dmservo(*args, "--input-file", str(table), "--output-file", str(table)),
                   f"--output-file {table} is the same file as --input-file")
    assert table.read_text() == "time,u\n0,1\n1,2\n" and fmu.read_bytes()[:2] == b"PK"


def test_a_result_named_as_a_figure_is_refused_before_the_plot_overwrites_it(build_dir, tmp_path):
    r = dmservo("simulate", str(build_dir / "ssp" / "step_facac.ssp"), "--stop-time", "0.01", "--output-file",
                str(tmp_path / "r.png"), env={k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")})
    one_line_error(r, f"output file {tmp_path / 'r.png'}: a figure's name; the result is a table")
    r = dmservo("simulate", str(build_dir / "ssp" / "step_facac.ssp"), "--stop-time", "0.01", "--output-file",
                str(tmp_path / "r.png"), "--plot",
                env={k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")})
    one_line_error(r, f"the figure {tmp_path / 'r.png'} is the same file as --output-file")
    r = dmservo("simulate", str(build_dir / "ssp" / "step_facac.ssp"), "--stop-time", "0.01", "--output-file",
                str(tmp_path / "r.csv"), "--plot-output", str(tmp_path / "r.csv"))
    one_line_error(r, "--plot-output")
    assert list(tmp_path.iterdir()) == []


def test_plot_refuses_a_figure_that_is_its_result(build_dir, tmp_path):
    result = tmp_path / "r.csv"
    assert dmservo("simulate", str(build_dir / "ssp" / "step_facac.ssp"), "--stop-time", "0.01", "--output-file",
                   str(result), "-q").returncode == 0
    before = result.read_bytes()
    figure = tmp_path / "r.png"
    os.link(result, figure)  # the result under a figure's name
    one_line_error(dmservo("plot", str(result), "--output", str(figure)), "is the same file as RESULT")
    assert result.read_bytes() == before


# -- a failed write --------------------------------------------------------------------------------
@needs_dev_full
def test_a_result_that_cannot_be_written_names_it_and_leaves_no_fmu_folder(build_dir, tmp_path):
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    r = dmservo("simulate", str(build_dir / "ssp" / "step_facac.ssp"), "--stop-time", "0.05", "--output-file",
                "/dev/full", env={**os.environ, "TMPDIR": str(tmp)})
    one_line_error(r, "dmservo simulate: error: cannot write output file /dev/full: No space left on device")
    assert list(tmp.iterdir()) == []  # neither the three FMUs' folders nor the SSP's


@needs_dev_full
def test_a_full_stdout_after_a_written_result_is_no_failure(build_dir, tmp_path):
    out = tmp_path / "r.csv"
    with open("/dev/full", "w") as full:
        r = subprocess.run([sys.executable, "-m", "dmservo.cli", "simulate", str(build_dir / "ssp" / "step_facac.ssp"),
                            "--stop-time", "0.01", "--output-file", str(out)], stdout=full, stderr=subprocess.PIPE,
                           text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stderr.strip() == (f"dmservo simulate: the result {out} is written; stdout could not take the summary "
                                "(No space left on device)")
    assert out.read_text().startswith("time,")


# -- signals ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("signum", [signal.SIGHUP, signal.SIGQUIT])
def test_sighup_and_sigquit_during_simulate_clean_up_and_exit_128_plus_n(build_dir, tmp_path, signum):
    tmp, out = tmp_path / "tmp", tmp_path / "out"
    tmp.mkdir()
    p = subprocess.Popen([sys.executable, "-m", "dmservo.cli", "simulate", str(build_dir / "ssp" / "step_facac.ssp"),
                          "--stop-time", "1000", "--output-file", str(out / "r.csv")], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, env={**os.environ, "TMPDIR": str(tmp)})
    try:
        deadline = time.monotonic() + 240  # only keeps a broken build from hanging the suite
        while not list(out.glob(".r.csv.*.partial")) and p.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert p.poll() is None, p.communicate()
        p.send_signal(signum)
        _, stderr = p.communicate(timeout=240)
    finally:
        if p.poll() is None:
            p.kill()
    name = signal.Signals(signum).name
    assert p.returncode == 128 + signum, stderr
    assert stderr.strip().splitlines() == [
        f"dmservo simulate: terminated ({name}); temporary files removed, no partial result written"], stderr
    assert list(out.iterdir()) == [] and list(tmp.iterdir()) == []


def _sweep_args(build_dir: Path, out: Path, samples: int = 40, workers: int = 1) -> list[str]:
    return [sys.executable, "-m", "dmservo.cli", "sweep", "--system", "sine_facac", "--samples", str(samples),
            "--vary", "plant.w=uniform:30:60", "--stop-time", "0.5", "--output-file", str(out), "--build-dir",
            str(build_dir), "--no-progress", "--no-plot", "--workers", str(workers)]


def _scratch_folders() -> set[str]:
    from dmservo.studies.sweep import scratch_root

    root = scratch_root()
    return {p.name for p in root.iterdir()} if root is not None and root.is_dir() else set()


@pytest.mark.slow
def test_sigterm_stops_a_sweep_as_ctrl_c_does_and_the_rerun_resumes(build_dir, tmp_path):
    out = tmp_path / "t.parquet"
    args = _sweep_args(build_dir, out)
    before = _scratch_folders()
    p = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    parts = out.with_name(out.name + ".parts")
    deadline = time.monotonic() + 120
    while not list(parts.glob("part-*.parquet")) and time.monotonic() < deadline and p.poll() is None:
        time.sleep(0.05)
    p.send_signal(signal.SIGTERM)
    stdout, _ = p.communicate(timeout=120)
    assert p.returncode == 128 + signal.SIGTERM, stdout
    m = re.search(r"stopped by SIGTERM: (\d+) of 40 runs stored; rerun the same command to resume", stdout)
    assert m, stdout
    assert "leaked semaphore" not in stdout and "Traceback" not in stdout, stdout
    assert _scratch_folders() <= before  # the workers' scratch folders are gone with them
    kept = int(m.group(1))
    r = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert f"{kept} already in {out}, {40 - kept} to run" in r.stdout
    assert sorted(pq.read_table(out, columns=["sample_id"]).column("sample_id").to_pylist()) == list(range(40))


@pytest.mark.slow
def test_ctrl_c_while_the_cluster_starts_stops_the_sweep_at_once(build_dir, tmp_path):
    out = tmp_path / "c.parquet"
    p = subprocess.Popen(_sweep_args(build_dir, out, workers=2), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                         text=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    line = p.stdout.readline()  # "study: ...": printed just before the cluster is started
    assert line.startswith("study: "), line
    # the cluster is starting once the command has a child process (the first one it starts)
    deadline = time.monotonic() + 120
    while not _children(p.pid) and p.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    p.send_signal(signal.SIGINT)
    stdout, _ = p.communicate(timeout=120)
    assert p.returncode == 130, line + stdout
    assert "running on" not in stdout, stdout  # it stopped while the cluster started
    assert "Traceback" not in stdout, stdout


def _children(pid: int) -> list[int]:
    found = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            found += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            pass
    return found


def test_the_workers_leave_the_terminals_signals_to_the_client(sigint_handled):
    from dmservo.studies.sweep import start_client

    client, cluster = start_client(workers=1)
    try:
        (blocked,) = client.run(lambda: next(int(line.split()[1], 16) for line in open("/proc/self/status")
                                             if line.startswith("SigBlk:"))).values()
    finally:
        client.close()
        cluster.close()
    for signum in (signal.SIGINT, signal.SIGHUP, signal.SIGQUIT):
        assert blocked & (1 << (signum - 1)), (signal.Signals(signum).name, hex(blocked))
    assert signal.getsignal(signal.SIGINT) is not signal.SIG_IGN  # the client's own Ctrl-C was never off


# -- the FMI state of a serialized state ----------------------------------------------------------------
@pytest.mark.skipif(not HAVE_NATIVE_WRAPPER, reason="the check is the project's native wrapper's")
def test_a_serialized_state_whose_fmi_state_disagrees_with_its_phase_is_refused(built_fmus, tmp_path):
    s = LoggedSlave(unpack(built_fmus["DualMotorPlant"], tmp_path / "plant"), "phase").start()
    s.doStep(0.0, 0.01)
    state = s.getFMUstate()
    blob = bytearray(s.serializeFMUstate(state))
    assert blob[4] == 4  # StepComplete
    blob[4] = 1  # Instantiated, over a state whose phase is "step"
    with pytest.raises(FMICallException) as info:
        s.deSerializeFMUstate(bytes(blob))
    assert info.value.status == fmi2Error
    assert "their FMI state is Instantiated, the slave's phase step" in s.log_text()
    s.setFMUstate(s.deSerializeFMUstate(bytes(s.serializeFMUstate(state))))  # the unedited bytes restore
    s.freeFMUstate(state)
    s.terminate()
    s.freeInstance()
