"""FMI 2.0 co-simulation slave of the dual-motor servo plant (thin: the physics is in model.py).

Module name == class name == model identifier (the project's build convention).
"""
from __future__ import annotations

# first, before anything imports them: a missing package is named with the command that installs it
from fmus.common.requirements import require

require("DualMotorPlant", "pythonfmu")

import math

from pythonfmu.enums import Fmi2Status

from fmus.common.compiled import fmu_modules
from fmus.common.metadata import default_experiment
from fmus.common.slave import FmuInputError, SpecSlave
from fmus.common.spec import Var, parameter, real
from fmus.plant import kernel as _kernel_source
from fmus.plant.integrator import DEFAULT_TOLERANCES, IntegrationError, PlantIntegrator, PlantSetup
from fmus.plant.model import I1, I2, N_STATES, STATE_NAMES, TH1, TH2, THM, W1, W2, WM, PlantParameters, StartState

_D = PlantParameters()
_START = StartState()
_TOL = DEFAULT_TOLERANCES
_POS = dict(min=0.0, min_open=True)
_NONNEG = dict(min=0.0)

PLANT_VARIABLES: tuple[Var, ...] = (
    real("u", "input", "continuous", 0.0, "V", "Command voltage to both drives (the bias is added inside)"),
    real("T_d", "input", "continuous", 0.0, "N.m", "Load disturbance torque on the driven wheel; positive opposes positive motion"),
    real("theta_m", "output", "continuous", 0.0, "rad", "Driven-wheel (load) angle"),
    real("omega_m", "output", "continuous", 0.0, "rad/s", "Driven-wheel speed"),
    real("theta_1", "output", "continuous", 0.0, "rad", "Driving wheel 1 angle"),
    real("theta_2", "output", "continuous", 0.0, "rad", "Driving wheel 2 angle"),
    real("omega_1", "output", "continuous", 0.0, "rad/s", "Driving wheel 1 speed"),
    real("omega_2", "output", "continuous", 0.0, "rad/s", "Driving wheel 2 speed"),
    real("i_1", "output", "continuous", 0.0, "A", "Armature current of motor 1"),
    real("i_2", "output", "continuous", 0.0, "A", "Armature current of motor 2"),
    real("tau_1", "output", "continuous", 0.0, "N.m", "Gear contact torque of wheel 1 on the load"),
    real("tau_2", "output", "continuous", 0.0, "N.m", "Gear contact torque of wheel 2 on the load"),
    parameter("J_1", _D.J_1, "kg.m2", "Inertia of driving wheel 1 (Table 1)", max=1e3, **_POS),
    parameter("J_2", _D.J_2, "kg.m2", "Inertia of driving wheel 2 (Table 1)", max=1e3, **_POS),
    parameter("J_m", _D.J_m, "kg.m2", "Inertia of the driven wheel (Table 1)", tunable=True, max=1e3, **_POS),
    parameter("b_1", _D.b_1, "N.m.s/rad", "Viscous friction of driving wheel 1 (Table 1)", tunable=True, max=1e4, **_NONNEG),
    parameter("b_2", _D.b_2, "N.m.s/rad", "Viscous friction of driving wheel 2 (Table 1)", tunable=True, max=1e4, **_NONNEG),
    parameter("b_m", _D.b_m, "N.m.s/rad", "Viscous friction of the driven wheel (Table 1)", tunable=True, max=1e4, **_NONNEG),
    parameter("k_0", _D.k_0, "N.m/rad", "Mean gear stiffness: k(t) = k_0 + k_a sin(k_w t) (Table 1)", max=1e7, **_POS),
    parameter("k_a", _D.k_a, "N.m/rad", "Amplitude of the stiffness variation (Table 1)", min=-1e7, max=1e7),
    parameter("k_w", _D.k_w, "rad/s", "Angular frequency of the stiffness variation (Table 1: pi)", min=0.0, max=1e5),
    parameter("c_0", _D.c_0, "N.m.s/rad", "Mean gear damping: c(t) = c_0 + c_a sin(c_w t) (Table 1)", max=1e5, **_NONNEG),
    parameter("c_a", _D.c_a, "N.m.s/rad", "Amplitude of the damping variation (Table 1)", min=-1e5, max=1e5),
    parameter("c_w", _D.c_w, "rad/s", "Angular frequency of the damping variation (Table 1: pi)", min=0.0, max=1e5),
    parameter("alpha", _D.alpha, "rad", "Half backlash: the gap is 2 alpha (Table 1)", max=10.0, **_NONNEG),
    parameter("w", _D.w, "N.m", "Bias (preload) torque of each motor, opposite directions (Table 1 'w')", tunable=True, max=1e5, **_NONNEG),
    parameter("R", _D.R, "Ohm", "Armature resistance (chosen)", max=1e4, **_POS),
    parameter("L", _D.L, "H", "Armature inductance (chosen)", max=10.0, **_POS),
    parameter("C_e", _D.C_e, "V.s/rad", "Back-EMF constant (chosen)", max=1e3, **_NONNEG),
    parameter("k_d", _D.k_d, "N.m/A", "Motor torque constant (chosen)", max=1e3, **_POS),
    parameter("F_c", _D.F_c, "N.m", "Coulomb friction torque of each motor (chosen)", tunable=True, max=1e4, **_NONNEG),
    parameter("F_s", _D.F_s, "N.m", "Static (breakaway) friction torque of each motor (chosen)", tunable=True, max=1e4, **_NONNEG),
    parameter("omega_s", _D.omega_s, "rad/s", "Stribeck velocity (paper: 0.05)", max=1e3, **_POS),
    parameter("delta", _D.delta, "1", "Stribeck exponent (paper: 2)", max=10.0, **_POS),
    parameter("U_max", _D.U_max, "V", "Drive voltage limit, |U_i| <= U_max (chosen)", tunable=True, max=1e5, **_POS),
    parameter("r", _D.r, "1/rad", "Sharpness of the smooth dead zone, eq. (8) (backlash_model = 1 only)", max=1e4, **_POS),
    parameter("k_b", _D.k_b, "s/rad", "Speed amplification of the smooth friction, eq. (10) (friction_model = 1 only)", max=1e8, **_POS),
    Var("backlash_model", "Integer", "parameter", "fixed", 0, None,
        "0: exact dead zone (eq. 2) with contact-only, non-pulling damping; 1: the paper's smooth eq. (8)-(9)", min=0, max=1),
    Var("friction_model", "Integer", "parameter", "fixed", 0, None,
        "0: Stribeck eq. (3) with stick/slip (Karnopp); 1: the paper's smooth eq. (10)", min=0, max=1),
    parameter("theta_m_0", _START.theta_m_0, "rad", "Initial load angle", min=-1e6, max=1e6),
    Var("preload_at_start", "Boolean", "parameter", "fixed", _START.preload_at_start, None,
        "Start in the biased equilibrium (gears pressed on opposite flanks); false: all states 0, gears centred in the gap"),
    parameter("rtol", _TOL.rtol, "1", "Relative tolerance of the internal integrator", min=1e-14, max=1e-2),
    parameter("atol", _TOL.atol, "1", "Absolute tolerance of the internal integrator (rad, rad/s, A)", min=1e-16, max=1e-2),
    parameter("h_max", _TOL.h_max, "s", "Largest internal integration step", max=1.0, **_POS),
)

