"""State-space matrices of python-control systems, validated once for every module, and LTI
systems read from .npz, .mat or TOML files."""

from __future__ import annotations

import control
import numpy as np

from rcrid.errors import InputError

__all__ = ["ss_matrices", "plain_ss", "zoh", "load_state_space", "spectral_split"]


def ss_matrices(sys, what: str = "system", *, continuous: bool = False):
    """Float ``(A, B, C, D)`` of a python-control StateSpace or TransferFunction.

    Parameters
    ----------
    sys : control.StateSpace or control.TransferFunction
    what : str
        Name used in error messages.
    continuous : bool
        Require a continuous-time system.

    Returns
    -------
    A, B, C, D : ndarray
        Shapes (n, n), (n, m), (p, n), (p, m), also for n = 0.

    Raises
    ------
    InputError
        Not a python-control system, discrete when ``continuous``, or non-finite entries.
    """
    if isinstance(sys, control.TransferFunction):
        sys = control.ss(sys)
    if not isinstance(sys, control.StateSpace):
        raise InputError(f"{what} must be a python-control StateSpace or TransferFunction, "
                         f"got {type(sys).__name__}")
    if continuous and not sys.isctime():
        raise InputError(f"{what} must be continuous time (got dt={sys.dt})")
    n, m, p = sys.nstates, sys.ninputs, sys.noutputs
    A = np.asarray(sys.A, float).reshape(n, n)
    B = np.asarray(sys.B, float).reshape(n, m)
    C = np.asarray(sys.C, float).reshape(p, n)
    D = np.asarray(sys.D, float).reshape(p, m)
    for name, M in zip("ABCD", (A, B, C, D), strict=True):
        if not np.all(np.isfinite(M)):
            raise InputError(f"{what} matrix {name} contains NaN or Inf")
    return A, B, C, D


def plain_ss(sys, what: str = "system") -> control.StateSpace:
    """A copy of ``sys`` as a plain StateSpace: the same matrices and ``dt``, no signal names.

    Parameters
    ----------
    sys : control.StateSpace or control.TransferFunction
    what : str
        Name used in error messages.
    """
    A, B, C, D = ss_matrices(sys, what)
    return control.ss(A, B, C, D, sys.dt)


def spectral_split(A, B, C, select):
    """Split ``(A, B, C)`` into two decoupled parts by the spectrum of ``A``.

    An ordered real Schur form puts the eigenvalues chosen by ``select`` first, and a
    Sylvester equation removes the coupling block, so that in the new coordinates
    ``A = blkdiag(A1, A2)``: the transfer function is
    ``C1 (sI - A1)^-1 B1 + C2 (sI - A2)^-1 B2``, and each part is the (unique) spectral
    component of the system on its set of eigenvalues.

    Parameters
    ----------
    A, B, C : ndarray
        Shapes (n, n), (n, m), (p, n).
    select : callable
        ``select(lam) -> bool`` for an eigenvalue ``lam`` (complex); conjugate pairs must be
        chosen together.

    Returns
    -------
    first, second : tuple of ndarray
        ``(A1, B1, C1)`` with the chosen eigenvalues (``A1`` quasi-upper triangular, its
        eigenvalues on the diagonal) and ``(A2, B2, C2)`` with the others.
    cond : float
        ``1 + ||X||_2`` of the decoupling transformation ``[[I, X], [0, I]]``: the
        condition number of the split (large when chosen and other eigenvalues are close).

    Raises
    ------
    InputError
        If the selection splits a conjugate pair or the Schur reordering loses it.
    """
    import scipy.linalg

    A = np.asarray(A, float)
    B = np.asarray(B, float)
    C = np.asarray(C, float)
    n = A.shape[0]
    lam = np.linalg.eigvals(A) if n else np.zeros(0, complex)
    chosen = np.array([bool(select(complex(x))) for x in lam], dtype=bool)
    k = int(chosen.sum())
    if k in (0, n):
        empty = (np.zeros((0, 0)), np.zeros((0, B.shape[1])), np.zeros((C.shape[0], 0)))
        full = (A.copy(), B.copy(), C.copy())
        return (full, empty, 1.0) if k == n else (empty, full, 1.0)
    T, Z, sdim = scipy.linalg.schur(A, output="real",
                                    sort=lambda re, im: bool(select(complex(re, im))))
    if sdim != k:
        raise InputError(f"spectral split: {k} eigenvalues chosen but the ordered Schur form "
                         f"has {sdim} (a conjugate pair split by the selection)")
    T11, T12, T22 = T[:k, :k], T[:k, k:], T[k:, k:]
    X = scipy.linalg.solve_sylvester(T11, -T22, -T12)
    Bz = Z.T @ B
    Cz = C @ Z
    B1 = Bz[:k] - X @ Bz[k:]
    C2 = Cz[:, k:] + Cz[:, :k] @ X
    cond = 1.0 + float(np.linalg.norm(X, 2))
    return (T11.copy(), B1, Cz[:, :k].copy()), (T22.copy(), Bz[k:].copy(), C2), cond


