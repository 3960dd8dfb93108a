"""An SSP system end to end: open (extract, parse, check), resolve the settings, run.

:func:`simulate` is what ``dmservo simulate`` calls, :func:`simulate_fmu` for one FMU alone;
:func:`validate` is what ``dmservo validate`` calls.  Both judge the same problems
(:func:`system_problems`, :func:`fmu_problems`, by the one table of ``validation.py``): nothing
is stepped unless the run has no error (or, with ``accept_flawed_fmu``, only errors of checks
that do not affect the run), and every error found is raised at once in a
:class:`~orchestrator.errors.SystemStructureError`.
"""
from __future__ import annotations

import contextlib
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator, Mapping, Sequence

from .algorithms import GAUSS_SEIDEL, AlgebraicLoopError, Link, coupling, nearest_stop_times, to_ns, whole_multiple
from .archive import unpacked_ssp
from .checks import check_system, load_model_infos
from .errors import ArchiveError, Problem, SystemStructureError, error, errors_of, warning
from .fmu import FmuComponent
from .master import Master, SimulationResult
from .modeldescription import ModelInfo, Value, model_description_bytes, read_model_info
from .observers import Observer, ParquetWriter, result_writer
from .parameters import COMMAND_LINE, ResolvedValue, resolve_parameters
from .structure import SystemStructure, read_system_structure
from .validation import fmi_problems, refuse_or_warn

LOG = logging.getLogger("orchestrator")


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


def run_problems(system: LoadedSystem, overrides: Iterable[str] | Mapping[str, Value] = (),
                 algorithm: str = GAUSS_SEIDEL) -> tuple[dict[str, dict[str, ResolvedValue]], list[Problem]]:
    """(the values to set, every problem) of the open ``system`` run with ``overrides`` by
    ``algorithm``: the archive, the SSD and SSVs, the structure against the FMUs, the parameter
    values, fmpy's validation of each FMU and, for Gauss-Seidel, algebraic loops.  What
    :func:`simulate` refuses (its errors) and :func:`validate` reports, computed once."""
    resolved, problems = resolve_parameters(system.structure, system.infos, overrides)
    problems = list(system.problems) + problems
    sources = {c.name: c.source for c in system.structure.components}
    for name, fmu in system.fmu_paths.items():
        if system.infos.get(name) is not None:  # else its archive or description is reported
            problems += fmi_problems(fmu, f"component {name!r} ({sources[name]})")
    if not errors_of(problems):  # a structure with errors has no order to judge
        problems += _order_problems(system, algorithm)
    return resolved, problems


def _order_problems(system: LoadedSystem, algorithm: str) -> list[Problem]:
    """An algebraic loop, as the master would find it (``coupling``)."""
    from types import SimpleNamespace

    components = [SimpleNamespace(name=c.name, variables=system.infos[c.name].variables)
                  for c in system.structure.components]
    links = [Link(c.start_element, c.start_connector, c.end_element, c.end_connector)
             for c in system.structure.connections]
    try:
        coupling(components, links, algorithm)
    except AlgebraicLoopError as exc:
        return [error(system.structure.ssd_path.name, str(exc), "gauss-seidel.algebraic-loop")]
    return []


