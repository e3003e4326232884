"""Closed-loop maps and criteria: T(P, C) (2.1), J(P, C) (2.2)/(6.7), bandwidth, stability.

Sign convention (thesis Fig. 2.1): ``u = r1 + C (r2 - y)``, ``y = P u``, so that
``T(P, C) : [r2; r1] -> [y; u] = [P; I] (I + C P)^-1 [C  I]``; the bandwidth is that of
Definition 20.
"""

from __future__ import annotations

from dataclasses import dataclass

import control
import numpy as np

from rcrid.errors import InputError, RcridError, StabilityError
from rcrid.frf import FRF, benchmark_grid, freqresp
from rcrid.lti import ss_matrices

__all__ = [
    "Criterion",
    "bandwidth",
    "check_closed_loop_stable",
    "check_nyquist",
    "criterion_J",
    "four_block",
    "four_block_ss",
    "hinf_norm",
    "modulus_margin",
    "band_sup",
    "unit_crossings",
]

_LTI = (control.StateSpace, control.TransferFunction)


def _is_lti(x):
    return isinstance(x, _LTI)


def _as_array(X, f_hz, what):
    """Return (f_hz, H) for an FRF, an LTI system (needs f_hz) or an ndarray."""
    if isinstance(X, FRF):
        if f_hz is not None and (len(f_hz) != X.n_lines or not np.allclose(f_hz, X.f_hz)):
            raise InputError(f"{what}: its FRF grid differs from the requested grid f_hz")
        return X.f_hz, X.H
    if _is_lti(X):
        if f_hz is None:
            raise InputError(f"{what} is an LTI system: give f_hz to evaluate it on a grid")
        return np.asarray(f_hz, float), freqresp(X, f_hz)
    if isinstance(X, np.ndarray):
        H = np.asarray(X, complex)
        if H.ndim == 2 and f_hz is not None and len(f_hz) == H.shape[0]:
            H = H.reshape(-1, 1, 1)
        if H.ndim != 3:
            raise InputError(f"{what} must have shape (N, rows, cols), got {H.shape}")
        if not np.all(np.isfinite(H)):
            raise InputError(f"{what} contains non-finite values")
        return (None if f_hz is None else np.asarray(f_hz, float)), H
    raise InputError(f"{what}: expected FRF, ndarray or python-control LTI, got {type(X).__name__}")


def four_block(P, C, f_hz=None) -> np.ndarray:
    """Four-block closed loop T(P, C) on a frequency grid.

    Parameters
    ----------
    P : ndarray (N, ny, nu), FRF, or LTI (then ``f_hz`` is needed)
    C : ndarray (N, nu, ny), FRF, or LTI
    f_hz : array_like (N,), optional

    Returns
    -------
    T : ndarray, complex, shape (N, ny+nu, ny+nu)
        ``[[P Si C, P Si], [Si C, Si]]`` with ``Si = (I + C P)^-1``; inputs ``[r2; r1]``,
        outputs ``[y; u]``.
    """
    fP, Pf = _as_array(P, f_hz, "P")
    fC, Cf = _as_array(C, f_hz if f_hz is not None else fP, "C")
    N, ny, nu = Pf.shape
    if Cf.shape != (N, nu, ny):
        raise InputError(f"C must have shape (N, nu, ny) = {(N, nu, ny)}, got {Cf.shape}")
    eye = np.broadcast_to(np.eye(nu), (N, nu, nu))
    M = eye + Cf @ Pf
    try:
        Si = np.linalg.solve(M, eye)
    except np.linalg.LinAlgError:
        k = int(np.argmin(np.abs(np.linalg.det(M))))
        raise StabilityError(
            f"I + C P is singular at line {k}: the loop is not well posed there"
        ) from None
    PSi = Pf @ Si
    T = np.empty((N, ny + nu, ny + nu), complex)
    T[:, :ny, :ny] = PSi @ Cf
    T[:, :ny, ny:] = PSi
    T[:, ny:, :ny] = Si @ Cf
    T[:, ny:, ny:] = Si
    return T


def _ss(X, what):
    if isinstance(X, control.TransferFunction):
        return control.ss(X)
    if isinstance(X, control.StateSpace):
        return X
    raise InputError(f"{what} must be a python-control StateSpace or TransferFunction")


