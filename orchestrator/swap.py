"""Replacing one component's FMU in an SSP (``dmservo swap``), connected by variable names.

:func:`plan_swap` decides from the system structure and the new FMU's model description alone
what becomes of the component's connectors and parameter values: kept (redeclared with the new
FMU's causality, type and unit), dropped because the FMU has no such variable, added (an input or
output the SSD did not declare), or refused with the reason (a connection or a value that
cannot be made: causality, type, unit).  :func:`swap_component` applies the plan to a copy of
the SSP, validates the copy as ``dmservo validate`` does and writes it atomically, never over
one of its inputs; nothing is written when anything is refused.
"""
from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath

from lxml import etree

from .archive import check_archive, unpacked_ssp
from .errors import Problem, SystemStructureError, errors_of
from .fileio import AtomicOutput
from .modeldescription import ModelInfo, VariableInfo, read_model_info
from .parameters import did_you_mean, settable_problem
from .ssp_pack import archive_bytes
from .structure import NS, ComponentSpec, SystemStructure, parse_xml, read_system_structure

#: SSD connector kinds a variable of each causality gets
_KIND = {"input": "input", "output": "output", "parameter": "parameter", "calculatedParameter": "calculatedParameter"}
#: what fmpy says of outputs missing from InitialUnknowns, and why a pythonfmu 0.7 FMU has it
_INITIAL_HINT = ("InitialUnknowns", "pythonfmu 0.7 writes no InitialUnknowns: declare each output with "
                                    "initial=Fmi2Initial.exact")


class SwapRefused(ValueError):
    """The swap cannot be made; ``reasons`` lists every one (each names the thing and why)."""

    def __init__(self, what: str, reasons: list[str]):
        self.reasons = list(reasons)
        lines = "\n".join(f"  {r}" for r in self.reasons)
        super().__init__(f"{what}: refused ({len(self.reasons)} reason{'s' if len(self.reasons) != 1 else ''}):\n{lines}")


@dataclass(frozen=True)
class Declaration:
    """An SSD connector: kind (input, output, ...), type (Real, ...) and unit (None: none given)."""

    kind: str
    type: str
    unit: str | None


@dataclass
class SwapPlan:
    """What becomes of the component's SSD entries (names are the component's variables)."""

    connected: dict[str, Declaration] = field(default_factory=dict)  # kept connectors, redeclared
    connections: list[str] = field(default_factory=list)  # the connections they keep
    dropped_connectors: list[str] = field(default_factory=list)
    added_connectors: dict[str, Declaration] = field(default_factory=dict)
    kept_parameters: list[str] = field(default_factory=list)
    dropped_parameters: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)  # warnings of the swap itself
    refused: list[str] = field(default_factory=list)


def _declaration(var: VariableInfo, fallback_unit: str | None) -> Declaration:
    unit = (var.unit or fallback_unit) if var.type == "Real" else None
    return Declaration(_KIND[var.causality], var.type, unit)


def plan_swap(structure: SystemStructure, component: str, info: ModelInfo) -> SwapPlan:
    """The plan to run the FMU described by ``info`` as ``component`` of ``structure``."""
    plan = SwapPlan()
    comp = structure.component(component)
    if comp is None:
        names = [c.name for c in structure.components]
        plan.refused.append(f"the system has no component {component!r} (components: {', '.join(names)})"
                            f"{did_you_mean(component, names)}")
        return plan
    new = info.model_identifier
    unitless: list[str] = []
    for conn in comp.connectors.values():
        links = [(c, c.end_element, c.end_connector, "output") for c in structure.connections
                 if c.start_element == component and c.start_connector == conn.name]
        links += [(c, c.start_element, c.start_connector, "input") for c in structure.connections
                  if c.end_element == component and c.end_connector == conn.name]
        var = info.variables.get(conn.name)
        if var is None or var.causality not in _KIND:
            if not links:
                plan.dropped_connectors.append(conn.name)
                continue
            why = (f"{new} has no variable {conn.name!r}{did_you_mean(conn.name, info.variables)}" if var is None
                   else f"{new}'s {conn.name} has causality {var.causality!r}")
            plan.refused += [f"connection {c.start} -> {c.end}: {why}" for c, *_ in links]
            continue
        unit = conn.unit
        for c, other_elem, other_name, needed in links:
            other = _other_end(structure, info, component, other_elem, other_name)
            where = f"connection {c.start} -> {c.end}"
            if var.causality != needed:
                plan.refused.append(f"{where}: causality: {new}'s {conn.name} is an {var.causality}, the connection "
                                    f"needs an {needed}")
            if other.type is not None and var.type != other.type:
                plan.refused.append(f"{where}: type: {new}'s {conn.name} is {var.type}, {other_elem}.{other_name} "
                                    f"is {other.type}")
            if var.unit and other.unit and var.unit != other.unit:
                plan.refused.append(f"{where}: unit: {new}'s {conn.name} is in {var.unit!r}, {other_elem}.{other_name} "
                                    f"in {other.unit!r} (the master does not convert units)")
            unit = unit or other.unit
        if var.type == "Real" and not var.unit and unit:
            unitless.append(f"{conn.name} [{unit}]")
        d = plan.connected[conn.name] = _declaration(var, unit)
        plan.connections += [f"{c.start} -> {c.end}" for c, *_ in links]
        if (d.kind, d.type) != (conn.kind, conn.type or d.type) or conn.unit and d.unit != conn.unit:
            plan.notes.append(f"connector {conn.name} redeclared as {new} declares it: {d.kind} {d.type}"
                              f"{f' [{d.unit}]' if d.unit else ''} (the SSD had {conn.kind} {conn.type}"
                              f"{f' [{conn.unit}]' if conn.unit else ''})")
    for var in info.variables.values():
        if var.causality in ("input", "output") and var.name not in comp.connectors:
            plan.added_connectors[var.name] = _declaration(var, None)
    if unitless:
        plan.notes.append(f"{new} declares no unit for {', '.join(unitless)}: the connectors keep the system's "
                          "units in brackets; check that it computes in them")
    _plan_parameters(comp, info, plan)
    return plan


