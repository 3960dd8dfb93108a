"""FMI cross-check artefacts of the project's FMUs, made by running them.

For each FMU, ``dmservo build`` writes the files an exporting tool submits to the FMI Cross-Check
(rules 4.1, sections 9.1.4, 9.1.5 and appendix B of modelica/fmi-cross-check
FMI-CROSS-CHECK-RULES.md) into ``<out_dir>/cross-check/fmus/2.0/cs/linux64/dmservo/<version>/<Model>/``:

==========================  ==================================================================
``<Model>.fmu``             the FMU itself (a copy of ``<out_dir>/fmus/<Model>.fmu``)
``<Model>_in.csv``          the input signals (only for an FMU with inputs)
``<Model>_ref.csv``         the reference result: time and at most 10 outputs, StartTime to StopTime
``<Model>_ref.opt``         StartTime, StopTime, StepSize (the communication step), RelTol
``README.md``               what the case exercises and how the files were made
==========================  ==================================================================

CSV rules: comma separated, the header quoted, time first and non-decreasing, numbers as C
floating point literals (shortest round-trip repr), Booleans as 0/1, below 1 MB per file.

Inputs are written one row per communication step: the row at t_k holds the value the FMU is
given at t_k (and, for the plant, holds over [t_k, t_k+1)). The rules express a jump as two rows
at the same time, but importers that interpolate at a time they add up in floats read such pairs
wrongly: fmuCheck (``fmi2_update_input_interpolation``: the first row whose time is >= its
accumulated t, interpolated with the row before) takes the value *before* the jump whenever its t
falls one rounding below t_k, which happened at 16 of the plant's 200 steps, 0.94 rad off the
reference (``docs/other-tools.md``; OMSimulator and PyFMI did the same). With one row per step any
interpolating importer that steps at ``StepSize`` gets each value to within a rounding, and
fmusim and fmpy, at exact grid times, get it exactly. An importer stepping finer than
``StepSize`` would ramp the plant's command between rows: ``_ref.opt``'s ``StepSize`` is the
step the reference was made with, as the rules require. ``tests/interop/test_compliance.py`` replays the
files as fmpy does and as fmuCheck does.

The reference is computed with fmpy's ``simulate_fmu`` (co-simulation, ``output_interval =
StepSize``), what a cross-check importer does; ``tests/interop/test_compliance.py`` replays the files.

The plant's Model Exchange case (``<out_dir>/cross-check/fmus/2.0/me/linux64/dmservo/<version>/
DualMotorPlant/``, :func:`write_model_exchange`) has the same inputs **held**: two rows per step,
``(t_k, v_k)`` and ``(t_k+1, v_k)``, so that an importer that interpolates between rows gets the
held value at any time and a jump as two rows at one time. A Model Exchange importer integrates
between its own time points and needs that: fmusim (Reference-FMUs v0.0.39) applies an
interpolated input only where it checks for events, and with the one-row-per-step table its
CVODE failed at t = 9.3e-5 s (the command ramped from one step's value to the next). Its reference
is the co-simulation case's (the same model and inputs, the plant's own integrator at rtol 1e-8;
integrating it anew as Model Exchange would add about 10 s to every build), its ``RelTol`` the
solver tolerance at which a Model Exchange run meets it to about 1e-8 rad (``docs/other-tools.md``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from dmservo import __version__
from dmservo.fileio import write_atomic

TOOL = "dmservo"
#: relative path of a model's folder below the cross-check root (rules 9.1.5)
PLATFORM_DIR = Path("fmus") / "2.0" / "cs" / "linux64" / TOOL / __version__
#: ... of a Model Exchange case
ME_PLATFORM_DIR = Path("fmus") / "2.0" / "me" / "linux64" / TOOL / __version__
#: the FMUs with a Model Exchange case, and the solver tolerance of its _ref.opt (fmusim's and
#: fmpy's CVODE at 1e-10 meet the reference to about 1.4e-8 rad in theta_m: docs/other-tools.md)
ME_REL_TOL = {"DualMotorPlant": 1e-10}


@dataclass(frozen=True)
class CrossCheckCase:
    """The experiment of one FMU: settings, input signals and the outputs kept in the reference."""

    model: str
    stop_time: float
    step_size: float
    outputs: tuple[str, ...]
    description: str
    #: structured array (time first, FMU input names) or None for an FMU without inputs
    inputs: Callable[["CrossCheckCase"], np.ndarray] | None = None
    start_time: float = 0.0
    #: the DefaultExperiment's tolerance: the plant's integrator's (its ``rtol`` start value); the
    #: other FMUs integrate nothing
    rel_tol: float = 1e-8

    def grid(self) -> np.ndarray:
        """Communication points t_k = start + k*h, computed as fmpy computes them (no accumulation)."""
        n = round((self.stop_time - self.start_time) / self.step_size)
        return np.array([self.start_time + k * self.step_size for k in range(n + 1)])


def _sampled(case: CrossCheckCase, signals: dict[str, Callable[[float], float]]) -> np.ndarray:
    """One row per communication point t_k with each signal's value there (see the module docstring)."""
    t = case.grid()
    return np.array([(tk, *(f(tk) for f in signals.values())) for tk in t],
                    dtype=[("time", float)] + [(n, float) for n in signals])


