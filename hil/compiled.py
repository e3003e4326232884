"""Compiled HIL nodes: the target emulator and the controller node as one generated C program.

:func:`render_nodes` renders ``templates/hil/hil_node.c.j2`` with the frame layout tables
taken as data from the loaded DBC and the generated C controller core; :func:`build_nodes`
compiles it and :func:`run_compiled_lockstep` runs it and returns a
:class:`rcrid.hil.runner.HILResult`, bit-identical to the Python lock-step run (how, in its
Notes; operation and measurements in ``hil/README.md``).
"""

from __future__ import annotations

import hashlib
import os
import random
import shutil
import struct
import subprocess
import tempfile
import time
from importlib import resources
from pathlib import Path

import can
import numpy as np
from rcrid.codegen.cosimrunner import FMUInfo, fmu_info
from rcrid.hil.dbc import HB_CTRL_ID, HB_TGT_ID, STATUS_ID, HILSignals
from rcrid.hil.faults import FAULT_KINDS

from rcrid.errors import CodegenError, HILError, InputError

__all__ = ["PlantFMU", "build_nodes", "check_can_interface", "cpu_pair", "plant_fmu_info",
           "render_nodes", "spin_us",
           "run_compiled_lockstep", "run_compiled_udp_lockstep", "run_compiled_wallclock"]

CFLAGS = ["-std=c99", "-O2", "-ffp-contract=off", "-Wall", "-Wextra", "-Werror"]
_KIND_CODE = {k: i + 1 for i, k in enumerate(FAULT_KINDS)}
_TGT_KEYS = ("crc_errors", "stale", "gaps", "missed", "late", "incomplete", "wd_trips",
             "safe_ticks", "applied", "ticks", "state", "hb_ctrl_seen", "hb_ctrl_bad",
             "unknown_frames", "send_errors")
_NODE_KEYS = ("sets", "sent_sets", "crc_errors", "stale", "gaps", "overruns", "wd_trips",
              "resets", "state", "hb_tgt_bad", "ctrl_faults")
_STATES = {0: "init", 1: "run", 2: "safe"}
_FRAME = np.dtype([("ts", "<f8"), ("id", "<u4"), ("len", "u1"), ("fd", "u1"), ("pad", "u1", 2),
                   ("data", "u1", 64)])


#: What the C target needs of a plant FMU (value references and identifiers).
PlantFMU = FMUInfo


def plant_fmu_info(path, inputs: list[str] | None, outputs: list[str] | None,
                   start: dict | None) -> PlantFMU:
    """Value references and identifiers of a plant FMU, with the same default channel
    choice as :class:`rcrid.hil.plant.FMUPlant` (real inputs/outputs in description order)."""
    return fmu_info(path, inputs, outputs, start)


def _target_counters(tg, sat, senc) -> dict:
    """The target emulator's counters as read from the nodes' output file."""
    target = {k: int(tg[i]) for i, k in enumerate(_TGT_KEYS)}
    target["state"] = _STATES[target["state"]]
    target["sat_counts"] = [int(x) for x in sat]
    target.update(sensor_clamps=int(senc.sum()), sensor_clamp_counts=[int(x) for x in senc])
    return target


def _write_input_file(path, header, ref, d_in, w, N, tables) -> None:
    """The nodes' input file: magic, ten little-endian uint64 header fields, the reference,
    the optional input disturbance and sensor noise (first N samples), then the fault code
    and mask tables."""
    with open(path, "wb") as f:
        f.write(b"RCRIDHI1")
        f.write(struct.pack("<10Q", *header))
        f.write(np.ascontiguousarray(ref, "<f8").tobytes())
        for x in (d_in, w):
            if x is not None:
                f.write(np.ascontiguousarray(np.asarray(x, float)[:N], "<f8").tobytes())
        for t in tables:
            f.write(t.tobytes())


def _frames(layouts, bases) -> list[dict]:
    out = []
    for lay, b in zip(layouts, bases, strict=True):
        sigs = [{"byte": lay.starts[j], "bits": lay.bits[j], "signed": lay.signed[j],
                 "scale": lay.scales[j], "offset": lay.offsets[j],
                 "raw_min": int(lay.raw_min[j]), "raw_max": int(lay.raw_max[j])}
                for j in range(len(lay.names))]
        out.append({"id": lay.frame_id, "len": lay.length, "data_id": lay.data_id,
                    "base": b, "sigs": sigs})
    return out


def _byte_field(msg, name) -> tuple[int, int]:
    s = msg.get_signal_by_name(name)
    if s.start % 8 or s.length % 8 or s.byte_order != "little_endian":
        raise HILError(f"{msg.name}.{name} is not a byte-aligned little-endian field")
    return s.start // 8, s.length // 8


