"""Access to one co-simulation FMU (FMI 2.0 or 3.0) through fmpy's low-level classes and
raw ctypes pointers (:class:`FMUInstance`), and the variable names the loop uses
(:class:`PlantPorts`, :class:`ControllerPorts`)."""

from __future__ import annotations

import ctypes
from dataclasses import dataclass, field
from pathlib import Path

from rcrid.errors import InputError, RcridError

__all__ = ["CosimError", "FMUInstance", "PlantPorts", "ControllerPorts"]


class CosimError(RcridError, RuntimeError):
    """An FMU call failed or the co-simulation was set up inconsistently."""


class FMUInstance:
    """One co-simulation FMU instance (FMI 2.0 or 3.0) on fmpy's low-level classes.

    The FMU is extracted, instantiated, given ``start`` values (parameters) in
    initialization mode and brought into step mode. The hot-path calls
    (``get``/``set``/``doStep``) bypass fmpy's Python wrappers and use the
    raw ctypes function pointers fmpy loaded, with preallocated buffers.

    Parameters
    ----------
    path : str or Path
        The ``.fmu`` file.
    instance_name : str
    start : dict name -> float, optional
        Values set in initialization mode (parameters, initial inputs).
    """

    def __init__(self, path, instance_name: str, start: dict | None = None):
        import tempfile

        import fmpy
        from fmpy.fmi2 import FMU2Slave
        from fmpy.fmi3 import FMU3Slave

        self.path = Path(path)
        if not self.path.is_file():
            raise InputError(f"FMU not found: {self.path} (run `rcrid build-fmus`?)")
        self.md = fmpy.read_model_description(str(self.path))
        if self.md.coSimulation is None:
            raise InputError(f"{self.path.name} has no co-simulation interface")
        self.version = int(self.md.fmiVersion.split(".")[0])
        self._tmp = tempfile.TemporaryDirectory(prefix="rcrid-fmu-")
        self.unzip_dir = fmpy.extract(str(self.path), unzipdir=self._tmp.name)
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.model_identifier = self.md.coSimulation.modelIdentifier
        guid = self.md.guid if self.version == 2 else self.md.instantiationToken
        self.guid = guid
        kw = dict(guid=guid, unzipDirectory=self.unzip_dir, modelIdentifier=self.model_identifier,
                  instanceName=instance_name)
        if self.version == 2:
            self.fmu = FMU2Slave(**kw)
            self.fmu.instantiate()
            self.fmu.setupExperiment(startTime=0.0)
            self.fmu.enterInitializationMode()
        elif self.version == 3:
            self.fmu = FMU3Slave(**kw)
            self.fmu.instantiate()
            self.fmu.enterInitializationMode(startTime=0.0)
        else:
            raise InputError(f"{self.path.name}: FMI version {self.md.fmiVersion} not supported")
        for name, val in (start or {}).items():
            self.fmu.setReal([self.vr(name)], [float(val)]) if self.version == 2 else \
                self.fmu.setFloat64([self.vr(name)], [float(val)])
        self.fmu.exitInitializationMode()
        self.component = self.fmu.component
        # Hot-path functions: fresh ctypes function pointers into the same loaded library
        # (dlopen of the same path returns the same handle) *without* argtypes, called with
        # ready-made ctypes objects -- about twice as fast as fmpy's argtype-converting
        # pointers, which stay untouched for fmpy's own calls.
        self._lib = ctypes.CDLL(self.fmu.dll._name)
        self._c = ctypes.c_void_p(self.component)

        def raw(name):
            fn = self._lib[name]
            fn.restype = ctypes.c_int
            fn.argtypes = None
            return fn

        if self.version == 2:
            self._raw_get = raw("fmi2GetReal")
            self._raw_set = raw("fmi2SetReal")
            self._raw_step = raw("fmi2DoStep")
        else:
            self._raw_get = raw("fmi3GetFloat64")
            self._raw_set = raw("fmi3SetFloat64")
            self._raw_step = raw("fmi3DoStep")
            self._ev = ctypes.c_bool(False)
            self._term = ctypes.c_bool(False)
            self._early = ctypes.c_bool(False)
            self._last = ctypes.c_double(0.0)
        self._closed = False

    @property
    def binary_path(self) -> Path:
        plat = "linux64" if self.version == 2 else "x86_64-linux"
        return Path(self.unzip_dir) / "binaries" / plat / f"{self.model_identifier}.so"

    def vr(self, name: str) -> int:
        try:
            return int(self.vars[name].valueReference)
        except KeyError:
            raise InputError(
                f"{self.path.name} has no variable {name!r}; it has "
                f"{sorted(self.vars)[:40]}"
            ) from None

    def count_output(self, name: str = "n_faults") -> int | None:
        """An integer output (e.g. the controller's ``n_faults``), or None without one."""
        v = self.vars.get(name)
        if v is None or v.causality != "output" or v.type not in ("Integer", "Int32"):
            return None
        vr = [int(v.valueReference)]
        val = self.fmu.getInteger(vr) if self.version == 2 else self.fmu.getInt32(vr)
        return int(val[0])

    def names(self, causality: str) -> list[str]:
        return [v.name for v in self.md.modelVariables if v.causality == causality]

    def getter(self, names: list[str]):
        """Return ``(buffer, call)``; ``call()`` fills ``buffer`` and returns the FMI status."""
        n = len(names)
        vrs = (ctypes.c_uint32 * n)(*[self.vr(nm) for nm in names])
        buf = (ctypes.c_double * n)()
        f, c, nn = self._raw_get, self._c, ctypes.c_size_t(n)
        if self.version == 2:
            return buf, (lambda: f(c, vrs, nn, buf))
        return buf, (lambda: f(c, vrs, nn, buf, nn))

    def setter(self, names: list[str]):
        """Return ``(buffer, call)``; ``call()`` writes ``buffer`` to the FMU."""
        n = len(names)
        vrs = (ctypes.c_uint32 * n)(*[self.vr(nm) for nm in names])
        buf = (ctypes.c_double * n)()
        f, c, nn = self._raw_set, self._c, ctypes.c_size_t(n)
        if self.version == 2:
            return buf, (lambda: f(c, vrs, nn, buf))
        return buf, (lambda: f(c, vrs, nn, buf, nn))

    def stepper(self):
        """Return ``step(t, h) -> status``."""
        f, c = self._raw_step, self._c
        tt, hh = ctypes.c_double(0.0), ctypes.c_double(0.0)
        if self.version == 2:
            yes = ctypes.c_int(1)

            def step2(t, h):
                tt.value = t
                hh.value = h
                return f(c, tt, hh, yes)

            return step2
        yes3 = ctypes.c_bool(True)
        ev, term, early, last = (ctypes.byref(x) for x in (self._ev, self._term, self._early,
                                                          self._last))

        def step3(t, h):
            tt.value = t
            hh.value = h
            return f(c, tt, hh, yes3, ev, term, early, last)

        return step3

    def get_values(self, names: list[str]) -> list[float]:
        buf, call = self.getter(names)
        st = call()
        if st > 1:
            raise CosimError(f"{self.path.name}: get of {names} failed with status {st}")
        return list(buf)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self.fmu.terminate()
        except Exception:  # noqa: BLE001 - an FMU in error state may refuse terminate
            pass
        try:
            self.fmu.freeInstance()
        finally:
            self._tmp.cleanup()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


@dataclass
class PlantPorts:
    """Variable names of the plant FMU used by the loop (in signal order)."""

    inputs: list[str]
    outputs: list[str]
    start: dict = field(default_factory=dict)


@dataclass
class ControllerPorts:
    """Variable names of the controller FMU: references, measurements, outputs."""

    ref: list[str]
    meas: list[str]
    out: list[str]
    start: dict = field(default_factory=dict)
