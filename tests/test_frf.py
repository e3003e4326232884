from pathlib import Path

import control
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rcrid.errors import FRFError, InputError
from rcrid.frf import FRF, benchmark_grid, freqresp, interp_frf
from rcrid.plants import three_mass


def _direct(sys, f):
    """Independent evaluation: one dense solve per frequency."""
    A, B, C, D = (np.asarray(x) for x in (sys.A, sys.B, sys.C, sys.D))
    out = []
    for fk in f:
        s = 2j * np.pi * fk if sys.isctime() else np.exp(2j * np.pi * fk * sys.dt)
        out.append(C @ np.linalg.solve(s * np.eye(A.shape[0]) - A, B) + D)
    return np.array(out)


def test_benchmark_grid():
    f = benchmark_grid()
    assert f.shape == (1000,)
    assert f[0] == pytest.approx(0.01) and f[-1] == pytest.approx(1000.0)
    assert np.allclose(np.diff(np.log(f)), np.log(1e5) / 999)


@pytest.mark.parametrize("ny,nu", [(1, 1), (3, 2), (2, 4)])
def test_freqresp_matches_direct_solve(ny, nu):
    rng = np.random.default_rng(ny * 10 + nu)
    np.random.seed(ny * 10 + nu)  # control.rss draws from numpy's global state
    sys = control.rss(8, ny, nu)
    sys = control.ss(sys.A, sys.B, sys.C, rng.standard_normal((ny, nu)))
    f = np.logspace(-3, 2, 57)
    H = freqresp(sys, f)
    assert H.shape == (57, ny, nu)
    ref = _direct(sys, f)
    assert np.max(np.abs(H - ref)) <= 1e-10 * np.max(np.abs(ref))


def test_freqresp_three_mass_second_order_form():
    # independent: (K - w^2 M + j w D)^-1 evaluated per frequency in second-order form
    m = np.diag([1.0, 0.48682, 0.891195])
    k1, k2, d = 7986.88, 4134.93, 2.856
    K = np.array([[k1, -k1, 0], [-k1, k1 + k2, -k2], [0, -k2, k2]])
    D = d * np.array([[1, -1, 0], [-1, 2, -1], [0, -1, 1]])
    f = benchmark_grid()
    ref = np.array([np.linalg.inv(K - (2 * np.pi * fk) ** 2 * m + 2j * np.pi * fk * D)[0, 0]
                    for fk in f])
    H = freqresp(three_mass(), f)[:, 0, 0]
    assert np.max(np.abs(H - ref) / np.abs(ref)) < 1e-9


def test_freqresp_lightly_damped_mode_at_resonance():
    wn, z = 2 * np.pi * 100.0, 1e-6
    sys = control.ss([[0, 1], [-wn**2, -2 * z * wn]], [[0], [1]], [[1, 0]], [[0]])
    f = np.array([99.9999, 100.0, 100.0001])
    s = 2j * np.pi * f
    ref = 1 / (s**2 + 2 * z * wn * s + wn**2)
    H = freqresp(sys, f)[:, 0, 0]
    assert np.max(np.abs(H - ref) / np.abs(ref)) < 1e-8


def test_freqresp_rigid_body_low_frequency():
    P = three_mass()
    f = np.array([1e-4, 1e-3])
    H = freqresp(P, f)[:, 0, 0]
    mtot = 1.0 + 0.48682 + 0.891195
    assert np.allclose(-H * (2 * np.pi * f) ** 2 * mtot, 1.0, rtol=1e-5)


def test_freqresp_transfer_function_and_discrete():
    tf = control.tf([1.0, 3.0], [1.0, 0.4, 25.0])
    f = np.logspace(-2, 1, 40)
    assert np.allclose(freqresp(tf, f), freqresp(control.ss(tf), f), rtol=1e-9, atol=0)
    dsys = control.c2d(control.ss(tf), 0.01)
    ref = _direct(dsys, f)
    assert np.allclose(freqresp(dsys, f), ref, rtol=1e-10, atol=0)


def test_frf_interp_exact_on_nodes_and_refuses_extrapolation():
    P = three_mass()
    f = benchmark_grid()
    H = freqresp(P, f)
    assert np.allclose(interp_frf(f, H, f[10:20]), H[10:20])
    with pytest.raises(FRFError, match="outside"):
        interp_frf(f, H, [2000.0])


# ------------------------------------------------------------------ bad input
def test_frf_rejects_non_increasing():
    with pytest.raises(FRFError, match=r"strictly increasing: f_hz\[0\] = 1.0 >= f_hz\[1\]"):
        FRF([1.0, 1.0, 2.0], np.ones(3))


def test_frf_rejects_non_positive():
    with pytest.raises(FRFError, match=r"f_hz\[0\] = 0.0 Hz is not positive"):
        FRF([0.0, 1.0], np.ones(2))


def test_frf_rejects_empty():
    with pytest.raises(FRFError, match="empty"):
        FRF([], np.ones((0, 1, 1)))


def test_frf_rejects_nonfinite_response_and_names_entry():
    H = np.ones((4, 2, 3), complex)
    H[2, 1, 0] = np.nan
    with pytest.raises(FRFError, match=r"H\[2, 1, 0\]"):
        FRF([1, 2, 3, 4], H)


def test_frf_rejects_shape_mismatch():
    with pytest.raises(FRFError, match="4 frequency lines but f_hz has 3"):
        FRF([1, 2, 3], np.ones((4, 1, 1)))


