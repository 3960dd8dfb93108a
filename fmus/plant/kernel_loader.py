"""Loads the plant kernel (``kernel.py``) compiled with numba, or as plain Python.

numba's on-disk cache is keyed by the source file's path and modification time.  An FMU is
extracted into a fresh temporary folder every time it is loaded, so a cache next to the
extracted ``kernel.py`` would never be found again and every process would compile the kernel
anew (seconds, see ``README.md``).  With numba, this module therefore imports the kernel from a
*stable copy*: the source's bytes, written once to ``<cache>/plant-kernel/<sha256[:16]>/`` with a
fixed modification time, where ``<cache>`` is the first trusted cache folder of
``dmservo_fmu_common.cachedir`` (``$DMSERVO_CACHE_DIR``, ``$XDG_CACHE_HOME/dmservo`` or
``~/.cache/dmservo``, ``<tempdir>/dmservo-cache-<uid>``; only a folder owned by this user and not
writable by others, created with mode 0700: numba's cache files are pickles, run when loaded).

The same source then always has the same path and stamp, and numba's cache (``__pycache__`` next
to the copy, or under ``$NUMBA_CACHE_DIR`` if the user set it) is hit by every FMU instance, in
every process, wherever the FMU was extracted.  A changed kernel has a new hash, hence a new
folder: no stale code can be loaded.  An existing copy is used only if its bytes are the
source's, and the module is compiled from the FMU's own source bytes (``compile``/``exec``),
never from a ``.pyc`` that Python's import would pick up beside the copy (a ``.pyc`` header holds
only the source's size and stamp, both known to anyone).  If no cache folder can be trusted the
kernel is imported in place (compiled at each start) and a warning says so.

Without numba (not installed, broken, or ``DMSERVO_NO_NUMBA=1``) the kernel runs as plain
Python on lists: the FMU works everywhere, about 35 times slower, and the plant FMU says so once
per instance at warning level with what to install (:func:`slow_path_warning`).
"""
from __future__ import annotations

import hashlib
import importlib
import importlib.util
import logging
import os
import sys
from pathlib import Path

import numpy as np
from dmservo_fmu_common import cachedir

SOURCE = Path(__file__).with_name("kernel.py")
#: the plain-Python kernel's time over numba's per 10 ms step of the plant (docs/benchmarks.md,
#: table 5: 346.6 against 9.6 us)
PYTHON_SLOWDOWN = 35
_FIXED_MTIME = 315532800  # 1980-01-01 00:00 UTC, the date the FMU archives carry
_PACKAGE = __package__ or "dmservo_plant"
LOG = logging.getLogger("dmservo_plant.kernel_loader")


def numba_requested() -> bool:
    """False when ``DMSERVO_NO_NUMBA`` is set (to anything but ``0``) or numba does not import."""
    if os.environ.get("DMSERVO_NO_NUMBA", "0").strip() not in ("", "0"):
        return False
    try:
        import numba  # noqa: F401
    except Exception:  # not installed, or broken (e.g. an llvmlite mismatch)
        return False
    return True


def stable_copy(source: bytes) -> Path | None:
    """The path of a copy of ``source`` in a trusted cache folder (``dmservo_fmu_common.cachedir``),
    or None when there is none."""
    digest = hashlib.sha256(source).hexdigest()[:16]
    name = f"dmservo_plant_kernel_{digest}.py"
    reasons: list[str] = []
    folder = cachedir.cache_folder("plant-kernel", digest, reasons=reasons)
    if folder is None:
        LOG.warning("no trusted cache folder for the plant kernel (%s): compiled in place, without a lasting "
                    "cache (seconds at each start)", "; ".join(reasons))
        return None
    target = folder / name
    try:
        if target.is_file() and not target.is_symlink() and target.read_bytes() == source:
            return target
        # another process may write the same copy at the same time: write, then rename
        tmp = folder / f".{name}.{os.getpid()}.tmp"
        tmp.write_bytes(source)
        os.utime(tmp, (_FIXED_MTIME, _FIXED_MTIME))
        os.replace(tmp, target)
        return target
    except OSError as exc:
        LOG.warning("cannot write the plant kernel's copy into %s (%s): compiled in place, without a lasting "
                    "cache", folder, exc)
        return None


