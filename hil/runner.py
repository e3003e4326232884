"""Run a HIL rehearsal: lock-step or wall-clock, in one process over python-can ``virtual``.

:func:`run_lockstep` is deterministic and as fast as possible (one thread, virtual time, no
Notifier); :func:`run_wallclock` paces the ticks in real time at ``rate_hz`` with the node on
a Notifier thread and measures latency, jitter, overruns and deadline misses. How each
works is in its Notes.
"""

from __future__ import annotations

import queue
import threading
import time
import uuid
from dataclasses import dataclass, field

import can
import numpy as np
from rcrid.hil.dbc import HILSignals, build_dbc, load_dbc
from rcrid.hil.faults import FaultyBus
from rcrid.hil.layout import HILCodec
from rcrid.hil.node import ControllerNode
from rcrid.hil.target import TargetEmulator, latency_stats
from rcrid.hil.vbus import CopyVirtualBus

__all__ = ["HILConfig", "HILResult", "StampedReader", "gc_paused", "make_codec",
           "realtime_priority",
           "run_lockstep", "run_wallclock", "socketcan_pair", "virtual_pair"]


@dataclass
class HILConfig:
    """Target and run settings (all times in s, voltages in V)."""

    Ts: float = 1e-4
    n_ticks: int = 1000
    u_min: float | np.ndarray = -10.0
    u_max: float | np.ndarray = 10.0
    quant: float = 0.0
    wd_timeout: int = 10
    wd_recover: int = 5
    #: I/O delay of the target in ticks (>= 1; see :mod:`hil.target`)
    delay_samples: int = 1
    hb_period: int = 100
    rate_hz: float = 1000.0
    record: bool = True
    reply_timeout_s: float = 1.0
    #: wall-clock modes: run the tick loop and the bus threads (and the controller process)
    #: under SCHED_FIFO with this priority (1..99) if the OS permits; None: normal scheduling
    rt_priority: int | None = None
    #: compiled wall-clock nodes: poll the socket without blocking for this long (us) before
    #: each tick's deadline and each expected reply (no wake-up latency on the hot path);
    #: None: 70 us (at most 70 % of the period) with ``rt_priority``, else 0
    spin_us: float | None = None
    #: compiled wall-clock nodes: pin the target and the controller process to two
    #: different CPUs when the process may use at least two; None: with ``rt_priority``
    #: (under normal scheduling pinning only keeps the scheduler from moving them away
    #: from a busy CPU)
    pin_cpus: bool | None = None

    def __post_init__(self) -> None:
        import math

        from rcrid.errors import InputError

        if not (math.isfinite(self.Ts) and self.Ts > 0):
            raise InputError(f"HILConfig.Ts must be a positive sample time in s, got {self.Ts}")
        if int(self.n_ticks) != self.n_ticks or self.n_ticks < 1:
            raise InputError(f"HILConfig.n_ticks must be a positive integer, got {self.n_ticks}")
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise InputError(f"HILConfig.rate_hz must be > 0, got {self.rate_hz}")
        if self.wd_timeout < 1 or self.wd_recover < 1 or self.hb_period < 1:
            raise InputError("HILConfig.wd_timeout, wd_recover and hb_period must be >= 1")
        if not (math.isfinite(self.quant) and self.quant >= 0):
            raise InputError(f"HILConfig.quant must be >= 0 (m), got {self.quant}")
        if self.rt_priority is not None and not 1 <= int(self.rt_priority) <= 99:
            raise InputError(f"HILConfig.rt_priority must be in 1..99, got {self.rt_priority}")
        if self.spin_us is not None and not (math.isfinite(self.spin_us)
                                             and 0 <= self.spin_us <= 0.8e6 / self.rate_hz):
            raise InputError(f"HILConfig.spin_us must be in 0..{0.8e6 / self.rate_hz:g} "
                             f"(0.8 of a period), got {self.spin_us}")
        if not self.reply_timeout_s > 0:
            raise InputError("HILConfig.reply_timeout_s must be > 0")
        from rcrid.hil.target import _check_delay

        _check_delay(self.delay_samples)