def four_block_ss(P, C) -> control.StateSpace:
    """State-space realization of T(P, C).

    Parameters
    ----------
    P, C : control.StateSpace or control.TransferFunction
        Plant (ny x nu) and controller (nu x ny), both continuous or both discrete.

    Returns
    -------
    control.StateSpace
        States ``[xP; xC]``, inputs ``[r2; r1]`` (ny + nu), outputs ``[y; u]`` (ny + nu).
    """
    P = _ss(P, "P")
    C = _ss(C, "C")
    ny, nu = P.noutputs, P.ninputs
    if (C.noutputs, C.ninputs) != (nu, ny):
        raise InputError(f"C must be {nu}x{ny} (nu x ny) for a {ny}x{nu} plant, got "
                         f"{C.noutputs}x{C.ninputs}")
    if P.dt != C.dt and not (P.isctime() and C.isctime()):
        raise InputError(f"P and C have different sample times ({P.dt} vs {C.dt})")
    Ap, Bp, Cp, Dp = ss_matrices(P)
    Ac, Bc, Cc, Dc = ss_matrices(C)
    Mw = np.eye(nu) + Dc @ Dp
    if np.linalg.cond(Mw) > 1e12:
        raise StabilityError("I + Dc Dp is singular: the feedback loop is not well posed")
    E = np.linalg.inv(Mw)
    npx, ncx = Ap.shape[0], Ac.shape[0]
    # u = E (r1 + Dc r2 + Cc xc - Dc Cp xp)
    Ux = np.hstack([-E @ Dc @ Cp, E @ Cc])  # u from states
    Ur = np.hstack([E @ Dc, E])  # u from [r2; r1]
    Yx = np.hstack([Cp, np.zeros((ny, ncx))]) + Dp @ Ux
    Yr = Dp @ Ur
    A = np.block([[Ap, np.zeros((npx, ncx))], [-Bc @ Cp, Ac]])
    A = A + np.vstack([Bp, -Bc @ Dp]) @ Ux
    B = np.vstack([np.zeros((npx, ny + nu)), np.hstack([Bc, np.zeros((ncx, nu))])])
    B = B + np.vstack([Bp, -Bc @ Dp]) @ Ur
    Cout = np.vstack([Yx, Ux])
    Dout = np.vstack([Yr, Ur])
    return control.ss(A, B, Cout, Dout, P.dt)


def _closed_loop_poles(P, C):
    T = four_block_ss(P, C)
    return T, np.linalg.eigvals(T.A) if T.nstates else np.zeros(0)


def _unstable(poles, dt, margin):
    if dt is None or dt == 0:
        return poles.real >= -margin
    return np.abs(poles) >= 1 - margin


def check_closed_loop_stable(P, C, margin: float = 1e-9) -> np.ndarray:
    """Check internal stability of the loop (P, C) on the state-space realization of T(P, C).

    Parameters
    ----------
    P, C : control.StateSpace or control.TransferFunction
        Plant (ny x nu) and controller (nu x ny).
    margin : float
        Stability margin: a pole with real part >= -margin (rad/s), or discrete with
        ``|z| >= 1 - margin``, counts as unstable.

    Returns
    -------
    ndarray, complex, shape (n_P + n_C,)
        The closed-loop poles (rad/s, or z for discrete time).

    Raises
    ------
    StabilityError
        Listing the unstable or marginally stable poles.
    """
    T, poles = _closed_loop_poles(P, C)
    scale = max(1.0, np.max(np.abs(poles))) if poles.size else 1.0
    bad = poles[_unstable(poles, T.dt, margin * (scale if T.isctime() else 1.0))]
    if bad.size:
        txt = ", ".join(f"{p:.4g}" for p in bad[:6])
        raise StabilityError(
            f"the controller does not stabilize the plant: {bad.size} closed-loop pole(s) "
            f"not strictly stable ({txt}{', ...' if bad.size > 6 else ''})"
        )
    return poles


def unit_crossings(A, B, C, D, tol: float = 1e-7) -> np.ndarray:
    """Frequencies (rad/s, >= 0, sorted) where a singular value of ``G(jw)`` may equal 1.

    ``G(s) = C (sI - A)^-1 B + D`` continuous time, ``sigma_max(D) != 1``. Some singular
    value of ``G(jw)`` equals 1 iff ``jw`` is an eigenvalue of the Hamiltonian ::

        H = [[A + B R^-1 D^T C,        B R^-1 B^T],
             [-C^T (I + D R^-1 D^T) C, -(A + B R^-1 D^T C)^T]],   R = I - D^T D

    (Boyd, Balakrishnan, Kabamba 1989). Every eigenvalue with ``|Re| <= tol * max(1, |lambda|,
    ||H||)`` is returned as a candidate: spurious candidates only cost precision in the use
    below (they split an interval where the sign of ``sigma_max - 1`` is constant), a missed
    crossing would break it, hence the generous tolerance.

    Returns
    -------
    ndarray
        Candidate crossing frequencies; between two consecutive ones (and 0, inf)
        ``sigma_max(G(jw)) - 1`` does not change sign.
    """
    A, B, C, D = (np.asarray(x, float) for x in (A, B, C, D))
    n = A.shape[0]
    if n == 0:
        return np.zeros(0)
    R = np.eye(D.shape[1]) - D.T @ D
    Ri = np.linalg.inv(R)
    Ah = A + B @ Ri @ D.T @ C
    Q = C.T @ (np.eye(D.shape[0]) + D @ Ri @ D.T) @ C
    H = np.block([[Ah, B @ Ri @ B.T], [-Q, -Ah.T]])
    lam = np.linalg.eigvals(H)
    scale = np.maximum(np.maximum(1.0, np.abs(lam)), np.linalg.norm(H, 1) * 1e-3)
    cand = lam[np.abs(lam.real) <= tol * scale]
    return np.unique(np.abs(cand.imag))


