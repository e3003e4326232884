"""Generalized plant G of the robust-control-relevant model set (thesis (6.12)) and M = Fl(G, C).

:func:`generalized_plant` builds G in shaped coordinates with gamma absorbed, so that the
uncertainty ball is the unit ball (derivation in its Notes); :func:`lft_lower_ss` and
:func:`lft_lower_frf` close the controller, and :func:`exact_model_set` gives the set of the
true plant for the Theorem checks.
"""

from __future__ import annotations

from dataclasses import dataclass

import control
import numpy as np
import scipy.linalg

from rcrid import coprime as _coprime
from rcrid.errors import InputError, SynthesisError
from rcrid.frf import ss_freqresp
from rcrid.lti import ss_matrices

__all__ = [
    "GenPlant",
    "generalized_plant",
    "generalized_plant_lcf",
    "stack",
    "lft_lower_ss",
    "lft_lower_frf",
    "normalized_rcf",
    "normalized_lcf",
    "rcr_factors",
    "from_modelset",
    "ss_data",
    "balanced_ss",
    "ExactModelSet",
    "exact_model_set",
    "delta_o",
]


def ss_data(sys, what="system"):
    """(A, B, C, D) float arrays of a continuous-time StateSpace/TransferFunction."""
    return ss_matrices(sys, what, continuous=True)


def balanced_ss(A, B, C, D) -> control.StateSpace:
    """StateSpace with ``A`` balanced by a diagonal similarity of powers of 2 (exact).

    Shaped motion-control plants mix corner frequencies over many decades, so their
    interconnections have ``||A||`` up to ~1e9; balancing brings it to the size of the poles,
    which the H-infinity Riccati solvers and the rank tests need.
    """
    if A.size == 0:
        return control.ss(A, B, C, D)
    _, T = scipy.linalg.matrix_balance(A, permute=False, separate=True)
    t = np.asarray(T[0] if isinstance(T, tuple) else T, float).ravel()
    Ab = A * (1.0 / t)[:, None] * t[None, :]
    return control.ss(Ab, B / t[:, None], C * t[None, :], D)


def stack(top, bottom) -> control.StateSpace:
    """Joint realization of ``[top; bottom]`` (common input), minimal if possible."""
    At, Bt, Ct, Dt = ss_data(top, "top")
    Ab, Bb, Cb, Db = ss_data(bottom, "bottom")
    if Bt.shape[1] != Bb.shape[1]:
        raise InputError("stacked systems need the same number of inputs")
    if At.shape == Ab.shape and np.array_equal(At, Ab) and np.array_equal(Bt, Bb):
        # one realization shared by both (e.g. coprime factors from one state feedback)
        return control.ss(At, Bt, np.vstack([Ct, Cb]), np.vstack([Dt, Db]))
    A = scipy.linalg.block_diag(At, Ab)
    B = np.vstack([Bt, Bb])
    C = scipy.linalg.block_diag(Ct, Cb)
    D = np.vstack([Dt, Db])
    sys = control.ss(A, B, C, D)
    if sys.nstates:
        sys = control.minreal(sys, verbose=False)
    return sys


@dataclass
class GenPlant:
    """Generalized plant G (6.12) in shaped coordinates.

    Attributes
    ----------
    G : control.StateSpace
        Inputs ``[p (ny); w2 (ny); w1 (nu); u_c (nu)]``, outputs
        ``[q (nu); z_y (ny); z_u (nu); e (ny)]``.
    ny, nu : int
        Plant outputs and inputs.
    gamma : float
        Uncertainty size absorbed in the ``q`` rows.
    """

    G: control.StateSpace
    ny: int
    nu: int
    gamma: float

    @property
    def nq(self) -> int:
        """Rows of M into the uncertainty (= nu)."""
        return self.nu

    @property
    def np_(self) -> int:
        """Columns of M driven by the uncertainty (= ny)."""
        return self.ny

    @property
    def nz(self) -> int:
        return self.ny + self.nu

    @property
    def nw(self) -> int:
        return self.ny + self.nu

    @property
    def nmeas(self) -> int:
        return self.ny

    @property
    def ncon(self) -> int:
        return self.nu

    def frf(self, w) -> np.ndarray:
        """G(jw), shape (N, nu + nz + ny, ny + nw + nu); ``w`` in rad/s."""
        A, B, C, D = ss_data(self.G, "G")
        return ss_freqresp(A, B, C, D, 1j * np.asarray(w, float))

    def closed_loop(self, Cs) -> control.StateSpace:
        """State-space M = Fl(G, Cs) (inputs ``[p; w]``, outputs ``[q; z]``)."""
        return lft_lower_ss(self.G, Cs, self.nmeas, self.ncon)

    def m_frf(self, w, Cs_frf: np.ndarray, G_frf: np.ndarray | None = None) -> np.ndarray:
        """M(jw) = Fl(G(jw), Cs(jw)); ``Cs_frf`` shape (N, nu, ny)."""
        Gf = self.frf(w) if G_frf is None else G_frf
        return lft_lower_frf(Gf, Cs_frf, self.nmeas, self.ncon)