@dataclass
class HILResult:
    """Everything a rehearsal produced (arrays have ``n_ticks`` rows, ``t = k Ts``)."""

    mode: str
    transport: str
    Ts: float
    t: np.ndarray
    y: np.ndarray
    s: np.ndarray
    v: np.ndarray
    state: np.ndarray
    new: np.ndarray
    r: np.ndarray
    node_tick: np.ndarray
    node_v: np.ndarray
    target: dict
    node: dict
    timing: dict
    faults: dict = field(default_factory=dict)
    traffic: list = field(default_factory=list)
    dbc_text: str = ""
    #: frame layout chosen for the scenario (:func:`rcrid.hil.rehearsal.frame_layout`:
    #: sensors :func:`rcrid.hil.dbc.choose_sensor_frames`, actuators
    #: :func:`rcrid.hil.dbc.choose_actuator_frames`);
    #: empty when the caller gave the signal list directly
    layout: dict = field(default_factory=dict)
    #: I/O delay of the target in ticks (:attr:`HILConfig.delay_samples`)
    delay_samples: int = 1

    @property
    def n_ticks(self) -> int:
        return self.t.shape[0]

    def summary(self) -> dict:
        tg = self.target
        return {
            "mode": self.mode, "transport": self.transport, "ticks": int(self.n_ticks),
            "delay_samples": int(self.delay_samples),
            "Ts_s": self.Ts, "final_state": tg["state"], "applied": tg["applied"],
            "missed": tg["missed"], "late": tg["late"], "incomplete": tg["incomplete"],
            "crc_errors": tg["crc_errors"], "stale": tg["stale"], "wd_trips": tg["wd_trips"],
            "safe_ticks": tg["safe_ticks"], "dac_saturation": tg["sat_counts"],
            "node_clamps": self.node.get("clamp_counts"),
            "sensor_clamps": list(tg.get("sensor_clamp_counts", [])),
            "sensor_clamps_total": int(tg.get("sensor_clamps", 0)),
            **({"frame_layout": dict(self.layout), "sensor_frames": self.layout["description"]}
               if self.layout else {}),
            **({"actuator_frames": self.layout["actuator_description"]}
               if "actuator_description" in self.layout else {}),
            **self.timing,
        }

    def sensor_range_violations(self) -> list[dict]:
        """Sensor channels whose values left the frame range (were clipped in the frame).

        One dict per such channel: ``channel``, ``name`` (DBC signal), ``ticks`` (count),
        ``range_m`` (largest value the frame carries), ``peak_m`` (largest ``|s|``) and
        ``first_t_s`` (time of the first clipped value).
        """
        counts = self.target.get("sensor_clamp_counts") or []
        if not any(counts):
            return []
        from rcrid.hil.dbc import load_dbc
        from rcrid.hil.layout import HILCodec

        codec = HILCodec(load_dbc(self.dbc_text))
        names, tops = [], []
        for lay in codec.sensors:
            for j, nm in enumerate(lay.names):
                names.append(nm)
                tops.append(lay.raw_max[j] * lay.scales[j])
        out = []
        for i, n in enumerate(counts):
            if not n:
                continue
            col = np.abs(self.s[:, i])
            beyond = np.flatnonzero(~(col <= tops[i]))  # NaN counts as beyond
            out.append({"channel": i, "name": names[i], "ticks": int(n), "range_m": tops[i],
                        "peak_m": float(np.nanmax(col)) if col.size else float("nan"),
                        "first_t_s": float(beyond[0] * self.Ts) if beyond.size else None})
        return out


class StampedReader(can.BufferedReader):
    """BufferedReader that stores ``(perf_counter at arrival, message)`` pairs."""

    def on_message_received(self, msg: can.Message) -> None:
        if self.is_stopped:
            return
        self.buffer.put((time.perf_counter(), msg))

    def get(self, timeout: float = 0.0):
        try:
            return self.buffer.get(block=timeout > 0, timeout=timeout if timeout > 0 else None)
        except queue.Empty:
            return None

    def on_error(self, exc: Exception) -> None:
        self.error = exc


