"""Co-simulation through FMUs: equivalence with the pure-Python loop, and the compiled
runner's bit-for-bit identity with the Python master (three-mass system)."""

from __future__ import annotations

import numpy as np
import pytest
from rcrid.codegen.plantfmu import three_mass_model

from rcrid.controllers import experimental_controller
from rcrid.plants import three_mass
from rcrid.scenarios import make_scenario
from rcrid.sim.fmu import CosimError
from rcrid.sim.loop import LoopConfig
from rcrid.sim.master import CosimMaster
from rcrid.sim.results import CosimResult
from rcrid.sim.setup import make_setup

TS = 1e-4
REL = 1e-9


@pytest.fixture(scope="module")
def setups(tmp_path_factory, plant_fmus):
    work = tmp_path_factory.mktemp("cosim")
    P = three_mass() * 10.0  # controller output in V, 10 N/V
    pf = {v: plant_fmus[("three_mass", v)] for v in (2, 3)}  # session-built plant FMUs
    s35 = make_setup(three_mass_model(), experimental_controller(3.5, P), work / "c35",
                     name="cexp35", plant_fmus=pf)
    s345 = make_setup(three_mass_model(), experimental_controller(345.0, P), work / "c345",
                      name="cexp345", plant_fmus=pf)
    return {"3.5": s35, "345": s345}


def _scenario(duration, *, noise=1e-9, quant=1e-9, move_time=0.01, din=0.1):
    return make_scenario(
        Ts=TS, duration=duration, n_ref=1, n_in=1, n_out=1,
        move={"distance": 1e-3, "duration": move_time, "t_start": 0.005},
        input_steps=[{"t": 0.6 * duration, "amplitude": din}],
        output_steps=[{"t": 0.8 * duration, "amplitude": 1e-6}],
        noise_sigma=noise, seed=5, quant=quant,
    )


def _rel(a, b):
    return np.max(np.abs(a - b)) / np.max(np.abs(b))


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("case", ["3.5", "345"])
def test_master_matches_reference(setups, case, version):
    """FMU co-simulation == pure-Python discrete loop (ZOH plant, reference stepper, delay)."""
    s = setups[case]
    sc = _scenario(0.25 if case == "3.5" else 0.05, quant=0.0)
    ref = s.reference(sc)
    res = s.master(version).run(sc)
    for name in ("y", "u", "e", "u_plant"):
        assert _rel(getattr(res, name), getattr(ref, name)) <= REL, name
    assert np.array_equal(res.sat, ref.sat)
    if case == "345":
        # the 1 mm / 10 ms move saturates the 10 V actuator briefly (anti-windup test)
        assert 0 < res.sat.sum() < 50
        assert np.max(np.abs(res.u)) == 10.0
    assert res.meta["fmi_versions"] == [version, version]


@pytest.mark.parametrize("cv,pv", [(2, 2), (3, 3), (2, 3)])
def test_compiled_runner_bit_identical(setups, cv, pv, tmp_path):
    s = setups["345"]
    sc = _scenario(0.05)  # noise, quantization, both disturbances, saturation
    a = s.master(cv, pv).run(sc)
    b = s.runner(cv, pv, build_dir=tmp_path / "runner").run(sc)
    assert b.engine == "c-runner" and a.engine == "python-master"
    for name in CosimResult.ARRAYS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.shape == y.shape and np.array_equal(x, y), name
    assert a.sat.sum() > 0
    # the result files are identical as well (apart from the engine name)
    from rcrid.sim.results import load_results, save_results

    pa = save_results(a, tmp_path / "a")
    pb = save_results(b, tmp_path / "b")
    assert pa["csv"].read_bytes() == pb["csv"].read_bytes()
    za, zb = load_results(pa["npz"]), load_results(pb["npz"])
    assert all(np.array_equal(za[k], zb[k]) for k in CosimResult.ARRAYS)


def test_communication_points_are_k_times_ts(setups, monkeypatch):
    """The master passes t_k = k*Ts (computed from the integer k, never accumulated)."""
    from rcrid.sim.fmu import FMUInstance

    seen = []
    orig = FMUInstance.stepper

    def spy(self):
        f = orig(self)

        def step(t, h):
            seen.append((self.path.name, t, h))
            return f(t, h)

        return step

    monkeypatch.setattr(FMUInstance, "stepper", spy)
    s = setups["3.5"]
    sc = _scenario(0.2, noise=0.0, quant=0.0)
    s.master(2).run(sc)
    for name in {n for n, _, _ in seen}:
        ts = [t for n, t, _ in seen if n == name]
        assert ts == [k * TS for k in range(sc.n_steps)]
        assert all(h == TS for n, _, h in seen if n == name)
    acc = 0.0
    for _ in range(sc.n_steps - 1):
        acc += TS
    assert acc != (sc.n_steps - 1) * TS  # accumulation would have drifted


def test_long_run_compiled_matches_reference(setups):
    """A 20 000-step run through the compiled runner stays on the reference."""
    s = setups["3.5"]
    sc = _scenario(2.0, noise=0.0, quant=0.0)
    res = s.runner(2).run(sc)
    ref = s.reference(sc.truncated(3000))
    assert _rel(res.y[:3000], ref.y) <= REL
    assert res.n_steps == 20000 and np.isfinite(res.y).all()


def test_wrong_step_is_reported(setups):
    s = setups["3.5"]
    loop2 = LoopConfig(Ts=2 * TS, n_in=1, n_out=1)
    sc = make_scenario(Ts=2 * TS, duration=0.01, n_ref=1, n_in=1, n_out=1)
    m = CosimMaster(s.controller_fmus[2], s.plant_fmus[2], loop2, s.controller_ports,
                    s.plant_ports)
    with pytest.raises(CosimError, match="step 0"):
        m.run(sc)
    from rcrid.sim.runner import CompiledRunner

    r = CompiledRunner(s.controller_fmus[3], s.plant_fmus[3], loop2, s.controller_ports,
                       s.plant_ports)
    with pytest.raises(CosimError, match="step 0"):
        r.run(sc)


def test_scenario_mismatch_rejected(setups):
    s = setups["3.5"]
    sc = make_scenario(Ts=TS, duration=0.01, n_ref=2, n_in=1, n_out=1)
    with pytest.raises(ValueError, match="channel counts"):
        s.master(2).run(sc)
