"""H-infinity K-step: optimum against python-control, back-off, failure diagnostics."""

from __future__ import annotations

import control
import numpy as np
import pytest
from _synthesis_cases import case

from rcrid.closedloop import hinf_norm
from rcrid.dk import scale_plant
from rcrid.errors import SynthesisError
from rcrid.genplant import lft_lower_ss
from rcrid.hinf import check_hinf_assumptions, gamma_lower_bound, hinf_at_gamma, hinfsyn


@pytest.fixture(scope="module")
def plant():
    c = case(3.5)
    gp = c["gp"]
    return scale_plant(gp, None, 8.0), gp


def test_gamma_opt_matches_python_control_and_backoff(plant):
    P, gp = plant
    res = hinfsyn(P, gp.nmeas, gp.ncon, backoff=1.02)
    assert res.gamma_lower <= res.gamma_opt * (1 + 1e-12)
    # gamma_opt is the optimum to the bisection tolerance (5e-3): slightly below it no
    # admissible controller exists, at it one does (python-control's hinfsyn, which iterates
    # from 1e100, agrees to 1e-3 on this plant; compared in benchmarks/bench_synthesis.py)
    with pytest.raises(SynthesisError):
        hinf_at_gamma(P, gp.nmeas, gp.ncon, res.gamma_opt / 1.006)
    hinf_at_gamma(P, gp.nmeas, gp.ncon, res.gamma_opt)
    np.testing.assert_allclose(res.gamma, res.backoff * res.gamma_opt, rtol=1e-12)
    assert res.backoff >= 1.02
    # the designed controller achieves at most its gamma and stabilizes the plant
    cl = lft_lower_ss(P, res.K, gp.nmeas, gp.ncon)
    assert np.max(np.linalg.eigvals(cl.A).real) < 0
    nrm = hinf_norm(cl)[0]
    assert nrm <= res.gamma * (1 + 1e-6)
    np.testing.assert_allclose(nrm, res.norm, rtol=1e-9)
    assert res.fastest_pole < 1e3 * np.max(np.abs(np.linalg.eigvals(P.A)))
    assert np.all(res.rcond[2:] > 1e-12)


def test_gamma_upper_bracket_from_stabilizing_controller(plant):
    P, gp = plant
    Cs = case(3.5)["ms"].Cs_exp
    gup = hinf_norm(lft_lower_ss(P, Cs, gp.nmeas, gp.ncon))[0]
    res = hinfsyn(P, gp.nmeas, gp.ncon, gamma_upper=gup)
    assert res.gamma_opt <= gup
    assert gamma_lower_bound(P, gp.nmeas, gp.ncon) <= res.gamma_opt


def test_fixed_gamma_below_optimum_reports_riccati_failure(plant):
    P, gp = plant
    res = hinfsyn(P, gp.nmeas, gp.ncon)
    with pytest.raises(SynthesisError, match=r"SB10AD info=\d+: .*(Riccati|gamma)|not stable"):
        hinf_at_gamma(P, gp.nmeas, gp.ncon, 0.5 * res.gamma_opt)
    K, rcond = hinf_at_gamma(P, gp.nmeas, gp.ncon, 1.1 * res.gamma_opt)
    assert K.nstates == P.nstates and rcond.shape == (4,)


def test_assumption_violations_are_diagnosed(plant):
    P, gp = plant
    # no direct feedthrough from the control input to the errors: D12 = 0 is rank deficient
    A, B, C, D = P.A, P.B, P.C, np.asarray(P.D).copy()
    D[:-gp.nmeas, -gp.ncon:] = 0
    bad = control.ss(A, B, C, D)
    with pytest.raises(SynthesisError, match="D12"):
        hinfsyn(bad, gp.nmeas, gp.ncon)
    # no noise on the measurement: D21 loses full row rank
    D2 = np.asarray(P.D).copy()
    D2[-gp.nmeas:, :-gp.ncon] = 0
    B2 = np.asarray(P.B)
    with pytest.raises(SynthesisError, match="D21"):
        check_hinf_assumptions(control.ss(A, B2, P.C, D2), gp.nmeas, gp.ncon)


def test_imaginary_axis_zero_is_diagnosed():
    # integrator that no disturbance excites: [A - jwI, B1; C2, D21] loses rank at w = 0
    A = np.array([[0.0]])
    B = np.array([[0.0, 1.0]])  # [B1 | B2]
    C = np.array([[1.0], [0.0], [1.0]])  # [C1; C2]
    D = np.array([[0.0, 0.0], [0.0, 1.0], [1.0, 0.0]])
    P = control.ss(A, B, C, D)
    with pytest.raises(SynthesisError, match="imaginary axis"):
        hinfsyn(P, 1, 1)
