"""H-infinity K-step through SLICOT SB10AD (slycot), with a finite gamma bracket and back-off.

:func:`hinfsyn` checks the assumptions, brackets gamma, bisects for gamma_opt and designs at
``backoff * gamma_opt`` (see its Notes); :func:`hinf_at_gamma` designs at a given gamma.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import control
import numpy as np
import scipy.linalg

from rcrid.errors import SynthesisError
from rcrid.frf import ss_freqresp
from rcrid.genplant import lft_lower_ss, ss_data

__all__ = ["HinfResult", "hinfsyn", "hinf_at_gamma", "check_hinf_assumptions", "gamma_lower_bound"]

_INFO = {
    1: "[A - jwI, B2; C1, D12] loses full column rank on the imaginary axis "
    "(an invariant zero of the control channel lies on the jw axis)",
    2: "[A - jwI, B1; C2, D21] loses full row rank on the imaginary axis "
    "(an invariant zero of the measurement channel lies on the jw axis)",
    3: "D12 is not full column rank",
    4: "D21 is not full row rank",
    5: "an SVD did not converge",
    6: "gamma is too small (no admissible controller)",
    7: "the X-Riccati equation was not solved successfully",
    8: "the Y-Riccati equation was not solved successfully",
    9: "the determinant of Im2 + Tu*D11HAT*Ty*D22 is zero",
    10: "numerical problems estimating singular values of D11 blocks",
    11: "the matrix needed to compute the controller is singular",
    12: "a stabilizing controller cannot be found at this gamma (the X/Y-Riccati solutions "
    "are not admissible: gamma is below the optimum)",
}


@dataclass
class HinfResult:
    """Result of :func:`hinfsyn`.

    Attributes
    ----------
    K : control.StateSpace
        Controller (ncon x nmeas), closing ``u = K y`` (lower LFT).
    gamma : float
        Gamma the controller was designed for (``backoff * gamma_opt`` or larger).
    gamma_opt : float
        Bisection estimate of the optimal gamma (upper end of the final bracket).
    gamma_lower : float
        Certified lower bound on the optimal gamma.
    norm : float
        Achieved closed-loop H-infinity norm (exact, SLICOT AB13DD).
    rcond : ndarray (4,)
        SB10AD reciprocal condition numbers (control/measurement transformations, X/Y Riccati).
    fastest_pole : float
        Largest controller pole modulus (rad/s).
    backoff : float
        Back-off factor actually used.
    log : list of str
        Diagnostics of the search.
    """

    K: control.StateSpace
    gamma: float
    gamma_opt: float
    gamma_lower: float
    norm: float
    rcond: np.ndarray
    fastest_pole: float
    backoff: float
    log: list = field(default_factory=list)


class _Partition(NamedTuple):
    """The generalized plant's matrices and the sizes of its exogenous channels: inputs
    ``[w; u]`` with ``m1`` exogenous inputs, outputs ``[z; y]`` with ``p1`` performance
    outputs."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    m1: int
    p1: int


class _Central(NamedTuple):
    """SLICOT SB10AD's central controller ``(Ak, Bk, Ck, Dk)``, the closed loop's ``Ac`` and
    the reciprocal condition numbers ``rcond`` (4,)."""

    Ak: np.ndarray
    Bk: np.ndarray
    Ck: np.ndarray
    Dk: np.ndarray
    Ac: np.ndarray
    rcond: np.ndarray


class _Trial(NamedTuple):
    """One design at a fixed gamma: ``ok`` (feasible, closed loop stable), the ``central``
    controller (None when SB10AD failed), SB10AD's ``info`` (6: closed loop not stable) and
    its message."""

    ok: bool
    central: _Central | None
    info: int | None
    msg: str


def _partition(P, nmeas, ncon) -> _Partition:
    A, B, C, D = ss_data(P, "generalized plant")
    m1 = B.shape[1] - ncon
    p1 = C.shape[0] - nmeas
    if m1 < 0 or p1 < 0 or nmeas <= 0 or ncon <= 0:
        raise SynthesisError(f"bad channel sizes nmeas={nmeas}, ncon={ncon} for P {D.shape}")
    return _Partition(A, B, C, D, m1, p1)


