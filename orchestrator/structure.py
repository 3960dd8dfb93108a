"""Reading a system structure (SSP 1.0 ``SystemStructure.ssd`` and its ``.ssv`` files).

:func:`read_system_structure` parses everything the master needs (components, connectors with
their types and units, connections, *all* parameter bindings, the default experiment and the
OSP step-size annotations) and returns it with the list of problems found on the way: XSD
violations (the SSP 1.0 schemas fmpy ships), missing attributes, unsupported features.  It
never stops at the first problem; :mod:`orchestrator.checks` then compares the
structure with the FMUs.

Names are matched by namespace, as XML says; libcosim matches the prefixes literally, so a file
with other prefixes gets a warning.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING

from . import errors
from .archive import read_bounded
from .errors import ArchiveError, Problem, warning

if TYPE_CHECKING:  # lxml is imported where a file is parsed (start-up without it)
    from lxml import etree


def error(where: str, message: str) -> Problem:
    """An error this module finds: every one is of the SSD's check (``validation.CHECKS``)."""
    return errors.error(where, message, "ssd")


NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "ssm": "http://ssp-standard.org/SSP1/SystemStructureParameterMapping",
    "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations",
}
OSP_ANNOTATION = "com.opensimulationplatform"
FMU_MIME = "application/x-fmu-sharedlibrary"
PARAMETER_SET_MIME = "application/x-ssp-parameter-set"
VALUE_TYPES = ("Real", "Integer", "Boolean", "String")


@dataclass(frozen=True)
class ConnectorSpec:
    name: str
    kind: str  # input, output, parameter, calculatedParameter, inout
    type: str | None  # Real, Integer, Boolean, String, Enumeration, Binary; None when not given
    unit: str | None
    line: int


@dataclass(frozen=True)
class ParameterValue:
    name: str  # relative to the component
    type: str  # one of VALUE_TYPES
    value: float | int | bool | str
    unit: str | None
    origin: str  # "file:line"


@dataclass
class ParameterSetSpec:
    name: str
    values: list[ParameterValue]
    origin: str  # inline binding or .ssv file


@dataclass
class ComponentSpec:
    name: str
    source: str
    connectors: dict[str, ConnectorSpec]
    parameter_sets: list[ParameterSetSpec]
    step_size_hint: float | None
    line: int


@dataclass(frozen=True)
class ConnectionSpec:
    start_element: str | None
    start_connector: str
    end_element: str | None
    end_connector: str
    line: int

    @property
    def start(self) -> str:
        return f"{self.start_element}.{self.start_connector}"

    @property
    def end(self) -> str:
        return f"{self.end_element}.{self.end_connector}"


@dataclass
class Experiment:
    start_time: float | None = None
    stop_time: float | None = None
    step_size: float | None = None  # osp:FixedStepAlgorithm baseStepSize


@dataclass
class SystemStructure:
    name: str
    ssd_path: Path
    components: list[ComponentSpec] = field(default_factory=list)
    connections: list[ConnectionSpec] = field(default_factory=list)
    experiment: Experiment = field(default_factory=Experiment)
    units: dict[str, dict[str, float]] = field(default_factory=dict)

    @property
    def folder(self) -> Path:
        return self.ssd_path.parent

    def component(self, name: str) -> ComponentSpec | None:
        for c in self.components:
            if c.name == name:
                return c
        return None


@lru_cache(maxsize=None)
def _schema(name: str) -> etree.XMLSchema:
    from lxml import etree

    from .modeldescription import fmpy_folder

    return etree.XMLSchema(file=str(fmpy_folder() / "ssp" / "schema" / name))


def schema_problems(tree: etree._ElementTree, xsd: str, where: str) -> list[Problem]:
    """Every violation of the SSP 1.0 schema ``xsd`` (a file name in fmpy/ssp/schema)."""
    schema = _schema(xsd)
    if schema.validate(tree):
        return []
    return [error(f"{where}:{e.line}", f"schema {xsd}: {e.message}") for e in schema.error_log]


