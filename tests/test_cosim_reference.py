"""Scenario generators and the pure-Python reference loop of the co-simulation."""

from __future__ import annotations

import control as ct
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rcrid.errors import InputError, StabilityError
from rcrid.lti import zoh
from rcrid.plots import cosim_figures
from rcrid.scenarios import Scenario, jerk_limited_move, make_scenario, sensor_noise
from rcrid.sim.loop import LoopConfig, SparseMap
from rcrid.sim.reference import (
    StateSpaceStepper,
    check_stable,
    closed_loop_poles,
    simulate_reference,
)
from rcrid.sim.results import CosimResult, load_results, save_results

TS = 1e-4


def three_mass_ss() -> ct.StateSpace:
    """Three-mass benchmark chain, force (N) -> x1 (m), built independently here."""
    m = np.array([1.0, 0.48682, 0.891195])
    k1, k2, d = 7986.88, 4134.93, 2.856
    K = np.array([[k1, -k1, 0], [-k1, k1 + k2, -k2], [0, -k2, k2]])
    Dm = d * np.array([[1, -1, 0], [-1, 2, -1], [0, -1, 1]])
    Mi = np.diag(1 / m)
    A = np.block([[np.zeros((3, 3)), np.eye(3)], [-Mi @ K, -Mi @ Dm]])
    B = np.vstack([np.zeros((3, 1)), Mi[:, :1]])
    C = np.array([[1.0, 0, 0, 0, 0, 0]])
    return ct.ss(A, B, C, 0)


def c_exp(fbw: float, plant) -> ct.StateSpace:
    """Table 7.1 experimental controller, k_c from |P C| = 1 at 0.85 fbw."""
    ft = 0.85 * fbw
    s = ct.tf("s")

    def w(f):
        return 2 * np.pi * f

    C = (s + w(ft / 10)) / s * (s / w(ft / 2) + 1) / (s / w(2 * ft) + 1) / (s / w(10 * ft) + 1)
    g = abs(ct.evalfr(plant, 1j * w(ft)) * ct.evalfr(C, 1j * w(ft)))
    return ct.ss(C / g)


@pytest.fixture(scope="module")
def plant_v():
    return three_mass_ss() * 10.0  # 10 N/V actuator


# ------------------------------------------------------------------ scenarios


@settings(max_examples=40, deadline=None)
@given(
    dist=st.floats(-5e-3, 5e-3).filter(lambda x: abs(x) > 1e-6),
    dur=st.floats(1e-3, 0.5),
    jf=st.floats(0.02, 0.25),
)
def test_jerk_limited_move_boundary_and_consistency(dist, dur, jf):
    n = 4001
    t = np.linspace(-0.1 * dur, 1.2 * dur, n)
    prof = jerk_limited_move(dist, dur, t, jerk_fraction=jf)
    assert prof.p[0] == 0 and prof.p[-1] == dist
    # at rest at both ends
    assert np.all(prof.v[t < 0] == 0) and np.all(prof.v[t >= dur] == 0)
    # monotone towards the target, never overshoots
    dp = np.diff(prof.p) * np.sign(dist)
    assert np.all(dp >= -1e-15 * abs(dist))
    assert np.max(np.abs(prof.p)) <= abs(dist) * (1 + 1e-12)
    # velocity and acceleration consistent with the position (trapezoidal integration)
    dt = t[1] - t[0]
    p_int = np.concatenate([[0.0], np.cumsum((prof.v[1:] + prof.v[:-1]) / 2 * dt)])
    assert np.max(np.abs(p_int - prof.p)) < 2e-4 * abs(dist) + prof.jerk_max * dt**3
    assert np.max(np.abs(prof.a)) <= prof.accel_max * (1 + 1e-9)
    assert np.max(np.abs(prof.j)) == pytest.approx(prof.jerk_max)


def test_move_rejects_bad_input():
    t = np.linspace(0, 1, 10)
    with pytest.raises(InputError):
        jerk_limited_move(1e-3, 0.0, t)
    with pytest.raises(InputError):
        jerk_limited_move(1e-3, 0.1, t, jerk_fraction=0.3)