class realtime_priority:
    """Context manager: SCHED_FIFO at ``priority`` for this thread and the threads and
    processes it starts, restored on exit. ``None`` or an OS refusal: no change
    (``self.active`` tells which). Linux RT throttling (95 % by default) still applies,
    and every loop here sleeps or blocks between ticks."""

    def __init__(self, priority: int | None) -> None:
        self.priority = priority
        self.active = False

    def __enter__(self):
        import os

        if self.priority is None or not hasattr(os, "sched_setscheduler"):
            return self
        try:
            self._old = (os.sched_getscheduler(0), os.sched_getparam(0))
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(self.priority)))
            self.active = True
        except (OSError, ValueError):
            self.active = False
        return self

    def __exit__(self, *exc) -> None:
        import os

        if self.active:
            try:
                os.sched_setscheduler(0, self._old[0], self._old[1])
            except OSError:  # pragma: no cover
                pass


class gc_paused:
    """Context manager: no cyclic garbage collection during a run.

    The per-tick objects (frames, lists) are acyclic and freed by reference counting;
    a full collection of the interpreter's heap (numpy, scipy, python-control loaded)
    takes 10-25 ms here and showed up as bursts of deadline misses at fixed ticks.
    ``gc.freeze()`` moves the existing objects out of the collector's view and the
    collector is disabled until exit.
    """

    def __enter__(self):
        import gc

        self._was = gc.isenabled()
        gc.freeze()
        gc.disable()
        return self

    def __exit__(self, *exc) -> None:
        import gc

        gc.unfreeze()
        if self._was:
            gc.enable()


def make_codec(signals: HILSignals) -> tuple[str, HILCodec]:
    """DBC text for ``signals`` and the codec compiled from the *loaded* DBC."""
    text = build_dbc(signals)
    return text, HILCodec(load_dbc(text))


def virtual_pair(fd: bool, preserve_timestamps: bool) -> tuple[can.BusABC, can.BusABC]:
    """Two python-can ``virtual`` buses on a fresh channel (target side, controller side).

    They are :class:`rcrid.hil.vbus.CopyVirtualBus` instances (``virtual`` with a cheaper copy).
    """
    ch = f"rcrid-hil-{uuid.uuid4().hex[:12]}"
    kw = dict(channel=ch, receive_own_messages=False, preserve_timestamps=preserve_timestamps)
    return CopyVirtualBus(**kw), CopyVirtualBus(**kw)


def _wrap(bus, faults):
    return bus if not faults else FaultyBus(bus, **faults)


def _build(plant, controller, signals, reference, cfg, d_in, w, buses, sen_faults, act_faults,
           stall, realtime, clock=None):
    """Codec, buses (fault-injecting where asked), reset plant and controller, and the two
    nodes of a rehearsal. Returns ``(dbc_text, tgt_bus, ctrl_bus, target, node)``."""
    dbc_text, codec = make_codec(signals)
    if buses is None:
        tb, cb = virtual_pair(codec.is_fd, preserve_timestamps=True)
    else:
        tb, cb = buses
    tgt_bus, ctrl_bus = _wrap(tb, sen_faults), _wrap(cb, act_faults)
    plant.reset()
    controller.reset()
    target = TargetEmulator(plant, codec, tgt_bus, cfg.n_ticks, u_min=cfg.u_min,
                            u_max=cfg.u_max, quant=cfg.quant, d_in=d_in, w=w,
                            wd_timeout=cfg.wd_timeout, wd_recover=cfg.wd_recover,
                            hb_period=cfg.hb_period, record=cfg.record, realtime=realtime,
                            delay_samples=cfg.delay_samples)
    node = ControllerNode(controller, codec, ctrl_bus, reference, cfg.Ts,
                          wd_timeout=cfg.wd_timeout, wd_recover=cfg.wd_recover,
                          hb_period=cfg.hb_period, stall=stall, clock=clock,
                          wd_timeout_s=(cfg.wd_timeout / cfg.rate_hz) if realtime else None)
    return dbc_text, tgt_bus, ctrl_bus, target, node


