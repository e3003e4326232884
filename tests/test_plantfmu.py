"""Plant FMUs: exact ZOH against an independent scipy simulation, validation,
simulate_fmu, bad input, noise/quantization/clamping parameters, build-time validation."""

from __future__ import annotations

import math

import fmpy
import numpy as np
import pytest
import scipy.signal
from _fmu_driver import FMICallException, Slave
from fmpy.validation import validate_fmu
from rcrid.codegen.plantfmu import build_plant_file, load_plant_model, reference_noise

from rcrid.errors import InputError
from rcrid.plants import plant_file

TS = 1e-4
PLANTS = ["three_mass", "reticle_stage"]
VERSIONS = [2, 3]


@pytest.fixture(scope="module")
def models():
    return {n: load_plant_model(plant_file(n)) for n in PLANTS}


def multisine(n_samples, n_ch, seed=0, rms=1.0):
    """Random-phase multisine, 20 lines between 1 and 300 Hz per channel, rms ``rms`` V."""
    rng = np.random.default_rng(seed)
    t = np.arange(n_samples) * TS
    u = np.zeros((n_samples, n_ch))
    for c in range(n_ch):
        f = rng.choice(np.arange(1, 301), 20, replace=False)
        ph = rng.uniform(0, 2 * np.pi, 20)
        u[:, c] = np.sin(2 * np.pi * f[None, :] * t[:, None] + ph[None, :]).sum(1)
        u[:, c] *= rms / np.sqrt(10.0)
    return u


def reference(model, u):
    """Independent exact discrete simulation: scipy cont2discrete (zoh) + a plain loop.

    The FMU input is a voltage; the model input is ``k_act / k_nominal`` times it.
    """
    g = model.k_act / model.k_nominal
    Ad, Bd, Cd, Dd, _ = scipy.signal.cont2discrete((model.A, model.B * g, model.C, model.D * g),
                                                   TS, method="zoh")
    x = model.x0.copy()
    y = np.empty((u.shape[0], Cd.shape[0]))
    for k in range(u.shape[0]):
        y[k] = Cd @ x + Dd @ u[k]
        x = Ad @ x + Bd @ u[k]
    return y


def run_fmu(path, u, start=None):
    s = Slave(path).init(start)
    nu = u.shape[1]
    names_u = [f"u{i + 1}" for i in range(nu)]
    ny = sum(1 for v in s.md.modelVariables if v.name.startswith("y") and v.causality == "output")
    names_y = [f"y{i + 1}" for i in range(ny)]
    qn = [v.name for v in s.md.modelVariables if v.name.startswith("q_")]
    y = np.empty((u.shape[0], ny))
    q = np.empty((u.shape[0], len(qn)))
    try:
        for k in range(u.shape[0]):
            s.set(names_u, u[k])
            out = s.get(names_y + qn)
            y[k], q[k] = out[:ny], out[ny:]
            s.step(k * TS, TS)
    finally:
        s.close()
    return y, q


def rel_err(y, yref):
    scale = np.max(np.abs(yref), axis=0)
    assert np.all(scale > 0)
    return np.max(np.abs(y - yref), axis=0) / scale


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("plant", PLANTS)
def test_multisine_matches_exact_discrete_simulation(plant_fmus, models, plant, version):
    model = models[plant]
    u = multisine(10000, model.B.shape[1], seed=version)  # 1 s at Ts = 100 us
    y, q = run_fmu(plant_fmus[(plant, version)], u)
    yref = reference(model, u)
    assert np.max(rel_err(y, yref)) < 1e-10
    if model.Ty is not None:
        qref = yref @ model.Ty.T
        assert q.shape[1] == 6
        assert np.max(rel_err(q, qref)) < 1e-10


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("plant", PLANTS)
def test_validate_fmu_reports_no_problems(plant_fmus, plant, version):
    assert validate_fmu(str(plant_fmus[(plant, version)])) == []


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("plant", PLANTS)
def test_simulate_fmu_reproduces_reference(plant_fmus, models, plant, version):
    model = models[plant]
    n = 2000
    u = multisine(n, model.B.shape[1], seed=10 + version)
    nu = u.shape[1]
    sig = np.zeros(n, dtype=[("time", float)] + [(f"u{i + 1}", float) for i in range(nu)])
    sig["time"] = np.arange(n) * TS
    for i in range(nu):
        sig[f"u{i + 1}"] = u[:, i]
    ny = model.C.shape[0]
    res = fmpy.simulate_fmu(str(plant_fmus[(plant, version)]), stop_time=(n - 1) * TS,
                            output_interval=TS, input=sig,
                            output=[f"y{i + 1}" for i in range(ny)])
    y = np.column_stack([res[f"y{i + 1}"] for i in range(ny)])
    assert y.shape == (n, ny)
    assert np.max(rel_err(y, reference(model, u))) < 1e-10


@pytest.mark.parametrize("version", VERSIONS)
def test_nan_input_is_an_error_with_logged_message(plant_fmus, version):
    s = Slave(plant_fmus[("reticle_stage", version)]).init()
    try:
        with pytest.raises(FMICallException) as exc:
            s.set(["u3"], [math.nan])
        assert exc.value.status == 3
        assert any("u3" in m and "NaN" in m for m in s.errors())
        s.step(0.0, TS)  # still usable, input unchanged
        assert s.get(["u3"]) == [0.0]
    finally:
        s.close()