def render_nodes(codec, plant: PlantFMU, *, cname: str, n_ref: int, n_meas: int, n_cu: int,
                 Ts: float, quant: float, u_min, u_max, wd_timeout: int, wd_recover: int,
                 hb_period: int, Ty=None, Tu=None, name: str = "hil_node",
                 delay_samples: int = 1) -> str:
    """C source of the compiled nodes for one configuration (see Notes).

    Notes
    -----
    The frame layout tables are *data* taken from the :class:`rcrid.hil.layout.FrameLayout`
    objects compiled from the loaded DBC (identifiers, lengths, byte offsets, widths,
    signedness, scales, offsets, raw limits; heartbeat and status fields from the same DBC
    messages), the Tu/Ty maps are multiply-add lists of a sparse map, and the controller is
    the generated C core (:func:`rcrid.codegen.csource.generate_c`, used through the public
    ``NAME_init/NAME_reset/NAME_step`` API of ``NAME.h`` at one call site). The target's
    I/O delay ``delay_samples`` is the compile-time FIFO depth ``DELAY - 1`` before the DAC,
    as in :class:`rcrid.hil.target.TargetEmulator`.
    """
    import jinja2

    from rcrid import __version__
    from rcrid.sim.loop import SparseMap

    nu, ny = codec.n_act, codec.n_sen
    if len(plant.vr_in) != nu or len(plant.vr_out) != ny:
        raise HILError(f"plant FMU is {len(plant.vr_out)}x{len(plant.vr_in)} but the DBC has "
                       f"{ny} sensors and {nu} actuators")
    db = codec.db
    hb = db.get_message_by_frame_id(HB_TGT_ID)
    hbc = db.get_message_by_frame_id(HB_CTRL_ID)
    if (_byte_field(hb, "HB_TGT_STATE"), _byte_field(hb, "HB_TGT_TICK")) != (
            _byte_field(hbc, "HB_CTRL_STATE"), _byte_field(hbc, "HB_CTRL_TICK")):
        raise HILError("HB_TGT and HB_CTRL must share one layout")
    stm = db.get_message_by_frame_id(STATUS_ID)
    fields = {n: _byte_field(stm, n) for n in ("TICK", "STATE", "CRC_ERRORS", "STALE",
                                               "WD_TRIPS", "MISSED", "LATE", "INCOMPLETE")}
    n_pages = 3 + (nu + 1) // 2
    sat_pages = []
    for p in range(3, n_pages):
        chans = []
        for ch in (2 * (p - 3), 2 * (p - 3) + 1):
            if ch < nu:
                chans.append((ch, *_byte_field(stm, f"SAT_{ch}")))
        sat_pages.append((p, chans))
    lsb = [s for lay in codec.actuators for s in lay.scales]
    umin = np.broadcast_to(np.asarray(u_min, float), (nu,)).tolist()
    umax = np.broadcast_to(np.asarray(u_max, float), (nu,)).tolist()
    src = resources.files("rcrid.templates").joinpath("hil/hil_node.c.j2").read_text()
    env = jinja2.Environment(trim_blocks=True, lstrip_blocks=True, keep_trailing_newline=True,
                             undefined=jinja2.StrictUndefined)
    return env.from_string(src).render(
        name=name, version=__version__, cname=cname, plant=plant, Ts=float(Ts),
        quant=float(quant), n_act=nu, n_sen=ny, n_ref=n_ref, n_meas=n_meas, n_cu=n_cu,
        wd_timeout=int(wd_timeout), wd_recover=int(wd_recover), hb_period=max(1, int(hb_period)),
        delay_samples=int(delay_samples), n_pages=n_pages, is_fd=codec.is_fd,
        hb_tgt_id=HB_TGT_ID, hb_ctrl_id=HB_CTRL_ID,
        status_id=STATUS_ID, u_min=umin, u_max=umax, sat_tol=[0.5 * x for x in lsb],
        frames={"act": _frames(codec.actuators, codec.act_bases),
                "sen": _frames(codec.sensors, codec.sen_bases)},
        hb={"state": _byte_field(hb, "HB_TGT_STATE"), "tick": _byte_field(hb, "HB_TGT_TICK")},
        st={"page": _byte_field(stm, "PAGE"), "fields": fields, "sat_pages": sat_pages},
        ty=None if Ty is None else SparseMap(Ty).rows,
        tu=None if Tu is None else SparseMap(Tu).rows)


