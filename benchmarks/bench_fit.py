"""Identification solver: speed against scipy.optimize.least_squares, MIMO time, conditioning.

The cases are the three-mass plant (SISO, nx = 6, 1000 lines) at the three benchmark
bandwidths and the reticle stage's 3x3 and 6x6 blocks; the rows are in the Notes of
:func:`run`.
"""

from __future__ import annotations

import time

import control
import numpy as np
import scipy.optimize

from rcrid.controllers import experimental_controller
from rcrid.fit import FitOptions, _Design, _stack, fit, model_factors
from rcrid.frf import FRF, benchmark_grid, freqresp
from rcrid.modelset import identify, prepare_problem
from rcrid.plants import reticle_stage, three_mass
from rcrid.rmfd import PolyBasis, RMFDStructure, from_frequency_response, to_statespace
from rcrid.weights import loop_shaping_weights


def _best(fn, repeat=3):
    best, out = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def _scipy_setup(prob, st):
    """Residual, Jacobian and gamma of the baseline: the same RMFD parametrization in a fixed
    orthonormal basis (uniform weights) and the same coprime-factor criterion."""
    n = prob.f_hz.size
    basis = PolyBasis.arnoldi(prob.s, np.ones(n), st.max_degree, rigid=st.rigid_body)
    des = _Design(st, basis.evaluate(prob.s))
    sw = np.full(n, 1 / np.sqrt(n))

    def resid(th):
        F, _, _ = model_factors(prob, st, basis, th, design=des)
        return _stack((prob.QnH @ (prob.Fo - F)) * sw[:, None, None])

    def jac(th):
        F, _, Minv = model_factors(prob, st, basis, th, design=des)
        IFE = prob.QnH - (prob.QnH @ F) @ prob.E
        Z = des.sandwich(IFE * (prob.wd * sw[:, None])[:, None, :], Minv)  # (p, N, a, c)
        return _stack(-np.moveaxis(Z, 0, -1))

    def gamma_of(th):
        F, _, _ = model_factors(prob, st, basis, th, design=des)
        return float(np.linalg.norm(prob.Fo - F, 2, axis=(1, 2)).max())

    return basis, resid, jac, gamma_of


def _siso_rows():
    f = benchmark_grid()
    P = three_mass()
    frf = FRF.from_system(P, f)
    st = RMFDStructure((6,), 1, reldeg2=True, rigid_body=True)
    rows = []
    t_main = None
    for fbw in (3.5, 0.45, 345.0):
        prob, _, _ = prepare_problem(frf, experimental_controller(fbw, P),
                                     loop_shaping_weights(fbw, P))
        t_ours, res = _best(lambda prob=prob: fit(prob, st), repeat=5)
        basis, resid, jac, gamma_of = _scipy_setup(prob, st)
        th0 = np.zeros(st.n_params)
        t_sp, sp = _best(lambda resid=resid, th0=th0: scipy.optimize.least_squares(
            resid, th0, method="trf", x_scale="jac"))
        g_sp = gamma_of(sp.x)
        rows.append({
            "name": f"SISO nx=6 fit, 1000 lines, fBW {fbw:g} Hz (scipy: {sp.nfev} f-evals, "
                    f"{sp.njev} Jacobians)",
            "value": t_ours, "unit": "s", "baseline_name": "scipy least_squares trf 2-point",
            "baseline": t_sp, "ratio": t_ours / t_sp, "target": "< 0.5 s and ratio <= 0.1"})
        rows.append({
            "name": f"SISO nx=6 gamma, fBW {fbw:g} Hz (ours)", "value": res.gamma, "unit": "-",
            "baseline_name": "gamma of scipy 2-point", "baseline": g_sp,
            "ratio": res.gamma / max(g_sp, 1e-300), "target": "ratio <= 1 (gamma no worse)"})
        if fbw != 3.5:
            continue
        t_main = t_ours
        # stronger baselines, for honesty: the analytic Jacobian, and our first SK estimate
        # (expressed in the baseline's basis) as the start with tight tolerances
        t_spj, spj = _best(lambda resid=resid, jac=jac, th0=th0: scipy.optimize.least_squares(
            resid, th0, jac=jac, method="trf", x_scale="jac"))
        r1 = fit(prob, st, FitOptions(max_lawson=1, max_sk=1, max_gn=0))
        G1 = freqresp(to_statespace(st, r1.basis, r1.theta), f)
        th_sk, _ = from_frequency_response(st, basis, prob.s, G1)
        t_sk, spk = _best(lambda resid=resid, th_sk=th_sk: scipy.optimize.least_squares(
            resid, th_sk, method="trf", x_scale="jac", ftol=1e-15, xtol=1e-15, gtol=1e-15))
        rows.append({
            "name": f"SISO nx=6 vs analytic-Jacobian baseline (its gamma {gamma_of(spj.x):.1e})",
            "value": t_main, "unit": "s", "baseline_name": "scipy trf analytic jac",
            "baseline": t_spj, "ratio": t_main / t_spj, "target": "informational"})
        rows.append({
            "name": f"SISO nx=6 vs baseline from our SK start (its gamma {gamma_of(spk.x):.1e})",
            "value": t_main, "unit": "s", "baseline_name": "scipy trf 2-point, tol 1e-15",
            "baseline": t_sk, "ratio": t_main / t_sk, "target": "informational"})
    return rows, t_main


