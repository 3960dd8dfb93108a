"""An SSP system end to end: open (extract, parse, check), resolve the settings, run.

:func:`simulate` is what ``dmservo simulate`` calls; :func:`system_problems` is what
``dmservo validate`` calls for an SSP.  Nothing is stepped unless the whole system checked
clean: every error found is raised at once in a
:class:`~dmservo_orchestrator.errors.SystemStructureError`.
"""
from __future__ import annotations

import contextlib
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator, Mapping, Sequence

from .algorithms import GAUSS_SEIDEL, Link, to_ns, whole_multiple
from .archive import unpacked_ssp
from .checks import check_system, load_model_infos
from .fmu import FmuComponent
from .modeldescription import ModelInfo, Value, model_description_bytes, read_model_info
from .errors import Problem, SystemStructureError, errors_of
from .master import Master, SimulationResult
from .observers import Observer, ParquetWriter, result_writer
from .parameters import ResolvedValue, resolve_parameters
from .structure import SystemStructure, read_system_structure

LOG = logging.getLogger("dmservo_orchestrator")


@dataclass
class LoadedSystem:
    source: Path
    structure: SystemStructure
    infos: dict[str, ModelInfo | None]
    fmu_paths: dict[str, Path]
    problems: list[Problem]


@contextlib.contextmanager
def open_system(path: Path | str) -> Iterator[LoadedSystem]:
    """Extract (if an archive), parse and check the system; its files exist inside the block.

    Raises SystemStructureError only when the SSD cannot be read at all; other problems are in
    ``problems`` for the caller to judge."""
    path = Path(path)
    with unpacked_ssp(path) as ssd:
        structure, problems = read_system_structure(ssd)
        if structure is None:
            raise SystemStructureError(str(path), problems)
        infos, paths, found = load_model_infos(structure)
        problems += found
        problems += check_system(structure, infos)
        yield LoadedSystem(path, structure, infos, paths, problems)


def system_problems(path: Path | str, overrides: Iterable[str] = (), validate_fmus: bool = True) -> list[Problem]:
    """Every problem of the SSP (archive, SSD/SSV schemas, structure, parameters, FMUs)."""
    from .errors import ArchiveError, error

    try:
        with open_system(path) as system:
            problems = list(system.problems)
            problems += resolve_parameters(system.structure, system.infos, overrides)[1]
            if validate_fmus:
                for name, fmu in system.fmu_paths.items():
                    if system.infos.get(name) is not None:  # else its archive or description is reported
                        problems += _fmpy_problems(fmu, f"component {name!r} ({fmu.name})")
            return problems
    except SystemStructureError as exc:
        return exc.problems
    except ArchiveError as exc:  # its message starts with the archive's path
        return [error("", str(exc))]


def experiment_settings(structure: SystemStructure, start_time: float | None, stop_time: float | None,
                        step_size: float | None) -> tuple[float, float, float]:
    """(start, stop, step) in s: the argument, else the SSD's DefaultExperiment and OSP annotation."""
    exp = structure.experiment
    start = start_time if start_time is not None else (exp.start_time if exp.start_time is not None else 0.0)
    stop = stop_time if stop_time is not None else exp.stop_time
    step = step_size if step_size is not None else exp.step_size
    if stop is None:
        raise ValueError(f"{structure.ssd_path.name} has no DefaultExperiment stopTime: give a stop time")
    if step is None:
        raise ValueError(f"{structure.ssd_path.name} has no osp:FixedStepAlgorithm baseStepSize: give a step size")
    return start, stop, step