def _other_end(structure: SystemStructure, info: ModelInfo, component: str, elem: str | None,
               name: str) -> Declaration:
    """The declared type and unit of a connection's other end (the new FMU's own for a loop)."""
    if elem == component:
        var = info.variables.get(name)
        return Declaration("", var.type if var else None, var.unit if var else None)
    other = structure.component(elem) if elem is not None else None
    spec = other.connectors.get(name) if other is not None else None
    return Declaration("", spec.type if spec else None, spec.unit if spec else None)


def _plan_parameters(comp: ComponentSpec, info: ModelInfo, plan: SwapPlan) -> None:
    new = info.model_identifier
    for pset in comp.parameter_sets:
        for p in pset.values:
            var = info.variables.get(p.name)
            where = f"parameter {p.name} ({p.origin}, set {pset.name!r})"
            if var is None:
                if p.name not in plan.dropped_parameters:
                    plan.dropped_parameters.append(p.name)
                continue
            why = settable_problem(var)
            if why:
                plan.refused.append(f"{where}: {new}: {why}")
            elif p.type != var.type and not (p.type == "Integer" and var.type in ("Real", "Enumeration")):
                plan.refused.append(f"{where}: type: the parameter set gives a {p.type}, {new}'s {p.name} is {var.type}")
            elif p.unit and var.unit and p.unit != var.unit:
                plan.refused.append(f"{where}: unit: the parameter set gives {p.unit!r}, {new}'s {p.name} is in "
                                    f"{var.unit!r}")
            elif p.name not in plan.kept_parameters:
                plan.kept_parameters.append(p.name)


# ------------------------------------------------------------------------------------------------
# Applying a plan to the SSD (and its .ssv files)
# ------------------------------------------------------------------------------------------------
def _q(prefix: str, name: str) -> str:
    return f"{{{NS[prefix]}}}{name}"


def _set_declaration(connector: etree._Element, d: Declaration) -> None:
    connector.set("kind", d.kind)
    typed = [c for c in connector if isinstance(c.tag, str) and c.tag.startswith(f"{{{NS['ssc']}}}")]
    element = typed[0] if typed else None
    if element is None or etree.QName(element).localname != d.type:
        new = etree.Element(_q("ssc", d.type))
        if element is None:
            connector.insert(0, new)
        else:
            connector.replace(element, new)
        element = new
    if d.unit is None:
        element.attrib.pop("unit", None)
    else:
        element.set("unit", d.unit)


def _prune_parameters(parameter_set: etree._Element, prefix: str, dropped: set[str]) -> bool:
    """Remove the dropped parameters from an ssv:ParameterSet; True when none is left."""
    params = parameter_set.find("ssv:Parameters", NS)
    if params is None:
        return True
    for p in params.findall("ssv:Parameter", NS):
        name = p.get("name") or ""
        if name.startswith(prefix) and name[len(prefix):] in dropped:
            params.remove(p)
    return len(params) == 0


