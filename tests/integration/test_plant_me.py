"""DualMotorPlant.fmu as FMI 2.0 Model Exchange: a solver and an event handler we did
not write (fmpy's CVode and Euler, scipy's solve_ivp) integrate the plant through the ME
functions, against the co-simulation FMU and the solve_ivp reference."""
from __future__ import annotations

import json
import re
import shutil
import subprocess
import zipfile
from ctypes import POINTER, c_double, c_int, c_size_t, c_void_p
from xml.etree import ElementTree as ET

import numpy as np
import pytest
from fmpy import simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import fmi2Error
from fmpy.validation import validate_fmu
from test_plant_model import accuracy_scenario

from dmservo.studies import closed_loop
from fmu_harness import HAVE_NATIVE_WRAPPER, LoggedModel, LoggedSlave, unpack
from fmus.controller.law import AcacLaw, AcacParameters
from fmus.plant import reference
from fmus.plant.model import STATE_NAMES, PlantParameters, preloaded_state
from fmus.scenario.signals import ScenarioParameters, disturbance
from fmus.scenario.signals import reference as theta_reference
from me_stepper import ModelExchangeStepper
from ssp import catalogue

pytestmark = [pytest.mark.integration,
              pytest.mark.skipif(not HAVE_NATIVE_WRAPPER, reason="Model Exchange is the project's wrapper's")]

H = 0.01  # s, the inputs' hold interval of the accuracy scenario
ACCURACY_VS_REFERENCE = 1e-6  # rad in theta_m, the plant's accuracy requirement (CVode, solve_ivp)
CVODE_RTOL = 1e-10  # fmpy's CVode: atol = rtol * nominal (1.0)
EULER_STEP = 1e-4  # s: fmpy's Euler steps from output point to output point
EULER_T = 6.0  # s: the scenario through the 5 N.m load step at 5 s (10 s costs 40 s here)
EULER_TOLERANCE = 1e-2  # rad: first order, no event location (measured 5.5e-3 over 10 s)
CLOSED_LOOP_AGREEMENT = 1e-6  # rad, ME plant under solve_ivp vs the co-simulation plant


@pytest.fixture(scope="module")
def plant_dir(built_fmus, tmp_path_factory):
    return unpack(built_fmus["DualMotorPlant"], tmp_path_factory.mktemp("plant_me"))


def _held_inputs(times, u, T_d):
    """fmpy input table: each held value at both ends of its interval (a repeated time point is
    an input event in fmpy, so the step changes are exact)."""
    rows = []
    for k in range(len(u)):
        rows += [(times[k], u[k], T_d[k]), (times[k + 1], u[k], T_d[k])]
    return np.array(rows, dtype=[("time", float), ("u", float), ("T_d", float)])


def _switches(fmu) -> int:
    """The mode switches the plant made (its integrator's n_events), from its serialized state."""
    state = fmu.getFMUstate()
    blob = bytes(fmu.serializeFMUstate(state))
    fmu.freeFMUstate(state)
    return json.loads(blob[8:].decode())["internal"]["integrator"]["n_events"]


def simulate_me(fmu_path, T, solver, **kw):
    """fmpy's simulate_fmu as ModelExchange on the accuracy scenario up to T: theta_m on the 10 ms
    grid, the state events fmpy handled (fmi2EnterEventMode off the input events' grid) and the
    mode switches the FMU made."""
    times, u, T_d = accuracy_scenario(T=T)
    calls = []
    out = {}

    def log_call(message):
        if message.startswith(("fmi2SetTime(", "fmi2EnterEventMode")):
            calls.append(message)

    def finished(time, recorder):
        if time >= T - 1e-9:
            out["switches"] = _switches(recorder.fmu)
        return True

    res = simulate_fmu(str(fmu_path), fmi_type="ModelExchange", solver=solver, stop_time=T,
                       input=_held_inputs(times, u, T_d), output=["theta_m"], fmi_call_logger=log_call,
                       step_finished=finished, **kw)
    t_last, state_events = 0.0, 0
    for m in calls:
        if m.startswith("fmi2SetTime("):
            t_last = float(re.search(r"time=([-+0-9.eE]+)", m).group(1))
        elif abs(t_last / H - round(t_last / H)) > 1e-6:
            state_events += 1
    # the recorder samples before and after an event at the same time: the last one per instant
    t = np.asarray(res["time"])
    keep = np.append(np.diff(t) > 0, True)
    theta = np.interp(times, t[keep], np.asarray(res["theta_m"])[keep])
    return theta, state_events, out["switches"]


