"""Closed-loop maps and criteria: four-block T(P, C) (2.1), J(P, C) (2.2)/(6.7), bandwidth
(Definition 20) and stability checks.

Sign convention (thesis Fig. 2.1): ``u = r1 + C (r2 - y)``, ``y = P u``, so that

    T(P, C) : [r2; r1] -> [y; u] = [P; I] (I + C P)^-1 [C  I].
"""

from __future__ import annotations

from dataclasses import dataclass

import control
import numpy as np

from rcrid.errors import InputError, StabilityError
from rcrid.frf import FRF, benchmark_grid, freqresp

__all__ = [
    "Criterion",
    "bandwidth",
    "check_closed_loop_stable",
    "check_nyquist",
    "criterion_J",
    "four_block",
    "four_block_ss",
    "hinf_norm",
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

    States ``[xP; xC]``, inputs ``[r2; r1]``, outputs ``[y; u]``.
    """
    P = _ss(P, "P")
    C = _ss(C, "C")
    ny, nu = P.noutputs, P.ninputs
    if (C.noutputs, C.ninputs) != (nu, ny):
        raise InputError(f"C must be {nu}x{ny} (nu x ny) for a {ny}x{nu} plant, got "
                         f"{C.noutputs}x{C.ninputs}")
    if P.dt != C.dt and not (P.isctime() and C.isctime()):
        raise InputError(f"P and C have different sample times ({P.dt} vs {C.dt})")
    Ap, Bp, Cp, Dp = (np.asarray(x, float) for x in (P.A, P.B, P.C, P.D))
    Ac, Bc, Cc, Dc = (np.asarray(x, float) for x in (C.A, C.B, C.C, C.D))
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

    Returns the closed-loop poles; raises :class:`StabilityError` listing the unstable or
    marginally stable ones (real part >= -margin, or |z| >= 1 - margin for discrete time).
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


def hinf_norm(sys, tol: float = 1e-10):
    """Exact H-infinity norm and peak frequency in Hz (SLICOT AB13DD, Bruinsma-Steinbuch).

    ``sys`` must be stable; for an unstable or marginally stable system ``inf`` is returned.
    """
    import slycot

    S = _ss(sys, "sys")
    if S.nstates:
        poles = np.linalg.eigvals(S.A)
        if np.any(_unstable(poles, S.dt, 1e-12 * max(1.0, np.abs(poles).max()))):
            return np.inf, np.nan
    if S.nstates == 0:
        return float(np.linalg.norm(S.D, 2)), 0.0
    dico = "C" if S.isctime() else "D"
    n, m, p = S.nstates, S.ninputs, S.noutputs
    gpeak, fpeak = slycot.ab13dd(dico, "I", "S", "D", n, m, p, S.A, np.eye(n), S.B, S.C, S.D, tol)
    gpeak, wpk = float(np.asarray(gpeak).ravel()[0]), float(np.asarray(fpeak).ravel()[0])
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
        exact response (to about 1e-13 relative).
    extend : bool
        For LTI P and C, also search four decades below the grid (the smallest crossing
        may lie below it, e.g. for fBW near the grid start).

    Returns
    -------
    f_bw : ndarray, shape (n,)
        Bandwidth per loop in Hz; ``nan`` where the loop gain does not cross 1 on the
        (extended) grid.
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
        lo, hi = f[k], f[k + 1]
        if lti and refine:
            from scipy.optimize import brentq

            def g(lf, i=i):
                fm = np.exp(lf)
                Lm = freqresp(P, [fm])[0] @ freqresp(C, [fm])[0]
                return float(np.log(qvals(Lm)[i]))

            out[i] = float(np.exp(brentq(g, np.log(lo), np.log(hi), xtol=1e-14, rtol=1e-13)))
        else:  # log-log interpolation of the crossing
            a, b = np.log(q[k, i]), np.log(q[k + 1, i])
            t = a / (a - b)
            out[i] = float(np.exp(np.log(lo) + t * (np.log(hi) - np.log(lo))))
    return out


def check_nyquist(P, C, f_hz=None, *, n_unstable: int = 0, n_integrators: int | None = None,
                  tol: float = 0.25) -> int:
    """Generalized Nyquist test of the loop L = P C on FRF data.

    The closed loop is stable iff det(I + L(s)) encircles the origin ``n_unstable`` times
    counter-clockwise along the Nyquist contour (indented to the right around the open-loop
    poles at s = 0). From data on 0 < f_min..f_max: by conjugate symmetry the phase change
    on the full contour is ``2 * dphi - m pi``, with dphi the continuous phase change of
    det(I + L) from f_min to f_max and m the order of its pole at s = 0, which is estimated
    from the low-frequency log-log slope of |det(I + L)| unless ``n_integrators`` is given.
    Assumes f_min lies below and f_max above all dynamics (det(I+L) -> det(I+L(inf)) with no
    further winding), and a grid dense enough that the phase does not jump by more than pi
    between lines.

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
    """
    if int(n_unstable) != n_unstable or n_unstable < 0:
        raise InputError(f"n_unstable must be a non-negative integer, got {n_unstable!r}")
    if f_hz is None:
        f_hz = P.f_hz if isinstance(P, FRF) else (C.f_hz if isinstance(C, FRF) else None)
    f, L = _loop_values(P, C, None if f_hz is None else np.asarray(f_hz, float))
    if f.size < 3:
        raise InputError("the Nyquist test needs at least 3 frequency lines")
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
    if n_integrators is None:
        slope = (np.log(np.abs(g[1])) - np.log(np.abs(g[0]))) / (np.log(f[1]) - np.log(f[0]))
        m = int(round(-slope))
        if abs(-slope - m) > tol or m < 0:
            raise InputError(
                f"cannot infer the number of integrators from the low-frequency slope "
                f"{slope:.3f} of det(I+L); pass n_integrators"
            )
    else:
        m = int(n_integrators)
    total = 2 * (ph[-1] - ph[0]) - m * np.pi
    # phase change along the (clockwise) contour is -2 pi (Z - P_ol) -> ccw encirclements
    ccw = total / (2 * np.pi)
    # the clockwise D-contour maps to counter-clockwise encirclements N_ccw = P_ol - Z
    # total phase change along clockwise contour = 2 pi (P_ol - Z)... with our orientation
    # (upwards along jw, indentation to the right), Z = P_ol - ccw.
    ccw_int = int(round(ccw))
    if abs(ccw - ccw_int) > 0.1:
        raise InputError(
            f"encirclement count {ccw:.3f} is not an integer: the grid does not cover the "
            "dynamics (f_min too high or f_max too low)"
        )
    Z = int(n_unstable) - ccw_int
    if Z != 0:
        raise StabilityError(
            f"generalized Nyquist: det(I + L) makes {ccw_int} counter-clockwise encirclement(s) "
            f"of the origin but {int(n_unstable)} open-loop unstable pole(s) were declared: "
            f"{Z} closed-loop pole(s) in the right half-plane"
        )
    return ccw_int
