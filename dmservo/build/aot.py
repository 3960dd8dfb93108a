"""Compile the FMUs' model modules ahead of time with Cython, for the FMUs and for in-process use.

What is compiled (:data:`MODULES`): each FMU's pure model source (``kernel.py`` of the plant,
``law.py`` of the controller, ``signals.py`` of the scenario) and the value store every FMU shares
(``values.py``), each in Cython's pure-Python mode with the C types of the ``.pxd`` beside it,
into the extension module ``_<name>_aot.abi3.so`` beside the source. The pure source stays the
reference, and the fallback where the compiled module cannot be used
(``fmus.common.compiled``). Appended to the compiled copy of the source: ``SOURCE_SHA256``
(the SHA-256 of the source's bytes, which the loader compares with the source beside the module)
and ``BACKEND`` (what compiled it); beside the module goes ``_<name>_aot.sha256``, the library's
own SHA-256, checked on a private copy before it is loaded (a truncated library, mapped as it is,
kills the host with SIGBUS).

Who compiles: ``dmservo build`` for the FMUs (:func:`resources`, cached per input in
``<cache>/aot/<key>/``) and ``pip install`` for the checkout's in-process callers (``setup.py``
loads this file by its path and calls :func:`compile_bytes`: the same command, flags and bytes).

The stable ABI: every module is built with Cython's limited API for CPython 3.9
(``-DPy_LIMITED_API=0x03090000 -DCYTHON_LIMITED_API=1``) and named ``.abi3.so``, so that one
build loads in any CPython from 3.9 on. The hot code is C without the interpreter (``nogil``
functions over C arrays), which the limited API does not slow down.

The directives, and why each is safe here:

* ``boundscheck=False``, ``wraparound=False``, ``initializedcheck=False``: the models index their
  flat arrays with non-negative offsets of their own layout; the accessors Python can call check
  their index themselves.
* ``infer_types=True``: locals get C types from what is assigned.
* ``cpow=True``: ``a ** b`` is C's ``pow`` on doubles (the bases are >= 0).
* ``cdivision=True``: C's division. The hot code runs without the GIL and cannot raise: a zero
  divisor gives inf or NaN, which the models' finite checks turn into the step's error (the
  parameter checks keep every divisor away from 0). Cython then divides two C integers as C does
  (``1 / 5`` is 0): the sources write a float where they divide integers (``1.0 / 5``).

C flags: ``-O2 -fno-strict-aliasing`` (Python's own), ``-ffp-contract=off`` so that no fused
multiply-add changes a rounding (the compiled module gives the pure source's numbers bit for bit),
no ``-march=native`` (the FMUs go to other machines), ``-ffile-prefix-map`` and fixed relative file
names in a temporary folder, so that the same inputs give the same bytes (and the FMU the same
GUID) wherever the checkout and the build folder are.

Why Cython: a well-kept compiler that reads the Python source as it is and uses the gcc the build
already needs. Pythran was tried first (g++ used more than 20 GB for over 10 minutes on the
kernel); ``numba.pycc`` is deprecated.

Standard library only at the top: ``setup.py`` runs this file before the package is installed.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
import sysconfig
import tempfile
from dataclasses import dataclass
from pathlib import Path

#: the C entry of the compiled steps (fmus/common/native/): included by the .pxd files
INCLUDES = ("dmservo_fast.pxi", "dmservo_fast.h")
DIRECTIVES = {"boundscheck": False, "wraparound": False, "initializedcheck": False, "infer_types": True,
              "cpow": True, "cdivision": True}
LIMITED_API = ("-DPy_LIMITED_API=0x03090000", "-DCYTHON_LIMITED_API=1")
CFLAGS = ("-O2", "-fno-strict-aliasing", "-ffp-contract=off", "-shared", "-fPIC", *LIMITED_API)
#: the suffix of a module of the stable ABI (in importlib.machinery.EXTENSION_SUFFIXES from 3.2 on)
SUFFIX = ".abi3.so"


class AotBuildError(RuntimeError):
    """A module could not be compiled ahead of time; the message says why and what to do."""


@dataclass(frozen=True)
class AotModule:
    """One compiled twin: the pure source ``<package>/<name>.py`` with its ``<name>.pxd``, compiled into
    ``<package>/_<name>_aot.abi3.so``."""

    package: str  # import name (fmus.plant)
    folder: str  # its folder in the checkout (fmus/plant)
    name: str  # the source's module name (kernel)

    @property
    def module(self) -> str:
        """The extension's name in its package: its init function is ``PyInit_<module>``."""
        return f"_{self.name}_aot"

    @property
    def file_name(self) -> str:
        return self.module + SUFFIX

    @property
    def record_name(self) -> str:
        """Beside the library: ``<sha256>  <file name>``, checked before it is loaded."""
        return self.module + ".sha256"


