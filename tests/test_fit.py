"""Lawson-SK-GN solver on synthetic and benchmark data."""

from __future__ import annotations

import control
import numpy as np
import pytest

from rcrid.controllers import experimental_controller
from rcrid.errors import InputError
from rcrid.fit import FitOptions, FitProblem, fit, model_factors
from rcrid.frf import FRF, benchmark_grid, freqresp
from rcrid.modelset import prepare_problem
from rcrid.plants import three_mass
from rcrid.rmfd import RMFDStructure, to_statespace
from rcrid.weights import loop_shaping_weights

F = benchmark_grid()


@pytest.fixture(scope="module")
def problem35():
    P = three_mass()
    frf = FRF.from_system(P, F)
    C = experimental_controller(3.5, P)
    w = loop_shaping_weights(3.5, P)
    prob, fac, g = prepare_problem(frf, C, w)
    return P, frf, prob


def test_three_mass_in_class_gamma(problem35):
    P, frf, prob = problem35
    st = RMFDStructure((6,), 1, reldeg2=True, rigid_body=True)
    res = fit(prob, st)
    assert res.gamma < 1e-7
    # the realized model reproduces the plant (independent evaluation by state space)
    Ph = to_statespace(st, res.basis, res.theta)
    H = freqresp(Ph, F)
    assert np.max(np.abs(H - frf.H) / np.abs(frf.H)) < 1e-6
    # history: cost, gamma and condition number per iteration
    assert {"stage", "cost", "gamma", "cond"} <= set(res.history[0])
    assert all(np.isfinite(h["cost"]) for h in res.history)
    assert res.max_cond < 1e8
    # the returned iterate is the best Lawson iterate
    lg = [h["gamma"] for h in res.history if h["stage"] == "lawson"]
    assert res.gamma == pytest.approx(min(lg))


def test_gn_step_control_is_monotone(problem35):
    _, _, prob = problem35
    st = RMFDStructure((4,), 1, reldeg2=True, rigid_body=True)
    res = fit(prob, st, FitOptions(max_lawson=3))
    for j in range(3):
        c = [h["cost"] for h in res.history if h["stage"] == "gn" and h["lawson"] == j]
        assert all(b < a for a, b in zip(c, c[1:], strict=False))


def test_lawson_reduces_peak_error():
    """Lawson iterations approximate the l-inf criterion: gamma below the plain l2 fit."""
    P = three_mass()
    frf = FRF.from_system(P, F)
    prob, _, _ = prepare_problem(frf, experimental_controller(345.0, P),
                                 loop_shaping_weights(345.0, P))
    st = RMFDStructure((4,), 1, reldeg2=True, rigid_body=True)
    l2 = fit(prob, st, FitOptions(lawson=False))
    linf = fit(prob, st, FitOptions(lawson_patience=8, max_lawson=12))
    assert linf.gamma < 0.99 * l2.gamma  # the best iterate j=0 is the l2 fit itself


def test_synthetic_high_order_over_five_decades():
    """A 20th-order rigid-body system with modes spread over 5 decades, unit controller."""
    wn = 2 * np.pi * np.geomspace(0.05, 300, 9)
    num = [1.0]
    den = [1.0, 0.0, 0.0]
    for k, w in enumerate(wn):
        z = 0.01 + 0.01 * (k % 3)
        den = np.polymul(den, [1 / w**2, 2 * z / w, 1.0])
        if k < 8:
            wz = w * 1.3
            num = np.polymul(num, [1 / wz**2, 2 * z / wz, 1.0])
    P = control.ss(control.tf(num, den))
    assert P.nstates == 20
    f = np.logspace(-2.5, 2.5 + np.log10(3), 1200)
    H = freqresp(P, f)
    # plain coprime-factor data with Cs = PD-like stabilizing controller on an unweighted loop
    st = RMFDStructure((20,), 1, reldeg2=True, rigid_body=True)
    C = control.ss(control.tf([1.0, 1.0], [1e-3, 1.0]))
    from rcrid.coprime import controller_factors, data_factors

    fac = controller_factors(C)
    g = fac.on_grid(f)
    Fo = data_factors(H, g["Ne2"], g["De"])
    prob = FitProblem(f, Fo, np.concatenate([g["Ne2"], g["De"]], axis=2), np.ones((f.size, 2)))
    res = fit(prob, st, FitOptions(max_lawson=4))
    assert res.gamma < 1e-6
    conds = [h["cond"] for h in res.history if h["stage"] in ("sk", "gn")]
    # after the first SK step (crude start weighting) the basis is adapted to the problem
    assert len(conds) >= 2 and max(conds[1:]) < 1e10  # monomials would be ~1e30 here
    Ph = to_statespace(st, res.basis, res.theta)
    assert np.max(np.abs(freqresp(Ph, f) - H) / np.abs(H)) < 1e-4


def test_warm_start_and_too_few_lines(problem35):
    _, _, prob = problem35
    st4 = RMFDStructure((4,), 1, reldeg2=True, rigid_body=True)
    r4 = fit(prob, st4)
    _, _, Minv = model_factors(prob, st4, r4.basis, r4.theta)
    st6 = RMFDStructure((6,), 1, reldeg2=True, rigid_body=True)
    r6 = fit(prob, st6, init_Minv=Minv, init_weights=r4.weights)
    assert r6.gamma < 1e-7
    k = np.arange(0, F.size, 250)
    small = FitProblem(prob.f_hz[k], prob.Fo[k], prob.E[k], prob.wd[k])
    with pytest.raises(InputError, match="too few"):
        fit(small, RMFDStructure((12,), 1, reldeg2=True, rigid_body=True))
    bad = prob.Fo.copy()
    bad[3] = np.nan
    with pytest.raises(InputError, match="non-finite"):
        FitProblem(prob.f_hz, bad, prob.E, prob.wd)


@pytest.mark.parametrize("shape", [(50, 1, 1), (50, 2, 1), (50, 1, 3), (50, 4, 2), (50, 3, 5),
                                   (50, 6, 3)])
def test_sigma_is_the_largest_singular_value(shape):
    from rcrid.fit import _sigma

    rng = np.random.default_rng(sum(shape))
    X = rng.standard_normal(shape) + 1j * rng.standard_normal(shape)
    X[0] *= 1e-200  # tiny and huge lines stay accurate (no over- or underflow)
    X[1] *= 1e200
    X[2] = 0.0
    ref = np.linalg.norm(X, ord=2, axis=(1, 2))
    np.testing.assert_allclose(_sigma(X), ref, rtol=1e-12)
