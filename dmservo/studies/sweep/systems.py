"""The systems of a study and what one sample is, in the client: each ``--system`` resolved to
an SSP's bytes, every problem a study would meet found before anything runs (:func:`preflight`),
the scenario values that choose a system's metrics, and a run's statuses and recorded signals.

What the sweep takes from the rest of the project (the systems of the catalogue, how to build
them, the metrics of each scenario) is imported here once; the other modules of the package
import it from this one.
"""
from __future__ import annotations

import hashlib
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

from dmservo.build import ensure_built
from dmservo.studies.metrics import saturated_from_command, scenario_metric_names, scenario_metrics  # noqa: F401 - for worker.py
from dmservo.studies.sweep.spec import StudySpec, StudySpecError
from ssp.catalogue import SYSTEMS

OK, FAILED, DIVERGED = "ok", "failed", "diverged"
#: a run that an FMU ended before the stop time (Discard with fmi2Terminated, FMI 2.0): a legal end,
#: not a failure, but its metrics cover a shorter run than the others'
ENDED = "ended"
STATUSES = (OK, FAILED, DIVERGED, ENDED)
#: what each run records (the metrics need no more)
RECORD = ("scenario.theta_ref", "scenario.T_d", "controller.u", "plant.theta_m")
#: the status of a run interrupted in its worker: no result, never stored (resuming runs it)
INTERRUPTED = "interrupted"


@dataclass(frozen=True)
class SystemFile:
    """A system of the study: its name (the SSP's stem), path, bytes and their SHA-256."""

    name: str
    path: Path
    data: bytes = field(repr=False)
    digest: str = ""


def resolve_systems(names: Sequence[str], build_dir: Path | str = "build") -> list[SystemFile]:
    """Each ``--system``: a name of ``ssp/`` (its packed SSP in BUILD_DIR/ssp, built if missing) or
    a path to an ``.ssp`` archive."""
    build_dir = Path(build_dir)
    out, problems = [], []
    paths = {}
    for name in names:
        p = Path(name)
        if p.suffix.lower() == ".ssp" or os.sep in name or "/" in name:
            paths[name] = p
        elif name in SYSTEMS:
            paths[name] = build_dir / "ssp" / f"{name}.ssp"
        else:
            problems.append(f"--system {name}: not one of the project's systems ({', '.join(SYSTEMS)}) "
                            "nor a path to an .ssp archive")
    if problems:
        raise StudySpecError(problems)
    if any(n in SYSTEMS and not paths[n].exists() for n in paths):
        ensure_built(build_dir, lambda msg: print(msg, file=sys.stderr, flush=True))
    stems = {}
    for name, path in paths.items():
        if not path.is_file():
            problems.append(f"--system {name}: {path}: no such file")
            continue
        if path.stem in stems:
            problems.append(f"--system {name}: another system is also named {path.stem!r} ({stems[path.stem]})")
            continue
        stems[path.stem] = name
        data = path.read_bytes()
        out.append(SystemFile(path.stem, path, data, hashlib.sha256(data).hexdigest()))
    if problems:
        raise StudySpecError(problems)
    return out


#: the component whose parameters say what a system's scenario is (its ``reference``: 0 step,
#: 1 sum of sines); the recorded signals name it too (RECORD)
SCENARIO = "scenario"


def metric_names(references: Sequence[int]) -> list[str]:
    """The metric columns of a system whose runs have these scenario reference kinds."""
    out: list[str] = []
    for kind in references:
        out += [m for m in scenario_metric_names(kind) if m not in out]
    return out


def scenario_kinds(spec: StudySpec, base: dict[str, Any]) -> list[int]:
    """The reference kinds the runs of a system with scenario values ``base`` will have: its own,
    or every value the study gives ``scenario.reference``."""
    name = f"{SCENARIO}.reference"
    for v in spec.vary:
        if v.name == name:
            return sorted(set(v.distribution.args), key=repr)
    for g in spec.grid:
        if g.name == name:
            return sorted(set(g.values), key=repr)
    return [base["reference"]]


def scenario_values(loaded) -> dict[str, Any]:
    """The parameters of the ``scenario`` component of an open system (``open_system``): the
    SSP's parameter set, else the FMU's start values.  ValueError when there is no such component
    with a ``reference`` parameter (0 step, 1 sum of sines): then no metrics can be chosen."""
    from orchestrator.parameters import resolve_parameters

    info = loaded.infos.get(SCENARIO)
    if info is None or "reference" not in info.variables:
        raise ValueError(f"no component {SCENARIO!r} with a parameter 'reference' (0 step, 1 sum of sines): "
                         "the sweep cannot tell which metrics apply")
    base = {n: v.start for n, v in info.variables.items() if v.causality == "parameter"}
    resolved, _ = resolve_parameters(loaded.structure, loaded.infos, {})
    base.update({n: r.value for n, r in resolved.get(SCENARIO, {}).items()})
    return base


