"""The native FMI 2.0 wrapper (fmus/common/native/fmi2_python.c) hosting a pythonfmu slave.

A probe slave is built with pythonfmu, its binary replaced by the wrapper, and driven with fmpy.
"""
from __future__ import annotations

import shutil
import sys
import textwrap
import zipfile
from ctypes import byref, c_double, c_int, c_size_t, c_uint, create_string_buffer

import fmpy
import pytest
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    fmi2CoSimulation,
    fmi2ModelExchange,
    fmi2Terminated,
)
from fmpy.logging import addLoggerProxy

from dmservo.build.native import compile_wrapper

pytestmark = pytest.mark.integration

PROBE = textwrap.dedent('''
    from pythonfmu import Boolean, Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Integer, Real, String

    class ProbeSlave(Fmi2Slave):
        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            self.x, self.y, self._p, self.counter, self.label, self.flag = 0.0, 0.0, 1.0, 0, "start", False
            self.register_variable(Real("x", causality=Fmi2Causality.input))
            self.register_variable(Real("y", causality=Fmi2Causality.output, initial=Fmi2Initial.exact))
            self.register_variable(Real("p", causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
                                        getter=lambda: self._p, setter=self._set_p))
            self.register_variable(Integer("steps", causality=Fmi2Causality.output,
                                           variability=Fmi2Variability.discrete, getter=lambda: self.counter))
            self.register_variable(String("label", causality=Fmi2Causality.parameter,
                                          variability=Fmi2Variability.tunable))
            self.register_variable(Boolean("flag", causality=Fmi2Causality.input,
                                           variability=Fmi2Variability.discrete))

        def _set_p(self, value):
            if value < 0:
                raise ValueError(f"p = {value} is outside [0, inf)")
            self._p = value

        def do_step(self, current_time, step_size):
            if self.x > 5:
                raise RuntimeError(f"x = {self.x} is too large")
            if self.x > 3:
                return False
            self.counter += 1
            self.y = 2 * self.x
            self.log(f"step {self.counter}: 100% %s%s%d")
            return True

        def _get_fmu_state(self):  # counter is no FMI variable: the base class would not save it
            return dict(super()._get_fmu_state(), counter=self.counter)

        def _set_fmu_state(self, state):
            self.counter = state["counter"]
            super()._set_fmu_state({k: v for k, v in state.items() if k != "counter"})
''')
X, Y, P, STEPS, LABEL, FLAG = range(6)
LOG: list[tuple[str, int, str, str]] = []  # (instance, status, category, message)


@fmi2CallbackLoggerTYPE
def _logger(env, instance, status, category, message):
    LOG.append((instance.decode(), status, category.decode(), message.decode()))


def make_callbacks() -> fmi2CallbackFunctions:
    callbacks = fmi2CallbackFunctions()
    callbacks.logger = _logger
    addLoggerProxy(byref(callbacks))  # fmpy's proxy formats ("%s", msg): ctypes cannot read varargs
    return callbacks


def messages(name: str, status: int | None = None) -> list[str]:
    return [m for i, s, _, m in LOG if i == name and (status is None or s == status)]


@pytest.fixture(scope="module")
def probe(tmp_path_factory):
    """(unzip dir, modelDescription) of the probe FMU with the wrapper as its binary."""
    from pythonfmu.builder import FmuBuilder

    root = tmp_path_factory.mktemp("probe")
    wrapper = compile_wrapper(root / "build")
    script = root / "src" / "ProbeSlave.py"
    script.parent.mkdir()
    script.write_text(PROBE)
    raw = FmuBuilder.build_FMU(script, dest=root / "raw", canGetAndSetFMUstate=True, canSerializeFMUstate=True)
    # the builder imported the script: forget it, so that the wrapper imports it from resources/
    sys.modules.pop("ProbeSlave", None)
    while str(script.parent) in sys.path:
        sys.path.remove(str(script.parent))
    fmu = root / "ProbeSlave.fmu"
    with zipfile.ZipFile(raw) as zin, zipfile.ZipFile(fmu, "w") as zout:
        for item in zin.infolist():
            if not item.filename.startswith("binaries/"):
                zout.writestr(item, zin.read(item))
        zout.write(wrapper, "binaries/linux64/ProbeSlave.so")
    unzipdir = fmpy.extract(fmu, unzipdir=root / "unzipped")
    return unzipdir, fmpy.read_model_description(fmu)


