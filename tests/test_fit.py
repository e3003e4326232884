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
    # every step, the first one from the default start weighting included (4.6e11 with all
    # start roots at the grid's geometric mean; monomials would be ~1e30 here)
    assert len(conds) >= 2 and max(conds) < 1e9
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
    f0 = prob.f_hz.copy()
    f0[0] = 0.0
    with pytest.raises(InputError, match="positive"):
        FitProblem(f0, prob.Fo, prob.E, prob.wd)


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


@pytest.mark.parametrize("shape", [(60, 2, 1), (60, 1, 3), (60, 4, 2)])
def test_line_stats_cost_and_sigma_share_one_pass(shape):
    from rcrid.fit import _line_stats

    rng = np.random.default_rng(7 + sum(shape))
    X = rng.standard_normal(shape) + 1j * rng.standard_normal(shape)
    X[5] *= 1e-170  # squares underflow: recomputed with scaling
    X[6] *= 1e160   # squares overflow
    w = rng.random(shape[0])
    sig, cost = _line_stats(X, w)
    np.testing.assert_allclose(sig, np.linalg.norm(X, ord=2, axis=(1, 2)), rtol=1e-12)
    keep = np.ones(shape[0], bool)
    keep[6] = False  # its square is infinite by definition of the cost
    _, c_keep = _line_stats(X[keep], w[keep])
    ref = float(np.sum(w[keep] * np.sum(np.abs(X[keep]) ** 2, axis=(1, 2))))
    assert c_keep == pytest.approx(ref, rel=1e-13)
    assert _line_stats(X, None)[1] is None


def _lsq_case(rng, m, p, rank=None):
    J = rng.standard_normal((m, p)) * np.logspace(0, 6, p)  # badly scaled columns
    if rank is not None:
        J[:, rank:] = J[:, :rank] @ rng.standard_normal((rank, p - rank))
    r = rng.standard_normal(m)
    return J, r


@pytest.mark.parametrize("m,p,rank", [(200, 7, None), (40, 12, None), (300, 9, 5), (5, 8, None)])
def test_qr_least_squares_matches_an_svd_solution(m, p, rank):
    """QR of the column-scaled [J, r] then SVD of R against numpy's SVD-based lstsq."""
    from rcrid.fit import _lstsq

    rng = np.random.default_rng(m + p)
    J, r = _lsq_case(rng, m, p, rank)
    x, cond, rk, res2 = _lstsq(J, r, 1e-12)
    cn = np.linalg.norm(J, axis=0)
    x_ref, _, rk_ref, sv = np.linalg.lstsq(J / cn, r, rcond=1e-12)
    x_ref = x_ref / cn
    assert rk == rk_ref == (min(m, p) if rank is None else rank)
    np.testing.assert_allclose(J @ x, J @ x_ref, rtol=1e-9, atol=1e-9 * np.linalg.norm(r))
    np.testing.assert_allclose(x * cn, x_ref * cn, rtol=1e-8, atol=1e-8 * np.abs(x_ref * cn).max())
    if rank is None and m >= p:
        assert cond == pytest.approx(sv[0] / sv[-1], rel=1e-8)
    else:  # parameters not identifiable: infinite (or rounding-level) condition number
        assert cond > 1e10
    assert res2 == pytest.approx(float(np.sum((J @ x - r) ** 2)), rel=1e-9, abs=1e-20)


def test_solver_keeps_blas_thread_settings():
    """BLAS runs single-threaded inside the solver and is restored afterwards."""
    threadpoolctl = pytest.importorskip("threadpoolctl")
    from rcrid.blas import one_blas_thread

    before = [i["num_threads"] for i in threadpoolctl.threadpool_info()
              if i["user_api"] == "blas"]
    with one_blas_thread():
        inside = [i["num_threads"] for i in threadpoolctl.threadpool_info()
                  if i["user_api"] == "blas"]
        with pytest.raises(RuntimeError):  # restored on an exception, too
            with one_blas_thread():
                raise RuntimeError
    after = [i["num_threads"] for i in threadpoolctl.threadpool_info()
             if i["user_api"] == "blas"]
    assert after == before
    assert all(n == 1 for n in inside)


def test_gauss_newton_runs_only_while_above_rounding_level(problem35):
    _, _, prob = problem35
    exact = fit(prob, RMFDStructure((6,), 1, reldeg2=True, rigid_body=True))
    stages = [h["stage"] for h in exact.history]
    assert "gn" not in stages and exact.gamma <= 1e-10 * prob.fo_scale
    approx = fit(prob, RMFDStructure((4,), 1, reldeg2=True, rigid_body=True),
                 FitOptions(max_lawson=1))
    gn = [h for h in approx.history if h["stage"] == "gn"]
    sk = [h for h in approx.history if h["stage"] == "sk"]
    assert gn and gn[-1]["cost"] < min(h["cost"] for h in sk)


