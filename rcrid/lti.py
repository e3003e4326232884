"""State-space matrices of python-control systems, validated once for every module."""

from __future__ import annotations

import control
import numpy as np

from rcrid.errors import InputError

__all__ = ["ss_matrices"]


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
