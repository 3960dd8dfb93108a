"""``dmservo swap``: a component's FMU replaced, connected by variable names.

On the built FMUs; the tests that build nothing are in ``tests/unit/test_swap.py``.
"""
from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from lxml import etree
from test_swap import ACAC_DIAGNOSTICS, ROOT  # noqa: F401 (fixtures)

#: the PI's tracking after the first second in sine_facac (measured: RMS 0.076 rad, max 0.197 rad)
PI_RMS, PI_MAX = 0.1, 0.25


# ------------------------------------------------------------------------------------------------
# The command, on the built SSP, with pythonfmu controllers
# ------------------------------------------------------------------------------------------------
def _dmservo(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "dmservo.cli", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=600)


def _pythonfmu(source: str, name: str, out: Path) -> Path:
    from pythonfmu.builder import FmuBuilder

    script = out / f"{name}.py"
    script.write_text(source)
    return FmuBuilder.build_FMU(script, dest=out)


@pytest.fixture(scope="module")
def ssp(built_fmus) -> Path:
    return next(iter(built_fmus.values())).parent.parent / "ssp" / "sine_facac.ssp"


@pytest.fixture(scope="module")
def controllers(tmp_path_factory) -> dict[str, Path]:
    """The example's PI controller, and variants of it that cannot replace the ACAC controller."""
    out = tmp_path_factory.mktemp("pythonfmu")
    pi = (ROOT / "examples" / "PiController.py").read_text()
    variants = {
        "PiController": pi,
        # u an Integer: the plant's u is a Real
        "IntegerU": pi.replace("class PiController", "class IntegerU").replace(
            "from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Real",
            "from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Integer, Real").replace(
            '        for name, text in outputs.items():\n            self.register_variable(Real(',
            '        for name, text in outputs.items():\n            self.register_variable((Integer if name == "u" '
            'else Real)('),
        # theta_m an output: the plant drives it
        "OutputThetaM": pi.replace("class PiController", "class OutputThetaM").replace(
            'inputs = {"theta_ref": "reference angle theta_r, rad", "theta_m": "measured load angle theta_m, rad"}',
            'inputs = {"theta_ref": "reference angle theta_r, rad"}').replace(
            'outputs = {"u":', 'outputs = {"theta_m": "an output here", "u":'),
        # outputs without initial="exact": pythonfmu 0.7 then writes an FMU that fails validation
        "NoInitial": pi.replace("class PiController", "class NoInitial").replace(
            "initial=Fmi2Initial.exact, ", ""),
    }
    assert all(v != pi for k, v in variants.items() if k != "PiController")
    return {name: _pythonfmu(source, name, out) for name, source in variants.items()}


def _entries(path: Path) -> dict[str, bytes]:
    with zipfile.ZipFile(path) as z:
        return {i.filename: z.read(i) for i in z.infolist()}


def test_the_pi_controller_swapped_in_drops_connectors_says_which_and_tracks(ssp, controllers, tmp_path):
    out = tmp_path / "sine_pi.ssp"
    r = _dmservo("swap", str(ssp), "controller", str(controllers["PiController"]), "-o", str(out))
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0] == "sine_facac.ssp: component 'controller': resources/AcacController.fmu -> resources/PiController.fmu"
    assert f"  dropped connectors (PiController has no such variable): {', '.join(ACAC_DIAGNOSTICS)}" in lines
    assert "  dropped parameter values (PiController has no such variable): feedforward" in lines
    assert "  parameter values kept: Ts" in lines
    assert any(line.startswith("  warning: PiController declares no unit for theta_ref [rad]") for line in lines)
    assert lines[-1] == f"{out}: written; validated: 0 errors, 0 warnings"
    # the other FMUs are the same bytes; the ACAC FMU is gone
    old, new = _entries(ssp), _entries(out)
    assert set(old) - set(new) == {"resources/AcacController.fmu"}
    assert set(new) - set(old) == {"resources/PiController.fmu"}
    assert all(old[n] == new[n] for n in set(old) & set(new) - {"SystemStructure.ssd"})
    ssd = etree.fromstring(new["SystemStructure.ssd"])
    ns = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription"}
    comp = ssd.find("ssd:System/ssd:Elements/ssd:Component[@name='controller']", ns)
    assert [c.get("name") for c in comp.findall("ssd:Connectors/ssd:Connector", ns)] == ["theta_ref", "theta_m", "u", "e"]
    assert _dmservo("validate", str(out)).returncode == 0

    from orchestrator import simulate

    d = simulate(out).data
    e = (d["plant.theta_m"] - d["scenario.theta_ref"])[d["time"] > 1.0]
    rms, worst = float(np.sqrt(np.mean(e ** 2))), float(np.abs(e).max())
    assert rms < PI_RMS and worst < PI_MAX, (rms, worst)
    # the PI samples at Ts: u changes only in the row after a sample instant (as the C PID's, test_swap_fmus.py)
    changes = np.flatnonzero(np.diff(d["controller.u"])) + 1
    k = (d["time"][changes] - 0.001) / 0.01
    assert len(changes) > 900 and np.allclose(k, np.round(k), rtol=0, atol=1e-6)