def zoh(A, B, h: float, *, delta: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretization of ``dx/dt = A x + B u`` with step ``h``.

    Parameters
    ----------
    A : array (n, n)
    B : array (n, m) (a vector is taken as one column per state)
    h : float
        Step (s).
    delta : bool
        Return the delta-operator form instead of the shift form.

    Returns
    -------
    Ad, Bd : ndarray
        Shift form: ``Ad = expm(A h)``, ``Bd = int_0^h expm(A s) ds B``. Delta form:
        ``(A Psi, Psi B)`` with ``Psi = (1/h) int_0^h expm(A s) ds``, so that
        ``Ad = I + h A Psi`` and ``Bd = h Psi B`` without the cancellation of
        ``(Ad - I) / h`` at fast sampling.

    Notes
    -----
    One matrix exponential of an augmented matrix (Van Loan): ``[[A, B], [0, 0]] h`` for
    the shift form, ``[[A, I], [0, 0]] h`` for the delta form. Both are exact for a
    singular ``A`` (rigid-body modes). The plant FMU, the reference loop, the HIL plant and
    the delta-form discretization of controllers all call this function, so they integrate
    identically.
    """
    import scipy.linalg

    A = np.atleast_2d(np.asarray(A, dtype=float))
    n = A.shape[0] if A.size else 0
    B = np.asarray(B, dtype=float)
    B = B.reshape(n, -1) if B.ndim != 2 else B
    if delta:
        if n == 0:
            return A.reshape(0, 0).copy(), B.copy()
        M = np.zeros((2 * n, 2 * n))
        M[:n, :n] = A * h
        M[:n, n:] = np.eye(n) * h
        Psi = scipy.linalg.expm(M)[:n, n:] / h
        return A @ Psi, Psi @ B
    nu = B.shape[1]
    M = np.zeros((n + nu, n + nu))
    M[:n, :n] = A * h
    M[:n, n:] = B * h
    E = scipy.linalg.expm(M)
    return E[:n, :n].copy(), E[:n, n:].copy()


def load_state_space(path, key: str = "file") -> control.StateSpace:
    """A continuous-time LTI system from a file: ``.npz``, ``.mat`` or ``.toml``.

    The file holds ``A``, ``B``, ``C``, ``D`` (``D`` may be omitted: zeros), or, for a SISO
    system, ``num`` and ``den`` (polynomial coefficients in s, highest power first). In a
    TOML file they are top-level arrays (``A = [[0.0, 1.0], [-1.0, -0.1]]``; a matrix with
    one row may be written as a flat list).

    Parameters
    ----------
    path : str or Path
    key : str
        The study key the file came from (named in errors, e.g. ``"plant.file"``).

    Raises
    ------
    InputError
        One line naming ``key``, the file and the fix: missing file, unknown suffix, missing
        or non-numeric matrices, inconsistent shapes, non-finite entries, a discrete-time
        system (a sample time ``Ts``/``dt`` in the file: it would be read as continuous).
    """
    from pathlib import Path

    p = Path(path)
    if not p.is_file():
        raise InputError(f"{key} = {str(path)!r}: file not found; give the path of a .npz, "
                         ".mat or .toml file relative to the study file")
    suf = p.suffix.lower()
    try:
        if suf == ".npz":
            with np.load(p, allow_pickle=False) as z:
                data = {k: np.asarray(z[k]) for k in z.files}
        elif suf == ".mat":
            import scipy.io

            data = {k: v for k, v in scipy.io.loadmat(p).items() if not k.startswith("__")}
        elif suf == ".toml":
            import tomllib

            data = tomllib.loads(p.read_text())
        else:
            raise InputError(f"{key} = {str(path)!r}: unknown file type {p.suffix!r}; use .npz, "
                             ".mat (A, B, C, D or num, den) or .toml")
    except InputError:
        raise
    except Exception as exc:  # unreadable: say so in one line
        raise InputError(f"{key} = {str(path)!r}: cannot read the file ({exc})") from None

    for tkey in ("Ts", "ts", "dt", "Ts_s", "sample_time"):
        if tkey in data:
            try:
                ts = float(np.asarray(data[tkey], dtype=float).ravel()[0])
            except (TypeError, ValueError, IndexError):
                ts = float("nan")
            if ts != 0:
                raise InputError(
                    f"{key} = {str(path)!r}: the file holds a discrete-time system ({tkey} = "
                    f"{ts:g}); {key} is a continuous-time system (rcrid discretizes at "
                    "deploy.fs_hz): give the continuous A, B, C, D or num, den")

    def mat(name, *, required=True):
        if name not in data:
            if required:
                raise InputError(f"{key} = {str(path)!r}: no matrix {name!r}; the file needs "
                                 "A, B, C (and D) or num and den")
            return None
        try:
            m = np.asarray(data[name], dtype=float)
        except (TypeError, ValueError):
            raise InputError(f"{key} = {str(path)!r}: {name} is not a numeric matrix") from None
        if m.ndim > 2:
            raise InputError(f"{key} = {str(path)!r}: {name} has {m.ndim} dimensions, "
                             "expected a matrix")
        if not np.all(np.isfinite(m)):
            raise InputError(f"{key} = {str(path)!r}: {name} has non-finite entries")
        return m

    if "A" not in data and "num" in data and "den" in data:
        num, den = (np.atleast_1d(mat(n).ravel()) for n in ("num", "den"))
        if den.size == 0 or den[0] == 0:
            raise InputError(f"{key} = {str(path)!r}: den must start with a non-zero "
                             "coefficient")
        if num.size > den.size:
            raise InputError(f"{key} = {str(path)!r}: improper transfer function "
                             f"(num of degree {num.size - 1} > den of degree {den.size - 1})")
        return control.ss(control.tf(num, den))
    A = np.atleast_2d(mat("A"))
    n = A.shape[0] if A.size else 0
    B, C = mat("B"), mat("C")
    B = B.reshape(n, -1) if B.ndim < 2 else B
    C = C.reshape(-1, n) if C.ndim < 2 else C
    D = mat("D", required=False)
    D = np.zeros((C.shape[0], B.shape[1])) if D is None else np.atleast_2d(D)
    if D.shape == (1, 1) and (C.shape[0], B.shape[1]) != (1, 1) and D[0, 0] == 0:
        D = np.zeros((C.shape[0], B.shape[1]))
    if A.shape != (n, n) or B.shape[0] != n or C.shape[1] != n or \
            D.shape != (C.shape[0], B.shape[1]):
        raise InputError(f"{key} = {str(path)!r}: inconsistent shapes A{A.shape} B{B.shape} "
                         f"C{C.shape} D{D.shape}; expected A (n, n), B (n, m), C (p, n), "
                         "D (p, m)")
    return control.ss(A, B, C, D)