def test_rejected_iterates_do_not_keep_the_lawson_loop_running(problem35):
    """Once an accepted iterate exists, rejected ones count as no progress (patience)."""
    _, _, prob = problem35
    st = RMFDStructure((4,), 1, reldeg2=True, rigid_body=True)
    first = fit(prob, st, FitOptions(max_lawson=1))
    calls = []

    def accept(theta, basis):  # only the initial candidate is admissible
        calls.append(1)
        return len(calls) == 1

    res = fit(prob, st, FitOptions(max_lawson=30, lawson_patience=3),
              init_theta=(first.theta, first.basis), accept=accept)
    assert len([h for h in res.history if h["stage"] == "lawson"]) == 3
    assert res.accepted
    np.testing.assert_array_equal(res.theta, first.theta)


def test_twelfth_order_over_five_decades_is_well_conditioned_from_the_first_step():
    """The benchmark case of the conditioning target: nx = 12, modes 0.05..500 Hz on the
    5-decade grid, loop-shaped C_exp; every least-squares matrix <= 1e8 (measured 9e5)."""
    num, den = [1.0], [1.0, 0.0, 0.0]
    for w in 2 * np.pi * np.array([0.05, 0.5, 5.0, 50.0, 500.0]):
        den = np.polymul(den, [1 / w**2, 0.04 / w, 1.0])
        wz = 0.75 * w
        num = np.polymul(num, [1 / wz**2, 0.04 / wz, 1.0])
    P = control.ss(control.tf(num, den))
    frf = FRF.from_system(P, F)
    prob, _, _ = prepare_problem(frf, experimental_controller(1.0, frf),
                                 loop_shaping_weights(1.0, frf))
    res = fit(prob, RMFDStructure((12,), 1, reldeg2=True, rigid_body=True))
    conds = [h["cond"] for h in res.history if h["stage"] in ("sk", "gn")]
    assert max(conds) <= 1e8
    assert res.gamma <= 1e-9


def test_full_reticle_6x6_at_its_true_order():
    """The decoupled 6x6 reticle stage at nx = 22 with its Kronecker indices (2, 2, 4, 4, 4, 6):
    the noise-free data are reproduced (gamma <= 1e-6), the least-squares matrix has full rank
    at every step, and the identified model matches the true plant off the grid (frequency
    response by an independent state-space evaluation, and its poles)."""
    from rcrid.modelset import identify
    from rcrid.plants import reticle_stage

    D = reticle_stage().decoupled()
    f = np.geomspace(0.01, 1000.0, 300)  # reduced grid (the benchmark uses 1000 lines)
    frf = FRF.from_system(D, f)
    fb = [40.0] * 6
    ms = identify(frf, experimental_controller(fb, frf), loop_shaping_weights(fb, frf), 22,
                  indices="kronecker", admissible_for=D)
    assert ms.struct.mu == (2, 2, 4, 4, 4, 6)
    assert ms.gamma <= 1e-6 and ms.fit.gamma <= 1e-6
    assert ms.fit.min_rank == ms.struct.n_params  # full rank at every SK / GN step
    assert np.isfinite(ms.fit.max_cond) and ms.fit.max_cond < 1e13
    fc = np.geomspace(0.013, 900.0, 211)  # off the identification grid
    H0 = freqresp(D, fc)
    H = freqresp(ms.P_hat, fc)
    rel = np.linalg.norm(H - H0, 2, axis=(1, 2)) / np.linalg.norm(H0, 2, axis=(1, 2))
    assert rel.max() < 1e-6
    # every flexible mode, the weakly controllable 140 Hz torsion included
    ev0 = np.linalg.eigvals(np.asarray(D.A))
    ev = np.linalg.eigvals(np.asarray(ms.P_hat.A))
    flex0 = np.sort_complex(ev0[np.abs(ev0) > 1.0])
    flex = np.sort_complex(ev[np.abs(ev) > 1.0])
    assert flex.size == flex0.size == 10
    np.testing.assert_allclose(flex, flex0, rtol=5e-5)


def test_kronecker_indices_need_a_prior_model_of_the_order():
    from rcrid.modelset import resolve_indices
    from rcrid.plants import reticle_stage

    D = reticle_stage().decoupled()
    assert resolve_indices("kronecker", 22, 6, D) == (2, 2, 4, 4, 4, 6)
    assert resolve_indices({22: "kronecker"}, 22, 6, D) == (2, 2, 4, 4, 4, 6)
    with pytest.raises(InputError, match="prior realization"):
        resolve_indices("kronecker", 22, 6)
    with pytest.raises(InputError, match="sum to 22, not to nx=20"):
        resolve_indices("kronecker", 20, 6, D)