def test_sensor_noise_seeded():
    a = sensor_noise(5000, 2, [1e-9, 2e-9], seed=7)
    b = sensor_noise(5000, 2, [1e-9, 2e-9], seed=7)
    c = sensor_noise(5000, 2, [1e-9, 2e-9], seed=8)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert np.std(a, axis=0) == pytest.approx([1e-9, 2e-9], rel=0.05)
    assert np.all(sensor_noise(10, 3, 0.0, seed=1) == 0)
    with pytest.raises(InputError):
        sensor_noise(10, 1, -1.0, seed=1)


def test_make_scenario_channels_and_steps():
    sc = make_scenario(Ts=TS, duration=0.01, n_ref=2, n_in=3, n_out=4,
                       move={"distance": 1e-3, "duration": 5e-3, "axis": 1},
                       input_steps=[{"t": 2e-3, "amplitude": 0.5, "channel": 2}],
                       output_steps=[{"t": 3e-3, "amplitude": 1e-6, "channel": 3}],
                       noise_sigma=1e-9, seed=3)
    assert sc.n_steps == 100 and sc.r.shape == (100, 2)
    assert np.all(sc.r[:, 0] == 0) and sc.r[-1, 1] == 1e-3
    assert np.all(sc.d_in[sc.t < 2e-3 - 1e-12, 2] == 0) and np.all(sc.d_in[20:, 2] == 0.5)
    assert sc.d_out[29, 3] == 0 and sc.d_out[30, 3] == 1e-6
    # time is k*Ts, not accumulated
    assert np.array_equal(sc.t, np.arange(100) * TS)
    with pytest.raises(InputError):
        make_scenario(Ts=TS, duration=0.01, n_ref=1, n_in=1, n_out=1,
                      input_steps=[{"t": 0, "amplitude": 1, "channel": 1}])
    with pytest.raises(InputError):
        Scenario(Ts=TS, r=np.zeros(5), d_in=np.zeros(4), d_out=np.zeros(5), noise=np.zeros(5))
    with pytest.raises(InputError):
        Scenario(Ts=TS, r=np.full(5, np.nan), d_in=np.zeros(5), d_out=np.zeros(5),
                 noise=np.zeros(5))


# ------------------------------------------------------------------ reference loop


def _linear_closed_loop(Pd, Cd):
    """Independent linear model of the loop via python-control's interconnect.

    Inputs [r, w, d_in], outputs [y, u_ctrl]; the one-sample delay is an explicit z^-1 block.
    """
    dt = Pd.dt
    Pd = ct.ss(Pd.A, Pd.B, Pd.C, Pd.D, dt, inputs="uin", outputs="y", name="P")
    Cd = ct.ss(Cd.A, Cd.B, Cd.C, Cd.D, dt, inputs="e", outputs="u", name="C")
    Z = ct.ss([[0.0]], [[1.0]], [[1.0]], [[0.0]], dt, inputs="u", outputs="uz", name="Z")
    sum_e = ct.summing_junction(["r", "-y", "-w"], "e", dt=dt, name="se")
    sum_u = ct.summing_junction(["uz", "din"], "uin", dt=dt, name="su")
    return ct.interconnect([Pd, Cd, Z, sum_e, sum_u], inputs=["r", "w", "din"],
                           outputs=["y", "u"], dt=dt)


def test_reference_matches_independent_linear_loop(plant_v):
    Cd = ct.sample_system(c_exp(3.5, plant_v), TS, "tustin")
    loop = LoopConfig(Ts=TS, n_in=1, n_out=1, u_min=-1e9, u_max=1e9)
    sc = make_scenario(Ts=TS, duration=0.3, n_ref=1, n_in=1, n_out=1,
                       move={"distance": 1e-3, "duration": 0.05, "t_start": 0.01},
                       input_steps=[{"t": 0.1, "amplitude": 0.02}],
                       output_steps=[{"t": 0.2, "amplitude": 2e-6}],
                       noise_sigma=1e-8, seed=11)
    res = simulate_reference(plant_v, StateSpaceStepper(Cd), sc, loop)
    Pd = ct.sample_system(plant_v, TS, "zoh")
    G = _linear_closed_loop(Pd, Cd)
    U = np.vstack([sc.r[:, 0], sc.d_out[:, 0] + sc.noise[:, 0], sc.d_in[:, 0]])
    out = ct.forced_response(G, T=sc.t, U=U).outputs
    for got, ref in ((res.y[:, 0], out[0]), (res.u[:, 0], out[1])):
        assert np.max(np.abs(got - ref)) <= 1e-9 * np.max(np.abs(ref))
    assert res.sat.sum() == 0


