"""HIL rehearsal throughput (lock-step) and real-time behaviour (wall-clock).

The rows cover the Python nodes in lock-step over python-can ``virtual``, the wall-clock
loop in-process and over the 127.0.0.1 socket bus against a plain-C UDP floor
(``udp_pingpong.c``), and the compiled nodes of :mod:`rcrid.hil.compiled`; cases, baselines
and targets are in the Notes of :func:`run`. The wall-clock figures are what this (shared)
machine gives at the time of the run; lock-step rates are also given per CPU second.
"""

from __future__ import annotations

import queue
import tempfile
import threading
import time

import control
import numpy as np
from rcrid.hil.controller import CControllerStep, MappedController, StateSpaceController
from rcrid.hil.dbc import HILSignals
from rcrid.hil.plant import ZOHPlant
from rcrid.hil.reference import reference_loop
from rcrid.hil.runner import HILConfig, run_lockstep, run_wallclock

from rcrid.controllers import experimental_controller
from rcrid.plants import reticle_stage, three_mass

TS = 1e-4


def _three_mass():
    P = three_mass() * 10.0  # 10 N/V
    Cd = control.sample_system(experimental_controller(3.5, P), TS, method="tustin")
    return P, Cd


def _cctrl(Cd, tmp):
    from rcrid.codegen.cbinding import CController, compile_shared
    from rcrid.codegen.csource import generate_c

    # the library next to its sources, inside the benchmark's own temporary folder
    return CController(compile_shared(generate_c(Cd, "benchhil", tmp), outdir=tmp))


def _ref_rate(P, ctrl, r, n) -> float:
    t = time.perf_counter()
    reference_loop(P, ctrl, r, TS, n, quant=1e-9, u_lsb=10.0 / 32767)
    return n / (time.perf_counter() - t)


def _lockstep_rate(P, ctrl, sig, r, n, best_of=3) -> tuple[float, float]:
    """Best wall-clock and best CPU-time ticks/s of ``best_of`` runs."""
    best = best_cpu = 0.0
    for _ in range(best_of):
        res = run_lockstep(ZOHPlant(P, TS), ctrl, sig, r, HILConfig(Ts=TS, n_ticks=n, quant=1e-9))
        assert res.target["missed"] == 0
        best = max(best, res.timing["ticks_per_s"])
        best_cpu = max(best_cpu, res.timing["ticks_per_cpu_s"])
    return best, best_cpu


def _sleep_lateness_p99(rate_hz: float, seconds: float) -> float:
    T = 1.0 / rate_hz
    n = int(seconds * rate_hz)
    late = np.empty(n)
    t0 = time.perf_counter() + 0.005
    for k in range(n):
        dl = t0 + k * T
        d = dl - time.perf_counter()
        if d > 0:
            time.sleep(d)
        late[k] = time.perf_counter() - dl
    return float(np.percentile(late, 99) * 1e6)


def _thread_pingpong_p50(n: int = 2000) -> float:
    a, b = queue.Queue(), queue.Queue()

    def echo():
        while (x := a.get()) is not None:
            b.put(x)

    th = threading.Thread(target=echo, daemon=True)
    th.start()
    lat = np.empty(n)
    for i in range(n):
        t = time.perf_counter()
        a.put(i)
        b.get()
        lat[i] = time.perf_counter() - t
        time.sleep(0.0002)
    a.put(None)
    th.join()
    return float(np.percentile(lat, 50) * 1e6)


