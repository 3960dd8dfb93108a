"""Build the project's FMUs: pythonfmu packs them, then this module finishes them.

pythonfmu 0.7.0 alone cannot produce the FMUs this project promises, so every build is
post-processed here (see ``fmus/common/README.md`` for the reasons, measured):

* units, min/max: pythonfmu writes neither; they come from the slave's ``VARIABLES`` spec and
  the ``UnitDefinitions`` table in :mod:`fmus.common.units`;
* a stable GUID and no generation date, so the same sources give the same modelDescription
  (and the same archive bytes: entries sorted, fixed timestamps);
* the native FMI wrapper of this project replaces pythonfmu's binary, which turns every Python
  exception into fmi2Fatal and frees the instance (the host then crashes on the next call);
* ``needsExecutionTool="false"`` where pythonfmu writes "true" (see ``_annotate_model_description``);
* Model Exchange, which pythonfmu does not know, for a slave class that offers it
  (``MODEL_EXCHANGE``, the plant): ``<ModelExchange>`` beside ``<CoSimulation>`` in the same
  modelDescription (one archive, one GUID), the ``derivative=`` attributes, ``<Derivatives>``,
  ``<InitialUnknowns>`` and ``numberOfEventIndicators`` (see :class:`ModelExchange`).

An FMU is written to a temporary file next to its destination and renamed into place, so a
failed or interrupted build never leaves a half-written FMU, and a rerun is safe.
"""
from __future__ import annotations

import hashlib
import importlib
import io
import shutil
import sys
import tempfile
import uuid
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable
from xml.etree import ElementTree as ET

from fmus.common.spec import Var, by_name
from fmus.common.units import UNITS

from dmservo.fileio import write_atomic

_GUID_NAMESPACE = uuid.UUID("6f1d5b2e-8a43-4d7e-9c1b-3f0e2a9d7c55")
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)


@dataclass(frozen=True)
class NativeBinaries:
    """The project's binaries of an FMU (dmservo/build/native.py): the loader becomes
    ``binaries/linux64/<model>.so``, the wrapper ``binaries/linux64/fmi2_python.so`` next to it,
    with ``record`` (the build's Python, for the loader) as ``fmi2_python.txt``."""

    loader: Path
    wrapper: Path
    record: str

    @classmethod
    def compile(cls, build_dir: Path) -> "NativeBinaries":
        from dmservo.build.native import compile_loader, compile_wrapper, python_record

        return cls(compile_loader(build_dir), compile_wrapper(build_dir), python_record())


#: not part of the GUID's digest: where the build's Python lives says nothing about the model
_MACHINE_ENTRIES = ("binaries/linux64/fmi2_python.txt",)


@dataclass(frozen=True)
class FmuTarget:
    """One FMU of the project.

    ``script`` is the pythonfmu script (module name == class name == model identifier);
    ``packages`` maps import names to the source folders shipped into ``resources/``;
    ``compiled`` makes files that are built, not copied (the plant's ahead-of-time kernel): called
    with the build's work folder, it returns ``{path under resources/: file}``.
    """

    model_identifier: str
    script: Path
    packages: dict[str, Path] = field(default_factory=dict)
    description: str = ""
    compiled: Callable[[Path], dict[str, Path]] | None = None

    def slave_class(self):
        module = importlib.import_module(f"{next(iter(self.packages))}.{self.model_identifier}")
        return getattr(module, self.model_identifier)


@dataclass(frozen=True)
class ModelExchange:
    """What the modelDescription declares for Model Exchange, from the slave class: the state
    variables (model.py's order), their derivative variables (same order), the number of event
    indicators, and for each output the states it is computed from (an output not named depends
    on none: it is set by the host's states only through the state it is)."""

    states: tuple[str, ...]
    derivatives: tuple[str, ...]
    n_event_indicators: int
    output_dependencies: dict[str, tuple[str, ...]] = field(default_factory=dict)

    @classmethod
    def of(cls, slave_class) -> "ModelExchange | None":
        if not getattr(slave_class, "MODEL_EXCHANGE", False):
            return None
        return cls(tuple(slave_class.STATES), tuple(slave_class.DERIVATIVES), int(slave_class.N_EVENT_INDICATORS),
                   dict(getattr(slave_class, "OUTPUT_DEPENDENCIES", {})))


class BuildError(RuntimeError):
    """The build of an FMU failed; the message names the FMU and the cause."""


#: the FMU's GUID, also inside resources/ (see finish_fmu)
GUID_FILE = "resources/fmu_guid.txt"


def _copy_package(src: Path, dest: Path) -> None:
    # compiled files (an extension module left in a checkout, its record) come only from target.compiled
    shutil.copytree(src, dest, ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "native", "*.so", "*.pyd",
                                                             "_*_aot.sha256"))


