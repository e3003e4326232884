"""Fast frame codec: a precompiled :mod:`struct` layout derived from the DBC.

cantools encodes a frame in about 5.6 us and decodes in 1.5 us, too slow for several frames
per tick at 10 kHz. :class:`FrameLayout` checks that a loaded cantools message follows the
HIL conventions and compiles one ``struct.Struct`` and a small encode/decode function for it,
so the codec follows the DBC (tested against cantools with hypothesis); clamping and
quantization are in its Notes.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence

import cantools
from rcrid.hil.dbc import ACT_BASE, SEN_BASE
from rcrid.hil.e2e import CRC8H2F_TABLE, data_id_of

from rcrid.errors import HILError

__all__ = ["FrameLayout", "HILCodec"]

_PIECES = {8: ("b", "B"), 16: ("h", "H"), 32: ("i", "I")}


class FrameLayout:
    """Compiled codec of one DBC frame with an E2E header.

    Attributes
    ----------
    frame_id, name, length, is_fd, data_id
        From the DBC (``data_id`` is the low byte of the identifier).
    names : tuple of str
        Value signals (without CRC/ALIVE), in start-bit order.
    scales, offsets : tuple of float
        DBC conversion of each value signal.
    raw_min, raw_max : tuple of int
        Raw limits after clamping (from the DBC minimum/maximum, never wider
        than the integer type).
    starts, bits, signed : tuple
        First byte, width in bits and signedness of each value signal (the compiled
        nodes' frame tables, :mod:`rcrid.hil.compiled`, are generated from these).
    struct : struct.Struct
        The compiled byte layout.
    source : str
        Generated Python source of the encoder/decoder (for inspection).

    Notes
    -----
    The conventions checked: little-endian, byte-aligned signals of 8/16/24/32 bits, E2E header
    in bytes 0 and 1, no multiplexing. Nothing about the layout is written by hand.

    Encoding clamps explicitly: a value outside the signal's DBC ``[minimum, maximum]`` is
    clamped to it and counted per channel (the codec never relies on cantools' ``strict``
    check or on integer wrapping). Non-finite values are encoded as 0 and counted as clamped
    as well. Quantization is ``raw = round((value - offset) / scale)`` (round half to even),
    ``value = raw * scale + offset`` on decode.
    """

    def __init__(self, message: cantools.database.can.Message) -> None:
        if message.is_multiplexed():
            raise HILError(f"frame {message.name}: multiplexed frames have no fast layout")
        self.frame_id = message.frame_id
        self.name = message.name
        self.length = message.length
        self.is_fd = bool(message.is_fd)
        self.data_id = data_id_of(message.frame_id)
        sigs = sorted(message.signals, key=lambda s: s.start)
        if (len(sigs) < 2 or sigs[0].name != f"{self.name}_CRC"
                or sigs[1].name != f"{self.name}_ALIVE"):
            raise HILError(f"frame {self.name}: bytes 0 and 1 must be {self.name}_CRC/_ALIVE")
        fmt = "<BB"
        pos = 16
        names, scales, offsets, rmin, rmax, kinds = [], [], [], [], [], []
        starts, signed = [], []
        for s in sigs[2:]:
            if s.byte_order != "little_endian" or s.start % 8 or s.length not in (8, 16, 24, 32):
                raise HILError(
                    f"frame {self.name}: signal {s.name} is not a byte-aligned little-endian "
                    f"8/16/24/32-bit signal (start {s.start}, length {s.length})")
            if s.start < pos:
                raise HILError(f"frame {self.name}: signal {s.name} overlaps the previous one")
            fmt += "x" * ((s.start - pos) // 8)
            if s.length == 24:
                fmt += "H" + ("b" if s.is_signed else "B")
            else:
                fmt += _PIECES[s.length][0 if s.is_signed else 1]
            pos = s.start + s.length
            lo_int = -(2 ** (s.length - 1)) if s.is_signed else 0
            hi_int = 2 ** (s.length - 1) - 1 if s.is_signed else 2 ** s.length - 1
            scale = float(s.scale)
            offset = float(s.offset)
            lo = lo_int if s.minimum is None else math.ceil((s.minimum - offset) / scale - 1e-9)
            hi = hi_int if s.maximum is None else math.floor((s.maximum - offset) / scale + 1e-9)
            names.append(s.name)
            scales.append(scale)
            offsets.append(offset)
            rmin.append(max(lo_int, lo))
            rmax.append(min(hi_int, hi))
            kinds.append(s.length)
            starts.append(s.start // 8)
            signed.append(bool(s.is_signed))
        if pos > 8 * self.length:
            raise HILError(f"frame {self.name}: signals exceed the frame length {self.length}")
        fmt += "x" * (self.length - pos // 8)
        self.struct = struct.Struct(fmt)
        if self.struct.size != self.length:  # pragma: no cover - guarded above
            raise HILError(f"frame {self.name}: layout size {self.struct.size} != {self.length}")
        self.names = tuple(names)
        self.scales = tuple(scales)
        self.offsets = tuple(offsets)
        self.raw_min = tuple(rmin)
        self.raw_max = tuple(rmax)
        self._kinds = tuple(kinds)
        self.bits = tuple(kinds)
        self.starts = tuple(starts)
        self.signed = tuple(signed)
        self.source = self._generate()
        ns: dict = {"_pack": self.struct.pack, "_unpack": self.struct.unpack,
                    "_T": CRC8H2F_TABLE, "_slow": self._slow_raws}
        exec(compile(self.source, f"<layout {self.name}>", "exec"), ns)  # noqa: S102
        self._encode = ns["encode"]
        self._decode = ns["decode"]

    # -- code generation -------------------------------------------------
    def _generate(self) -> str:
        n = len(self.names)
        enc = ["def encode(alive, v, cc, base):", "    try:"]
        for j in range(n):
            off = self.offsets[j]
            expr = f"(v[{j}] - {off!r})" if off else f"v[{j}]"
            enc.append(f"        r{j} = round({expr} / {self.scales[j]!r})")
        enc += ["    except (ValueError, OverflowError, TypeError):",
                "        r = _slow(v, cc, base)"]
        targets = ", ".join(f"r{j}" for j in range(n))
        enc.append(f"        {targets}, = r" if n == 1 else f"        {targets} = r")
        enc.append("    else:")
        for j in range(n):
            enc += [f"        if r{j} > {self.raw_max[j]}:",
                    f"            r{j} = {self.raw_max[j]}",
                    f"            cc[base + {j}] += 1",
                    f"        elif r{j} < {self.raw_min[j]}:",
                    f"            r{j} = {self.raw_min[j]}",
                    f"            cc[base + {j}] += 1"]
        args = []
        for j in range(n):
            if self._kinds[j] == 24:
                args += [f"r{j} & 0xFFFF", f"r{j} >> 16"]
            else:
                args.append(f"r{j}")
        enc.append(f"    buf = bytearray(_pack(0, alive & 0xFF, {', '.join(args)}))")
        enc += ["    c = 0xFF",
                "    for b in memoryview(buf)[1:]:",
                "        c = _T[c ^ b]",
                f"    buf[0] = _T[c ^ {self.data_id}] ^ 0xFF",
                "    return buf"]
        dec = ["def decode(data):",
               f"    if len(data) != {self.length}:",
               "        return None",
               "    c = 0xFF",
               "    for b in memoryview(data)[1:]:",
               "        c = _T[c ^ b]",
               f"    if (_T[c ^ {self.data_id}] ^ 0xFF) != data[0]:",
               "        return None",
               "    t = _unpack(data)"]
        vals = []
        k = 2
        for j in range(n):
            if self._kinds[j] == 24:
                raw = f"(t[{k}] | (t[{k + 1}] << 16))"
                k += 2
            else:
                raw = f"t[{k}]"
                k += 1
            off = self.offsets[j]
            vals.append(f"{raw} * {self.scales[j]!r}" + (f" + {off!r}" if off else ""))
        dec.append(f"    return t[1], [{', '.join(vals)}]")
        return "\n".join(enc) + "\n\n" + "\n".join(dec) + "\n"

    def _slow_raws(self, v: Sequence[float], cc: list[int], base: int) -> list[int]:
        out = []
        for j in range(len(self.names)):
            x = float(v[j])
            if math.isnan(x):
                r = 0
                cc[base + j] += 1
            elif math.isinf(x):
                r = self.raw_max[j] if x > 0 else self.raw_min[j]
                cc[base + j] += 1
            else:
                r = round((x - self.offsets[j]) / self.scales[j])
                if r > self.raw_max[j] or r < self.raw_min[j]:
                    r = min(max(r, self.raw_min[j]), self.raw_max[j])
                    cc[base + j] += 1
            out.append(r)
        return out

    # -- public API --------------------------------------------------------
    def encode(self, alive: int, values: Sequence[float], clamp_counts: list[int] | None = None,
               base: int = 0) -> bytearray:
        """Encode physical ``values`` with ``alive`` and a CRC.

        Parameters
        ----------
        alive : int
            Alive counter (taken modulo 256).
        values : sequence of float, length ``len(self.names)``
        clamp_counts : list of int, optional
            ``clamp_counts[base + j]`` is incremented when value ``j`` was clamped.
        """
        if clamp_counts is None:
            clamp_counts = [0] * (base + len(self.names))
        return self._encode(alive, values, clamp_counts, base)

    def decode(self, data: bytes | bytearray) -> tuple[int, list[float]] | None:
        """``(alive, values)``, or None if the length or the CRC is wrong."""
        return self._decode(data)

    def quantize(self, j: int, value: float) -> float:
        """Physical value after encode/decode of signal ``j`` (clamped, rounded)."""
        r = self._slow_raws([value if k == j else 0.0 for k in range(len(self.names))],
                            [0] * len(self.names), 0)[j]
        return r * self.scales[j] + self.offsets[j]


class HILCodec:
    """All fast layouts of a HIL database, with the channel-to-frame mapping.

    Parameters
    ----------
    db : cantools Database
        Loaded with :func:`rcrid.hil.dbc.load_dbc`.

    Attributes
    ----------
    actuators, sensors : list of FrameLayout
        In identifier order; channel ``i`` of the actuator vector is signal
        ``i - offset`` of its frame, frames filled in order.
    n_act, n_sen : int
        Number of channels.
    by_id : dict[int, FrameLayout]
    """

    def __init__(self, db: cantools.database.can.Database) -> None:
        self.db = db
        msgs = sorted(db.messages, key=lambda m: m.frame_id)
        self.actuators = [FrameLayout(m) for m in msgs if ACT_BASE <= m.frame_id < SEN_BASE]
        self.sensors = [FrameLayout(m) for m in msgs if SEN_BASE <= m.frame_id < 0x700]
        if not self.actuators or not self.sensors:
            raise HILError("HIL DBC has no actuator (ACT_*) or sensor (SEN_*) frames")
        self.by_id = {lay.frame_id: lay for lay in self.actuators + self.sensors}
        self.act_bases = _bases(self.actuators)
        self.sen_bases = _bases(self.sensors)
        self.n_act = sum(len(lay.names) for lay in self.actuators)
        self.n_sen = sum(len(lay.names) for lay in self.sensors)
        self.act_ids = frozenset(lay.frame_id for lay in self.actuators)
        self.sen_ids = frozenset(lay.frame_id for lay in self.sensors)
        self.is_fd = self.actuators[0].is_fd

    def encode_group(self, layouts: list[FrameLayout], bases: list[int], alive: int,
                     values: Sequence[float], clamp_counts: list[int]) -> list[bytearray]:
        """Encode a full channel vector into its frames (one payload per layout)."""
        out = []
        for lay, b in zip(layouts, bases, strict=True):
            out.append(lay._encode(alive, values[b:b + len(lay.names)], clamp_counts, b))
        return out


def _bases(layouts: list[FrameLayout]) -> list[int]:
    bases, b = [], 0
    for lay in layouts:
        bases.append(b)
        b += len(lay.names)
    return bases