def _reticle_row(t_siso):
    f = benchmark_grid()
    D = reticle_stage().decoupled()
    P = D[[2, 3, 4], [2, 3, 4]]
    frf = FRF.from_system(P, f)
    fb = [40.0, 40.0, 40.0]
    C = experimental_controller(fb, frf)
    w = loop_shaping_weights(fb, frf)
    t, ms = _best(lambda: identify(frf, C, w, 12, indices="generic", rigid_body=True), repeat=1)
    rows = [{"name": f"3x3 reticle z/Rx/Ry nx=12 identify (gamma {ms.gamma:.1e})", "value": t,
             "unit": "s", "baseline_name": "SISO nx=6 fit", "baseline": t_siso,
             "ratio": t / t_siso, "target": "< 10 s"}]
    # the full decoupled 6x6 at its rigid-body order (12 poles at 0; the flexible modes are
    # left to gamma: at nx = 22 the generic and specific indices are inadmissible for it)
    frf6 = FRF.from_system(D, f)
    C6 = experimental_controller([40.0] * 6, frf6)
    w6 = loop_shaping_weights([40.0] * 6, frf6)
    t6, ms6 = _best(lambda: identify(frf6, C6, w6, 12, indices="generic", rigid_body=True),
                    repeat=1)
    rows.append({"name": f"6x6 reticle nx=12 identify (gamma {ms6.gamma:.2f})", "value": t6,
                 "unit": "s", "baseline_name": "3x3 block nx=12", "baseline": t,
                 "ratio": t6 / t, "target": "< 10 s (the 3x3 target)"})
    # the full 6x6 at its true order with its Kronecker indices (2, 2, 4, 4, 4, 6); CPU time
    # of this process as well, since the wall time depends on the load of the machine
    c0 = time.process_time()
    t22, ms22 = _best(lambda: identify(frf6, C6, w6, 22, indices="kronecker", admissible_for=D),
                      repeat=1)
    c22 = time.process_time() - c0
    fit22 = ms22.fit
    tag = (f"indices {ms22.struct.mu}, gamma {ms22.gamma:.1e}, max cond {fit22.max_cond:.1e}, "
           f"min rank {fit22.min_rank}/{ms22.struct.n_params}")
    rows.append({"name": f"6x6 reticle nx=22 identify, wall ({tag})", "value": t22,
                 "unit": "s", "baseline_name": "3x3 block nx=12", "baseline": t,
                 "ratio": t22 / t, "target": "< 60 s and gamma <= 1e-6"})
    rows.append({"name": "6x6 reticle nx=22 identify, CPU time of the process", "value": c22,
                 "unit": "s", "baseline_name": "wall time of the same run", "baseline": t22,
                 "ratio": c22 / t22, "target": "< 60 s"})
    return rows


