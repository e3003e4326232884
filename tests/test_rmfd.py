"""RMFD parametrization: indices, admissibility, theta <-> polynomials <-> state space."""

from __future__ import annotations

import control
import numpy as np
import pytest

from rcrid.errors import InputError
from rcrid.frf import freqresp
from rcrid.plants import mechanical_ss, two_mass
from rcrid.rmfd import (
    PolyBasis,
    RMFDStructure,
    admissible,
    controllability_submatrix,
    evaluate,
    from_statespace,
    generic_indices,
    phi_b,
    polynomial_matrices,
    specific_indices,
    to_statespace,
)

F = np.logspace(-1, 2.5, 150)
S = 2j * np.pi * F


def two_mass_damper_on_m2(theta_deg):
    """Variant of the Section 4.3 system with the diagonal damper on m2 (x_m2 and z)."""
    m1, m2, k1, d1, k2, d2, d3 = 1.0, 0.5, 4000.0, 2.0, 2000.0, 3.0, 5.0
    M = np.diag([m1, m2, m1 + m2])
    K = np.array([[k1, -k1, 0], [-k1, k1, 0], [0, 0, k2]])
    D = np.array([[d1, -d1, 0], [-d1, d1, 0], [0, 0, d2]], float)
    t = np.deg2rad(theta_deg)
    n = np.array([0.0, np.cos(t), np.sin(t)])
    D = D + d3 * np.outer(n, n)
    return mechanical_ss(M, D, K, np.array([[1.0, 0], [0, 0], [0, 1]]),
                         np.array([[1.0, 0, 0], [0, 0, 1]]))


def test_index_examples():
    assert generic_indices(20, 4) == (5, 5, 5, 5)  # (4.36)
    assert generic_indices(22, 4) == (6, 6, 5, 5)  # (4.37)
    assert specific_indices(20, 4) == (6, 6, 4, 4)  # (4.40)
    assert specific_indices(22, 4) == (6, 6, 6, 4)  # (4.41)
    assert generic_indices(6, 2) == (3, 3)
    assert specific_indices(6, 2) == (4, 2)
    for nx in range(4, 30, 2):
        for nu in (1, 2, 3, 4):
            if nx >= 2 * nu:
                g, s = generic_indices(nx, nu), specific_indices(nx, nu)
                assert sum(g) == nx and max(g) - min(g) <= 1
                assert sum(s) == nx and max(s) - min(s) in (0, 2) and all(m % 2 == 0 for m in s)
    with pytest.raises(InputError, match="even"):
        specific_indices(7, 2)


def test_section_4_3_admissibility():
    # proportional damping: decoupled 4th + 2nd order system
    Pp = two_mass("proportional")
    assert not admissible(Pp, (3, 3))[0]
    assert admissible(Pp, (4, 2))[0]
    # general damping (damper coupling the two subsystems): both index sets admissible
    Pg = two_mass_damper_on_m2(30.0)
    assert admissible(Pg, (3, 3))[0]
    assert admissible(Pg, (4, 2))[0]
    # (4.54): generic indices inadmissible for a horizontal or vertical damper
    assert not admissible(two_mass_damper_on_m2(90.0), (3, 3))[0]


def test_admissibility_invariant_under_similarity():
    rng = np.random.default_rng(1)
    P = two_mass("proportional")
    T = rng.standard_normal((6, 6)) + 3 * np.eye(6)
    A = T @ P.A @ np.linalg.inv(T)
    B = T @ P.B
    Q = control.ss(A, B, P.C @ np.linalg.inv(T), P.D)
    assert admissible(Q, (4, 2))[0] and not admissible(Q, (3, 3))[0]
    Cr = controllability_submatrix(P.A, P.B, (4, 2))
    assert Cr.shape == (6, 6)
    np.testing.assert_allclose(Cr[:, 1], P.A @ P.B[:, 0])
    np.testing.assert_allclose(Cr[:, 5], P.A @ P.B[:, 1])


CASES = [((6,), 1, True), ((4, 2), 2, False), ((3, 3), 2, False), ((4, 4, 4), 3, True)]


# scaled monomials only at low degree (companion forms are ill-conditioned)
@pytest.mark.parametrize("mu,ny,rigid,kind",
                         [c + (k,) for c in CASES for k in ("monomial", "arnoldi")]
                         + [((12,), 1, True, "arnoldi"), ((6, 6), 2, True, "arnoldi"),
                            ((2, 4, 2, 6), 3, True, "arnoldi")])  # unsorted: Kronecker order
