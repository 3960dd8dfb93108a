"""Writes the SystemStructure.ssd of the paper's systems (section 4) from one description.

The four scenarios (step/sine x ACAC/FACAC), each in the default regime of Assumption 1 and in
the preloaded regime (``*_preloaded``, the plant parameter set ``PRELOADED``).  The SSDs differ only in the scenario's and the controller's parameters; writing them from
one table keeps their connectors and connections identical.  The .ssd files are committed
(they are the SSP sources ``dmservo build`` packs); ``tests/test_ssp.py`` fails when they differ
from what this script writes.  Run ``python ssp/generate.py`` after editing it.

Conventions (see ``ssp/README.md``): SSP 1.0 with the prefixes ssd:, ssc:, ssv:, osp: (libcosim
matches them literally), typed connectors with units, one inline parameter binding per component
whose ParameterSet name is the system's name (Ecos applies one named set), a DefaultExperiment
0..10 s, and the base step both as ``osp:FixedStepAlgorithm baseStepSize`` (libcosim needs it)
and as the step the project's master uses, and OMSimulator's own annotation on the System
(``oms:FixedStepMaster stepSize``), which it requires to import an SSP at all.
"""
from __future__ import annotations

import sys
from pathlib import Path

from lxml import etree

HERE = Path(__file__).resolve().parent
SSD = "http://ssp-standard.org/SSP1/SystemStructureDescription"
SSC = "http://ssp-standard.org/SSP1/SystemStructureCommon"
SSV = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
OSP = "http://opensimulationplatform.com/SSP/OSPAnnotations"
#: OMSimulator's annotation namespace: without its annotation on the System, OMSimulator (2.x)
#: refuses the SSP ("[NewSystem] internal error", then an uncaught std::logic_error)
OMS = "https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd"
NSMAP = {"ssd": SSD, "ssc": SSC, "ssv": SSV, "osp": OSP}

STOP_TIME = 10.0
#: controller sample period (s) and the base communication step: Ts/10.  A Jacobi master (fmpy's
#: runner, libcosim, Ecos) then adds 1 ms of loop delay instead of a whole sample (FINDINGS.md).
TS = 0.01
BASE_STEP = TS / 10

# (connector, kind, type, unit); unit None: the FMU variable's unit applies
SCENARIO = [("theta_ref", "output", "Real", "rad"), ("T_d", "output", "Real", "N.m")]
CONTROLLER = [("theta_ref", "input", "Real", "rad"), ("theta_m", "input", "Real", "rad"),
              ("u", "output", "Real", "V"), ("e", "output", "Real", "rad")] + [
    (n, "output", "Real", None) for n in ("f1_hat", "f2_hat", "g0_hat", "g1_hat", "u_gs", "u_i", "u_f")]
PLANT = [("u", "input", "Real", "V"), ("T_d", "input", "Real", "N.m")] + [
    (n, "output", "Real", u) for n, u in (
        ("theta_m", "rad"), ("omega_m", "rad/s"), ("theta_1", "rad"), ("theta_2", "rad"), ("omega_1", "rad/s"),
        ("omega_2", "rad/s"), ("i_1", "A"), ("i_2", "A"), ("tau_1", "N.m"), ("tau_2", "N.m"))]
CONNECTIONS = [("scenario", "theta_ref", "controller", "theta_ref"), ("plant", "theta_m", "controller", "theta_m"),
               ("controller", "u", "plant", "u"), ("scenario", "T_d", "plant", "T_d")]

STEP = {"reference": ("Integer", 0), "step_amplitude": ("Real", 1.0), "step_time": ("Real", 0.0),
        "disturbance": ("Real", 5.0), "disturbance_time": ("Real", 5.0)}
SINE = {"reference": ("Integer", 1), "sine_1_amplitude": ("Real", 1.0), "sine_1_omega": ("Real", 6.283185307179586),
        "sine_2_amplitude": ("Real", 1.0), "sine_2_omega": ("Real", 1.5707963267948966),
        "disturbance": ("Real", 8.0), "disturbance_time": ("Real", 5.0)}

#: name -> (description, scenario parameters, FACAC?, plant regime); the plant regime names a
#: parameter set of ``dmservo_plant.model.REGIMES`` ("alternating" = the plant's defaults)
SYSTEMS = {
    "step_acac": ("Unit step with a 5 N.m load disturbance at 5 s, ACAC (paper Fig. 4)", STEP, False, "alternating"),
    "step_facac": ("Unit step with a 5 N.m load disturbance at 5 s, FACAC (paper Fig. 4)", STEP, True, "alternating"),
    "sine_acac": ("Tracking sin(2 pi t) + sin(0.5 pi t), 8 N.m disturbance at 5 s, ACAC (paper Figs. 5, 6)", SINE, False,
                  "alternating"),
    "sine_facac": ("Tracking sin(2 pi t) + sin(0.5 pi t), 8 N.m disturbance at 5 s, FACAC (paper Figs. 7, 8)", SINE, True,
                   "alternating"),
}
for _name, (_desc, _scen, _ff, _) in list(SYSTEMS.items()):
    SYSTEMS[f"{_name}_preloaded"] = (_desc + "; preloaded regime (w = 50 N.m per motor, gears never open)",
                                     _scen, _ff, "preloaded")


