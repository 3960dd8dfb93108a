"""Compile the project's native FMI 2.0 libraries (``fmus/common/native/``) with gcc.

Two libraries replace pythonfmu's ``libpythonfmu-export.so`` inside the FMUs (see the comments at
the top of the C files):

* the wrapper ``fmi2_python.c``, compiled against the headers of the Python running the build and
  the FMI 2.0 headers shipped by fmpy, not linked against libpython (the Python symbols come from
  the process); shipped as ``binaries/linux64/fmi2_python.so``;
* the loader ``fmi2_loader.c``, which uses no Python symbol and is the FMU's
  ``binaries/linux64/<model>.so``: in a C host it loads a libpython first (the search order is in
  the C file and in ``fmus/common/README.md``), then the wrapper, and forwards every call to it.
  :func:`python_record` is the text of ``binaries/linux64/fmi2_python.txt``, the Python of the build
  that the loader tries.

The C sources are package data of ``dmservo_fmu_common`` (``native/*.c``), so that ``dmservo
build`` works from a wheel as from a checkout.

Usage::

    from dmservo.native import compile_loader, compile_wrapper
    so = compile_wrapper(Path("build"))   # -> build/native/fmi2_python.so
    loader = compile_loader(Path("build"))   # -> build/native/fmi2_loader.so
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import tempfile
from pathlib import Path

from .fileio import write_atomic

import dmservo_fmu_common

NATIVE_DIR = Path(dmservo_fmu_common.__file__).resolve().parent / "native"
SOURCE = NATIVE_DIR / "fmi2_python.c"
LOADER_SOURCE = NATIVE_DIR / "fmi2_loader.c"
# -Bsymbolic: the wrapper's own FMI functions are never interposed by the loader's (same names)
# when a host loads the loader with RTLD_GLOBAL.
FLAGS = ("-O2", "-shared", "-fPIC", "-std=c99", "-Wall", "-Wextra", "-Werror", "-fvisibility=hidden",
         "-Wl,-Bsymbolic")
PY_VERSION = f"{sys.version_info.major}.{sys.version_info.minor}"
LOADER_FLAGS = ("-O2", "-shared", "-fPIC", "-std=c99", "-Wall", "-Wextra", "-Werror", "-fvisibility=hidden",
                f'-DDMSERVO_PY_VERSION="{PY_VERSION}"')
LOADER_LIBS = ("-ldl", "-pthread")
_FMI2_HEADERS = ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h")


def find_fmi2_headers() -> Path:
    """The folder holding fmpy's copy of the FMI 2.0 headers (``fmi2Functions.h`` ...)."""
    try:
        import fmpy
    except ImportError as exc:  # pragma: no cover - fmpy is a dependency
        raise RuntimeError("fmpy is not installed: the FMI 2.0 headers (fmi2Functions.h) are taken from fmpy") from exc
    folder = Path(fmpy.__file__).resolve().parent / "c-code"
    missing = [name for name in _FMI2_HEADERS if not (folder / name).is_file()]
    if missing:
        raise RuntimeError(f"the FMI 2.0 headers {', '.join(missing)} are missing from {folder} "
                           f"(fmpy {fmpy.__version__})")
    return folder


def find_python_headers() -> Path:
    """The include folder of the running Python (must hold ``Python.h``)."""
    folder = Path(sysconfig.get_paths()["include"])
    if not (folder / "Python.h").is_file():
        raise RuntimeError(
            f"Python.h is missing from {folder}: install the development headers of this Python "
            "(Debian: apt-get install python3-dev)"
        )
    return folder


def compile_wrapper(build_dir: Path, *, source: Path = SOURCE) -> Path:
    """Compile the wrapper into ``build_dir/native/fmi2_python.so`` and return that path.

    Nothing is done when the library is newer than the source and the stamp file next to it
    records the same Python and FMI include folders, compiler and flags. The library is written
    to a temporary file and renamed into place, so a failed build never leaves a broken one.
    Raises ``RuntimeError`` (with gcc's stderr) when gcc, the headers or the compilation fail.
    """
    return _compile(Path(source), Path(build_dir) / "native" / "fmi2_python.so", "the native FMI wrapper",
                    [find_python_headers(), find_fmi2_headers()], FLAGS, ())


