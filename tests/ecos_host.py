"""Running the ``ecos`` command-line program (a C++ co-simulation host with no Python of its own).

A C/C++ host needs nothing set to load the project's FMUs: their loader binary finds and loads
a libpython itself (README, "Using the FMUs in another tool"; tests/interop/test_c_host.py, and
``test_readme_ecos_recipe_runs_in_the_ecos_program`` runs ``ecos`` so). The comparisons at 1e-9
here keep the former recipe, which a user may still have in a script, so that it stays tested:

* ``LD_PRELOAD`` of this Python's shared libpython (the loader then uses the Python already in
  the process, starting it as the build's python when it is the recorded library);
* ``PYTHONHOME=<sys.base_prefix>`` and ``PYTHONPATH`` with this environment's site-packages,
  which an embedded interpreter reads as python does.

The ecospy wheel ships ``ecos`` and ``proxyfmu`` without their execute bit (docs/other-tools.md), so they
are copied into a folder of the test and made executable there.

ecos writes its CSV with ``std::to_string(double)``, that is ``printf("%f")``: six decimals. For
a comparison at 1e-9 the tests preload, next to libpython, a ten-line shim that gives vsnprintf's
``"%f"`` (the exact format string, nothing else) 17 significant digits, so the CSV holds the
doubles exactly. The plain run without the shim is compared at its printing precision.
"""
from __future__ import annotations

import os
import shutil
import site
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np

PRECISION_SHIM = r"""
/* Preloaded into ecos for the tests: its CSV writer formats doubles with std::to_string, i.e.
 * vsnprintf(buf, n, "%f", x), six decimals. Exactly that format string gets 17 significant digits. */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <string.h>

int vsnprintf(char *s, size_t n, const char *fmt, va_list ap) {
    static int (*real)(char *, size_t, const char *, va_list);
    if (!real) real = (int (*)(char *, size_t, const char *, va_list))dlsym(RTLD_NEXT, "vsnprintf");
    if (strcmp(fmt, "%f") == 0) fmt = "%.17g";
    return real(s, n, fmt, ap);
}
"""


def require(module: str):
    """Import ``module``; skip without it on a developer machine, fail in CI (.ci/run installs it)."""
    import pytest

    try:
        return __import__(module, fromlist=["_"])
    except (ImportError, OSError) as exc:  # OSError: ecospy without Debian's libtbb12
        message = f"{module} is not usable ({exc}); pip install -e '.[test]' (and apt-get install libtbb12)"
        if os.environ.get("CI"):
            pytest.fail(message)
        pytest.skip(message)


def libpython() -> Path | None:
    """This Python's shared libpython, or None (the one the build records: dmservo.build.native)."""
    from dmservo.build.native import find_libpython

    return find_libpython()


def host_environment(*preload: Path) -> dict[str, str]:
    """The environment for a C/C++ host that loads pythonfmu FMUs (see the module docstring)."""
    env = {k: v for k, v in os.environ.items() if k not in ("LD_PRELOAD", "PYTHONHOME", "PYTHONPATH")}
    env["LD_PRELOAD"] = " ".join(str(p) for p in preload)
    env["PYTHONHOME"] = sys.base_prefix
    env["PYTHONPATH"] = os.pathsep.join(site.getsitepackages())  # a venv's; harmless outside one
    return env


def ecos_binaries(dest: Path) -> Path:
    """Copy ecospy's ``ecos`` and ``proxyfmu`` into ``dest`` with the execute bit; return ``ecos``."""
    ecospy = require("ecospy")
    src = Path(ecospy.__file__).resolve().parent / "binaries"
    dest.mkdir(parents=True, exist_ok=True)
    for name in ("ecos", "proxyfmu"):
        shutil.copyfile(src / name, dest / name)
        (dest / name).chmod((dest / name).stat().st_mode | stat.S_IXUSR | stat.S_IXGRP | stat.S_IXOTH)
    return dest / "ecos"


def precision_shim(dest: Path) -> Path:
    """Compile the vsnprintf shim (see the module docstring) into ``dest``."""
    dest.mkdir(parents=True, exist_ok=True)
    src, so = dest / "ecos_csv_precision.c", dest / "ecos_csv_precision.so"
    src.write_text(PRECISION_SHIM)
    r = subprocess.run(["gcc", "-O2", "-shared", "-fPIC", "-Wall", "-Werror", str(src), "-o", str(so), "-ldl"],
                       capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"gcc failed on the precision shim:\n{r.stderr}")
    return so


def csv_config(path: Path, variables: dict[str, list[str]]) -> Path:
    """An ecos CsvConfig that logs only ``{component: [variable, ...]}`` (keeps the CSV small)."""
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             '<ecos:CsvConfig xmlns:ecos="http://github.com/Ecos-platform/ecos" decimationFactor="1">',
             "  <ecos:components>"]
    for comp, names in variables.items():
        lines.append(f'    <ecos:component name="{comp}">')
        lines += [f'      <ecos:variable name="{n}"/>' for n in names]
        lines.append("    </ecos:component>")
    lines += ["  </ecos:components>", "</ecos:CsvConfig>", ""]
    path.write_text("\n".join(lines))
    return path


def read_ecos_csv(path: Path) -> dict[str, np.ndarray]:
    """``{"iterations": ..., "time": ..., "component.variable": ...}`` from an ecos CSV."""
    with open(path) as f:
        header = [h.strip() for h in f.readline().split(",")]
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    names = [h.split("[")[0].replace("::", ".") for h in header]
    return {n: data[:, i] for i, n in enumerate(names)}
