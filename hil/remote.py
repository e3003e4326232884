"""HIL rehearsal with the controller node in a separate OS process (socket transport).

The target emulator runs in this process on the server side of a
:class:`rcrid.hil.socketbus.SocketBus` (127.0.0.1, ephemeral port), the controller node in
:mod:`rcrid.hil.ctrlproc` on the client side; :func:`run_socket` runs in lock-step (the
in-process lock-step result, exactly, without faults) or wall-clock mode (see its Notes).
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import can
import numpy as np
from rcrid.hil.ctrlproc import save_process_spec
from rcrid.hil.faults import FaultyBus
from rcrid.hil.runner import (
    HILConfig,
    StampedReader,
    _result,
    gc_paused,
    make_codec,
    pace_and_run,
    realtime_priority,
)
from rcrid.hil.socketbus import LOOPBACK, SocketBus
from rcrid.hil.target import TargetEmulator

from rcrid.errors import HILError

__all__ = ["run_socket"]


class _RemoteNode:
    """Stand-in with the node's result interface, filled from the child's files."""

    def __init__(self, tick, v, counters):
        self.log_tick, self.log_v, self._c = list(tick), [list(r) for r in v], counters

    def counters(self):
        return self._c


def run_socket(plant, controller, signals, reference, cfg: HILConfig, *, mode: str = "lockstep",
               d_in=None, w=None, die_after: int | None = None, stall_at: int | None = None,
               stall_s: float = 0.0, connect_timeout: float = 120.0,
               sen_faults: dict | None = None) -> object:
    """Run the rehearsal with the controller node in its own process.

    Parameters
    ----------
    controller : python-control StateSpace (discrete), or dict
        The controller the child process steps: a discrete StateSpace, or a dict
        with keys of :func:`rcrid.hil.ctrlproc.save_process_spec` (``sys_d``, ``Ty``, ``Tu``,
        ``c_library``).
    mode : {"lockstep", "wallclock"}
    die_after : int, optional
        The controller process exits abruptly after this many sensor sets.
    stall_at, stall_s : optional
        The controller sleeps ``stall_s`` seconds in its ``stall_at``-th step.
    sen_faults : dict, optional
        :class:`rcrid.hil.faults.FaultyBus` arguments applied to the frames the target sends
        (sensor frames). In lock-step the reply wait is then capped at 50 ms, since a
        lost sensor set gets no reply.

    Returns
    -------
    hil.runner.HILResult

    Notes
    -----
    The target's bus has one :class:`can.Notifier` feeding a time-stamping reader.

    ``lockstep``
        After sending sensor set ``k`` the target blocks on the reader until the complete
        reply ``k`` has arrived, the peer has gone, or ``reply_timeout_s`` passed (counted in
        ``reply_timeouts``). Without faults this reproduces the in-process lock-step run
        exactly.
    ``wallclock``
        The same paced loop as :func:`rcrid.hil.runner.run_wallclock`.
    """
    if mode not in ("lockstep", "wallclock"):
        raise HILError(f"mode must be 'lockstep' or 'wallclock', got {mode!r}")
    dbc_text, codec = make_codec(signals)
    # the process' files live only for the run: removed also when it fails
    with tempfile.TemporaryDirectory(prefix="rcrid-hil-") as tmp:
        return _run_socket(Path(tmp), dbc_text, codec, plant, controller, signals, reference,
                           cfg, mode=mode, d_in=d_in, w=w, die_after=die_after,
                           stall_at=stall_at, stall_s=stall_s,
                           connect_timeout=connect_timeout, sen_faults=sen_faults)


def _run_socket(d, dbc_text, codec, plant, controller, signals, reference, cfg, *, mode, d_in,
                w, die_after, stall_at, stall_s, connect_timeout, sen_faults):
    (d / "hil.dbc").write_text(dbc_text, encoding="utf-8")
    spec = controller if isinstance(controller, dict) else {"sys_d": controller}
    save_process_spec(d / "ctrl.npz", spec.get("sys_d"), Ty=spec.get("Ty"), Tu=spec.get("Tu"),
                    c_library=spec.get("c_library"))
    np.save(d / "ref.npy", np.atleast_2d(np.asarray(reference, float)))
    realtime = mode == "wallclock"
    wd_s = (cfg.wd_timeout / cfg.rate_hz) if realtime else max(cfg.reply_timeout_s, 0.5)
    server = SocketBus(f"{LOOPBACK}:0", role="server")
    cmd = [sys.executable, "-m", "rcrid.hil.ctrlproc", "--port", str(server.port),
           "--dbc", str(d / "hil.dbc"), "--controller", str(d / "ctrl.npz"),
           "--reference", str(d / "ref.npy"), "--Ts", repr(cfg.Ts),
           "--wd-timeout-s", repr(wd_s), "--wd-recover", str(cfg.wd_recover),
           "--hb-period", str(cfg.hb_period), "--out", str(d / "node")]
    if die_after is not None:
        cmd += ["--die-after", str(int(die_after))]
    if stall_at is not None:
        cmd += ["--stall-at", str(int(stall_at)), "--stall-s", repr(float(stall_s))]
    err_path = d / "ctrlproc.stderr"
    with gc_paused(), realtime_priority(cfg.rt_priority if realtime else None) as rt, \
            open(err_path, "wb") as err_file:
        # stderr to a file: readable at any time, and a chatty child cannot block on a pipe
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err_file)
        child = _Child(proc, err_path)
        notifier = None
        ok = False
        try:
            server.accept(timeout=connect_timeout, check=child.check_alive)
            plant.reset()
            tbus = FaultyBus(server, **sen_faults) if sen_faults else server
            target = TargetEmulator(plant, codec, tbus, cfg.n_ticks, u_min=cfg.u_min,
                                    u_max=cfg.u_max, quant=cfg.quant, d_in=d_in, w=w,
                                    wd_timeout=cfg.wd_timeout, wd_recover=cfg.wd_recover,
                                    hb_period=cfg.hb_period, record=cfg.record, realtime=realtime,
                                    delay_samples=cfg.delay_samples)
            reader = StampedReader()
            notifier = can.Notifier(server, [reader], timeout=0.05)
            _wait_ready(target, reader, server, connect_timeout, child)
            if realtime:
                timing = pace_and_run(target, reader, cfg, cfg.n_ticks)
            else:
                timing = _lockstep_remote(target, reader, server, cfg,
                                          0.05 if sen_faults else cfg.reply_timeout_s)
            timing["peer_closed"] = bool(server.peer_closed)
            timing["send_errors"] = target.send_errors
            ok = True
        finally:
            if notifier is not None:
                notifier.stop()
            server.shutdown()
            if not ok and proc.poll() is None:
                proc.kill()  # the run failed: do not wait for the child's own timeouts
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
    err = err_path.read_bytes()
    timing["controller_exit_code"] = proc.returncode
    if realtime:
        timing["rt_priority"] = cfg.rt_priority if rt.active else None
    node = _load_node(d, proc.returncode, err)
    faults = {}
    if sen_faults:
        faults["sensor"] = {"injected": dict(tbus.injected), "events": list(tbus.events)}
    res = _result(mode, "socket", cfg, target, node, reference, timing, faults, dbc_text)
    return res


class _Child:
    """The controller process and its stderr file: exit detection with the reason."""

    def __init__(self, proc: subprocess.Popen, err_path: Path) -> None:
        self.proc, self.err_path = proc, err_path

    def tail(self, n: int = 3, width: int = 400) -> str:
        """The last ``n`` non-empty stderr lines, on one line."""
        try:
            text = self.err_path.read_bytes().decode(errors="replace")
        except OSError:  # pragma: no cover - the file is ours
            return ""
        lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
        out = " | ".join(lines[-n:])
        return out if len(out) <= width else "..." + out[-width:]

    def check_alive(self, when: str = "before connecting") -> None:
        """Raise :class:`HILError` with the exit status and stderr tail if the child exited."""
        rc = self.proc.poll()
        if rc is not None:
            tail = self.tail()
            raise HILError(f"the controller process exited with exit status {rc} {when}"
                           + (f": {tail}" if tail else " (no output on stderr)"))


def _wait_ready(target, reader, server, timeout: float, child: _Child | None = None) -> None:
    """Wait for the controller process's first heartbeat (it is warmed up and listening).

    A child that exits meanwhile is reported at once with its exit status and stderr tail.
    """
    end = time.perf_counter() + timeout
    while target.hb_ctrl_seen == 0:
        rem = end - time.perf_counter()
        if child is not None:
            if server.peer_closed:
                try:  # the connection dropped: give the child a moment to finish exiting
                    child.proc.wait(timeout=2.0)
                except subprocess.TimeoutExpired:
                    pass
            child.check_alive("before reporting ready")
        if rem <= 0 or server.peer_closed:
            raise HILError(f"the controller process did not report ready within {timeout:g} s "
                           f"(connection closed: {server.peer_closed})")
        item = reader.get(min(rem, 0.05))
        if item is not None:
            target.on_message(item[1], 0.0, item[0])


def _lockstep_remote(target, reader, server, cfg, reply_timeout_s):
    Ts = cfg.Ts
    perf = time.perf_counter
    timeouts = 0
    on_msg, has, get = target.on_message, target.inp.has, reader.get
    t0 = perf()
    for k in range(cfg.n_ticks):
        target.tick(k, k * Ts)
        c = k & 0xFF
        half = (k + 0.5) * Ts
        deadline = perf() + reply_timeout_s
        while not has(c):
            if server.peer_closed:
                item = get(0.0)
                if item is None:
                    break
            else:
                rem = deadline - perf()
                if rem <= 0:
                    timeouts += 1
                    break
                item = get(rem)
                if item is None:
                    continue
            on_msg(item[1], half, item[0])
    # frames still buffered (e.g. the last heartbeat)
    while (item := get(0.05)) is not None:
        on_msg(item[1], cfg.n_ticks * Ts, item[0])
    wall = perf() - t0
    return {"wall_s": wall, "ticks_per_s": cfg.n_ticks / wall, "reply_timeouts": timeouts}


def _load_node(d: Path, rc, err: bytes):
    js, npz = d / "node.json", d / "node.npz"
    if js.exists() and npz.exists():
        z = np.load(npz)
        counters = json.loads(js.read_text(encoding="utf-8"))
        counters["exit_code"] = rc
        return _RemoteNode(z["node_tick"], z["node_v"], counters)
    tail = err.decode(errors="replace").strip().splitlines()[-3:] if err else []
    return _RemoteNode([], [], {"exit_code": rc, "died": True, "stderr_tail": tail})