def _result(mode, transport, cfg, target, node, reference, timing, faults, dbc_text):
    n = target.ticks
    ref = np.atleast_2d(np.asarray(reference, float))
    r = ref[np.minimum(np.arange(n), ref.shape[0] - 1)]
    nt = np.asarray(node.log_tick, dtype=np.int64) if node is not None else np.zeros(0, int)
    nu = target.codec.n_act
    nv = (np.asarray(node.log_v, float).reshape(len(node.log_v), nu) if node is not None
          else np.zeros((0, nu)))
    return HILResult(
        mode=mode, transport=transport, Ts=cfg.Ts, t=np.arange(n) * cfg.Ts, y=target.log_y,
        s=target.log_s, v=target.log_v, state=target.log_state, new=target.log_new, r=r,
        node_tick=nt, node_v=nv, target=target.counters(),
        node=node.counters() if node is not None else {}, timing=timing, faults=faults,
        traffic=target.traffic, dbc_text=dbc_text, delay_samples=cfg.delay_samples)


def _fault_report(*buses) -> dict:
    out = {}
    for side, b in buses:
        if isinstance(b, FaultyBus):
            out[side] = {"injected": dict(b.injected), "events": list(b.events)}
    return out


def run_lockstep(plant, controller, signals: HILSignals, reference, cfg: HILConfig, *,
                 d_in=None, w=None, act_faults: dict | None = None,
                 sen_faults: dict | None = None, stall=None, progress=None,
                 buses=None, wait_s: float = 0.0, transport: str = "virtual") -> HILResult:
    """Deterministic lock-step rehearsal (see Notes).

    Parameters
    ----------
    plant : PlantStepper
    controller : ControllerStep
    signals : HILSignals
        Channel list; the DBC is generated from it and loaded back.
    reference : array (N, n_r)
    cfg : HILConfig
    d_in, w : arrays, optional
        Input disturbance (n_ticks, n_u) and sensor disturbance + noise (n_ticks, n_y).
    act_faults, sen_faults : dict, optional
        :class:`rcrid.hil.faults.FaultyBus` arguments for actuator frames (controller ->
        target) and sensor frames (target -> controller).
    stall : (int, int), optional
        The controller does not process the sensor sets of ticks ``[start, start+n)``.
    buses : (can.BusABC, can.BusABC), optional
        Target-side and controller-side bus (default: a fresh ``virtual`` pair). They
        are shut down at the end.
    wait_s : float
        0: drain each bus without blocking (``virtual`` delivers within ``send``).
        > 0: for buses that deliver asynchronously (``socketcan``), block up to
        ``wait_s`` for the node to receive sensor set ``k`` and for the target to
        receive its complete reply.

    Notes
    -----
    One thread: each tick the target sends its sensor frames, then the controller bus is
    drained into the controller node (``bus.recv(0)`` until empty -- the node's replies are
    already queued when it returns) and the target bus into the target. No Notifier thread is
    involved, so nothing depends on thread scheduling and a dropped frame costs no timeout.
    The node's clock is virtual time ``(k + 1/2) Ts``.
    """
    dbc_text, tgt_bus, ctrl_bus, target, node = _build(
        plant, controller, signals, reference, cfg, d_in, w, buses, sen_faults, act_faults,
        stall, realtime=False)
    Ts = cfg.Ts
    tgt_recv, ctrl_recv = tgt_bus.recv, ctrl_bus.recv
    handle, on_msg, tick, poll = node.handle, target.on_message, target.tick, node.poll
    has = target.inp.has
    perf = time.perf_counter
    gcp = gc_paused().__enter__()
    c0 = time.process_time()
    t0 = perf()
    try:
        for k in range(cfg.n_ticks):
            now = k * Ts
            tick(k, now)
            half = now + 0.5 * Ts
            if wait_s <= 0:
                while (m := ctrl_recv(0.0)) is not None:
                    handle(m, half)
                poll(half)
                while (m := tgt_recv(0.0)) is not None:
                    on_msg(m, half)
            else:
                end = perf() + wait_s
                while node._last_tick != k and (rem := end - perf()) > 0:
                    if (m := ctrl_recv(rem)) is None:
                        break
                    handle(m, half)
                poll(half)
                end = perf() + wait_s
                while not has(k & 0xFF) and (rem := end - perf()) > 0:
                    if (m := tgt_recv(rem)) is None:
                        break
                    on_msg(m, half)
            if progress is not None and k % 1000 == 999:
                progress(1000)
        wall = perf() - t0
        cpu = time.process_time() - c0
    finally:
        gcp.__exit__()
        tgt_bus.shutdown()
        ctrl_bus.shutdown()
    # CPU time of this (single-threaded) loop: the figure that does not depend on how busy
    # the machine is; wall time is what was observed
    timing = {"wall_s": wall, "ticks_per_s": cfg.n_ticks / wall if wall > 0 else float("inf"),
              "cpu_s": cpu, "ticks_per_cpu_s": cfg.n_ticks / cpu if cpu > 0 else float("inf")}
    faults = _fault_report(("actuator", ctrl_bus), ("sensor", tgt_bus))
    return _result("lockstep", transport, cfg, target, node, reference, timing, faults,
                   dbc_text)


