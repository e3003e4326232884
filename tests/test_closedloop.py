from pathlib import Path

import control
import numpy as np
import pytest

from rcrid.closedloop import (
    bandwidth,
    check_closed_loop_stable,
    check_nyquist,
    criterion_J,
    four_block,
    four_block_ss,
    hinf_norm,
)
from rcrid.controllers import experimental_controller
from rcrid.errors import InputError, StabilityError
from rcrid.frf import FRF, benchmark_grid, freqresp
from rcrid.plants import three_mass
from rcrid.weights import loop_shaping_weights, weights_frf_check

CASES = [0.45, 3.5, 345.0]


@pytest.fixture(scope="module")
def P():
    return three_mass()


@pytest.mark.parametrize("fbw", CASES)
def test_cexp_structure_and_gain(P, fbw):
    C, kc = experimental_controller(fbw, P, return_gain=True)
    ft = 0.85 * fbw
    L = freqresp(P, [ft])[0] @ freqresp(C, [ft])[0]
    assert abs(L[0, 0]) == pytest.approx(1.0, rel=1e-12)
    poles = np.sort(np.abs(C.poles())) / (2 * np.pi)
    zeros = np.sort(np.abs(C.zeros())) / (2 * np.pi)
    assert poles == pytest.approx([0, 2 * ft, 10 * ft], rel=1e-9, abs=1e-9)
    assert zeros == pytest.approx([ft / 10, ft / 2], rel=1e-9)
    # gain from the FRF gives the same controller gain (log-interpolated, fine grid)
    f = np.logspace(-2, 3, 20000)
    _, kc2 = experimental_controller(fbw, FRF(f, freqresp(P, f)), return_gain=True)
    assert kc2[0] == pytest.approx(kc[0], rel=1e-4)


@pytest.mark.parametrize("fbw", CASES)
def test_weights(P, fbw):
    w = loop_shaping_weights(fbw, P)
    Ps = w.shaped_plant(P)
    assert abs(freqresp(Ps, [fbw])[0, 0, 0]) == pytest.approx(1.0, rel=1e-10)
    assert np.sort(np.abs(w.W1.zeros())) / (2 * np.pi) == pytest.approx([fbw / 5])
    assert np.abs(w.W2.poles()) / (2 * np.pi) == pytest.approx([4 * fbw])
    f = benchmark_grid()
    assert weights_frf_check(w, f) < 1e-12
    # K equally distributed: W1 high-frequency gain equals W2 DC gain
    assert w.W1.D[0, 0] == pytest.approx(freqresp(w.W2, [1e-6])[0, 0, 0].real, rel=1e-9)


@pytest.mark.parametrize("fbw", CASES)
def test_shaped_identity_and_exact_J(P, fbw):
    C = experimental_controller(fbw, P)
    w = loop_shaping_weights(fbw, P)
    f = benchmark_grid()
    # identity (6.7): W T(P,C) V == T(Ps, Cs) on the grid
    WTV = w.W_frf(f) @ four_block(P, C, f) @ w.V_frf(f)
    Tsh = four_block(w.shaped_plant(freqresp(P, f), f), w.shaped_controller(freqresp(C, f), f), f)
    assert np.max(np.abs(WTV - Tsh)) < 1e-9 * np.max(np.abs(Tsh))
    # minimal Cs state space equals the pointwise Cs, integrator cancelled
    Cs = w.shaped_controller(C)
    assert Cs.nstates == 3
    assert np.min(np.abs(Cs.poles())) > 1e-3
    Csf = w.shaped_controller(freqresp(C, f), f)
    assert np.max(np.abs(freqresp(Cs, f) - Csf)) < 1e-10 * np.max(np.abs(Csf))
    J = criterion_J(P, C, w)
    assert np.isfinite(J.exact)
    assert J.exact >= J.grid * (1 - 1e-9)
    # exact vs grid: dense local grid around the exact peak reproduces the exact value
    fpk = max(J.f_peak_hz, 1e-6)
    fl = np.linspace(fpk * 0.99, fpk * 1.01, 401) if J.f_peak_hz > 0 else np.array([1e-6])
    Jl = criterion_J(P, C, w, f_hz=fl, exact=False).grid
    assert Jl == pytest.approx(J.exact, rel=1e-6)
    # and the benchmark grid agrees to its resolution (1.16 % spacing)
    assert J.grid == pytest.approx(J.exact, rel=0.03)


