"""Coprime factorizations for robust-control-relevant identification (thesis Ch. 3, 5.1).

Everything is computed in the shaped coordinates of the loop-shaping weights (6.4)-(6.7),
``Ps = W2 P W1`` and ``Cs = W1^-1 C W2^-1``, where all factors are stable and proper (reason
in :class:`ControllerFactors`); each factor's identity is in its function's Notes and is
verified on the grid in ``tests/test_coprime.py``.
"""

from __future__ import annotations

from dataclasses import dataclass

import control
import numpy as np
import scipy.linalg

from rcrid.errors import StabilityError
from rcrid.frf import ss_freqresp
from rcrid.lti import ss_matrices as _mats

__all__ = [
    "ControllerFactors",
    "controller_factors",
    "data_factors",
    "normalized_lcf",
    "normalized_rcf",
    "plant_factors",
]


def _sqrtm_inv(R):
    lam, V = np.linalg.eigh(R)
    return (V / np.sqrt(lam)) @ V.T


def normalized_lcf(sys):
    """Normalized left coprime factorization ``G = Mt^-1 Nt`` with ``[Nt, Mt]`` co-inner.

    Filter Riccati equation (Zhou-Doyle-Glover, Thm 13.37 dual) for ``G = (A, B, C, D)``:
    ``R = I + D D^T``, ``Y >= 0`` stabilizing solution of
    ``Ab Y + Y Ab^T - Y C^T R^-1 C Y + B (I + D^T D)^-1 B^T = 0`` with
    ``Ab = A - B D^T R^-1 C``; ``L = -(B D^T + Y C^T) R^-1``, ``Z = R^-1/2``:
    ``Nt = Z (A + LC, B + LD, C, D)``, ``Mt = Z (A + LC, L, C, I)``.

    Returns
    -------
    Nt, Mt : control.StateSpace

    Notes
    -----
    LCF with co-inner numerator (Definition 5): ``[Cs, I] = De^-1 [Ne2, De]`` and
    ``Ne Ne^H = I`` with ``Ne = [Ne2, Ne1] = [Ne2, De]`` (the thesis writes ``Ne^H Ne = I``,
    which is dimensionally wrong for a wide matrix: co-inner means ``Ne Ne^~ = I``). It is the
    normalized LCF of ``Cs`` (filter Riccati equation).
    """
    A, B, C, D = _mats(sys)
    ny, nu = D.shape
    R = np.eye(ny) + D @ D.T
    Rt = np.eye(nu) + D.T @ D
    Z = _sqrtm_inv(R)
    if A.shape[0] == 0:
        return control.ss(Z @ D), control.ss(Z)
    Ab = A - B @ D.T @ np.linalg.solve(R, C)
    Y = scipy.linalg.solve_continuous_are(Ab.T, C.T, B @ np.linalg.solve(Rt, B.T), R)
    L = -(B @ D.T + Y @ C.T) @ np.linalg.inv(R)
    AL = A + L @ C
    Nt = control.ss(AL, B + L @ D, Z @ C, Z @ D)
    Mt = control.ss(AL, L, Z @ C, Z)
    return Nt, Mt


def normalized_rcf(sys):
    """Normalized right coprime factorization ``G = N M^-1`` with ``[N; M]`` inner.

    Control Riccati equation: ``Rt = I + D^T D``, ``X >= 0`` stabilizing solution of
    ``Ab^T X + X Ab - X B Rt^-1 B^T X + C^T (I + D D^T)^-1 C = 0``, ``Ab = A - B Rt^-1 D^T C``;
    ``F = -Rt^-1 (B^T X + D^T C)``: ``N = (A+BF, B Rt^-1/2, C+DF, D Rt^-1/2)``,
    ``M = (A+BF, B Rt^-1/2, F, Rt^-1/2)``.

    Notes
    -----
    The (Wu, Wy)-normalized RCF of C (Definition 6, (3.16)) is the normalized RCF of ``Cs``:
    ``Cs = NCs DCs^-1``, ``[NCs; DCs]^H [NCs; DCs] = I`` (control Riccati equation).
    """
    A, B, C, D = _mats(sys)
    ny, nu = D.shape
    R = np.eye(ny) + D @ D.T
    Rt = np.eye(nu) + D.T @ D
    Zt = _sqrtm_inv(Rt)
    if A.shape[0] == 0:
        return control.ss(D @ Zt), control.ss(Zt)
    Ab = A - B @ np.linalg.solve(Rt, D.T @ C)
    X = scipy.linalg.solve_continuous_are(Ab, B, C.T @ np.linalg.solve(R, C), Rt)
    F = -np.linalg.solve(Rt, B.T @ X + D.T @ C)
    AF = A + B @ F
    N = control.ss(AF, B @ Zt, C + D @ F, D @ Zt)
    M = control.ss(AF, B @ Zt, F, Zt)
    return N, M