def pace_and_run(target, reader: StampedReader, cfg: HILConfig, n_ticks: int,
                 peer_dead=None) -> dict:
    """The wall-clock tick loop of the target (shared by the in-process and socket runs)."""
    T = 1.0 / cfg.rate_hz
    Ts = cfg.Ts
    lateness = np.zeros(n_ticks)
    exec_t = np.zeros(n_ticks)
    overruns = 0
    perf, sleep = time.perf_counter, time.sleep
    on_msg, tick, get = target.on_message, target.tick, reader.get
    t0 = perf() + 0.005
    for k in range(n_ticks):
        deadline = t0 + k * T
        d = deadline - perf()
        if d > 0:
            sleep(d)
        start = perf()
        lateness[k] = start - deadline
        while (item := get(0.0)) is not None:
            on_msg(item[1], k * Ts, item[0])
        tick(k, k * Ts, perf())
        end = perf()
        exec_t[k] = end - start
        if end > deadline + T:
            overruns += 1
    wall = perf() - t0
    # frames still on their way (the reply to the last set, heartbeats): logged, not decided
    while (item := get(0.05)) is not None:
        on_msg(item[1], n_ticks * Ts, item[0])
    lat = latency_stats(target.latencies)
    n_exp = max(n_ticks - 1, 1)
    return {
        "wall_s": wall, "rate_hz": cfg.rate_hz, "ticks_per_s": n_ticks / wall,
        "latency_p50_us": lat["p50_us"], "latency_p99_us": lat["p99_us"],
        "latency_max_us": lat["max_us"], "replies": lat["n"],
        "jitter_p50_us": float(np.percentile(lateness, 50) * 1e6),
        "jitter_p99_us": float(np.percentile(lateness, 99) * 1e6),
        "jitter_max_us": float(lateness.max() * 1e6),
        "tick_exec_p99_us": float(np.percentile(exec_t, 99) * 1e6),
        "target_overruns": overruns,
        "deadline_misses": target.inp.missed,
        "deadline_miss_rate": target.inp.missed / n_exp,
    }


