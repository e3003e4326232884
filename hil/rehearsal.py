"""One HIL rehearsal of a study: the glue between a co-simulation setup and the runners.

:func:`rehearse` takes the study's :class:`rcrid.sim.setup.CosimSetup` (plant FMUs, the realized
discrete controller, the loop with Tu/Ty and the DAC range), builds the plant stepper
(plant FMU or exact-ZOH Python plant), the controller (generated C code through ctypes or
its Python reference stepper), the DBC signal list and the scenario of the study's
``[cosim]`` table, and runs it over the chosen transport and mode. ``rcrid hil`` and the
pipeline's ``hil`` stage both call it.
"""

from __future__ import annotations

import logging
from pathlib import Path

from rcrid.errors import HILError, InputError

__all__ = ["SensorRangeError", "check_sensor_range", "frame_layout", "hil_signals", "rehearse",
           "study_run_args", "study_signals"]

log = logging.getLogger(__name__)


class SensorRangeError(HILError):
    """Sensor values left the frame range during a rehearsal (they reached the controller
    clipped). ``result`` is the :class:`rcrid.hil.runner.HILResult`, kept as evidence."""

    def __init__(self, message: str, result) -> None:
        super().__init__(message)
        self.result = result


def _dac_limit(loop) -> float:
    return float(max(abs(float(min(loop.u_min))), abs(float(max(loop.u_max)))))


def hil_signals(loop, fd: bool, study_name: str, sensor_lsb: float | None = None,
                actuator_bits: int | None = None):
    """The DBC signal list of a loop: one sensor per plant output, one actuator per input.

    ``sensor_lsb`` (m) is the sensor resolution and ``actuator_bits`` the actuator value
    width written to the DBC (None: the variant's default, see :mod:`rcrid.hil.dbc`). The actuator
    full scale is the DAC range.
    """
    from rcrid.hil.dbc import HILSignals, SignalSpec

    lim = _dac_limit(loop)
    return HILSignals(
        sensors=[SignalSpec(n, "m", resolution=sensor_lsb) for n in loop.output_names],
        actuators=[SignalSpec(n, "V", limit=lim, bits=actuator_bits) for n in loop.input_names],
        variant="fd" if fd else "classic", study=study_name)


def frame_layout(setup, scenario, fd: bool = False) -> dict:
    """Sensor and actuator frame layout for a scenario.

    Sensors (:func:`rcrid.hil.dbc.choose_sensor_frames`): the peak is that of the sensor values the
    scenario produces in the frame-free co-simulation reference
    (:meth:`rcrid.sim.setup.CosimSetup.reference`: plant output plus output disturbance and
    noise, ADC-quantized), i.e. exactly what the target sends when the rehearsal reproduces
    the co-simulation. The resolution is the ADC step ``cosim.quantization_m`` (so quantized
    values encode exactly), or :data:`rcrid.hil.dbc.DEFAULT_SENSOR_RESOLUTION_M` when the
    scenario has none.

    Actuators (:func:`rcrid.hil.dbc.choose_actuator_frames`): the peak of the same reference
    run's commands (clipped to the DAC range ±u_max, the actuator values' full scale).

    Returns the sensor dict with the actuator keys merged in (``actuator_bits``,
    ``actuator_lsb_v``, ``command_peak_v``, ``command_steps``, ``actuator_description``, ...).
    """
    import numpy as np
    from rcrid.hil.dbc import (
        DEFAULT_SENSOR_RESOLUTION_M,
        choose_actuator_frames,
        choose_sensor_frames,
    )

    from rcrid.quantizer import quantize

    ref = setup.reference(scenario)
    lim = _dac_limit(setup.loop)
    cmd = np.abs(np.clip(ref.v, -lim, lim))
    cpeak = float(cmd.max()) if cmd.size and np.all(np.isfinite(cmd)) else (
        0.0 if not cmd.size else float("inf"))
    act = choose_actuator_frames(cpeak, lim)
    s = ref.y + (scenario.d_out + scenario.noise)
    q = float(scenario.quant)
    if q > 0:
        s = quantize(s, q)
    a = np.abs(s)
    peak = float(a.max()) if np.all(np.isfinite(a)) else float("inf")
    sen = choose_sensor_frames(peak, q if q > 0 else DEFAULT_SENSOR_RESOLUTION_M, fd=fd)
    return {**sen, **act}


