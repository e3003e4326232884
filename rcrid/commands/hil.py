"""``rcrid hil``: rehearse a controller against the real-time target emulator over CAN.

``STUDY_OR_RUN`` is a study or a run folder; the controller is the run's robust controller
when there is one, else the study's C_exp. The plant is the study's plant FMU (or
``--plant python``), the controller the generated C code (or ``--controller python``), the
scenario ``[cosim]`` and the settings ``[hil]``; ``artifacts/hil/`` of ``--out`` holds the
DBC, the CAN log, the signals and ``summary.json``. A sensor value outside the frame range
(frames are sized for the scenario, see ``hil/README.md``) fails the rehearsal (exit 2).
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
                   help="wall-clock tick rate (default: hil.rate_hz, else deploy.fs_hz: true "
                        "real time; lower: slowed-down real time)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="rehearsal length in model time (default: hil.duration_s or "
                        "cosim.duration_s)")
    p.add_argument("--plant", choices=("fmu", "python"), default="fmu",
                   help="plant FMU (default) or the exact-ZOH Python plant")
    p.add_argument("--fmi", type=int, choices=(2, 3), default=2, help="plant FMU version")
    p.add_argument("--controller", choices=("c", "python"), default="c",
                   help="generated C controller via ctypes (default) or its Python reference")
    p.add_argument("--fd", action="store_true",
                   help="CAN FD frames (default: hil.can_fd; CAN FD is also chosen when "
                        "classic frames cannot carry the scenario's sensor range at its "
                        "resolution)")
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
    from rcrid.junit import add_verify_arguments

    add_verify_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from rcrid.cases import setup_for_study
    from rcrid.commands.cosim import _resolve
    from rcrid.hil.rehearsal import SensorRangeError, rehearse
    from rcrid.junit import check_junit_target
    from rcrid.runfolder import RunFolder

    check_junit_target(getattr(args, "junit", None), force=args.force, inputs=[args.target])
    study, run_dir = _resolve(args.target)
    hs = study.hil
    transport = args.transport or hs.transport
    mode = args.mode or hs.mode
    rate = args.rate if args.rate is not None else study.hil_rate_hz
    if not (math.isfinite(rate) and rate > 0):
        raise InputError(f"--rate must be > 0, got {rate}")
    duration = args.duration if args.duration is not None else (hs.duration_s or None)
    if duration is not None and not duration > 0:
        raise InputError(f"--duration must be > 0, got {duration}")
    if args.duration is not None:
        from rcrid.study import check_samples

        check_samples(args.duration, max(study.deploy.fs_hz, rate), "--duration")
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
    C, c_src = _run_controller(study, run_dir)
    fd = bool(args.fd or hs.can_fd)
    with RunFolder(args.out, force=args.force, command="hil", study=study) as rf:
        with rf.stage("build"):
            setup = setup_for_study(study, rf.artifact("fmus"), controller=C,
                                    versions=(args.fmi,), run_dir=run_dir)
        with rf.stage("hil"):
            try:
                res = rehearse(study, setup, rf.artifact("c"), transport=transport, mode=mode,
                               rate_hz=rate, duration_s=duration, fd=fd, plant=args.plant,
                               fmi=args.fmi, controller=args.controller,
                               rt_priority=args.rt_priority, fault_rates=rates,
                               fault_seed=args.fault_seed, vcan=args.vcan)
            except SensorRangeError as exc:
                # the stage fails; what the rehearsal saw is kept for the diagnosis
                _record(rf, exc.result, study, c_src, args)
                raise
        with rf.stage("save"):
            summ = _record(rf, res, study, c_src, args)
        from rcrid import verify

        rf.results["verify"] = verify.for_command(study, "hil", "hil", verify.hil_checks(
            study.verify, res, study.hil.watchdog_ticks))
    _print_table(summ, study.name, args.out)
    from rcrid.junit import conclude

    return conclude(rf.results["verify"], args, study, rf.results)


def _record(rf, res, study, c_src, args) -> dict:
    """Save a rehearsal into ``artifacts/hil`` and its summary into ``results["hil"]``."""
    from rcrid.hil.record import save_result

    paths = save_result(res, rf.artifact("hil"), log_format=args.log_format)
    for k, pth in paths.items():
        rf.add_artifact(f"hil_{k}", pth)
    summ = res.summary()
    summ["controller"] = c_src or f"C_exp at f_BW = {study.design.fbw_hz:g} Hz"
    summ["plant"] = args.plant
    summ["controller_impl"] = args.controller
    summ["faults_injected"] = {side: f["injected"] for side, f in res.faults.items()}
    rf.results["hil"] = summ
    return summ


def _run_controller(study, run_dir):
    """The run folder's controller in volts, ``(StateSpace, path)``; ``(None, None)`` when
    ``run_dir`` is None or holds no controller (then C_exp is rehearsed).

    Located and read exactly as for ``rcrid cosim`` (:func:`rcrid.ctrlio.find_run_controller`
    and :func:`rcrid.cases.load_controller_for_study`: the ``controller`` artifact of
    ``results.json``, else ``artifacts/controller.npz``, converted to V as documented in
    :mod:`rcrid.ctrlio`).
    """
    from rcrid.commands.cosim import _run_controller as run_controller

    return run_controller(run_dir, study)


def _parse_faults(specs: list[str]) -> dict[str, float]:
    from rcrid.hil.faults import FAULT_KINDS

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
        ("sensor frames", s.get("sensor_frames", "-")),
        ("actuator frames", s.get("actuator_frames", "-")),
        ("sensor clamps", fmt(s.get("sensor_clamps") or [])),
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