def generalized_plant(Ns, Ds, Ncs, Dcs, gamma: float) -> GenPlant:
    """Build G of (6.12) from the shaped factors of the model set.

    Parameters
    ----------
    Ns, Ds : control.StateSpace
        Shaped nominal right coprime factors (ny x nu, nu x nu), stable, ``Ps_hat = Ns Ds^-1``;
        ``Ds`` must be biproper (``Ds(inf)`` invertible). Pass the same realization stacked
        (``Ns`` with ny + nu outputs and ``Ds=None``) to share states.
    Ncs, Dcs : control.StateSpace
        Shaped controller right coprime factors (nu x ny, ny x ny), stable,
        ``Cs_exp = Ncs Dcs^-1``; stacked form with ``Dcs=None`` is accepted too.
    gamma : float
        Uncertainty size ``||Delta_u||inf <= gamma`` (>= 0).

    Returns
    -------
    GenPlant

    Raises
    ------
    InputError
        Wrong dimensions, unstable factors, non-invertible ``Ds(inf)``, bad gamma.

    Notes
    -----
    Model set (Definition 7), in shaped coordinates (loop-shaping weights absorbed,
    (6.4)-(6.8))::

        P_RCR = { Ps = (Ns + Dcs Delta)(Ds - Ncs Delta)^-1 ,  ||Delta||inf <= gamma }

    with ``Ps = W2 P W1``, ``Ns = W2 N_hat``, ``Ds = W1^-1 D_hat`` (so ``Ps_hat = Ns Ds^-1``)
    and the shaped controller factors ``Ncs = W1^-1 N_C``, ``Dcs = W2 D_C`` (so
    ``Cs = Ncs Dcs^-1``; the (Wu, Wy)-normalization (3.16) says ``[Ncs; Dcs]`` is inner). With
    unit weights in shaped coordinates, (6.12) reads (derived from the loop
    ``u = r1 + C (r2 - y)``, ``y = P u``)::

        inputs  [p (ny); w2 = r2 (ny); w1 = r1 (nu); u_c (nu)]
        outputs [q (nu); z_y = y (ny); z_u = u (nu); e = r2 - y (ny)]

            q   = gamma Ds^-1 (Ncs p + w1 + u_c)
            z_y = (Dcs + Ps Ncs) p + Ps (w1 + u_c)
            z_u = w1 + u_c
            e   = w2 - z_y

        G = [ gamma Ds^-1 Ncs    0   gamma Ds^-1   gamma Ds^-1 ]
            [ Dcs + Ps Ncs       0   Ps            Ps          ]
            [ 0                  0   I             I           ]
            [ -(Dcs + Ps Ncs)    I   -Ps           -Ps         ]

    which is (6.12) with Wy = Wu = V1 = V2 = I; gamma is absorbed in the first block row so
    that the uncertainty ball is the unit ball, and the controller closes ``u_c = Cs e``. The
    realization shares the states of ``[Ns; Ds]`` between ``Ds^-1`` and ``Ps = Ns Ds^-1`` and
    the states of ``[Ncs; Dcs]`` between its two blocks, so the order of G is
    ``n([Ns; Ds]) + n([Ncs; Dcs])``.

    For ``Cs = C_exp,s = Ncs Dcs^-1`` the block M11 vanishes (the dual-Youla-Kucera property),
    which is tested.
    """
    if not (np.isfinite(gamma) and gamma >= 0):
        raise InputError(f"gamma must be finite and >= 0, got {gamma}")
    NDf = Ns if Ds is None else stack(Ns, Ds)
    NDc = Ncs if Dcs is None else stack(Ncs, Dcs)
    Af, Bf, Cf, Df = ss_data(NDf, "[Ns; Ds]")
    Ac, Bc, Cc, Dc = ss_data(NDc, "[Ncs; Dcs]")
    nu = Bf.shape[1]
    ny = Cf.shape[0] - nu
    if ny <= 0:
        raise InputError("[Ns; Ds] must have ny + nu outputs with nu = number of inputs")
    if Bc.shape[1] != ny or Cc.shape[0] != nu + ny:
        raise InputError(
            f"[Ncs; Dcs] must map ny={ny} inputs to nu + ny = {nu + ny} outputs, got "
            f"{Cc.shape[0]}x{Bc.shape[1]}"
        )
    for name, A in (("[Ns; Ds]", Af), ("[Ncs; Dcs]", Ac)):
        if A.size and np.max(np.linalg.eigvals(A).real) >= 0:
            raise InputError(f"coprime factors {name} must be stable (RH-infinity)")
    Cn, Cd = Cf[:ny], Cf[ny:]
    Dn, Dd = Df[:ny], Df[ny:]
    if np.linalg.cond(Dd) > 1e10:
        raise InputError("Ds(inf) is singular: Ds must be biproper so that Ds^-1 is proper")
    Ddi = np.linalg.inv(Dd)
    At = Af - Bf @ Ddi @ Cd
    Bt = Bf @ Ddi
    Cxi, Dxi = -Ddi @ Cd, Ddi
    Cy, Dy = Cn - Dn @ Ddi @ Cd, Dn @ Ddi
    Cnc, Cdc = Cc[:nu], Cc[nu:]
    Dnc, Ddc = Dc[:nu], Dc[nu:]
    nf, nc = Af.shape[0], Ac.shape[0]
    Iu, Iy = np.eye(nu), np.eye(ny)
    Zuy = np.zeros((nu, ny))
    A = np.block([[At, Bt @ Cnc], [np.zeros((nc, nf)), Ac]])
    B = np.block([
        [Bt @ Dnc, np.zeros((nf, ny)), Bt, Bt],
        [Bc, np.zeros((nc, ny)), np.zeros((nc, nu)), np.zeros((nc, nu))],
    ])
    Cq = gamma * np.hstack([Cxi, Dxi @ Cnc])
    Dq = gamma * np.hstack([Dxi @ Dnc, Zuy, Dxi, Dxi])
    Czy = np.hstack([Cy, Dy @ Cnc + Cdc])
    Dzy = np.hstack([Dy @ Dnc + Ddc, np.zeros((ny, ny)), Dy, Dy])
    Czu = np.zeros((nu, nf + nc))
    Dzu = np.hstack([Zuy, Zuy, Iu, Iu])
    Ce = -Czy
    De = np.hstack([-(Dy @ Dnc + Ddc), Iy, -Dy, -Dy])
    C = np.vstack([Cq, Czy, Czu, Ce])
    D = np.vstack([Dq, Dzy, Dzu, De])
    return GenPlant(G=balanced_ss(A, B, C, D), ny=ny, nu=nu, gamma=float(gamma))


