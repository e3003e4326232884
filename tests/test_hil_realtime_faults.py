"""Fault injection under real time: the compiled nodes at 10 kHz wall-clock, two processes.

Each fault is injected as a burst on the actuator frames (or the sensor frames, or as a
controller that stalls, hangs or dies), long enough to trip the watchdog. Whatever the
machine's timing, the burst makes every reply of its ticks invalid, so the checks do not
depend on timing: the documented counter of the kind counts the burst, the target is in
the safe state (0 V) at the ``watchdog_ticks``-th tick of consecutive misses, and after
the burst it returns to run. Every tick is logged (one row per tick, every sensor frame in
the CAN log).

The runs ask for SCHED_FIFO (used where the OS permits). Without it a loaded machine may
miss so many 100 us deadlines that the target never collects ``recover_frames`` on-time
replies in a row; the recovery check is then skipped with that reason (the counter and
safe-state checks still run).
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
RATE = 10000.0
DUR = 0.3  # 3000 ticks
N_BURST = 40
ACT_IDS = range(0x110, 0x150)
SEN_IDS = range(0x150, 0x190)

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    from rcrid.cases import setup_for_study
    from rcrid.study import load_study

    st = load_study(ROOT / "studies" / "three_mass_3p5hz.toml")
    wd = tmp_path_factory.mktemp("rtf")
    return st, setup_for_study(st, wd / "setup", versions=(2,)), wd


def _run(study, tmp_path, **kw):
    from rcrid.hil.compiled import run_compiled_wallclock
    from rcrid.hil.rehearsal import study_run_args

    st, setup, wd = study
    args, akw = study_run_args(st, setup, wd / "c", duration_s=DUR, rate_hz=RATE,
                               rt_priority=20)
    return run_compiled_wallclock(*args, **akw, **kw, build_dir=tmp_path), st


def _first_safe_after(res, k):
    safe = np.flatnonzero(res.state[k:] == 2)
    assert safe.size, "the target never entered the safe state"
    return k + int(safe[0])


def _check_logged(res):
    n = int(round(DUR * RATE))
    assert res.n_ticks == n and res.state.shape == (n,) and res.v.shape == (n, 1)
    sensor = [m for m in res.traffic if m.arbitration_id in SEN_IDS]
    assert len(sensor) == n  # one sensor frame per tick, each in the log


def _check_safe_and_recovery(res, st, k_from):
    """Safe exactly at the watchdog_ticks-th consecutive tick without a reply (a tick in
    run without a new command is a miss), 0 V while safe, back in run after the burst."""
    wdt = st.hil.watchdog_ticks
    s0 = _first_safe_after(res, k_from)
    assert np.all(res.state[s0 - wdt:s0] == 1)
    assert not res.new[s0 - wdt + 1:s0 + 1].any()
    assert np.all(res.v[res.state == 2] == 0.0)
    assert res.target["wd_trips"] >= 1 and res.target["safe_ticks"] >= 1
    if not res.timing.get("rt_priority"):
        pytest.skip("SCHED_FIFO refused: recovery at 10 kHz not checked on a loaded machine")
    back = np.flatnonzero(res.state[s0:] == 1)
    assert back.size, "the target did not return to run"
    r0 = s0 + int(back[0])
    assert res.new[r0]  # leaving safe applies the recover_frames-th good reply at once


@pytest.mark.parametrize("kind,counter", [("drop", "missed"), ("corrupt", "crc_errors"),
                                          ("stale", "stale"), ("delay", "late"),
                                          ("reorder", "late")])
def test_actuator_fault_burst_at_10khz(study, tmp_path, kind, counter):
    """A burst of N_BURST faulty replies: the kind's counter, safe state, recovery."""
    k0 = 1000
    res, st = _run(study, tmp_path, act_faults={"at": {kind: range(k0, k0 + N_BURST)},
                                                "ids": ACT_IDS})
    _check_logged(res)
    assert res.faults["actuator"]["injected"][kind] == N_BURST
    tg = res.target
    if kind == "corrupt":  # nothing else makes a CRC error
        assert tg["crc_errors"] == N_BURST
    elif kind == "stale":
        # the target re-synchronizes its alive counters when it goes safe: the next stale
        # frame is accepted once (its old command is not applied while safe)
        assert N_BURST - 2 <= tg["stale"] <= N_BURST
    elif kind in ("delay", "reorder"):
        # a held reply arrives after newer ones were accepted (stale) or after its tick
        # (late); never applied
        assert tg["late"] + tg["stale"] >= N_BURST - 3
    assert tg[counter] >= (N_BURST - 3 if kind in ("delay", "reorder") else 1)
    assert tg["missed"] >= N_BURST
    _check_safe_and_recovery(res, st, 500)


def test_duplicated_replies_at_10khz_change_nothing_but_the_stale_counter(study, tmp_path):
    k0 = 1000
    res, _ = _run(study, tmp_path, act_faults={"at": {"duplicate": range(k0, k0 + N_BURST)},
                                               "ids": ACT_IDS})
    _check_logged(res)
    assert res.faults["actuator"]["injected"]["duplicate"] == N_BURST
    assert res.target["stale"] == N_BURST and res.target["crc_errors"] == 0


def test_sensor_frames_dropped_at_10khz_trip_both_watchdogs(study, tmp_path):
    k0 = 1000
    res, st = _run(study, tmp_path, sen_faults={"at": {"drop": range(k0, k0 + N_BURST)},
                                                "ids": SEN_IDS})
    assert res.faults["sensor"]["injected"]["drop"] == N_BURST
    _check_logged(res)  # the log has what the target sent, before the link dropped it
    assert res.node["wd_trips"] >= 1 and res.node["resets"] >= 1
    _check_safe_and_recovery(res, st, k0)


def test_stalled_controller_at_10khz(study, tmp_path):
    """The controller computes nothing for N_BURST sensor sets (counted in its overruns)."""
    k0 = 1000
    res, st = _run(study, tmp_path, stall=(k0, N_BURST))
    _check_logged(res)
    assert res.node["overruns"] == N_BURST
    _check_safe_and_recovery(res, st, k0)


def test_hung_controller_process_at_10khz(study, tmp_path):
    """The controller process is stopped (SIGSTOP) for 20 ms (200 ticks), then resumes
    with a backlog of old sensor sets: its replies come too late and are never applied."""
    res, st = _run(study, tmp_path, pause_controller=(0.08, 0.02))
    _check_logged(res)
    assert res.target["missed"] >= 150
    _check_safe_and_recovery(res, st, 0)


def test_killed_controller_process_at_10khz(study, tmp_path):
    """The controller process dies (SIGKILL) after 1000 sets; a new one is started 20 ms
    later: safe at the watchdog_ticks-th tick without a reply, run again with the new one."""
    res, st = _run(study, tmp_path, kill_after_sets=1000, restart_after_s=0.02)
    _check_logged(res)
    assert res.node["killed_exit"] == -9 and res.node["processes"] == 2
    _check_safe_and_recovery(res, st, 900)