def study_signals(study, setup, *, fd: bool | None = None, duration_s: float | None = None):
    """``(HILSignals, layout)`` of a study: its loop's channels with the sensor and actuator
    frames sized for its ``[cosim]`` scenario (over ``duration_s``, default the HIL
    duration; :func:`frame_layout`). The pipeline writes the deployed DBC from it and hands
    the same pair to :func:`rehearse`."""
    fd = bool(study.hil.can_fd) if fd is None else bool(fd)
    dur = study.hil_duration_s if duration_s is None else duration_s
    layout = frame_layout(setup, _study_scenario(study, setup, dur), fd)
    return _signals_for(setup.loop, study.name, layout), layout


def _study_scenario(study, setup, duration_s):
    """The study's ``[cosim]`` scenario over ``duration_s`` (the same as
    :func:`rcrid.cases.scenario_from_study`)."""
    return setup.scenario(study.cosim, name=f"{study.name}:cosim", duration_s=duration_s)


def _signals_for(loop, name: str, layout: dict):
    return hil_signals(loop, layout["variant"] == "fd", name, sensor_lsb=layout["sensor_lsb_m"],
                       actuator_bits=layout["actuator_bits"])


def check_sensor_range(res) -> None:
    """Raise :class:`SensorRangeError` if any sensor value of ``res`` left the frame range.

    A clipped measurement reaches the controller wrong, so such a rehearsal verifies
    nothing; the one-line message names the channel, the count, the range and the peak.
    """
    bad = res.sensor_range_violations()
    if not bad:
        return
    b = max(bad, key=lambda x: x["ticks"])
    more = f" (and {len(bad) - 1} more channel(s))" if len(bad) > 1 else ""
    first = f", first at t = {b['first_t_s']:.4g} s" if b["first_t_s"] is not None else ""
    lay = res.layout.get("description") if res.layout else None
    raise SensorRangeError(
        f"HIL sensor values clipped: {b['name']} left the frame range "
        f"+-{b['range_m'] * 1e3:.4g} mm in {b['ticks']} of {res.n_ticks} ticks (|s| up to "
        f"{b['peak_m'] * 1e3:.4g} mm{first}){more}; the controller saw clipped "
        f"measurements, so the rehearsal is not valid"
        + (f" [frames: {lay}]" if lay else ""), res)