@pytest.fixture
def open_slave(probe):
    opened = []

    def open_(name, *, logging_on=False):
        fmu = FMU2Slave(guid=probe[1].guid, unzipDirectory=probe[0], modelIdentifier="ProbeSlave", instanceName=name)
        fmu.instantiate(callbacks=make_callbacks(), loggingOn=logging_on)
        opened.append(fmu)
        return fmu

    yield open_
    for fmu in opened:
        if fmu.component is not None:  # a test that frees an instance sets component to None
            fmu.freeInstance()


def loaded_class(model: str):
    """The slave class the wrapper imported into this interpreter (in the FMU's private package)."""
    modules = [m for n, m in sys.modules.items() if n.startswith("_dmservo_fmu_") and n.endswith("." + model)]
    assert len(modules) == 1, [m.__name__ for m in modules]
    return getattr(modules[0], model)


def initialized(fmu, p=1.0):
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.setReal([P], [p])
    fmu.exitInitializationMode()
    return fmu


def status_of(call, *args) -> int:
    with pytest.raises(FMICallException) as info:
        call(*args)
    return info.value.status


def test_normal_run_and_terminate(open_slave):
    fmu = initialized(open_slave("run"), p=2.0)
    assert fmu.getReal([P, Y]) == [2.0, 0.0]
    fmu.setReal([X], [1.5])
    fmu.setString([LABEL], ["ünï cödé"])
    fmu.setBoolean([FLAG], [True])
    fmu.doStep(0.0, 0.1)
    assert fmu.getReal([Y]) == [3.0] and fmu.getInteger([STEPS]) == [1]
    assert fmu.getString([LABEL]) == [b"\xc3\xbcn\xc3\xaf c\xc3\xb6d\xc3\xa9"]
    assert fmu.getBoolean([FLAG]) == [True]
    assert fmu.fmi2GetVersion() == b"2.0" and fmu.fmi2GetTypesPlatform() == b"default"
    assert messages("run") == []  # the slave's OK messages are dropped without loggingOn
    fmu.terminate()
    assert fmu.getReal([Y]) == [3.0]  # the FMI 2.0 table allows fmi2GetXXX in Terminated
    assert status_of(fmu.setReal, [X], [1.0]) == 3
    assert status_of(fmu.doStep, 0.1, 0.1) == 3
    assert messages("run", 3) == ["fmi2SetReal must not be called in state Terminated",
                                  "fmi2DoStep must not be called in state Terminated"]


def test_logging_on_forwards_ok_messages_verbatim(open_slave):
    fmu = initialized(open_slave("verbose", logging_on=True))
    fmu.doStep(0.0, 0.1)
    fmu.setDebugLogging(False, [])
    fmu.doStep(0.1, 0.1)
    assert messages("verbose", 0) == ["step 1: 100% %s%s%d"]
    assert [c for i, _, c, _ in LOG if i == "verbose"] == ["logAll"]


def test_setter_error_keeps_the_instance(open_slave):
    fmu = open_slave("setter")
    assert status_of(fmu.setReal, [P], [-1.0]) == 3
    assert messages("setter") == ["ValueError: p = -1.0 is outside [0, inf)"]
    assert [(s, c) for i, s, c, _ in LOG if i == "setter"] == [(3, "logStatusError")]
    fmu.setReal([P], [1.0])  # a good value is accepted afterwards: the state did not change
    initialized(fmu).setReal([X], [1.0])
    fmu.doStep(0.0, 0.1)
    assert fmu.getReal([Y, P]) == [2.0, 1.0]


