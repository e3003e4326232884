"""Controller node: runs the controller on each complete sensor set, sends actuator frames.

The node is a python-can :class:`~can.Listener`, attached to one :class:`~can.Notifier` per
bus in the wall-clock and multi-process modes and fed directly (``handle``) by the
single-threaded lock-step runner. Its validation, tick reconstruction, clamping, watchdog
and heartbeat are described in the Notes of :class:`ControllerNode`.
"""

from __future__ import annotations

import threading
import time

import can
import numpy as np
from rcrid.hil.dbc import HB_CTRL_ID, HB_TGT_ID, STATUS_ID
from rcrid.hil.e2e import AliveChecker, check_crc, protect
from rcrid.hil.layout import HILCodec
from rcrid.hil.target import RUN, SAFE, SetAssembler

from rcrid.errors import InputError

__all__ = ["ControllerNode"]


class ControllerNode(can.Listener):
    """The controller side of the link.

    Parameters
    ----------
    controller : ControllerStep
    codec : HILCodec
    bus : can.BusABC
        Bus used to send actuator and heartbeat frames.
    reference : array (N, n_r)
        Reference per tick (the last row is held after the end).
    Ts : float
        Model sample time (s); the watchdog timeout is ``wd_timeout * Ts``
        in the node's clock (virtual time in lock-step).
    wd_timeout_s : float, optional
        Override the watchdog timeout in seconds (e.g. for real-time clocks).
    clock : callable, optional
        Time source for :meth:`on_message_received` (default ``time.time``).
    stall : (int, int), optional
        Lock-step fault injection: sensor sets of ticks ``[start, start + n)``
        are not processed (the controller is busy); counted in ``overruns``.
    die_after : int, optional
        Fault injection for the process transport: after this many sets the
        callback ``on_die`` is called (the process exits there).

    Notes
    -----
    * Sensor frames are validated exactly like the target validates actuator frames (CRC,
      alive counter, set assembly; :class:`rcrid.hil.target.SetAssembler`).
    * When the set with counter ``c`` is complete, the node computes ``v = ctrl.step(r[k], s)``
      with ``k`` the tick reconstructed from ``c`` (unwrapped against the last set, or against
      the tick of the last target heartbeat if that is newer), encodes ``v`` with alive counter
      ``c`` (the echo lets the target match replies to sensor sets) and sends it. Values
      beyond the frame full scale (+-10 V) are clamped and counted per channel in
      ``clamp_counts``.
    * Its own watchdog: if no complete sensor set arrived for ``wd_timeout * Ts`` seconds
      (checked in :meth:`poll`), the node goes ``safe``: it stops sending and resets the
      controller state (no wind-up on stale data). It resumes with the ``wd_recover``-th
      complete set received after that, with a freshly reset controller (a renewed outage
      trips the watchdog again and restarts the count).
    * Every ``hb_period`` sets it sends HB_CTRL (state, number of sets processed).
    """

    def __init__(self, controller, codec: HILCodec, bus: can.BusABC, reference, Ts: float, *,
                 wd_timeout: int = 10, wd_recover: int = 5, wd_timeout_s: float | None = None,
                 hb_period: int = 100, clock=None, stall=None, die_after=None, on_die=None,
                 log: bool = True) -> None:
        self.ctrl, self.codec, self.bus = controller, codec, bus
        ref = np.asarray(reference, float)
        if ref.ndim == 1:
            ref = ref[:, None]
        if ref.ndim != 2 or ref.shape[0] < 1 or not np.all(np.isfinite(ref)):
            raise InputError(f"reference must be a finite (N, n_r) array, got shape {ref.shape}")
        self.ref = ref
        self._ref_rows = ref.tolist()  # per-tick rows as Python floats (fast indexing)
        self.Ts = float(Ts)
        self.wd_timeout_s = float(wd_timeout_s) if wd_timeout_s else wd_timeout * self.Ts
        self.wd_recover = int(wd_recover)
        self.hb_period = max(1, int(hb_period))
        self.clock = clock or time.time
        self.stall = stall
        self.die_after, self.on_die = die_after, on_die
        self.asm = SetAssembler(codec.sensors, codec.sen_bases, codec.n_sen)
        self._acts = [(lay.frame_id, lay._encode, b, len(lay.names))
                      for lay, b in zip(codec.actuators, codec.act_bases, strict=True)]
        self._fd = codec.is_fd
        self.clamp_counts = [0] * codec.n_act
        self.state = RUN
        self._good = 0
        self.last_set_time: float | None = None
        self._last_tick: int | None = None
        self.target_tick: int | None = None
        self.target_state: int | None = None
        self.status_pages: dict[int, dict] = {}
        self.hb_tgt_bad = 0
        self._hb_check = AliveChecker()
        self._hb_alive = 0
        self._hb_msg = codec.db.get_message_by_frame_id(HB_CTRL_ID)
        self._status = codec.db.get_message_by_frame_id(STATUS_ID)
        self.sets = self.sent_sets = self.overruns = self.wd_trips = self.resets = 0
        self.errors: list[str] = []
        self.do_log = log
        self.log_tick: list[int] = []
        self.log_v: list[list[float]] = []
        self._lock = threading.Lock()

    # python-can Listener ---------------------------------------------------------
    def on_message_received(self, msg: can.Message) -> None:
        with self._lock:
            self.handle(msg, self.clock())

    def on_error(self, exc: Exception) -> None:
        self.errors.append(f"{type(exc).__name__}: {exc}")

    # frame handling ----------------------------------------------------------------
    def handle(self, msg: can.Message, now: float) -> None:
        fid = msg.arbitration_id
        if fid in self.codec.sen_ids:
            r = self.asm.feed(fid, msg.data)
            if r is not None:
                self._on_set(r[0], r[1], now)
        elif fid == HB_TGT_ID:
            d = msg.data
            if check_crc(d, HB_TGT_ID & 0xFF) and self._hb_check.accept(fid, d[1]):
                self.target_state = d[2]
                self.target_tick = int.from_bytes(d[3:7], "little")
            else:
                self.hb_tgt_bad += 1
        elif fid == STATUS_ID:
            if check_crc(msg.data, STATUS_ID & 0xFF):
                dec = self._status.decode(bytes(msg.data), decode_choices=False)
                self.status_pages[int(dec["PAGE"])] = dec

    def _unwrap(self, c: int) -> int:
        base = self._last_tick
        if self.target_tick is not None and (base is None or self.target_tick > base):
            base = self.target_tick
        if base is None:
            return c
        return base + ((c - base) & 0xFF)

    def _on_set(self, c: int, s: list[float], now: float) -> None:
        tick = self._unwrap(c)
        self._last_tick = tick
        self.last_set_time = now
        self.sets += 1
        if self.die_after is not None and self.sets > self.die_after and self.on_die:
            self.on_die()
        st = self.stall
        if st is not None and st[0] <= tick < st[0] + st[1]:
            self.overruns += 1
            return
        if self.state == SAFE:
            self._good += 1
            if self._good < self.wd_recover:
                return
            self.state = RUN
            self.ctrl.reset()
            self.resets += 1
        rows = self._ref_rows
        r = rows[tick] if tick < len(rows) else rows[-1]
        v = self.ctrl.step(r, s)
        if not isinstance(v, list):
            v = np.asarray(v, float).tolist()
        send = self.bus.send
        fd = self._fd
        for fid, enc, b, m in self._acts:
            buf = enc(c, v[b:b + m], self.clamp_counts, b)
            send(can.Message(arbitration_id=fid, data=buf, is_extended_id=False, is_fd=fd,
                             timestamp=now, check=False))
        self.sent_sets += 1
        if self.do_log:
            self.log_tick.append(tick)
            self.log_v.append(v)
        if self.sent_sets % self.hb_period == 0:
            self._send_hb(now)

    def _send_hb(self, now: float) -> None:
        hb = bytearray(self._hb_msg.encode(
            {"HB_CTRL_CRC": 0, "HB_CTRL_ALIVE": self._hb_alive, "HB_CTRL_STATE": self.state,
             "HB_CTRL_TICK": self.sets & 0xFFFFFFFF}, scaling=False, strict=True))
        protect(hb, HB_CTRL_ID & 0xFF)
        self._hb_alive = (self._hb_alive + 1) & 0xFF
        self.bus.send(can.Message(arbitration_id=HB_CTRL_ID, data=hb, is_extended_id=False,
                                  timestamp=now, check=False))

    def warm_up(self) -> None:
        """Exercise the hot path once (controller step, frame encode) and reset, so that
        the first real sensor set does not pay for first-call costs."""
        ctrl = self.ctrl
        v = ctrl.step(self.ref[0], [0.0] * self.codec.n_sen)
        v = v if isinstance(v, list) else np.asarray(v, float).tolist()
        scratch = [0] * self.codec.n_act
        for _fid, enc, b, m in self._acts:
            enc(0, v[b:b + m], scratch, b)
        ctrl.reset()

    def announce(self) -> None:
        """Send one HB_CTRL now (the process transport's "ready" signal)."""
        self._send_hb(self.clock())

    # watchdog -------------------------------------------------------------------------
    def poll(self, now: float) -> None:
        """Check the sensor watchdog at time ``now`` (node clock)."""
        if self.last_set_time is None or now - self.last_set_time <= self.wd_timeout_s:
            return
        if self.state == SAFE:
            self._good = 0  # outage again while recovering: start counting anew
            return
        if self.state == RUN:
            self.state = SAFE
            self.wd_trips += 1
            self._good = 0
            self.asm.alive.resync()
            self.ctrl.reset()
            self.resets += 1

    def counters(self) -> dict:
        return {
            "sets": self.sets, "sent_sets": self.sent_sets, "crc_errors": self.asm.crc_errors,
            "stale": self.asm.alive.stale, "gaps": self.asm.alive.gaps,
            "overruns": self.overruns, "wd_trips": self.wd_trips, "resets": self.resets,
            "state": {0: "init", 1: "run", 2: "safe"}[self.state],
            "clamp_counts": list(self.clamp_counts), "hb_tgt_bad": self.hb_tgt_bad,
            "errors": list(self.errors),
        }
