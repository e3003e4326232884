"""Synthesis benchmarks: skewed-mu speed, H-infinity K-step, DK-iteration, comparison with dkpy.

Case: three-mass plant, fBW = 3.5 Hz, model set from the known nominal model
(``tests/_synthesis_cases.py``), experimental controller C_exp; the rows are in the Notes of
:func:`run`. dkpy is optional (``pip install dkpy``, not a dependency of rcrid); without it
the dkpy rows have ``nan`` baselines and a note in the target column.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import control
import numpy as np

from rcrid.dk import dk_iteration, scale_plant
from rcrid.evaluate import worst_case
from rcrid.frf import benchmark_grid, freqresp
from rcrid.genplant import GenPlant, lft_lower_ss
from rcrid.hinf import hinfsyn
from rcrid.skewmu import scaled_norm_min_d, skewed_mu

_TESTS = Path(__file__).resolve().parent.parent / "tests"


def _case():
    if str(_TESTS) not in sys.path:
        sys.path.insert(0, str(_TESTS))
    from _synthesis_cases import case

    return case(3.5)


def _best(fn, reps):
    best = np.inf
    out = None
    for _ in range(reps):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def _row(name, value, unit, baseline_name, baseline, ratio, target):
    return {"name": name, "value": float(value), "unit": unit, "baseline_name": baseline_name,
            "baseline": float(baseline), "ratio": float(ratio), "target": target}


def _std_mu_peak(gp, K, f):
    w = 2 * np.pi * f
    M = gp.m_frf(w, freqresp(K, f))
    s, _ = scaled_norm_min_d(M, gp.nq, gp.np_, 1.0)
    return float(np.max(s))


def run() -> list[dict]:
    """Rows of the synthesis benchmark.

    Notes
    -----
    The model set is built from the known nominal model (rigid body + first flexible mode,
    gamma = exact size of Delta_o on the benchmark grid).

    * skewed-mu over the 1000-point benchmark grid (SISO, M precomputed) vs the 0.2 s target;
    * mu for two full complex blocks (standard mu, the D-scale bound is exact) per frequency:
      rcrid's golden-section on log d vs dkpy's LMI bisection (``SsvLmiBisection``, cvxpy,
      single process), with the largest relative difference of the two values;
    * H-infinity K-step: rcrid.hinf.hinfsyn (finite gamma bracket, back-off 1.02) vs
      ``control.hinfsyn`` (gamma iteration from 1e100, design at the estimated optimum): time
      and fastest controller pole;
    * full DK-iteration on the three-mass case vs the 60 s target;
    * DK on one common generalized plant ``diag(I, I/beta0, I) G`` (beta0 = 4): rcrid's DK (in
      skewed-mu mode, the thesis' algorithm, and in standard-mu mode) vs dkpy's
      ``DkIterFixedOrder`` (SLICOT hinfsyn, LMI mu, SLICOT D-fit of order 2, 3 iterations, 40
      frequencies because its LMI mu costs ~0.2 s per frequency). Both final controllers are
      scored on the benchmark grid with the metric each DK minimizes: the standard-mu peak
      (rcrid standard-mode vs dkpy) and the skewed-mu peak (= J_WC / beta0, rcrid skewed-mode
      vs dkpy);
    * thesis-table figures for the three three-mass cases on identified model sets at the
      orders selected by (7.3)-(7.4): J_WC(P_RCR, C_RP) (reduced controller) against
      J_WC(P_RCR, C_exp), with the full/reduced controller orders, bandwidth and J(Po, C_RP).
    """
    rows = []
    c = _case()
    gp, Cs = c["gp"], c["ms"].Cs_exp
    f = benchmark_grid()
    w = 2 * np.pi * f
    M = gp.m_frf(w, freqresp(Cs, f))
    skewed_mu(M[:10], 1, 1)
    t_mu, res = _best(lambda: skewed_mu(M, 1, 1), 7)
    rows.append(_row("skewed-mu SISO, 1000 freq (upper+lower)", t_mu, "s", "target", 0.2,
                     t_mu / 0.2, "< 0.2 s (ratio < 1)"))
    rows.append(_row("skewed-mu max rel. gap upper/lower, 1000 freq",
                     float(np.max(res.gap / res.upper)), "-", "tolerance", 1e-6,
                     float(np.max(res.gap / res.upper)) / 1e-6, "<= 1e-6"))

    try:
        import dkpy
    except ImportError:
        dkpy = None
    note = "" if dkpy is not None else " [dkpy not installed: pip install dkpy]"

    # standard mu per frequency, same matrices
    beta0 = 4.0
    Mk = M.copy()
    Mk[:, gp.nq:, :] /= beta0
    idx = np.linspace(0, f.size - 1, 20).astype(int)
    t_ours, (s_ours, _) = _best(lambda: scaled_norm_min_d(Mk, 1, 1, 1.0), 5)
    t_ours_pf = t_ours / f.size
    if dkpy is not None:
        blk = [dkpy.ComplexFullBlock(1, 1), dkpy.ComplexFullBlock(2, 2)]
        t0 = time.perf_counter()
        mu_d, *_ = dkpy.SsvLmiBisection(n_jobs=None).compute_ssv(
            np.transpose(Mk[idx], (1, 2, 0)), blk)
        t_d_pf = (time.perf_counter() - t0) / idx.size
        diff = float(np.max(np.abs(mu_d - s_ours[idx]) / s_ours[idx]))
    else:
        t_d_pf, diff = np.nan, np.nan
    rows.append(_row("mu (2 full blocks) per frequency", t_ours_pf * 1e3, "ms",
                     "dkpy SsvLmiBisection" + note, t_d_pf * 1e3, t_d_pf / t_ours_pf,
                     "speed-up >= 100x"))
    rows.append(_row("mu value: max rel. diff rcrid vs dkpy (20 freq)", diff, "-",
                     "dkpy bisection rtol", 1e-4, diff / 1e-4, "<= dkpy's tolerance"))

    # H-infinity K-step
    Gk = scale_plant(gp, None, 8.0)
    t_h, hres = _best(lambda: hinfsyn(Gk, gp.nmeas, gp.ncon), 3)
    t0 = time.perf_counter()
    Kpc, _, gpc, _ = control.hinfsyn(Gk, gp.nmeas, gp.ncon)
    t_pc = time.perf_counter() - t0
    fast_pc = float(np.max(np.abs(np.linalg.eigvals(Kpc.A))))
    rows.append(_row("H-inf K-step time", t_h, "s", "control.hinfsyn", t_pc, t_pc / t_h,
                     "speed-up > 1"))
    rows.append(_row("H-inf fastest controller pole", hres.fastest_pole, "rad/s",
                     "control.hinfsyn", fast_pc, fast_pc / hres.fastest_pole,
                     f"bounded (gamma {hres.gamma:.4g} vs {gpc:.4g})"))

    # full DK run
    t0 = time.perf_counter()
    dk = dk_iteration(gp, Cs, w, show_progress=False)
    t_dk = time.perf_counter() - t0
    rows.append(_row(f"DK full run three-mass 3.5 Hz ({len(dk.history) - 1} it, "
                     f"mu {dk.history[0].mu:.4g}->{dk.mu:.4g})", t_dk, "s", "target", 60.0,
                     t_dk / 60.0, "< 60 s (ratio < 1)"))

    # DK on a common generalized plant vs dkpy
    Gc = scale_plant(gp, None, beta0)
    gpc_ = GenPlant(G=Gc, ny=gp.ny, nu=gp.nu, gamma=gp.gamma)
    t0 = time.perf_counter()
    ours = dk_iteration(gpc_, Cs, w, show_progress=False)
    t_ours_dk = time.perf_counter() - t0
    sk_ours = worst_case(gpc_, ours.Cs, f).peak_upper
    ours_std = dk_iteration(gpc_, Cs, w, show_progress=False, objective="standard")
    std_ours = _std_mu_peak(gpc_, ours_std.Cs, f)
    # the same near gamma_opt (dkpy designs at the estimated optimum, without back-off)
    ours_tight = dk_iteration(gpc_, Cs, w, show_progress=False, objective="standard",
                              backoff=1.0005, gtol=1e-4)
    std_tight = _std_mu_peak(gpc_, ours_tight.Cs, f)
    fast_tight = float(np.max(np.abs(np.linalg.eigvals(ours_tight.Cs.A))))
    if dkpy is not None:
        dk_iter = dkpy.DkIterFixedOrder(
            controller_synthesis=dkpy.HinfSynSlicot(),
            structured_singular_value=dkpy.SsvLmiBisection(n_jobs=None),
            d_scale_fit=dkpy.DScaleFitSlicot(), n_iterations=3, fit_order=2)
        t0 = time.perf_counter()
        Kd, _, mu_d_dk, _, _ = dk_iter.synthesize(
            Gc, gp.nmeas, gp.ncon, np.geomspace(w[0], w[-1], 40),
            [dkpy.ComplexFullBlock(1, 1), dkpy.ComplexFullBlock(2, 2)])
        t_dkpy = time.perf_counter() - t0
        Kd = control.ss(Kd)
        stable = np.max(np.linalg.eigvals(lft_lower_ss(Gc, Kd, 1, 1).A).real) < 0
        sk_d = worst_case(gpc_, Kd, f).peak_upper if stable else np.inf
        std_d = _std_mu_peak(gpc_, Kd, f) if stable else np.inf
        fast_d = float(np.max(np.abs(np.linalg.eigvals(Kd.A)))) if Kd.nstates else 0.0
    else:
        t_dkpy = sk_d = std_d = fast_d = np.nan
    fast_o = float(np.max(np.abs(np.linalg.eigvals(ours.Cs.A))))
    rows.append(_row("DK common plant: standard-mu peak (standard-mu DK)", std_ours, "-",
                     "dkpy DkIterFixedOrder" + note, std_d, std_ours / std_d,
                     "ratio <= 1 (no worse)"))
    rows.append(_row(f"DK common plant: standard-mu peak (standard-mu DK, back-off 1.0005, "
                     f"fastest pole {fast_tight:.3g} rad/s)", std_tight, "-",
                     "dkpy DkIterFixedOrder" + note, std_d, std_tight / std_d,
                     "ratio <= 1 (no worse)"))
    rows.append(_row("DK common plant: skewed-mu peak J_WC/beta0 (skewed DK)", sk_ours, "-",
                     "dkpy DkIterFixedOrder" + note, sk_d, sk_ours / sk_d,
                     "ratio <= 1 (no worse)"))
    rows.append(_row("DK common plant: fastest controller pole (skewed DK)", fast_o, "rad/s",
                     "dkpy DkIterFixedOrder" + note, fast_d, fast_d / fast_o,
                     "ratio > 1 (ours better conditioned)"))
    rows.append(_row("DK common plant: time (skewed DK)", t_ours_dk, "s",
                     "dkpy DkIterFixedOrder" + note, t_dkpy, t_dkpy / t_ours_dk, "speed-up > 1"))
    rows.extend(_thesis_cases())
    rows.extend(_reticle_6x6())
    return rows


def _reticle_6x6() -> list[dict]:
    """Full decoupled 6x6 reticle stage: skewed-mu DK (two full complex 6x6 blocks) on the
    model set identified at nx = 22 with the Kronecker indices, fBW = 20 Hz per DOF, noise-free
    FRF on 200 lines 0.1..1000 Hz (the shipped study's grid); full-order controller."""
    from rcrid.controllers import experimental_controller
    from rcrid.dk import dk_iteration
    from rcrid.evaluate import worst_case
    from rcrid.frf import FRF
    from rcrid.genplant import from_modelset
    from rcrid.modelset import identify
    from rcrid.plants import reticle_stage
    from rcrid.weights import loop_shaping_weights

    D = reticle_stage().decoupled()
    f = np.geomspace(0.1, 1000.0, 200)
    frf = FRF.from_system(D, f)
    fb = [20.0] * 6
    C = experimental_controller(fb, frf)
    W = loop_shaping_weights(fb, frf)
    ms = identify(frf, C, W, 22, indices="kronecker", admissible_for=D)
    gp = from_modelset(ms)
    t0, c0 = time.perf_counter(), time.process_time()
    dk = dk_iteration(gp, ms.Cs, 2 * np.pi * f, max_iter=6, tol=0.01, d_order=2,
                      backoff=1.01, show_progress=False)
    t_dk, c_dk = time.perf_counter() - t0, time.process_time() - c0
    j_exp = worst_case(gp, ms.Cs, f).peak_upper
    j_rp = worst_case(gp, dk.Cs, f).peak_upper
    tag = f"nx=22 gamma {ms.gamma:.0e}, {len(dk.history) - 1} it, Cs order {dk.Cs.nstates}"
    return [
        _row(f"6x6 reticle J_WC(C_RP) full order ({tag})", j_rp, "-", "J_WC(C_exp)", j_exp,
             j_rp / j_exp, "ratio < 1"),
        _row("6x6 reticle DK wall time", t_dk, "s", "CPU time of the same run", c_dk,
             t_dk / max(c_dk, 1e-9), "informational (machine load)"),
    ]


def _thesis_cases() -> list[dict]:
    from rcrid.controllers import experimental_controller
    from rcrid.evaluate import evaluate_controller
    from rcrid.frf import FRF
    from rcrid.genplant import from_modelset
    from rcrid.ordersel import select_order
    from rcrid.plants import three_mass
    from rcrid.reduction import reduce_controller
    from rcrid.weights import loop_shaping_weights

    out = []
    Po = three_mass()
    f = benchmark_grid()
    frf = FRF.from_system(Po, f)
    for fbw in (0.45, 3.5, 345.0):
        C = experimental_controller(fbw, frf)
        W = loop_shaping_weights(fbw, frf)
        sel = select_order(frf, C, W, progress_bar=False)
        ms = sel.model_sets[sel.selected]
        gp = from_modelset(ms)
        t0 = time.perf_counter()
        dk = dk_iteration(gp, ms.Cs, 2 * np.pi * f, show_progress=False)
        red = reduce_controller(dk.Cs, gp, W, f)
        t = time.perf_counter() - t0
        ev_e = evaluate_controller(C, Po, ms.P_hat, gp, W, f, name="C_exp")
        ev_r = evaluate_controller(red.C, Po, ms.P_hat, gp, W, f, name="C_RP")
        out.append(_row(
            f"three-mass {fbw:g} Hz nx={sel.selected}: J_WC(C_RP) order {red.full_order}->"
            f"{red.order}, fBW {ev_r.bandwidth_hz[0]:.4g} Hz, J(Po) {ev_r.J_Po:.4g}, "
            f"stable={ev_r.stable_Po}, DK+red {t:.1f} s",
            ev_r.J_WC, "-", f"J_WC(C_exp) (J(Po) {ev_e.J_Po:.4g})", ev_e.J_WC,
            ev_r.J_WC / ev_e.J_WC, "ratio < 1"))
    return out


if __name__ == "__main__":
    for r in run():
        print(r)
