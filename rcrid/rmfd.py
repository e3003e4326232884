"""Right matrix fraction description (RMFD) parametrization of the nominal model (thesis Ch. 4).

The nominal model is ``P(s) = B(s) A(s)^-1`` with polynomial matrices ``A`` (nu x nu) and
``B`` (ny x nu) whose structure is fixed by the pseudo-canonical controllability (p.c.c.)
indices ``mu``, ``sum(mu) = nx``. :class:`RMFDStructure` holds the structure (in column
Popov form, a deliberate correction of (4.18)-(4.20); reasons in its Notes),
:class:`PolyBasis` the polynomial basis, :func:`phi_b` the linear map of Theorem 9 and
:func:`to_statespace` the realization.
"""

from __future__ import annotations

from dataclasses import dataclass

import control
import numpy as np
import scipy.linalg

from rcrid.errors import IdentificationError, InputError
from rcrid.lti import ss_matrices

__all__ = [
    "PolyBasis",
    "RMFDStructure",
    "admissible",
    "check_admissible",
    "controllability_submatrix",
    "evaluate",
    "from_frequency_response",
    "from_statespace",
    "generic_indices",
    "kronecker_indices",
    "phi_b",
    "polynomial_matrices",
    "specific_indices",
    "to_statespace",
]

#: default relative tolerance of the numerical-rank test of C_r (sigma_min / sigma_max
#: of the column-normalized matrix)
RANK_TOL = 1e-9


# ----------------------------------------------------------------------------- indices
def _check_nx_nu(nx, nu):
    if int(nx) != nx or int(nu) != nu or nx < 1 or nu < 1:
        raise InputError(f"nx and nu must be positive integers, got nx={nx}, nu={nu}")
    if nx < nu:
        raise InputError(f"nx={nx} < nu={nu}: every input needs at least one state; raise nx")
    return int(nx), int(nu)


def generic_indices(nx: int, nu: int) -> tuple[int, ...]:
    """Generic p.c.c. indices delta_g (4.34): all indices differ by at most 1.

    Returns the non-increasing tuple, e.g. ``generic_indices(22, 4) == (6, 6, 5, 5)``.
    """
    nx, nu = _check_nx_nu(nx, nu)
    q, r = divmod(nx, nu)
    return tuple([q + 1] * r + [q] * (nu - r))


