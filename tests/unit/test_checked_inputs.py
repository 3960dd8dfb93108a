"""Bad inputs the master refuses before anything runs: no FMU needed here.

The same checks through the command line, on the real FMUs and SSPs, are in
tests/integration/test_cli_hardening.py; the list of what is checked is in orchestrator/README.md
("What is checked").
"""
from __future__ import annotations

import os
import re
import socket
import stat
import threading
import tracemalloc
import zipfile
from pathlib import Path

import pytest

from fakes import Fake
from orchestrator import JACOBI, ArchiveError, Master, TimeGrid, archive, read_model_info, simulate, system_problems
from orchestrator.archive import check_archive, safe_extract
from orchestrator.fileio import AtomicOutput, write_atomic
from orchestrator.modeldescription import FMI2_INTEGER_MAX, FMI2_INTEGER_MIN, VariableInfo
from orchestrator.observers import CsvWriter
from orchestrator.parameters import convert
from orchestrator.structure import read_system_structure
from orchestrator.system import fmu_problems


def integer(name="n", lo=None, hi=None) -> VariableInfo:
    return VariableInfo(name, 0, "Integer", "parameter", "fixed", 0, None, None, lo, hi)


# -- item 3: fmi2Integer is 32 bits; an Integer's own min/max ------------------------------------------
@pytest.mark.parametrize("value", [2 ** 32, "4294967296", -(2 ** 31) - 1, float(2 ** 40), "-9999999999999"])
def test_an_integer_beyond_32_bits_is_refused_not_wrapped(value):
    with pytest.raises(ValueError, match=r"outside the range of fmi2Integer \(32 bits: -2147483648..2147483647\)"):
        convert(integer(), value)


def test_the_ends_of_the_fmi2integer_range_are_accepted():
    assert convert(integer(), FMI2_INTEGER_MAX) == 2147483647
    assert convert(integer(), str(FMI2_INTEGER_MIN)) == -2147483648


def test_an_integer_outside_its_own_min_max_is_refused():
    var = integer("reference", 0, 1)
    assert convert(var, "1") == 1
    with pytest.raises(ValueError, match=r"reference = 2 is outside its range 0..1"):
        convert(var, 2)
    with pytest.raises(ValueError, match=r"reference = -1 is outside its range 0..1"):
        convert(var, "-1")
    with pytest.raises(ValueError, match=r"n = 7 is outside its range ..5"):
        convert(integer(hi=5), 7)


def test_master_checks_its_parameters_before_instantiating():
    calls = []
    f = Fake("c", outputs={"y": 0.0}, parameters={"k": 1.0}, calls=calls)
    f.variables["n"] = integer()
    with pytest.raises(ValueError, match=r"invalid parameters: c.n is Integer: 4294967296 is outside the range"):
        Master([f], [], stop_time=0.1, step_size=0.1, algorithm=JACOBI, parameters={"c": {"n": 2 ** 32}})
    with pytest.raises(ValueError, match=r"component 'c' has no variable 'nope'; unknown component 'd'"):
        Master([f], [], stop_time=0.1, step_size=0.1, parameters={"c": {"nope": 1}, "d": {"k": 1}})
    assert calls == []  # nothing was instantiated


# -- items 12 and 16: times the integer grid cannot hold ---------------------------------------------------
@pytest.mark.parametrize("what, kwargs", [
    ("stop time", dict(start_time=0.0, stop_time=1e300, step_size=0.001)),
    ("start time", dict(start_time=-1e300, stop_time=1.0, step_size=0.001)),
    ("step size", dict(start_time=0.0, stop_time=1.0, step_size=1e30)),
])
def test_a_time_beyond_64_bit_nanoseconds_is_a_value_error_not_an_overflow(what, kwargs):
    with pytest.raises(ValueError, match=rf"^{what} = \S+ s is beyond the range of the time grid \(\+-9.223e\+09 s"):
        TimeGrid.from_seconds(**kwargs)


@pytest.mark.parametrize("step", [1e-12, 4e-10, -1e-12])
def test_a_step_that_rounds_to_0_ns_says_so(step):
    with pytest.raises(ValueError, match=rf"step size = {step!r} s rounds to 0 ns: the time grid's resolution is 1 ns"):
        TimeGrid.from_seconds(0.0, 1.0, step)
    with pytest.raises(ValueError, match="expected a number > 0"):  # 0 and negative steps: as before
        TimeGrid.from_seconds(0.0, 1.0, 0.0)


