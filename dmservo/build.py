"""``dmservo build``: every FMU into ``<out_dir>/fmus``, then every SSP of ``ssp/`` into ``<out_dir>/ssp``
(safe to rerun: each file is replaced atomically)."""
from __future__ import annotations

from pathlib import Path
from typing import Callable

from .fmubuild import NativeBinaries, build_fmu
from .targets import TARGETS


def build_all(out_dir: Path, stock_binary: bool = False, only: list[str] | None = None) -> list[Path]:
    """Build the project's FMUs and return their paths."""
    known = {t.model_identifier for t in TARGETS}
    if only:
        unknown = sorted(set(only) - known)
        if unknown:
            raise ValueError(f"unknown FMU {', '.join(unknown)}; expected one of {', '.join(sorted(known))}")
    native = None if stock_binary else NativeBinaries.compile(out_dir)
    fmus = [
        build_fmu(t, out_dir / "fmus", native, work_dir=out_dir)
        for t in TARGETS
        if not only or t.model_identifier in only
    ]
    # The SSPs whose FMUs are all in out_dir/fmus (a system with a missing FMU is skipped, logged).
    from dmservo_orchestrator.ssp_pack import pack_all
    from dmservo_ssp import SOURCES

    ssps, _skipped = pack_all(SOURCES, out_dir / "fmus", out_dir / "ssp")
    # The plant FMU carries its kernel compiled ahead of time (dmservo/kernel_aot.py); in-process
    # callers of the checkout (dmservo paper's studies, the tests) run numba's. Compile that one now
    # (cached per machine and kernel version), so that their first run does not pay for it.
    from dmservo_plant.kernel_loader import warm_up

    warm_up()
    # FMI cross-check artefacts (<Model>_in.csv, _ref.csv, _ref.opt) made by running each FMU, into
    # out_dir/cross-check (dmservo/crosscheck.py). Not with pythonfmu's stock binary: a process that
    # loaded two of its FMUs aborts at exit.
    if not stock_binary:
        from .crosscheck import write_all

        write_all(fmus, out_dir / "cross-check")
    return fmus + ssps


def ensure_built(build_dir: Path, progress: Callable[[str], None]) -> dict[str, Path]:
    """The packed SSP of every system of the catalogue (``ssp/catalogue.py``), by name, in
    ``build_dir/ssp``; builds the FMUs and SSPs first if any is missing (``progress`` says so)."""
    from dmservo_ssp.catalogue import SYSTEMS

    ssps = {name: Path(build_dir) / "ssp" / f"{name}.ssp" for name in SYSTEMS}
    if not all(p.exists() for p in ssps.values()):
        progress(f"building the FMUs and SSPs into {build_dir} ...")
        build_all(Path(build_dir))
    missing = [str(p) for p in ssps.values() if not p.exists()]
    if missing:
        raise RuntimeError(f"the build did not produce {', '.join(missing)}")
    return ssps