def build_fmu(target: FmuTarget, out_dir: Path, native: NativeBinaries | None, work_dir: Path | None = None) -> Path:
    """Build ``target`` into ``out_dir/<model_identifier>.fmu`` and return its path (``work_dir``,
    default ``out_dir``'s parent, is where compiled parts are made when no cache folder is trusted)."""
    from pythonfmu.builder import FmuBuilder

    out_dir.mkdir(parents=True, exist_ok=True)
    dest = out_dir / f"{target.model_identifier}.fmu"
    with tempfile.TemporaryDirectory(prefix=f"dmservo_build_{target.model_identifier}_") as tmp:
        tmp = Path(tmp)
        stage = tmp / "stage"
        stage.mkdir()
        script = stage / f"{target.model_identifier}.py"
        shutil.copy2(target.script, script)
        project_files = []
        for import_name, src in target.packages.items():  # fmus.plant into resources/fmus/plant
            parts = import_name.split(".")
            _copy_package(src, stage.joinpath(*parts))
            for depth in range(1, len(parts)):  # the enclosing packages' __init__.py (fmus/__init__.py)
                shutil.copyfile(src.parents[depth - 1] / "__init__.py", stage.joinpath(*parts[:depth], "__init__.py"))
            if stage / parts[0] not in project_files:
                project_files.append(stage / parts[0])
        if target.compiled is not None:
            try:
                made = target.compiled(Path(work_dir or out_dir.parent))
            except RuntimeError as exc:  # KernelBuildError: names what is missing
                raise BuildError(f"{target.model_identifier}: {exc}") from exc
            for rel, path in made.items():
                if not any(rel.startswith(name.replace(".", "/") + "/") for name in target.packages):
                    raise BuildError(f"{target.model_identifier}: compiled file {rel} is outside its packages")
                shutil.copyfile(path, stage / rel)
        # pythonfmu's builder imports the script from the stage with the stage put on sys.path;
        # the stage is deleted below: neither the path nor the module may stay behind
        path, modules = list(sys.path), set(sys.modules)
        try:
            raw = FmuBuilder.build_FMU(
                script,
                dest=tmp / "raw",
                project_files=project_files,
                canGetAndSetFMUstate=True,
                canSerializeFMUstate=True,
            )
        except Exception as exc:  # pythonfmu raises bare Exceptions and asserts
            raise BuildError(f"pythonfmu could not build {target.model_identifier}: {exc}") from exc
        finally:
            sys.path[:] = path
            for name in set(sys.modules) - modules:
                if str(stage) in str(getattr(sys.modules[name], "__file__", None) or ""):
                    del sys.modules[name]
        cls = target.slave_class()
        data = finish_fmu(Path(raw), cls.VARIABLES, target.description, native, ModelExchange.of(cls))
        write_atomic(dest, data)
    return dest