def test_frf_rejects_bad_noise_var_and_units():
    with pytest.raises(FRFError, match="noise_var"):
        FRF([1, 2], np.ones((2, 1, 1)), noise_var=-np.ones((2, 1, 1)))
    with pytest.raises(FRFError, match="input_units must have 2 entries"):
        FRF([1, 2], np.ones((2, 1, 2)), input_units=("V",))


def test_freqresp_rejects_non_lti():
    with pytest.raises(InputError, match="StateSpace or TransferFunction"):
        freqresp(np.eye(2), [1.0])


def _rel_err(H, ref):
    return np.max(np.abs(H - ref) / np.maximum(np.abs(ref), 1e-300 + 1e-14 * np.abs(ref).max()))


@pytest.mark.parametrize("name", ["reticle", "three_mass", "triple_integrator", "repeated"])
def test_freqresp_structured_systems(name):
    from rcrid.frf import ss_freqresp
    from rcrid.plants import reticle_stage

    if name == "reticle":
        sys = reticle_stage().P
    elif name == "three_mass":
        sys = three_mass()
    elif name == "triple_integrator":  # Jordan block of size 3 plus a lightly damped mode
        wn = 2 * np.pi * 50
        A = np.zeros((5, 5))
        A[0, 1] = A[1, 2] = 1.0
        A[3:, 3:] = [[0, 1], [-wn**2, -0.002 * wn]]
        sys = control.ss(A, [[0], [0], [1], [0], [1]], [[1, 0, 0, 1, 0]], [[0]])
    else:  # six identical diagonal blocks: repeated, non-defective eigenvalues
        blk = control.ss([[-3.0, 1.0], [0.0, -50.0]], [[0.0], [1.0]], [[1.0, 0.0]], [[0.0]])
        sys = control.append(*([blk] * 6))
    f = np.logspace(-2, 3, 300)
    ref = _direct(sys, f)
    H = freqresp(sys, f)
    assert _rel_err(H, ref) < 1e-8
    Hs = ss_freqresp(sys.A, sys.B, sys.C, sys.D, 2j * np.pi * f, method="schur")
    assert _rel_err(Hs, ref) < 1e-8


@settings(max_examples=40, deadline=None)
@given(n=st.integers(1, 9), ny=st.integers(1, 3), nu=st.integers(1, 3),
       n_int=st.integers(0, 2), discrete=st.booleans(), seed=st.integers(0, 2**31 - 1))
def test_freqresp_property_random_systems(n, ny, nu, n_int, discrete, seed):
    """freqresp equals a dense per-frequency solve, to the conditioning of the resolvent."""
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n)) * rng.uniform(0.1, 10)
    if n_int:  # append a chain of n_int integrators (defective eigenvalue 0 for n_int = 2)
        m = n + n_int
        A2 = np.zeros((m, m))
        A2[:n, :n] = A
        for i in range(n, m - 1):
            A2[i, i + 1] = 1.0
        A2[:n, n:] = rng.standard_normal((n, n_int))
        A = A2
        n = m
    B = rng.standard_normal((n, nu))
    C = rng.standard_normal((ny, n))
    D = rng.standard_normal((ny, nu)) * rng.integers(0, 2)
    if discrete:
        A = A / (np.max(np.abs(np.linalg.eigvals(A))) + 1.0) + (np.eye(n) if n_int else 0)
        sys = control.ss(A, B, C, D, 0.01)
        f = np.linspace(0.3, 49.0, 37)
    else:
        sys = control.ss(A, B, C, D)
        f = np.logspace(-2, 2, 37)
    pts = 2j * np.pi * f if not discrete else np.exp(2j * np.pi * f * 0.01)
    if np.min(np.abs(pts[:, None] - np.linalg.eigvals(A)[None, :])) < 1e-6:
        return  # a grid point on a pole: not a meaningful comparison
    H = freqresp(sys, f)
    for k, s in enumerate(pts):
        Rk = np.linalg.solve(s * np.eye(n) - A, np.eye(n))
        ref = C @ Rk @ B + D
        tol = 1e-9 * (np.linalg.norm(C, 2) * np.linalg.norm(Rk, 2) * np.linalg.norm(B, 2)
                      + np.linalg.norm(D, 2)) * max(1.0, np.linalg.cond(s * np.eye(n) - A) * 1e-6)
        assert np.max(np.abs(H[k] - ref)) <= tol


def test_ss_freqresp_survives_a_system_that_balancing_harms(monkeypatch):
    """A stiff, badly scaled closed loop (the three-mass 3.5 Hz generalized plant closed with
    a DK controller that has a 1.7e9 rad/s pole; tests/data/stiff_closed_loop.npz): diagonal
    balancing scales it by up to 4e6 and the balanced Schur evaluation is 6 % off. The spot
    check against a dense solve on the original matrices catches it."""
    import rcrid.frf as frfmod

    z = np.load(Path(__file__).parent / "data" / "stiff_closed_loop.npz")
    A, B, C, D = z["A"], z["B"], z["C"], z["D"]
    w = 2 * np.pi * np.geomspace(0.01, 100.0, 25)
    ref = np.moveaxis(control.frequency_response(control.ss(A, B, C, D), w).complex, -1, 0)
    ref = ref.reshape(w.size, C.shape[0], B.shape[1])
    H = frfmod.ss_freqresp(A, B, C, D, 1j * w)
    assert np.max(np.abs(H - ref)) <= 1e-6 * np.max(np.abs(ref))
    monkeypatch.setattr(frfmod, "_spot_check", lambda *a, **k: True)
    H_unchecked = frfmod.ss_freqresp(A, B, C, D, 1j * w)
    assert np.max(np.abs(H_unchecked - ref)) > 1e-3 * np.max(np.abs(ref))
