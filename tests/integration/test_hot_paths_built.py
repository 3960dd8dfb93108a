"""The fast paths give what the general paths give (no test here times anything).

On the built FMUs; the tests that build nothing are in ``tests/unit/test_hot_paths.py``.
"""
from __future__ import annotations

import shutil
import zipfile

import pytest

from orchestrator import Master, SimulationError
from orchestrator.archive import safe_extract


@pytest.mark.integration
def test_a_missing_binary_is_reported_as_such(built_fmus, tmp_path):
    from orchestrator import FmuComponent

    src = built_fmus["ServoScenario"]
    broken = tmp_path / "ServoScenario.fmu"
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(broken, "w") as zout:
        for item in zin.infolist():
            if not item.filename.startswith("binaries/"):
                zout.writestr(item, zin.read(item))
    with pytest.raises(SimulationError) as info:
        Master([FmuComponent("scenario", broken)], [], stop_time=0.1, step_size=0.1).run()
    assert (info.value.function, info.value.phase) == ("loading the binary", "instantiation")
    shutil.rmtree(tmp_path)


# -- the adapter's accessors (ctypes) on the plant -------------------------------------------------
def _plant(built_fmus):
    from orchestrator import FmuComponent

    c = FmuComponent("plant", built_fmus["DualMotorPlant"])
    c.instantiate(0.0, None)
    c.enter_initialization_mode()
    c.exit_initialization_mode()
    return c


@pytest.mark.integration
def test_accessors_pass_values_and_report_refusals(built_fmus):
    from orchestrator import FmiCallError

    c = _plant(built_fmus)
    try:
        outputs = [n for n, v in c.variables.items() if v.causality == "output"]
        get, set_ = c.getter(outputs), c.setter(["u", "T_d"])
        set_([10.0, True])  # a bool is a number for a Real
        c.do_step(0.0, 0.01)
        values = get()
        assert len(values) == 10 and all(type(v) is float for v in values)
        assert values[outputs.index("theta_m")] != 0.0
        for bad in (["x", 0.0], [1.0], [1.0, 2.0, 3.0]):
            with pytest.raises(FmiCallError) as info:
                set_(bad)
            assert (info.value.function, info.value.status) == ("fmi2SetReal", 4)
        with pytest.raises(FmiCallError) as info:
            c.do_step(0.5, 0.01)  # not where the plant is: the FMU refuses
        assert (info.value.function, info.value.status) == ("fmi2DoStep", 3)
        assert "steps must be contiguous" in c.last_log_message()
    finally:
        c.free()


@pytest.mark.integration
def test_a_freed_component_is_not_kept_alive_by_its_accessors(built_fmus):
    import gc
    import weakref

    c = _plant(built_fmus)
    get = c.getter(["theta_m"])
    c.do_step(0.0, 0.01)
    get()
    c.terminate()
    c.free()
    ref = weakref.ref(c)
    del c, get
    gc.collect()
    assert ref() is None


@pytest.mark.integration
def test_model_descriptions_read_again_are_equal_and_independent(built_fmus, tmp_path):
    from orchestrator import read_model_info

    src = built_fmus["ServoScenario"]
    first, again = read_model_info(src), read_model_info(shutil.copy(src, tmp_path / "copy.fmu"))
    assert first == again and first.variables is not again.variables
    again.variables.clear()
    assert read_model_info(src).variables == first.variables
    folder = tmp_path / "unzipped"
    safe_extract(src, folder)
    assert read_model_info(folder) == first
    xml = folder / "modelDescription.xml"
    assert first.guid in xml.read_text()
    xml.write_text(xml.read_text().replace(first.guid, "{00000000-0000-0000-0000-000000000000}"))
    changed = read_model_info(folder)  # other bytes: parsed anew
    assert changed.guid == "{00000000-0000-0000-0000-000000000000}" and changed.variables == first.variables