def simulate(
    path: Path | str,
    *,
    start_time: float | None = None,
    stop_time: float | None = None,
    step_size: float | None = None,
    algorithm: str = GAUSS_SEIDEL,
    parameters: Iterable[str] | Mapping[str, Value] = (),
    output_interval: float | None = None,
    output_file: Path | str | None = None,
    keep_in_memory: bool = True,
    observers: Sequence[Observer] = (),
    order: Sequence[str] | None = None,
    decimation: Mapping[str, int] | None = None,
    record: Sequence[str] | None = None,
    timing: bool = False,
) -> SimulationResult:
    """Run the SSP (``.ssp`` archive, folder, or ``.ssd`` file) at ``path``.

    Times in s.  ``parameters``: ``"C.V=X"`` strings or ``{"C.V": value}``; they beat the SSP's
    parameter bindings, which beat the FMUs' start values.  ``record``: ``"C.V"`` names, by
    default every output connector of the SSD.  ``decimation`` beats the components'
    ``osp:StepSizeHint``.  The result file at ``output_file`` (CSV; Parquet for a name ending
    in ``.parquet`` or ``.pq``, with the run's settings in its metadata) appears only if the run
    succeeds.
    ``timing``: also time each component's FMI calls of the steps (``result.timing.calls``).
    """
    writer = result_writer(output_file, {"the system": path}) if output_file is not None else None  # checked first
    with open_system(path) as system:
        structure = system.structure
        resolved, found = resolve_parameters(structure, system.infos, parameters)
        problems = system.problems + found
        if errors_of(problems):
            raise SystemStructureError(str(path), problems)
        for p in problems:
            LOG.warning("%s", p)
        start, stop, step = experiment_settings(structure, start_time, stop_time, step_size)
        step_ns = to_ns(step, "step size")
        factors = {}
        for comp in structure.components:
            if comp.step_size_hint is not None:
                factors[comp.name] = whole_multiple(to_ns(comp.step_size_hint, f"{comp.name} StepSizeHint"), step_ns,
                                                    f"StepSizeHint of {comp.name}", "the step size")
        factors.update(decimation or {})
        links = [Link(c.start_element, c.start_connector, c.end_element, c.end_connector) for c in structure.connections]
        if record is None:
            record = [f"{c.name}.{k.name}" for c in structure.components for k in c.connectors.values() if k.kind == "output"]
        components = [FmuComponent(c.name, system.fmu_paths[c.name], system.infos[c.name]) for c in structure.components]
        all_observers = list(observers)
        if writer is not None:
            all_observers.append(writer)
            if isinstance(writer, ParquetWriter):
                writer.metadata.update(run_metadata(path, algorithm, start, stop, step, output_interval, resolved))
        master = Master(
            components, links, start_time=start, stop_time=stop, step_size=step, algorithm=algorithm, order=order,
            decimation=factors, output_interval=output_interval, record=record,
            parameters={c: {v: r.value for v, r in values.items()} for c, values in resolved.items() if values},
            observers=all_observers, keep_in_memory=keep_in_memory, timing=timing,
        )
        result = master.run()
        result.parameters = resolved
        return result


def file_digest(path: Path | str) -> str:
    """SHA-256 (hex) of the file at ``path``; of its ``SystemStructure.ssd`` for an unpacked SSP folder."""
    import hashlib

    path = Path(path)
    if path.is_dir():
        path = path / "SystemStructure.ssd"
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def run_metadata(path: Path | str, algorithm: str, start: float, stop: float, step: float,
                 output_interval: float | None, resolved: Mapping[str, Mapping[str, ResolvedValue]]) -> dict:
    """What a Parquet result records of its run: the source and its digest, the settings and
    every parameter value set, with its origin (``{"C.V": {"value": X, "origin": "..."}}``)."""
    return {
        "source": str(path), "source_sha256": file_digest(path), "algorithm": algorithm,
        "start_time": start, "stop_time": stop, "step_size": step, "output_interval": output_interval,
        "parameters": {f"{c}.{v}": {"value": r.value, "origin": r.origin} for c, vals in resolved.items()
                       for v, r in vals.items()},
    }


def parameter_report(resolved: Mapping[str, Mapping[str, ResolvedValue]]) -> list[str]:
    """One line per value set, with its origin (for ``dmservo simulate --verbose``)."""
    return [f"{c}.{v} = {r.value!r}  ({r.origin})" for c, vals in resolved.items() for v, r in vals.items()]


def _fmpy_problems(path: Path, where: str) -> list[Problem]:
    """fmpy's validation of an FMU (schema, structure, InitialUnknowns, ...) as problems.  Called
    only after :func:`~dmservo_orchestrator.archive.check_archive` and the bounded read of the
    description passed: fmpy opens the archive and parses the description unchecked."""
    from fmpy.validation import validate_fmu

    from .errors import error

    try:
        messages = validate_fmu(str(path))
    except Exception as exc:  # noqa: BLE001 - fmpy raises bare Exceptions for unreadable archives
        return [error(where, f"cannot be validated: {exc}")]
    return [error(where, m.strip()) for m in messages]


def fmu_problems(path: Path | str) -> list[Problem]:
    """Every problem of an FMU: what a run's extraction would refuse
    (:func:`~dmservo_orchestrator.archive.check_archive`), an unreadable or too large model
    description, then fmpy's validation."""
    from .archive import check_archive
    from .errors import error

    path = Path(path)
    if not path.is_file():
        return [error(str(path), "no such file")]
    try:
        check_archive(path)
        model_description_bytes(path)
    except ValueError as exc:  # its message starts with the archive's path
        return [error("", str(exc))]
    problems = _fmpy_problems(path, path.name)
    if not problems:
        try:
            read_model_info(path)
        except ValueError as exc:
            problems.append(error(path.name, str(exc)))
    return problems


