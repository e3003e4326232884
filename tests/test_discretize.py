"""Discretization in delta form: Tustin (prewarped), ZOH, reports, closed-loop check."""

import control
import numpy as np
import pytest
import scipy.signal as sig
from rcrid.codegen.discretize import (
    DiscreteController,
    closed_loop_check,
    crossover_frequency,
    discretization_report,
    discretize,
    freqresp_continuous,
    freqresp_error,
)

from rcrid.controllers import experimental_controller
from rcrid.errors import CodegenError, InputError
from rcrid.plants import three_mass

FS = 1e4
TS = 1 / FS


def plant_volts():
    P = three_mass()
    return control.ss(P.A, 10.0 * P.B, P.C, P.D)  # 10 N/V actuator constant


def cexp(fbw):
    return experimental_controller(fbw, plant_volts())


def mats(sys):
    return [np.asarray(M, float) for M in (sys.A, sys.B, sys.C, sys.D)]


def test_tustin_without_prewarp_matches_scipy_bilinear():
    C = cexp(3.5)
    d = discretize(C, FS)
    assert d.prewarp_hz is None
    ad, bd, cd, dd, _ = sig.cont2discrete(tuple(mats(C)), TS, method="bilinear")
    S = d.to_statespace()
    np.testing.assert_allclose(S.A, ad, rtol=0, atol=1e-13)
    np.testing.assert_allclose(S.B, bd, rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(S.C, cd, rtol=1e-12)
    np.testing.assert_allclose(S.D, dd, rtol=1e-12)


def test_zoh_matches_scipy_zoh():
    C = cexp(3.5)
    d = discretize(C, FS, method="zoh")
    ad, bd, cd, dd, _ = sig.cont2discrete(tuple(mats(C)), TS, method="zoh")
    S = d.to_statespace()
    np.testing.assert_allclose(S.A, ad, rtol=0, atol=1e-13)
    np.testing.assert_allclose(S.B, bd, rtol=1e-10, atol=1e-18)
    np.testing.assert_allclose(S.C, cd)
    np.testing.assert_allclose(S.D, dd)


def test_prewarped_tustin_is_the_warped_bilinear_map():
    C = cexp(0.45)
    f0 = 0.3825
    d = discretize(C, FS, prewarp_hz=f0)
    w0 = 2 * np.pi * f0
    A, B, Cm, D = mats(C)
    rng = np.random.default_rng(1)
    z = np.exp(1j * rng.uniform(1e-5, 3.0, 20)) * rng.uniform(0.9, 1.1, 20)
    s = w0 / np.tan(w0 * TS / 2) * (z - 1) / (z + 1)
    Hc = np.array([(Cm @ np.linalg.solve(sk * np.eye(3) - A, B) + D)[0, 0] for sk in s])
    g = (z - 1) / TS
    Hd = np.array([(d.C @ np.linalg.solve(gk * np.eye(3) - d.A, d.B) + d.D)[0, 0] for gk in g])
    np.testing.assert_allclose(Hd, Hc, rtol=1e-9)
    fe = freqresp_error(d)
    assert fe["rel_err_at_prewarp"] < 1e-12
    # Tustin warping is largest at the top of the band, small well below it
    assert fe["f_at_max_hz"] > 0.5 * fe["f_max_hz"]
    low = fe["f_hz"] < 50
    assert np.max(fe["rel_err"][low]) < 1e-3


def test_delta_matrices_keep_slow_poles_exact():
    """0.45 Hz at 10 kHz: A_delta computed directly keeps the poles' relative precision."""
    C = cexp(0.45)
    d = discretize(C, FS, prewarp_hz=0.3825)
    tp = d.info["tustin_T_prime"]
    p = np.linalg.eigvals(np.asarray(C.A, float))
    mu_exact = np.sort_complex(p * tp / TS / (1 - p * tp / 2))  # (z - 1)/Ts of the bilinear map
    mu = np.sort_complex(np.linalg.eigvals(d.A))
    nz = np.abs(mu_exact) > 0
    np.testing.assert_allclose(mu[nz], mu_exact[nz], rtol=1e-12)
    assert np.min(np.abs(mu)) < 1e-12  # the integrator stays (numerically) at z = 1
    # stored in float32, the shift form Phi = I + Ts A_delta loses the digits that encode the
    # distance to z = 1, the delta form keeps them
    mu32 = np.sort_complex(np.linalg.eigvals(d.A.astype(np.float32).astype(float)))
    Phi32 = (np.eye(3) + TS * d.A).astype(np.float32).astype(float)
    mu_shift32 = np.sort_complex(np.linalg.eigvals((Phi32 - np.eye(3)) / TS))
    err_delta = np.max(np.abs(mu32[nz] - mu_exact[nz]) / np.abs(mu_exact[nz]))
    err_shift = np.max(np.abs(mu_shift32[nz] - mu_exact[nz]) / np.abs(mu_exact[nz]))
    assert err_delta < 1e-6
    assert err_shift > 100 * err_delta


def test_crossover_of_cexp_is_085_fbw():
    P = plant_volts()
    for fbw in (0.45, 345.0):
        fc = crossover_frequency(P, cexp(fbw))
        assert fc == pytest.approx(0.85 * fbw, rel=1e-6)
    d = discretize(cexp(0.45), FS, plant=P)
    assert d.prewarp_hz == pytest.approx(0.3825, rel=1e-6)
    assert "crossover" in d.info["prewarp_source"]


def _cl_poles_independent(P, d, delay):
    """Closed-loop poles from python-control interconnection of shift-form systems."""
    Pd = control.c2d(P, TS, "zoh")
    K = d.to_statespace()
    z = control.tf([1], [1] + [0] * delay, TS) if delay else control.tf([1], [1], TS)
    L = control.series(K, control.ss(z), Pd)
    cl = control.feedback(L, 1)
    return np.linalg.eigvals(np.asarray(cl.A))


@pytest.mark.parametrize("fbw", [0.45, 345.0])
def test_closed_loop_check_matches_independent_interconnection(fbw):
    P = plant_volts()
    d = discretize(cexp(fbw), FS, plant=P)
    cl = closed_loop_check(P, d, delay_samples=1)
    assert cl["stable"]
    ref = _cl_poles_independent(P, d, 1)
    assert cl["max_abs_pole"] == pytest.approx(np.max(np.abs(ref)), abs=1e-9)
    assert cl["max_abs_pole"] < 1
    assert cl["decay_margin"] > 0


@pytest.mark.parametrize("delay", [0, 2])
def test_closed_loop_check_other_delays_and_mimo(delay):
    rng = np.random.default_rng(4)
    P = control.ss(-np.diag([10.0, 200.0, 3000.0]) + rng.standard_normal((3, 3)),
                   rng.standard_normal((3, 2)), rng.standard_normal((2, 3)),
                   0.1 * rng.standard_normal((2, 2)))
    K = control.ss(-np.diag([1.0, 50.0]), rng.standard_normal((2, 2)),
                   rng.standard_normal((2, 2)), 0.2 * rng.standard_normal((2, 2)))
    d = discretize(K, FS)
    cl = closed_loop_check(P, d, delay_samples=delay)
    Pd = control.c2d(P, TS, "zoh")
    Kd = d.to_statespace()
    if delay:
        z = control.ss(control.tf([1], [1] + [0] * delay, TS))
        Kd = control.series(Kd, control.append(z, z))
    ref = np.linalg.eigvals(np.asarray(control.feedback(control.series(Kd, Pd), np.eye(2)).A))
    assert cl["max_abs_pole"] == pytest.approx(np.max(np.abs(ref)), abs=1e-9)
    assert cl["stable"] == bool(np.max(np.abs(ref)) < 1)


def test_closed_loop_check_detects_instability_from_delay():
    P = plant_volts()
    d = discretize(cexp(345.0), FS, plant=P)
    cl = closed_loop_check(P, d, delay_samples=4)
    ref = _cl_poles_independent(P, d, 4)
    assert not cl["stable"]
    assert np.max(np.abs(ref)) > 1
    assert cl["max_abs_pole"] == pytest.approx(np.max(np.abs(ref)), abs=1e-9)


def test_report_contents():
    P = plant_volts()
    d = discretize(cexp(0.45), FS, plant=P)
    rep = discretization_report(d, P)
    assert rep["closed_loop_stable"] is True
    assert rep["freqresp_f_max_hz"] == pytest.approx(FS / 4)
    assert 0 < rep["freqresp_max_rel_err"] < 1
    assert rep["freqresp_rel_err_at_prewarp"] < 1e-12
    assert rep["closed_loop_delay_samples"] == 1


def test_mimo_freqresp_and_from_statespace():
    rng = np.random.default_rng(3)
    A = -np.diag(rng.uniform(1, 500, 6)) + 10 * rng.standard_normal((6, 6)) * 0.1
    C = control.ss(A, rng.standard_normal((6, 2)), rng.standard_normal((3, 6)),
                   rng.standard_normal((3, 2)))
    d = discretize(C, FS, prewarp_hz=50.0)
    f = np.array([50.0])
    np.testing.assert_allclose(d.freqresp(f), freqresp_continuous(*mats(C), f), rtol=1e-10)
    d2 = DiscreteController.from_statespace(d.to_statespace())
    fg = np.logspace(-1, 3, 30)
    np.testing.assert_allclose(d2.freqresp(fg), d.freqresp(fg), rtol=1e-8, atol=1e-12)


def test_bad_inputs():
    C = cexp(3.5)
    with pytest.raises(InputError, match="fs"):
        discretize(C, -1.0)
    with pytest.raises(InputError, match="prewarp"):
        discretize(C, FS, prewarp_hz=6000.0)
    with pytest.raises(InputError, match="unknown discretization"):
        discretize(C, FS, method="foh")
    with pytest.raises(InputError, match="already discrete"):
        discretize(control.c2d(C, TS), FS)
    with pytest.raises(InputError, match="NaN"):
        discretize(control.ss([[np.nan]], [[1]], [[1]], [[0]]), FS)
    with pytest.raises(InputError, match="not discrete"):
        DiscreteController.from_statespace(C)
    # a pole exactly at s = 2/Ts makes Tustin singular
    with pytest.raises(CodegenError, match="singular"):
        discretize(control.ss([[2 * FS]], [[1]], [[1]], [[0]]), FS)


def _loop_sensitivity_on_grid(P, dctrl, d, f):
    """|S| of the deployed loop from frequency responses alone: ZOH plant by python-control,
    the controller's own response, z^-d."""
    Pd = control.sample_system(P, dctrl.ts, "zoh")
    w = 2 * np.pi * f
    Hp = control.frequency_response(Pd, w).complex.reshape(-1)
    Hc = dctrl.freqresp(f)[:, 0, 0]
    z = np.exp(1j * w * dctrl.ts)
    return np.abs(1.0 / (1.0 + Hp * Hc * z ** (-d)))


@pytest.mark.parametrize("fs, d", [(2000.0, 1), (2000.0, 0), (400.0, 1), (400.0, 2)])
def test_deployed_modulus_margin_is_the_sampled_loops(fs, d):
    from rcrid.codegen.discretize import deployed_modulus_margin, discretize

    from rcrid.closedloop import modulus_margin

    P = control.ss(control.tf([1.0], [1.0, 1.0, 0.0]))           # 1/(s(s+1))
    C = control.ss(control.tf([60.0, 300.0], [1.0, 100.0]))      # a lead
    dctrl = discretize(C, fs, "tustin")
    mm = deployed_modulus_margin(P, dctrl, d)
    nyq = fs / 2
    f = np.linspace(1e-3, nyq * (1 - 1e-9), 200001)
    grid = np.max(_loop_sensitivity_on_grid(P, dctrl, d, f))
    assert mm["norm"] >= grid * (1 - 1e-12)            # a bound, never below a sample
    assert mm["norm"] == pytest.approx(grid, rel=1e-4)
    assert mm["margin"] == pytest.approx(1 / mm["norm"])
    cont, _ = modulus_margin(P, C)
    # the deployed loop loses margin to the hold and the delay, more at a lower rate
    assert mm["margin"] < cont
    if fs == 400.0 and d == 2:
        slow = deployed_modulus_margin(P, dctrl, 1)["margin"]
        assert mm["margin"] < slow


def test_deployed_modulus_margin_of_an_unstable_deployed_loop_is_zero():
    from rcrid.codegen.discretize import deployed_modulus_margin, discretize

    P = control.ss(control.tf([1.0], [1.0, 1.0, 0.0]))
    C = control.ss(control.tf([6e4, 3e5], [1.0, 100.0]))  # 1000x the gain: |z| = 1.10
    assert deployed_modulus_margin(P, discretize(C, 400.0, "tustin"), 1)["margin"] == 0.0
