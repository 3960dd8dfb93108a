"""Bad input through the command line on the built FMUs and SSPs: bad input is one line, before the
run, and what ``simulate`` would refuse ``validate`` reports.  (The unit-level checks are in
tests/unit/test_checked_inputs.py; the list is in orchestrator/README.md, "What is checked".)
"""
from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from orchestrator import system_problems
from orchestrator.archive import safe_extract
from orchestrator.errors import errors_of

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def ssp_dir(built_fmus) -> Path:
    return next(iter(built_fmus.values())).parent.parent / "ssp"


def dmservo(*args: str, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "dmservo.cli", *args], capture_output=True, text=True,
                          timeout=300, **kw)


def one_line_error(r: subprocess.CompletedProcess, *fragments: str) -> None:
    assert r.returncode == 1, r.stdout + r.stderr
    assert "Traceback" not in r.stderr, r.stderr
    for f in fragments:
        assert f in r.stderr, r.stderr


def unpacked(ssp_dir: Path, tmp_path: Path, name: str = "step_facac") -> Path:
    folder = tmp_path / name
    safe_extract(ssp_dir / f"{name}.ssp", folder)
    return folder


def rezip(folder: Path, dest: Path, extra: dict[str, bytes] | None = None) -> Path:
    with zipfile.ZipFile(dest, "w") as zf:
        for p in sorted(folder.rglob("*")):
            if p.is_file():
                zf.write(p, p.relative_to(folder).as_posix())
        for name, data in (extra or {}).items():
            zf.writestr(name, data)
    return dest


# -- item 3: integers beyond 32 bits, an Integer's min/max ----------------------------------------------
def test_an_integer_parameter_beyond_32_bits_is_an_error_before_running(ssp_dir, tmp_path):
    out = tmp_path / "r.csv"
    r = dmservo("simulate", str(ssp_dir / "step_facac.ssp"), "--param", "scenario.reference=4294967296", "-v",
                "--stop-time", "0.01", "--output-file", str(out))
    one_line_error(r, "scenario.reference: reference is Integer: 4294967296 is outside the range of fmi2Integer")
    assert not out.exists()
    r = dmservo("simulate", str(ssp_dir / "step_facac.ssp"), "--param", "scenario.reference=2",
                "--stop-time", "0.01", "--output-file", str(out))
    one_line_error(r, "reference = 2 is outside its range 0..1 (the modelDescription's min/max)")
    assert not out.exists()


def test_an_integer_in_a_parameter_set_beyond_32_bits_is_reported_by_validate(ssp_dir, tmp_path):
    folder = unpacked(ssp_dir, tmp_path)
    ssd = folder / "SystemStructure.ssd"
    text = ssd.read_text()
    assert text.count('<ssv:Integer value="0"/>') == 1
    ssd.write_text(text.replace('<ssv:Integer value="0"/>', '<ssv:Integer value="4294967296"/>'))
    problems = [str(p) for p in errors_of(system_problems(folder))]
    assert any("reference is Integer: 4294967296 is outside the range of fmi2Integer" in p for p in problems), problems
    r = dmservo("validate", str(folder))
    assert r.returncode >= 1 and "4294967296 is outside the range of fmi2Integer" in r.stdout, r.stdout + r.stderr
    r = dmservo("simulate", str(folder), "--stop-time", "0.01", "--output-file", str(tmp_path / "r.csv"))
    one_line_error(r, "4294967296 is outside the range of fmi2Integer")


# -- items 12 and 16: times -----------------------------------------------------------------------------
@pytest.mark.parametrize("args, message", [
    (("--stop-time", "1e300"), "stop time = 1e+300 s is beyond the range of the time grid"),
    (("--step-size", "1e-12"), "step size = 1e-12 s rounds to 0 ns: the time grid's resolution is 1 ns"),
])
def test_times_the_grid_cannot_hold_are_one_line_errors(ssp_dir, tmp_path, args, message):
    r = dmservo("simulate", str(ssp_dir / "step_facac.ssp"), *args, "--output-file", str(tmp_path / "r.csv"))
    one_line_error(r, message)
    assert len(r.stderr.strip().splitlines()) == 1 and not (tmp_path / "r.csv").exists()


