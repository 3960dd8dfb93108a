"""Loads a model module compiled ahead of time, verified, or its pure-Python source: the one switch.

:func:`load` takes the compiled twin (``_<name>_aot.abi3.so``) of a model source only if it is the
library its build recorded, loads in this interpreter and was built from the source beside it;
otherwise the source runs, and :attr:`Twin.problem` says why. :func:`fmu_modules` decides for an
FMU's modules together and words its warning. How and why: ``docs/plant-kernel.md``, "Loading,
and falling back"; ``DMSERVO_PURE_PYTHON=1`` runs every source.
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
from dataclasses import dataclass
from pathlib import Path

from . import cachedir

#: a compiled twin's file: _<name>_aot + SUFFIX (dmservo/build/aot.py makes it)
SUFFIX = ".abi3.so"
#: the private package of the FMU this module runs in ("" in a checkout): _dmservo_fmu_<digest>.
_ROOT = (__package__ or "fmus.common").removesuffix("fmus.common")
#: the pure source's slowdown against the compiled module, per 10 ms step of the plant
#: (docs/plant-kernel.md: 514 against 15 us through PlantIntegrator)
PYTHON_SLOWDOWN = 35
LOG = logging.getLogger("fmus.common.compiled")


def pure_python_forced() -> bool:
    """``DMSERVO_PURE_PYTHON`` is set (to anything but ``0``): every model runs as its source."""
    return os.environ.get("DMSERVO_PURE_PYTHON", "0").strip() not in ("", "0")


@dataclass(frozen=True)
class Twin:
    """The module to run for one model source: ``module`` (the compiled twin or the source itself),
    ``compiled``, ``origin`` (the file it came from) and, when the source runs, ``problem``: why
    (None where nothing was there to use: a checkout without a build, or the switch)."""

    name: str  # fmus.plant.kernel
    module: object
    compiled: bool
    origin: Path
    problem: str | None = None


def _interpreter() -> str:
    return (f"{sys.implementation.name} {sys.version.split()[0]} ({sys.implementation.cache_tag}), which loads "
            f"{', '.join(importlib.machinery.EXTENSION_SUFFIXES)}")


@contextlib.contextmanager
def _private_copy(data: bytes, name: str):
    """A file of this user's alone holding ``data`` (in the trusted cache folder, else a new private
    temporary folder), removed when the block ends: once loaded, a library stays mapped."""
    folder = cachedir.cache_folder("aot-load")
    made = None
    if folder is None:
        made = folder = Path(tempfile.mkdtemp(prefix="dmservo_aot_"))
    fd, path = tempfile.mkstemp(prefix=".", suffix="." + name, dir=folder)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        yield Path(path)
    finally:
        os.unlink(path)
        if made is not None:
            os.rmdir(made)


def load_extension(path: Path, name: str, source: bytes, shown: str | None = None):
    """The compiled module in the file ``path``, imported as ``name`` (its last component
    ``_<name>_aot``, the extension's ``PyInit_``), if it was built from ``source``; ImportError
    with the reason otherwise. ``shown`` is the file name the messages give."""
    shown = shown or Path(path).name
    module = sys.modules.get(name)
    if module is None:
        bare = name.rpartition(".")[2]
        try:
            spec = importlib.util.spec_from_file_location(
                name, path, loader=importlib.machinery.ExtensionFileLoader(name, str(path)))
            module = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(module)
        except Exception as exc:  # ImportError (undefined symbol, wrong ELF), or anything its init raised
            raise ImportError(f"{shown} does not load in this {_interpreter()} ({type(exc).__name__}: {exc})") from exc
        finally:
            if module is not None and sys.modules.get(bare) is module and name != bare:
                del sys.modules[bare]
    built_from = getattr(module, "SOURCE_SHA256", None)
    expected = hashlib.sha256(source).hexdigest()
    if built_from != expected or getattr(module, "COMPILED", False) is not True:
        raise ImportError(f"{shown} was built from another source (SHA-256 {str(built_from)[:16]}..., the source "
                          f"beside it has {expected[:16]}...)")
    sys.modules[name] = module
    return module


class _Files:
    """What a package folder holds for one model, read once: the source's bytes, the compiled twin's
    bytes and the build's record of them."""

    def __init__(self, folder: Path, name: str):
        self.folder = folder
        self.source = (folder / f"{name}.py").read_bytes()
        self.file_name = f"_{name}_aot{SUFFIX}"
        self.record_name = f"_{name}_aot.sha256"
        try:
            self.library = (folder / self.file_name).read_bytes()
        except FileNotFoundError:
            self.library = None
        try:
            self.record = (folder / self.record_name).read_text(encoding="ascii")
        except (OSError, UnicodeDecodeError):
            self.record = None

    def problem(self) -> str | None:
        """Why the library's bytes are not those the build recorded, or None."""
        if self.record is None:
            return (f"{self.file_name} has no readable record of its SHA-256 ({self.record_name}) beside it, so it "
                    "cannot be checked before it is loaded")
        digest, _, name = (self.record.splitlines() or [""])[0].strip().partition("  ")
        got = hashlib.sha256(self.library).hexdigest()
        if name != self.file_name or digest != got:
            return (f"{self.file_name} ({len(self.library)} bytes) is not the library the build recorded in "
                    f"{self.record_name} (SHA-256 {got[:16]}..., recorded {digest[:16] or 'none'}... for "
                    f"{name or 'no file'}): truncated or changed since the build")
        return None


_TWINS: dict[tuple[str, bool], Twin] = {}
_FILES: dict[str, _Files] = {}


def load(name: str, pure: bool = False) -> Twin:
    """The module to run for the model source ``name`` (``fmus.plant.kernel``): its compiled twin
    when it is valid, else the source; ``pure=True`` (or ``DMSERVO_PURE_PYTHON``) the source."""
    pure = pure or pure_python_forced()
    key = (name, pure)
    if key not in _TWINS:
        package, _, model = name.rpartition(".")
        source_module = importlib.import_module(_ROOT + name)
        folder = Path(source_module.__file__).resolve().parent
        twin = Twin(name, source_module, False, folder / f"{model}.py")
        if not pure:
            if name not in _FILES:  # once: the folder may be gone, or someone else's, later
                _FILES[name] = _Files(folder, model)
            files = _FILES[name]
            if files.library is None:
                # the FMU must have it; a checkout has it after pip install -e . (or python -m dmservo.build.aot)
                in_fmu = (folder.parents[1] / "slavemodule.txt").is_file()  # resources/fmus/plant
                twin = Twin(name, source_module, False, twin.origin,
                            f"{files.file_name} is missing beside {model}.py"
                            + (": rebuild the FMU (dmservo build)" if in_fmu else
                               ": compile it (pip install -e . or python -m dmservo.build.aot)"))
            else:
                problem = files.problem()
                module = None
                if problem is None:
                    try:
                        with _private_copy(files.library, files.file_name) as copy:
                            module = load_extension(copy, f"{_ROOT}{package}._{model}_aot", files.source,
                                                    files.file_name)
                        module.__file__ = str(folder / files.file_name)  # the copy is gone
                    except ImportError as exc:
                        problem = str(exc)
                if module is not None:
                    twin = Twin(name, module, True, folder / files.file_name)
                else:
                    twin = Twin(name, source_module, False, twin.origin,
                                f"{problem}: rebuild it (dmservo build for an FMU, pip install -e . in a checkout)")
        _TWINS[key] = twin
        if twin.problem and not _ROOT:  # in-process; an FMU says it at fmi2Warning (fmu_modules)
            LOG.warning("%s runs as its Python source, about %d times slower than compiled: %s", name,
                        PYTHON_SLOWDOWN, twin.problem)
    return _TWINS[key]


@dataclass(frozen=True)
class FmuModules:
    """The modules one FMU runs, all compiled or all their sources (a compiled model steps on
    compiled values, a pure one on pure values); ``warning`` the FMU logs, or None."""

    twins: dict[str, Twin]
    compiled: bool
    warning: str | None

    def __getitem__(self, name: str):
        return self.twins[name].module


def fmu_modules(who: str, names: tuple[str, ...]) -> FmuModules:
    """The modules of the FMU ``who`` (its model identifier): the compiled twins of ``names`` if every
    one is valid, else every source, with the warning that says why and what to do."""
    twins = {name: load(name) for name in names}
    if all(t.compiled for t in twins.values()):
        return FmuModules(twins, True, None)
    sources = {name: load(name, pure=True) for name in names}
    if pure_python_forced():
        why = "DMSERVO_PURE_PYTHON is set"
    else:
        why = "; ".join(f"{t.problem}" for t in twins.values() if t.problem) or "no compiled module"
    return FmuModules(sources, False, f"{who}: its model runs as plain Python, about {PYTHON_SLOWDOWN} times slower "
                                      f"than compiled, and every FMI call enters the interpreter ({why})")


def describe() -> list[str]:
    """Which module runs for each model source, and from where (``python -m fmus.common.compiled``)."""
    names = ("fmus.common.values", "fmus.plant.kernel", "fmus.controller.law", "fmus.scenario.signals")
    lines = []
    for name in names:
        t = load(name)
        lines.append(f"{name}: {'compiled, ' + getattr(t.module, 'BACKEND', '') if t.compiled else 'the source'}, "
                     f"from {t.origin}" + (f" ({t.problem})" if t.problem else ""))
    return lines


if __name__ == "__main__":
    print("\n".join(describe()))