def test_one_sample_delay_exact(plant_v):
    # static controller u = g * e: a reference step at sample k0 reaches the plant at k0+1
    g = 0.5
    loop = LoopConfig(Ts=TS, n_in=1, n_out=1)
    r = np.zeros((20, 1))
    r[5:] = 1.0
    sc = Scenario(Ts=TS, r=r, d_in=np.zeros((20, 1)), d_out=np.zeros((20, 1)),
                  noise=np.zeros((20, 1)))
    res = simulate_reference(plant_v, StateSpaceStepper(([[0.0]], [[0.0]], [[0.0]], [[g]])),
                             sc, loop)
    assert np.all(res.u[:5] == 0) and res.u[5, 0] == g
    assert np.all(res.u_plant[:6] == 0) and res.u_plant[6, 0] == g
    # the plant output responds one sample after the input changes
    assert np.all(res.y[:7] == 0) and res.y[7, 0] > 0


def test_saturating_move_is_brief_and_clamped(plant_v):
    """The 345 Hz case with the default 10 ms 1 mm move saturates the ±10 V DAC briefly."""
    Cd = ct.sample_system(c_exp(345.0, plant_v), TS, "tustin")
    loop = LoopConfig(Ts=TS, n_in=1, n_out=1)
    sc = make_scenario(Ts=TS, duration=0.06, n_ref=1, n_in=1, n_out=1,
                       move={"distance": 1e-3, "duration": 0.01, "t_start": 0.005})
    res = simulate_reference(plant_v, StateSpaceStepper(Cd), sc, loop)
    n_sat = int(res.sat.sum())
    assert 0 < n_sat < 50
    assert np.max(np.abs(res.v_dac)) <= 10.0 and np.max(np.abs(res.v)) > 10.0
    assert np.max(np.abs(res.u_plant)) <= 10.0
    assert abs(res.e[-1, 0]) < 0.05 * np.max(np.abs(res.e))  # recovers after the move


def test_closed_loop_poles_and_stability(plant_v):
    loop = LoopConfig(Ts=TS, n_in=1, n_out=1)
    Cd = ct.sample_system(c_exp(3.5, plant_v), TS, "tustin")
    rho = check_stable(plant_v, Cd, loop)
    assert rho < 1
    # the poles agree with the independent interconnection (r -> y), minus the w/din ports
    G = _linear_closed_loop(ct.sample_system(plant_v, TS, "zoh"), Cd)
    p1 = np.sort_complex(closed_loop_poles(plant_v, Cd, loop))
    p2 = np.sort_complex(np.linalg.eigvals(G.A))
    assert np.allclose(p1, p2, atol=1e-7)
    with pytest.raises(StabilityError):
        check_stable(plant_v, ct.sample_system(c_exp(3.5, plant_v) * -1, TS, "tustin"), loop)


def test_zoh_matches_control():
    P = three_mass_ss()
    Ad, Bd = zoh(P.A, P.B, TS)
    Pd = ct.sample_system(P, TS, "zoh")
    assert np.allclose(Ad, Pd.A, rtol=0, atol=1e-13) and np.allclose(Bd, Pd.B, rtol=1e-10,
                                                                       atol=0)


def test_sparse_map_order_and_value():
    rng = np.random.default_rng(0)
    M = rng.standard_normal((6, 14)) * (rng.random((6, 14)) < 0.4)
    M[2] = 0.0
    sm = SparseMap(M)
    X = rng.standard_normal((50, 14))
    Y = sm.apply_array(X)
    for i in range(50):
        assert sm.apply(X[i].tolist()) == Y[i].tolist()  # bit-identical, same order
    assert np.allclose(Y, X @ M.T, rtol=1e-14, atol=1e-15)
    assert np.all(Y[:, 2] == 0)