def band_sup(fun, f_hz, *, centers_hz=(), n_between: int = 2, n_iter: int = 20,
             max_peaks: int = 4):
    """Supremum of a scalar function of frequency over the band ``[f_hz[0], f_hz[-1]]``.

    ``fun(f) -> ndarray`` (vectorized over ``f`` in Hz). The function is evaluated on the
    grid with ``n_between`` extra log-spaced points between consecutive lines, plus points
    around ``centers_hz`` (e.g. lightly damped closed-loop poles); then the ``max_peaks``
    largest local maxima are refined by golden section in ``log f`` (``n_iter``
    iterations, all at once: ``0.618**20 = 7e-5`` of a bracket, about 1e-6 of the
    frequency on the benchmark grid).

    Returns
    -------
    value, f_peak : float
        The largest value found and its frequency (a lower bound of the supremum that is
        located to about 1e-6 relative frequency around each refined maximum).
    """
    f = np.asarray(f_hz, float)
    lf = np.log(f)
    t = np.linspace(0.0, 1.0, n_between + 2)[:-1]
    dense = np.r_[(lf[:-1, None] + t[None, :] * np.diff(lf)[:, None]).ravel(), lf[-1]]
    c = np.log(np.asarray([x for x in np.atleast_1d(centers_hz) if f[0] < x < f[-1]], float))
    if c.size:
        dense = np.r_[dense, (c[:, None] + np.linspace(-0.02, 0.02, 9)[None, :]).ravel()]
    dense = np.unique(np.clip(dense, lf[0], lf[-1]))
    v = np.asarray(fun(np.exp(dense)), float)
    k = np.flatnonzero(np.r_[False, (v[1:-1] >= v[:-2]) & (v[1:-1] >= v[2:]), False])
    k = k[np.argsort(v[k])[::-1][:max_peaks]]  # the largest local maxima of the dense values
    best = int(np.argmax(v))
    val, xpk = float(v[best]), float(dense[best])
    if k.size:
        a, b = dense[k - 1], dense[k + 1]
        g = (np.sqrt(5.0) - 1.0) / 2.0
        x1, x2 = b - g * (b - a), a + g * (b - a)
        f1, f2 = fun(np.exp(x1)), fun(np.exp(x2))
        for _ in range(n_iter):
            right = f1 < f2
            a, b = np.where(right, x1, a), np.where(right, b, x2)
            n1 = np.where(right, x2, b - g * (b - a))
            n2 = np.where(right, a + g * (b - a), x1)
            fn = fun(np.exp(np.where(right, n2, n1)))
            f1, f2 = np.where(right, f2, fn), np.where(right, fn, f1)
            x1, x2 = n1, n2
        for xs, fs in ((x1, f1), (x2, f2)):
            j = int(np.argmax(fs))
            if fs[j] > val:
                val, xpk = float(fs[j]), float(xs[j])
    return val, float(np.exp(xpk))


