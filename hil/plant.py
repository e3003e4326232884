"""Plant side of the target emulator: the :class:`PlantStepper` interface.

A plant stepper is advanced once per target tick (``read`` the sensors at ``t_k``, ``write``
the input held over ``[t_k, t_{k+1})``, ``advance``), the order of the co-simulation
reference loop, so the lock-step rehearsal reproduces the co-simulation. Implementations:
:class:`ZOHPlant` (exact ZOH of a StateSpace) and :class:`FMUPlant` (a plant FMU, FMI 2.0
or 3.0, through fmpy).
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from rcrid.errors import HILError, InputError
from rcrid.lti import ss_matrices, zoh

__all__ = ["FMUPlant", "PlantStepper", "ZOHPlant"]


@runtime_checkable
class PlantStepper(Protocol):
    """What the target emulator needs from a plant.

    Examples
    --------
    ::

        y = plant.read()      # sensors at t_k (with the input held over the previous interval)
        plant.write(u)        # input held over [t_k, t_{k+1})
        plant.advance()       # to t_{k+1} = (k+1) * Ts, time computed from the integer k

    This is the order of the co-simulation reference loop (``y_k = C x_k + D u_{k-1}``).
    """

    n_u: int
    n_y: int
    Ts: float

    def reset(self) -> None:
        """Back to the initial state at ``t = 0``."""

    def read(self) -> np.ndarray:
        """Sensor values at the current tick ``t_k``, shape ``(n_y,)``, in m (or rad)."""

    def write(self, u) -> None:
        """Hold the plant input ``u``, shape ``(n_u,)``, in V, over ``[t_k, t_{k+1})``."""

    def advance(self) -> None:
        """Integrate to ``t_{k+1} = (k + 1) Ts`` (time from the integer step count)."""


class ZOHPlant:
    """Exact ZOH discretization of a continuous (or already discrete) StateSpace.

    Parameters
    ----------
    sys : python-control StateSpace
        Continuous plant (``dt == 0``) from inputs (V) to sensors (m), or a discrete
        one whose ``dt`` equals ``Ts``.
    Ts : float
        Sample time in s.
    x0 : array (nx,), optional
        Initial state.

    Notes
    -----
    ``read`` returns ``C x + D u_prev`` and ``advance`` computes ``x = Ad x + Bd u``
    with numpy in exactly the form used by :func:`rcrid.sim.reference.simulate_reference`,
    so both agree bit for bit.
    """

    def __init__(self, sys, Ts: float, x0=None) -> None:
        if not (np.isfinite(Ts) and Ts > 0):
            raise InputError(f"Ts must be a positive sample time, got {Ts}")
        A, B, C, D = ss_matrices(sys)
        dt = getattr(sys, "dt", 0) or 0
        if dt in (0, None):
            self.Ad, self.Bd = zoh(A, B, Ts)
        elif dt is True or abs(float(dt) - Ts) > 1e-12 * Ts:
            raise InputError(f"discrete plant has dt = {dt}, the target ticks at Ts = {Ts}")
        else:
            self.Ad, self.Bd = A, B
        self.C, self.D = C, D
        # D = 0 (strictly proper plant): skip the product; same values (up to the sign of 0)
        self._has_d = bool(np.any(D != 0))
        self.Ts = float(Ts)
        self.n_u = B.shape[1]
        self.n_y = C.shape[0]
        self.nx = A.shape[0]
        self._x0 = np.zeros(self.nx) if x0 is None else np.asarray(x0, float).reshape(self.nx)
        self.reset()

    def reset(self) -> None:
        self.x = self._x0.copy()
        self.u = np.zeros(self.n_u)
        self.k = 0

    def read(self) -> np.ndarray:
        if self._has_d:
            return self.C @ self.x + self.D @ self.u
        return self.C @ self.x

    def write(self, u) -> None:
        self.u = np.asarray(u, float)

    def advance(self) -> None:
        self.x = self.Ad @ self.x + self.Bd @ self.u
        self.k += 1


class FMUPlant:
    """A plant FMU (FMI 2.0 or 3.0 co-simulation) as a plant stepper.

    Built on :class:`rcrid.sim.fmu.FMUInstance` (fmpy's ``FMU2Slave``/``FMU3Slave``,
    with the hot-path get/set/doStep through the raw ctypes function pointers and
    preallocated buffers).

    Parameters
    ----------
    path : str or Path
        The ``.fmu`` file.
    Ts : float
        Communication step in s; time is ``k * Ts`` from the integer tick ``k``.
    inputs, outputs : list of str, optional
        Variable names, in channel order. Default: all real variables with
        causality ``input`` / ``output`` in model-description order.
    start : dict name -> float, optional
        Values set in initialization mode (parameters).
    """

    def __init__(self, path: str | Path, Ts: float, inputs=None, outputs=None,
                 start: dict | None = None) -> None:
        import fmpy

        path = Path(path)
        if not path.is_file():
            raise InputError(f"plant FMU {path} does not exist; build it with `rcrid build-fmus`")
        if not (np.isfinite(Ts) and Ts > 0):
            raise InputError(f"Ts must be a positive sample time, got {Ts}")
        md = fmpy.read_model_description(str(path))
        if md.coSimulation is None:
            raise HILError(f"{path.name} has no co-simulation interface")
        real = ("Real", "Float64")

        def pick(names, causality):
            if names is not None:
                return list(names)
            return [v.name for v in md.modelVariables
                    if v.causality == causality and v.type in real]

        self.path = path
        self.input_names = pick(inputs, "input")
        self.output_names = pick(outputs, "output")
        if not self.input_names or not self.output_names:
            raise HILError(f"{path.name}: no real inputs or outputs found")
        self.n_u, self.n_y, self.Ts = len(self.input_names), len(self.output_names), float(Ts)
        self.start = dict(start or {})
        self._inst = None
        self.reset()

    def reset(self) -> None:
        from rcrid.sim.fmu import FMUInstance

        if self._inst is not None:
            self._inst.close()
        self._inst = FMUInstance(self.path, "plant", self.start)
        self._ybuf, self._get = self._inst.getter(self.output_names)
        self._ubuf, self._set = self._inst.setter(self.input_names)
        self._step = self._inst.stepper()
        self.k = 0

    def read(self) -> np.ndarray:
        if self._get() > 1:
            raise HILError(f"{self.path.name}: getting the outputs failed at tick {self.k}")
        return np.array(self._ybuf[:])

    def write(self, u) -> None:
        buf = self._ubuf
        for i in range(self.n_u):
            buf[i] = float(u[i])
        if self._set() > 1:
            raise HILError(f"{self.path.name}: setting the inputs failed at tick {self.k}")

    def advance(self) -> None:
        if self._step(self.k * self.Ts, self.Ts) > 1:
            raise HILError(f"{self.path.name}: doStep failed at tick {self.k}")
        self.k += 1

    def close(self) -> None:
        if self._inst is not None:
            self._inst.close()
            self._inst = None
