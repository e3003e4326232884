"""Closed-loop identification experiment through the FMUs (shortened: 0.05..1000 Hz,
20 s periods, 1 transient + 2 steady-state periods = 600 000 steps through the compiled
runner). The full experiment (0.01 Hz, 4 periods) runs in ``make bench``."""

from __future__ import annotations

import numpy as np
import pytest

from rcrid.clexperiment import (
    ExperimentConfig,
    closed_loop_identification,
    estimate_frf,
    excited_lines,
    multisine,
)
from rcrid.errors import InputError


@pytest.fixture(scope="module")
def result(tmp_path_factory, plant_fmus):
    cfg = ExperimentConfig(fbw_hz=3.5, f_min_hz=0.05, n_lines=200, periods=2,
                           transient_periods=1, orders=(2, 4, 6), noise_std=1e-9, seed=4)
    return closed_loop_identification(
        cfg, tmp_path_factory.mktemp("clexp"),
        plant_fmus={2: plant_fmus[("three_mass", 2)]})


def test_experiment_selects_exact_order_and_gamma_within_noise(result):
    s = result.summary()
    assert result.cosim.engine == "c-runner" and result.cosim.n_steps == 600_000
    assert not result.cosim.sat.any()
    assert s["selected_experiment"] == s["selected_exact_benchmark_grid"] == 4
    assert s["same_order"]
    # the noise level is real (nonzero) and the 3-sigma estimate from the periods covers it
    assert 0 < s["d_noise"] <= s["d_noise_3sigma"]
    for row in s["gamma"]:
        assert row["abs_diff"] <= row["tolerance"], row
    assert s["gamma_agrees"]


def test_experiment_frf_close_to_sampled_plant(result):
    rel = np.abs(result.H_est - result.H_zoh) / np.abs(result.H_zoh)
    assert np.median(rel) < 1e-5
    # the estimate is of the sampled (ZOH) plant, not the continuous one: at 1 kHz the
    # half-sample phase lag of the DAC is visible and much larger than the noise
    hi = result.f_hz > 500
    assert np.median(np.abs(result.H_zoh[hi] - result.H_cont[hi]) / np.abs(result.H_cont[hi])) \
        > 100 * np.median(rel[hi])


def test_multisine_and_estimator_properties():
    cfg = ExperimentConfig(f_min_hz=1.0, f_max_hz=400.0, n_lines=50, periods=3,
                           transient_periods=0, amplitude=0.7, seed=1)
    k = excited_lines(cfg)
    assert np.all(np.diff(k) > 0) and k[0] == 1 and k[-1] == 400
    x = multisine(cfg, k)
    assert x.size == cfg.samples_per_period
    assert np.sqrt(np.mean(x**2)) == pytest.approx(0.7)
    X = np.fft.rfft(x)
    mask = np.zeros(X.size, bool)
    mask[k] = True
    assert np.max(np.abs(X[~mask])) < 1e-9 * np.max(np.abs(X[mask]))  # only the lines
    # estimator on a known FIR system y[n] = 0.5 u[n] + 0.25 u[n-1] (periodic input)
    u = np.tile(x, 3)
    y = 0.5 * u + 0.25 * np.roll(u, 1)
    H, var = estimate_frf(u, y, cfg, k)
    z = np.exp(-2j * np.pi * k / cfg.samples_per_period)
    assert np.allclose(H, 0.5 + 0.25 * z, rtol=1e-10)
    assert np.all(var < 1e-20)
    # the project's FRF estimator gives the same on the same data (r1 channel, u = r1)
    from rcrid.estimation import estimate_four_block

    rng = np.random.default_rng(0)
    yn = y + 1e-3 * rng.standard_normal(y.size)
    est = estimate_four_block(u[None, :, None], np.stack([yn, u], axis=1)[None], cfg.fs_hz,
                              cfg.samples_per_period, k, 1, 1, n_transient=0, channels="r1")
    H2, _ = estimate_frf(u, yn, cfg, k)
    assert np.allclose(est.Po.H[:, 0, 0], H2, rtol=1e-12)
    with pytest.raises(InputError):
        ExperimentConfig(f_min_hz=10.0, f_max_hz=5.0)


def test_gamma_tolerance_bound_holds_for_a_known_perturbation():
    """The tolerance argument: |gamma(H1) - gamma(H2)| <= max_k sigma(W (T(P1) - T(P2)) V)
    for the same C_exp and weights -- checked with a deliberate 0.3 % FRF perturbation,
    far above the experiment's noise, on its own (no co-simulation)."""
    from rcrid.clexperiment import weighted_distance
    from rcrid.controllers import experimental_controller
    from rcrid.frf import FRF, freqresp
    from rcrid.ordersel import select_order
    from rcrid.plants import three_mass
    from rcrid.weights import loop_shaping_weights

    P = three_mass()
    C = experimental_controller(3.5, P)
    w = loop_shaping_weights(3.5, P)
    f = np.unique(np.round(np.geomspace(0.05, 1000, 120) / 0.05)) * 0.05
    H1 = freqresp(P, f)[:, 0, 0]
    rng = np.random.default_rng(3)
    H2 = H1 * (1 + 3e-3 * (rng.standard_normal(f.size) + 1j * rng.standard_normal(f.size)))
    d = float(np.max(weighted_distance(H1, H2, C, w, f)))
    kw = dict(progress_bar=False, keep_models=False)
    s1 = select_order(FRF(f, H1), C, w, (2, 4), **kw)
    s2 = select_order(FRF(f, H2), C, w, (2, 4), **kw)
    dg = np.abs(s1.gamma - s2.gamma)
    assert np.all(dg <= d + 1e-3 * s1.gamma), (dg, d)
    assert np.max(dg) > 0.05 * d  # the perturbation does move gamma: the bound is not vacuous


def test_frf_from_experiment_for_a_study(tmp_path, plant_fmus):
    """The pipeline entry: the study's [frf.experiment] table (channels r2r1 by default),
    shortened by overrides; the FRF is in N -> m and close to the sampled plant."""
    import control

    from rcrid.cases import case_for
    from rcrid.frf import freqresp
    from rcrid.plants import three_mass
    from rcrid.study import load_study

    study = load_study("three_mass_3p5hz")
    # 4 s periods, two discarded: the slow closed-loop pole (C_exp's integrator zero at
    # 0.3 Hz) must have decayed, or its transient leaks into every line
    frf, info = case_for(study).frf_experiment(
        tmp_path, f_min_hz=0.25, n_lines=40, periods=2, transient_periods=2, noise_std=1e-9,
        plant_fmus={2: plant_fmus[("three_mass", 2)]})
    assert info["channels"] == study.frf.experiment.channels == "r2r1"
    assert [e["excited"] for e in info["experiments"]] == ["r2[0]", "r1[0]"]
    assert frf.input_units == ("N",) and frf.output_units == ("m",)
    Hz = freqresp(control.sample_system(three_mass(), 1e-4, "zoh"), frf.f_hz)
    rel = np.abs(frf.H - Hz) / np.abs(Hz)
    assert np.median(rel) < 1e-4