def run() -> list[dict]:
    """Rows of the HIL benchmark.

    Notes
    -----
    Lock-step (python-can ``virtual``, the in-process default): ticks/s of the full rehearsal
    -- target emulator (exact-ZOH plant, DAC/ADC, E2E check, watchdog), sensor and actuator
    frames through the bus, controller node (generated C controller via ctypes for the
    three-mass loop, numpy StateSpace on the decoupled coordinates for the reticle stage),
    every frame kept for the CAN log. Baseline: the frame-free pure-Python closed loop with the
    same arithmetic (:func:`rcrid.hil.reference.reference_loop`), timed in this run. Target:
    >= 20 000 ticks/s for the three-mass loop.

    Wall-clock at the target's real rate (10 kHz for 10 s, three-mass, C controller): the
    controller node in its own process over the socket bus, against a plain-C UDP loopback
    floor measured in the same run: two C processes (``udp_pingpong.c``, built with gcc here)
    doing the same paced exchange -- a 16-byte "sensor set" at each absolute deadline, its echo
    awaited until the next one (a later echo is a deadline miss and is discarded). Latency
    p50/p99/max, tick jitter p99 and the miss rate, each with normal scheduling and with
    SCHED_FIFO 20 where permitted. The floor's latencies are those of on-time echoes (the
    HIL's include late replies); its miss is "no echo by the next scheduled deadline", the
    HIL's "no complete reply at the next tick start" (when a loop wakes late, its catch-up
    ticks leave almost no time for a reply in both).

    Wall-clock (1 kHz for 10 s, three-mass, C controller): in-process (controller node on the
    Notifier thread of its virtual bus) and with the controller node in its own process over
    the 127.0.0.1 socket bus, each with normal scheduling and with SCHED_FIFO priority 20
    (``--rt-priority``; skipped if refused). Latency = sensor set sent -> complete actuator set
    received; jitter = tick start lateness; deadline miss = no on-time reply at the next tick
    (target < 0.1 %). Baselines: a loop that only sleeps to the same absolute deadlines (OS
    wake-up lateness, p99), and a Python thread ping-pong through queues (the floor of one
    cross-thread round trip, p50).

    Compiled nodes (:mod:`rcrid.hil.compiled`: target emulator and controller node generated
    in C, the study's plant FMU through dlopen, the generated C controller), on the shipped
    studies: lock-step in one program (frames through in-memory queues, nothing recorded for
    the CAN log), ticks/s of the C loop (targets: >= 200 000 for three-mass, >= 20 000 for the
    reticle stage), and the same nodes as two processes over 127.0.0.1 UDP in lock-step
    (report); baseline: the Python nodes rehearsing the same study (plant FMU, C controller
    through ctypes) in this run. And wall-clock at 10 kHz for 10 s with target and controller
    node as two processes over 127.0.0.1 UDP: normal scheduling; SCHED_FIFO 20 + mlockall,
    the two processes pinned to two CPUs, blocking between ticks; and the same polling the
    socket without blocking around each deadline and expected reply (``HILConfig.spin_us``,
    the default under real-time priority) -- each against the C UDP floor run with the same
    policy, CPUs and polling. Misses are also given for the ticks whose reply had its whole
    period (the tick and the one before started on time): the others follow a late wake-up
    of the target itself (host preemption on this VM). SocketCAN (vcan0): the compiled nodes
    over it if the kernel and the interface exist, else one row with the reason.

    The machine is shared (2 cores, several users): the wall-clock figures are what this
    machine gives at the time of the run, not a property of the code alone. The lock-step loop
    is single-threaded, so its CPU-time rate (ticks per CPU second) is also reported: it does
    not depend on how many other processes compete for the cores.
    """
    with tempfile.TemporaryDirectory(prefix="bench-hil-") as tmp:
        return _run(tmp)