def nominal_values(loaded, names: Sequence[str]) -> dict[str, float]:
    """The values of the Real parameters ``names`` (``component.variable``) that an open system
    (``open_system``) runs with when nothing overrides them: its SSP's parameter set, else the
    FMU's start value; what a scale multiplies.  ValueError naming every name that is unknown,
    not a settable Real, or 0 (a scale would leave it at 0)."""
    from orchestrator.errors import errors_of
    from orchestrator.parameters import resolve_parameters

    resolved, _ = resolve_parameters(loaded.structure, loaded.infos, {})
    out, problems = {}, []
    for name in names:
        comp, _, var = name.partition(".")
        found = errors_of(resolve_parameters(None, loaded.infos, {name: 1.0})[1])
        info = loaded.infos.get(comp)
        vinfo = info.variables.get(var) if info is not None else None
        if vinfo is not None and vinfo.type != "Real":
            problems.append(f"{name} is {vinfo.type}: a scale multiplies Reals")
        elif found:
            problems += [p.message for p in found]
        else:
            r = resolved.get(comp, {}).get(var)
            value = r.value if r is not None else vinfo.start
            if not value:
                problems.append(f"{name} is {value!r} in this system, so a scale would leave it there")
            else:
                out[name] = float(value)
    if problems:
        raise ValueError("; ".join(problems))
    return out


def scaled_nominals(spec: StudySpec, systems: Sequence[SystemFile]) -> dict[str, dict[str, float]]:
    """:func:`nominal_values` of ``spec.scaled`` per system (empty dicts when nothing is scaled)."""
    from orchestrator.system import open_system

    if not spec.scaled:
        return {s.name: {} for s in systems}
    out = {}
    for system in systems:
        with open_system(system.path) as loaded:
            out[system.name] = nominal_values(loaded, spec.scaled)
    return out


def preflight(spec: StudySpec, systems: Sequence[SystemFile]) -> dict[str, dict[str, Any]]:
    """Every problem a study would meet in every sample, before anything runs: unknown or
    unsettable parameters, values of the wrong type or range, a time grid that does not fit, a
    system whose scenario cannot be told.  Returns each system's scenario values (its
    ``scenario`` component's parameters: the SSP's parameter set, else the FMU's start values),
    which choose its metrics (:func:`dmservo.studies.metrics.scenario_metrics`)."""
    from orchestrator.algorithms import TimeGrid
    from orchestrator.errors import SystemStructureError, errors_of
    from orchestrator.parameters import resolve_parameters
    from orchestrator.system import experiment_settings, open_system, run_problems

    problems = []
    scenarios: dict[str, dict[str, Any]] = {}
    items = [("--vary", v.name, v.distribution.text(), list(v.distribution.args) if v.distribution.kind == "choice"
              else [float(v.distribution.args[0])]) for v in spec.vary if not v.targets]
    items += [("--grid", g.name, ",".join(map(str, g.values)), list(g.values)) for g in spec.grid]
    for system in systems:
        try:
            with open_system(system.path) as loaded:
                errs = errors_of(run_problems(loaded, (), spec.algorithm)[1])
                if errs:
                    problems.append(f"--system {system.name}: {system.path}: " + "; ".join(str(p) for p in errs))
                    continue
                bad_value = False
                for where, name, text, values in items:
                    comp, _, var = name.partition(".")
                    info = loaded.infos.get(comp)
                    vinfo = info.variables.get(var) if info is not None else None
                    if vinfo is not None and where == "--vary" and not text.startswith("choice") and vinfo.type != "Real":
                        problems.append(f"{where} {name}={text}: system {system.name}: {name} is {vinfo.type}, and "
                                        f"{text.partition(':')[0]} draws real numbers; use choice:... or --grid")
                        bad_value = True
                        continue
                    for value in values:
                        found = errors_of(resolve_parameters(None, loaded.infos, {name: value})[1])
                        if found:
                            problems.append(f"{where} {name}={text}: system {system.name}: " + "; ".join(p.message for p in found))
                            bad_value = True
                            break
                for v in spec.vary:
                    if not v.targets:
                        continue
                    where = f"--vary {','.join(v.targets)}={v.text()}: system {system.name}"
                    try:
                        nominal = nominal_values(loaded, v.targets)
                    except ValueError as exc:
                        problems.append(f"{where}: {exc}")
                        bad_value = True
                        continue
                    low = min(v.distribution.args) if v.distribution.kind == "choice" else v.distribution.args[0]
                    found = errors_of(resolve_parameters(None, loaded.infos, {t: nominal[t] * low for t in v.targets})[1])
                    if found:
                        problems.append(f"{where}: " + "; ".join(p.message for p in found))
                        bad_value = True
                try:
                    start, stop, step = experiment_settings(loaded.structure, None, spec.stop_time, spec.step_size)
                    TimeGrid.from_seconds(start, stop, step)
                except ValueError as exc:
                    problems.append(f"--stop-time/--step-size: system {system.name}: {exc}")
                try:
                    base = scenario_values(loaded)
                except ValueError as exc:
                    problems.append(f"--system {system.name}: {exc}")
                    continue
                scenarios[system.name] = base
                if bad_value:
                    continue
                for kind in scenario_kinds(spec, base):
                    try:
                        scenario_metric_names(kind)
                    except ValueError as exc:
                        problems.append(f"--system {system.name}: {exc}")
        except SystemStructureError as exc:
            problems.append(f"--system {system.name}: {exc}")
        except ValueError as exc:  # ArchiveError
            problems.append(f"--system {system.name}: {exc}")
    if problems:
        raise StudySpecError(problems)
    return scenarios

