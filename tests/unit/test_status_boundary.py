"""The FMU adapter's status boundary (orchestrator/fmu.py), without an FMU.

Every FMI function the adapter calls is replaced by a ctypes callback that returns a status the
test chooses, so that each call is seen returning each fmi2Status, with the GIL held or released
(the compiled loop's calls of the same functions: tests/unit/test_compiled_loop.py).
The rule is FMI 2.0's: OK and Warning are success, anything worse raises one FmiCallError naming
the function and the status; after Error fmi2Terminate is not called, after Fatal
fmi2FreeInstance is not either.
"""
from __future__ import annotations

import ctypes
import zipfile
from ctypes import POINTER, c_char_p, c_double, c_int, c_size_t, c_uint, c_void_p

import pytest

from orchestrator.errors import (
    DISCARD,
    ERROR,
    FATAL,
    OK,
    PENDING,
    WARNING,
    WORST_SUCCESS,
    FmiCallError,
    SimulationEnded,
)
from orchestrator.fmu import FmuComponent
from orchestrator.modeldescription import ModelInfo, VariableInfo

INSTANCE = 0x5EED  # what the fake fmi2Instantiate returns; only passed back, never dereferenced
_VALUES = {"Real": (c_double, 1.5), "Integer": (c_int, 7), "Boolean": (c_int, 1), "String": (c_char_p, "on")}


class FakeBinary:
    """The FMI 2.0 functions the adapter binds, as ctypes callbacks: ``status[name]`` is what
    ``name`` returns (OK by default); ``called`` lists the calls; ``values`` holds the variables
    by value reference."""

    def __init__(self):
        self.status: dict[str, int] = {}
        self.called: list[str] = []
        self.values = {0: 0.0, 1: 0, 2: 0, 3: b""}
        self._keep = []

        def fn(name, restype, *argtypes, body=None):
            def call(*args):
                self.called.append(name)
                if body is not None:
                    body(*args)
                return self.status.get(name, OK) if restype is c_int else None
            cb = ctypes.CFUNCTYPE(restype, *argtypes)(call)
            self._keep.append(cb)
            setattr(self, name, cb)

        def instantiate(*args):
            self.called.append("fmi2Instantiate")
            return INSTANCE
        cb = ctypes.CFUNCTYPE(c_void_p, c_char_p, c_int, c_char_p, c_char_p, c_void_p, c_int, c_int)(instantiate)
        self._keep.append(cb)
        self.fmi2Instantiate = cb
        fn("fmi2FreeInstance", None, c_void_p)
        fn("fmi2SetupExperiment", c_int, c_void_p, c_int, c_double, c_double, c_int, c_double)
        for name in ("fmi2EnterInitializationMode", "fmi2ExitInitializationMode", "fmi2Terminate"):
            fn(name, c_int, c_void_p)
        fn("fmi2DoStep", c_int, c_void_p, c_double, c_double, c_int)
        for t, (ctype, _) in _VALUES.items():
            def get(c, vrs, n, out, ctype=ctype):
                for i in range(n):
                    out[i] = self.values[vrs[i]]

            def set_(c, vrs, n, values):
                for i in range(n):
                    self.values[vrs[i]] = values[i]
            fn(f"fmi2Get{t}", c_int, c_void_p, POINTER(c_uint), c_size_t, POINTER(ctype), body=get)
            fn(f"fmi2Set{t}", c_int, c_void_p, POINTER(c_uint), c_size_t, POINTER(ctype), body=set_)

    def report_status(self, terminated: bool, last_successful_time: float) -> None:
        """Add fmi2GetBooleanStatus(fmi2Terminated) and fmi2GetRealStatus(fmi2LastSuccessfulTime)
        (an FMU that can end the simulation; without them the adapter never learns of it)."""
        self.terminated, self.last_successful_time = terminated, last_successful_time

        def boolean(c, kind, out):
            self.called.append("fmi2GetBooleanStatus")
            out[0] = int(self.terminated) if kind == 3 else 0
            return self.status.get("fmi2GetBooleanStatus", OK)

        def real(c, kind, out):
            self.called.append("fmi2GetRealStatus")
            out[0] = self.last_successful_time if kind == 2 else 0.0
            return self.status.get("fmi2GetRealStatus", OK)
        for name, body, ctype in (("fmi2GetBooleanStatus", boolean, c_int), ("fmi2GetRealStatus", real, c_double)):
            cb = ctypes.CFUNCTYPE(c_int, c_void_p, c_int, POINTER(ctype))(body)
            self._keep.append(cb)
            setattr(self, name, cb)


