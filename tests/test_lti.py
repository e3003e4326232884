"""The core state-space helpers: one ZOH discretization and one state-space accessor."""

from __future__ import annotations

import control as ct
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from rcrid.errors import InputError
from rcrid.lti import plain_ss, ss_matrices, zoh

finite = st.floats(-50.0, 50.0, allow_nan=False, allow_infinity=False)


@st.composite
def systems(draw):
    n = draw(st.integers(1, 5))
    m = draw(st.integers(1, 3))
    A = draw(arrays(float, (n, n), elements=finite))
    B = draw(arrays(float, (n, m), elements=finite))
    h = draw(st.sampled_from([1e-5, 1e-4, 1e-3, 1e-2]))
    return A, B, h


@settings(max_examples=30, deadline=None)
@given(systems())
def test_zoh_matches_an_integration_of_the_ode(sys):
    """Shift form: x(h) = Ad x0 + Bd u for the ODE dx/dt = A x + B u with u held, integrated
    independently (DOP853); the delta form is the same map: Ad = I + h A Psi, Bd = h Psi B."""
    from scipy.integrate import solve_ivp

    A, B, h = sys
    n, m = B.shape
    Ad, Bd = zoh(A, B, h)
    X0 = np.hstack([np.eye(n), np.zeros((n, m))])
    U = np.hstack([np.zeros((m, n)), np.eye(m)])
    cols = []
    for k in range(n + m):
        sol = solve_ivp(lambda t, x, k=k: A @ x + B @ U[:, k], (0.0, h), X0[:, k],
                        method="DOP853", rtol=1e-12, atol=1e-15)
        cols.append(sol.y[:, -1])
    ref = np.column_stack(cols)
    got = np.hstack([Ad, Bd])
    assert np.allclose(got, ref, rtol=1e-8, atol=1e-11 * max(1.0, float(np.abs(ref).max())))
    Ade, Bde = zoh(A, B, h, delta=True)
    assert np.allclose(np.eye(n) + h * Ade, Ad, rtol=1e-9, atol=1e-12 * np.abs(Ad).max())
    assert np.allclose(h * Bde, Bd, rtol=1e-9, atol=1e-12 * max(1e-300, float(np.abs(Bd).max())))


@given(st.sampled_from([1e-6, 1e-4, 0.01, 0.5]))
def test_zoh_is_exact_for_a_double_integrator(h):
    """Singular A (rigid body): Ad = [[1, h], [0, 1]], Bd = [h^2/2, h]; the delta form has
    no cancellation: A Psi = [[0, 1], [0, 0]] exactly."""
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    B = np.array([[0.0], [1.0]])
    Ad, Bd = zoh(A, B, h)
    assert np.allclose(Ad, [[1.0, h], [0.0, 1.0]], rtol=1e-15, atol=0)
    assert np.allclose(Bd[:, 0], [h * h / 2, h], rtol=1e-14, atol=0)
    Ade, Bde = zoh(A, B, h, delta=True)
    assert np.allclose(Ade, A, rtol=1e-15, atol=1e-15)
    assert np.allclose(Bde[:, 0], [h / 2, 1.0], rtol=1e-14, atol=0)


def test_zoh_shapes_vector_input_and_no_states():
    Ad, Bd = zoh([[-1.0]], [2.0], 0.1)
    assert Ad.shape == (1, 1) and Bd.shape == (1, 1)
    assert Bd[0, 0] == pytest.approx(2.0 * (1.0 - np.exp(-0.1)), rel=1e-14)
    Ad, Bd = zoh(np.zeros((0, 0)), np.zeros((0, 2)), 0.1, delta=True)
    assert Ad.shape == (0, 0) and Bd.shape == (0, 2)


def test_ss_matrices_and_plain_ss():
    G = ct.ss([[-1.0]], [[1.0]], [[2.0]], [[0.5]], inputs=["a"], outputs=["b"])
    A, B, C, D = ss_matrices(ct.tf([1.0], [1.0, 1.0]))
    assert A.shape == (1, 1) and D.shape == (1, 1)
    P = plain_ss(G)
    assert P.input_labels == ["u[0]"] and P.output_labels == ["y[0]"]
    for X, Y in zip(ss_matrices(P), ss_matrices(G), strict=True):
        assert np.array_equal(X, Y)
    Pd = plain_ss(ct.ss(0.5, 1.0, 1.0, 0.0, 0.01))
    assert Pd.dt == 0.01
    with pytest.raises(InputError, match="NaN"):
        ss_matrices(ct.ss([[np.nan]], [[1.0]], [[1.0]], [[0.0]]))
    with pytest.raises(InputError, match="StateSpace"):
        ss_matrices(np.eye(2))
    # zero states: the shapes stay consistent
    A, B, C, D = ss_matrices(ct.ss([], [], [], [[2.0, 1.0]]))
    assert A.shape == (0, 0) and B.shape == (0, 2) and C.shape == (1, 0) and D.shape == (1, 2)
