"""Compile the plant kernel ahead of time with Cython, for the plant FMU (``dmservo build``).

Why: numba compiles ``kernel.py`` at its first call (seconds, inside the host's first
``fmi2DoStep``: 8-19 s with an empty cache, ``docs/benchmarks.md``) and every fresh process pays
``import numba`` and its cache load (0.6-1.6 s to the first step). A tool that instantiates the plant must not wait
for a compiler (issue 13), so ``dmservo build`` compiles the kernel here, once, and ships the
extension module in the FMU as ``resources/dmservo_plant/_kernel_aot<EXT_SUFFIX>``;
``dmservo_plant.kernel_loader`` loads it first and falls back to numba, then plain Python.

What is compiled: the bytes of ``kernel.py`` itself, in Cython's pure-Python mode, with the C
types of ``kernel.pxd`` beside it (the physics stays written once, in Python; the ``.pxd`` holds
only declarations), plus a two-line record appended at the end of the compiled copy:
``SOURCE_SHA256`` (the SHA-256 of ``kernel.py``'s bytes, which the loader compares with the
``kernel.py`` beside the module before it uses it) and ``BACKEND`` (what compiled it). Beside the
module the FMU carries ``_kernel_aot.sha256``, the library's own SHA-256: the loader loads only a
private copy whose bytes match it (a truncated library, mapped as it is, would kill the host with
SIGBUS when a page past its end is touched). The module
is named ``_kernel_aot``: an extension's init function is ``PyInit_<last name component>``, and
the FMU's isolating loader imports it as ``_dmservo_fmu_<digest>.dmservo_plant._kernel_aot``.

Chosen: Cython 3 (a well-kept compiler; it uses the gcc the build already needs, and compiles
this file in about 15 s with little memory). Not Pythran: on this kernel g++ used more than 20 GB
for over 10 minutes and was stopped. Not ``numba.pycc``: deprecated.

The directives, and why each is safe here:

* ``boundscheck=False``, ``wraparound=False``, ``initializedcheck=False``: the kernel indexes its
  flat containers with non-negative offsets of its own layout (as numba runs it, unchecked);
  the callers (``integrator.py``, ``model.py``) make the containers with the kernel's sizes.
* ``infer_types=True``: locals get C types from what is assigned (int64 modes stay C integers).
* ``cpow=True``: ``a ** b`` is C's ``pow`` on doubles, as numba computes it (the kernel's bases
  are >= 0).
* ``cdivision`` is left False, on purpose: with it, Cython 3.3 compiles a true division of two
  integer literals as C integer division (``A21 = 1 / 5`` became 0, ``DENSE`` lost its values:
  the step results were wrong by radians). Without it every division keeps Python's meaning
  (a zero divisor raises ZeroDivisionError, which reaches the caller: the functions are not
  ``noexcept``); the cost is one predictable branch per division.

C flags: ``-O2 -fno-strict-aliasing`` (Python's own), ``-ffp-contract=off`` so that no fused
multiply-add changes a rounding (the compiled kernel then gives the plain-Python kernel's numbers
bit for bit, ``tests/test_plant_kernel.py``), no ``-march=native``: the FMU goes to other machines.

Compiled once per input: the result is kept in ``<cache>/plant-kernel-aot/<key>/`` (``<cache>``:
the first trusted folder of ``dmservo_fmu_common.cachedir``; otherwise in the build folder's
``native/plant-kernel-aot/<key>/``), ``<key>`` a digest of ``kernel.py``, ``kernel.pxd``, this
file, the Cython and gcc versions, the flags and this Python. The library's SHA-256 is recorded
beside it and checked before it is put into an FMU. Cython and gcc run in a temporary folder
with fixed relative file names, so that the same inputs give the same bytes (and the FMU the same
GUID) whatever the build folder.
"""
from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import sys
import sysconfig
import tempfile
from pathlib import Path

import dmservo_plant
from dmservo_fmu_common import cachedir

from dmservo_fmu_common.atomic import replace_bytes

from .fileio import write_atomic

PLANT_DIR = Path(dmservo_plant.__file__).resolve().parent
KERNEL = PLANT_DIR / "kernel.py"
PXD = PLANT_DIR / "kernel.pxd"
#: the module's import name inside dmservo_plant (kernel_loader.AOT_MODULE says the same)
MODULE = "_kernel_aot"
#: the record shipped beside the module, ``<sha256>  <file name>`` (kernel_loader.AOT_RECORD says the
#: same): the loader checks the module's bytes against it on a private copy before it loads that copy
RECORD = f"{MODULE}.sha256"
DIRECTIVES = {"boundscheck": False, "wraparound": False, "initializedcheck": False, "infer_types": True,
              "cpow": True}
CFLAGS = ("-O2", "-fno-strict-aliasing", "-ffp-contract=off", "-shared", "-fPIC")


class KernelBuildError(RuntimeError):
    """The plant kernel could not be compiled ahead of time; the message says why and what to do."""


def ext_suffix() -> str:
    """This Python's extension file suffix (``.cpython-311-x86_64-linux-gnu.so``)."""
    return sysconfig.get_config_var("EXT_SUFFIX")


def _cython_version() -> str:
    try:
        import Cython
    except ImportError as exc:
        raise KernelBuildError(f"Cython is not installed in {sys.executable}: it compiles the plant kernel for the "
                               f"plant FMU ({sys.executable} -m pip install 'cython>=3')") from exc
    if int(Cython.__version__.split(".")[0]) < 3:
        raise KernelBuildError(f"Cython {Cython.__version__} is too old to compile the plant kernel (pure-Python "
                               f"mode with kernel.pxd needs Cython 3): {sys.executable} -m pip install 'cython>=3'")
    return Cython.__version__