def test_calls_out_of_sequence(open_slave):
    fmu = open_slave("sequence")
    assert status_of(fmu.doStep, 0.0, 0.1) == 3
    assert status_of(fmu.getReal, [Y]) == 3
    fmu.enterInitializationMode()
    assert status_of(fmu.enterInitializationMode) == 3
    assert status_of(fmu.setupExperiment) == 3
    assert messages("sequence") == [
        "fmi2DoStep must not be called in state Instantiated", "fmi2GetReal must not be called in state Instantiated",
        "fmi2EnterInitializationMode must not be called in state InitializationMode",
        "fmi2SetupExperiment must not be called in state InitializationMode"]
    fmu.exitInitializationMode()
    fmu.doStep(0.0, 0.1)
    assert status_of(fmu.fmi2DoStep, None, 0.0, 0.1, 1) == 3  # a NULL instance
    assert status_of(fmu.fmi2GetReal, None, None, 0, None) == 3
    fmu.fmi2FreeInstance(None)


def test_unknown_value_reference(open_slave):
    fmu = initialized(open_slave("unknown"))
    assert status_of(fmu.getReal, [999]) == 3
    assert status_of(fmu.getInteger, [Y]) == 3  # wrong type
    assert messages("unknown") == ["KeyError: 999", "TypeError: Variable with valueReference=1 is not of type Integer!"]
    assert fmu.getReal([Y]) == [0.0]
    fmu.doStep(0.0, 0.1)


def test_get_results_are_validated_and_outputs_untouched(open_slave, monkeypatch):
    fmu = initialized(open_slave("validate"))
    cls = loaded_class("ProbeSlave")
    vrs, reals, ints = (c_uint * 2)(X, Y), (c_double * 2)(7.0, 7.0), (c_int * 2)(7, 7)
    for method, result, out in (("get_real", [1.0], reals), ("get_real", (1.0, 2.0), reals),
                                ("get_real", [1.0, "a"], reals), ("get_integer", [1, 2**40], ints)):
        monkeypatch.setattr(cls, method, lambda self, vrs, result=result: result)
        call = fmu.fmi2GetReal if out is reals else fmu.fmi2GetInteger
        assert status_of(call, fmu.component, vrs, 2, out) == 3
        assert list(out) == [7, 7]
    assert messages("validate") == [
        "ValueError: get_real returned 1 values for 2 value references",
        "TypeError: get_real returned tuple, expected a list",
        "TypeError: get_real returned 'a' for value reference 1, expected a float",
        "TypeError: get_integer returned 1099511627776 for value reference 1, expected an int in the fmi2Integer range"]


def test_exception_in_do_step(open_slave):
    fmu = initialized(open_slave("raises"))
    fmu.setReal([X], [6.0])
    assert status_of(fmu.doStep, 0.0, 0.1) == 3
    assert messages("raises") == ["RuntimeError: x = 6.0 is too large"]
    assert fmu.getReal([X, Y]) == [6.0, 0.0]  # still alive, in state Error
    assert status_of(fmu.doStep, 0.0, 0.1) == 3
    assert messages("raises")[-1] == "fmi2DoStep must not be called in state Error"
    fmu.reset()  # a new Python object: x is back at its start value
    assert initialized(fmu).getReal([X]) == [0.0]
    fmu.setReal([X], [1.0])
    fmu.doStep(0.0, 0.1)
    assert fmu.getReal([Y]) == [2.0] and fmu.getInteger([STEPS]) == [1]


def test_do_step_false_is_discard(open_slave):
    fmu = initialized(open_slave("discard"))
    state = fmu.getFMUstate()
    fmu.setReal([X], [4.0])
    assert status_of(fmu.doStep, 0.0, 0.1) == 2
    assert [(s, c, m[:22]) for i, s, c, m in LOG if i == "discard"] == [
        (2, "logStatusDiscard", "do_step returned False")]
    assert fmu.getBooleanStatus(fmi2Terminated) is False
    assert status_of(fmu.getRealStatus, 2) == 2  # fmi2LastSuccessfulTime is not provided
    assert status_of(fmu.doStep, 0.0, 0.1) == 3  # StepFailed: retry from a saved state
    fmu.setFMUstate(state)
    fmu.doStep(0.0, 0.1)
    assert fmu.getReal([X, Y]) == [0.0, 0.0] and fmu.getInteger([STEPS]) == [1]
    fmu.freeFMUstate(state)


