"""Lawson - Sanathanan-Koerner - Gauss-Newton solver for coprime-factor identification (Ch. 5).

:func:`fit` solves problem (5.3) in shaped coordinates (see :mod:`rcrid.coprime`) for one
RMFD structure: Lawson weights around SK and Gauss-Newton iterations, each linear step a QR
and SVD of the stacked real and imaginary parts. The problem is stated in
:class:`FitProblem`; algorithms, numerics, tolerances and cost are in the Notes of
:func:`fit`.
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import scipy.linalg

from rcrid.blas import one_blas_thread
from rcrid.errors import IdentificationError, InputError
from rcrid.rmfd import PolyBasis, RMFDStructure

__all__ = ["FitOptions", "FitProblem", "FitResult", "embed", "fit", "model_factors"]


@dataclass
class FitOptions:
    """Solver settings (their meaning: :func:`fit`, Notes)."""

    max_lawson: int = 30
    max_sk: int = 20
    sk_patience: int = 3
    max_gn: int = 30
    sk_tol: float = 1e-6
    gn_tol: float = 1e-10
    lawson_tol: float = 1e-3
    lawson_patience: int = 4
    lawson_floor: float = 1e-10
    gamma_abs_tol: float = 1e-10
    lm_lambda0: float = 1e-4
    rcond: float = 1e-14
    lawson: bool = True
    cold_start: str = "always"


@dataclass
class FitProblem:
    """Per-frequency data of the coprime-factor fit (shaped coordinates).

    Attributes
    ----------
    f_hz : (N,) frequencies in Hz
    Fo : (N, ny+nu, nu) data factors ``[Nos; Dos]``
    E : (N, nu, ny+nu) ``[Ne2, De]`` on the grid
    wd : (N, ny+nu) diagonal of ``Wd = diag(W2, W1^-1)`` on the grid

    Notes
    -----
    Problem (5.3): find ``theta`` minimizing ``max_k sigma_max(Fo_k - F(xi_k, theta))`` with the
    data factors ``Fo = [Nos; Dos]`` and the model factors ``F = Xs M^-1``,
    ``Xs = Wd [B; A]``, ``Wd = diag(W2, W1^-1)`` (so that
    ``Ps = (W2 B)(W1^-1 A)^-1 = W2 B A^-1 W1``) and ``M = [Ne2, De] Xs``.
    """

    f_hz: np.ndarray
    Fo: np.ndarray
    E: np.ndarray
    wd: np.ndarray

    def __post_init__(self):
        self.f_hz = np.asarray(self.f_hz, float)
        self.Fo = np.asarray(self.Fo, complex)
        self.E = np.asarray(self.E, complex)
        self.wd = np.asarray(self.wd, complex)
        N = self.f_hz.size
        if self.f_hz.ndim != 1 or N == 0 or not np.all(np.isfinite(self.f_hz)) \
                or np.any(self.f_hz <= 0):
            raise InputError("f_hz must be a non-empty 1-D array of positive, finite "
                             "frequencies in Hz")
        if self.Fo.ndim != 3 or self.Fo.shape[0] != N:
            raise InputError(f"Fo must have shape (N, ny+nu, nu) with N={N}")
        q, nu = self.Fo.shape[1:]
        if self.E.shape != (N, nu, q) or self.wd.shape != (N, q):
            raise InputError("E must be (N, nu, ny+nu) and wd (N, ny+nu)")
        for name in ("Fo", "E", "wd"):
            a = getattr(self, name)
            if not np.all(np.isfinite(a)):
                raise InputError(f"{name} contains non-finite values; check the FRF and weights")
        self.s = 2j * np.pi * self.f_hz
        self.G = np.einsum("kaj,kjb->kab", self.Fo, self.E) - np.eye(q)[None]
        # E Fo = I and E F = I for every model, so the error Fo - F and the SK residual
        # G Y (E G = 0) lie in null(E), of dimension ny: with an orthonormal basis Qn of
        # null(E), ||Qn^H X|| = ||X|| for all of them, which halves the least-squares rows.
        _, _, Vh = np.linalg.svd(self.E)
        self.QnH = Vh[:, nu:, :]  # (N, ny, q), rows orthonormal, E QnH^H = 0
        self.QGW = self.QnH @ self.G * self.wd[:, None, :]
        # per-line constants of the solver, computed once per problem
        self.gnorm = np.linalg.norm(self.G * self.wd[:, None, :], axis=(1, 2))
        self.fo_scale = max(1.0, float(_sigma(self.Fo).max()))
        abs_s = np.abs(self.s)
        self.w0 = float(np.sqrt(abs_s.min() * abs_s.max()))  # geometric-mean grid frequency
        self._wdmax = np.max(np.abs(self.wd), axis=1)

    def default_minv(self, degree: int) -> np.ndarray:
        """Default SK start ``M^-1 = I / (max|Wd| prod_i (1 + |s| / w_i))``, (N, nu, nu).

        The inverse magnitude of a generic degree-``degree`` denominator whose roots ``w_i``
        are spread log-uniformly over the measured band (instead of Levy's ``M = I``, or all
        roots at one frequency). Motion systems have their modes spread over the band; with
        all roots at the grid's geometric mean, the first SK matrix of a 12th-order system
        with modes over 5 decades has condition number 8e8, with the spread roots 9e5.
        Computed in logarithms (no overflow for high degrees; underflow is harmless).
        """
        cache = self.__dict__.setdefault("_minv_cache", {})
        if degree not in cache:  # a per-problem constant: computed once per degree
            a = np.abs(self.s)
            logg = np.log(self._wdmax)
            if degree > 0:
                wi = np.geomspace(a.min(), a.max(), degree + 2)[1:-1]
                logg = logg + np.log1p(a[:, None] / wi[None, :]).sum(axis=1)
            m = np.eye(self.nu, dtype=complex)[None] * np.exp(-logg)[:, None, None]
            m.setflags(write=False)
            cache[degree] = m
        return cache[degree]

    @property
    def nu(self) -> int:
        return self.Fo.shape[2]

    @property
    def ny(self) -> int:
        return self.Fo.shape[1] - self.Fo.shape[2]


@dataclass
class FitResult:
    """Result of :func:`fit`.

    Attributes
    ----------
    theta : ndarray (n_params,) parameters in ``basis``
    basis : PolyBasis
    struct : RMFDStructure
    gamma : float        ``max_k sigma_max(Fo_k - F_k)`` of the returned (best) iterate
    cost : float         Lawson-weighted cost (5.6) of the returned iterate
    weights : ndarray (N,) final Lawson weights
    sigma : ndarray (N,) per-frequency ``sigma_max`` of the error of the returned iterate
    history : list of dict with keys ``stage`` ('init'|'sk'|'gn'|'lawson'), ``lawson``,
        ``it``, ``cost``, ``gamma``, ``cond`` (column-scaled LS matrix), ``lam`` (GN
        damping), ``rank`` (numerical rank of the LS matrix at ``rcond``, the number of
        singular directions the minimum-norm step used; -1 for entries without a step)
    time_s : float
    accepted : bool      whether the returned iterate passed the ``accept`` test
    start : str          'warm' (from ``init_*``) or 'default' (the default start), the
        start the returned iterate came from (``FitOptions.cold_start``)
    """

    theta: np.ndarray
    basis: PolyBasis
    struct: RMFDStructure
    gamma: float
    cost: float
    weights: np.ndarray
    sigma: np.ndarray
    history: list = field(default_factory=list)
    time_s: float = 0.0
    accepted: bool = True
    start: str = "default"

    @property
    def max_cond(self) -> float:
        c = [h["cond"] for h in self.history if np.isfinite(h.get("cond", np.nan))]
        return float(max(c)) if c else float("nan")

    @property
    def min_rank(self) -> int:
        """Smallest numerical rank of the least-squares matrix over all SK and GN steps
        (``struct.n_params`` = full rank at every step; -1 if no step was taken)."""
        r = [h["rank"] for h in self.history if h.get("rank", -1) >= 0]
        return int(min(r)) if r else -1


# ----------------------------------------------------------------------------- helpers
def _stack(Z):
    """(N, q, nu, p) complex -> (2 N q nu, p) real ``[Re; Im]``; (N, q, nu) -> (2 N q nu,)."""
    Z = Z.reshape(-1, Z.shape[-1]) if Z.ndim == 4 else Z.reshape(-1)
    return np.concatenate([Z.real, Z.imag])


def _bmm(a, b):
    """Batched product of small matrices ``a[k] @ b[k]``.

    For tiny matrices (SISO and 2x2 plants: at most 16 multiply-adds per entry block)
    ``einsum`` is 2-3x faster than ``matmul``; from about 3x6x3 on ``matmul`` is as fast or
    faster (3x at 6x12x6, the full reticle).
    """
    if a.shape[1] * a.shape[2] * b.shape[2] <= 16:
        return np.einsum("kij,kjl->kil", a, b)
    return a @ b


def _ls_rows(Z, r):
    """Rows of the real least-squares system ``[J, r]^T`` from complex parts.

    Parameters
    ----------
    Z : (p, ...) complex, the ``p`` columns of the complex Jacobian (parameter axis first)
    r : (...) complex, the residual (same trailing shape)

    Returns
    -------
    MT : (p+1, 2 h) real, C-contiguous; ``MT.T = [J, r]`` with ``J = [Re; Im]`` stacked
    """
    p = Z.shape[0]
    Zf = Z.reshape(p, -1)
    h = Zf.shape[1]
    MT = np.empty((p + 1, 2 * h))
    MT[:p, :h] = Zf.real
    MT[:p, h:] = Zf.imag
    rf = r.reshape(-1)
    MT[p, :h] = rf.real
    MT[p, h:] = rf.imag
    return MT


_GEQRF = scipy.linalg.get_lapack_funcs("geqrf", dtype=np.float64)


class _QR(NamedTuple):
    """:func:`_qr_rows`: ``min ||J x - r|| = min ||R (cn x) - c||`` plus ``rho^2``."""

    R: np.ndarray  # (p, p) upper triangular
    c: np.ndarray  # (p,) Q^T r
    rho: float  # norm of r outside range(J)
    cn: np.ndarray  # (p,) column norms of J


class _LstSq(NamedTuple):
    """:func:`_lstsq_rows`: the minimum-norm least-squares solution and its diagnostics."""

    x: np.ndarray  # solution
    cond: float  # condition number of the column-scaled matrix
    rank: int  # numerical rank at rcond
    res2: float  # squared residual norm ||J x - r||^2


class _Sparsity(NamedTuple):
    """:func:`_sparsity`: parameter ``t`` sits at row ``rows[t]``, column ``cols[t]`` of
    ``[B; A]`` on basis polynomial ``ks[t]``; ``ST`` (p, q nu) selects those entries."""

    rows: np.ndarray
    cols: np.ndarray
    ks: np.ndarray
    ST: np.ndarray


class _LawsonIterate(NamedTuple):
    """The best Lawson iterate so far (the one :func:`fit` returns)."""

    gamma: float  # max_k sigma_max of the coprime-factor error
    theta: np.ndarray
    basis: PolyBasis
    cost: float  # Lawson-weighted cost (5.6)
    sigma: np.ndarray  # (N,) per-line sigma_max of the error
    lawson_weights: np.ndarray  # (N,) the Lawson weights it was computed with


class _Candidate(NamedTuple):
    """An SK or GN iterate kept for its ``gamma`` (see ``low`` in :func:`_fit`)."""

    gamma: float
    theta: np.ndarray
    basis: PolyBasis
    cost: float
    sigma: np.ndarray


class _SKIterate(NamedTuple):
    """The best SK iterate of one Lawson step (the start of its GN iterations)."""

    cost: float
    theta: np.ndarray
    basis: PolyBasis
    design: _Design
    F: np.ndarray  # (N, ny+nu, nu) model factors
    Minv: np.ndarray  # (N, nu, nu) M^-1 at theta
    err: np.ndarray  # Fo - F
    sigma: np.ndarray  # (N,) per-line sigma_max of err


def _qr_rows(MT) -> _QR:
    """Householder QR of ``[J / cn, r] = MT.T`` with the columns of J scaled to unit norm.

    ``MT`` (p+1, m) is overwritten. ``min ||J x - r|| = min ||R (cn x) - c||`` plus ``rho^2``:
    the tall matrix is touched once, by a backward-stable orthogonal factorization (LAPACK
    ``dgeqrf`` on ``MT.T``, which is already in LAPACK's column-major layout); the normal
    equations are never formed.

    Returns
    -------
    _QR
        ``R`` (p, p) upper triangular, ``c`` (p,), ``rho`` (norm of r outside range(J)),
        ``cn`` (p,) column norms of J.
    """
    p = MT.shape[0] - 1
    m = MT.shape[1]
    J = MT[:p]
    cn = np.sqrt(np.einsum("ij,ij->i", J, J))
    cn[cn == 0] = 1.0
    J *= (1.0 / cn)[:, None]
    MT[np.abs(MT) < 1e-280] = 0.0  # subnormal numbers make LAPACK orders of magnitude slower
    qr, _tau, _work, info = _GEQRF(MT.T, overwrite_a=True)
    if info != 0:
        raise IdentificationError(f"QR factorization failed (LAPACK dgeqrf info {info})")
    k = min(m, p + 1)
    Ra = np.triu(qr[:k])
    if k <= p:  # fewer rows than columns: pad R (rank deficient, handled by the SVD)
        Ra = np.vstack([Ra, np.zeros((p + 1 - k, p + 1))])
    return _QR(Ra[:p, :p], Ra[:p, p], float(abs(Ra[p, p])), cn)


def _svd_solve(R, c, rcond):
    """Minimum-norm solution of ``R x = c`` with singular values below ``rcond * s_max``
    treated as zero (as LAPACK gelsd). Returns ``x``, the condition number and the rank."""
    U, sv, Vt = np.linalg.svd(R)
    if sv.size == 0 or sv[0] == 0:
        return np.zeros(R.shape[1]), np.inf, 0
    keep = sv > rcond * sv[0]
    x = Vt[keep].T @ ((U.T @ c)[keep] / sv[keep])
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else np.inf
    return x, cond, int(keep.sum())


def _lstsq_rows(MT, rcond) -> _LstSq:
    """Solve ``min ||J x - r||`` for ``MT.T = [J, r]`` (overwritten): QR of the column-scaled
    matrix, then an SVD of R.

    Returns
    -------
    _LstSq
        ``x`` the solution, ``cond`` the condition number of the column-scaled matrix,
        ``rank`` the numerical rank and ``res2`` the squared residual norm
        ``||J x - r||^2`` (from the factors).
    """
    qr = _qr_rows(MT)
    x, cond, rank = _svd_solve(qr.R, qr.c, rcond)
    e = qr.R @ x - qr.c
    return _LstSq(x / qr.cn, cond, rank, float(e @ e + qr.rho * qr.rho))


def _lstsq(J, r, rcond) -> _LstSq:
    """:func:`_lstsq_rows` for a real matrix ``J`` (m, p) and right-hand side ``r`` (m,)."""
    MT = np.empty((J.shape[1] + 1, J.shape[0]))
    MT[:-1] = J.T
    MT[-1] = r
    return _lstsq_rows(MT, rcond)


@functools.lru_cache(maxsize=256)
def _sparsity(struct: RMFDStructure) -> _Sparsity:
    """Parameter positions of Theorem 9 and the selection matrix ``S^T`` (p, q nu)."""
    rows, cols, ks = struct.param_index()
    q, nu = struct.ny + struct.nu, struct.nu
    ST = np.zeros((ks.size, q * nu))
    ST[np.arange(ks.size), rows * nu + cols] = 1.0
    for a in (rows, cols, ks, ST):
        a.setflags(write=False)
    return _Sparsity(rows, cols, ks, ST)


class _Design:
    """Sparse Theorem 9 for one basis: ``[B; A] = b + sum_t theta_t p_{k_t} e_{r_t} e_{c_t}^T``."""

    def __init__(self, struct: RMFDStructure, P):
        self.rows, self.cols, self.ks, self.ST = _sparsity(struct)
        self.Pk = P[:, self.ks]  # (N, p)
        self.PkT = np.ascontiguousarray(self.Pk.T)  # (p, N)
        q, nu = struct.ny + struct.nu, struct.nu
        self.b = np.zeros((P.shape[0], q, nu), complex)
        for j, m in enumerate(struct.mu):
            self.b[:, struct.ny + j, j] = P[:, m]
        self.shape = (q, nu)

    def X(self, theta):
        """``[B; A]`` on the grid, (N, ny+nu, nu)."""
        N = self.Pk.shape[0]
        return self.b + (self.Pk @ (self.ST * theta[:, None])).reshape(N, *self.shape)

    def sandwich(self, L, R):
        """``L_k (dX/dtheta_t) R_k``: L (N, a, q), R (N, nu, c) -> (p, N, a, c)."""
        Lr = np.moveaxis(L[:, :, self.rows], 2, 0)  # (p, N, a)
        Rc = np.moveaxis(R[:, self.cols, :], 1, 0)  # (p, N, c)
        p, N, a = Lr.shape
        out = np.empty((p, N, a, Rc.shape[2]), complex)
        np.multiply((Lr * self.PkT[:, :, None])[:, :, :, None], Rc[:, :, None, :], out=out)
        return out


def model_factors(prob: FitProblem, struct: RMFDStructure, basis: PolyBasis, theta, Pb=None,
                  design=None):
    """Model factors on the grid.

    Returns
    -------
    F : (N, ny+nu, nu)  ``[Ns; Ds] = Xs M^-1``
    Xs : (N, ny+nu, nu) ``Wd [B; A]``
    Minv : (N, nu, nu)
    """
    if design is None:
        design = _Design(struct, basis.evaluate(prob.s) if Pb is None else Pb)
    X = design.X(np.asarray(theta, float))
    Xs = prob.wd[:, :, None] * X
    M = _bmm(prob.E, Xs)
    if M.shape[1] == 1:  # SISO: a 1x1 inverse is a division (N LAPACK calls cost 0.15 ms)
        Minv = 1.0 / M
        return Xs * Minv, Xs, Minv
    Minv = np.linalg.inv(M)
    return _bmm(Xs, Minv), Xs, Minv


def _sigma(err):
    """Largest singular value of ``err[k]`` for every line k, ``err`` of shape (N, p, m).

    A single row or column: its Euclidean norm. Otherwise the largest eigenvalue of the Gram
    matrix of the smaller side (relative accuracy ~ eps for the largest singular value, and
    much cheaper than N small SVDs).
    """
    p, m = err.shape[1:]
    if p == 1 or m == 1:
        return _line_stats(err)[0]
    return _sigma_scaled(err)


def _sigma_scaled(err):
    """:func:`_sigma` with every line scaled by its largest entry (no over- or underflow)."""
    p, m = err.shape[1:]
    scale = np.max(np.abs(err), axis=(1, 2))
    safe = np.where(scale > 0, scale, 1.0)
    x = err / safe[:, None, None]
    if p == 1 or m == 1:
        return scale * np.sqrt(np.sum(x.real**2 + x.imag**2, axis=(1, 2)))
    xh = np.conj(np.swapaxes(x, 1, 2))
    gram = xh @ x if m <= p else x @ xh
    return scale * np.sqrt(np.maximum(np.linalg.eigvalsh(gram)[:, -1], 0.0))


def _line_stats(err, lawson_weights=None):
    """Per-line ``sigma_max`` and the weighted cost ``sum_k lw_k ||err_k||_F^2`` of (5.6)
    (``lw = lawson_weights``).

    The squared Frobenius norms are computed once and serve both (for a single row or column
    ``sigma_max`` is the Frobenius norm). Lines whose squares leave the normal range
    (``|err| < 1e-145`` or ``> 1e150``) are recomputed with scaling.

    Returns
    -------
    sigma : ndarray (N,)
    cost : float or None (None without ``lawson_weights``)
    """
    N, p, m = err.shape
    ef = np.ascontiguousarray(err).reshape(N, p * m).view(float)
    sq = np.einsum("ij,ij->i", ef, ef)
    cost = None if lawson_weights is None else float(lawson_weights @ sq)
    if p == 1 or m == 1:
        sig = np.sqrt(sq)
        bad = ~((sq > 1e-290) & (sq < 1e300))
        if bad.any():
            sig[bad] = _sigma_scaled(err[bad])
    else:
        sig = _sigma_scaled(err)
    return sig, cost


def _check(prob: FitProblem, struct: RMFDStructure):
    if struct.nu != prob.nu or struct.ny != prob.ny:
        raise InputError(
            f"structure is {struct.ny}x{struct.nu} but the data are {prob.ny}x{prob.nu}"
        )
    # G has rank ny per frequency: 2 N ny nu independent real equations at most
    neq = 2 * prob.f_hz.size * prob.ny * prob.nu
    if neq < 2 * struct.n_params:
        need = int(np.ceil(struct.n_params / (prob.ny * prob.nu)))
        raise InputError(
            f"the FRF has {prob.f_hz.size} lines, too few for {struct.n_params} parameters "
            f"(nx={struct.nx}); use at least {need} frequency lines or a lower order"
        )


# ----------------------------------------------------------------------------- solver
def fit(prob: FitProblem, struct: RMFDStructure, options: FitOptions | None = None, *,
        init_Minv=None, init_weights=None, accept=None, init_theta=None) -> FitResult:
    """Identify ``theta`` by Algorithm 4 (Lawson outer loop, SK then GN inner loops).

    BLAS runs single-threaded inside (see :func:`rcrid.blas.one_blas_thread`).

    Parameters
    ----------
    prob : FitProblem
    struct : RMFDStructure
    options : FitOptions, optional
    init_Minv : ndarray (N, nu, nu), optional
        Initial SK denominator weighting ``M^-1`` (warm start, e.g. from a lower-order fit);
        identity if omitted.
    init_weights : ndarray (N,), optional
        Initial Lawson weights (default ``1/N``, Algorithm 1).
    init_theta : tuple (theta, basis), optional
        A candidate of this structure (e.g. the previous order's model embedded with a
        cancelling stable factor, :func:`embed`): it is the first iterate, so the result is
        never worse than it (if accepted), and it sets the initial SK weighting.
    accept : callable(theta, basis) -> bool, optional
        Admissibility of a Lawson iterate (e.g. "C_exp stabilizes the model"); the best
        *accepted* iterate is returned, and the best unaccepted one only if none is accepted
        (``FitResult.accepted`` tells which).

    Returns
    -------
    FitResult

    Notes
    -----
    Algorithms:

    * Lawson (Algorithm 1, (5.4)-(5.5)): per-frequency weights ``lw_k`` updated with
      ``sigma_max`` of the error (for MIMO the largest singular value of the coprime-factor
      error), normalized to sum 1; floored at ``lawson_floor * max(lw)`` so the basis weights
      stay positive. Not monotone: the iterate with the smallest ``gamma`` is kept. The SK
      and GN iterates minimize the weighted cost, not ``gamma``, so the smallest-``gamma``
      accepted intermediate iterate of every Lawson iteration is a candidate for the
      returned model too (kept aside: the Lawson loop's progress and stopping are judged
      on the last iterates).
    * SK (Algorithm 2): with ``G = Fo E - I`` (``E = [Ne2, De]``) the error is exactly
      ``Fo - F = G Xs M^-1`` ((5.9), Theorem 8); freezing ``M`` at the previous iterate gives
      a linear least-squares problem in ``theta`` (Theorem 9). Best iterate kept.
    * GN (Algorithm 3) with Levenberg-Marquardt damping on the true Hadamard-weighted
      criterion (5.6): exact Jacobian ``dF/dtheta_t = (I - F E) Wd Phi_t M^-1`` (the thesis'
      (5.22) uses the SK matrix, which is only the Jacobian at a perfect fit). A step is
      accepted only if it lowers the cost (step control); the damping is decreased by 3 after
      a success and increased by 4 after a failure.

    Numerics:

    * Polynomials are expressed in an orthonormal basis built by weighted Arnoldi on the grid
      points ``j omega_k`` (:meth:`rcrid.rmfd.PolyBasis.arnoldi`) and rebuilt in every SK
      iteration with the current scalar weight ``sqrt(lw_k) ||M_k^-1|| ||G_k Wd_k||``; in GN
      the basis of the last SK iterate is kept. The basis maps to state space without
      monomial coefficients (:func:`rcrid.rmfd.to_statespace`).
    * Every linear least-squares problem is solved on the stacked ``[Re; Im]`` matrix after
      scaling its columns to unit norm: Householder QR of ``[J, r]`` (the tall matrix is
      touched once), then an SVD of the small triangular factor (rank decision with
      ``rcond``, and all Levenberg-Marquardt trial steps of one GN iteration from the same
      SVD). The normal equations are never formed. The step is the minimum-norm solution on
      the numerical rank (truncated SVD); the condition number of the column-scaled matrix
      (= that of R) and the rank are recorded per step (``history``,
      :attr:`FitResult.max_cond`, :attr:`FitResult.min_rank`). A rank below the number of
      parameters means the index set does not fit the data's structure (e.g. inadmissible
      p.c.c. indices).
    * Residuals are projected on an orthonormal basis of ``null([Ne2, De])`` (the error
      always lies there), which halves the rows without changing any norm.

    Starts: a warm start (``init_theta`` / ``init_Minv`` / ``init_weights``, e.g. the previous
    order of a sweep) can stall at its first iterate: on the sampled three-mass plant with
    noise, every order-8 iterate from the order-6 model's weighting that fits the resonances
    better fits the noise with an unstable pole (rejected by ``accept``), so the order-8 fit
    returned the order-6 model (gamma 4.6e-3, 1.9e5 times the noise level 2.5e-8). The fit is
    then repeated from the default start and the better result is returned (the accepted one
    first, then the smaller ``gamma``); there it reaches 2.3e-8. Which start wins depends on
    the data at every order (on a 167-line copy of that case the default start at order 8 has
    no admissible iterate, but the order-8 fit warm-started from the order-6 model that came
    from the default start at order 4 reaches the noise level), so ``FitOptions.cold_start``
    is ``"always"`` by default: every warm fit is repeated from the default start (twice the
    cost: 2.1x CPU on the three-mass sweep, 2.6x on a noisy 6x6 reticle sweep).
    ``"stalled"`` repeats only a warm fit that has no accepted iterate or did not lower
    ``gamma`` below its first iterate's by ``lawson_tol``; ``"never"`` keeps the warm result.

    Tolerances (defaults in :class:`FitOptions`): SK stops when the relative change of the
    linearized cost is below ``sk_tol`` or the true cost has not improved on the best SK
    iterate for ``sk_patience`` iterations; GN when the relative cost decrease is below
    ``gn_tol``; Lawson when ``gamma`` is below ``gamma_abs_tol * max(1, max_k sigma_max(Fo_k))``
    (rounding level: the data are reproduced) or has not improved by ``lawson_tol``
    (relative) in ``lawson_patience`` iterations. Any loop stops as soon as ``gamma`` reaches
    the rounding level; GN does not start when SK has reached it.

    Cost: per SK or GN iteration one Arnoldi basis (SK only), one Householder QR of the
    ``2 N ny nu x (p + 1)`` matrix, one ``p x p`` SVD and a few evaluations of the model on the
    grid. Small per-line matrix products use ``einsum`` and per-problem constants are computed
    once in :class:`FitProblem`, so a SISO fit on 1000 lines spends most of its time in
    LAPACK.
    """
    opt = options or FitOptions()
    if opt.cold_start not in ("stalled", "always", "never"):
        raise InputError(f"cold_start must be 'stalled', 'always' or 'never', got "
                         f"{opt.cold_start!r}")
    with one_blas_thread():
        res = _fit(prob, struct, options, init_Minv, init_weights, accept, init_theta)
        warm = init_Minv is not None or init_weights is not None or init_theta is not None
        if warm:
            res.start = "warm"
        if not warm or opt.cold_start == "never" or (opt.cold_start == "stalled"
                                                     and not _stalled(res, opt)):
            return res
        # a warm start can stall at its first iterate (Notes, "Starts"): run the
        # default start too and keep the better result, the accepted one first
        cold = _fit(prob, struct, options, None, None, accept, None)
        best = cold if (cold.accepted, -cold.gamma) > (res.accepted, -res.gamma) else res
        best.start = "default" if best is cold else "warm"
        best.time_s = res.time_s + cold.time_s
        return best


def _fit(prob, struct, options, init_Minv, init_weights, accept, init_theta) -> FitResult:
    t0 = time.perf_counter()
    opt = options or FitOptions()
    _check(prob, struct)
    N = prob.f_hz.size
    nu = prob.nu
    if init_weights is None:
        lw = np.full(N, 1.0 / N)  # the Lawson weights
    else:
        lw = np.asarray(init_weights, float).copy()
        if lw.shape != (N,) or np.any(~np.isfinite(lw)) or np.any(lw < 0) or lw.sum() <= 0:
            raise InputError("init_weights must be (N,) non-negative and finite")
        lw = lw / lw.sum()
    eye = prob.default_minv(struct.max_degree)
    Minv = eye if init_Minv is None else np.asarray(init_Minv, complex)
    if Minv.shape != (N, nu, nu) or not _usable(Minv):
        Minv = eye
    best_minv = Minv
    history: list = []
    best: _LawsonIterate | None = None
    since_improve = 0
    n_accepted = 0
    best_ok = False
    low_best: _LawsonIterate | None = None  # smallest-gamma accepted SK or GN iterate
    gtol = opt.gamma_abs_tol * prob.fo_scale
    if init_theta is not None:
        th_c, basis_c = init_theta
        F_c, _, Minv_c = model_factors(prob, struct, basis_c, th_c)
        if _usable(Minv_c):
            sig_c, cost_c = _line_stats(prob.Fo - F_c, lw)
            ok_c = True if accept is None else bool(accept(th_c, basis_c))
            history.append(dict(stage="init", lawson=-1, it=0, cost=cost_c,
                                gamma=float(sig_c.max()), cond=np.nan, lam=np.nan, rank=-1))
            Minv = Minv_c
            if ok_c:
                best = _LawsonIterate(float(sig_c.max()), np.asarray(th_c, float).copy(),
                                      basis_c, cost_c, sig_c, lw.copy())
                best_minv, best_ok, n_accepted = Minv_c.copy(), True, 1
    n_lawson = opt.max_lawson if opt.lawson else 1
    for j in range(n_lawson):
        sw = np.sqrt(lw)
        # ------------------------------------------------------------- SK iterations
        sk_best: _SKIterate | None = None
        low: _Candidate | None = None  # the smallest-gamma SK or GN iterate of this Lawson step
        sk_stall = 0
        prev_lin = np.inf
        GW = prob.QGW * sw[:, None, None]
        for i in range(opt.max_sk):
            # the Arnoldi weight of the basis (its scale is the scale of theta)
            aw = sw * prob.gnorm * np.linalg.norm(Minv.reshape(N, -1), axis=1)
            aw = np.maximum(aw * (1.0 / np.max(aw)), 1e-300)
            basis, Pb = PolyBasis.arnoldi(prob.s, aw, struct.max_degree,
                                          rigid=struct.rigid_body, values=True)
            des = _Design(struct, Pb)
            # Theorem 9: G Xs(theta) M^-1 = G Wd b M^-1 + sum_t theta_t G Wd Phi_t M^-1
            MT = _ls_rows(des.sandwich(GW, Minv), -_bmm(_bmm(GW, des.b), Minv))
            theta, cond, rank, lin = _lstsq_rows(MT, opt.rcond)
            F, Xs, Minv_new = model_factors(prob, struct, basis, theta, design=des)
            err = prob.Fo - F
            sig, cost = _line_stats(err, lw)
            gam = float(sig.max())
            history.append(dict(stage="sk", lawson=j, it=i, cost=cost, gamma=gam, cond=cond,
                                lam=np.nan, rank=rank))
            if np.isfinite(cost) and (low is None or gam < low.gamma):
                low = _Candidate(gam, theta, basis, cost, sig)
            if np.isfinite(cost) and (sk_best is None or cost < sk_best.cost):
                sk_best = _SKIterate(cost, theta, basis, des, F, Minv_new, err, sig)
                sk_stall = 0
            else:
                sk_stall += 1
                if sk_stall >= opt.sk_patience:  # SK is not monotone: stop when it stalls
                    break
            if not _usable(Minv_new):
                break
            Minv = Minv_new
            if abs(prev_lin - lin) <= opt.sk_tol * max(lin, 1e-300) or gam <= gtol:
                break
            prev_lin = lin
        if sk_best is None:
            raise IdentificationError(
                "SK iterations produced no finite model; check that C_exp stabilizes the data "
                "and that the FRF is finite"
            )
        cost, theta, basis, des = sk_best.cost, sk_best.theta, sk_best.basis, sk_best.design
        F, Minv, err, sig = sk_best.F, sk_best.Minv, sk_best.err, sk_best.sigma
        # ------------------------------------------------------------- GN / LM iterations
        # (skipped when SK already reproduces the data to rounding level, gamma <= gtol)
        lam = opt.lm_lambda0
        n_gn = opt.max_gn if sig.max() > gtol else 0
        QnH, E = prob.QnH, prob.E
        wds = prob.wd * sw[:, None]
        for i in range(n_gn):
            IFE = QnH - _bmm(_bmm(QnH, F), E)
            # one QR and one SVD of R per GN iteration; every damped trial step is then
            # O(p^2): d = V diag(s / (s^2 + lam)) U^T c (LM on the column-scaled problem;
            # the error's derivative is -J, so the step solves J d = r)
            MT = _ls_rows(des.sandwich(IFE * wds[:, None, :], Minv),
                          _bmm(QnH, err) * sw[:, None, None])
            R, c, _, cn = _qr_rows(MT)
            accepted = False
            U, sv, Vt = np.linalg.svd(R)
            cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else np.inf
            Utr = U.T @ c
            keep = sv > opt.rcond * sv[0]
            rank = int(keep.sum())
            for _ in range(12):
                filt = np.where(keep, sv / (sv**2 + lam * sv[0] ** 2), 0.0)
                d = Vt.T @ (filt * Utr)
                th_new = theta + d / cn
                F_new, _, Minv_new = model_factors(prob, struct, basis, th_new, design=des)
                err_new = prob.Fo - F_new
                sig_new, c_new = _line_stats(err_new, lw)
                if np.isfinite(c_new) and c_new < cost:
                    accepted = True
                    break
                lam *= 4.0
            if not accepted:
                break
            rel = (cost - c_new) / max(cost, 1e-300)
            theta, F, Minv, err, cost, sig = th_new, F_new, Minv_new, err_new, c_new, sig_new
            if low is None or sig.max() < low.gamma:
                low = _Candidate(float(sig.max()), theta, basis, cost, sig)
            lam = max(lam / 3.0, 1e-12)
            history.append(dict(stage="gn", lawson=j, it=i, cost=cost, gamma=float(sig.max()),
                                cond=cond, lam=lam, rank=rank))
            if rel < opt.gn_tol or history[-1]["gamma"] <= gtol:
                break
        gam = float(sig.max())
        history.append(dict(stage="lawson", lawson=j, it=0, cost=cost, gamma=gam,
                            cond=np.nan, lam=np.nan, rank=-1))
        ok = True if accept is None else bool(accept(theta, basis))
        if ok:
            n_accepted += 1
        # progress = a better *accepted* iterate (or none accepted yet): iterates that are
        # rejected (e.g. not stabilized by C_exp) do not keep the Lawson loop running
        if best is None or not best_ok or (ok and gam < best.gamma * (1 - opt.lawson_tol)):
            since_improve = 0
        else:
            since_improve += 1
        if (ok or n_accepted == 0) and (best is None or gam < best.gamma
                                        or (ok and not best_ok)):
            best = _LawsonIterate(gam, theta.copy(), basis, cost, sig.copy(), lw.copy())
            best_minv = Minv.copy()
            best_ok = ok
        # the iterates minimize the weighted cost, not gamma: an intermediate SK or GN
        # iterate can have a smaller gamma than the last one. The smallest accepted one is
        # kept aside (it does not steer the Lawson loop) and returned if it beats ``best``.
        if low is not None and low.gamma < gam and (low_best is None
                                                    or low.gamma < low_best.gamma) \
                and (best is None or not best_ok or low.gamma < best.gamma):
            if accept is None or bool(accept(low.theta, low.basis)):
                low_best = _LawsonIterate(low.gamma, low.theta.copy(), low.basis, low.cost,
                                          low.sigma.copy(), lw.copy())
        if (best_ok and best.gamma <= gtol) or since_improve >= opt.lawson_patience:
            break
        # ------------------------------------------------------------- Lawson update (5.5)
        lw = lw * sig
        if not np.all(np.isfinite(lw)) or lw.sum() <= 0:
            break
        if not _usable(Minv):
            Minv = best_minv
        lw = lw / lw.sum()
        lw = np.maximum(lw, opt.lawson_floor * lw.max())
        lw = lw / lw.sum()
    if low_best is not None and (not best_ok or low_best.gamma < best.gamma):
        best, best_ok = low_best, True
    return FitResult(theta=best.theta, basis=best.basis, struct=struct, gamma=best.gamma,
                     cost=best.cost, weights=best.lawson_weights, sigma=best.sigma,
                     history=history, time_s=time.perf_counter() - t0, accepted=best_ok)


def _stalled(res: FitResult, opt: FitOptions) -> bool:
    """Whether a warm-started fit made no progress: no accepted iterate, or (with a first
    iterate ``init_theta``) ``gamma`` not below that iterate's by the fraction
    ``lawson_tol``."""
    if not res.accepted:
        return True
    init = [h["gamma"] for h in res.history if h["stage"] == "init"]
    return bool(init) and res.gamma >= (1.0 - opt.lawson_tol) * init[0]


def _usable(Minv) -> bool:
    """A finite SK weighting ``M^-1`` without overflow-sized entries."""
    a = np.abs(Minv.reshape(-1).view(float))
    m = a.max()
    return bool(m <= 1e150)  # NaN compares False


def embed(prob: FitProblem, struct_prev: RMFDStructure, basis_prev: PolyBasis, theta_prev,
          struct: RMFDStructure):
    """Express a lower-order model in a higher-order structure (warm start of order sweeps).

    ``[B; A] -> [B; A] diag(q_j)`` with ``deg q_j = mu_j - mu_prev_j`` and stable roots at the
    geometric mean of the grid (``q = s^2 + 1.4 w0 s + w0^2`` or ``s + w0``), which leaves
    ``B A^-1`` unchanged. The new theta is the least-squares fit of that matrix in a new
    Arnoldi basis (exact when the product lies in the new structure, e.g. SISO).

    Returns
    -------
    (theta, basis) or None if the structures are not nested (an index decreases).
    """
    if struct.nu != struct_prev.nu or struct.ny != struct_prev.ny:
        return None
    inc = np.array(struct.mu) - np.array(struct_prev.mu)
    if np.any(inc < 0) or np.any(inc > 2):
        return None
    s, w0 = prob.s, prob.w0
    qv = {0: np.ones_like(s), 1: s + w0, 2: s**2 + 1.4 * w0 * s + w0**2}
    Xp = _Design(struct_prev, basis_prev.evaluate(s)).X(np.asarray(theta_prev, float))
    Xt = Xp * np.stack([qv[int(d)] for d in inc], axis=1)[:, None, :]
    # accuracy where it matters: the weight of the SK problem at the embedded model
    Minv = np.linalg.inv(prob.E @ (prob.wd[:, :, None] * Xt))
    aw = prob.gnorm * np.linalg.norm(Minv, axis=(1, 2))  # the Arnoldi weight of the basis
    if not np.all(np.isfinite(aw)):
        return None
    aw = np.maximum(aw / aw.max(), 1e-300)
    basis = PolyBasis.arnoldi(s, aw, struct.max_degree, rigid=struct.rigid_body)
    des = _Design(struct, basis.evaluate(s))
    # unknowns: theta and one scale c_j per column (the leading coefficient is fixed to 1):
    # b + Phi theta = Xt diag(c)
    N, q, nu = Xt.shape
    p = struct.n_params
    A = np.zeros((N, q, nu, p + nu), complex)
    A[..., :p] = np.moveaxis(des.sandwich(np.broadcast_to(np.eye(q), (N, q, q)),
                                          np.broadcast_to(np.eye(nu), (N, nu, nu))), 0, -1)
    for j in range(nu):
        A[:, :, j, p + j] = -Xt[:, :, j]
    scale = aw * prob._wdmax
    A = A * scale[:, None, None, None]
    rhs = -des.b * scale[:, None, None]
    x = _lstsq(_stack(A), _stack(rhs), 1e-14)[0]
    return x[:p], basis
