"""Fault injection: every fault is counted, rejected frames are never applied."""

from __future__ import annotations

import control
import numpy as np
import pytest
from rcrid.hil.controller import StateSpaceController
from rcrid.hil.dbc import ACT_BASE, SEN_BASE, HILSignals
from rcrid.hil.plant import ZOHPlant
from rcrid.hil.reference import reference_loop
from rcrid.hil.runner import HILConfig, run_lockstep
from rcrid.hil.target import RUN, SAFE

from rcrid.controllers import experimental_controller
from rcrid.plants import three_mass
from rcrid.sim.reference import StateSpaceStepper

TS = 1e-4
LSB = 10.0 / 32767
N = 1500
WD, REC = 10, 5


@pytest.fixture(scope="module")
def sys():
    P = three_mass() * 10.0
    Cd = control.sample_system(experimental_controller(20.0, P), TS, method="tustin")
    r = np.zeros((N, 1))
    r[100:, 0] = 1e-4
    return P, Cd, r


def run(sys, **kw):
    P, Cd, r = sys
    cfg = HILConfig(Ts=TS, n_ticks=N, quant=1e-9, wd_timeout=WD, wd_recover=REC)
    return run_lockstep(ZOHPlant(P, TS), StateSpaceController(Cd, TS), HILSignals.default(1, 1),
                        r, cfg, **kw)


def ref(sys, hold=()):
    P, Cd, r = sys
    return reference_loop(P, StateSpaceStepper(Cd), r, TS, N, quant=1e-9, u_lsb=LSB, hold=hold)


def act(**kw):
    return {"ids": [ACT_BASE], "seed": 11, **kw}


def _lost_replies(res, kind):
    """Ticks whose reply frame got fault ``kind`` (actuator frame i answers sensor set i)."""
    return [ev[0] for ev in res.faults["actuator"]["events"] if ev[1] == kind]


@pytest.mark.parametrize("p", [0.01, 0.10])
def test_dropped_actuator_frames(sys, p):
    res = run(sys, act_faults=act(rates={"drop": p}))
    dropped = _lost_replies(res, "drop")
    assert res.faults["actuator"]["injected"]["drop"] == len(dropped)
    assert abs(len(dropped) - p * N) < 5 * np.sqrt(p * N) + 2
    tg = res.target
    assert tg["missed"] == len(dropped)
    assert tg["wd_trips"] == 0 and tg["state"] == "run"
    assert tg["applied"] == N - 1 - len(dropped)
    assert tg["gaps"] == len([d for d in dropped if d < N - 1])  # counter skips seen by E2E
    # a lost reply holds the previous output: identical to the reference with those holds
    y, s, v = ref(sys, hold=dropped)
    np.testing.assert_array_equal(res.v, v)
    np.testing.assert_array_equal(res.y, y)
    assert not res.new[np.asarray(dropped) + 1].any()


def test_dropped_sensor_frames(sys):
    res = run(sys, sen_faults={"ids": [SEN_BASE], "seed": 2, "rates": {"drop": 0.05}})
    dropped = [ev[0] for ev in res.faults["sensor"]["events"]]
    assert res.target["missed"] == len(dropped) > 20
    assert res.node["sets"] == N - len(dropped)
    np.testing.assert_array_equal(np.setdiff1d(np.arange(N), res.node_tick), dropped)
    # the node's controller skipped those samples; the target held the output
    assert res.target["wd_trips"] == 0


def test_duplicated_frames_change_nothing(sys):
    base = run(sys)
    res = run(sys, act_faults=act(rates={"duplicate": 0.05}))
    n = res.faults["actuator"]["injected"]["duplicate"]
    assert n > 30
    assert res.target["stale"] == n
    assert res.target["missed"] == 0
    np.testing.assert_array_equal(res.v, base.v)
    np.testing.assert_array_equal(res.y, base.y)


def test_reordered_frames(sys):
    at = [200, 400, 777]
    res = run(sys, act_faults=act(at={"reorder": at}))
    # frame k arrives after frame k+1: tick k+1 misses it, then it is older than k+1 -> stale
    assert res.target["missed"] == len(at)
    assert res.target["stale"] == len(at)
    y, s, v = ref(sys, hold=at)
    np.testing.assert_array_equal(res.v, v)


def test_delayed_frames(sys):
    at = [300, 900]
    res = run(sys, act_faults=act(at={"delay": at}, delay_frames=3))
    assert res.target["missed"] == len(at)
    assert res.target["stale"] == len(at)  # arrives after three newer frames
    y, s, v = ref(sys, hold=at)
    np.testing.assert_array_equal(res.v, v)