def run(fmu, xs, t0=0.0):
    out = []
    for k, x in enumerate(xs):
        fmu.setReal([X], [x])
        fmu.doStep(t0 + 0.1 * k, 0.1)
        out.append((fmu.getReal([Y])[0], fmu.getInteger([STEPS])[0]))
    return out


def test_fmu_state_round_trip_and_serialization(open_slave):
    fmu = initialized(open_slave("state"), p=0.5)
    run(fmu, [1.0, 2.0])
    state = fmu.getFMUstate()
    data = fmu.serializeFMUstate(state)
    expected = run(fmu, [0.5, 1.5, 2.5], t0=0.2)
    assert expected[-1] == (5.0, 5)
    fmu.setFMUstate(state)
    assert run(fmu, [0.5, 1.5, 2.5], t0=0.2) == expected
    size = c_size_t()
    fmu.fmi2SerializedFMUstateSize(fmu.component, state, byref(size))
    assert size.value == len(data)
    small = create_string_buffer(len(data) - 1)
    assert status_of(fmu.fmi2SerializeFMUstate, fmu.component, state, small, len(small)) == 3
    fmu.freeFMUstate(state)
    assert state.value is None
    fresh = open_slave("fresh")
    restored = fresh.deSerializeFMUstate(data)
    fresh.setFMUstate(restored)  # the FMI state (StepComplete) comes with it
    assert run(fresh, [0.5, 1.5, 2.5], t0=0.2) == expected
    assert fresh.getReal([P]) == [0.5]
    fresh.freeFMUstate(restored)
    assert status_of(fresh.deSerializeFMUstate, b"garbage!" + data[8:]) == 3


def test_two_instances_are_independent(open_slave):
    a, b = initialized(open_slave("a")), initialized(open_slave("b"), p=3.0)
    for fmu, x in ((a, 1.0), (b, 2.0)):
        fmu.setReal([X], [x])
        fmu.doStep(0.0, 0.1)
    assert a.getReal([Y, P]) == [2.0, 1.0] and b.getReal([Y, P]) == [4.0, 3.0]
    a.setReal([X], [6.0])
    assert status_of(a.doStep, 0.1, 0.1) == 3
    a.freeInstance()
    a.component = None  # fmpy keeps the dangling pointer
    b.doStep(0.1, 0.1)
    assert b.getReal([Y]) == [4.0] and b.getInteger([STEPS]) == [2] and messages("b") == []


def test_unsupported_functions(open_slave):
    fmu = initialized(open_slave("unsupported"))
    assert status_of(fmu.getDirectionalDerivative, [Y], [X], [1.0]) == 3
    assert status_of(fmu.cancelStep) == 3
    assert status_of(fmu.getRealOutputDerivatives, [Y], [1]) == 3
    assert status_of(fmu.getStatus, 0) == 2
    assert [m.split()[0] for m in messages("unsupported") if m.endswith("is not supported by this FMU")] == [
        "fmi2GetDirectionalDerivative", "fmi2CancelStep", "fmi2GetRealOutputDerivatives"]