def run_cs(plant_dir, T):
    """The co-simulation FMU on the same scenario, 10 ms steps: theta_m and its mode switches."""
    times, u, T_d = accuracy_scenario(T=T)
    s = LoggedSlave(plant_dir, "cs").start()
    th = [s.get("theta_m")[0]]
    for k in range(len(u)):
        s.set("u", u[k])
        s.set("T_d", T_d[k])
        s.doStep(k * H, H)
        th.append(s.get("theta_m")[0])
    n = _switches(s)
    s.terminate()
    s.freeInstance()
    return np.array(th), n


def test_one_archive_declares_model_exchange_beside_co_simulation(built_fmus):
    path = built_fmus["DualMotorPlant"]
    assert validate_fmu(str(path)) == []
    with zipfile.ZipFile(path) as zf:
        md = ET.fromstring(zf.read("modelDescription.xml"))
    me, cs = md.find("ModelExchange"), md.find("CoSimulation")
    assert me is not None and cs is not None and me.get("modelIdentifier") == cs.get("modelIdentifier")
    assert md.get("numberOfEventIndicators") == "4"
    variables = list(md.find("ModelVariables"))
    derivative_of = {sv.get("name"): variables[int(sv[0].get("derivative")) - 1].get("name")
                     for sv in variables if sv[0].get("derivative")}
    assert derivative_of == {f"der({n})": n for n in STATE_NAMES}
    listed = [variables[int(u.get("index")) - 1].get("name") for u in md.find("ModelStructure/Derivatives")]
    assert listed == [f"der({n})" for n in STATE_NAMES]  # model.py's state order
    # the controller and the scenario are co-simulation only
    for name in ("AcacController", "ServoScenario"):
        with zipfile.ZipFile(built_fmus[name]) as zf:
            assert ET.fromstring(zf.read("modelDescription.xml")).find("ModelExchange") is None


@pytest.mark.skipif(shutil.which("fmutool") is None, reason="fmu-manipulation-toolbox (fmutool) not installed")
def test_fmutool_check_is_clean(built_fmus):
    r = subprocess.run(["fmutool", "-input", str(built_fmus["DualMotorPlant"]), "-check"],
                       capture_output=True, text=True)
    text = r.stdout + r.stderr
    assert r.returncode == 0, text
    assert "No semantic error" in text and "seems to be compliant with FMI-2.0" in text, text
    assert not re.search(r"\b(ERROR|WARNING)\b", text), text


def test_cvode_runs_the_accuracy_scenario_with_the_events_of_the_co_simulation(built_fmus, plant_dir):
    T = 10.0
    p = PlantParameters()
    times, u, T_d = accuracy_scenario(T=T)
    X_ref, events = reference.simulate(p, preloaded_state(0.0, p), times, u, T_d, return_events=True)
    theta, state_events, switches = simulate_me(built_fmus["DualMotorPlant"], T, "CVode",
                                                relative_tolerance=CVODE_RTOL, output_interval=H)
    theta_cs, switches_cs = run_cs(plant_dir, T)
    err_ref, err_cs = np.abs(theta - X_ref[:, 4]).max(), np.abs(theta - theta_cs).max()
    print(f"CVode ME: max |theta_m - reference| = {err_ref:.2e} rad, - co-simulation = {err_cs:.2e} rad; "
          f"state events {state_events}, ME switches {switches}, CS switches {switches_cs}, reference {len(events)}")
    assert err_ref < ACCURACY_VS_REFERENCE
    assert err_cs < ACCURACY_VS_REFERENCE
    assert state_events == switches == switches_cs == len(events)
    assert {w for _, w, _ in events} >= {0, 1, 2, 3}  # both contacts opened and closed, sticks


def test_fixed_step_euler_runs_the_accuracy_scenario_to_its_first_order(built_fmus, plant_dir):
    p = PlantParameters()
    times, u, T_d = accuracy_scenario(T=EULER_T)
    X_ref = reference.simulate(p, preloaded_state(0.0, p), times, u, T_d)
    theta, state_events, switches = simulate_me(built_fmus["DualMotorPlant"], EULER_T, "Euler",
                                                step_size=EULER_STEP, output_interval=EULER_STEP)
    _, switches_cs = run_cs(plant_dir, EULER_T)
    err = np.abs(theta - X_ref[:, 4]).max()
    print(f"Euler ME (h = {EULER_STEP:g} s): max |theta_m - reference| = {err:.2e} rad; state events "
          f"{state_events}, ME switches {switches}, CS switches {switches_cs}")
    assert err < EULER_TOLERANCE
    # fmpy's Euler compares the indicators after an event with the ones before it, so it reports
    # each switch again one step later (the plant then switches nothing): about twice as many
    assert switches_cs <= state_events <= 3 * switches_cs
    # without event location a switch comes up to one step late, and a motor then sticks or
    # slips again a step later: more switches than the located ones (measured 112 against 94)
    assert switches_cs <= switches <= 1.5 * switches_cs


