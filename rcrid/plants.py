"""Benchmark plant models (benchmarks.md), built from mass, damping and stiffness matrices.

All models are continuous-time python-control :class:`~control.StateSpace` objects with
states ``[q; dq/dt]`` (generalized positions first, then velocities) unless stated.

* :func:`three_mass` -- SISO three-mass-spring-damper chain, force (N) -> position x1 (m).
* :func:`two_mass` -- 2x2 two masses with a diagonal damper (benchmarks.md sec. 2).
* :func:`reticle_stage` -- representative 14x14 reticle stage (``fmus/reticle_stage.toml``).
* :func:`load_plant_file` -- validated reader of the plant data files under ``fmus/``.
"""

from __future__ import annotations

import control
import numpy as np

from rcrid.errors import InputError

__all__ = ["mechanical_ss", "three_mass", "THREE_MASS_PARAMS"]

#: parameters of the three-mass benchmark (benchmarks.md sec. 1), SI units
THREE_MASS_PARAMS = {
    "m": (1.0, 0.48682, 0.891195),  # kg
    "k": (7986.88, 4134.93),  # N/m
    "d": (2.856, 2.856),  # N s/m, parallel to the springs
}


def mechanical_ss(M, D, K, Bq, Cq, Cv=None, *, input_names=None, output_names=None, name=None):
    """State-space model of ``M q'' + D q' + K q = Bq u``, ``y = Cq q (+ Cv q')``.

    Parameters
    ----------
    M, D, K : array_like, shape (n, n)
        Mass (symmetric positive definite), damping and stiffness matrices.
    Bq : array_like, shape (n, nu)
        Input matrix mapping inputs to generalized forces.
    Cq : array_like, shape (ny, n)
        Output matrix on the generalized positions.
    Cv : array_like, shape (ny, n), optional
        Output matrix on the generalized velocities (default zero).

    Returns
    -------
    control.StateSpace
        States ``[q; q']`` (2n), inputs nu, outputs ny, continuous time.
    """
    M = np.atleast_2d(np.asarray(M, float))
    D = np.atleast_2d(np.asarray(D, float))
    K = np.atleast_2d(np.asarray(K, float))
    n = M.shape[0]
    for name_, X in (("M", M), ("D", D), ("K", K)):
        if X.shape != (n, n):
            raise InputError(f"{name_} must be {n}x{n}, got {X.shape}")
        if not np.all(np.isfinite(X)):
            raise InputError(f"{name_} contains non-finite entries")
    if not np.allclose(M, M.T, rtol=1e-12, atol=0):
        raise InputError("mass matrix M must be symmetric")
    try:
        Lc = np.linalg.cholesky(M)
    except np.linalg.LinAlgError:
        raise InputError("mass matrix M must be positive definite") from None
    Bq = np.asarray(Bq, float).reshape(n, -1)
    Cq = np.asarray(Cq, float).reshape(-1, n)
    Cv = np.zeros_like(Cq) if Cv is None else np.asarray(Cv, float).reshape(Cq.shape)

    def minv(X):
        return np.linalg.solve(Lc.T, np.linalg.solve(Lc, X))

    A = np.block([[np.zeros((n, n)), np.eye(n)], [-minv(K), -minv(D)]])
    B = np.vstack([np.zeros_like(Bq), minv(Bq)])
    C = np.hstack([Cq, Cv])
    Dm = np.zeros((C.shape[0], B.shape[1]))
    kw = {}
    if input_names is not None:
        kw["inputs"] = list(input_names)
    if output_names is not None:
        kw["outputs"] = list(output_names)
    if name is not None:
        kw["name"] = name
    return control.ss(A, B, C, Dm, **kw)


def three_mass(m=None, k=None, d=None) -> control.StateSpace:
    """Three-mass-spring-damper chain of benchmarks.md sec. 1 (thesis Fig. 7.1).

    m1 -(k1, d1)- m2 -(k2, d2)- m3; the force F (N) acts on m1, the output is x1 (m).
    One rigid-body mode and two flexible modes: resonances 12.0 and 28.4 Hz,
    anti-resonances 8.5 and 26.0 Hz (undamped values).

    Parameters
    ----------
    m : 3 floats, optional
        Masses in kg (default 1.0, 0.48682, 0.891195).
    k : 2 floats, optional
        Spring stiffnesses in N/m (default 7986.88, 4134.93).
    d : 2 floats, optional
        Dampers in N s/m parallel to the springs (default 2.856, 2.856).

    Returns
    -------
    control.StateSpace
        6 states ``[x1, x2, x3, v1, v2, v3]``, input ``F`` (N), output ``x1`` (m).
    """
    m = THREE_MASS_PARAMS["m"] if m is None else tuple(m)
    k = THREE_MASS_PARAMS["k"] if k is None else tuple(k)
    d = THREE_MASS_PARAMS["d"] if d is None else tuple(d)
    if len(m) != 3 or len(k) != 2 or len(d) != 2:
        raise InputError("three_mass needs 3 masses, 2 stiffnesses and 2 dampers")
    if min(m) <= 0 or min(k) <= 0 or min(d) < 0:
        raise InputError("masses and stiffnesses must be positive, dampers non-negative")

    def chain(c1, c2):
        return np.array([[c1, -c1, 0.0], [-c1, c1 + c2, -c2], [0.0, -c2, c2]])

    return mechanical_ss(
        np.diag(m), chain(*d), chain(*k), [1.0, 0.0, 0.0], [[1.0, 0.0, 0.0]],
        input_names=["F"], output_names=["x1"], name="three_mass",
    )