def system_problems(path: Path | str, overrides: Iterable[str] | Mapping[str, Value] = (),
                    algorithm: str = GAUSS_SEIDEL) -> list[Problem]:
    """Every problem of the SSP (:func:`run_problems`); an unreadable SSD or archive is one."""
    try:
        with open_system(path) as system:
            return run_problems(system, overrides, algorithm)[1]
    except SystemStructureError as exc:
        return exc.problems
    except ArchiveError as exc:  # its message starts with the archive's path
        return [error("", str(exc), "archive")]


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
    accept_flawed_fmu: bool = False,
    loop: str | None = None,
) -> SimulationResult:
    """Run the SSP (``.ssp`` archive, folder, or ``.ssd`` file) at ``path``.

    Times in s.  ``parameters``: ``"C.V=X"`` strings or ``{"C.V": value}``; they beat the SSP's
    parameter bindings, which beat the FMUs' start values.  ``record``: ``"C.V"`` names, by
    default every output connector of the SSD.  ``decimation`` beats the components'
    ``osp:StepSizeHint``.  The result file at ``output_file`` (CSV; Parquet for a name ending
    in ``.parquet`` or ``.pq``, with the run's settings in its metadata) appears only if the run
    succeeds.
    ``timing``: also time each component's FMI calls of the steps (``result.timing.calls``).
    ``accept_flawed_fmu``: run despite errors of checks that do not affect the run (logged as
    warnings).  A component that ends the simulation early (Discard with fmi2Terminated) ends the
    run there: ``result.end`` says when and why, every row up to it is written.  ``loop``: which
    loop takes the steps (``Master``'s: by default the compiled one, ``result.loop`` says which).
    """
    writer = result_writer(output_file, {"the system": path}) if output_file is not None else None  # checked first
    with open_system(path) as system:
        structure = system.structure
        resolved, problems = run_problems(system, parameters, algorithm)
        refuse_or_warn(str(path), problems, accept_flawed_fmu, LOG)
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
            observers=all_observers, keep_in_memory=keep_in_memory, timing=timing, loop=loop,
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


def fmu_problems(path: Path | str, parameters: Iterable[str] | Mapping[str, Value] = ()) -> list[Problem]:
    """Every problem of an FMU run alone with ``parameters`` (``"V=X"`` or ``{"V": X}``): what a
    run's extraction would refuse (:func:`~orchestrator.archive.check_archive`), an
    unreadable or too large model description, fmpy's validation, the values to set."""
    from .archive import check_archive

    path = Path(path)
    if not path.is_file():
        return [error(str(path), "no such file", "archive")]
    try:
        check_archive(path)
        model_description_bytes(path)
    except ValueError as exc:  # its message starts with the archive's path
        return [error("", str(exc), "archive")]
    problems = fmi_problems(path, path.name)
    try:
        info = read_model_info(path)
    except ValueError as exc:
        problems.append(error(path.name, str(exc), "description"))
        return problems
    try:
        problems += _fmu_values(info, parameters)[1]
    except ValueError as exc:
        problems.append(error(COMMAND_LINE, str(exc), "parameters"))
    return problems


def _fmu_values(info: ModelInfo, parameters: Iterable[str] | Mapping[str, Value]
                ) -> tuple[dict[str, ResolvedValue], list[Problem]]:
    """The values to set of a single FMU (``"V=X"`` or ``{"V": X}``), checked as an SSP's are."""
    items = parameters.items() if isinstance(parameters, Mapping) else (_split_assignment(p) for p in parameters)
    model = info.model_identifier
    resolved, problems = resolve_parameters(None, {model: info}, {f"{model}.{n}": v for n, v in items})
    return resolved[model], problems


def path_problems(path: Path | str, parameters: Iterable[str] | Mapping[str, Value] = (),
                  algorithm: str = GAUSS_SEIDEL) -> list[Problem]:
    """Every problem of an FMU (``.fmu``) or an SSP (``.ssp``, folder, ``.ssd``) for a run with
    ``parameters`` by ``algorithm`` (:func:`fmu_problems`, :func:`system_problems`)."""
    if str(path).lower().endswith(".fmu"):
        return fmu_problems(path, parameters)
    return system_problems(path, parameters, algorithm)


#: the one validation function: what ``dmservo validate`` prints and ``dmservo simulate`` refuses
validate = path_problems