def test_the_largest_grid_that_fits_is_accepted():
    g = TimeGrid.from_seconds(0.0, 9.2e9, 1.0)
    assert g.n_steps == 9_200_000_000 and g.stop_time == 9.2e9


# -- items 13, 14, 16: archives --------------------------------------------------------------------------
def _zip(path: Path, entries: dict[str, bytes], compression=zipfile.ZIP_STORED) -> Path:
    with zipfile.ZipFile(path, "w", compression) as zf:
        for name, data in entries.items():
            zf.writestr(name, data)
    return path


def test_a_truncated_archive_is_called_truncated_not_taken_for_the_archive_inside_it(tmp_path):
    inner = _zip(tmp_path / "inner.fmu", {"modelDescription.xml": b"<x/>", "binaries/a.so": bytes(range(256)) * 64})
    ssp = _zip(tmp_path / "s.ssp", {"SystemStructure.ssd": b"<ssd/>" * 100, "resources/A.fmu": inner.read_bytes(),
                                    "resources/B.fmu": b"\1" * 30_000})
    data = ssp.read_bytes()
    cut = data.index(b"\1" * 100)  # right after the stored inner FMU: its directory is the last one in the file
    half = tmp_path / "half.ssp"
    half.write_bytes(data[:cut + 10])
    assert zipfile.is_zipfile(half) and "modelDescription.xml" in zipfile.ZipFile(half).namelist()  # the trap
    with pytest.raises(ArchiveError, match=r"half.ssp: truncated or corrupt zip archive: its directory describes "
                                           r"only the data from byte \d+ on"):
        check_archive(half)
    with pytest.raises(ArchiveError, match="truncated or corrupt"):
        simulate(half, stop_time=0.01)
    [p] = system_problems(half)
    assert "truncated or corrupt zip archive" in str(p) and "missing" not in str(p)
    (tmp_path / "quarter.ssp").write_bytes(data[:len(data) // 4])
    with pytest.raises(ArchiveError, match=r"not a zip archive, or a truncated one"):
        safe_extract(tmp_path / "quarter.ssp", tmp_path / "out")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("entries, refused", [
    ({"../evil.txt": b"x"}, "'../evil.txt' leaves the extraction folder"),
    ({"/abs.txt": b"x"}, "'/abs.txt' is an absolute path"),
    ({"a\\b.txt": b"x"}, "contains a backslash"),
])
def test_check_archive_refuses_what_the_extraction_refuses(tmp_path, entries, refused):
    bad = _zip(tmp_path / "x.fmu", {"modelDescription.xml": b"<x/>", **entries})
    with pytest.raises(ArchiveError, match=re.escape(refused)):
        check_archive(bad)
    with pytest.raises(ArchiveError, match=re.escape(refused)):
        safe_extract(bad, tmp_path / "out")


def _padded_zip(path: Path, name: str, size: int) -> Path:
    """A zip whose entry ``name`` is an XML document padded with ``size`` spaces (streamed: the
    test itself never holds the padding)."""
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf, zf.open(name, "w") as f:
        f.write(b"<?xml version='1.0'?>\n<!--")
        chunk = b" " * (1 << 20)
        for _ in range(size // len(chunk)):
            f.write(chunk)
        f.write(b"-->\n<fmiModelDescription/>\n")
    return path


def _peak_traced(function) -> tuple[int, BaseException | None]:
    tracemalloc.start()
    try:
        function()
        caught = None
    except BaseException as exc:  # noqa: BLE001 - returned to the test
        caught = exc
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak, caught


def test_a_padded_model_description_is_refused_without_being_read(tmp_path, monkeypatch):
    monkeypatch.setattr(archive, "MAX_XML_BYTES", 1 << 20)
    fmu = _padded_zip(tmp_path / "padded.fmu", "modelDescription.xml", 24 << 20)
    assert fmu.stat().st_size < 100_000
    peak, exc = _peak_traced(lambda: read_model_info(fmu))
    assert isinstance(exc, ArchiveError) and re.search(
        r"padded.fmu: modelDescription.xml is \d+ bytes, more than the 1048576 allowed", str(exc)), exc
    assert peak < 4 << 20, f"{peak} bytes traced: the description was read"
    [p] = fmu_problems(fmu)
    assert "more than the 1048576 allowed" in str(p)
    # an extracted FMU: its description is read with a bound too
    folder = tmp_path / "unpacked"
    folder.mkdir()
    (folder / "modelDescription.xml").write_bytes(b" " * (2 << 20))
    peak, exc = _peak_traced(lambda: read_model_info(folder))
    assert isinstance(exc, ArchiveError) and "more than the 1048576 allowed" in str(exc)
    assert peak < 4 << 20


def test_a_padded_system_structure_is_refused_without_being_read(tmp_path, monkeypatch):
    monkeypatch.setattr(archive, "MAX_XML_BYTES", 1 << 20)
    ssp = _padded_zip(tmp_path / "padded.ssp", "SystemStructure.ssd", 24 << 20)
    peak, exc = _peak_traced(lambda: simulate(ssp, stop_time=0.01))
    assert isinstance(exc, ArchiveError), exc
    assert re.search(r"padded.ssp: SystemStructure.ssd is \d+ bytes, more than the 1048576 allowed", str(exc)), exc
    assert peak < 4 << 20
    folder = tmp_path / "system"
    folder.mkdir()
    (folder / "SystemStructure.ssd").write_bytes(b"<?xml version='1.0'?>\n" + b" " * (2 << 20))
    peak, exc = _peak_traced(lambda: read_system_structure(folder / "SystemStructure.ssd"))
    assert exc is None and peak < 4 << 20
    structure, problems = read_system_structure(folder / "SystemStructure.ssd")
    size = (folder / "SystemStructure.ssd").stat().st_size
    assert structure is None
    assert f"file SystemStructure.ssd is {size} bytes, more than the 1048576 allowed" in str(problems[0])


# -- item 6: where a result file goes ---------------------------------------------------------------------
def _written(path, data=b"a,b\n1,2\n"):
    return write_atomic(path, data)


@pytest.mark.parametrize("umask", [0o022, 0o077, 0o002])
def test_a_new_file_gets_the_umask_and_a_replaced_one_keeps_its_mode(tmp_path, umask):
    old = os.umask(umask)
    try:
        _written(tmp_path / "new.csv")
        w = CsvWriter(tmp_path / "sub" / "run.csv")
        w.start([], 1)
        w.record(0.0, [])
        w.finish(True)
    finally:
        os.umask(old)
    assert stat.S_IMODE(os.stat(tmp_path / "new.csv").st_mode) == 0o666 & ~umask
    assert stat.S_IMODE(os.stat(tmp_path / "sub" / "run.csv").st_mode) == 0o666 & ~umask
    os.chmod(tmp_path / "new.csv", 0o640)
    _written(tmp_path / "new.csv", b"again")
    assert stat.S_IMODE(os.stat(tmp_path / "new.csv").st_mode) == 0o640
    assert (tmp_path / "new.csv").read_bytes() == b"again"
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["new.csv", "run.csv", "sub"]


def test_the_shared_primitive_replaces_whole_or_not_at_all(tmp_path):
    """fmus.common.atomic, under AtomicOutput and the files written inside the FMUs: the
    old file until the block ends, then the new one with the mode asked for; after a failure the
    old file and nothing beside it, also when a program (a compiler) wrote the temporary file."""
    from fmus.common.atomic import replace_bytes, replacing

    target = tmp_path / "lib" / "k.so"
    replace_bytes(target, b"one", mode=0o755)
    assert target.read_bytes() == b"one" and stat.S_IMODE(target.stat().st_mode) == 0o755
    with replacing(target, fsync=True) as partial:
        assert partial.parent == target.parent and partial.name.startswith(".k.so.")
        assert partial.name.endswith(".partial") and partial.read_bytes() == b""
        partial.unlink()  # as a linker does: the file at the name is another one
        partial.write_bytes(b"two")
        assert target.read_bytes() == b"one"
    assert target.read_bytes() == b"two"
    with pytest.raises(RuntimeError, match="the compiler failed"):
        with replacing(target) as partial:
            partial.write_bytes(b"half")
            raise RuntimeError("the compiler failed")
    assert target.read_bytes() == b"two" and [p.name for p in target.parent.iterdir()] == ["k.so"]
    link = tmp_path / "planted"
    link.symlink_to(target)
    assert AtomicOutput(link).target == target  # AtomicOutput resolves links; the primitive does not
    replace_bytes(link, b"link replaced")
    assert not link.is_symlink() and target.read_bytes() == b"two"


def test_a_character_device_is_written_through_not_replaced(tmp_path):
    # checked first: a regression must fail here, not replace the system's /dev/null (as root)
    assert AtomicOutput("/dev/null").through
    before = os.stat("/dev/null")
    _written("/dev/null")
    w = CsvWriter("/dev/null")
    assert w._out.through
    w.start([], 1)
    w.finish(True)
    after = os.stat("/dev/null")
    assert stat.S_ISCHR(after.st_mode) and (after.st_ino, after.st_rdev) == (before.st_ino, before.st_rdev)
    link = tmp_path / "null"
    link.symlink_to("/dev/null")
    _written(link)
    assert link.is_symlink() and stat.S_ISCHR(os.stat(link).st_mode)


def test_a_fifo_gets_the_rows_after_the_run_and_nothing_after_a_failed_one(tmp_path):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    got = []
    reader = threading.Thread(target=lambda: got.append(fifo.read_bytes()))
    reader.start()
    _written(fifo, b"rows\n")
    reader.join()
    assert got == [b"rows\n"] and stat.S_ISFIFO(os.stat(fifo).st_mode)
    w = CsvWriter(fifo)
    w.start([], 1)
    w.finish(False)  # a failed run: the FIFO is not even opened (this would block without a reader)
    assert w._out._partial is None


def test_a_symbolic_link_to_a_file_keeps_the_link_and_replaces_its_target(tmp_path):
    (tmp_path / "real.csv").write_text("old")
    (tmp_path / "link.csv").symlink_to("real.csv")
    _written(tmp_path / "link.csv", b"new")
    assert (tmp_path / "link.csv").is_symlink() and (tmp_path / "real.csv").read_bytes() == b"new"


@pytest.mark.parametrize("make, kind", [
    (lambda p: p.mkdir(), "is a folder"),
    (lambda p: socket.socket(socket.AF_UNIX).bind(str(p)), "is a socket"),
])
def test_other_non_regular_destinations_are_refused_before_anything_is_written(tmp_path, make, kind):
    dest = tmp_path / "dest"
    make(dest)
    with pytest.raises(ValueError, match=rf"output file {re.escape(str(dest))}: {kind}, expected a regular file"):
        CsvWriter(dest)
    with pytest.raises(ValueError, match=kind):
        _written(dest)
    assert [p.name for p in tmp_path.iterdir()] == ["dest"]


@pytest.mark.parametrize("name", ["", "  "])
def test_an_empty_output_name_is_refused(name):
    with pytest.raises(ValueError, match=r"output file '\s*': expected a file name"):
        CsvWriter(name)
    with pytest.raises(ValueError, match="expected a file name"):
        simulate("nowhere.ssp", output_file=name)


# -- item 9: SIGTERM lost inside code that C calls still stops the run ---------------------------------------
def test_a_sigterm_swallowed_inside_a_component_stops_the_run_at_the_next_row(tmp_path):
    from dmservo.cli import Terminated, _StopWhenTerminated

    state = {"terminated": False}

    def step(t, h, values):
        if t >= 0.5:  # as if the handler's exception had been dropped by a ctypes callback here
            state["terminated"] = True
        return {"y": t + h}

    src = Fake("src", outputs={"y": 0.0}, step=step)
    csv = CsvWriter(tmp_path / "r.csv")
    with pytest.raises(Terminated):
        Master([src], [], stop_time=10.0, step_size=0.1, algorithm=JACOBI,
               observers=[_StopWhenTerminated(state), csv]).run()
    assert src.freed and list(tmp_path.iterdir()) == []


def test_a_destination_in_a_file_or_an_unwritable_folder_is_refused_at_once(tmp_path, monkeypatch):
    (tmp_path / "file").write_text("x")
    with pytest.raises(ValueError, match=r"output file .*file/r.csv: .*file is not a folder"):
        CsvWriter(tmp_path / "file" / "r.csv")
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    real_access = os.access
    if real_access(locked, os.W_OK):  # as root every folder is writable: ask as a user would
        monkeypatch.setattr(os, "access", lambda p, mode: Path(p) != locked and real_access(p, mode))
    with pytest.raises(ValueError, match=r"the folder .*locked is not writable"):
        CsvWriter(locked / "new" / "r.csv")
