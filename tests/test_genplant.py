"""Generalized plant (6.12): LFT identities checked against independent computations."""

from __future__ import annotations

import control
import numpy as np
import pytest
from _synthesis_cases import case

from rcrid.closedloop import four_block
from rcrid.errors import InputError
from rcrid.frf import freqresp
from rcrid.genplant import (
    delta_o,
    from_modelset,
    generalized_plant,
    normalized_lcf,
    normalized_rcf,
)
from rcrid.skewmu import fu


@pytest.fixture(scope="module")
def c35():
    return case(3.5)


def _w(f):
    return 2 * np.pi * np.asarray(f)


def test_normalized_factors_inner_and_coinner(c35):
    Cs = c35["ms"].Cs_exp
    f = np.geomspace(0.01, 1000, 200)
    N, D = normalized_rcf(Cs)
    Nt, Mt = normalized_lcf(Cs)
    Nf, Df, Ntf, Mtf, Cf = (freqresp(x, f) for x in (N, D, Nt, Mt, Cs))
    # factorization identities
    np.testing.assert_allclose(Nf / Df, Cf, rtol=1e-8)
    np.testing.assert_allclose(Ntf / Mtf, Cf, rtol=1e-8)
    # [N; D] inner, [Nt, Mt] co-inner
    np.testing.assert_allclose(np.abs(Nf) ** 2 + np.abs(Df) ** 2, 1.0, rtol=1e-9)
    np.testing.assert_allclose(np.abs(Ntf) ** 2 + np.abs(Mtf) ** 2, 1.0, rtol=1e-9)


def test_m22_is_four_block_and_m11_vanishes_for_cexp(c35):
    gp, ms = c35["gp"], c35["ms"]
    f = np.geomspace(0.01, 1000, 300)
    Cs = ms.Cs_exp
    M = gp.m_frf(_w(f), freqresp(Cs, f))
    T = four_block(freqresp(ms.Ps_hat, f), freqresp(Cs, f))
    np.testing.assert_allclose(M[:, 1:, 1:], T, rtol=1e-8, atol=1e-10)
    # dual-Youla-Kucera property: M11 = 0 for the controller the set is built with
    assert np.max(np.abs(M[:, :1, :1])) < 1e-8 * np.max(np.abs(M))


def test_m12_coinner_m21_inner_for_cexp(c35):
    """Theorem 1 / Definition 6 normalizations: M12/gamma co-inner, M21 inner (C_exp)."""
    gp, ms = c35["gp"], c35["ms"]
    f = np.geomspace(0.01, 1000, 300)
    M = gp.m_frf(_w(f), freqresp(ms.Cs_exp, f))
    M12 = M[:, :1, 1:] / gp.gamma
    M21 = M[:, 1:, :1]
    np.testing.assert_allclose(np.sum(np.abs(M12) ** 2, axis=(1, 2)), 1.0, rtol=1e-7)
    np.testing.assert_allclose(np.sum(np.abs(M21) ** 2, axis=(1, 2)), 1.0, rtol=1e-7)


def test_upper_lft_reproduces_model_set_member(c35):
    """Fu(M(C), Delta) = T(P_Delta, C) with P_Delta = (Ns + Dcs g D)(Ds - Ncs g D)^-1,
    for a different controller C than the one the set is built with (M11 != 0)."""
    gp, ms = c35["gp"], c35["ms"]
    f = np.geomspace(0.05, 500, 200)
    w = _w(f)
    Cs2 = control.ss(ms.Cs_exp * 0.7)  # another stabilizing controller
    Cf = freqresp(Cs2, f)
    M = gp.m_frf(w, Cf)
    assert np.max(np.abs(M[:, :1, :1])) > 1e-3
    rng = np.random.default_rng(0)
    delta = 0.8 * np.exp(2j * np.pi * rng.uniform(size=(f.size, 1, 1)))
    ND, NDc = freqresp(ms.ND, f), freqresp(ms.NDc, f)
    Ns, Ds, Ncs, Dcs = ND[:, :1], ND[:, 1:], NDc[:, :1], NDc[:, 1:]
    g = gp.gamma
    P_d = (Ns + Dcs * g * delta) / (Ds - Ncs * g * delta)
    np.testing.assert_allclose(fu(M, delta, 1, 1), four_block(P_d, Cf), rtol=1e-7, atol=1e-10)


def test_true_plant_is_member(c35):
    """Delta_o reproduces Po exactly and has size gamma (so Po is in the set)."""
    c = c35
    ms, W, Po = c["ms"], c["W"], c["Po"]
    f = np.geomspace(0.01, 1000, 400)
    Pos = freqresp(W.shaped_plant(Po), f)
    ND, NDc = freqresp(ms.ND, f), freqresp(ms.NDc, f)
    D = delta_o(Pos, ND, NDc)
    assert np.max(np.abs(D)) <= ms.gamma * (1 + 1e-6)
    Ns, Ds, Ncs, Dcs = ND[:, :1], ND[:, 1:], NDc[:, :1], NDc[:, 1:]
    np.testing.assert_allclose((Ns + Dcs * D) / (Ds - Ncs * D), Pos, rtol=1e-7)


def test_from_modelset_and_errors(c35):
    ms = c35["ms"]
    gp = from_modelset(ms)
    assert gp.G.nstates == c35["gp"].G.nstates and gp.gamma == ms.gamma
    with pytest.raises(InputError, match="gamma"):
        generalized_plant(ms.ND, None, ms.NDc, None, gamma=-1.0)
    unstable = control.ss([[1.0]], [[1.0]], [[1.0], [1.0]], [[0.0], [1.0]])
    with pytest.raises(InputError, match="stable"):
        generalized_plant(unstable, None, ms.NDc, None, gamma=0.1)
    with pytest.raises(InputError, match="shaped factors"):
        from_modelset(object())