# -- items 12, 13, 14, 16: archives ---------------------------------------------------------------------
def entries_of(path: Path) -> dict[str, bytes]:
    with zipfile.ZipFile(path) as zf:
        return {i.filename: zf.read(i) for i in zf.infolist()}


def write_zip(path: Path, entries: dict[str, bytes], symlinks: dict[str, str] | None = None) -> Path:
    with zipfile.ZipFile(path, "w") as zf:
        for name, data in entries.items():
            zf.writestr(name, data)
        for name, target in (symlinks or {}).items():
            info = zipfile.ZipInfo(name)
            info.external_attr = 0o120777 << 16
            zf.writestr(info, target)
    return path


def with_fmu(ssp_dir: Path, tmp_path: Path, name: str, fmu: bytes) -> Path:
    """step_facac.ssp with the scenario's FMU replaced by ``fmu``."""
    entries = entries_of(ssp_dir / "step_facac.ssp")
    entries["resources/ServoScenario.fmu"] = fmu
    return write_zip(tmp_path / name, entries)


def test_validate_reports_an_embedded_fmu_that_is_no_zip_in_one_line(ssp_dir, tmp_path):
    ssp = with_fmu(ssp_dir, tmp_path, "notzip.ssp", b"this is not a zip archive")
    r = dmservo("validate", str(ssp))
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
    assert r.stdout.strip() == ("error: component 'scenario': resources/ServoScenario.fmu: not a zip archive, "
                                "or a truncated one (no zip directory at its end)")
    one_line_error(dmservo("simulate", str(ssp), "--output-file", str(tmp_path / "r.csv")),
                   "resources/ServoScenario.fmu: not a zip archive")


@pytest.mark.parametrize("extra, symlinks, refused", [
    ({"../evil.txt": b"x"}, None, "'../evil.txt' leaves the extraction folder"),
    ({}, {"resources/passwd": "/etc/passwd"}, "'resources/passwd' is a symbolic link"),
])
def test_validate_refuses_the_fmu_that_simulate_would_refuse_to_extract(built_fmus, ssp_dir, tmp_path, extra, symlinks,
                                                                         refused):
    fmu = write_zip(tmp_path / "ServoScenario.fmu", {**entries_of(built_fmus["ServoScenario"]), **extra}, symlinks)
    r = dmservo("validate", str(fmu))
    assert r.returncode == 1 and refused in r.stdout, r.stdout + r.stderr
    ssp = with_fmu(ssp_dir, tmp_path, "evil.ssp", fmu.read_bytes())
    r = dmservo("validate", str(ssp))
    assert r.returncode == 1 and f"component 'scenario': resources/ServoScenario.fmu: refused entry: {refused}" in r.stdout
    r = dmservo("simulate", str(ssp), "--output-file", str(tmp_path / "r.csv"))
    one_line_error(r, refused)
    assert not (tmp_path / "r.csv").exists() and not (tmp_path / "evil.txt").exists()


def _peak_rss(*args: str) -> tuple[subprocess.CompletedProcess, int]:
    """Run the command line and return it with its peak resident memory in bytes."""
    code = ("import resource, sys\nfrom dmservo.cli import main\nrc = main(sys.argv[1:])\n"
            "print('maxrss', resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, file=sys.stderr)\nsys.exit(rc)")
    r = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=300)
    return r, int(r.stderr.rsplit("maxrss ", 1)[1]) * 1024