def _run(tmp: str) -> list[dict]:
    rows = []
    # --- lock-step, three-mass, generated C controller ---------------------------------
    P, Cd = _three_mass()
    n = 20000
    r = np.zeros((n, 1))
    r[1000:, 0] = 1e-4
    cc = _cctrl(Cd, tmp)
    sig = HILSignals.default(1, 1)
    hil_rate, hil_cpu = _lockstep_rate(P, CControllerStep(cc), sig, r, n)
    ref_rate = _ref_rate(P, StateSpaceController(Cd), r, n)
    rows.append({"name": "HIL lock-step three-mass (virtual CAN, C ctrl)", "value": hil_rate,
                 "unit": "ticks/s", "baseline_name": "frame-free Python loop",
                 "baseline": ref_rate, "ratio": hil_rate / ref_rate,
                 "target": ">= 20000 ticks/s"})
    rows.append({"name": "HIL lock-step three-mass, per CPU second", "value": hil_cpu,
                 "unit": "ticks/s", "baseline_name": "frame-free Python loop",
                 "baseline": ref_rate, "ratio": hil_cpu / ref_rate,
                 "target": ">= 20000 ticks/s"})
    py_rate, _ = _lockstep_rate(P, StateSpaceController(Cd), sig, r, n, best_of=2)
    rows.append({"name": "HIL lock-step three-mass (virtual CAN, numpy ctrl)", "value": py_rate,
                 "unit": "ticks/s", "baseline_name": "frame-free Python loop",
                 "baseline": ref_rate, "ratio": py_rate / ref_rate,
                 "target": ">= 20000 ticks/s"})
    # --- lock-step, reticle stage (14 sensors, 14 actuators: 7 + 5 classic frames) ------
    rs = reticle_stage()
    dec = rs.decoupled()
    Cr = control.sample_system(experimental_controller(20.0, dec), TS, method="tustin")
    nr = 5000
    rr = np.zeros((nr, 6))
    rr[500:, 0] = 1e-6

    def mk():
        return MappedController(StateSpaceController(Cr), Ty=rs.Ty, Tu=rs.Tu)

    sig14 = HILSignals.default(14, 14)
    ret_rate, _ = _lockstep_rate(rs.P, mk(), sig14, rr, nr, best_of=2)
    ret_ref = _ref_rate(rs.P, mk(), rr, nr)
    rows.append({"name": "HIL lock-step reticle stage 14x14 (virtual CAN)", "value": ret_rate,
                 "unit": "ticks/s", "baseline_name": "frame-free Python loop",
                 "baseline": ret_ref, "ratio": ret_rate / ret_ref, "target": "(report)"})
    # --- wall-clock, 1 kHz, 10 s ----------------------------------------------------------
    sleep_p99 = _sleep_lateness_p99(1000.0, 2.0)
    pingpong = _thread_pingpong_p50()
    nw = 10000
    rw = np.zeros((nw, 1))
    rw[1000:, 0] = 1e-4
    from rcrid.hil.remote import run_socket

    lib = {"c_library": cc.lib_path}
    runs = []
    for prio in (None, 20):
        cfg = HILConfig(Ts=TS, n_ticks=nw, quant=1e-9, rate_hz=1000.0, record=False,
                        rt_priority=prio)
        res = run_wallclock(ZOHPlant(P, TS), CControllerStep(cc.spawn()), sig, rw, cfg)
        res_s = run_socket(ZOHPlant(P, TS), lib, sig, rw, cfg, mode="wallclock")
        for where, t in (("in-process", res.timing), ("ctrl process/socket", res_s.timing)):
            sched = "SCHED_FIFO" if t.get("rt_priority") else "normal"
            if prio is not None and not t.get("rt_priority"):
                continue  # the OS refused real-time priority: nothing new to report
            runs.append((f"{where}, {sched}", t))
    for label, t in runs:
        rows += [
            {"name": f"HIL 1 kHz 10 s {label}: latency p50", "unit": "us",
             "value": t["latency_p50_us"], "baseline_name": "thread ping-pong p50",
             "baseline": pingpong, "ratio": t["latency_p50_us"] / pingpong,
             "target": "(report)"},
            {"name": f"HIL 1 kHz 10 s {label}: latency p99", "unit": "us",
             "value": t["latency_p99_us"], "baseline_name": "thread ping-pong p50",
             "baseline": pingpong, "ratio": t["latency_p99_us"] / pingpong,
             "target": "< 1000 us (period)"},
            {"name": f"HIL 1 kHz 10 s {label}: latency max", "unit": "us",
             "value": t["latency_max_us"], "baseline_name": "thread ping-pong p50",
             "baseline": pingpong, "ratio": t["latency_max_us"] / pingpong,
             "target": "(report)"},
            {"name": f"HIL 1 kHz 10 s {label}: tick jitter p99", "unit": "us",
             "value": t["jitter_p99_us"], "baseline_name": "sleep-only loop lateness p99",
             "baseline": sleep_p99, "ratio": t["jitter_p99_us"] / sleep_p99,
             "target": "(report)"},
            {"name": f"HIL 1 kHz 10 s {label}: deadline misses", "unit": "%",
             "value": 100 * t["deadline_miss_rate"], "baseline_name": "target",
             "baseline": 0.1, "ratio": t["deadline_miss_rate"] * 100 / 0.1,
             "target": "< 0.1 %"},
        ]
    studies = _study_setups(tmp)
    rows += _compiled_lockstep(studies, tmp)
    rows += _realtime_10khz(cc, P, sig, tmp, studies=studies)
    rows += _socketcan(studies, tmp)
    return rows