def parse_xml(path: Path, where: str) -> tuple[etree._ElementTree | None, list[Problem]]:
    """The parsed file, read with a bound (:data:`~orchestrator.archive.MAX_XML_BYTES`:
    lxml needs several times a file's size), or None and why not."""
    from lxml import etree

    if not path.is_file():
        return None, [error(where, f"file {path.name} is missing")]
    try:
        data = read_bounded(path, f"file {path.name}")
        parser = etree.XMLParser(resolve_entities=False, no_network=True, huge_tree=False)
        return etree.fromstring(data, parser, base_url=str(path)).getroottree(), []
    except ArchiveError as exc:
        return None, [error(where, str(exc))]
    except etree.XMLSyntaxError as exc:
        line = exc.lineno if exc.lineno else 0
        return None, [error(f"{where}:{line}", f"not well-formed XML: {exc.msg}")]
    except OSError as exc:
        return None, [error(where, f"cannot be read: {exc}")]


def _q(prefix: str, name: str) -> str:
    return f"{{{NS[prefix]}}}{name}"


def _float(value: str | None, where: str, what: str, problems: list[Problem]) -> float | None:
    if value is None:
        return None
    try:
        out = float(value)
    except ValueError:
        problems.append(error(where, f"{what} = {value!r} is not a number"))
        return None
    if not math.isfinite(out):
        problems.append(error(where, f"{what} = {value!r} is not a finite number"))
        return None
    return out


def parse_literal(type_: str, text: str) -> float | int | bool | str:
    """An SSV/XSD literal of ``type_`` (Real, Integer, Boolean, String); ValueError if invalid."""
    if type_ == "Real":
        value = float(text)
        if not math.isfinite(value):
            raise ValueError(f"{text!r} is not a finite number")
        return value
    if type_ == "Integer":
        return int(text.strip())
    if type_ == "Boolean":
        t = text.strip()
        if t in ("true", "1"):
            return True
        if t in ("false", "0"):
            return False
        raise ValueError(f"{text!r} is not an xs:boolean (true, false, 1, 0)")
    return text


def _osp_annotations(element: etree._Element) -> list[etree._Element]:
    return [a for a in element.findall("ssd:Annotations/ssc:Annotation", NS) if a.get("type") == OSP_ANNOTATION]


def _parameter_set(node: etree._Element, where_file: str, prefix: str, problems: list[Problem]) -> ParameterSetSpec:
    from lxml import etree

    values = []
    for p in node.findall("ssv:Parameters/ssv:Parameter", NS):
        where = f"{where_file}:{p.sourceline}"
        name = p.get("name")
        if name is None:
            problems.append(error(where, "ssv:Parameter without a name"))
            continue
        if prefix:
            if not name.startswith(prefix):
                problems.append(warning(where, f"parameter {name!r} does not start with the binding's prefix {prefix!r}: ignored",
                                        "ssd.parameter-prefix"))
                continue
            name = name[len(prefix):]
        typed = [child for child in p if isinstance(child.tag, str) and child.tag.startswith(f"{{{NS['ssv']}}}")]
        if not typed:
            problems.append(error(where, f"parameter {name!r} has no value element"))
            continue
        type_ = etree.QName(typed[0]).localname
        if type_ not in VALUE_TYPES:
            problems.append(error(where, f"parameter {name!r}: values of type {type_} are not supported (only {', '.join(VALUE_TYPES)})"))
            continue
        text = typed[0].get("value")
        if text is None:
            problems.append(error(where, f"parameter {name!r} has no value attribute"))
            continue
        try:
            value = parse_literal(type_, text)
        except ValueError as exc:
            problems.append(error(where, f"parameter {name!r}: {exc}"))
            continue
        values.append(ParameterValue(name, type_, value, typed[0].get("unit"), where))
    return ParameterSetSpec(node.get("name") or "", values, where_file)