def _hstack_shared(left, right):
    """Joint realization of ``[left, right]`` (common output)."""
    Al, Bl, Cl, Dl = ss_data(left, "left")
    Ar, Br, Cr, Dr = ss_data(right, "right")
    if Al.shape == Ar.shape and np.array_equal(Al, Ar) and np.array_equal(Cl, Cr):
        return Al, np.hstack([Bl, Br]), Cl, np.hstack([Dl, Dr])
    A = scipy.linalg.block_diag(Al, Ar)
    B = scipy.linalg.block_diag(Bl, Br)
    return A, B, np.hstack([Cl, Cr]), np.hstack([Dl, Dr])


def generalized_plant_lcf(Ps, Ne2, De, Ncs, Dcs, gamma: float) -> GenPlant:
    """G of (6.12) from the shaped nominal model and the co-inner LCF of ``[Cs, I]``.

    When the nominal factors follow Theorem 1, ``[Ns; Ds] = [Ps; I](De + Ne2 Ps)^-1``, then
    ``Ds^-1 = De + Ne2 Ps`` is a series/parallel connection and needs no inversion. This keeps
    the poles of ``Ps`` exactly where its realization has them: inverting ``Ds`` numerically
    (``A - B Dd^-1 C``) perturbs the triple pole at ``s = 0`` of a shaped rigid-body plant by
    ``eps^(1/3)`` (about 1e-2 rad/s at fBW = 345 Hz), which puts spurious unstable modes in G.

    Parameters
    ----------
    Ps : control.StateSpace (ny x nu)     shaped nominal model
    Ne2, De : control.StateSpace          ``[Cs, I] = De^-1 [Ne2, De]`` (nu x ny, nu x nu)
    Ncs, Dcs : control.StateSpace         normalized RCF of the shaped controller
    gamma : float
    """
    if not (np.isfinite(gamma) and gamma >= 0):
        raise InputError(f"gamma must be finite and >= 0, got {gamma}")
    Ap, Bp, Cp, Dp = ss_data(Ps, "Ps")
    ny, nu = Dp.shape
    Ae, Be, Ce, De_ = _hstack_shared(Ne2, De)  # input [y_hat (ny); v (nu)] -> xi (nu)
    if Be.shape[1] != ny + nu or Ce.shape[0] != nu:
        raise InputError(f"[Ne2, De] must map ny + nu = {ny + nu} inputs to nu = {nu} outputs")
    Ac, Bc, Cc, Dc = ss_data(stack(Ncs, Dcs), "[Ncs; Dcs]")
    if Bc.shape[1] != ny or Cc.shape[0] != nu + ny:
        raise InputError(f"[Ncs; Dcs] must map ny={ny} inputs to nu + ny = {nu + ny} outputs")
    for name, A in (("[Ne2, De]", Ae), ("[Ncs; Dcs]", Ac)):
        if A.size and np.max(np.linalg.eigvals(A).real) >= 0:
            raise InputError(f"coprime factors {name} must be stable (RH-infinity)")
    Bey, Bev = Be[:, :ny], Be[:, ny:]
    Dey, Dev = De_[:, :ny], De_[:, ny:]
    Cnc, Cdc = Cc[:nu], Cc[nu:]
    Dnc, Ddc = Dc[:nu], Dc[nu:]
    n_p, n_e, n_c = Ap.shape[0], Ae.shape[0], Ac.shape[0]
    # signals: v = Cnc xc + Dnc p + w1 + u ;  y_hat = Cp xp + Dp v
    #          xi = Ce xe + Dey y_hat + Dev v
    # state-to-v and input-to-v maps (inputs [p, w2, w1, u])
    Vx = np.hstack([np.zeros((nu, n_p + n_e)), Cnc])
    Vu = np.hstack([Dnc, np.zeros((nu, ny)), np.eye(nu), np.eye(nu)])
    Yx = np.hstack([Cp, np.zeros((ny, n_e + n_c))]) + Dp @ Vx
    Yu = Dp @ Vu
    Xix = np.hstack([np.zeros((nu, n_p)), Ce, np.zeros((nu, n_c))]) + Dey @ Yx + Dev @ Vx
    Xiu = Dey @ Yu + Dev @ Vu
    A = np.zeros((n_p + n_e + n_c,) * 2)
    B = np.zeros((n_p + n_e + n_c, ny + ny + nu + nu))
    sp, se, sc = slice(0, n_p), slice(n_p, n_p + n_e), slice(n_p + n_e, None)
    A[sp] = Bp @ Vx
    A[sp, sp] += Ap
    B[sp] = Bp @ Vu
    A[se] = Bey @ Yx + Bev @ Vx
    A[se, se] += Ae
    B[se] = Bey @ Yu + Bev @ Vu
    A[sc, sc] = Ac
    B[sc, :ny] = Bc
    Czy = Yx + np.hstack([np.zeros((ny, n_p + n_e)), Cdc])
    Dzy = Yu + np.hstack([Ddc, np.zeros((ny, ny + 2 * nu))])
    Czu = np.zeros((nu, A.shape[0]))
    Dzu = np.hstack([np.zeros((nu, 2 * ny)), np.eye(nu), np.eye(nu)])
    De2 = np.hstack([np.zeros((ny, ny)), np.eye(ny), np.zeros((ny, 2 * nu))]) - Dzy
    C = np.vstack([gamma * Xix, Czy, Czu, -Czy])
    D = np.vstack([gamma * Xiu, Dzy, Dzu, De2])
    return GenPlant(G=balanced_ss(A, B, C, D), ny=ny, nu=nu, gamma=float(gamma))