def default_step_size(start: float, stop: float) -> float:
    """fmpy's ``simulate_fmu`` step for an FMU whose DefaultExperiment gives none (s): 500 to 1000
    steps of a round size (``fmpy.util.auto_interval``)."""
    from fmpy.util import auto_interval

    return float(auto_interval(stop - start)) if stop > start else 1.0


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
    accept_flawed_fmu: bool = False,
    loop: str | None = None,
    timing: bool = False,
) -> SimulationResult:
    """Run one co-simulation FMU on its own, as fmpy's ``simulate_fmu`` does (times in s).

    ``parameters``: ``"V=X"`` strings or ``{"V": value}`` by the FMU's variable names: what FMI 2.0
    lets a master set before initialization (parameters, inputs held constant, variables with
    ``initial="exact"`` or ``"approx"``).  ``input_file``: a CSV table (time, then FMU inputs by
    name) whose values the inputs take at each communication point
    (:mod:`~orchestrator.inputs`); it beats a constant given for the same input.  As
    fmpy: start, stop and step default to the FMU's ``DefaultExperiment``, else 0, start + 1 s
    and fmpy's step (:func:`default_step_size`); an FMU that can take a variable step
    (``canHandleVariableCommunicationStepSize``) also steps to each input change time (a row there
    too) and takes a shorter last step to a stop time between points; one that cannot is told of
    a change between points at the next point (a warning says so), and a stop time between
    points is refused with the nearest valid ones.  Columns are the bare variable names
    (``time``, ``theta_m``, ...), as in fmpy's results and the FMI cross-check's ``_ref.csv``;
    ``record`` names them the same way, default every output.  ``accept_flawed_fmu``: run
    despite errors of checks that do not affect the run (logged as warnings).  ``loop`` and
    ``timing`` as for :func:`simulate` (an input file is stepped by the Python loop)."""
    from .inputs import SignalSource, input_change_times, read_signals

    writer = (result_writer(output_file, {"the FMU": path, "the input file": input_file})
              if output_file is not None else None)  # the destination, checked first
    path = Path(path)
    refuse_or_warn(str(path), fmu_problems(path, parameters), accept_flawed_fmu, LOG)
    info = read_model_info(path)
    exp_start, exp_stop, exp_step = info.default_experiment
    start = start_time if start_time is not None else (exp_start if exp_start is not None else 0.0)
    stop = stop_time if stop_time is not None else (exp_stop if exp_stop is not None else start + 1.0)
    step = step_size if step_size is not None else (exp_step if exp_step is not None else default_step_size(start, stop))
    model = info.model_identifier
    variable_step = info.can_handle_variable_step
    start_ns, stop_ns, step_ns = to_ns(start, "start time"), to_ns(stop, "stop time"), to_ns(step, "step size")
    if not variable_step and step_ns > 0 and stop_ns > start_ns and (stop_ns - start_ns) % step_ns:
        below, above = nearest_stop_times(start_ns, stop_ns, step_ns)
        raise ValueError(f"stop time - start time = {(stop_ns - start_ns) / 1e9!r} s is not a whole number of steps "
                         f"of {step!r} s, and {model} cannot take a shorter last step (its "
                         f"canHandleVariableCommunicationStepSize is false): the nearest valid stop times are "
                         f"{below!r} s and {above!r} s")

    values = {n: r.value for n, r in _fmu_values(info, parameters)[0].items()}
    inputs = {n: v for n, v in info.variables.items() if v.causality == "input"}
    components, links, breaks = [FmuComponent(model, path, info)], [], []
    if input_file is not None:
        times, signals = read_signals(input_file, inputs)
        source = SignalSource("input", times, signals, inputs)
        components.insert(0, source)
        links = [Link("input", n, model, n) for n in signals]
        for n in signals:
            values.pop(n, None)
        changes = input_change_times(times, signals, inputs)
        if variable_step:
            breaks = changes
        else:
            for t in changes:
                ns = round(t * 1e9)
                if start_ns < ns < stop_ns and (ns - start_ns) % step_ns:
                    after = start_ns + ((ns - start_ns) // step_ns + 1) * step_ns
                    LOG.warning("%s", warning(
                        f"input file {input_file}", f"the inputs change at t = {t!r} s, between communication points, "
                        f"and {model} cannot take a variable step (canHandleVariableCommunicationStepSize is false): "
                        f"it gets the new value at t = {after / 1e9!r} s", "inputs.between-steps"))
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
        partial_last_step=variable_step, breaks=breaks, loop=loop, timing=timing,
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
