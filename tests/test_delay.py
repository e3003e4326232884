"""``deploy.delay_samples``: the computational delay ``d`` in every simulated loop.

With ``d`` samples of delay the command computed from the measurement at tick ``k`` drives
the plant over ``[t_{k+d}, t_{k+d+1})``. Checked here against computations that share no
code with the loops: the closed loop assembled by hand with ``d`` shift states and simulated
with :func:`scipy.signal.dlsim`, and the discretization check of :mod:`codegen.discretize`.
The FMU master, the compiled runner, the HIL nodes (Python and compiled) must reproduce the
reference loops with the same ``d``; a study's key reaches the results.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import control as ct
import numpy as np
import pytest
import scipy.signal
from rcrid.codegen.discretize import closed_loop_check, discretize
from rcrid.codegen.plantfmu import three_mass_model
from rcrid.hil.controller import StateSpaceController
from rcrid.hil.dbc import ACT_BASE, HILSignals
from rcrid.hil.plant import ZOHPlant
from rcrid.hil.reference import reference_loop
from rcrid.hil.runner import HILConfig, run_lockstep

from rcrid.controllers import experimental_controller
from rcrid.errors import InputError, StabilityError, StudyError
from rcrid.plants import three_mass
from rcrid.scenarios import Scenario, make_scenario
from rcrid.sim.loop import LoopConfig
from rcrid.sim.reference import (
    StateSpaceStepper,
    check_stable,
    closed_loop_poles,
    simulate_reference,
)
from rcrid.sim.results import CosimResult

TS = 1e-4
LSB = 10.0 / 32767
ROOT = Path(__file__).resolve().parent.parent
DELAYS = [0, 1, 2, 3]


@pytest.fixture(scope="module")
def plant_v():
    return three_mass() * 10.0  # V -> m, 10 N/V


def _cd(plant, fbw):
    return ct.sample_system(experimental_controller(fbw, plant), TS, "tustin")


def _independent_loop(Pd, Cd, d):
    """``[x_p, x_c, q_1..q_d]`` with ``q_j[k] = u[k - j]``; inputs ``(r, w, d_in)``,
    outputs ``(y, u)``; plant input ``u[k - d] + d_in[k]`` (``u[k]`` for ``d = 0``)."""
    Ap, Bp, Cp = (np.asarray(m, float) for m in (Pd.A, Pd.B, Pd.C))
    Ac, Bc, Cc, Dc = (np.atleast_2d(np.asarray(m, float)) for m in (Cd.A, Cd.B, Cd.C, Cd.D))
    n, nc = Ap.shape[0], Ac.shape[0]
    N = n + nc + d
    F, G = np.zeros((N, N)), np.zeros((N, 3))
    H, J = np.zeros((2, N)), np.zeros((2, 3))
    # u = Cc xc + Dc (r - Cp xp - w)
    urow = np.zeros(N)
    urow[:n] = -Dc[0, 0] * Cp[0]
    urow[n:n + nc] = Cc[0]
    ucol = np.array([Dc[0, 0], -Dc[0, 0], 0.0])
    F[:n, :n] = Ap
    G[:n, 2] = Bp[:, 0]
    if d == 0:
        F[:n] += np.outer(Bp[:, 0], urow)
        G[:n] += np.outer(Bp[:, 0], ucol)
    else:
        F[:n, n + nc + d - 1] += Bp[:, 0]
        F[n + nc] = urow
        G[n + nc] = ucol
        for j in range(1, d):
            F[n + nc + j, n + nc + j - 1] = 1.0
    F[n:n + nc, :n] = -np.outer(Bc[:, 0], Cp[0])
    F[n:n + nc, n:n + nc] = Ac
    G[n:n + nc, 0] = Bc[:, 0]
    G[n:n + nc, 1] = -Bc[:, 0]
    H[0, :n] = Cp[0]
    H[1] = urow
    J[1] = ucol
    return F, G, H, J


def _shift(dc):
    """Shift-form StateSpace of a delta-form :class:`codegen.discretize.DiscreteController`."""
    n = dc.A.shape[0]
    return ct.ss(np.eye(n) + TS * dc.A, TS * dc.B, dc.C, dc.D, TS)


def _scenario(duration=0.2):
    return make_scenario(Ts=TS, duration=duration, n_ref=1, n_in=1, n_out=1,
                         move={"distance": 1e-3, "duration": 0.05, "t_start": 0.01},
                         input_steps=[{"t": 0.1, "amplitude": 0.02}],
                         output_steps=[{"t": 0.15, "amplitude": 2e-6}],
                         noise_sigma=1e-8, seed=11)


# ------------------------------------------------------------------ the reference loop


@pytest.mark.parametrize("d", DELAYS)
def test_reference_loop_equals_independent_dlsim(plant_v, d):
    Cd = _cd(plant_v, 3.5)
    loop = LoopConfig(Ts=TS, n_in=1, n_out=1, u_min=-1e9, u_max=1e9, delay_samples=d)
    sc = _scenario()
    res = simulate_reference(plant_v, StateSpaceStepper(Cd), sc, loop)
    F, G, H, J = _independent_loop(ct.sample_system(plant_v, TS, "zoh"), Cd, d)
    U = np.column_stack([sc.r[:, 0], sc.d_out[:, 0] + sc.noise[:, 0], sc.d_in[:, 0]])
    _, out, _ = scipy.signal.dlsim((F, G, H, J, TS), U)
    for got, want in ((res.y[:, 0], out[:, 0]), (res.u[:, 0], out[:, 1])):
        assert np.max(np.abs(got - want)) <= 1e-9 * np.max(np.abs(want))
    # the derived plant input is the command d samples earlier
    hold = np.concatenate([np.zeros(d), res.v_dac[:sc.n_steps - d, 0]])
    np.testing.assert_array_equal(res.u_plant[:, 0], hold + sc.d_in[:, 0])
    assert res.meta["delay_samples"] == d and res.summary()["delay_samples"] == d


@pytest.mark.parametrize("d", DELAYS)
def test_static_gain_step_reaches_the_plant_d_samples_later(plant_v, d):
    g, k0, n = 0.5, 5, 20
    r = np.zeros((n, 1))
    r[k0:] = 1.0
    z = np.zeros((n, 1))
    sc = Scenario(Ts=TS, r=r, d_in=z, d_out=z, noise=z)
    loop = LoopConfig(Ts=TS, n_in=1, n_out=1, delay_samples=d)
    res = simulate_reference(plant_v, StateSpaceStepper(([[0.0]], [[0.0]], [[0.0]], [[g]])),
                             sc, loop)
    assert np.all(res.u_plant[:k0 + d] == 0) and res.u_plant[k0 + d, 0] == g
    assert np.all(res.y[:k0 + d + 1] == 0) and res.y[k0 + d + 1, 0] > 0


def test_loop_config_rejects_a_bad_delay():
    for bad in (-1, 1.5, True):
        with pytest.raises(InputError, match="delay_samples"):
            LoopConfig(Ts=TS, n_in=1, n_out=1, delay_samples=bad)


@pytest.mark.parametrize("d", DELAYS)
@pytest.mark.parametrize("fbw", [3.5, 345.0])
def test_closed_loop_poles_agree_with_independent_and_discretization_check(plant_v, d, fbw):
    C = experimental_controller(fbw, plant_v)
    dc = discretize(C, 1 / TS, "tustin", prewarp_hz=None)
    Cd = _shift(dc)
    loop = LoopConfig(Ts=TS, n_in=1, n_out=1, delay_samples=d)
    p = np.sort_complex(closed_loop_poles(plant_v, Cd, loop))
    F, _, _, _ = _independent_loop(ct.sample_system(plant_v, TS, "zoh"), Cd, d)
    assert p.size == F.shape[0]
    np.testing.assert_allclose(p, np.sort_complex(np.linalg.eigvals(F)), atol=1e-7)
    cl = closed_loop_check(plant_v, dc, d)
    assert cl["delay_samples"] == d
    assert float(np.max(np.abs(p))) == pytest.approx(cl["max_abs_pole"], abs=1e-7)


def test_check_stable_follows_the_delay(plant_v):
    """A loop stable with one sample of delay and unstable with more: both checks agree,
    and the message names the delay."""
    C = experimental_controller(345.0, plant_v) * 1.6
    dc = discretize(C, 1 / TS, "tustin", prewarp_hz=None)
    Cd = _shift(dc)
    verdict = {}
    for d in range(0, 6):
        loop = LoopConfig(Ts=TS, n_in=1, n_out=1, delay_samples=d)
        try:
            check_stable(plant_v, Cd, loop)
            verdict[d] = True
        except StabilityError as exc:
            assert f"{d} sample" in str(exc)
            verdict[d] = False
        assert verdict[d] == closed_loop_check(plant_v, dc, d)["stable"]
    assert verdict[1] and not verdict[5]


# ------------------------------------------------------------------ FMU master, compiled runner


@pytest.fixture(scope="module")
def setup345(tmp_path_factory, plant_fmus):
    from rcrid.sim.setup import make_setup

    pf = {v: plant_fmus[("three_mass", v)] for v in (2, 3)}
    return make_setup(three_mass_model(), experimental_controller(345.0, three_mass() * 10.0),
                      tmp_path_factory.mktemp("delay") / "c345", name="cexpd", plant_fmus=pf)


def _with_delay(setup, d):
    return dataclasses.replace(setup, loop=dataclasses.replace(setup.loop, delay_samples=d))


@pytest.mark.parametrize("d", DELAYS)
def test_master_and_runner_follow_the_reference_loop(setup345, d, tmp_path):
    s = _with_delay(setup345, d)
    sc = make_scenario(Ts=TS, duration=0.04, n_ref=1, n_in=1, n_out=1,
                       move={"distance": 1e-3, "duration": 0.01, "t_start": 0.005},
                       input_steps=[{"t": 0.025, "amplitude": 0.1}],
                       output_steps=[{"t": 0.032, "amplitude": 1e-6}],
                       noise_sigma=1e-9, seed=5, quant=0.0)
    ref = s.reference(sc)
    a = s.master(2).run(sc)
    for name in ("y", "u", "e", "u_plant"):
        x, y = getattr(a, name), getattr(ref, name)
        assert np.max(np.abs(x - y)) <= 1e-9 * np.max(np.abs(y)), name
    assert np.array_equal(a.sat, ref.sat)
    b = s.runner(2, build_dir=tmp_path / "runner").run(sc)
    for name in CosimResult.ARRAYS:
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert a.meta["delay_samples"] == b.meta["delay_samples"] == d
    if d != 1:
        one = setup345.reference(sc)
        assert not np.array_equal(one.y, ref.y)  # the delay really changes the loop


def test_master_mimo_path_with_delay(setup345):
    """The general (non-SISO) code path of the master holds the same delay line."""
    s = _with_delay(setup345, 2)
    sc = make_scenario(Ts=TS, duration=0.02, n_ref=1, n_in=1, n_out=1,
                       move={"distance": 1e-3, "duration": 0.01, "t_start": 0.002})
    loop = dataclasses.replace(s.loop, Tu=np.eye(1), Ty=np.eye(1))
    s2 = dataclasses.replace(s, loop=loop)
    a, ref = s2.master(2).run(sc), s.reference(sc)
    assert np.max(np.abs(a.y - ref.y)) <= 1e-9 * np.max(np.abs(ref.y))


# ------------------------------------------------------------------ HIL


@pytest.fixture(scope="module")
def hil_loop():
    P = three_mass() * 10.0
    Cd = _cd(P, 20.0)
    sc = make_scenario(Ts=TS, duration=0.15, n_ref=1, n_in=1, n_out=1,
                       move={"distance": 1e-3, "duration": 0.02}, noise_sigma=2e-9, seed=3,
                       quant=1e-9, input_steps=[{"t": 0.12, "amplitude": 0.05}])
    return P, Cd, sc


@pytest.mark.parametrize("d", [1, 2, 3])
def test_hil_reference_equals_cosim_reference(hil_loop, d):
    P, Cd, sc = hil_loop
    ref = simulate_reference(P, StateSpaceStepper(Cd), sc,
                             LoopConfig(Ts=TS, n_in=1, n_out=1, delay_samples=d))
    y, s, v = reference_loop(P, StateSpaceStepper(Cd), sc.r, TS, sc.n_steps, quant=sc.quant,
                             w=sc.d_out + sc.noise, d_in=sc.d_in, delay_samples=d)
    np.testing.assert_array_equal(y, ref.y)
    np.testing.assert_array_equal(v[d:], ref.v_dac[:-d])
    assert np.all(v[:d] == 0)


@pytest.mark.parametrize("d", [1, 2, 3])
@pytest.mark.parametrize("drop", [False, True], ids=["clean", "drop"])
def test_hil_lockstep_equals_reference_with_delay(hil_loop, d, drop):
    P, Cd, sc = hil_loop
    lost = [300, 301, 700]
    cfg = HILConfig(Ts=TS, n_ticks=sc.n_steps, quant=sc.quant, delay_samples=d)
    kw = {"act_faults": {"ids": [ACT_BASE], "at": {"drop": lost}}} if drop else {}
    res = run_lockstep(ZOHPlant(P, TS), StateSpaceController(Cd, TS), HILSignals.default(1, 1),
                       sc.r, cfg, w=sc.d_out + sc.noise, d_in=sc.d_in, **kw)
    y, s, v = reference_loop(P, StateSpaceStepper(Cd), sc.r, TS, sc.n_steps, quant=sc.quant,
                             u_lsb=LSB, w=sc.d_out + sc.noise, d_in=sc.d_in,
                             hold=lost if drop else (), delay_samples=d)
    np.testing.assert_array_equal(res.y, y)
    np.testing.assert_array_equal(res.s, s)
    np.testing.assert_array_equal(res.v, v)
    assert res.target["missed"] == (len(lost) if drop else 0)
    assert res.summary()["delay_samples"] == d


def test_hil_refuses_zero_delay():
    with pytest.raises(InputError, match="delay_samples"):
        HILConfig(Ts=TS, n_ticks=10, delay_samples=0)


def test_hil_safe_state_is_immediate_and_recovery_refills_the_pipeline(hil_loop):
    """An outage trips the watchdog: 0 V at once (the pipeline is flushed), and after
    recovery the first command reaches the DAC d - 1 ticks after it was accepted."""
    P, Cd, sc = hil_loop
    d, wd, rec = 3, 10, 5
    cfg = HILConfig(Ts=TS, n_ticks=sc.n_steps, quant=sc.quant, delay_samples=d,
                    wd_timeout=wd, wd_recover=rec)
    res = run_lockstep(ZOHPlant(P, TS), StateSpaceController(Cd, TS), HILSignals.default(1, 1),
                       sc.r, cfg, w=sc.d_out + sc.noise, d_in=sc.d_in, stall=(400, 30))
    assert res.target["wd_trips"] == 1
    safe = np.flatnonzero(res.state == 2)
    assert np.all(res.v[safe] == 0)
    back = safe[-1] + 1  # first tick in run again: the command is accepted here
    assert res.new[back]
    assert np.all(res.v[back:back + d - 1] == 0) and res.v[back + d - 1, 0] != 0


# ------------------------------------------------------------------ compiled nodes, study


def test_compiled_nodes_equal_python_nodes_with_delay(tmp_path):
    from rcrid.hil.rehearsal import rehearse
    from test_hil_compiled import ACT_AT, SEN_AT, _assert_identical

    from rcrid.cases import setup_for_study
    from rcrid.study import load_study

    st = load_study(ROOT / "studies" / "three_mass_3p5hz.toml").replace(
        {"deploy.delay_samples": 2})
    setup = setup_for_study(st, tmp_path / "setup", versions=(2,))
    assert setup.loop.delay_samples == 2
    kw = dict(act_faults={"at": ACT_AT}, sen_faults={"at": SEN_AT, "seed": 3},
              stall=(350, 25))
    for faulty in (False, True):
        a = rehearse(st, setup, tmp_path / f"py{faulty}", duration_s=0.05,
                     **(kw if faulty else {}))
        b = rehearse(st, setup, tmp_path / f"c{faulty}", duration_s=0.05, nodes="compiled",
                     **(kw if faulty else {}))
        _assert_identical(a, b)
        assert a.summary()["delay_samples"] == b.summary()["delay_samples"] == 2
    one = rehearse(st.replace({"deploy.delay_samples": 1}), _with_delay(setup, 1),
                   tmp_path / "one", duration_s=0.05)
    assert not np.array_equal(one.v, a.v)


def test_study_refuses_zero_delay_naming_the_key():
    from rcrid.study import load_study

    st = load_study(ROOT / "studies" / "three_mass_3p5hz.toml")
    with pytest.raises(StudyError, match=r"deploy\.delay_samples"):
        st.replace({"deploy.delay_samples": 0})


def test_study_delay_changes_stage_keys_and_results(tmp_path):
    from rcrid import pipeline
    from rcrid.cli import main
    from rcrid.study import load_study

    text = (ROOT / "studies" / "three_mass_345hz.toml").read_text()
    assert "delay_samples = 1" in text
    path = tmp_path / "d2.toml"
    path.write_text(text.replace("delay_samples = 1", "delay_samples = 2"))
    one, two = load_study(ROOT / "studies" / "three_mass_345hz.toml"), load_study(path)
    k1, k2 = pipeline.stage_keys(one), pipeline.stage_keys(two)
    for stage in ("discretization", "cosim", "hil"):
        assert k1[stage] != k2[stage], stage
    res = {}
    for d, p in ((1, ROOT / "studies" / "three_mass_345hz.toml"), (2, path)):
        out = tmp_path / f"cosim{d}"
        assert main(["--quiet", "cosim", str(p), "--out", str(out), "--duration", "0.03",
                     "--no-verify"]) == 0
        r = json.loads((out / "results.json").read_text())
        assert r["cosim"]["delay_samples"] == d
        hout = tmp_path / f"hil{d}"
        assert main(["--quiet", "hil", str(p), "--out", str(hout), "--duration", "0.02",
                     "--no-verify"]) == 0
        h = json.loads((hout / "results.json").read_text())
        assert h["hil"]["delay_samples"] == d
        res[d] = (r["cosim"], h["hil"])
    assert res[1][0]["peak_error"] != res[2][0]["peak_error"]


def test_replay_with_delay_reproduces_the_dac(hil_loop, tmp_path):
    from rcrid.hil.record import replay, save_result

    P, Cd, sc = hil_loop
    cfg = HILConfig(Ts=TS, n_ticks=sc.n_steps, quant=sc.quant, delay_samples=2)
    res = run_lockstep(ZOHPlant(P, TS), StateSpaceController(Cd, TS), HILSignals.default(1, 1),
                       sc.r, cfg, w=sc.d_out + sc.noise, d_in=sc.d_in,
                       act_faults={"ids": [ACT_BASE], "at": {"drop": [200]}})
    paths = save_result(res, tmp_path, log_format="asc")
    rp = replay(paths["traffic"], paths["dbc"], delay_samples=2)
    np.testing.assert_array_equal(rp["v"], res.v)
    summ = json.loads(Path(paths["summary"]).read_text())
    assert summ["summary"]["delay_samples"] == 2


def test_verification_details_name_the_delay(setup345, plant_v):
    from rcrid import verify
    from rcrid.study import load_study

    spec = load_study(ROOT / "studies" / "three_mass_345hz.toml").verify
    sc = make_scenario(Ts=TS, duration=0.01, n_ref=1, n_in=1, n_out=1,
                       move={"distance": 1e-4, "duration": 0.005})
    for d in (1, 2):
        s = _with_delay(setup345, d)
        checks = verify.cosim_checks(spec, s.reference(sc), setup=s)
        c = next(c for c in checks if c.criterion == "cosim_closed_loop_stable")
        assert f"with {d} sample(s) of delay" in c.detail
        assert c.measured == pytest.approx(
            float(np.max(np.abs(closed_loop_poles(s.plant_ss, s.realization.to_statespace(),
                                                  s.loop)))))
    dc = discretize(experimental_controller(3.5, plant_v), 1 / TS, "tustin", prewarp_hz=None)
    from rcrid.codegen.discretize import discretization_report

    rep = discretization_report(dc, plant=plant_v, delay_samples=3)
    c = verify.discretization_checks(spec, dc, rep)[0]
    assert "3 sample(s) of delay" in c.detail


def test_pipeline_results_carry_the_studys_delay(tmp_path):
    """``rcrid run`` of a small study with ``deploy.delay_samples = 2``: every stage that
    simulates the loop reports the delay it used, and the verification says it."""
    from test_pipeline import SMALL

    from rcrid import pipeline
    from rcrid.study import loads_study

    study = loads_study(SMALL + "[deploy]\ndelay_samples = 2\n")
    res = pipeline.run_pipeline(study, tmp_path / "run", echo=None)
    assert res["discrete"]["closed_loop_delay_samples"] == 2
    assert res["cosim"]["delay_samples"] == 2 and res["hil"]["delay_samples"] == 2
    assert res["cosim"]["max_rel_deviation_from_reference"] <= 1e-9
    crit = {c["criterion"]: c for c in res["verify"]["criteria"]}
    assert "with 2 sample(s) of delay" in crit["cosim_closed_loop_stable"]["detail"]
    assert "2 sample(s) of delay" in crit["discrete_closed_loop_stable"]["detail"]
    summ = json.loads((tmp_path / "run" / res["artifacts"]["hil_summary"]).read_text())
    assert summ["summary"]["delay_samples"] == 2