def test_delayed_frame_after_losses_is_late(sys):
    # frame 300 delayed by 3 frames while 301..303 are dropped: it is the newest frame when
    # it arrives (fresh for E2E) but answers an old sensor set -> late, not applied
    res = run(sys, act_faults=act(at={"delay": [300], "drop": [301, 302, 303]}, delay_frames=3))
    assert res.target["late"] == 1 and res.target["stale"] == 0
    assert res.target["missed"] == 4
    y, s, v = ref(sys, hold=[300, 301, 302, 303])
    np.testing.assert_array_equal(res.v, v)


def test_corrupt_crc_rejected(sys):
    res = run(sys, act_faults=act(rates={"corrupt": 0.03}))
    bad = _lost_replies(res, "corrupt")
    assert len(bad) > 20
    assert res.target["crc_errors"] == len(bad)
    assert res.target["missed"] == len(bad)
    y, s, v = ref(sys, hold=bad)
    np.testing.assert_array_equal(res.v, v)


def test_stale_alive_counter_rejected(sys):
    res = run(sys, act_faults=act(rates={"stale": 0.03}))
    bad = _lost_replies(res, "stale")
    assert len(bad) > 20
    assert res.target["stale"] == len(bad)
    assert res.target["crc_errors"] == 0
    assert res.target["missed"] == len(bad)
    y, s, v = ref(sys, hold=bad)
    np.testing.assert_array_equal(res.v, v)


def test_corrupt_sensor_frames_counted_by_node(sys):
    res = run(sys, sen_faults={"ids": [SEN_BASE], "seed": 4, "rates": {"corrupt": 0.02}})
    n = res.faults["sensor"]["injected"]["corrupt"]
    assert n > 10 and res.node["crc_errors"] == n
    assert res.target["missed"] == n


def test_controller_stall_50_ticks(sys):
    s0, n = 500, 50
    res = run(sys, stall=(s0, n))
    tg = res.target
    assert res.node["overruns"] == n
    assert tg["missed"] == n
    assert tg["wd_trips"] == 1 and tg["state"] == "run"
    # replies to sets s0..s0+n-1 are missing at ticks s0+1..s0+n; the 10th miss trips
    trip = s0 + WD
    assert np.all(res.state[:trip] == RUN)
    assert np.all(res.state[trip:s0 + n + REC] == SAFE)
    assert np.all(res.v[trip:s0 + n + REC] == 0.0)
    # recovery after REC good sets (ticks s0+n+1 .. s0+n+REC), the last one applied
    assert res.state[s0 + n + REC] == RUN and res.new[s0 + n + REC]
    assert tg["safe_ticks"] == s0 + n + REC - trip
    assert np.all(res.state[s0 + n + REC:] == RUN)


def test_sensor_outage_trips_both_watchdogs(sys):
    out = list(range(600, 640))  # 40 ticks without sensor frames (4 ms)
    res = run(sys, sen_faults={"ids": [SEN_BASE], "at": {"drop": out}})
    nd = res.node
    assert nd["wd_trips"] == 1 and nd["resets"] == 2  # reset on trip and on recovery
    assert nd["state"] == "run"
    assert res.target["wd_trips"] == 1
    assert res.target["state"] == "run"
    # the node resumed only after REC good sensor sets; the target after REC more replies
    first_reply = res.node_tick[res.node_tick > 600].min()
    assert first_reply == 640 + REC - 1
    assert res.state[-1] == RUN and res.target["safe_ticks"] > 0


def test_status_and_heartbeat_frames_carry_counters(sys):
    res = run(sys, act_faults=act(at={"corrupt": [50, 60]}))
    db = __import__("rcrid.hil.dbc", fromlist=["load_dbc"]).load_dbc(res.dbc_text)
    pages = {}
    for m in res.traffic:
        if m.arbitration_id == 0x708:
            dec = db.decode_message(0x708, bytes(m.data), decode_choices=False)
            pages[dec["PAGE"]] = dec
        if m.arbitration_id == 0x701:
            hb = db.decode_message(0x701, bytes(m.data), decode_choices=False)
    assert pages[1]["CRC_ERRORS"] == 2
    assert pages[2]["MISSED"] == 2
    assert pages[0]["STATE"] == RUN
    assert hb["HB_TGT_TICK"] == (N - 1) // 100 * 100
    assert res.target["hb_ctrl_seen"] == N // 100 and res.target["hb_ctrl_bad"] == 0


def test_node_recovery_count_restarts_on_a_renewed_outage(sys):
    out = list(range(600, 640)) + list(range(642, 671))  # sets 640, 641 get through
    res = run(sys, sen_faults={"ids": [SEN_BASE], "at": {"drop": out}})
    nd = res.node
    assert nd["wd_trips"] == 1 and nd["state"] == "run"
    # 640 and 641 counted towards recovery, then the second outage reset the count
    assert res.node_tick[res.node_tick > 600].min() == 671 + REC - 1