def _pbh_unstable(A, X, side, tol):
    """Modes of A with Re >= -tol that are uncontrollable (side='B') / unobservable ('C')."""
    if A.size == 0:
        return []
    # diagonal (power-of-2) balancing first: the rank test is scale dependent
    _, T = scipy.linalg.matrix_balance(A, permute=False, separate=True)
    t = np.asarray(T[0], float).ravel()
    A = A * (1.0 / t)[:, None] * t[None, :]
    X = X / t[:, None] if side == "B" else X * t[None, :]
    ev = np.linalg.eigvals(A)
    bad = []
    n = A.shape[0]
    scale = max(1.0, np.linalg.norm(A, 2))
    for lam in ev[ev.real >= -tol * scale]:
        if side == "B":
            Mx = np.hstack([A - lam * np.eye(n), X])
            s = np.linalg.svd(Mx, compute_uv=False)
        else:
            Mx = np.vstack([A - lam * np.eye(n), X])
            s = np.linalg.svd(Mx, compute_uv=False)
        if s[n - 1] < 1e-9 * max(scale, np.linalg.norm(X, 2)):
            bad.append(lam)
    return bad


def check_hinf_assumptions(P, nmeas: int, ncon: int) -> list[str]:
    """Check the standard H-infinity assumptions; raise :class:`SynthesisError` if violated.

    Returns a list of notes (empty when everything is fine).
    """
    A, B, C, D, m1, p1 = _partition(P, nmeas, ncon)
    B2 = B[:, m1:]
    C2 = C[p1:]
    D12, D21 = D[:p1, m1:], D[p1:, :m1]
    problems = []
    s12 = np.linalg.svd(D12, compute_uv=False) if D12.size else np.zeros(0)
    if D12.shape[0] < ncon or s12.size < ncon or s12[-1] <= 1e-8 * max(1.0, s12[0]):
        problems.append(
            f"D12 ({D12.shape[0]}x{D12.shape[1]}) is not full column rank "
            f"(singular values {np.array2string(s12, precision=3)}): every control input must "
            "be penalized directly in the performance outputs"
        )
    s21 = np.linalg.svd(D21, compute_uv=False) if D21.size else np.zeros(0)
    if D21.shape[1] < nmeas or s21.size < nmeas or s21[-1] <= 1e-8 * max(1.0, s21[0]):
        problems.append(
            f"D21 ({D21.shape[0]}x{D21.shape[1]}) is not full row rank "
            f"(singular values {np.array2string(s21, precision=3)}): every measurement must "
            "be corrupted directly by an exogenous input"
        )
    unc = _pbh_unstable(A, B2, "B", 1e-10)
    if unc:
        problems.append(
            "(A, B2) is not stabilizable: uncontrollable modes "
            + ", ".join(f"{x:.4g}" for x in unc)
        )
    uno = _pbh_unstable(A, C2, "C", 1e-10)
    if uno:
        problems.append(
            "(C2, A) is not detectable: unobservable modes " + ", ".join(f"{x:.4g}" for x in uno)
        )
    if problems:
        raise SynthesisError("generalized plant violates the H-infinity assumptions: "
                             + "; ".join(problems))
    return []


