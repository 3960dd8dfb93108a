"""Loads the plant kernel (``kernel.py``): compiled ahead of time, compiled by numba, or as plain Python.

Which kernel, in this order (:func:`backend`):

1. **aot**: the extension module ``_kernel_aot<EXT_SUFFIX>`` beside ``kernel.py``, which
   ``dmservo build`` compiles from ``kernel.py`` with Cython (``dmservo/kernel_aot.py``) and ships
   in the plant FMU. Nothing is compiled and numba is not imported: loading it takes milliseconds.
   It is used only if it loads in this interpreter (its file suffix names the CPython version and
   platform it was built for; a file for another one is not even tried), if its bytes are those
   recorded at build time beside it (``_kernel_aot.sha256``: checked on a private copy, which is
   what is loaded; a truncated library mapped as it is would kill the host with SIGBUS) and if it
   was built from exactly the ``kernel.py`` beside it (the SHA-256 recorded in the module).
   A checkout has no such module (``dmservo build`` puts it into the FMU only): there the order
   starts at numba, without a word; in an FMU a missing one is a fallback like any other.
2. **numba**: ``kernel.py`` compiled at its first call, cached (below).
3. **python**: ``kernel.py`` run as plain Python on lists, about 35 times slower.

A kernel that is shipped but cannot be used, and the plain-Python kernel, are reported by
:func:`fallback_warning` (the plant FMU logs it at fmi2Warning): what it fell back to, why, and
what to do. ``DMSERVO_NO_NUMBA=1`` takes numba out of the order (the aot kernel is still used
when valid: it does not need numba). ``DMSERVO_KERNEL=aot|numba|python`` forces one kernel, for
tests and benchmarks: if that one cannot be loaded, :class:`KernelUnavailable` says why (no
silent substitute for an explicit request).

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

Every file is read once, when this module is imported (:class:`Shipped`): the instances of an FMU
share this module, and the folder it was imported from is the first instance's, which its host
may delete and someone else re-create under the same name.
"""
from __future__ import annotations

import contextlib
import hashlib
import importlib
import importlib.machinery
import importlib.util
import logging
import os
import sys
import tempfile
from pathlib import Path

import numpy as np
from dmservo_fmu_common import cachedir
from dmservo_fmu_common.atomic import replacing

SOURCE = Path(__file__).with_name("kernel.py")
#: the ahead-of-time kernel's import name in this package (dmservo/kernel_aot.py builds it)
AOT_MODULE = "_kernel_aot"
#: beside it, the build's record of its bytes: ``<sha256>  <file name>`` (dmservo/kernel_aot.py)
AOT_RECORD = AOT_MODULE + ".sha256"
#: the kernels, in the order they are tried
KINDS = ("aot", "numba", "python")
#: the plain-Python kernel's time over numba's per 10 ms step of the plant (docs/benchmarks.md,
#: table 5: 346.6 against 9.6 us)
PYTHON_SLOWDOWN = 35
_FIXED_MTIME = 315532800  # 1980-01-01 00:00 UTC, the date the FMU archives carry
_PACKAGE = __package__ or "dmservo_plant"
LOG = logging.getLogger("dmservo_plant.kernel_loader")


class KernelUnavailable(ImportError):
    """A kernel cannot be loaded here; the message says which, why and what to do."""


class _NotShipped(KernelUnavailable):
    """No ahead-of-time kernel beside kernel.py (a checkout): not a fallback worth a warning."""


def _no_numba_env() -> bool:
    return os.environ.get("DMSERVO_NO_NUMBA", "0").strip() not in ("", "0")


def forced_kind() -> str | None:
    """The kernel ``DMSERVO_KERNEL`` forces (``aot``, ``numba`` or ``python``), or None."""
    value = os.environ.get("DMSERVO_KERNEL", "").strip()
    if not value:
        return None
    if value.lower() not in KINDS:
        raise KernelUnavailable(f"DMSERVO_KERNEL={value!r} is not a plant kernel: expected one of {', '.join(KINDS)} "
                                "(or unset, to take the first that loads)")
    return value.lower()


def _numba_problem() -> str | None:
    """Why numba is not used (``DMSERVO_NO_NUMBA``, or its import error), or None."""
    if _no_numba_env():
        return "DMSERVO_NO_NUMBA is set"
    try:
        import numba  # noqa: F401
    except Exception as exc:  # not installed, or broken (e.g. an llvmlite mismatch)
        return f"numba does not import in {sys.executable} ({type(exc).__name__}: {exc})"
    return None


def numba_requested() -> bool:
    """False when ``DMSERVO_NO_NUMBA`` is set (to anything but ``0``) or numba does not import."""
    return _numba_problem() is None


def _interpreter() -> str:
    return (f"{sys.implementation.name} {sys.version.split()[0]} ({sys.implementation.cache_tag}), "
            f"which loads {importlib.machinery.EXTENSION_SUFFIXES[0]}")


