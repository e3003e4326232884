"""Certified norms and worst cases: every J reported as a norm or a worst case holds at every
frequency of its set, checked against independent dense-grid computations."""

from __future__ import annotations

import control
import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from rcrid.closedloop import band_sup, four_block_ss, hinf_norm, unit_crossings
from rcrid.frf import ss_freqresp
from rcrid.skewmu import certify_mu, skewed_mu


def _sigma(sys, w):
    A, B, C, D = (np.asarray(x, float) for x in (sys.A, sys.B, sys.C, sys.D))
    return np.linalg.norm(ss_freqresp(A, B, C, D, 1j * np.atleast_1d(w)), 2, axis=(1, 2))


def _dense_refined_norm(sys, w_lo=1e-4, w_hi=1e6, n=40000):
    """sup_w sigma_max(sys(jw)): dense log grid, then bounded Brent on the best 5 maxima."""
    w = np.geomspace(w_lo, w_hi, n)
    s = _sigma(sys, w)
    k = np.flatnonzero(np.r_[True, s[1:] >= s[:-1]] & np.r_[s[:-1] >= s[1:], True])
    best = float(s.max())
    for j in k[np.argsort(s[k])[::-1][:5]]:
        lo, hi = np.log(w[max(j - 1, 0)]), np.log(w[min(j + 1, n - 1)])
        r = minimize_scalar(lambda x: -_sigma(sys, np.exp(x))[0], bounds=(lo, hi),
                            method="bounded", options={"xatol": 1e-12})
        best = max(best, -float(r.fun))
    return best


@pytest.mark.parametrize("seed", range(6))
def test_unit_crossings_contain_every_sign_change_of_a_dense_grid(seed):
    rng = np.random.default_rng(seed)
    n, m, p = 6, 2, 3
    A = rng.standard_normal((n, n))
    A -= (np.max(np.linalg.eigvals(A).real) + 0.05 + rng.random()) * np.eye(n)
    B, C = rng.standard_normal((n, m)), rng.standard_normal((p, n))
    D = 0.2 * rng.standard_normal((p, m))
    G = control.ss(A, B, C, D)
    peak = hinf_norm(G)[0]
    # scale so that sigma_max crosses 1 somewhere
    g = 1.0 / (0.6 * peak)
    Cg, Dg = C * g, D * g
    assert np.linalg.norm(Dg, 2) < 1
    cand = unit_crossings(A, B, Cg, Dg)
    w = np.geomspace(1e-3, 1e3, 200001)
    s = np.linalg.norm(ss_freqresp(A, B, Cg, Dg, 1j * w), 2, axis=(1, 2)) - 1
    flips = np.flatnonzero(np.sign(s[1:]) != np.sign(s[:-1]))
    assert flips.size >= 1
    for k in flips:  # a candidate lies in (or at the ends of) every bracket of a sign change
        assert np.any((cand >= w[k] * (1 - 1e-9)) & (cand <= w[k + 1] * (1 + 1e-9))), w[k]


def _resonant_M(zeta=1e-3, wn=10.0, gamma=0.3):
    """2x2 M with M11 = 0: mu_s(M(jw)) = |T(jw)| + gamma (T a sharp resonance)."""
    T = control.ss(control.tf([wn**2], [1, 2 * zeta * wn, wn**2]))
    A, B, C, D = (np.asarray(x, float) for x in (T.A, T.B, T.C, T.D))
    n = A.shape[0]
    # inputs [p; w], outputs [q; z]: q = gamma w, z = p + T w
    Bm = np.hstack([np.zeros((n, 1)), B])
    Cm = np.vstack([np.zeros((1, n)), C])
    Dm = np.array([[0.0, gamma], [1.0, D[0, 0]]])
    return A, Bm, Cm, Dm, 1.0 / (2 * zeta * np.sqrt(1 - zeta**2)) + gamma


def test_certificate_finds_a_peak_that_the_grid_misses():
    A, B, C, D, exact = _resonant_M()
    # a coarse grid whose points straddle the resonance at 10 rad/s
    w = np.geomspace(0.1, 1000, 40)
    assert np.min(np.abs(w - 10.0)) > 0.3
    res = skewed_mu(ss_freqresp(A, B, C, D, 1j * w), 1, 1)
    assert res.upper.max() < 0.2 * exact  # the grid alone misses it by far
    cert = certify_mu(A, B, C, D, 1, 1, w, res)
    assert cert.bound >= exact * (1 - 1e-9)
    assert cert.bound <= exact * (1 + 1e-4)
    assert cert.lower <= exact * (1 + 1e-9) and cert.gap >= 0
    assert abs(cert.w_peak - 10.0) < 0.05
    # on a band that excludes the resonance the bound is the band's own peak
    band = certify_mu(A, B, C, D, 1, 1, w, res, w_lo=100.0, w_hi=1000.0)
    wb = np.geomspace(100, 1000, 5001)
    dense = skewed_mu(ss_freqresp(A, B, C, D, 1j * wb), 1, 1).upper.max()
    assert dense <= band.bound <= dense * (1 + 1e-4)


