"""Socket transport: controller node in its own OS process on 127.0.0.1; socketcan check."""

from __future__ import annotations

import os

import can
import control
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rcrid.hil.controller import StateSpaceController
from rcrid.hil.dbc import HILSignals
from rcrid.hil.plant import ZOHPlant
from rcrid.hil.remote import run_socket
from rcrid.hil.runner import HILConfig, run_lockstep
from rcrid.hil.socketbus import SocketBus
from rcrid.hil.target import RUN, SAFE

from rcrid.controllers import experimental_controller
from rcrid.errors import HILError
from rcrid.plants import three_mass

TS = 1e-4
WD = 10


@pytest.fixture(scope="module")
def sys():
    P = three_mass() * 10.0
    Cd = control.sample_system(experimental_controller(20.0, P), TS, method="tustin")
    n = 800
    r = np.zeros((n, 1))
    r[100:, 0] = 1e-4
    return P, Cd, r, n


def test_socketbus_roundtrip_and_loopback_only():
    with pytest.raises(HILError, match="loopback"):
        SocketBus("0.0.0.0:0", role="server")
    with pytest.raises(HILError, match="loopback"):
        SocketBus("239.0.0.1:5000", role="client")
    srv = SocketBus("127.0.0.1:0", role="server")
    cli = SocketBus(f"127.0.0.1:{srv.port}", role="client")
    srv.accept(timeout=5)
    msgs = [can.Message(arbitration_id=0x110 + i, data=bytes(range(i, i + 8)), is_extended_id=False,
                        timestamp=1.5 + i) for i in range(5)]
    msgs.append(can.Message(arbitration_id=0x150, data=bytes(range(64)), is_fd=True,
                            bitrate_switch=True, is_extended_id=False))
    for m in msgs:
        cli.send(m)
    got = [srv.recv(2.0) for _ in msgs]
    for a, b in zip(msgs, got, strict=True):
        assert b.arbitration_id == a.arbitration_id and bytes(b.data) == bytes(a.data)
        assert b.is_fd == a.is_fd and b.bitrate_switch == a.bitrate_switch
        assert b.timestamp == a.timestamp
    cli.shutdown()
    with pytest.raises(can.CanOperationError, match="peer closed"):
        srv.recv(2.0)
    assert srv.peer_closed and srv.recv(0.01) is None
    with pytest.raises(can.CanOperationError):
        srv.send(msgs[0])
    srv.shutdown()


def test_socket_lockstep_equals_virtual_lockstep(sys):
    P, Cd, r, n = sys
    cfg = HILConfig(Ts=TS, n_ticks=n, quant=1e-9)
    a = run_socket(ZOHPlant(P, TS), Cd, HILSignals.default(1, 1), r, cfg, mode="lockstep")
    b = run_lockstep(ZOHPlant(P, TS), StateSpaceController(Cd, TS), HILSignals.default(1, 1),
                     r, cfg)
    assert a.timing["controller_exit_code"] == 0 and a.timing["reply_timeouts"] == 0
    np.testing.assert_array_equal(a.y, b.y)
    np.testing.assert_array_equal(a.v, b.v)
    np.testing.assert_array_equal(a.node_tick, b.node_tick)
    np.testing.assert_array_equal(a.node_v, b.node_v)
    assert a.target["missed"] == 0 and a.node["sets"] == n


def test_controller_process_dies(sys):
    P, Cd, r, n = sys
    cfg = HILConfig(Ts=TS, n_ticks=n, quant=1e-9, wd_timeout=WD, wd_recover=5,
                    reply_timeout_s=2.0)
    die = 300
    res = run_socket(ZOHPlant(P, TS), Cd, HILSignals.default(1, 1), r, cfg, mode="lockstep",
                     die_after=die)
    tm, tg = res.timing, res.target
    assert tm["controller_exit_code"] == 17 and tm["peer_closed"]
    assert res.node.get("died")
    # replies 0..die-1 were applied at ticks 1..die; then nothing
    assert tg["applied"] == die
    assert tg["missed"] == n - 1 - die
    assert tg["wd_trips"] == 1 and tg["state"] == "safe"
    trip = die + WD
    assert np.all(res.state[:trip] == RUN) and np.all(res.state[trip:] == SAFE)
    assert np.all(res.v[trip:] == 0.0)
    assert tg["safe_ticks"] == n - trip
    assert tg["send_errors"] > 0  # the target kept ticking with the link down