def gamma_lower_bound(P, nmeas: int, ncon: int, w: np.ndarray | None = None) -> float:
    """Lower bound on the optimal H-infinity gamma that no controller can beat.

    ``Fl(G, K) = G11 + G12 Q G21`` (Youla), so ``(I - G12 G12^+) G11`` and ``G11 (I - G21^+ G21)``
    are untouched by any controller; their largest singular values on the grid ``w`` (rad/s) and
    Parrott's bound on D11 are lower bounds.
    """
    A, B, C, D, m1, p1 = _partition(P, nmeas, ncon)
    if w is None:
        ev = np.abs(np.linalg.eigvals(A)) if A.size else np.ones(1)
        ev = ev[ev > 1e-6 * max(ev.max(), 1.0)]  # (numerically) zero poles carry no scale
        lo = ev.min() / 100 if ev.size else 1e-2
        hi = ev.max() * 100 if ev.size else 1e2
        w = np.geomspace(lo, hi, 400)
    Gf = ss_freqresp(A, B, C, D, 1j * np.asarray(w, float))
    Dinf = D[None]
    out = 0.0
    eps = np.finfo(float).eps
    for H in (Gf, Dinf):
        G11, G12, G21 = H[:, :p1, :m1], H[:, :p1, m1:], H[:, p1:, :m1]
        # a projected value is only trusted where it is well above the rounding level of the
        # projection (near integrators |G| is huge and the complement is pure rounding)
        scale = np.linalg.norm(H, ord=2, axis=(1, 2))
        U, _, _ = np.linalg.svd(G12)
        Uperp = U[:, :, ncon:]
        if Uperp.shape[2]:
            v = np.linalg.norm(np.conj(np.swapaxes(Uperp, 1, 2)) @ G11, ord=2, axis=(1, 2))
            v = np.where(v > 1e6 * eps * scale, v, 0.0)
            out = max(out, float(np.max(v)))
        _, _, Vh = np.linalg.svd(G21)
        Vperp = np.conj(np.swapaxes(Vh[:, nmeas:, :], 1, 2))
        if Vperp.shape[2]:
            v = np.linalg.norm(G11 @ Vperp, ord=2, axis=(1, 2))
            v = np.where(v > 1e6 * eps * scale, v, 0.0)
            out = max(out, float(np.max(v)))
    return out


def _sb10(P, nmeas, ncon, gamma) -> tuple[_Central | None, int | None, str]:
    import slycot
    from slycot.exceptions import SlycotArithmeticError, SlycotParameterError

    A, B, C, D, m1, p1 = _partition(P, nmeas, ncon)
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    try:
        out = slycot.sb10ad(n, m, p, ncon, nmeas, gamma, A, B, C, D, job=4)
    except SlycotArithmeticError as exc:
        info = getattr(exc, "info", None)
        return None, info, " ".join(str(exc).split())
    except (SlycotParameterError, ValueError) as exc:
        return None, -1, " ".join(str(exc).split())
    _, Ak, Bk, Ck, Dk, Ac, Bc, Cc, Dc, rcond = out
    return _Central(Ak, Bk, Ck, Dk, Ac, rcond), 0, ""


def _feasible(P, nmeas, ncon, gamma) -> _Trial:
    res, info, msg = _sb10(P, nmeas, ncon, gamma)
    if res is None:
        return _Trial(False, res, info, msg)
    if res.Ac.size and np.max(np.linalg.eigvals(res.Ac).real) >= 0:
        return _Trial(False, res, 6, "closed loop not stable")
    return _Trial(True, res, 0, "")


def _norm(sys) -> float:
    from rcrid.closedloop import hinf_norm

    return float(hinf_norm(sys)[0])


