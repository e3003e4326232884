"""``rcrid hil``: rehearse a controller against the real-time target emulator over CAN.

``STUDY_OR_RUN`` is a study file / shipped study name, or a run folder (with
``study.toml``); the controller is the run's robust controller when the run
folder holds one, else the experimental controller C_exp of the study's
bandwidth (as for ``rcrid cosim``). The plant is the study's plant FMU (or the
exact-ZOH Python plant with ``--plant python``), the controller the generated C
code through ctypes (or its Python reference stepper with ``--controller
python``). The scenario is the study's ``[cosim]`` table, the settings the
``[hil]`` table. Everything goes to the run folder ``--out``:
``artifacts/hil/`` holds the DBC, the CAN log, the signals (npz, csv) and
``summary.json``.
"""

from __future__ import annotations

import argparse
import logging
import math

from rcrid.errors import HILError, InputError

log = logging.getLogger(__name__)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "hil",
        help="HIL rehearsal: target emulator <-> controller node over virtual CAN or sockets",
        description=(
            "Run the study's controller against the real-time target emulator (plant FMU, "
            "+-10 V DAC, ADC quantization, watchdog, E2E-protected frames from a generated "
            "DBC) over python-can virtual, a 127.0.0.1 socket to a controller process, or "
            "socketcan, in lock-step or wall-clock mode; print a summary table."
        ),
    )
    p.add_argument("target", metavar="STUDY_OR_RUN", help="study file/name or run folder")
    p.add_argument("--out", required=True, metavar="DIR", help="run folder to write")
    p.add_argument("--force", action="store_true", help="write into a non-empty folder")
    p.add_argument("--transport", choices=("virtual", "socket", "socketcan"), default=None,
                   help="bus between the nodes (default: the study's hil.transport)")
    p.add_argument("--mode", choices=("lockstep", "wallclock"), default=None,
                   help="pacing (default: the study's hil.mode)")
    p.add_argument("--rate", type=float, default=None, metavar="HZ",
                   help="wall-clock tick rate (default: hil.rate_hz, 1000)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="rehearsal length in model time (default: hil.duration_s or "
                        "cosim.duration_s)")
    p.add_argument("--plant", choices=("fmu", "python"), default="fmu",
                   help="plant FMU (default) or the exact-ZOH Python plant")
    p.add_argument("--fmi", type=int, choices=(2, 3), default=2, help="plant FMU version")
    p.add_argument("--controller", choices=("c", "python"), default="c",
                   help="generated C controller via ctypes (default) or its Python reference")
    p.add_argument("--fd", action="store_true", help="CAN FD frames (default: hil.can_fd)")
    p.add_argument("--log-format", choices=("blf", "asc"), default="blf",
                   help="python-can log format of the CAN traffic")
    p.add_argument("--vcan", default="vcan0", help="socketcan interface (default vcan0)")
    p.add_argument("--fault", action="append", default=[], metavar="KIND=P",
                   help="inject a fault with per-frame probability P (repeatable); KIND is "
                        "drop, duplicate, corrupt, stale, reorder or delay. Applied to the "
                        "actuator frames (virtual, socketcan) or to the sensor frames "
                        "(socket transport: the target side of the link)")
    p.add_argument("--fault-seed", type=int, default=0, help="seed of the fault injection")
    p.add_argument("--rt-priority", type=int, default=None, metavar="N",
                   help="wall-clock mode: run the tick loop, bus threads and controller process "
                        "under SCHED_FIFO priority N (1-99) if the OS permits")
    p.set_defaults(func=run)


def _signals(loop, fd: bool, study_name: str):
    from hil.dbc import HILSignals, SignalSpec

    lim = float(max(abs(float(min(loop.u_min))), abs(float(max(loop.u_max)))))
    return HILSignals(
        sensors=[SignalSpec(n, "m") for n in loop.output_names],
        actuators=[SignalSpec(n, "V", limit=lim) for n in loop.input_names],
        variant="fd" if fd else "classic", study=study_name)


def run(args: argparse.Namespace) -> int:
    from rcrid.commands.cosim import _resolve, _run_controller
    from rcrid.cosim import scenario_from_study, setup_for_study
    from rcrid.runfolder import RunFolder

    study, run_dir = _resolve(args.target)
    hs = study.hil
    transport = args.transport or hs.transport
    mode = args.mode or hs.mode
    rate = args.rate if args.rate is not None else hs.rate_hz
    if not (math.isfinite(rate) and rate > 0):
        raise InputError(f"--rate must be > 0, got {rate}")
    duration = args.duration if args.duration is not None else (hs.duration_s or None)
    if duration is not None and not duration > 0:
        raise InputError(f"--duration must be > 0, got {duration}")
    rates = _parse_faults(args.fault)
    if args.rt_priority is not None and not 1 <= args.rt_priority <= 99:
        raise InputError(f"--rt-priority must be in 1..99, got {args.rt_priority}")
    if transport == "socket" and args.controller != "c":
        raise InputError("the socket transport runs the generated C controller in its own "
                         "process; use --controller c")
    if transport == "socketcan":
        import os

        if not os.path.exists(f"/sys/class/net/{args.vcan}"):
            raise HILError(f"no CAN interface {args.vcan!r}: socketcan needs a vcan device "
                           f"(modprobe vcan; ip link add dev {args.vcan} type vcan; ip link set "
                           f"up {args.vcan}); use --transport virtual or socket")
    C, c_src = _run_controller(run_dir)
    fd = bool(args.fd or hs.can_fd)
    with RunFolder(args.out, force=args.force, command="hil", study=study) as rf:
        with rf.stage("build"):
            setup = setup_for_study(study, rf.artifact("fmus"), controller=C,
                                    versions=(args.fmi,))
        res = _rehearse(args, rf, study, setup, transport, mode, rate, duration, fd,
                        scenario_from_study, rates)
        with rf.stage("save"):
            from hil.record import save_result

            paths = save_result(res, rf.artifact("hil"), log_format=args.log_format)
        for k, pth in paths.items():
            rf.add_artifact(f"hil_{k}", pth)
        summ = res.summary()
        summ["controller"] = c_src or f"C_exp at f_BW = {study.design.fbw_hz:g} Hz"
        summ["plant"] = args.plant
        summ["controller_impl"] = args.controller
        summ["faults_injected"] = {side: f["injected"] for side, f in res.faults.items()}
        rf.results["hil"] = summ
    _print_table(summ, study.name, args.out)
    return 0


def _parse_faults(specs: list[str]) -> dict[str, float]:
    from hil.faults import FAULT_KINDS

    rates: dict[str, float] = {}
    for spec in specs:
        kind, sep, val = spec.partition("=")
        kind = kind.strip()
        if not sep or kind not in FAULT_KINDS:
            raise InputError(f"--fault {spec!r}: use KIND=P with KIND one of "
                             f"{', '.join(FAULT_KINDS)}")
        try:
            p = float(val)
        except ValueError:
            raise InputError(f"--fault {spec!r}: P must be a number") from None
        if not 0.0 <= p <= 1.0:
            raise InputError(f"--fault {spec!r}: P must be in [0, 1]")
        rates[kind] = p
    return rates


def _rehearse(args, rf, study, setup, transport, mode, rate, duration, fd, scenario_from_study,
              rates):
    from hil.controller import CControllerStep, MappedController, ReferenceStepperStep
    from hil.plant import FMUPlant, ZOHPlant
    from hil.runner import HILConfig, run_lockstep, run_wallclock, socketcan_pair

    loop = setup.loop
    sc = scenario_from_study(study, setup, duration_s=duration)
    signals = _signals(loop, fd, study.name)
    cfg = HILConfig(Ts=loop.Ts, n_ticks=sc.n_steps, u_min=loop.u_min, u_max=loop.u_max,
                    quant=sc.quant, wd_timeout=study.hil.watchdog_ticks,
                    wd_recover=study.hil.recover_frames, rate_hz=rate,
                    rt_priority=args.rt_priority)
    pp = setup.plant_ports
    plant = (FMUPlant(setup.plant_fmus[args.fmi], loop.Ts, inputs=pp.inputs, outputs=pp.outputs,
                      start=pp.start) if args.plant == "fmu"
             else ZOHPlant(setup.plant_ss, loop.Ts))
    if plant.n_u != loop.n_in or plant.n_y != loop.n_out:
        raise HILError(f"plant is {plant.n_y}x{plant.n_u}, loop expects {loop.n_out}x{loop.n_in}")
    c_lib = None
    if args.controller == "c":
        from codegen.cbinding import CController
        from codegen.csource import generate_c

        with rf.stage("codegen"):
            srcs = generate_c(setup.realization, f"{study.deploy.name}_hil", rf.artifact("c"))
            cc = CController(srcs)
            c_lib = cc.lib_path
            inner = CControllerStep(cc)
    else:
        inner = ReferenceStepperStep(setup.reference_stepper())
    ctrl = (inner if loop.Ty is None and loop.Tu is None
            else MappedController(inner, Ty=loop.Ty, Tu=loop.Tu))
    w = sc.d_out + sc.noise
    kw = dict(d_in=sc.d_in, w=w)
    from hil.dbc import ACT_BASE, SEN_BASE

    if rates and transport != "socket":
        kw["act_faults"] = {"rates": rates, "seed": args.fault_seed,
                            "ids": range(ACT_BASE, ACT_BASE + 0x40)}
    log.info("hil: %d ticks of %g us, %s over %s", sc.n_steps, loop.Ts * 1e6, mode, transport)
    with rf.stage("hil"):
        if transport == "virtual":
            fn = run_lockstep if mode == "lockstep" else run_wallclock
            return fn(plant, ctrl, signals, sc.r, cfg, **kw)
        if transport == "socketcan":
            buses = socketcan_pair(signals, args.vcan)
            if mode == "lockstep":
                return run_lockstep(plant, ctrl, signals, sc.r, cfg, buses=buses, wait_s=1.0,
                                    transport="socketcan", **kw)
            return run_wallclock(plant, ctrl, signals, sc.r, cfg, buses=buses,
                                 transport="socketcan", **kw)
        from hil.remote import run_socket

        spec = {"c_library": c_lib, "Ty": loop.Ty, "Tu": loop.Tu}
        sen = ({"rates": rates, "seed": args.fault_seed, "ids": range(SEN_BASE, SEN_BASE + 0x40)}
               if rates else None)
        return run_socket(plant, spec, signals, sc.r, cfg, mode=mode, sen_faults=sen, **kw)


def _print_table(s: dict, name: str, out: str) -> None:
    def fmt(v):
        if isinstance(v, float):
            return f"{v:.4g}"
        if isinstance(v, list):
            return ", ".join(str(x) for x in v) if len(v) <= 6 else f"{sum(v)} total"
        return str(v)

    rows = [
        ("study", name), ("mode / transport", f"{s['mode']} / {s['transport']}"),
        ("plant / controller", f"{s['plant']} / {s['controller_impl']} ({s['controller']})"),
        ("ticks", f"{s['ticks']} of {s['Ts_s'] * 1e6:g} us"),
        ("final target state", s["final_state"]), ("commands applied", s["applied"]),
        ("deadline misses", s["missed"]), ("late / incomplete sets",
                                           f"{s['late']} / {s['incomplete']}"),
        ("CRC errors / stale frames", f"{s['crc_errors']} / {s['stale']}"),
        ("watchdog trips / safe ticks", f"{s['wd_trips']} / {s['safe_ticks']}"),
        ("DAC saturation (ticks)", fmt(s["dac_saturation"])),
        ("controller clamps", fmt(s.get("node_clamps") or [])),
        ("wall time", f"{s['wall_s']:.3g} s ({s['ticks_per_s']:.0f} ticks/s)"),
    ]
    if "latency_p50_us" in s:
        rows += [
            ("latency p50 / p99 / max",
             f"{fmt(s['latency_p50_us'])} / {fmt(s['latency_p99_us'])} / "
             f"{fmt(s['latency_max_us'])} us"),
            ("tick jitter p50 / p99 / max",
             f"{fmt(s['jitter_p50_us'])} / {fmt(s['jitter_p99_us'])} / "
             f"{fmt(s['jitter_max_us'])} us"),
            ("deadline-miss rate", f"{100 * s['deadline_miss_rate']:.3f} %"),
            ("real-time priority", str(s.get("rt_priority") or "off (normal scheduling)")),
        ]
    for side, inj in (s.get("faults_injected") or {}).items():
        nz = ", ".join(f"{k} {v}" for k, v in inj.items() if v) or "none"
        rows.append((f"faults injected ({side})", nz))
    rows.append(("results", out))
    w = max(len(r[0]) for r in rows)
    print(f"rcrid hil: {name}")
    for k, v in rows:
        print(f"  {k:<{w}}  {v}")