def test_socketcan_vcan():
    if not os.path.exists("/sys/class/net/vcan0"):
        pytest.skip("no vcan0 interface on this machine (needs the vcan kernel module)")
    bus = can.Bus(interface="socketcan", channel="vcan0")  # pragma: no cover - needs vcan
    bus.shutdown()


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 0x7FF), st.binary(min_size=0, max_size=64),
                          st.booleans()), min_size=1, max_size=12),
       st.lists(st.integers(1, 40), min_size=1, max_size=30))
def test_socketbus_parser_reassembles_any_tcp_segmentation(frames, cuts):
    """Records split at arbitrary byte boundaries (TCP segments) decode to the same frames."""
    import struct

    from rcrid.hil.socketbus import _LEN, _REC

    stream = b""
    for fid, data, fd in frames:
        rec = _REC.pack(fid, 2 if fd else 0, len(data), 0.25) + data
        stream += struct.pack("<H", len(rec)) + rec
    assert _LEN.size == 2
    bus = SocketBus.__new__(SocketBus)  # parser state only, no socket
    bus._buf, bus._frames = bytearray(), __import__("collections").deque()
    bus.channel_info = "test"
    pos, i = 0, 0
    while pos < len(stream):
        step = cuts[i % len(cuts)]
        bus._buf += stream[pos:pos + step]
        bus._parse_buffer()
        pos += step
        i += 1
    got = list(bus._frames)
    assert len(got) == len(frames) and not bus._buf
    for (fid, data, fd), m in zip(frames, got, strict=True):
        assert m.arbitration_id == fid and bytes(m.data) == data and m.is_fd == fd
        assert m.timestamp == 0.25


def test_realtime_priority_and_gc_pause_restore_state():
    import gc

    from rcrid.hil.runner import gc_paused, realtime_priority

    before = os.sched_getscheduler(0)
    with realtime_priority(None) as rt:
        assert not rt.active and os.sched_getscheduler(0) == before
    with realtime_priority(1) as rt:
        if rt.active:
            assert os.sched_getscheduler(0) == os.SCHED_FIFO
    assert os.sched_getscheduler(0) == before
    was = gc.isenabled()
    with gc_paused():
        assert not gc.isenabled()
    assert gc.isenabled() == was


def test_controller_process_that_dies_before_connecting_fails_at_once(sys, tmp_path,
                                                                   monkeypatch):
    """A child that exits before it connects is detected by polling it while waiting in
    accept: the error names its exit status and the tail of its stderr, long before the
    connect timeout."""
    import tempfile
    import time

    systmp = tmp_path / "systmp"
    systmp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(systmp))
    P, Cd, r, n = sys
    cfg = HILConfig(Ts=TS, n_ticks=n)
    bad = {"c_library": str(tmp_path / "libmissing.so")}  # the child fails loading it
    t0 = time.monotonic()
    with pytest.raises(HILError, match=r"exit status 1") as ei:
        run_socket(ZOHPlant(P, TS), bad, HILSignals.default(1, 1), r, cfg, mode="lockstep",
                   connect_timeout=60.0)
    assert time.monotonic() - t0 < 30.0
    msg = str(ei.value)
    assert "libmissing.so" in msg and "before connecting" in msg
    assert "\n" not in msg  # one line
    assert list(systmp.iterdir()) == []  # the process' files are gone also on error