def aot_files(folder: Path | None = None) -> list[Path]:
    """The ahead-of-time kernel files in ``folder`` (default: beside kernel.py), for any interpreter."""
    folder = SOURCE.parent if folder is None else folder
    try:
        return sorted(f for f in folder.iterdir() if f.name.startswith(AOT_MODULE + ".")
                      and f.suffix in (".so", ".pyd", ".dylib") and f.is_file())
    except OSError:
        return []


class Shipped:
    """What the folder of kernel.py holds, read once (see the module doc): the source's bytes, the
    ahead-of-time kernel for this interpreter (its bytes) and the build's record of them; whether
    the folder is an FMU's resources (``slavemodule.txt`` above it: a missing kernel is then a
    fallback to report, not a checkout's normal case)."""

    def __init__(self, folder: Path):
        self.folder = folder
        self.source = (folder / "kernel.py").read_bytes()
        self.in_fmu = (folder.parent / "slavemodule.txt").is_file()
        self.aot_names = [f.name for f in aot_files(folder)]
        self.aot_name = next((AOT_MODULE + suffix for suffix in importlib.machinery.EXTENSION_SUFFIXES
                              if AOT_MODULE + suffix in self.aot_names), None)
        self.aot_bytes = (folder / self.aot_name).read_bytes() if self.aot_name else None
        try:
            self.record = (folder / AOT_RECORD).read_text(encoding="ascii") if self.aot_name else None
        except (OSError, UnicodeDecodeError):
            self.record = None

    def aot_problem(self) -> str | None:
        """Why the ahead-of-time kernel's bytes are not those the build recorded, or None."""
        if self.record is None:
            return (f"the kernel compiled ahead of time ({self.aot_name}) has no readable record of its SHA-256 "
                    f"({AOT_RECORD}) beside it, so it cannot be checked before it is loaded")
        digest, _, name = self.record.strip().partition("  ")
        got = hashlib.sha256(self.aot_bytes).hexdigest()
        if name != self.aot_name or digest != got:
            return (f"the kernel compiled ahead of time ({self.aot_name}, {len(self.aot_bytes)} bytes) is not the "
                    f"library the build recorded in {AOT_RECORD} (SHA-256 {got[:16]}..., recorded "
                    f"{digest[:16] or 'none'}... for {name or 'no file'}): truncated or changed since the build")
        return None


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
        with replacing(target) as partial:
            partial.write_bytes(source)
            os.utime(partial, (_FIXED_MTIME, _FIXED_MTIME))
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
    """A loaded kernel module and the containers it works on (numpy arrays or lists).

    ``kind`` is ``aot``, ``numba`` or ``python``; ``skipped`` the kernels tried before it that are
    present but could not be used, as ``(kind, reason)``."""

    def __init__(self, module, origin: Path, kind: str, skipped: tuple[tuple[str, str], ...] = ()):
        self.kernel = module
        self.compiled: bool = module.COMPILED
        self.name: str = module.BACKEND
        self.origin = origin
        self.kind = kind
        self.skipped = skipped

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


def _load_aot() -> Backend:
    """The ahead-of-time kernel beside kernel.py, checked: for this interpreter, the bytes the build
    recorded (loaded from a private copy of them), from this kernel.py."""
    shipped = _SHIPPED
    if not shipped.aot_names:
        if shipped.in_fmu:
            raise KernelUnavailable(f"the FMU has no kernel compiled ahead of time ({AOT_MODULE}*.so beside "
                                    f"{SOURCE.name} is missing): rebuild the FMU (dmservo build)")
        raise _NotShipped(f"no {AOT_MODULE} module beside {SOURCE} (dmservo build compiles it into the plant FMU)")
    if shipped.aot_name is None:
        raise KernelUnavailable(f"the kernel compiled ahead of time ({', '.join(shipped.aot_names)}) is for "
                                f"another Python than this {_interpreter()}: rebuild the FMU with this Python "
                                "(dmservo build)")
    problem = shipped.aot_problem()
    if problem:
        raise KernelUnavailable(f"{problem}: rebuild the FMU (dmservo build)")
    with _private_copy(shipped.aot_bytes, shipped.aot_name) as copy:
        b = load_aot(copy, f"{_PACKAGE}.{AOT_MODULE}", source=shipped.source, shown=shipped.aot_name)
    origin = SOURCE.with_name(shipped.aot_name)
    b.kernel.__file__ = str(origin)  # the copy is gone; the module came from the FMU's file
    return Backend(b.kernel, origin, "aot")


@contextlib.contextmanager
def _private_copy(data: bytes, name: str):
    """A file of this user's alone holding ``data`` (in the trusted cache folder, else a new
    private temporary folder), removed when the block ends: once loaded, a library stays mapped."""
    folder = cachedir.cache_folder("plant-kernel")
    made = None
    if folder is None:
        made = folder = Path(tempfile.mkdtemp(prefix="dmservo_kernel_aot_"))
    fd, path = tempfile.mkstemp(prefix=".", suffix="." + name, dir=folder)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        yield Path(path)
    finally:
        os.unlink(path)
        if made is not None:
            os.rmdir(made)


