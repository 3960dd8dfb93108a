"""The FMUs' Python modules are compiled once and their bytecode kept in the user's trusted cache
(``fmus/common/native/slave_loader.py``, ``_Bytecode``): a second process compiles none of them
(but the cache's own helper, imported to find the folder), runs the same code, and never runs an
entry that is corrupt, of another source, or writable by others.

Each run is a fresh fmpy process (another tool as the host) that counts the ``compile`` audit
events of files in the FMU's resources.
"""
from __future__ import annotations

import hashlib
import importlib.util
import json
import marshal
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration

_RUN = """
import json, sys
compiled = []
sys.addaudithook(lambda event, args: compiled.append(str(args[1]).split("/resources/")[-1])
                 if event == "compile" and "/resources/" in str(args[1]) else None)
from fmpy import simulate_fmu
result = simulate_fmu(sys.argv[1], stop_time=0.05, step_size=0.01, output=["theta_m"])
print(json.dumps({"compiled": sorted(set(compiled)), "theta_m": result["theta_m"].tolist()}))
"""
#: compiled every start: what the loader imports to find the cache folder
HELPER = ["fmus/__init__.py", "fmus/common/__init__.py", "fmus/common/cachedir.py"]
MARK = b"dmservo fmu bytecode\0"


def _run(fmu: Path, cache: Path, cwd: Path, **env) -> dict:
    environ = {k: v for k, v in os.environ.items() if k not in ("PYTHONDONTWRITEBYTECODE", "DMSERVO_CACHE_DIR")}
    environ.update(DMSERVO_CACHE_DIR=str(cache), **env)
    r = subprocess.run([sys.executable, "-c", _RUN, str(fmu)], capture_output=True, text=True, timeout=600, cwd=cwd,
                       env=environ)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.splitlines()[-1])


def _entries(cache: Path) -> Path:
    tag = f"{importlib.util.MAGIC_NUMBER.hex()}-{sys.flags.optimize}"
    return cache / "fmu-bytecode" / tag


def _digest(fmu: Path, name: str) -> str:
    with zipfile.ZipFile(fmu) as z:
        return hashlib.sha256(z.read(f"resources/{name}")).hexdigest()


def _entry(digest: str, code) -> bytes:
    payload = marshal.dumps(code)
    return MARK + importlib.util.MAGIC_NUMBER + bytes.fromhex(digest) + hashlib.sha256(payload).digest() + payload


@pytest.fixture
def plant(built_fmus):
    return built_fmus["DualMotorPlant"]


def test_a_second_process_compiles_none_of_the_fmus_modules(plant, tmp_path):
    cache = tmp_path / "cache"
    first = _run(plant, cache, tmp_path)
    assert "DualMotorPlant.py" in first["compiled"] and len(first["compiled"]) > 10
    entries = _entries(cache)
    assert _digest(plant, "DualMotorPlant.py") in os.listdir(entries)
    assert oct((entries / _digest(plant, "DualMotorPlant.py")).stat().st_mode & 0o022) == "0o0"
    second = _run(plant, cache, tmp_path)
    assert second["compiled"] == HELPER
    assert second["theta_m"] == first["theta_m"]


def test_no_bytecode_is_written_when_python_is_told_not_to(plant, tmp_path):
    cache = tmp_path / "cache"
    _run(plant, cache, tmp_path, PYTHONDONTWRITEBYTECODE="1")
    assert not _entries(cache).exists() or not os.listdir(_entries(cache))


@pytest.mark.parametrize("spoil", ["truncated", "another-payload", "another-source", "writable-by-others",
                                   "a-link"])
def test_an_entry_that_is_not_what_was_written_is_compiled_again_never_run(plant, tmp_path, spoil):
    cache = tmp_path / "cache"
    first = _run(plant, cache, tmp_path)
    entries = _entries(cache)
    digest = _digest(plant, "DualMotorPlant.py")
    entry = entries / digest
    marker = tmp_path / "planted-code-ran"
    planted = _entry(digest, compile(f"open({str(marker)!r}, 'w').close()", "planted", "exec"))
    if spoil == "truncated":
        entry.write_bytes(entry.read_bytes()[:-100])
    elif spoil == "another-payload":  # the recorded SHA-256 of the payload is the original's
        header = len(MARK) + 4 + 32 + 32
        entry.write_bytes(entry.read_bytes()[:header] + planted[header:])
    elif spoil == "another-source":  # a whole entry, of another module's source, under this name
        other = _digest(plant, "fmus/common/slave.py")
        entry.write_bytes((entries / other).read_bytes())
    elif spoil == "writable-by-others":  # otherwise a valid entry: its header, digests and code match
        entry.write_bytes(planted)
        entry.chmod(0o666)
    else:  # a symbolic link to a valid entry of this source
        target = tmp_path / "elsewhere"
        target.write_bytes(planted)
        target.chmod(0o600)
        entry.unlink()
        entry.symlink_to(target)
    again = _run(plant, cache, tmp_path)
    assert not marker.exists(), "a spoilt entry was run"
    assert again["compiled"] == sorted(HELPER + ["DualMotorPlant.py"])  # that module compiled again
    assert again["theta_m"] == first["theta_m"]
    assert not entry.is_symlink() and entry.stat().st_mode & 0o022 == 0  # and its entry written again
    assert _run(plant, cache, tmp_path)["compiled"] == HELPER