def _socketcan(studies: dict, tmp: str) -> list[dict]:
    """Compiled nodes as two processes on a vcan interface (lock-step ticks/s and 10 kHz
    wall-clock latency), or one row saying why SocketCAN is unavailable here."""
    from pathlib import Path

    from rcrid.hil.compiled import (
        check_can_interface,
        run_compiled_udp_lockstep,
        run_compiled_wallclock,
    )
    from rcrid.hil.rehearsal import study_run_args

    from rcrid.errors import HILError

    st, setup = studies["three_mass_3p5hz"]
    d = Path(tmp) / "c_can"
    try:
        check_can_interface("vcan0")
    except HILError as exc:
        return [{"name": "HIL compiled nodes over SocketCAN (vcan0)", "value": None,
                 "unit": "", "baseline_name": "", "baseline": None, "ratio": None,
                 "target": f"unavailable: {exc}"[:60]}]
    args, kw = study_run_args(st, setup, d, duration_s=2.0, record=False)
    u = run_compiled_udp_lockstep(*args, **kw, build_dir=d / "nodes").timing
    c = run_compiled_udp_lockstep(*args, **kw, transport="socketcan", channel="vcan0",
                                  build_dir=d / "nodes").timing
    args, kw = study_run_args(st, setup, d, duration_s=10.0, rate_hz=10000.0, record=False,
                              rt_priority=20)
    w = run_compiled_wallclock(*args, **kw, transport="socketcan", channel="vcan0",
                               build_dir=d / "nodes").timing
    return [
        {"name": "HIL lock-step three-mass, compiled nodes, 2 processes/vcan0",
         "value": c["ticks_per_s"], "unit": "ticks/s", "baseline_name": "same over UDP",
         "baseline": u["ticks_per_s"], "ratio": c["ticks_per_s"] / u["ticks_per_s"],
         "target": "(report)"},
        {"name": "HIL 10 kHz 10 s compiled nodes, 2 processes/vcan0: latency p99",
         "value": w["latency_p99_us"], "unit": "us", "baseline_name": "latency p50",
         "baseline": w["latency_p50_us"], "ratio": w["latency_p99_us"] / w["latency_p50_us"],
         "target": "< 50 us"},
        {"name": "HIL 10 kHz 10 s compiled nodes, 2 processes/vcan0: deadline misses",
         "value": 100 * w["deadline_miss_rate"], "unit": "%", "baseline_name": "target",
         "baseline": 0.1, "ratio": w["deadline_miss_rate"] * 1000, "target": "< 0.1 %"},
    ]


def _study_setups(tmp: str) -> dict:
    from pathlib import Path

    from rcrid.cases import setup_for_study
    from rcrid.study import load_study

    root = Path(__file__).resolve().parent.parent / "studies"
    out = {}
    for name in ("three_mass_3p5hz", "reticle_stage"):
        st = load_study(root / f"{name}.toml")
        out[name] = (st, setup_for_study(st, Path(tmp) / name, versions=(2,)))
    return out


def _compiled_lockstep(studies: dict, tmp: str) -> list[dict]:
    """Compiled nodes in lock-step against the Python nodes on the same study."""
    from pathlib import Path

    from rcrid.hil.compiled import run_compiled_lockstep, run_compiled_udp_lockstep
    from rcrid.hil.rehearsal import rehearse, study_run_args

    rows = []
    for name, seconds, target in (("three_mass_3p5hz", 20.0, 200000),
                                  ("reticle_stage", 5.0, 20000)):
        st, setup = studies[name]
        d = Path(tmp) / f"c_{name}"
        args, kw = study_run_args(st, setup, d, duration_s=seconds, record=False)
        best = best_cpu = 0.0
        for _ in range(3):
            res = run_compiled_lockstep(*args, **kw, build_dir=d / "nodes")
            best = max(best, res.timing["ticks_per_s"])
            best_cpu = max(best_cpu, res.timing["ticks_per_cpu_s"])
        py = rehearse(st, setup, d / "py", duration_s=1.0).timing["ticks_per_s"]
        for lab, v in (("", best), (", per CPU second", best_cpu)):
            rows.append({"name": f"HIL lock-step {name}, compiled nodes{lab}", "value": v,
                         "unit": "ticks/s", "baseline_name": "Python nodes, same study",
                         "baseline": py, "ratio": v / py, "target": f">= {target} ticks/s"})
        # the same two nodes as two processes over 127.0.0.1 UDP (a round trip per tick)
        args, kw = study_run_args(st, setup, d, duration_s=2.0, record=False)
        u = run_compiled_udp_lockstep(*args, **kw, build_dir=d / "nodes").timing
        rows.append({"name": f"HIL lock-step {name}, compiled nodes, 2 processes/UDP",
                     "value": u["ticks_per_s"], "unit": "ticks/s",
                     "baseline_name": "Python nodes, same study", "baseline": py,
                     "ratio": u["ticks_per_s"] / py, "target": "(report)"})
    return rows