def _bindings(comp: etree._Element, folder: Path, ssd_name: str, problems: list[Problem]) -> list[ParameterSetSpec]:
    sets = []
    for b in comp.findall("ssd:ParameterBindings/ssd:ParameterBinding", NS):
        where = f"{ssd_name}:{b.sourceline}"
        if b.get("type", PARAMETER_SET_MIME) != PARAMETER_SET_MIME:
            problems.append(error(where, f"parameter binding of type {b.get('type')!r} is not supported"))
            continue
        if b.find("ssd:ParameterMapping", NS) is not None:
            problems.append(error(where, "parameter mappings (ssd:ParameterMapping) are not supported"))
        if b.get("sourceBase", "SSD") != "SSD":
            problems.append(error(where, "sourceBase='component' is not supported; give the .ssv path relative to the SSD"))
            continue
        prefix = b.get("prefix", "")
        source = b.get("source")
        inline = b.find("ssd:ParameterValues/ssv:ParameterSet", NS)
        if source is not None and inline is not None:
            problems.append(error(where, "a parameter binding has both a source and inline ParameterValues"))
            continue
        if source is not None:
            rel = Path(source)
            if rel.is_absolute() or ".." in rel.parts or "\\" in source or ":" in source:
                problems.append(error(where, f"parameter source {source!r} must be a relative path inside the SSP"))
                continue
            tree, found = parse_xml(folder / rel, f"{source} (bound at {where})")
            problems.extend(found)
            if tree is None:
                continue
            problems.extend(schema_problems(tree, "SystemStructureParameterValues.xsd", source))
            root = tree.getroot()
            if root.tag != _q("ssv", "ParameterSet"):
                problems.append(error(source, f"root element is {root.tag}, expected ssv:ParameterSet"))
                continue
            sets.append(_parameter_set(root, source, prefix, problems))
        elif inline is not None:
            sets.append(_parameter_set(inline, ssd_name, prefix, problems))
        else:
            problems.append(warning(where, "parameter binding without a source or values: ignored", "ssd.empty-binding"))
    return sets


def _connectors(elem: etree._Element, where_file: str, problems: list[Problem]) -> dict[str, ConnectorSpec]:
    from lxml import etree

    out: dict[str, ConnectorSpec] = {}
    for c in elem.findall("ssd:Connectors/ssd:Connector", NS):
        where = f"{where_file}:{c.sourceline}"
        name, kind = c.get("name"), c.get("kind")
        if name is None or kind is None:
            problems.append(error(where, "ssd:Connector needs a name and a kind"))
            continue
        type_, unit = None, None
        for child in c:
            if isinstance(child.tag, str) and child.tag.startswith(f"{{{NS['ssc']}}}"):
                type_ = etree.QName(child).localname
                unit = child.get("unit")
                break
        if type_ is None:
            problems.append(warning(where, f"connector {name!r} has no type element (<ssc:Real/> ...): "
                                           "libcosim refuses such a connector", "ssd.untyped-connector"))
        if name in out:
            problems.append(error(where, f"connector {name!r} is declared twice"))
        out[name] = ConnectorSpec(name, kind, type_, unit, c.sourceline)
    return out