def test_conversions_agree(mu, ny, rigid, kind):
    rng = np.random.default_rng(sum(mu) + ny)
    st = RMFDStructure(mu, ny, reldeg2=True, rigid_body=rigid)
    basis = (PolyBasis.monomial(st.max_degree, 30.0) if kind == "monomial"
             else PolyBasis.arnoldi(S, np.ones(S.size), st.max_degree, rigid=rigid))
    theta = rng.standard_normal(st.n_params)
    B, A, G = evaluate(st, basis, theta, S)
    sys = to_statespace(st, basis, theta)
    assert sys.nstates == st.nx
    H = freqresp(sys, F)
    np.testing.assert_allclose(H, G, rtol=0, atol=1e-12 * np.abs(G).max())
    # relative degree >= 2: first Markov parameter C B = 0
    np.testing.assert_allclose(sys.C @ sys.B, 0, atol=1e-12 * np.abs(sys.C).max())
    if rigid:
        ev = np.sort(np.abs(np.linalg.eigvals(sys.A)))
        assert np.all(ev[: 2 * st.nu] < 1e-6 * ev[-1])
    # theta -> state space -> theta -> state space
    th2, b2, res = from_statespace(sys, st, basis, S)
    assert res < 1e-9
    if kind == "arnoldi":  # unique parametrization (Popov form), well-conditioned basis
        np.testing.assert_allclose(th2, theta, atol=1e-7 * np.abs(theta).max())
    H2 = freqresp(to_statespace(st, b2, th2), F)
    np.testing.assert_allclose(H2, H, atol=1e-9 * np.abs(H).max())
    # theta -> monomial polynomial matrices (low orders) -> B A^-1
    if st.max_degree <= 6:
        Ac, Bc = polynomial_matrices(st, basis, theta)
        pw = S[:, None] ** np.arange(Ac.shape[2])[None, :]
        Am = np.einsum("ijm,km->kij", Ac, pw)
        Bm = np.einsum("ijm,km->kij", Bc, pw)
        np.testing.assert_allclose(Am, A, atol=1e-9 * np.abs(A).max())
        np.testing.assert_allclose(Bm, B, atol=1e-9 * np.abs(B).max())


def test_phi_b_is_linear_in_theta():
    st = RMFDStructure((4, 2), 2, reldeg2=True)
    basis = PolyBasis.arnoldi(S, np.ones(S.size), st.max_degree)
    b, Phi = phi_b(st, basis.evaluate(S))
    rng = np.random.default_rng(3)
    t1, t2 = rng.standard_normal((2, st.n_params))
    X = lambda t: b + Phi @ t  # noqa: E731
    np.testing.assert_allclose(X(t1 + t2) - X(t2), X(t1) - b, atol=1e-10)
    # structure: numerator column j has nu_j = mu_j - 1 coefficients, A is column reduced
    Aa, Bb, Gam = st.unpack(t1)
    assert np.all(Bb[:, 3] == 0) and np.all(Bb[:, 5] == 0)
    np.testing.assert_array_equal(st.pack(Aa, Bb, Gam), t1)
    # Popov form: 6*(2+2) - (4-2-1) = 23 parameters, minus ny*nu = 4 for relative degree 2
    assert st.n_params == 23 - 4
    assert Gam[1, 0] == 0 and Gam[0, 1] != 0  # unit upper triangular leading coefficients


def test_structure_errors():
    with pytest.raises(InputError, match="odd nx"):
        RMFDStructure((5,), 1, rigid_body=True)
    with pytest.raises(InputError, match="relative degree"):
        RMFDStructure((3, 1), 2, reldeg2=True)
    with pytest.raises(InputError, match="Theorem 5"):
        RMFDStructure((5, 1), 2, reldeg2=False, rigid_body=True)
    st = RMFDStructure((2,), 1)
    with pytest.raises(InputError, match="theta"):
        st.unpack(np.zeros(5))


def test_arnoldi_basis_orthonormal_and_rigid():
    w = np.abs(1 / (S + 3.0)) + 0.1
    basis = PolyBasis.arnoldi(S, w, 10, rigid=True)
    P = basis.evaluate(S)
    V = w[:, None] * P
    G = (V.conj().T @ V).real
    np.testing.assert_allclose(G[2:, 2:], np.eye(9), atol=1e-10)
    np.testing.assert_allclose(np.diag(G), 1, atol=1e-10)
    T = basis.monomial_coeffs()
    # p_k, k >= 2, divisible by s^2
    assert np.all(np.abs(T[:2, 2:]) <= 1e-10 * np.abs(T[:, 2:]).max(axis=0))


@pytest.mark.parametrize("rigid", [False, True])
@pytest.mark.parametrize("n", [6, 20])
def test_arnoldi_values_equal_evaluate(rigid, n):
    """The values returned with the basis agree with the recurrence (relative to the size of
    the recurrence's terms on each line), and the basis is orthonormal in the weighted norm."""
    for wk in (np.abs(1 / (S + 3.0)) + 0.1, np.abs(S) ** -3 / np.abs(S).min() ** -3,
               np.geomspace(1e-12, 1.0, S.size)):
        basis, P = PolyBasis.arnoldi(S, wk, n, rigid=rigid, values=True)
        Pe = basis.evaluate(S)
        terms = np.maximum.accumulate(np.abs(Pe), axis=1)
        assert np.max(np.abs(P - Pe) / terms) < 1e-10
        V = wk[:, None] * Pe
        G = (V.conj().T @ V).real
        lo = 2 if rigid else 0
        np.testing.assert_allclose(G[lo:, lo:], np.eye(n + 1 - lo), atol=1e-12)


