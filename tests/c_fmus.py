"""Build the native C test FMUs of ``tests/native_fmus`` (FMUs from "another generator" than ours).

Each model is ``native_fmus/<Model>.c`` (its equations) plus the shared FMI 2.0 co-simulation
layer ``native_fmus/fmi2_cs.c``, compiled by gcc against the FMI 2.0 headers that fmpy ships, and
its hand-written ``native_fmus/<Model>.xml`` as modelDescription.xml (or a variant of it that a
test makes, to give the same binary another description). The FMU also carries its sources
(``sources/``), as FMI 2.0 recommends.

:func:`build_c_fmu3` builds the same model as an FMI 3.0 co-simulation FMU: the FMI 3.0 layer
``native_fmus/fmi3_cs.c`` and the model's description translated by :func:`fmi3_description`
(the same variables, units and ModelStructure in FMI 3.0's schema, plus the independent variable
``time`` FMI 3.0 requires): one model, two FMI versions, which must run alike.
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


#: FMI 2.0 types as FMI 3.0 types in the test FMUs (fmi3_cs.c: a Real is a Float64, an Integer an Int32)
_FMI3_TYPE = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean", "String": "String"}


def fmi3_description(fmi2_xml: str) -> str:
    """The FMI 3.0 modelDescription.xml of a test model from its FMI 2.0 one (no Enumerations,
    no TypeDefinitions: fmi3_cs.c has neither); the variables keep their value references and
    ``time`` gets the next one (fmi3_cs.c's TIME_VR)."""
    import xml.etree.ElementTree as ET

    root = ET.fromstring(fmi2_xml.encode("utf-8"))
    if root.find("TypeDefinitions") is not None:
        raise ValueError("fmi3_description: TypeDefinitions are not translated")
    out = ET.Element("fmiModelDescription", {"fmiVersion": "3.0", "modelName": root.get("modelName"),
                                             "instantiationToken": root.get("guid")})
    for key in ("description", "generationTool", "variableNamingConvention"):
        if root.get(key) is not None:
            out.set(key, root.get(key))
    cs = root.find("CoSimulation")
    ET.SubElement(out, "CoSimulation", {"modelIdentifier": cs.get("modelIdentifier"),
                                        "canHandleVariableCommunicationStepSize":
                                            cs.get("canHandleVariableCommunicationStepSize", "false"),
                                        "canGetAndSetFMUState": "false", "canSerializeFMUState": "false"})
    for name in ("UnitDefinitions", "LogCategories", "DefaultExperiment"):
        element = root.find(name)
        if element is not None:
            out.append(element)
    variables = ET.SubElement(out, "ModelVariables")
    scalars = list(root.find("ModelVariables"))
    vrs = []
    for sv in scalars:
        typed = next(iter(sv))
        if typed.tag not in _FMI3_TYPE:
            raise ValueError(f"fmi3_description: {sv.get('name')} is {typed.tag}, which is not translated")
        attributes = {k: v for k, v in sv.attrib.items()}
        start = typed.get("start")
        attributes.update({k: v for k, v in typed.attrib.items() if k not in ("start", "derivative")})
        element = ET.SubElement(variables, _FMI3_TYPE[typed.tag], attributes)
        if start is not None:
            if typed.tag == "String":
                ET.SubElement(element, "Start", {"value": start})
            else:
                element.set("start", start)
        vrs.append(sv.get("valueReference"))
    ET.SubElement(variables, "Float64", {"name": "time", "valueReference": str(len(scalars)),
                                         "causality": "independent", "variability": "continuous",
                                         "description": "the independent variable", "unit": "s"}
                  if root.find("UnitDefinitions/Unit[@name='s']") is not None else
                  {"name": "time", "valueReference": str(len(scalars)), "causality": "independent",
                   "variability": "continuous", "description": "the independent variable"})
    structure = ET.SubElement(out, "ModelStructure")
    for group, tag in (("Outputs", "Output"), ("InitialUnknowns", "InitialUnknown")):
        for unknown in root.findall(f"ModelStructure/{group}/Unknown"):
            attributes = {"valueReference": vrs[int(unknown.get("index")) - 1]}
            if unknown.get("dependencies") is not None:
                attributes["dependencies"] = " ".join(vrs[int(i) - 1] for i in unknown.get("dependencies").split())
            if unknown.get("dependenciesKind") is not None:
                attributes["dependenciesKind"] = unknown.get("dependenciesKind")
            ET.SubElement(structure, tag, attributes)
    ET.indent(out)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(out, encoding="unicode") + "\n"


def fmi3_platform() -> str:
    """FMI 3.0's ``binaries/`` folder of this machine (as fmpy's ``platform_tuple``)."""
    from fmpy import platform_tuple

    return platform_tuple


def build_c_fmu3(model: str, out_dir: Path, description: Callable[[str], str] | None = None,
                 name: str | None = None, defines: tuple[str, ...] = ()) -> Path:
    """``model`` as an FMI 3.0 co-simulation FMU ``out_dir/<name>.fmu`` (``name`` defaults to
    ``<model>.fmi3``): fmi3_cs.c and the model compiled with ``-D`` of each of ``defines``, its
    modelDescription.xml :func:`fmi3_description` of the model's, ``description(that text)`` if
    given; raises RuntimeError with gcc's message."""
    gcc = shutil.which("gcc")
    if gcc is None:
        raise RuntimeError("gcc is needed to build the native test FMUs (apt-get install gcc)")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    sources = [NATIVE / "fmi3_cs.c", NATIVE / f"{model}.c"]
    tag = "".join(f"_{d}" for d in defines)
    so = out_dir / f"{model}{tag}.fmi3.so"
    cmd = [gcc, *FLAGS, *(f"-D{d}" for d in defines), f"-I{fmi2_headers()}", f"-I{NATIVE}", *map(str, sources),
           "-lm", "-o", str(so)]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"gcc failed for {model} (FMI 3.0):\n{' '.join(cmd)}\n{r.stderr}")
    fmu = out_dir / f"{name or model + '.fmi3'}.fmu"
    xml = fmi3_description((NATIVE / f"{model}.xml").read_text(encoding="utf-8"))
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("modelDescription.xml", description(xml) if description is not None else xml)
        z.write(so, f"binaries/{fmi3_platform()}/{model}.so")
        for src in (*sources, NATIVE / "model.h"):
            z.write(src, f"sources/{src.name}")
    return fmu