def build_nodes(source: str, c_source: Path, build_dir: Path) -> Path:
    """Compile the nodes with the controller's ``NAME.c`` into ``build_dir``; return the
    executable (rebuilt only when the sources changed)."""
    from rcrid.codegen.cosimrunner import fmi_include_dir

    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        raise CodegenError("no C compiler (gcc) found; the compiled HIL nodes need one")
    c_source = Path(c_source)
    inc = fmi_include_dir()
    build_dir = Path(build_dir)
    build_dir.mkdir(parents=True, exist_ok=True)
    key = hashlib.sha256((source + c_source.read_text() + " ".join(CFLAGS)).encode()).hexdigest()
    exe = build_dir / "hil_node"
    stamp = build_dir / "hil_node.key"
    if exe.is_file() and stamp.is_file() and stamp.read_text() == key:
        return exe
    c_path = build_dir / "hil_node.c"
    c_path.write_text(source)
    tmp = build_dir / f".hil_node.{os.getpid()}"
    cmd = [cc, *CFLAGS, f"-I{inc}", f"-I{c_source.parent}", str(c_path), str(c_source),
           "-o", str(tmp), "-ldl", "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise CodegenError(f"compiling the HIL nodes failed:\n{proc.stderr[-4000:]}")
    os.replace(tmp, exe)
    stamp.write_text(key)
    return exe


def fault_schedule(faults: dict | None, n: int) -> tuple[np.ndarray, np.ndarray, int]:
    """Per-frame fault codes of :class:`rcrid.hil.faults.FaultyBus` for its first ``n`` frames.

    Returns ``(codes uint8 (n,), affected uint8 (2048,), delay_frames)``: the decision for
    frame ``idx`` is exactly ``FaultyBus._choose(idx)`` with the same seed, ``affected``
    marks the identifiers it applies to (``ids``; default all).
    """
    if not faults:
        return np.zeros(0, np.uint8), np.zeros(2048, np.uint8), 3
    ids = faults.get("ids")
    affected = np.ones(2048, np.uint8)
    if ids is not None:
        affected[:] = 0
        for i in ids:
            if not 0 <= int(i) < 2048:
                raise InputError(f"fault ids must be 11-bit identifiers, got {i}")
            affected[int(i)] = 1
    extra = set(faults) - {"rates", "at", "ids", "delay_frames", "seed"}
    if extra:
        raise InputError(f"unknown fault options {sorted(extra)}")
    rates = {k: float(v) for k, v in (faults.get("rates") or {}).items()}
    at = {k: set(v) for k, v in (faults.get("at") or {}).items()}
    for k in list(rates) + list(at):
        if k not in FAULT_KINDS:
            raise InputError(f"unknown fault {k!r}; choose from {FAULT_KINDS}")
    rng = random.Random(faults.get("seed", 0))
    codes = np.zeros(n, np.uint8)
    for idx in range(n):
        kind = None
        for k in FAULT_KINDS:
            if idx in at.get(k, ()):
                kind = k
                break
        if kind is None:
            for k in FAULT_KINDS:
                p = rates.get(k, 0.0)
                if p > 0 and rng.random() < p:
                    kind = k
                    break
        if kind is not None:
            codes[idx] = _KIND_CODE[kind]
    return codes, affected, int(faults.get("delay_frames", 3))


def _build_and_schedule(codec, plant, csources, cfg, bd: Path, N: int, sizes, Ty, Tu,
                        sen_faults, act_faults):
    """Render and build the nodes of one run, and the fault schedules of its frames.

    Returns ``(executable, (sen_codes, sen_mask, act_codes, act_mask, delay_frames))``.
    Every frame a node can send is scheduled: data frames (a duplicated sensor frame can
    complete at most one set), heartbeats and status.
    """
    n_ref, n_meas, n_cu = sizes
    src = render_nodes(codec, plant, cname=csources.name, n_ref=n_ref, n_meas=n_meas,
                       n_cu=n_cu, Ts=cfg.Ts, quant=cfg.quant, u_min=cfg.u_min,
                       u_max=cfg.u_max, wd_timeout=cfg.wd_timeout, wd_recover=cfg.wd_recover,
                       hb_period=cfg.hb_period, Ty=Ty, Tu=Tu, delay_samples=cfg.delay_samples)
    exe = build_nodes(src, Path(csources.source), bd)
    sen_codes, sen_mask, delay = fault_schedule(
        sen_faults, (N + 1) * (len(codec.sensors) + 2) if sen_faults else 0)
    act_codes, act_mask, delay_a = fault_schedule(
        act_faults, (2 * N + 64) * (len(codec.actuators) + 1) if act_faults else 0)
    if sen_faults and act_faults and delay != delay_a:
        raise InputError("sensor and actuator faults must use the same delay_frames")
    if act_faults:
        delay = delay_a
    return exe, (sen_codes, sen_mask, act_codes, act_mask, delay)


def run_compiled_lockstep(plant: PlantFMU, csources, signals: HILSignals, reference, cfg, *,
                          Ty=None, Tu=None, d_in=None, w=None, act_faults: dict | None = None,
                          sen_faults: dict | None = None, stall=None,
                          build_dir: str | Path | None = None) -> object:
    """Lock-step rehearsal through the compiled nodes (see Notes).

    Parameters
    ----------
    plant : PlantFMU
        From :func:`plant_fmu_info`.
    csources : codegen.csource.CSources
        The generated controller (``NAME.c``/``NAME.h``).
    signals, reference, cfg, d_in, w, act_faults, sen_faults, stall
        As for :func:`rcrid.hil.runner.run_lockstep`.
    Ty, Tu : arrays, optional
        Sensor and actuator maps around the controller
        (as :class:`rcrid.hil.controller.MappedController`).
    build_dir : path, optional
        Where the program is generated and compiled (default: a temporary folder).

    Notes
    -----
    The run's inputs (reference, disturbances, the fault schedules) are written to a file, the
    program is started, and what the C nodes recorded (every tick, every frame the target sent
    or processed, the counters, the fault events, the last status page of each kind received by
    the node) is read into a :class:`rcrid.hil.runner.HILResult`, so
    :func:`rcrid.hil.record.save_result` writes ``signals.npz`` and the BLF/ASC log from it
    exactly as for the Python nodes.

    The C nodes follow :mod:`rcrid.hil.target` and :mod:`rcrid.hil.node` operation for
    operation in IEEE double (``-ffp-contract=off``; encode ``rint`` = round half to even as
    Python's ``round``; an offset of 0 is not added), the plant is the same plant FMU binary
    loaded with ``dlopen`` and driven with the same FMI call sequence as
    :class:`rcrid.hil.plant.FMUPlant`, so a lock-step run is bit-identical to
    :func:`rcrid.hil.runner.run_lockstep` with ``FMUPlant`` and the C controller through
    ctypes (tested on the three-mass and reticle studies, faults included). The frames travel
    between the two nodes through in-memory FIFO queues in the same order as over python-can
    ``virtual`` in the Python lock-step.

    Fault injection is :class:`rcrid.hil.faults.FaultyBus`'s, applied to the frames of each
    direction (sensor, heartbeat and status frames target -> node; actuator and heartbeat
    frames node -> target; ``ids`` selects the identifiers as for ``FaultyBus``); the
    per-frame decisions are computed from the same explicit indices and the same seeded
    generator (:func:`fault_schedule`), so a seeded run injects the same faults at the same
    frames as the Python run.
    """
    import fmpy
    from rcrid.hil.runner import HILResult, make_codec

    dbc_text, codec = make_codec(signals)
    N = int(cfg.n_ticks)
    ref = np.atleast_2d(np.asarray(reference, float))
    if ref.shape[0] == 1 and np.ndim(reference) == 1:
        ref = ref.T
    if ref.ndim != 2 or not np.all(np.isfinite(ref)):
        raise InputError(f"reference must be a finite (N, n_r) array, got shape {ref.shape}")
    meta = _ctrl_sizes(csources)
    n_ref, n_meas, n_cu = meta
    if ref.shape[1] != n_ref:
        raise InputError(f"reference has {ref.shape[1]} columns, the controller {n_ref}")
    nu, ny = codec.n_act, codec.n_sen
    own_tmp = None
    if build_dir is None:
        own_tmp = tempfile.TemporaryDirectory(prefix="rcrid-hilc-")
        build_dir = own_tmp.name
    bd = Path(build_dir)
    try:
        exe, (sen_codes, sen_mask, act_codes, act_mask, delay) = _build_and_schedule(
            codec, plant, csources, cfg, bd, N, (n_ref, n_meas, n_cu), Ty, Tu,
            sen_faults, act_faults)
        st0, stn = (int(stall[0]), int(stall[1])) if stall else (0, 0)
        flags = (1 if d_in is not None else 0) | (2 if w is not None else 0) | \
            (4 if cfg.record else 0)
        inp = bd / "input.bin"
        _write_input_file(inp, (N, ref.shape[0], st0 & (2**64 - 1), stn, sen_codes.size,
                                act_codes.size, delay, flags, 0, 0),
                          ref, d_in, w, N, (sen_codes, act_codes, sen_mask, act_mask))
        with tempfile.TemporaryDirectory(prefix="rcrid-hilc-fmu-") as fmu_dir:
            unzip = fmpy.extract(str(plant.path), unzipdir=fmu_dir)
            out = bd / "output.bin"
            t0 = time.perf_counter()
            proc = subprocess.run([str(exe), "lockstep", unzip, str(inp), str(out)],
                                  capture_output=True, text=True,
                                  env={**os.environ, "RCRID_RUNNER_QUIET": "1"})
            elapsed = time.perf_counter() - t0
        if proc.returncode not in (0,):
            raise HILError(f"compiled HIL nodes failed (exit {proc.returncode}): "
                           f"{proc.stderr.strip()[-2000:]}")
        res = _read_output(out, codec, nu, ny)
    finally:
        # the exchange files are not artifacts: only the program and its source stay
        for f in (bd / "input.bin", bd / "output.bin"):
            f.unlink(missing_ok=True)
        if own_tmp is not None:
            own_tmp.cleanup()
    done, tg, nd, sat, senc, clamp, inj, pages, arrays, ev, traffic, wall, cpu, _ = res
    y, s, v, state, new, node_tick, node_v = arrays
    target = _target_counters(tg, sat, senc)
    node = {k: int(nd[i]) for i, k in enumerate(_NODE_KEYS)}
    node["state"] = _STATES[node["state"]]
    ctrl_faults = node.pop("ctrl_faults")
    node.update(clamp_counts=[int(x) for x in clamp], errors=[])
    node = {k: node[k] for k in ("sets", "sent_sets", "crc_errors", "stale", "gaps", "overruns",
                                 "wd_trips", "resets", "state", "clamp_counts", "hb_tgt_bad",
                                 "errors")}
    faults = {}
    for side, i, fl in (("actuator", 1, act_faults), ("sensor", 0, sen_faults)):
        if fl:
            faults[side] = {"injected": {k: int(inj[i][_KIND_CODE[k]]) for k in FAULT_KINDS},
                            "events": [(int(e[1]), FAULT_KINDS[int(e[2]) - 1], int(e[3]),
                                        int(e[4])) for e in ev if e[0] == i]}
    timing = {"wall_s": wall, "ticks_per_s": done / wall if wall > 0 else float("inf"),
              "cpu_s": cpu, "ticks_per_cpu_s": done / cpu if cpu > 0 else float("inf"),
              "process_s": elapsed, "nodes": "compiled", "controller_faults": ctrl_faults,
              "status_pages": pages}
    r = ref[np.minimum(np.arange(done), ref.shape[0] - 1)]
    return HILResult(mode="lockstep", transport="compiled", Ts=cfg.Ts,
                     t=np.arange(done) * cfg.Ts, y=y, s=s, v=v, state=state, new=new, r=r,
                     node_tick=node_tick, node_v=node_v, target=target, node=node,
                     timing=timing, faults=faults, traffic=traffic, dbc_text=dbc_text,
                     delay_samples=cfg.delay_samples)


def _ctrl_sizes(csources) -> tuple[int, int, int]:
    import re

    h = Path(csources.source).with_suffix(".h").read_text()
    name = csources.name

    def get(tag):
        m = re.search(rf"#define {re.escape(name)}_{tag} (\d+)", h)
        if m is None:
            raise CodegenError(f"{name}.h has no {name}_{tag}")
        return int(m.group(1))

    return get("NUM_REF"), get("NUM_MEAS"), get("NUM_ACT")


def _read_output(path: Path, codec, nu: int, ny: int):
    raw = Path(path).read_bytes()
    if raw[:8] != b"RCRIDHO1":
        raise HILError(f"{path} is not a HIL node output file")
    done, n_log, n_tr, status, n_ev, lost = struct.unpack_from("<6Q", raw, 8)
    wall, cpu = struct.unpack_from("<dd", raw, 56)
    off = 72
    n_pages = 3 + (nu + 1) // 2

    def take(dtype, count):
        nonlocal off
        a = np.frombuffer(raw, dtype=dtype, count=count, offset=off)
        off += a.nbytes
        return a.copy()

    tg = take("<i8", len(_TGT_KEYS))
    nd = take("<i8", len(_NODE_KEYS))
    sat = take("<i8", nu)
    senc = take("<i8", ny)
    clamp = take("<i8", nu)
    inj = take("<i8", 2 * 7).reshape(2, 7)
    pg = take("u1", n_pages * 9).reshape(n_pages, 9)
    y = take("<f8", done * ny).reshape(done, ny)
    s = take("<f8", done * ny).reshape(done, ny)
    v = take("<f8", done * nu).reshape(done, nu)
    state = take("i1", done)
    new = take("u1", done).astype(bool)
    node_tick = take("<i8", n_log)
    node_v = take("<f8", n_log * nu).reshape(n_log, nu)
    ev = take("<i8", n_ev * 5).reshape(n_ev, 5)
    fr = take(_FRAME, n_tr)
    if lost:
        raise HILError(f"the compiled nodes lost {lost} log records (log capacity)")
    stm = codec.db.get_message_by_frame_id(STATUS_ID)
    pages = {int(p): {k: int(x) for k, x in stm.decode(bytes(pg[p, 1:]),
                                                       decode_choices=False).items()}
             for p in range(n_pages) if pg[p, 0]}
    traffic = [can.Message(timestamp=float(f["ts"]), arbitration_id=int(f["id"]),
                           data=bytes(f["data"][:f["len"]]), is_extended_id=False,
                           is_fd=bool(f["fd"]), check=False) for f in fr]
    if status:
        raise HILError(f"compiled HIL nodes ended with status {status} at tick {done}")
    rt = None
    if raw[off:off + 8] == b"RCRIDHT2":
        off += 8
        rt_active, mlocked, overruns, n_lat, cpu, spin_ns = (int(x) for x in take("<i8", 6))
        rt = {"rt_active": bool(rt_active), "mlockall": bool(mlocked), "overruns": overruns,
              "cpu": None if cpu < 0 else cpu, "spin_us": spin_ns * 1e-3,
              "latency": take("<f8", n_lat), "lateness": take("<f8", done),
              "exec": take("<f8", done), "miss": take("u1", done).astype(bool)}
    return (done, tg, nd, sat, senc, clamp, inj, pages,
            (y, s, v, state, new, node_tick, node_v), ev, traffic, wall, cpu, rt)


def check_can_interface(channel: str, fd: bool = False) -> None:
    """Raise :class:`HILError` naming the fix unless ``channel`` is a usable SocketCAN
    interface (the kernel has AF_CAN, the interface exists and is up, its MTU takes CAN FD
    frames when ``fd``)."""
    import socket

    if not hasattr(socket, "AF_CAN"):
        raise HILError("SocketCAN is not available on this platform")
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except OSError as exc:
        raise HILError(f"the kernel has no SocketCAN (AF_CAN: {exc.strerror}); load the can "
                       "and vcan modules or use the udp transport") from None
    d = Path("/sys/class/net") / channel
    if not d.is_dir():
        raise HILError(f"no CAN interface {channel!r} (e.g. ip link add dev {channel} type "
                       f"vcan; ip link set up {channel})")
    flags = int((d / "flags").read_text().strip(), 16) if (d / "flags").is_file() else 1
    if not flags & 1:
        raise HILError(f"CAN interface {channel!r} is down (ip link set up {channel})")
    if fd and (d / "mtu").is_file() and int((d / "mtu").read_text()) < 72:
        raise HILError(f"CAN interface {channel!r} does not take CAN FD frames "
                       f"(ip link set {channel} mtu 72)")


def _pause(node: subprocess.Popen, tgt: subprocess.Popen, start: float, dur: float) -> None:
    """Stop the controller process ``start`` s after ``tgt`` began, continue it ``dur`` s
    later (the target is taken to begin 5 ms after it was started and heard the node)."""
    import signal

    time.sleep(start + 0.005)
    if node.poll() is None and tgt.poll() is None:
        os.kill(node.pid, signal.SIGSTOP)
        try:
            time.sleep(dur)
        finally:
            os.kill(node.pid, signal.SIGCONT)


def spin_us(cfg) -> float:
    """The non-blocking poll window of the compiled wall-clock nodes (``HILConfig.spin_us``;
    default 70 us, at most 70 % of the period, with real-time priority, else 0)."""
    if cfg.spin_us is not None:
        return float(cfg.spin_us)
    return min(70.0, 0.7e6 / cfg.rate_hz) if cfg.rt_priority else 0.0


def cpu_pair(cfg) -> tuple[int, int]:
    """CPUs of the target and the controller process (-1: not pinned)."""
    try:
        allowed = sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        allowed = []
    pin = cfg.pin_cpus if cfg.pin_cpus is not None else bool(cfg.rt_priority)
    if not pin or len(allowed) < 2:
        return -1, -1
    return allowed[0], allowed[1]


def _free_udp_ports(n: int) -> list[int]:
    import socket

    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(n)]
    try:
        for so in socks:
            so.bind(("127.0.0.1", 0))
        return [so.getsockname()[1] for so in socks]
    finally:
        for so in socks:
            so.close()


