"""The FMI 3.0 editions of the project's FMUs, made from their finished FMI 2.0 builds.

Same Python sources, same compiled modules, same ``resources/``: only the modelDescription (FMI
3.0's, written here from the FMI 2.0 one, so names, value references, units, ranges, start values
and dependencies are those of the FMI 2.0 edition by construction) and the binaries (the FMI 3.0
loader and wrapper, ``fmus/common/native/fmi3_*.c``) differ. See ``fmus/common/README.md``.
"""
from __future__ import annotations

import hashlib
import io
import sys
import uuid
import zipfile
from dataclasses import dataclass
from pathlib import Path
from xml.etree import ElementTree as ET

from dmservo.fileio import write_atomic
from dmservo.build.fmu import _GUID_NAMESPACE, _ZIP_DATE, GUID_FILE, BuildError

#: FMI 3.0's platform folder for 64-bit Linux (FMI 2.0: linux64)
PLATFORM = "x86_64-linux"
#: where the build's Python is recorded: left out of the instantiation token, as for FMI 2.0
_MACHINE_ENTRIES = (f"binaries/{PLATFORM}/fmi3_python.txt",)
_TYPES = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean"}
#: FMI 2.0 attribute -> FMI 3.0 attribute, for each interface (what FMI 3.0 dropped is left out)
_COMMON = {"modelIdentifier": "modelIdentifier", "needsExecutionTool": "needsExecutionTool",
           "canBeInstantiatedOnlyOncePerProcess": "canBeInstantiatedOnlyOncePerProcess",
           "canGetAndSetFMUstate": "canGetAndSetFMUState", "canSerializeFMUstate": "canSerializeFMUState",
           "providesDirectionalDerivative": "providesDirectionalDerivatives"}
_CS = {**_COMMON, "canHandleVariableCommunicationStepSize": "canHandleVariableCommunicationStepSize"}


@dataclass(frozen=True)
class Fmi3Binaries:
    """The FMI 3.0 loader (``binaries/x86_64-linux/<model>.so``), wrapper (``fmi3_python.so``) and
    the record of the build's Python (``fmi3_python.txt``, read by the loader as fmi2_python.txt)."""

    loader: Path
    wrapper: Path
    record: str

    @classmethod
    def compile(cls, build_dir: Path) -> "Fmi3Binaries":
        from dmservo.build.native import compile_fmi3_loader, compile_fmi3_wrapper, python_record

        return cls(compile_fmi3_loader(build_dir), compile_fmi3_wrapper(build_dir), python_record())


def event_indicator_names(slave_class) -> list[tuple[str, str]]:
    """(name, description) of the Float64 variable FMI 3.0 declares for each event indicator."""
    n = int(getattr(slave_class, "N_EVENT_INDICATORS", 0)) if getattr(slave_class, "MODEL_EXCHANGE", False) else 0
    described = tuple(getattr(sys.modules.get(slave_class.__module__), "EVENT_INDICATORS", ()))
    return [(f"event_indicator_{i + 1}",
             f"Event indicator {i + 1} (fmi3GetEventIndicators)" + (f": {described[i]}" if i < len(described) else ""))
            for i in range(n)]