def test_arnoldi_values_on_lines_with_negligible_weight():
    """Lines weighted below 1e-100 of the largest are evaluated by the recurrence itself."""
    w = np.ones(S.size)
    w[::7] = 1e-250
    basis, P = PolyBasis.arnoldi(S, w, 8, rigid=True, values=True)
    np.testing.assert_array_equal(P[::7], basis.evaluate(S[::7]))
    assert np.all(np.isfinite(P))


def test_arnoldi_rejects_bad_weights():
    from rcrid.errors import IdentificationError

    for bad in (np.zeros(S.size), np.full(S.size, np.nan), np.full(S.size, np.inf)):
        with pytest.raises(IdentificationError, match="positive and finite"):
            PolyBasis.arnoldi(S, bad, 4)
    with pytest.raises(InputError, match="shape"):
        PolyBasis.arnoldi(S, np.ones(S.size - 1), 4)


def _crate_order_indices(A, B):
    """Reference: scan [B, AB, A^2 B, ...] column by column (crate order) and keep a column
    iff it raises the rank (exact-arithmetic definition, fine for well-scaled small cases)."""
    n, nu = B.shape
    kept = np.zeros((n, 0))
    mu = [0] * nu
    done = [False] * nu
    V = B.copy()
    for _ in range(n):
        for j in range(nu):
            if done[j]:
                continue
            cand = np.column_stack([kept, V[:, j]])
            if np.linalg.matrix_rank(cand, tol=1e-8 * np.linalg.norm(cand)) > kept.shape[1]:
                kept = cand
                mu[j] += 1
                V[:, j] = A @ V[:, j]
            else:
                done[j] = True
    return tuple(mu)


def test_kronecker_indices_follow_the_block_degrees():
    """Theorem 7: a decoupled plant has the McMillan degrees of its blocks as indices (in the
    input order), which here are neither generic nor specific; a coupled random system has
    the generic ones; an uncontrollable part does not count."""
    from rcrid.rmfd import kronecker_indices

    rng = np.random.default_rng(11)
    sizes = (2, 6, 2, 4)
    blocks = [rng.standard_normal((m, m)) - 2 * np.eye(m) for m in sizes]
    A = np.zeros((14, 14))
    B = np.zeros((14, 4))
    o = 0
    for j, (m, Aj) in enumerate(zip(sizes, blocks, strict=True)):
        A[o:o + m, o:o + m] = Aj
        B[o:o + m, j] = rng.standard_normal(m)
        o += m
    sys = control.ss(A, B, np.eye(14), 0)
    assert kronecker_indices(sys) == sizes == _crate_order_indices(A, B)
    assert admissible(sys, sizes)[0]
    assert not admissible(sys, generic_indices(14, 4))[0]  # (4, 4, 3, 3)
    coupled = control.ss(rng.standard_normal((9, 9)), rng.standard_normal((9, 2)),
                         np.eye(9), 0)
    assert kronecker_indices(coupled) == generic_indices(9, 2) == (5, 4)
    # an uncontrollable mode: the indices sum to the controllable dimension
    A2 = np.zeros((5, 5))
    A2[:4, :4] = rng.standard_normal((4, 4))
    A2[4, 4] = -1.0
    B2 = np.vstack([rng.standard_normal((4, 2)), np.zeros((1, 2))])
    mu2 = kronecker_indices(control.ss(A2, B2, np.eye(5), 0))
    assert sum(mu2) == 4 and mu2 == _crate_order_indices(A2, B2)


def test_decoupled_reticle_stage_indices_and_noise_columns():
    """The decoupled reticle stage: x and y drive only their rigid bodies, z/Rx/Ry share three
    plate modes, Rz drives the in-plane shear and, through the non-proportional damping, the
    torsion. Columns that are rounding noise (A^2 b_x ~ 1e-18) must not count as directions."""
    from rcrid.plants import reticle_stage
    from rcrid.rmfd import check_admissible, kronecker_indices

    D = reticle_stage().decoupled()
    mu = kronecker_indices(D)
    assert mu == (2, 2, 4, 4, 4, 6)
    ok, ratio = admissible(D, mu)
    assert ok and ratio > 1e-8  # the weakly controllable torsion: ~4.5e-8
    # the same multiset with the 6 on x: x has no flexible mode (per-column normalization
    # of C_r turned its noise columns into directions and called this admissible)
    for bad in ((6, 2, 4, 4, 4, 2), generic_indices(22, 6), specific_indices(22, 6)):
        ok, ratio = admissible(D, bad)
        assert not ok and ratio < 1e-15, (bad, ratio)
    with pytest.raises(InputError, match=r"Kronecker indices \(2, 2, 4, 4, 4, 6\)"):
        check_admissible(D, (6, 2, 4, 4, 4, 2))
