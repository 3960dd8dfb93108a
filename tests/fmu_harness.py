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

# the project's own FMI wrapper is in the FMUs (dmservo build --stock-binary would keep pythonfmu's)
HAVE_NATIVE_WRAPPER = importlib.util.find_spec("dmservo.build.native") is not None


# fmpy's logger proxy (which formats the printf-style message) keeps ONE Python logger for the
# whole process, so a single logger dispatches the messages by instance name.
_MESSAGES: dict[str, list[tuple[int, str, str]]] = {}


def _log(env, name, status, category, message):
    _MESSAGES.setdefault(name.decode(), []).append((status, category.decode(), message.decode()))


_LOGGER = fmi2CallbackLoggerTYPE(_log)


class FMU2LoggedSlave(FMU2Slave):
    # fmpy picks the FMI version of the functions it loads from the class name: keep "FMU2".

    """An fmpy FMU2Slave that keeps every log message as (status, category, message).

    Instance names must be unique among the instances alive at the same time."""

    def __init__(self, fmu_dir: str, instance_name: str = "instance"):
        md = read_model_description(fmu_dir)
        super().__init__(guid=md.guid, unzipDirectory=fmu_dir,
                         modelIdentifier=md.coSimulation.modelIdentifier, instanceName=instance_name)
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


def unpack(fmu: Path, dest: Path) -> str:
    """Extract an FMU once into dest (a folder per FMU) and return the folder."""
    dest.mkdir(parents=True, exist_ok=True)
    return extract(str(fmu), str(dest))


class FMU2LoggedModel(FMU2Model):
    """The same for Model Exchange: fmpy's FMU2Model, instantiated as fmi2ModelExchange, keeping
    every log message (instance names unique among the live instances)."""

    def __init__(self, fmu_dir: str, instance_name: str = "instance"):
        md = read_model_description(fmu_dir)
        super().__init__(guid=md.guid, unzipDirectory=fmu_dir,
                         modelIdentifier=md.modelExchange.modelIdentifier, instanceName=instance_name)
        self.model_description = md
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        _MESSAGES[instance_name] = self.messages = []
        self._callbacks = fmi2CallbackFunctions()
        self._callbacks.logger = _LOGGER
        self._callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self._callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        from ctypes import byref

        from fmpy.logging import addLoggerProxy

        addLoggerProxy(byref(self._callbacks))

    start = FMU2LoggedSlave.start
    set = FMU2LoggedSlave.set
    get = FMU2LoggedSlave.get
    log_text = FMU2LoggedSlave.log_text


LoggedSlave = FMU2LoggedSlave
LoggedModel = FMU2LoggedModel
