"""The optional C helper of the hot loop (``fmicall.c``): compiled on first use, cached, or absent.

``fmicall.c`` is a small Python extension whose ``Call`` objects call one FMI function of one
FMU instance (fmi2DoStep, fmi2GetReal, fmi2SetReal) without ctypes: about 0.5 us less per call,
8 calls per step of the paper's system (``docs/benchmarks.md``).  :func:`load` compiles it with
the C compiler of this Python (``sysconfig``'s ``CC``, else ``gcc``/``cc``) against this Python's
headers, once per source, Python version and machine, into the first writable of

1. ``$DMSERVO_CACHE_DIR/orchestrator-fmicall/<key>/``,
2. ``$XDG_CACHE_HOME/dmservo/...`` or ``~/.cache/dmservo/...``,
3. ``<tempdir>/dmservo-cache-<uid>/...``,

writing to a temporary name and renaming it into place, so that processes starting together
(a sweep's workers) do not trip over each other.  Without a compiler or the Python headers, or
with ``DMSERVO_NO_ACCEL=1``, :func:`load` returns None and the master calls the FMUs through
ctypes: the same calls and results, a little slower.
"""
from __future__ import annotations

import hashlib
import importlib.machinery
import importlib.util
import logging
import os
import shutil
import subprocess
import sys
import sysconfig
import tempfile
from pathlib import Path

LOG = logging.getLogger("dmservo_orchestrator")
SOURCE = Path(__file__).with_name("fmicall.c")
FLAGS = ("-O2", "-shared", "-fPIC", "-std=c99", "-Wall", "-Wextra", "-fvisibility=hidden")
_NAME = "dmservo_orchestrator._fmicall"
_loaded: list = []  # [module or None] once tried


def disabled() -> bool:
    return os.environ.get("DMSERVO_NO_ACCEL", "0").strip() not in ("", "0")


def _cache_roots() -> list[Path]:
    roots = []
    if os.environ.get("DMSERVO_CACHE_DIR"):
        roots.append(Path(os.environ["DMSERVO_CACHE_DIR"]))
    xdg = os.environ.get("XDG_CACHE_HOME")
    roots.append((Path(xdg) if xdg else Path.home() / ".cache") / "dmservo")
    uid = os.getuid() if hasattr(os, "getuid") else "user"
    roots.append(Path(tempfile.gettempdir()) / f"dmservo-cache-{uid}")
    return roots


def _compiler() -> list[str] | None:
    cc = (sysconfig.get_config_var("CC") or "").split()
    if cc and shutil.which(cc[0]):
        return cc
    for name in ("gcc", "cc"):
        if shutil.which(name):
            return [name]
    return None


def _compile(target: Path, cc: list[str], include: str) -> None:
    tmp = target.with_name(f".{target.name}.{os.getpid()}.tmp")
    try:
        r = subprocess.run([*cc, *FLAGS, f"-I{include}", str(SOURCE), "-o", str(tmp)], capture_output=True, text=True)
        if r.returncode != 0:
            raise OSError(f"{' '.join(cc)} failed on {SOURCE.name}: {r.stderr.strip()[-2000:]}")
        os.replace(tmp, target)
    finally:
        if tmp.exists():
            tmp.unlink()


def _import(path: Path):
    loader = importlib.machinery.ExtensionFileLoader(_NAME, str(path))
    spec = importlib.util.spec_from_file_location(_NAME, path, loader=loader)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def build() -> Path | None:
    """The path of the compiled helper (compiled now if needed), or None if it cannot be made."""
    cc = _compiler()
    include = sysconfig.get_paths().get("include", "")
    if cc is None or not (Path(include) / "Python.h").is_file():
        LOG.debug("no C compiler or Python.h: the master calls the FMUs through ctypes")
        return None
    suffix = sysconfig.get_config_var("EXT_SUFFIX") or importlib.machinery.EXTENSION_SUFFIXES[0]
    key = hashlib.sha256(SOURCE.read_bytes() + repr((sys.version, suffix, cc, FLAGS)).encode()).hexdigest()[:16]
    for root in _cache_roots():
        folder = root / "orchestrator-fmicall" / key
        target = folder / f"_fmicall{suffix}"
        try:
            if not target.is_file():
                folder.mkdir(parents=True, exist_ok=True)
                _compile(target, cc, include)
            return target
        except OSError as exc:
            LOG.debug("cannot build the FMI call helper in %s: %s", folder, exc)
    return None


def load():
    """The ``_fmicall`` module, or None (tried once per process)."""
    if not _loaded:
        module = None
        if not disabled():
            try:
                path = build()
                module = _import(path) if path is not None else None
            except Exception as exc:  # noqa: BLE001 - without the helper the master still works
                LOG.debug("the FMI call helper is not available: %s", exc)
                module = None
        _loaded.append(module)
    return _loaded[0]