def hinf_norm(sys, tol: float = 1e-10):
    """Exact H-infinity norm and peak frequency in Hz (SLICOT AB13DD, Bruinsma-Steinbuch).

    Parameters
    ----------
    sys : control.StateSpace or control.TransferFunction
        Stable system, continuous or discrete time.
    tol : float
        Relative accuracy of AB13DD.

    Returns
    -------
    norm : float
        ``sup_w sigma_max(G(jw))`` (discrete: on the unit circle); ``inf`` for an unstable
        or marginally stable system.
    f_peak_hz : float
        Frequency of the peak in Hz (``nan`` when unstable, 0 for a static gain).

    Raises
    ------
    RcridError
        The realization is too badly conditioned for an exact norm (see Notes).

    Notes
    -----
    AB13DD runs on a diagonally balanced realization (:func:`scipy.linalg.matrix_balance`,
    powers of two, so the similarity is exact and the transfer function unchanged). On a
    badly scaled realization it can stop at a lower bound: the shaped four-block of a
    voice-coil stage with a PID ``C_exp`` (entries up to 1.4e8, cond(A) = 3e13) gave
    ``sigma_max(D) = 67.28`` and missed the 478.6 Hz resonance peak 69.71. The result is
    then checked against the frequency response at the reported peak, at zero and at the
    modulus and imaginary part of every pole (where a lightly damped mode peaks): a norm
    below one of these samples is not the supremum, and an :class:`RcridError` is raised
    rather than an underestimate returned.
    """
    import scipy.linalg
    import slycot

    S = _ss(sys, "sys")
    if S.nstates:
        poles = np.linalg.eigvals(S.A)
        if np.any(_unstable(poles, S.dt, 1e-12 * max(1.0, np.abs(poles).max()))):
            return np.inf, np.nan
    if S.nstates == 0:
        return float(np.linalg.norm(S.D, 2)), 0.0
    A, B, C, D = ss_matrices(S)
    _, (sc, _) = scipy.linalg.matrix_balance(A, permute=False, separate=True)
    A, B, C = A * (1 / sc)[:, None] * sc[None, :], B / sc[:, None], C * sc[None, :]
    dico = "C" if S.isctime() else "D"
    n, m, p = S.nstates, S.ninputs, S.noutputs
    gpeak, fpeak = slycot.ab13dd(dico, "I", "S", "D", n, m, p, A, np.eye(n), B, C, D, tol)
    gpeak, wpk = float(np.asarray(gpeak).ravel()[0]), float(np.asarray(fpeak).ravel()[0])
    # independent check: the norm bounds the response at the frequencies that can carry it
    wt = np.abs(np.concatenate([poles, poles.imag]))
    if S.isctime():
        zs = 1j * np.concatenate([[0.0], wt] + ([[wpk]] if np.isfinite(wpk) else []))
    else:
        wt = np.angle(poles)
        zs = np.exp(1j * np.concatenate([[0.0, np.pi], np.abs(wt)]
                                        + ([[wpk]] if np.isfinite(wpk) else [])))
    from rcrid.frf import _dense_freqresp, ss_freqresp

    # all samples by the vectorized evaluation (one Schur form; for a DK closed loop of 140
    # states the dense LU solve at its 2n + 2 points cost twice AB13DD itself), and the
    # samples that come within 0.1 % of the norm again by a dense LU solve per point, which
    # alone decides (the fast evaluation is checked against it to 1e-5)
    sv = np.linalg.norm(ss_freqresp(A, B, C, D, zs), ord=2, axis=(1, 2))
    near = ~(sv < gpeak * (1 - 1e-3))  # NaN counts as near
    samp = float(np.max(sv[~near])) if np.any(~near) else 0.0
    if np.any(near):
        samp = max(samp, float(np.max(np.linalg.norm(
            _dense_freqresp(A, B, C, D, zs[near]), ord=2, axis=(1, 2)))))
    if samp > gpeak * (1 + 100 * tol):
        raise RcridError(
            f"H-infinity norm (SLICOT AB13DD) = {gpeak:.10g} is below the response "
            f"{samp:.10g} at a pole frequency: the realization is too badly conditioned for "
            "an exact norm")
    if S.isctime():
        fhz = wpk / (2 * np.pi)
    else:
        fhz = wpk / (2 * np.pi * S.dt)
    return gpeak, float(fhz)


@dataclass
class Criterion:
    """Value of J(P, C).

    Attributes
    ----------
    grid : float            max over the grid of sigma_max(T(Ps, Cs))
    f_peak_grid_hz : float  grid frequency of that maximum
    sigma : ndarray (N,)    sigma_max per line
    f_hz : ndarray (N,)     the grid
    exact : float or None   exact H-inf norm (LTI P and C), inf if the loop is unstable
    f_peak_hz : float or None   frequency of the exact peak
    """

    grid: float
    f_peak_grid_hz: float
    sigma: np.ndarray
    f_hz: np.ndarray
    exact: float | None = None
    f_peak_hz: float | None = None

    def __float__(self) -> float:
        return float(self.exact if self.exact is not None else self.grid)


def criterion_J(P, C, weights=None, f_hz=None, *, exact: bool = True) -> Criterion:
    """Control criterion J(P, C) = ||W T(P, C) V||inf = ||T(Ps, Cs)||inf (2.2), (6.7).

    Parameters
    ----------
    P : control.StateSpace/TransferFunction, FRF, or ndarray (N, ny, nu)
    C : control.StateSpace/TransferFunction, FRF, or ndarray (N, nu, ny)
    weights : rcrid.weights.LoopWeights, optional
        Loop-shaping weights; ``None`` means unweighted ||T(P, C)||inf.
    f_hz : array_like, optional
        Grid; default: the FRF's grid, else :func:`rcrid.frf.benchmark_grid`.
    exact : bool
        Also compute the exact norm when P and C are LTI (shaped forms, so weights with
        integrators work).

    Returns
    -------
    Criterion
    """
    if f_hz is None:
        f_hz = _default_grid(P, C)
    f = np.asarray(f_hz, float)
    _, Pf = _as_array(P, f, "P")
    _, Cf = _as_array(C, f, "C")
    if weights is not None:
        Pf = weights.shaped_plant(Pf, f)
        Cf = weights.shaped_controller(Cf, f)
    T = four_block(Pf, Cf, f)
    sig = np.linalg.norm(T, ord=2, axis=(1, 2))
    k = int(np.argmax(sig))
    out = Criterion(grid=float(sig[k]), f_peak_grid_hz=float(f[k]), sigma=sig, f_hz=f)
    if exact and _is_lti(P) and _is_lti(C):
        if weights is not None:
            Ps = weights.shaped_plant(P)
            Cs = weights.shaped_controller(C)
        else:
            Ps, Cs = _ss(P, "P"), _ss(C, "C")
        Tss = four_block_ss(Ps, Cs)
        out.exact, out.f_peak_hz = hinf_norm(Tss)
    return out


