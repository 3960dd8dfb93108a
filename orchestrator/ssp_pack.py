"""Packing SSP sources (a folder with ``SystemStructure.ssd`` and its ``.ssv`` files) with built FMUs.

Each component's ``source="resources/<Model>.fmu"`` is filled from ``<fmu_dir>/<Model>.fmu``.
The archive is reproducible (entries sorted, fixed timestamps) and written to a temporary file
that is renamed into place, so a failed build never leaves a half-written ``.ssp``.
"""
from __future__ import annotations

import io
import logging
import zipfile
from pathlib import Path, PurePosixPath
from typing import Mapping

from .errors import SystemStructureError, errors_of
from .fileio import write_atomic
from .structure import read_system_structure

LOG = logging.getLogger("orchestrator")
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)
_SOURCE_SUFFIXES = (".ssd", ".ssv", ".ssm", ".ssb")


def ssp_sources(root: Path) -> list[Path]:
    """The system folders under ``root`` (those holding a SystemStructure.ssd), sorted by name."""
    return sorted(p.parent for p in Path(root).glob("*/SystemStructure.ssd"))


def required_fmus(system_dir: Path) -> list[str]:
    """The FMU file names the system's components need (from ``resources/<name>.fmu``)."""
    structure, problems = read_system_structure(Path(system_dir) / "SystemStructure.ssd")
    if structure is None or errors_of(problems):
        raise SystemStructureError(str(system_dir), problems)
    return [PurePosixPath(comp.source).name for comp in structure.components]


def pack_ssp(system_dir: Path, fmu_dir: Path, dest: Path, fmu_dirs: Mapping[str, Path] | None = None) -> Path:
    """Write ``dest`` (.ssp) from the sources in ``system_dir`` and the FMUs in ``fmu_dir``
    (``fmu_dirs``: another folder for a component, by its name: e.g. its FMU's FMI 3.0 edition)."""
    system_dir, fmu_dir, dest = Path(system_dir), Path(fmu_dir), Path(dest)
    fmu_dirs = dict(fmu_dirs or {})
    structure, problems = read_system_structure(system_dir / "SystemStructure.ssd")
    if structure is None or errors_of(problems):
        raise SystemStructureError(str(system_dir / "SystemStructure.ssd"), problems)
    entries: dict[str, bytes] = {}
    for path in sorted(system_dir.iterdir()):
        if path.is_file() and path.suffix in _SOURCE_SUFFIXES:
            entries[path.name] = path.read_bytes()
    for comp in structure.components:
        rel = PurePosixPath(comp.source)
        if rel.parts[:1] != ("resources",) or rel.suffix != ".fmu" or ".." in rel.parts:
            raise ValueError(f"{system_dir.name}: component {comp.name!r} source {comp.source!r}: "
                             "expected resources/<Model>.fmu")
        fmu = Path(fmu_dirs.pop(comp.name, fmu_dir)) / rel.name
        if not fmu.is_file():
            raise FileNotFoundError(f"{system_dir.name}: component {comp.name!r} needs {fmu} (build it first)")
        entries[str(rel)] = fmu.read_bytes()
    if fmu_dirs:
        raise ValueError(f"{system_dir.name}: no component {', '.join(map(repr, fmu_dirs))}")
    write_atomic(dest, archive_bytes(entries), "SSP")
    return dest


def archive_bytes(entries: dict[str, bytes]) -> bytes:
    """A reproducible SSP archive of ``entries`` ({name in the archive: bytes}): sorted, fixed
    timestamps, FMUs stored (they are zip files already), the rest deflated."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as zf:
        for name in sorted(entries):
            info = zipfile.ZipInfo(name, date_time=_ZIP_DATE)
            info.compress_type = zipfile.ZIP_STORED if name.endswith(".fmu") else zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            zf.writestr(info, entries[name])
    return buffer.getvalue()


def pack_all(src_root: Path, fmu_dir: Path, out_dir: Path) -> tuple[list[Path], list[tuple[str, str]]]:
    """Pack every system under ``src_root`` whose FMUs are all in ``fmu_dir``.

    Returns (written paths, [(system, why it was skipped)]); a system with a missing FMU is
    skipped (logged as a warning) so that a partial ``dmservo build --fmu X`` still works."""
    packed, skipped = [], []
    for system_dir in ssp_sources(src_root):
        missing = [n for n in required_fmus(system_dir) if not (Path(fmu_dir) / n).is_file()]
        if missing:
            why = f"missing {', '.join(missing)} in {fmu_dir}"
            LOG.warning("SSP %s not packed: %s", system_dir.name, why)
            skipped.append((system_dir.name, why))
            continue
        packed.append(pack_ssp(system_dir, fmu_dir, Path(out_dir) / f"{system_dir.name}.ssp"))
    return packed, skipped