def _on_fake(monkeypatch, tmp_path, binary: FakeBinary, hosts_python: bool, variables) -> FmuComponent:
    """An FmuComponent whose binary is ``binary`` (its archive holds only a description)."""
    def load(self):
        self._dll, self._hosts_python = binary, hosts_python
    monkeypatch.setattr(FmuComponent, "_load_binary", load)
    monkeypatch.setattr(FmuComponent, "_unload_binary", lambda self: binary.called.append("unload"))
    fmu = tmp_path / "Fake.fmu"
    with zipfile.ZipFile(fmu, "w") as zf:
        zf.writestr("modelDescription.xml", "<fmiModelDescription/>")
    return FmuComponent("fake", fmu, ModelInfo("Fake", "{fake}", variables, {}))


@pytest.fixture(params=[False, True], ids=["gil-released", "gil-held"])
def component(request, monkeypatch, tmp_path):
    """(FmuComponent on a FakeBinary, the FakeBinary): instantiated, in initialization mode."""
    hosts_python = request.param
    binary = FakeBinary()
    variables = {f"v{t}": VariableInfo(f"v{t}", vr, t, "parameter", "tunable") for vr, t in enumerate(_VALUES)}
    c = _on_fake(monkeypatch, tmp_path, binary, hosts_python, variables)
    c.instantiate(0.0, 1.0)
    yield c, binary
    c.free()


def _calls(c: FmuComponent):
    """(FMI function, a call of the adapter that makes it) for every function the adapter checks."""
    calls = [("fmi2EnterInitializationMode", c.enter_initialization_mode),
             ("fmi2ExitInitializationMode", c.exit_initialization_mode),
             ("fmi2DoStep", lambda: c.do_step(0.0, 0.1))]
    for t, (_, value) in _VALUES.items():
        get, set_ = c.getter([f"v{t}"]), c.setter([f"v{t}"])
        calls += [(f"fmi2Set{t}", lambda set_=set_, value=value: set_([value])), (f"fmi2Get{t}", get)]
    return calls


def test_the_threshold_is_fmi_2s():
    assert (WORST_SUCCESS, WARNING, ERROR, FATAL) == (1, 1, 3, 4)


@pytest.mark.parametrize("status", range(OK, PENDING + 1))
def test_every_call_raises_exactly_for_a_status_worse_than_warning(component, status):
    c, binary = component
    for function, call in _calls(c):
        binary.status = {function: status}
        if status > WARNING:
            with pytest.raises(FmiCallError) as info:
                call()
            assert (info.value.function, info.value.status) == (function, status), function
        else:
            call()
        assert binary.called[-1] == function
    binary.status = {"fmi2Terminate": status}
    if status >= ERROR:
        c.terminate()  # FMI 2.0: not after Error or Fatal
        assert "fmi2Terminate" not in binary.called
    elif status > WARNING:
        with pytest.raises(FmiCallError) as info:
            c.terminate()
        assert (info.value.function, info.value.status) == ("fmi2Terminate", status)
    else:
        c.terminate()
        assert binary.called[-1] == "fmi2Terminate"
    c.free()
    assert ("fmi2FreeInstance" in binary.called) == (status < FATAL)
    assert ("unload" in binary.called) == (status < FATAL)


def test_values_pass_both_ways(component):
    c, binary = component
    for t, (_, value) in _VALUES.items():
        c.setter([f"v{t}"])([value])
        got = c.getter([f"v{t}"])()
        assert got == [True if t == "Boolean" else value], t


