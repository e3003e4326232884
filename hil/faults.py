"""Fault injection on the link: a python-can bus that wraps another bus.

:class:`FaultyBus` applies faults (drop, duplicate, corrupt, stale, reorder, delay; chosen
per sent frame, deterministic for a given seed) to the frames *sent* through it and passes
received frames through unchanged. Every injected fault is recorded in
:attr:`FaultyBus.injected` (counts) and :attr:`FaultyBus.events`, so tests can compare what
was injected with what the receiver counted.
"""

from __future__ import annotations

import random
from collections.abc import Iterable

import can
from rcrid.hil.e2e import protect

__all__ = ["FAULT_KINDS", "FaultyBus"]

FAULT_KINDS = ("drop", "duplicate", "corrupt", "stale", "reorder", "delay")


class FaultyBus(can.BusABC):
    """Wrap ``inner`` and inject faults into sent frames.

    Parameters
    ----------
    inner : can.BusABC
    rates : dict kind -> probability, optional
        Independent per-frame probability of each fault (at most one fault per frame,
        tried in :data:`FAULT_KINDS` order).
    at : dict kind -> iterable of int, optional
        Explicit send indices (0-based, counting frames of ``ids``) that get the fault.
    ids : iterable of int, optional
        Only frames with these identifiers are affected (default: all).
    delay_frames : int
        Hold time of ``delay`` in frames.
    seed : int

    Notes
    -----
    Faults (chosen per sent frame, deterministic for a given seed):

    ``drop``       the frame is not forwarded;
    ``duplicate``  the frame is forwarded twice;
    ``corrupt``    one payload bit is flipped after the CRC was computed;
    ``stale``      the frame is re-sent with the previous alive counter of its identifier
                   (and a valid CRC), i.e. a sender that did not count;
    ``reorder``    the frame is held and forwarded right after the next frame;
    ``delay``      the frame is held and forwarded after ``delay_frames`` further frames.

    :attr:`events` holds (send index, kind, identifier, alive counter) per injected fault.
    """

    def __init__(self, inner: can.BusABC, rates: dict | None = None,
                 at: dict[str, Iterable[int]] | None = None, ids: Iterable[int] | None = None,
                 delay_frames: int = 3, seed: int = 0, **kwargs) -> None:
        self.inner = inner
        self.rates = {k: float(v) for k, v in (rates or {}).items()}
        self.at = {k: set(v) for k, v in (at or {}).items()}
        for k in list(self.rates) + list(self.at):
            if k not in FAULT_KINDS:
                raise ValueError(f"unknown fault {k!r}; choose from {FAULT_KINDS}")
        self.ids = None if ids is None else frozenset(ids)
        self.delay_frames = int(delay_frames)
        self.rng = random.Random(seed)
        self.n_sent = 0
        self.injected = dict.fromkeys(FAULT_KINDS, 0)
        self.events: list[tuple[int, str, int, int]] = []
        self._held: list[list] = []  # [remaining frames, message]
        self._last_alive: dict[int, int] = {}
        super().__init__(channel=getattr(inner, "channel_info", "faulty"), **kwargs)
        self.channel_info = f"faulty({getattr(inner, 'channel_info', '?')})"

    def _choose(self, idx: int) -> str | None:
        for kind in FAULT_KINDS:
            if idx in self.at.get(kind, ()):
                return kind
        for kind in FAULT_KINDS:
            p = self.rates.get(kind, 0.0)
            if p > 0 and self.rng.random() < p:
                return kind
        return None

    def _forward(self, msg: can.Message, timeout) -> None:
        self.inner.send(msg, timeout)

    def _release(self, timeout) -> None:
        due = []
        for h in self._held:
            h[0] -= 1
            if h[0] <= 0:
                due.append(h)
        for h in due:
            self._held.remove(h)
            self._forward(h[1], timeout)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.ids is not None and msg.arbitration_id not in self.ids:
            self._forward(msg, timeout)
            return
        idx = self.n_sent
        self.n_sent += 1
        fid = msg.arbitration_id
        alive = msg.data[1] if len(msg.data) > 1 else -1
        kind = self._choose(idx)
        new_hold = None
        if kind is not None:
            self.injected[kind] += 1
            self.events.append((idx, kind, fid, alive))
        if kind == "drop":
            pass
        elif kind == "duplicate":
            self._forward(msg, timeout)
            self._forward(msg, timeout)
        elif kind == "corrupt":
            data = bytearray(msg.data)
            data[-1] ^= 0x01
            self._forward(_copy(msg, data), timeout)
        elif kind == "stale":
            data = bytearray(msg.data)
            data[1] = self._last_alive.get(fid, (alive - 1) & 0xFF)
            protect(data, fid & 0xFF)
            self._forward(_copy(msg, data), timeout)
        elif kind in ("reorder", "delay"):
            hold = 1 if kind == "reorder" else self.delay_frames
            new_hold = [hold, msg]
        else:
            self._forward(msg, timeout)
        if kind != "stale" and alive >= 0:
            self._last_alive[fid] = alive
        if self._held:
            self._release(timeout)
        if new_hold is not None:
            self._held.append(new_hold)

    def _recv_internal(self, timeout: float | None):
        return self.inner.recv(timeout), False

    def shutdown(self) -> None:
        super().shutdown()
        self.inner.shutdown()


def _copy(msg: can.Message, data: bytearray) -> can.Message:
    return can.Message(arbitration_id=msg.arbitration_id, data=data,
                       is_extended_id=msg.is_extended_id, is_fd=msg.is_fd,
                       timestamp=msg.timestamp, check=False)
