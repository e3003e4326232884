"""One HIL rehearsal of a study: the glue between a co-simulation setup and the runners.

:func:`rehearse` takes the study's :class:`rcrid.cosim.CosimSetup` (plant FMUs, the realized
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

__all__ = ["hil_signals", "rehearse"]

log = logging.getLogger(__name__)


def hil_signals(loop, fd: bool, study_name: str):
    """The DBC signal list of a loop: one sensor per plant output, one actuator per input."""
    from hil.dbc import HILSignals, SignalSpec

    lim = float(max(abs(float(min(loop.u_min))), abs(float(max(loop.u_max)))))
    return HILSignals(
        sensors=[SignalSpec(n, "m") for n in loop.output_names],
        actuators=[SignalSpec(n, "V", limit=lim) for n in loop.input_names],
        variant="fd" if fd else "classic", study=study_name)


def rehearse(study, setup, c_dir: str | Path, *, transport: str = "virtual",
             mode: str = "lockstep", rate_hz: float | None = None,
             duration_s: float | None = None, fd: bool | None = None, plant: str = "fmu",
             fmi: int = 2, controller: str = "c", rt_priority: int | None = None,
             fault_rates: dict[str, float] | None = None, fault_seed: int = 0,
             vcan: str = "vcan0"):
    """Rehearse the study's controller against the target emulator.

    Parameters
    ----------
    study : rcrid.study.Study
    setup : rcrid.cosim.CosimSetup
        From :func:`rcrid.cosim.setup_for_study` (FMUs and the realized controller).
    c_dir : path
        Where the generated C controller for the ctypes binding is written.
    transport : {"virtual", "socket", "socketcan"}
    mode : {"lockstep", "wallclock"}
    rate_hz, duration_s, fd
        Wall-clock tick rate, rehearsal length (model time) and CAN FD; default from the
        study's ``[hil]`` table (duration: ``hil.duration_s`` or ``cosim.duration_s``).
    plant : {"fmu", "python"}
        Plant FMU (FMI version ``fmi``) or the exact-ZOH Python plant.
    controller : {"c", "python"}
        Generated C code through ctypes, or its Python reference stepper.
    rt_priority : int, optional
        Real-time scheduling priority for wall-clock runs.
    fault_rates : dict, optional
        Fault-injection probabilities per kind (:data:`hil.faults.FAULT_KINDS`).

    Returns
    -------
    hil.runner.HILResult
    """
    from hil.controller import CControllerStep, MappedController, ReferenceStepperStep
    from hil.dbc import ACT_BASE
    from hil.plant import FMUPlant, ZOHPlant
    from hil.runner import HILConfig
    from rcrid.cosim import scenario_from_study

    hs = study.hil
    if transport not in ("virtual", "socket", "socketcan"):
        raise InputError(f"transport must be virtual, socket or socketcan, got {transport!r}")
    if mode not in ("lockstep", "wallclock"):
        raise InputError(f"mode must be lockstep or wallclock, got {mode!r}")
    if transport == "socket" and controller != "c":
        raise InputError("the socket transport runs the generated C controller in its own "
                         "process; use controller 'c'")
    rate = hs.rate_hz if rate_hz is None else rate_hz
    duration = (hs.duration_s or None) if duration_s is None else duration_s
    fd = bool(hs.can_fd) if fd is None else bool(fd)
    loop = setup.loop
    sc = scenario_from_study(study, setup, duration_s=duration)
    signals = hil_signals(loop, fd, study.name)
    cfg = HILConfig(Ts=loop.Ts, n_ticks=sc.n_steps, u_min=loop.u_min, u_max=loop.u_max,
                    quant=sc.quant, wd_timeout=hs.watchdog_ticks,
                    wd_recover=hs.recover_frames, rate_hz=rate, rt_priority=rt_priority)
    pp = setup.plant_ports
    stepper = (FMUPlant(setup.plant_fmus[fmi], loop.Ts, inputs=pp.inputs, outputs=pp.outputs,
                        start=pp.start) if plant == "fmu"
               else ZOHPlant(setup.plant_ss, loop.Ts))
    if stepper.n_u != loop.n_in or stepper.n_y != loop.n_out:
        raise HILError(f"plant is {stepper.n_y}x{stepper.n_u}, loop expects "
                       f"{loop.n_out}x{loop.n_in}")
    c_lib = None
    if controller == "c":
        from codegen.cbinding import CController, compile_shared
        from codegen.csource import generate_c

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
    log.info("hil: %d ticks of %g us, %s over %s", sc.n_steps, loop.Ts * 1e6, mode, transport)
    try:
        return _dispatch(stepper, ctrl, signals, sc, cfg, kw, transport=transport, mode=mode,
                         vcan=vcan, c_lib=c_lib, loop=loop, fault_rates=fault_rates,
                         fault_seed=fault_seed)
    finally:
        close = getattr(stepper, "close", None)
        if close is not None:
            close()


def _dispatch(stepper, ctrl, signals, sc, cfg, kw, *, transport, mode, vcan, c_lib, loop,
              fault_rates, fault_seed):
    """Run the configured transport/mode (see :func:`rehearse`)."""
    from hil.dbc import SEN_BASE
    from hil.runner import run_lockstep, run_wallclock, socketcan_pair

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
    from hil.remote import run_socket

    spec = {"c_library": c_lib, "Ty": loop.Ty, "Tu": loop.Tu}
    sen = ({"rates": fault_rates, "seed": fault_seed, "ids": range(SEN_BASE, SEN_BASE + 0x40)}
           if fault_rates else None)
    return run_socket(stepper, spec, signals, sc.r, cfg, mode=mode, sen_faults=sen, **kw)
