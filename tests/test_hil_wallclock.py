"""Wall-clock mode (1 kHz pacing, about 1 s per test): timing figures and hold semantics."""

from __future__ import annotations

import control
import numpy as np
import pytest
from rcrid.hil.controller import StallingController, StateSpaceController
from rcrid.hil.dbc import HILSignals
from rcrid.hil.plant import ZOHPlant
from rcrid.hil.reference import reference_loop
from rcrid.hil.runner import HILConfig, run_wallclock
from rcrid.hil.target import RUN, SAFE

from rcrid.controllers import experimental_controller
from rcrid.plants import three_mass
from rcrid.sim.reference import StateSpaceStepper

TS = 1e-4
LSB = 10.0 / 32767


@pytest.fixture(scope="module")
def sys():
    P = three_mass() * 10.0
    Cd = control.sample_system(experimental_controller(20.0, P), TS, method="tustin")
    return P, Cd


def test_wallclock_timing_and_exact_hold_semantics(sys):
    P, Cd = sys
    n = 1000
    r = np.zeros((n, 1))
    r[100:, 0] = 1e-4
    # watchdog effectively off: every miss (if the machine is busy) is a plain hold
    cfg = HILConfig(Ts=TS, n_ticks=n, quant=1e-9, rate_hz=1000.0, wd_timeout=10 ** 6)
    res = run_wallclock(ZOHPlant(P, TS), StateSpaceController(Cd, TS), HILSignals.default(1, 1),
                        r, cfg)
    tm = res.timing
    assert tm["wall_s"] == pytest.approx(n / 1000.0, rel=0.2)
    for key in ("latency_p50_us", "latency_p99_us", "latency_max_us", "jitter_p99_us"):
        assert tm[key] > 0
    assert tm["latency_p50_us"] <= tm["latency_p99_us"] <= tm["latency_max_us"]
    # every set answered; the very last reply may still be in flight when the run ends
    assert n - 2 <= tm["replies"] <= res.node["sent_sets"] <= n
    tg = res.target
    assert tm["deadline_misses"] == tg["missed"] == (n - 1) - tg["applied"]
    assert tg["late"] <= tg["missed"]  # every late reply was a miss
    assert tm["deadline_miss_rate"] == pytest.approx(tg["missed"] / (n - 1))
    # a missed deadline held the previous output: the loop equals the reference with
    # exactly those holds (reply k is applied at tick k+1 or never)
    hold = [k for k in range(n - 1) if not res.new[k + 1]]
    assert len(hold) == tg["missed"]
    y, s, v = reference_loop(P, StateSpaceStepper(Cd), r, TS, n, quant=1e-9, u_lsb=LSB, hold=hold)
    np.testing.assert_array_equal(res.v, v)
    np.testing.assert_array_equal(res.y, y)


def test_wallclock_controller_stall_trips_watchdog_and_recovers(sys):
    P, Cd = sys
    n = 600
    r = np.zeros((n, 1))
    ctrl = StallingController(StateSpaceController(Cd, TS), at_call=200, seconds=0.05)
    cfg = HILConfig(Ts=TS, n_ticks=n, quant=1e-9, rate_hz=1000.0, wd_timeout=10, wd_recover=5)
    res = run_wallclock(ZOHPlant(P, TS), ctrl, HILSignals.default(1, 1), r, cfg)
    tg = res.target
    assert ctrl.stalled
    assert tg["wd_trips"] >= 1
    assert tg["missed"] >= 45          # about 50 ticks without a reply
    assert tg["late"] >= 30            # the backlog answered after the stall is late
    # recovered: back in RUN after the first safe period (on a loaded machine later misses may
    # trip the watchdog again before the run ends, so the final state is not the criterion)
    safe = res.state == SAFE
    first_safe = int(np.argmax(safe))
    assert np.any(res.state[first_safe:] == RUN), "never recovered after the stall"
    assert safe.sum() == tg["safe_ticks"] >= 40
    assert np.all(res.v[safe] == 0.0)