def test_bad_instantiation_returns_null(open_slave, probe, tmp_path):
    fmu = open_slave("good")  # loads the library; its fmi2Instantiate is then called directly
    callbacks = make_callbacks()
    guid = probe[1].guid.encode()

    def instantiate(name, uri, kind=fmi2CoSimulation):
        return fmu.fmi2Instantiate(name.encode(), kind, guid, uri.encode(), byref(callbacks), 0, 0)

    assert instantiate("missing", "file:///no/such%20folder/resources") is None
    assert "cannot read /no/such folder/resources/slavemodule.txt" in messages("missing")[0]
    assert instantiate("me", (probe[0] / "resources").as_uri(), fmi2ModelExchange) is None
    assert "is a co-simulation FMU only (its modelDescription has no <ModelExchange>)" in messages("me")[0]
    assert instantiate("kind7", (probe[0] / "resources").as_uri(), 7) is None
    assert "fmuType = 7 is neither fmi2ModelExchange (0) nor fmi2CoSimulation (1)" in messages("kind7")[0]
    bad = tmp_path / "bad fmu" / "resources"
    shutil.copytree(probe[0], bad.parent)
    (bad / "slavemodule.txt").write_text("NoSuchSlave\n")
    assert instantiate("nomodule", bad.as_uri()) is None
    assert messages("nomodule")[0].endswith(
        "ModuleNotFoundError: No module named 'NoSuchSlave': the resources hold no NoSuchSlave.py")
    zero = b"{00000000-0000-0000-0000-000000000000}"  # FMI 2.0: the importer passes the FMU's GUID
    assert fmu.fmi2Instantiate(b"zero", fmi2CoSimulation, zero, (probe[0] / "resources").as_uri().encode(),
                               byref(callbacks), 0, 0) is None
    assert messages("zero")[0].endswith(
        f"FmuGuidError: fmuGUID {zero.decode()!r} is not the GUID of this FMU ({probe[1].guid!r}): the importer "
        "must pass the guid of the FMU's modelDescription.xml")
    moved = tmp_path / "with space" / "resources"  # percent-decoded, from file:///path and file:/path
    shutil.copytree(probe[0], moved.parent)
    for uri in (moved.as_uri(), "file:" + str(moved).replace(" ", "%20") + "/"):
        comp = instantiate("moved", uri)
        assert comp is not None, messages("moved")
        assert fmu.fmi2EnterInitializationMode(comp) == 0
        fmu.fmi2FreeInstance(comp)


def test_compile_wrapper_is_cached_and_reports_errors(tmp_path):
    so = compile_wrapper(tmp_path)
    built = so.stat().st_mtime_ns
    assert compile_wrapper(tmp_path) == so and so.stat().st_mtime_ns == built  # up to date
    stamp = tmp_path / "native" / "fmi2_python.stamp.json"
    stamp.write_text(stamp.read_text().replace("\"includes\"", "\"other_includes\""))
    assert compile_wrapper(tmp_path).stat().st_mtime_ns > built  # stamp differs: rebuilt
    broken = tmp_path / "broken.c"
    broken.write_text("int f(void) { return undefined_thing; }\n")
    with pytest.raises(RuntimeError, match=r"(?s)gcc failed.*undefined_thing"):
        compile_wrapper(tmp_path / "b", source=broken)
    assert list((tmp_path / "b" / "native").iterdir()) == []  # no partial file left


# -- the fast paths of fmi2GetReal / fmi2SetReal (tables offered by the slave) -----------------------
FAST_PROBE = textwrap.dedent('''
    from pythonfmu import Boolean, Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Integer, Real

    class FastProbe(Fmi2Slave):
        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            self.a, self.b, self.y, self.w, self.python_calls = 0.0, 0.0, 0.0, "2.5", 0
            out = dict(causality=Fmi2Causality.output, initial=Fmi2Initial.exact)
            self.register_variable(Real("a", causality=Fmi2Causality.input))                 # 0: fast input
            self.register_variable(Real("b", causality=Fmi2Causality.input))                 # 1: not in the table
            self.register_variable(Real("y", **out))                                         # 2: fast output
            self.register_variable(Real("z", getter=lambda: 7.5, **out))                     # 3: getter only
            self.register_variable(Real("w", getter=lambda: self.w, **out))                  # 4: a str attribute
            self.register_variable(Integer("python_calls", getter=lambda: self.python_calls,
                                           variability=Fmi2Variability.discrete, **out))  # 5
            self.n, self.flag, self.typed_calls = 4, True, 0.0
            self.register_variable(Integer("n", variability=Fmi2Variability.discrete, **out))  # 6: fast Integer
            self.register_variable(Boolean("flag", variability=Fmi2Variability.discrete, **out))  # 7: fast Boolean
            self.register_variable(Real("typed_calls", **out))  # 8: get_integer/get_boolean calls, fast
            self._fmi2_real_attributes = ("a", None, "y", None, "w", None, None, None, "typed_calls")
            self._fmi2_real_inputs = (("a", -1.0, 1.0), None, None, None, None, None, None, None, None)
            self._fmi2_integer_attributes = (None,) * 6 + ("n", None, None)
            self._fmi2_boolean_attributes = (None,) * 7 + ("flag", None)

        def get_integer(self, vrs):
            self.typed_calls += 1
            return super().get_integer(vrs)

        def get_boolean(self, vrs):
            self.typed_calls += 1
            return super().get_boolean(vrs)

        def get_real(self, vrs):
            self.python_calls += 1
            return super().get_real(vrs)

        def set_real(self, vrs, values):
            self.python_calls += 1
            for vr, value in zip(vrs, values):
                if vr == 0 and not -1.0 < value < 1.0:
                    raise ValueError(f"a = {value} is outside (-1, 1)")
            super().set_real(vrs, values)

        def do_step(self, current_time, step_size):
            self.y = self.a + self.b
            return True
''')
A, B, FY, FZ, FW, CALLS, FN, FFLAG, TYPED = range(9)