def _default_grid(P, C):
    if isinstance(P, FRF):
        return P.f_hz
    if isinstance(C, FRF):
        return C.f_hz
    return benchmark_grid()


def _loop_values(P, C, f_hz):
    fP, Pf = _as_array(P, f_hz, "P")
    f = f_hz if f_hz is not None else fP
    _, Cf = _as_array(C, f, "C")
    if f is None:
        raise InputError("bandwidth needs a frequency grid f_hz")
    return np.asarray(f, float), Pf @ Cf


def bandwidth(P, C, f_hz=None, *, mode: str = "diagonal", refine: bool = True,
              extend: bool = True) -> np.ndarray:
    """Closed-loop bandwidth(s) per Definition 20 (thesis (6.1)).

    Parameters
    ----------
    P, C : LTI, FRF or ndarray (see :func:`four_block`)
    f_hz : array_like, optional
        Search grid (default: FRF grid or the benchmark grid).
    mode : {"diagonal", "sv"}
        ``"diagonal"``: f_bw,i is the smallest f with |P_ii C_ii| = 1 (decoupled loops);
        ``"sv"``: smallest f with sigma_i(P C) = 1 (sigma_i descending).
    refine : bool
        For LTI P and C, refine each crossing between grid points by Brent's method on the
        exact response (a dense solve per point; to about 1e-13 relative).
    extend : bool
        For LTI P and C, also search four decades below the grid (the smallest crossing
        may lie below it, e.g. for fBW near the grid start).

    Returns
    -------
    f_bw : ndarray, shape (n,)
        Bandwidth per loop in Hz; ``nan`` where the loop gain does not cross 1 on the
        (extended) grid.

    Notes
    -----
    The crossing is located on the grid from the vectorized response
    (:func:`rcrid.frf.freqresp`, accurate to about 1e-5 relative) and then refined on the
    exact response. A crossing that lies on a grid line (e.g. C_exp, whose gain sets
    ``|P_ii C_ii| = 1`` at 0.85 fBW, on the 0.1 Hz line grid of a closed-loop experiment)
    has a grid value of 1 up to that accuracy, so the exact value can fall on the other side
    of 1: the bracket is therefore re-established on the exact values at the lines around
    the grid crossing (the first sign change is taken). If the exact values show no sign
    change there, the loop gain touches 1 without crossing and the line closest to 1 is
    returned. ``"diagonal"`` applies to decoupled square loops (e.g. the reticle block
    z/Rx/Ry of ``Ty P Tu``): each loop's bandwidth is that of its diagonal loop gain.
    """
    if mode not in ("diagonal", "sv"):
        raise InputError(f"mode must be 'diagonal' or 'sv', got {mode!r}")
    if f_hz is None:
        f_hz = _default_grid(P, C)
    f, L = _loop_values(P, C, np.asarray(f_hz, float))
    lti = _is_lti(P) and _is_lti(C)
    if lti and extend:
        # the smallest crossing may lie below the grid: prepend four decades (LTI only)
        f_lo = np.geomspace(f[0] * 1e-4, f[0], 201)[:-1]
        L = np.concatenate([freqresp(P, f_lo) @ freqresp(C, f_lo), L])
        f = np.concatenate([f_lo, f])

    def qvals(Lk):
        if mode == "diagonal":
            return np.abs(np.diagonal(Lk, axis1=-2, axis2=-1))
        return np.linalg.svd(Lk, compute_uv=False)

    q = qvals(L)  # (N, n)
    n = q.shape[1]
    out = np.full(n, np.nan)
    for i in range(n):
        above = q[:, i] >= 1
        idx = np.flatnonzero(above[:-1] != above[1:])
        if q[0, i] == 1:
            out[i] = f[0]
            continue
        if idx.size == 0:
            continue
        k = idx[0]
        if lti and refine:
            out[i] = _refine_crossing(P, C, f, k, lambda Lm, i=i: qvals(Lm)[i])
        else:  # log-log interpolation of the crossing
            lo, hi = f[k], f[k + 1]
            a, b = np.log(q[k, i]), np.log(q[k + 1, i])
            t = a / (a - b)
            out[i] = float(np.exp(np.log(lo) + t * (np.log(hi) - np.log(lo))))
    return out


