"""Model set P_RCR(nx): gamma, Delta_o, bounds, Theorem 2, MIMO, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from rcrid.controllers import experimental_controller
from rcrid.errors import FRFError, InputError, StabilityError
from rcrid.frf import FRF, benchmark_grid, freqresp
from rcrid.modelset import identify, mobius_disc, prepare_problem
from rcrid.plants import reticle_stage, three_mass, two_mass
from rcrid.weights import loop_shaping_weights

F = benchmark_grid()


@pytest.fixture(scope="module")
def three_mass_sets():
    P = three_mass()
    frf = FRF.from_system(P, F)
    out = {}
    for fbw in (0.45, 3.5, 345.0):
        C = experimental_controller(fbw, P)
        w = loop_shaping_weights(fbw, P)
        pb = prepare_problem(frf, C, w)
        sets, prev = {}, None
        for nx in (2, 4, 6):
            prev = sets[nx] = identify(frf, C, w, nx, warm=prev, problem=pb)
        out[fbw] = sets
    return frf, out


@pytest.mark.parametrize("fbw", [0.45, 3.5, 345.0])
def test_gamma_non_increasing_and_stable(three_mass_sets, fbw):
    frf, out = three_mass_sets
    sets = out[fbw]
    g = [sets[nx].gamma for nx in (2, 4, 6)]
    assert g[0] >= g[1] >= g[2]
    assert g[2] < 1e-7  # nx = 6: the plant is in the model class
    for ms in sets.values():
        ev = np.linalg.eigvals(ms.P_hat.A)
        rigid = np.abs(ev) < 1e-6
        assert rigid.sum() == 2  # one rigid-body mode (double pole at 0)
        assert np.all(ev[~rigid].real < 0)


@pytest.mark.parametrize("fbw", [0.45, 345.0])
def test_gamma_equals_criterion_and_set_contains_plant(three_mass_sets, fbw):
    frf, out = three_mass_sets
    ms = out[fbw][4]
    # (5.34) via Delta_o (5.32) equals the coprime-factor criterion (5.3) line by line
    crit = np.linalg.norm(ms.Fo - ms.F_hat, 2, axis=(1, 2))
    np.testing.assert_allclose(ms.sigma, crit, rtol=1e-6, atol=1e-12)
    assert ms.gamma == pytest.approx(ms.fit.gamma, rel=1e-6)
    # Po is the member with Delta = Delta_o (the set contains the true system)
    Pm = ms.member_frf(ms.delta_o)
    np.testing.assert_allclose(Pm, frf.H, rtol=1e-7)
    # nominal model: factors realize P_hat, unshaped factors too
    Nh, Dh = freqresp(ms.N_hat, F), freqresp(ms.D_hat, F)
    Ph = freqresp(ms.P_hat, F)
    berr = np.abs(Nh - Ph * Dh)[:, 0, 0] / ((1 + np.abs(Ph[:, 0, 0]))
                                             * np.hypot(np.abs(Nh), np.abs(Dh))[:, 0, 0])
    # (unshaped: D_hat = W1 Ds is evaluated as a difference of O(|Ds(0)|) terms at low
    # frequency, which costs ~|D_hat(0)-term| / |D_hat| digits; the shaped identity is tested
    # to 1e-9 in test_coprime.py and above via freqresp(Ns), freqresp(Ds))
    assert berr.max() < 1e-6
    np.testing.assert_allclose(freqresp(ms.Ns, F), ms.F_hat[:, :1], atol=1e-9)
    np.testing.assert_allclose(freqresp(ms.Ds, F), ms.F_hat[:, 1:], atol=1e-9)
    # Theorem 2 and the triangle inequality (B.2)
    Jh, Jo = ms.J_hat(exact=False).grid, ms.J_o().grid
    assert Jh <= Jo + ms.gamma * (1 + 1e-9)
    assert ms.theorem2_bound() == pytest.approx(Jo + 2 * ms.gamma)


def test_magnitude_bounds_are_exact(three_mass_sets):
    frf, out = three_mass_sets
    ms = out[345.0][2]
    lo, hi = ms.magnitude_bounds()
    mag = np.abs(frf.H[:, 0, 0])
    assert np.all(lo <= mag * (1 + 1e-9)) and np.all(mag <= hi * (1 + 1e-9))
    # sample the disc boundary: all members inside the bounds, extremes attained
    rng = np.random.default_rng(0)
    phis = np.linspace(0, 2 * np.pi, 721)
    vals = np.array([np.abs(ms.member_frf(np.full((F.size, 1, 1), ms.gamma * np.exp(1j * p)))
                            [:, 0, 0]) for p in phis[::12]])
    assert np.all(vals >= lo * (1 - 1e-8)) and np.all(vals <= hi * (1 + 1e-8))
    # the bounds are attained on the disc boundary (up to the 6-degree sampling)
    fin = np.isfinite(hi)
    assert fin.sum() > 100  # at high loop gain the set is unbounded (pole inside the disc)
    well = fin & (lo > 0) & (hi < 3 * lo)  # discs well away from the pole (6-degree sampling)
    assert well.sum() > 100
    assert np.all(vals.max(axis=0)[well] >= hi[well] * (1 - 2e-2))
    assert np.all(vals.min(axis=0)[well] <= lo[well] * 1.02)
    # the Moebius formula against dense sampling of one disc
    a, b, c, dd = rng.standard_normal(4) + 1j * rng.standard_normal(4)
    g = 0.3 * abs(c) / abs(dd)
    z = (a + b * g * np.exp(1j * phis)) / (c + dd * g * np.exp(1j * phis))
    lo1, hi1, cen, rad = mobius_disc(a, b, c, dd, g)
    np.testing.assert_allclose(np.abs(z - cen), rad, rtol=1e-10)
    assert hi1 == pytest.approx(np.abs(z).max(), rel=1e-4)
    assert lo1 == pytest.approx(np.abs(z).min(), rel=1e-4, abs=1e-12)


def test_two_mass_mimo_true_order():
    for setting in ("proportional", "general"):
        P = two_mass(setting)
        frf = FRF.from_system(P, F[::2])
        fb = [5.0, 5.0]
        C = experimental_controller(fb, frf)
        w = loop_shaping_weights(fb, frf)
        ms = identify(frf, C, w, 6, indices="specific", rigid_body=False)
        H = freqresp(ms.P_hat, frf.f_hz)
        rel = np.linalg.norm(H - frf.H, 2, axis=(1, 2)) / np.linalg.norm(frf.H, 2, axis=(1, 2))
        assert rel.max() < 1e-6
        assert ms.P_hat.nstates == 6


def test_reticle_zrxry_block():
    D = reticle_stage().decoupled()
    P = D[[2, 3, 4], [2, 3, 4]]
    frf = FRF.from_system(P, F[::4])
    fb = [40.0, 40.0, 40.0]
    C = experimental_controller(fb, frf)
    w = loop_shaping_weights(fb, frf)
    ms = identify(frf, C, w, 12, indices="generic", rigid_body=True)
    assert ms.struct.mu == (4, 4, 4)
    assert ms.gamma < 1e-6
    ev = np.linalg.eigvals(ms.P_hat.A)
    assert np.sum(np.abs(ev) < 1e-6) == 6 and np.all(ev[np.abs(ev) >= 1e-6].real < 0)


def test_reticle_full_six_by_six_rigid_body_order():
    """The full decoupled 6x6 reticle at nx = 12: a rigid-body model set (12 poles at 0, the
    low-frequency FRF reproduced), with the unmodelled flexible modes inside gamma."""
    D = reticle_stage().decoupled()
    frf = FRF.from_system(D, F[::4])
    fb = [40.0] * 6
    C = experimental_controller(fb, frf)
    w = loop_shaping_weights(fb, frf)
    ms = identify(frf, C, w, 12, indices="generic", rigid_body=True)
    assert ms.struct.mu == (2,) * 6 and ms.fit.accepted
    ev = np.linalg.eigvals(ms.P_hat.A)
    assert ms.P_hat.nstates == 12 and np.all(np.abs(ev) < 1e-6)
    lo = frf.f_hz < 30.0
    H = freqresp(ms.P_hat, frf.f_hz[lo])
    rel = np.linalg.norm(H - frf.H[lo], 2, axis=(1, 2)) / np.linalg.norm(frf.H[lo], 2, axis=(1, 2))
    assert rel.max() < 0.02
    # gamma is the peak coprime-factor error, at a flexible mode (first one near 210 Hz)
    f_peak = frf.f_hz[np.argmax(ms.sigma)]
    assert 100.0 < f_peak < 600.0 and 0.1 < ms.gamma < 5.0


def test_bad_input():
    P = three_mass()
    frf = FRF.from_system(P, F)
    C = experimental_controller(3.5, P)
    w = loop_shaping_weights(3.5, P)
    with pytest.raises(InputError, match="odd nx"):
        identify(frf, C, w, 5)
    with pytest.raises(InputError, match="indices"):
        identify(frf, C, w, 6, indices=(4,))
    with pytest.raises(InputError, match="too few"):
        small = FRF(F[::100], frf.H[::100])
        identify(small, experimental_controller(3.5, small), w, 8, check_stability=False)
    with pytest.raises(StabilityError, match="does not stabilize"):
        identify(frf, -C, w, 4)
    bad = FRF(F, frf.H.copy())
    bad.H[10] = np.inf
    with pytest.raises(FRFError, match="non-finite"):
        identify(bad, C, w, 4)
    P2 = two_mass("proportional")
    frf2 = FRF.from_system(P2, F)
    C2 = experimental_controller([5.0, 5.0], frf2)
    w2 = loop_shaping_weights([5.0, 5.0], frf2)
    with pytest.raises(InputError, match="inadmissible"):
        identify(frf2, C2, w2, 6, indices="generic", rigid_body=False, admissible_for=P2)


def test_generalized_plant_from_model_set(three_mass_sets):
    """Consumer check (the synthesis adapter): M = Fl(G, Cs) has M11 = 0, M22 = T(Ps_hat, Cs)."""
    from rcrid import genplant

    frf, out = three_mass_sets
    ms = out[3.5][4]
    G = genplant.from_modelset(ms)
    M = G.m_frf(2 * np.pi * F, freqresp(ms.Cs, F))
    assert np.abs(M[:, 0, 0]).max() < 1e-9
    sig22 = np.linalg.norm(M[:, 1:, 1:], 2, axis=(1, 2))
    assert sig22.max() == pytest.approx(ms.J_hat(exact=False).grid, rel=1e-9)
    # gamma is absorbed in the uncertainty channel: peak of M12 equals gamma
    assert np.linalg.norm(M[:, :1, 1:], 2, axis=(1, 2)).max() == pytest.approx(ms.gamma, rel=1e-6)


def test_indices_per_order_mapping():
    from rcrid.modelset import resolve_indices
    from rcrid.rmfd import generic_indices

    assert resolve_indices({6: (4, 2)}, 6, 2) == (4, 2)
    assert resolve_indices({6: (4, 2)}, 4, 2) == generic_indices(4, 2)
    with pytest.raises(InputError):
        resolve_indices({6: (3, 2)}, 6, 2)  # does not sum to nx