def test_certified_bound_is_above_a_dense_grid_of_mu():
    """A case with a genuine D-scale trade-off (M11 != 0): the certificate needs several
    fixed scales, and its bound sits above mu on a dense grid and close to its peak."""
    rng = np.random.default_rng(3)
    n = 8
    A = rng.standard_normal((n, n))
    A -= (np.max(np.linalg.eigvals(A).real) + 0.3) * np.eye(n)
    B, C = rng.standard_normal((n, 2)), rng.standard_normal((2, n))
    D = 0.1 * rng.standard_normal((2, 2))
    sc = 0.5 / hinf_norm(control.ss(A, B[:, :1], C[:1], D[:1, :1]))[0]  # robust stability
    C[0] *= sc
    D[0] *= sc
    w = np.geomspace(1e-2, 1e2, 60)
    res = skewed_mu(ss_freqresp(A, B, C, D, 1j * w), 1, 1)
    cert = certify_mu(A, B, C, D, 1, 1, w, res)
    wd = np.geomspace(1e-4, 1e4, 100001)
    dense = skewed_mu(ss_freqresp(A, B, C, D, 1j * wd), 1, 1).upper.max()
    assert dense <= cert.bound * (1 + 1e-9)
    assert cert.bound <= dense * (1 + 1e-3)


@pytest.mark.parametrize("fbw", (0.45, 3.5, 345.0))
def test_exact_norms_agree_with_a_dense_refined_grid(fbw):
    from _synthesis_cases import case

    c = case(fbw)
    W = c["W"]
    for P in (c["Po"], c["Ph"]):
        T = four_block_ss(W.shaped_plant(P), W.shaped_controller(c["C"]))
        exact, _ = hinf_norm(T)
        ref = _dense_refined_norm(T)
        assert ref <= exact * (1 + 1e-9)
        np.testing.assert_allclose(exact, ref, rtol=1e-6)


def test_band_sup_finds_a_resonance_between_lines():
    zeta, wn = 2e-3, 2 * np.pi * 8.5
    T = control.ss(control.tf([wn**2], [1, 2 * zeta * wn, wn**2]))
    f = np.geomspace(0.01, 1000, 200)  # 2.4 % spacing: the 0.4 % wide peak falls between
    lines = _sigma(T, 2 * np.pi * f).max()
    v, fpk = band_sup(lambda ff: _sigma(T, 2 * np.pi * ff), f)
    exact = hinf_norm(T)[0]
    assert lines < 0.5 * exact
    np.testing.assert_allclose(v, exact, rtol=1e-7)
    assert abs(fpk - 8.5) < 0.01


# --------------------------------------------------------------------------------------------
# shipped studies: the reported J are bounds on their frequency sets
# --------------------------------------------------------------------------------------------
DESIGN_STAGES = ("frf", "experimental", "identification", "synthesis")


def _design(study, out):
    """Run the design stages of the pipeline; return (results, payloads)."""
    from rcrid import pipeline
    from rcrid.runfolder import RunFolder
    from rcrid.stages import StageResults

    payloads = StageResults()
    with RunFolder(out, command="test", study=study) as run:
        ctx = pipeline.Context(study, run)
        for st in pipeline.STAGES:
            if st.name not in DESIGN_STAGES:
                continue
            payloads.set(st.name, st.func(ctx, payloads.only(st.needs)))
            pipeline._record(run, st.name, payloads.get(st.name))
        return dict(run.results), payloads


def _assert_bounds(res):
    for who in ("experimental", "robust"):
        c = res[who]
        cert = c["certificate"]
        # Po and P^ are members of the set: their exact norms are below the certified bound
        assert c["J_true"] <= c["J_worst_case"], (who, c["J_true"], c["J_worst_case"])
        assert c["J_nominal"] <= c["J_worst_case"], who
        assert cert["lower"] <= cert["peak"] <= cert["bound"] == c["J_worst_case"]
        assert 0 <= cert["rel_gap"] <= 1e-4
        assert c["J_worst_case_band"] <= c["J_worst_case"]
        assert c["off_band_excess"] == pytest.approx(
            c["J_worst_case"] - c["J_worst_case_band"], abs=1e-12)
    th = res["theorem_checks"]
    assert th["holds_321"] and th["holds_323"]
    assert th["set_321"] == "all frequencies" and "data lines" in th["set_323"]
    fs = res["frequency_sets"]
    assert fs["f_min_hz"] == res["frf"]["f_min_hz"] and fs["n_lines"] == res["frf"]["n_points"]
    for o in res["orders"]:
        if o["gamma"] is not None:
            assert o["bounds_hold"] is True
            assert o["J_nominal"] <= o["J_worst_case"]


