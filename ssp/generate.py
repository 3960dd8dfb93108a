"""Renders the SystemStructure.ssd of each system of the catalogue (``ssp/catalogue.py``).

The systems are defined once, in the catalogue; this module only writes them as SSP.  Each
component's connectors are the inputs and outputs of its FMU's own variable table (the
``VARIABLES`` the FMU class registers, with their types and units), so an SSD cannot disagree
with the FMU it names.  The .ssd files are committed (they are the SSP sources ``dmservo build``
packs); ``tests/unit/test_ssp.py`` fails when they differ from what this module writes.  Run
``python ssp/generate.py`` after editing the catalogue or an FMU's interface.

Conventions (see ``ssp/README.md``): SSP 1.0 with the prefixes ssd:, ssc:, ssv:, osp: (libcosim
matches them literally), typed connectors with units, one inline parameter binding per component
whose ParameterSet name is the system's name (Ecos applies one named set), a DefaultExperiment
0..stop time, and the base step both as ``osp:FixedStepAlgorithm baseStepSize`` (libcosim needs it)
and as the step the project's master uses, and OMSimulator's own annotation on the System
(``oms:FixedStepMaster stepSize``), which it requires to import an SSP at all.
"""
from __future__ import annotations

import sys
from pathlib import Path

from lxml import etree

from ssp.catalogue import CONNECTIONS, MODELS, SYSTEMS, System

HERE = Path(__file__).resolve().parent
SSD = "http://ssp-standard.org/SSP1/SystemStructureDescription"
SSC = "http://ssp-standard.org/SSP1/SystemStructureCommon"
SSV = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
OSP = "http://opensimulationplatform.com/SSP/OSPAnnotations"
#: OMSimulator's annotation namespace: without its annotation on the System, OMSimulator (2.x)
#: refuses the SSP ("[NewSystem] internal error", then an uncaught std::logic_error)
OMS = "https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd"
NSMAP = {"ssd": SSD, "ssc": SSC, "ssv": SSV, "osp": OSP}


#: the import package of each element's FMU (its class module is named after the model identifier)
_PACKAGES = {"scenario": "fmus.scenario", "controller": "fmus.controller", "plant": "fmus.plant"}


def fmu_variables(element: str):
    """The variable table (``VARIABLES``, a tuple of ``fmus.common.spec.Var``) of the FMU of
    ``element``: the one the FMU class registers and writes to its modelDescription."""
    import importlib

    model = MODELS[element]
    return getattr(importlib.import_module(f"{_PACKAGES[element]}.{model}"), model).VARIABLES


def fmu_connectors(element: str) -> list[tuple[str, str, str, str | None]]:
    """(connector, kind, type, unit) of the inputs and outputs of an element's FMU, in the order of
    its variable table; unit None for Integer and Boolean (SSP units are for Reals)."""
    return [(v.name, v.causality, v.type, v.unit if v.type == "Real" else None)
            for v in fmu_variables(element) if v.causality in ("input", "output")]


def _e(parent, ns, tag, **attrib):
    return etree.SubElement(parent, f"{{{ns}}}{tag}", {k: str(v) for k, v in attrib.items()})


def _literal(type_: str, value) -> str:
    if type_ == "Boolean":
        return "true" if value else "false"
    return repr(float(value)) if type_ == "Real" else str(int(value))


def _typed(element: str, values) -> dict[str, tuple[str, object]]:
    """The catalogue's values of ``element`` with their FMI types from the FMU's variable table;
    a name the FMU does not have as a parameter is an error naming it."""
    types = {v.name: v.type for v in fmu_variables(element) if v.causality == "parameter"}
    unknown = sorted(set(values) - set(types))
    if unknown:
        raise ValueError(f"{element} ({MODELS[element]}): {', '.join(unknown)} not among its parameters "
                         f"({', '.join(types)})")
    return {name: (types[name], value) for name, value in values.items()}