def test_four_block_matches_state_space(P):
    C = experimental_controller(3.5, P)
    f = np.logspace(-1, 2, 200)
    T = four_block(P, C, f)
    Tss = freqresp(four_block_ss(P, C), f)
    assert np.max(np.abs(T - Tss)) < 1e-9 * np.max(np.abs(T))
    # blocks: Si = 1/(1 + CP), T11 = PC/(1+PC)
    L = freqresp(P, f)[:, 0, 0] * freqresp(C, f)[:, 0, 0]
    assert np.allclose(T[:, 1, 1], 1 / (1 + L))
    assert np.allclose(T[:, 0, 0], L / (1 + L))


@pytest.mark.parametrize("fbw", CASES)
def test_bandwidth(P, fbw):
    C = experimental_controller(fbw, P)
    bw = bandwidth(P, C)
    assert bw.shape == (1,)
    assert bw[0] == pytest.approx(0.85 * fbw, rel=1e-9)
    f = benchmark_grid()
    bw_frf = bandwidth(FRF(f, freqresp(P, f)), FRF(f, freqresp(C, f)))
    assert bw_frf[0] == pytest.approx(0.85 * fbw, rel=2e-3)
    assert bandwidth(P, C, mode="sv")[0] == pytest.approx(bw[0], rel=1e-9)


@pytest.mark.parametrize("fbw", CASES)
def test_stability_checks_accept_cexp(P, fbw):
    C = experimental_controller(fbw, P)
    poles = check_closed_loop_stable(P, C)
    assert np.all(poles.real < 0)
    f = benchmark_grid()
    assert check_nyquist(FRF(f, freqresp(P, f)), FRF(f, freqresp(C, f)), n_unstable=0) == 0


def test_stability_checks_reject_destabilizing(P):
    C = -1 * experimental_controller(3.5, P)
    with pytest.raises(StabilityError, match="does not stabilize"):
        check_closed_loop_stable(P, C)
    f = benchmark_grid()
    with pytest.raises(StabilityError, match="right half-plane"):
        check_nyquist(P, C, f)
    J = criterion_J(P, C, loop_shaping_weights(3.5, P))
    assert J.exact == np.inf


def test_nyquist_declared_unstable_plant():
    P = control.ss([[1.0]], [[1.0]], [[1.0]], [[0.0]])  # 1/(s-1)
    lowpass = control.ss([[-1000.0]], [[1000.0]], [[3.0]], [[0.0]])  # k = 3, stabilizing
    check_closed_loop_stable(P, lowpass)
    f = np.logspace(-3, 5, 2000)
    assert check_nyquist(P, lowpass, f, n_unstable=1) == 1
    with pytest.raises(StabilityError):
        check_nyquist(P, lowpass, f, n_unstable=0)
    weak = control.ss([[-1000.0]], [[1000.0]], [[0.5]], [[0.0]])  # k = 0.5 < 1: unstable
    with pytest.raises(StabilityError):
        check_closed_loop_stable(P, weak)
    with pytest.raises(StabilityError):
        check_nyquist(P, weak, f, n_unstable=1)


# ------------------------------------------------------------------ bad input
def test_cexp_rejects_bad_bandwidth(P):
    with pytest.raises(InputError, match="positive"):
        experimental_controller(-1.0, P)


def test_cexp_rejects_non_square_plant():
    with pytest.raises(InputError, match="square"):
        experimental_controller(1.0, control.rss(4, 2, 3))


def test_shaped_controller_rejects_biproper(P):
    w = loop_shaping_weights(3.5, P)
    with pytest.raises(InputError, match="strictly proper"):
        w.shaped_controller(control.ss([[0.0]], [[1.0]], [[1.0]], [[1.0]]))