def test_three_mass_345hz_true_plant_is_inside_the_certified_worst_case(tmp_path):
    """The 345 Hz study at its shipped size: the loop (Po, C_exp) has a pole at 8.50 Hz with
    damping 0.014 between two of the 1000 lines. With gamma from the lines only, Po left the
    model set there and J(Po, C_RP) = 3.5441 exceeded J_WC = 3.5435."""
    from rcrid.study import load_study, shipped_studies

    study = load_study(shipped_studies()["three_mass_345hz"])
    res, p = _design(study, tmp_path / "run")
    _assert_bounds(res)
    sel = next(o for o in res["orders"] if o["nx"] == res["selected_order"])
    assert sel["gamma_set"] == "band"
    assert sel["gamma"] > sel["gamma_lines"] * 1.02  # the peak between the lines
    assert abs(sel["f_gamma_hz"] - 8.50) < 0.05
    ms = p.identification.selected
    np.testing.assert_allclose(ms.gamma_lines, ms.sigma.max())


SHIPPED_REDUCED = {
    "three_mass_0p45hz": {"frf.n_points": 400, "synthesis.dk_max_iter": 3},
    "three_mass_3p5hz": {"frf.n_points": 400, "synthesis.dk_max_iter": 3},
    "two_mass": {"frf.n_points": 300, "synthesis.dk_max_iter": 2, "synthesis.d_order": 2},
}


@pytest.mark.parametrize("name", sorted(SHIPPED_REDUCED))
def test_shipped_studies_report_certified_bounds(name, tmp_path):
    from rcrid.study import load_study, shipped_studies

    study = load_study(shipped_studies()[name]).replace(SHIPPED_REDUCED[name])
    res, _ = _design(study, tmp_path / "run")
    _assert_bounds(res)


def test_experimental_three_mass_bounds_are_consistent(tmp_path):
    """The three-mass study identified from the closed-loop experiment (f_min_hz = 0.1,
    300 lines, 1 nm sensor noise): gamma and (3.23) hold on the data lines, (3.21) at every
    frequency; the worst case over all frequencies lies below the band (the rigid-body
    gain of the models sets the limit towards DC), and that excess is reported."""
    from rcrid.study import loads_study, shipped_studies

    text = shipped_studies()["three_mass_3p5hz"].read_text()
    text = (text.replace('source = "model"', 'source = "experiment"')
            .replace("f_min_hz = 0.01", "f_min_hz = 0.1")
            .replace("n_points = 1000", "n_points = 300"))
    text += "\n[frf.experiment]\nnoise_std = 1e-9\n"
    study = loads_study(text)
    assert study.frf.source == "experiment" and study.frf.experiment.noise_std == 1e-9
    res, _ = _design(study, tmp_path / "run")
    _assert_bounds(res)
    fs = res["frequency_sets"]
    assert "data lines" in fs["gamma"] and fs["f_min_hz"] >= 0.1 * (1 - 1e-9)
    for o in res["orders"]:
        if o["gamma"] is None:
            continue
        assert o["gamma_set"] == "data lines"
        assert o["J_worst_case_lines"] <= o["J_wc_bound"] * (1 + 1e-9)
        assert o["J_worst_case_peak"] <= o["J_nominal_bound"] * (1 + 1e-9)
        assert o["J_worst_case_band"] <= o["J_worst_case"]


def test_a_failed_theorem_check_stops_the_run(tmp_path, monkeypatch):
    """With consistent frequency sets a violated (3.21)/(3.23) is a defect: the stage raises
    instead of recording ``bounds_hold: false``."""
    import rcrid.evaluate
    from rcrid.errors import RcridError
    from rcrid.study import loads_study

    study = loads_study('[study]\nname = "thm"\n[plant]\nkind = "three_mass"\n[frf]\n'
                        'n_points = 300\n[design]\nfbw_hz = 3.5\norders = [2, 4]\n')
    real = rcrid.evaluate.lines_peak
    monkeypatch.setattr(rcrid.evaluate, "lines_peak", lambda pk, f: 1.5 * real(pk, f))
    with pytest.raises(RcridError, match=r"theorem check failed at nx = \d.*3\.23, data lines"):
        _design(study, tmp_path / "run")