def specific_indices(nx: int, nu: int) -> tuple[int, ...]:
    """Specific p.c.c. indices delta_s (4.39): even indices that differ by 0 or 2.

    Examples 5-6: ``specific_indices(20, 4) == (6, 6, 4, 4)``,
    ``specific_indices(22, 4) == (6, 6, 6, 4)``; Section 4.3: ``(4, 2)`` for nx=6, nu=2.
    Each index is even because each input then drives whole second-order modes.

    Raises
    ------
    InputError
        If ``nx`` is odd or ``nx < 2 nu``.
    """
    nx, nu = _check_nx_nu(nx, nu)
    if nx % 2 or nx < 2 * nu:
        raise InputError(
            f"specific indices need an even nx >= 2*nu (got nx={nx}, nu={nu}); "
            "use an even order or generic indices"
        )
    q, r = divmod(nx // 2, nu)
    return tuple([2 * (q + 1)] * r + [2 * q] * (nu - r))


def controllability_submatrix(A, B, mu) -> np.ndarray:
    """C_r of (4.12): ``[b_1, A b_1, ..., A^{mu_1-1} b_1, ..., A^{mu_nu-1} b_nu]``."""
    A = np.asarray(A, float)
    B = np.asarray(B, float)
    n = A.shape[0]
    mu = tuple(int(m) for m in mu)
    if len(mu) != B.shape[1] or sum(mu) != n or min(mu) < 0:
        raise InputError(
            f"indices {mu} must have one entry per input ({B.shape[1]}) and sum to nx={n}"
        )
    cols = []
    for j, m in enumerate(mu):
        v = B[:, j]
        for _ in range(m):
            cols.append(v)
            v = A @ v
    return np.column_stack(cols) if cols else np.zeros((n, 0))


def _krylov_frame(sys):
    """``(A_s, B_s)`` for rank decisions on Krylov matrices: ``A`` balanced by a diagonal
    similarity (LAPACK ``gebal``, no permutation) and divided by its 2-norm, ``B`` in the
    balanced coordinates. Both change ``C_r`` only by nonsingular factors (a similarity on
    the left, a diagonal on the right), so exact ranks are unchanged."""
    A = np.asarray(sys.A, float)
    B = np.asarray(sys.B, float)
    if A.size == 0:
        return A, B
    Ab, (sc, _) = scipy.linalg.matrix_balance(A, permute=False, separate=True)
    nrm = np.linalg.norm(Ab, 2)
    return Ab / (nrm if nrm > 0 else 1.0), B / sc[:, None]


def admissible(sys, mu, tol: float = RANK_TOL) -> tuple[bool, float]:
    """Admissibility of p.c.c. indices for a state-space system (Definition 15).

    The numerical rank of C_r is decided by the SVD of C_r built from the balanced state
    matrix divided by its 2-norm (:func:`_krylov_frame`) with every Krylov column
    ``A_s^k b_j`` divided by ``||b_j||`` (an input scaling): the indices are admissible iff
    ``sigma_min / sigma_max > tol``.

    Returns
    -------
    ok : bool
    ratio : float
        ``sigma_min / sigma_max`` of the scaled C_r (a distance to inadmissibility).

    Notes
    -----
    The columns are *not* normalized one by one. A column that is zero in exact arithmetic
    but computed as rounding noise (``A^2 b_j`` of an input that drives only a rigid body,
    e.g. ``x`` of the decoupled reticle stage, whose flexible part is ~1e-18) would become a
    unit vector of noise and pass as a new direction: per-column normalization calls the
    index set (6, 2, 4, 4, 4, 2) of that plant admissible (ratio 4e-8), this test gives 4e-21.
    With ``||A_s|| = 1`` a genuine column keeps its size relative to ``||b_j||``, so a
    weakly controllable mode (the 140 Hz torsion of that plant, reached only through
    non-proportional damping) still counts: (2, 2, 4, 4, 4, 6) gives 4.5e-8.
    """
    As, Bs = _krylov_frame(sys)
    Cr = controllability_submatrix(As, Bs, mu)
    nb = np.linalg.norm(Bs, axis=0)
    if any(m > 0 and n == 0 for m, n in zip(mu, nb, strict=True)):
        return False, 0.0  # an input that acts on nothing spans no direction
    scale = np.repeat(np.where(nb > 0, nb, 1.0), [int(m) for m in mu])
    if Cr.shape[1] == 0:
        return True, 1.0
    sv = np.linalg.svd(Cr / scale, compute_uv=False)
    ratio = float(sv[-1] / sv[0]) if sv[0] > 0 else 0.0
    return ratio > tol, ratio


def kronecker_indices(sys, tol: float = RANK_TOL) -> tuple[int, ...]:
    """Ordered controllability (Kronecker) indices: admissible p.c.c. indices of a system.

    The columns of ``[B, A B, A^2 B, ...]`` are scanned in this (crate) order and a column
    ``A^k b_j`` is kept iff its part orthogonal to the kept ones exceeds
    ``tol * ||b_j||`` (in the frame of :func:`_krylov_frame`, twice-orthogonalized Gram-Schmidt);
    once a column of input ``j`` is dependent, all later ones are (``A`` maps the kept span
    into itself plus the next columns), so ``mu_j`` is the number of kept columns of input j.
    The kept columns form ``C_r`` of these indices, which is therefore nonsingular:
    the indices are admissible by construction, and they are the unique ones whose Popov
    form exists (Kronecker indices in the input order).

    For a plant that decouples into blocks (Theorem 7), they follow the McMillan degrees of
    the blocks: the decoupled reticle stage has ``(2, 2, 4, 4, 4, 6)`` (x and y rigid bodies,
    z/Rx/Ry sharing three plate modes, Rz with the in-plane shear and the torsion it couples
    to through the damping), neither generic nor specific.

    Returns
    -------
    mu : tuple of int (one per input; the sum is the dimension of the controllable subspace)

    Raises
    ------
    InputError
        If ``sys`` has no inputs.
    """
    As, Bs = _krylov_frame(sys)
    n, nu = Bs.shape
    if nu == 0:
        raise InputError("the system has no inputs")
    scale = np.linalg.norm(Bs, axis=0)
    Q = np.zeros((n, 0))
    mu = [0] * nu
    active = [bool(s > 0) for s in scale]
    V = Bs.copy()
    while Q.shape[1] < n and any(active):
        for j in range(nu):
            if not active[j] or Q.shape[1] == n:
                continue
            v = V[:, j]
            r = v - Q @ (Q.T @ v)
            r = r - Q @ (Q.T @ r)
            nr = float(np.linalg.norm(r))
            if nr > tol * scale[j]:
                Q = np.column_stack([Q, r / nr])
                mu[j] += 1
                V[:, j] = As @ v
            else:
                active[j] = False
    return tuple(mu)


def check_admissible(sys, mu, tol: float = RANK_TOL) -> float:
    """Raise :class:`InputError` if ``mu`` is inadmissible for ``sys`` (see :func:`admissible`).

    Returns the ratio ``sigma_min / sigma_max`` when admissible.
    """
    ok, ratio = admissible(sys, mu, tol)
    if not ok:
        nx, nu = sum(mu), len(mu)
        alt = []
        for name, fn in (("generic", generic_indices), ("specific", specific_indices)):
            try:
                cand = fn(nx, nu)
            except InputError:
                continue
            if cand != tuple(mu) and admissible(sys, cand, tol)[0]:
                alt.append(f"{name} indices {cand}")
        kron = kronecker_indices(sys, tol)
        if sum(kron) == nx and kron != tuple(mu) and f"{kron}" not in " ".join(alt):
            alt.append(f"the Kronecker indices {kron} (indices='kronecker')")
        hint = ("; use " + " or ".join(alt)) if alt else "; choose other indices or another nx"
        raise InputError(
            f"p.c.c. indices {tuple(mu)} are inadmissible for this system: C_r is rank "
            f"deficient (sigma_min/sigma_max = {ratio:.2e} <= tol {tol:.0e}){hint}"
        )
    return ratio


# ----------------------------------------------------------------------------- basis
class PolyBasis:
    """Polynomial basis ``p_0, ..., p_n`` defined by a Hessenberg recurrence.

    ``p_0 = c0`` and ``s [p_0, ..., p_{n-1}] = [p_0, ..., p_n] H`` with ``H`` real upper
    Hessenberg of shape (n+1, n) and nonzero subdiagonal, so ``p_k`` has exact degree ``k``.
    Evaluating by the recurrence at the points the basis was built on is backward stable
    (Vandermonde-with-Arnoldi), unlike monomials.
    """

    def __init__(self, H, c0: float = 1.0, rigid: bool = False):
        H = np.asarray(H, float)
        if H.ndim != 2 or H.shape[0] != H.shape[1] + 1:
            raise InputError(f"H must have shape (n+1, n), got {H.shape}")
        if np.any(np.diag(H, -1) == 0):
            raise IdentificationError("basis recurrence has a zero subdiagonal entry")
        self.H = H
        self.c0 = float(c0)
        self.rigid = bool(rigid)

    @property
    def degree(self) -> int:
        return self.H.shape[1]

    @classmethod
    def monomial(cls, n: int, scale: float = 1.0) -> PolyBasis:
        """Scaled monomials ``p_k = (s / scale)^k`` (divisible by s^2 for k >= 2)."""
        H = np.zeros((n + 1, n))
        H[np.arange(1, n + 1), np.arange(n)] = scale
        return cls(H, 1.0, rigid=True)

    @classmethod
    def arnoldi(cls, s, weight, n: int, rigid: bool = False, values: bool = False):
        """Real polynomials orthonormal for ``<f, g> = Re sum_k w_k^2 f(s_k) conj(g(s_k))``.

        Parameters
        ----------
        s : ndarray, complex, shape (N,)
            Points on the imaginary axis (``j omega``).
        weight : ndarray, real, shape (N,)
            Positive weights ``w_k``.
        n : int
            Highest degree.
        rigid : bool
            If True, ``p_2, ..., p_n`` are ``s^2`` times polynomials orthonormal for the
            weight ``weight |s|^2`` (so that ``alpha_{ij0} = alpha_{ij1} = 0`` imposes ``s^2 | A``);
            ``p_0, p_1`` are the normalized ``1`` and ``s``.
        values : bool
            Also return ``P = basis.evaluate(s)``, obtained from the orthonormalized vectors
            (equal to :meth:`evaluate` up to rounding, at a fraction of the cost).

        Returns
        -------
        PolyBasis, or (PolyBasis, ndarray (N, n+1) complex) with ``values=True``

        Notes
        -----
        Classical Gram-Schmidt with a second pass when the first removes more than half of
        the squared norm (the Daniel-Gragg-Kaufman-Stewart criterion of ARPACK), on the
        real view ``[Re, Im]`` of the complex vectors, so every projection is one real
        matrix-vector product.
        """
        s = np.asarray(s, complex).ravel()
        aw = np.asarray(weight, float).ravel()
        if aw.shape != s.shape:
            raise InputError(f"weight has shape {aw.shape}, expected {s.shape}")
        if not (aw.min() > 0 and aw.max() < np.inf):  # also catches NaN
            raise IdentificationError("Arnoldi weights must be positive and finite")
        N = s.size
        if 2 * N < n + 1:
            raise InputError(f"{N} frequencies cannot support a degree-{n} polynomial basis")
        V = np.zeros((n + 1, N), complex)  # row k: aw p_k(s)
        Vf = V.view(float)  # (n+1, 2N) interleaved [Re, Im]: real inner products are dots
        H = np.zeros((n + 1, n))
        nrm = float(np.sqrt(aw @ aw))
        c0 = 1.0 / nrm
        V[0] = aw * c0
        for k in range(n):
            v = s * V[k]
            vf = v.view(float)
            # rigid: p_1 = c s and p_2 = c s^2 (no orthogonalization keeps s^2 | p_k);
            # <p_0, s p_0> = 0 on the imaginary axis anyway
            if not (rigid and k <= 1):
                lo = 2 if rigid else 0
                before = vf @ vf
                for _ in range(2):
                    h = Vf[lo: k + 1] @ vf
                    H[lo: k + 1, k] += h
                    vf -= h @ Vf[lo: k + 1]
                    after = vf @ vf
                    # DGKS: a second pass only if the first removed most of the vector
                    if after > 0.5 * before:
                        break
                    before = after
            hk = float(np.sqrt(vf @ vf))
            if hk == 0 or not np.isfinite(hk):
                raise IdentificationError("Arnoldi basis broke down (degenerate grid)")
            H[k + 1, k] = hk
            V[k + 1] = v * (1.0 / hk)  # complex / real divides as complex: slower
        basis = cls(H, c0, rigid=rigid)
        if not values:
            return basis
        # V = diag(aw) P line by line (the recurrence is linear and acts per line, so the
        # division only adds rounding); lines with tiny weights are evaluated directly
        P = V.T * (1.0 / aw)[:, None]
        tiny = aw < 1e-100 * aw.max()
        if tiny.any():
            P[tiny] = basis.evaluate(s[tiny])
        return basis, P

    def evaluate(self, s) -> np.ndarray:
        """Values ``p_k(s_i)``, shape (N, n+1)."""
        s = np.asarray(s, complex).ravel()
        n = self.degree
        P = np.zeros((n + 1, s.size), complex)  # row k: p_k(s)
        Pf = P.view(float)  # real H times complex P, as one real product on the view
        P[0] = self.c0
        for k in range(n):
            hP = (self.H[: k + 1, k] @ Pf[: k + 1]).view(complex)
            P[k + 1] = (s * P[k] - hP) * (1.0 / self.H[k + 1, k])
        return P.T

    def monomial_coeffs(self) -> np.ndarray:
        """Coefficients ``T`` with ``p_k(s) = sum_m T[m, k] s^m`` (ascending powers).

        Exact in exact arithmetic; for diagnostics and low orders (monomial coefficients
        are ill-conditioned at high degree).
        """
        n = self.degree
        T = np.zeros((n + 1, n + 1))
        T[0, 0] = self.c0
        for k in range(n):
            v = np.zeros(n + 1)
            v[1:] = T[:-1, k]
            v -= T[:, : k + 1] @ self.H[: k + 1, k]
            T[:, k + 1] = v / self.H[k + 1, k]
        return T


# ----------------------------------------------------------------------------- structure
@dataclass(frozen=True)
class RMFDStructure:
    """Index structure of the RMFD parametrization.

    Parameters
    ----------
    mu : tuple of int
        p.c.c. indices = column degrees of ``A`` (length nu, sum nx).
    ny : int
        Number of outputs.
    reldeg2 : bool
        Enforce relative degree >= 2 (numerator column degree ``mu_j - 2``, (4.26)).
    rigid_body : bool
        Enforce ``nu`` rigid-body modes (Theorem 5): needs every ``mu_j >= 2`` and even nx.

    Notes
    -----
    Convention (a deliberate correction of (4.18)-(4.20)): ``A`` is in column *Popov* form:
    column reduced with column degrees ``mu_j``, leading column-coefficient matrix ``Gamma``
    unit upper triangular (indices sorted non-increasing)::

        [A(s)]_ij = delta_ij p_{mu_j}(s) + sum_{k < n_ij} alpha_{ijk} p_k(s)
        n_jj = mu_j,   n_ij = mu_j + 1 if mu_i > mu_j  else  min(mu_i, mu_j)   (i != j)
        [B(s)]_ij = sum_{k < nu_j} beta_{ijk} p_k(s)

    (``alpha_{ij mu_j}`` is the entry ``Gamma_ij``), with ``nu_j = mu_j`` (strictly proper) or
    ``nu_j = mu_j - 1`` (relative degree >= 2, Theorem 4 / (4.26)). ``p_k`` is a polynomial
    basis of exact degree ``k`` (scaled monomials or a weighted Arnoldi orthonormal basis,
    :class:`PolyBasis`). This form is strictly proper for *every* theta (column-reducedness)
    and unique: the unimodular freedom ``A -> A U`` that keeps column degrees is removed by the
    degree bounds. For equal indices (all SISO cases, ``{3,3}``, ``{4,4,4}``) it is the thesis'
    parametrization with ``nu_j = mu_j`` numerator coefficients; the number of parameters is
    ``nx (nu + ny) - sum_{mu_i - mu_j >= 2} (mu_i - mu_j - 1)`` (the codimension of the
    systems with Kronecker indices ``mu``), minus ``ny nu`` for relative degree 2 and
    ``2 nu^2`` for the rigid-body constraint.

    Why not (4.18) literally: the thesis takes row-structured ``A`` (Example 1: off-diagonal
    entries of row ``i`` of degree ``mu_i - 1``) with a *free* numerator whose column ``j`` has
    ``max(mu_max - 1, mu_j)`` coefficients. For the specific indices ``{4, 2}`` that is not
    strictly proper: ``A = [[s^4, a s^3], [0, s^2]]``, ``B = [[0, 0], [0, s^2]]`` gives
    ``B A^-1 -> [[0, 0], [0, 1]]``; it also has 14 instead of 12 numerator parameters
    (non-identifiable). A free column-reduced ``A`` with ``Gamma = I`` is not unique either for
    unequal indices (``A -> A [[1, 0], [c, 1]]``). The admissibility test of C_r
    (Definition 15) is independent of this choice.

    Index choice: the generic (4.34) and specific (4.39) indices need index differences of at
    most 1 or 2; a plant that decouples into blocks of unequal McMillan degree (Theorem 7) has
    neither. :func:`kronecker_indices` reads the ordered controllability indices of a prior
    realization (admissible by construction); for the decoupled reticle stage they are
    ``(2, 2, 4, 4, 4, 6)``. The Popov form above does not need sorted indices (``Gamma`` is
    then a permuted unit triangular matrix).

    Rigid-body constraint (Theorem 5, ``no = nu``): ``alpha_{ijk} = 0`` for ``k = 0, 1`` in a
    basis whose ``p_k`` for ``k >= 2`` are divisible by ``s^2``; then ``A(s) = s^2 Abar(s)``
    and ``P`` has ``nu`` rigid-body modes (double poles at 0). Both basis builders guarantee
    it.

    Parameter vector ``theta`` (4.21)-(4.23): ``theta = [theta_1; ...; theta_nu]``,
    ``theta_j = [alpha_j; beta_j]``, ``alpha_j = [alpha_{i j k}]`` ordered ``i`` (row) major,
    ``k`` minor over the free ``k``, ``beta_j`` likewise over rows ``i = 1..ny``.

    Theorem 9 (linear in theta): ``vec([B(xi); A(xi)]) = b(xi) + Phi(xi) theta`` (the thesis
    writes ``b - Phi theta``; the sign is a convention), implemented in :func:`phi_b`.
    """

    mu: tuple
    ny: int
    reldeg2: bool = True
    rigid_body: bool = False

    def __post_init__(self):
        mu = tuple(int(m) for m in self.mu)
        object.__setattr__(self, "mu", mu)
        if len(mu) == 0 or min(mu) < 1:
            raise InputError(f"p.c.c. indices must be positive integers, got {mu}")
        if int(self.ny) < 1:
            raise InputError(f"ny must be >= 1, got {self.ny}")
        if self.reldeg2 and min(mu) < 2:
            raise InputError(
                f"indices {mu}: relative degree >= 2 needs every index >= 2; raise nx"
            )
        if self.rigid_body:
            if sum(mu) % 2:
                raise InputError(
                    f"odd nx={sum(mu)} under the rigid-body constraint: a mechanical system "
                    "with force input and position output has even McMillan degree "
                    "(4.6); use an even model order"
                )
            if min(mu) < 2:
                raise InputError(
                    f"rigid-body constraint (Theorem 5) needs every index >= 2, got {mu}"
                )

    @property
    def nu(self) -> int:
        return len(self.mu)

    @property
    def nx(self) -> int:
        return sum(self.mu)

    @property
    def nnum(self) -> tuple:
        """Numerator coefficient counts ``nu_j`` per column."""
        d = 1 if self.reldeg2 else 0
        return tuple(m - d for m in self.mu)

    @property
    def k0(self) -> int:
        """First free denominator coefficient (2 under the rigid-body constraint)."""
        return 2 if self.rigid_body else 0

    @property
    def offsets(self) -> tuple:
        return tuple(int(x) for x in np.concatenate([[0], np.cumsum(self.mu)[:-1]]))

    def ncoef(self, i: int, j: int) -> int:
        """Number of coefficients (k = 0, 1, ...) of entry (i, j) of ``A`` (Popov form).

        Diagonal: ``mu_j`` (plus the monic ``p_{mu_j}``). Off-diagonal: ``mu_j + 1`` if
        ``mu_i > mu_j`` (the coefficient of ``p_{mu_j}`` is a free entry of the leading
        column-coefficient matrix, unit upper triangular), else ``min(mu_i, mu_j)``.
        """
        mi, mj = self.mu[i], self.mu[j]
        if i == j:
            return mj
        return mj + 1 if mi > mj else min(mi, mj)

    @property
    def n_alpha_col(self) -> tuple:
        return tuple(sum(max(self.ncoef(i, j) - self.k0, 0) for i in range(self.nu))
                     for j in range(self.nu))

    @property
    def n_beta_col(self) -> tuple:
        return tuple(self.ny * v for v in self.nnum)

    @property
    def n_params(self) -> int:
        return sum(self.n_alpha_col) + sum(self.n_beta_col)

    @property
    def max_degree(self) -> int:
        return max(self.mu)

    def unpack(self, theta):
        """theta -> (Aalpha (nu, nx), Bbeta (ny, nx), Gamma (nu, nu)) in the basis.

        ``A(s) = Gamma diag(p_{mu_j}(s)) + Aalpha Psi(s)``, ``B(s) = Bbeta Psi(s)`` with
        ``Psi = blockdiag([p_0, ..., p_{mu_j - 1}]^T)``: ``Aalpha[i, o_j + k] = alpha_ijk``
        (``k < mu_j``), ``Gamma = I`` plus the free ``alpha_ij,mu_j`` (``mu_i > mu_j``),
        ``Bbeta[i, o_j + k] = beta_ijk``.
        """
        theta = np.asarray(theta, float).ravel()
        if theta.size != self.n_params:
            raise InputError(f"theta has {theta.size} entries, structure needs {self.n_params}")
        Aa = np.zeros((self.nu, self.nx))
        Bb = np.zeros((self.ny, self.nx))
        Gam = np.eye(self.nu)
        p = 0
        for j, (m, o) in enumerate(zip(self.mu, self.offsets, strict=True)):
            for i in range(self.nu):
                for k in range(self.k0, self.ncoef(i, j)):
                    if k < m:
                        Aa[i, o + k] = theta[p]
                    else:
                        Gam[i, j] = theta[p]
                    p += 1
            nb = self.nnum[j]
            Bb[:, o : o + nb] = theta[p : p + self.ny * nb].reshape(self.ny, nb)
            p += self.ny * nb
        return Aa, Bb, Gam

    def param_index(self):
        """Sparsity of Theorem 9: parameter ``t`` multiplies ``p_{k_t}`` at entry
        ``(rows_t, cols_t)`` of ``[B; A]`` (rows ``0..ny-1`` are B, ``ny..`` are A).

        Returns
        -------
        rows, cols, ks : int ndarrays (n_params,)
        """
        rows, cols, ks = [], [], []
        for j in range(self.nu):
            for i in range(self.nu):
                for k in range(self.k0, self.ncoef(i, j)):
                    rows.append(self.ny + i)
                    cols.append(j)
                    ks.append(k)
            for i in range(self.ny):
                for k in range(self.nnum[j]):
                    rows.append(i)
                    cols.append(j)
                    ks.append(k)
        return np.array(rows), np.array(cols), np.array(ks)

    def pack(self, Aa, Bb, Gam=None) -> np.ndarray:
        """Inverse of :meth:`unpack` (entries outside the structure are ignored)."""
        Gam = np.eye(self.nu) if Gam is None else np.asarray(Gam)
        out = []
        for j, (m, o) in enumerate(zip(self.mu, self.offsets, strict=True)):
            for i in range(self.nu):
                for k in range(self.k0, self.ncoef(i, j)):
                    out.append(Aa[i, o + k] if k < m else Gam[i, j])
            out.extend(np.asarray(Bb)[:, o : o + self.nnum[j]].ravel())
        return np.asarray(out, float)


# ----------------------------------------------------------------------------- evaluation
def phi_b(struct: RMFDStructure, P) -> tuple[np.ndarray, np.ndarray]:
    """Theorem 9: ``vec([B; A])(xi_k) = b_k + Phi_k theta``.

    Parameters
    ----------
    struct : RMFDStructure
    P : ndarray, shape (N, >= max_degree+1)
        Basis values ``p_k(xi_i)`` (from :meth:`PolyBasis.evaluate`).

    Returns
    -------
    b : ndarray, complex, shape (N, ny+nu, nu)
        Constant part (the leading ``p_{mu_j}`` on the diagonal of ``A``), as a matrix per
        frequency (``vec`` = column-major flattening of the last two axes).
    Phi : ndarray, complex, shape (N, ny+nu, nu, n_params)
        Derivative of ``[B; A]`` with respect to each parameter.
    """
    N = P.shape[0]
    ny, nu = struct.ny, struct.nu
    b = np.zeros((N, ny + nu, nu), complex)
    Phi = np.zeros((N, ny + nu, nu, struct.n_params), complex)
    p = 0
    for j, m in enumerate(struct.mu):
        b[:, ny + j, j] = P[:, m]
        for i in range(nu):
            for k in range(struct.k0, struct.ncoef(i, j)):
                Phi[:, ny + i, j, p] = P[:, k]
                p += 1
        for i in range(ny):
            for k in range(struct.nnum[j]):
                Phi[:, i, j, p] = P[:, k]
                p += 1
    return b, Phi


def evaluate(struct: RMFDStructure, basis: PolyBasis, theta, s):
    """Evaluate ``B(s)`` (N, ny, nu), ``A(s)`` (N, nu, nu) and ``P = B A^-1`` (N, ny, nu)."""
    P = basis.evaluate(s)
    b, Phi = phi_b(struct, P)
    X = b + Phi @ np.asarray(theta, float)
    Bm, Am = X[:, : struct.ny, :], X[:, struct.ny :, :]
    G = np.linalg.solve(np.swapaxes(Am, 1, 2), np.swapaxes(Bm, 1, 2)).swapaxes(1, 2)
    return Bm, Am, G


def polynomial_matrices(struct: RMFDStructure, basis: PolyBasis, theta):
    """Monomial coefficients of ``A(s)``, ``B(s)``: arrays (nu, nu, d+1), (ny, nu, d+1).

    ``A[i, j, m]`` is the coefficient of ``s^m`` (ascending). Diagnostics / low orders only.
    """
    T = basis.monomial_coeffs()
    Aa, Bb, Gam = struct.unpack(theta)
    d = struct.max_degree
    Ac = np.zeros((struct.nu, struct.nu, d + 1))
    Bc = np.zeros((struct.ny, struct.nu, d + 1))
    for j, (m, o) in enumerate(zip(struct.mu, struct.offsets, strict=True)):
        Ac[:, j, :] += Aa[:, o : o + m] @ T[: d + 1, :m].T
        Ac[:, j, :] += Gam[:, j : j + 1] * T[: d + 1, m][None, :]
        Bc[:, j, :] += Bb[:, o : o + m] @ T[: d + 1, :m].T
    return Ac, Bc


def to_statespace(struct: RMFDStructure, basis: PolyBasis, theta) -> control.StateSpace:
    """Minimal (if A, B right coprime) controller-form realization of ``B A^-1``.

    The state is ``x = Psi(s) z`` with ``z = A^-1 u`` and ``Psi = blockdiag([p_0..p_{mu_j-1}])``;
    the basis recurrence gives ``s x`` in terms of ``x`` and ``p_{mu_j} z_j``, which the
    denominator equation ``A(s) z = Gamma [p_{mu_j} z_j] + Aalpha x = u`` expresses through
    ``u`` and ``x``. No monomial
    coefficients are formed, so the realization is as well conditioned as the basis.
    """
    Aa, Bb, Gam = struct.unpack(theta)
    Gi = np.linalg.inv(Gam)
    GiA = Gi @ Aa
    H = basis.H
    if basis.degree < struct.max_degree:
        raise InputError("basis degree is lower than the largest index")
    if struct.rigid_body and not basis.rigid:
        raise InputError("rigid-body structure needs a basis with s^2 | p_k for k >= 2")
    n, nu = struct.nx, struct.nu
    As = np.zeros((n, n))
    Bs = np.zeros((n, nu))
    for j, (m, o) in enumerate(zip(struct.mu, struct.offsets, strict=True)):
        As[o : o + m, o : o + m] = H[:m, :m].T
        r = o + m - 1
        h = H[m, m - 1]
        As[r, :] -= h * GiA[j, :]
        Bs[r, :] = h * Gi[j, :]
    return control.ss(As, Bs, Bb.copy(), np.zeros((struct.ny, nu)))


def from_frequency_response(struct: RMFDStructure, basis: PolyBasis, s, G) -> tuple:
    """theta from values ``G(s_k)`` of a system in the model class (linear equation error).

    Solves ``B(s_k) - G(s_k) A(s_k) = 0`` in least squares (QR of stacked real/imaginary
    parts). Exact for systems inside the model class.

    Returns
    -------
    theta : ndarray
    rel_residual : float
        ``||residual|| / ||G A||``; near rounding level iff the system is in the class.
    """
    s = np.asarray(s, complex).ravel()
    G = np.asarray(G, complex)
    P = basis.evaluate(s)
    b, Phi = phi_b(struct, P)
    ny = struct.ny
    # residual E = B - G A = [I, -G] [B; A]
    L = np.concatenate([np.broadcast_to(np.eye(ny), (s.size, ny, ny)), -G], axis=2)
    r0 = np.einsum("kab,kbj->kaj", L, b).reshape(s.size, -1)
    R = np.einsum("kab,kbjt->kajt", L, Phi).reshape(s.size * ny * struct.nu, -1)
    r0 = r0.ravel()
    Ar = np.concatenate([R.real, R.imag])
    br = -np.concatenate([r0.real, r0.imag])
    cn = np.linalg.norm(Ar, axis=0)
    cn[cn == 0] = 1.0
    theta, *_ = np.linalg.lstsq(Ar / cn, br, rcond=None)
    theta = theta / cn
    res = np.linalg.norm(Ar @ theta - br) / max(np.linalg.norm(br), 1e-300)
    return theta, float(res)


def from_statespace(sys, struct: RMFDStructure, basis: PolyBasis | None = None, s=None):
    """theta of a state-space system in the model class (via :func:`from_frequency_response`).

    ``s`` defaults to ``2 * nx + 4`` points spread over the system's pole magnitudes; the basis
    defaults to a weighted Arnoldi basis on those points.

    Returns
    -------
    theta, basis, rel_residual
    """
    from rcrid.frf import ss_freqresp

    if sys.ninputs != struct.nu or sys.noutputs != struct.ny:
        raise InputError(
            f"system is {sys.noutputs}x{sys.ninputs}, structure is {struct.ny}x{struct.nu}"
        )
    if s is None:
        ev = np.abs(np.linalg.eigvals(ss_matrices(sys)[0]))
        ev = ev[ev > 0]
        lo, hi = (ev.min() / 10, ev.max() * 10) if ev.size else (0.1, 10.0)
        s = 1j * np.geomspace(lo, hi, 4 * struct.nx + 8)
    s = np.asarray(s, complex)
    if basis is None:
        basis = PolyBasis.arnoldi(s, np.ones(s.size), struct.max_degree, rigid=struct.rigid_body)
    G = ss_freqresp(*ss_matrices(sys), s)
    theta, res = from_frequency_response(struct, basis, s, G)
    return theta, basis, res