# --------------------------------------------------------------------------------------------
# lower LFTs
# --------------------------------------------------------------------------------------------
def lft_lower_ss(G, K, nmeas: int, ncon: int) -> control.StateSpace:
    """Fl(G, K) for state-space G (last ``nmeas`` outputs, last ``ncon`` inputs) and K.

    Parameters
    ----------
    G : control.StateSpace or control.TransferFunction
        Generalized plant, continuous time, ``(p1 + nmeas) x (m1 + ncon)``.
    K : control.StateSpace or control.TransferFunction
        Controller ``ncon x nmeas`` closing ``u = K y`` (positive feedback, as in
        :func:`rcrid.hinf.hinfsyn`).
    nmeas, ncon : int
        Number of measurements (last outputs of G) and controls (last inputs of G).

    Returns
    -------
    control.StateSpace
        ``p1 x m1``, states ``[x_G; x_K]``.

    Raises
    ------
    SynthesisError
        ``I - D22 Dk`` is singular (the interconnection is ill posed).
    """
    A, B, C, D = ss_data(G, "G")
    Ak, Bk, Ck, Dk = ss_data(K, "K")
    if Dk.shape != (ncon, nmeas):
        raise InputError(f"controller must be {ncon}x{nmeas}, got {Dk.shape}")
    m1 = B.shape[1] - ncon
    p1 = C.shape[0] - nmeas
    B1, B2 = B[:, :m1], B[:, m1:]
    C1, C2 = C[:p1], C[p1:]
    D11, D12 = D[:p1, :m1], D[:p1, m1:]
    D21, D22 = D[p1:, :m1], D[p1:, m1:]
    S = np.eye(nmeas) - D22 @ Dk
    if np.linalg.cond(S) > 1e12:
        raise SynthesisError("I - D22 Dk is singular: the interconnection Fl(G, K) is ill posed")
    Si = np.linalg.inv(S)
    # y = Si (C2 x + D21 w + D22 Ck xk); u = Ck xk + Dk y
    Uy_x = Dk @ Si @ C2
    Uy_k = Ck + Dk @ Si @ D22 @ Ck
    Uw = Dk @ Si @ D21
    Yx, Yk, Yw = Si @ C2, Si @ D22 @ Ck, Si @ D21
    Acl = np.block([[A + B2 @ Uy_x, B2 @ Uy_k], [Bk @ Yx, Ak + Bk @ Yk]])
    Bcl = np.vstack([B1 + B2 @ Uw, Bk @ Yw])
    Ccl = np.hstack([C1 + D12 @ Uy_x, D12 @ Uy_k])
    Dcl = D11 + D12 @ Uw
    return control.ss(Acl, Bcl, Ccl, Dcl)