def hinfsyn(
    P,
    nmeas: int,
    ncon: int,
    gamma_upper: float | None = None,
    backoff: float = 1.02,
    gtol: float = 5e-3,
    max_pole: float | None = None,
    rcond_min: float = 1e-12,
    w: np.ndarray | None = None,
    check: bool = True,
) -> HinfResult:
    """Suboptimal H-infinity controller near the optimum for the generalized plant ``P``.

    Parameters
    ----------
    P : control.StateSpace
        Generalized plant; last ``nmeas`` outputs are measurements, last ``ncon`` inputs are
        controls.
    nmeas, ncon : int
    gamma_upper : float, optional
        A gamma known to be achievable (e.g. the closed-loop norm of a stabilizing controller);
        if None the search doubles from the lower bound.
    backoff : float
        Design at ``backoff * gamma_opt`` (>= 1; 1.01-1.05 typical).
    gtol : float
        Relative accuracy of the gamma_opt bisection.
    max_pole : float, optional
        Largest admissible controller pole modulus (rad/s); default ``1e3 *`` the fastest pole
        of ``P`` (at least 1e3 rad/s).
    rcond_min : float
        Smallest admissible reciprocal condition number of the Riccati solutions.
    w : ndarray, optional
        Grid (rad/s) for the frequency-response lower bound.
    check : bool
        Check the assumptions first (recommended).

    Returns
    -------
    HinfResult

    Raises
    ------
    SynthesisError
        Assumptions violated, no admissible gamma found, Riccati failure, or a controller whose
        poles/conditioning stay unacceptable for every back-off tried.

    Notes
    -----
    python-control's ``hinfsyn`` starts the gamma iteration at 1e100 and designs at the
    estimated optimum, where the controller can have absurdly fast poles. Here:

    * the assumptions (D12 full column rank, D21 full row rank, stabilizability/detectability,
      no invariant zeros of (A, B2, C1, D12) / (A, B1, C2, D21) on the imaginary axis) are
      checked up front and reported with diagnostics;
    * gamma is bracketed: the lower end from frequency-response bounds that no controller can
      beat (``sigma_max(Pi_12^perp G11)``, ``sigma_max(G11 Pi_21^perp)`` on a grid, and
      Parrott's bound on D11), the upper end from a known stabilizing controller or by doubling;
    * gamma_opt is found by bisection on log gamma with feasibility = SB10AD (job 4) succeeds
      and the closed loop is stable;
    * the controller is designed at ``backoff * gamma_opt``; if its fastest pole exceeds
      ``max_pole`` or the Riccati conditioning is poor, the back-off is increased step by step.
    """
    if backoff < 1:
        raise SynthesisError(f"backoff must be >= 1, got {backoff}")
    if check:
        check_hinf_assumptions(P, nmeas, ncon)
    A = ss_data(P, "P")[0]
    plant_fast = float(np.max(np.abs(np.linalg.eigvals(A)))) if A.size else 1.0
    if max_pole is None:
        max_pole = 1e3 * max(plant_fast, 1.0)
    log: list[str] = []
    glo = gamma_lower_bound(P, nmeas, ncon, w)
    log.append(f"gamma lower bound {glo:.6g}")
    glo_cert = glo
    # upper end of the bracket
    last = ""
    if gamma_upper is not None and np.isfinite(gamma_upper) and gamma_upper > 0:
        ghi, max_doublings = max(float(gamma_upper), glo * (1 + 10 * gtol)), 30
    else:
        ghi, max_doublings = max(glo, 1e-6) * 2, 60
    trial = _feasible(P, nmeas, ncon, ghi)
    tries = 0
    while not trial.ok and tries < max_doublings:
        last = f"info={trial.info}: {_INFO.get(trial.info, trial.msg)}"
        if trial.info in (1, 2, 3, 4, 5):  # structural failures: a larger gamma does not help
            break
        ghi *= 2
        tries += 1
        trial = _feasible(P, nmeas, ncon, ghi)
    if not trial.ok:
        raise SynthesisError(
            f"H-infinity synthesis failed: no admissible controller found up to gamma={ghi:.4g} "
            f"(lower bound {glo:.4g}); SLICOT SB10AD reported "
            f"{last or _INFO.get(trial.info, trial.msg)}"
        )
    log.append(f"gamma upper bound {ghi:.6g}")
    # bisection on log gamma; the lower end must be infeasible (guards the bound's numerics)
    lo = max(glo, ghi * 1e-8)
    if lo < ghi and _feasible(P, nmeas, ncon, lo).ok:
        log.append(f"lower bound {lo:.6g} is feasible (inaccurate bound): lowering it")
        glo_cert = 0.0
        for _ in range(40):
            if not _feasible(P, nmeas, ncon, lo).ok:
                break
            ghi, lo = lo, lo / 4
    hi = ghi
    n_bis = 0
    while hi / lo > 1 + gtol and n_bis < 60:
        mid = np.sqrt(lo * hi)
        if _feasible(P, nmeas, ncon, mid).ok:
            hi = mid
        else:
            lo = mid
        n_bis += 1
    gopt = hi
    log.append(f"gamma_opt ~ {gopt:.6g} after {n_bis} bisection steps "
               f"(bracket [{lo:.6g}, {hi:.6g}])")
    # design at a back-off, escalating until poles and conditioning are acceptable
    bo = backoff
    for _ in range(8):
        g = gopt * bo
        design = _feasible(P, nmeas, ncon, g)
        if not design.ok:
            log.append(f"design at {g:.6g} failed: {_INFO.get(design.info, design.msg)}")
            bo = 1 + 2 * (bo - 1) if bo > 1 else 1.01
            continue
        Ak, Bk, Ck, Dk, rcond = (design.central.Ak, design.central.Bk, design.central.Ck,
                                 design.central.Dk, design.central.rcond)
        fast = float(np.max(np.abs(np.linalg.eigvals(Ak)))) if Ak.size else 0.0
        rc = float(np.min(rcond[2:])) if len(rcond) >= 4 else float(np.min(rcond))
        if fast > max_pole or rc < rcond_min:
            log.append(
                f"back-off {bo:.4g}: fastest controller pole {fast:.4g} rad/s (limit "
                f"{max_pole:.4g}), Riccati rcond {rc:.3g} (limit {rcond_min:.3g}); increasing"
            )
            bo = 1 + 2 * (bo - 1) if bo > 1 else 1.01
            continue
        K = control.ss(Ak, Bk, Ck, Dk)
        norm = _norm(lft_lower_ss(P, K, nmeas, ncon))
        log.append(f"designed at gamma={g:.6g} (back-off {bo:.4g}), achieved norm {norm:.6g}, "
                   f"fastest pole {fast:.4g} rad/s, rcond {np.array2string(rcond, precision=3)}")
        return HinfResult(K=K, gamma=g, gamma_opt=gopt, gamma_lower=glo_cert, norm=norm,
                          rcond=np.asarray(rcond, float), fastest_pole=fast, backoff=bo, log=log)
    raise SynthesisError(
        "H-infinity design rejected for every back-off tried: " + " | ".join(log[-3:])
    )