MODULES: tuple[AotModule, ...] = (
    AotModule("fmus.common", "fmus/common", "values"),
    AotModule("fmus.plant", "fmus/plant", "kernel"),
    AotModule("fmus.controller", "fmus/controller", "law"),
    AotModule("fmus.scenario", "fmus/scenario", "signals"),
)
BY_NAME = {f"{m.package}.{m.name}": m for m in MODULES}


def cython_version() -> str:
    try:
        import Cython
    except ImportError as exc:
        raise AotBuildError(f"Cython is not installed in {sys.executable}: it compiles the FMUs' models "
                            f"({sys.executable} -m pip install 'cython>=3')") from exc
    if int(Cython.__version__.split(".")[0]) < 3:
        raise AotBuildError(f"Cython {Cython.__version__} is too old to compile the FMUs' models (pure-Python mode "
                            f"with .pxd files needs Cython 3): {sys.executable} -m pip install 'cython>=3'")
    return Cython.__version__


def gcc() -> tuple[str, str]:
    """The gcc on PATH and its version."""
    path = shutil.which("gcc")
    if path is None:
        raise AotBuildError("gcc was not found on PATH: it compiles the FMUs' models (apt-get install gcc)")
    version = subprocess.run([path, "-dumpfullversion"], capture_output=True, text=True).stdout.strip()
    return path, version


def python_include() -> Path:
    folder = Path(sysconfig.get_paths()["include"])
    if not (folder / "Python.h").is_file():
        raise AotBuildError(f"Python.h is missing from {folder}: install the development headers of this Python "
                            "(Debian: apt-get install python3-dev)")
    return folder


def source_digest(source: bytes) -> str:
    """What the module records and the loader compares: the SHA-256 of the source's bytes."""
    return hashlib.sha256(source).hexdigest()


def backend_text() -> str:
    return (f"aot (Cython {cython_version()}, gcc {gcc()[1]}, CPython {sys.version.split()[0]} headers, "
            "stable ABI 3.9+)")


def compiled_source(source: bytes, backend: str) -> bytes:
    """What Cython compiles: the source's bytes unchanged, then the build's record."""
    trailer = (f"\n\n# ---- appended by dmservo/build/aot.py; not part of the source ----\n"
               f"SOURCE_SHA256 = {source_digest(source)!r}\n"
               f"BACKEND = {backend!r}\n")
    return source.rstrip(b"\n") + trailer.encode()


def _run(cmd: list[str], cwd: Path, what: str, module: AotModule) -> None:
    try:
        proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=900)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise AotBuildError(f"could not run {what} to compile {module.package}.{module.name}: {exc}") from exc
    if proc.returncode != 0:
        raise AotBuildError(f"{what} failed on {module.package}.{module.name} (exit code {proc.returncode}).\n"
                            f"command: {' '.join(cmd)}\n{(proc.stderr or proc.stdout).strip()[-4000:]}")


def inputs(module: AotModule, package_dir: Path, native_dir: Path) -> dict[str, bytes]:
    """The files a compilation reads, by the name they get in its folder."""
    found = {f"{module.module}.py": package_dir / f"{module.name}.py",
             f"{module.module}.pxd": package_dir / f"{module.name}.pxd",
             **{name: native_dir / name for name in INCLUDES}}
    missing = [str(p) for p in found.values() if not p.is_file()]
    if missing:
        raise AotBuildError(f"cannot compile {module.package}.{module.name}: {', '.join(missing)} missing")
    return {name: path.read_bytes() for name, path in found.items()}