# ----------------------------------------------------------------------------- factors
@dataclass
class ControllerFactors:
    """Coprime factors of the (shaped) experimental controller.

    Attributes
    ----------
    Cs : StateSpace (nu x ny)
        Shaped controller ``W1^-1 C W2^-1``.
    Ne2 : StateSpace (nu x ny)
        ``Ne,2`` of the LCF with co-inner numerator of ``[Cs, I]``.
    De : StateSpace (nu x nu)
        ``De`` (= ``Ne,1``, since ``V1 = I`` in shaped coordinates).
    Ne : StateSpace (nu x (ny+nu))
        ``[Ne2, De]``, co-inner.
    NC, DC : StateSpace (nu x ny), (ny x ny)
        Normalized RCF of ``Cs`` = (Wu, Wy)-normalized RCF of ``C`` in shaped coordinates.

    Notes
    -----
    Shaped coordinates (the closed-loop weights are ``W = diag(W2, W1^-1)``,
    ``V = diag(W2^-1, W1)``), choice and reason:

    * ``W1 = K (s + wI)/s`` has an integrator and ``W2^-1`` is improper, so the unshaped factors
      ``D_C = W2^-1 D_Cs`` and ``N_C = W1 N_Cs`` are not in RH-infinity. In shaped coordinates
      all factors are stable and proper, and the criterion, ``Delta_o`` and ``gamma`` are
      identical: ``W (T(Po,C) - T(P,C)) V = T(Pos,Cs) - T(Ps,Cs)`` and the perturbation
      ``Delta`` of the dual-Youla set is the same in both coordinates (``N = W2^-1 Ns``,
      ``D = W1 Ds``, ``N_C = W1 N_Cs``, ``D_C = W2^-1 D_Cs``).
    * ``Cs`` comes from :meth:`rcrid.weights.LoopWeights.shaped_controller` (minimal; the
      integrator of ``C_exp`` cancels structurally against the zero at ``s = 0`` of ``W1^-1``
      and the improper ``W2^-1`` is absorbed by the roll-off of ``C_exp``); ``Ps`` is the series
      connection ``W2 P W1`` (its integrators are kept: they are poles of the plant model).
    """

    Cs: control.StateSpace
    Ne2: control.StateSpace
    De: control.StateSpace
    Ne: control.StateSpace
    NC: control.StateSpace
    DC: control.StateSpace

    def on_grid(self, f_hz):
        """Per-frequency values: dict of arrays (N, ., .) for Cs, Ne2, De, NC, DC."""
        s = 2j * np.pi * np.asarray(f_hz, float)
        return {k: ss_freqresp(*_mats(getattr(self, k)), s)
                for k in ("Cs", "Ne2", "De", "NC", "DC")}


def controller_factors(Cs: control.StateSpace) -> ControllerFactors:
    """All controller-side factors from the shaped controller ``Cs``."""
    Nt, Mt = normalized_lcf(Cs)
    NC, DC = normalized_rcf(Cs)
    Ne = control.ss(Nt.A, np.hstack([Nt.B, Mt.B]), Nt.C, np.hstack([Nt.D, Mt.D]))
    return ControllerFactors(Cs=Cs, Ne2=Nt, De=Mt, Ne=Ne, NC=NC, DC=DC)


