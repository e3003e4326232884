"""The controller node as its own OS process, connected over :class:`rcrid.hil.socketbus.SocketBus`.

Started by :func:`rcrid.hil.remote.run_socket`, it loads the DBC, the controller and the
reference from files, connects to the target on 127.0.0.1, runs the node on its bus's
Notifier thread with the node's sensor watchdog checked from the main thread, and exits
when the target closes the connection, writing the node's counters and log to ``--out``.
``--die-after N`` is fault injection: ``os._exit`` right after the ``N+1``-th sensor set.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time

import numpy as np

__all__ = ["load_process_spec", "main", "save_process_spec"]


def save_process_spec(path, sys_d=None, *, Ty=None, Tu=None, c_library=None) -> None:
    """Write the controller process' spec file (npz): what it steps, with the decouplers.

    This is the process' own format, not the controller file of
    :func:`rcrid.ctrlio.save_controller` (a continuous-time controller with metadata).

    Either a discrete StateSpace ``sys_d`` (stepped by
    :class:`rcrid.hil.controller.StateSpaceController`) or ``c_library``, the argument of
    ``rcrid.codegen.cbinding.CController`` (the generated C controller).
    """
    data = {}
    if c_library is not None:
        data["c_library"] = np.array(str(c_library))
    else:
        data.update(A=np.atleast_2d(sys_d.A), B=np.atleast_2d(sys_d.B),
                    C=np.atleast_2d(sys_d.C), D=np.atleast_2d(sys_d.D), dt=float(sys_d.dt))
    if Ty is not None:
        data["Ty"] = np.asarray(Ty, float)
    if Tu is not None:
        data["Tu"] = np.asarray(Tu, float)
    np.savez(path, **data)


def load_process_spec(path):
    """Inverse of :func:`save_process_spec`: a ControllerStep."""
    from types import SimpleNamespace

    from rcrid.hil.controller import CControllerStep, MappedController, StateSpaceController

    z = np.load(path, allow_pickle=False)
    if "c_library" in z:
        from rcrid.codegen.cbinding import CController

        inner = CControllerStep(CController(str(z["c_library"])))
    else:
        # a plain namespace: python-control is not needed (and slow to import) in the process
        sys_d = SimpleNamespace(A=z["A"], B=z["B"], C=z["C"], D=z["D"], dt=float(z["dt"]))
        inner = StateSpaceController(sys_d)
    Ty = z["Ty"] if "Ty" in z else None
    Tu = z["Tu"] if "Tu" in z else None
    return inner if Ty is None and Tu is None else MappedController(inner, Ty=Ty, Tu=Tu)


def main(argv=None) -> int:
    """Entry point of the controller-node process; return its exit status."""
    ap = argparse.ArgumentParser(prog="python -m rcrid.hil.ctrlproc")
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--dbc", required=True)
    ap.add_argument("--controller", required=True)
    ap.add_argument("--reference", required=True)
    ap.add_argument("--Ts", type=float, required=True)
    ap.add_argument("--wd-timeout-s", type=float, required=True)
    ap.add_argument("--wd-recover", type=int, default=5)
    ap.add_argument("--hb-period", type=int, default=100)
    ap.add_argument("--die-after", type=int, default=None)
    ap.add_argument("--stall-at", type=int, default=None)
    ap.add_argument("--stall-s", type=float, default=0.0)
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)

    import can
    from rcrid.hil.controller import StallingController
    from rcrid.hil.dbc import load_dbc
    from rcrid.hil.layout import HILCodec
    from rcrid.hil.node import ControllerNode
    from rcrid.hil.socketbus import LOOPBACK, SocketBus

    codec = HILCodec(load_dbc(a.dbc))
    ctrl = load_process_spec(a.controller)
    if a.stall_at is not None:
        ctrl = StallingController(ctrl, a.stall_at, a.stall_s)
    ref = np.load(a.reference)
    bus = SocketBus(f"{LOOPBACK}:{a.port}", role="client", connect_timeout=30.0)
    node = ControllerNode(ctrl, codec, bus, ref, a.Ts, wd_timeout_s=a.wd_timeout_s,
                          wd_recover=a.wd_recover, hb_period=a.hb_period,
                          clock=time.perf_counter, die_after=a.die_after,
                          on_die=lambda: os._exit(17))
    # no cyclic GC pauses while serving (see hil.runner.gc_paused)
    import gc

    gc.collect()
    gc.freeze()
    gc.disable()
    node.warm_up()
    notifier = can.Notifier(bus, [node], timeout=0.05)
    node.announce()  # ready: the target starts ticking when it sees this heartbeat
    stop = threading.Event()
    period = max(a.wd_timeout_s / 2, 1e-3)
    try:
        while not bus.peer_closed and not stop.wait(period):
            with node._lock:
                node.poll(time.perf_counter())
    finally:
        notifier.stop()
        bus.shutdown()
    if a.out:
        np.savez(a.out + ".npz", node_tick=np.asarray(node.log_tick, np.int64),
                 node_v=np.asarray(node.log_v, float).reshape(len(node.log_v), codec.n_act))
        with open(a.out + ".json", "w", encoding="utf-8") as f:
            json.dump(node.counters(), f)
    return 0


if __name__ == "__main__":  # pragma: no cover - separate process
    sys.exit(main())