def _gcc() -> tuple[str, str]:
    gcc = shutil.which("gcc")
    if gcc is None:
        raise KernelBuildError("gcc was not found on PATH: it compiles the plant kernel (apt-get install gcc)")
    version = subprocess.run([gcc, "-dumpfullversion"], capture_output=True, text=True).stdout.strip()
    return gcc, version


def _python_include() -> Path:
    folder = Path(sysconfig.get_paths()["include"])
    if not (folder / "Python.h").is_file():
        raise KernelBuildError(f"Python.h is missing from {folder}: install the development headers of this Python "
                               "(Debian: apt-get install python3-dev)")
    return folder


def source_digest(source: bytes) -> str:
    """The digest recorded in the module and compared by the loader: SHA-256 of kernel.py's bytes."""
    return hashlib.sha256(source).hexdigest()


def compiled_source(source: bytes, backend: str) -> bytes:
    """What Cython compiles: ``kernel.py``'s bytes unchanged, then the build's record."""
    trailer = (f"\n\n# ---- appended by dmservo build (dmservo/kernel_aot.py); not part of kernel.py ----\n"
               f"SOURCE_SHA256 = {source_digest(source)!r}\n"
               f"BACKEND = {backend!r}\n")
    return source.rstrip(b"\n") + trailer.encode()


def _verified(target: Path) -> bool:
    try:
        if target.is_symlink() or not target.is_file():
            return False
        record = json.loads(target.with_name(target.name + ".json").read_text())
        return record.get("sha256") == hashlib.sha256(target.read_bytes()).hexdigest()
    except (OSError, ValueError, AttributeError):
        return False


def _run(cmd: list[str], cwd: Path, what: str) -> None:
    try:
        proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=900)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise KernelBuildError(f"could not run {what} to compile the plant kernel: {exc}") from exc
    if proc.returncode != 0:
        raise KernelBuildError(f"{what} failed on the plant kernel (exit code {proc.returncode}).\n"
                               f"command: {' '.join(cmd)}\n{(proc.stderr or proc.stdout).strip()[-4000:]}")


def _compile(target: Path, source: bytes, pxd: bytes, backend: str, gcc: str, include: Path) -> None:
    """Cython then gcc in a temporary folder beside ``target``; the library renamed into place."""
    work = Path(tempfile.mkdtemp(prefix=".kernel-aot.", dir=target.parent))
    try:
        (work / f"{MODULE}.py").write_bytes(compiled_source(source, backend))
        (work / f"{MODULE}.pxd").write_bytes(pxd)
        directives = ",".join(f"{k}={v}" for k, v in DIRECTIVES.items())
        _run([sys.executable, "-m", "cython", "-3", "-X", directives, f"{MODULE}.py", "-o", f"{MODULE}.c"], work, "Cython")
        so = f"{MODULE}{ext_suffix()}"
        _run([gcc, *CFLAGS, "-I", str(include), f"{MODULE}.c", "-o", so], work, "gcc")
        data = (work / so).read_bytes()
        record = {"sha256": hashlib.sha256(data).hexdigest(), "source_sha256": source_digest(source),
                  "backend": backend, "python": sys.version, "ext_suffix": ext_suffix()}
        replace_bytes(target, data, mode=0o755)
        write_atomic(target.with_name(target.name + ".json"), json.dumps(record, indent=1))
    finally:
        shutil.rmtree(work, ignore_errors=True)


def compile_kernel(build_dir: Path) -> Path:
    """The compiled kernel for this Python (compiled now unless an identical build is cached).

    Raises :class:`KernelBuildError` naming what is missing (Cython, gcc, Python.h) or the
    compiler's own message."""
    source, pxd = KERNEL.read_bytes(), PXD.read_bytes()
    cython_version = _cython_version()
    gcc, gcc_version = _gcc()
    include = _python_include()
    backend = f"aot (Cython {cython_version}, gcc {gcc_version}, CPython {sys.version.split()[0]})"
    key = hashlib.sha256(repr((source, pxd, Path(__file__).read_bytes(), cython_version, gcc, gcc_version, CFLAGS,
                               DIRECTIVES, sys.version, ext_suffix(), str(include))).encode()).hexdigest()[:16]
    reasons: list[str] = []
    folder = cachedir.cache_folder("plant-kernel-aot", key, reasons=reasons)
    if folder is None:
        folder = Path(build_dir) / "native" / "plant-kernel-aot" / key
        folder.mkdir(parents=True, exist_ok=True)
    target = folder / f"{MODULE}{ext_suffix()}"
    if not _verified(target):
        _compile(target, source, pxd, backend, gcc, include)
        if not _verified(target):
            raise KernelBuildError(f"{target} does not match the SHA-256 recorded when it was compiled "
                                   "(written by another process at the same time?): run dmservo build again")
    return target


def record_text(library: Path) -> str:
    """The text of :data:`RECORD` for the compiled ``library``: its SHA-256 and file name."""
    return f"{hashlib.sha256(library.read_bytes()).hexdigest()}  {library.name}\n"


def resources(build_dir: Path) -> dict[str, Path]:
    """The plant FMU's extra resources: ``{path under resources/: file}``: the compiled kernel and
    its record (:data:`RECORD`)."""
    library = compile_kernel(build_dir)
    record = library.with_name(RECORD)
    text = record_text(library)
    try:
        current = record.read_text()
    except (OSError, UnicodeDecodeError):
        current = None
    if current != text:
        write_atomic(record, text)
    return {f"dmservo_plant/{library.name}": library, f"dmservo_plant/{RECORD}": record}