def path_problems(path: Path | str) -> list[Problem]:
    """Every problem of an FMU (``.fmu``) or an SSP (``.ssp``, folder, ``.ssd``)."""
    return fmu_problems(path) if str(path).lower().endswith(".fmu") else system_problems(path)


def simulate_fmu(
    path: Path | str,
    *,
    start_time: float | None = None,
    stop_time: float | None = None,
    step_size: float | None = None,
    parameters: Iterable[str] | Mapping[str, Value] = (),
    input_file: Path | str | None = None,
    output_interval: float | None = None,
    output_file: Path | str | None = None,
    keep_in_memory: bool = True,
    observers: Sequence[Observer] = (),
    record: Sequence[str] | None = None,
) -> SimulationResult:
    """Run one co-simulation FMU on its own, as fmpy's ``simulate_fmu`` does (times in s).

    ``parameters``: ``"V=X"`` strings or ``{"V": value}`` by the FMU's variable names: parameters,
    and inputs held constant.  ``input_file``: a CSV table (time, then FMU inputs by name) whose
    values the inputs take at each communication point (:mod:`~dmservo_orchestrator.inputs`);
    it beats a constant given for the same input.  Start, stop and step default to the FMU's
    ``DefaultExperiment``.  Columns are the bare variable names (``time``, ``theta_m``, ...), as in
    fmpy's results and the FMI cross-check's ``_ref.csv``; ``record`` names them the same way,
    default every output."""
    from fmpy import read_model_description

    from .archive import check_archive
    from .inputs import SignalSource, read_signals

    writer = (result_writer(output_file, {"the FMU": path, "the input file": input_file})
              if output_file is not None else None)  # the destination, checked first
    path = Path(path)
    problems = fmu_problems(path)
    if errors_of(problems):
        raise SystemStructureError(str(path), problems)
    check_archive(path)
    info = read_model_info(path)
    exp = read_model_description(str(path), validate=False).defaultExperiment
    exp_start = float(exp.startTime) if exp is not None and exp.startTime is not None else None
    exp_stop = float(exp.stopTime) if exp is not None and exp.stopTime is not None else None
    exp_step = float(exp.stepSize) if exp is not None and exp.stepSize is not None else None
    start = start_time if start_time is not None else (exp_start if exp_start is not None else 0.0)
    stop = stop_time if stop_time is not None else exp_stop
    step = step_size if step_size is not None else exp_step
    if stop is None:
        raise ValueError(f"{path.name} has no DefaultExperiment stopTime: give a stop time")
    if step is None:
        raise ValueError(f"{path.name} has no DefaultExperiment stepSize: give a step size")

    values: dict[str, Value] = {}
    items = parameters.items() if isinstance(parameters, Mapping) else (_split_assignment(p) for p in parameters)
    for name, value in items:
        values[name] = value
    inputs = {n: v for n, v in info.variables.items() if v.causality == "input"}
    model = info.model_identifier
    components, links = [FmuComponent(model, path, info)], []
    if input_file is not None:
        times, signals = read_signals(input_file, inputs)
        source = SignalSource("input", times, signals, inputs)
        components.insert(0, source)
        links = [Link("input", n, model, n) for n in signals]
        for n in signals:
            values.pop(n, None)
    if record is None:
        record = [n for n, v in info.variables.items() if v.causality == "output"]
    unknown = [n for n in record if n not in info.variables]
    if unknown:
        raise ValueError(f"cannot record {', '.join(map(repr, unknown))}: {path.name} has no such variable")
    all_observers = list(observers)
    if writer is not None:
        all_observers.append(writer)
    master = Master(
        components, links, start_time=start, stop_time=stop, step_size=step, output_interval=output_interval,
        record=[f"{model}.{n}" for n in record], parameters={model: values} if values else None,
        observers=all_observers, keep_in_memory=keep_in_memory, column_names=list(record),
    )
    if isinstance(writer, ParquetWriter):
        writer.metadata.update({
            "source": str(path), "source_sha256": file_digest(path), "algorithm": master.algorithm,
            "start_time": start, "stop_time": stop, "step_size": step, "output_interval": output_interval,
            "parameters": {n: {"value": v, "origin": "command line"} for n, v in master.parameters.get(model, {}).items()},
            "input_file": None if input_file is None else str(input_file)})
    result = master.run()
    result.parameters = {model: {n: ResolvedValue(v, "command line") for n, v in master.parameters.get(model, {}).items()}}
    return result


def _split_assignment(text: str) -> tuple[str, str]:
    name, eq, value = str(text).partition("=")
    if not eq or not name.strip():
        raise ValueError(f"parameter {text!r}: expected VARIABLE=VALUE")
    return name.strip(), value  # as typed: the grammar (literals.py) refuses blanks
