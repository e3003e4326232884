"""Lock-step HIL rehearsal reproduces the pure-Python / co-simulation closed loop."""

from __future__ import annotations

import control
import numpy as np
import pytest
from rcrid.hil.controller import MappedController, StateSpaceController
from rcrid.hil.dbc import HILSignals, SignalSpec
from rcrid.hil.plant import ZOHPlant
from rcrid.hil.record import replay, save_result
from rcrid.hil.reference import reference_loop
from rcrid.hil.runner import HILConfig, run_lockstep
from rcrid.hil.target import RUN

from rcrid.controllers import experimental_controller
from rcrid.errors import InputError
from rcrid.plants import three_mass
from rcrid.scenarios import make_scenario
from rcrid.sim.loop import LoopConfig
from rcrid.sim.reference import StateSpaceStepper, simulate_reference

TS = 1e-4
LSB = 10.0 / 32767


@pytest.fixture(scope="module")
def loop():
    P = three_mass() * 10.0  # 10 N/V actuator: V -> m
    Cd = control.sample_system(experimental_controller(20.0, P), TS, method="tustin")
    sc = make_scenario(Ts=TS, duration=0.3, n_ref=1, n_in=1, n_out=1,
                       move={"distance": 1e-3, "duration": 0.02}, noise_sigma=2e-9, seed=3,
                       quant=1e-9, input_steps=[{"t": 0.25, "amplitude": 0.05, "channel": 0}])
    return P, Cd, sc


def _hil(P, Cd, sc, **kw):
    cfg = HILConfig(Ts=TS, n_ticks=sc.n_steps, quant=sc.quant, **kw)
    return run_lockstep(ZOHPlant(P, TS), StateSpaceController(Cd, TS), HILSignals.default(1, 1),
                        sc.r, cfg, w=sc.d_out + sc.noise, d_in=sc.d_in)