def lft_lower_frf(Gf: np.ndarray, Kf: np.ndarray, nmeas: int, ncon: int) -> np.ndarray:
    """Pointwise Fl(G(jw), K(jw)) on a frequency grid.

    Parameters
    ----------
    Gf : ndarray, complex, shape (N, p, m)
        Response of the generalized plant, measurements last among the ``p`` outputs,
        controls last among the ``m`` inputs.
    Kf : ndarray, complex, shape (N, ncon, nmeas)
        Response of the controller on the same grid.
    nmeas, ncon : int

    Returns
    -------
    ndarray, complex, shape (N, p - nmeas, m - ncon)
    """
    p1 = Gf.shape[1] - nmeas
    m1 = Gf.shape[2] - ncon
    G11, G12 = Gf[:, :p1, :m1], Gf[:, :p1, m1:]
    G21, G22 = Gf[:, p1:, :m1], Gf[:, p1:, m1:]
    S = np.eye(ncon) - Kf @ G22
    X = np.linalg.solve(S, Kf @ G21)
    return G11 + G12 @ X


# --------------------------------------------------------------------------------------------
# normalized coprime factors (used to build exact-model model sets and the C_exp factors)
# --------------------------------------------------------------------------------------------
def _riccati_guard(fn, what):
    def wrapped(K):
        try:
            return fn(K)
        except (np.linalg.LinAlgError, ValueError) as exc:
            raise SynthesisError(f"{what}: Riccati equation failed ({exc})") from None

    wrapped.__doc__ = fn.__doc__
    wrapped.__name__ = fn.__name__
    return wrapped


