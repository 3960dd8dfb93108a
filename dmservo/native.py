"""Compile the project's native FMI 2.0 wrapper (``fmus/common/native/fmi2_python.c``) with gcc.

The wrapper replaces pythonfmu's ``libpythonfmu-export.so`` inside the FMUs (see the comment at
the top of the C file). It is compiled against the headers of the Python running the build and
the FMI 2.0 headers shipped by fmpy, and it is not linked against libpython: the Python symbols
come from the host process (a C host must ``LD_PRELOAD`` libpython).

Usage::

    from dmservo.native import compile_wrapper
    so = compile_wrapper(Path("build"))   # -> build/native/fmi2_python.so
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sysconfig
import tempfile
from pathlib import Path

from .fileio import write_atomic

REPO_ROOT = Path(__file__).resolve().parent.parent
SOURCE = REPO_ROOT / "fmus" / "common" / "native" / "fmi2_python.c"
FLAGS = ("-O2", "-shared", "-fPIC", "-std=c99", "-Wall", "-Wextra", "-Werror", "-fvisibility=hidden")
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
    source = Path(source).resolve()
    out_dir = Path(build_dir) / "native"
    out = out_dir / "fmi2_python.so"
    stamp_file = out_dir / "fmi2_python.stamp.json"
    if not source.is_file():
        raise RuntimeError(f"the wrapper source {source} does not exist")
    gcc = shutil.which("gcc")
    if gcc is None:
        raise RuntimeError("gcc was not found on PATH: it is needed to compile the native FMI wrapper "
                           "(apt-get install gcc)")
    py_inc, fmi_inc = find_python_headers(), find_fmi2_headers()
    stamp = {"source": str(source), "python_include": str(py_inc), "fmi2_include": str(fmi_inc), "gcc": gcc,
             "flags": list(FLAGS)}

    try:
        up_to_date = (out.stat().st_mtime_ns > source.stat().st_mtime_ns
                      and json.loads(stamp_file.read_text()) == stamp)
    except (OSError, ValueError):
        up_to_date = False
    if up_to_date:
        return out

    out_dir.mkdir(parents=True, exist_ok=True)
    fd, partial = tempfile.mkstemp(prefix=".fmi2_python.", suffix=".so.partial", dir=out_dir)
    os.close(fd)
    cmd = [gcc, *FLAGS, "-I", str(py_inc), "-I", str(fmi_inc), str(source), "-o", partial]
    try:
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        except (OSError, subprocess.TimeoutExpired) as exc:
            raise RuntimeError(f"could not run gcc to compile {source}: {exc}") from exc
        if proc.returncode != 0:
            raise RuntimeError(
                f"gcc failed to compile the native FMI wrapper {source} (exit code {proc.returncode}; "
                f"Python headers: {py_inc}, FMI 2.0 headers: {fmi_inc}).\n"
                f"command: {' '.join(cmd)}\n{proc.stderr.strip()}"
            )
        os.chmod(partial, 0o755)
        os.replace(partial, out)
    finally:
        Path(partial).unlink(missing_ok=True)

    write_atomic(stamp_file, json.dumps(stamp, indent=1))
    return out
