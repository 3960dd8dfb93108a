"""FMI 2.0 compliance of every FMU: two checkers, misuse of the call sequence, cross-check files.

* ``fmpy validate`` and fmu-manipulation-toolbox's ``fmutool -input X.fmu -check`` (the XSD and
  the semantic rules of FMI 2.0 sections 2.2.7-2.2.8); a deliberately broken FMU shows that both
  do report problems.
* Misuse of the calling sequence (FMI 2.0, section 4.2.4): fmi2DoStep before initialization, a
  fixed parameter set after it, an unknown value reference, fmi2SetReal and fmi2DoStep after
  fmi2Terminate. Each returns fmi2Error and logs a message, and the instance stays usable (nothing
  crashes: these run in the test process). fmi2GetReal after fmi2Terminate is *allowed* by FMI 2.0
  (the final results are read there), so it must return fmi2OK. Checked with the project's three
  FMUs and with the two native C FMUs of the swap tests.
* The FMI cross-check folders written by ``dmservo build`` (``dmservo/build/crosscheck.py``): valid by
  fmpy's cross-check repository validator, and replaying ``<Model>_in.csv`` with the settings of
  ``<Model>_ref.opt`` reproduces ``<Model>_ref.csv``, read by fmpy and read as the FMI Compliance
  Checker reads it (its input interpolation and stepping loop, ported from its source below).
* ``needsExecutionTool="false"``, so that PyFMI-style importers load the FMUs (the reasoning is
  next to the test).
"""
from __future__ import annotations

import re
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import fmi2Error

from c_fmus import build_c_fmu
from ecos_host import require
from fmu_harness import HAVE_NATIVE_WRAPPER, LoggedSlave, unpack

pytestmark = [
    pytest.mark.integration,
    pytest.mark.skipif(not HAVE_NATIVE_WRAPPER, reason="pythonfmu's stock binary turns errors into fmi2Fatal and "
                       "crashes on the next call: the misuse tests need the project's native wrapper"),
]

OURS = ("DualMotorPlant", "AcacController", "ServoScenario")
NATIVE = ("LinearTwoInertiaPlant", "PidController")
#: a fixed parameter of each FMU and a value that would be valid before initialization
FIXED = {"DualMotorPlant": ("J_1", 0.2), "AcacController": ("Ts", 0.02), "ServoScenario": ("reference", 0),
         "LinearTwoInertiaPlant": ("k", 600.0), "PidController": ("Ts", 0.02)}
#: communication step of the misuse tests: a whole sample of the controllers
STEP = 0.01
#: cross-check replay tolerance at the reference's own step (the same importer: bit-identical expected)
ATOL = RTOL = 1e-9
#: ... and at a tenth of it: the plant's integrator (rtol 1e-8) takes other steps and locates the
#: contact events anew; measured 4.3e-6 N.m in tau_2 (of 116 N.m), at most 0.35 of the band
FINE_ATOL, FINE_RTOL = 1e-6, 1e-6


@pytest.fixture(scope="module")
def all_fmus(built_fmus, tmp_path_factory) -> dict[str, Path]:
    native = tmp_path_factory.mktemp("native-fmus")
    return {**{m: built_fmus[m] for m in OURS}, **{m: build_c_fmu(m, native) for m in NATIVE}}


@pytest.fixture(scope="module")
def unzipped(all_fmus, tmp_path_factory) -> dict[str, str]:
    root = tmp_path_factory.mktemp("unzipped")
    return {m: unpack(p, root / m) for m, p in all_fmus.items()}


# -- the checkers -----------------------------------------------------------------------------------------
def pyfmi_accepts(md) -> bool:
    """PyFMI's test at load (pyfmi/fmi.pyx, FMUModelCS2.__init__, 2.5 and its current source):
    ``if self.get_capability_flags()['needsExecutionTool']: raise FMUException("The FMU specifies
    'needsExecutionTool=true' which implies that it requires an external execution tool to
    simulate, this is not supported.")`` -- an absent attribute means the XSD's default, false."""
    return not md.coSimulation.needsExecutionTool


@pytest.mark.parametrize("model", OURS)
def test_the_fmus_need_no_execution_tool_so_pyfmi_style_importers_load_them(model, all_fmus):
    # FMI 2.0 (fmi2ModelDescription.xsd): needsExecutionTool "If true, a tool is needed to execute the
    # model and the FMU just contains the communication to this tool". These FMUs hold the model and
    # run it in the importer's process through libpython, a library like any other the binary loads;
    # nothing external is launched. pythonfmu writes "true"; dmservo/build/fmu.py writes "false".
    with zipfile.ZipFile(all_fmus[model]) as zf:
        xml = zf.read("modelDescription.xml").decode()
    assert re.search(r'<CoSimulation [^>]*needsExecutionTool="false"', xml), xml[:600]
    assert pyfmi_accepts(read_model_description(str(all_fmus[model])))