def plant_factors(Ps: control.StateSpace, Cs: control.StateSpace):
    """``[Ns; Ds] = [Ps; I](De + Ne2 Ps)^-1`` exactly in state space.

    With the normalized LCF of ``Cs`` (``De^-1 = (I - Cc (sI - Ac)^-1 L) Z^-1``) the factor
    equals ``[Ps; I](I + Cs Ps)^-1 De^-1``: the closed loop of ``Ps`` and ``Cs`` driven
    through the observer injection ``L``. Order n_P + n_C, A-matrix = closed-loop matrix.

    Returns
    -------
    F : control.StateSpace ((ny+nu) x nu)
        ``[Ns; Ds]``.

    Raises
    ------
    StabilityError
        If ``Cs`` does not stabilize ``Ps`` (the factors would not be in RH-infinity).

    Notes
    -----
    Plant factors of Theorem 1, (3.15): ``[Ns; Ds] = [Ps; I] (De + Ne2 Ps)^-1``. Realized
    exactly as a closed loop of ``Ps`` with ``Cs`` (dimension n_P + n_C, state matrix = the
    closed-loop matrix, so the factors are stable iff ``Cs`` stabilizes ``Ps``); Bezout:
    ``De Ds + Ne2 Ns = I``.
    """
    Ap, Bp, Cp, Dp = _mats(Ps)
    Ac, Bc, Cc, Dc = _mats(Cs)
    ny, nu = Dp.shape
    R = np.eye(nu) + Dc @ Dc.T
    Zi = np.linalg.inv(_sqrtm_inv(R))
    if Ac.shape[0]:
        Rt = np.eye(ny) + Dc.T @ Dc
        Ab = Ac - Bc @ Dc.T @ np.linalg.solve(R, Cc)
        Y = scipy.linalg.solve_continuous_are(Ab.T, Cc.T, Bc @ np.linalg.solve(Rt, Bc.T), R)
        L = -(Bc @ Dc.T + Y @ Cc.T) @ np.linalg.inv(R)
    else:
        L = np.zeros((0, nu))
    E = np.linalg.inv(np.eye(nu) + Dc @ Dp)
    Kx = -E @ Dc @ Cp
    Ke = -E @ Cc
    Kw = E @ Zi
    A = np.block([[Ap + Bp @ Kx, Bp @ Ke], [Bc @ Cp + Bc @ Dp @ Kx, Ac + Bc @ Dp @ Ke]])
    B = np.vstack([Bp @ Kw, Bc @ Dp @ Kw + L @ Zi])
    C = np.vstack([np.hstack([Cp + Dp @ Kx, Dp @ Ke]), np.hstack([Kx, Ke])])
    D = np.vstack([Dp @ Kw, Kw])
    if A.shape[0]:
        ev = np.linalg.eigvals(A)
        if np.max(ev.real) >= 0:
            raise StabilityError(
                f"the shaped controller does not stabilize the model (closed-loop pole at "
                f"{ev[np.argmax(ev.real)]:.4g} rad/s): the coprime factors are not stable; "
                "use a stabilizing experimental controller"
            )
    return control.ss(A, B, C, D)


def data_factors(Pos, Ne2, De):
    """(5.2)/(3.15) on the grid: ``[Nos; Dos] = [Pos; I] (De + Ne2 Pos)^-1``.

    Parameters
    ----------
    Pos : ndarray (N, ny, nu)
        Shaped plant FRF ``W2 Po W1``.
    Ne2, De : ndarray (N, nu, ny), (N, nu, nu)
        Controller factors on the grid.

    Returns
    -------
    Fo : ndarray (N, ny+nu, nu)

    Notes
    -----
    Data factors (5.2): ``[Nos; Dos](xi_k) = [Pos; I](De + Ne2 Pos)^-1`` per frequency, equal
    to ``T(Pos, Cs) Ne^H``.
    """
    N, ny, nu = Pos.shape
    M = De + Ne2 @ Pos
    Minv = np.linalg.inv(M)
    return np.concatenate([Pos @ Minv, Minv], axis=1)