def _udp_floor(exe: str, rate_hz: float, n: int, prio: int | None, tmp: str,
               cpus: tuple[int, int] = (-1, -1), spin_us: float = 0.0) -> dict | None:
    """Plain-C UDP round trip on 127.0.0.1 between two processes, paced like the target
    (with ``cpus``/``spin_us``: pinned and polling as the compiled nodes).

    ``None`` if real-time priority was asked for and the OS refused it.
    """
    import subprocess
    from pathlib import Path

    from rcrid.hil.runner import realtime_priority

    portfile, out = Path(tmp) / "udp.port", Path(tmp) / "udp.lat"
    portfile.unlink(missing_ok=True)
    with realtime_priority(prio) as rt:  # both children inherit the policy
        if prio is not None and not rt.active:
            return None
        echo = subprocess.Popen([exe, "echo", str(portfile), str(cpus[1]), repr(rate_hz),
                                 repr(spin_us)])
        try:
            t_end = time.monotonic() + 10.0
            while not (portfile.is_file() and portfile.read_text().strip()):
                if echo.poll() is not None or time.monotonic() > t_end:
                    raise RuntimeError("udp_pingpong echo did not start")
                time.sleep(0.01)
            port = portfile.read_text().strip()
            subprocess.run([exe, "ping", port, repr(rate_hz), str(n), str(out), str(cpus[0]),
                            repr(spin_us)], check=True, timeout=60 + 2 * n / rate_hz)
            echo.wait(timeout=10)
        finally:
            if echo.poll() is None:
                echo.kill()
                echo.wait()
    a = np.fromfile(out, dtype=np.float64)
    lat, late = a[:n], a[n:]
    ok = lat[lat >= 0]
    # the miss of tick k's echo is the HIL's miss at tick k + 1; "on time": both ticks
    # started less than half a period late
    T = 1e6 / rate_hz
    on = (late[:-1] < T / 2) & (late[1:] < T / 2)
    return {"latency_p50_us": float(np.percentile(ok, 50)) if ok.size else float("nan"),
            "latency_p99_us": float(np.percentile(ok, 99)) if ok.size else float("nan"),
            "latency_max_us": float(ok.max()) if ok.size else float("nan"),
            "jitter_p99_us": float(np.percentile(late, 99)),
            "deadline_miss_rate": float(np.mean(lat < 0)),
            "deadline_miss_rate_on_time": float(np.sum((lat[:-1] < 0) & on) / max(on.sum(), 1))}