def run_compiled_wallclock(plant: PlantFMU, csources, signals: HILSignals, reference, cfg, *,
                           Ty=None, Tu=None, d_in=None, w=None, act_faults: dict | None = None,
                           sen_faults: dict | None = None, kill_after_sets: int | None = None,
                           restart_after_s: float | None = None, stall=None,
                           pause_controller: tuple[float, float] | None = None,
                           transport: str = "udp", channel: str = "vcan0",
                           build_dir: str | Path | None = None, _lockstep: bool = False):
    """Wall-clock rehearsal at ``cfg.rate_hz`` with the compiled nodes as two processes.

    The target and the controller node are separate OS processes exchanging one UDP
    datagram per frame on 127.0.0.1 (never another address). The target ticks on absolute
    ``CLOCK_MONOTONIC`` deadlines and, between ticks, waits in ``ppoll`` for replies, which
    it time-stamps on arrival; the decision at each tick start is that of the lock-step
    (a reply not complete at the next tick start is a miss, held, counted). With
    ``cfg.rt_priority`` both processes ask for SCHED_FIFO and ``mlockall`` (used only if
    permitted; the result says which). ``kill_at_s``: the controller process is killed
    (SIGKILL) that long after the start, and with ``restart_after_s`` a fresh one is
    started that much later (the target's watchdog goes safe and recovers).
    ``stall=(k0, n)``: the controller skips the sensor sets of ticks ``k0 .. k0+n-1``
    (counted in its ``overruns``), as in the lock-step. ``pause_controller=(t, d)``: the
    controller process is stopped (SIGSTOP) ``t`` s after the target started ticking and
    continued (SIGCONT) ``d`` s later -- a controller that hangs, then resumes with a
    backlog of old sensor sets. ``transport="socketcan"``: the frames go over the SocketCAN
    interface ``channel`` (e.g. a vcan; each process receives only the identifiers it
    consumes) instead of UDP.

    Returns a :class:`rcrid.hil.runner.HILResult`; ``timing`` has latency p50/p99/max,
    tick-start jitter, overruns and the deadline-miss rate as the Python wall-clock runs.
    """
    import fmpy
    from rcrid.hil.runner import HILResult, make_codec

    dbc_text, codec = make_codec(signals)
    N = int(cfg.n_ticks)
    ref = np.atleast_2d(np.asarray(reference, float))
    if ref.shape[0] == 1 and np.ndim(reference) == 1:
        ref = ref.T
    n_ref, n_meas, n_cu = _ctrl_sizes(csources)
    if ref.shape[1] != n_ref:
        raise InputError(f"reference has {ref.shape[1]} columns, the controller {n_ref}")
    nu, ny = codec.n_act, codec.n_sen
    if transport not in ("udp", "socketcan"):
        raise InputError(f"transport must be 'udp' or 'socketcan', got {transport!r}")
    can_arg = "-"
    if transport == "socketcan":
        check_can_interface(channel, codec.is_fd)
        can_arg = channel
    own_tmp = None
    if build_dir is None:
        own_tmp = tempfile.TemporaryDirectory(prefix="rcrid-hilc-")
        build_dir = own_tmp.name
    bd = Path(build_dir)
    procs: list[subprocess.Popen] = []
    errs: list = []
    try:
        exe, (sen_codes, sen_mask, act_codes, act_mask, delay) = _build_and_schedule(
            codec, plant, csources, cfg, bd, N, (n_ref, n_meas, n_cu), Ty, Tu,
            sen_faults, act_faults)
        flags = (1 if d_in is not None else 0) | (2 if w is not None else 0) | \
            (4 if cfg.record else 0)
        inp = bd / "input.bin"
        st0, stn = (int(stall[0]), int(stall[1])) if stall else (0, 0)
        if min(st0, stn) < 0:
            raise InputError(f"stall must be (first tick, ticks) >= 0, got {stall}")
        if pause_controller is not None and not (
                len(pause_controller) == 2 and min(pause_controller) >= 0):
            raise InputError(f"pause_controller must be (start s, duration s) >= 0, "
                             f"got {pause_controller}")
        _write_input_file(inp, (N, ref.shape[0], st0, stn, sen_codes.size, act_codes.size, delay,
                                flags, int(kill_after_sets or 0), 0),
                          ref, d_in, w, N, (sen_codes, act_codes, sen_mask, act_mask))
        pt, pc = _free_udp_ports(2)
        rt = str(int(cfg.rt_priority or 0))
        rate_arg = "0" if _lockstep else repr(float(cfg.rate_hz))
        cpus = cpu_pair(cfg)
        spin = repr(0.0 if _lockstep else spin_us(cfg))
        env = {**os.environ, "RCRID_RUNNER_QUIET": "1"}

        inp1 = bd / "input1.bin"
        if kill_after_sets:  # the restarted node does not die
            raw = bytearray(inp.read_bytes())
            struct.pack_into("<Q", raw, 8 + 8 * 8, 0)
            inp1.write_bytes(bytes(raw))

        def start_node(i):
            errs.append(open(bd / f"node{i}.err", "wb"))  # noqa: SIM115 - closed below
            return subprocess.Popen(
                [str(exe), "node", "-", str(inp if i == 0 else inp1), str(bd / f"node{i}.bin"),
                 str(pc), str(pt), rate_arg, rt, str(cpus[1]), spin, can_arg],
                stdout=subprocess.DEVNULL,
                stderr=errs[-1], env=env)

        with tempfile.TemporaryDirectory(prefix="rcrid-hilc-fmu-") as fmu_dir:
            unzip = fmpy.extract(str(plant.path), unzipdir=fmu_dir)
            nodes = [start_node(0)]
            procs.append(nodes[0])
            tgt = subprocess.Popen(
                [str(exe), "target", unzip, str(inp), str(bd / "target.bin"), str(pt), str(pc),
                 rate_arg, rt, str(cpus[0]), spin, can_arg], stdout=subprocess.DEVNULL,
                stderr=subprocess.PIPE, env=env)
            procs.append(tgt)
            killed = None
            if pause_controller is not None and not _lockstep:
                _pause(nodes[0], tgt, *pause_controller)
            if kill_after_sets:
                while nodes[0].poll() is None and tgt.poll() is None:
                    time.sleep(0.001)
                killed = nodes[0].poll()
                if restart_after_s is not None and tgt.poll() is None:
                    time.sleep(restart_after_s)
                    nodes.append(start_node(1))
                    procs.append(nodes[1])
            _, err = tgt.communicate(timeout=N / cfg.rate_hz + 60)
            if tgt.returncode != 0:
                for fh in errs:
                    fh.flush()
                node_err = " | ".join(
                    (bd / f"node{i}.err").read_text(errors="replace").strip()[-500:]
                    for i in range(len(nodes)))
                raise HILError(f"compiled target failed (exit {tgt.returncode}): "
                               f"{err.decode(errors='replace').strip()[-2000:]}"
                               + (f"; controller node: {node_err}" if node_err.strip(" |")
                                  else ""))
            for i, nd in enumerate(nodes):
                if nd.returncode is None:
                    try:
                        nd.wait(timeout=5)
                    except subprocess.TimeoutExpired:
                        nd.kill()
                        nd.wait()
                        raise HILError(f"controller node {i} did not end") from None
        res = _read_output(bd / "target.bin", codec, nu, ny)
        node_res = [_read_output(bd / f"node{i}.bin", codec, nu, ny)
                    for i, nd in enumerate(nodes) if nd.returncode == 0]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
        for fh in errs:
            fh.close()
        for f in [bd / "input.bin", bd / "input1.bin", bd / "target.bin",
                  *bd.glob("node*.bin")]:
            f.unlink(missing_ok=True)
        if own_tmp is not None:
            own_tmp.cleanup()
    done, tg, _, sat, senc, _, inj, _, arrays, ev, traffic, wall, cpu, rtinfo = res
    y, s, v, state, new, _, _ = arrays
    target = _target_counters(tg, sat, senc)
    node: dict = {"processes": len(nodes), "killed_exit": killed}
    ticks, vs = [], []
    for nr in node_res:
        nd = nr[2]
        for i, k in enumerate(_NODE_KEYS):
            if k != "state":
                node[k] = node.get(k, 0) + int(nd[i])
        node["state"] = _STATES[int(nd[_NODE_KEYS.index("state")])]
        node["clamp_counts"] = [int(x) for x in nr[5]]
        node["status_pages"] = nr[7]
        ticks.append(nr[8][5])
        vs.append(nr[8][6])
    node_tick = np.concatenate(ticks) if ticks else np.zeros(0, np.int64)
    node_v = np.concatenate(vs) if vs else np.zeros((0, nu))
    if _lockstep:
        timing = {"wall_s": wall, "ticks_per_s": done / wall if wall > 0 else float("inf"),
                  "cpu_s": cpu, "ticks_per_cpu_s": done / cpu if cpu > 0 else float("inf"),
                  "nodes": "compiled"}
    else:
        timing = _wall_timing(rtinfo, target, cfg, done, wall, cpu)
    faults = {}
    if sen_faults:  # injected by the target process
        faults["sensor"] = {"injected": {k: int(inj[0][_KIND_CODE[k]]) for k in FAULT_KINDS}}
    if act_faults:  # injected by the controller process(es)
        faults["actuator"] = {"injected": {k: sum(int(nr[6][1][_KIND_CODE[k]])
                                                  for nr in node_res) for k in FAULT_KINDS}}
    r = ref[np.minimum(np.arange(done), ref.shape[0] - 1)]
    return HILResult(mode="lockstep" if _lockstep else "wallclock", transport=transport,
                     Ts=cfg.Ts, t=np.arange(done) * cfg.Ts,
                     y=y, s=s, v=v, state=state, new=new, r=r, node_tick=node_tick,
                     node_v=node_v, target=target, node=node, timing=timing, faults=faults,
                     traffic=traffic, dbc_text=dbc_text, delay_samples=cfg.delay_samples)