def _plant_inputs(case: CrossCheckCase) -> np.ndarray:
    # A sampled command as a controller sends it (held over 10 ms), large enough that the torque
    # through the gears (mostly b_m*omega_m, about 100 N.m at the peak load speed of the default
    # plant) exceeds the two motors' bias many times over: each gear leaves its flank, crosses the
    # backlash and re-engages the other flank (tests/unit/test_crosscheck_cases.py); and a 5 N.m load
    # step at 1 s.
    return _sampled(case, {"u": lambda t: 300.0 * math.sin(2.0 * math.pi * t),
                        "T_d": lambda t: 5.0 if t >= 1.0 - 1e-12 else 0.0})


def _sine_scenario():
    """The paper's tracking scenario (Figs. 5-8) as the systems set it (``ssp/catalogue.py``)."""
    from fmus.scenario.signals import ScenarioParameters
    from ssp.catalogue import SCENARIOS

    return ScenarioParameters.from_variables(SCENARIOS["sine"])


def _controller_inputs(case: CrossCheckCase) -> np.ndarray:
    # The paper's reference and a load angle that follows it 30 ms late with 5 % less amplitude:
    # open loop, so that the RLS estimator, the golden-section and the integral parts all move.
    from fmus.scenario.signals import reference

    sine = _sine_scenario()
    return _sampled(case, {"theta_ref": lambda t: reference(t, sine),
                           "theta_m": lambda t: 0.95 * reference(t - 0.03, sine)})


def _bias() -> float:
    from fmus.plant.model import PlantParameters

    return PlantParameters().w


def _controller_defaults() -> str:
    from fmus.controller.law import AcacParameters

    c = AcacParameters()
    return f"{'FACAC' if c.feedforward else 'ACAC'}, Ts = {1e3 * c.Ts:g} ms, u_max = {c.u_max:g} V"


def _experiment(model: str) -> dict:
    """The case's settings: the FMU's DefaultExperiment (``fmus.common.metadata``), so that
    the FMU run with nothing set is its cross-check case."""
    from fmus.common.metadata import DEFAULT_EXPERIMENTS

    start, stop, step, tolerance = DEFAULT_EXPERIMENTS[model]
    return {"start_time": start, "stop_time": stop, "step_size": step, "rel_tol": tolerance}


