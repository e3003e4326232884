"""End-to-end (E2E) protection of HIL frames: CRC and alive counter.

Every frame carries an 8-bit CRC in byte 0 and an 8-bit alive counter in byte 1. The CRC is
that of AUTOSAR E2E Profile 2 (CRC-8H2F, :func:`crc8h2f`); the alive counter is a full byte
and the freshness rule is :class:`AliveChecker`'s. The differences from Profile 2, on
purpose, are in the Notes of :func:`crc8h2f`.
"""

from __future__ import annotations

__all__ = [
    "CRC8H2F_TABLE",
    "AliveChecker",
    "check_crc",
    "crc8h2f",
    "data_id_of",
    "protect",
]


def _make_table(poly: int) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


#: CRC-8H2F lookup table (polynomial 0x2F, MSB first)
CRC8H2F_TABLE: tuple[int, ...] = _make_table(0x2F)


def crc8h2f(data: bytes | bytearray | memoryview, data_id: int) -> int:
    """CRC-8H2F over ``data`` followed by the byte ``data_id``.

    Parameters
    ----------
    data : bytes-like
        Bytes to protect (for a frame: bytes 1..n-1, i.e. without the CRC byte).
    data_id : int
        Data ID in 0..255, appended to ``data`` before the final XOR.

    Returns
    -------
    int
        CRC in 0..255.

    Notes
    -----
    CRC-8H2F: polynomial 0x2F, initial value 0xFF, final XOR 0xFF, no reflection, computed
    over bytes ``1 .. n-1`` of the frame followed by one data-ID byte. This is exactly what
    :func:`cantools.autosar.end_to_end.compute_profile2_crc` computes when given an integer
    data ID; this table-driven implementation is used in the hot path (about 10x faster) and
    is verified against the cantools helper in the tests.

    Differences from Profile 2, on purpose:

    * the alive counter is a full byte (Profile 2 uses a 4-bit nibble) so that the freshness
      window is 127 frames instead of 15;
    * the data ID is fixed per frame (the low byte of the CAN identifier, kept unique by
      :mod:`rcrid.hil.dbc`), not a table indexed by the counter.
    """
    table = CRC8H2F_TABLE
    crc = 0xFF
    for b in data:
        crc = table[crc ^ b]
    crc = table[crc ^ data_id]
    return crc ^ 0xFF


def data_id_of(frame_id: int) -> int:
    """Data ID of a frame: the low byte of its CAN identifier."""
    return frame_id & 0xFF


def protect(frame: bytearray, data_id: int) -> bytearray:
    """Write the CRC of ``frame[1:]`` (with ``data_id``) into ``frame[0]``, in place."""
    table = CRC8H2F_TABLE
    crc = 0xFF
    for b in memoryview(frame)[1:]:
        crc = table[crc ^ b]
    frame[0] = table[crc ^ data_id] ^ 0xFF
    return frame


def check_crc(frame: bytes | bytearray, data_id: int) -> bool:
    """True if byte 0 of ``frame`` is the CRC of the rest with ``data_id``."""
    if len(frame) < 2:
        return False
    table = CRC8H2F_TABLE
    crc = 0xFF
    for b in memoryview(frame)[1:]:
        crc = table[crc ^ b]
    return (table[crc ^ data_id] ^ 0xFF) == frame[0]


class AliveChecker:
    """Per-identifier alive-counter freshness check (rule in the Notes).

    Attributes
    ----------
    stale : int
        Frames rejected as duplicate or older than the last accepted one.
    gaps : int
        Counter values skipped between accepted frames (lost frames as seen by
        the counter; informational, frames are not rejected for it).

    Notes
    -----
    Freshness rule: a frame is *fresh* if its counter is 1..127 ahead of the last accepted
    counter of the same frame identifier (modulo 256). A delta of 0 is a duplicate, a delta of
    128..255 is an older frame; both are *stale* and rejected. After :meth:`resync`
    (start-up, or after a watchdog timeout) the next frame of each identifier is accepted
    as-is.
    """

    __slots__ = ("_last", "stale", "gaps")

    def __init__(self) -> None:
        self._last: dict[int, int] = {}
        self.stale = 0
        self.gaps = 0

    def resync(self) -> None:
        """Forget the last counters; the next frame of every identifier is accepted."""
        self._last.clear()

    def accept(self, frame_id: int, counter: int) -> bool:
        """Check and record ``counter`` for ``frame_id``; False (and counted) if stale."""
        last = self._last.get(frame_id)
        if last is not None:
            delta = (counter - last) & 0xFF
            if delta == 0 or delta >= 128:
                self.stale += 1
                return False
            self.gaps += delta - 1
        self._last[frame_id] = counter
        return True
