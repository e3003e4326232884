"""Fault policy of the generated C step: plausibility limit, hold then safe output, bumpless
re-initialization, latched and counted faults (double and float32, C against the reference)."""

import shutil

import control
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rcrid.codegen.cbinding import CController
from rcrid.codegen.csource import generate_c
from rcrid.codegen.discretize import discretize
from rcrid.codegen.realization import FAULT_INPUT, FAULT_RANGE

from rcrid.controllers import experimental_controller
from rcrid.plants import three_mass

FS = 1e4
TS = 1 / FS
HOLD = 10
pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not available")


def plant_volts():
    P = three_mass()
    return control.ss(P.A, 10.0 * P.B, P.C, P.D)


@pytest.fixture(scope="module")
def ctrls(tmp_path_factory):
    """C_exp at 20 Hz on the three-mass plant (V), +-10 V, max_error 0.1 m, both precisions."""
    P = plant_volts()
    d = discretize(experimental_controller(20.0, P), FS, plant=P)
    out = {}
    for prec in ("double", "float32"):
        src = generate_c(d, f"flt_{prec}", tmp_path_factory.mktemp(prec), precision=prec,
                         max_error=0.1, fault_hold=HOLD)
        out[prec] = (src, CController(src))
    return out


def _loop(cc, y_override=None, N=4000, amp=1e-3, T=0.01, d_N=0.0):
    """Closed loop with the three-mass plant (ZOH, one sample of delay); ``y_override`` maps a
    sample index to the measurement the controller sees instead of the true one."""
    Pd = control.c2d(plant_volts(), TS, "zoh")
    Ad, Bd, Cd = (np.asarray(M, float) for M in (Pd.A, Pd.B, Pd.C))
    Bdist = Bd[:, 0] / 10.0  # force input, N
    t = np.arange(N) * TS
    ref = np.where(t < T, amp * (t / T - np.sin(2 * np.pi * t / T) / (2 * np.pi)), amp)
    xp = np.zeros(6)
    ua = 0.0
    Y, U, F = np.empty(N), np.empty(N), np.zeros(N, int)
    cc.reset()
    for k in range(N):
        y = float(Cd[0] @ xp)
        ym = y_override.get(k, y) if y_override else y
        u, stt = cc.step([ref[k]], [ym])
        xp = Ad @ xp + Bd[:, 0] * ua + Bdist * d_N
        ua = float(u[0])
        Y[k], U[k], F[k] = y, ua, stt.fault
    return Y, U, F


@pytest.mark.parametrize("prec,wild", [("double", 3e149), ("float32", 5e29)])
def test_single_wild_sample_does_not_lock_the_output(ctrls, prec, wild):
    """A one-sample measurement far beyond the plausibility limit (but below the state
    guard) is rejected; the loop carries on and ends where the undisturbed loop ends."""
    _, cc = ctrls[prec]
    Y0, U0, F0 = _loop(cc)
    Y1, U1, F1 = _loop(cc, {1500: wild})
    assert not F0.any()
    assert F1[1500] == FAULT_RANGE and np.count_nonzero(F1) == 1
    assert np.max(np.abs(U1)) < 10  # never pinned at a limit
    assert abs(Y1[-1] - Y0[-1]) < 1e-3 * 1e-3  # same end point within 1 um
    assert np.max(np.abs(U1[1600:] - U0[1600:])) < 1e-2