CASES: dict[str, CrossCheckCase] = {c.model: c for c in (
    CrossCheckCase(
        "DualMotorPlant", **_experiment("DualMotorPlant"), inputs=_plant_inputs,
        outputs=("theta_m", "omega_m", "theta_1", "theta_2", "omega_1", "omega_2", "i_1", "i_2", "tau_1", "tau_2"),
        description=f"Default parameters (the regime of Assumption 1: bias w = {_bias():g} N.m per motor). "
                    "u = 300 sin(2 pi t) V sampled and held every 10 ms (the torque through the gears exceeds "
                    "the bias many times over: each gear leaves its flank, crosses the backlash and re-engages "
                    "the other flank, several times), T_d = 5 N.m from 1 s.",
    ),
    CrossCheckCase(
        "AcacController", **_experiment("AcacController"), inputs=_controller_inputs,
        outputs=("u", "e", "f1_hat", "f2_hat", "g0_hat", "g1_hat", "u_gs", "u_i", "u_f", "n_samples"),
        description=f"Default parameters ({_controller_defaults()}), open loop: theta_ref = sin(2 pi t) "
                    "+ sin(0.5 pi t), theta_m = 0.95 theta_ref(t - 0.03).",
    ),
    CrossCheckCase(
        "ServoScenario", **_experiment("ServoScenario"), outputs=("theta_ref", "T_d"),
        description="Default parameters: the paper's tracking reference sin(2 pi t) + sin(0.5 pi t) and an "
                    "8 N.m load step at 5 s (no inputs, so no _in.csv).",
    ),
)}


def model_dir(root: Path, model: str) -> Path:
    return Path(root) / PLATFORM_DIR / model


def simulate_case(fmu: Path, case: CrossCheckCase, inputs: np.ndarray | None,
                  step_size: float | None = None) -> np.ndarray:
    """Run ``fmu`` as a cross-check importer does: fmpy co-simulation, one row per communication step."""
    from fmpy import simulate_fmu

    return simulate_fmu(str(fmu), start_time=case.start_time, stop_time=case.stop_time,
                        output_interval=step_size or case.step_size, relative_tolerance=case.rel_tol,
                        input=inputs, output=list(case.outputs))


def _literal(value) -> str:
    if isinstance(value, (bool, np.bool_)):
        return "1" if value else "0"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    return repr(float(value))


def csv_text(table: np.ndarray) -> str:
    """A structured array as cross-check CSV (appendix B of the rules)."""
    lines = [",".join(f'"{n}"' for n in table.dtype.names)]
    lines += [",".join(_literal(row[n]) for n in table.dtype.names) for row in table]
    return "\n".join(lines) + "\n"


def opt_text(case: CrossCheckCase) -> str:
    return (f"StartTime, {case.start_time!r}\nStopTime, {case.stop_time!r}\n"
            f"StepSize, {case.step_size!r}\nRelTol, {case.rel_tol!r}\n")


def _readme(case: CrossCheckCase, has_inputs: bool) -> str:
    files = f"`{case.model}_in.csv` (inputs), " if has_inputs else ""
    return (
        f"# {case.model} (dmservo {__version__}, FMI 2.0 co-simulation, linux64)\n\n"
        f"{case.description}\n\n"
        f"Files: {files}`{case.model}_ref.csv` (reference: {', '.join(case.outputs)}), "
        f"`{case.model}_ref.opt` (settings). Made by `dmservo build` (module `dmservo.build.crosscheck`), which ran "
        f"the FMU with fmpy's `simulate_fmu` from {case.start_time:g} s to {case.stop_time:g} s with a "
        f"communication step of {case.step_size:g} s, one row per step.\n\n"
        "Inputs have one row per communication step: the value given to the FMU at that time (held by "
        "the FMU over the step); replay them at the StepSize of the `_ref.opt`. The FMU is a pythonfmu FMU "
        "with the project's native wrapper: it runs in the host's Python (CPython 3.9 or newer) or, in a "
        "C/C++ host, loads a libpython 3.9 or newer itself (see the project README, \"Using the FMUs in "
        "another tool\").\n"
    )


