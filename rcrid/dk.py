"""Skewed-mu DK-iteration (thesis Algorithm 5, (6.19)-(6.20)).

:func:`dk_iteration` alternates D-scale fits (:func:`fit_dscale`), H-infinity K-steps
(:func:`rcrid.hinf.hinfsyn`) and skewed-mu analysis, and keeps the best iterate; the steps
are listed in its Notes.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import control
import numpy as np
import scipy.optimize

from rcrid.errors import InputError, SynthesisError
from rcrid.frf import ss_freqresp
from rcrid.genplant import GenPlant, ss_data
from rcrid.hinf import hinfsyn
from rcrid.skewmu import scaled_norm_min_d, skewed_mu

__all__ = ["DFit", "fit_dscale", "scale_plant", "DKIteration", "DKResult", "dk_iteration",
           "analyze"]

log = logging.getLogger(__name__)


# --------------------------------------------------------------------------------------------
# D-scale fit
# --------------------------------------------------------------------------------------------
@dataclass
class DFit:
    """Fitted D-scale.

    Attributes
    ----------
    D : control.StateSpace
        Scalar, stable, minimum-phase, biproper D(s).
    order : int
    rms_log10 : float
        Weighted RMS of ``log10|D(jw)| - log10 d(w)``.
    max_log10 : float
        Largest ``|log10|D(jw)| - log10 d(w)|`` where the fit weight is above half its maximum.
    """

    D: control.StateSpace
    order: int
    rms_log10: float
    max_log10: float


def _sections(order):
    return [2] * (order // 2) + [1] * (order % 2)


def _logmag(params, wn, order):
    """log|D(j wn)| of the section parametrization (all parameters log-positive)."""
    params = np.clip(params, -30.0, 30.0)
    out = np.full(wn.shape, params[0])
    k = 1
    w2 = wn * wn
    for s in _sections(order):
        if s == 1:
            z, p = np.exp(params[k]), np.exp(params[k + 1])
            out += 0.5 * (np.log(w2 + z * z) - np.log(w2 + p * p))
            k += 2
        else:
            wz, zz, wp, zp = np.exp(params[k:k + 4])
            out += 0.5 * (np.log((wz * wz - w2) ** 2 + (2 * zz * wz) ** 2 * w2)
                          - np.log((wp * wp - w2) ** 2 + (2 * zp * wp) ** 2 * w2))
            k += 4
    return out


def _logmag_jac(params, wn, order):
    """Jacobian of :func:`_logmag` with respect to the (log) parameters, shape (N, n_par)."""
    params = np.clip(params, -30.0, 30.0)
    J = np.zeros((wn.size, params.size))
    J[:, 0] = 1.0
    w2 = wn * wn
    k = 1

    def g_der(w0, ze):
        q = (w0 * w0 - w2) ** 2 + 4 * ze * ze * w0 * w0 * w2
        du = (2 * w0 * w0 * (w0 * w0 - w2) + 4 * ze * ze * w0 * w0 * w2) / q
        dv = 4 * ze * ze * w0 * w0 * w2 / q
        return du, dv

    for s in _sections(order):
        if s == 1:
            z, p = np.exp(params[k]), np.exp(params[k + 1])
            J[:, k] = z * z / (w2 + z * z)
            J[:, k + 1] = -p * p / (w2 + p * p)
            k += 2
        else:
            wz, zz, wp, zp = np.exp(params[k:k + 4])
            J[:, k], J[:, k + 1] = g_der(wz, zz)
            du, dv = g_der(wp, zp)
            J[:, k + 2], J[:, k + 3] = -du, -dv
            k += 4
    return J


def _to_tf(params, order, wref):
    num = np.array([1.0])
    den = np.array([1.0])
    k = 1
    for s in _sections(order):
        if s == 1:
            z, p = np.exp(params[k:k + 2]) * wref
            num = np.polymul(num, [1.0, z])
            den = np.polymul(den, [1.0, p])
            k += 2
        else:
            wz, zz, wp, zp = np.exp(params[k:k + 4])
            wz *= wref
            wp *= wref
            num = np.polymul(num, [1.0, 2 * zz * wz, wz * wz])
            den = np.polymul(den, [1.0, 2 * zp * wp, wp * wp])
            k += 4
    return np.exp(params[0]) * num, den


def fit_dscale(
    w: np.ndarray,
    d: np.ndarray,
    order_max: int = 4,
    weights: np.ndarray | None = None,
    fit_tol: float = 0.02,
) -> DFit:
    """Fit a stable, minimum-phase, biproper D(s) to the magnitude data ``d(w)``.

    Parameters
    ----------
    w : ndarray (N,)
        Frequencies (rad/s), positive, increasing.
    d : ndarray (N,)
        Positive scaling magnitudes.
    order_max : int
        Order cap (every fitted scale adds ``2 * order`` states per uncertainty channel pair).
    weights : ndarray (N,), optional
        Non-negative fit weights (e.g. emphasising frequencies near the mu peak).
    fit_tol : float
        The lowest order whose weighted RMS log10 error is below ``max(fit_tol, 1.05 * best)``
        is chosen.

    Raises
    ------
    SynthesisError
        Non-positive / non-finite data, or a fit that cannot be realized stable and
        minimum-phase (a pole or zero numerically on the imaginary axis).
    """
    w = np.asarray(w, float).ravel()
    d = np.asarray(d, float).ravel()
    if w.shape != d.shape or w.size < 2:
        raise InputError("w and d must be 1-D arrays of equal length >= 2")
    bad = ~np.isfinite(d) | (d <= 0)
    if np.any(bad):
        k = int(np.flatnonzero(bad)[0])
        raise SynthesisError(
            f"D-scale data are not positive and finite ({int(bad.sum())} of {d.size} points, "
            f"first at w={w[k]:.4g} rad/s, d={d[k]!r}): no stable minimum-phase D(s) can fit "
            "them (is the closed loop unstable or M12/M21 zero there?)"
        )
    if order_max < 0:
        raise InputError("order_max must be >= 0")
    wt = np.ones_like(w) if weights is None else np.asarray(weights, float).ravel()
    if wt.shape != w.shape or np.any(~np.isfinite(wt)) or np.any(wt < 0) or wt.sum() == 0:
        raise InputError("weights must be finite, non-negative, not all zero, one per frequency")
    sw = np.sqrt(wt / wt.mean())
    wref = float(np.exp(np.mean(np.log(w))))
    wn = w / wref
    y = np.log(d)
    fits = []
    base = np.array([np.average(y, weights=wt)])
    fits.append((0, base, _rms(base, wn, y, sw, 0)))
    prev = base
    lwn = np.log(wn)
    for order in range(1, order_max + 1):
        if fits[-1][2] <= fit_tol:
            break  # the lowest order meeting the tolerance is chosen anyway
        resid = (_logmag(prev, wn, order - 1) - y) * sw
        kmax = int(np.argmax(np.abs(resid)))
        x0s = []
        lw = lwn[kmax]
        if order % 2 == 1:
            for a, b in ((lw - 1, lw + 1), (lw + 1, lw - 1), (lw - 2.5, lw), (lw, lw - 2.5)):
                x0s.append(np.r_[prev, a, b])
        else:
            # replace the trailing first-order section by a second-order one
            stem = prev[:-2] if order >= 2 else prev
            for zz, zp in ((1.0, 0.2), (0.2, 1.0), (0.7, 0.7)):
                for dz in (-0.7, 0.0, 0.7):
                    x0s.append(np.r_[stem, lw + dz, np.log(zz), lw - dz, np.log(zp)])
        best = None
        for x0 in x0s:
            try:
                sol = scipy.optimize.least_squares(
                    lambda p, o=order: (_logmag(p, wn, o) - y) * sw, x0,
                    jac=lambda p, o=order: _logmag_jac(p, wn, o) * sw[:, None], method="lm",
                    xtol=1e-10, ftol=1e-10, max_nfev=100 * x0.size,
                )
            except (ValueError, FloatingPointError):
                continue
            if not np.all(np.isfinite(sol.x)):
                continue
            sol_x = np.clip(sol.x, -30, 30)
            e = _rms(sol_x, wn, y, sw, order)
            if best is None or e < best[1]:
                best = (sol_x, e)
        if best is None:
            break
        fits.append((order, best[0], best[1]))
        prev = best[0]
    emin = min(f[2] for f in fits)
    thr = max(fit_tol, 1.05 * emin)
    order, params, err = next(f for f in fits if f[2] <= thr)
    num, den = _to_tf(params, order, wref)
    zeros = np.roots(num) if num.size > 1 else np.zeros(0)
    poles = np.roots(den) if den.size > 1 else np.zeros(0)
    margin = 1e-9 * max(w[-1], 1.0)
    for name, r in (("pole", poles), ("zero", zeros)):
        if r.size and np.max(r.real) >= -margin:
            raise SynthesisError(
                f"fitted D-scale of order {order} has a {name} at {r[np.argmax(r.real)]:.4g} "
                "on or right of the imaginary axis: cannot make it stable and minimum-phase "
                "(the data demand |d| -> 0 or infinity inside the band)"
            )
    Dss = control.ss(control.tf(num, den))
    resid = (_logmag(params, wn, order) - y) / np.log(10)
    heavy = wt >= 0.5 * wt.max()
    return DFit(D=Dss, order=order, rms_log10=float(err),
                max_log10=float(np.max(np.abs(resid[heavy]))))


def _rms(params, wn, y, sw, order):
    r = (_logmag(params, wn, order) - y) * sw / np.log(10)
    return float(np.sqrt(np.mean(r * r)))


# --------------------------------------------------------------------------------------------
# scaled plant
# --------------------------------------------------------------------------------------------
def _kron_ss(D, n):
    A, B, C, Dd = ss_data(D, "D")
    eye = np.eye(n)
    return np.kron(eye, A), np.kron(eye, B), np.kron(eye, C), np.kron(eye, Dd)


def _inverse_ss(D):
    A, B, C, Dd = ss_data(D, "D")
    Di = np.linalg.inv(Dd)
    return control.ss(A - B @ Di @ C, B @ Di, -Di @ C, Di)


def scale_plant(gp: GenPlant, D: control.StateSpace | None, beta: float) -> control.StateSpace:
    """``diag(D I_nq, I_nz / beta, I) G diag(D^-1 I_np, I_nw, I)`` as a StateSpace.

    ``D=None`` means ``D = 1``.
    """
    if not (np.isfinite(beta) and beta > 0):
        raise InputError(f"beta must be positive and finite, got {beta}")
    G = gp.G
    nq, np_, nz, nw = gp.nq, gp.np_, gp.nz, gp.nw
    ny_out = G.noutputs
    nu_in = G.ninputs
    sc_out = np.ones(ny_out)
    sc_out[nq:nq + nz] = 1.0 / beta
    Gs = control.ss(G.A, G.B, np.diag(sc_out) @ G.C, np.diag(sc_out) @ G.D)
    if D is None:
        return Gs
    Al, Bl, Cl, Dl = _kron_ss(D, nq)
    Ar, Br, Cr, Dr = _kron_ss(_inverse_ss(D), np_)
    # left: outputs 0..nq-1 pass through D (x) I_nq
    nl = Al.shape[0]
    L = control.ss(
        Al, np.hstack([Bl, np.zeros((nl, ny_out - nq))]),
        np.vstack([Cl, np.zeros((ny_out - nq, nl))]),
        np.block([[Dl, np.zeros((nq, ny_out - nq))],
                  [np.zeros((ny_out - nq, nq)), np.eye(ny_out - nq)]]),
    )
    nr = Ar.shape[0]
    R = control.ss(
        Ar, np.hstack([Br, np.zeros((nr, nu_in - np_))]),
        np.vstack([Cr, np.zeros((nu_in - np_, nr))]),
        np.block([[Dr, np.zeros((np_, nu_in - np_))],
                  [np.zeros((nu_in - np_, np_)), np.eye(nu_in - np_)]]),
    )
    del nw
    out = L * Gs * R
    return control.ss(out.A, out.B, out.C, out.D)


# --------------------------------------------------------------------------------------------
# analysis helper
# --------------------------------------------------------------------------------------------
def _ctrl_frf(Cs, w):
    A, B, C, D = ss_data(Cs, "controller")
    return ss_freqresp(A, B, C, D, 1j * w)


def nominal_stable(gp: GenPlant, Cs, margin: float = 1e-9) -> bool:
    """Internal stability of Fl(G, Cs) (nominal model with the controller factors)."""
    M = gp.closed_loop(Cs)
    if M.nstates == 0:
        return True
    ev = np.linalg.eigvals(M.A)
    # relative to the typical pole magnitude (median), not the largest one: a controller with
    # a very fast pole must not hide a slow unstable or marginal pole
    return bool(np.max(ev.real) < -margin * max(1.0, float(np.median(np.abs(ev)))))


def analyze(gp: GenPlant, Cs, w: np.ndarray, G_frf: np.ndarray | None = None,
            objective: str = "skewed"):
    """Skewed-mu (or standard-mu) bounds of a shaped controller on the grid ``w`` (rad/s).

    Returns ``(peak, result, M_frf)``; ``peak = inf`` if Fl(G, Cs) is unstable. For
    ``objective="standard"`` the result is the per-frequency mu (D-scale bound, exact for two
    full blocks) as an ndarray.
    """
    Mf = gp.m_frf(w, _ctrl_frf(Cs, w), G_frf)
    if not nominal_stable(gp, Cs):
        return np.inf, None, Mf
    if objective == "standard":
        s, _ = scaled_norm_min_d(Mf, gp.nq, gp.np_, 1.0)
        return float(np.max(s)), s, Mf
    r = skewed_mu(Mf, gp.nq, gp.np_)
    return float(np.max(r.upper)), r, Mf


# --------------------------------------------------------------------------------------------
# DK iteration
# --------------------------------------------------------------------------------------------
@dataclass
class DKIteration:
    """Record of one DK iteration (iteration 0 is the initial controller)."""

    it: int
    mu: float
    mu_lower: float
    gamma_k: float
    gamma_opt: float
    d_order: int
    fit_rms_log10: float
    fit_max_log10: float
    k_order: int
    fastest_pole: float
    seconds: float


@dataclass
class DKResult:
    """Result of :func:`dk_iteration`.

    Attributes
    ----------
    Cs : control.StateSpace
        Best shaped controller found (smallest J_WC on the grid); never the initial one.
    mu : float
        Its skewed-mu peak on the grid.
    best_iteration : int
    history : list of DKIteration
    D : control.StateSpace or None
        D-scale used for the best controller's K-step.
    stop_reason : str
    """

    Cs: control.StateSpace
    mu: float
    best_iteration: int
    history: list = field(default_factory=list)
    D: control.StateSpace | None = None
    stop_reason: str = ""

    def table(self) -> str:
        """Plain-text table of the iterations."""
        rows = ["it      mu_s    lower   gamma_K  gamma_opt  nD  fit_rms  K_order  t[s]"]
        for h in self.history:
            rows.append(f"{h.it:2d} {h.mu:9.5g} {h.mu_lower:8.5g} {h.gamma_k:9.5g} "
                        f"{h.gamma_opt:9.5g} {h.d_order:3d} {h.fit_rms_log10:8.4f} "
                        f"{h.k_order:7d} {h.seconds:6.2f}")
        return "\n".join(rows)


def dk_iteration(
    gp: GenPlant,
    Cs0,
    w: np.ndarray,
    max_iter: int = 8,
    tol: float = 0.01,
    d_order: int = 4,
    backoff: float = 1.005,
    show_progress: bool = True,
    objective: str = "skewed",
    gtol: float | None = None,
) -> DKResult:
    """Skewed-mu DK-iteration starting from the stabilizing shaped controller ``Cs0``.

    Parameters
    ----------
    gp : GenPlant
        Generalized plant (6.12).
    Cs0 : control.StateSpace
        Initial shaped controller (typically ``Cs_exp``); it must stabilize the nominal model.
    w : ndarray (N,)
        D-step / analysis grid (rad/s).
    max_iter : int
        Iteration cap (K-steps).
    tol : float
        Stop when the best J_WC improves by less than this fraction.
    d_order : int
        D-scale order cap.
    backoff : float
        H-infinity back-off above gamma_opt. The default 1.005 is guarded by the fastest-pole
        and Riccati-conditioning checks of :func:`rcrid.hinf.hinfsyn`, which raise it when the
        controller becomes ill-conditioned; 1.02 costs about 2 % in mu on the three-mass case.
    show_progress : bool
        Progress bar (via :mod:`rcrid.progress`).
    objective : {"skewed", "standard"}
        Minimize the skewed-mu peak (J_WC; Km updated every iteration, the thesis' algorithm)
        or the standard mu peak (Km = I fixed; for comparison with standard mu-synthesis).
    gtol : float, optional
        Relative accuracy of the gamma_opt bisection in each K-step; default
        ``min(5e-3, max((backoff - 1) / 4, 1e-4))`` so that it is finer than the back-off.

    Returns
    -------
    DKResult

    Notes
    -----
    One iteration, for the current shaped controller ``Cs`` with skewed-mu peak ``beta``:

    1. D-step: per frequency the scaling ``d(w) = argmin_d sigma_max(D Km M(Cs) D^-1)`` with
       ``Km = diag(I, I/beta)`` (exact golden section on ``log d``);
    2. fit a stable, minimum-phase, biproper scalar ``D(s)`` of capped order to ``|d(w)|``
       (log-magnitude least squares, Levenberg-Marquardt, parameters constrained positive so
       that every pole and zero is in the open left half plane by construction), fit error
       reported;
    3. K-step: H-infinity synthesis (:func:`rcrid.hinf.hinfsyn`) on
       ``diag(D I, I/beta, I) G diag(D^-1 I, I, I)``;
    4. skewed-mu analysis of the new controller gives the new ``beta`` (Km update) and J_WC.

    The iteration is not monotone, so the best iterate (smallest J_WC) is kept; it stops when
    the relative improvement of the best value falls below ``tol`` (MATLAB musyn uses 0.01) or
    at the iteration cap.
    """
    from rcrid.progress import progress

    if objective not in ("skewed", "standard"):
        raise InputError(f"objective must be 'skewed' or 'standard', got {objective!r}")
    std = objective == "standard"
    if gtol is None:
        gtol = min(5e-3, max((backoff - 1) / 4, 1e-4))

    def lower_of(r):
        if r is None:
            return np.nan
        return float(np.max(r)) if std else float(np.max(r.lower))

    w = np.asarray(w, float)
    Gf = gp.frf(w)
    t0 = time.perf_counter()
    mu, res, Mf = analyze(gp, Cs0, w, Gf, objective)
    if not np.isfinite(mu):
        raise SynthesisError("the initial controller does not stabilize the nominal model set "
                             "(Fl(G, Cs0) unstable or robust stability lost)")
    hist = [DKIteration(0, mu, lower_of(res), np.nan, np.nan, 0, 0.0, 0.0,
                        ss_data(Cs0)[0].shape[0], np.nan, time.perf_counter() - t0)]
    best = None
    cur_Cs, cur_M, beta = Cs0, Mf, (1.0 if std else mu)
    stop = "iteration cap"
    its = range(1, max_iter + 1)
    if show_progress:
        its = progress(its, desc="DK-iteration", unit="it")
    for it in its:
        t1 = time.perf_counter()
        try:
            sig, dd = scaled_norm_min_d(cur_M, gp.nq, gp.np_, beta, n_golden=40)
            fit = fit_dscale(w, dd, order_max=d_order, weights=(sig / sig.max()) ** 2 + 0.02)
            Gsc = scale_plant(gp, fit.D, beta)
            from rcrid.closedloop import hinf_norm
            from rcrid.genplant import lft_lower_ss

            gup = float(hinf_norm(lft_lower_ss(Gsc, cur_Cs, gp.nmeas, gp.ncon))[0])
            hres = hinfsyn(Gsc, gp.nmeas, gp.ncon,
                           gamma_upper=gup * 1.001 if np.isfinite(gup) else None,
                           backoff=backoff, gtol=gtol, w=w)
        except SynthesisError as exc:
            if best is None:
                raise
            # keep the best iterate found so far; report why the iteration stopped
            stop = f"iteration {it} failed ({exc}); best iterate kept"
            log.warning("DK %d: %s", it, stop)
            break
        K = hres.K
        mu_k, res_k, M_k = analyze(gp, K, w, Gf, objective)
        lower_k = lower_of(res_k)
        hist.append(DKIteration(it, mu_k, lower_k, hres.norm, hres.gamma_opt, fit.order,
                                fit.rms_log10, fit.max_log10, K.nstates, hres.fastest_pole,
                                time.perf_counter() - t1))
        log.info("DK %d: mu_s=%.6g gamma_K=%.6g nD=%d fit=%.4f", it, mu_k, hres.norm,
                 fit.order, fit.rms_log10)
        prev_best = best.mu if best is not None else mu
        if best is None or mu_k < best.mu:
            best = DKResult(Cs=K, mu=mu_k, best_iteration=it, D=fit.D)
        if not np.isfinite(mu_k):
            stop = "new controller loses robust stability"
            break
        cur_Cs, cur_M, beta = K, M_k, (1.0 if std else mu_k)
        improvement = (prev_best - best.mu) / prev_best
        if it > 1 and improvement < tol:
            stop = f"relative improvement {improvement:.3g} < tol {tol}"
            break
    if best is None or not np.isfinite(best.mu):
        raise SynthesisError("DK-iteration produced no robustly stabilizing controller")
    best.history = hist
    best.stop_reason = stop
    return best
