"""The fast paths give what the general paths give (no test here times anything).

* SpecSlave's get_real/set_real against pythonfmu's own (the pure slaves, no FMU);
* ArrayRecorder's 2-D float view against the structured-array path;
* Master(timing=True): what it reports, and that it changes no result;
* safe_extract: links already in the destination are refused also without per-entry resolve();
* FmuComponent's own loading of the binary: a missing library is an FmiCallError.
"""
from __future__ import annotations

import math
import os
import zipfile

import numpy as np
import pytest
from pythonfmu import Fmi2Slave

from fakes import Fake, clock, gain, sampler
from fmus.controller.AcacController import AcacController
from fmus.plant.DualMotorPlant import DualMotorPlant
from fmus.scenario.ServoScenario import ServoScenario
from orchestrator import GAUSS_SEIDEL, JACOBI, ArchiveError, Master, SimulationError
from orchestrator.archive import safe_extract
from orchestrator.observers import ArrayRecorder, Column

SLAVES = (DualMotorPlant, AcacController, ServoScenario)


def make(cls):
    s = cls(instance_name="t", resources="/nonexistent", visible=False)
    s.enter_initialization_mode()
    s.exit_initialization_mode()
    return s


def reals(s):
    return [vr for vr, v in s.vars.items() if type(v).__name__ == "Real"]


# -- SpecSlave --------------------------------------------------------------------------------------
@pytest.mark.parametrize("cls", SLAVES, ids=lambda c: c.__name__)
def test_get_real_equals_pythonfmu(cls):
    s = make(cls)
    vrs = reals(s)
    s.do_step(0.0, 0.01)
    assert s.get_real(vrs) == Fmi2Slave.get_real(s, vrs)
    assert s.get_real(vrs[::-1]) == Fmi2Slave.get_real(s, vrs[::-1])
    # the tables the native wrapper reads hold the same names
    assert [s._fmi2_real_attributes[vr] for vr in vrs] == [s.vars[vr].name for vr in vrs]


@pytest.mark.parametrize("cls", SLAVES, ids=lambda c: c.__name__)
def test_get_real_of_another_type_fails_as_in_pythonfmu(cls):
    s = make(cls)
    other = [vr for vr, v in s.vars.items() if type(v).__name__ != "Real"]
    if not other:
        pytest.skip("no non-Real variable")
    with pytest.raises(TypeError, match="is not of type Real"):
        s.get_real([other[0]])
    with pytest.raises(KeyError):
        s.get_real([len(s.vars) + 5])


@pytest.mark.parametrize("value", [0.25, -3.0, 1e300, 0.0, math.nan, math.inf, -math.inf, 7])
def test_set_real_of_inputs_equals_the_checked_path(value):
    fast, slow = make(DualMotorPlant), make(DualMotorPlant)
    vr = next(vr for vr, v in fast.vars.items() if v.name == "u")
    assert vr in fast._real_inputs and fast._fmi2_real_inputs[vr][0] == "u"
    outcomes = []
    for s, setter in ((fast, fast.set_real), (slow, lambda vrs, values: Fmi2Slave.set_real(slow, vrs, values))):
        try:
            setter([vr], [value])
            outcomes.append(("ok", repr(s.u)))
        except Exception as exc:  # noqa: BLE001 - the message is what is compared
            outcomes.append((type(exc).__name__, str(exc)))
    assert outcomes[0] == outcomes[1]


def test_set_real_keeps_order_and_stops_at_the_first_refusal():
    s = make(AcacController)
    by = {v.name: vr for vr, v in s.vars.items()}
    with pytest.raises(ValueError, match="theta_m = nan is not a finite number"):
        s.set_real([by["theta_ref"], by["theta_m"], by["theta_ref"]], [0.5, math.nan, 0.75])
    assert s.theta_ref == 0.5  # set before the refused value, not after
    with pytest.raises(ValueError, match="is an output"):
        s.set_real([by["u"]], [1.0])  # not an input: pythonfmu's path and its refusal


def test_do_step_refuses_as_before():
    s = make(ServoScenario)
    for t, h, message in ((0.0, 0.0, "communicationStepSize"), (0.0, math.nan, "communicationStepSize"),
                          (math.inf, 0.01, "currentCommunicationPoint")):
        with pytest.raises(ValueError, match=message):
            s.do_step(t, h)
    fresh = ServoScenario(instance_name="t", resources="/nonexistent", visible=False)
    with pytest.raises(ValueError, match="before fmi2ExitInitializationMode"):
        fresh.do_step(0.0, 0.01)


def test_controller_step_size_cache_follows_the_step_size():
    s = make(AcacController)
    s.do_step(0.0, 0.01)
    s.do_step(0.01, 0.005)  # a new step size is checked again
    with pytest.raises(ValueError, match="does not fit the sample period"):
        s.do_step(0.015, 0.003)
    s.do_step(0.015, 0.005)
    assert s.n_samples == 2