@pytest.mark.parametrize("prec", ["double", "float32"])
def test_nan_after_saturation_gives_safe_output_after_hold(ctrls, prec):
    src, cc = ctrls[prec]
    N_sat, N_nan = 300, int(10 * FS)  # saturate, then 10 s of NaN
    r = np.concatenate([np.full(N_sat, 0.09), np.full(N_nan, np.nan), np.zeros(2000)])
    y = np.zeros_like(r)
    cc.reset()
    U, S, F = cc.run(r[:, None], y[:, None])
    assert S[N_sat - 1, 0] and abs(U[N_sat - 1, 0]) == 10.0  # saturated before the NaN
    nan = slice(N_sat, N_sat + N_nan)
    assert np.all(F[nan] == FAULT_INPUT)
    np.testing.assert_array_equal(U[N_sat:N_sat + HOLD, 0], U[N_sat - 1, 0])  # held ...
    assert np.all(U[N_sat + HOLD:N_sat + N_nan, 0] == 0.0)  # ... then the safe value
    # valid inputs again: no fault, and the output continues bumplessly from 0 V
    good = N_sat + N_nan
    assert not F[good:].any()
    assert abs(U[good, 0]) < 1e-6
    assert np.all(np.abs(np.diff(U[good:, 0])) < 1e-3)
    u, stt = cc.step([0.0], [0.0])
    assert stt.latched == FAULT_INPUT and stt.count == N_nan and not stt.safe
    cc.clear_faults()
    assert cc.step([0.0], [0.0])[1].latched == 0
    # the C step equals the Python reference sample by sample (double: to the last bit)
    U2, S2, F2 = src.realization.stepper().simulate(r[:, None], y[:, None])
    np.testing.assert_array_equal(F, F2)
    if prec == "double":
        np.testing.assert_array_equal(U, U2)
    else:
        np.testing.assert_allclose(U, U2, atol=1e-4)


@pytest.mark.parametrize("prec", ["double", "float32"])
def test_implausible_errors_are_flagged(ctrls, prec):
    _, cc = ctrls[prec]
    for e in (1e3, 1e12, -1e3, 0.1000001):
        cc.reset()
        u, stt = cc.step([e], [0.0])
        assert stt.fault == FAULT_RANGE and stt.latched == FAULT_RANGE and stt.count == 1, e
        assert u[0] == 0.0 and not stt.saturated.any()
    cc.reset()
    u, stt = cc.step([0.0999], [0.0])
    assert stt.fault == 0 and stt.saturated[0] and abs(u[0]) == 10.0


def test_state_fault_reinitializes_bumplessly(ctrls):
    """A corrupted state (beyond the guard) is a state fault; the next good step
    re-initializes so that v continues from the output applied last."""
    src, cc = ctrls["double"]
    ref = src.realization.stepper()
    for _ in range(100):
        u_before, _, _ = ref.step([0.01], [0.0])
    ref.x = np.full(src.realization.nstates, 1e200)
    u, _, f = ref.step([0.01], [0.0])
    assert f == 2 and u[0] == u_before[0]
    u, _, f = ref.step([0.01], [0.0])
    assert f == 0 and abs(u[0] - u_before[0]) < 1e-3 * max(1.0, abs(u_before[0]))


ELEM = st.one_of(st.floats(-0.05, 0.05), st.sampled_from(
    [np.nan, np.inf, -np.inf, 1e3, -1e12, 3e149, 5e29, 1e308, 0.2]))


@settings(max_examples=40, deadline=None, suppress_health_check=list(HealthCheck))
@given(data=st.data(), prec=st.sampled_from(["double", "float32"]))
def test_hypothesis_fault_bursts(ctrls, data, prec):
    """Bursts of bad samples of any length: outputs always finite and within the limits,
    every bad sample flagged, the safe value after the hold, C == reference."""
    src, cc = ctrls[prec]
    n_seg = data.draw(st.integers(1, 6))
    rs = []
    for _ in range(n_seg):
        good = data.draw(st.integers(0, 60))
        bad = data.draw(st.integers(0, 30))
        val = data.draw(ELEM)
        rs.append(np.full(good, data.draw(st.floats(-0.05, 0.05))))
        rs.append(np.full(bad, val))
    r = np.concatenate(rs)[:, None]
    if r.size == 0:
        return
    y = np.zeros_like(r)
    cc.reset()
    U, S, F = cc.run(r, y)
    assert np.all(np.isfinite(U)) and np.all((U >= -10) & (U <= 10))
    bad = ~(np.abs(r[:, 0]) <= 0.1)
    assert np.all((F != 0) == bad)
    run = 0
    for k in range(len(F)):
        run = run + 1 if F[k] else 0
        if run > HOLD:
            assert U[k, 0] == 0.0
    U2, S2, F2 = src.realization.stepper().simulate(r, y)
    np.testing.assert_array_equal(F, F2)
    if prec == "double":
        np.testing.assert_array_equal(U, U2)
