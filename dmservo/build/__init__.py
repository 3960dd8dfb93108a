"""``dmservo build``: every FMU into ``<out_dir>/fmus`` and its FMI 3.0 edition into ``<out_dir>/fmi3``,
then every SSP of ``ssp/`` into ``<out_dir>/ssp``, and the catalogue's FMI 3.0 and mixed editions of
some (``<system>.fmi3.ssp``, ``<system>.mixed.ssp``) next to them (safe to rerun: each file is
replaced atomically)."""
from __future__ import annotations

import hashlib
import importlib.util
import sys
from pathlib import Path
from typing import Callable

from dmservo.build.fmu import NativeBinaries, build_fmu
from dmservo.build.targets import TARGETS

#: the packages whose files make the FMUs, the SSPs and the build: any change to one of their
#: sources makes a build folder stale (conservative: a change anywhere in them rebuilds)
SOURCE_PACKAGES = ("fmus.common", "fmus.plant", "fmus.controller", "fmus.scenario", "ssp",
                   "orchestrator", "dmservo")
_SOURCE_SUFFIXES = {".py", ".c", ".h", ".pxd", ".pxi", ".ssd", ".csv"}
#: beside fmus/ and ssp/ in a build folder: the digest of the sources it was built from
STAMP = "sources.sha256"


def sources_digest() -> str:
    """SHA-256 over the source files of :data:`SOURCE_PACKAGES` (paths and bytes) and this Python's
    version (the wrapper and the plant's kernel are compiled for it)."""
    h = hashlib.sha256(sys.version.encode())
    for package in SOURCE_PACKAGES:
        spec = importlib.util.find_spec(package)
        if spec is None or not spec.submodule_search_locations:
            raise RuntimeError(f"the package {package} is not installed (pip install -e .)")
        root = Path(next(iter(spec.submodule_search_locations)))
        for f in sorted(root.rglob("*")):
            if f.suffix in _SOURCE_SUFFIXES and "__pycache__" not in f.parts and f.is_file():
                h.update(f"{package}/{f.relative_to(root).as_posix()}\0".encode())
                h.update(f.read_bytes())
    return h.hexdigest()


def build_all(out_dir: Path, stock_binary: bool = False, only: list[str] | None = None) -> list[Path]:
    """Build the project's FMUs and return their paths.  A whole build records the digest of its
    sources in ``out_dir/sources.sha256`` (what :func:`ensure_built` compares); a build of some
    FMUs only removes it, since the folder then mixes builds."""
    from dmservo.fileio import write_atomic

    stamp = Path(out_dir) / STAMP
    stamp.unlink(missing_ok=True)
    digest = sources_digest()
    known = {t.model_identifier for t in TARGETS}
    if only:
        unknown = sorted(set(only) - known)
        if unknown:
            raise ValueError(f"unknown FMU {', '.join(unknown)}; expected one of {', '.join(sorted(known))}")
    native = None if stock_binary else NativeBinaries.compile(out_dir)
    targets = [t for t in TARGETS if not only or t.model_identifier in only]
    fmus = [build_fmu(t, out_dir / "fmus", native, work_dir=out_dir) for t in targets]
    # The FMI 3.0 editions: the same archives with FMI 3.0's modelDescription and binaries
    # (dmservo/build/fmi3.py). pythonfmu's stock binary has no FMI 3.0 functions.
    fmi3 = []
    if not stock_binary:
        from dmservo.build.fmi3 import Fmi3Binaries, build_fmi3

        binaries = Fmi3Binaries.compile(out_dir)
        fmi3 = [build_fmi3(fmu, out_dir / "fmi3", t.slave_class(), binaries) for fmu, t in zip(fmus, targets)]
    # The SSPs whose FMUs are all in out_dir/fmus (a system with a missing FMU is skipped, logged).
    from orchestrator.ssp_pack import pack_all
    from ssp import SOURCES

    ssps, _skipped = pack_all(SOURCES, out_dir / "fmus", out_dir / "ssp")
    if len(fmi3) == len(TARGETS):  # the systems with FMI 3.0 FMUs (ssp/catalogue.py's editions)
        from orchestrator.ssp_pack import pack_ssp
        from ssp.catalogue import editions

        ssps += [pack_ssp(SOURCES / name, out_dir / "fmus", out_dir / "ssp" / f"{name}.{e.name}.ssp",
                          {component: out_dir / "fmi3" for component in e.fmi3}) for name, e in editions()]
    # FMI cross-check artefacts (<Model>_in.csv, _ref.csv, _ref.opt) made by running each FMU, into
    # out_dir/cross-check (dmservo/build/crosscheck.py). Not with pythonfmu's stock binary: a process that
    # loaded two of its FMUs aborts at exit.
    if not stock_binary:
        from dmservo.build.crosscheck import write_all

        write_all(fmus, out_dir / "cross-check")
    if not only:
        write_atomic(stamp, digest + "\n", what="build record")
    return fmus + fmi3 + ssps


def ensure_built(build_dir: Path, progress: Callable[[str], None]) -> dict[str, Path]:
    """The packed SSP of every system of the catalogue (``ssp/catalogue.py``), by name, in
    ``build_dir/ssp``; builds the FMUs and SSPs first if any is missing or the folder was built
    from other sources than the installed ones (``progress`` says so)."""
    from ssp.catalogue import SYSTEMS

    ssps = {name: Path(build_dir) / "ssp" / f"{name}.ssp" for name in SYSTEMS}
    stamp = Path(build_dir) / STAMP
    recorded = stamp.read_text().strip() if stamp.is_file() else None
    why = None
    if not all(p.exists() for p in ssps.values()):
        why = "building the FMUs and SSPs"
    elif recorded is None:
        why = f"no record of the sources {build_dir} was built from: rebuilding"
    elif recorded != sources_digest():
        why = f"the sources changed since {build_dir} was built: rebuilding"
    if why:  # results from FMUs of other sources would be silently wrong
        progress(f"{why} into {build_dir} ...")
        build_all(Path(build_dir))
    missing = [str(p) for p in ssps.values() if not p.exists()]
    if missing:
        raise RuntimeError(f"the build did not produce {', '.join(missing)}")
    return ssps