def test_zoh_plant_matches_python_control():
    P = three_mass()
    Pd = control.sample_system(P, TS, method="zoh")
    z = ZOHPlant(P, TS)
    np.testing.assert_allclose(z.Ad, Pd.A, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(z.Bd, Pd.B, rtol=1e-8, atol=1e-20)
    with pytest.raises(InputError, match="dt"):
        ZOHPlant(Pd, 2 * TS)


def test_reference_loop_equals_cosim_reference(loop):
    """Our frame-free reference with DAC quantization off is the co-simulation reference."""
    P, Cd, sc = loop
    ref = simulate_reference(P, StateSpaceStepper(Cd), sc, LoopConfig(Ts=TS, n_in=1, n_out=1))
    y, s, v = reference_loop(P, StateSpaceStepper(Cd), sc.r, TS, sc.n_steps, quant=sc.quant,
                             w=sc.d_out + sc.noise, d_in=sc.d_in)
    np.testing.assert_array_equal(y, ref.y)
    np.testing.assert_array_equal(v[1:], ref.v_dac[:-1])


def test_lockstep_reproduces_reference_exactly(loop):
    P, Cd, sc = loop
    res = _hil(P, Cd, sc)
    assert res.target["missed"] == 0 and res.target["applied"] == sc.n_steps - 1
    assert res.target["crc_errors"] == res.target["stale"] == 0
    assert np.all(res.state == RUN)
    y, s, v = reference_loop(P, StateSpaceStepper(Cd), sc.r, TS, sc.n_steps, quant=sc.quant,
                             u_lsb=LSB, w=sc.d_out + sc.noise, d_in=sc.d_in)
    np.testing.assert_array_equal(res.y, y)
    np.testing.assert_array_equal(res.s, s)
    np.testing.assert_array_equal(res.v, v)
    # the controller node saw the same sensor values (1 nm ADC step = frame LSB: lossless)
    np.testing.assert_array_equal(res.node_tick, np.arange(sc.n_steps))
    # and against the co-simulation itself, the difference is DAC quantization only
    ref = simulate_reference(P, StateSpaceStepper(Cd), sc, LoopConfig(Ts=TS, n_in=1, n_out=1))
    dv = np.abs(res.v[1:] - ref.v_dac[:-1])
    assert dv.max() > 0  # quantization really is there
    assert np.abs(res.y - ref.y).max() < 1e-6 * np.abs(ref.y).max() + 20e-9


def test_lockstep_is_deterministic(loop):
    P, Cd, sc = loop
    a, b = _hil(P, Cd, sc), _hil(P, Cd, sc)
    np.testing.assert_array_equal(a.y, b.y)
    assert [bytes(m.data) for m in a.traffic] == [bytes(m.data) for m in b.traffic]


def test_saturation_counted_in_node_and_dac(loop):
    P, Cd, sc = loop
    # a +-2 V actuator range (frame full scale = DAC range); a 3 mm move needs about 8 V
    lim, lsb = 2.0, 2.0 / 32767
    big = make_scenario(Ts=TS, duration=0.05, n_ref=1, n_in=1, n_out=1,
                        move={"distance": 3e-3, "duration": 0.01}, quant=1e-9)
    sig = HILSignals([SignalSpec("x1", "m")], [SignalSpec("F", "V", limit=lim)])
    cfg = HILConfig(Ts=TS, n_ticks=big.n_steps, quant=1e-9, u_min=-lim, u_max=lim)
    res = run_lockstep(ZOHPlant(P, TS), StateSpaceController(Cd, TS), sig, big.r, cfg)
    assert res.target["sensor_clamps"] == 0
    clamps = res.node["clamp_counts"][0]
    assert clamps > 20
    assert clamps == int(np.sum(np.abs(res.node_v[:, 0]) > lim))
    y, s, v = reference_loop(P, StateSpaceStepper(Cd), big.r, TS, big.n_steps, quant=1e-9,
                             u_lsb=lsb, u_lim=lim, u_min=-lim, u_max=lim)
    np.testing.assert_array_equal(res.v, v)
    np.testing.assert_array_equal(res.y, y)
    # DAC counter: ticks at the rail
    at_rail = int(np.sum(np.abs(res.v[:, 0]) >= lim - lsb / 2))
    assert res.target["sat_counts"] == [at_rail]
    assert at_rail >= clamps
    assert np.abs(res.v).max() == pytest.approx(lim)
    # beyond the classic sensor range (+-8.39 mm) the sensor frame clamps, counted
    far = make_scenario(Ts=TS, duration=0.05, n_ref=1, n_in=1, n_out=1,
                        move={"distance": 20e-3, "duration": 0.02}, quant=1e-9)
    res = _hil(P, Cd, far)
    n_out = int(np.sum(np.abs(res.s[:, 0]) > 8388607e-9))
    assert n_out > 0 and res.target["sensor_clamps"] == n_out


def test_mimo_with_maps_and_fd_frames():
    """2x2 plant with sensor/actuator maps, CAN FD frames, against the reference loop."""
    P1 = three_mass() * 10.0
    P = control.append(P1, P1)
    Ty = np.array([[0.5, 0.5], [0.5, -0.5]])
    Tu = np.array([[1.0, 1.0], [1.0, -1.0]])
    Pdec = control.append(P1, P1)  # decoupled plant, up to the maps
    Cd = control.sample_system(experimental_controller([20.0, 30.0], Pdec), TS, method="tustin")
    n = 1500
    r = np.zeros((n, 2))
    r[200:, 0], r[400:, 1] = 1e-6, -2e-6
    ctrl = MappedController(StateSpaceController(Cd), Ty=Ty, Tu=Tu)
    sig = HILSignals.default(2, 2, variant="fd")
    res = run_lockstep(ZOHPlant(P, TS), ctrl, sig, r, HILConfig(Ts=TS, n_ticks=n, quant=1e-9))
    assert res.target["missed"] == 0
    y, s, v = reference_loop(P, MappedController(StateSpaceController(Cd), Ty=Ty, Tu=Tu), r, TS,
                             n, quant=1e-9, u_lsb=LSB)
    # FD sensors carry 0.1 nm LSB: the 1 nm ADC values arrive within rounding of one ulp
    np.testing.assert_allclose(res.s, s, rtol=0, atol=1e-18)
    np.testing.assert_allclose(res.v, v, rtol=0, atol=LSB)
    np.testing.assert_allclose(res.y, y, rtol=0, atol=1e-9)
    assert all(m.is_fd for m in res.traffic if m.arbitration_id < 0x700)
    assert all(len(m.data) == 64 for m in res.traffic if m.arbitration_id < 0x700)


@pytest.mark.parametrize("fmt,variant", [("blf", "classic"), ("asc", "classic"),
                                         ("blf", "fd")])
def test_log_replay_reproduces_signals(tmp_path, loop, fmt, variant):
    P, Cd, sc = loop
    short = sc.truncated(800)
    q = 1e-9 if variant == "classic" else 1e-10  # ADC step = sensor LSB: lossless frames
    res = run_lockstep(ZOHPlant(P, TS), StateSpaceController(Cd, TS),
                       HILSignals.default(1, 1, variant=variant),
                       short.r, HILConfig(Ts=TS, n_ticks=800, quant=q),
                       w=short.d_out + short.noise,
                       act_faults={"rates": {"drop": 0.05, "corrupt": 0.02}, "seed": 5,
                                   "ids": [0x110]})
    assert res.target["missed"] > 0 and res.target["crc_errors"] > 0
    paths = save_result(res, tmp_path, log_format=fmt)
    for p in paths.values():
        assert p.stat().st_size > 0
    rp = replay(paths["traffic"], paths["dbc"])
    np.testing.assert_array_equal(rp["s"], res.s)
    np.testing.assert_array_equal(rp["v"], res.v)
    np.testing.assert_array_equal(rp["state"], res.state)
    np.testing.assert_array_equal(rp["new"], res.new)
    # commands decoded by cantools from the log are the node's commands, frame-quantized
    first = {}
    for alive, _, vals, ok in rp["commands"][:240]:
        if ok:
            first.setdefault(alive, vals[0])
    applied = [k for k in np.flatnonzero(res.new) if k <= 200]
    assert len(applied) > 150
    for k in applied:
        assert first[k - 1] == res.v[k, 0]
    npz = np.load(paths["npz"])
    np.testing.assert_array_equal(npz["y"], res.y)
    csv = np.loadtxt(paths["csv"], delimiter=",", skiprows=1)
    np.testing.assert_array_equal(csv[:, 3], res.y[:, 0])


def test_blocking_lockstep_path_equals_draining_path(loop):
    """The wait-for-delivery path (used for socketcan) gives the same run on virtual buses."""
    from rcrid.hil.runner import virtual_pair

    P, Cd, sc = loop
    short = sc.truncated(600)
    cfg = HILConfig(Ts=TS, n_ticks=600, quant=1e-9)
    args = (HILSignals.default(1, 1), short.r, cfg)
    a = run_lockstep(ZOHPlant(P, TS), StateSpaceController(Cd, TS), *args)
    b = run_lockstep(ZOHPlant(P, TS), StateSpaceController(Cd, TS), *args,
                     buses=virtual_pair(False, True), wait_s=0.5)
    np.testing.assert_array_equal(a.y, b.y)
    np.testing.assert_array_equal(a.v, b.v)
    assert b.target["missed"] == 0


class _FrameQuantized:
    """Reference-side model of the actuator frame: clamp to +-10 V, 0.305 mV steps."""

    def __init__(self, inner):
        self.inner = inner

    def step(self, r, y):
        u = np.asarray(self.inner.step(r, y), float)  # (ReferenceStepperStep returns u only)
        return np.clip(np.rint(np.clip(u, -10.0, 10.0) / LSB), -32767, 32767) * LSB

    def reset(self):
        self.inner.reset()


def test_lockstep_equals_cosim_reference_with_codegen_stepper_and_saturation(loop):
    """Against the co-simulation's own reference loop, with the generated code's stepper
    (anti-windup, saturation): identical once the actuator frame quantization is modeled."""
    from rcrid.codegen.discretize import discretize
    from rcrid.codegen.realization import ReferenceStepper, realize
    from rcrid.hil.controller import ReferenceStepperStep

    P, _, _ = loop
    # controller output limited to +-2 V inside the generated code (anti-windup active)
    real = realize(discretize(experimental_controller(20.0, P), 1 / TS, method="tustin",
                              plant=P), u_min=-2.0, u_max=2.0)
    sc = make_scenario(Ts=TS, duration=0.08, n_ref=1, n_in=1, n_out=1,
                       move={"distance": 5e-3, "duration": 0.008}, noise_sigma=1e-9, seed=1,
                       quant=1e-9)
    ref = simulate_reference(P, _FrameQuantized(ReferenceStepperStep(ReferenceStepper(real))), sc,
                             LoopConfig(Ts=TS, n_in=1, n_out=1))
    assert np.sum(np.abs(ref.v) > 2.0 - LSB) > 20  # the controller saturated
    res = run_lockstep(ZOHPlant(P, TS), ReferenceStepperStep(ReferenceStepper(real)),
                       HILSignals.default(1, 1),
                       sc.r, HILConfig(Ts=TS, n_ticks=sc.n_steps, quant=1e-9),
                       w=sc.d_out + sc.noise, d_in=sc.d_in)
    assert res.node["clamp_counts"] == [0] and res.target["sat_counts"] == [0]
    np.testing.assert_array_equal(res.y, ref.y)
    np.testing.assert_array_equal(res.v[1:], ref.v_dac[:-1])


def test_reticle_stage_lockstep_exact():
    """14 sensors / 14 actuators (7 + 5 classic frames per tick), maps Ty/Tu, C_exp per DOF."""
    from rcrid.plants import reticle_stage

    rs = reticle_stage()
    Cd = control.sample_system(experimental_controller(20.0, rs.decoupled()), TS,
                               method="tustin")
    n = 400
    r = np.zeros((n, 6))
    r[50:, 0], r[80:, 5] = 1e-6, 2e-6

    def ctrl():
        return MappedController(StateSpaceController(Cd, TS), Ty=rs.Ty, Tu=rs.Tu)

    res = run_lockstep(ZOHPlant(rs.P, TS), ctrl(), HILSignals.default(14, 14), r,
                       HILConfig(Ts=TS, n_ticks=n, quant=1e-9))
    assert res.target["missed"] == 0 and res.target["incomplete"] == 0
    y, s, v = reference_loop(rs.P, ctrl(), r, TS, n, quant=1e-9, u_lsb=LSB)
    np.testing.assert_array_equal(res.y, y)
    np.testing.assert_array_equal(res.v, v)
    assert np.abs(res.v).max() > 0
    # one dropped frame out of the five actuator frames of a set: the whole set is held
    res = run_lockstep(ZOHPlant(rs.P, TS), ctrl(), HILSignals.default(14, 14), r,
                       HILConfig(Ts=TS, n_ticks=n, quant=1e-9),
                       act_faults={"ids": [0x112], "at": {"drop": [100]}})
    assert res.target["missed"] == 1 and res.target["incomplete"] == 1
    y, s, v = reference_loop(rs.P, ctrl(), r, TS, n, quant=1e-9, u_lsb=LSB, hold=[100])
    np.testing.assert_array_equal(res.v, v)


def test_bad_configuration_is_rejected(loop):
    P, Cd, sc = loop
    for kw, msg in (({"Ts": 0.0}, "Ts"), ({"n_ticks": 0}, "n_ticks"), ({"rate_hz": -1.0}, "rate"),
                    ({"wd_timeout": 0}, "wd_timeout"), ({"quant": -1e-9}, "quant"),
                    ({"rt_priority": 200}, "rt_priority")):
        with pytest.raises(InputError, match=msg):
            HILConfig(**kw)
    cfg = HILConfig(Ts=TS, n_ticks=10)
    with pytest.raises(InputError, match="sensors"):
        run_lockstep(ZOHPlant(P, TS), StateSpaceController(Cd, TS), HILSignals.default(2, 1),
                     sc.r, cfg)
    with pytest.raises(InputError, match="reference"):
        run_lockstep(ZOHPlant(P, TS), StateSpaceController(Cd, TS), HILSignals.default(1, 1),
                     np.full((5, 1), np.nan), cfg)
    with pytest.raises(InputError, match="discrete"):
        StateSpaceController(three_mass())