def compile_loader(build_dir: Path, *, source: Path = LOADER_SOURCE) -> Path:
    """Compile the loader into ``build_dir/native/fmi2_loader.so`` (as :func:`compile_wrapper`)."""
    return _compile(Path(source), Path(build_dir) / "native" / "fmi2_loader.so", "the FMUs' Python loader",
                    [find_fmi2_headers()], LOADER_FLAGS, LOADER_LIBS)


def find_libpython() -> Path | None:
    """The running Python's shared libpython (sysconfig LIBDIR[/MULTIARCH] with INSTSONAME or
    LDLIBRARY), or None when this Python has none (built without ``--enable-shared``)."""
    cfg = sysconfig.get_config_var
    dirs = [cfg("LIBDIR"), os.path.join(cfg("LIBDIR") or "", cfg("MULTIARCH") or ""), cfg("LIBPL")]
    for name in (cfg("INSTSONAME"), cfg("LDLIBRARY")):
        if not name or not (name.endswith(".so") or ".so." in name):
            continue  # a static libpython3.X.a cannot be loaded into a C host
        for d in dirs:
            if d and (Path(d) / name).is_file():
                return (Path(d) / name).resolve()
    return None


def python_record() -> str:
    """The text of ``fmi2_python.txt``: the Python running the build, for the loader to try.

    ``executable`` is what the embedded interpreter starts as (a venv's python brings the venv's
    packages), ``libpython`` the library to load, ``prefix`` the home to use if the executable has
    gone. Without a shared libpython the line is left out and the loader searches further."""
    lib = find_libpython()
    lines = ["# The Python that built this FMU (dmservo build), tried by the loader in a host without",
             "# Python (fmus/common/native/fmi2_loader.c); see the project's fmus/common/README.md.",
             f"version={PY_VERSION}", f"executable={sys.executable}", f"prefix={sys.base_prefix}"]
    if lib is not None:
        lines.append(f"libpython={lib}")
    return "\n".join(lines) + "\n"


def _compile(source: Path, out: Path, what: str, includes: list[Path], flags: tuple[str, ...],
             libs: tuple[str, ...]) -> Path:
    source = source.resolve()
    out_dir = out.parent
    stamp_file = out.with_suffix(".stamp.json")
    if not source.is_file():
        raise RuntimeError(f"the source of {what}, {source}, does not exist")
    gcc = shutil.which("gcc")
    if gcc is None:
        raise RuntimeError(f"gcc was not found on PATH: it is needed to compile {what} (apt-get install gcc)")
    stamp = {"source": str(source), "includes": [str(i) for i in includes], "gcc": gcc,
             "flags": list(flags) + list(libs)}
    try:
        up_to_date = (out.stat().st_mtime_ns > source.stat().st_mtime_ns
                      and json.loads(stamp_file.read_text()) == stamp)
    except (OSError, ValueError):
        up_to_date = False
    if up_to_date:
        return out

    out_dir.mkdir(parents=True, exist_ok=True)
    fd, partial = tempfile.mkstemp(prefix=f".{out.stem}.", suffix=".so.partial", dir=out_dir)
    os.close(fd)
    cmd = [gcc, *flags, *(a for i in includes for a in ("-I", str(i))), str(source), "-o", partial, *libs]
    try:
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        except (OSError, subprocess.TimeoutExpired) as exc:
            raise RuntimeError(f"could not run gcc to compile {source}: {exc}") from exc
        if proc.returncode != 0:
            raise RuntimeError(
                f"gcc failed to compile {what} {source} (exit code {proc.returncode}; "
                f"include folders: {', '.join(map(str, includes))}).\n"
                f"command: {' '.join(cmd)}\n{proc.stderr.strip()}"
            )
        os.chmod(partial, 0o755)
        os.replace(partial, out)
    finally:
        Path(partial).unlink(missing_ok=True)

    write_atomic(stamp_file, json.dumps(stamp, indent=1))
    return out
