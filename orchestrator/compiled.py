"""The master's compiled stepping loop (``steploop.c``): compiled on first use, cached, or absent.

``steploop.c`` is a Python extension whose ``Loop`` runs Jacobi and Gauss-Seidel over FMI 2.0
binaries without a Python call per step (``algorithms.Stepper`` builds it).  :func:`load`
compiles it with the C compiler of this Python (``sysconfig``'s ``CC``, else ``gcc``/``cc``)
against this Python's headers, once per source, Python version and machine, into
``<cache>/orchestrator-steploop/<key>/``, where ``<cache>`` is the first trusted cache folder of
``fmus.common.cachedir`` (owned by this user, not writable by others, created with mode
0700).  It writes to a temporary name and renames it into place, so that processes starting
together (a sweep's workers) do not trip over each other, and records the SHA-256 of the library
beside it (``.sha256``): a library whose bytes do not match is compiled again, never loaded.
With no trusted cache folder it is compiled into a fresh private temporary folder for this
process only (a warning says so).  Without a compiler or the Python headers :func:`load` returns
None and the master runs its Python loop (a warning says so); ``DMSERVO_MASTER_LOOP=python``
asks for the Python loop (:func:`python_loop_asked`).
"""
from __future__ import annotations

import functools
import hashlib
import importlib.machinery
import importlib.util
import logging
import os
import shutil
import sys
import sysconfig
import tempfile
from pathlib import Path

from fmus.common import cachedir
from fmus.common.atomic import replace_bytes, replacing

LOG = logging.getLogger("orchestrator")
SOURCE = Path(__file__).with_name("steploop.c")
FLAGS = ("-O2", "-shared", "-fPIC", "-std=c99", "-Wall", "-Wextra", "-fvisibility=hidden")
_NAME = "orchestrator._steploop"
#: the environment switch of the master's loop: "python" runs the Python loop of algorithms.py
SWITCH = "DMSERVO_MASTER_LOOP"
_loaded: list = []  # [module or None] once tried


def python_loop_asked() -> bool:
    """``DMSERVO_MASTER_LOOP=python``: the Python loop everywhere (ValueError for another value
    than ``python`` or ``compiled``, the default, so that a typo does not pass unnoticed)."""
    value = os.environ.get(SWITCH, "").strip().lower()
    if value not in ("", "compiled", "python"):
        raise ValueError(f"{SWITCH}={os.environ[SWITCH]!r}: expected 'compiled' (the default) or 'python'")
    return value == "python"


def _compiler() -> list[str] | None:
    cc = (sysconfig.get_config_var("CC") or "").split()
    if cc and shutil.which(cc[0]):
        return cc
    for name in ("gcc", "cc"):
        if shutil.which(name):
            return [name]
    return None


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _compile(target: Path, cc: list[str], include: str) -> None:
    """Compile into ``target`` and record its SHA-256 in ``target.sha256``, each renamed into place
    (the library first: until its record follows, :func:`_verified` refuses it, and it is
    compiled again rather than loaded)."""
    import subprocess

    with replacing(target) as partial:  # the compiler writes the temporary file
        r = subprocess.run([*cc, *FLAGS, f"-I{include}", str(SOURCE), "-o", str(partial)], capture_output=True,
                           text=True)
        if r.returncode != 0:
            raise OSError(f"{' '.join(cc)} failed on {SOURCE.name}: {r.stderr.strip()[-2000:]}")
        digest = _digest(partial)
    replace_bytes(_sidecar(target), (digest + "\n").encode())


def _sidecar(target: Path) -> Path:
    return target.with_name(target.name + ".sha256")


def _verified(target: Path) -> bool:
    """True when ``target`` is a regular file whose SHA-256 is the one recorded at compile time."""
    try:
        if target.is_symlink() or not target.is_file():
            return False
        return _sidecar(target).read_text().strip() == _digest(target)
    except OSError:
        return False


def _import(path: Path):
    loader = importlib.machinery.ExtensionFileLoader(_NAME, str(path))
    spec = importlib.util.spec_from_file_location(_NAME, path, loader=loader)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _suffix() -> str:
    return sysconfig.get_config_var("EXT_SUFFIX") or importlib.machinery.EXTENSION_SUFFIXES[0]


def cache_key(cc: list[str]) -> str:
    """The cache sub-folder of the loop: its source, this Python, the compiler and the flags."""
    return hashlib.sha256(SOURCE.read_bytes() + repr((sys.version, _suffix(), cc, FLAGS)).encode()).hexdigest()[:16]


def build(private: list | None = None) -> Path | None:
    """The path of the compiled loop (compiled now if needed), or None if it cannot be made.

    ``private``: when no cache folder can be trusted, the fresh temporary folder the loop was
    compiled into is appended to it (the caller removes it once the library is loaded)."""
    cc = _compiler()
    include = sysconfig.get_paths().get("include", "")
    if cc is None or not (Path(include) / "Python.h").is_file():
        LOG.warning("no C compiler or no Python.h: the master steps in Python (slower)")
        return None
    suffix = _suffix()
    key = cache_key(cc)
    reasons: list[str] = []
    folder = cachedir.cache_folder("orchestrator-steploop", key, reasons=reasons)
    if folder is not None:
        target = folder / f"_steploop{suffix}"
        try:
            if not _verified(target):
                if target.exists() or target.is_symlink():
                    LOG.warning("%s does not match the SHA-256 recorded when it was compiled: compiled again", target)
                _compile(target, cc, include)
            return target
        except OSError as exc:
            reasons.append(f"{folder}: {exc}")
    # Nowhere to keep it: a folder of our own that nobody else can know in advance (mkdtemp: a
    # random name, mode 0700), for this process only.
    tmp = Path(tempfile.mkdtemp(prefix="dmservo-steploop-"))
    if private is not None:
        private.append(tmp)
    LOG.warning("no trusted cache folder for the master's compiled loop (%s): compiled for this process only",
                "; ".join(reasons))
    target = tmp / f"_steploop{suffix}"
    try:
        _compile(target, cc, include)
    except OSError as exc:
        LOG.warning("cannot compile the master's loop (%s): the master steps in Python (slower)", exc)
        return None
    return target


def load():
    """The ``_steploop`` module, or None without a compiler (tried once per process)."""
    if not _loaded:
        private: list[Path] = []
        try:
            path = build(private)
            module = _import(path) if path is not None else None
        except Exception as exc:  # noqa: BLE001 - without it the master steps in Python
            LOG.warning("the master's compiled loop is not available (%s): the master steps in Python (slower)", exc)
            module = None
        finally:
            for folder in private:  # the loaded library stays mapped; nothing else needs the file
                shutil.rmtree(folder, ignore_errors=True)
        _loaded.append(module)
    return _loaded[0]


@functools.lru_cache(maxsize=None)
def clock_cost() -> float:
    """Seconds a call timed by the compiled loop costs beyond the call (measured once per process)."""
    return load().clock_cost()