def test_closed_loop_sine_facac_with_the_me_plant_agrees_with_the_co_simulation_plant(plant_dir):
    """The in-process loop of closed_loop.run (scenario, controller) around the ME plant under
    solve_ivp, against the same loop around the co-simulation FMU and closed_loop.run itself."""
    T = 10.0
    spec = catalogue.system("sine_facac").parameters
    sp = ScenarioParameters.from_variables(spec["scenario"])
    cp = AcacParameters.from_variables(spec["controller"])
    Ts = cp.Ts

    def loop(plant):
        law, th = AcacLaw(cp), []
        for k in range(int(round(T / Ts)) + 1):
            t = k * Ts
            y = plant.get("theta_m")[0]
            th.append(y)
            if t < T - 1e-9:
                plant.set(u=law.sample(theta_reference(t, sp), y), T_d=disturbance(t, sp))
                plant.do_step(t, Ts)
        return np.array(th)

    me = ModelExchangeStepper(plant_dir, "me_loop")
    theta_me = loop(me)
    me_events = me.n_state_events
    me.terminate()

    class Cs:
        def __init__(self):
            self.s = LoggedSlave(plant_dir, "cs_loop").start()

        def get(self, name):
            return self.s.get(name)

        def set(self, **values):
            for name, value in values.items():
                self.s.set(name, value)

        def do_step(self, t, h):
            self.s.doStep(t, h)

    cs = Cs()
    theta_cs = loop(cs)
    cs.s.terminate()
    cs.s.freeInstance()
    theta_inproc = closed_loop.run("sine_facac", stop_time=T, base_step=Ts)["theta_m"]
    d_cs, d_in = np.abs(theta_me - theta_cs).max(), np.abs(theta_me - theta_inproc).max()
    print(f"sine_facac, ME plant under solve_ivp: {me_events} state events; max |theta_m - CS FMU| = "
          f"{d_cs:.2e} rad, - closed_loop.run = {d_in:.2e} rad")
    assert me_events > 50  # the gears separate and the motors stick in this regime
    assert d_cs < CLOSED_LOOP_AGREEMENT and d_in < CLOSED_LOOP_AGREEMENT


# -- the calling sequence and bad input -----------------------------------------------------------
def _started_me(plant_dir, name):
    m = LoggedModel(plant_dir, name).start()
    m.newDiscreteStates()
    m.enterContinuousTimeMode()
    return m


def _raw(fmu, name, argtypes, *args) -> int:
    """Call an FMI function fmpy binds only for the other interface, straight from the library."""
    f = getattr(fmu.dll, name)
    f.argtypes, f.restype = argtypes, c_int
    return f(*args)


def test_calling_sequence_is_checked_for_each_interface(plant_dir):
    m = LoggedModel(plant_dir, "seq_me")
    m.instantiate(callbacks=m._callbacks, loggingOn=True)
    x = np.zeros(8)
    px = x.ctypes.data_as(POINTER(c_double))
    with pytest.raises(FMICallException):
        m.getDerivatives(px, 8)  # before initialization: Instantiated
    assert "fmi2GetDerivatives must not be called in state Instantiated" in m.log_text()
    m.setupExperiment(startTime=0.0)
    m.enterInitializationMode()
    m.exitInitializationMode()
    with pytest.raises(FMICallException):
        m.setContinuousStates(px, 8)  # event mode after initialization
    assert "fmi2SetContinuousStates must not be called in state EventMode" in m.log_text()
    m.newDiscreteStates()
    m.enterContinuousTimeMode()
    assert _raw(m, "fmi2DoStep", [c_void_p, c_double, c_double, c_int], m.component, 0.0, 0.01, 1) == fmi2Error
    assert "fmi2DoStep must not be called in state ContinuousTimeMode" in m.log_text()
    with pytest.raises(FMICallException):
        m.getContinuousStates(px, 7)
    assert "fmi2GetContinuousStates: the FMU has 8 values, the caller asked for 7" in m.log_text()
    m.getContinuousStates(px, 8)
    x[4] = float("nan")
    with pytest.raises(FMICallException):
        m.setContinuousStates(px, 8)
    assert "fmi2SetContinuousStates: not finite: theta_m = nan" in m.log_text()
    m.terminate()
    m.freeInstance()

    s = LoggedSlave(plant_dir, "seq_cs").start()
    assert _raw(s, "fmi2GetDerivatives", [c_void_p, POINTER(c_double), c_size_t], s.component, px, 8) == fmi2Error
    assert "fmi2GetDerivatives is a Model Exchange function: this instance was instantiated as fmi2CoSimulation" \
        in s.log_text()
    s.terminate()
    s.freeInstance()