def read_system_structure(ssd_path: Path | str) -> tuple[SystemStructure | None, list[Problem]]:
    """Parse ``ssd_path`` (and the ``.ssv`` files it binds); return the structure and all problems.

    The structure is None only when the file cannot be parsed at all.
    """
    ssd_path = Path(ssd_path)
    name = ssd_path.name
    tree, problems = parse_xml(ssd_path, name)
    if tree is None:
        return None, problems
    problems += schema_problems(tree, "SystemStructureDescription.xsd", name)
    root = tree.getroot()
    if root.tag != _q("ssd", "SystemStructureDescription"):
        problems.append(error(name, f"root element is {root.tag}, expected ssd:SystemStructureDescription"))
        return None, problems
    for prefix, uri in root.nsmap.items():
        expected = {v: k for k, v in NS.items()}.get(uri)
        if expected and prefix != expected:
            problems.append(warning(name, f"namespace {uri} has the prefix {prefix!r}; libcosim only "
                                          f"understands {expected!r}", "ssd.namespace-prefix"))
    structure = SystemStructure(root.get("name") or ssd_path.parent.name, ssd_path)

    for u in root.findall("ssd:Units/ssc:Unit", NS):
        base = u.find("ssc:BaseUnit", NS)
        attrs = {} if base is None else {k: float(v) for k, v in base.attrib.items() if _is_number(v)}
        structure.units[u.get("name", "")] = attrs

    exp = root.find("ssd:DefaultExperiment", NS)
    if exp is not None:
        where = f"{name}:{exp.sourceline}"
        structure.experiment.start_time = _float(exp.get("startTime"), where, "startTime", problems)
        structure.experiment.stop_time = _float(exp.get("stopTime"), where, "stopTime", problems)
        for ann in _osp_annotations(exp):
            fixed = ann.find("osp:Algorithm/osp:FixedStepAlgorithm", NS)
            if fixed is None:
                problems.append(error(f"{name}:{ann.sourceline}", "OSP annotation without osp:Algorithm/osp:FixedStepAlgorithm"))
                continue
            structure.experiment.step_size = _float(fixed.get("baseStepSize"), f"{name}:{fixed.sourceline}",
                                                    "baseStepSize", problems)
    if structure.experiment.step_size is None:
        problems.append(warning(name, "no osp:FixedStepAlgorithm baseStepSize annotation on the DefaultExperiment: "
                                      "give --step-size; libcosim cannot run the file", "ssd.no-base-step"))

    system = root.find("ssd:System", NS)
    if system is None:
        problems.append(error(name, "no ssd:System element"))
        return structure, problems
    if system.find("ssd:Connectors", NS) is not None:
        problems.append(error(f"{name}:{system.sourceline}", "connectors of the system itself are not supported"))
    for nested in system.findall("ssd:Elements/ssd:System", NS):
        problems.append(error(f"{name}:{nested.sourceline}", f"nested system {nested.get('name')!r} is not supported"))
    for ref in system.findall("ssd:Elements/ssd:SignalDictionaryReference", NS):
        problems.append(error(f"{name}:{ref.sourceline}", "signal dictionaries are not supported"))

    for c in system.findall("ssd:Elements/ssd:Component", NS):
        where = f"{name}:{c.sourceline}"
        cname, source = c.get("name"), c.get("source")
        if cname is None or source is None:
            problems.append(error(where, "ssd:Component needs a name and a source"))
            continue
        if c.get("type", FMU_MIME) != FMU_MIME:
            problems.append(error(where, f"component {cname!r}: type {c.get('type')!r} is not supported (only FMUs)"))
        if c.get("implementation", "any") == "ModelExchange":
            problems.append(error(where, f"component {cname!r}: ModelExchange is not supported (co-simulation only)"))
        hint = None
        for ann in _osp_annotations(c):
            node = ann.find("osp:StepSizeHint", NS)
            if node is not None:
                hint = _float(node.get("value"), f"{name}:{node.sourceline}", "StepSizeHint", problems)
        if structure.component(cname) is not None:
            problems.append(error(where, f"component name {cname!r} is used twice"))
            continue
        structure.components.append(ComponentSpec(
            cname, source, _connectors(c, name, problems), _bindings(c, ssd_path.parent, name, problems), hint,
            c.sourceline,
        ))

    for conn in system.findall("ssd:Connections/ssd:Connection", NS):
        where = f"{name}:{conn.sourceline}"
        sc, ec = conn.get("startConnector"), conn.get("endConnector")
        if sc is None or ec is None:
            problems.append(error(where, "ssd:Connection needs startConnector and endConnector"))
            continue
        if conn.find("ssc:LinearTransformation", NS) is not None or conn.find("ssc:BooleanMappingTransformation", NS) is not None \
                or conn.find("ssc:IntegerMappingTransformation", NS) is not None:
            problems.append(error(where, "transformations on connections are not supported"))
        structure.connections.append(ConnectionSpec(conn.get("startElement"), sc, conn.get("endElement"), ec, conn.sourceline))
    return structure, problems


def _is_number(text: str) -> bool:
    try:
        float(text)
        return True
    except ValueError:
        return False