def test_setup_experiment_is_checked(monkeypatch, tmp_path):
    binary = FakeBinary()
    binary.status["fmi2SetupExperiment"] = ERROR
    c = _on_fake(monkeypatch, tmp_path, binary, False, {})
    with pytest.raises(FmiCallError) as info:
        c.instantiate(0.0, None)
    assert (info.value.function, info.value.status) == ("fmi2SetupExperiment", ERROR)
    c.terminate()  # after Error: not called
    c.free()
    assert "fmi2Terminate" not in binary.called and "fmi2FreeInstance" in binary.called


@pytest.mark.parametrize("bad", [["x"], [], [1.0, 2.0]], ids=["not-a-number", "too-few", "too-many"])
def test_values_that_cannot_be_passed_are_fatal_and_not_passed(component, bad):
    c, binary = component
    set_real = c.setter(["vReal"])
    before = len(binary.called)
    with pytest.raises(FmiCallError) as info:
        set_real(bad)
    assert (info.value.function, info.value.status) == ("fmi2SetReal", FATAL)
    assert binary.called[before:] == []


def test_an_integer_beyond_32_bits_is_refused_without_a_call(component):
    c, binary = component
    before = len(binary.called)
    with pytest.raises(FmiCallError) as info:
        c.setter(["vInteger"])([2 ** 31])
    assert (info.value.function, info.value.status) == ("fmi2SetInteger", ERROR)
    assert "outside the range of fmi2Integer" in str(info.value) and binary.called[before:] == []


def test_a_getter_of_mixed_types_keeps_the_order_and_checks_each_call(component):
    # the controller's outputs: Reals with an Integer and a Boolean among them (one call per type)
    c, binary = component
    binary.values.update({0: 2.5, 1: -3, 2: 0})
    get = c.getter(["vBoolean", "vReal", "vInteger", "vReal"])
    assert get() == [False, 2.5, -3, 2.5]
    binary.values[2] = 1
    assert get() == [True, 2.5, -3, 2.5]
    for function in ("fmi2GetReal", "fmi2GetInteger", "fmi2GetBoolean"):
        binary.status = {function: ERROR}
        with pytest.raises(FmiCallError) as info:
            get()
        assert (info.value.function, info.value.status) == (function, ERROR)
    binary.status = {}


def test_a_discard_with_fmi2terminated_ends_the_simulation_at_the_last_successful_time(component):
    c, binary = component
    binary.report_status(terminated=True, last_successful_time=0.05)
    binary.status = {"fmi2DoStep": DISCARD}
    with pytest.raises(SimulationEnded) as info:
        c.do_step(0.0, 0.1)
    assert (info.value.function, info.value.status, info.value.time) == ("fmi2DoStep", DISCARD, 0.05)
    assert binary.called[-3:] == ["fmi2DoStep", "fmi2GetBooleanStatus", "fmi2GetRealStatus"]
    binary.status["fmi2GetRealStatus"] = DISCARD  # no time given: the run ends where the step began
    with pytest.raises(SimulationEnded) as info:
        c.do_step(0.0, 0.1)
    assert info.value.time is None
    c.terminate()  # FMI 2.0: allowed after a Discard
    assert binary.called[-1] == "fmi2Terminate"


@pytest.mark.parametrize("case", ["not-terminated", "status-fails", "no-status-functions"])
def test_a_discard_the_fmu_does_not_call_the_end_is_the_failure_it_is(component, case):
    c, binary = component
    if case != "no-status-functions":
        binary.report_status(terminated=case != "not-terminated", last_successful_time=0.05)
    if case == "status-fails":
        binary.status["fmi2GetBooleanStatus"] = ERROR
    binary.status["fmi2DoStep"] = DISCARD
    with pytest.raises(FmiCallError) as info:
        c.do_step(0.0, 0.1)
    assert type(info.value) is FmiCallError and (info.value.function, info.value.status) == ("fmi2DoStep", DISCARD)