def rehearse(study, setup, c_dir: str | Path, *, transport: str = "virtual",
             mode: str = "lockstep", rate_hz: float | None = None,
             duration_s: float | None = None, fd: bool | None = None, plant: str = "fmu",
             fmi: int = 2, controller: str = "c", rt_priority: int | None = None,
             fault_rates: dict[str, float] | None = None, fault_seed: int = 0,
             vcan: str = "vcan0", nodes: str | None = None, act_faults: dict | None = None,
             sen_faults: dict | None = None, stall=None, signals=None):
    """Rehearse the study's controller against the target emulator.

    Parameters
    ----------
    study : rcrid.study.Study
    setup : rcrid.sim.setup.CosimSetup
        From :func:`rcrid.cases.setup_for_study` (FMUs and the realized controller).
    c_dir : path
        Where the generated C controller for the ctypes binding is written.
    transport : {"virtual", "socket", "socketcan"}
    mode : {"lockstep", "wallclock"}
    rate_hz, duration_s, fd
        Wall-clock tick rate, rehearsal length (model time) and CAN FD; default from the
        study's ``[hil]`` table (rate: ``hil.rate_hz`` or ``deploy.fs_hz``; duration:
        ``hil.duration_s`` or ``cosim.duration_s``).
    plant : {"fmu", "python"}
        Plant FMU (FMI version ``fmi``) or the exact-ZOH Python plant.
    controller : {"c", "python"}
        Generated C code through ctypes, or its Python reference stepper.
    rt_priority : int, optional
        Real-time scheduling priority for wall-clock runs.
    fault_rates : dict, optional
        Fault-injection probabilities per kind (:data:`rcrid.hil.faults.FAULT_KINDS`).
    nodes : {"python", "compiled"}, optional
        Default the study's ``hil.nodes``. The Python nodes (:mod:`rcrid.hil.target`,
        :mod:`rcrid.hil.node`; the reference) or the compiled nodes
        (:mod:`rcrid.hil.compiled`: plant
        FMU, generated C controller; lock-step in one program over ``virtual``, else -- and
        always in wall-clock -- target and controller as two processes over 127.0.0.1 UDP
        or ``socketcan``).
    act_faults, sen_faults, stall : optional
        Lock-step fault injection in :class:`rcrid.hil.faults.FaultyBus` form (explicit ``at``
        indices or ``rates``/``seed``) on the actuator / sensor data frames, and a
        controller that skips the sensor sets of ticks ``[stall[0], stall[0] + stall[1])``.
    signals : (HILSignals, dict), optional
        The signal list and frame layout to use, from :func:`study_signals` of the same
        study, setup, duration and ``fd`` (the pipeline passes the pair it wrote the
        deployed DBC from); default: computed here the same way.

    Returns
    -------
    hil.runner.HILResult
        With ``layout``, the sensor and actuator frame layout chosen for the scenario
        (:func:`frame_layout`).

    Raises
    ------
    SensorRangeError
        A sensor value left the frame range during the run (the result is attached).
    InputError
        Not even CAN FD carries the scenario at its resolution.
    """
    from rcrid.hil.controller import CControllerStep, MappedController, ReferenceStepperStep
    from rcrid.hil.dbc import ACT_BASE
    from rcrid.hil.plant import FMUPlant, ZOHPlant
    from rcrid.hil.runner import HILConfig

    hs = study.hil
    if transport not in ("virtual", "socket", "socketcan"):
        raise InputError(f"transport must be virtual, socket or socketcan, got {transport!r}")
    if mode not in ("lockstep", "wallclock"):
        raise InputError(f"mode must be lockstep or wallclock, got {mode!r}")
    if nodes is None:
        nodes = getattr(hs, "nodes", "python")
    if nodes not in ("python", "compiled"):
        raise InputError(f"nodes must be python or compiled, got {nodes!r}")
    if nodes == "compiled" and (plant != "fmu" or controller != "c"):
        raise InputError("the compiled nodes run the plant FMU and the generated C "
                         "controller (plant fmu, controller c)")
    if transport == "socket" and controller != "c":
        raise InputError("the socket transport runs the generated C controller in its own "
                         "process; use controller 'c'")
    rate = study.hil_rate_hz if rate_hz is None else rate_hz
    duration = (hs.duration_s or None) if duration_s is None else duration_s
    fd = bool(hs.can_fd) if fd is None else bool(fd)
    loop = setup.loop
    sc = _study_scenario(study, setup, duration)
    # frames sized for this scenario: sensors classic, or CAN FD where classic cannot carry
    # them; actuators int16/24/32 as the command peak needs
    if signals is None:
        layout = frame_layout(setup, sc, fd)
        signals = _signals_for(loop, study.name, layout)
    else:
        signals, layout = signals
    log.info("hil: sensor frames %s; actuator frames %s", layout["description"],
             layout.get("actuator_description"))
    cfg = HILConfig(Ts=loop.Ts, n_ticks=sc.n_steps, u_min=loop.u_min, u_max=loop.u_max,
                    quant=sc.quant, wd_timeout=hs.watchdog_ticks,
                    wd_recover=hs.recover_frames, rate_hz=rate, rt_priority=rt_priority,
                    delay_samples=loop.delay_samples)
    pp = setup.plant_ports
    if nodes == "compiled":
        return _rehearse_compiled(study, setup, c_dir, signals, sc, cfg, layout, fmi,
                                  fault_rates, fault_seed, act_faults, sen_faults, stall,
                                  mode=mode, transport=transport, vcan=vcan)
    stepper = (FMUPlant(setup.plant_fmus[fmi], loop.Ts, inputs=pp.inputs, outputs=pp.outputs,
                        start=pp.start) if plant == "fmu"
               else ZOHPlant(setup.plant_ss, loop.Ts))
    if stepper.n_u != loop.n_in or stepper.n_y != loop.n_out:
        raise HILError(f"plant is {stepper.n_y}x{stepper.n_u}, loop expects "
                       f"{loop.n_out}x{loop.n_in}")
    c_lib = None
    if controller == "c":
        from rcrid.codegen.cbinding import CController, compile_shared
        from rcrid.codegen.csource import generate_c

        # the library goes next to its sources (the run folder), not into the system temp
        srcs = generate_c(setup.realization, f"{study.deploy.name}_hil", Path(c_dir))
        cc = CController(compile_shared(srcs, outdir=Path(c_dir)))
        c_lib = cc.lib_path
        inner = CControllerStep(cc)
    else:
        inner = ReferenceStepperStep(setup.reference_stepper())
    ctrl = (inner if loop.Ty is None and loop.Tu is None
            else MappedController(inner, Ty=loop.Ty, Tu=loop.Tu))
    kw = dict(d_in=sc.d_in, w=sc.d_out + sc.noise)
    if fault_rates and transport != "socket":
        kw["act_faults"] = {"rates": fault_rates, "seed": fault_seed,
                            "ids": range(ACT_BASE, ACT_BASE + 0x40)}
    if act_faults or sen_faults or stall:
        if mode != "lockstep" or transport == "socket":
            raise InputError("act_faults/sen_faults/stall are lock-step fault injection")
        kw.update(act_faults=act_faults or kw.get("act_faults"), sen_faults=sen_faults,
                  stall=stall)
    log.info("hil: %d ticks of %g us, %s over %s", sc.n_steps, loop.Ts * 1e6, mode, transport)
    try:
        res = _dispatch(stepper, ctrl, signals, sc, cfg, kw, transport=transport, mode=mode,
                        vcan=vcan, c_lib=c_lib, loop=loop, fault_rates=fault_rates,
                        fault_seed=fault_seed)
    finally:
        close = getattr(stepper, "close", None)
        if close is not None:
            close()
    res.layout = layout
    check_sensor_range(res)
    return res


