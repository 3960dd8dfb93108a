"""The CPython versions a partner may run the FMUs in, found on this machine, each with a virtual
environment that holds fmpy and nothing else (for tests/interop/test_python_versions.py).

An interpreter is ``python3.X`` on PATH (a pyenv shim runs the version it names, or fails when that
version is not installed), else the newest ``<pyenv root>/versions/3.X.*/bin/python3.X``; a version
that is not there is a skip with the reason, never a failure. Its environment is made once per
machine and kept in the cache (``<cache>/pythons/<version>-<key>/``, ``fmus.common.cachedir``):
``python -m venv`` (no system site-packages), then fmpy and what its simulation imports, installed by
pip from the package registry; the folder counts only once its ``ready`` file is written, so an
interrupted install is made again. A Python that is there but whose install fails fails the test:
that is a broken machine, not a missing Python.
"""
from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

#: every CPython the FMUs are for (the stable ABI of 3.9: fmus/common/README.md)
VERSIONS = ("3.9", "3.10", "3.11", "3.12", "3.13")
#: fmpy without its GUI and code-generation dependencies (cmake, jinja2, lark, nbformat); then what
#: its simulate_fmu imports. pip picks the newest release for each Python (fmpy 0.3.21 for 3.9)
FMPY = ("fmpy",)
FMPY_NEEDS = ("numpy", "lxml", "attrs", "msgpack")
#: the cache's key: what the environment is made of
_RECIPE = repr((FMPY, FMPY_NEEDS, 1))


@dataclass(frozen=True)
class Interpreter:
    version: str  # "3.12"
    full_version: str  # "3.12.1"
    executable: Path  # the real interpreter (a shim resolved)


def _probe(command: str) -> tuple[str, Path] | None:
    try:
        r = subprocess.run([command, "-c", "import platform, sys; print(platform.python_version()); "
                                           "print(sys.executable)"], capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired):
        return None
    lines = r.stdout.split()
    return (lines[0], Path(lines[1])) if r.returncode == 0 and len(lines) == 2 else None


def _pyenv_candidates(version: str) -> list[Path]:
    root = Path(os.environ.get("PYENV_ROOT") or Path.home() / ".pyenv") / "versions"
    found = []
    for folder in root.glob(f"{version}.*"):
        patch = folder.name[len(version) + 1:]
        if patch.isdigit() and (folder / "bin" / f"python{version}").is_file():
            found.append((int(patch), folder / "bin" / f"python{version}"))
    return [path for _, path in sorted(found, reverse=True)]


def find(version: str) -> Interpreter | str:
    """The CPython ``version`` of this machine, or why there is none."""
    tried = []
    for command in [shutil.which(f"python{version}"), *map(str, _pyenv_candidates(version))]:
        if not command:
            continue
        tried.append(command)
        probed = _probe(command)
        if probed and probed[0].startswith(version + "."):
            return Interpreter(version, probed[0], probed[1])
    return (f"no CPython {version} on this machine (python{version} on PATH, "
            f"$PYENV_ROOT/versions/{version}.*: {', '.join(tried) or 'none found'})")


def _pip(python: Path, *args: str) -> None:
    cmd = [str(python), "-m", "pip", "install", "-q", "--disable-pip-version-check", *args]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=1200)
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed (exit code {r.returncode}):\n{(r.stderr or r.stdout)[-3000:]}")


def environment(interpreter: Interpreter, fallback_root: Path) -> Path:
    """The python of ``interpreter``'s virtual environment with fmpy (made now unless cached)."""
    from fmus.common import cachedir

    key = hashlib.sha256(f"{_RECIPE}{interpreter.executable}".encode()).hexdigest()[:12]
    name = f"{interpreter.full_version}-{key}"
    folder = cachedir.cache_folder("pythons", name) or (Path(fallback_root) / name)
    venv, ready = folder / "venv", folder / "ready"
    python = venv / "bin" / "python"
    if ready.is_file() and python.is_file():
        return python
    shutil.rmtree(venv, ignore_errors=True)
    folder.mkdir(parents=True, exist_ok=True)
    r = subprocess.run([str(interpreter.executable), "-m", "venv", str(venv)], capture_output=True, text=True,
                       timeout=600)
    if r.returncode != 0:
        raise RuntimeError(f"{interpreter.executable} -m venv {venv} failed: {r.stderr.strip()}")
    _pip(python, "--no-deps", *FMPY)
    _pip(python, *FMPY_NEEDS)
    ready.write_text(f"{interpreter.executable}\n{sys.version.split()[0]}\n")
    return python