def _realtime_10khz(cc, P, sig, tmp: str, seconds: float = 10.0,
                    studies: dict | None = None) -> list[dict]:
    """Wall-clock at the target's real rate: 10 kHz for 10 s, the controller node in its
    own process, against the plain-C UDP loopback floor paced the same way in the same run.

    Python target with the controller process on the socket bus: normal scheduling and
    SCHED_FIFO 20. Compiled nodes (two processes over UDP, pinned to two CPUs): normal
    scheduling; SCHED_FIFO 20 + mlockall blocking between ticks; and SCHED_FIFO 20 +
    mlockall polling without blocking around each deadline and reply (``spin_us``, the
    default with real-time priority). The floor of each row runs with the same policy,
    CPUs and polling. Real-time rows are skipped where the OS refuses SCHED_FIFO.
    """
    import dataclasses
    import shutil
    import subprocess
    from pathlib import Path

    from rcrid.hil.remote import run_socket

    gcc = shutil.which("gcc")
    if gcc is None:
        raise RuntimeError("gcc not found: cannot build the C UDP floor")
    exe = str(Path(tmp) / "udp_pingpong")
    subprocess.run([gcc, "-O2", "-std=c99", "-Wall", "-Wextra", "-Werror", "-o", exe,
                    str(Path(__file__).with_name("udp_pingpong.c"))], check=True)
    rate = 10000.0
    n = int(rate * seconds)
    r = np.zeros((n, 1))
    r[1000:, 0] = 1e-4
    rows = []
    for prio in (None, 20):
        floor = _udp_floor(exe, rate, n, prio, tmp)
        if floor is None:
            continue  # the OS refused real-time priority
        sched = "SCHED_FIFO" if prio else "normal"
        cfg = HILConfig(Ts=TS, n_ticks=n, quant=1e-9, rate_hz=rate, record=False,
                        rt_priority=prio)
        t = run_socket(ZOHPlant(P, TS), {"c_library": cc.lib_path}, sig, r, cfg,
                       mode="wallclock").timing
        if prio is not None and not t.get("rt_priority"):
            continue
        rows += _vs_floor(f"HIL 10 kHz {seconds:g} s Python target, ctrl process/socket, "
                          f"{sched}", t, f"C UDP loopback 10 kHz, {sched}", floor)
    if studies is None:
        return rows
    from rcrid.hil.compiled import cpu_pair, run_compiled_wallclock, spin_us
    from rcrid.hil.rehearsal import study_run_args

    st, setup = studies["three_mass_3p5hz"]
    d = Path(tmp) / "c_wall"
    for prio, spin in ((None, None), (20, 0.0), (20, None)):
        args, kw = study_run_args(st, setup, d, duration_s=seconds, rate_hz=rate,
                                  record=False, rt_priority=prio)
        cfg = dataclasses.replace(args[4], spin_us=spin)
        args = (*args[:4], cfg)
        cpus, sp = cpu_pair(cfg), spin_us(cfg)
        floor = _udp_floor(exe, rate, n, prio, tmp, cpus=cpus, spin_us=sp)
        if floor is None:
            continue
        tc = run_compiled_wallclock(*args, **kw, build_dir=d / "nodes").timing
        if prio is not None and not tc.get("rt_priority"):
            continue
        how = ("SCHED_FIFO" + (" + mlockall" if tc.get("mlockall") else "")) if prio \
            else "normal"
        how += f", CPUs {cpus[0]}/{cpus[1]}" if cpus[0] >= 0 else ", not pinned"
        how += f", poll {sp:g} us" if sp > 0 else ", blocking"
        rows += _vs_floor(f"HIL 10 kHz {seconds:g} s compiled nodes, 2 processes/UDP, {how}",
                          tc, "C UDP floor, same pacing", floor)
    return rows


def _vs_floor(lab: str, t: dict, flab: str, floor: dict) -> list[dict]:
    """Rows of one 10 kHz run against the C UDP floor of the same scheduling."""
    rows = []
    for key, what, target in (("latency_p50_us", "latency p50", "(report)"),
                              ("latency_p99_us", "latency p99", "< 50 us"),
                              ("latency_max_us", "latency max", "(report)"),
                              ("jitter_p99_us", "tick jitter p99", "(report)")):
        rows.append({"name": f"{lab}: {what}", "unit": "us", "value": t[key],
                     "baseline_name": f"{flab} {what}", "baseline": floor[key],
                     "ratio": t[key] / floor[key] if floor[key] > 0 else float("nan"),
                     "target": target})
    for key, what in (("deadline_miss_rate", "deadline misses"),
                      ("deadline_miss_rate_on_time", "deadline misses at on-time ticks")):
        if key not in t or key not in floor:
            continue
        miss, fmiss = 100 * t[key], 100 * floor[key]
        rows.append({"name": f"{lab}: {what}", "unit": "%", "value": miss,
                     "baseline_name": f"{flab} {what}", "baseline": fmiss,
                     "ratio": miss / fmiss if fmiss > 0 else float("inf") if miss else 1.0,
                     "target": "< 0.1 %"})
    return rows


if __name__ == "__main__":  # pragma: no cover
    for row in run():
        print(f"{row['name']:62s} {row['value']:12.2f} {row['unit']:8s} x{row['ratio']:8.2f} "
              f"vs {row['baseline_name']} ({row['target']})")
