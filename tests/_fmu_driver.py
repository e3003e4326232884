"""Small driver around fmpy's low-level FMU2Slave / FMU3Slave for the FMU tests.

Captures the FMU's log messages, maps variable names to value references and keeps the
fmpy objects alive. Used by test_plantfmu.py, test_controllerfmu.py, test_fmi_layer.py
and benchmarks/bench_fmu.py.
"""

from __future__ import annotations

import shutil
import tempfile

from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)
from fmpy.fmi3 import FMU3Slave

try:
    from fmpy.fmi2 import calloc, free
except ImportError:  # pragma: no cover
    from ctypes import CDLL

    _libc = CDLL(None)
    calloc, free = _libc.calloc, _libc.free

__all__ = ["Slave", "FMICallException"]


class Slave:
    """One instance of a co-simulation FMU (FMI 2 or 3), with captured log messages."""

    def __init__(self, path, instance_name="inst", logging_on=False):
        self.path = str(path)
        self.md = read_model_description(self.path)
        self.version = int(self.md.fmiVersion[0])
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.types = {v.name: v.type for v in self.md.modelVariables}
        self.messages: list[tuple[int, str]] = []
        self._dir = extract(self.path, unzipdir=tempfile.mkdtemp(prefix="rcrid-test-fmu-"))
        ident = self.md.coSimulation.modelIdentifier
        if self.version == 2:
            self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self._dir,
                                 modelIdentifier=ident, instanceName=instance_name)

            def logger(env, name, status, category, message):
                self.messages.append((status, message.decode()))

            cb = fmi2CallbackFunctions()
            cb.logger = fmi2CallbackLoggerTYPE(logger)
            cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
            cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
            self._cb = cb
            self.fmu.instantiate(callbacks=cb, loggingOn=logging_on)
        else:
            self.fmu = FMU3Slave(guid=self.md.guid, unzipDirectory=self._dir,
                                 modelIdentifier=ident, instanceName=instance_name)

            def log3(env, status, category, message):
                self.messages.append((status, message.decode()))

            self.fmu.instantiate(loggingOn=logging_on, logMessage=log3)
        self.c = self.fmu.component

    # --- life cycle -------------------------------------------------------------------
    def init(self, start: dict | None = None, t0: float = 0.0):
        if self.version == 2:
            self.fmu.setupExperiment(startTime=t0)
            self.set_start(start)
            self.fmu.enterInitializationMode()
        else:
            self.set_start(start)
            self.fmu.enterInitializationMode(startTime=t0)
        self.fmu.exitInitializationMode()
        return self

    def set_start(self, start):
        for name, val in (start or {}).items():
            if self.types[name] in ("Integer", "Int32"):
                self.set_int([name], [int(val)])
            else:
                self.set([name], [float(val)])

    def close(self):
        try:
            self.fmu.terminate()
        except Exception:  # noqa: BLE001 - may be in a state where terminate is illegal
            pass
        try:
            self.fmu.freeInstance()
        finally:
            shutil.rmtree(self._dir, ignore_errors=True)

    # --- variables --------------------------------------------------------------------
    def vrs(self, names):
        return [self.vr[n] for n in names]

    def set(self, names, values):
        if self.version == 2:
            return self.fmu.setReal(self.vrs(names), list(values))
        return self.fmu.setFloat64(self.vrs(names), list(values))

    def get(self, names):
        if self.version == 2:
            return self.fmu.getReal(self.vrs(names))
        return self.fmu.getFloat64(self.vrs(names))

    def set_int(self, names, values):
        if self.version == 2:
            return self.fmu.setInteger(self.vrs(names), list(values))
        return self.fmu.setInt32(self.vrs(names), list(values))

    def get_int(self, names):
        if self.version == 2:
            return self.fmu.getInteger(self.vrs(names))
        return self.fmu.getInt32(self.vrs(names))

    def step(self, t, h):
        return self.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)

    # --- FMU state ----------------------------------------------------------------------
    def get_state(self):
        return self.fmu.getFMUstate() if self.version == 2 else self.fmu.getFMUState()

    def set_state(self, s):
        return self.fmu.setFMUstate(s) if self.version == 2 else self.fmu.setFMUState(s)

    def free_state(self, s):
        return self.fmu.freeFMUstate(s) if self.version == 2 else self.fmu.freeFMUState(s)

    def serialize(self, s) -> bytes:
        if self.version == 2:
            return bytes(self.fmu.serializeFMUstate(s))
        return bytes(self.fmu.serializeFMUState(s))

    def deserialize(self, b: bytes):
        if self.version == 2:
            return self.fmu.deSerializeFMUstate(bytes(b))
        return self.fmu.deserializeFMUState(bytes(b))

    def errors(self):
        return [m for s, m in self.messages if s >= 3]
