"""Skewed structured singular value for one full uncertainty block plus one performance block.

The structure is that of the robust-control-relevant model set (thesis Definition 23,
(6.15)-(6.17)), with gamma absorbed in ``M`` so that the uncertainty ball is the unit ball.
:func:`skewed_mu` gives upper and lower bounds per frequency (method in its Notes),
:func:`skewed_mu_peak` the refined peak over frequency and :func:`certify_mu` a bound that
holds at every frequency.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from rcrid.errors import InputError

__all__ = [
    "SkewMuResult",
    "PeakResult",
    "skewed_mu",
    "fu",
    "scaled_norm_min_d",
    "skewed_mu_peak",
    "lightly_damped_frequencies",
    "refine_local_maxima",
    "Certificate",
    "certify_mu",
]

_GOLD = (np.sqrt(5.0) - 1.0) / 2.0


# --------------------------------------------------------------------------------------------
# small batched linear-algebra helpers
# --------------------------------------------------------------------------------------------
def _herm(X: np.ndarray) -> np.ndarray:
    return np.conj(np.swapaxes(X, -1, -2))


def _lmax_herm(H: np.ndarray) -> np.ndarray:
    """Largest eigenvalue of a batch of Hermitian matrices (..., n, n) (closed form n <= 2)."""
    n = H.shape[-1]
    if n == 1:
        return H[..., 0, 0].real.copy()
    if n == 2:
        a = H[..., 0, 0].real
        d = H[..., 1, 1].real
        b = H[..., 0, 1]
        return 0.5 * (a + d) + np.sqrt(0.25 * (a - d) ** 2 + (b.real**2 + b.imag**2))
    return np.linalg.eigvalsh(0.5 * (H + _herm(H)))[..., -1]


def _smax(F: np.ndarray) -> np.ndarray:
    """Largest singular value of a batch (..., m, n) via the smaller Gram matrix."""
    if F.shape[-2] <= F.shape[-1]:
        g = F @ _herm(F)
    else:
        g = _herm(F) @ F
    return np.sqrt(np.maximum(_lmax_herm(g), 0.0))


def _check_blocks(M: np.ndarray, nq: int, np_: int) -> np.ndarray:
    M = np.asarray(M)
    if M.ndim == 2:
        M = M[None]
    if M.ndim != 3:
        raise InputError(f"M must have shape (N, rows, cols) or (rows, cols); got {M.shape}")
    if not (0 < nq < M.shape[1] and 0 < np_ < M.shape[2]):
        raise InputError(
            f"block sizes nq={nq}, np_={np_} do not fit M of shape {M.shape[1:]}: need "
            "0 < nq < rows and 0 < np_ < cols (one uncertainty and one performance block)"
        )
    if not np.all(np.isfinite(M)):
        raise InputError("M contains non-finite values (is the closed loop well posed?)")
    return M.astype(complex, copy=False)


def fu(M: np.ndarray, delta: np.ndarray, nq: int, np_: int) -> np.ndarray:
    """Upper LFT ``Fu(M, Delta) = M22 + M21 Delta (I - M11 Delta)^-1 M12``, batched.

    Parameters
    ----------
    M : ndarray, shape (N, nq + nz, np_ + nw)
    delta : ndarray, shape (N, np_, nq) or (np_, nq)
    nq, np_ : int
        Rows of M into the uncertainty and columns of M out of it.

    Returns
    -------
    ndarray, shape (N, nz, nw)
    """
    M = _check_blocks(M, nq, np_)
    delta = np.broadcast_to(np.asarray(delta, dtype=complex), (M.shape[0], np_, nq))
    M11, M12 = M[:, :nq, :np_], M[:, :nq, np_:]
    M21, M22 = M[:, nq:, :np_], M[:, nq:, np_:]
    eye = np.eye(nq)
    R = np.linalg.solve(eye - M11 @ delta, M12)
    return M22 + M21 @ (delta @ R)


# --------------------------------------------------------------------------------------------
# per-frequency skewed mu
# --------------------------------------------------------------------------------------------
@dataclass
class SkewMuResult:
    """Skewed-mu bounds per frequency.

    Attributes
    ----------
    upper, lower : ndarray (N,)
        Upper (D-scale) and lower (worst-case Delta) bounds of mu_s; ``inf`` where robust
        stability is lost (``sigma_max(M11) >= 1``).
    d : ndarray (N,)
        Optimal scaling ``d`` (``D = diag(d I, I)``) of the upper bound.
    delta : ndarray (N, np_, nq)
        Worst-case uncertainty (norm one) achieving ``lower``.
    """

    upper: np.ndarray
    lower: np.ndarray
    d: np.ndarray
    delta: np.ndarray

    @property
    def gap(self) -> np.ndarray:
        """Absolute gap ``upper - lower`` per frequency."""
        return self.upper - self.lower


class _Precomp:
    """Products of the blocks of M that the closed-form beta(t) needs."""

    def __init__(self, M: np.ndarray, nq: int, np_: int):
        self.M, self.nq, self.np_ = M, nq, np_
        M11, M12 = M[:, :nq, :np_], M[:, :nq, np_:]
        M21, M22 = M[:, nq:, :np_], M[:, nq:, np_:]
        self.A = M21 @ _herm(M21)
        self.B = M22 @ _herm(M22)
        self.C = M21 @ _herm(M11)
        self.E = M22 @ _herm(M12)
        self.F = M11 @ _herm(M11)
        self.G = M12 @ _herm(M12)
        N = M.shape[0]
        # robust stability: sigma_max(M11) < 1
        self.s11 = np.sqrt(np.maximum(_lmax_herm(self.F), 0.0))
        self.rs_ok = self.s11 < 1.0 - 1e-12
        # t_max: largest t with F + t G < I  (generalized eigenvalue via Cholesky)
        tmax = np.full(N, np.inf)
        ok = self.rs_ok
        if np.any(ok):
            Iq = np.eye(nq)
            L = np.linalg.cholesky(Iq - self.F[ok])
            Li = np.linalg.inv(L)
            H = Li @ self.G[ok] @ _herm(Li)
            lam = _lmax_herm(H)
            with np.errstate(divide="ignore"):
                tmax[ok] = np.where(lam > 0, 1.0 / np.maximum(lam, 1e-300), np.inf)
        self.tmax = tmax
        # natural scale of t (balances A/t against t*E G E-type terms)
        nA = np.trace(self.A, axis1=1, axis2=2).real
        nG = np.trace(self.G, axis1=1, axis2=2).real
        nB = np.trace(self.B, axis1=1, axis2=2).real + nA + 1e-300
        nE = np.maximum(nG * nB, 1e-300)
        self.tnat = np.sqrt(np.maximum(nA, 1e-300) / nE)

    def beta2(self, t: np.ndarray, idx: np.ndarray | None = None) -> np.ndarray:
        """beta(t)^2 for every frequency in ``idx`` (all if None); inf outside (0, t_max)."""
        sl = slice(None) if idx is None else idx
        A, B, C, E, F, G = (x[sl] for x in (self.A, self.B, self.C, self.E, self.F, self.G))
        tt = t[:, None, None]
        nq = self.nq
        S = np.eye(nq) - F - tt * G
        CE = C + tt * E
        if nq == 1:
            s = S[:, 0, 0].real
            good = s > 0
            sinv = np.where(good, 1.0 / np.where(good, s, 1.0), 0.0)
            K = (CE @ _herm(CE)) * sinv[:, None, None]
        else:
            good = np.ones(t.shape, bool)
            try:
                Lc = np.linalg.cholesky(S)
                Y = np.linalg.solve(Lc, _herm(CE))
                K = _herm(Y) @ Y
            except np.linalg.LinAlgError:
                ev = np.linalg.eigvalsh(S)[:, 0]
                good = ev > 0
                K = np.zeros_like(A)
                if np.any(good):
                    Lc = np.linalg.cholesky(S[good])
                    Y = np.linalg.solve(Lc, _herm(CE[good]))
                    K[good] = _herm(Y) @ Y
        H = (A + K) / tt + B
        val = _lmax_herm(H)
        val = np.where(good & (t > 0), np.maximum(val, 0.0), np.inf)
        return val


def skewed_mu(
    M: np.ndarray,
    nq: int,
    np_: int,
    n_golden: int = 64,
    n_power: int = 6,
) -> SkewMuResult:
    """Skewed-mu upper and lower bounds per frequency (vectorized).

    Parameters
    ----------
    M : ndarray, shape (N, nq + nz, np_ + nw) or (nq + nz, np_ + nw)
        Frequency response of the weighted closed loop with gamma absorbed in its first
        block row (so that the uncertainty ball is the unit ball).
    nq, np_ : int
        Number of rows of M feeding the uncertainty and number of columns driven by it
        (``Delta_u`` is ``np_ x nq``).
    n_golden : int
        Golden-section iterations on ``log d`` (64 shrink a bracket of width 70 to ~1e-11).
    n_power : int
        Power-type iterations that polish the lower bound.

    Returns
    -------
    SkewMuResult

    Notes
    -----
    The frequency response ``M(jw)`` of the weighted closed loop is partitioned as::

            [ q ]   [ M11  M12 ] [ p ]        p = Delta_u q,   sigma_max(Delta_u) <= 1
            [ z ] = [ M21  M22 ] [ w ]

    with ``q`` of dimension ``nq`` (the signal into the uncertainty), ``p`` of dimension
    ``np_`` (the signal out of it), ``w`` the performance inputs and ``z`` the performance
    outputs. The uncertainty size ``gamma`` is absorbed in ``M`` (the first block row of (6.12)
    carries it), so the uncertainty ball is the unit ball. The skewed-mu value is::

        mu_s(M) = max_{sigma_max(Delta_u) <= 1} sigma_max(Fu(M, Delta_u)),
        Fu(M, Delta_u) = M22 + M21 Delta_u (I - M11 Delta_u)^-1 M12.

    Upper bound (exact for this structure: two full complex blocks, so the D-scale bound
    equals mu). With ``Km = diag(I, I/beta)`` and ``D = diag(d I, I)``, ``mu_s <= beta`` iff
    there is ``d > 0`` with ``sigma_max(D Km M D^-1) <= 1``. Writing ``t = d**2`` and
    ``s = beta**-2`` this is the linear matrix inequality
    ``t M1^H M1 + s M2^H M2 <= diag(t I, I)`` (``M1``, ``M2`` the block rows), whose feasible
    set in ``(t, s)`` is convex. For fixed ``t`` the smallest ``beta`` follows in closed form
    (push-through identity)::

        beta(t)^2 = lambda_max( (A + (C + t E)(I - F - t G)^-1 (C + t E)^H) / t + B ),
        A = M21 M21^H, B = M22 M22^H, C = M21 M11^H, E = M22 M12^H, F = M11 M11^H, G = M12 M12^H,

    valid for ``0 < t < t_max`` (``sigma_max([M11, d M12]) < 1``). Because the feasible set is
    convex, ``beta(t)`` is quasi-convex, hence unimodal in ``log t``: a golden-section search on
    ``log d`` finds the optimum, and no separate bisection on ``beta`` is needed (the closed
    form *is* the bisection's limit). All of this is vectorized over frequencies.

    Lower bound. At the optimal ``d`` the scaled matrix ``X = D Km M D^-1`` has
    ``sigma_max(X) = 1``. Its top singular vectors (combined from the two largest ones when the
    maximum singular value is repeated, which is the non-smooth case) give a rank-one
    ``Delta_u`` of norm one, and ``sigma_max(Fu(M, Delta_u))`` is a lower bound. A few steps of
    a power-type fixed-point iteration ``Delta_u <- (L^H a)(R b)^H / norms`` polish it; the
    best value is kept.
    """
    M = _check_blocks(M, nq, np_)
    N = M.shape[0]
    pc = _Precomp(M, nq, np_)
    upper = np.full(N, np.inf)
    d = np.full(N, np.nan)
    ok = np.flatnonzero(pc.rs_ok)
    sel = None if ok.size == N else ok  # avoid fancy-index copies when all are stable
    if ok.size:
        tmax = pc.tmax[ok]
        finite = np.isfinite(tmax)
        with np.errstate(divide="ignore"):
            xhi = np.where(finite, np.log(np.where(finite, tmax, 1.0)) - 1e-13, 0.0)
        xnat = np.log(pc.tnat[ok])
        xhi = np.where(finite, xhi, xnat + 35.0)
        xlo = np.minimum(xhi - 1.0, xnat - 35.0)
        xlo = np.minimum(xlo, xhi - 70.0)
        a, b = xlo, xhi
        c = b - _GOLD * (b - a)
        e = a + _GOLD * (b - a)
        fc = pc.beta2(np.exp(c), sel)
        fe = pc.beta2(np.exp(e), sel)
        for _ in range(n_golden):
            left = fc <= fe  # minimum in [a, e]
            b = np.where(left, e, b)
            a = np.where(left, a, c)
            c_new = np.where(left, b - _GOLD * (b - a), e)
            e_new = np.where(left, c, a + _GOLD * (b - a))
            fneed = pc.beta2(np.exp(np.where(left, c_new, e_new)), sel)
            fc, fe = np.where(left, fneed, fe), np.where(left, fc, fneed)
            c, e = c_new, e_new
        x = np.where(fc <= fe, c, e)
        f = np.minimum(fc, fe)
        upper[ok] = np.sqrt(f)
        d[ok] = np.exp(0.5 * x)
    lower, delta = _lower_bound(M, nq, np_, upper, d, n_power)
    # the lower bound can never exceed the (exact) upper bound except by rounding
    lower = np.minimum(lower, upper)
    return SkewMuResult(upper=upper, lower=lower, d=d, delta=delta)


def _rank_one_delta(v1, u1):
    nv = np.linalg.norm(v1, axis=-1)
    nu_ = np.linalg.norm(u1, axis=-1)
    den = np.maximum(nv * nu_, 1e-300)
    return (v1[:, :, None] * np.conj(u1[:, None, :])) / den[:, None, None]


def _lower_bound(M, nq, np_, upper, d, n_power):
    N, nr, nc = M.shape
    delta = np.zeros((N, np_, nq), complex)
    lower = np.zeros(N)
    ok = np.isfinite(upper) & np.isfinite(d) & (upper > 0)
    # trivial lower bound with Delta = 0
    lower[:] = _smax(M[:, nq:, np_:])
    if not np.any(ok):
        return lower, delta
    Mo = M[ok]
    dd, bb = d[ok], upper[ok]
    rs = np.concatenate(
        [np.repeat(dd[:, None], nq, 1), np.repeat(1.0 / bb[:, None], nr - nq, 1)], 1
    )
    cs = np.concatenate([np.repeat(1.0 / dd[:, None], np_, 1), np.ones((dd.size, nc - np_))], 1)
    X = rs[:, :, None] * Mo * cs[:, None, :]
    U, s, Vh = np.linalg.svd(X)
    V = _herm(Vh)
    v = V[:, :, 0]
    # non-smooth optimum: combine the two leading right singular vectors so that
    # ||(Xv)_1|| = ||v_1|| (the stationarity condition of the D-scale)
    if min(nr, nc) >= 2:
        Va = V[:, :, :2]
        XV = X @ Va
        Hq = _herm(XV[:, :nq, :]) @ XV[:, :nq, :] - _herm(Va[:, :np_, :]) @ Va[:, :np_, :]
        lam, Q = np.linalg.eigh(Hq)
        indef = (lam[:, 0] < 0) & (lam[:, 1] > 0) & (s[:, 1] > s[:, 0] * (1 - 1e-6))
        cvec = Q[:, :, 0] * np.sqrt(np.maximum(lam[:, 1:2], 0)) + Q[:, :, 1] * np.sqrt(
            np.maximum(-lam[:, 0:1], 0)
        )
        cvec /= np.maximum(np.linalg.norm(cvec, axis=1, keepdims=True), 1e-300)
        vmix = (Va @ cvec[:, :, None])[:, :, 0]
        v = np.where(indef[:, None], vmix, v)
    u = (X @ v[:, :, None])[:, :, 0]
    dl = _rank_one_delta(v[:, :np_], u[:, :nq])
    best_val = _smax(fu(Mo, dl, nq, np_))
    best_dl = dl
    # power-type polish where the construction left a gap: Delta <- (L^H a)(R b)^H / norms
    need = np.flatnonzero(best_val < bb * (1 - 1e-13))
    if need.size == 0 or n_power == 0:
        lower[ok] = np.maximum(lower[ok], best_val)
        delta[ok] = best_dl
        return lower, delta
    Mo_all, best_all, dl_all = Mo, best_val, best_dl
    Mo, best_val, best_dl = Mo[need], best_val[need], best_dl[need]
    M11, M12 = Mo[:, :nq, :np_], Mo[:, :nq, np_:]
    M21 = Mo[:, nq:, :np_]
    Iq, Ip = np.eye(nq), np.eye(np_)
    cur = best_dl
    for _ in range(n_power):
        R = np.linalg.solve(Iq - M11 @ cur, M12)
        L = M21 @ np.linalg.inv(Ip - cur @ M11)
        F = Mo[:, nq:, np_:] + M21 @ (cur @ R)
        Uf, sf, Vfh = np.linalg.svd(F)
        a = Uf[:, :, 0]
        b = np.conj(Vfh[:, 0, :])
        ell = (_herm(L) @ a[:, :, None])[:, :, 0]
        r = (R @ b[:, :, None])[:, :, 0]
        cur = _rank_one_delta(ell, r)
        val = _smax(fu(Mo, cur, nq, np_))
        imp = val > best_val
        best_val = np.where(imp, val, best_val)
        best_dl = np.where(imp[:, None, None], cur, best_dl)
    best_all[need] = best_val
    dl_all[need] = best_dl
    del Mo_all
    lower[ok] = np.maximum(lower[ok], best_all)
    delta[ok] = dl_all
    return lower, delta


def scaled_norm_min_d(
    M: np.ndarray, nq: int, np_: int, beta: float, n_golden: int = 60
) -> tuple[np.ndarray, np.ndarray]:
    """Per frequency ``min_d sigma_max(D Km M D^-1)`` with ``Km = diag(I, I/beta)`` (D-step).

    ``log sigma_max(e^X M e^-X)`` is convex in the diagonal ``X``, so a golden-section search on
    ``log d`` is exact.

    Returns
    -------
    sigma : ndarray (N,)
        Minimized maximum singular value.
    d : ndarray (N,)
        Minimizing scaling ``d`` (``D = diag(d I_nq, I)`` on the left, ``diag(d I_np, I)`` on the
        right).
    """
    M = _check_blocks(M, nq, np_)
    if not (beta > 0 and np.isfinite(beta)):
        raise InputError(f"beta must be positive and finite, got {beta}")
    N, nr, nc = M.shape
    Mk = M.copy()
    Mk[:, nq:, :] /= beta
    # unitary-invariant reduction: work with the Gram blocks
    M11, M12 = Mk[:, :nq, :np_], Mk[:, :nq, np_:]
    M21, M22 = Mk[:, nq:, :np_], Mk[:, nq:, np_:]

    def f(x):
        dd = np.exp(x)[:, None, None]
        X = np.concatenate(
            [np.concatenate([M11, dd * M12], 2), np.concatenate([M21 / dd, M22], 2)], 1
        )
        if nr <= nc:
            return _lmax_herm(X @ _herm(X))
        return _lmax_herm(_herm(X) @ X)

    s12 = np.linalg.norm(M12, ord=2, axis=(1, 2)) + 1e-300
    s21 = np.linalg.norm(M21, ord=2, axis=(1, 2)) + 1e-300
    xnat = 0.5 * np.log(s21 / s12)
    a, b = xnat - 25.0, xnat + 25.0
    c = b - _GOLD * (b - a)
    e = a + _GOLD * (b - a)
    fc, fe = f(c), f(e)
    for _ in range(n_golden):
        left = fc <= fe
        b = np.where(left, e, b)
        a = np.where(left, a, c)
        c_new = np.where(left, b - _GOLD * (b - a), e)
        e_new = np.where(left, c, a + _GOLD * (b - a))
        xneed = np.where(left, c_new, e_new)
        fneed = f(xneed)
        fc, fe = np.where(left, fneed, fe), np.where(left, fc, fneed)
        c, e = c_new, e_new
    x = np.where(fc <= fe, c, e)
    return np.sqrt(np.minimum(fc, fe)), np.exp(x)


# --------------------------------------------------------------------------------------------
# peak over frequency with grid refinement
# --------------------------------------------------------------------------------------------
@dataclass
class PeakResult:
    """Worst-case performance ``J_WC = max_w mu_s(M(jw))`` with its refined grid.

    Attributes
    ----------
    w : ndarray (N,)
        Final (refined, sorted) grid in rad/s.
    bounds : SkewMuResult
        Bounds on ``w``.
    peak_upper, peak_lower : float
        Upper and lower bound at the peak frequency; ``J_WC = peak_upper``.
    w_peak : float
        Peak frequency (rad/s).
    n_refine : int
        Refinement rounds used.
    converged : bool
        Whether the peak value converged to the requested tolerance.
    history : list of float
        Peak upper bound after each refinement round.
    """

    w: np.ndarray
    bounds: SkewMuResult
    peak_upper: float
    peak_lower: float
    w_peak: float
    n_refine: int
    converged: bool
    history: list = field(default_factory=list)
    certificate: Certificate | None = None
    certificate_band: Certificate | None = None

    @property
    def jwc(self) -> float:
        """Worst-case performance J_WC (the peak of the upper bound)."""
        return self.peak_upper

    @property
    def bound(self) -> float:
        """Certified upper bound of J_WC (the refined peak when no certificate was made)."""
        return self.certificate.bound if self.certificate is not None else self.peak_upper

    @property
    def rel_gap(self) -> float:
        """Relative gap of the bounds at the peak."""
        if not np.isfinite(self.peak_upper):
            return np.inf
        return (self.peak_upper - self.peak_lower) / max(self.peak_upper, 1e-300)

    @property
    def f_peak_hz(self) -> float:
        return self.w_peak / (2 * np.pi)


def lightly_damped_frequencies(
    poles: np.ndarray, wmin: float, wmax: float, zeta_max: float = 0.1, n_side: int = 4
) -> np.ndarray:
    """Extra grid points around lightly damped poles (rad/s).

    For each pole with damping ratio below ``zeta_max`` and natural frequency in
    ``[wmin, wmax]``, add points at ``wn * (1 + k * zeta)`` for ``k = -n_side..n_side``.
    """
    poles = np.asarray(poles, complex).ravel()
    wn = np.abs(poles)
    pts = []
    for p, w0 in zip(poles, wn, strict=True):
        if w0 <= 0 or not (wmin <= w0 <= wmax) or p.imag <= 0:
            continue
        zeta = -p.real / w0
        if zeta >= zeta_max:
            continue
        z = max(abs(zeta), 1e-6)
        k = np.arange(-n_side, n_side + 1)
        pts.append(w0 * np.sqrt(max(1 - 2 * z * z, 1e-12)) * (1 + 0.5 * k * z))
        pts.append(np.array([abs(p.imag)]))
    if not pts:
        return np.zeros(0)
    out = np.concatenate(pts)
    return out[(out >= wmin) & (out <= wmax)]


def skewed_mu_peak(
    mfun: Callable[[np.ndarray], np.ndarray],
    w: np.ndarray,
    nq: int,
    np_: int,
    poles: np.ndarray | None = None,
    rtol: float = 1e-7,
    max_rounds: int = 40,
    n_local: int = 3,
    n_zoom: int = 9,
    refine_all: bool = True,
) -> PeakResult:
    """Peak of skewed mu over frequency, refining the grid until the peak converges.

    Parameters
    ----------
    mfun : callable
        ``mfun(w) -> ndarray (len(w), nq + nz, np_ + nw)``: frequency response of M at the
        angular frequencies ``w`` (rad/s).
    w : ndarray (N,)
        Initial grid (rad/s), positive.
    nq, np_ : int
        Uncertainty block sizes, see :func:`skewed_mu`.
    poles : ndarray, optional
        Poles of M; lightly damped ones add grid points before the first evaluation.
    rtol : float
        Relative convergence tolerance on the peak value and the peak frequency bracket.
    max_rounds : int
        Maximum refinement rounds.
    n_local : int
        Number of local maxima refined in each round (guards against a second peak between
        grid points).
    n_zoom : int
        New points per local maximum per round.
    refine_all : bool
        Finally refine every local maximum of the upper bound by golden section in
        ``log w`` (:func:`refine_local_maxima`), not only the ``n_local`` largest.

    Returns
    -------
    PeakResult
    """
    w = np.asarray(w, float).ravel()
    if w.size < 3 or np.any(~np.isfinite(w)) or np.any(w <= 0):
        raise InputError("frequency grid must have >= 3 positive finite points (rad/s)")
    w = np.unique(w)
    if poles is not None and len(poles):
        w = np.unique(np.concatenate([w, lightly_damped_frequencies(poles, w[0], w[-1])]))
    res = skewed_mu(mfun(w), nq, np_)
    history = []
    converged = False
    rounds = 0
    for rounds in range(1, max_rounds + 1):  # noqa: B007
        up = res.upper
        if not np.all(np.isfinite(up)):
            break
        k0 = int(np.argmax(up))
        history.append(float(up[k0]))
        # candidate local maxima (largest first)
        locmax = np.flatnonzero(
            np.r_[True, up[1:] >= up[:-1]] & np.r_[up[:-1] >= up[1:], True]
        )
        locmax = locmax[np.argsort(up[locmax])[::-1]][:n_local]
        new = []
        for k in locmax:
            lo = w[max(k - 1, 0)]
            hi = w[min(k + 1, w.size - 1)]
            if hi / lo - 1 < rtol:
                continue
            new.append(np.geomspace(lo, hi, n_zoom + 2)[1:-1])
        bracket = w[min(k0 + 1, w.size - 1)] / w[max(k0 - 1, 0)] - 1
        if len(history) >= 2:
            change = abs(history[-1] - history[-2]) / max(history[-1], 1e-300)
            if change < rtol and bracket < 1e-4:
                converged = True
                break
        if not new:
            converged = True
            break
        wn = np.unique(np.concatenate(new))
        wn = wn[~np.isin(wn, w)]
        if wn.size == 0:
            converged = True
            break
        rn = skewed_mu(mfun(wn), nq, np_)
        w_all = np.concatenate([w, wn])
        order = np.argsort(w_all)
        w = w_all[order]
        res = SkewMuResult(
            upper=np.concatenate([res.upper, rn.upper])[order],
            lower=np.concatenate([res.lower, rn.lower])[order],
            d=np.concatenate([res.d, rn.d])[order],
            delta=np.concatenate([res.delta, rn.delta])[order],
        )
    if refine_all and max_rounds > 0:
        w, res = refine_local_maxima(mfun, w, res, nq, np_)
    k0 = int(np.argmax(res.upper))
    if not np.isfinite(res.upper[k0]):
        k0 = int(np.flatnonzero(~np.isfinite(res.upper))[0])
        converged = True
    return PeakResult(
        w=w,
        bounds=res,
        peak_upper=float(res.upper[k0]),
        peak_lower=float(res.lower[k0]),
        w_peak=float(w[k0]),
        n_refine=rounds,
        converged=converged,
        history=history,
    )


# --------------------------------------------------------------------------------------------
# every local maximum refined, and a certificate between grid points
# --------------------------------------------------------------------------------------------
def refine_local_maxima(mfun: Callable[[np.ndarray], np.ndarray], w: np.ndarray,
                        res: SkewMuResult, nq: int, np_: int, n_iter: int = 32,
                        max_peaks: int = 200) -> tuple[np.ndarray, SkewMuResult]:
    """Golden-section search in ``log w`` on every local maximum of the upper bound.

    Each local maximum ``k`` of ``res.upper`` on the grid ``w`` (that rises above a
    neighbour by more than rounding) is bracketed by its
    neighbours ``[w[k-1], w[k+1]]``; all brackets shrink together (one batched
    :func:`skewed_mu` call per iteration), ``n_iter = 32`` iterations reduce a bracket by
    ``0.618**32 = 2e-7`` of its log width. The evaluated points are merged into the grid.

    Returns
    -------
    w, res : the merged grid (sorted) and its bounds
    """
    up = res.upper
    if w.size < 3 or not np.all(np.isfinite(up)):
        return w, res
    c, lft, rgt = up[1:-1], up[:-2], up[2:]
    # local maxima that rise above a neighbour by more than rounding (a flat plateau, e.g.
    # towards DC, has nothing to refine)
    rise = (c > lft * (1 + 1e-10)) | (c > rgt * (1 + 1e-10))
    inner = np.flatnonzero((c >= lft) & (c >= rgt) & rise) + 1
    inner = inner[np.argsort(up[inner])[::-1]][:max_peaks]
    # maxima already resolved (bracket narrower than 1e-6 in log w, e.g. by the zoom rounds
    # of skewed_mu_peak) need no more points
    inner = inner[np.log(w[inner + 1] / w[inner - 1]) > 1e-6]
    if inner.size == 0:
        return w, res
    a, b = np.log(w[inner - 1]), np.log(w[inner + 1])
    # iterations to shrink the widest bracket to 1e-6 in log w (at most n_iter)
    n_iter = int(min(n_iter, np.ceil(np.log(1e-6 / np.max(b - a)) / np.log(_GOLD))))
    c = b - _GOLD * (b - a)
    e = a + _GOLD * (b - a)
    pts, vals = [], []

    def ev(x):
        r = skewed_mu(mfun(np.exp(x)), nq, np_)
        pts.append((np.exp(x), r))
        return r.upper

    fc, fe = ev(c), ev(e)
    for _ in range(n_iter):
        right = fc < fe  # maximum in [c, b]
        a = np.where(right, c, a)
        b = np.where(right, b, e)
        c_new = np.where(right, e, b - _GOLD * (b - a))
        e_new = np.where(right, a + _GOLD * (b - a), c)
        fneed = ev(np.where(right, e_new, c_new))
        fc, fe = np.where(right, fe, fneed), np.where(right, fneed, fc)
        c, e = c_new, e_new
    del vals
    w_all = np.concatenate([w] + [p[0] for p in pts])
    parts = [res] + [p[1] for p in pts]
    w_all, idx = np.unique(w_all, return_index=True)
    merged = SkewMuResult(
        upper=np.concatenate([p.upper for p in parts])[idx],
        lower=np.concatenate([p.lower for p in parts])[idx],
        d=np.concatenate([p.d for p in parts])[idx],
        delta=np.concatenate([p.delta for p in parts])[idx],
    )
    return w_all, merged


@dataclass
class Certificate:
    """Certified upper bound of ``sup_w mu_s(M(jw))`` over a frequency interval.

    Attributes
    ----------
    bound : float
        Certified upper bound: ``mu_s(M(jw)) <= bound`` for every ``w`` in ``[w_lo, w_hi]``.
    peak : float
        The largest value of the per-frequency upper bound found (attained at ``w_peak``).
    lower : float
        Best lower bound of mu_s found (a norm-one ``Delta_u`` achieving it).
    w_peak : float
        Frequency of ``peak`` (rad/s).
    w_lo, w_hi : float
        The frequency interval (rad/s; ``0`` and ``inf`` for all frequencies).
    n_scales : int
        Number of fixed D-scales (frequency intervals) the certificate uses.
    n_hamiltonian : int
        Hamiltonian eigenvalue problems solved.
    method : str
    """

    bound: float
    peak: float
    lower: float
    w_peak: float
    w_lo: float
    w_hi: float
    n_scales: int
    n_hamiltonian: int
    method: str = ("fixed D-scales per frequency interval; sigma_max(D Km M D^-1) < 1 on "
                   "each interval certified by the imaginary-axis eigenvalues of its "
                   "Hamiltonian (Boyd-Balakrishnan)")

    @property
    def gap(self) -> float:
        """Certified bound minus the best lower bound."""
        return self.bound - self.lower

    @property
    def rel_gap(self) -> float:
        return self.gap / max(abs(self.bound), 1e-300) if np.isfinite(self.bound) else np.inf

    def as_dict(self) -> dict:
        f = 1.0 / (2 * np.pi)
        return {"method": self.method, "bound": self.bound, "peak": self.peak,
                "lower": self.lower, "gap": self.gap, "rel_gap": self.rel_gap,
                "f_peak_hz": self.w_peak * f, "f_lo_hz": self.w_lo * f,
                "f_hi_hz": self.w_hi * f if np.isfinite(self.w_hi) else None,
                "n_scales": self.n_scales, "n_hamiltonian": self.n_hamiltonian}


def _scaled(A, B, C, D, nq, np_, d, beta):
    """Realization of ``diag(d I, I/beta) M diag(I/d, I)``."""
    rs = np.r_[np.full(nq, d), np.full(C.shape[0] - nq, 1.0 / beta)]
    cs = np.r_[np.full(np_, 1.0 / d), np.ones(B.shape[1] - np_)]
    return A, B * cs[None, :], rs[:, None] * C, rs[:, None] * D * cs[None, :]


def certify_mu(A, B, C, D, nq: int, np_: int, w: np.ndarray, res: SkewMuResult,
               w_lo: float = 0.0, w_hi: float = np.inf, margin: float = 1e-6,
               max_scales: int = 400, max_raise: int = 8) -> Certificate:
    """Certified bound of ``sup_{w_lo <= w <= w_hi} mu_s(M(jw))`` for a stable ``M``.

    ``M = (A, B, C, D)`` (inputs ``[p; w]``, outputs ``[q; z]``); ``w``, ``res``: the
    evaluated grid (rad/s) and its bounds (the seeds: their optimal D-scales).

    Notes
    -----
    With ``D = diag(d I, I)`` and ``Km = diag(I, I/beta)``, ``sigma_max(D Km M(jw) D^-1)
    < 1`` implies ``mu_s(M(jw)) < beta`` (the D-scale upper bound). For one fixed ``d`` the
    set of frequencies where it holds is a union of intervals whose ends are imaginary-axis
    eigenvalues of a Hamiltonian (:func:`rcrid.closedloop.unit_crossings`). Starting from
    ``beta = peak (1 + margin)`` the interval is covered greedily: pick the grid point
    nearest the log-centre of an uncovered piece, take its optimal ``d``, and mark the
    piece of its interval around that point as covered (the grid points inside are checked
    too, as a guard against a missed eigenvalue). If the optimal bound at a chosen point is
    not below ``beta``, the peak was missed: it is refined there (golden section in
    ``log w``) and the covering restarts with the new ``beta``. If ``max_scales`` does not
    suffice, ``margin`` is raised tenfold. The result is a bound valid at every frequency
    of the interval, not a sample.
    """
    from rcrid.closedloop import unit_crossings
    from rcrid.frf import ss_freqresp

    A, B, C, D = (np.asarray(x, float) for x in (A, B, C, D))
    inside = (w >= w_lo) & (w <= w_hi)
    if not np.any(inside):
        raise InputError("the certificate's interval contains no grid point")
    ws, up, lo, dd = w[inside], res.upper[inside], res.lower[inside], res.d[inside]
    if not np.all(np.isfinite(up)):
        k = int(np.flatnonzero(~np.isfinite(up))[0])
        return Certificate(np.inf, np.inf, float(lo[k]), float(ws[k]), w_lo, w_hi, 0, 0)

    def mu_at(x):
        r = skewed_mu(ss_freqresp(A, B, C, D, 1j * np.atleast_1d(x)), nq, np_)
        return r

    extra_w, extra = [], []
    if np.isinf(w_hi):  # the point at infinity: M(inf) = D
        r_inf = skewed_mu(D.astype(complex), nq, np_)
        inf_up, inf_lo = float(r_inf.upper[0]), float(r_inf.lower[0])
    else:
        inf_up = inf_lo = -np.inf
    kp = int(np.argmax(up))
    peak, w_peak = float(up[kp]), float(ws[kp])
    lower = float(np.max(lo))
    if inf_up > peak:
        peak, w_peak = inf_up, np.inf
    lower = max(lower, inf_lo)
    n_ham = 0
    for _ in range(max_raise):
        beta = peak * (1 + margin)
        todo = [(float(w_lo), float(w_hi))]
        n_sc = 0
        failed = None
        cache_d: dict[float, tuple] = {}
        while todo and n_sc < max_scales:
            a, b = todo.pop()
            # seed: grid point nearest the log-centre of [a, b] (else the centre itself)
            la = np.log(a) if a > 0 else np.log(ws[0]) - 3.0
            lb = np.log(b) if np.isfinite(b) else np.log(ws[-1]) + 3.0
            cen = 0.5 * (la + lb)
            cand = np.flatnonzero((ws >= a) & (ws <= b))
            if cand.size:
                j = cand[np.argmin(np.abs(np.log(ws[cand]) - cen))]
                x, ux, dx = float(ws[j]), float(up[j]), float(dd[j])
            else:
                x = float(np.exp(cen)) if b > a else float(a)
                x = min(max(x, a), b)
                r = mu_at(max(x, 1e-300)) if x > 0 else skewed_mu(
                    ss_freqresp(A, B, C, D, np.zeros(1, complex)), nq, np_)
                ux, dx = float(r.upper[0]), float(r.d[0])
                extra_w.append(x)
                extra.append(r)
                lower = max(lower, float(r.lower[0]))
            if not ux < beta or not np.isfinite(dx):
                failed = x
                break
            n_sc += 1
            key = dx
            if key not in cache_d:
                As, Bs, Cs_, Ds_ = _scaled(A, B, C, D, nq, np_, dx, beta)
                try:
                    cr = unit_crossings(As, Bs, Cs_, Ds_)
                except np.linalg.LinAlgError:  # sigma(D) = 1: no interval from this d
                    cr = np.array([x])
                if np.linalg.norm(Ds_, 2) >= 1:  # not below 1 at infinity with this d
                    cr = np.r_[cr, np.inf]
                n_ham += 1
                cache_d[key] = (cr, (As, Bs, Cs_, Ds_))
            cr, sc = cache_d[key]
            below = cr[cr < x]
            above = cr[cr > x]
            lo_c = float(below.max()) if below.size else 0.0
            hi_c = float(above.min()) if above.size else np.inf
            if np.any(cr == x):  # the seed itself is a candidate: no interval from it
                lo_c = hi_c = x
            # guard: grid points claimed covered must satisfy the strict bound
            g = np.flatnonzero((ws > lo_c) & (ws < hi_c) & (ws >= a) & (ws <= b))
            if g.size:
                Mg = ss_freqresp(sc[0], sc[1], sc[2], sc[3], 1j * ws[g])
                sg = np.linalg.norm(Mg, 2, axis=(1, 2))
                bad = g[sg >= 1]
                if bad.size:
                    lo_c = max(lo_c, float(ws[bad[ws[bad] < x]].max()) if np.any(ws[bad] < x)
                               else lo_c)
                    hi_c = min(hi_c, float(ws[bad[ws[bad] > x]].min()) if np.any(ws[bad] > x)
                               else hi_c)
            if hi_c <= lo_c:  # degenerate: certify the point itself (ux < beta there)
                if b > a:
                    # split the piece at x and go on (x is covered pointwise)
                    if x > a:
                        todo.append((a, x * (1 - 1e-12)))
                    if x < b:
                        todo.append((x * (1 + 1e-12), b))
                continue
            if lo_c > a:
                todo.append((a, lo_c))
            if hi_c < b:
                todo.append((hi_c, b))
        if failed is not None:
            # the covering found a point above beta: refine the peak there and restart
            xs = np.exp(np.linspace(np.log(failed) - 0.05, np.log(failed) + 0.05, 21)) \
                if failed > 0 else np.array([0.0])
            xs = np.unique(np.clip(xs, w_lo, w_hi))  # stay inside the interval
            if xs.size < 3 and failed > 0:
                xs = np.unique(np.r_[xs, failed])
            r = mu_at(xs) if failed > 0 else skewed_mu(
                ss_freqresp(A, B, C, D, np.zeros(1, complex)), nq, np_)
            wn, rn = refine_local_maxima(lambda x_: ss_freqresp(A, B, C, D, 1j * x_),
                                         xs, r, nq, np_) if xs.size >= 3 else (xs, r)
            ws = np.concatenate([ws, wn])
            order = np.argsort(ws)
            up = np.concatenate([up, rn.upper])[order]
            lo = np.concatenate([lo, rn.lower])[order]
            dd = np.concatenate([dd, rn.d])[order]
            ws = ws[order]
            k = int(np.argmax(rn.upper))
            if rn.upper[k] > peak:
                peak, w_peak = float(rn.upper[k]), float(wn[k])
            else:  # the chosen point sits exactly at beta: widen the margin
                margin *= 10
            lower = max(lower, float(np.max(rn.lower)))
            continue
        if todo:  # ran out of scales: widen the margin
            margin *= 10
            continue
        return Certificate(float(beta), float(peak), float(min(lower, peak)), float(w_peak),
                           float(w_lo), float(w_hi), n_sc, n_ham)
    raise InputError(  # pragma: no cover - defensive
        "the skewed-mu certificate did not close after raising its margin "
        f"{max_raise} times (last margin {margin:.1e})")
