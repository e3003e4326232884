"""D-scale fit and DK-iteration on the three-mass cases (exact-model model sets)."""

from __future__ import annotations

import control
import numpy as np
import pytest
from _synthesis_cases import CASES, dk_identified, identified_case

from rcrid.closedloop import check_closed_loop_stable
from rcrid.dk import dk_iteration, fit_dscale, nominal_stable
from rcrid.errors import SynthesisError
from rcrid.evaluate import worst_case


@pytest.mark.parametrize("order", [1, 2, 3, 4])
def test_fit_recovers_stable_minimum_phase_scale(order):
    rng = np.random.default_rng(order)
    w = np.geomspace(1, 1e4, 600)
    z = -np.exp(rng.uniform(np.log(3), np.log(3e3), order))
    p = -np.exp(rng.uniform(np.log(3), np.log(3e3), order))
    Dt = control.zpk(z, p, 2.0)
    d = np.abs(np.asarray(Dt(1j * w))).ravel()
    fit = fit_dscale(w, d, order_max=4, fit_tol=1e-6)
    assert fit.order <= 4
    assert fit.rms_log10 < 1e-4
    Dss = fit.D
    assert np.all(np.linalg.eigvals(Dss.A).real < 0)
    zeros = control.zeros(Dss)
    assert np.all(np.real(zeros) < 0)
    got = np.abs(np.asarray(Dss(1j * w))).ravel()
    np.testing.assert_allclose(np.log10(got), np.log10(d), atol=1e-3)


def test_fit_of_lightly_damped_shape_reports_error():
    w = np.geomspace(1, 1e3, 800)
    Dt = control.tf([1, 0.4, 400], [1, 8, 400])  # notch-like, zeta_z = 0.01
    d = np.abs(np.asarray(Dt(1j * w))).ravel()
    fit = fit_dscale(w, d, order_max=2, fit_tol=1e-4)
    assert fit.order == 2
    assert fit.rms_log10 < 1e-3
    low = fit_dscale(w, d, order_max=0)
    assert low.order == 0 and low.rms_log10 > 10 * fit.rms_log10  # error is reported


@pytest.mark.parametrize("bad", [0.0, -1.0, np.nan, np.inf])
def test_fit_rejects_data_that_no_stable_minimum_phase_scale_fits(bad):
    w = np.geomspace(1, 100, 50)
    d = np.ones(50)
    d[20] = bad
    with pytest.raises(SynthesisError, match="stable minimum-phase"):
        fit_dscale(w, d)


@pytest.mark.parametrize("fbw", CASES)
def test_dk_three_mass(fbw):
    """Done criteria on the identified model sets at their selected orders."""
    c = identified_case(fbw)
    res = dk_identified(fbw)
    gp, W = c["gp"], c["W"]
    # the best iterate is kept (non-monotone iteration)
    mus = [h.mu for h in res.history[1:]]
    assert res.mu == min(mus)
    assert res.history[res.best_iteration].mu == res.mu
    # robust controller is internally stable with Po (and with the nominal model set)
    C_rp = W.unshape_controller(res.Cs)
    poles = check_closed_loop_stable(c["Po"], C_rp)
    assert np.all(poles.real < 0)
    assert nominal_stable(gp, res.Cs)
    # J_WC(C_RP) < J_WC(C_exp) on the refined grid
    pk_rp = worst_case(gp, res.Cs, c["f"])
    pk_exp = worst_case(gp, c["Cs"], c["f"])
    assert pk_rp.converged and pk_exp.converged
    assert pk_rp.jwc < pk_exp.jwc
    # upper and lower bounds agree at the peak
    assert pk_rp.rel_gap <= 1e-4
    assert pk_exp.rel_gap <= 1e-4
    # per-iteration log is complete
    for h in res.history[1:]:
        assert np.isfinite(h.gamma_k) and np.isfinite(h.fit_rms_log10) and h.k_order > 0


def _sub(P, idx):
    A, B, C, D = (np.asarray(x) for x in (P.A, P.B, P.C, P.D))
    return control.minreal(control.ss(A, B[:, idx], C[idx], D[np.ix_(idx, idx)]), verbose=False)


@pytest.mark.parametrize("which", ["two_mass_2x2", "reticle_3x3"])
def test_dk_mimo(which):
    from rcrid.controllers import experimental_controller
    from rcrid.frf import benchmark_grid
    from rcrid.genplant import exact_model_set
    from rcrid.plants import reticle_stage, two_mass
    from rcrid.weights import loop_shaping_weights

    if which == "two_mass_2x2":
        Po, fbw = two_mass("general"), np.array([5.0, 5.0])
    else:  # decoupled reticle stage, axes z, Rx, Ry
        Po, fbw = _sub(reticle_stage().decoupled(), [2, 3, 4]), np.full(3, 40.0)
    n = Po.noutputs
    C = experimental_controller(fbw, Po)
    W = loop_shaping_weights(fbw, Po)
    ms = exact_model_set(Po, Po, C, W)
    assert ms.gamma < 1e-8  # exact nominal model: Po is the nominal member
    gp = ms.genplant(0.2)  # a non-trivial set around it
    assert (gp.nq, gp.np_, gp.nz) == (n, n, 2 * n)
    f = benchmark_grid()
    res = dk_iteration(gp, ms.Cs_exp, 2 * np.pi * f, max_iter=1, show_progress=False)
    pk_rp = worst_case(gp, res.Cs, f)
    pk_exp = worst_case(gp, ms.Cs_exp, f)
    assert pk_rp.jwc < pk_exp.jwc
    assert pk_rp.rel_gap <= 1e-4 and pk_exp.rel_gap <= 1e-4
    check_closed_loop_stable(Po, W.unshape_controller(res.Cs))


def test_dk_keeps_best_iterate_when_a_later_step_fails(monkeypatch):
    import rcrid.dk as dkm

    c = identified_case(3.5)
    real = dkm.hinfsyn
    calls = {"n": 0}

    def flaky(*a, **k):
        calls["n"] += 1
        if calls["n"] == 2:
            raise SynthesisError("injected Riccati failure")
        return real(*a, **k)

    monkeypatch.setattr(dkm, "hinfsyn", flaky)
    res = dk_iteration(c["gp"], c["Cs"], 2 * np.pi * c["f"], show_progress=False)
    assert res.best_iteration == 1 and len(res.history) == 2
    assert "injected" in res.stop_reason
    assert res.mu < res.history[0].mu


def test_dk_rejects_a_destabilizing_initial_controller():
    c = identified_case(3.5)
    bad = control.ss(c["Cs"]) * (-1.0)
    with pytest.raises(SynthesisError, match="does not stabilize"):
        dk_iteration(c["gp"], bad, 2 * np.pi * c["f"], show_progress=False)