@pytest.mark.parametrize("model", OURS + NATIVE)
def test_fmpy_validate_finds_no_problem(model, all_fmus):
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(all_fmus[model])) == []
    r = subprocess.run([sys.executable, "-m", "fmpy", "validate", str(all_fmus[model])],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "No problems found" in r.stdout, r.stdout + r.stderr


def fmutool_check(fmu: Path) -> tuple[int, str]:
    r = subprocess.run([sys.executable, "-m", "fmu_manipulation_toolbox.cli.fmutool", "-input", str(fmu), "-check"],
                       capture_output=True, text=True, timeout=120)
    return r.returncode, r.stdout + r.stderr


@pytest.fixture(scope="module")
def fmutool():
    require("fmu_manipulation_toolbox")  # skips without it (fails in CI)
    return fmutool_check


@pytest.mark.parametrize("model", OURS + NATIVE)
def test_fmutool_check_is_compliant(model, all_fmus, fmutool):
    code, log = fmutool(all_fmus[model])
    assert code == 0, log
    assert "This FMU seems to be compliant with FMI-2.0." in log, log
    assert "No semantic error against the FMI-2 standard." in log, log
    assert not re.search(r"\b(ERROR|CRITICAL|WARNING)\b", log), log


def test_both_checkers_report_a_broken_fmu(built_fmus, tmp_path, fmutool):
    """Negative control: an output declared variability="fixed" (not allowed for an output)."""
    from fmpy.validation import validate_fmu

    broken = tmp_path / "Broken.fmu"
    with zipfile.ZipFile(built_fmus["ServoScenario"]) as zin, zipfile.ZipFile(broken, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item)
            if item.filename == "modelDescription.xml":
                text, n = re.subn(r'(name="theta_ref"[^>]*?)variability="continuous"', r'\1variability="fixed"',
                                  data.decode(), count=1)
                assert n == 1
                data = text.encode()
            zout.writestr(item, data)
    try:
        problems = validate_fmu(str(broken))
    except Exception as exc:  # fmpy refuses to read it at all: also a report
        problems = [str(exc)]
    assert problems and any("theta_ref" in p or "variability" in p for p in map(str, problems)), problems
    _code, log = fmutool(broken)
    assert "semantic error" in log and "theta_ref" in log, log


# -- misuse of the calling sequence --------------------------------------------------------------------
def error_of(call, *args) -> int:
    with pytest.raises(FMICallException) as info:
        call(*args)
    return info.value.status


def errors(slave: LoggedSlave) -> list[str]:
    return [m for status, _category, m in slave.messages if status == fmi2Error]


def open_slave(unzipped, model: str, name: str) -> LoggedSlave:
    slave = LoggedSlave(unzipped[model], instance_name=name)
    slave.instantiate(callbacks=slave._callbacks, loggingOn=False)
    return slave


def initialized(slave: LoggedSlave) -> LoggedSlave:
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    return slave


@pytest.mark.parametrize("model", OURS + NATIVE)
def test_do_step_before_initialization_is_an_error_and_the_instance_stays_usable(model, unzipped):
    slave = open_slave(unzipped, model, f"early-{model}")
    try:
        assert error_of(slave.doStep, 0.0, 0.01) == fmi2Error
        assert any("fmi2DoStep" in m for m in errors(slave)), slave.messages
        slave.setupExperiment(startTime=0.0)
        slave.enterInitializationMode()
        assert error_of(slave.doStep, 0.0, 0.01) == fmi2Error  # not in initialization mode either
        assert len(errors(slave)) == 2
        slave.exitInitializationMode()
        slave.doStep(0.0, STEP)  # the proper sequence still works
    finally:
        slave.freeInstance()


@pytest.mark.parametrize("model", OURS + NATIVE)
def test_a_fixed_parameter_set_after_initialization_is_an_error(model, unzipped):
    name, value = FIXED[model]
    slave = open_slave(unzipped, model, f"fixed-{model}")
    try:
        v = next(v for v in slave.model_description.modelVariables if v.name == name)
        assert (v.causality, v.variability) == ("parameter", "fixed")
        start = float(v.start)
        initialized(slave)
        setter = slave.setReal if v.type == "Real" else slave.setInteger
        getter = slave.getReal if v.type == "Real" else slave.getInteger
        assert error_of(setter, [v.valueReference], [value]) == fmi2Error
        assert any(name in m and "fixed" in m for m in errors(slave)), slave.messages
        assert getter([v.valueReference]) == [type(value)(start)]  # unchanged
        slave.doStep(0.0, STEP)  # the run goes on
    finally:
        slave.freeInstance()


@pytest.mark.parametrize("model", OURS + NATIVE)
def test_an_unknown_value_reference_is_an_error(model, unzipped):
    slave = initialized(open_slave(unzipped, model, f"vr-{model}"))
    try:
        unknown = max(v.valueReference for v in slave.model_description.modelVariables) + 1000
        assert error_of(slave.getReal, [unknown]) == fmi2Error
        assert error_of(slave.setReal, [unknown], [1.0]) == fmi2Error
        assert error_of(slave.getInteger, [unknown]) == fmi2Error
        assert len(errors(slave)) == 3 and all(str(unknown) in m for m in errors(slave)), slave.messages
        first_output = next(v for v in slave.model_description.modelVariables if v.causality == "output")
        slave.getReal([first_output.valueReference])  # known references still work
        slave.doStep(0.0, STEP)
    finally:
        slave.freeInstance()


@pytest.mark.parametrize("model", OURS + NATIVE)
def test_set_and_do_step_after_terminate_are_errors_get_is_allowed(model, unzipped):
    slave = initialized(open_slave(unzipped, model, f"term-{model}"))
    try:
        md = slave.model_description
        inputs = [v for v in md.modelVariables if v.causality == "input" and v.type == "Real"]
        outputs = [v.valueReference for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
        slave.doStep(0.0, STEP)
        final = slave.getReal(outputs)
        slave.terminate()
        # FMI 2.0, 4.2.4: fmi2GetReal is allowed in Terminated (to read the final results)
        assert slave.getReal(outputs) == final
        if inputs:
            assert error_of(slave.setReal, [inputs[0].valueReference], [0.5]) == fmi2Error
        assert error_of(slave.doStep, STEP, STEP) == fmi2Error
        assert len(errors(slave)) == (2 if inputs else 1), slave.messages
        assert all("Terminated" in m for m in errors(slave)), slave.messages
        assert slave.getReal(outputs) == final  # nothing moved
    finally:
        slave.freeInstance()


# -- FMI cross-check artefacts written by the build ---------------------------------------------------------
@pytest.fixture(scope="module")
def cross_check_root(built_fmus) -> Path:
    return next(iter(built_fmus.values())).parent.parent / "cross-check"


def replay(fmu: Path, folder: Path, model: str, step: float | None = None):
    """What an importing tool does with the folder: inputs from _in.csv, settings from _ref.opt."""
    from fmpy import simulate_fmu
    from fmpy.util import read_csv, read_ref_opt_file

    opts = read_ref_opt_file(str(folder / f"{model}_ref.opt"))
    ref = read_csv(str(folder / f"{model}_ref.csv"))
    inputs = read_csv(str(folder / f"{model}_in.csv")) if (folder / f"{model}_in.csv").exists() else None
    result = simulate_fmu(str(fmu), start_time=opts["StartTime"], stop_time=opts["StopTime"],
                          output_interval=step or opts["StepSize"], relative_tolerance=opts["RelTol"],
                          input=inputs, output=list(ref.dtype.names[1:]))
    return opts, ref, result


@pytest.mark.parametrize("model", OURS)
def test_build_writes_cross_check_files_by_the_rules(model, cross_check_root):
    from fmpy.cross_check.validate_vendor_repo import validate_test_fmu
    from fmpy.util import read_csv, read_ref_opt_file

    from dmservo import __version__

    folder = cross_check_root / "fmus" / "2.0" / "cs" / "linux64" / "dmservo" / __version__ / model
    assert validate_test_fmu(str(folder)) == []  # sizes, modelDescription, _ref.opt, CSVs vs. variables
    md = read_model_description(str(folder / f"{model}.fmu"))
    names = {v.name: v for v in md.modelVariables}
    ref = read_csv(str(folder / f"{model}_ref.csv"))
    opts = read_ref_opt_file(str(folder / f"{model}_ref.opt"))
    assert ref.dtype.names[0] == "time" and 1 <= len(ref.dtype.names) - 1 <= 10  # at most 10 variables
    assert all(names[n].causality == "output" for n in ref.dtype.names[1:])
    assert ref["time"][0] == opts["StartTime"] and ref["time"][-1] == pytest.approx(opts["StopTime"], abs=1e-9)
    header = (folder / f"{model}_ref.csv").read_text().splitlines()[0]
    assert header == ",".join(f'"{n}"' for n in ref.dtype.names)  # quoted names, comma separated
    has_inputs = any(v.causality == "input" for v in md.modelVariables)
    assert (folder / f"{model}_in.csv").exists() == has_inputs
    if has_inputs:
        inputs = read_csv(str(folder / f"{model}_in.csv"))
        assert sorted(inputs.dtype.names[1:]) == sorted(v.name for v in md.modelVariables if v.causality == "input")
        assert np.all(np.diff(inputs["time"]) >= 0) and inputs["time"][-1] >= opts["StopTime"]
    assert (folder / "README.md").read_text().startswith(f"# {model}")


@pytest.mark.parametrize("model", OURS)
def test_replaying_the_cross_check_inputs_reproduces_the_reference(model, cross_check_root):
    from fmpy.util import validate_result

    from dmservo import __version__

    folder = cross_check_root / "fmus" / "2.0" / "cs" / "linux64" / "dmservo" / __version__ / model
    fmu = folder / f"{model}.fmu"
    opts, ref, result = replay(fmu, folder, model)
    assert len(result) == len(ref) and np.array_equal(result["time"], ref["time"])
    for name in ref.dtype.names[1:]:
        diff = np.abs(result[name] - ref[name])
        assert (diff <= ATOL + RTOL * np.abs(ref[name])).all(), f"{model}.{name}: max |diff| {diff.max():.3g}"
    assert validate_result(result, ref, stop_time=opts["StopTime"]) == 0  # fmpy's band: no outliers
    if model == "DualMotorPlant":
        return  # one input row per step: a finer step would ramp u between rows (dmservo/build/crosscheck.py)
    # The controller reads its inputs only at its sample instants (multiples of StepSize) and the
    # scenario has none: an importer may choose a finer communication step and gets the same result.
    _, _, fine = replay(fmu, folder, model, step=opts["StepSize"] / 10)
    fine = fine[::10]
    assert np.allclose(fine["time"], ref["time"], rtol=0, atol=1e-9)
    worst = 0.0
    for name in ref.dtype.names[1:]:
        diff = np.abs(fine[name] - ref[name])
        assert (diff <= FINE_ATOL + FINE_RTOL * np.abs(ref[name])).all(), f"{model}.{name}: max {diff.max():.3g}"
        worst = max(worst, float(diff.max()))
    assert validate_result(fine, ref, stop_time=opts["StopTime"]) == 0
    print(f"{model}: replay at StepSize/10 differs by at most {worst:.3g}")


# -- the cross-check files read as the FMI Compliance Checker reads them -----------------------------------
class FmuCheckInput:
    """fmuCheck's input reader (modelica-tools/FMUComplianceChecker, src/FMI2/fmi2_input_reader.c,
    ``fmi2_update_input_interpolation``), for continuous Real inputs: the rows are read in order;
    for a time t it advances an index that only grows to the first row whose time is >= t and
    interpolates linearly between that row and the one before it (lambda = (t - t1)/(t2 - t1));
    before the first row it takes the first, from the last row on the last. A time equal to the
    last one asked is not recomputed. Two rows at the same time t_k (a jump) therefore give the
    value *before* the jump to any t a rounding below t_k."""

    def __init__(self, table: np.ndarray):
        self.t = table[table.dtype.names[0]]
        self.values = np.column_stack([table[n] for n in table.dtype.names[1:]])
        self.index2 = 0
        self.last_t = None
        self.data = self.values[0].copy()

    def at(self, t: float) -> np.ndarray:
        if t == self.last_t:
            return self.data
        self.last_t = t
        if t <= self.t[0]:
            self.data = self.values[0].copy()
        elif t >= self.t[-1]:
            self.data = self.values[-1].copy()
        else:
            while self.t[self.index2] < t:
                self.index2 += 1
            i1, i2 = self.index2 - 1, self.index2
            lam = (t - self.t[i1]) / (self.t[i2] - self.t[i1])
            self.data = self.values[i1] * (1.0 - lam) + self.values[i2] * lam
        return self.data


def fmucheck_times(opts: dict, can_vary_step: bool) -> list[tuple[float, float]]:
    """(t, h) of each fmi2DoStep of fmuCheck's co-simulation loop (src/FMI2/fmi2_cs_sim.c,
    ``fmi2_cs_simulate``): t adds up h in doubles, and the step that would pass the stop time by
    more than 1e-3 h' is shortened to end on it when the FMU can vary its step."""
    tcur, h, tend, steps = opts["StartTime"], opts["StepSize"], opts["StopTime"], []
    while tcur < tend:
        tnext = tcur + h
        if tnext > tend - 1e-3 * h and can_vary_step:
            h, tnext = tend - tcur, tend
        steps.append((tcur, h))
        tcur = tnext
    return steps


def test_the_two_row_form_misleads_fmuchecks_reader_the_one_row_form_does_not():
    # What was measured with the reader alone: the plant's command held over 10 ms steps,
    # written as two rows per step (the old files) and as one row per step (what the build writes).
    from dmservo.build.crosscheck import CASES

    case = CASES["DualMotorPlant"]
    one_row = case.inputs(case)
    t = one_row["time"]
    two_rows = np.concatenate([one_row[:1]] + [np.array([(t[k], *list(one_row[k - 1])[1:]), tuple(one_row[k])],
                                                          dtype=one_row.dtype) for k in range(1, len(t))])
    steps = fmucheck_times({"StartTime": case.start_time, "StopTime": case.stop_time,
                            "StepSize": case.step_size}, can_vary_step=True)
    intended = np.column_stack([one_row[n] for n in one_row.dtype.names[1:]])[:len(steps)]
    for table, form in ((two_rows, "two rows"), (one_row, "one row")):
        reader = FmuCheckInput(table)
        got = np.array([reader.at(tcur).copy() for tcur, _ in steps])
        wrong = np.abs(got - intended) > 1e-9 * (1 + np.abs(intended))
        if form == "two rows":
            assert wrong.any(axis=1).sum() > 0  # 16 of the 200 steps (fmuCheck measured the same)
        else:
            assert not wrong.any(), f"{form}: {wrong.any(axis=1).sum()} steps read wrongly"


@pytest.mark.parametrize("model", OURS)
def test_replaying_the_cross_check_files_as_fmucheck_reproduces_the_reference(model, cross_check_root, tmp_path):
    from fmpy.util import read_csv, read_ref_opt_file

    from dmservo import __version__

    folder = cross_check_root / "fmus" / "2.0" / "cs" / "linux64" / "dmservo" / __version__ / model
    opts = read_ref_opt_file(str(folder / f"{model}_ref.opt"))
    ref = read_csv(str(folder / f"{model}_ref.csv"))
    in_csv = folder / f"{model}_in.csv"
    reader = FmuCheckInput(read_csv(str(in_csv))) if in_csv.exists() else None
    slave = LoggedSlave(unpack(folder / f"{model}.fmu", tmp_path / model), f"fmucheck-{model}")
    md = slave.model_description
    inputs = [slave.vr[n] for n in reader_names(in_csv)] if reader else []
    types = {v.name: v.type for v in md.modelVariables}
    reals = [slave.vr[n] for n in ref.dtype.names[1:] if types[n] == "Real"]
    integers = [slave.vr[n] for n in ref.dtype.names[1:] if types[n] == "Integer"]
    assert len(reals) + len(integers) == len(ref.dtype.names) - 1

    def outputs():  # in the reference's column order: the Reals, then the Integers
        return [*slave.getReal(reals), *(slave.getInteger(integers) if integers else [])]

    def set_inputs(t):
        if reader:
            slave.setReal(inputs, list(reader.at(t)))

    # fmuCheck: inputs at the start time, setup (no tolerance, no stop time), initialization
    slave.instantiate(callbacks=slave._callbacks, loggingOn=False)
    set_inputs(opts["StartTime"])
    slave.setupExperiment(startTime=opts["StartTime"])
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    rows = [(opts["StartTime"], *outputs())]
    try:
        for tcur, h in fmucheck_times(opts, md.coSimulation.canHandleVariableCommunicationStepSize):
            set_inputs(tcur)
            slave.doStep(tcur, h)
            rows.append((tcur + h, *outputs()))
        slave.terminate()
    finally:
        slave.freeInstance()
    got = np.array(rows)
    assert len(got) == len(ref)
    assert np.allclose(got[:, 0], ref["time"], rtol=0, atol=1e-9)
    names = [n for n in ref.dtype.names[1:] if types[n] == "Real"] + [n for n in ref.dtype.names[1:]
                                                                      if types[n] == "Integer"]
    for j, name in enumerate(names, start=1):
        diff = np.abs(got[:, j] - ref[name])
        assert (diff <= ATOL + RTOL * np.abs(ref[name])).all(), f"{model}.{name}: max |diff| {diff.max():.3g}"


def reader_names(in_csv: Path) -> list[str]:
    return [n.strip('"') for n in in_csv.read_text().splitlines()[0].split(",")[1:]]