def _exec_module(name: str, path: Path, force_python: bool, source: bytes | None = None):
    """Run ``source`` (default: ``path``'s bytes, read once) as module ``name`` with ``__file__``
    = ``path``.  Compiled here from those bytes: the import system would load a ``.pyc`` from
    ``__pycache__`` beside ``path`` if its header matches, whoever wrote it."""
    if source is None:
        source = path.read_bytes()
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    module.FORCE_PYTHON = force_python
    code = compile(source, str(path), "exec", dont_inherit=True)
    sys.modules[name] = module  # numba's cache resolves the functions' globals through it
    try:
        exec(code, module.__dict__)
    except BaseException:
        sys.modules.pop(name, None)
        raise
    return module


class Backend:
    """A loaded kernel module and the containers it works on (numpy arrays or lists)."""

    def __init__(self, module, origin: Path):
        self.kernel = module
        self.compiled: bool = module.COMPILED
        self.name: str = module.BACKEND
        self.origin = origin

    def vector(self, values) -> "np.ndarray | list[float]":
        """A fresh float container with ``values``."""
        if self.compiled:
            return np.array(values, dtype=np.float64)
        return [float(v) for v in values]

    def as_vector(self, values) -> "np.ndarray | list[float]":
        """``values`` as the kernel's float container; no copy when it is one already."""
        if self.compiled:
            return np.ascontiguousarray(values, dtype=np.float64)
        return values if type(values) is list else [float(v) for v in values]

    def ivector(self, values) -> "np.ndarray | list[int]":
        """A fresh int container with ``values``."""
        if self.compiled:
            return np.array(values, dtype=np.int64)
        return [int(v) for v in values]

    def zeros(self, n: int) -> "np.ndarray | list[float]":
        return np.zeros(n) if self.compiled else [0.0] * n

    def __repr__(self) -> str:
        return f"Backend({self.name!r}, {str(self.origin)!r})"


_BACKENDS: dict[bool, Backend] = {}


def backend(python: bool = False) -> Backend:
    """The kernel backend: compiled when numba is available (the default), or ``python=True``
    for the plain-Python kernel (also when numba is installed; the tests compare the two)."""
    python = python or not numba_requested()
    if python not in _BACKENDS:
        if python:
            module = _exec_module(f"{_PACKAGE}._kernel_python", SOURCE, force_python=True)
            _BACKENDS[python] = Backend(module, SOURCE)
        else:
            source = SOURCE.read_bytes()
            path = stable_copy(source)
            if path is None:  # nowhere to write: compile in place, without a lasting cache
                module = importlib.import_module(f"{_PACKAGE}.kernel")
                path = SOURCE
            else:
                module = _exec_module(path.stem, path, force_python=False, source=source)
            _BACKENDS[python] = Backend(module, path)
    return _BACKENDS[python]


def slow_path_warning(who: str) -> str | None:
    """None when the plant's kernel is compiled; else the warning the plant FMU logs: the factor,
    why, and the command that installs numba into this interpreter."""
    if backend().compiled:
        return None
    if os.environ.get("DMSERVO_NO_NUMBA", "0").strip() not in ("", "0"):
        why = "DMSERVO_NO_NUMBA is set"
    else:
        why = f"numba does not import in {sys.executable}"
    return (f"{who}: the plant kernel runs as plain Python, about {PYTHON_SLOWDOWN} times slower than compiled "
            f"({why}); for the compiled kernel: {sys.executable} -m pip install numba")


def warm_up() -> float:
    """Compile (or load from the cache) what an FMU instance calls; returns the seconds it took.

    ``python -m dmservo_plant.kernel_loader`` runs it and says where the kernel lives: after
    that, every process on this machine (and this user) starts warm.
    """
    import time

    from .integrator import PlantIntegrator
    from .model import PlantParameters, preloaded_state

    t0 = time.perf_counter()
    p = PlantParameters()
    p.problems()
    integ = PlantIntegrator(p, preloaded_state(0.0, p), 0.0)
    integ.advance(0.01, 1.0, 0.0)
    integ.contact_torques()
    return time.perf_counter() - t0


if __name__ == "__main__":
    _loader = importlib.import_module(f"{_PACKAGE}.kernel_loader")  # the one the plant uses
    seconds = _loader.warm_up()
    b = _loader.backend()
    print(f"plant kernel: {b.name}, from {b.origin}; first call {seconds:.2f} s")
