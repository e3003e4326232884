"""Controller order reduction that keeps J_WC: exact integrators/unstable part, reduced rest.

:func:`reduce_controller` reduces the shaped controller ``Cs`` (balanced truncation and
singular perturbation, SLICOT AB09MD/AB09ND) and re-attaches the weights exactly; its Notes
give the reasons and the order rule.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import control
import numpy as np

from rcrid.errors import InputError, SynthesisError
from rcrid.genplant import GenPlant, ss_data

__all__ = ["ReductionResult", "balanced_truncation", "reduce_controller"]


def balanced_truncation(K, order: int, alpha: float | None = None,
                        method: str = "bt") -> control.StateSpace:
    """Reduce the alpha-stable part of ``K`` so that the total order is ``order``.

    Parameters
    ----------
    K : control.StateSpace
    order : int
        Desired total order; poles with ``Re >= alpha`` are kept exactly, so the returned order
        is ``n_unstable + min(order - n_unstable, n_min_stable)``.
    alpha : float, optional
        Stability boundary (<= 0); default ``-1e-8 * max(1, ||A||_1)``.
    method : {"bt", "spa"}
        Square-root balanced truncation (AB09MD, keeps D) or singular perturbation
        approximation (AB09ND, keeps the DC gain).
    """
    import slycot
    from slycot.exceptions import SlycotArithmeticError

    A, B, Cc, D = ss_data(K, "controller")
    n, m, p = A.shape[0], B.shape[1], Cc.shape[0]
    if n == 0:
        return control.ss(K)
    if alpha is None:
        alpha = -1e-8 * max(1.0, float(np.linalg.norm(A, 1)))
    if alpha > 0:
        raise InputError("alpha must be <= 0 (continuous-time stability boundary)")
    try:
        if method == "bt":
            nr, Ar, Br, Cr, ns, hsv = slycot.ab09md("C", "B", "N", n, m, p, A.copy(), B.copy(),
                                                    Cc.copy(), alpha=alpha, nr=int(order))
            Dr = D
        elif method == "spa":
            nr, Ar, Br, Cr, Dr, ns, hsv = slycot.ab09nd("C", "B", "N", n, m, p, A.copy(),
                                                        B.copy(), Cc.copy(), D.copy(),
                                                        alpha=alpha, nr=int(order))
        else:
            raise InputError(f"unknown reduction method {method!r} (use 'bt' or 'spa')")
    except SlycotArithmeticError as exc:
        raise SynthesisError(f"model reduction (SLICOT AB09{'M' if method == 'bt' else 'N'}D) "
                             f"failed: {exc}") from None
    return control.ss(Ar[:nr, :nr], Br[:nr], Cr[:, :nr], Dr)


@dataclass
class ReductionResult:
    """Result of :func:`reduce_controller`.

    Attributes
    ----------
    C : control.StateSpace           reduced controller ``W1 Cs_r W2`` (unshaped)
    Cs : control.StateSpace          reduced shaped controller
    order, full_order : int          McMillan orders of the unshaped controllers
    cs_order, cs_full_order : int    orders of the shaped controllers
    method : str                     "bt", "spa" or "full"
    jwc_full, jwc : float            J_WC on the grid (full and reduced)
    jwc_verified, jwc_full_verified : float   refined skewed-mu peaks
    n_kept_exact : int               alpha-unstable poles of Cs kept exactly (W1's
                                     integrators are always exact)
    table : list of (cs_order, method, J_WC)   the scan
    """

    C: control.StateSpace
    Cs: control.StateSpace
    order: int
    full_order: int
    cs_order: int
    cs_full_order: int
    method: str
    jwc_full: float
    jwc: float
    jwc_verified: float
    jwc_full_verified: float
    n_kept_exact: int
    table: list = field(default_factory=list)


def _unshape(Cs, weights):
    """``C = W1 Cs W2``, minimal if ``control.minreal`` removes states, else the series
    realization itself.

    The evaluation re-shapes ``C`` (``W1^-1 C W2^-1``), which cancels the integrators of W1
    structurally. The series realization has them as exact modes; the similarity
    transformation of ``minreal`` does not, and for a 6x6 controller the re-shaped one then
    kept poles at s = 0 (its worst case became infinite) although ``minreal`` had removed
    nothing."""
    C = weights.unshape_controller(Cs)
    if not C.nstates:
        return C
    Cm = control.minreal(C, verbose=False)
    return Cm if Cm.nstates < C.nstates else C


def reduce_controller(Cs, gp: GenPlant, weights, f_hz=None, tol: float = 0.01,
                      min_order: int = 0, coarse_step: int = 4) -> ReductionResult:
    """Lowest-order reduction of ``C = W1 Cs W2`` keeping J_WC within ``tol`` of full order.

    Parameters
    ----------
    Cs : control.StateSpace
        Full-order *shaped* controller (nu x ny), e.g. the DK result.
    gp : GenPlant
        Generalized plant of the model set.
    weights : rcrid.weights.LoopWeights
    f_hz : ndarray, optional
        Analysis grid (default benchmark grid).
    tol : float
        Admissible relative increase of J_WC (0.01 = 1 %).
    min_order : int
        Smallest shaped-controller order tried.
    coarse_step : int
        Order step of the first scan (1: every order from the smallest upwards).

    Notes
    -----
    The controller is ``C = W1 Cs W2`` (6.6) (for MIMO ``C = W1 Cs W2`` since C is nu x ny;
    the thesis' "W2 Cs W1" is the SISO-commutative form). The integrators of ``C`` are those
    of ``W1`` and its roll-off is that of ``W2``, so the reduction works on the shaped
    controller ``Cs`` and the weights are re-attached exactly: ``C_r = W1 Cs_r W2``. This keeps
    the integrators exact by construction (reducing ``C`` itself moves them off ``s = 0`` by
    rounding, which breaks the exact cancellation against the zero of ``W1^-1`` in the shaped
    loop). Poles of ``Cs`` with ``Re >= alpha`` are kept exactly as well: SLICOT AB09MD
    (balanced truncation) and AB09ND (singular perturbation approximation, which keeps the DC
    gain) split off the alpha-unstable part in real Schur form and reduce only the
    alpha-stable part. Both are tried at every order and the better one (smaller J_WC) is
    kept.

    The order is the lowest one whose J_WC (skewed-mu peak on the grid) is within ``tol``
    (1 %) of the full-order controller's; it is then verified again with the refined skewed-mu
    peak. The orders are scanned upwards in steps of ``coarse_step`` from the number of kept
    (alpha-unstable) poles until one passes, then every order between the last one that
    failed and that one, upwards: the result is the lowest passing order of that interval,
    and every order tried below it failed. Each trial costs two skewed-mu evaluations on the
    grid (balanced truncation and singular perturbation), which for a 6x6 controller makes
    the scan the larger part of the reduction: it tries about ``r / coarse_step +
    coarse_step`` orders for a result of order ``r`` instead of ``r``. python-control's
    ``balred`` is not used: it crashes on some of these systems
    (https://github.com/python-control/python-control/issues/1177).
    """
    from rcrid.dk import analyze
    from rcrid.evaluate import worst_case
    from rcrid.frf import benchmark_grid

    f = benchmark_grid() if f_hz is None else np.asarray(f_hz, float)
    w = 2 * np.pi * f
    Cs = control.ss(Cs)
    Gf = gp.frf(w)
    Cmin = control.minreal(Cs, verbose=False) if Cs.nstates else Cs
    full = Cmin.nstates
    jfull, _, _ = analyze(gp, Cmin, w, Gf)
    if not np.isfinite(jfull):
        raise SynthesisError("the full-order controller does not robustly stabilize the model set")
    A = ss_data(Cmin)[0]
    alpha = -1e-8 * max(1.0, float(np.linalg.norm(A, 1))) if full else -1e-8
    ev = np.linalg.eigvals(A) if full else np.zeros(0)
    n_unst = int(np.sum(ev.real >= alpha))
    table = []

    def candidates(order):
        if order == full:
            return [("full", Cmin)]
        out = []
        for meth in ("bt", "spa"):
            try:
                Cr = balanced_truncation(Cmin, order, alpha, meth)
            except SynthesisError:
                continue
            if Cr.nstates == order:
                out.append((meth, Cr))
        return out

    def best_at(order):
        best = None
        for meth, Cr in candidates(order):
            try:
                j, _, _ = analyze(gp, Cr, w, Gf)
            except (SynthesisError, InputError, np.linalg.LinAlgError):
                j = np.inf  # ill-posed loop: not admissible
            table.append((order, meth, float(j)))
            if best is None or j < best[2]:
                best = (meth, Cr, float(j))
        return best

    def passes(order):
        b = best_at(order)
        return (order, *b) if b is not None and b[2] <= jfull * (1 + tol) else None

    # coarse scan upwards in steps of `step`, then every order between the last coarse
    # failure and the first coarse success (the full order always passes)
    start = max(n_unst, min_order)
    step = max(1, min(coarse_step, full - start))
    chosen, last_fail = None, start - 1
    for order in list(range(start, full, step)) + [full]:
        chosen = passes(order)
        if chosen is not None:
            break
        last_fail = order
    for order in range(last_fail + 1, chosen[0]):
        b = passes(order)
        if b is not None:
            chosen = b
            break
    order, meth, Cr, j = chosen
    # the refined peaks (golden section at every local maximum; no certificate needed here)
    jfv = worst_case(gp, Cmin, f, certify=False).peak_upper
    jv = worst_case(gp, Cr, f, certify=False).peak_upper
    while jv > jfv * (1 + tol) and order < full:
        # the grid scan was optimistic between grid points: step up until the refined check passes
        order += 1
        b = best_at(order)
        if b is None:
            continue
        meth, Cr, j = b
        jv = worst_case(gp, Cr, f, certify=False).peak_upper
    C_r = _unshape(Cr, weights)
    C_full = _unshape(Cmin, weights)
    return ReductionResult(C=C_r, Cs=Cr, order=int(C_r.nstates), full_order=int(C_full.nstates),
                           cs_order=order, cs_full_order=full, method=meth,
                           jwc_full=float(jfull), jwc=float(j), jwc_verified=float(jv),
                           jwc_full_verified=float(jfv), n_kept_exact=n_unst, table=table)
