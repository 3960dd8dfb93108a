"""Checks of a system structure against its FMUs, before the first step; every problem at once.

Errors: a missing or unreadable FMU (also one the extraction of a run would refuse), an unknown
component, connector or variable, a connector
whose kind or type differs from the FMU variable's causality or type, a connection that does not
go from an output to an input, types or units that differ on a connection, an input driven
twice, a connection to the system's own connectors.  Warnings: unconnected inputs (their start
values are used), and things other masters handle differently (noted in the message).
"""
from __future__ import annotations

from pathlib import Path, PurePosixPath

from .archive import check_archive
from .errors import ArchiveError, Problem, error, warning
from .modeldescription import ModelInfo, VariableInfo, read_model_info
from .structure import ComponentSpec, ConnectionSpec, SystemStructure

_KIND_TO_CAUSALITY = {"input": "input", "output": "output", "parameter": "parameter",
                      "calculatedParameter": "calculatedParameter"}


def fmu_path(structure: SystemStructure, comp: ComponentSpec) -> tuple[Path | None, str | None]:
    """The FMU file of ``comp`` inside the SSP folder, or (None, why not)."""
    src = comp.source
    if src.startswith("file:") or "://" in src:
        return None, f"source {src!r}: only paths relative to the SSD are supported"
    rel = PurePosixPath(src)
    if rel.is_absolute() or ".." in rel.parts or "\\" in src:
        return None, f"source {src!r} must be a relative path inside the SSP"
    path = structure.folder / rel
    if not path.is_file():
        return None, f"FMU {src!r} is missing from the SSP"
    return path, None


def load_model_infos(structure: SystemStructure) -> tuple[dict[str, ModelInfo | None], dict[str, Path], list[Problem]]:
    """Each component's model description (None when unusable), FMU path, and the problems."""
    infos: dict[str, ModelInfo | None] = {}
    paths: dict[str, Path] = {}
    problems: list[Problem] = []
    for comp in structure.components:
        path, why = fmu_path(structure, comp)
        infos[comp.name] = None
        if path is None:
            problems.append(error(f"component {comp.name!r}", why, "ssd"))
            continue
        paths[comp.name] = path
        try:
            check_archive(path)  # what the extraction of a run would refuse, found before any run
            infos[comp.name] = read_model_info(path)
        except ValueError as exc:
            # the FMU's path is in a temporary extraction of the SSP: name it as the SSD does
            problems.append(error(f"component {comp.name!r}", str(exc).replace(str(path), comp.source),
                                  "archive" if isinstance(exc, ArchiveError) else "description"))
    return infos, paths, problems


def _effective(comp: ComponentSpec, info: ModelInfo | None, connector: str) -> tuple[str | None, str | None]:
    """(type, unit) of a connector: as declared, else the FMU variable's."""
    spec = comp.connectors[connector]
    var = info.variables.get(connector) if info is not None else None
    type_ = spec.type or (var.type if var is not None else None)
    unit = spec.unit or (var.unit if var is not None else None)
    return type_, unit


def check_system(structure: SystemStructure, infos: dict[str, ModelInfo | None]) -> list[Problem]:
    """Every problem of ``structure`` given the components' model descriptions."""
    problems: list[Problem] = []
    comps = {c.name: c for c in structure.components}
    ssd = structure.ssd_path.name

    for comp in structure.components:
        info = infos.get(comp.name)
        if info is None:
            continue
        for conn in comp.connectors.values():
            where = f"{ssd}:{conn.line} connector {comp.name}.{conn.name}"
            var: VariableInfo | None = info.variables.get(conn.name)
            if var is None:
                problems.append(error(where, f"unknown variable: the FMU {info.model_identifier} has no variable "
                                             f"{conn.name!r}", "connections"))
                continue
            expected = _KIND_TO_CAUSALITY.get(conn.kind)
            if expected is None:
                problems.append(error(where, f"connector kind {conn.kind!r} is not supported", "connections"))
            elif expected != var.causality:
                problems.append(error(where, f"causality mismatch: the connector is an {conn.kind}, "
                                             f"the FMU variable has causality {var.causality!r}", "connections"))
            if conn.type is not None and conn.type != var.type:
                problems.append(error(where, f"type mismatch: the connector is {conn.type}, the FMU variable is "
                                             f"{var.type}", "connections"))
            if conn.unit is not None and var.unit is not None and conn.unit != var.unit:
                problems.append(error(where, f"unit mismatch: the connector says {conn.unit!r}, the FMU variable "
                                             f"{var.unit!r}", "connections"))

    driven: dict[tuple[str, str], ConnectionSpec] = {}
    for c in structure.connections:
        where = f"{ssd}:{c.line} connection {c.start} -> {c.end}"
        if c.start_element is None or c.end_element is None:
            problems.append(error(where, "connections to the system's own connectors are not supported", "connections"))
            continue
        ok = True
        for role, elem, connector, kind in (("start", c.start_element, c.start_connector, "output"),
                                            ("end", c.end_element, c.end_connector, "input")):
            comp = comps.get(elem)
            if comp is None:
                problems.append(error(where, f"unknown component {elem!r}", "connections"))
                ok = False
                continue
            spec = comp.connectors.get(connector)
            if spec is None:
                problems.append(error(where, f"unknown connector {connector!r}: component {elem!r} declares "
                                             f"{', '.join(comp.connectors) or 'no connectors'}", "connections"))
                ok = False
                continue
            if spec.kind != kind:
                problems.append(error(where, f"causality mismatch: the {role} {elem}.{connector} is an {spec.kind}, "
                                             f"a connection goes from an output to an input", "connections"))
                ok = False
        if not ok:
            continue
        (t1, u1), (t2, u2) = (_effective(comps[c.start_element], infos.get(c.start_element), c.start_connector),
                              _effective(comps[c.end_element], infos.get(c.end_element), c.end_connector))
        if t1 and t2 and t1 != t2:
            problems.append(error(where, f"type mismatch: {c.start} is {t1}, {c.end} is {t2}", "connections"))
        if u1 and u2 and u1 != u2:
            problems.append(error(where, f"units differ: {c.start} is in {u1!r}, {c.end} in {u2!r}", "connections"))
        key = (c.end_element, c.end_connector)
        if key in driven:
            first = driven[key]
            problems.append(error(where, f"input {c.end} is driven twice: also by {first.start} (line {first.line})",
                                  "connections"))
        else:
            driven[key] = c

    for comp in structure.components:
        info = infos.get(comp.name)
        if info is None:
            continue
        for var in info.variables.values():
            if var.causality == "input" and (comp.name, var.name) not in driven:
                declared = var.name in comp.connectors
                extra = " (fmpy's SSP runner fails on an unconnected input connector)" if declared else ""
                problems.append(warning(f"component {comp.name!r}", f"input {var.name} is not connected: "
                                                                    f"its start value {var.start!r} is used{extra}",
                                                                    "connections.unconnected-input"))
    return problems
