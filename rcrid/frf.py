"""Frequency-response data: the :class:`FRF` type, exact vectorized evaluation, and file I/O.

Frequencies are in Hz, strictly increasing and positive; a response has shape
``(N, ny, nu)``, ``H[k, i, j]`` from input ``j`` to output ``i`` at ``f_hz[k]``, and
``noise_var`` is the per-line variance ``E|H_hat - H|^2``. :func:`freqresp` evaluates a model
exactly without a loop over frequencies (method in :func:`ss_freqresp`); the file formats
are those of :func:`save_frf` and :data:`_CSV_DOC`.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path

import control
import numpy as np
import scipy.io
import scipy.linalg

from rcrid.blas import one_blas_thread
from rcrid.errors import FRFError, InputError
from rcrid.lti import ss_matrices

__all__ = [
    "FRF",
    "benchmark_grid",
    "freqresp",
    "load_frf",
    "save_frf",
]


def benchmark_grid() -> np.ndarray:
    """The benchmark frequency grid: 1000 log-spaced points from 0.01 Hz to 1000 Hz.

    Returns
    -------
    f_hz : ndarray, shape (1000,)
        Frequencies in Hz.
    """
    return np.logspace(-2, 3, 1000)


def _check_grid(f_hz, name: str = "f_hz") -> np.ndarray:
    try:
        f = np.asarray(f_hz, dtype=float)
    except (TypeError, ValueError) as exc:
        raise FRFError(f"{name} must be an array of real numbers: {exc}") from None
    if f.ndim != 1:
        raise FRFError(f"{name} must be one-dimensional, got shape {f.shape}")
    if f.size == 0:
        raise FRFError(f"{name} is empty: at least one frequency is needed")
    bad = np.flatnonzero(~np.isfinite(f))
    if bad.size:
        raise FRFError(f"{name}[{bad[0]}] = {f[bad[0]]} is not finite")
    bad = np.flatnonzero(f <= 0)
    if bad.size:
        raise FRFError(f"{name}[{bad[0]}] = {f[bad[0]]} Hz is not positive")
    bad = np.flatnonzero(np.diff(f) <= 0)
    if bad.size:
        k = bad[0]
        raise FRFError(
            f"{name} must be strictly increasing: "
            f"{name}[{k}] = {f[k]} >= {name}[{k + 1}] = {f[k + 1]}"
        )
    return f


@dataclass
class FRF:
    """Frequency-response data of a (MIMO) system.

    Parameters
    ----------
    f_hz : array_like, shape (N,)
        Frequencies in Hz, positive, finite, strictly increasing.
    H : array_like, complex, shape (N, ny, nu)
        Response; a 1-D array of shape (N,) is accepted for SISO data and reshaped.
    input_units, output_units : tuple of str, optional
        Units of each input (length nu) and output (length ny); default ``""``.
    noise_var : array_like, real, shape (N, ny, nu), optional
        Per-line variance of the estimate of ``H`` (of the complex value, i.e.
        ``E|H_est - H|^2``), non-negative.
    input_names, output_names : tuple of str, optional
        Signal names; default ``u1..`` and ``y1..``.
    """

    f_hz: np.ndarray
    H: np.ndarray
    input_units: tuple = None
    output_units: tuple = None
    noise_var: np.ndarray | None = None
    input_names: tuple = None
    output_names: tuple = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        self.f_hz = _check_grid(self.f_hz)
        try:
            H = np.asarray(self.H, dtype=complex)
        except (TypeError, ValueError) as exc:
            raise FRFError(f"H must be a complex numeric array: {exc}") from None
        if H.ndim == 1:
            H = H.reshape(-1, 1, 1)
        self.H = H
        if H.ndim == 3:
            _, ny, nu = H.shape
            if self.input_units is None:
                self.input_units = ("",) * nu
            if self.output_units is None:
                self.output_units = ("",) * ny
            if self.input_names is None:
                self.input_names = tuple(f"u{j + 1}" for j in range(nu))
            if self.output_names is None:
                self.output_names = tuple(f"y{i + 1}" for i in range(ny))
        for name in ("input_units", "output_units", "input_names", "output_names"):
            val = getattr(self, name)
            if isinstance(val, str):
                raise FRFError(f"{name} must be a sequence of strings, not a single string")
            if val is not None:
                setattr(self, name, tuple(str(v) for v in val))
        if self.noise_var is not None:
            try:
                self.noise_var = np.asarray(self.noise_var, dtype=float)
            except (TypeError, ValueError) as exc:
                raise FRFError(f"noise_var must be a real array: {exc}") from None
        self.validate()

    # ------------------------------------------------------------------ checks
    def validate(self) -> FRF:
        """Check all invariants; raise :class:`FRFError` naming the offending entry."""
        f = _check_grid(self.f_hz)
        H = self.H
        if H.ndim != 3:
            raise FRFError(f"H must have shape (N, ny, nu), got {H.shape}")
        if H.shape[0] != f.size:
            raise FRFError(
                f"H has {H.shape[0]} frequency lines but f_hz has {f.size}; "
                "H must have shape (N, ny, nu)"
            )
        if H.shape[1] == 0 or H.shape[2] == 0:
            raise FRFError(f"H must have at least one output and one input, got {H.shape}")
        bad = np.argwhere(~np.isfinite(H))
        if bad.size:
            k, i, j = bad[0]
            raise FRFError(
                f"H[{k}, {i}, {j}] (line {k}, f = {f[k]:.6g} Hz, output {i}, input {j}) "
                f"is not finite: {H[k, i, j]}"
            )
        _, ny, nu = H.shape
        for name, n in (
            ("input_units", nu),
            ("output_units", ny),
            ("input_names", nu),
            ("output_names", ny),
        ):
            val = getattr(self, name)
            if val is None or len(val) != n:
                raise FRFError(f"{name} must have {n} entries, got {val!r}")
        if self.noise_var is not None:
            v = self.noise_var
            if v.shape != H.shape:
                raise FRFError(f"noise_var must have the shape of H {H.shape}, got {v.shape}")
            bad = np.argwhere(~np.isfinite(v) | (v < 0))
            if bad.size:
                k, i, j = bad[0]
                raise FRFError(
                    f"noise_var[{k}, {i}, {j}] = {v[k, i, j]} must be finite and non-negative"
                )
        return self

    # ------------------------------------------------------------- properties
    @property
    def ny(self) -> int:
        return self.H.shape[1]

    @property
    def nu(self) -> int:
        return self.H.shape[2]

    @property
    def n_lines(self) -> int:
        return self.f_hz.size

    @property
    def omega(self) -> np.ndarray:
        """Angular frequencies in rad/s, shape (N,)."""
        return 2 * np.pi * self.f_hz

    def __len__(self) -> int:
        return self.f_hz.size

    def sub(self, rows=None, cols=None) -> FRF:
        """Sub-block ``H[:, rows, cols]`` as a new FRF (rows/cols: index lists or slices)."""
        rows = slice(None) if rows is None else rows
        cols = slice(None) if cols is None else cols
        ri = np.arange(self.ny)[rows]
        ci = np.arange(self.nu)[cols]
        ri = np.atleast_1d(ri)
        ci = np.atleast_1d(ci)
        nv = None if self.noise_var is None else self.noise_var[:, ri][:, :, ci]
        return FRF(
            self.f_hz.copy(),
            self.H[:, ri][:, :, ci].copy(),
            input_units=tuple(self.input_units[j] for j in ci),
            output_units=tuple(self.output_units[i] for i in ri),
            noise_var=nv,
            input_names=tuple(self.input_names[j] for j in ci),
            output_names=tuple(self.output_names[i] for i in ri),
        )

    @classmethod
    def from_system(cls, sys, f_hz, **kwargs) -> FRF:
        """Exact FRF of an LTI system on ``f_hz`` (see :func:`freqresp`)."""
        f = _check_grid(f_hz)
        names = {}
        for attr, key in (("input_labels", "input_names"), ("output_labels", "output_names")):
            labels = getattr(sys, attr, None)
            if labels is not None and key not in kwargs:
                names[key] = tuple(labels)
        return cls(f, freqresp(sys, f), **names, **kwargs)

    @classmethod
    def from_frd(cls, frd, **kwargs) -> FRF:
        """FRF from python-control's :class:`control.FrequencyResponseData`.

        Parameters
        ----------
        frd : control.FrequencyResponseData
            Response of shape ``(ny, nu, N)`` on ``frd.omega`` in rad/s (positive, strictly
            increasing; a grid that contains 0 is refused).
        **kwargs
            Passed to :class:`FRF` (units, ``noise_var``); names default to the FRD's
            signal labels.

        Returns
        -------
        FRF
            ``H`` of shape ``(N, ny, nu)`` on ``f_hz = omega / (2 pi)``.
        """
        if not isinstance(frd, control.FrequencyResponseData):
            raise FRFError(f"from_frd needs a control.FrequencyResponseData, "
                           f"got {type(frd).__name__}")
        names = {}
        for attr, key in (("input_labels", "input_names"), ("output_labels", "output_names")):
            labels = getattr(frd, attr, None)
            if labels is not None and key not in kwargs:
                names[key] = tuple(labels)
        fresp = np.asarray(frd.frdata, dtype=complex).reshape(frd.noutputs, frd.ninputs, -1)
        omega = np.asarray(frd.omega, dtype=float)
        return cls(omega / (2 * np.pi), np.moveaxis(fresp, -1, 0), **names, **kwargs)

    def to_frd(self) -> control.FrequencyResponseData:
        """This FRF as python-control's :class:`control.FrequencyResponseData`.

        Returns
        -------
        control.FrequencyResponseData
            Response of shape ``(ny, nu, N)`` on ``omega = 2 pi f_hz`` in rad/s, with this
            FRF's signal names as labels. Units and ``noise_var`` have no place in an FRD
            and are not carried over.
        """
        return control.frd(np.moveaxis(self.H, 0, -1).copy(), self.omega,
                           inputs=list(self.input_names), outputs=list(self.output_names))


# --------------------------------------------------------------------------- evaluation
def _ss_data(sys):
    if isinstance(sys, control.TransferFunction):
        return None
    if isinstance(sys, control.StateSpace):
        return (*ss_matrices(sys), sys.dt)
    raise InputError(
        "freqresp expects a python-control StateSpace or TransferFunction, "
        f"got {type(sys).__name__}"
    )


def _points(f_hz, dt) -> np.ndarray:
    w = 2 * np.pi * f_hz
    if dt is None or dt == 0 or dt is True:
        if dt is True:
            raise InputError(
                "discrete system without a sample time (dt=True) cannot be evaluated in Hz"
            )
        return 1j * w
    return np.exp(1j * w * dt)


def _backsub(T, Bt, s, Cl):
    """Cl (sI - T)^-1 Bt for upper-triangular T at all points s: shape (N, ny, m).

    Loop over the k states (not the frequencies); each step is one matrix-vector product
    over all N points and m columns (layout (k, N*m), contiguous).
    """
    k, m = Bt.shape
    N = s.size
    den = s[None, :] - np.diag(T)[:, None]  # (k, N)
    if np.any(den == 0):
        raise InputError("an evaluation point coincides with a pole of the system")
    inv = (1.0 / den)[:, :, None]  # (k, N, 1)
    X = np.empty((k, N, m), dtype=complex)
    Xf = X.reshape(k, N * m)
    for i in range(k - 1, -1, -1):
        if i + 1 < k:
            rhs = (T[i, i + 1:] @ Xf[i + 1:]).reshape(N, m) + Bt[i][None, :]
        else:
            rhs = np.broadcast_to(Bt[i][None, :], (N, m))
        X[i] = rhs * inv[i]
    ny = Cl.shape[0]
    return (Cl @ Xf).reshape(ny, N, m).transpose(1, 0, 2)


def _modal_terms(T2, B2, C2, s, kappa_max=1e8):
    """Modal form of C2 (sI - T2)^-1 B2 (distinct eigenvalues), or None if near-defective.

    ``H(s) = sum_j r_j(s) Q_j`` with ``r_j = 1/(s - lambda_j)`` and rank-one residues
    ``Q_j = (C2 v_j)(w_j^T B2)``. Returns ``(F, Q)`` with F (N, n2), Q (n2, ny*nu), so the
    block is the single product F @ Q. None if the eigenvector matrix is ill conditioned.
    """
    n2 = T2.shape[0]
    lam, V = scipy.linalg.eig(T2)
    try:
        cond = np.linalg.cond(V)
    except np.linalg.LinAlgError:
        return None
    if not np.isfinite(cond) or cond > kappa_max:
        return None
    R = np.linalg.solve(V, B2)  # (n2, nu)
    G = C2 @ V  # (ny, n2)
    den = s[:, None] - lam[None, :]
    if np.any(den == 0):
        raise InputError("an evaluation point coincides with a pole of the system")
    ny, nu = C2.shape[0], B2.shape[1]
    Q = (G.T[:, :, None] * R[:, None, :]).reshape(n2, ny * nu)
    return 1.0 / den, Q


def _cluster_terms(T11, B1, C1, s, rtol=1e-9):
    """C1 (sI - T11)^-1 B1 for one cluster of (near-)equal eigenvalues of triangular T11.

    With lambda_c the mean of the diagonal and N the strictly upper part of T11,
    ``(sI - lambda_c I - N)^-1 = sum_{j<k} N^j / (s - lambda_c)^(j+1)`` exactly (N is
    nilpotent), so the block is one product (N x J) @ (J x ny*nu). Moving the diagonal to
    lambda_c is a perturbation of the size of the cluster spread (zero for exactly
    repeated eigenvalues, e.g. structurally isolated rigid-body modes), so the result is
    verified against triangular back substitution at the points closest to and farthest
    from the cluster. Returns ``(F, Q)``, or an explicit (N, ny, nu) array from back
    substitution if the check fails (relative difference > ``rtol``).
    """
    k = T11.shape[0]
    lam_c = np.mean(np.diag(T11))
    Nn = np.triu(T11, 1)
    den = s - lam_c
    if np.any(den == 0):
        raise InputError("an evaluation point coincides with a pole of the system")
    dmin = float(np.min(np.abs(den)))
    Ms = []
    peak = 0.0  # largest term size at the point closest to the cluster
    P = B1.astype(complex)
    for j in range(k):
        M = (C1 @ P).reshape(-1)
        size = np.linalg.norm(M) / dmin ** (j + 1)
        if j > 0 and size <= 1e-15 * peak:
            break  # negligible at every point (terms only shrink farther away)
        peak = max(peak, size)
        Ms.append(M)
        P = Nn @ P
        if not np.any(P):
            break
    Q = np.array(Ms)  # (J, ny*nu)
    z = 1.0 / den
    F = np.cumprod(np.repeat(z[:, None], Q.shape[0], axis=1), axis=1)
    order = np.argsort(np.abs(den))
    idx = np.unique(np.r_[order[:3], order[-1:], order[:: max(1, s.size // 3)]])
    Hb = _backsub(T11, B1, s[idx], C1)
    Hc = (F[idx] @ Q).reshape(Hb.shape)
    scale = np.maximum(np.abs(Hb).max(axis=(1, 2)), np.finfo(float).tiny)
    err = np.abs(Hc - Hb).max(axis=(1, 2)) / scale
    if not np.all(err <= rtol):
        return _backsub(T11, B1, s, C1)
    return F, Q


def _clusters(lam, delta):
    """Groups (index arrays) of eigenvalues closer than delta (connected components), size > 1."""
    n = lam.size
    close = np.abs(lam[:, None] - lam[None, :]) < delta
    seen = np.zeros(n, bool)
    groups = []
    for i in range(n):
        if seen[i] or close[i].sum() == 1:
            continue
        comp = {i}
        stack = [i]
        while stack:
            j = stack.pop()
            for m in np.flatnonzero(close[j]):
                if m not in comp:
                    comp.add(int(m))
                    stack.append(int(m))
        idx = np.array(sorted(comp))
        seen[idx] = True
        groups.append(idx)
    return groups


def _terms(T, Bt, Ct, s, delta, out_terms, out_explicit, triangular=True):
    """Split T (upper triangular, or general if ``triangular`` is False) into clusters of
    (near-)multiple eigenvalues and a well-separated rest; append the evaluation terms."""
    n = T.shape[0]
    lam = np.diag(T).copy() if triangular else scipy.linalg.eigvals(T)
    groups = _clusters(lam, delta)
    if not groups:
        mt = _modal_terms(T, Bt, Ct, s)
        if mt is None:
            if not triangular:
                T, U = scipy.linalg.schur(T.astype(complex), output="complex")
                Bt, Ct = U.conj().T @ Bt, Ct @ U
            out_explicit.append(_backsub(T, Bt, s, Ct))
        else:
            out_terms.append(mt)
        return
    if not triangular:
        T, U = scipy.linalg.schur(T.astype(complex), output="complex")
        Bt, Ct = U.conj().T @ Bt, Ct @ U
        lam = np.diag(T).copy()
    centre = lam[groups[0]]
    select = (np.min(np.abs(lam[:, None] - centre[None, :]), axis=1) < delta).astype(np.int32)
    T, U, _, k, _, _, info = scipy.linalg.lapack.ztrsen(select, T, np.eye(n, dtype=complex),
                                                         job="N")
    if info != 0:  # pragma: no cover - LAPACK reordering failed (ill-conditioned swap)
        k = 0
    Bt = U.conj().T @ Bt
    Ct = Ct @ U
    if k == 0 or k != len(groups[0]):  # ordering did not isolate the cluster: be safe
        out_explicit.append(_backsub(T, Bt, s, Ct))
        return
    if k == n:
        res = _cluster_terms(T, Bt, Ct, s)
        (out_explicit if isinstance(res, np.ndarray) else out_terms).append(res)
        return
    T11, T12, T22 = T[:k, :k], T[:k, k:], T[k:, k:]
    # T11 X - X T22 = -T12 (both triangular: LAPACK ztrsyl directly)
    X, scale, info = scipy.linalg.lapack.ztrsyl(T11, T22, -T12, isgn=-1)
    if info == 0 and scale != 0:
        X = X / scale
    else:
        X = np.full_like(T12, np.nan)
    if not np.all(np.isfinite(X)) or np.linalg.norm(X, 1) > 1e8 * max(1.0, np.linalg.norm(T12, 1)):
        out_explicit.append(_backsub(T, Bt, s, Ct))
        return
    B1 = Bt[:k] - X @ Bt[k:]
    C2 = Ct[:, :k] @ X + Ct[:, k:]
    res = _cluster_terms(T11, B1, Ct[:, :k], s)
    (out_explicit if isinstance(res, np.ndarray) else out_terms).append(res)
    _terms(T22, Bt[k:], C2, s, delta, out_terms, out_explicit)


def ss_freqresp(A, B, C, D, s, method: str = "auto") -> np.ndarray:
    """Evaluate ``C (sI - A)^-1 B + D`` at complex points ``s`` (vectorized).

    Algorithm (``method="auto"``): balance A (diagonal similarity), reduce it to complex
    Schur form, split off each cluster of (near-)multiple eigenvalues (e.g. the defective
    double eigenvalue 0 of a rigid-body mode) by reordering and a Sylvester equation,
    evaluate each cluster exactly through its nilpotent part (checked against triangular
    back substitution) and the well-separated rest in modal form (accepted only if its
    eigenvector matrix is well conditioned). All blocks then reduce to one matrix product
    (N x M) @ (M x ny*nu). If a check fails, that block is evaluated by back substitution
    on its Schur form (``method="schur"`` does this for the whole system: slower, a loop
    over the states). Finally the result is checked at three points spread over ``|s|``
    against a dense solve on the original matrices: balancing can harm a stiff, badly scaled
    system (a closed loop with a 1.7e9 rad/s controller pole came out 6 % off). If the two
    differ by more than 1e-5 (relative to the largest entry), the response is computed by
    that dense solve at every point instead.

    Parameters
    ----------
    A, B, C, D : ndarray
        State-space matrices, shapes (n, n), (n, nu), (ny, n), (ny, nu).
    s : ndarray, complex, shape (N,)
        Evaluation points (``jw`` or ``exp(jw dt)``).
    method : {"auto", "schur"}

    Returns
    -------
    H : ndarray, complex, shape (N, ny, nu)
    """
    with one_blas_thread():
        return _ss_freqresp(A, B, C, D, s, method)


def _ss_freqresp(A, B, C, D, s, method):
    s = np.asarray(s, dtype=complex).ravel()
    A = np.asarray(A, float)
    D = np.asarray(D, float)
    n = A.shape[0]
    ny, nu = D.shape
    if method not in ("auto", "schur"):
        raise InputError(f"method must be 'auto' or 'schur', got {method!r}")
    if n == 0 or ny == 0 or nu == 0:
        return np.broadcast_to(D.astype(complex), (s.size, ny, nu)).copy()
    Ab, Tb = scipy.linalg.matrix_balance(A, permute=True)
    Bb = np.linalg.solve(Tb, B)
    Cb = C @ Tb
    if method == "schur":
        T, U = scipy.linalg.schur(Ab.astype(complex), output="complex")
        out = _backsub(T, U.conj().T @ Bb, s, Cb @ U)
        if np.any(D):
            out += D
    else:
        terms, explicit = [], []
        delta = 1e-3 * max(1.0, np.linalg.norm(Ab, 1))
        _terms(Ab, Bb.astype(complex), Cb.astype(complex), s, delta, terms, explicit,
               triangular=False)
        if np.any(D):  # D as one more term: a column of ones times D (no extra pass)
            terms.append((np.ones((s.size, 1), complex), D.reshape(1, ny * nu).astype(complex)))
        if terms:
            F = np.hstack([t[0] for t in terms]) if len(terms) > 1 else terms[0][0]
            Q = np.vstack([t[1] for t in terms]) if len(terms) > 1 else terms[0][1]
            out = (F @ Q).reshape(s.size, ny, nu)
        else:
            out = np.zeros((s.size, ny, nu), complex)
        for e in explicit:
            out += e
    if not _spot_check(A, B, C, D, s, out):
        # balancing can harm a stiff, badly scaled system (a closed loop with a controller
        # pole at 1.7e9 rad/s: 6 % error); then solve densely on the original matrices
        try:
            out = _dense_freqresp(A, np.asarray(B, float), np.asarray(C, float), D, s)
        except np.linalg.LinAlgError:  # a point exactly at an eigenvalue: keep the result
            pass
    return out


def _dense_freqresp(A, B, C, D, s, chunk: int = 256):
    """``C (sI - A)^-1 B + D`` by an LU solve per point (partial pivoting, backward stable
    for each point), in chunks of ``chunk`` points to bound the memory."""
    n = A.shape[0]
    eye = np.eye(n)
    out = np.empty((s.size, C.shape[0], B.shape[1]), complex)
    for i in range(0, s.size, chunk):
        sk = s[i: i + chunk]
        X = np.linalg.solve(sk[:, None, None] * eye - A, np.broadcast_to(B, (sk.size,) + B.shape))
        out[i: i + chunk] = C @ X + D
    return out


def _spot_check(A, B, C, D, s, H, rtol: float = 1e-5) -> bool:
    """Compare ``H v`` (one probe input ``v``) at the smallest and largest ``|s|`` and the
    middle point with a dense LU solve on the original (unbalanced) matrices; True if they
    agree to ``rtol`` relative to the point's largest entry times ``sum(v)`` (or the
    response is too small to judge)."""
    N = s.size
    if N == 0:
        return True
    a = np.abs(s)
    idx = np.unique([int(np.argmin(a)), N // 2, int(np.argmax(a))])  # ends and middle
    nu = B.shape[1]
    # one probe input v (all inputs, unequal weights) instead of every column: H v is
    # compared, which is wrong whenever H is (generically)
    v = 1.0 + np.arange(nu) / max(nu, 1)
    try:
        ref = _dense_freqresp(A, (B @ v)[:, None], C, (D @ v)[:, None], s[idx])[..., 0]
    except np.linalg.LinAlgError:  # a point at an eigenvalue: nothing to compare
        return True
    scale = np.max(np.abs(H[idx]), axis=(1, 2)) * np.sum(v)  # ||H v|| <= ||H||max sum(v)
    err = np.max(np.abs(H[idx] @ v - ref), axis=1)
    judge = np.isfinite(scale) & (scale > 0)
    return bool(np.all(err[judge] <= rtol * scale[judge]))


def freqresp(sys, f_hz) -> np.ndarray:
    """Exact frequency response of an LTI system on a grid (vectorized).

    Parameters
    ----------
    sys : control.StateSpace or control.TransferFunction
        Continuous-time (evaluated at ``s = j 2 pi f``) or discrete-time with a sample time
        ``dt`` (evaluated at ``z = exp(j 2 pi f dt)``).
    f_hz : array_like, shape (N,)
        Frequencies in Hz (positive, strictly increasing).

    Returns
    -------
    H : ndarray, complex, shape (N, ny, nu)

    Raises
    ------
    FRFError
        If the grid is invalid.
    InputError
        If ``sys`` is not an LTI object or a frequency hits a pole.
    """
    f = _check_grid(f_hz)
    data = _ss_data(sys)
    if data is None:  # TransferFunction: polynomial evaluation per entry
        s = _points(f, sys.dt)
        ny, nu = sys.noutputs, sys.ninputs
        H = np.empty((f.size, ny, nu), dtype=complex)
        for i in range(ny):
            for j in range(nu):
                num = np.asarray(sys.num[i][j], float)
                den = np.asarray(sys.den[i][j], float)
                d = np.polyval(den, s)
                if np.any(d == 0):
                    raise InputError("a frequency coincides with a pole of the transfer function")
                H[:, i, j] = np.polyval(num, s) / d
        return H
    A, B, C, D, dt = data
    return ss_freqresp(A, B, C, D, _points(f, dt))


def interp_frf(f_hz, H, f_query) -> np.ndarray:
    """Interpolate an FRF at ``f_query`` (log-magnitude and unwrapped phase, linear in log f).

    Raises :class:`FRFError` if a query frequency lies outside ``[f_hz[0], f_hz[-1]]``.
    Returns shape ``(M, ny, nu)``.
    """
    f = _check_grid(f_hz)
    H = np.asarray(H, dtype=complex)
    q = np.atleast_1d(np.asarray(f_query, float))
    if np.any(q < f[0] * (1 - 1e-12)) or np.any(q > f[-1] * (1 + 1e-12)):
        raise FRFError(
            f"frequency {q.min():.6g}..{q.max():.6g} Hz lies outside the FRF grid "
            f"{f[0]:.6g}..{f[-1]:.6g} Hz; extrapolation is not done"
        )
    if H.ndim == 1:
        H = H.reshape(-1, 1, 1)
    lf = np.log(f)
    lq = np.log(np.clip(q, f[0], f[-1]))
    mag = np.log(np.abs(H) + np.finfo(float).tiny)
    ph = np.unwrap(np.angle(H), axis=0)
    out = np.empty((q.size,) + H.shape[1:], dtype=complex)
    for i in range(H.shape[1]):
        for j in range(H.shape[2]):
            m = np.interp(lq, lf, mag[:, i, j])
            p = np.interp(lq, lf, ph[:, i, j])
            out[:, i, j] = np.exp(m + 1j * p)
    return out


# --------------------------------------------------------------------------- I/O
# (defined below; kept in this module because the FRF type owns its file formats)
_CSV_DOC = """CSV layout (one header row, one row per frequency line):

    f_hz, re_y1_u1, im_y1_u1, re_y1_u2, im_y1_u2, ..., re_y{ny}_u{nu}, im_y{ny}_u{nu}
    [, var_y1_u1, ..., var_y{ny}_u{nu}]