def hinf_at_gamma(P, nmeas: int, ncon: int, gamma: float) -> tuple[control.StateSpace, np.ndarray]:
    """Central H-infinity controller for a fixed ``gamma`` (SB10AD job 4).

    Parameters
    ----------
    P : control.StateSpace
        Generalized plant; last ``nmeas`` outputs are measurements, last ``ncon`` inputs are
        controls.
    nmeas, ncon : int
    gamma : float
        Performance level, positive and finite (above the optimum).

    Returns
    -------
    K : control.StateSpace
        Controller ``ncon x nmeas``.
    rcond : ndarray
        SB10AD's reciprocal condition numbers of the Riccati solutions and the matrices it
        inverts.

    Raises
    ------
    SynthesisError
        With SLICOT's diagnosis (e.g. a failed X/Y-Riccati solve or a too small gamma), or
        if the closed loop is not stable.
    """
    if not (np.isfinite(gamma) and gamma > 0):
        raise SynthesisError(f"gamma must be positive and finite, got {gamma}")
    res, info, msg = _sb10(P, nmeas, ncon, gamma)
    if res is None:
        raise SynthesisError(
            f"H-infinity design at gamma={gamma:.6g} failed: SLICOT SB10AD info={info}: "
            f"{_INFO.get(info, msg)}"
        )
    if res.Ac.size and np.max(np.linalg.eigvals(res.Ac).real) >= 0:
        raise SynthesisError(f"H-infinity design at gamma={gamma:.6g}: closed loop not stable "
                             "(gamma below the optimum?)")
    return control.ss(res.Ak, res.Bk, res.Ck, res.Dk), np.asarray(res.rcond, float)
