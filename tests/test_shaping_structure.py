"""The shaped controller Cs = W1^-1 C W2^-1 has an order fixed by the transfer function of C:
the same for num/den and A, B, C, D, for any similarity transformation and any BLAS thread
count, and the same frequency response (rcrid.weights.shaped_controller_ss)."""

import control
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rcrid.blas import one_blas_thread
from rcrid.frf import freqresp
from rcrid.lti import spectral_split
from rcrid.weights import POLE_SNAP_RTOL, loop_shaping_weights

F = np.logspace(-2, 3.5, 120)
#: condition number of the random similarity transformations
KAPPA = 30.0


def _weights(fbw):
    n = len(fbw)
    P = control.ss(np.zeros((2 * n, 2 * n)) + np.eye(2 * n, k=n), np.vstack(
        [np.zeros((n, n)), np.eye(n)]), np.hstack([np.eye(n), np.zeros((n, n))]),
        np.zeros((n, n)))  # n decoupled double integrators
    return loop_shaping_weights(list(fbw), P)


def _random_stable(rng, n, m, lo=0.5, hi=300.0):
    """A random stable, minimal, strictly proper m x m system of order n (real and complex
    poles spread over [lo, hi] rad/s)."""
    poles = -np.geomspace(lo, hi, n) * (1 + 0.1 * rng.random(n))
    A = np.diag(poles)
    k = 0
    while k + 1 < n:  # turn some pairs complex
        if rng.random() < 0.5:
            wn, zeta = -poles[k], 0.05 + 0.5 * rng.random()
            A[k:k + 2, k:k + 2] = [[-zeta * wn, wn * np.sqrt(1 - zeta**2)],
                                   [-wn * np.sqrt(1 - zeta**2), -zeta * wn]]
            k += 2
        else:
            k += 1
    return control.ss(A, rng.standard_normal((n, m)), rng.standard_normal((m, n)),
                      np.zeros((m, m)))


def _controller(kind, rng, w, m):
    """Controllers of the three families that the shaping meets."""
    if kind == "unshaped":   # C = W1 Cs0 W2: integrators of W1, poles of W2, zeros of W1
        Cs0 = _random_stable(rng, int(rng.integers(1, 5)), m)
        Cs0 = control.ss(Cs0.A, Cs0.B, Cs0.C, rng.standard_normal((m, m)))
        return w.unshape_controller(Cs0), Cs0.nstates
    if kind == "integrating":   # C_exp-like: integrator + lead/lag + low-pass per axis
        blocks = []
        for i in range(m):
            fc = w.fbw_hz[i] * (0.5 + rng.random())
            wc = 2 * np.pi * fc
            tf = (control.tf([1, wc / 10], [1, 0]) * control.tf([1 / (wc / 2), 1],
                  [1 / (2 * wc), 1]) * control.tf([1], [1 / (10 * wc), 1]))
            blocks.append(control.ss(tf * (1 + rng.random())))
        C = blocks[0] if m == 1 else control.append(*blocks)
        # couple the channels by constant input/output mixing (keeps integrators per axis)
        if m > 1:
            Mi, Mo = np.eye(m) + 0.3 * rng.standard_normal((m, m)), np.eye(m)
            C = control.ss(C.A, C.B @ Mi, Mo @ C.C, C.D)
        return C, C.nstates
    # no integrator, no weight pole: every W1^-1 pole stays
    # (of order >= m, so that C(-w(fI)) has full rank and every new state is needed)
    C = _random_stable(rng, int(rng.integers(m, 5)), m, lo=1.0, hi=900.0)
    return C, C.nstates + m


def _realizations(C, rng):
    """A, B, C, D; similarity transformed (cond <= ~1e2); python-control's minreal; and,
    for SISO, num/den through control.tf."""
    A, B, Cc, D = (np.asarray(M, float) for M in (C.A, C.B, C.C, C.D))
    n = A.shape[0]
    out = {"ss": C}
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    T = Q @ np.diag(np.geomspace(1, KAPPA, n)) @ np.linalg.qr(rng.standard_normal((n, n)))[0]
    Ti = np.linalg.inv(T)
    out["similar"] = control.ss(Ti @ A @ T, Ti @ B, Cc @ T, D)
    if C.ninputs == 1:
        out["numden"] = control.ss(control.tf(C))
    return out


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1),
       kind=st.sampled_from(["unshaped", "integrating", "plain"]),
       fbw=st.sampled_from([(3.5,), (40.0,), (0.2,), (40.0, 60.0), (10.0, 10.0)]))