def model_description(md2: ET.Element, indicators: list[tuple[str, str]]) -> ET.Element:
    """The FMI 3.0 modelDescription of the FMU whose FMI 2.0 modelDescription is ``md2`` (the
    instantiationToken left empty); ``indicators`` become Float64 locals after the last variable."""
    if md2.get("fmiVersion") != "2.0":
        raise BuildError(f"expected an FMI 2.0 modelDescription, got fmiVersion {md2.get('fmiVersion')!r}")
    root = ET.Element("fmiModelDescription", {"fmiVersion": "3.0", "modelName": md2.get("modelName"),
                                              "instantiationToken": ""})
    for key in ("description", "author", "version", "copyright", "license", "generationTool",
                "variableNamingConvention"):
        if md2.get(key) is not None:
            root.set(key, md2.get(key))
    me, cs = md2.find("ModelExchange"), md2.find("CoSimulation")
    if me is not None:
        attrib = {new: me.get(old) for old, new in _COMMON.items() if me.get(old) is not None}
        # FMI 2.0's completedIntegratorStepNotNeeded="true" is FMI 3.0's needsCompletedIntegratorStep="false"
        attrib["needsCompletedIntegratorStep"] = "false" if me.get("completedIntegratorStepNotNeeded") == "true" else "true"
        ET.SubElement(root, "ModelExchange", attrib)
    if cs is not None:
        attrib = {new: cs.get(old) for old, new in _CS.items() if cs.get(old) is not None}
        attrib["hasEventMode"] = "false"  # the wrapper refuses eventModeUsed
        ET.SubElement(root, "CoSimulation", attrib)
    units = md2.find("UnitDefinitions")
    if units is not None:
        root.append(units)
    categories = md2.find("LogCategories")
    if categories is not None:
        copy = ET.SubElement(root, "LogCategories")
        for cat in categories:
            desc = (cat.get("description") or "").replace("fmi2", "fmi3")
            ET.SubElement(copy, "Category", {"name": cat.get("name"), **({"description": desc} if desc else {})})
    experiment = md2.find("DefaultExperiment")
    if experiment is not None:
        ET.SubElement(root, "DefaultExperiment", dict(experiment.attrib))

    variables = ET.SubElement(root, "ModelVariables")
    scalars = list(md2.find("ModelVariables"))
    vr_of_index = {i + 1: sv.get("valueReference") for i, sv in enumerate(scalars)}  # FMI 2.0 indices are 1-based
    for sv in scalars:
        typed = sv[0]
        if typed.tag not in _TYPES:
            raise BuildError(f"{sv.get('name')}: FMI 2.0 type {typed.tag} has no FMI 3.0 edition here")
        attrib = {k: sv.get(k) for k in ("name", "valueReference", "description", "causality", "variability",
                                         "initial") if sv.get(k) is not None}
        for k in ("unit", "min", "max", "start"):
            if typed.get(k) is not None:
                attrib[k] = typed.get(k)
        if typed.get("derivative") is not None:  # FMI 3.0 names the state by its value reference
            attrib["derivative"] = vr_of_index[int(typed.get("derivative"))]
        ET.SubElement(variables, _TYPES[typed.tag], attrib)
    # the wrapper answers these (fmi3_python.c): value references after the slave's, in this order
    first = len(scalars)
    if sorted(int(sv.get("valueReference")) for sv in scalars) != list(range(first)):
        raise BuildError("the FMI 2.0 value references must be 0 .. n-1 (the FMI 3.0 wrapper numbers its own after)")
    indicator_vrs = []
    for i, (name, description) in enumerate(indicators):
        indicator_vrs.append(str(first + i))
        ET.SubElement(variables, "Float64", {"name": name, "valueReference": str(first + i),
                                             "description": description, "causality": "local",
                                             "variability": "continuous", "initial": "calculated"})
    # FMI 3.0 wants the independent variable declared (fmpy's validation requires it)
    ET.SubElement(variables, "Float64", {"name": "time", "valueReference": str(first + len(indicators)),
                                         "description": "Simulation time", "causality": "independent",
                                         "variability": "continuous", "unit": "s"})

    structure = ET.SubElement(root, "ModelStructure")
    old = md2.find("ModelStructure")

    def unknowns(tag: str, new_tag: str) -> None:
        for unknown in (old.find(tag) if old is not None and old.find(tag) is not None else ()):
            attrib = {"valueReference": vr_of_index[int(unknown.get("index"))]}
            if unknown.get("dependencies") is not None:  # absent: depends on every known
                attrib["dependencies"] = " ".join(vr_of_index[int(i)] for i in unknown.get("dependencies").split())
            ET.SubElement(structure, new_tag, attrib)

    unknowns("Outputs", "Output")
    unknowns("Derivatives", "ContinuousStateDerivative")
    unknowns("InitialUnknowns", "InitialUnknown")
    for vr in indicator_vrs:
        ET.SubElement(structure, "EventIndicator", {"valueReference": vr})
    return root


def finish_fmi3(fmi2_fmu: Path, slave_class, binaries: Fmi3Binaries) -> bytes:
    """The bytes of the FMI 3.0 edition of the finished FMI 2.0 FMU ``fmi2_fmu``."""
    with zipfile.ZipFile(fmi2_fmu) as zf:
        entries = {info.filename: zf.read(info) for info in zf.infolist() if not info.is_dir()}
    md2 = ET.fromstring(entries.pop("modelDescription.xml"))
    md = model_description(md2, event_indicator_names(slave_class))
    identifier = md2.find("CoSimulation").get("modelIdentifier")
    entries = {name: data for name, data in entries.items() if not name.startswith("binaries/") and name != GUID_FILE}
    entries[f"binaries/{PLATFORM}/{identifier}.so"] = binaries.loader.read_bytes()
    entries[f"binaries/{PLATFORM}/fmi3_python.so"] = binaries.wrapper.read_bytes()
    entries[f"binaries/{PLATFORM}/fmi3_python.txt"] = binaries.record.encode()

    digest = hashlib.sha256(ET.tostring(md, encoding="utf-8"))
    for name in sorted(set(entries) - set(_MACHINE_ENTRIES)):
        digest.update(name.encode())
        digest.update(hashlib.sha256(entries[name]).digest())
    token = "{%s}" % uuid.uuid5(_GUID_NAMESPACE, "fmi3:" + digest.hexdigest())
    md.set("instantiationToken", token)
    # the wrapper checks the token against the modelDescription, or this copy where a host extracts
    # only resources/ and binaries/ (fmpy's simulate_fmu)
    entries[GUID_FILE] = (token + "\n").encode()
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


def build_fmi3(fmi2_fmu: Path, out_dir: Path, slave_class, binaries: Fmi3Binaries) -> Path:
    """Write the FMI 3.0 edition of ``fmi2_fmu`` to ``out_dir/<model>.fmu`` (atomically) and return it."""
    out_dir.mkdir(parents=True, exist_ok=True)
    dest = out_dir / Path(fmi2_fmu).name
    write_atomic(dest, finish_fmi3(Path(fmi2_fmu), slave_class, binaries))
    return dest