def run_wallclock(plant, controller, signals: HILSignals, reference, cfg: HILConfig, *,
                  d_in=None, w=None, act_faults: dict | None = None,
                  sen_faults: dict | None = None, buses=None,
                  transport: str = "virtual") -> HILResult:
    """Wall-clock rehearsal at ``cfg.rate_hz`` over python-can ``virtual`` (see Notes).

    The controller node runs on its bus's Notifier thread; a supervisor thread
    checks its sensor watchdog every half watchdog period.

    Notes
    -----
    Real-time pacing at ``rate_hz`` (default 1 kHz): tick ``k`` starts at ``t0 + k / rate_hz``
    (absolute deadlines, no drift). The controller node runs on the Notifier thread of its
    bus, the target's bus has a Notifier feeding a time-stamping :class:`StampedReader`; at
    each tick start the target drains that buffer and decides. A reply that is not complete at
    the next tick start is a deadline miss: the previous output is held and the miss counted.
    Each tick advances the *model* time by ``Ts`` (the study's sample time), so with
    ``rate_hz = 1/Ts`` the rehearsal is true real time, and at a lower rate it is slowed-down
    real time with the same closed loop. Measured: latency (sensor send -> complete actuator
    set received), tick start jitter, target overruns, deadline misses.
    """
    dbc_text, tgt_bus, ctrl_bus, target, node = _build(
        plant, controller, signals, reference, cfg, d_in, w, buses, sen_faults, act_faults,
        None, realtime=True, clock=time.perf_counter)
    node.warm_up()
    stop = threading.Event()

    def supervise():
        period = max(cfg.wd_timeout / cfg.rate_hz / 2, 1e-3)
        while not stop.wait(period):
            with node._lock:
                node.poll(time.perf_counter())

    reader = StampedReader()
    notifiers: list[can.Notifier] = []
    sup = threading.Thread(target=supervise, name="hil-node-watchdog", daemon=True)
    with gc_paused(), realtime_priority(cfg.rt_priority) as rt:
        try:
            # threads started here inherit the real-time policy
            notifiers.append(can.Notifier(tgt_bus, [reader], timeout=0.05))
            notifiers.append(can.Notifier(ctrl_bus, [node], timeout=0.05))
            sup.start()
            timing = pace_and_run(target, reader, cfg, cfg.n_ticks)
        finally:
            stop.set()
            if sup.is_alive():
                sup.join()
            for nt in reversed(notifiers):
                nt.stop()
            tgt_bus.shutdown()
            ctrl_bus.shutdown()
    timing["rt_priority"] = cfg.rt_priority if rt.active else None
    faults = _fault_report(("actuator", ctrl_bus), ("sensor", tgt_bus))
    return _result("wallclock", transport, cfg, target, node, reference, timing, faults,
                   dbc_text)


def socketcan_pair(signals: HILSignals, channel: str = "vcan0") -> tuple[can.BusABC, can.BusABC]:
    """Target-side and controller-side ``socketcan`` buses on ``channel`` (e.g. a vcan).

    Each side filters the identifiers it consumes, so other traffic on the interface is
    ignored. Raises :class:`rcrid.errors.HILError` if the interface does not exist.
    """
    import os

    from rcrid.hil.dbc import HB_CTRL_ID, HB_TGT_ID, STATUS_ID

    from rcrid.errors import HILError

    if not os.path.exists(f"/sys/class/net/{channel}"):
        raise HILError(f"no CAN interface {channel!r} (socketcan needs e.g. a vcan device: "
                       f"modprobe vcan; ip link add dev {channel} type vcan; ip link set up "
                       f"{channel}); use --transport virtual or socket")
    _, codec = make_codec(signals)
    exact = 0x7FF

    def flt(ids):
        return [{"can_id": i, "can_mask": exact, "extended": False} for i in sorted(ids)]

    fd = codec.is_fd
    tgt = can.Bus(interface="socketcan", channel=channel, fd=fd,
                  can_filters=flt(set(codec.act_ids) | {HB_CTRL_ID}))
    ctrl = can.Bus(interface="socketcan", channel=channel, fd=fd,
                   can_filters=flt(set(codec.sen_ids) | {HB_TGT_ID, STATUS_ID}))
    return tgt, ctrl
