"""Co-simulation setups: the plant FMUs, the controller FMUs and the loop of one plant and
controller (:func:`make_setup`), with the three engines that run them (:class:`CosimSetup`:
compiled runner, Python master, pure-Python reference)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rcrid.errors import InputError
from rcrid.scenarios import Scenario, make_scenario
from rcrid.sim.fmu import ControllerPorts, PlantPorts
from rcrid.sim.loop import LoopConfig
from rcrid.sim.master import CosimMaster
from rcrid.sim.reference import simulate_reference
from rcrid.sim.results import CosimResult

__all__ = ["PLANT_FMU_U_MAX", "CosimSetup", "make_setup"]


#: value of the plant FMU's internal clamp parameter ``u_max`` in co-simulation: the DAC
#: clamp lives in the master (counted there), and the input disturbance -- a force acting
#: on the mechanics, not a voltage through the amplifier -- must not be clipped by it
PLANT_FMU_U_MAX = 1e9


@dataclass
class CosimSetup:
    """Everything needed to run one loop with FMUs and with the reference.

    Attributes
    ----------
    loop : LoopConfig
    plant_ss : StateSpace
        Continuous plant from the plant-FMU inputs (V) to its sensors (m), i.e. the model
        the plant FMU integrates (including its force constant).
    controller_fmus, plant_fmus : dict FMI version -> Path
    controller_ports, plant_ports : ControllerPorts, PlantPorts
    realization : codegen.realization.DeltaRealization
        The realized discrete controller inside the controller FMU.
    model_input_per_volt : ndarray (n_in,)
        Plant-model input units (N for the three-mass system, V for the reticle stage) per
        FMU input volt; converts an input disturbance given in model units to FMU units.
    info : dict
    channel_index : list of int or None
        Controlled coordinate of each designed channel (``cosim.move_channel`` indexes
        it), or None when the design covers every coordinate.
    """

    loop: LoopConfig
    plant_ss: object
    controller_fmus: dict
    plant_fmus: dict
    controller_ports: ControllerPorts
    plant_ports: PlantPorts
    realization: object
    model_input_per_volt: np.ndarray
    info: dict = field(default_factory=dict)
    channel_index: list[int] | None = None

    def reference_stepper(self):
        from rcrid.codegen.realization import ReferenceStepper

        return ReferenceStepper(self.realization)

    def reference(self, scenario: Scenario) -> CosimResult:
        """Pure-Python reference run of ``scenario``."""
        return simulate_reference(self.plant_ss, self.reference_stepper(), scenario, self.loop)

    def master(self, fmi_version: int = 2, plant_fmi_version: int | None = None) -> CosimMaster:
        pv = fmi_version if plant_fmi_version is None else plant_fmi_version
        return CosimMaster(self.controller_fmus[fmi_version], self.plant_fmus[pv], self.loop,
                           self.controller_ports, self.plant_ports)

    def runner(self, fmi_version: int = 2, plant_fmi_version: int | None = None,
               build_dir: Path | None = None):
        from rcrid.sim.runner import CompiledRunner

        pv = fmi_version if plant_fmi_version is None else plant_fmi_version
        return CompiledRunner(self.controller_fmus[fmi_version], self.plant_fmus[pv], self.loop,
                              self.controller_ports, self.plant_ports, build_dir=build_dir)

    def run(self, scenario: Scenario, engine: str = "c", fmi_version: int = 2) -> CosimResult:
        """Run with ``engine`` in {"c", "python", "reference"}."""
        if engine == "c":
            return self.runner(fmi_version).run(scenario)
        if engine == "python":
            return self.master(fmi_version).run(scenario)
        if engine == "reference":
            return self.reference(scenario)
        raise InputError(f"engine must be 'c', 'python' or 'reference', got {engine!r}")

    def scenario(self, cosim, *, name: str = "cosim", duration_s: float | None = None) -> Scenario:
        """The scenario of a ``[cosim]`` table (a study's ``cosim``) for this setup.

        The move is on ``cosim.move_channel``: an index into :attr:`channel_index` (the
        controlled coordinates of a designed block) when there is one, else into the
        controlled coordinates. Input disturbances are given in the
        plant model's input units (N for the three-mass system, V for the reticle stage)
        and converted to FMU input volts. ``duration_s`` overrides ``cosim.duration_s``.
        """
        cs = cosim
        loop = self.loop
        axis = cs.move_channel
        chan = self.channel_index
        if chan is not None:
            if axis >= len(chan):
                raise InputError(f"cosim.move_channel {axis} is outside the {len(chan)} designed "
                                 f"channels; set cosim.move_channel to 0..{len(chan) - 1}")
            axis = int(chan[axis])
        if axis >= loop.n_ref:
            raise InputError(f"cosim.move_channel {axis} is out of range 0..{loop.n_ref - 1}")
        ins, outs = [], []
        for d in cs.disturbances:
            if d.kind == "input_step":
                if d.channel >= loop.n_in:
                    raise InputError(f"input disturbance channel {d.channel} >= {loop.n_in}")
                amp = d.amplitude / self.model_input_per_volt[d.channel]
                ins.append({"t": d.time_s, "amplitude": amp, "channel": d.channel})
            else:
                if d.channel >= loop.n_out:
                    raise InputError(f"output disturbance channel {d.channel} >= {loop.n_out}")
                outs.append({"t": d.time_s, "amplitude": d.amplitude, "channel": d.channel})
        return make_scenario(
            Ts=loop.Ts, duration=cs.duration_s if duration_s is None else duration_s,
            n_ref=loop.n_ref, n_in=loop.n_in, n_out=loop.n_out,
            move={"distance": cs.move_m, "duration": cs.move_time_s, "t_start": cs.move_start_s,
                  "axis": axis} if cs.move_m != 0 else None,
            input_steps=ins, output_steps=outs, noise_sigma=cs.noise_std, seed=cs.seed,
            quant=cs.quantization_m, name=name,
        )


def make_setup(model, controller, workdir: str | Path, *, fs_hz: float = 10000.0,
               u_min: float = -10.0, u_max: float = 10.0, ctrl_limit: float | None = None,
               method: str = "tustin", prewarp_hz: float | None = None,
               name: str = "ctrl", k_act: float | None = None, Tu=None,
               versions=(2, 3), plant_fmus: dict | None = None,
               codegen_options: dict | None = None, delay_samples: int = 1) -> CosimSetup:
    """Build the plant FMUs and the controller FMUs for ``controller`` in ``workdir``.

    Parameters
    ----------
    model : codegen.plantfmu.PlantModel
        The plant the plant FMU integrates (FMU inputs in V).
    controller : StateSpace (continuous) or codegen DiscreteController / DeltaRealization
        Controller from the errors ``e = r - m`` (controlled coordinates) to the controller
        outputs in V: the plant input for the three-mass system, the decoupled (Tu) input
        for the reticle stage. A continuous one is discretized at ``fs_hz`` (Tustin,
        prewarped at the loop crossover unless ``prewarp_hz`` is given).
    workdir : path
        Where the C sources and FMUs go.
    u_min, u_max : float
        DAC range per plant input (V).
    ctrl_limit : float, optional
        Output limit of the controller core. Default: the DAC range when the controller
        drives the plant inputs directly (SISO), else ``1e3`` (the decoupled commands are
        mapped by Tu before the DAC, which is the physical limit).
    k_act : float, optional
        Replaces the model's actuator constant (N/V).
    Tu : ndarray (n_in, n_act), optional
        Input decoupling: controller outputs -> plant inputs (with ``model.Ty`` the
        controller sees the decoupled coordinates).
    plant_fmus : dict, optional
        Reuse already built plant FMUs (FMI version -> path).
    codegen_options : dict, optional
        Extra keyword arguments of :func:`rcrid.codegen.csource.generate_c` (precision, fault
        policy, provenance).
    delay_samples : int
        Computational delay of the loop in samples (:class:`rcrid.sim.loop.LoopConfig`).
    """
    import control

    from rcrid.codegen.controllerfmu import build_controller_fmus, controller_variable_names
    from rcrid.codegen.csource import generate_c
    from rcrid.codegen.discretize import DiscreteController as CGDiscrete
    from rcrid.codegen.discretize import discretize
    from rcrid.codegen.plantfmu import Q_NAMES, build_plant_fmus, plant_variable_names
    from rcrid.codegen.realization import DeltaRealization

    work = Path(workdir)
    work.mkdir(parents=True, exist_ok=True)
    import dataclasses

    if k_act is not None:
        model = dataclasses.replace(model, k_act=float(k_act))
    Tu = None if Tu is None else np.asarray(Tu, float)
    Ty = model.Ty
    gain = model.input_gain
    plant_ss = control.ss(model.A, model.B * gain, model.C, model.D)
    if Ty is not None and Tu is not None:
        design_plant = control.ss(model.A, model.B * gain @ Tu, Ty @ model.C,
                                  Ty @ model.D @ Tu)
    else:
        design_plant = plant_ss
    ts = 1.0 / fs_hz
    if isinstance(controller, control.StateSpace) and not controller.isdtime():
        dctrl = discretize(controller, fs_hz, method,
                           prewarp_hz=prewarp_hz,
                           plant=design_plant if prewarp_hz is None else None)
    elif isinstance(controller, CGDiscrete | DeltaRealization | control.StateSpace):
        dctrl = controller
    else:
        raise InputError(f"cannot co-simulate a controller of type {type(controller).__name__}")
    lim = ctrl_limit if ctrl_limit is not None else (u_max if Tu is None else 1e3)
    lo = u_min if (ctrl_limit is None and Tu is None) else -lim
    csrc = generate_c(dctrl, name, work / "controller", u_min=lo, u_max=lim,
                      **(codegen_options or {}))
    cfmus = build_controller_fmus(csrc, work / "controller", versions=versions)
    if plant_fmus is None:
        plant_fmus = build_plant_fmus(model, work / "plant", step=ts, versions=versions)
    real = csrc.realization
    cn = controller_variable_names(real)
    pn = plant_variable_names(model)
    loop = LoopConfig(Ts=ts, n_in=len(pn["inputs"]), n_out=len(pn["outputs"]), u_min=u_min,
                      u_max=u_max, Tu=Tu, Ty=Ty, input_gain=1.0,
                      input_names=list(pn["inputs"]), output_names=list(pn["outputs"]),
                      ref_names=[q for q in pn["decoupled"]] if Ty is not None
                      else list(model.output_names), delay_samples=delay_samples,
                      ref_units=[u for _, u in Q_NAMES] if Ty is not None
                      else list(model.output_units or ["m"] * len(model.output_names)))
    if abs(real.ts - ts) > 1e-12 * ts:
        raise InputError(f"controller sample time {real.ts} differs from 1/fs_hz = {ts}")
    return CosimSetup(
        loop=loop,
        plant_ss=plant_ss,
        controller_fmus=cfmus,
        plant_fmus=plant_fmus,
        controller_ports=ControllerPorts(ref=cn["ref"], meas=cn["meas"], out=cn["out"]),
        plant_ports=PlantPorts(inputs=pn["inputs"], outputs=pn["outputs"],
                               start={"u_max": PLANT_FMU_U_MAX}),
        realization=real,
        model_input_per_volt=np.full(loop.n_in, gain),
        info={"plant": model.name, "name": name, "fs_hz": fs_hz, "k_act": model.k_act,
              "k_nominal": model.k_nominal, "ctrl_limit": [lo, lim],
              "design_plant": design_plant},
    )