#: Model Exchange: the continuous states are the outputs named STATE_NAMES (model.py's order) and
#: their derivatives these locals, computed when read (the build writes <Derivatives> from them).
_DER_UNITS = {"theta": "rad/s", "omega": "rad/s2", "i": "A/s"}
DERIVATIVE_NAMES = tuple(f"der({name})" for name in STATE_NAMES)
PLANT_VARIABLES += tuple(
    real(der, "local", "continuous", None, _DER_UNITS[name.split("_")[0]], f"Time derivative of {name}")
    for name, der in zip(STATE_NAMES, DERIVATIVE_NAMES)
)
#: the event indicators of Model Exchange, kernel.event_values in this order
EVENT_INDICATORS = ("contact of gear 1", "contact of gear 2", "stick/slip of motor 1", "stick/slip of motor 2")

_SETUP = PlantSetup.variable_names()
# the FMU's parameters are what PlantSetup.from_variables reads, and nothing else
_FMU_PARAMETERS = {v.name for v in PLANT_VARIABLES if v.causality == "parameter"}
if _FMU_PARAMETERS != set(_SETUP):
    raise ImportError(f"DualMotorPlant's parameters differ from PlantSetup.variable_names(): "
                      f"{sorted(_FMU_PARAMETERS ^ set(_SETUP))}")