@pytest.mark.parametrize("model, says", [
    ("IntegerU", "connection controller.u -> plant.u: type: IntegerU's u is Integer, plant.u is Real"),
    ("OutputThetaM", "connection plant.theta_m -> controller.theta_m: causality: OutputThetaM's theta_m is an output, "
                     "the connection needs an input"),
    ("NoInitial", "the result does not validate: error: component 'controller' (resources/NoInitial.fmu): "
                  "ModelStructure/InitialUnknowns does not contain the expected set of variables."),
])
def test_a_controller_that_cannot_connect_is_refused_and_nothing_is_written(ssp, controllers, tmp_path, model, says):
    out = tmp_path / "swapped.ssp"
    r = _dmservo("swap", str(ssp), "controller", str(controllers[model]), "-o", str(out))
    assert r.returncode == 1 and r.stdout == ""
    assert r.stderr.startswith(f"dmservo swap: error: swap of {model}.fmu into sine_facac.ssp as 'controller': refused")
    assert says in r.stderr, r.stderr
    if model == "NoInitial":
        assert "declare each output with initial=Fmi2Initial.exact" in r.stderr
    assert list(tmp_path.iterdir()) == []  # no output, no partial file


def test_the_output_is_never_an_input(ssp, controllers, tmp_path):
    copy = tmp_path / "sine_facac.ssp"
    copy.write_bytes(ssp.read_bytes())
    before = copy.read_bytes()
    link = tmp_path / "link.ssp"
    os.symlink(copy, link)
    for target in (copy, link, controllers["PiController"]):
        r = _dmservo("swap", str(copy), "controller", str(controllers["PiController"]), "-o", str(target))
        assert r.returncode == 1 and "the swap reads; give another file name" in r.stderr, r.stderr
    assert copy.read_bytes() == before


def test_a_catalogue_name_is_its_built_ssp(ssp, controllers, tmp_path):
    out = tmp_path / "x.ssp"
    build_dir = ssp.parent.parent
    r = _dmservo("swap", "sine_facac", "controller", str(controllers["PiController"]), "-o", str(out),
                 "--build-dir", str(build_dir))
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("sine_facac.ssp: component 'controller'") and out.is_file()


def test_an_unpacked_system_with_an_ssv_file_loses_the_dropped_values_there(ssp, controllers, tmp_path):
    """The controller's parameter set moved into controller.ssv of an unpacked SSP folder."""
    folder = tmp_path / "sine_facac"
    with zipfile.ZipFile(ssp) as z:
        z.extractall(folder)
    ns = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
          "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues"}
    tree = etree.parse(str(folder / "SystemStructure.ssd"))
    binding = tree.find(".//ssd:Component[@name='controller']/ssd:ParameterBindings/ssd:ParameterBinding", ns)
    values = binding.find("ssd:ParameterValues", ns)
    (folder / "controller.ssv").write_bytes(etree.tostring(values.find("ssv:ParameterSet", ns), xml_declaration=True,
                                                           encoding="UTF-8"))
    binding.remove(values)
    binding.set("source", "controller.ssv")
    tree.write(str(folder / "SystemStructure.ssd"), xml_declaration=True, encoding="UTF-8")
    assert _dmservo("validate", str(folder)).returncode == 0

    out = tmp_path / "out.ssp"
    r = _dmservo("swap", str(folder), "controller", str(controllers["PiController"]), "-o", str(out))
    assert r.returncode == 0, r.stderr
    assert "  dropped parameter values (PiController has no such variable): feedforward" in r.stdout.splitlines()
    ssv = etree.fromstring(_entries(out)["controller.ssv"])
    assert [p.get("name") for p in ssv.findall("ssv:Parameters/ssv:Parameter", ns)] == ["Ts"]
    r = _dmservo("swap", str(folder), "controller", str(controllers["PiController"]), "-o", str(folder / "x.ssp"))
    assert r.returncode == 1 and "is inside the system folder the swap reads" in r.stderr