def _add_units(root: etree._Element, info: ModelInfo, used: set[str]) -> None:
    """Define in the SSD's ssd:Units the units of the new FMU that its connectors now use."""
    units = root.find("ssd:Units", NS)
    defined = set() if units is None else {u.get("name") for u in units.findall("ssc:Unit", NS)}
    missing = sorted(u for u in used - defined if u in info.units)
    if not missing:
        return
    if units is None:
        units = etree.Element(_q("ssd", "Units"))
        anchor = root.find("ssd:Enumerations", NS)
        anchor = anchor if anchor is not None else root.find("ssd:System", NS)
        anchor.addnext(units)
    for name in missing:
        base = {k: (repr(int(v)) if float(v).is_integer() else repr(v)) for k, v in info.units[name].items()
                if not (k == "factor" and v == 1.0) and not (k == "offset" and v == 0.0)}
        etree.SubElement(etree.SubElement(units, _q("ssc", "Unit"), name=name), _q("ssc", "BaseUnit"), base)


def _apply(files: dict[str, bytes], ssd_name: str, structure: SystemStructure, component: str, plan: SwapPlan,
           info: ModelInfo, new_source: str) -> None:
    """Rewrite ``files`` (the SSP's entries) as the plan says."""
    tree, problems = parse_xml(structure.ssd_path, ssd_name)
    if tree is None:
        raise SystemStructureError(ssd_name, problems)
    root = tree.getroot()
    comp = next(c for c in root.findall("ssd:System/ssd:Elements/ssd:Component", NS) if c.get("name") == component)
    comp.set("source", new_source)
    connectors = comp.find("ssd:Connectors", NS)
    if connectors is None:
        connectors = etree.Element(_q("ssd", "Connectors"))
        comp.insert(0, connectors)
    for c in connectors.findall("ssd:Connector", NS):
        if c.get("name") in plan.connected:
            _set_declaration(c, plan.connected[c.get("name")])
        else:
            connectors.remove(c)
    for name, d in plan.added_connectors.items():
        _set_declaration(etree.SubElement(connectors, _q("ssd", "Connector"), name=name), d)
    _add_units(root, info, {d.unit for d in [*plan.connected.values(), *plan.added_connectors.values()] if d.unit})

    dropped = set(plan.dropped_parameters)
    bindings = comp.find("ssd:ParameterBindings", NS)
    for b in [] if bindings is None else bindings.findall("ssd:ParameterBinding", NS):
        prefix = b.get("prefix", "")
        inline = b.find("ssd:ParameterValues/ssv:ParameterSet", NS)
        source = b.get("source")
        if inline is not None:
            if _prune_parameters(inline, prefix, dropped):
                bindings.remove(b)
        elif source is not None and source in files and dropped:
            _prune_ssv(files, root, source, prefix, dropped, component, b, bindings)
    if bindings is not None and len(bindings) == 0:
        comp.remove(bindings)
    etree.indent(root, space="  ")
    files[ssd_name] = etree.tostring(root, xml_declaration=True, encoding="UTF-8")


def _prune_ssv(files, root, source, prefix, dropped, component, binding, bindings) -> None:
    """Drop parameters from the .ssv file ``source`` that the component's ``binding`` names."""
    users = {c.get("name") for c in root.findall("ssd:System/ssd:Elements/ssd:Component", NS)
             for b in c.findall("ssd:ParameterBindings/ssd:ParameterBinding", NS) if b.get("source") == source}
    ssv = etree.fromstring(files[source], etree.XMLParser(resolve_entities=False, no_network=True))
    params = ssv.find("ssv:Parameters", NS)
    names = [p.get("name") or "" for p in ([] if params is None else params.findall("ssv:Parameter", NS))]
    if not any(n.startswith(prefix) and n[len(prefix):] in dropped for n in names):
        return
    if users - {component}:
        raise SwapRefused(source, [f"the parameter file {source} is bound by {', '.join(sorted(users))}: the "
                                   f"parameters {component} loses ({', '.join(sorted(dropped))}) cannot be removed "
                                   "from it for one component; give that component its own file"])
    if _prune_parameters(ssv, prefix, dropped):
        bindings.remove(binding)
        del files[source]
    else:
        etree.indent(ssv, space="  ")
        files[source] = etree.tostring(ssv, xml_declaration=True, encoding="UTF-8")