def write_cross_check(fmu: Path, root: Path) -> Path:
    """Run ``fmu`` on its case and write its cross-check folder below ``root``; return the folder."""
    fmu = Path(fmu)
    case = CASES[fmu.stem]
    folder = model_dir(root, case.model)
    folder.mkdir(parents=True, exist_ok=True)
    inputs = case.inputs(case) if case.inputs else None
    result = simulate_case(fmu, case, inputs)
    reference = result[["time", *case.outputs]]
    if abs(reference["time"][-1] - case.stop_time) > 1e-9 * max(1.0, case.stop_time):
        raise RuntimeError(f"{case.model}: the reference ends at {reference['time'][-1]!r} s, "
                           f"expected the stop time {case.stop_time!r} s")
    write_atomic(folder / f"{case.model}.fmu", fmu.read_bytes())
    if inputs is not None:
        write_atomic(folder / f"{case.model}_in.csv", csv_text(inputs))
    else:
        (folder / f"{case.model}_in.csv").unlink(missing_ok=True)
    write_atomic(folder / f"{case.model}_ref.csv", csv_text(reference))
    write_atomic(folder / f"{case.model}_ref.opt", opt_text(case))
    write_atomic(folder / "README.md", _readme(case, inputs is not None))
    return folder


def held(inputs: np.ndarray) -> np.ndarray:
    """The one-row-per-step ``inputs`` held over each step: ``(t_k, v_k)``, ``(t_k+1, v_k)`` for
    every step, then the last row (see the module docstring)."""
    rows = []
    for k in range(len(inputs) - 1):
        rows.append(inputs[k])
        end = inputs[k].copy()
        end["time"] = inputs["time"][k + 1]
        rows.append(end)
    rows.append(inputs[-1])
    return np.array(rows, dtype=inputs.dtype)


def me_model_dir(root: Path, model: str) -> Path:
    return Path(root) / ME_PLATFORM_DIR / model


def write_model_exchange(cs_folder: Path, root: Path) -> Path:
    """The Model Exchange case of the FMU whose co-simulation case is ``cs_folder`` (its FMU, its
    reference; the inputs held, :func:`held`); return the folder."""
    model = Path(cs_folder).name
    case = CASES[model]
    folder = me_model_dir(root, model)
    folder.mkdir(parents=True, exist_ok=True)
    inputs = case.inputs(case)
    write_atomic(folder / f"{model}.fmu", (Path(cs_folder) / f"{model}.fmu").read_bytes())
    write_atomic(folder / f"{model}_in.csv", csv_text(held(inputs)))
    write_atomic(folder / f"{model}_ref.csv", (Path(cs_folder) / f"{model}_ref.csv").read_bytes())
    write_atomic(folder / f"{model}_ref.opt", f"StartTime, {case.start_time!r}\nStopTime, {case.stop_time!r}\n"
                                               f"StepSize, {case.step_size!r}\nRelTol, {ME_REL_TOL[model]!r}\n")
    write_atomic(folder / "README.md", (
        f"# {model} (dmservo {__version__}, FMI 2.0 Model Exchange, linux64)\n\n"
        f"{case.description}\n\n"
        f"The co-simulation case's inputs held over each {case.step_size:g} s step: two rows per step, "
        f"(t_k, v_k) and (t_k+1, v_k), so that an importer interpolating between rows gets the held value at "
        f"any time (a solver stepping between communication points needs that; with one row per step, "
        f"fmusim's CVODE failed at t = 9.3e-5 s). `{model}_ref.csv` is the co-simulation case's reference "
        f"(the plant's own integrator, rtol {case.rel_tol:g}); `{model}_ref.opt`'s RelTol "
        f"{ME_REL_TOL[model]:g} is the solver tolerance at which a Model Exchange run meets it to about "
        f"1e-8 rad in theta_m, e.g. `fmusim --interface-type me --solver cvode --tolerance "
        f"{ME_REL_TOL[model]:g} --input-file {model}_in.csv --output-interval {case.step_size:g} "
        f"--stop-time {case.stop_time:g} {model}.fmu`.\n"))
    return folder


def write_all(fmus: list[Path], root: Path) -> list[Path]:
    """The cross-check folders of those ``fmus`` that have a case (all of the project's), and the
    Model Exchange cases (:data:`ME_REL_TOL`)."""
    folders = [write_cross_check(f, root) for f in fmus if Path(f).stem in CASES]
    return folders + [write_model_exchange(f, root) for f in folders if f.name in ME_REL_TOL]