def compile_bytes(module: AotModule, package_dir: Path, native_dir: Path, backend: str | None = None) -> bytes:
    """The library compiled from ``package_dir/<name>.py`` (+ ``.pxd``) and the C entry's files in
    ``native_dir``: Cython then gcc in a temporary folder, with fixed relative names."""
    files = inputs(module, Path(package_dir), Path(native_dir))
    backend = backend or backend_text()
    gcc_path, _ = gcc()
    include = python_include()
    work = Path(tempfile.mkdtemp(prefix=".dmservo-aot."))
    try:
        for name, data in files.items():
            (work / name).write_bytes(compiled_source(data, backend) if name.endswith(".py") else data)
        directives = ",".join(f"{k}={v}" for k, v in DIRECTIVES.items())
        _run([sys.executable, "-m", "cython", "-3", "-X", directives, f"{module.module}.py", "-o",
              f"{module.module}.c"], work, "Cython", module)
        out = module.file_name
        _run([gcc_path, *CFLAGS, f"-ffile-prefix-map={work}=.", "-I", ".", "-I", str(include),
              f"{module.module}.c", "-o", out], work, "gcc", module)
        return (work / out).read_bytes()
    finally:
        shutil.rmtree(work, ignore_errors=True)


def record_text(data: bytes, file_name: str, source: bytes | None = None, source_name: str = "") -> str:
    """The text of a module's record: its library's SHA-256 and file name (what the loader checks),
    then the SHA-256 and name of the source it was compiled from (the loader compares the digest
    the module carries; this line tells a checkout's stale module without loading it)."""
    text = f"{hashlib.sha256(data).hexdigest()}  {file_name}\n"
    if source is not None:
        text += f"{source_digest(source)}  {source_name}\n"
    return text


# -- dmservo build: the FMUs' compiled modules, cached per input --------------------------------------------
def _package_dir(package: str) -> Path:
    import importlib.util

    spec = importlib.util.find_spec(package)
    if spec is None or not spec.submodule_search_locations:
        raise AotBuildError(f"the package {package} is not installed (pip install -e .)")
    return Path(next(iter(spec.submodule_search_locations))).resolve()


def _native_dir() -> Path:
    return _package_dir("fmus.common") / "native"


def _verified(target: Path) -> bool:
    try:
        if target.is_symlink() or not target.is_file():
            return False
        record = json.loads(target.with_name(target.name + ".json").read_text())
        return record.get("sha256") == hashlib.sha256(target.read_bytes()).hexdigest()
    except (OSError, ValueError, AttributeError):
        return False


def cache_key(module: AotModule) -> str:
    """What a compiled module in the cache is keyed by: every input of its compilation."""
    files = inputs(module, _package_dir(module.package), _native_dir())
    return hashlib.sha256(repr((sorted(files.items()), Path(__file__).read_bytes(), backend_text(), gcc(), CFLAGS,
                                DIRECTIVES, sys.version, str(python_include()))).encode()).hexdigest()[:16]


def compile_module(module: AotModule, build_dir: Path) -> Path:
    """The library of ``module`` for the installed sources (compiled now unless an identical build is
    cached). Raises :class:`AotBuildError` naming what is missing or the compiler's own message."""
    from fmus.common import cachedir
    from fmus.common.atomic import replace_bytes

    package_dir, native_dir = _package_dir(module.package), _native_dir()
    files = inputs(module, package_dir, native_dir)
    backend = backend_text()
    key = cache_key(module)
    folder = cachedir.cache_folder("aot", key)
    if folder is None:
        folder = Path(build_dir) / "native" / "aot" / key
        folder.mkdir(parents=True, exist_ok=True)
    target = folder / module.file_name
    if not _verified(target):
        data = compile_bytes(module, package_dir, native_dir, backend)
        record = {"sha256": hashlib.sha256(data).hexdigest(), "backend": backend,
                  "source_sha256": source_digest(files[f"{module.module}.py"])}
        replace_bytes(target, data, mode=0o755)
        replace_bytes(target.with_name(target.name + ".json"), json.dumps(record, indent=1).encode())
        if not _verified(target):
            raise AotBuildError(f"{target} does not match the SHA-256 recorded when it was compiled (written by "
                                "another process at the same time?): run dmservo build again")
    return target