def test_shaped_order_and_response_are_those_of_the_transfer_function(seed, kind, fbw):
    rng = np.random.default_rng(seed)
    w = _weights(fbw)
    m = len(fbw)
    C, expected = _controller(kind, rng, w, m)
    f = np.geomspace(np.min(w.fI_hz) / 30, np.max(w.fR_hz) * 30, 150)
    ref = ref_pointwise = None
    orders = {}
    for name, Ci in _realizations(C, rng).items():
        Cs = w.shaped_controller(Ci)
        orders[name] = Cs.nstates
        H = freqresp(Cs, f)
        Hp = (1 / w.w1(f))[:, :, None] * freqresp(Ci, f) * (1 / w.w2(f))[:, None, :]
        if ref is None:
            ref, ref_pointwise = H, Hp
        # 1e-10, plus what the realization itself carries: the pointwise product
        # W1^-1 C W2^-1 of a transformed or num/den realization differs that much already.
        # num/den: the round trip through polynomial coefficients moves an integrator off
        # s = 0 by up to POLE_SNAP_RTOL w(fI) (seen: 2.5e-9 rad/s at fI = 8 Hz); setting it
        # back to 0 changes the response by that much relative to w at the grid start
        own = np.max(np.abs(Hp - ref_pointwise)) / np.max(np.abs(ref_pointwise))
        snap = 30 * POLE_SNAP_RTOL * 10 if name == "numden" else 0.0
        err = np.max(np.abs(H - ref)) / np.max(np.abs(ref))
        assert err < 1e-10 + 10 * own + snap, (name, err, own)
        with one_blas_thread():
            assert w.shaped_controller(Ci).nstates == Cs.nstates
    assert set(orders.values()) == {expected}, orders


def test_num_den_integrator_a_few_ulp_off_zero_cancels():
    """A controller typed as num/den whose integrator lands at about 1e-14 rad/s in the
    companion realization cancels against the zero of W1^-1 like the exact one."""
    w = _weights((3.5,))
    lag = np.polymul([1e-3, 1.0], [1e-4, 1.0])
    C = control.tf([2.0, 3.0, 1.0], np.polyadd(np.polymul(lag, [1.0, 0.0]), [1e-14]))
    assert np.min(np.abs(np.linalg.eigvals(control.ss(C).A))) > 0   # not exactly an integrator
    Cs = w.shaped_controller(control.ss(C))
    C0 = control.tf([2.0, 3.0, 1.0], np.polymul(lag, [1.0, 0.0]))
    assert Cs.nstates == w.shaped_controller(control.ss(C0)).nstates == 3


def test_a_real_leaky_integrator_is_not_taken_for_one():
    """A pole at 1e-3 rad/s is a real pole: it stays, the response is exact."""
    w = _weights((3.5,))
    C = control.ss(control.tf([1.0, 3.0], [1e-3, 1.0, 1e-3]))
    Cs = w.shaped_controller(C)
    assert Cs.nstates == 3
    ref = (1 / w.w1(F))[:, :, None] * freqresp(C, F) * (1 / w.w2(F))[:, None, :]
    assert np.max(np.abs(freqresp(Cs, F) - ref)) < 1e-10 * np.max(np.abs(ref))


def test_double_integrator_keeps_one():
    """Repeated integrators go to the numerical minimal realization; it still cancels one."""
    w = _weights((3.5,))
    C = control.ss(control.tf([1.0, 5.0, 2.0], [1e-3, 1.0, 0.0, 0.0]))
    Cs = w.shaped_controller(C)
    assert Cs.nstates == 3   # one integrator of C left, plus the pole at -w(fI)
    assert np.sum(np.abs(np.linalg.eigvals(Cs.A)) < 1e-9) == 1


def test_spectral_split_is_the_spectral_decomposition():
    rng = np.random.default_rng(3)
    A = rng.standard_normal((6, 6))
    B = rng.standard_normal((6, 2))
    C = rng.standard_normal((2, 6))
    lam = np.linalg.eigvals(A)
    (A1, B1, C1), (A2, B2, C2), cond = spectral_split(A, B, C, lambda x: x.real < 0)
    assert A1.shape[0] == np.sum(lam.real < 0) and cond >= 1
    assert np.all(np.linalg.eigvals(A1).real < 0) and np.all(np.linalg.eigvals(A2).real >= 0)
    full = freqresp(control.ss(A, B, C, 0), F)
    parts = freqresp(control.ss(A1, B1, C1, 0), F) + freqresp(control.ss(A2, B2, C2, 0), F)
    assert np.max(np.abs(full - parts)) < 1e-10 * np.max(np.abs(full))


@pytest.mark.parametrize("n_chosen", [0, 6])
def test_spectral_split_all_or_nothing(n_chosen):
    A = -np.diag(np.arange(1.0, 7.0))
    (A1, _, _), (A2, _, _), _ = spectral_split(A, np.ones((6, 1)), np.ones((1, 6)),
                                               lambda x: n_chosen == 6)
    assert A1.shape[0] == n_chosen and A2.shape[0] == 6 - n_chosen
