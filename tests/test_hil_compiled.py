"""Compiled HIL nodes (``hil.compiled``): bit-identical to the Python nodes in lock-step.

The Python target emulator and controller node are the reference; the compiled nodes
(generated C, plant FMU through dlopen, the generated C controller) must reproduce every
logged tick, every counter, every fault event and every logged frame exactly, on the
three-mass and reticle studies, with faults of every kind.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from rcrid.hil.faults import FAULT_KINDS
from rcrid.hil.record import replay, save_result
from rcrid.hil.rehearsal import rehearse

from rcrid.errors import InputError

ROOT = Path(__file__).resolve().parent.parent
DUR = 0.05  # 500 ticks

pytestmark = pytest.mark.skipif(__import__("shutil").which("gcc") is None, reason="needs gcc")


@pytest.fixture(scope="module")
def studies(tmp_path_factory):
    from rcrid.cases import setup_for_study
    from rcrid.study import load_study

    out = {}
    for name in ("three_mass_3p5hz", "reticle_stage"):
        st = load_study(ROOT / "studies" / f"{name}.toml")
        wd = tmp_path_factory.mktemp(name)
        out[name] = (st, setup_for_study(st, wd / "setup", versions=(2,)), wd)
    return out


ACT_AT = {"drop": [40, 41], "duplicate": [60], "corrupt": [80], "stale": [100],
          "reorder": [120], "delay": [140]}
SEN_AT = {"drop": [200], "corrupt": [215], "duplicate": [230], "stale": [245],
          "reorder": [260], "delay": [275]}


def _bits(a):
    a = np.ascontiguousarray(a)
    return a.view(np.uint8) if a.dtype.kind == "f" else a


def _assert_identical(a, b):
    for f in ("t", "y", "s", "v", "state", "new", "r", "node_tick", "node_v"):
        x, y = getattr(a, f), getattr(b, f)
        assert x.shape == y.shape, f
        assert np.array_equal(_bits(x), _bits(y)), f"{f} differs at " \
            f"{np.flatnonzero((x != y).reshape(len(x), -1).any(1))[:5]}"
    assert a.target == b.target
    assert a.node == b.node
    assert a.faults == b.faults
    ta = [(m.timestamp, m.arbitration_id, bytes(m.data), m.is_fd) for m in a.traffic]
    tb = [(m.timestamp, m.arbitration_id, bytes(m.data), m.is_fd) for m in b.traffic]
    assert ta == tb
    assert b.transport == "compiled" and b.timing["nodes"] == "compiled"


@pytest.mark.parametrize("name,fd", [("three_mass_3p5hz", None), ("reticle_stage", None),
                                     ("reticle_stage", False)])
@pytest.mark.parametrize("faulty", [False, True], ids=["clean", "faults"])
def test_compiled_lockstep_is_bit_identical_to_python_nodes(studies, name, fd, faulty):
    st, setup, wd = studies[name]
    kw = dict(act_faults={"at": ACT_AT}, sen_faults={"at": SEN_AT, "seed": 3},
              stall=(350, 25)) if faulty else {}
    tag = f"{fd}{faulty}"
    a = rehearse(st, setup, wd / f"py{tag}", duration_s=DUR, fd=fd, **kw)
    b = rehearse(st, setup, wd / f"c{tag}", duration_s=DUR, fd=fd, nodes="compiled", **kw)
    _assert_identical(a, b)
    if faulty:
        assert b.faults["actuator"]["injected"] == {k: len(v) for k, v in ACT_AT.items()}
        assert b.faults["sensor"]["injected"] == {k: len(v) for k, v in SEN_AT.items()}
        assert b.node["overruns"] == 25 and b.target["wd_trips"] == 1
        assert b.target["crc_errors"] >= 1 and b.node["crc_errors"] >= 1
        assert b.target["stale"] >= 2 and b.node["stale"] >= 2


def test_compiled_lockstep_seeded_rates_match(studies):
    """Seeded fault rates: the compiled nodes draw the same decisions per frame."""
    st, setup, wd = studies["three_mass_3p5hz"]
    rates = dict.fromkeys(FAULT_KINDS, 0.01)
    a = rehearse(st, setup, wd / "pyr", duration_s=DUR, fault_rates=rates, fault_seed=7)
    b = rehearse(st, setup, wd / "cr", duration_s=DUR, fault_rates=rates, fault_seed=7,
                 nodes="compiled")
    _assert_identical(a, b)
    assert sum(b.faults["actuator"]["injected"].values()) > 0


@pytest.mark.parametrize("kind,counter", [("corrupt", "crc_errors"), ("stale", "stale"),
                                          ("duplicate", "stale"), ("drop", "missed")])
def test_compiled_fault_gives_its_counter(studies, kind, counter):
    st, setup, wd = studies["three_mass_3p5hz"]
    at = [50, 150, 250]
    b = rehearse(st, setup, wd / f"c1{kind}", duration_s=DUR, nodes="compiled",
                 act_faults={"at": {kind: at}, "ids": range(0x110, 0x150)})
    assert b.target[counter] == len(at)
    assert b.target["wd_trips"] == 0 and b.target["state"] == "run"


@pytest.mark.parametrize("how", ["drop", "stall"])
def test_compiled_outage_safe_within_watchdog_then_recovery(studies, how):
    """A 30-tick outage (every actuator frame dropped, or a stalled controller): the
    target is safe (0 V) from exactly watchdog_ticks missed replies on, and back in run
    after recover_frames good replies; every tick is logged."""
    st, setup, wd = studies["three_mass_3p5hz"]
    wdt, rec = st.hil.watchdog_ticks, st.hil.recover_frames
    k0, n = 200, 30
    kw = ({"act_faults": {"at": {"drop": list(range(k0, k0 + n))},
                          "ids": range(0x110, 0x150)}} if how == "drop" else
          {"stall": (k0, n)})
    b = rehearse(st, setup, wd / f"co{how}", duration_s=DUR, nodes="compiled", **kw)
    a = rehearse(st, setup, wd / f"po{how}", duration_s=DUR, **kw)
    _assert_identical(a, b)
    safe = np.flatnonzero(b.state == 2)
    # replies of ticks k0..k0+n-1 are missing: missed from tick k0+1 on, safe at the
    # watchdog_ticks-th miss
    assert safe[0] == k0 + wdt
    assert np.all(b.v[safe] == 0.0)
    assert safe[-1] == k0 + n + rec - 1
    assert b.state[-1] == 1 and b.target["wd_trips"] == 1
    assert b.target["missed"] == n and b.n_ticks == int(round(DUR / setup.loop.Ts))


def test_compiled_logs_write_and_replay(studies, tmp_path):
    st, setup, wd = studies["three_mass_3p5hz"]
    b = rehearse(st, setup, wd / "clog", duration_s=DUR, nodes="compiled",
                 act_faults={"at": ACT_AT})
    paths = save_result(b, tmp_path, "blf")
    z = np.load(paths["npz"])
    assert np.array_equal(z["v"], b.v) and np.array_equal(z["y"], b.y)
    rp = replay(paths["traffic"], paths["dbc"], u_min=setup.loop.u_min,
                u_max=setup.loop.u_max, wd_timeout=st.hil.watchdog_ticks,
                wd_recover=st.hil.recover_frames)
    assert np.array_equal(rp["v"], b.v) and np.array_equal(rp["state"], b.state)
    assert b.timing["status_pages"]  # the node received and decoded status pages
    nodes_dir = wd / "clog" / "hil_nodes"
    assert sorted(p.name for p in nodes_dir.iterdir()) == ["hil_node", "hil_node.c",
                                                           "hil_node.key"]


def test_compiled_nodes_refuse_unsupported_modes(studies, tmp_path):
    st, setup, _ = studies["three_mass_3p5hz"]
    with pytest.raises(InputError, match="compiled"):
        rehearse(st, setup, tmp_path, duration_s=DUR, nodes="compiled", plant="python")
    with pytest.raises(InputError, match="compiled"):
        rehearse(st, setup, tmp_path, duration_s=DUR, nodes="compiled", controller="python")
    with pytest.raises(InputError, match="nodes"):
        rehearse(st, setup, tmp_path, duration_s=DUR, nodes="fpga")


def test_study_key_hil_nodes(tmp_path):
    from rcrid.study import load_study

    base = (ROOT / "studies" / "three_mass_3p5hz.toml").read_text()
    assert load_study(ROOT / "studies" / "three_mass_3p5hz.toml").hil.nodes == "python"
    p = tmp_path / "s.toml"
    body = base.replace("[hil]", "[hil]\nnodes = \"compiled\"") if "[hil]" in base else \
        base + "\n[hil]\nnodes = \"compiled\"\n"
    p.write_text(body)
    assert load_study(p).hil.nodes == "compiled"
    assert 'mode = "lockstep"' in body
    p.write_text(body.replace('mode = "lockstep"', 'mode = "wallclock"'))
    assert load_study(p).hil.mode == "wallclock"  # two processes at the study's real rate


def _wallclock_args(studies, name, dur, rate, rt_priority=None):
    from rcrid.hil.rehearsal import study_run_args

    st, setup, wd = studies[name]
    args, kw = study_run_args(st, setup, wd / f"cw{rate}", duration_s=dur, rate_hz=rate,
                              rt_priority=rt_priority)
    return args, kw, st


def test_compiled_wallclock_two_processes_over_udp(studies, tmp_path):
    """Target and controller node as two processes on 127.0.0.1 UDP at 10 kHz: every tick
    is logged, the replies are matched and timed; misses (this machine is shared) are
    held and counted, never applied late."""
    from rcrid.hil.compiled import run_compiled_wallclock

    args, kw, _ = _wallclock_args(studies, "three_mass_3p5hz", 0.1, 10000.0)
    res = run_compiled_wallclock(*args, **kw, build_dir=tmp_path)
    n = args[4].n_ticks
    assert res.n_ticks == n and res.transport == "udp" and res.state.shape == (n,)
    tg = res.target
    assert tg["applied"] > 0 and tg["applied"] + tg["missed"] <= n - 1
    assert res.timing["replies"] >= tg["applied"] and res.timing["latency_p50_us"] > 0
    assert res.node["sets"] > 0 and res.node["sent_sets"] == len(res.node_tick)
    assert res.traffic and {m.arbitration_id for m in res.traffic} >= {0x110, 0x150, 0x701}


def test_compiled_killed_controller_process_safe_then_recovery(studies, tmp_path):
    """The controller process dies (SIGKILL) after 500 sets and a new one is started:
    the target is safe (0 V) at the watchdog_ticks-th tick without a reply and returns to
    run with the new process."""
    from rcrid.hil.compiled import run_compiled_wallclock

    args, kw, st = _wallclock_args(studies, "three_mass_3p5hz", 0.2, 2000.0, rt_priority=20)
    res = run_compiled_wallclock(*args, **kw, kill_after_sets=500, restart_after_s=0.1,
                                 build_dir=tmp_path)
    wdt = st.hil.watchdog_ticks
    assert res.node["killed_exit"] == -9 and res.node["processes"] == 2
    assert res.state[500 + wdt] == 2
    assert np.all(res.v[res.state == 2] == 0.0)
    assert res.n_ticks == args[4].n_ticks and res.target["wd_trips"] >= 1
    if not res.timing.get("rt_priority"):
        pytest.skip("SCHED_FIFO refused: recovery not checked on a loaded machine")
    assert res.state[-1] == 1


def test_cli_hil_with_compiled_nodes(tmp_path, monkeypatch):
    """`rcrid hil` on a study with hil.nodes = "compiled": the log, signals and summary
    written from what the C nodes recorded, nothing left in the system temp directory
    (equality with the Python nodes is tested above through the same rehearse call)."""
    import json
    import tempfile

    from rcrid.cli import main

    systmp = tmp_path / "systmp"
    systmp.mkdir()
    monkeypatch.setenv("TMPDIR", str(systmp))
    monkeypatch.setattr(tempfile, "tempdir", str(systmp))
    base = (ROOT / "studies" / "three_mass_3p5hz.toml").read_text()
    body = base.replace("[hil]", "[hil]\nnodes = \"compiled\"") if "[hil]" in base else \
        base + "\n[hil]\nnodes = \"compiled\"\n"
    pc = tmp_path / "c.toml"
    pc.write_text(body)
    out = tmp_path / "oc"
    assert main(["--quiet", "hil", str(pc), "--out", str(out), "--duration", "0.03"]) == 0
    b = np.load(out / "artifacts" / "hil" / "signals.npz")
    assert b["v"].shape == (300, 1) and b["node_v"].shape == (300, 1) and np.all(b["state"] == 1)
    rp = replay(out / "artifacts" / "hil" / "traffic.blf", out / "artifacts" / "hil" / "hil.dbc")
    assert np.array_equal(rp["v"], b["v"])
    h = json.loads((out / "results.json").read_text())["hil"]
    assert h["transport"] == "compiled"
    assert list(systmp.iterdir()) == []


def test_compiled_wallclock_faults_are_counted(studies, tmp_path):
    """Faults in the two-process wall-clock path at 10 kHz: every corrupted frame is
    rejected and counted by its receiver, a dropped reply is never applied."""
    from rcrid.hil.compiled import run_compiled_wallclock

    args, kw, _ = _wallclock_args(studies, "three_mass_3p5hz", 0.1, 10000.0)
    act = {"at": {"corrupt": [100, 300, 500], "drop": [200, 400]},
           "ids": range(0x110, 0x150)}
    sen = {"at": {"corrupt": [150, 350]}, "ids": range(0x150, 0x190)}
    res = run_compiled_wallclock(*args, **kw, act_faults=act, sen_faults=sen,
                                 build_dir=tmp_path)
    assert res.faults["actuator"]["injected"]["corrupt"] == 3
    assert res.faults["actuator"]["injected"]["drop"] == 2
    assert res.target["crc_errors"] == 3 and res.node["crc_errors"] == 2
    assert res.target["missed"] >= 2 + 2  # two dropped replies, two unanswered sensor sets


@pytest.mark.parametrize("name", ["three_mass_3p5hz", "reticle_stage"])
def test_compiled_udp_lockstep_equals_in_process(studies, tmp_path, name):
    """Lock-step with the compiled nodes as two processes over 127.0.0.1 UDP (tick
    markers) gives the in-process compiled run bit for bit, faults included."""
    from rcrid.hil.compiled import run_compiled_lockstep, run_compiled_udp_lockstep
    from rcrid.hil.rehearsal import study_run_args

    st, setup, wd = studies[name]
    args, kw = study_run_args(st, setup, wd / "cu", duration_s=DUR)
    fk = dict(act_faults={"at": ACT_AT}, sen_faults={"at": SEN_AT})
    a = run_compiled_lockstep(*args, **kw, **fk, build_dir=tmp_path / "a")
    b = run_compiled_udp_lockstep(*args, **kw, **fk, build_dir=tmp_path / "b")
    for f in ("y", "s", "v", "state", "new", "node_tick", "node_v"):
        assert np.array_equal(_bits(getattr(a, f)), _bits(getattr(b, f))), f
    assert a.target == b.target
    assert {k: b.node[k] for k in a.node if k != "errors"} == \
        {k: v for k, v in a.node.items() if k != "errors"}
    assert {s: f["injected"] for s, f in a.faults.items()} == \
        {s: f["injected"] for s, f in b.faults.items()}
    ta = [(m.timestamp, m.arbitration_id, bytes(m.data)) for m in a.traffic]
    assert ta == [(m.timestamp, m.arbitration_id, bytes(m.data)) for m in b.traffic]
    assert b.transport == "udp" and b.mode == "lockstep"


def test_compiled_dac_clamp_and_saturation_counters(tmp_path):
    """A move fast enough to drive the actuator onto its rails: the DAC outputs at the
    rails and the rail counters are bit-identical to the Python nodes (the generated
    controller clamps to the actuator range itself, so no frame value is clamped)."""
    from rcrid.cases import setup_for_study
    from rcrid.study import load_study

    text = (ROOT / "studies" / "three_mass_3p5hz.toml").read_text()
    text = text.replace("move_m = 1e-3", "move_m = 0.3").replace("move_time_s = 0.5",
                                                                  "move_time_s = 0.01")
    p = tmp_path / "fast.toml"
    p.write_text(text)
    st = load_study(p)
    setup = setup_for_study(st, tmp_path / "setup", versions=(2,))
    a = rehearse(st, setup, tmp_path / "py", duration_s=DUR)
    b = rehearse(st, setup, tmp_path / "c", duration_s=DUR, nodes="compiled")
    _assert_identical(a, b)
    assert b.target["sat_counts"][0] > 0 and b.node["clamp_counts"] == [0]
    assert np.abs(b.v).max() == pytest.approx(10.0)


def test_compiled_nodes_run_a_float32_controller_like_the_python_nodes(tmp_path):
    """A float32 deployment compiles into the nodes and equals the Python nodes bit for bit."""
    from rcrid.cases import setup_for_study
    from rcrid.study import load_study

    text = (ROOT / "studies" / "three_mass_3p5hz.toml").read_text()
    assert 'precision = "double"' in text
    f = tmp_path / "f32.toml"
    f.write_text(text.replace('precision = "double"', 'precision = "float32"'))
    st = load_study(f)
    setup = setup_for_study(st, tmp_path / "setup", versions=(2,))
    assert setup.realization.precision == "float32"
    a = rehearse(st, setup, tmp_path / "py", duration_s=DUR)
    b = rehearse(st, setup, tmp_path / "c", duration_s=DUR, nodes="compiled")
    _assert_identical(a, b)
    assert np.abs(b.v).max() > 0


def _vcan_or_skip(fd: bool = False) -> str:
    """A usable vcan interface, or skip with the reason (kernel without SocketCAN, no
    interface and not allowed to create one)."""
    import os
    import shutil
    import subprocess

    from rcrid.hil.compiled import check_can_interface

    from rcrid.errors import HILError

    name = "vcan0"
    try:
        check_can_interface(name, fd)
        return name
    except HILError as exc:
        reason = str(exc)
    if "no SocketCAN" not in reason and os.geteuid() == 0 and shutil.which("ip"):
        subprocess.run(["ip", "link", "add", "dev", name, "type", "vcan"], capture_output=True)
        subprocess.run(["ip", "link", "set", name, "mtu", "72"], capture_output=True)
        subprocess.run(["ip", "link", "set", "up", name], capture_output=True)
        try:
            check_can_interface(name, fd)
            return name
        except HILError as exc:
            reason = str(exc)
    pytest.skip(reason)


def test_compiled_socketcan_unavailable_is_a_clear_error(studies, tmp_path):
    """Asking for SocketCAN where the kernel or the interface lacks it: one HILError that
    names the fix, before any process is started."""
    from rcrid.hil.compiled import run_compiled_wallclock
    from rcrid.hil.rehearsal import study_run_args

    from rcrid.errors import HILError

    st, setup, wd = studies["three_mass_3p5hz"]
    args, kw = study_run_args(st, setup, wd / "cs", duration_s=0.01, rate_hz=1000.0)
    with pytest.raises(HILError, match="SocketCAN|CAN interface"):
        run_compiled_wallclock(*args, **kw, transport="socketcan", channel="rcridnone0",
                               build_dir=tmp_path)
    assert not (tmp_path / "hil_node").exists()
    with pytest.raises(InputError, match="transport"):
        run_compiled_wallclock(*args, **kw, transport="tcp", build_dir=tmp_path)


@pytest.mark.parametrize("name", ["three_mass_3p5hz", "reticle_stage"])
def test_compiled_nodes_over_socketcan(studies, tmp_path, name):
    """Target and controller node as two processes on a vcan interface: lock-step equals
    the in-process compiled run bit for bit (faults included); wall-clock at 10 kHz logs
    every tick and applies replies."""
    from rcrid.hil.compiled import (
        run_compiled_lockstep,
        run_compiled_udp_lockstep,
        run_compiled_wallclock,
    )
    from rcrid.hil.rehearsal import study_run_args

    st, setup, wd = studies[name]
    args, kw = study_run_args(st, setup, wd / "cc", duration_s=DUR)
    chan = _vcan_or_skip(fd=bool(st.hil.can_fd))
    fk = dict(act_faults={"at": ACT_AT}, sen_faults={"at": SEN_AT})
    a = run_compiled_lockstep(*args, **kw, **fk, build_dir=tmp_path / "a")
    b = run_compiled_udp_lockstep(*args, **kw, **fk, transport="socketcan", channel=chan,
                                  build_dir=tmp_path / "b")
    for f in ("y", "s", "v", "state", "new", "node_tick", "node_v"):
        assert np.array_equal(_bits(getattr(a, f)), _bits(getattr(b, f))), f
    assert a.target == b.target and b.transport == "socketcan"
    args, kw = study_run_args(st, setup, wd / "cw", duration_s=0.1, rate_hz=10000.0,
                              rt_priority=20)
    c = run_compiled_wallclock(*args, **kw, transport="socketcan", channel=chan,
                               build_dir=tmp_path / "c")
    assert c.n_ticks == 1000 and c.target["applied"] > 0 and c.transport == "socketcan"


@pytest.mark.parametrize("mode,transport", [("wallclock", "virtual"), ("lockstep", "socket")])
def test_rehearse_compiled_two_processes(studies, tmp_path, mode, transport):
    """`rehearse` with the compiled nodes in wall-clock at the study's real rate (10 kHz,
    two processes over UDP loopback) and in lock-step over the socket transport: every
    tick logged; lock-step over UDP equals the in-process run."""
    st, setup, wd = studies["three_mass_3p5hz"]
    b = rehearse(st, setup, wd / f"rc{mode}", duration_s=DUR, nodes="compiled", mode=mode,
                 transport=transport, rt_priority=20)
    assert b.n_ticks == int(round(DUR / setup.loop.Ts)) and b.transport == "udp"
    assert b.mode == mode
    if mode == "wallclock":
        assert b.timing["rate_hz"] == st.hil_rate_hz == 10000.0
        assert b.target["applied"] > 0
    else:
        a = rehearse(st, setup, wd / "rcl", duration_s=DUR, nodes="compiled")
        assert np.array_equal(_bits(a.v), _bits(b.v)) and a.target == b.target