def _rehearse_compiled(study, setup, c_dir, signals, sc, cfg, layout, fmi, fault_rates,
                       fault_seed, act_faults, sen_faults, stall, *, mode="lockstep",
                       transport="virtual", vcan="vcan0"):
    """:func:`rehearse` through the compiled nodes.

    Lock-step over ``virtual``: both nodes in one program (in-memory queues); over
    ``socket`` or ``socketcan``: two processes over 127.0.0.1 UDP or the CAN interface
    ``vcan``, with tick markers. Wall-clock: always two processes, over UDP loopback
    (``virtual`` or ``socket``) or ``socketcan``.
    """
    from rcrid.codegen.csource import generate_c
    from rcrid.hil.compiled import (
        plant_fmu_info,
        run_compiled_lockstep,
        run_compiled_udp_lockstep,
        run_compiled_wallclock,
    )
    from rcrid.hil.dbc import ACT_BASE

    loop = setup.loop
    pp = setup.plant_ports
    plant = plant_fmu_info(setup.plant_fmus[fmi], pp.inputs, pp.outputs, pp.start)
    srcs = generate_c(setup.realization, f"{study.deploy.name}_hil", Path(c_dir))
    if fault_rates and not act_faults:
        act_faults = {"rates": fault_rates, "seed": fault_seed,
                      "ids": range(ACT_BASE, ACT_BASE + 0x40)}
    kw = dict(Ty=loop.Ty, Tu=loop.Tu, d_in=sc.d_in, w=sc.d_out + sc.noise,
              act_faults=act_faults, sen_faults=sen_faults, stall=stall,
              build_dir=Path(c_dir) / "hil_nodes")
    net = {} if transport != "socketcan" else {"transport": "socketcan", "channel": vcan}
    if mode == "lockstep" and transport == "virtual":
        fn = run_compiled_lockstep
    elif mode == "lockstep":
        fn, kw = run_compiled_udp_lockstep, {**kw, **net}
    else:
        fn, kw = run_compiled_wallclock, {**kw, **net}
    res = fn(plant, srcs, signals, sc.r, cfg, **kw)
    res.layout = layout
    check_sensor_range(res)
    return res


