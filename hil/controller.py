"""Controller side: the :class:`ControllerStep` interface and its implementations.

A controller step maps the reference ``r`` (n_r,) and the measurement ``y`` (n_y,) of one
sample to the actuator vector ``u`` (n_u,) in volts (``u = ctrl.step(r, y)``,
``ctrl.reset()``). Implementations: :class:`StateSpaceController` (a discrete StateSpace on
``e = r - y``), :class:`CControllerStep` (the generated C controller through ctypes),
:class:`ReferenceStepperStep` (its Python reference), :class:`MappedController` (the maps
``Ty`` and ``Tu`` around another step) and :class:`StallingController` (fault injection).
"""

from __future__ import annotations

import time
from typing import Protocol, runtime_checkable

import numpy as np

from rcrid.errors import InputError
from rcrid.sim.loop import SparseMap
from rcrid.sim.reference import StateSpaceStepper

__all__ = [
    "CControllerStep",
    "ControllerStep",
    "MappedController",
    "ReferenceStepperStep",
    "StallingController",
    "StateSpaceController",
]


@runtime_checkable
class ControllerStep(Protocol):
    """What the controller node needs from a controller."""

    def step(self, r, y):
        """Actuator commands ``u``, shape ``(n_u,)``, in V, from the reference ``r`` and the
        measurement ``y`` of one sample (shapes ``(n_r,)``, ``(n_y,)``, in m or rad)."""

    def reset(self) -> None:
        """Back to the initial (zero) controller state."""


class StateSpaceController(StateSpaceStepper):
    """Discrete StateSpace controller ``u = C x + D e``, ``x+ = A x + B e``, ``e = r - y``.

    Parameters
    ----------
    sys : python-control StateSpace, discrete
        Controller from error (n_y) to actuators (n_u).
    Ts : float, optional
        If given, ``sys.dt`` must equal it.
    """

    def __init__(self, sys, Ts: float | None = None) -> None:
        dt = getattr(sys, "dt", None)
        if not dt or dt is True:
            raise InputError("controller must be a discrete StateSpace with a numeric dt "
                             "(discretize it first, e.g. codegen.discretize)")
        if Ts is not None and abs(float(dt) - Ts) > 1e-12 * Ts:
            raise InputError(f"controller dt = {dt} s does not match the target tick {Ts} s")
        super().__init__(sys)
        self.Ts = float(dt)
        self.n_u = self.n_act
        self.n_y = self.n_ref


class CControllerStep:
    """Adapter for ``rcrid.codegen.cbinding.CController`` (generated C controller via ctypes).

    ``step`` returns the actuator vector as a list; the last status (``saturated``
    flags, ``fault``) is kept in :attr:`status` and faults are counted in
    :attr:`faults`. When the binding exposes its ctypes step function and
    instance (``_f_step``, ``_inst``, ``_Status``), the adapter calls
    ``NAME_step`` directly with preallocated ctypes buffers (about 3x cheaper
    per call than the convenience ``step``, which allocates numpy arrays);
    otherwise, or with ``fast=False``, it uses ``cctrl.step``.
    """

    def __init__(self, cctrl, fast: bool = True) -> None:
        if not (hasattr(cctrl, "step") and hasattr(cctrl, "reset")):
            raise InputError("C controller object needs .step(r, y) and .reset()")
        self.c = cctrl
        self.status = None
        self.faults = 0
        self.fast = bool(fast) and all(hasattr(cctrl, a) for a in
                                        ("_f_step", "_inst", "_Status", "nref", "nmeas", "nact"))
        if self.fast:
            import ctypes

            self._r = (ctypes.c_double * cctrl.nref)()
            self._y = (ctypes.c_double * cctrl.nmeas)()
            self._u = (ctypes.c_double * cctrl.nact)()
            self._st = cctrl._Status()
            self._args = (ctypes.addressof(cctrl._inst), self._r, self._y, self._u,
                          ctypes.addressof(self._st))
            self._f = cctrl._f_step
            self.n_r, self.n_y, self.n_u = cctrl.nref, cctrl.nmeas, cctrl.nact

    def step(self, r, y):
        if not self.fast:
            u, status = self.c.step(r, y)
            self.status = status
            if getattr(status, "fault", 0):
                self.faults += 1
            return np.asarray(u, float).tolist()
        rb, yb = self._r, self._y
        for i in range(self.n_r):
            rb[i] = r[i]
        for i in range(self.n_y):
            yb[i] = y[i]
        self._f(*self._args)
        if self._st.fault:
            self.faults += 1
        self.status = self._st
        return self._u[:]

    def reset(self) -> None:
        self.c.reset()


class ReferenceStepperStep:
    """Adapter for ``rcrid.codegen.realization.ReferenceStepper`` (the Python reference of the
    generated C step, ``step(r, y) -> (u, saturated, fault)``): returns ``u`` and keeps
    the last ``saturated`` flags and fault code (faults counted in :attr:`faults`)."""

    def __init__(self, stepper) -> None:
        self.s = stepper
        self.saturated = None
        self.fault = 0
        self.faults = 0

    def step(self, r, y):
        u, sat, fault = self.s.step(r, y)
        self.saturated, self.fault = sat, fault
        if fault:
            self.faults += 1
        return np.asarray(u, float).tolist()

    def reset(self) -> None:
        self.s.reset()


class MappedController:
    """``v = Tu step(r, Ty y)``: sensor and actuator maps around a controller.

    The maps are applied as :class:`rcrid.sim.loop.SparseMap` (the same operation
    order as the co-simulation masters). ``None`` means identity.
    """

    def __init__(self, inner, Ty=None, Tu=None) -> None:
        self.inner = inner
        self.ty = None if Ty is None else SparseMap(Ty)
        self.tu = None if Tu is None else SparseMap(Tu)

    def step(self, r, y):
        m = y if self.ty is None else self.ty.apply(y)
        u = self.inner.step(r, m)
        return u if self.tu is None else self.tu.apply(np.asarray(u, float))

    def reset(self) -> None:
        self.inner.reset()


class StallingController:
    """Fault injection: on call number ``at_call`` sleep ``seconds`` before stepping."""

    def __init__(self, inner, at_call: int, seconds: float) -> None:
        self.inner, self.at_call, self.seconds = inner, int(at_call), float(seconds)
        self.calls = 0
        self.stalled = False

    def step(self, r, y):
        if self.calls == self.at_call:
            self.stalled = True
            time.sleep(self.seconds)
        self.calls += 1
        return self.inner.step(r, y)

    def reset(self) -> None:
        self.inner.reset()