def test_four_block_rejects_shape_mismatch():
    with pytest.raises(InputError, match="C must have shape"):
        four_block(np.ones((5, 2, 1)), np.ones((5, 2, 1)))


def test_bandwidth_rejects_mode(P):
    with pytest.raises(InputError, match="mode"):
        bandwidth(P, experimental_controller(1.0, P), mode="x")


def test_nyquist_rejects_negative_count(P):
    with pytest.raises(InputError, match="non-negative"):
        check_nyquist(P, experimental_controller(1.0, P), benchmark_grid(), n_unstable=-1)


# ------------------------------------------------------------------ MIMO (diagonal per axis)
def test_mimo_two_mass_diagonal_controller_and_weights():
    from rcrid.plants import two_mass

    P = two_mass("general")
    fb = [50.0, 60.0]
    C, kc = experimental_controller(fb, P, return_gain=True)
    assert kc.shape == (2,)
    f = benchmark_grid()
    Cf = freqresp(C, f)
    assert np.max(np.abs(Cf[:, 0, 1])) == 0 and np.max(np.abs(Cf[:, 1, 0])) == 0
    for i in range(2):
        ft = 0.85 * fb[i]
        val = freqresp(P, [ft])[0, i, i] * freqresp(C, [ft])[0, i, i]
        assert abs(val) == pytest.approx(1.0, rel=1e-12)
    w = loop_shaping_weights(fb, P)
    for i in range(2):
        s = freqresp(w.shaped_plant(P), [fb[i]])[0, i, i]
        assert abs(s) == pytest.approx(1.0, rel=1e-10)
    check_closed_loop_stable(P, C)
    assert check_nyquist(P, C, f) == 0
    J = criterion_J(P, C, w)
    assert J.exact >= J.grid * (1 - 1e-9)
    assert J.grid == pytest.approx(J.exact, rel=0.03)
    if J.f_peak_hz > 0:
        fl = np.linspace(J.f_peak_hz * 0.995, J.f_peak_hz * 1.005, 201)
        assert criterion_J(P, C, w, f_hz=fl, exact=False).grid == pytest.approx(J.exact, rel=1e-5)
    bw = bandwidth(P, C)
    assert bw.shape == (2,)
    for i in range(2):
        val = freqresp(P, [bw[i]])[0, i, i] * freqresp(C, [bw[i]])[0, i, i]
        assert abs(val) == pytest.approx(1.0, rel=1e-8)
    with pytest.raises(StabilityError):
        check_nyquist(P, -1 * C, f)


def test_mimo_reticle_decoupled():
    from rcrid.plants import reticle_stage

    Pd = reticle_stage().decoupled()
    C = experimental_controller(20.0, Pd)
    assert (C.noutputs, C.ninputs, C.nstates) == (6, 6, 18)
    check_closed_loop_stable(Pd, C)
    w = loop_shaping_weights(20.0, Pd)
    J = criterion_J(Pd, C, w)
    assert np.isfinite(J.exact) and J.exact >= J.grid * (1 - 1e-9)
    assert bandwidth(Pd, C) == pytest.approx(np.full(6, 17.0), rel=1e-6)


def test_shape_unshape_round_trip_mimo():
    from rcrid.plants import two_mass

    w = loop_shaping_weights([40.0, 60.0], two_mass("general"))
    rng = np.random.default_rng(7)
    A0 = -np.diag([1.0, 5.0, 30.0, 200.0, 900.0]) + 0.3 * rng.standard_normal((5, 5))
    Cs0 = control.ss(A0, rng.standard_normal((5, 2)), rng.standard_normal((2, 5)),
                     rng.standard_normal((2, 2)))
    C = w.unshape_controller(Cs0)
    assert C.nstates == 9 and not np.any(C.D)
    Cs1 = w.shaped_controller(C)
    f = np.logspace(-1, 3, 200)
    ref = freqresp(Cs0, f)
    assert np.max(np.abs(freqresp(Cs1, f) - ref)) < 1e-8 * np.max(np.abs(ref))
    assert Cs1.nstates == 5  # integrators of W1 and poles of W2 cancelled