def test_a_co_simulation_only_fmu_refuses_model_exchange(built_fmus, tmp_path):
    from fmpy import read_model_description
    from fmpy.fmi2 import FMU2Model

    d = unpack(built_fmus["ServoScenario"], tmp_path / "scen")
    md = read_model_description(d)
    m = FMU2Model(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName="scen_me")
    # the harness's logger: fmpy's logger proxy keeps one logger for the process, which must outlive m
    probe = LoggedSlave(d, "scen_me")
    with pytest.raises(Exception):  # fmpy: "Failed to instantiate model" on NULL
        m.instantiate(callbacks=probe._callbacks, loggingOn=True)
    assert "ServoScenario is a co-simulation FMU only (its modelDescription has no <ModelExchange>): " \
        "instantiate it with fmi2CoSimulation" in probe.log_text()


def test_fmu_state_covers_the_model_exchange_state(plant_dir):
    """Save in continuous-time mode, go on through events, restore, go on again: identical, also
    serialized into a fresh instance; a co-simulation state is refused by an ME instance."""
    stepper = ModelExchangeStepper(plant_dir, "me_state")
    import math

    def drive(k0, k1):
        out = []
        for k in range(k0, k1):
            stepper.set(u=250.0 * math.sin(2 * math.pi * k * H))
            stepper.do_step(k * H, H)
            out.append(tuple(stepper.get("theta_m", "omega_m", "omega_1", "tau_1", "der(omega_m)")))
        return out

    drive(0, 30)
    fmu = stepper.fmu
    state = fmu.getFMUstate()
    t_saved, events_saved = stepper.t, stepper.n_state_events
    first = drive(30, 60)
    assert stepper.n_state_events > events_saved  # the replay crosses events
    fmu.setFMUstate(state)
    stepper.t = t_saved
    assert drive(30, 60) == first
    blob = fmu.serializeFMUstate(state)
    fmu.freeFMUstate(state)
    stepper.terminate()

    fresh = ModelExchangeStepper(plant_dir, "me_state_fresh")
    fresh.fmu.setFMUstate(fresh.fmu.deSerializeFMUstate(blob))
    fresh.t = t_saved
    stepper = fresh
    assert drive(30, 60) == first

    cs = LoggedSlave(plant_dir, "cs_state").start()
    cs_state = cs.getFMUstate()
    cs_blob = cs.serializeFMUstate(cs_state)
    with pytest.raises(FMICallException):
        fresh.fmu.setFMUstate(fresh.fmu.deSerializeFMUstate(cs_blob))
    fresh.terminate()
    cs.freeFMUstate(cs_state)
    cs.terminate()
    cs.freeInstance()


def test_the_derivative_variables_are_the_derivatives(plant_dir):
    """der(x) read by fmi2GetReal is fmi2GetDerivatives' value (ME) and the kernel's rhs (CS)."""
    stepper = ModelExchangeStepper(plant_dir, "me_der")
    stepper.set(u=120.0, T_d=1.0)
    stepper.do_step(0.0, 0.3)
    dx = np.empty(8)
    stepper.fmu.getDerivatives(dx.ctypes.data_as(POINTER(c_double)), 8)
    assert stepper.get(*(f"der({n})" for n in STATE_NAMES)) == list(dx)
    assert dx[4] == stepper.get("omega_m")[0] and dx[0] == stepper.get("omega_1")[0]
    stepper.terminate()
    cs = LoggedSlave(plant_dir, "cs_der").start()
    cs.set("u", 120.0)
    cs.doStep(0.0, 0.3)
    assert cs.get("der(theta_m)", "der(theta_2)") == cs.get("omega_m", "omega_2")
    cs.terminate()
    cs.freeInstance()


def test_derivatives_are_readable_in_initialization_mode_as_those_of_the_start_state(plant_dir):
    # FMI 2.0 lets a host read every Real in Initialization Mode; libcosim's last-value observer
    # does, for all variables of every slave.  They are the derivatives of the start state the
    # values set so far give, the ones fmi2ExitInitializationMode then takes.
    der = [f"der({n})" for n in STATE_NAMES]
    s = LoggedSlave(plant_dir, "der_init")
    s.instantiate(callbacks=s._callbacks, loggingOn=True)
    s.setupExperiment(startTime=0.25)
    s.enterInitializationMode()
    s.setReal([s.vr["u"], s.vr["T_d"], s.vr["theta_m_0"]], [40.0, 3.0, 0.1])
    during = s.getReal([s.vr[n] for n in der])
    s.exitInitializationMode()
    after = s.getReal([s.vr[n] for n in der])
    assert during == after
    assert any(abs(v) > 1.0 for v in during)  # u = 40 V drives the currents: not a trivial zero
    s.terminate()
    s.freeInstance()