def _cond_row():
    f = benchmark_grid()  # 0.01 .. 1000 Hz, 5 decades
    wn = 2 * np.pi * np.array([0.05, 0.5, 5.0, 50.0, 500.0])
    num, den = [1.0], [1.0, 0.0, 0.0]
    for w in wn:
        z = 0.02
        den = np.polymul(den, [1 / w**2, 2 * z / w, 1.0])
        wz = w * 0.75
        num = np.polymul(num, [1 / wz**2, 2 * z / wz, 1.0])
    P = control.ss(control.tf(num, den))
    frf = FRF.from_system(P, f)
    C = experimental_controller(1.0, frf)
    w = loop_shaping_weights(1.0, frf)
    prob, _, _ = prepare_problem(frf, C, w)
    st = RMFDStructure((12,), 1, reldeg2=True, rigid_body=True)
    res = fit(prob, st, FitOptions(max_lawson=3))
    last_j = max(h["lawson"] for h in res.history)
    hist = [h for h in res.history if h["lawson"] == last_j]
    sk = [h["cond"] for h in hist if h["stage"] == "sk"]
    cond = float(max([sk[-1]] + [h["cond"] for h in hist if h["stage"] == "gn"]))
    cond_all = float(max(h["cond"] for h in res.history if h["stage"] in ("sk", "gn")))
    # same SK matrix at the final iterate in scaled monomials (scale = geometric mean of the grid)
    _, _, Minv = model_factors(prob, st, res.basis, res.theta)
    mono = PolyBasis.monomial(st.max_degree, float(np.sqrt(prob.s.imag.min() * prob.s.imag.max())))
    des = _Design(st, mono.evaluate(prob.s))
    sw = np.sqrt(res.weights)
    J = _stack(np.moveaxis(des.sandwich(prob.QGW * sw[:, None, None], Minv), 0, -1))
    cn = np.linalg.norm(J, axis=0)
    sv = np.linalg.svd(J / cn, compute_uv=False)
    cmono = float(sv[0] / sv[-1])
    return [{"name": f"LS condition number nx=12, 5 decades (gamma {res.gamma:.1e})",
             "value": cond, "unit": "-", "baseline_name": "scaled monomials, same matrix",
             "baseline": cmono, "ratio": cond / cmono, "target": "<= 1e8"},
            {"name": "LS condition number nx=12, every SK and GN step", "value": cond_all,
             "unit": "-", "baseline_name": "final-iterate value", "baseline": cond,
             "ratio": cond_all / cond, "target": "<= 1e8"}]


def run() -> list[dict]:
    """Rows of the identification-solver benchmark.

    Notes
    -----
    1. SISO three-mass, nx = 6 on the 1000-line benchmark grid, fBW = 3.5 Hz, then 0.45 and
       345 Hz: full Lawson-SK-GN fit vs ``scipy.optimize.least_squares`` (trf, 2-point
       Jacobian) on the same RMFD parametrization (Popov form, rigid body, relative degree 2,
       orthonormal basis) and the same criterion (coprime-factor error, uniform weights),
       started at theta = 0; best of 5 (ours) and of 3 (scipy) runs. The baseline's work
       (function evaluations, Jacobians) is in the row name: it depends on its trajectory,
       which rounding-level changes of the basis can alter.
    2. gamma of our fit vs gamma of the baseline, per case.
    3. At 3.5 Hz, two stronger baselines (informational): scipy with the analytic Jacobian,
       and scipy started from our first SK estimate with tolerances 1e-15.
    4. Reticle z/Rx/Ry 3x3 block, nx = 12, 1000 lines: time of :func:`rcrid.modelset.identify`;
       the full decoupled 6x6 at nx = 12 (its rigid-body order) on the same grid, and at its
       true order nx = 22 with its Kronecker indices (wall and CPU time, gamma, the largest
       condition number and the smallest rank of the least-squares matrices).
    5. Condition number of the solver's least-squares matrix, nx = 12 over 5 decades
       (synthetic 12th-order plant, modes 0.05..500 Hz), max over the final SK step and all GN
       steps, against the same matrix in scaled monomials; and the max over every step,
       including the first one from the default start weighting.
    """
    rows, t_siso = _siso_rows()
    rows += _reticle_row(t_siso)
    rows += _cond_row()
    return rows


if __name__ == "__main__":
    for r in run():
        print(f"{r['name']:60s} {r['value']:.4g} {r['unit']}  baseline {r['baseline']:.4g} "
              f"ratio {r['ratio']:.3g}  target {r['target']}")
