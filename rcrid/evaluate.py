"""Per-controller evaluation (the thesis-table figures) and the Theorem 1-2 checks.

:func:`evaluate_controller` computes a controller's bandwidth, J on the true plant and on
the model, the certified worst case J_WC and the closed-loop poles; :func:`theorem_checks`
checks the bounds (3.21) and (3.23). Their Notes say on which frequency set each holds.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import control
import numpy as np

from rcrid.dk import nominal_stable
from rcrid.errors import InputError, StabilityError
from rcrid.frf import _dense_freqresp, benchmark_grid, ss_freqresp
from rcrid.genplant import GenPlant, ss_data
from rcrid.skewmu import PeakResult, certify_mu, skewed_mu_peak

__all__ = ["ControllerEvaluation", "worst_case", "evaluate_controller", "TheoremCheck",
           "theorem_checks", "lines_peak"]


def worst_case(gp: GenPlant, Cs, f_hz=None, refine: bool = True, rtol: float = 1e-7,
               extend_decades: float = 3.0, certify: bool = True) -> PeakResult:
    """J_WC(P_RCR, Cs) = sup_w mu_s(Fl(G, Cs)(jw)) for a shaped controller ``Cs``.

    Parameters
    ----------
    gp : GenPlant
    Cs : control.StateSpace     shaped controller
    f_hz : ndarray, optional    analysis grid in Hz (default: the benchmark grid)
    refine : bool               refine around peaks and lightly damped poles
    rtol : float                relative tolerance of the refined peak
    extend_decades : float
        The grid is extended by this many decades below its lowest and above its highest
        frequency (4 points per decade), so that ``J_WC`` is a supremum over all
        frequencies like the exact norms ``J(Po, C)`` and ``J(P_hat, C)``. With integrating
        weights the performance plateau often lies below the identification grid (the
        0.45 Hz three-mass case: J(P_hat, C_exp) = 6.66 near DC, 6.48 at 0.01 Hz). ``0``
        keeps the grid as given.
    certify : bool
        Certify the bound between grid points (:func:`rcrid.skewmu.certify_mu`): over all
        frequencies (``PeakResult.certificate``) and over the band of the given grid
        ``[f_hz.min(), f_hz.max()]`` (``PeakResult.certificate_band``). ``PeakResult.bound``
        is then an upper bound of mu_s at every frequency, not a sample.

    Returns
    -------
    PeakResult
        ``inf`` (with ``converged=True``) when Fl(G, Cs) is unstable.
    """
    f = benchmark_grid() if f_hz is None else np.asarray(f_hz, float)
    band_f = f
    if extend_decades < 0 or not np.isfinite(extend_decades):
        raise InputError(f"extend_decades must be finite and >= 0, got {extend_decades}")
    if extend_decades > 0 and f.size:
        n = max(1, int(round(4 * extend_decades)))
        lo = np.geomspace(f.min() * 10.0 ** -extend_decades, f.min(), n + 1)[:-1]
        hi = np.geomspace(f.max(), f.max() * 10.0 ** extend_decades, n + 1)[1:]
        f = np.concatenate([lo, np.sort(f), hi])
    w = 2 * np.pi * f
    if not nominal_stable(gp, Cs):
        from rcrid.skewmu import SkewMuResult

        n = w.size
        res = SkewMuResult(np.full(n, np.inf), np.zeros(n), np.full(n, np.nan),
                           np.zeros((n, gp.np_, gp.nq), complex))
        return PeakResult(w=w, bounds=res, peak_upper=np.inf, peak_lower=np.inf,
                          w_peak=np.nan, n_refine=0, converged=True)
    # M from its (stable) state-space realization: the frequency-domain LFT of G(jw) and
    # Cs(jw) cancels large terms at low frequency (|Ps| grows like w^-3 with a weight
    # integrator) and loses digits there (up to 7e-4 at 0.01 Hz in the 345 Hz case)
    Mss = gp.closed_loop(Cs)
    A, B, C, D = ss_data(Mss, "M")

    def mfun(ww):
        if np.size(ww) <= 64:  # a few points (golden section): one LU solve per point
            return _dense_freqresp(A, B, C, D, 1j * np.asarray(ww, float))
        return ss_freqresp(A, B, C, D, 1j * ww)

    poles = np.linalg.eigvals(A) if Mss.nstates else None
    pk = skewed_mu_peak(mfun, w, gp.nq, gp.np_, poles=poles,
                        rtol=rtol, max_rounds=40 if refine else 0)
    if certify and np.isfinite(pk.peak_upper):
        pk.certificate = certify_mu(A, B, C, D, gp.nq, gp.np_, pk.w, pk.bounds)
        band = (2 * np.pi * float(band_f.min()), 2 * np.pi * float(band_f.max()))
        pk.certificate_band = certify_mu(A, B, C, D, gp.nq, gp.np_, pk.w, pk.bounds,
                                         w_lo=band[0], w_hi=band[1])
    return pk


def lines_peak(pk: PeakResult, f_hz) -> float:
    """Largest skewed-mu upper bound of ``pk`` at the lines ``f_hz`` (Hz).

    The lines are points of the evaluated grid (:func:`worst_case` keeps the given grid);
    the value is the worst case restricted to the data lines, the set on which gamma is
    measured.
    """
    w = 2 * np.pi * np.asarray(f_hz, float)
    if not np.isfinite(pk.peak_upper):
        return float(pk.peak_upper)
    k = np.searchsorted(pk.w, w)
    k = np.clip(k, 0, pk.w.size - 1)
    near = np.where(np.abs(pk.w[k] - w) <= 1e-12 * w, k, -1)
    if np.any(near < 0):
        raise InputError("lines_peak: the lines are not points of the evaluated grid")
    return float(np.max(pk.bounds.upper[near]))


def _cert(c) -> dict | None:
    return None if c is None else c.as_dict()


@dataclass
class ControllerEvaluation:
    """Thesis-table figures of one controller.

    Every figure names its frequency set (the ``*_set`` docs below; in results.json under
    ``frequency_sets``).

    Attributes
    ----------
    name : str
    order : int                 McMillan order of the state-space realization of C
    bandwidth_hz : ndarray      closed-loop bandwidth(s) with Po (Definition 20)
    J_Po, J_Phat : float        exact ||T(Ps, Cs)||inf with Po and P_hat over all
                                frequencies (SLICOT AB13DD; inf if unstable)
    J_Po_grid, J_Phat_grid : float   the same on the lines of the grid
    J_WC : float                certified upper bound of J_WC(P_RCR, C) over all frequencies
                                (:func:`rcrid.skewmu.certify_mu`)
    J_WC_lower : float          best lower bound (a worst-case member found)
    J_WC_peak : float           refined peak of the per-frequency upper bound (a value it
                                attains; J_WC exceeds it by the certificate's margin)
    f_peak_hz : float           frequency of J_WC_peak
    rel_gap : float             (J_WC - J_WC_lower) / J_WC
    J_WC_band : float           certified upper bound over the band [f_min, f_max] of the grid
    f_peak_band_hz : float      frequency of the band's refined peak
    J_WC_lines : float          largest upper bound at the lines (the set of gamma)
    certificate, certificate_band : dict or None
        :meth:`rcrid.skewmu.Certificate.as_dict` of the two certificates.
    stable_Po : bool            internal stability of (Po, C)
    poles_Po : ndarray          closed-loop poles with Po
    """

    name: str
    order: int
    bandwidth_hz: np.ndarray
    J_Po: float
    J_Phat: float
    J_Po_grid: float
    J_Phat_grid: float
    J_WC: float
    J_WC_lower: float
    f_peak_hz: float
    rel_gap: float
    stable_Po: bool
    poles_Po: np.ndarray
    J_WC_peak: float = np.nan
    J_WC_band: float = np.nan
    f_peak_band_hz: float = np.nan
    J_WC_lines: float = np.nan
    certificate: dict | None = None
    certificate_band: dict | None = None

    @property
    def off_band_excess(self) -> float:
        """J_WC over all frequencies minus J_WC over the band (0 when the band holds the peak)."""
        if not (np.isfinite(self.J_WC) and np.isfinite(self.J_WC_band)):
            return np.nan
        return max(0.0, self.J_WC - self.J_WC_band)

    def as_dict(self) -> dict:
        d = asdict(self)
        d["bandwidth_hz"] = [float(x) for x in np.atleast_1d(self.bandwidth_hz)]
        d["poles_Po"] = [[float(p.real), float(p.imag)] for p in self.poles_Po]
        d["off_band_excess"] = self.off_band_excess
        return d


def evaluate_controller(C, Po, P_hat, gp: GenPlant, weights, f_hz=None,
                        name: str = "C") -> ControllerEvaluation:
    """Evaluate a controller ``C`` (unshaped) against Po, P_hat and the model set of ``gp``.

    Parameters
    ----------
    C : control.StateSpace (nu x ny), strictly proper
    Po, P_hat : control.StateSpace  true plant and nominal model (unshaped)
    gp : GenPlant                   generalized plant of the model set (shaped coordinates)
    weights : rcrid.weights.LoopWeights
    f_hz : ndarray, optional        analysis grid = the band's lines (default benchmark grid)

    Notes
    -----
    For a controller ``C`` (unshaped, nu x ny, continuous time):

    * bandwidth on the true plant (Definition 20, :func:`rcrid.closedloop.bandwidth`);
    * ``J(Po, C)`` and ``J(P_hat, C)``: exact H-infinity norms of the shaped four-block over
      all frequencies (SLICOT AB13DD), and their values at the lines;
    * ``J_WC(P_RCR, C)``: the skewed-mu upper bound on the grid, every local maximum refined,
      and a certificate that bounds it at every frequency (:func:`rcrid.skewmu.certify_mu`),
      over all frequencies and over the band of the grid; with the best lower bound;
    * closed-loop poles with Po (internal stability).
    """
    from rcrid.closedloop import bandwidth, check_closed_loop_stable, criterion_J

    f = benchmark_grid() if f_hz is None else np.asarray(f_hz, float)
    C = control.ss(C)
    try:
        poles = check_closed_loop_stable(Po, C)
        stable = True
    except StabilityError:
        from rcrid.closedloop import four_block_ss

        poles = np.linalg.eigvals(four_block_ss(Po, C).A)
        stable = False
    JPo = criterion_J(Po, C, weights, f)
    JPh = criterion_J(P_hat, C, weights, f)
    try:
        bw = bandwidth(Po, C, f)
    except Exception:  # noqa: BLE001 - bandwidth undefined (no crossing): report nan
        bw = np.array([np.nan])
    Cs = weights.shaped_controller(C)
    pk = worst_case(gp, Cs, f)
    cert, cb = pk.certificate, pk.certificate_band
    bound = pk.bound
    lower = cert.lower if cert is not None else pk.peak_lower
    return ControllerEvaluation(
        name=name, order=int(C.nstates), bandwidth_hz=np.atleast_1d(bw),
        J_Po=float(JPo.exact), J_Phat=float(JPh.exact),
        J_Po_grid=float(JPo.grid), J_Phat_grid=float(JPh.grid),
        J_WC=float(bound), J_WC_lower=float(lower),
        f_peak_hz=float(cert.w_peak / (2 * np.pi)) if cert is not None else pk.f_peak_hz,
        rel_gap=float((bound - lower) / bound) if np.isfinite(bound) else np.inf,
        stable_Po=stable, poles_Po=np.asarray(poles),
        J_WC_peak=float(cert.peak if cert is not None else pk.peak_upper),
        J_WC_band=float(cb.bound) if cb is not None else float(bound),
        f_peak_band_hz=float(cb.w_peak / (2 * np.pi)) if cb is not None else np.nan,
        J_WC_lines=lines_peak(pk, f), certificate=_cert(cert), certificate_band=_cert(cb),
    )


@dataclass
class TheoremCheck:
    """Bounds (3.21) and (3.23) for the experimental controller, each on its frequency set.

    * (3.21) ``J_WC(P_RCR, C_exp) <= J(P_hat, C_exp) + gamma`` holds at every frequency by
      the structure of the set (for C_exp the block M11 vanishes, so each frequency's worst
      case is at most the nominal value plus gamma): checked over all frequencies,
      ``J_WC`` = the refined peak (a value attained), ``J(P_hat, C_exp)`` exact.
    * (3.23) ``J_WC(P_RCR, C_exp) <= J(Po, C_exp) + 2 gamma`` needs Po in the set, which is
      established where gamma is measured: checked on the data lines (``J_WC_lines`` = the
      largest upper bound at the lines, ``J_o`` = J(Po, C_exp) from the data at the lines).

    ``bound_*_grid`` are kept for comparison (grid norms); ``tight_* = J_WC / bound``.
    """

    J_WC: float
    gamma: float
    bound_321: float
    bound_323: float
    bound_321_grid: float
    bound_323_grid: float
    holds_321: bool
    holds_323: bool
    tight_321: float
    tight_323: float
    J_WC_lines: float = np.nan
    J_o_lines: float = np.nan
    set_321: str = "all frequencies"
    set_323: str = "data lines"


def theorem_checks(ev: ControllerEvaluation, gamma: float, rtol: float = 1e-9,
                   J_o: float | None = None, lines: str = "data lines") -> TheoremCheck:
    """Check (3.21) and (3.23) for the evaluation ``ev`` of C_exp on a model set of size gamma.

    Parameters
    ----------
    ev : ControllerEvaluation of C_exp
    gamma : float
    rtol : float        relative tolerance (rounding)
    J_o : float, optional
        J(Po, C_exp) at the data lines from the data (default: ``ev.J_Po_grid``, the known
        plant at the lines).
    lines : str         description of the line set, recorded in ``set_323``

    The two checks use consistent frequency sets (see :class:`TheoremCheck`), so a failure
    is a defect, not an artefact of comparing a supremum over all frequencies with one over
    the lines.

    Notes
    -----
    Each check uses a consistent frequency set: ``J_WC <= J(P_hat, C_exp) + gamma`` (3.21)
    over all frequencies (it holds at every frequency for C_exp) and
    ``J_WC <= J(Po, C_exp) + 2 gamma`` (3.23) on the data lines (where gamma is measured),
    with the tightness ``J_WC / bound``.
    """
    Jwc = ev.J_WC_peak if np.isfinite(ev.J_WC_peak) else ev.J_WC
    Jl = ev.J_WC_lines if np.isfinite(ev.J_WC_lines) else Jwc
    Jo = ev.J_Po_grid if J_o is None else float(J_o)
    b1, b2 = ev.J_Phat + gamma, Jo + 2 * gamma
    return TheoremCheck(
        J_WC=Jwc, gamma=gamma, bound_321=b1, bound_323=b2,
        bound_321_grid=ev.J_Phat_grid + gamma, bound_323_grid=ev.J_Po_grid + 2 * gamma,
        holds_321=bool(Jwc <= b1 * (1 + rtol)), holds_323=bool(Jl <= b2 * (1 + rtol)),
        tight_321=Jwc / b1, tight_323=Jl / b2, J_WC_lines=Jl, J_o_lines=Jo,
        set_321="all frequencies", set_323=lines,
    )
