"""Generate the DBC that defines every HIL frame, per study, from its signal list.

The generated DBC file is the single source of truth for the frame layout: it is written to
disk, loaded back with :mod:`cantools`, and both the fast struct codec
(:mod:`rcrid.hil.layout`) and the log replay decode from the loaded database.
:func:`build_dbc` writes it (frames, variants and status pages in its Notes and in
``hil/README.md``); :func:`choose_sensor_frames` and :func:`choose_actuator_frames` size
the values for a study's scenario.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import cantools

from rcrid.errors import HILError, InputError

__all__ = [
    "ACT_BASE",
    "HB_CTRL_ID",
    "HB_TGT_ID",
    "SEN_BASE",
    "STATUS_ID",
    "STATE_NAMES",
    "HILSignals",
    "SignalSpec",
    "SENSOR_MARGIN",
    "DEFAULT_SENSOR_RESOLUTION_M",
    "build_dbc",
    "ACTUATOR_STEPS",
    "MIN_COMMAND_LSB",
    "choose_actuator_frames",
    "choose_sensor_frames",
    "load_dbc",
    "write_dbc",
]

ACT_BASE = 0x110
SEN_BASE = 0x150
HB_TGT_ID = 0x701
HB_CTRL_ID = 0x702
STATUS_ID = 0x708
MAX_FRAMES_PER_GROUP = 0x40

#: node states carried in the heartbeat frames
STATE_NAMES = {0: "init", 1: "run", 2: "safe"}

_VARIANTS = {
    # variant: (frame bytes, int16 actuators per frame, sensor bits, sensors per frame,
    # sensor LSB); wider actuators: (frame bytes - 2) // (bits / 8) per frame
    "classic": (8, 3, 24, 2, 1e-9),
    "fd": (64, 31, 32, 15, 1e-10),
}

#: actuator value widths, narrowest first
ACTUATOR_BITS = (16, 24, 32)
#: steps of the actuator LSB the scenario's command peak must span (LSB <= peak / 1000):
#: the frame then alters the command by at most 0.05 % of its peak, so the rehearsal
#: reproduces the co-simulation (which has no DAC quantization) closely
ACTUATOR_STEPS = 1000
#: a command peak below this many LSB of the widest (int32) value is refused: the frames
#: would carry it as zero or a few steps, and the rehearsal would verify nothing
MIN_COMMAND_LSB = 10

_NAME_RE = re.compile(r"[^A-Za-z0-9_]")

#: factor between the scenario's sensor peak and the range the sensor frames must carry:
#: room for what the frame-free reference does not see (plant FMU vs exact ZOH, the DAC and
#: frame quantization, held commands after lost frames) before a value is clipped
SENSOR_MARGIN = 2.0
#: sensor LSB when the study has no ADC quantization (``cosim.quantization_m = 0``): the
#: 1 nm encoder resolution of the benchmark cases
DEFAULT_SENSOR_RESOLUTION_M = 1e-9


def choose_sensor_frames(peak_m: float, resolution_m: float, *, fd: bool = False,
                         margin: float = SENSOR_MARGIN) -> dict:
    """Sensor frame variant, LSB and range that carry a scenario at its resolution.

    Parameters
    ----------
    peak_m : float
        Largest sensor magnitude the scenario produces (m), e.g. from the frame-free
        reference loop.
    resolution_m : float
        Needed resolution (m per LSB): the ADC step, so quantized values encode exactly.
    fd : bool
        CAN FD was asked for; otherwise classic is used when it carries ``margin * peak_m``
        and CAN FD when it does not.
    margin : float
        Required range over the peak (>= 1).

    Returns
    -------
    dict
        ``variant`` ("classic"/"fd"), ``sensor_bits``, ``sensor_lsb_m``, ``sensor_range_m``
        (largest value a frame carries), ``scenario_peak_m``, ``margin``, ``needed_range_m``,
        ``reason`` and ``description`` (one line, for the summary and the report).

    Raises
    ------
    InputError
        Not even a 32-bit CAN FD sensor value carries the needed range at the resolution.

    Notes
    -----
    The LSB is never coarsened to gain range: a coarser LSB than the ADC step would alter
    every measurement (and the rehearsal would no longer reproduce the co-simulation).
    Width and LSB go into the generated DBC, which stays the only description of the layout.
    """
    peak, res = float(peak_m), float(resolution_m)
    if not (math.isfinite(peak) and peak >= 0):
        raise InputError(f"the scenario's sensor peak must be finite, got {peak_m} m (the "
                         "closed loop of the scenario diverges; check the controller)")
    if not (math.isfinite(res) and res > 0):
        raise InputError(f"sensor resolution must be > 0 m, got {resolution_m}")
    if not margin >= 1:
        raise InputError(f"sensor range margin must be >= 1, got {margin}")
    needed = margin * peak

    def rng(variant):
        bits = _VARIANTS[variant][2]
        return bits, (2 ** (bits - 1) - 1) * res

    cb, crng = rng("classic")
    fb, frng = rng("fd")
    if fd:
        variant, reason = "fd", "CAN FD requested (hil.can_fd / --fd)"
    elif needed <= crng:
        variant, reason = "classic", "classic CAN carries the scenario at its resolution"
    else:
        variant = "fd"
        reason = (f"classic CAN (int{cb}) carries only +-{crng * 1e3:.4g} mm at "
                  f"{res * 1e9:.4g} nm/LSB; the scenario needs +-{needed * 1e3:.4g} mm")
    bits, top = (cb, crng) if variant == "classic" else (fb, frng)
    if needed > top:
        raise InputError(
            f"the scenario's sensor peak {peak * 1e3:.4g} mm (x{margin:g} margin: "
            f"+-{needed * 1e3:.4g} mm) does not fit a {bits}-bit sensor value at "
            f"{res * 1e9:.4g} nm/LSB (+-{top * 1e3:.4g} mm, CAN FD); shorten the move or the "
            f"disturbances in [cosim], or coarsen cosim.quantization_m")
    name = "CAN FD" if variant == "fd" else "classic CAN"
    desc = (f"{name}, int{bits} at {res * 1e9:.4g} nm/LSB, range +-{top * 1e3:.4g} mm "
            f"(scenario peak {peak * 1e3:.4g} mm x {margin:g} margin)")
    return {"variant": variant, "sensor_bits": bits, "sensor_lsb_m": res,
            "sensor_range_m": top, "scenario_peak_m": peak, "margin": float(margin),
            "needed_range_m": needed, "reason": reason, "description": desc}


def choose_actuator_frames(peak_v: float, limit_v: float, *,
                           steps: int = ACTUATOR_STEPS) -> dict:
    """Actuator value width for a scenario's commands: the range is the DAC range.

    Parameters
    ----------
    peak_v : float
        Largest command magnitude of the scenario (V, clipped to ``limit_v``), e.g. from
        the frame-free co-simulation reference.
    limit_v : float
        Full scale of the actuator values: the DAC range ±``limit_v`` (V).
    steps : int
        The LSB must be at most ``peak_v / steps``.

    Returns
    -------
    dict
        ``actuator_bits``, ``actuator_lsb_v`` (``limit_v / (2^(bits-1) - 1)``),
        ``actuator_range_v``, ``command_peak_v``, ``command_steps`` (peak in LSB),
        ``actuator_reason`` and ``actuator_description`` (one line).

    Raises
    ------
    InputError
        Not finite, or the peak is below :data:`MIN_COMMAND_LSB` LSB of an int32 value.

    Notes
    -----
    The range is never reduced to gain resolution: the frames must carry every command the
    DAC can output. The narrowest width whose LSB is ``<= peak_v / steps`` is chosen; if
    even int32 is coarser, int32 is used as long as the peak spans at least
    :data:`MIN_COMMAND_LSB` LSB, and the reason says so. A scenario without any command
    (peak 0) keeps int16.
    """
    peak, lim = float(peak_v), float(limit_v)
    if not (math.isfinite(lim) and lim > 0):
        raise InputError(f"actuator limit must be > 0 V, got {limit_v}")
    if not (math.isfinite(peak) and peak >= 0):
        raise InputError(f"the scenario's command peak must be finite, got {peak_v} V (the "
                         "closed loop of the scenario diverges; check the controller)")
    peak = min(peak, lim)

    def lsb(b):
        return lim / (2 ** (b - 1) - 1)

    if peak == 0:
        bits = ACTUATOR_BITS[0]
        reason = "no command in the scenario: int16"
    else:
        fit = [b for b in ACTUATOR_BITS if lsb(b) <= peak / steps]
        bits = fit[0] if fit else ACTUATOR_BITS[-1]
        n = peak / lsb(bits)
        if n < MIN_COMMAND_LSB:
            raise InputError(
                f"the scenario's command peak {peak:.4g} V is {n:.3g} LSB of an int32 "
                f"actuator value (+-{lim:g} V, {lsb(bits):.3g} V/LSB), below "
                f"{MIN_COMMAND_LSB} LSB: the rehearsal verifies nothing; enlarge the move "
                f"or the disturbances in [cosim]")
        if bits == ACTUATOR_BITS[0]:
            reason = f"int16 resolves the command peak into {n:.3g} steps"
        elif fit:
            reason = (f"int16 resolves the command peak {peak:.4g} V into only "
                      f"{peak / lsb(16):.3g} steps (< {steps})")
        else:
            reason = (f"even int32 resolves the command peak {peak:.4g} V into only "
                      f"{n:.3g} steps (< {steps})")
    n = peak / lsb(bits)
    desc = (f"int{bits} at {lsb(bits):.3g} V/LSB, range +-{lim:g} V (scenario command peak "
            f"{peak:.4g} V = {n:.4g} LSB)")
    return {"actuator_bits": bits, "actuator_lsb_v": lsb(bits), "actuator_range_v": lim,
            "command_peak_v": peak, "command_steps": n, "actuator_reason": reason,
            "actuator_description": desc}


def _sanitize(name: str) -> str:
    s = _NAME_RE.sub("_", name.strip())
    if not s or s[0].isdigit():
        s = "s_" + s
    return s[:30]


@dataclass(frozen=True)
class SignalSpec:
    """One sensor or actuator channel.

    Parameters
    ----------
    name : str
        Channel name (sanitized to a DBC identifier, at most 30 characters).
    unit : str
        Physical unit, e.g. ``"V"`` or ``"m"``.
    limit : float or None
        Actuators: the value (V) that maps to the integer full scale (±limit).
        Sensors: unused.
    bits : int or None
        Actuators: value width, 16, 24 or 32 (None: 16); every actuator of a signal list
        has the same width. Sensors: unused.
    resolution : float or None
        Sensors: metres per LSB (None: variant default, 1 nm classic / 0.1 nm FD).
    """

    name: str
    unit: str = ""
    limit: float | None = None
    resolution: float | None = None
    bits: int | None = None


@dataclass
class HILSignals:
    """Signal list of a study: sensor channels (plant outputs) and actuators (inputs)."""

    sensors: list[SignalSpec]
    actuators: list[SignalSpec]
    variant: str = "classic"
    study: str = "study"
    extra: dict = field(default_factory=dict)

    @classmethod
    def default(cls, n_sensors: int, n_actuators: int, variant: str = "classic",
                study: str = "study", u_limit: float = 10.0) -> HILSignals:
        """Channels ``y0..`` (m) and ``u0..`` (V, ±``u_limit``)."""
        return cls(
            sensors=[SignalSpec(f"y{i}", "m") for i in range(n_sensors)],
            actuators=[SignalSpec(f"u{i}", "V", limit=u_limit) for i in range(n_actuators)],
            variant=variant,
            study=study,
        )


def _fmt(x: float) -> str:
    return repr(float(x))


def _sg(name: str, start: int, length: int, signed: bool, scale: float, offset: float,
        lo: float, hi: float, unit: str, receiver: str, mux: str = "") -> str:
    sign = "-" if signed else "+"
    muxs = f" {mux}" if mux else ""
    return (f' SG_ {name}{muxs} : {start}|{length}@1{sign} ({_fmt(scale)},{_fmt(offset)}) '
            f'[{_fmt(lo)}|{_fmt(hi)}] "{unit}" {receiver}')


def build_dbc(signals: HILSignals) -> str:
    """Render the DBC text for ``signals`` (layout in the Notes).

    Raises
    ------
    InputError
        Unknown variant, no channels, duplicate names, non-positive limits/resolutions.

    Notes
    -----
    Frames (all standard 11-bit identifiers, all little-endian, byte aligned). Every frame
    starts with ``<MSG>_CRC`` (bits 0..7) and ``<MSG>_ALIVE`` (bits 8..15), see
    :mod:`rcrid.hil.e2e`.

    ========== ============ ======================================================
    frame      identifier   payload after the E2E header
    ========== ============ ======================================================
    ACT_i      0x110 + i    actuator commands, int16/24/32, controller -> target
    SEN_i      0x150 + i    sensor values, target -> controller
    HB_TGT     0x701        target state (init/run/safe) + uint32 tick counter
    HB_CTRL    0x702        controller-node state + uint32 count of sensor sets
    TGT_STATUS 0x708        multiplexed by PAGE: counters (see below)
    ========== ============ ======================================================

    Variants. ``classic`` (8-byte frames): actuators 3 per frame, int16, scale
    ``limit/32767`` V (+-10 V -> +-32767; raw -32768 is never sent, the range is kept
    symmetric), resolution 0.305 mV; int24: 2 per frame, ``limit/(2^23-1)`` (1.19 uV); int32:
    1 per frame, ``limit/(2^31-1)`` (4.66 nV); sensors 2 per frame, signed 24 bit, default
    1 nm/LSB, range +-8.388607 mm. ``fd`` (64-byte CAN FD frames): actuators 31 (int16), 20
    (int24) or 15 (int32) per frame, scales as above; sensors 15 per frame, int32, default
    0.1 nm/LSB, range +-214.7 mm.

    These defaults are those of a bare :class:`SignalSpec`; the rehearsal of a study sizes the
    sensor values for its scenario (:func:`choose_sensor_frames`: the LSB is the ADC step,
    classic when 24 bits carry twice the scenario's sensor peak, else CAN FD) and the actuator
    values for its commands (:func:`choose_actuator_frames`: the range is always the DAC range
    +-limit, the width the narrowest of int16/24/32 that resolves the scenario's command peak
    into :data:`ACTUATOR_STEPS` steps).

    Heartbeat and status frames are 8 bytes in both variants. TGT_STATUS pages: 0: TICK
    (uint32), STATE; 1: CRC_ERRORS, STALE (uint16), WD_TRIPS (uint8); 2: MISSED, LATE
    (uint16), INCOMPLETE (uint8); 3+j: SAT_<2j>, SAT_<2j+1> (uint16 DAC saturation counts of
    actuator channels 2j, 2j+1). Counters in the status frame saturate at their maximum (they
    are a monitor; the exact counts are in the run log).

    The data ID used by the CRC is the low byte of the identifier; the allocation above keeps
    it unique (checked here).
    """
    if signals.variant not in _VARIANTS:
        raise InputError(f"unknown frame variant {signals.variant!r}; use 'classic' or 'fd'")
    if not signals.sensors or not signals.actuators:
        raise InputError("HIL needs at least one sensor and one actuator channel")
    nbytes, act_per, sen_bits, sen_per, sen_lsb = _VARIANTS[signals.variant]
    fd = signals.variant == "fd"

    names = [_sanitize("y_" + s.name) for s in signals.sensors]
    names += [_sanitize("u_" + s.name) for s in signals.actuators]
    if len(set(names)) != len(names):
        raise InputError(f"channel names are not unique after sanitizing: {names}")

    lines = [
        'VERSION "rcrid-hil-1"',
        "",
        "NS_ :",
        "",
        "BS_:",
        "",
        "BU_: TARGET CONTROLLER",
        "",
    ]
    comments: list[str] = [
        f'CM_ "rcrid HIL frame layout for study {signals.study}, variant {signals.variant}. '
        f'Byte 0 CRC-8H2F (AUTOSAR E2E P2 polynomial) over bytes 1..n-1 plus data ID = low '
        f'byte of the identifier; byte 1 alive counter.";'
    ]
    fd_ids: list[int] = []

    def header(msg: str, receiver: str) -> list[str]:
        return [_sg(f"{msg}_CRC", 0, 8, False, 1, 0, 0, 255, "", receiver),
                _sg(f"{msg}_ALIVE", 8, 8, False, 1, 0, 0, 255, "", receiver)]

    # actuator frames
    acts = signals.actuators
    widths = {16 if a.bits is None else int(a.bits) for a in acts}
    if len(widths) != 1 or not widths <= set(ACTUATOR_BITS):
        raise InputError(f"actuator value width must be one of {ACTUATOR_BITS} bits, the same "
                         f"for every actuator; got {sorted(widths)}")
    abits = widths.pop()
    if abits != 16:
        act_per = (nbytes - 2) // (abits // 8)
    a_top = 2 ** (abits - 1) - 1
    n_act_frames = -(-len(acts) // act_per)
    for f in range(n_act_frames):
        fid = ACT_BASE + f
        msg = f"ACT_{f}"
        lines.append(f"BO_ {fid} {msg}: {nbytes} CONTROLLER")
        lines += header(msg, "TARGET")
        for j, spec in enumerate(acts[f * act_per:(f + 1) * act_per]):
            limit = 10.0 if spec.limit is None else float(spec.limit)
            if not limit > 0:
                raise InputError(f"actuator {spec.name!r}: limit must be > 0, got {limit}")
            name = _sanitize("u_" + spec.name)
            scale = limit / a_top
            lines.append(_sg(name, 16 + abits * j, abits, True, scale, 0.0, -limit, limit,
                             spec.unit or "V", "TARGET"))
            comments.append(f'CM_ SG_ {fid} {name} "actuator {spec.name}: int{abits}, '
                            f'{scale:.6g} {spec.unit or "V"}/LSB, range +-{limit:g}";')
        lines.append("")
        if fd:
            fd_ids.append(fid)
    # sensor frames
    sens = signals.sensors
    n_sen_frames = -(-len(sens) // sen_per)
    raw_max = 2 ** (sen_bits - 1) - 1
    for f in range(n_sen_frames):
        fid = SEN_BASE + f
        msg = f"SEN_{f}"
        lines.append(f"BO_ {fid} {msg}: {nbytes} TARGET")
        lines += header(msg, "CONTROLLER")
        for j, spec in enumerate(sens[f * sen_per:(f + 1) * sen_per]):
            lsb = sen_lsb if spec.resolution is None else float(spec.resolution)
            if not lsb > 0:
                raise InputError(f"sensor {spec.name!r}: resolution must be > 0, got {lsb}")
            name = _sanitize("y_" + spec.name)
            rng = raw_max * lsb
            lines.append(_sg(name, 16 + sen_bits * j, sen_bits, True, lsb, 0.0, -rng, rng,
                             spec.unit or "m", "CONTROLLER"))
            comments.append(f'CM_ SG_ {fid} {name} "sensor {spec.name}: int{sen_bits}, '
                            f'{lsb:.6g} {spec.unit or "m"}/LSB, range +-{rng:.6g}";')
        lines.append("")
        if fd:
            fd_ids.append(fid)
    if n_act_frames > MAX_FRAMES_PER_GROUP or n_sen_frames > MAX_FRAMES_PER_GROUP:
        raise InputError("too many channels for the identifier allocation (64 frames per group)")

    # heartbeats
    for fid, msg, sender, recv in ((HB_TGT_ID, "HB_TGT", "TARGET", "CONTROLLER"),
                                   (HB_CTRL_ID, "HB_CTRL", "CONTROLLER", "TARGET")):
        lines.append(f"BO_ {fid} {msg}: 8 {sender}")
        lines += header(msg, recv)
        lines.append(_sg(f"{msg}_STATE", 16, 8, False, 1, 0, 0, 255, "", recv))
        lines.append(_sg(f"{msg}_TICK", 24, 32, False, 1, 0, 0, 4294967295, "", recv))
        lines.append("")
    # status, multiplexed
    n_sat_pages = -(-len(acts) // 2)
    lines.append(f"BO_ {STATUS_ID} TGT_STATUS: 8 TARGET")
    lines += header("TGT_STATUS", "CONTROLLER")
    lines.append(_sg("PAGE", 16, 8, False, 1, 0, 0, 255, "", "CONTROLLER", "M"))
    lines.append(_sg("TICK", 24, 32, False, 1, 0, 0, 4294967295, "", "CONTROLLER", "m0"))
    lines.append(_sg("STATE", 56, 8, False, 1, 0, 0, 255, "", "CONTROLLER", "m0"))
    lines.append(_sg("CRC_ERRORS", 24, 16, False, 1, 0, 0, 65535, "", "CONTROLLER", "m1"))
    lines.append(_sg("STALE", 40, 16, False, 1, 0, 0, 65535, "", "CONTROLLER", "m1"))
    lines.append(_sg("WD_TRIPS", 56, 8, False, 1, 0, 0, 255, "", "CONTROLLER", "m1"))
    lines.append(_sg("MISSED", 24, 16, False, 1, 0, 0, 65535, "", "CONTROLLER", "m2"))
    lines.append(_sg("LATE", 40, 16, False, 1, 0, 0, 65535, "", "CONTROLLER", "m2"))
    lines.append(_sg("INCOMPLETE", 56, 8, False, 1, 0, 0, 255, "", "CONTROLLER", "m2"))
    for p in range(n_sat_pages):
        for j in range(2):
            ch = 2 * p + j
            if ch < len(acts):
                lines.append(_sg(f"SAT_{ch}", 24 + 16 * j, 16, False, 1, 0, 0, 65535, "",
                                 "CONTROLLER", f"m{3 + p}"))
    lines.append("")

    ids = [ACT_BASE + f for f in range(n_act_frames)] + [SEN_BASE + f for f in range(n_sen_frames)]
    ids += [HB_TGT_ID, HB_CTRL_ID, STATUS_ID]
    low = [i & 0xFF for i in ids]
    if len(set(low)) != len(low):  # pragma: no cover - guarded by the allocation above
        raise HILError("CRC data IDs (low identifier bytes) are not unique")

    lines += comments
    if fd_ids:
        lines.append(
            'BA_DEF_ BO_ "VFrameFormat" ENUM "StandardCAN","ExtendedCAN","reserved","reserved",'
            '"reserved","reserved","reserved","reserved","reserved","reserved","reserved",'
            '"reserved","reserved","reserved","StandardCAN_FD","ExtendedCAN_FD";')
        lines.append('BA_DEF_DEF_ "VFrameFormat" "StandardCAN";')
        for fid in fd_ids:
            lines.append(f'BA_ "VFrameFormat" BO_ {fid} 14;')
    for fid, msg in ((HB_TGT_ID, "HB_TGT"), (HB_CTRL_ID, "HB_CTRL")):
        vals = " ".join(f'{k} "{v}"' for k, v in STATE_NAMES.items())
        lines.append(f"VAL_ {fid} {msg}_STATE {vals} ;")
    vals = " ".join(f'{k} "{v}"' for k, v in STATE_NAMES.items())
    lines.append(f"VAL_ {STATUS_ID} STATE {vals} ;")
    return "\n".join(lines) + "\n"


def write_dbc(signals: HILSignals, path: str | Path) -> Path:
    """Write the DBC for ``signals`` to ``path`` and return the path."""
    path = Path(path)
    path.write_text(build_dbc(signals), encoding="utf-8")
    return path


def load_dbc(path_or_text: str | Path) -> cantools.database.can.Database:
    """Load a HIL DBC (file path or DBC text) with cantools and check its conventions.

    Raises
    ------
    HILError
        The file cannot be parsed, or a frame breaks the HIL conventions
        (missing CRC/alive header).
    """
    try:
        if isinstance(path_or_text, Path) or (
            isinstance(path_or_text, str) and "\n" not in path_or_text
        ):
            db = cantools.database.load_file(str(path_or_text), database_format="dbc")
        else:
            db = cantools.database.load_string(path_or_text, database_format="dbc")
    except (OSError, cantools.database.UnsupportedDatabaseFormatError) as exc:
        raise HILError(f"cannot load HIL DBC {path_or_text!s:.80}: {exc}") from exc
    for msg in db.messages:
        names = {s.name: s for s in msg.signals}
        crc, alive = names.get(f"{msg.name}_CRC"), names.get(f"{msg.name}_ALIVE")
        if crc is None or alive is None or crc.start != 0 or alive.start != 8:
            raise HILError(f"frame {msg.name} has no E2E header (CRC at bit 0, ALIVE at bit 8)")
    return db