def test_a_padded_model_description_is_refused_with_bounded_memory(built_fmus, ssp_dir, tmp_path):
    from orchestrator.archive import MAX_XML_BYTES

    entries = entries_of(built_fmus["ServoScenario"])
    fmu = tmp_path / "ServoScenario.fmu"
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, data in entries.items():
            if name != "modelDescription.xml":
                zf.writestr(name, data)
        with zf.open("modelDescription.xml", "w") as f:  # streamed: the test never holds it
            head, tail = entries["modelDescription.xml"].split(b"?>", 1)
            f.write(head + b"?>\n<!--")
            for _ in range(MAX_XML_BYTES // (1 << 20) + 1):
                f.write(b" " * (1 << 20))
            f.write(b"-->" + tail)
    assert fmu.stat().st_size < 1 << 20
    ssp = with_fmu(ssp_dir, tmp_path, "padded.ssp", fmu.read_bytes())
    _, baseline = _peak_rss("validate", str(ssp_dir / "step_facac.ssp"))
    for args in (("validate", str(fmu)), ("validate", str(ssp)),
                 ("simulate", str(ssp), "--output-file", str(tmp_path / "r.csv"))):
        r, peak = _peak_rss(*args)
        assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
        assert f"modelDescription.xml is {MAX_XML_BYTES + (1 << 20) + len(entries['modelDescription.xml']) + 8} " \
               f"bytes, more than the {MAX_XML_BYTES} allowed" in r.stdout + r.stderr
        # reading it would take more than its size (lxml: several times); refusing it takes nothing
        assert peak - baseline < MAX_XML_BYTES // 4, (args, peak, baseline)


def test_a_half_truncated_ssp_is_said_to_be_truncated(ssp_dir, tmp_path):
    data = (ssp_dir / "step_facac.ssp").read_bytes()
    half = tmp_path / "half.ssp"
    half.write_bytes(data[:len(data) // 2])
    r = dmservo("validate", str(half))
    # (today's cut lands inside a stored FMU whose directory zipfile would take for the SSP's)
    assert r.returncode == 1 and "truncated" in r.stdout and "missing" not in r.stdout, r.stdout
    one_line_error(dmservo("simulate", str(half)), "half.ssp: ", "truncated")


# -- items 6 and 16: the output file ----------------------------------------------------------------------
def test_an_empty_output_file_is_refused_not_replaced_by_the_default(ssp_dir, tmp_path):
    r = dmservo("simulate", str(ssp_dir / "step_facac.ssp"), "--output-file", "", "--stop-time", "0.01", cwd=tmp_path)
    one_line_error(r, "--output-file '': expected a file name")
    assert list(tmp_path.iterdir()) == []  # no results/step_facac.csv


def test_a_folder_as_output_file_is_refused_before_the_run(ssp_dir, tmp_path):
    r = dmservo("simulate", str(ssp_dir / "step_facac.ssp"), "--output-file", str(tmp_path), "--stop-time", "0.01")
    one_line_error(r, f"output file {tmp_path}: is a folder, expected a regular file")
    assert list(tmp_path.iterdir()) == []


def test_a_fifo_as_output_file_gets_the_csv_and_stays_a_fifo(ssp_dir, tmp_path):
    import stat
    import threading

    fifo = tmp_path / "rows"
    os.mkfifo(fifo)
    got = []
    reader = threading.Thread(target=lambda: got.append(fifo.read_text()), daemon=True)
    reader.start()
    r = dmservo("simulate", str(ssp_dir / "step_facac.ssp"), "--output-file", str(fifo), "--stop-time", "0.01")
    assert r.returncode == 0, r.stderr
    reader.join(timeout=60)
    assert stat.S_ISFIFO(os.stat(fifo).st_mode)
    lines = got[0].splitlines()
    assert lines[0].startswith("time,scenario.theta_ref,") and len(lines) == 1 + 11


# -- item 9: SIGTERM ----------------------------------------------------------------------------------------
def test_sigterm_during_simulate_removes_the_partial_csv_and_the_fmu_folders(ssp_dir, tmp_path):
    import signal
    import time

    tmp, out = tmp_path / "tmp", tmp_path / "out"
    tmp.mkdir()
    env = {**os.environ, "TMPDIR": str(tmp)}
    p = subprocess.Popen([sys.executable, "-m", "dmservo.cli", "simulate", str(ssp_dir / "step_facac.ssp"),
                          "--stop-time", "1000", "--output-file", str(out / "r.csv")],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        # wait until the run is stepping: the CSV's partial file exists (the observers start after
        # initialization); the deadline only keeps a broken build from hanging the suite
        deadline = time.monotonic() + 240
        while not list(out.glob(".r.csv.*.partial")) and p.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert p.poll() is None, p.communicate()
        assert sorted(q.name.split("_")[1] for q in tmp.iterdir()) == ["fmu", "fmu", "fmu", "ssp"]
        p.send_signal(signal.SIGTERM)
        stdout, stderr = p.communicate(timeout=240)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 143, stderr
    assert stderr.strip().splitlines() == [
        "dmservo simulate: terminated (SIGTERM); temporary files removed, no partial result written"], stderr
    assert list(out.iterdir()) == [] and list(tmp.iterdir()) == []