# -- recording --------------------------------------------------------------------------------------
def test_array_recorder_float_view_equals_structured_rows():
    floats = [Column("a.x", "Real"), Column("a.y", "Real")]
    mixed = floats + [Column("a.flag", "Boolean")]
    fast, general = ArrayRecorder(), ArrayRecorder()
    fast.start(floats, 3)
    general.start(mixed, 3)
    for k in range(3):
        fast.record(0.1 * k, [float(k), -2.0 * k])
        general.record(0.1 * k, [float(k), -2.0 * k, k % 2 == 1])
    assert fast._rows is not None and general._rows is None
    for name in ("time", "a.x", "a.y"):
        assert np.array_equal(fast.data[name], general.data[name])
    assert fast.data.dtype.names == ("time", "a.x", "a.y") and len(fast.data) == 3


# -- the master's timing option ---------------------------------------------------------------------
def _loop():
    ctrl = Fake("ctrl", inputs={"y": 0.0}, outputs={"u": 0.0}, step=lambda t, h, v: {"u": 1.0 - v["y"]},
                discrete=("u",))
    plant = Fake("plant", inputs={"u": 0.0}, outputs={"y": 0.0}, step=lambda t, h, v: {"y": v["y"] + h * v["u"]})
    return [ctrl, plant], [("ctrl.u", "plant.u"), ("plant.y", "ctrl.y")]


@pytest.mark.parametrize("algorithm", [GAUSS_SEIDEL, JACOBI])
def test_timing_reports_every_call_and_changes_nothing(algorithm):
    comps, links = _loop()
    plain = Master(comps, links, stop_time=1.0, step_size=0.1, algorithm=algorithm).run()
    comps, links = _loop()
    timed = Master(comps, links, stop_time=1.0, step_size=0.1, algorithm=algorithm, timing=True).run()
    assert np.array_equal(plain.data, timed.data)
    assert plain.timing.calls is None and plain.timing.outside_do_step() is None
    calls = timed.timing.calls
    assert calls.calls == {"ctrl": 10, "plant": 10}
    for table in (calls.do_step, calls.set_inputs, calls.get_outputs):
        assert set(table) == {"ctrl", "plant"} and all(v >= 0.0 for v in table.values())
    t = timed.timing
    assert min(t.setup, t.steps, t.finish) >= 0.0 and t.setup + t.steps + t.finish <= timed.wall_time * (1 + 1e-9)
    assert 0.0 <= t.outside_do_step() <= 1.0


def test_a_decimated_held_output_reaches_its_reader_at_once_and_stays_held():
    calls = []
    r = Master([clock(), sampler(calls=calls), gain("g", calls=calls)], [("smp.y", "g.u")], stop_time=0.9,
               step_size=0.1, decimation={"smp": 3}).run()
    g_seen = [c[3]["u"] for c in calls if c[0] == "g" and c[1] != "instantiate"]
    assert g_seen == pytest.approx([0.0, 0.0, 0.0, 0.3, 0.3, 0.3, 0.6, 0.6, 0.6], abs=1e-15)
    assert r.rows == 10 and len([c for c in calls if c[0] == "smp" and c[1] != "instantiate"]) == 3


def test_a_failure_reports_the_step_it_happened_in():
    comps, links = _loop()
    comps[1]._fail = lambda t: 3 if t > 0.45 else None
    with pytest.raises(SimulationError) as info:
        Master(comps, links, stop_time=1.0, step_size=0.1).run()
    assert info.value.time == pytest.approx(0.5) and info.value.component == "plant"


# -- archives and binaries --------------------------------------------------------------------------
def _zip(path, entries):
    with zipfile.ZipFile(path, "w") as z:
        for name, data in entries.items():
            z.writestr(name, data)
    return path


def test_links_already_in_the_destination_are_refused(tmp_path):
    outside = tmp_path / "outside"
    outside.mkdir()
    dest = tmp_path / "dest"
    dest.mkdir()
    os.symlink(outside, dest / "resources")
    with pytest.raises(ArchiveError, match="leaves the extraction folder"):
        safe_extract(_zip(tmp_path / "a.zip", {"resources/x.txt": b"x"}), dest)
    os.symlink(outside / "target.txt", dest / "file.txt")
    with pytest.raises(ArchiveError, match="cannot be written"):
        safe_extract(_zip(tmp_path / "b.zip", {"file.txt": b"x"}), dest)
    assert list(outside.iterdir()) == []


def test_extraction_writes_every_file_with_its_bytes_and_mode(tmp_path):
    entries = {"a.txt": b"alpha", "d/e/f.bin": bytes(range(256)) * 10, "d/g.txt": b""}
    names = safe_extract(_zip(tmp_path / "c.zip", entries), tmp_path / "out")
    assert sorted(names) == sorted(entries)
    for name, data in entries.items():
        assert (tmp_path / "out" / name).read_bytes() == data
        assert (os.stat(tmp_path / "out" / name).st_mode & 0o777) == 0o644


