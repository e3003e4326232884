"""Nothing lost: write every tick and every frame of a rehearsal, and replay the CAN log.

:func:`save_result` writes the DBC, the CAN log (BLF or ASC) of every frame the target sent
or processed, the per-tick signals (npz, csv) and ``summary.json`` into a run directory
(files in its Notes); :func:`replay` decodes the log with cantools and pushes the actuator
frames through the target's own acceptance and watchdog logic, reproducing the sensor
signal, the DAC output and the target state of the run.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import can
import numpy as np
from rcrid.hil.dbc import load_dbc
from rcrid.hil.e2e import check_crc
from rcrid.hil.layout import HILCodec
from rcrid.hil.target import ActuatorInput

from rcrid.errors import HILError
from rcrid.jsonable import to_jsonable

__all__ = ["replay", "save_result"]


def save_result(res, out_dir: str | Path, log_format: str = "blf") -> dict[str, Path]:
    """Write a :class:`rcrid.hil.runner.HILResult` to ``out_dir`` (files in the Notes).

    Notes
    -----
    * ``hil.dbc`` -- the frame layout used (single source of truth of the log);
    * ``traffic.blf`` (or ``.asc``) -- every frame the target sent and every frame it
      processed, in processing order, in a python-can log format;
    * ``signals.npz`` and ``signals.csv`` -- one row per tick: time, target state,
      new-command flag, plant output ``y``, sensor value sent ``s``, DAC output ``v``; the npz
      also holds the reference and the controller node's commands;
    * ``summary.json`` -- counters, timing, injected faults.
    """
    if log_format not in ("blf", "asc"):
        raise HILError(f"CAN log format must be 'blf' or 'asc', got {log_format!r}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"dbc": out / "hil.dbc", "traffic": out / f"traffic.{log_format}",
             "npz": out / "signals.npz", "csv": out / "signals.csv",
             "summary": out / "summary.json"}
    paths["dbc"].write_text(res.dbc_text, encoding="utf-8")
    writer = can.Logger(str(paths["traffic"]))
    try:
        for msg in res.traffic:
            writer.on_message_received(msg)
    finally:
        writer.stop()
    np.savez_compressed(paths["npz"], t=res.t, y=res.y, s=res.s, v=res.v, state=res.state,
                        new=res.new, r=res.r, node_tick=res.node_tick, node_v=res.node_v)
    ny, nu = res.y.shape[1], res.v.shape[1]
    cols = (["t", "state", "new"] + [f"y{i}" for i in range(ny)] + [f"s{i}" for i in range(ny)]
            + [f"v{i}" for i in range(nu)])
    table = np.column_stack([res.t, res.state, res.new, res.y, res.s, res.v])
    np.savetxt(paths["csv"], table, delimiter=",", header=",".join(cols), comments="",
               fmt=["%.6f", "%d", "%d"] + ["%.17g"] * (2 * ny + nu))
    faults = {side: {"injected": f["injected"], "n_events": len(f["events"])}
              for side, f in res.faults.items()}
    summary = {"summary": res.summary(), "target": res.target, "node": res.node,
               "faults": faults, "frames_logged": len(res.traffic)}
    paths["summary"].write_text(json.dumps(to_jsonable(summary), indent=2, allow_nan=False),
                                encoding="utf-8")
    return paths


def replay(log_path: str | Path, dbc_path: str | Path, *, u_min=-10.0, u_max=10.0,
           wd_timeout: int = 10, wd_recover: int = 5,
           delay_samples: int = 1) -> dict[str, np.ndarray]:
    """Replay a HIL CAN log through the target's acceptance and watchdog logic.

    ``u_min``, ``u_max``, ``wd_timeout``, ``wd_recover`` and ``delay_samples`` are the
    target's settings of the recorded run (``delay_samples``: its I/O delay, written in
    the run's ``summary.json``).

    Returns
    -------
    dict with ``s`` (N, n_y) sensor values decoded by cantools, ``v`` (N, n_u) DAC
    outputs, ``state`` (N,) and ``new`` (N,) as recomputed by the target logic,
    and ``commands``: every actuator frame decoded by cantools, in log order, as
    ``(alive, first channel, values, crc_ok)``.
    """
    db = load_dbc(Path(dbc_path))
    codec = HILCodec(db)
    inp = ActuatorInput(codec, u_min, u_max, wd_timeout, wd_recover, delay_samples)
    first_sen = codec.sensors[0].frame_id
    sen_slots = {lay.frame_id: (b, lay.names) for lay, b in
                 zip(codec.sensors, codec.sen_bases, strict=True)}
    act_slots = {lay.frame_id: (b, lay.names) for lay, b in
                 zip(codec.actuators, codec.act_bases, strict=True)}
    S, V, ST, NEW, CMD = [], [], [], [], []
    cur = None
    k = -1
    with can.LogReader(str(log_path)) as reader:
        for msg in reader:
            fid = msg.arbitration_id
            data = bytes(msg.data)
            if fid in codec.act_ids:
                inp.feed(fid, data)
                try:
                    dec = db.decode_message(fid, data, decode_choices=False)
                except Exception:  # noqa: BLE001 - corrupted frames are expected in fault runs
                    continue
                b, names = act_slots[fid]
                CMD.append((dec[f"{db.get_message_by_frame_id(fid).name}_ALIVE"], b,
                            [dec[n] for n in names], check_crc(data, fid & 0xFF)))
            elif fid in sen_slots:
                if fid == first_sen:
                    k += 1
                    V.append(inp.decide(k))
                    ST.append(inp.state)
                    NEW.append(inp.last_new)
                    cur = [math.nan] * codec.n_sen
                    S.append(cur)
                if cur is None:
                    raise HILError("log starts in the middle of a sensor set")
                dec = db.decode_message(fid, data, decode_choices=False)
                b, names = sen_slots[fid]
                for j, n in enumerate(names):
                    cur[b + j] = dec[n]
    return {"s": np.asarray(S, float).reshape(len(S), codec.n_sen),
            "v": np.asarray(V, float).reshape(len(V), codec.n_act),
            "state": np.asarray(ST, np.int8), "new": np.asarray(NEW, bool),
            "commands": CMD}
