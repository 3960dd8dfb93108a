"""Build the native C test FMUs of ``tests/native_fmus`` (FMUs from "another generator" than ours).

Each model is ``native_fmus/<Model>.c`` (its equations) plus the shared FMI 2.0 co-simulation
layer ``native_fmus/fmi2_cs.c``, compiled by gcc against the FMI 2.0 headers that fmpy ships, and
its hand-written ``native_fmus/<Model>.xml`` as modelDescription.xml (or a variant of it that a
test makes, to give the same binary another description). The FMU also carries its sources
(``sources/``), as FMI 2.0 recommends.
"""
from __future__ import annotations

import shutil
import subprocess
import zipfile
from pathlib import Path
from typing import Callable

NATIVE = Path(__file__).resolve().parent / "native_fmus"
MODELS = ("LinearTwoInertiaPlant", "PidController", "Counter", "DirectFeedthrough", "VanDerPolOscillator")
FLAGS = ("-O2", "-shared", "-fPIC", "-std=c99", "-Wall", "-Wextra", "-Werror", "-Wno-unused-parameter")


def fmi2_headers() -> Path:
    import fmpy

    return Path(fmpy.__file__).resolve().parent / "c-code"


def build_c_fmu(model: str, out_dir: Path, description: Callable[[str], str] | None = None,
                name: str | None = None) -> Path:
    """Compile ``model`` and pack ``out_dir/<name>.fmu`` (``name`` defaults to ``model``), its
    modelDescription.xml ``description(text of <model>.xml)`` if given; raises RuntimeError with
    gcc's message."""
    gcc = shutil.which("gcc")
    if gcc is None:
        raise RuntimeError("gcc is needed to build the native test FMUs (apt-get install gcc)")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    sources = [NATIVE / "fmi2_cs.c", NATIVE / f"{model}.c"]
    so = out_dir / f"{model}.so"
    cmd = [gcc, *FLAGS, f"-I{fmi2_headers()}", f"-I{NATIVE}", *map(str, sources), "-lm", "-o", str(so)]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"gcc failed for {model}:\n{' '.join(cmd)}\n{r.stderr}")
    fmu = out_dir / f"{name or model}.fmu"
    xml = (NATIVE / f"{model}.xml").read_text(encoding="utf-8")
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("modelDescription.xml", description(xml) if description is not None else xml)
        z.write(so, f"binaries/linux64/{model}.so")
        for src in (*sources, NATIVE / "model.h"):
            z.write(src, f"sources/{src.name}")
    return fmu
