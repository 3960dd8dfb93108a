"""What a run's start does not repeat: parsed model descriptions and fmpy's findings are kept in the
trusted cache (``modeldescription.stored``) and only what was stored by this code is used; the
FMUs' log messages are formatted by the compiled loop's C logger; a one-step run imports nothing
it does not need (fmpy, lxml for an FMU alone, scipy, matplotlib, Dask, pyarrow, numba).
"""
from __future__ import annotations

import ctypes
import json
import zipfile
from pathlib import Path

import pytest

from orchestrator import compiled, modeldescription, validation
from orchestrator.modeldescription import read_model_info

NATIVE = Path(__file__).resolve().parents[1] / "native_fmus"


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """A fresh trusted cache for this test, the in-process caches emptied."""
    folder = tmp_path / "cache"
    folder.mkdir(mode=0o700)
    monkeypatch.setenv("DMSERVO_CACHE_DIR", str(folder))
    modeldescription._stored_folder.cache_clear()
    modeldescription._INFOS.clear()
    validation._FOUND.clear()
    yield folder / "fmu-descriptions"
    modeldescription._stored_folder.cache_clear()
    modeldescription._INFOS.clear()
    validation._FOUND.clear()


def _description_only(tmp_path: Path, model: str, edit=lambda xml: xml) -> Path:
    fmu = tmp_path / f"{model}.fmu"
    with zipfile.ZipFile(fmu, "w") as z:
        z.writestr("modelDescription.xml", edit((NATIVE / f"{model}.xml").read_text(encoding="utf-8")))
    return fmu


def _forget() -> None:
    modeldescription._INFOS.clear()
    validation._FOUND.clear()


def test_a_description_is_parsed_once_for_every_process(cache, tmp_path, monkeypatch):
    fmu = _description_only(tmp_path, "PidController")
    first = read_model_info(fmu)
    assert len(list(cache.glob("*.info.json"))) == 1
    _forget()  # as a new process would

    def no_parse(*args):
        raise AssertionError("parsed again")
    monkeypatch.setattr(modeldescription, "_parse_model_info", no_parse)
    again = read_model_info(fmu)
    assert again == first and again.variables == first.variables
    assert again.variables["u"].depends_on == first.variables["u"].depends_on


def test_fmpys_findings_are_kept_and_those_of_each_description_apart(cache, tmp_path, monkeypatch):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    good = _description_only(tmp_path / "a", "DirectFeedthrough")
    flawed = _description_only(tmp_path / "b", "DirectFeedthrough", lambda xml: xml.replace(
        '<Unknown index="8" dependencies="7" dependenciesKind="constant"/>',
        '<Unknown index="8" dependencies="7 9" dependenciesKind="constant"/>'))
    found = {f: validation.fmi_problems(f, "x") for f in (good, flawed)}
    assert found[good] == [] and len(found[flawed]) == 2
    _forget()
    import fmpy

    def no_fmpy(*args, **kwargs):
        raise AssertionError("validated again")
    monkeypatch.setattr(fmpy, "read_model_description", no_fmpy)
    assert {f: validation.fmi_problems(f, "x") for f in (good, flawed)} == found


@pytest.mark.parametrize("spoil", ["not-json", "writable-by-others", "a-link", "not-a-description"])
def test_a_spoilt_entry_is_parsed_again(cache, tmp_path, monkeypatch, spoil):
    fmu = _description_only(tmp_path, "PidController")
    first = read_model_info(fmu)
    [entry] = cache.glob("*.info.json")
    if spoil == "not-json":
        entry.write_bytes(entry.read_bytes()[:-10])
    elif spoil == "writable-by-others":
        d = json.loads(entry.read_text())
        d["guid"] = "{planted}"
        entry.write_text(json.dumps(d))
        entry.chmod(0o666)
    elif spoil == "a-link":
        target = tmp_path / "elsewhere.json"
        d = json.loads(entry.read_text())
        d["guid"] = "{planted}"
        target.write_text(json.dumps(d))
        entry.unlink()
        entry.symlink_to(target)
    else:
        entry.write_text(json.dumps({"guid": "{planted}"}))
    _forget()
    parsed = []
    real = modeldescription._parse_model_info
    monkeypatch.setattr(modeldescription, "_parse_model_info", lambda *a: parsed.append(1) or real(*a))
    assert read_model_info(fmu) == first and parsed == [1]
    assert not entry.is_symlink() and json.loads(entry.read_text())["guid"] == first.guid  # stored again


def test_the_c_logger_formats_what_the_fmu_passes(tmp_path):
    from callback_fmus import CallbackBinary, CallbackFmu
    from orchestrator.fmu import _logger

    if compiled.load() is None:
        pytest.skip("no C compiler")
    logger, formats = _logger()
    assert formats
    c = CallbackFmu(CallbackBinary("log", [("y", "Real", "output", "continuous", 0.0)]), tmp_path)
    c.instantiate(0.0, 1.0)
    try:
        address = ctypes.cast(logger, ctypes.c_void_p).value
        variadic = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p,
                                    ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p)(address)
        variadic(c._key, b"log", 3, b"logStatusError", b"x = %d: %s", 42, b"refused")
        assert c.last_log_message() == "x = 42: refused"
        long = b"y" * 5000
        variadic(c._key, b"log", 3, b"logStatusError", b"%d %s", 7, long)
        assert c.last_log_message() == "7 " + "y" * 5000
    finally:
        c.free()