def resources(packages: tuple[str, ...]):
    """The ``compiled`` callable of an FMU target (``dmservo/build/targets.py``): for the modules of
    ``packages``, ``{path under resources/: file}`` of each library and of its record."""
    def made(build_dir: Path) -> dict[str, Path]:
        from fmus.common.atomic import replace_bytes

        out: dict[str, Path] = {}
        for module in MODULES:
            if module.package not in packages:
                continue
            library = compile_module(module, build_dir)
            record = library.with_name(module.record_name)
            source = (_package_dir(module.package) / f"{module.name}.py").read_bytes()
            text = record_text(library.read_bytes(), module.file_name, source, f"{module.name}.py")
            try:
                current = record.read_text()
            except (OSError, UnicodeDecodeError):
                current = None
            if current != text:
                replace_bytes(record, text.encode())
            folder = module.package.replace(".", "/")
            out[f"{folder}/{module.file_name}"] = library
            out[f"{folder}/{module.record_name}"] = record
        return out

    return made


def stale_in_place(root: Path | None = None) -> list[AotModule]:
    """The modules of a checkout whose library beside the source is missing or was built from other
    sources (the digest it carries is looked for in its bytes: nothing is loaded)."""
    root = Path(root) if root else Path(__file__).resolve().parents[2]
    stale = []
    for module in MODULES:
        folder = root / module.folder
        try:
            data = (folder / module.file_name).read_bytes()
            source = (folder / f"{module.name}.py").read_bytes()
            current = (folder / module.record_name).read_text() == record_text(data, module.file_name, source,
                                                                                f"{module.name}.py")
        except OSError:
            current = False
        if not current:
            stale.append(module)
    return stale


def build_in_place(root: Path | None = None, modules: list[AotModule] | None = None) -> list[Path]:
    """Compile ``modules`` (default: all) beside their sources in a checkout (what ``pip install -e .``
    does), e.g. after a source changed: ``python -m dmservo.build.aot``."""
    root = Path(root) if root else Path(__file__).resolve().parents[2]
    out = []
    for module in MODULES if modules is None else modules:
        package_dir = root / module.folder
        data = compile_bytes(module, package_dir, root / "fmus" / "common" / "native")
        target = package_dir / module.file_name
        write_library(target, data, module, (package_dir / f"{module.name}.py").read_bytes())
        out.append(target)
    return out


def refresh_in_place() -> list[Path]:
    """In a checkout (an editable install), compile again the modules whose sources changed since; in
    an installed copy (a wheel's) nothing: its modules are those it was built with."""
    root = Path(__file__).resolve().parents[2]
    if not (root / "setup.py").is_file() or not (root / "fmus").is_dir():
        return []
    stale = stale_in_place(root)
    return build_in_place(root, stale) if stale else []


def write_library(target: Path, data: bytes, module: AotModule, source: bytes) -> None:
    """``data`` (compiled from ``source``) as ``target`` with its record beside it, each replaced whole
    (a library in use stays mapped: it is replaced by a rename, never written over)."""
    target.parent.mkdir(parents=True, exist_ok=True)
    record = record_text(data, module.file_name, source, f"{module.name}.py")
    for path, content, mode in ((target, data, 0o755), (target.with_name(module.record_name), record.encode(), 0o644)):
        fd, partial = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(content)
            os.chmod(partial, mode)
            os.replace(partial, path)
        except BaseException:
            Path(partial).unlink(missing_ok=True)
            raise


if __name__ == "__main__":
    for path in build_in_place():
        print(path)