@pytest.fixture(scope="module")
def fast_probe(tmp_path_factory):
    from pythonfmu.builder import FmuBuilder

    root = tmp_path_factory.mktemp("fast_probe")
    wrapper = compile_wrapper(root / "build")
    script = root / "src" / "FastProbe.py"
    script.parent.mkdir()
    script.write_text(FAST_PROBE)
    raw = FmuBuilder.build_FMU(script, dest=root / "raw")
    sys.modules.pop("FastProbe", None)
    while str(script.parent) in sys.path:
        sys.path.remove(str(script.parent))
    fmu = root / "FastProbe.fmu"
    with zipfile.ZipFile(raw) as zin, zipfile.ZipFile(fmu, "w") as zout:
        for item in zin.infolist():
            if not item.filename.startswith("binaries/"):
                zout.writestr(item, zin.read(item))
        zout.write(wrapper, "binaries/linux64/FastProbe.so")
    unzipdir = fmpy.extract(fmu, unzipdir=root / "unzipped")
    md = fmpy.read_model_description(fmu, validate=False)
    slave = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir, modelIdentifier="FastProbe", instanceName="fast")
    slave.instantiate(callbacks=make_callbacks())
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    yield slave
    slave.freeInstance()


def test_fast_paths_read_and_store_the_attributes_without_python(fast_probe):
    fmu = fast_probe
    calls = fmu.getInteger([CALLS])[0]
    fmu.setReal([A], [0.5])  # inside (lo, hi): stored by the wrapper
    fmu.doStep(0.0, 0.1)
    assert fmu.getReal([A, FY]) == [0.5, 0.5]
    assert fmu.getInteger([CALLS])[0] == calls  # neither set_real nor get_real was called


def test_integers_and_booleans_in_the_tables_are_read_without_python(fast_probe):
    fmu = fast_probe
    typed = fmu.getReal([TYPED])[0]
    assert fmu.getInteger([FN]) == [4] and fmu.getBoolean([FFLAG]) == [True]
    assert fmu.getReal([TYPED])[0] == typed  # neither get_integer nor get_boolean was called
    fmu.getInteger([CALLS])  # not in the table: get_integer
    assert fmu.getReal([TYPED])[0] == typed + 1


def test_fast_paths_leave_everything_else_to_the_slave(fast_probe):
    fmu = fast_probe
    calls = fmu.getInteger([CALLS])[0]
    assert fmu.getReal([FZ]) == [7.5]  # no attribute in the table: get_real
    assert fmu.getReal([FW]) == [2.5]  # the attribute is a str: get_real converts it as pythonfmu does
    fmu.setReal([B], [3.0])  # not in the inputs table: set_real
    assert fmu.getInteger([CALLS])[0] == calls + 3
    # outside (lo, hi): set_real decides, here it refuses; values before it in the call are set
    with pytest.raises(FMICallException) as info:
        fmu.setReal([A, A], [-0.25, 2.0])
    assert info.value.status == 3 and messages("fast")[-1] == "ValueError: a = 2.0 is outside (-1, 1)"
    assert fmu.getReal([A]) == [-0.25]
    fmu.doStep(0.1, 0.1)
    assert fmu.getReal([FY, A]) == [2.75, -0.25]
