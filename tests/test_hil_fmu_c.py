"""The target with the plant FMU, and the node with the generated C controller."""

from __future__ import annotations

from pathlib import Path

import control
import numpy as np
import pytest
from rcrid.hil.controller import CControllerStep, StateSpaceController
from rcrid.hil.dbc import HILSignals
from rcrid.hil.plant import FMUPlant, ZOHPlant
from rcrid.hil.runner import HILConfig, run_lockstep

from rcrid.controllers import experimental_controller
from rcrid.errors import InputError
from rcrid.plants import three_mass

TS = 1e-4
BUILD = Path(__file__).resolve().parent.parent / "fmus" / "build"


@pytest.fixture(scope="module")
def fmu_paths(request):
    paths = {v: BUILD / f"three_mass_fmi{v}.fmu" for v in (2, 3)}
    if not all(p.is_file() for p in paths.values()):
        built = request.getfixturevalue("plant_fmus")
        paths = {v: built[("three_mass", v)] for v in (2, 3)}
    return paths


@pytest.fixture(scope="module")
def loop():
    P = three_mass() * 10.0  # the FMU's input is volts with a 10 N/V force constant
    Cd = control.sample_system(experimental_controller(20.0, P), TS, method="tustin")
    n = 1200
    r = np.zeros((n, 1))
    r[100:, 0] = 2e-4
    return P, Cd, r, n


@pytest.mark.parametrize("version", [2, 3])
def test_fmu_plant_stepper_matches_zoh(fmu_paths, version):
    P = three_mass() * 10.0
    f = FMUPlant(fmu_paths[version], TS)
    z = ZOHPlant(P, TS)
    assert (f.n_u, f.n_y) == (1, 1)
    rng = np.random.default_rng(version)
    for _ in range(300):
        np.testing.assert_allclose(f.read(), z.read(), rtol=1e-12, atol=1e-18)
        u = [float(rng.uniform(-5, 5))]
        f.write(u)
        z.write(u)
        f.advance()
        z.advance()
    f.reset()
    z.reset()
    np.testing.assert_array_equal(f.read(), z.read())
    f.close()


def test_fmu_plant_bad_input(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        FMUPlant(tmp_path / "nope.fmu", TS)


@pytest.mark.parametrize("version", [2, 3])
def test_lockstep_with_fmu_plant_equals_zoh_plant(fmu_paths, loop, version):
    P, Cd, r, n = loop
    cfg = HILConfig(Ts=TS, n_ticks=n, quant=1e-9)
    a = run_lockstep(FMUPlant(fmu_paths[version], TS), StateSpaceController(Cd, TS),
                     HILSignals.default(1, 1), r, cfg)
    b = run_lockstep(ZOHPlant(P, TS), StateSpaceController(Cd, TS), HILSignals.default(1, 1),
                     r, cfg)
    np.testing.assert_allclose(a.y, b.y, rtol=1e-12, atol=1e-18)
    np.testing.assert_array_equal(a.s, b.s)  # identical after the 1 nm ADC
    np.testing.assert_array_equal(a.v, b.v)
    assert a.target["missed"] == 0


def test_lockstep_with_generated_c_controller(tmp_path, loop):
    from rcrid.codegen.cbinding import CController
    from rcrid.codegen.csource import generate_c

    P, Cd, r, n = loop
    cc = CController(generate_c(Cd, "hilc", tmp_path))
    fast, slow = CControllerStep(cc), CControllerStep(cc.spawn(), fast=False)
    assert fast.fast and not slow.fast
    cfg = HILConfig(Ts=TS, n_ticks=n, quant=1e-9)
    sig = HILSignals.default(1, 1)
    a = run_lockstep(ZOHPlant(P, TS), fast, sig, r, cfg)
    b = run_lockstep(ZOHPlant(P, TS), slow, sig, r, cfg)
    c = run_lockstep(ZOHPlant(P, TS), StateSpaceController(Cd, TS), sig, r, cfg)
    np.testing.assert_array_equal(a.node_v, b.node_v)  # fast ctypes path == binding's step
    np.testing.assert_array_equal(a.y, b.y)
    # the C core (delta-operator realization) agrees with the Python StateSpace step
    np.testing.assert_allclose(a.node_v, c.node_v, rtol=0, atol=1e-9 * np.abs(c.node_v).max())
    assert a.target["missed"] == 0 and fast.faults == 0
