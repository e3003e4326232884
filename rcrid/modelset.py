"""Robust-control-relevant model set P_RCR(nx) (thesis Definition 7, Section 5.3).

:func:`identify` runs the whole identification for one order: shaped controller and its
coprime factors, data factors (5.2), the Lawson-SK-GN fit (:mod:`rcrid.fit`), the nominal
model, the size of the uncertainty (5.32)-(5.34) and the :class:`ModelSet` (coordinates in
its Notes).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import NamedTuple

import control
import numpy as np

from rcrid.coprime import ControllerFactors, controller_factors, data_factors, plant_factors
from rcrid.errors import FRFError, IdentificationError, InputError, StabilityError
from rcrid.fit import FitOptions, FitProblem, FitResult, embed, fit, model_factors
from rcrid.frf import FRF, freqresp
from rcrid.lti import ss_matrices
from rcrid.rmfd import (
    RMFDStructure,
    check_admissible,
    generic_indices,
    kronecker_indices,
    specific_indices,
    to_statespace,
)

__all__ = ["ModelSet", "MobiusDisc", "identify", "mobius_disc", "prepare_problem",
           "resolve_indices"]


def resolve_indices(indices, nx: int, nu: int, prior=None) -> tuple:
    """``'generic'`` (4.34), ``'specific'`` (4.39), ``'kronecker'`` or a tuple of p.c.c. indices.

    ``'kronecker'`` takes the ordered controllability indices of the realization ``prior``
    (:func:`rcrid.rmfd.kronecker_indices`), admissible for it by construction; their sum must
    be ``nx``. A mapping ``{nx: indices}`` chooses per order (order sweeps); orders it does
    not name use the generic indices.
    """
    if isinstance(indices, Mapping):
        chosen = indices.get(int(nx))
        return resolve_indices("generic" if chosen is None else chosen, nx, nu, prior)
    if isinstance(indices, str):
        if indices == "generic":
            return generic_indices(nx, nu)
        if indices == "specific":
            return specific_indices(nx, nu)
        if indices == "kronecker":
            if prior is None:
                raise InputError("indices='kronecker' needs a prior realization "
                                 "(admissible_for=...) to read the indices from")
            mu = kronecker_indices(prior)
            if len(mu) != nu or sum(mu) != nx:
                raise InputError(
                    f"the Kronecker indices {mu} of the prior model sum to {sum(mu)}, not to "
                    f"nx={nx}: use nx={sum(mu)} or explicit indices for this order")
            return mu
        raise InputError(f"indices must be 'generic', 'specific', 'kronecker' or a tuple, "
                         f"got {indices!r}")
    mu = tuple(int(m) for m in indices)
    if len(mu) != nu or sum(mu) != nx:
        raise InputError(f"indices {mu} must have {nu} entries summing to nx={nx}")
    return mu


def _check_frf(frf) -> FRF:
    if not isinstance(frf, FRF):
        raise InputError(f"expected an rcrid.frf.FRF, got {type(frf).__name__}")
    H = np.asarray(frf.H)
    bad = ~np.all(np.isfinite(H), axis=(1, 2))
    if np.any(bad):
        fb = np.asarray(frf.f_hz)[bad]
        raise FRFError(
            f"the FRF has non-finite values at {bad.sum()} line(s) (first at {fb[0]:.6g} Hz); "
            "remove or re-measure those lines before identification"
        )
    frf.validate()
    return frf


def prepare_problem(frf: FRF, C_exp, weights, *, check_stability: bool = True):
    """Controller factors, data factors and the :class:`rcrid.fit.FitProblem`.

    Raises
    ------
    StabilityError
        If ``C_exp`` does not stabilize the data (generalized Nyquist test on the FRF,
        :func:`rcrid.closedloop.check_nyquist`, open-loop stable apart from integrators).
    """
    frf = _check_frf(frf)
    f = np.asarray(frf.f_hz, float)
    if check_stability:
        from rcrid.closedloop import check_nyquist

        try:
            check_nyquist(frf, C_exp, f)
        except StabilityError as exc:
            raise StabilityError(
                f"C_exp does not stabilize the measured plant ({exc}); identification needs "
                "the FRF of a plant that C_exp stabilizes: use a stabilizing experimental "
                "controller"
            ) from None
    Cs = weights.shaped_controller(C_exp)
    fac = controller_factors(Cs)
    g = fac.on_grid(f)
    Pos = weights.shaped_plant(np.asarray(frf.H, complex), f)
    Fo = data_factors(Pos, g["Ne2"], g["De"])
    E = np.concatenate([g["Ne2"], g["De"]], axis=2)
    wd = np.hstack([weights.w2(f), 1.0 / weights.w1(f)])
    return FitProblem(f, Fo, E, wd), fac, g


class MobiusDisc(NamedTuple):
    """:func:`mobius_disc`: the image of a disc under a Moebius map, per frequency.

    Attributes
    ----------
    lo, hi : ndarray
        Smallest and largest modulus over the image (``hi = inf`` when the pole
        ``Delta = -c/d`` lies in the disc, then the image is the exterior of a circle).
    center, radius : ndarray
        Of the image circle (``|c| != gamma |d|``).
    """

    lo: np.ndarray
    hi: np.ndarray
    center: np.ndarray
    radius: np.ndarray


def mobius_disc(a, b, c, d, gamma) -> MobiusDisc:
    """Image of the disc ``|Delta| <= gamma`` under ``(a + b Delta)/(c + d Delta)``.

    Returns
    -------
    MobiusDisc
        ``lo``, ``hi``, ``center``, ``radius`` of the image.
    """
    a, b, c, d = (np.asarray(x, complex) for x in (a, b, c, d))
    den = np.abs(c) ** 2 - gamma**2 * np.abs(d) ** 2
    center = (a * np.conj(c) - gamma**2 * b * np.conj(d)) / den
    radius = gamma * np.abs(b * c - a * d) / np.abs(den)
    m = np.abs(center)
    inside = den > 0
    lo = np.where(inside, np.maximum(m - radius, 0.0), np.where(m >= radius, 0.0, radius - m))
    hi = np.where(inside, m + radius, np.inf)
    return MobiusDisc(lo, hi, center, radius)


@dataclass
class ModelSet:
    """The robust-control-relevant model set P_RCR(nx) (Definition 7).

    Stable attributes (shapes: N lines, ny outputs, nu inputs; StateSpace = python-control,
    continuous time; "shaped" = coordinates of ``Ps = W2 P W1``):

    f_hz : ndarray (N,)              identification grid [Hz]
    frf : FRF                        the data Po(j w_k)
    C_exp : StateSpace (nu x ny)     experimental controller
    weights : LoopWeights            W1 (nu x nu), W2 (ny x ny); also ``W1``, ``W2`` properties
    nx : int                         McMillan degree of P_hat
    struct : RMFDStructure           p.c.c. indices and constraints
    theta, basis                     RMFD parameters and polynomial basis (rcrid.rmfd)
    fit : FitResult                  solver result with ``history`` (cost, gamma, cond)
    P_hat : StateSpace (ny x nu)     nominal model, unshaped (units of the FRF)
    Ps_hat : StateSpace (ny x nu)    shaped nominal model W2 P_hat W1
    Cs : StateSpace (nu x ny)        shaped controller W1^-1 C_exp W2^-1
    Ns, Ds : StateSpace (ny x nu), (nu x nu)
        shaped nominal factors [Ns; Ds] = [Ps_hat; I](De + Ne2 Ps_hat)^-1 (Theorem 1), stable;
        Ps_hat = Ns Ds^-1; Bezout De Ds + Ne2 Ns = I.
    N_hat, D_hat : StateSpace        unshaped factors N_hat = W2^-1 Ns, D_hat = W1 Ds, stable;
        P_hat = N_hat D_hat^-1.
    Ncs, Dcs : StateSpace (nu x ny), (ny x ny)
        shaped controller factors = normalized RCF of Cs; [Ncs; Dcs] inner; Cs = Ncs Dcs^-1.
        (= the (Wu, Wy)-normalized RCF {N_C, D_C} of C_exp in shaped coordinates, (3.16).)
    Ne2, De : StateSpace (nu x ny), (nu x nu)
        LCF of [Cs, I] with co-inner numerator [Ne2, De] (Definition 5).
    Fo : ndarray (N, ny+nu, nu)      shaped data factors [Nos; Dos] (5.2)
    F_hat : ndarray (N, ny+nu, nu)   shaped model factors [Ns; Ds] on the grid
    delta_o : ndarray (N, ny, nu)    Delta_o (5.32) on the grid
    sigma : ndarray (N,)             sigma_max(Delta_o) per line
    gamma : float                    (5.34) max_k sigma_max(Delta_o(j w_k)); with a known
                                     plant (``identify(plant=...)``) the supremum over the
                                     whole band [f_hz[0], f_hz[-1]] instead
    gamma_lines : float              max_k sigma_max(Delta_o(j w_k)) on the data lines
    gamma_set : str                  the frequency set gamma is taken over
    f_gamma_hz : float               frequency of gamma

    Derived (methods/properties): ``No``, ``Do`` (unshaped data factors on the grid),
    ``NC_frf``, ``DC_frf`` (unshaped controller factors on the grid), ``J_hat()``, ``J_o()``,
    ``theorem2_bound()``, ``magnitude_bounds()``, ``member_frf(Delta)``.

    Notes
    -----
    All factors that must lie in RH-infinity are given in the *shaped* coordinates of the
    loop-shaping weights (``Ps = W2 P W1``, ``Cs = W1^-1 C W2^-1``), where the set is::

        P_RCR = { Ps = (Ns + Dcs Delta)(Ds - Ncs Delta)^-1 : ||Delta||_inf <= gamma }

    and equivalently, unshaped, ``P = (N_hat + D_C Delta)(D_hat - N_C Delta)^-1`` with the
    same ``Delta`` (``N_hat = W2^-1 Ns``, ``D_hat = W1 Ds``, ``N_C = W1 Ncs``,
    ``D_C = W2^-1 Dcs``). ``N_C`` has the integrator of ``W1`` and ``D_C`` is improper, so they
    are given on the grid only (:attr:`ModelSet.NC_frf`, :attr:`ModelSet.DC_frf`).
    ``N_hat``/``D_hat`` are stable and proper and are returned as state-space systems (the
    integrator of ``W1`` is cancelled analytically against the zero of ``Ds`` at ``s = 0``).
    """

    f_hz: np.ndarray
    frf: FRF
    C_exp: control.StateSpace
    weights: object
    nx: int
    struct: RMFDStructure
    theta: np.ndarray
    basis: object
    fit: FitResult
    P_hat: control.StateSpace
    Ps_hat: control.StateSpace
    Cs: control.StateSpace
    Ns: control.StateSpace
    Ds: control.StateSpace
    N_hat: control.StateSpace
    D_hat: control.StateSpace
    Ncs: control.StateSpace
    Dcs: control.StateSpace
    Ne2: control.StateSpace
    De: control.StateSpace
    Fo: np.ndarray
    F_hat: np.ndarray
    delta_o: np.ndarray
    sigma: np.ndarray
    gamma: float
    factors: ControllerFactors = field(repr=False, default=None)
    _grid: dict = field(repr=False, default=None)
    gamma_lines: float | None = None
    gamma_set: str = "data lines"
    f_gamma_hz: float | None = None

    def grid_factors(self) -> dict:
        """Controller factors on the grid (cached): Cs, Ne2, De, NC (=Ncs), DC (=Dcs)."""
        if self._grid is None:
            self._grid = self.factors.on_grid(self.f_hz)
        return self._grid

    # ------------------------------------------------------------------ convenience
    @property
    def W1(self):
        return self.weights.W1

    @property
    def W2(self):
        return self.weights.W2

    @property
    def ny(self) -> int:
        return self.P_hat.noutputs

    @property
    def nu(self) -> int:
        return self.P_hat.ninputs

    @property
    def No(self) -> np.ndarray:
        """Unshaped data numerator W2^-1 Nos on the grid, (N, ny, nu)."""
        return self.Fo[:, : self.ny, :] / self.weights.w2(self.f_hz)[:, :, None]

    @property
    def Do(self) -> np.ndarray:
        """Unshaped data denominator W1 Dos on the grid, (N, nu, nu)."""
        return self.weights.w1(self.f_hz)[:, :, None] * self.Fo[:, self.ny :, :]

    @property
    def NC_frf(self) -> np.ndarray:
        """Unshaped N_C = W1 Ncs on the grid, (N, nu, ny)."""
        return self.weights.w1(self.f_hz)[:, :, None] * freqresp(self.Ncs, self.f_hz)

    @property
    def DC_frf(self) -> np.ndarray:
        """Unshaped D_C = W2^-1 Dcs on the grid, (N, ny, ny)."""
        return freqresp(self.Dcs, self.f_hz) / self.weights.w2(self.f_hz)[:, :, None]

    def J_hat(self, exact: bool = True):
        """J(P_hat, C_exp) (:func:`rcrid.closedloop.criterion_J`)."""
        from rcrid.closedloop import criterion_J

        return criterion_J(self.P_hat, self.C_exp, self.weights, self.f_hz, exact=exact)

    def J_o(self):
        """J(Po, C_exp) on the grid from the FRF."""
        from rcrid.closedloop import criterion_J

        return criterion_J(self.frf, self.C_exp, self.weights, self.f_hz, exact=False)

    def theorem2_bound(self) -> float:
        """Theorem 2: J_WC(P_RCR, C_exp) <= J(Po, C_exp) + 2 gamma (grid value)."""
        return float(self.J_o().grid + 2 * self.gamma)

    def member_frf(self, Delta) -> np.ndarray:
        """Unshaped P(Delta) = (N_hat + D_C Delta)(D_hat - N_C Delta)^-1 on the grid.

        ``Delta`` : ndarray (N, ny, nu) (or broadcastable).
        """
        Fh = self.F_hat
        Ns, Ds = Fh[:, : self.ny, :], Fh[:, self.ny :, :]
        g = self.grid_factors()
        num = Ns + g["DC"] @ Delta
        den = Ds - g["NC"] @ Delta
        Ps = num @ np.linalg.inv(den)
        return Ps / self.weights.w2(self.f_hz)[:, :, None] / self.weights.w1(self.f_hz)[:, None, :]

    def magnitude_bounds(self, gamma: float | None = None):
        """SISO per-frequency bounds of |P(j w)| over the set (Figure 7.5).

        Each frequency's set ``{(N + D_C d)/(D - N_C d) : |d| <= gamma}`` is the Mobius image
        of a disc: a disc (or the exterior of one when the pole lies inside the disc).

        Returns
        -------
        lo, hi : ndarray (N,)   bounds of |P| in the FRF's units (hi may be inf)
        """
        if self.ny != 1 or self.nu != 1:
            raise InputError("magnitude_bounds is defined for SISO model sets")
        gam = self.gamma if gamma is None else float(gamma)
        g = self.grid_factors()
        a = self.F_hat[:, 0, 0]
        c = self.F_hat[:, 1, 0]
        b = g["DC"][:, 0, 0]
        d = -g["NC"][:, 0, 0]
        disc = mobius_disc(a, b, c, d, gam)
        scale = np.abs(self.weights.w1(self.f_hz)[:, 0] * self.weights.w2(self.f_hz)[:, 0])
        return disc.lo / scale, disc.hi / scale


def _unshape_factors(ND, weights, ny, nu):
    """N_hat = W2^-1 Ns and D_hat = W1 Ds from the shaped realization (same A matrix).

    W1_i = K_i (s + wI_i)/s: ``D_hat = K Ds + K wI Cd A^-1 (sI - A)^-1 B`` using ``Ds(0) = 0``.
    W2_i^-1 = (s/wR_i + 1)/K_i: ``N_hat = K^-1 [(Cn + Cn A / wR)(sI - A)^-1 B + Cn B / wR]``
    using ``Dn = 0``.
    """
    A, B, C, D = ss_matrices(ND)
    Cn, Dn = C[:ny], D[:ny]
    Cd, Dd = C[ny:], D[ny:]
    K = np.asarray(weights.K, float)
    wI = 2 * np.pi * np.asarray(weights.fI_hz, float)
    wR = 2 * np.pi * np.asarray(weights.fR_hz, float)
    if np.max(np.abs(Dn)) > 0:
        raise IdentificationError("shaped numerator factor is not strictly proper")
    AiB = np.linalg.solve(A, B)
    Cdh = K[:, None] * Cd + (K * wI)[:, None] * (Cd @ np.linalg.inv(A))
    Ddh = K[:, None] * Dd
    del AiB
    Cnh = (Cn + (Cn @ A) / wR[:, None]) / K[:, None]
    Dnh = (Cn @ B) / wR[:, None] / K[:, None]
    return control.ss(A, B, Cnh, Dnh), control.ss(A, B, Cdh, Ddh)


def identify(frf: FRF, C_exp, weights, nx: int, *, indices="generic", rigid_body: bool = True,
             reldeg2: bool = True, options: FitOptions | None = None, warm=None,
             check_stability: bool = True, problem=None, admissible_for=None,
             plant=None) -> ModelSet:
    """Identify the robust-control-relevant model set of order ``nx``.

    Parameters
    ----------
    frf : FRF
        Plant FRF Po(j w), (N, ny, nu).
    C_exp : control.StateSpace (nu x ny)
        Experimental controller (strictly proper, stabilizing).
    weights : rcrid.weights.LoopWeights
        Loop-shaping weights W1, W2.
    nx : int
        Model order (McMillan degree).
    indices : 'generic' | 'specific' | 'kronecker' | tuple | mapping
        p.c.c. indices (SISO: ``(nx,)``), see :func:`resolve_indices`; ``'kronecker'``
        reads them from ``admissible_for``.
    rigid_body : bool
        Enforce nu rigid-body modes (Theorem 5); needs even nx.
    reldeg2 : bool
        Enforce relative degree >= 2 (Theorem 4).
    options : FitOptions
    warm : ModelSet or FitResult-compatible tuple, optional
        Previous model set on the same grid: its denominator weighting and Lawson weights
        start the fit (order sweeps).
    problem : tuple, optional
        Output of :func:`prepare_problem` to reuse (saves the factorizations in sweeps).
    admissible_for : StateSpace, optional
        A realization (prior model) for which the indices must be admissible
        (:func:`rcrid.rmfd.check_admissible`, SVD rank of C_r with tolerance 1e-9), and the
        source of ``indices='kronecker'``.
    plant : StateSpace, optional
        The known system whose response the FRF samples (a model FRF). Then ``gamma`` is
        the supremum of ``sigma_max(Delta_o(jw))`` over the whole band ``[f_min, f_max]``
        (:func:`rcrid.closedloop.band_sup`: every local maximum refined between the lines,
        and the lightly damped closed-loop poles of (plant, C_exp)), so that the plant
        lies in the model set at every frequency of the band, not only at the lines. A
        sharp closed-loop resonance between two lines otherwise leaves it outside (the
        345 Hz three-mass case: 0.1288 at 8.50 Hz against 0.1246 on the lines).

    Raises
    ------
    InputError
        Inadmissible index sets for the structure, odd nx under the rigid-body constraint,
        too few lines for the number of parameters.
    FRFError
        Non-finite FRF.
    StabilityError
        C_exp does not stabilize the data.
    IdentificationError
        The identified model is not stabilized by C_exp (no valid model set at this order).

    Notes
    -----
    Theorem 2 and the uncertainty size: with the factors of :class:`ModelSet`,
    ``W (T(Po, C) - T(P_hat, C)) V = [Dcs; -Ncs] Delta_o [Ne2, De]`` (inner x Delta x
    co-inner), so ``sigma_max(Delta_o(j w_k)) = sigma_max(Fo_k - F_k)`` at every line: gamma
    (5.34) equals the identification criterion (5.3) at its optimum. Both are computed and
    compared.
    """
    nu, ny = frf.nu, frf.ny
    if C_exp.ninputs != ny or C_exp.noutputs != nu:
        raise InputError(f"C_exp must be {nu}x{ny} for a {ny}x{nu} FRF")
    mu = resolve_indices(indices, nx, nu, admissible_for)
    struct = RMFDStructure(mu, ny, reldeg2=reldeg2, rigid_body=rigid_body)
    if admissible_for is not None:
        check_admissible(admissible_for, mu)
    if problem is None:
        problem = prepare_problem(frf, C_exp, weights, check_stability=check_stability)
    prob, fac, g = problem
    init_Minv = init_w = init_theta = None
    if warm is not None:
        # previous model: its SK weighting M^-1 and Lawson weights, and (if the structures
        # are nested) the previous model itself embedded in this structure as first iterate
        init_w = warm.fit.weights
        _, _, init_Minv = model_factors(prob, warm.struct, warm.basis, warm.theta)
        init_theta = embed(prob, warm.struct, warm.basis, warm.theta, struct)
    Cs_ss = fac.Cs

    def stabilized(theta, basis):
        Ps = weights.shaped_plant(to_statespace(struct, basis, theta))
        A = control.feedback(Ps, Cs_ss).A if Cs_ss.nstates or Ps.nstates else np.zeros((0, 0))
        return A.size == 0 or bool(np.max(np.linalg.eigvals(A).real) < 0)

    res = fit(prob, struct, options, init_Minv=init_Minv, init_weights=init_w,
              accept=stabilized, init_theta=init_theta)
    P_hat = to_statespace(struct, res.basis, res.theta)
    Ps_hat = weights.shaped_plant(P_hat)
    try:
        ND = plant_factors(Ps_hat, fac.Cs)
    except StabilityError as exc:
        raise IdentificationError(
            f"the identified model of order {nx} is not stabilized by C_exp ({exc}); the "
            "dual-Youla model set needs it: try another order or index set"
        ) from None
    Ns, Ds = ND[:ny, :], ND[ny:, :]
    N_hat, D_hat = _unshape_factors(ND, weights, ny, nu)
    F_hat, _, _ = model_factors(prob, struct, res.basis, res.theta)
    # Delta_o (5.32) in shaped coordinates: Dcs^-1 (I + Pos Cs)^-1 (Pos - Ps_hat) Ds
    f = prob.f_hz
    Pos = weights.shaped_plant(np.asarray(frf.H, complex), f)
    Psh = F_hat[:, :ny, :] @ np.linalg.inv(F_hat[:, ny:, :])
    S = np.linalg.inv(np.eye(ny)[None] + Pos @ g["Cs"])
    delta = np.linalg.solve(g["DC"], S @ (Pos - Psh) @ F_hat[:, ny:, :])
    sig = np.linalg.norm(delta, ord=2, axis=(1, 2))
    gamma_lines = float(sig.max())
    gamma, gamma_set, f_gam = gamma_lines, "data lines", float(f[int(np.argmax(sig))])
    if plant is not None:
        gamma, f_gam = _band_gamma(plant, P_hat, Ps_hat, Ds, fac, weights, f, C_exp)
        if gamma < gamma_lines:
            gamma, f_gam = gamma_lines, float(f[int(np.argmax(sig))])
        gamma_set = "band"
    return ModelSet(
        f_hz=f, frf=frf, C_exp=C_exp, weights=weights, nx=int(nx), struct=struct,
        theta=res.theta, basis=res.basis, fit=res, P_hat=P_hat, Ps_hat=Ps_hat, Cs=fac.Cs,
        Ns=Ns, Ds=Ds, N_hat=N_hat, D_hat=D_hat, Ncs=fac.NC, Dcs=fac.DC, Ne2=fac.Ne2,
        De=fac.De, Fo=prob.Fo, F_hat=F_hat, delta_o=delta, sigma=sig, gamma=float(gamma),
        factors=fac, _grid=g, gamma_lines=gamma_lines, gamma_set=gamma_set, f_gamma_hz=f_gam,
    )


def _band_gamma(plant, P_hat, Ps_hat, Ds, fac, weights, f, C_exp):
    """sup over the band [f[0], f[-1]] of sigma_max(Delta_o(jw)) for a known plant."""
    from rcrid.closedloop import band_sup, four_block_ss
    from rcrid.frf import _dense_freqresp, ss_freqresp

    plant = control.ss(plant)
    ny = P_hat.noutputs

    def fr(sys, ff):  # any order of frequencies (the golden-section points are not sorted)
        abcd = list(ss_matrices(sys))
        s = 2j * np.pi * np.asarray(ff, float)
        if s.size <= 64:  # a few points (golden section): one LU solve per point is cheaper
            return _dense_freqresp(*abcd, s)
        return ss_freqresp(*abcd, s)

    def sig(ff):
        Pos = weights.shaped_plant(fr(plant, ff), ff)
        Psh = fr(Ps_hat, ff)
        Cs = fr(fac.Cs, ff)
        S = np.linalg.inv(np.eye(ny)[None] + Pos @ Cs)
        d = np.linalg.solve(fr(fac.DC, ff), S @ (Pos - Psh) @ fr(Ds, ff))
        return np.linalg.norm(d, ord=2, axis=(1, 2))

    # lightly damped closed-loop poles of (plant, C_exp) and (P_hat, C_exp): candidate peaks
    centers = []
    for P in (plant, P_hat):
        lam = np.linalg.eigvals(four_block_ss(P, C_exp).A)
        lam = lam[(lam.imag > 0) & (np.abs(lam) > 0)]
        zeta = -lam.real / np.abs(lam)
        centers.extend(np.abs(lam[zeta < 0.2]) / (2 * np.pi))
    return band_sup(sig, f, centers_hz=centers)