def test_bandwidth_below_grid_start(P):
    # fBW = 0.01 Hz: C_exp crosses at 0.0085 Hz, below the 0.01 Hz grid start
    C = experimental_controller(0.01, P)
    assert bandwidth(P, C)[0] == pytest.approx(0.0085, rel=1e-9)
    f = benchmark_grid()
    assert np.isnan(bandwidth(FRF(f, freqresp(P, f)), FRF(f, freqresp(C, f)))[0])


@pytest.mark.parametrize("fbw", [0.01, 0.2, 38.88155180308085, 1000.0])
def test_nyquist_frf_plant_matches_state_space(P, fbw):
    """FRF plant data + LTI controller (the identification use): the Nyquist verdict equals
    the state-space verdict across the bandwidth sweep, including C_exp's unstable case."""
    C = experimental_controller(fbw, P)
    f = benchmark_grid()
    Pf = FRF(f, freqresp(P, f))
    try:
        check_closed_loop_stable(P, C)
        stable = True
    except StabilityError:
        stable = False
    if stable:
        assert check_nyquist(Pf, C) == 0
    else:
        with pytest.raises(StabilityError, match="right half-plane"):
            check_nyquist(Pf, C)
    assert stable == (fbw != 38.88155180308085)


def test_nyquist_rejects_undecidable_data(P):
    f = np.logspace(-2, 1, 400)  # ends before the loop rolls off
    C = experimental_controller(3.5, P)
    with pytest.raises(InputError, match="not below 1"):
        check_nyquist(FRF(f, freqresp(P, f)), FRF(f, freqresp(C * 1e6, f)))


def test_nyquist_mimo_data_continued_as_one_matrix_below_f_min():
    """Weak couplings with steep slopes must not outgrow the diagonal when the data are
    continued below f_min: the reticle z/Rx/Ry block (x, y, Rz closed by C_exp) from 0.1 Hz
    gets the state-space verdict."""
    from rcrid.pipeline import reticle_block_plant
    from rcrid.plants import reticle_stage

    Po = reticle_block_plant(reticle_stage().decoupled(), [2, 3, 4], 20.0)
    f = np.arange(1, 10001) * 0.1
    f = f[np.unique(np.round(np.geomspace(1, f.size, 160)).astype(int)) - 1]
    C = experimental_controller(20.0, Po)
    check_closed_loop_stable(Po, C)
    assert check_nyquist(FRF(f, freqresp(Po, f)), C, f) == 0
    # the sampled plant, as a closed-loop experiment measures it, gives the same verdict
    Pz = control.sample_system(Po, 1e-4, "zoh")
    assert check_nyquist(FRF(f, freqresp(Pz, f)), C, f) == 0
    # and a destabilizing gain is caught on the same data, as in state space
    with pytest.raises(StabilityError):
        check_closed_loop_stable(Po, 30 * C)
    with pytest.raises(StabilityError):
        check_nyquist(FRF(f, freqresp(Po, f)), 30 * C, f)


def _dense_loop_diag(P, C, f):
    """|L_ii(j 2 pi f)| of L = P C by one LU solve per system (independent of freqresp)."""
    s = 2j * np.pi * f

    def resp(X):
        A, B, Cm, D = (np.asarray(M, float) for M in (X.A, X.B, X.C, X.D))
        return Cm @ np.linalg.solve(s * np.eye(A.shape[0]) - A, B) + D

    return np.abs(np.diag(resp(P) @ resp(C)))


