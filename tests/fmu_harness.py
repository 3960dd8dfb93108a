"""Test helpers: build the project's FMUs once, open them with fmpy, and capture their log."""
from __future__ import annotations

import importlib.util
from pathlib import Path

from fmpy import extract, read_model_description
from fmpy.fmi2 import (
    FMU2Model,
    FMU2Slave,
    calloc,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    free,
)

# the project's own FMI wrapper is in the FMUs (dmservo build --stock-binary would keep pythonfmu's); looked
# up without importing dmservo.build, which imports the checkout's fmus packages
HAVE_NATIVE_WRAPPER = (Path(importlib.util.find_spec("dmservo").origin).parent / "build" / "native.py").is_file()


# fmpy's logger proxy (which formats the printf-style message) keeps ONE Python logger for the
# whole process, so a single logger dispatches the messages by instance name.
_MESSAGES: dict[str, list[tuple[int, str, str]]] = {}


def _log(env, name, status, category, message):
    _MESSAGES.setdefault(name.decode(), []).append((status, category.decode(), message.decode()))


_LOGGER = fmi2CallbackLoggerTYPE(_log)


class _Logged:
    """fmpy's FMU2Slave or FMU2Model that keeps every log message as (status, category, message).

    Instance names must be unique among the instances alive at the same time."""

    #: the modelDescription's element whose modelIdentifier names the binary
    interface = "coSimulation"

    def __init__(self, fmu_dir: str, instance_name: str = "instance"):
        md = read_model_description(fmu_dir)
        super().__init__(guid=md.guid, unzipDirectory=fmu_dir,
                         modelIdentifier=getattr(md, self.interface).modelIdentifier, instanceName=instance_name)
        self.model_description = md
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        _MESSAGES[instance_name] = self.messages = []
        self._callbacks = fmi2CallbackFunctions()
        self._callbacks.logger = _LOGGER
        self._callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self._callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        try:
            from ctypes import byref

            from fmpy.logging import addLoggerProxy

            addLoggerProxy(byref(self._callbacks))
        except Exception:  # the proxy only formats printf-style messages
            pass

    def start(self, start_time: float = 0.0, parameters: dict | None = None, logging: bool = True):
        self.instantiate(callbacks=self._callbacks, loggingOn=logging)
        self.setupExperiment(startTime=start_time)
        self.enterInitializationMode()
        for name, value in (parameters or {}).items():
            self.set(name, value)
        self.exitInitializationMode()
        return self

    def set(self, name: str, value) -> None:
        v = next(v for v in self.model_description.modelVariables if v.name == name)
        if v.type == "Real":
            self.setReal([v.valueReference], [float(value)])
        elif v.type == "Integer":
            self.setInteger([v.valueReference], [int(value)])
        else:
            self.setBoolean([v.valueReference], [bool(value)])

    def get(self, *names: str) -> list[float]:
        return self.getReal([self.vr[n] for n in names])

    def log_text(self) -> str:
        return "\n".join(m for _, _, m in self.messages)


# fmpy picks the FMI version of the functions it loads from the class name: keep "FMU2"
class FMU2LoggedSlave(_Logged, FMU2Slave):
    """Co-simulation, instantiated as fmi2CoSimulation."""


class FMU2LoggedModel(_Logged, FMU2Model):
    """Model Exchange, instantiated as fmi2ModelExchange."""

    interface = "modelExchange"


def unpack(fmu: Path, dest: Path) -> str:
    """Extract an FMU once into dest (a folder per FMU) and return the folder."""
    dest.mkdir(parents=True, exist_ok=True)
    return extract(str(fmu), str(dest))



def fmpy_parameter_set(ssp: Path):
    """The SSD's parameter bindings as the ParameterSet fmpy's ``simulate_ssp`` wants (it ignores
    the SSD's own); also used by ``benchmarks/bench_system.py``."""
    from fmpy.ssp.ssd import Parameter, ParameterSet, read_ssd

    convert = {"Real": float, "Integer": int, "Boolean": lambda v: v in ("true", "1"), "String": str}
    pset = ParameterSet(name="ssd")
    for comp in read_ssd(str(ssp)).system.elements:
        for binding in comp.parameterBindings:
            for values in binding.parameterValues:
                for p in values.parameters:
                    # fmpy sets a Boolean to value != 0.0: give it a real bool, not "false"
                    pset.parameters.append(Parameter(name=f"{comp.name}.{p.name}", type=p.type,
                                                     value=convert[p.type](p.value)))
    return pset


LoggedSlave = FMU2LoggedSlave
LoggedModel = FMU2LoggedModel