def load_aot(path: Path, name: str | None = None, source: bytes | None = None, shown: str | None = None) -> Backend:
    """The ahead-of-time kernel in the extension file ``path``, imported as ``name`` (default: a
    name of its own, for tests and benchmarks), if it was built from ``source`` (default: the bytes
    of :data:`SOURCE`); ``shown`` is the file name the messages give (default ``path``'s).

    The last component of ``name`` must be ``_kernel_aot`` (the extension's ``PyInit__kernel_aot``).
    Raises :class:`KernelUnavailable` when it does not load or was built from another source."""
    path = Path(path)
    shown = shown or path.name
    expected = hashlib.sha256(SOURCE.read_bytes() if source is None else source).hexdigest()
    name = name or f"{_PACKAGE}._aot_{hashlib.sha256(str(path).encode()).hexdigest()[:12]}.{AOT_MODULE}"
    module = sys.modules.get(name)
    if module is None:
        try:
            spec = importlib.util.spec_from_file_location(
                name, path, loader=importlib.machinery.ExtensionFileLoader(name, str(path)))
            module = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(module)
        except Exception as exc:  # ImportError (undefined symbol, wrong ELF), or anything its init raised
            raise KernelUnavailable(f"the kernel compiled ahead of time ({shown}) does not load in this "
                                    f"{_interpreter()} ({type(exc).__name__}: {exc}): rebuild the FMU with this "
                                    "Python (dmservo build)") from exc
        finally:
            # Cython's module init also enters itself in sys.modules under its own name, if free;
            # nothing needs that entry, and an FMU's code must not claim host names.
            if module is not None and sys.modules.get(AOT_MODULE) is module and name != AOT_MODULE:
                del sys.modules[AOT_MODULE]
    built_from = getattr(module, "SOURCE_SHA256", None)
    if built_from != expected or getattr(module, "AOT", False) is not True:
        raise KernelUnavailable(f"the kernel compiled ahead of time ({shown}) was built from another kernel.py "
                                f"(SHA-256 {str(built_from)[:16]}..., the kernel.py beside it has {expected[:16]}...): "
                                "rebuild the FMU (dmservo build)")
    sys.modules[name] = module
    return Backend(module, path, "aot")


def _load_numba() -> Backend:
    problem = _numba_problem()
    if problem:
        raise KernelUnavailable(problem)
    source = _SHIPPED.source
    path = stable_copy(source)
    if path is None:  # nowhere to write: compile in place, without a lasting cache
        module = importlib.import_module(f"{_PACKAGE}.kernel")
        path = SOURCE
    else:
        module = _exec_module(path.stem, path, force_python=False, source=source)
    if not module.COMPILED:  # numba imported here but not in the kernel module
        raise KernelUnavailable(f"numba did not compile {path}")
    return Backend(module, path, "numba")


def _load_python() -> Backend:
    return Backend(_exec_module(f"{_PACKAGE}._kernel_python", SOURCE, force_python=True, source=_SHIPPED.source),
                   SOURCE, "python")


_SHIPPED = Shipped(SOURCE.parent)
_LOADERS = {"aot": _load_aot, "numba": _load_numba, "python": _load_python}
_BY_KIND: dict[str, Backend] = {}
_CHOSEN: dict[str, Backend] = {}


def _get(kind: str) -> Backend:
    if kind not in _BY_KIND:
        _BY_KIND[kind] = _LOADERS[kind]()
    return _BY_KIND[kind]


def backend(python: bool = False, kind: str | None = None) -> Backend:
    """The kernel backend.

    By default the first of :data:`KINDS` that loads (``DMSERVO_KERNEL`` forces one); ``kind``
    asks for one (``python=True`` is ``kind="python"``; the tests compare them). An explicitly
    requested kernel that cannot be loaded raises :class:`KernelUnavailable` with the reason."""
    if python:
        kind = "python"
    if kind is None:
        kind = forced_kind()
    elif kind not in KINDS:
        raise ValueError(f"kind={kind!r}: expected one of {', '.join(KINDS)}")
    if kind is not None:
        return _get(kind)
    if "auto" not in _CHOSEN:
        skipped: list[tuple[str, str]] = []
        for k in KINDS:
            try:
                chosen = _get(k)
                break
            except _NotShipped:
                continue
            except KernelUnavailable as exc:
                skipped.append((k, str(exc)))
        _CHOSEN["auto"] = Backend(chosen.kernel, chosen.origin, chosen.kind, tuple(skipped))
    return _CHOSEN["auto"]


def fallback_warning(who: str) -> str | None:
    """None when the plant runs the kernel it should (ahead of time, or numba where none is
    shipped); else the warning the plant FMU logs: what the kernel fell back to, why, and what
    to do (for the plain-Python kernel, the factor and the command that installs numba)."""
    b = backend()
    if b.kind == "aot" or (b.kind == "numba" and not b.skipped):
        return None
    why = "; ".join(reason for _, reason in b.skipped) or f"DMSERVO_KERNEL={forced_kind()}"
    if b.kind == "numba":
        return (f"{who}: {why}; the plant kernel is compiled by numba instead (its first use on this machine "
                "compiles it for seconds, then it is cached)")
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
    for kind, reason in b.skipped:
        print(f"not used: {kind}: {reason}")