def _point_response(X, f: float) -> np.ndarray:
    """Response of an LTI system at one frequency by a dense LU solve (backward stable)."""
    if isinstance(X, control.TransferFunction):
        return freqresp(X, [f])[0]
    A, B, Cm, D = ss_matrices(X)
    if A.shape[0] == 0:
        return D.astype(complex)
    dt = X.dt
    z = 2j * np.pi * f if dt is None or dt == 0 else np.exp(2j * np.pi * f * float(dt))
    return Cm @ np.linalg.solve(z * np.eye(A.shape[0]) - A, B) + D


def _refine_crossing(P, C, f, k, qfun) -> float:
    """The smallest crossing of ``q = 1`` near the grid crossing between ``f[k]`` and
    ``f[k + 1]``, by Brent's method on the exact loop response (see :func:`bandwidth`)."""
    from scipy.optimize import brentq

    def g(lf):
        fm = float(np.exp(lf))
        return float(np.log(qfun(_point_response(P, fm) @ _point_response(C, fm))))

    # The grid values come from the vectorized response, accurate to about 1e-5 relative;
    # a crossing on a grid line (|L| = 1 at that line up to that accuracy) can fall on the
    # other side of 1 under the exact evaluation. Re-bracket with the exact values on the
    # lines around the grid crossing, and take the first sign change among them.
    pts = f[max(k - 1, 0): min(k + 2, f.size - 1) + 1]
    lp = np.log(pts)
    vals = np.array([g(x) for x in lp])
    for j in range(pts.size - 1):
        if vals[j] == 0.0:
            return float(pts[j])
        if (vals[j] >= 0) != (vals[j + 1] >= 0):
            if vals[j + 1] == 0.0:
                return float(pts[j + 1])
            return float(np.exp(brentq(g, lp[j], lp[j + 1], xtol=1e-14, rtol=1e-13)))
    # no sign change under the exact evaluation: the loop gain touches 1 there (within the
    # grid's accuracy) without crossing; the touching point is the closest line
    return float(pts[int(np.argmin(np.abs(vals)))])


def _integrators_lti(X) -> int:
    """Number of poles at s = 0 (z = 1) of an LTI system: eigenvalues within 1e-5 of the
    spectral radius of the origin. A rigid-body Jordan block splits into +-sqrt(eps ||A||)
    in floating point (about 1e-8 relative), far inside this tolerance."""
    S = _ss(X, "system")
    if S.nstates == 0:
        return 0
    lam = np.linalg.eigvals(np.asarray(S.A, float))
    if S.isctime():
        scale = max(1e-300, float(np.max(np.abs(lam))))
        return int(np.sum(np.abs(lam) <= 1e-5 * scale))
    return int(np.sum(np.abs(lam - 1) <= 1e-5))


def _integrators_frf(f, H, tol, what):
    """Order of the pole at 0 of det H from the low-frequency log-log slope."""
    d = np.abs(np.linalg.det(H[:3]))
    if np.any(d == 0):
        raise InputError(f"det {what} is zero at the lowest lines; pass n_integrators")
    slope = float(np.polyfit(np.log(f[:3]), np.log(d), 1)[0])
    m = int(round(-slope))
    if abs(-slope - m) > tol or m < 0:
        raise InputError(
            f"cannot infer the number of integrators of {what} from its low-frequency slope "
            f"{slope:.3f} (not near an integer); pass n_integrators"
        )
    return m


def _extrapolate_low(f, H, f_lo, tol, what):
    """Continue FRF data below f_min by its low-frequency asymptote.

    Square MIMO data whose determinant falls with an integer slope ``n k`` (``n`` channels,
    e.g. ``k = 2`` for the rigid-body line of a decoupled motion system) are continued as
    one matrix, ``H(f) = H(f_min) (f_min / f)^k``: the small coupling entries keep their
    ratio to the diagonal. (Their own slopes at the lowest lines are those of weak,
    often noisy couplings; continuing each of them with its own power law would let them
    outgrow the diagonal within a few decades.) Otherwise entry by entry:
    ``H_ij(f) = H_ij(f_min) (f_min / f)^m_ij``, ``m_ij`` the integer log-log slope at the
    lowest lines. A real-rational asymptote ``c s^-m`` has a constant phase.
    """
    n = H.shape[1]
    if n > 1 and H.shape[2] == n:
        d = np.abs(np.linalg.det(H[:3]))
        if np.all(d > 0):
            k = -float(np.polyfit(np.log(f[:3]), np.log(d), 1)[0]) / n
            if abs(k - round(k)) <= tol / n:
                return H[0][None] * ((f[0] / f_lo) ** round(k))[:, None, None]
    H3 = H[:3]
    mag = np.abs(H3)
    big = mag[0] > 1e-8 * max(float(mag[0].max()), np.finfo(float).tiny)
    out = np.zeros((f_lo.size,) + H.shape[1:], complex)
    lf = np.log(f[:3])
    for i, j in zip(*np.nonzero(big), strict=True):
        slope = float(np.polyfit(lf, np.log(mag[:, i, j]), 1)[0])
        m = int(round(-slope))
        if abs(slope + m) > tol:
            raise InputError(
                f"{what}[{i},{j}] has the non-integer low-frequency slope {slope:.3f}: the data "
                "do not start in their asymptotic (integrator or static) region; lower f_min "
                "or pass n_integrators and check stability on the state-space model"
            )
        out[:, i, j] = H[0, i, j] * (f[0] / f_lo) ** m
    return out


