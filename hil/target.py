"""Real-time target emulator: sample tick, DAC/ADC, watchdog, heartbeat, status.

:class:`TargetEmulator` runs the signal flow of the co-simulation reference loop with
``delay_samples`` of I/O delay: it decides at tick ``k+1`` on the actuator set that answers
sensor set ``k`` if it is complete on time, passes it through a FIFO of ``delay_samples - 1``
entries to the DAC, rejects bad or stale frames, goes safe (0 V) after a watchdog timeout
and counts DAC saturation; the rules are in its Notes and in ``hil/README.md``.
"""

from __future__ import annotations

import math

import can
import numpy as np
from rcrid.hil.dbc import HB_CTRL_ID, HB_TGT_ID, STATUS_ID
from rcrid.hil.e2e import AliveChecker, check_crc, protect
from rcrid.hil.layout import HILCodec

from rcrid.errors import InputError
from rcrid.quantizer import quantize

__all__ = ["RUN", "SAFE", "ActuatorInput", "SetAssembler", "TargetEmulator"]

INIT, RUN, SAFE = 0, 1, 2


def _check_delay(d) -> None:
    if isinstance(d, bool) or not isinstance(d, int | np.integer) or d < 1:
        raise InputError(
            f"delay_samples must be an integer >= 1 in the HIL rehearsal, got {d!r}: the "
            "target applies the answer to sensor set k at tick k + delay_samples, at the "
            "earliest the tick after the measurement (0, a direct feed-through loop, is "
            "simulated by rcrid.sim only)")


class SetAssembler:
    """Validate frames of one group (sensors or actuators) and assemble complete sets.

    A set is the frames of one group carrying the same alive counter.

    Attributes
    ----------
    crc_errors : int
    alive : AliveChecker
        Its ``stale`` counter counts duplicate/old frames.
    """

    def __init__(self, layouts, bases, n: int) -> None:
        self._index = {lay.frame_id: (i, lay._decode, b, len(lay.names))
                       for i, (lay, b) in enumerate(zip(layouts, bases, strict=True))}
        self.nframes = len(layouts)
        self.n = n
        self.alive = AliveChecker()
        self.crc_errors = 0
        self._pending: dict[int, list] = {}

    def feed(self, fid: int, data) -> tuple[int, list[float]] | None:
        """Validate one frame; return ``(counter, values)`` when it completes a set."""
        i, dec, base, m = self._index[fid]
        res = dec(data)
        if res is None:
            self.crc_errors += 1
            return None
        c, vals = res
        if not self.alive.accept(fid, c):
            return None
        if self.nframes == 1:
            return c, vals
        slot = self._pending.get(c)
        if slot is None:
            slot = self._pending[c] = [[0.0] * self.n, set()]
        slot[0][base:base + m] = vals
        slot[1].add(i)
        if len(slot[1]) == self.nframes:
            del self._pending[c]
            return c, slot[0]
        return None

    def discard_partial(self) -> int:
        """Drop all partially received sets; return how many were dropped."""
        n = len(self._pending)
        self._pending.clear()
        return n