def _dispatch(stepper, ctrl, signals, sc, cfg, kw, *, transport, mode, vcan, c_lib, loop,
              fault_rates, fault_seed):
    """Run the configured transport/mode (see :func:`rehearse`)."""
    from rcrid.hil.dbc import SEN_BASE
    from rcrid.hil.runner import run_lockstep, run_wallclock, socketcan_pair

    if transport == "virtual":
        fn = run_lockstep if mode == "lockstep" else run_wallclock
        return fn(stepper, ctrl, signals, sc.r, cfg, **kw)
    if transport == "socketcan":
        buses = socketcan_pair(signals, vcan)
        if mode == "lockstep":
            return run_lockstep(stepper, ctrl, signals, sc.r, cfg, buses=buses, wait_s=1.0,
                                transport="socketcan", **kw)
        return run_wallclock(stepper, ctrl, signals, sc.r, cfg, buses=buses,
                             transport="socketcan", **kw)
    from rcrid.hil.remote import run_socket

    spec = {"c_library": c_lib, "Ty": loop.Ty, "Tu": loop.Tu}
    sen = ({"rates": fault_rates, "seed": fault_seed, "ids": range(SEN_BASE, SEN_BASE + 0x40)}
           if fault_rates else None)
    return run_socket(stepper, spec, signals, sc.r, cfg, mode=mode, sen_faults=sen, **kw)


def study_run_args(study, setup, c_dir: str | Path, *, duration_s: float | None = None,
                   rate_hz: float | None = None, record: bool = True, rt_priority=None,
                   fmi: int = 2):
    """Arguments of :func:`run_compiled_lockstep` / :func:`run_compiled_wallclock` for a study.

    Returns ``(args, kwargs)``: ``(plant, csources, signals, reference, cfg)`` and the
    maps and disturbances of its scenario, the sensor and actuator frames sized as in
    :func:`rehearse` (classic unless ``hil.can_fd`` or the range needs FD).
    """
    from rcrid.codegen.csource import generate_c
    from rcrid.hil.compiled import plant_fmu_info
    from rcrid.hil.runner import HILConfig

    loop = setup.loop
    sc = _study_scenario(study, setup, duration_s or study.hil.duration_s or None)
    lay = frame_layout(setup, sc, bool(study.hil.can_fd))
    sig = hil_signals(loop, lay["variant"] == "fd", study.name, sensor_lsb=lay["sensor_lsb_m"],
                      actuator_bits=lay["actuator_bits"])
    cfg = HILConfig(Ts=loop.Ts, n_ticks=sc.n_steps, u_min=loop.u_min, u_max=loop.u_max,
                    quant=sc.quant, wd_timeout=study.hil.watchdog_ticks,
                    wd_recover=study.hil.recover_frames,
                    rate_hz=study.hil_rate_hz if rate_hz is None else rate_hz, record=record,
                    rt_priority=rt_priority, delay_samples=loop.delay_samples)
    pp = setup.plant_ports
    plant = plant_fmu_info(setup.plant_fmus[fmi], pp.inputs, pp.outputs, pp.start)
    srcs = generate_c(setup.realization, f"{study.deploy.name}_hil", Path(c_dir))
    return (plant, srcs, sig, sc.r, cfg), dict(Ty=loop.Ty, Tu=loop.Tu, d_in=sc.d_in,
                                               w=sc.d_out + sc.noise)