def test_mimo_reference_with_maps():
    """A 2-DOF loop with Tu/Ty against the independent linear interconnection."""
    P1 = ct.ss(ct.tf(1.0, [1.0, 0.0, 0.0]))
    Pdec = ct.append(P1, P1 * 2.0)  # decoupled plant
    Tu = np.array([[0.5, 0.5], [0.5, -0.5], [0.25, 0.0]])  # 3 actuators
    Ty = np.array([[0.5, 0.5, 0.0], [0.5, -0.5, 0.0]])  # 3 sensors
    Ti = np.linalg.pinv(Tu)
    To = np.linalg.pinv(Ty)
    # physical plant: y = To Pdec Ti u  (so that Ty P Tu = Pdec)
    Pphys = ct.ss(Pdec.A, Pdec.B @ Ti, To @ Pdec.C, np.zeros((3, 3)))
    C1 = c_exp(5.0, P1)
    Cdec = ct.append(C1, c_exp(5.0, P1 * 2.0))
    Cd = ct.sample_system(Cdec, TS, "tustin")
    loop = LoopConfig(Ts=TS, n_in=3, n_out=3, Tu=Tu, Ty=Ty, u_min=-1e6, u_max=1e6)
    assert check_stable(Pphys, Cd, loop) < 1
    sc = make_scenario(Ts=TS, duration=0.2, n_ref=2, n_in=3, n_out=3,
                       move={"distance": 1e-3, "duration": 0.05, "axis": [0, 1]},
                       noise_sigma=1e-9, seed=2)
    res = simulate_reference(Pphys, StateSpaceStepper(Cd), sc, loop)
    # independent: decoupled loop per axis (Ty P Tu = Pdec), noise mapped through Ty
    Pd = ct.sample_system(Pdec, TS, "zoh")
    G = _mimo_linear(Pd, Cd)
    wdof = (sc.noise @ Ty.T).T
    out = ct.forced_response(G, T=sc.t, U=np.vstack([sc.r.T, wdof])).outputs
    assert np.max(np.abs(res.y_dof.T - out[:2])) <= 1e-9 * np.max(np.abs(out[:2]))
    assert res.e.shape == (sc.n_steps, 2) and res.sat.shape == (sc.n_steps, 3)


def _mimo_linear(Pd, Cd):
    dt = Pd.dt
    n = Pd.ninputs
    P = ct.ss(Pd.A, Pd.B, Pd.C, Pd.D, dt, inputs=[f"ui{i}" for i in range(n)],
              outputs=[f"y{i}" for i in range(n)], name="P")
    C = ct.ss(Cd.A, Cd.B, Cd.C, Cd.D, dt, inputs=[f"e{i}" for i in range(n)],
              outputs=[f"u{i}" for i in range(n)], name="C")
    Z = ct.ss(np.zeros((n, n)), np.eye(n), np.eye(n), np.zeros((n, n)), dt,
              inputs=[f"u{i}" for i in range(n)], outputs=[f"ui{i}" for i in range(n)], name="Z")
    sums = [ct.summing_junction([f"r{i}", f"-y{i}", f"-w{i}"], f"e{i}", dt=dt, name=f"s{i}")
            for i in range(n)]
    return ct.interconnect([P, C, Z, *sums],
                           inputs=[f"r{i}" for i in range(n)] + [f"w{i}" for i in range(n)],
                           outputs=[f"y{i}" for i in range(n)], dt=dt)


def test_results_writer_roundtrip(tmp_path, plant_v):
    Cd = ct.sample_system(c_exp(345.0, plant_v), TS, "tustin")
    loop = LoopConfig(Ts=TS, n_in=1, n_out=1)
    sc = make_scenario(Ts=TS, duration=0.03, n_ref=1, n_in=1, n_out=1,
                       move={"distance": 1e-3, "duration": 0.01, "t_start": 0.002})
    res = simulate_reference(plant_v, StateSpaceStepper(Cd), sc, loop)
    paths = save_results(res, tmp_path, csv_max_rows=100)
    paths.update(cosim_figures(res, tmp_path))
    for key in ("npz", "csv", "summary", "plot_error", "plot_voltage", "plot_saturation"):
        assert paths[key].is_file() and paths[key].stat().st_size > 0
    z = load_results(paths["npz"])
    for name in CosimResult.ARRAYS:
        assert np.array_equal(z[name], getattr(res, name))
    csv = np.loadtxt(paths["csv"], delimiter=",", skiprows=1)
    dec = -(-sc.n_steps // 100)
    assert csv.shape[0] == len(range(0, sc.n_steps, dec))
    assert np.array_equal(csv[:, 0], res.t[::dec])  # %.17g round-trips exactly
    header = paths["csv"].read_text().splitlines()[0].split(",")
    assert header[:3] == ["t", "r_r1", "e_r1"]
    summ = res.summary()
    assert summ["saturation_count"]["u1"] == int(res.sat.sum()) > 0
    assert summ["peak_error"]["r1"] == pytest.approx(np.max(np.abs(res.e)))