class ActuatorInput:
    """Actuator-frame acceptance, deadline decision and watchdog of the target.

    Kept separate from the plant so that a CAN log can be replayed through the
    exact same logic (:func:`rcrid.hil.record.replay`).
    """

    def __init__(self, codec: HILCodec, u_min, u_max, wd_timeout: int = 10,
                 wd_recover: int = 5, delay_samples: int = 1) -> None:
        if wd_timeout < 1 or wd_recover < 1:
            raise InputError("wd_timeout and wd_recover must be >= 1")
        _check_delay(delay_samples)
        self.n = codec.n_act
        self.asm = SetAssembler(codec.actuators, codec.act_bases, self.n)
        self.u_min = [float(x) for x in np.broadcast_to(np.asarray(u_min, float), (self.n,))]
        self.u_max = [float(x) for x in np.broadcast_to(np.asarray(u_max, float), (self.n,))]
        # "at the rail" tolerance: half a frame LSB
        lsb = [s for lay in codec.actuators for s in lay.scales]
        self._tol = [0.5 * x for x in lsb]
        self.wd_timeout, self.wd_recover = int(wd_timeout), int(wd_recover)
        self._complete: dict[int, tuple[list[float], float]] = {}
        self.u_cmd = [0.0] * self.n
        self.state = RUN
        self._consec = 0
        self._good = 0
        self.missed = self.late = self.incomplete = 0
        self.wd_trips = self.safe_ticks = self.applied = 0
        self.sat_counts = [0] * self.n
        self.last_new = False
        self.delay_samples = int(delay_samples)
        # the target's pipeline: d - 1 decided commands on their way to the DAC, a ring
        # whose slot _fj holds the oldest
        self._fifo = [[0.0] * self.n for _ in range(self.delay_samples - 1)]
        self._fj = 0

    # frames ----------------------------------------------------------------
    def feed(self, fid: int, data, stamp: float = 0.0) -> int | None:
        r = self.asm.feed(fid, data)
        if r is None:
            return None
        self._complete[r[0]] = (r[1], stamp)
        return r[0]

    def has(self, counter: int) -> bool:
        return counter in self._complete

    @property
    def crc_errors(self) -> int:
        return self.asm.crc_errors

    @property
    def stale(self) -> int:
        return self.asm.alive.stale

    # decision at the start of tick k ----------------------------------------
    def decide(self, k: int) -> list[float]:
        """DAC output for tick ``k`` (rules: :class:`TargetEmulator`, Notes)."""
        got = None
        if k > 0:
            got = self._complete.pop((k - 1) & 0xFF, None)
        if self._complete:
            self.late += len(self._complete)
            self._complete.clear()
        if self.asm._pending:
            self.incomplete += self.asm.discard_partial()
        self.last_new = False
        if k > 0:
            if got is None:
                self.missed += 1
                self._consec += 1
                if self.state == RUN:
                    if self._consec >= self.wd_timeout:
                        self.state = SAFE
                        self.wd_trips += 1
                        self._good = 0
                        self.u_cmd = [0.0] * self.n
                        self.asm.alive.resync()
                else:
                    self._good = 0
            else:
                self._consec = 0
                if self.state == RUN:
                    self.u_cmd = got[0]
                    self.applied += 1
                    self.last_new = True
                else:
                    self._good += 1
                    if self._good >= self.wd_recover:
                        self.state = RUN
                        self.u_cmd = got[0]
                        self.applied += 1
                        self.last_new = True
        fifo = self._fifo
        if self.state == SAFE:
            self.safe_ticks += 1
            if fifo:
                self._fifo = [[0.0] * self.n for _ in fifo]
                self._fj = 0
            return [0.0] * self.n
        out = [self.u_max[i] if x > self.u_max[i] else (self.u_min[i] if x < self.u_min[i]
                                                        else x)
               for i, x in enumerate(self.u_cmd)]
        if fifo:
            j = self._fj
            out, fifo[j] = fifo[j], out
            self._fj = j + 1 if j + 1 < len(fifo) else 0
        for i in range(self.n):
            x = out[i]
            if x >= self.u_max[i] - self._tol[i] or x <= self.u_min[i] + self._tol[i]:
                self.sat_counts[i] += 1
        return out

    def counters(self) -> dict:
        return {
            "crc_errors": self.crc_errors, "stale": self.stale, "gaps": self.asm.alive.gaps,
            "missed": self.missed, "late": self.late, "incomplete": self.incomplete,
            "wd_trips": self.wd_trips, "safe_ticks": self.safe_ticks, "applied": self.applied,
            "sat_counts": list(self.sat_counts),
        }