# ------------------------------------------------------------------------------------------------
# The swap end to end
# ------------------------------------------------------------------------------------------------
@dataclass
class SwapReport:
    """What :func:`swap_component` did: the plan, the sources and the validation's warnings."""

    system: Path
    component: str
    old_source: str
    new_source: str
    model_identifier: str
    plan: SwapPlan
    problems: list[Problem]  # the validation of the result: warnings only (errors refuse)
    output: Path

    def lines(self) -> list[str]:
        """The report as ``dmservo swap`` prints it."""
        p = self.plan
        out = [f"{self.system.name}: component {self.component!r}: {self.old_source} -> {self.new_source}",
               f"  connectors kept (by name): {', '.join(p.connected) or 'none'}",
               f"  connections kept: {', '.join(p.connections) or 'none'}"]
        new = self.model_identifier
        if p.dropped_connectors:
            out.append(f"  dropped connectors ({new} has no such variable): {', '.join(p.dropped_connectors)}")
        if p.added_connectors:
            out.append(f"  added connectors (inputs and outputs of {new}): {', '.join(p.added_connectors)}")
        if p.kept_parameters:
            out.append(f"  parameter values kept: {', '.join(p.kept_parameters)}")
        if p.dropped_parameters:
            out.append(f"  dropped parameter values ({new} has no such variable): {', '.join(p.dropped_parameters)}")
        out += [f"  warning: {n}" for n in p.notes]
        out += [f"  {w}" for w in self.problems]
        out.append(f"{self.output}: written; validated: 0 errors, {len(self.problems)} "
                   f"warning{'s' if len(self.problems) != 1 else ''}")
        return out


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return os.path.realpath(a) == os.path.realpath(b)


def _files(folder: Path) -> dict[str, bytes]:
    """Every regular file under the unpacked SSP ``folder``, by its name in the archive."""
    out = {}
    for path in sorted(folder.rglob("*")):
        if path.is_file() and not path.is_symlink():
            out[path.relative_to(folder).as_posix()] = path.read_bytes()
    return out


def _validated(data: bytes, name: str) -> list[Problem]:
    """The problems of the archive ``data`` as ``dmservo validate`` finds them."""
    from .system import validate

    with tempfile.TemporaryDirectory(prefix="dmservo_swap_") as tmp:
        path = Path(tmp) / name
        path.write_bytes(data)
        problems = validate(path)
    return [Problem(p.severity, p.where, p.message.replace(str(path), name), p.check) for p in problems]


def swap_component(system: Path | str, component: str, fmu: Path | str, output: Path | str) -> SwapReport:
    """Write ``output``: the SSP ``system`` (an ``.ssp`` archive or an unpacked folder) with its
    ``component`` running ``fmu``.  :class:`SwapRefused` (nothing written) for what cannot be
    connected, or when the result does not validate."""
    system, fmu, output = Path(system), Path(fmu), Path(output)
    what = f"swap of {fmu.name} into {system.name} as {component!r}"
    for given, role in ((system, "the system"), (fmu, "the FMU")):
        if output.exists() and given.exists() and _same_file(output, given):
            raise SwapRefused(what, [f"output {output}: is {role} the swap reads; give another file name"])
    if system.is_dir() and Path(os.path.realpath(output)).is_relative_to(os.path.realpath(system)):
        raise SwapRefused(what, [f"output {output}: is inside the system folder the swap reads; give another "
                                 "file name"])
    if system.suffix.lower() == ".ssd":
        raise SwapRefused(what, [f"{system}: give the .ssp archive or its unpacked folder, not the .ssd alone "
                                 "(the swap copies the FMUs beside it)"])
    destination = AtomicOutput(output, "swapped SSP")  # the destination, checked before any work
    try:
        check_archive(fmu)
        info = read_model_info(fmu)
    except ValueError as exc:
        raise SwapRefused(what, [str(exc)]) from None
    with unpacked_ssp(system) as ssd:
        structure, problems = read_system_structure(ssd)
        if structure is None:
            raise SystemStructureError(str(system), problems)
        ssd_name = ssd.name
        files = _files(ssd.parent)
        plan = plan_swap(structure, component, info)
        if plan.refused:
            raise SwapRefused(what, plan.refused)
        old = structure.component(component).source
        shared = any(c.source == old for c in structure.components if c.name != component)
        new_source = f"resources/{fmu.name}"
        if new_source in files and (shared or new_source != PurePosixPath(old).as_posix()):
            new_source = f"resources/{component}_{fmu.name}"
        if not shared:
            files.pop(old, None)
        files[new_source] = fmu.read_bytes()
        _apply(files, ssd_name, structure, component, plan, info, new_source)
    data = archive_bytes(files)
    found = _validated(data, output.name)
    errors = errors_of(found)
    if errors:
        raise SwapRefused(what, [f"the result does not validate: {p}" + (
            f" ({_INITIAL_HINT[1]})" if _INITIAL_HINT[0] in p.message else "") for p in errors])
    try:
        with destination.open("wb") as f:
            f.write(data)
        destination.commit()
    except BaseException:
        destination.discard()
        raise
    return SwapReport(system, component, old, new_source, info.model_identifier, plan, found, output)