@pytest.mark.parametrize("version", VERSIONS)
def test_step_must_be_integer_multiple_of_h(plant_fmus, models, version):
    path = plant_fmus[("three_mass", version)]
    s = Slave(path).init()
    try:
        for bad in (0.5 * TS, 1.5 * TS, 1.0001 * TS):
            with pytest.raises(FMICallException):
                s.step(0.0, bad)
        assert sum("integer multiple" in m for m in s.errors()) == 3
        # one step of 10 h equals ten steps of h, bit for bit
        s.set(["u1"], [0.3])
        s.step(0.0, 10 * TS)
        y10 = s.get(["y1"])
    finally:
        s.close()
    s = Slave(path).init()
    try:
        s.set(["u1"], [0.3])
        for k in range(10):
            s.step(k * TS, TS)
        assert s.get(["y1"]) == y10
    finally:
        s.close()


@pytest.mark.parametrize("version", VERSIONS)
def test_noise_is_the_documented_counter_based_generator(plant_fmus, version):
    n, seed, std = 200, 42, 1e-7
    u = multisine(n, 14, seed=3)
    clean, _ = run_fmu(plant_fmus[("reticle_stage", version)], u)
    noisy, _ = run_fmu(plant_fmus[("reticle_stage", version)], u,
                       {"noise_std": std, "noise_seed": seed})
    expect = std * np.array([[reference_noise(seed, k, i) for i in range(14)] for k in range(n)])
    assert np.max(np.abs((noisy - clean) - expect)) < 1e-12 * std + 1e-18
    z = (noisy - clean).ravel() / std
    assert abs(z.mean()) < 0.15 and 0.9 < z.std() < 1.1
    other, _ = run_fmu(plant_fmus[("reticle_stage", version)], u,
                       {"noise_std": std, "noise_seed": seed + 1})
    assert not np.allclose(other, noisy)


@pytest.mark.parametrize("version", VERSIONS)
def test_quantization_rounds_to_grid(plant_fmus, version):
    q = 1e-9
    u = multisine(500, 1, seed=5)
    clean, _ = run_fmu(plant_fmus[("three_mass", version)], u)
    quant, _ = run_fmu(plant_fmus[("three_mass", version)], u, {"quant_step": q})
    assert np.array_equal(quant, np.floor(clean / q + 0.5) * q)
    assert np.max(np.abs(quant - clean)) <= 0.5 * q * (1 + 1e-9)
    assert len(np.unique(quant)) > 10


@pytest.mark.parametrize("version", VERSIONS)
def test_force_constant_scales_and_range_clamps(plant_fmus, models, version):
    path = plant_fmus[("three_mass", version)]
    u = multisine(400, 1, seed=8)
    y10, _ = run_fmu(path, u)
    y20, _ = run_fmu(path, u, {"k_act": 20.0})
    np.testing.assert_allclose(y20, 2 * y10, rtol=1e-12, atol=1e-18)
    # inputs beyond u_max are clamped and counted
    big = np.full((50, 1), 25.0)
    s = Slave(path).init({"u_max": 10.0})
    try:
        for k in range(50):
            s.set(["u1"], big[k])
            s.step(k * TS, TS)
        y_clamped = s.get(["y1"])[0]
        assert s.get_int(["n_clamped"]) == [50]
    finally:
        s.close()
    y_lim, _ = run_fmu(path, np.full((51, 1), 10.0))
    assert y_clamped == y_lim[-1, 0]
    with pytest.raises(FMICallException):
        Slave(path).init({"k_act": -1.0})


@pytest.mark.parametrize("version", VERSIONS)
def test_initial_state_parameter(plant_fmus, models, version):
    model = models["three_mass"]
    x0 = np.array([1e-3, 2e-3, -1e-3, 0.0, 0.01, 0.0])
    s = Slave(plant_fmus[("three_mass", version)]).init({f"x0_{i + 1}": x0[i]
                                                            for i in range(6)})
    try:
        ys = []
        for k in range(100):
            ys.append(s.get(["y1"])[0])
            s.step(k * TS, TS)
    finally:
        s.close()
    model_x0 = type(model)(**{**model.__dict__, "x0": x0})
    np.testing.assert_allclose(ys, reference(model_x0, np.zeros((100, 1)))[:, 0],
                               rtol=1e-12, atol=1e-18)


def test_plant_file_with_missing_or_inconsistent_field_is_refused(tmp_path):
    text = plant_file("three_mass").read_text()
    missing = tmp_path / "missing.toml"
    missing.write_text("\n".join(line for line in text.splitlines()
                                 if not line.startswith("k2 ")))
    with pytest.raises(InputError, match="k2"):
        build_plant_file(missing, tmp_path / "out")
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace('m1 = { value = 1.0', 'm1 = { value = -1.0'))
    with pytest.raises(InputError, match="m1"):
        build_plant_file(bad, tmp_path / "out")
    text = plant_file("reticle_stage").read_text()
    nofc = tmp_path / "nofc.toml"
    nofc.write_text("\n".join(line for line in text.splitlines()
                              if not line.startswith("force_constant")))
    with pytest.raises(InputError, match="actuators.force_constant"):
        build_plant_file(nofc, tmp_path / "out")
    axis = tmp_path / "axis.toml"
    axis.write_text(text.replace('{ name = "ax1", axis = "x"', '{ name = "ax1", axis = "w"'))
    with pytest.raises(InputError, match=r"actuators.list\[0\].axis"):
        build_plant_file(axis, tmp_path / "out")
    assert not (tmp_path / "out").exists() or not list((tmp_path / "out").iterdir())


def test_build_fmus_command(tmp_path, capsys):
    from rcrid.cli import main

    assert main(["build-fmus", str(plant_file("three_mass")), "--out", str(tmp_path),
                 "--fmi", "3"]) == 0
    assert (tmp_path / "three_mass_fmi3.fmu").is_file()
    assert not (tmp_path / "three_mass_fmi2.fmu").exists()
    assert "three_mass_fmi3.fmu" in capsys.readouterr().out