_VR = {v.name: vr for vr, v in enumerate(PLANT_VARIABLES)}
#: what the kernel's Plant reads and writes (Plant.bind): u, T_d; the states in their order, tau_1, tau_2
_INPUT_VRS = (_VR["u"], _VR["T_d"])
_OUTPUT_VRS = tuple(_VR[name] for name in STATE_NAMES + ("tau_1", "tau_2"))


class DualMotorPlant(SpecSlave):
    """Dual-motor driving servo with backlash, Stribeck friction and bias torque."""

    VARIABLES = PLANT_VARIABLES
    #: the kernel compiled ahead of time with the value store, or both as their sources
    MODULES = fmu_modules("DualMotorPlant", ("fmus.common.values", "fmus.plant.kernel"))
    description = "Dual-motor driving servo with backlash, Stribeck friction and bias torque"
    default_experiment = default_experiment("DualMotorPlant")

    #: the wrapper (native/fmi2_python.c) instantiates it as fmi2ModelExchange too
    MODEL_EXCHANGE = True
    STATES = STATE_NAMES
    DERIVATIVES = DERIVATIVE_NAMES
    N_EVENT_INDICATORS = len(EVENT_INDICATORS)
    #: the states each output is computed from besides itself (k(t), c(t) also depend on time)
    OUTPUT_DEPENDENCIES = {"tau_1": ("theta_1", "omega_1", "theta_m", "omega_m"),
                           "tau_2": ("theta_2", "omega_2", "theta_m", "omega_m")}

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self._integrator: PlantIntegrator | None = None
        self._me = False
        self._me_entry = [1.0] * self.N_EVENT_INDICATORS  # indicators where continuous time began
        self._me_switched: list[int] = []  # event functions switched in the current event
        if self.MODULES.warning:  # a host that would silently run 35 times slower must hear it
            self.log(self.MODULES.warning, status=Fmi2Status.warning)

    def _setup(self) -> PlantSetup:
        return PlantSetup.from_variables({name: getattr(self, name) for name in _SETUP})

    def _new_integrator(self, start_time: float = 0.0) -> PlantIntegrator:
        """The integrator at the start state, its kernel's Plant bound to this slave's values: its
        fmu_step is the FMU's step, in the wrapper's compiled call and in :meth:`step` alike."""
        integ = self._setup().integrator(start_time, kernel=self.MODULES["fmus.plant.kernel"])
        integ.plant.bind(self._values, _INPUT_VRS, _OUTPUT_VRS)
        return integ

    def _parameters(self) -> PlantParameters:
        return self._setup().parameters

    def check_parameters(self) -> list[str]:
        return self._parameters().problems()

    def initialize(self, start_time: float) -> None:
        self._integrator = self._new_integrator(start_time)
        self._publish()

    def parameters_changed(self) -> None:
        p = self._parameters()
        problems = p.problems()
        if problems:
            raise FmuInputError("; ".join(problems))
        self._integrator.p = p

    def step(self, current_time: float, step_size: float) -> bool:
        # the kernel's step (Plant.fmu_step), which the wrapper calls itself when it is compiled
        code = self._integrator.plant.fmu_step(current_time, step_size)
        if code:
            self.step_error(code, current_time, step_size)
        return True

    def step_error(self, code: int, current_time: float, step_size: float) -> None:
        integ = self._integrator
        if code == _kernel_source.ERR_NOT_CONTIGUOUS:
            # The master's time and ours must agree: a skipped or repeated step is an error.
            raise FmuInputError(
                f"currentCommunicationPoint = {current_time!r} but the plant is at t = {integ.t!r}: "
                "steps must be contiguous"
            )
        if code == _kernel_source.ERR_OUTPUT_NOT_FINITE:
            self._check_outputs(f"the step from t = {current_time!r} s by {step_size!r} s")
        # a failed advance leaves the time it started from
        raise integ.error(code, integ.t, current_time + step_size)

    def _publish(self) -> None:
        """The outputs from the integrator's state (Plant.publish, what the kernel's step ends with)."""
        integ = self._integrator
        if integ.plant.publish() == _kernel_source.ERR_STATE_NOT_FINITE:
            raise IntegrationError(f"the plant state is not finite at t = {integ.t}: {integ.x}")

    def _published(self) -> dict[str, float]:
        """The outputs the integrator's state gives (what :meth:`_publish` sets)."""
        x = self._integrator.x
        tau_1, tau_2 = self._integrator.contact_torques()
        return {"theta_1": x[TH1], "omega_1": x[W1], "theta_2": x[TH2], "omega_2": x[W2], "theta_m": x[THM],
                "omega_m": x[WM], "i_1": x[I1], "i_2": x[I2], "tau_1": tau_1, "tau_2": tau_2}

    def _check_torques(self, what: str) -> None:
        """Model Exchange has no step whose outputs are checked: finite states (1e308) may give
        contact torques that are not finite, an error where they are made."""
        integ = self._integrator
        self._finite(what, ("tau_1", "tau_2"), [self.tau_1, self.tau_2], integ)

    def __getattr__(self, name):
        # Only for names no attribute has: the derivatives der(theta_1) ... der(i_2).  They depend
        # on the inputs, which the wrapper stores without a Python call, so they are computed when
        # read (by pythonfmu's getter, get_real or the wrapper's attribute fast path alike).
        if name.startswith("der(") and name in DERIVATIVE_NAMES:
            integ = self.__dict__.get("_integrator")
            if integ is None:
                # FMI 2.0 lets a host read derivatives in Initialization Mode: they are those of the
                # start state the values set so far give (the state fmi2ExitInitializationMode takes)
                setup = self._setup()
                problems = setup.parameters.problems()
                if problems:
                    raise FmuInputError(f"{name} in Initialization Mode: " + "; ".join(problems))
                integ = setup.integrator(self.start_time)
            return self._finite(f"fmi2GetReal: {name}", DERIVATIVE_NAMES, integ.derivatives(self.u, self.T_d),
                                integ)[DERIVATIVE_NAMES.index(name)]
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    @staticmethod
    def _finite(what: str, names, values: list[float], integ: PlantIntegrator) -> list[float]:
        """``values`` if every one is finite; else FmuInputError naming them and the state (finite
        states such as 1e308 can overflow in the model: an error, never a number returned with OK)."""
        bad = [f"{n} = {v!r}" for n, v in zip(names, values) if not math.isfinite(v)]
        if bad:
            state = ", ".join(f"{n} = {v!r}" for n, v in zip(STATE_NAMES, integ.x))
            raise FmuInputError(f"{what}: not finite: {', '.join(bad)} at the states set ({state}): they are outside "
                                "what the model can compute with")
        return values

    # -- Model Exchange (FMI 2.0 ch. 3): the host integrates x; this class holds t, x and the modes
    # in the integrator's containers and calls the kernel's rhs, event_values and switch_mode
    # through it, the functions advance() uses in co-simulation.  The wrapper checks the calling
    # sequence; these methods only check values.
    def me_instantiate(self) -> None:
        self._me = True

    def me_set_time(self, t: float) -> None:
        if not math.isfinite(t):
            raise FmuInputError(f"fmi2SetTime: time = {t!r} is not a finite number")
        before = self._integrator.t
        self._integrator.t = t
        self.tau_1, self.tau_2 = self._integrator.contact_torques()  # k(t), c(t)
        try:
            self._check_torques("fmi2SetTime")
        except FmuInputError:  # refused: the instance keeps the time it had
            self._integrator.t = before
            self.tau_1, self.tau_2 = self._integrator.contact_torques()
            raise

    def me_set_states(self, x) -> None:
        if len(x) != N_STATES:
            raise FmuInputError(f"fmi2SetContinuousStates: nx = {len(x)}, expected {N_STATES}")
        bad = [f"{name} = {v!r}" for name, v in zip(STATE_NAMES, x) if not math.isfinite(v)]
        if bad:
            raise FmuInputError("fmi2SetContinuousStates: not finite: " + ", ".join(bad))
        before = self._integrator.x
        self._integrator.x = x
        self._publish()
        try:
            self._check_torques("fmi2SetContinuousStates")
        except FmuInputError:  # refused: the instance keeps the states it had
            self._integrator.x = before
            self._publish()
            raise

    def me_get_states(self) -> list[float]:
        return self._integrator.x

    def me_get_derivatives(self) -> list[float]:
        integ = self._integrator
        return self._finite("fmi2GetDerivatives", DERIVATIVE_NAMES, integ.derivatives(self.u, self.T_d), integ)

    def me_get_event_indicators(self) -> list[float]:
        integ = self._integrator
        return self._finite("fmi2GetEventIndicators", EVENT_INDICATORS, integ.event_indicators(), integ)

    def me_get_nominals(self) -> list[float]:
        # rad, rad/s and A of order one in the paper's scenarios: the FMI default
        return [1.0] * N_STATES

    def me_enter_event_mode(self) -> None:
        self._me_switched = []

    def _me_crossed(self, g) -> list[int]:
        # An event function switches its mode once it is < 0, or exactly 0 after it was > 0 when
        # continuous time began: one that starts at 0 in its new mode (a motor that reverses
        # starts with s*omega = 0) is where the kernel's advance() starts it too, not an event.
        entry = self._me_entry
        return [j for j, v in enumerate(g) if j not in self._me_switched and (v < 0.0 or (v == 0.0 and entry[j] > 0.0))]

    def me_new_discrete_states(self):
        """One mode switch per call, as advance() makes one per located event; a further crossed
        function asks the host for another call.  Returns fmi2EventInfo's fields
        (newDiscreteStatesNeeded, terminateSimulation, nominalsOfContinuousStatesChanged,
        valuesOfContinuousStatesChanged, nextEventTimeDefined, nextEventTime)."""
        # valuesOfContinuousStatesChanged is always true after an event: a mode switch, and an
        # input jump that made the host enter event mode, make the right-hand side discontinuous,
        # and importers restart a multistep solver's history only on this flag (fmusim's CVODE
        # loop does; without it CVODE failed on the plant, "root found at and very near t").
        # The state values are unchanged or changed by the switch; the host re-reads them either way.
        integ = self._integrator
        crossed = self._me_crossed(integ.event_indicators())
        if not crossed:
            return False, False, False, True, False, 0.0
        integ.switch(crossed[0])
        self._me_switched.append(crossed[0])
        self._publish()
        more = bool(self._me_crossed(integ.event_indicators()))
        return more, False, False, True, False, 0.0

    def me_enter_continuous_time_mode(self) -> None:
        self._me_entry = self._integrator.event_indicators()

    def me_completed_integrator_step(self):
        """(enterEventMode, terminateSimulation): the plant has no step events."""
        return False, False

    def save_internal(self) -> dict:
        if self._integrator is None:
            return {}
        internal = {"integrator": self._integrator.save()}
        if self._me:
            internal["me"] = {"entry": list(self._me_entry), "switched": list(self._me_switched)}
        return internal

    def load_internal(self, internal: dict) -> None:
        if "integrator" not in internal:
            self._integrator = None
            return
        if self._integrator is None:  # the state is loaded over the start state below
            self._integrator = self._new_integrator()
        me = internal.get("me", {"entry": [1.0] * self.N_EVENT_INDICATORS, "switched": []})
        entry, switched = me.get("entry"), me.get("switched")
        if (not isinstance(entry, list) or len(entry) != self.N_EVENT_INDICATORS
                or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in entry)
                or not isinstance(switched, list) or not all(v in range(self.N_EVENT_INDICATORS) for v in switched)):
            raise FmuInputError(f"not an FMU state of the plant: Model Exchange part {me!r}")
        self._integrator.p = self._parameters()
        self._integrator.load(internal["integrator"])
        self._me_entry, self._me_switched = [float(v) for v in entry], list(switched)
        self._check_loaded(in_model_exchange="me" in internal)

    def _check_loaded(self, in_model_exchange: bool) -> None:
        """A restored state must be one the plant can be in: its modes those of its state (in
        co-simulation: a Model Exchange host may save a state between a crossing and its event),
        its published outputs those of its integrator's state."""
        problem = None if in_model_exchange else self._integrator.mode_problem()
        if problem:
            raise FmuInputError(f"not an FMU state of the plant: {problem}")
        wrong = [f"{k} = {getattr(self, k)!r} (its state gives {v!r})" for k, v in self._published().items()
                 if getattr(self, k) != v]
        if wrong:
            raise FmuInputError("not an FMU state of the plant: outputs that disagree with its integrator's state: "
                                + ", ".join(wrong))