Column names are exactly ``f_hz``, ``re_<out>_<in>``, ``im_<out>_<in>`` (and optionally
``var_<out>_<in>``), with <out>, <in> the 1-based indices ``y<i>`` and ``u<j>``, output
index varying slowest. Lines starting with ``#`` before the header carry metadata as
JSON lists of strings, ``# input_units: ["V", "V"]`` / ``# output_units: ["m"]`` /
``# input_names: [...]`` / ``# output_names: [...]`` (any text: empty strings, commas,
unicode). A plain comma-separated list (``# input_units: V,V``, files of older versions)
is read too; there an empty value means "no unit" for every signal.
The file is UTF-8 (a byte-order mark is accepted) and at most 256 MiB.
"""

#: largest FRF file read (bytes). A 14x14 FRF takes about 10 kB per line as CSV and 3 kB as
#: npz/mat, so this holds some 25 000 CSV lines of the largest benchmark plant (the
#: benchmark grids have 1 000 to 10 000); a file beyond it is refused before it is read.
MAX_FRF_BYTES = 256 * 2**20
_SIZE_REASON = ("a 14x14 FRF on 25 000 lines fits in it; a larger file is almost surely "
                "not an FRF and would be read into memory whole")
_META_KEYS = ("input_units", "output_units", "input_names", "output_names")


def save_frf(frf: FRF, path) -> Path:
    """Write an FRF to ``.npz``, ``.csv`` or ``.mat`` (by file suffix).

    Parameters
    ----------
    frf : FRF
        Response ``H`` of shape ``(N, ny, nu)`` on ``f_hz`` in Hz.
    path : str or Path
        Target file; its suffix (``.npz``, ``.csv`` or ``.mat``) selects the format.

    Returns
    -------
    Path
        The file written.

    Notes
    -----
    ``.mat`` follows MATLAB's ``idfrd`` layout: ``Frequency`` (N x 1, rad/s when
    ``FrequencyUnit`` is ``'rad/s'``; we write Hz with ``FrequencyUnit = 'Hz'``),
    ``ResponseData`` (ny x nu x N complex), plus ``InputUnit``/``OutputUnit`` cell arrays
    and optional ``NoiseVariance`` (ny x nu x N). The CSV layout is :data:`_CSV_DOC`.
    """
    frf.validate()
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".npz":
        extra = {} if frf.noise_var is None else {"noise_var": frf.noise_var}
        np.savez(
            path,
            f_hz=frf.f_hz,
            H=frf.H,
            input_units=np.array(frf.input_units, dtype=str),
            output_units=np.array(frf.output_units, dtype=str),
            input_names=np.array(frf.input_names, dtype=str),
            output_names=np.array(frf.output_names, dtype=str),
            **extra,
        )
    elif suffix == ".csv":
        ny, nu = frf.ny, frf.nu
        header = ["f_hz"]
        for i in range(ny):
            for j in range(nu):
                header += [f"re_y{i + 1}_u{j + 1}", f"im_y{i + 1}_u{j + 1}"]
        if frf.noise_var is not None:
            header += [f"var_y{i + 1}_u{j + 1}" for i in range(ny) for j in range(nu)]
        N = frf.n_lines
        cols = [frf.f_hz[:, None]]
        Hf = frf.H.reshape(N, ny * nu)
        ri = np.empty((N, 2 * ny * nu))
        ri[:, 0::2] = Hf.real
        ri[:, 1::2] = Hf.imag
        cols.append(ri)
        if frf.noise_var is not None:
            cols.append(frf.noise_var.reshape(N, ny * nu))
        data = np.hstack(cols)
        with open(path, "w", newline="", encoding="utf-8") as fh:
            for key in _META_KEYS:
                fh.write(f"# {key}: {json.dumps(list(getattr(frf, key)), ensure_ascii=False)}\n")
            w = csv.writer(fh)
            w.writerow(header)
            for row in data:
                w.writerow([repr(float(x)) for x in row])
    elif suffix == ".mat":
        md = {
            "Frequency": frf.f_hz[:, None],
            "FrequencyUnit": "Hz",
            "ResponseData": np.transpose(frf.H, (1, 2, 0)),
            "InputUnit": np.array(frf.input_units, dtype=object),
            "OutputUnit": np.array(frf.output_units, dtype=object),
            "InputName": np.array(frf.input_names, dtype=object),
            "OutputName": np.array(frf.output_names, dtype=object),
        }
        if frf.noise_var is not None:
            md["NoiseVariance"] = np.transpose(frf.noise_var, (1, 2, 0))
        scipy.io.savemat(path, md)
    else:
        raise FRFError(f"unknown FRF file type {path.suffix!r}; use .npz, .csv or .mat")
    return path


def _as_str_tuple(x, field_name, path):
    if x is None:
        return None
    arr = np.asarray(x, dtype=object).ravel()
    out = []
    for v in arr:
        if isinstance(v, np.ndarray):
            v = v.ravel()
            v = "" if v.size == 0 else v[0]
        out.append(str(v))
    return tuple(out)


def _real_array(arr, field_name, path):
    a = np.asarray(arr)
    if a.dtype.kind in "USO":
        raise FRFError(
            f"{path}: field '{field_name}' holds text ({a.dtype}), expected numbers; "
            "complex data must be stored as numeric complex (npz/mat) or as re/im columns (csv)"
        )
    return a


def load_frf(path) -> FRF:
    """Read an FRF from ``.npz``, ``.csv`` or ``.mat`` (see :func:`save_frf` for layouts).

    Parameters
    ----------
    path : str or Path
        A file written by :func:`save_frf`, by MATLAB's ``idfrd`` (``.mat``) or by hand
        (``.csv``).

    Returns
    -------
    FRF
        Response ``H`` of shape ``(N, ny, nu)`` on ``f_hz`` in Hz, with units, names and
        ``noise_var`` where the file has them.

    Raises
    ------
    FRFError
        For a missing file, a folder, an empty, oversized (> :data:`MAX_FRF_BYTES`, checked
        before reading), binary, truncated or malformed file, object arrays, a missing
        field, a wrong shape, complex data stored as text, and degenerate data (see
        :func:`check_degenerate`); the message is one line naming the file and the field.
    """
    from rcrid.safeio import check_input_file

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".npz", ".csv", ".mat"):
        if path.is_dir():
            raise FRFError(f"FRF file {path} is a folder, not a file")
        if not path.exists():
            raise FRFError(f"FRF file {path} does not exist")
        raise FRFError(f"unknown FRF file type {path.suffix!r} for {path}; use .npz, .csv or "
                       ".mat")
    size = check_input_file(path, "FRF file", max_bytes=MAX_FRF_BYTES, reason=_SIZE_REASON,
                            error=FRFError)
    loader = {".npz": _load_npz, ".csv": _load_csv, ".mat": _load_mat}[suffix]
    try:
        frf = loader(path)
    except MemoryError:
        raise FRFError(f"{path}: not enough memory to read the file "
                       f"({size / 2**20:.1f} MiB)") from None
    check_degenerate(frf, str(path))
    return frf


def check_degenerate(frf: FRF, source: str = "FRF") -> FRF:
    """Refuse data that no identification can use: H zero at every line, or an input
    (column) or output (row) whose response is zero at every line.

    Non-finite entries are refused by :meth:`FRF.validate`.
    """
    H = frf.H
    if not np.any(H):
        raise FRFError(f"{source}: the FRF is zero at every frequency line (all "
                       f"{frf.n_lines} lines, {frf.ny}x{frf.nu}); not a measured response")
    zero_in = np.flatnonzero(~np.any(H, axis=(0, 1)))
    if zero_in.size:
        j = int(zero_in[0])
        raise FRFError(f"{source}: input {j + 1} ({frf.input_names[j]!r}) has a response that "
                       "is zero at every frequency line (column of H); it excites nothing")
    zero_out = np.flatnonzero(~np.any(H, axis=(0, 2)))
    if zero_out.size:
        i = int(zero_out[0])
        raise FRFError(f"{source}: output {i + 1} ({frf.output_names[i]!r}) has a response "
                       "that is zero at every frequency line (row of H); it measures nothing")
    return frf


def load_frf_for(path, ny: int | None = None, nu: int | None = None, *, key: str = "frf.file",
                 plant: str = "the plant") -> FRF:
    """:func:`load_frf`, then check that the FRF has the plant's size ``ny x nu``.

    The error names the study key, the file, both sizes and ``plant`` (a description such
    as ``"the three_mass plant of study 'x'"``).
    """
    frf = load_frf(path)
    if (ny is not None and frf.ny != ny) or (nu is not None and frf.nu != nu):
        raise FRFError(f"{key} = {str(path)!r}: the FRF is {frf.ny}x{frf.nu} (outputs x "
                       f"inputs) but {plant} is {ny}x{nu}; give the FRF of its {ny} output(s) "
                       f"x {nu} input(s)")
    return frf


def _load_npz(path: Path) -> FRF:
    from rcrid.safeio import read_npz

    z = read_npz(path, "FRF file", max_bytes=MAX_FRF_BYTES, reason=_SIZE_REASON,
                 error=FRFError)
    for key in ("f_hz", "H"):
        if key not in z:
            raise FRFError(f"{path}: missing field '{key}' (fields present: {sorted(z)})")
    f = _real_array(z["f_hz"], "f_hz", path)
    H = _real_array(z["H"], "H", path)
    if H.ndim != 3:
        raise FRFError(f"{path}: field 'H' must have shape (N, ny, nu), got {H.shape}")
    kw = {}
    for key in _META_KEYS:
        if key in z:
            kw[key] = tuple(str(v) for v in z[key].ravel())
    if "noise_var" in z:
        kw["noise_var"] = _real_array(z["noise_var"], "noise_var", path)
    try:
        return FRF(f, H, **kw)
    except FRFError as exc:
        raise FRFError(f"{path}: {exc}") from None


def _csv_meta(path: Path, key: str, val: str):
    """A metadata value: a JSON list of strings, or (older files) a comma-separated list,
    where an empty value is returned as ``None`` (filled with ``""`` once the size is known)."""
    v = val.strip()
    if v.startswith("["):
        try:
            out = json.loads(v)
        except ValueError as exc:
            raise FRFError(f"{path}: metadata '# {key}:' is not a JSON list ({exc})") from None
        if not isinstance(out, list) or not all(isinstance(x, str) for x in out):
            raise FRFError(f"{path}: metadata '# {key}:' must be a JSON list of strings")
        return tuple(out)
    if not v:
        return None
    return tuple(x.strip() for x in v.split(","))


def _load_csv(path: Path) -> FRF:
    from rcrid.safeio import read_text

    text = read_text(path, "FRF file", max_bytes=MAX_FRF_BYTES, reason=_SIZE_REASON,
                     error=FRFError)
    meta = {}
    body = []
    for ln in text.splitlines():
        if ln.startswith("#"):
            if ":" in ln:
                key, _, val = ln[1:].partition(":")
                key = key.strip()
                if key in _META_KEYS:
                    meta[key] = _csv_meta(path, key, val)
        elif ln.strip():
            body.append(ln)
    del text
    if not body:
        raise FRFError(f"{path}: no header row and no data (empty file)")
    rows = csv.reader(body)
    header = [h.strip() for h in next(rows)]
    if len(body) < 2:
        raise FRFError(f"{path}: header present but no data rows")
    if not header or header[0] != "f_hz":
        raise FRFError(f"{path}: first column must be 'f_hz', got {header[:1]}; "
                       + _CSV_DOC.split("\n\n")[0].strip().rstrip(":"))
    re_cols = [h for h in header if h.startswith("re_")]
    if not re_cols:
        raise FRFError(f"{path}: missing 're_y<i>_u<j>' columns (see the CSV layout of "
                       "rcrid.frf.save_frf)")
    try:
        pairs = [tuple(int(p[1:]) for p in h[3:].split("_")) for h in re_cols]
        if any(len(p) != 2 for p in pairs):
            raise ValueError
    except ValueError:
        raise FRFError(f"{path}: column names must be re_y<i>_u<j>, got {re_cols[:4]}") from None
    ny = max(p[0] for p in pairs)
    nu = max(p[1] for p in pairs)
    idx = {h: k for k, h in enumerate(header)}
    for i in range(1, ny + 1):
        for j in range(1, nu + 1):
            for part in ("re", "im"):
                name = f"{part}_y{i}_u{j}"
                if name not in idx:
                    raise FRFError(f"{path}: missing column '{name}' for a {ny}x{nu} FRF")
    has_var = any(h.startswith("var_") for h in header)
    N = len(body) - 1
    vals = np.empty((N, len(header)))
    for r, row in enumerate(rows):
        if len(row) != len(header):
            raise FRFError(
                f"{path}: data row {r + 1} has {len(row)} columns, header has {len(header)}"
            )
        try:
            vals[r] = [float(cell) for cell in row]
        except ValueError:
            for c, cell in enumerate(row):
                try:
                    float(cell)
                except ValueError:
                    raise FRFError(
                        f"{path}: row {r + 1}, column '{header[c]}': {cell[:40]!r} is not a "
                        "real number (store complex values as separate re_/im_ columns)"
                    ) from None
    del body
    H = np.empty((N, ny, nu), dtype=complex)
    var = np.empty((N, ny, nu)) if has_var else None
    for i in range(ny):
        for j in range(nu):
            H[:, i, j] = vals[:, idx[f"re_y{i + 1}_u{j + 1}"]] + 1j * vals[
                :, idx[f"im_y{i + 1}_u{j + 1}"]
            ]
            if has_var:
                name = f"var_y{i + 1}_u{j + 1}"
                if name not in idx:
                    raise FRFError(f"{path}: missing column '{name}' (some var_ columns present)")
                var[:, i, j] = vals[:, idx[name]]
    kw = {}
    for key, n in (("input_units", nu), ("output_units", ny), ("input_names", nu),
                   ("output_names", ny)):
        if key in meta:
            v = meta[key]
            kw[key] = ("",) * n if v is None and key.endswith("units") else v
    try:
        return FRF(vals[:, 0], H, noise_var=var, **kw)
    except FRFError as exc:
        raise FRFError(f"{path}: {exc}") from None


def _load_mat(path: Path) -> FRF:
    try:
        md = scipy.io.loadmat(path, squeeze_me=False)
    except Exception as exc:
        raise FRFError(f"{path}: not a readable MATLAB .mat file ({exc})") from None
    for key in ("Frequency", "ResponseData"):
        if key not in md:
            present = [k for k in md if not k.startswith("__")]
            raise FRFError(f"{path}: missing field '{key}' (fields present: {present})")
    f = _real_array(md["Frequency"], "Frequency", path).astype(float).ravel()
    unit = "rad/s"
    if "FrequencyUnit" in md:
        unit = _as_str_tuple(md["FrequencyUnit"], "FrequencyUnit", path)[0].strip()
    if unit in ("rad/s", "rad/TimeUnit"):
        f = f / (2 * np.pi)
    elif unit not in ("Hz", "cycles/TimeUnit"):
        raise FRFError(f"{path}: FrequencyUnit {unit!r} not supported (use 'Hz' or 'rad/s')")
    R = _real_array(md["ResponseData"], "ResponseData", path)
    if R.ndim == 2 and f.size > 1 and R.shape == (1, f.size):
        R = R.reshape(1, 1, -1)
    if R.ndim != 3:
        raise FRFError(
            f"{path}: field 'ResponseData' must have shape ny x nu x N, got {R.shape}"
        )
    if R.shape[2] != f.size:
        raise FRFError(
            f"{path}: field 'ResponseData' has {R.shape[2]} lines (third dimension) but "
            f"'Frequency' has {f.size}; expected ny x nu x N"
        )
    kw = {}
    for key, mkey in (
        ("input_units", "InputUnit"),
        ("output_units", "OutputUnit"),
        ("input_names", "InputName"),
        ("output_names", "OutputName"),
    ):
        if mkey in md:
            kw[key] = _as_str_tuple(md[mkey], mkey, path)
    if "NoiseVariance" in md:
        nv = _real_array(md["NoiseVariance"], "NoiseVariance", path)
        if nv.shape != R.shape:
            raise FRFError(
                f"{path}: field 'NoiseVariance' has shape {nv.shape}, expected {R.shape}"
            )
        kw["noise_var"] = np.transpose(nv.real.astype(float), (2, 0, 1))
    try:
        return FRF(f, np.transpose(R, (2, 0, 1)), **kw)
    except FRFError as exc:
        raise FRFError(f"{path}: {exc}") from None
