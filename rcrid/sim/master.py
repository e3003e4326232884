"""The fixed-step Python master (:class:`CosimMaster`): a controller FMU and a plant FMU
stepped through the loop of :mod:`rcrid.sim.loop` with preallocated ctypes buffers."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from rcrid.errors import InputError
from rcrid.quantizer import quantize
from rcrid.scenarios import Scenario
from rcrid.sim.fmu import ControllerPorts, CosimError, FMUInstance, PlantPorts
from rcrid.sim.loop import LoopConfig
from rcrid.sim.results import CosimResult

__all__ = ["CosimMaster"]


class CosimMaster:
    """Fixed-step master for a controller FMU and a plant FMU (see the module docstring).

    Parameters
    ----------
    controller_fmu, plant_fmu : path
        Co-simulation FMUs (FMI 2.0 or 3.0, need not be the same version).
    loop : LoopConfig
    controller_ports : ControllerPorts
    plant_ports : PlantPorts
    """

    def __init__(self, controller_fmu, plant_fmu, loop: LoopConfig,
                 controller_ports: ControllerPorts, plant_ports: PlantPorts):
        self.controller_fmu = Path(controller_fmu)
        self.plant_fmu = Path(plant_fmu)
        self.loop = loop
        self.cports = controller_ports
        self.pports = plant_ports
        if len(plant_ports.inputs) != loop.n_in or len(plant_ports.outputs) != loop.n_out:
            raise InputError(
                f"plant ports {len(plant_ports.inputs)} in / {len(plant_ports.outputs)} out do "
                f"not match the loop ({loop.n_in} in / {loop.n_out} out)"
            )
        if len(controller_ports.out) != loop.n_act or len(controller_ports.meas) != loop.n_ref:
            raise InputError(
                f"controller ports {len(controller_ports.meas)} meas / {len(controller_ports.out)}"
                f" out do not match the loop ({loop.n_ref} / {loop.n_act})"
            )
        if controller_ports.ref and len(controller_ports.ref) != loop.n_ref:
            raise InputError("controller reference ports must match the number of references")

    def open(self) -> tuple[FMUInstance, FMUInstance]:
        ctrl = FMUInstance(self.controller_fmu, "controller", self.cports.start)
        try:
            plant = FMUInstance(self.plant_fmu, "plant", self.pports.start)
        except Exception:
            ctrl.close()
            raise
        return ctrl, plant

    def run(self, scenario: Scenario, *, log: bool = True, mode: str = "full") -> CosimResult:
        """Run the scenario from fresh FMU instances.

        Parameters
        ----------
        scenario : Scenario
        log : bool
            Log the signals (False only for overhead measurements; the result then
            holds zeros).
        mode : {"full", "calls"}
            ``"calls"`` performs only the FMU calls with the same buffers and no
            signal processing (overhead breakdown in the benchmark).
        """
        self.loop.check_scenario(scenario)
        ctrl, plant = self.open()
        try:
            t0 = time.perf_counter()
            c0 = time.process_time()
            raw = self._loop(ctrl, plant, scenario, log=log, mode=mode)
            wall = time.perf_counter() - t0
            cpu = time.process_time() - c0
            n_faults = ctrl.count_output("n_faults")
        finally:
            ctrl.close()
            plant.close()
        meta = {"controller_fmu": str(self.controller_fmu), "plant_fmu": str(self.plant_fmu),
                "fmi_versions": [ctrl.version, plant.version], "controller_faults": n_faults}
        return CosimResult.from_raw(scenario, self.loop, *raw, wall_time=wall, cpu_time=cpu,
                                    engine="python-master", meta=meta)

    def _loop(self, ctrl: FMUInstance, plant: FMUInstance, sc: Scenario, *, log: bool,
              mode: str):
        loop = self.loop
        N, Ts = sc.n_steps, loop.Ts
        n_in, n_out, n_ref, n_act = loop.n_in, loop.n_out, loop.n_ref, loop.n_act
        ybuf, pget = plant.getter(self.pports.outputs)
        pin, pset = plant.setter(self.pports.inputs)
        pstep = plant.stepper()
        cin_names = list(self.cports.ref) + list(self.cports.meas)
        cin, cset = ctrl.setter(cin_names)
        ubuf, cget = ctrl.getter(self.cports.out)
        cstep = ctrl.stepper()
        has_ref = bool(self.cports.ref)
        off = n_ref if has_ref else 0
        w = (sc.d_out + sc.noise).tolist()
        r = sc.r.tolist()
        d_in = sc.d_in.tolist()
        q = sc.quant
        lo = loop.u_min.tolist()
        hi = loop.u_max.tolist()
        gain = loop.input_gain.tolist()
        tymap, tumap = loop.ty_map(), loop.tu_map()
        Y, M, U, V = [], [], [], []
        # delay line: slot j holds the clamped command of step k - d (ring of d entries)
        d = loop.delay_samples
        j = 0
        pipe = [[0.0] * n_in for _ in range(d)]
        rng_out, rng_in, rng_ref, rng_act = range(n_out), range(n_in), range(n_ref), range(n_act)
        if mode == "calls":
            for k in range(N):
                t = k * Ts
                st = pget() | cset() | cstep(t, Ts) | cget() | pset() | pstep(t, Ts)
                if st > 1:
                    self._fail(ctrl, plant, k)
            Z = np.zeros
            return Z((N, n_out)), Z((N, n_ref)), Z((N, n_act)), Z((N, n_in))
        for k in range(N):
            t = k * Ts
            st = pget()
            y = ybuf[:]
            wk = w[k]
            s = [y[i] + wk[i] for i in rng_out]
            if q > 0.0:
                s = [quantize(x, q) for x in s]
            m = s if tymap is None else tymap.apply(s)
            if has_ref:
                rk = r[k]
                for i in rng_ref:
                    cin[i] = rk[i]
            for i in rng_ref:
                cin[off + i] = m[i]
            st |= cset() | cstep(t, Ts) | cget()
            u = ubuf[:]
            v = u if tumap is None else tumap.apply(u)
            dk = d_in[k]
            vs = [hi[i] if v[i] > hi[i] else (lo[i] if v[i] < lo[i] else v[i]) for i in rng_in]
            if d:
                hold = pipe[j]
                pipe[j] = vs
                j = j + 1 if j + 1 < d else 0
            else:
                hold = vs
            for i in rng_in:
                pin[i] = gain[i] * hold[i] + dk[i]
            st |= pset() | pstep(t, Ts)
            if st > 1:
                self._fail(ctrl, plant, k)
            if log:
                Y.append(y)
                M.append(m)
                U.append(u)
                V.append(v)
        _ = rng_act
        if not log:
            Z = np.zeros
            return Z((N, n_out)), Z((N, n_ref)), Z((N, n_act)), Z((N, n_in))
        return np.array(Y), np.array(M), np.array(U), np.array(V)

    @staticmethod
    def _fail(ctrl: FMUInstance, plant: FMUInstance, k: int):
        raise CosimError(
            f"an FMI call failed at step {k} (t = {k} * Ts); see the FMU log messages above "
            f"(controller {ctrl.path.name}, plant {plant.path.name})"
        )