def check_nyquist(P, C, f_hz=None, *, n_unstable: int = 0, n_integrators: int | None = None,
                  tol: float = 0.25) -> int:
    """Generalized Nyquist test of the loop L = P C on FRF data.

    The closed loop is stable iff g(s) = det(I + L(s)) encircles the origin ``n_unstable``
    times counter-clockwise along the Nyquist contour (up the imaginary axis, indented to
    the right around the open-loop poles at s = 0, closed through the right half-plane).
    With m the order of the pole of g at 0 (the number of open-loop integrators) and theta
    the continuous phase of g(j w), conjugate symmetry gives the total phase change

        2 (theta(inf) - theta(0+)) - m pi  =  2 pi (n_unstable - Z),

    Z the number of closed-loop poles in the closed right half-plane. From data on
    [f_min, f_max]:

    * ``theta(0+)``: near s = 0, g ~ c s^-m with c real, so theta(0+) = arg c - m pi/2 is
      the value of that form closest to theta(f_min) (requires the phase at f_min to be
      within pi/2 of its asymptote);
    * ``theta(inf)``: if sigma_max(L) < 1 from f_max on (checked at f_max, assumed beyond:
      the loop has rolled off), every eigenvalue of I + L stays in the disc |z - 1| < 1, so
      theta(inf) = theta(f_max) - sum_i arg(1 + lambda_i(L(f_max))) + sum_i arg(1 +
      lambda_i(L(inf))), with L(inf) = 0 for strictly proper data (D_P D_C for LTI P, C);
    * m: declared (``n_integrators``), else counted for LTI P or C (eigenvalues at 0) and,
      for FRF data, from the low-frequency log-log slope of |det P| (or |det C|).

    To reach the low-frequency asymptote, the loop is continued three decades below the
    grid: LTI parts exactly, FRF data by their power-law asymptote (each entry's integer
    log-log slope at the lowest lines, constant phase), which assumes the data start in
    the asymptotic region (e.g. the rigid-body line of a motion system). Two LTI parts are
    also evaluated three decades above the grid. The grid must be dense enough that the
    phase of g changes by less than pi between lines.

    Parameters
    ----------
    P, C : FRF, ndarray (N, ny, nu)/(N, nu, ny) or LTI (with ``f_hz``)
    n_unstable : int
        Declared number of open-loop poles in the open right half-plane (P and C together).
    n_integrators : int, optional
        Order of the pole of det(I + L) at s = 0 (number of open-loop integrators).

    Returns
    -------
    int
        The number of counter-clockwise encirclements found (equals ``n_unstable``).

    Raises
    ------
    StabilityError
        If the encirclement count differs from ``n_unstable`` (closed loop unstable) or the
        curve passes through the origin.
    InputError
        If the data cannot decide (loop gain not below 1 at f_max, low-frequency phase far
        from its asymptote, grid too coarse, integrators not inferable).
    """
    if int(n_unstable) != n_unstable or n_unstable < 0:
        raise InputError(f"n_unstable must be a non-negative integer, got {n_unstable!r}")
    if f_hz is None:
        f_hz = P.f_hz if isinstance(P, FRF) else (C.f_hz if isinstance(C, FRF) else None)
    if f_hz is None:
        raise InputError("check_nyquist needs a frequency grid f_hz")
    f = np.asarray(f_hz, float)
    if f.size < 3:
        raise InputError("the Nyquist test needs at least 3 frequency lines")
    both_lti = _is_lti(P) and _is_lti(C)
    f_data = f
    if both_lti:
        f = np.concatenate([np.geomspace(f[0] * 1e-3, f[0], 300)[:-1], f,
                            np.geomspace(f[-1], f[-1] * 1e3, 300)[1:]])
        f, L = _loop_values(P, C, f)
    else:
        # three decades below f_min: LTI parts exactly, data by its power-law asymptote
        f_lo = np.geomspace(f[0] * 1e-3, f[0], 300)[:-1]
        parts = []
        for X, what in ((P, "P"), (C, "C")):
            _, Xf = _as_array(X, f, what)
            Xlo = freqresp(X, f_lo) if _is_lti(X) else _extrapolate_low(f, Xf, f_lo, tol, what)
            parts.append(np.concatenate([Xlo, Xf]))
        f = np.concatenate([f_lo, f])
        if parts[0].shape[2] != parts[1].shape[1] or parts[0].shape[1] != parts[1].shape[2]:
            raise InputError(f"P is {parts[0].shape[1:]} but C is {parts[1].shape[1:]}")
        L = parts[0] @ parts[1]
    n = L.shape[1]
    g = np.linalg.det(np.eye(n)[None] + L)
    if np.any(np.abs(g) < 1e-9):
        k = int(np.argmin(np.abs(g)))
        raise StabilityError(
            f"det(I + L) passes through the origin at {f[k]:.6g} Hz: closed-loop pole on the "
            "imaginary axis"
        )
    ph = np.unwrap(np.angle(g))
    if np.any(np.abs(np.diff(ph)) > np.pi * 0.9):
        raise InputError("the grid is too coarse for the Nyquist test (phase jumps near pi)")
    # m: number of integrators
    if n_integrators is not None:
        m = int(n_integrators)
    else:
        m = 0
        for X, what in ((P, "P"), (C, "C")):
            if _is_lti(X):
                m += _integrators_lti(X)
            else:
                _, Xf = _as_array(X, f_data, what)
                m += _integrators_frf(f_data, Xf, tol, what)
    # low end: asymptote arg c - m pi/2 with c real
    k0 = np.round((ph[0] + m * np.pi / 2) / np.pi)
    th0 = k0 * np.pi - m * np.pi / 2
    if abs(ph[0] - th0) > 0.45 * np.pi:
        raise InputError(
            f"the phase of det(I + L) at f_min = {f[0]:.4g} Hz is {abs(ph[0] - th0):.2f} rad "
            "from its low-frequency asymptote: lower f_min or declare n_integrators correctly"
        )
    # high end: the loop must have rolled off
    Lmax = L[-1]
    smax = float(np.linalg.norm(Lmax, 2))
    if smax >= 1:
        raise InputError(
            f"the loop gain sigma_max(L) = {smax:.3g} at f_max = {f[-1]:.4g} Hz is not below 1: "
            "the data do not show the loop rolling off; extend the grid"
        )
    L_inf = np.zeros((n, n))
    if both_lti:
        L_inf = np.asarray(_ss(P, "P").D, float) @ np.asarray(_ss(C, "C").D, float)
    th_inf = (ph[-1] - np.sum(np.angle(1 + np.linalg.eigvals(Lmax)))
              + np.sum(np.angle(1 + np.linalg.eigvals(L_inf))))
    total = 2 * (th_inf - th0) - m * np.pi
    ccw = total / (2 * np.pi)
    ccw_int = int(round(ccw))
    if abs(ccw - ccw_int) > 0.05:  # pragma: no cover - guarded by the checks above
        raise InputError(f"encirclement count {ccw:.3f} is not an integer")
    Z = int(n_unstable) - ccw_int
    if Z != 0:
        raise StabilityError(
            f"generalized Nyquist: det(I + L) makes {ccw_int} counter-clockwise encirclement(s) "
            f"of the origin but {int(n_unstable)} open-loop unstable pole(s) were declared: "
            f"{Z} closed-loop pole(s) in the right half-plane"
        )
    return ccw_int