def finish_fmu(raw_fmu: Path, spec: tuple[Var, ...], description: str, native: NativeBinaries | None,
               model_exchange: ModelExchange | None = None) -> bytes:
    """Return the bytes of the finished FMU made from pythonfmu's ``raw_fmu``."""
    with zipfile.ZipFile(raw_fmu) as zf:
        entries = {info.filename: zf.read(info) for info in zf.infolist() if not info.is_dir()}
    md = ET.fromstring(entries.pop("modelDescription.xml"))
    model_identifier = md.find("CoSimulation").get("modelIdentifier")
    _annotate_model_description(md, spec, description)
    if model_exchange is not None and native is not None:  # pythonfmu's own binary has no ME functions
        _declare_model_exchange(md, model_exchange)

    if native is not None:
        # pythonfmu's binaries are replaced by the project's; only linux64 is built here.
        entries = {name: data for name, data in entries.items() if not name.startswith("binaries/")}
        entries[f"binaries/linux64/{model_identifier}.so"] = native.loader.read_bytes()
        entries["binaries/linux64/fmi2_python.so"] = native.wrapper.read_bytes()
        entries["binaries/linux64/fmi2_python.txt"] = native.record.encode()

    digest = hashlib.sha256()
    md.set("guid", "")
    digest.update(ET.tostring(md, encoding="utf-8"))
    for name in sorted(set(entries) - set(_MACHINE_ENTRIES)):
        digest.update(name.encode())
        digest.update(hashlib.sha256(entries[name]).digest())
    guid = "{%s}" % uuid.uuid5(_GUID_NAMESPACE, digest.hexdigest())
    md.set("guid", guid)
    # The wrapper refuses an fmi2Instantiate with another GUID; it reads it from the
    # modelDescription.xml beside resources/, or from this copy where a host extracts only
    # resources/ and binaries/ (fmpy's simulate_fmu does).
    entries[GUID_FILE] = (guid + "\n").encode()
    ET.indent(md)
    entries["modelDescription.xml"] = ET.tostring(md, encoding="utf-8", xml_declaration=True)

    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as zf:
        for name in sorted(entries):
            info = zipfile.ZipInfo(name, date_time=_ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            zf.writestr(info, entries[name])
    return buffer.getvalue()


def _annotate_model_description(md: ET.Element, spec: tuple[Var, ...], description: str) -> None:
    md.attrib.pop("generationDateAndTime", None)
    # FMI 2.0 defines needsExecutionTool="true" as "a tool is needed to execute the model and the
    # FMU just contains the communication to this tool" (a tool coupling FMU). These FMUs contain
    # the model itself: the binary runs it in the importer's own process, through an interpreter
    # library it loads like any other shared library it depends on (libpython, as a C FMU depends
    # on libc), and nothing is launched or talked to. So "false", the standard's default. pythonfmu
    # writes "true", which PyFMI (2.5 and its current source) refuses outright ("requires an
    # external execution tool ... not supported"); tests/interop/test_compliance.py checks the attribute.
    md.find("CoSimulation").set("needsExecutionTool", "false")
    if description:
        md.set("description", description)
    table = by_name(spec)
    used_units: set[str] = set()
    for sv in md.find("ModelVariables"):
        var = table.get(sv.get("name"))
        if var is None:
            raise BuildError(f"variable {sv.get('name')!r} of the modelDescription is not in the slave's VARIABLES")
        typed = sv[0]
        if var.type == "Real":
            if var.unit not in UNITS:
                raise BuildError(f"{var.name}: unit {var.unit!r} is not defined in fmus.common.units")
            typed.set("unit", var.unit)
            used_units.add(var.unit)
        if var.type in ("Real", "Integer"):
            if var.min is not None:
                typed.set("min", _fmt(var.min, var.type))
            if var.max is not None:
                typed.set("max", _fmt(var.max, var.type))
    if used_units:
        unit_defs = ET.Element("UnitDefinitions")
        for name in sorted(used_units):
            unit = ET.SubElement(unit_defs, "Unit", name=name)
            if UNITS[name]:
                ET.SubElement(unit, "BaseUnit", {k: str(v) for k, v in UNITS[name].items()})
        index = list(md).index(md.find("CoSimulation")) + 1
        md.insert(index, unit_defs)
    # Outputs are updated only inside fmi2DoStep: none depends directly on an input at the same
    # communication point, which tells a Gauss-Seidel master that there is no algebraic loop.
    outputs = md.find("ModelStructure/Outputs")
    if outputs is not None:
        for unknown in outputs:
            unknown.set("dependencies", "")


def _fmt(value: float, type_: str) -> str:
    return str(int(value)) if type_ == "Integer" else repr(float(value))


#: attributes FMI 2.0 gives both <CoSimulation> and <ModelExchange>, copied from the former
_SHARED_CAPABILITIES = ("needsExecutionTool", "canBeInstantiatedOnlyOncePerProcess",
                        "canNotUseMemoryManagementFunctions", "canGetAndSetFMUstate", "canSerializeFMUstate",
                        "providesDirectionalDerivative")


def _declare_model_exchange(md: ET.Element, me: ModelExchange) -> None:
    """Add Model Exchange to pythonfmu's co-simulation modelDescription (FMI 2.0, 2.2.1, 3.3)."""
    cs = md.find("CoSimulation")
    attrib = {"modelIdentifier": cs.get("modelIdentifier")}
    attrib.update({k: cs.get(k) for k in _SHARED_CAPABILITIES if cs.get(k) is not None})
    # the plant has no step events: the host need not call fmi2CompletedIntegratorStep
    attrib["completedIntegratorStepNotNeeded"] = "true"
    md.insert(list(md).index(cs), ET.Element("ModelExchange", attrib))  # the schema puts it first
    md.set("numberOfEventIndicators", str(me.n_event_indicators))
    variables = list(md.find("ModelVariables"))
    index = {sv.get("name"): i + 1 for i, sv in enumerate(variables)}  # FMI indices are 1-based
    missing = [n for n in me.states + me.derivatives if n not in index]
    if missing or len(me.states) != len(me.derivatives):
        raise BuildError(f"Model Exchange: states {me.states} and derivatives {me.derivatives} must be variables "
                         f"of the modelDescription, one derivative per state (missing: {missing})")
    for state, der in zip(me.states, me.derivatives):
        typed = variables[index[der] - 1][0]
        if typed.tag != "Real":
            raise BuildError(f"Model Exchange: the derivative {der} must be a Real")
        typed.set("derivative", str(index[state]))
    structure = md.find("ModelStructure")
    # In Model Exchange the knowns are the inputs and the states: every output is computed from
    # states alone (no input feeds through, as in co-simulation), so its dependencies are states.
    outputs = structure.find("Outputs")
    for unknown in (outputs if outputs is not None else ()):
        name = variables[int(unknown.get("index")) - 1].get("name")
        deps = me.output_dependencies.get(name, (name,) if name in me.states else ())
        unknown.set("dependencies", " ".join(str(i) for i in sorted(index[d] for d in deps)))
    derivatives = ET.Element("Derivatives")
    initial = ET.Element("InitialUnknowns")
    for der in me.derivatives:  # computed from states and inputs: no dependencies attribute = all
        ET.SubElement(derivatives, "Unknown", index=str(index[der]))
        ET.SubElement(initial, "Unknown", index=str(index[der]))
    position = 1 if outputs is not None else 0
    structure.insert(position, derivatives)
    structure.insert(position + 1, initial)