#: normalized coprime factorizations of :mod:`rcrid.coprime`, with a failed Riccati solve
#: reported as a :class:`SynthesisError`
normalized_rcf = _riccati_guard(_coprime.normalized_rcf, "normalized RCF")
normalized_lcf = _riccati_guard(_coprime.normalized_lcf, "normalized LCF")


def rcr_factors(Ps, Cs):
    """Robust-control-relevant shaped factors for a nominal model ``Ps`` and controller ``Cs``.

    Returns ``(ND, NDc)``: ``ND = [Ns; Ds] = [Ps; I] (Mt + Nt Ps)^-1`` with ``Cs = Mt^-1 Nt`` the
    normalized LCF (so that ``Ds^-1 (I + Cs Ps)^-1 [Cs, I] = [Nt, Mt]`` is co-inner, Theorem 1 with
    the co-inner numerator of Definition 5), and ``NDc = [Ncs; Dcs]`` the normalized RCF of
    ``Cs`` (inner, Definition 6). Both are stable when ``Cs`` stabilizes ``Ps``.

    This is the exact construction for a *known* nominal model (tests, model sets built from
    exact models); identified model sets come from :mod:`rcrid.modelset`.
    """
    try:
        ND = _coprime.plant_factors(control.ss(Ps), control.ss(Cs))
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise SynthesisError(f"nominal factors: Riccati equation failed ({exc})") from None
    ND = control.minreal(ND, verbose=False) if ND.nstates else ND
    Nc, Dc = normalized_rcf(Cs)
    A_, B_, C1, D1 = ss_data(Nc, "Nc")
    _, _, C2, D2 = ss_data(Dc, "Dc")
    NDc = control.ss(A_, B_, np.vstack([C1, C2]), np.vstack([D1, D2]))
    return ND, NDc


def from_modelset(ms, gamma: float | None = None) -> GenPlant:
    """Generalized plant (6.12) of a model set.

    Accepts an identified :class:`rcrid.modelset.ModelSet` (shaped factors ``Ns``, ``Ds``,
    ``Ncs``, ``Dcs`` and ``gamma``) or an :class:`ExactModelSet`; synthesis depends on the model
    set only through this adapter. ``gamma`` overrides the model set's uncertainty size.
    """
    if isinstance(ms, ExactModelSet):
        return ms.genplant(ms.gamma if gamma is None else gamma)
    missing = [a for a in ("Ns", "Ds", "Ncs", "Dcs", "gamma") if not hasattr(ms, a)]
    if missing:
        raise InputError(
            f"model set object lacks {missing}: expected shaped factors Ns, Ds, Ncs, Dcs and gamma"
        )
    g = ms.gamma if gamma is None else gamma
    if all(getattr(ms, a, None) is not None for a in ("Ps_hat", "Ne2", "De")):
        # Theorem 1 factors: Ds^-1 = De + Ne2 Ps_hat, no numerical inversion of Ds
        return generalized_plant_lcf(ms.Ps_hat, ms.Ne2, ms.De, ms.Ncs, ms.Dcs, float(g))
    return generalized_plant(ms.Ns, ms.Ds, ms.Ncs, ms.Dcs, float(g))