def _component(elements, name, model, connectors, parameters, set_name):
    comp = _e(elements, SSD, "Component", name=name, type="application/x-fmu-sharedlibrary",
              source=f"resources/{model}.fmu")
    conns = _e(comp, SSD, "Connectors")
    for cname, kind, type_, unit in connectors:
        c = _e(conns, SSD, "Connector", name=cname, kind=kind)
        t = _e(c, SSC, type_)
        if unit is not None:
            t.set("unit", unit)
    if parameters:
        binding = _e(_e(comp, SSD, "ParameterBindings"), SSD, "ParameterBinding")
        pset = _e(_e(binding, SSD, "ParameterValues"), SSV, "ParameterSet", version="1.0", name=set_name)
        params = _e(pset, SSV, "Parameters")
        for pname, (type_, value) in parameters.items():
            _e(_e(params, SSV, "Parameter", name=pname), SSV, type_, value=_literal(type_, value))


def _oms_annotation(system, base_step: float) -> None:
    """OMSimulator's annotation, the last child of the System (the SSD schema's order), in the form
    OMSimulator writes it; the other masters ignore an annotation type they do not know."""
    annotation = _e(_e(system, SSD, "Annotations"), SSC, "Annotation", type="org.openmodelica")
    oms = etree.SubElement(annotation, f"{{{OMS}}}Annotations", nsmap={"oms": OMS})
    _e(_e(oms, OMS, "SimulationInformation"), OMS, "FixedStepMaster", description="oms-ma",
       stepSize=f"{base_step:f}", relativeTolerance=f"{1e-4:f}")


def system_ssd(name: str | System) -> bytes:
    """The SystemStructure.ssd of a catalogue system (by name or the entry itself)."""
    from fmus.common.units import UNITS

    s = SYSTEMS[name] if isinstance(name, str) else name
    if s.parameters["controller"].get("Ts", s.Ts) != s.Ts:
        raise ValueError(f"system {s.name!r}: controller.Ts = {s.parameters['controller']['Ts']!r} "
                         f"differs from the system's Ts = {s.Ts!r}")
    root = etree.Element(f"{{{SSD}}}SystemStructureDescription", nsmap=NSMAP, version="1.0", name=s.name,
                         generationTool="dmservo ssp/generate.py")
    system = _e(root, SSD, "System", name=s.name, description=s.description)
    elements = _e(system, SSD, "Elements")
    connectors = {element: fmu_connectors(element) for element in MODELS}
    for element, model in MODELS.items():
        _component(elements, element, model, connectors[element], _typed(element, s.parameters[element]), s.name)
    kinds = {(e, c[0]): c[1] for e, cs in connectors.items() for c in cs}
    connections = _e(system, SSD, "Connections")
    for se, sc, ee, ec in CONNECTIONS:
        if kinds.get((se, sc)) != "output" or kinds.get((ee, ec)) != "input":
            raise ValueError(f"connection {se}.{sc} -> {ee}.{ec}: expected an output of {MODELS[se]} "
                             f"to an input of {MODELS[ee]}")
        _e(connections, SSD, "Connection", startElement=se, startConnector=sc, endElement=ee, endConnector=ec)
    _oms_annotation(system, s.base_step)
    units = _e(root, SSD, "Units")
    used = sorted({u for group in connectors.values() for *_, u in group if u is not None})
    for unit in used:
        _e(_e(units, SSC, "Unit", name=unit), SSC, "BaseUnit", **UNITS[unit])
    experiment = _e(root, SSD, "DefaultExperiment", startTime="0.0", stopTime=repr(float(s.stop_time)))
    annotation = _e(_e(experiment, SSD, "Annotations"), SSC, "Annotation", type="com.opensimulationplatform")
    _e(_e(annotation, OSP, "Algorithm"), OSP, "FixedStepAlgorithm", baseStepSize=repr(float(s.base_step)),
       numWorkerThreads="0")
    return etree.tostring(root, pretty_print=True, xml_declaration=True, encoding="UTF-8")


def main(argv: list[str]) -> int:
    check = "--check" in argv
    stale = []
    for name in SYSTEMS:
        path = HERE / name / "SystemStructure.ssd"
        data = system_ssd(name)
        if path.exists() and path.read_bytes() == data:
            continue
        stale.append(path)
        if not check:
            path.parent.mkdir(exist_ok=True)
            path.write_bytes(data)
    for path in stale:
        print(f"{'stale' if check else 'wrote'} {path.relative_to(HERE.parent)}")
    return 1 if check and stale else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