def run_compiled_udp_lockstep(plant: PlantFMU, csources, signals: HILSignals, reference,
                              cfg, **kw):
    """Lock-step with the compiled nodes as two processes over 127.0.0.1 UDP.

    After each tick the target sends a tick-end marker; the node handles the tick's frames
    on the virtual clock ``(k + 1/2) Ts``, checks its watchdog and answers with a done
    marker after its replies; the target takes the node's frames until that marker. This
    is the frame order of the in-process lock-step, so the result is bit-identical to
    :func:`run_compiled_lockstep` (and to the Python nodes). A node that does not answer
    for 2 s is taken as gone (the target keeps ticking without waiting). Keywords as for
    :func:`run_compiled_wallclock`.
    """
    return run_compiled_wallclock(plant, csources, signals, reference, cfg, _lockstep=True,
                                  **kw)


def _wall_timing(rtinfo, target, cfg, done, wall, cpu) -> dict:
    from rcrid.hil.target import latency_stats

    lat = latency_stats(rtinfo["latency"])
    late = rtinfo["lateness"]
    n_exp = max(done - 1, 1)
    timing = {"wall_s": wall, "rate_hz": cfg.rate_hz, "ticks_per_s": done / wall,
              "latency_p50_us": lat["p50_us"], "latency_p99_us": lat["p99_us"],
              "latency_max_us": lat["max_us"], "replies": lat["n"],
              "jitter_p50_us": float(np.percentile(late, 50) * 1e6),
              "jitter_p99_us": float(np.percentile(late, 99) * 1e6),
              "jitter_max_us": float(late.max() * 1e6),
              "tick_exec_p99_us": float(np.percentile(rtinfo["exec"], 99) * 1e6),
              "target_overruns": rtinfo["overruns"], "deadline_misses": target["missed"],
              "deadline_miss_rate": target["missed"] / n_exp,
              **_on_time_misses(rtinfo["miss"], late, 1.0 / cfg.rate_hz),
              "rt_priority": cfg.rt_priority if rtinfo["rt_active"] else None,
              "mlockall": rtinfo["mlockall"], "nodes": "compiled", "cpu_s": cpu,
              "cpu": rtinfo["cpu"], "spin_us": rtinfo["spin_us"]}
    return timing


def _on_time_misses(miss, late, T) -> dict:
    """Misses at ticks whose reply had its whole period: the tick and the one before it
    started less than half a period late (the other misses follow a late wake-up of the
    target, when catch-up ticks leave no time for a reply)."""
    miss, late = np.asarray(miss, bool), np.asarray(late, float)
    ok = np.zeros(miss.shape, bool)
    ok[1:] = (late[1:] < T / 2) & (late[:-1] < T / 2)
    n = int(ok.sum())
    return {"on_time_ticks": n, "deadline_misses_on_time": int((miss & ok).sum()),
            "deadline_miss_rate_on_time": float((miss & ok).sum() / n) if n else 0.0}