# --------------------------------------------------------------------------------------------
# model sets built from known models (before / besides identification)
# --------------------------------------------------------------------------------------------
@dataclass
class ExactModelSet:
    """Robust-control-relevant model set built from a known nominal model.

    Attributes
    ----------
    Ps_hat, Cs_exp : control.StateSpace
        Shaped nominal model and shaped experimental controller.
    ND, NDc : control.StateSpace
        Stacked shaped factors ``[Ns; Ds]`` and ``[Ncs; Dcs]``.
    gamma : float
        ``max_w sigma_max(Delta_o(jw))`` on the grid (so that Po is in the set).
    f_hz : ndarray
        Grid used for gamma.
    delta_sigma : ndarray
        ``sigma_max(Delta_o)`` per grid point.
    """

    Ps_hat: control.StateSpace
    Cs_exp: control.StateSpace
    ND: control.StateSpace
    NDc: control.StateSpace
    gamma: float
    f_hz: np.ndarray
    delta_sigma: np.ndarray
    Ne2: control.StateSpace | None = None
    De: control.StateSpace | None = None

    def genplant(self, gamma: float | None = None) -> GenPlant:
        """G of (6.12) for this model set (optionally with another gamma)."""
        g = self.gamma if gamma is None else gamma
        if self.Ne2 is not None and self.De is not None:
            nu = self.Cs_exp.noutputs
            A, B, C, D = ss_data(self.NDc)
            return generalized_plant_lcf(self.Ps_hat, self.Ne2, self.De,
                                         control.ss(A, B, C[:nu], D[:nu]),
                                         control.ss(A, B, C[nu:], D[nu:]), g)
        return generalized_plant(self.ND, None, self.NDc, None, g)


def delta_o(Pos_frf, ND_frf, NDc_frf):
    """Dual-Youla perturbation of the true system per frequency.

    ``Delta_o = (Dcs + Pos Ncs)^-1 (Pos Ds - Ns)`` (from ``Pos = (Ns + Dcs D)(Ds - Ncs D)^-1``).

    Parameters
    ----------
    Pos_frf : (N, ny, nu)
    ND_frf : (N, ny + nu, nu)   stacked [Ns; Ds]
    NDc_frf : (N, nu + ny, ny)  stacked [Ncs; Dcs]
    """
    N, ny, nu = Pos_frf.shape
    Ns, Ds = ND_frf[:, :ny], ND_frf[:, ny:]
    Ncs, Dcs = NDc_frf[:, :nu], NDc_frf[:, nu:]
    return np.linalg.solve(Dcs + Pos_frf @ Ncs, Pos_frf @ Ds - Ns)


def exact_model_set(Po, P_hat, C_exp, weights, f_hz=None) -> ExactModelSet:
    """Model set around a known nominal model ``P_hat`` that contains ``Po`` (gamma from Delta_o).

    Parameters
    ----------
    Po, P_hat : control.StateSpace
        True plant and nominal model (ny x nu, unshaped, continuous time).
    C_exp : control.StateSpace
        Experimental controller (nu x ny) stabilizing both.
    weights : rcrid.weights.LoopWeights
    f_hz : ndarray, optional
        Grid for gamma (default: benchmark grid plus points around lightly damped poles of Po).
    """
    from rcrid.frf import benchmark_grid, freqresp
    from rcrid.skewmu import lightly_damped_frequencies

    Ps = weights.shaped_plant(P_hat)
    Pos = weights.shaped_plant(Po)
    Cs = weights.shaped_controller(C_exp)
    ND, NDc = rcr_factors(Ps, Cs)
    if f_hz is None:
        f = benchmark_grid()
        extra = lightly_damped_frequencies(np.linalg.eigvals(ss_data(Po)[0]),
                                           2 * np.pi * f[0], 2 * np.pi * f[-1]) / (2 * np.pi)
        f = np.unique(np.concatenate([f, extra]))
    else:
        f = np.asarray(f_hz, float)
    D = delta_o(freqresp(Pos, f), freqresp(ND, f), freqresp(NDc, f))
    sig = np.linalg.norm(D, ord=2, axis=(1, 2))
    Ne2, De = normalized_lcf(Cs)
    return ExactModelSet(Ps_hat=Ps, Cs_exp=Cs, ND=ND, NDc=NDc, gamma=float(sig.max()),
                         f_hz=f, delta_sigma=sig, Ne2=Ne2, De=De)