class TargetEmulator:
    """The stand-in for the real-time target: plant + DAC/ADC + E2E + watchdog.

    Parameters
    ----------
    plant : PlantStepper
    codec : HILCodec
        Frame layouts (from the study's DBC).
    bus : can.BusABC
        Bus used to send sensor, heartbeat and status frames.
    n_ticks : int
        Capacity of the tick log.
    u_min, u_max : float or array (n_u,)
        DAC range in V.
    quant : float
        ADC/encoder quantization step in m (``q * floor(s/q + 1/2)``), 0 = off.
    d_in : array (n_ticks, n_u), optional
        Input disturbance added after the DAC.
    w : array (n_ticks, n_y), optional
        Sensor disturbance plus noise added before quantization.
    wd_timeout, wd_recover : int
        Watchdog parameters (ticks without an on-time set; good sets to recover).
    delay_samples : int
        I/O delay ``d >= 1`` in ticks (see the Notes).
    hb_period : int
        Heartbeat/status period in ticks.
    record : bool
        Keep every sent and processed frame for the CAN log.

    Notes
    -----
    Signal flow at tick ``k`` (time ``t_k = k * Ts``)::

        v_k   = watchdog/decision(actuator sets received during tick k-1)   (see below)
        c_k   = clamp(v_k, u_min, u_max)
        v_dac = c_{k-d+1}                  (FIFO of d - 1 entries; 0 V in the safe state)
                                           per-channel counters
        y_k   = plant.read()
        plant input over [t_k, t_{k+1}) = v_dac + d_in_k
        s_k   = quantize(y_k + w_k)        (ADC/encoder step q, halves up; 0: off)
        send sensor frames with alive counter k mod 256, then (every hb_period ticks)
        HB_TGT and one TGT_STATUS page

    **I/O delay** ``d = delay_samples >= 1`` (the study's ``deploy.delay_samples``). The
    controller answers sensor set ``k`` with an actuator set carrying the same alive counter.
    A set is *on time* if it is complete (all its frames valid) when tick ``k+1`` starts,
    whatever ``d``; the decision at tick ``k+1`` then takes it. Otherwise the previous
    command is held and the tick is counted in ``missed``; a set that completes later is
    counted ``late`` and never applied; fragments of incomplete sets are counted
    ``incomplete``. The decided (clamped) command then passes the target's own pipeline, a
    FIFO of ``d - 1`` entries before the DAC, so the answer to set ``k`` reaches the DAC at
    tick ``k+d`` (``d = 1``: no FIFO, applied at tick ``k+1``). The deadline and the
    watchdog act on the decision, so they do not depend on ``d``. ``d = 0`` (a reply within
    the tick of its measurement) cannot be emulated and is refused. ``log_new`` marks the
    ticks at which a new command was *decided* (it reaches the DAC ``d - 1`` ticks later).

    **Rejection.** A frame with a wrong CRC (or length) is counted in ``crc_errors``; a
    duplicate or older alive counter in ``stale`` (:class:`rcrid.hil.e2e.AliveChecker`).
    Rejected frames are never applied.

    **Watchdog** (CANopen consumer-heartbeat idea). The target starts in ``run`` with 0 V.
    After ``wd_timeout`` consecutive ticks without an on-time set it goes ``safe``: all
    outputs 0 V at once (the FIFO is flushed to 0 V: the safe state does not wait for the
    pipeline), command forgotten, alive counters re-synchronized. It returns to ``run`` only
    after ``wd_recover`` consecutive on-time sets; the last of them is decided at once (and
    enters the FIFO). A missing set during recovery restarts the count.

    **DAC saturation.** ``sat_counts[i]`` counts ticks in which the DAC output of channel
    ``i`` (after the FIFO) is at or beyond its limit (the frame full scale equals the +-10 V
    DAC range, so a command beyond it arrives clamped at the rail; values beyond +-10 V are
    counted where they are clamped, in the controller node).
    """

    def __init__(self, plant, codec: HILCodec, bus: can.BusABC, n_ticks: int, *,
                 u_min=-10.0, u_max=10.0, quant: float = 0.0, d_in=None, w=None,
                 wd_timeout: int = 10, wd_recover: int = 5, hb_period: int = 100,
                 record: bool = True, realtime: bool = False, delay_samples: int = 1) -> None:
        if plant.n_u != codec.n_act or plant.n_y != codec.n_sen:
            raise InputError(f"plant is {plant.n_y}x{plant.n_u} but the DBC has "
                             f"{codec.n_sen} sensors and {codec.n_act} actuators")
        self.plant, self.codec, self.bus = plant, codec, bus
        self.n_ticks = int(n_ticks)
        self.inp = ActuatorInput(codec, u_min, u_max, wd_timeout, wd_recover, delay_samples)
        self.quant = float(quant)
        self.d_in = None if d_in is None else np.asarray(d_in, float)
        self.w = None if w is None else np.asarray(w, float)
        self._w = None if w is None else self.w.tolist()
        self.hb_period = max(1, int(hb_period))
        self.record = record
        self.realtime = realtime
        self.traffic: list[can.Message] = []
        ny, nu = codec.n_sen, codec.n_act
        self._ny, self._nu = ny, nu
        # per-tick log rows (appended in the loop, turned into arrays by the log_* properties)
        self._ly: list = []
        self._ls: list = []
        self._lv: list = []
        self._lst: list = []
        self._lnew: list = []
        self.ticks = 0
        self._sen = [(lay.frame_id, lay._encode, b, len(lay.names))
                     for lay, b in zip(codec.sensors, codec.sen_bases, strict=True)]
        self._fd = codec.is_fd
        self._sen_clamps = [0] * ny
        self.sent_at = [0.0] * 256
        self.latencies: list[float] = []
        self.hb_ctrl_seen = 0
        self.hb_ctrl_bad = 0
        self.hb_ctrl_last: tuple[int, int] | None = None
        self.unknown_frames = 0
        self.send_errors = 0
        self._hb_alive = 0
        self._st_alive = 0
        self._hb_alive_check = AliveChecker()
        self._db = codec.db
        self._status_msg = codec.db.get_message_by_frame_id(STATUS_ID)
        self._hb_msg = codec.db.get_message_by_frame_id(HB_TGT_ID)
        self._n_pages = 3 + (nu + 1) // 2

    # receive -----------------------------------------------------------------
    def on_message(self, msg: can.Message, now: float, stamp: float = 0.0) -> None:
        """Process one received frame (called by the runner, never concurrently with tick)."""
        if self.record:
            msg.timestamp = now
            msg.channel = None  # one log channel; bus channel names are not log channels
            self.traffic.append(msg)
        fid = msg.arbitration_id
        if fid in self.codec.act_ids:
            c = self.inp.feed(fid, msg.data, stamp)
            if c is not None and self.realtime:
                self.latencies.append(stamp - self.sent_at[c])
        elif fid == HB_CTRL_ID:
            if check_crc(msg.data, HB_CTRL_ID & 0xFF) and self._hb_alive_check.accept(
                    fid, msg.data[1]):
                self.hb_ctrl_seen += 1
                self.hb_ctrl_last = (msg.data[2], int.from_bytes(msg.data[3:7], "little"))
            else:
                self.hb_ctrl_bad += 1
        else:
            self.unknown_frames += 1

    # one tick ------------------------------------------------------------------
    def tick(self, k: int, now: float, wall: float = 0.0) -> None:
        """Run tick ``k``: decide/apply the DAC output, sample, send the sensor frames."""
        v = self.inp.decide(k)
        plant = self.plant
        y = plant.read()
        if self.d_in is not None:
            plant.write(np.asarray(v) + self.d_in[k])
        else:
            plant.write(v)
        # sensor path on Python floats (the same IEEE operations as numpy, bit for bit)
        sl = y.tolist()
        if self._w is not None:
            wk = self._w[k]
            sl = [a + b for a, b in zip(sl, wk, strict=True)]
        q = self.quant
        if q > 0:
            sl = [quantize(x, q) for x in sl]
        alive = k & 0xFF
        send = self.bus.send
        fd = self._fd
        rec = self.traffic if self.record else None
        if self.realtime:
            self.sent_at[alive] = wall
        for fid, enc, b, m in self._sen:
            buf = enc(alive, sl[b:b + m], self._sen_clamps, b)
            msg = can.Message(arbitration_id=fid, data=buf, is_extended_id=False, is_fd=fd,
                              timestamp=now, check=False)
            try:
                send(msg)
            except can.CanOperationError:
                self.send_errors += 1  # link down: the frame is lost, the target keeps ticking
            if rec is not None:
                rec.append(msg)
        self._ly.append(y)
        self._ls.append(sl)
        self._lv.append(v)
        self._lst.append(self.inp.state)
        self._lnew.append(self.inp.last_new)
        plant.advance()
        self.ticks = k + 1
        if k % self.hb_period == 0:
            self._send_hb_status(k, now)

    def _send_hb_status(self, k: int, now: float) -> None:
        inp = self.inp
        hb = bytearray(self._hb_msg.encode(
            {"HB_TGT_CRC": 0, "HB_TGT_ALIVE": self._hb_alive, "HB_TGT_STATE": inp.state,
             "HB_TGT_TICK": k & 0xFFFFFFFF}, scaling=False, strict=True))
        protect(hb, HB_TGT_ID & 0xFF)
        self._hb_alive = (self._hb_alive + 1) & 0xFF
        page = (k // self.hb_period) % self._n_pages
        sat = lambda x: min(int(x), 65535)  # noqa: E731
        vals = {"TGT_STATUS_CRC": 0, "TGT_STATUS_ALIVE": self._st_alive, "PAGE": page}
        if page == 0:
            vals.update(TICK=k & 0xFFFFFFFF, STATE=inp.state)
        elif page == 1:
            vals.update(CRC_ERRORS=sat(inp.crc_errors), STALE=sat(inp.stale),
                        WD_TRIPS=min(inp.wd_trips, 255))
        elif page == 2:
            vals.update(MISSED=sat(inp.missed), LATE=sat(inp.late),
                        INCOMPLETE=min(inp.incomplete, 255))
        else:
            for ch in (2 * (page - 3), 2 * (page - 3) + 1):
                if ch < inp.n:
                    vals[f"SAT_{ch}"] = sat(inp.sat_counts[ch])
        st = bytearray(self._status_msg.encode(vals, scaling=False, strict=True))
        protect(st, STATUS_ID & 0xFF)
        self._st_alive = (self._st_alive + 1) & 0xFF
        for fid, data in ((HB_TGT_ID, hb), (STATUS_ID, st)):
            msg = can.Message(arbitration_id=fid, data=data, is_extended_id=False,
                              timestamp=now, check=False)
            try:
                self.bus.send(msg)
            except can.CanOperationError:
                self.send_errors += 1
            if self.record:
                self.traffic.append(msg)

    # logs ----------------------------------------------------------------------
    @property
    def log_y(self) -> np.ndarray:
        """Plant output per tick (ticks, n_y)."""
        return np.asarray(self._ly, float).reshape(len(self._ly), self._ny)

    @property
    def log_s(self) -> np.ndarray:
        """Sensor value sent per tick, after disturbance, noise and ADC (ticks, n_y)."""
        return np.asarray(self._ls, float).reshape(len(self._ls), self._ny)

    @property
    def log_v(self) -> np.ndarray:
        """DAC output per tick (ticks, n_u)."""
        return np.asarray(self._lv, float).reshape(len(self._lv), self._nu)

    @property
    def log_state(self) -> np.ndarray:
        return np.asarray(self._lst, np.int8)

    @property
    def log_new(self) -> np.ndarray:
        """True where a new command was applied at this tick."""
        return np.asarray(self._lnew, bool)

    # summary -----------------------------------------------------------------
    def counters(self) -> dict:
        c = self.inp.counters()
        c.update(ticks=self.ticks, state={0: "init", 1: "run", 2: "safe"}[self.inp.state],
                 sensor_clamps=sum(self._sen_clamps),
                 sensor_clamp_counts=list(self._sen_clamps), hb_ctrl_seen=self.hb_ctrl_seen,
                 hb_ctrl_bad=self.hb_ctrl_bad, unknown_frames=self.unknown_frames,
                 send_errors=self.send_errors)
        return c


def latency_stats(lat_s) -> dict:
    """p50/p99/max (us) of a latency list in seconds."""
    a = np.asarray(lat_s, float) * 1e6
    if a.size == 0:
        return {"n": 0, "p50_us": math.nan, "p99_us": math.nan, "max_us": math.nan}
    return {"n": int(a.size), "p50_us": float(np.percentile(a, 50)),
            "p99_us": float(np.percentile(a, 99)), "max_us": float(a.max())}
