"""The numerics-sensitive steps give the same figures, within their tolerances, with another
BLAS thread count and on other realizations of the same systems (similarity transformed,
num/den): shaping, identification, the certified criterion. A result that moved with the
last bits of the arithmetic would show here before it shows on another machine."""

import control
import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from rcrid import frf_from_system, identify
from rcrid.closedloop import criterion_J, four_block_ss, hinf_norm
from rcrid.controllers import experimental_controller
from rcrid.frf import freqresp
from rcrid.plants import three_mass
from rcrid.weights import loop_shaping_weights

FBW = 3.5
OMEGA = np.logspace(-1, 3.8, 400)


def similar(sys, kappa=30.0, seed=0):
    """``sys`` in coordinates ``x = T xi`` with a random ``T`` of condition ``kappa``."""
    rng = np.random.default_rng(seed)
    A, B, C, D = (np.asarray(M, float) for M in (sys.A, sys.B, sys.C, sys.D))
    n = A.shape[0]
    Q1, _ = np.linalg.qr(rng.standard_normal((n, n)))
    Q2, _ = np.linalg.qr(rng.standard_normal((n, n)))
    T = Q1 @ np.diag(np.geomspace(1.0, kappa, n)) @ Q2
    Ti = np.linalg.inv(T)
    return control.ss(Ti @ A @ T, Ti @ B, C @ T, D)


def numden(sys):
    """The realization python-control makes from the transfer function's num/den."""
    return control.ss(control.tf(sys))


@pytest.fixture(scope="module")
def P():
    return three_mass()


@pytest.fixture(scope="module")
def C_exp(P):
    return experimental_controller(FBW, P)


@pytest.fixture(scope="module")
def W(P):
    return loop_shaping_weights(FBW, P)


@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("form", ["similar", "numden"])
def test_shaped_controller_is_the_same(C_exp, W, form, threads):
    base = W.shaped_controller(C_exp)
    C = similar(C_exp) if form == "similar" else numden(C_exp)
    with threadpool_limits(threads, user_api="blas"):
        Cs = W.shaped_controller(C)
    assert Cs.nstates == base.nstates == C_exp.nstates  # integrators out, W1^-1 poles in
    f = OMEGA / (2 * np.pi)
    ref = freqresp(base, f)
    assert np.max(np.abs(freqresp(Cs, f) - ref)) < 1e-8 * np.max(np.abs(ref))


@pytest.mark.parametrize("form", ["similar", "numden"])
def test_certified_criterion_is_the_same(P, C_exp, W, form):
    """J(P, C_exp) = ||W T V||inf, certified (Hamiltonian bisection), on other realizations
    of both the plant and the controller and with one BLAS thread: equal to 1e-6."""
    ref = criterion_J(P, C_exp, W)
    Pt = similar(P, seed=1) if form == "similar" else P
    Ct = similar(C_exp, seed=2) if form == "similar" else numden(C_exp)
    with threadpool_limits(1, user_api="blas"):
        got = criterion_J(Pt, Ct, W)
    assert float(got.exact) == pytest.approx(float(ref.exact), rel=1e-6)
    assert float(got.grid) <= float(got.exact) * (1 + 1e-9)   # a bound above its samples
    # the H-infinity norm of the closed loop T(P, C), by realization
    n_ref, _ = hinf_norm(four_block_ss(P, C_exp))
    n_got, _ = hinf_norm(four_block_ss(Pt, Ct))
    assert np.isfinite(n_ref) and n_got == pytest.approx(n_ref, rel=1e-6)


def test_identification_figures_are_the_same(P):
    """The identification of the README's example, again from the FRF of a transformed
    realization of the plant, with a num/den C_exp and one BLAS thread: the same order,
    and gamma, W and J_o within 1e-6."""
    ref = identify(frf_from_system(P, OMEGA), fbw_hz=FBW, orders=(2, 4), progress_bar=False)
    frf = frf_from_system(similar(P, seed=4), OMEGA)
    with threadpool_limits(1, user_api="blas"):
        got = identify(frf, fbw_hz=FBW, orders=(2, 4), progress_bar=False,
                       C_exp=numden(ref.C_exp), weights=ref.weights)
    assert got.selected_order == ref.selected_order
    assert sorted(got.model_sets) == sorted(ref.model_sets)
    np.testing.assert_allclose(got.gamma, ref.gamma, rtol=1e-6)
    np.testing.assert_allclose(got.W, ref.W, rtol=1e-6)
    assert got.J_o == pytest.approx(ref.J_o, rel=1e-6)
