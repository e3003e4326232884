"""Per-controller evaluation (the thesis-table figures) and the Theorem 1-2 checks.

For a controller ``C`` (unshaped, nu x ny, continuous time):

* bandwidth on the true plant (Definition 20, :func:`rcrid.closedloop.bandwidth`);
* ``J(Po, C)`` and ``J(P_hat, C)`` (exact H-infinity norms of the shaped four-block, and their
  grid values);
* ``J_WC(P_RCR, C)``: skewed-mu peak with grid refinement (:func:`rcrid.skewmu.skewed_mu_peak`),
  with its lower bound and gap;
* closed-loop poles with Po (internal stability).

Theorem checks: ``J_WC(P_RCR, C_exp) <= J(P_hat, C_exp) + gamma`` (3.21) and
``<= J(Po, C_exp) + 2 gamma`` (3.23), with the tightness ``J_WC / bound``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import control
import numpy as np

from rcrid.dk import nominal_stable
from rcrid.errors import InputError, StabilityError
from rcrid.frf import benchmark_grid, ss_freqresp
from rcrid.genplant import GenPlant, ss_data
from rcrid.skewmu import PeakResult, skewed_mu_peak

__all__ = ["ControllerEvaluation", "worst_case", "evaluate_controller", "TheoremCheck",
           "theorem_checks"]


def worst_case(gp: GenPlant, Cs, f_hz=None, refine: bool = True, rtol: float = 1e-7,
               extend_decades: float = 3.0) -> PeakResult:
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

    Returns
    -------
    PeakResult
        ``inf`` (with ``converged=True``) when Fl(G, Cs) is unstable.
    """
    f = benchmark_grid() if f_hz is None else np.asarray(f_hz, float)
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
        return ss_freqresp(A, B, C, D, 1j * ww)

    poles = np.linalg.eigvals(A) if Mss.nstates else None
    return skewed_mu_peak(mfun, w, gp.nq, gp.np_, poles=poles,
                          rtol=rtol, max_rounds=40 if refine else 0)


@dataclass
class ControllerEvaluation:
    """Thesis-table figures of one controller.

    Attributes
    ----------
    name : str
    order : int                 McMillan order of the state-space realization of C
    bandwidth_hz : ndarray      closed-loop bandwidth(s) with Po (Definition 20)
    J_Po, J_Phat : float        exact ||T(Ps, Cs)||inf with Po and P_hat (inf if unstable)
    J_Po_grid, J_Phat_grid : float   the same on the grid
    J_WC, J_WC_lower : float    skewed-mu peak (upper, lower bound)
    f_peak_hz : float           frequency of the J_WC peak
    rel_gap : float             (upper - lower)/upper at the peak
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

    def as_dict(self) -> dict:
        d = asdict(self)
        d["bandwidth_hz"] = [float(x) for x in np.atleast_1d(self.bandwidth_hz)]
        d["poles_Po"] = [[float(p.real), float(p.imag)] for p in self.poles_Po]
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
    f_hz : ndarray, optional        analysis grid (default benchmark grid)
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
    return ControllerEvaluation(
        name=name, order=int(C.nstates), bandwidth_hz=np.atleast_1d(bw),
        J_Po=float(JPo.exact), J_Phat=float(JPh.exact),
        J_Po_grid=float(JPo.grid), J_Phat_grid=float(JPh.grid),
        J_WC=pk.peak_upper, J_WC_lower=pk.peak_lower, f_peak_hz=pk.f_peak_hz,
        rel_gap=pk.rel_gap, stable_Po=stable, poles_Po=np.asarray(poles),
    )


@dataclass
class TheoremCheck:
    """Bounds (3.21) and (3.23) for the experimental controller.

    ``bound_321 = J(P_hat, C_exp) + gamma``, ``bound_323 = J(Po, C_exp) + 2 gamma`` (exact norms),
    ``*_grid`` the same with grid norms; ``tight_* = J_WC / bound`` (1 = tight).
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


def theorem_checks(ev: ControllerEvaluation, gamma: float, rtol: float = 1e-9) -> TheoremCheck:
    """Check (3.21) and (3.23) for the evaluation ``ev`` of C_exp on a model set of size gamma.

    The bounds use the exact norms (suprema over all frequencies, so they bound the refined
    grid peak J_WC); the grid-norm versions are reported alongside (J_WC is refined between
    grid points, so it may exceed a grid bound by the grid's resolution).
    """
    b1, b2 = ev.J_Phat + gamma, ev.J_Po + 2 * gamma
    return TheoremCheck(
        J_WC=ev.J_WC, gamma=gamma, bound_321=b1, bound_323=b2,
        bound_321_grid=ev.J_Phat_grid + gamma, bound_323_grid=ev.J_Po_grid + 2 * gamma,
        holds_321=bool(ev.J_WC <= b1 * (1 + rtol)), holds_323=bool(ev.J_WC <= b2 * (1 + rtol)),
        tight_321=ev.J_WC / b1, tight_323=ev.J_WC / b2,
    )