def modulus_margin(P, C) -> tuple[float, float]:
    """``1 / ||S||_inf`` of the loop (P, C) and the frequency (Hz) of the sensitivity peak.

    The norm is the exact H-infinity norm (:func:`rcrid.closedloop.hinf_norm`); for a MIMO
    loop the larger of the output-sensitivity and input-sensitivity norms is used. An
    unstable loop has margin 0.
    """
    from rcrid.lti import ss_matrices

    T = four_block_ss(P, C)
    ny, nu = P.noutputs, P.ninputs
    A, B, Cm, D = ss_matrices(T)
    # inputs [r2; r1], outputs [y; u]: T_y,r2 = P C (I + P C)^-1, so S_o = I - T_y,r2;
    # T_u,r1 = (I + C P)^-1 = S_i
    So = control.ss(A, B[:, :ny], -Cm[:ny], np.eye(ny) - D[:ny, :ny], T.dt)
    Si = control.ss(A, B[:, ny:], Cm[ny:], D[ny:, ny:], T.dt)
    best = (-1.0, float("nan"))
    for S in ((So,) if ny == nu == 1 else (So, Si)):
        g, f = hinf_norm(S)
        if g > best[0]:
            best = (float(g), float(f))
    g, f = best
    return (0.0 if not np.isfinite(g) else 1.0 / g), f
