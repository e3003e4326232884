"""Coprime factorizations on the grid (identities to 1e-9)."""

from __future__ import annotations

import control
import numpy as np
import pytest

from rcrid.controllers import experimental_controller
from rcrid.coprime import (
    controller_factors,
    data_factors,
    normalized_lcf,
    normalized_rcf,
    plant_factors,
)
from rcrid.errors import StabilityError
from rcrid.frf import benchmark_grid, freqresp
from rcrid.plants import three_mass, three_mass_custom, two_mass
from rcrid.weights import loop_shaping_weights

F = benchmark_grid()


def herm(X):
    return np.conj(np.swapaxes(X, 1, 2))


@pytest.fixture(scope="module", params=[0.45, 3.5, 345.0])
def case(request):
    fbw = request.param
    P = three_mass()
    C = experimental_controller(fbw, P)
    w = loop_shaping_weights(fbw, P)
    Cs = w.shaped_controller(C)
    fac = controller_factors(Cs)
    return dict(fbw=fbw, P=P, C=C, w=w, Cs=Cs, fac=fac, g=fac.on_grid(F))


def test_co_inner_and_lcf(case):
    g = case["g"]
    Ne = np.concatenate([g["Ne2"], g["De"]], axis=2)
    np.testing.assert_allclose(Ne @ herm(Ne), np.broadcast_to(np.eye(1), (F.size, 1, 1)),
                               atol=1e-9)
    # [Cs, I] = De^-1 [Ne2, De]
    np.testing.assert_allclose(np.linalg.solve(g["De"], g["Ne2"]), g["Cs"],
                               atol=1e-9 * np.abs(g["Cs"]).max())
    # factors are stable
    assert np.max(np.linalg.eigvals(case["fac"].Ne.A).real) < 0


def test_normalized_rcf_of_controller(case):
    g = case["g"]
    X = np.concatenate([g["NC"], g["DC"]], axis=1)
    np.testing.assert_allclose(herm(X) @ X, np.broadcast_to(np.eye(1), (F.size, 1, 1)), atol=1e-9)
    np.testing.assert_allclose(g["NC"] / g["DC"], g["Cs"], atol=1e-9 * np.abs(g["Cs"]).max())
    # (3.16) in unshaped coordinates: [Wu N_C; Wy D_C] with Wu = W1^-1, Wy = W2 is inner
    w = case["w"]
    NC = w.w1(F)[:, :, None] * g["NC"]
    DC = g["DC"] / w.w2(F)[:, :, None]
    Y = np.concatenate([NC / w.w1(F)[:, :, None], w.w2(F)[:, :, None] * DC], axis=1)
    np.testing.assert_allclose(herm(Y) @ Y, 1.0, atol=1e-9)
    # C_exp = N_C D_C^-1 (unshaped)
    Cg = freqresp(case["C"], F)
    np.testing.assert_allclose(NC / DC, Cg, rtol=1e-8)


def test_plant_factors_bezout_and_ratio(case):
    Ps = case["w"].shaped_plant(case["P"])
    ND = plant_factors(Ps, case["Cs"])
    assert np.max(np.linalg.eigvals(ND.A).real) < 0
    Fg = freqresp(ND, F)
    Ns, Ds = Fg[:, :1], Fg[:, 1:]
    g = case["g"]
    # Bezout identity with X = De, Y = Ne2 in RH-inf
    np.testing.assert_allclose(g["De"] @ Ds + g["Ne2"] @ Ns, 1.0, atol=1e-9)
    # Ns Ds^-1 = Ps, normwise backward error relative to (1 + |Ps|) ||[Ns; Ds]||
    Pg = freqresp(Ps, F)
    scale = (1 + np.abs(Pg[:, 0, 0])) * np.linalg.norm(Fg, axis=(1, 2))
    berr = np.abs(Ns - Pg @ Ds)[:, 0, 0] / scale
    assert berr.max() < 1e-9
    # equals the data formula (3.15) evaluated pointwise
    Fo = data_factors(Pg, g["Ne2"], g["De"])
    np.testing.assert_allclose(Fg, Fo, atol=1e-9)
    # (5.2): [No; Do] = T(Pos, Cs) Ne^H
    T = np.concatenate([Pg, np.ones_like(Pg)], axis=1) / (1 + g["Cs"] * Pg) @ \
        np.concatenate([g["Cs"], np.ones_like(g["Cs"])], axis=2)
    Ne = np.concatenate([g["Ne2"], g["De"]], axis=2)
    np.testing.assert_allclose(T @ herm(Ne), Fo, atol=1e-9 * np.abs(T).max())


def test_dual_youla_identity(case):
    """W (T(Po,C) - T(P,C)) V = [Dcs; -Ncs] Delta_o [Ne2, De] with Delta_o of (5.32)."""
    w, g = case["w"], case["g"]
    Po = w.shaped_plant(freqresp(case["P"], F), F)
    Pm = w.shaped_plant(three_mass_custom([1.0, 0.5, 0.9], [8000.0, 4000.0], [3.0, 2.5]))
    Pg = freqresp(Pm, F)
    Fm = freqresp(plant_factors(Pm, case["Cs"]), F)
    Cs = g["Cs"]

    def T(P):
        return np.concatenate([P, np.ones_like(P)], axis=1) / (1 + Cs * P) @ \
            np.concatenate([Cs, np.ones_like(Cs)], axis=2)

    delta = (Po - Pg) * Fm[:, 1:] / (1 + Po * Cs) / g["DC"]
    lhs = T(Po) - T(Pg)
    rhs = np.concatenate([g["DC"], -g["NC"]], axis=1) @ delta @ np.concatenate(
        [g["Ne2"], g["De"]], axis=2)
    np.testing.assert_allclose(lhs, rhs, atol=1e-9 * max(1.0, np.abs(lhs).max()))
    # hence sigma_max(Delta_o) = sigma_max(W (T(Po) - T(P)) V) per line
    np.testing.assert_allclose(np.abs(delta[:, 0, 0]), np.linalg.norm(lhs, 2, axis=(1, 2)),
                               rtol=1e-8, atol=1e-12)


def test_mimo_factorizations():
    P = two_mass("general")
    K = control.ss(np.diag([-50.0, -80.0]), np.eye(2), np.diag([30.0, 20.0]), np.diag([1.0, 0.5]))
    Nt, Mt = normalized_lcf(K)
    N, M = normalized_rcf(K)
    Kg = freqresp(K, F)
    a, b = freqresp(Nt, F), freqresp(Mt, F)
    c, d = freqresp(N, F), freqresp(M, F)
    X = np.concatenate([a, b], axis=2)
    Y = np.concatenate([c, d], axis=1)
    np.testing.assert_allclose(X @ herm(X), np.broadcast_to(np.eye(2), X.shape[:1] + (2, 2)),
                               atol=1e-9)
    np.testing.assert_allclose(herm(Y) @ Y, np.broadcast_to(np.eye(2), Y.shape[:1] + (2, 2)),
                               atol=1e-9)
    np.testing.assert_allclose(np.linalg.solve(b, a), Kg, atol=1e-9)
    np.testing.assert_allclose(c @ np.linalg.inv(d), Kg, atol=1e-9)
    assert P.ninputs == 2


def test_destabilizing_controller_raises(case):
    Ps = case["w"].shaped_plant(case["P"])
    with pytest.raises(StabilityError, match="does not stabilize"):
        plant_factors(Ps, -case["Cs"])