def plant_parameters(regime: str) -> dict:
    """The plant's ParameterSet entries of a regime (empty for the defaults)."""
    from dmservo_plant.model import REGIMES

    return {k: ("Real", float(v)) for k, v in REGIMES[regime].items()}


def _e(parent, ns, tag, **attrib):
    return etree.SubElement(parent, f"{{{ns}}}{tag}", {k: str(v) for k, v in attrib.items()})


def _literal(type_: str, value) -> str:
    if type_ == "Boolean":
        return "true" if value else "false"
    return repr(value) if type_ == "Real" else str(value)


def _component(elements, name, model, connectors, parameters, set_name):
    comp = _e(elements, SSD, "Component", name=name, type="application/x-fmu-sharedlibrary",
              source=f"resources/{model}.fmu")
    conns = _e(comp, SSD, "Connectors")
    for cname, kind, type_, unit in connectors:
        c = _e(conns, SSD, "Connector", name=cname, kind=kind)
        t = _e(c, SSC, type_)
        if unit is not None:
            t.set("unit", unit)
    if parameters:
        binding = _e(_e(comp, SSD, "ParameterBindings"), SSD, "ParameterBinding")
        pset = _e(_e(binding, SSD, "ParameterValues"), SSV, "ParameterSet", version="1.0", name=set_name)
        params = _e(pset, SSV, "Parameters")
        for pname, (type_, value) in parameters.items():
            _e(_e(params, SSV, "Parameter", name=pname), SSV, type_, value=_literal(type_, value))


def _oms_annotation(system) -> None:
    """OMSimulator's annotation, the last child of the System (the SSD schema's order), in the form
    OMSimulator writes it; the other masters ignore an annotation type they do not know."""
    annotation = _e(_e(system, SSD, "Annotations"), SSC, "Annotation", type="org.openmodelica")
    oms = etree.SubElement(annotation, f"{{{OMS}}}Annotations", nsmap={"oms": OMS})
    _e(_e(oms, OMS, "SimulationInformation"), OMS, "FixedStepMaster", description="oms-ma",
       stepSize=f"{BASE_STEP:f}", relativeTolerance=f"{1e-4:f}")


def system_ssd(name: str) -> bytes:
    from dmservo_fmu_common.units import UNITS

    description, scenario, feedforward, regime = SYSTEMS[name]
    root = etree.Element(f"{{{SSD}}}SystemStructureDescription", nsmap=NSMAP, version="1.0", name=name,
                         generationTool="dmservo ssp/generate.py")
    system = _e(root, SSD, "System", name=name, description=description)
    elements = _e(system, SSD, "Elements")
    _component(elements, "scenario", "ServoScenario", SCENARIO, scenario, name)
    _component(elements, "controller", "AcacController", CONTROLLER,
               {"Ts": ("Real", TS), "feedforward": ("Boolean", feedforward)}, name)
    _component(elements, "plant", "DualMotorPlant", PLANT, plant_parameters(regime), name)
    connections = _e(system, SSD, "Connections")
    for se, sc, ee, ec in CONNECTIONS:
        _e(connections, SSD, "Connection", startElement=se, startConnector=sc, endElement=ee, endConnector=ec)
    _oms_annotation(system)
    units = _e(root, SSD, "Units")
    used = sorted({u for group in (SCENARIO, CONTROLLER, PLANT) for *_, u in group if u is not None})
    for unit in used:
        _e(_e(units, SSC, "Unit", name=unit), SSC, "BaseUnit", **UNITS[unit])
    experiment = _e(root, SSD, "DefaultExperiment", startTime="0.0", stopTime=repr(STOP_TIME))
    annotation = _e(_e(experiment, SSD, "Annotations"), SSC, "Annotation", type="com.opensimulationplatform")
    _e(_e(annotation, OSP, "Algorithm"), OSP, "FixedStepAlgorithm", baseStepSize=repr(BASE_STEP), numWorkerThreads="0")
    return etree.tostring(root, pretty_print=True, xml_declaration=True, encoding="UTF-8")


def main(argv: list[str]) -> int:
    check = "--check" in argv
    stale = []
    for name in SYSTEMS:
        path = HERE / name / "SystemStructure.ssd"
        data = system_ssd(name)
        if path.exists() and path.read_bytes() == data:
            continue
        stale.append(path)
        if not check:
            path.parent.mkdir(exist_ok=True)
            path.write_bytes(data)
    for path in stale:
        print(f"{'stale' if check else 'wrote'} {path.relative_to(HERE.parent)}")
    return 1 if check and stale else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
