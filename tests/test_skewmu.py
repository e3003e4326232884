"""Skewed-mu: bounds against brute force, invariances, closed forms, peak refinement."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.optimize
from hypothesis import given, settings
from hypothesis import strategies as st

from rcrid.errors import InputError
from rcrid.skewmu import fu, scaled_norm_min_d, skewed_mu, skewed_mu_peak


def _rand(rng, shape):
    return rng.standard_normal(shape) + 1j * rng.standard_normal(shape)


def _random_M(rng, nq, np_, nz, nw, s11=0.6, skew=1.0):
    M = _rand(rng, (nq + nz, np_ + nw))
    M[:nq, :np_] *= s11 / np.linalg.norm(M[:nq, :np_], 2)
    M[nq:, :np_] *= skew
    M[:nq, np_:] /= skew
    return M


def _brute(M, nq, np_, rng, n_start=8):
    """max over rank-one unit Delta of sigma_max(Fu(M, Delta)) by BFGS from random starts.

    Independent of the library: the LFT is written out here directly.
    """
    M11, M12, M21, M22 = M[:nq, :np_], M[:nq, np_:], M[nq:, :np_], M[nq:, np_:]
    eye = np.eye(nq)

    def neg(x):
        ell = x[:np_] + 1j * x[np_:2 * np_]
        r = x[2 * np_:2 * np_ + nq] + 1j * x[2 * np_ + nq:]
        D = np.outer(ell, r.conj()) / (np.linalg.norm(ell) * np.linalg.norm(r))
        F = M22 + M21 @ D @ np.linalg.solve(eye - M11 @ D, M12)
        return -np.linalg.svd(F, compute_uv=False)[0]

    best = 0.0
    for _ in range(n_start):
        sol = scipy.optimize.minimize(neg, rng.standard_normal(2 * (np_ + nq)), method="BFGS",
                                      options={"gtol": 1e-12})
        best = max(best, -sol.fun)
    return best


@pytest.mark.parametrize("seed", range(5))
def test_bounds_match_brute_force(seed):
    rng = np.random.default_rng(seed)
    nq, np_, nz, nw = (int(x) for x in rng.integers(1, 3, 4))
    M = _random_M(rng, nq, np_, nz, nw, s11=rng.uniform(0.1, 0.9),
                  skew=10 ** rng.uniform(-1, 1))
    r = skewed_mu(M, nq, np_)
    up, lo = r.upper[0], r.lower[0]
    bf = _brute(M, nq, np_, rng)
    assert up >= lo
    assert up - lo <= 1e-6 * up
    # brute force never beats the (rigorous) upper bound and reaches the lower bound
    assert bf <= up * (1 + 1e-9)
    assert bf >= lo * (1 - 1e-6)
    # also a random full (not rank-one) Delta of norm one stays below the upper bound
    for _ in range(20):
        D = _rand(rng, (np_, nq))
        D /= np.linalg.norm(D, 2)
        assert np.linalg.norm(fu(M, D, nq, np_)[0], 2) <= up * (1 + 1e-9)


def test_worst_case_delta_attains_lower_bound():
    rng = np.random.default_rng(11)
    M = np.stack([_random_M(rng, 2, 2, 3, 3) for _ in range(50)])
    r = skewed_mu(M, 2, 2)
    nrm = np.linalg.norm(r.delta, ord=2, axis=(1, 2))
    assert np.all(nrm <= 1 + 1e-12)
    val = np.linalg.norm(fu(M, r.delta, 2, 2), ord=2, axis=(1, 2))
    np.testing.assert_allclose(val, r.lower, rtol=1e-12)
    assert np.max(r.gap / r.upper) < 1e-8


def test_scalar_closed_form_m11_zero():
    # M11 = 0, all blocks scalar: mu_s = |m22| + |m21 m12| (aligned phases)
    rng = np.random.default_rng(3)
    for _ in range(10):
        m = _rand(rng, 3)
        M = np.array([[0.0, m[0]], [m[1], m[2]]])
        r = skewed_mu(M, 1, 1)
        np.testing.assert_allclose(r.upper[0], abs(m[2]) + abs(m[0] * m[1]), rtol=1e-9)
        np.testing.assert_allclose(r.lower[0], r.upper[0], rtol=1e-9)


def test_no_uncertainty_path_gives_sigma_max_m22():
    rng = np.random.default_rng(4)
    M = _random_M(rng, 1, 1, 2, 2)
    M[:1, 1:] = 0.0  # M12 = 0: Delta cannot reach the performance channel
    r = skewed_mu(M, 1, 1)
    np.testing.assert_allclose(r.upper[0], np.linalg.norm(M[1:, 1:], 2), rtol=1e-8)


def test_robust_stability_lost_is_infinite():
    rng = np.random.default_rng(5)
    M = _random_M(rng, 1, 1, 2, 2, s11=1.2)
    r = skewed_mu(M, 1, 1)
    assert np.isinf(r.upper[0])


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_unitary_invariance(seed):
    """mu_s(diag(Uq, Uz) M diag(Vp, Vw)) = mu_s(M) for unitary U, V."""
    rng = np.random.default_rng(seed)
    nq, np_, nz, nw = 2, 1, 2, 3
    M = _random_M(rng, nq, np_, nz, nw, s11=0.7)

    def unitary(n):
        q, _ = np.linalg.qr(_rand(rng, (n, n)))
        return q

    import scipy.linalg as sl

    L = sl.block_diag(unitary(nq), unitary(nz))
    R = sl.block_diag(unitary(np_), unitary(nw))
    a = skewed_mu(M, nq, np_).upper[0]
    b = skewed_mu(L @ M @ R, nq, np_).upper[0]
    np.testing.assert_allclose(a, b, rtol=1e-9)


def test_scaled_norm_at_mu_is_one():
    """At beta = mu_s the optimal D-scaled norm is exactly 1 (the bound is tight)."""
    rng = np.random.default_rng(7)
    M = np.stack([_random_M(rng, 1, 1, 2, 2) for _ in range(20)])
    r = skewed_mu(M, 1, 1)
    for k in range(20):
        sig, _ = scaled_norm_min_d(M[k:k + 1], 1, 1, r.upper[k])
        np.testing.assert_allclose(sig[0], 1.0, rtol=1e-8)
        sig2, _ = scaled_norm_min_d(M[k:k + 1], 1, 1, 1.1 * r.upper[k])
        assert sig2[0] < 1.0


def test_peak_refinement_finds_sharp_resonance():
    """A lightly damped peak between grid points is found and converges."""
    wn, zeta = 7.3, 1e-3

    def mfun(w):
        s = 1j * w
        h = wn**2 / (s * s + 2 * zeta * wn * s + wn**2)
        M = np.zeros((w.size, 2, 2), complex)
        M[:, 0, 1] = 0.5
        M[:, 1, 0] = 0.4
        M[:, 1, 1] = h
        return M

    w = np.geomspace(0.1, 100, 60)  # no point near the resonance
    coarse = skewed_mu(mfun(w), 1, 1).upper.max()
    pk = skewed_mu_peak(mfun, w, 1, 1, poles=np.roots([1, 2 * zeta * wn, wn**2]))
    wf = np.geomspace(wn * 0.99, wn * 1.01, 200001)
    exact = np.max(np.abs(mfun(wf)[:, 1, 1])) + 0.2
    assert coarse < 0.5 * exact
    assert pk.converged
    np.testing.assert_allclose(pk.peak_upper, exact, rtol=1e-6)
    assert pk.rel_gap < 1e-6


def test_input_errors():
    with pytest.raises(InputError):
        skewed_mu(np.zeros((3, 3)), 0, 1)
    with pytest.raises(InputError):
        skewed_mu(np.full((3, 3), np.nan), 1, 1)
    with pytest.raises(InputError):
        skewed_mu_peak(lambda w: np.zeros((w.size, 3, 3)), np.array([1.0, -1.0, 2.0]), 1, 1)