def test_bandwidth_crossing_on_a_grid_line_of_the_reticle_block():
    """The reticle stage (all six DOFs of Ty P Tu, and the z/Rx/Ry block with the other DOFs
    closed by C_exp) with C_exp at 20 Hz crosses at 17 Hz, which lies on the 0.1 Hz line
    grid of the experiment: the grid value there is 1 to within the accuracy of the
    response, and the refinement must not depend on which side of 1 it falls (it used to
    raise from brentq)."""
    from rcrid.cases.reticle_stage import reticle_block_plant
    from rcrid.pipeline import plant_models
    from rcrid.study import load_study

    P6 = plant_models(load_study("reticle_stage")).Po
    for Po in (P6, reticle_block_plant(P6, [2, 3, 4], 20.0)):
        n = Po.ninputs
        C = experimental_controller(20.0, Po)
        for f in (np.r_[1.0, 5.0, 17.0, 30.0, 100.0], np.arange(1, 2001) * 0.1):
            bw = bandwidth(Po, C, f)
            assert bw.shape == (n,)
            assert bw == pytest.approx(np.full(n, 17.0), rel=1e-4)
            for i in range(n):
                assert _dense_loop_diag(Po, C, bw[i])[i] == pytest.approx(1.0, rel=1e-9)
                # the smallest crossing: the loop gain is above 1 just below it
                assert _dense_loop_diag(Po, C, bw[i] * (1 - 1e-6))[i] > 1.0


def test_hinf_norm_finds_a_resonance_peak_of_a_badly_scaled_realization():
    """The shaped four-block T(P_hat, C_exp) of a voice-coil stage (rigid body + 478 Hz
    mode, identified at n_x = 4) with a PID C_exp: its realization has entries up to 1.4e8
    and cond(A) = 3e13. AB13DD on it stopped at the high-frequency limit sigma(D) = 67.276
    and missed the resonance peak 69.706 at 478.6 Hz. The norm must be at least every
    sampled value, at the reported peak frequency, and it is attained there."""
    d = np.load(Path(__file__).parent / "data" / "pid_stage_four_block.npz")
    T = control.ss(d["A"], d["B"], d["C"], d["D"])
    f = np.unique(np.concatenate([np.geomspace(1e-2, 1e5, 4000), np.linspace(470, 490, 2001)]))
    sampled = np.linalg.norm(freqresp(T, f), ord=2, axis=(1, 2))
    gpeak, fpeak = hinf_norm(T)
    assert gpeak >= sampled.max() * (1 - 1e-12), (gpeak, sampled.max())
    assert abs(fpeak - 478.6232) < 1e-3, fpeak
    at = np.linalg.norm(freqresp(T, np.array([fpeak]))[0], 2)
    assert abs(at - gpeak) <= 1e-9 * gpeak, (at, gpeak)
    # a diagonal similarity does not change the norm
    S = np.diag(2.0 ** np.arange(T.nstates))
    Si = np.diag(2.0 ** -np.arange(T.nstates))
    T2 = control.ss(S @ T.A @ Si, S @ T.B, T.C @ Si, T.D)
    assert abs(hinf_norm(T2)[0] - gpeak) <= 1e-9 * gpeak


def test_hinf_norm_refuses_an_underestimate_of_ab13dd(monkeypatch):
    """The sampled check at the poles catches a norm below the response: AB13DD patched to
    return 0.9 of the true norm of a lightly damped 2x2 system must raise, and the true
    value must pass (the fast samples decide only far below the norm)."""
    import slycot

    from rcrid.errors import RcridError

    G = control.ss(control.tf([[[1.0], [0.5]], [[0.2], [1.0, 1.0]]],
                              [[[1.0, 0.02, 100.0], [1.0, 1.0]],
                               [[1.0, 3.0], [1.0, 0.01, 400.0]]]))
    true, fpk = hinf_norm(G)
    f = np.unique(np.r_[np.geomspace(0.01, 100, 5000), fpk])
    assert true >= np.max(np.linalg.norm(freqresp(G, f), 2, axis=(1, 2))) * (1 - 1e-9)
    orig = slycot.ab13dd

    def low(*a, **k):
        g, w = orig(*a, **k)
        return 0.9 * np.asarray(g), w

    monkeypatch.setattr(slycot, "ab13dd", low)
    with pytest.raises(RcridError, match="below the response"):
        hinf_norm(G)
