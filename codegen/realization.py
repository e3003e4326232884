"""Numerically robust discrete realization of a controller for C code.

Choice: delta-operator, real Schur form, power-of-two state scaling, and observer-type
anti-windup. :func:`realize` builds the :class:`DeltaRealization` (the reasons, with the
error analysis tested in ``tests/test_realization.py``, are in its Notes),
:func:`pole_margins` bounds the pole displacement by coefficient rounding and
:class:`ReferenceStepper` steps it in Python exactly as the C core does.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import control
import numpy as np
import scipy.linalg as sla
from rcrid.codegen.discretize import DiscreteController, freqresp_delta

from rcrid.errors import CodegenError, InputError

__all__ = [
    "PRECISIONS",
    "DeltaRealization",
    "ReferenceStepper",
    "pole_displacement_bound",
    "pole_margins",
    "realization_report",
    "realize",
    "roundoff_error_bound",
]

#: precision name -> (numpy dtype, unit roundoff, state magnitude guard)
PRECISIONS = {
    "double": (np.float64, 2.0**-53, 1e150),
    "float32": (np.float32, 2.0**-24, 1e30),
}

#: default plausibility limit of each controller error |r - y| (controller input units,
#: m or rad) when none is given: beyond any stroke of a precision stage, so only values
#: that cannot be positions (wild samples, overflowed counters) are rejected. Studies
#: derive a tighter one from their scenario (``deploy.max_error``).
DEFAULT_MAX_ERROR = 1.0
#: default anti-windup corner = crossover / this. The tracking time constant of the
#: back-calculation is set near the integral time of the loop (the Astrom-Hagglund rule
#: T_t ~ T_i): for loops shaped like C_exp the integral corner lies 4-8x below crossover.
#: A corner at crossover makes the state track the clamped output faster than the plant
#: can follow, and a large saturating move then first runs the wrong way (0.2 m in 10 ms
#: on the three-mass system: 75 mm); see docs/fmus.md "Anti-windup".
AW_CORNER_BELOW_CROSSOVER = 6.0
#: default number of consecutive faulty samples during which the last good output is held
#: before the output goes to the safe value (1 ms at 10 kHz)
DEFAULT_FAULT_HOLD = 10

log = logging.getLogger(__name__)

FAULT_INPUT = 1  #: a reference or measurement is NaN/Inf, or e = r - y overflows
FAULT_STATE = 2  #: the computed output or next state would be non-finite or beyond the guard
FAULT_ARG = 4  #: a NULL argument or an uninitialized instance
FAULT_RANGE = 8  #: a finite error |r - y| beyond its plausibility limit
FAULT_UNINIT = 16  #: the instance was never initialized


def check_precision(precision) -> str:
    """``precision`` if it names a supported arithmetic, else an InputError naming the fix."""
    if precision not in PRECISIONS:
        raise InputError(f"precision must be one of {', '.join(sorted(PRECISIONS))}, "
                         f"got {precision!r}")
    return precision


def _gamma(k, u):
    return k * u / (1 - k * u)


@dataclass
class DeltaRealization:
    """Controller realization as emitted to C (all arrays already in stored precision).

    Attributes
    ----------
    ts : float
        Sample time in s.
    A, B, C, D, L : ndarray
        (n, n) upper quasi-triangular delta matrix, (n, m), (p, n), (p, m), (n, p)
        anti-windup gain. ``m`` = number of measurements (= references), ``p`` = actuators.
    u_min, u_max : ndarray (p,)
        Actuator limits (controller output units, V by default).
    row_start : ndarray of int (n,)
        First non-zero column of each row of ``A`` (Schur structure).
    precision : {"double", "float32"}
    x_max : float
        A state magnitude beyond this is treated as a fault (keeps every product finite).
    e_max : ndarray (m,)
        Plausibility limit of each error ``|r - y|``; beyond it a step is a range fault.
    fault_hold : int
        Consecutive faulty samples during which the last good output is held; afterwards the
        output is ``u_safe``.
    u_safe : ndarray (p,)
        Safe output: 0 clamped into the limits.
    P : ndarray (n, p)
        Right inverse of ``C`` (``C P = I`` when ``C`` has full row rank): the bumpless
        re-initialization ``x = P (u_held - D e)`` after a state fault or the safe state.
    input_names, output_names, input_units, output_units : tuple of str
    info : dict
        Margins, transformation, anti-windup poles, provenance.
    """

    ts: float
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    L: np.ndarray
    u_min: np.ndarray
    u_max: np.ndarray
    row_start: np.ndarray
    precision: str = "double"
    x_max: float = 1e150
    input_names: tuple = ()
    output_names: tuple = ()
    input_units: tuple = ()
    output_units: tuple = ()
    info: dict = field(default_factory=dict)
    e_max: np.ndarray | None = None
    fault_hold: int = DEFAULT_FAULT_HOLD
    u_safe: np.ndarray | None = None
    P: np.ndarray | None = None

    def __post_init__(self):
        m, p, n = self.D.shape[1], self.D.shape[0], self.A.shape[0]
        if self.e_max is None:
            self.e_max = np.full(m, DEFAULT_MAX_ERROR)
        self.e_max = np.broadcast_to(np.asarray(self.e_max, float), (m,)).copy()
        if self.u_safe is None:
            self.u_safe = np.minimum(np.maximum(0.0, self.u_min), self.u_max)
        if self.P is None:
            dtype = PRECISIONS[self.precision][0]
            self.P = (np.linalg.pinv(self.C).astype(dtype).astype(float) if n
                      else np.zeros((0, p)))

    @property
    def nstates(self) -> int:
        return self.A.shape[0]

    @property
    def ninputs(self) -> int:
        return self.D.shape[1]

    @property
    def noutputs(self) -> int:
        return self.D.shape[0]

    @property
    def unit_roundoff(self) -> float:
        return PRECISIONS[self.precision][1]

    def freqresp(self, f_hz) -> np.ndarray:
        """Frequency response of the stored (linear, unsaturated) realization, (N, p, m)."""
        return freqresp_delta(self.A, self.B, self.C, self.D, self.ts, f_hz)

    def to_statespace(self) -> control.StateSpace:
        """Shift-form discrete StateSpace of the linear part (no saturation / anti-windup)."""
        n = self.nstates
        return control.ss(np.eye(n) + self.ts * self.A, self.ts * self.B, self.C, self.D,
                          dt=self.ts)

    def stepper(self) -> ReferenceStepper:
        return ReferenceStepper(self)


def _schur_blocks(T):
    """List of (start, size) of the diagonal blocks of a real Schur matrix."""
    n = T.shape[0]
    blocks, i = [], 0
    while i < n:
        if i + 1 < n and T[i + 1, i] != 0.0:
            blocks.append((i, 2))
            i += 2
        else:
            blocks.append((i, 1))
            i += 1
    return blocks


def _balance_pow2(A, B, C, sweeps=30):
    """Power-of-two diagonal state scaling (Osborne on the state rows/columns only)."""
    A, B, C = A.copy(), B.copy(), C.copy()
    n = A.shape[0]
    s = np.ones(n)
    for _ in range(sweeps):
        changed = False
        for i in range(n):
            col = np.hypot(np.linalg.norm(np.delete(A[:, i], i)), np.linalg.norm(C[:, i]))
            row = np.hypot(np.linalg.norm(np.delete(A[i, :], i)), np.linalg.norm(B[i, :]))
            if col == 0 or row == 0:
                continue
            f = 2.0 ** np.round(0.5 * np.log2(row / col))
            if f != 1.0:
                changed = True
                A[i, :] /= f
                A[:, i] *= f
                B[i, :] /= f
                C[:, i] *= f
                s[i] *= f
        if not changed:
            break
    return A, B, C, s


def pole_displacement_bound(M, rel):
    """First-order bound on eigenvalue displacement when every entry of ``M`` is perturbed
    by at most ``rel`` relatively: ``|d lambda_i| <= rel |y_i|^T |M| |x_i| / |y_i^H x_i|``.

    Works for any stored matrix (shift form, companion, ...); ``inf`` for a defective
    eigenvalue. Returns (eigenvalues, bounds).
    """
    M = np.asarray(M, dtype=float)
    if M.shape[0] == 0:
        return np.zeros(0, complex), np.zeros(0)
    w, vl, vr = sla.eig(M, left=True, right=True)
    absM = np.abs(M)
    num = np.einsum("ij,jk,ki->i", np.abs(vl).T, absM, np.abs(vr))
    den = np.abs(np.einsum("ij,ji->i", vl.conj().T, vr))
    with np.errstate(divide="ignore"):
        bound = np.where(den > 0, rel * num / den, np.inf)
    return w, bound


def pole_margins(A, ts, u, terms_per_row=None):
    """Pole-proximity margins of the stored delta realization.

    For each pole ``z = 1 + ts mu`` of ``x+ = x + ts (A x + ...)`` in precision ``u``:

    * displacement ``|dz| = ts |d mu|``. The effective relative perturbation of a diagonal
      block entry is ``rho = gamma_{K+1} + 2u`` (coefficient rounding + a K-term dot product,
      backward error; rounding of ``ts`` and of the product ``ts * acc``), ``K`` = terms per row.
      Real 1x1 block: ``|d mu| <= rho |mu|`` exactly (triangular structure); 2x2 block:
      first-order componentwise bound on that block. An exact ``0.0`` diagonal entry is a
      structural integrator (``d mu = 0``).
    * distance ``d = min(|1 - z|, |1 - |z||)`` (to ``z = 1`` and to the unit circle).
    * margin ``d / |dz|``: how many times the worst rounding displacement fits into the
      distance. ``>= 1`` is needed for the pole not to cross; :func:`realize` requires more.

    Returns
    -------
    dict: ``poles_z`` (n,), ``dist`` (n,), ``disp`` (n,), ``margin`` (n,), ``min_margin``,
    ``worst_pole_z``, ``n_integrators``.
    """
    n = A.shape[0]
    if terms_per_row is None:
        terms_per_row = n
    rho = _gamma(terms_per_row + 1, u) + 2 * u
    mu = np.zeros(n, complex)
    dmu = np.zeros(n)
    nint = 0
    for i, sz in _schur_blocks(A):
        if sz == 1:
            mu[i] = A[i, i]
            dmu[i] = rho * abs(A[i, i])
            nint += A[i, i] == 0.0
        else:
            w, b = pole_displacement_bound(A[i:i + 2, i:i + 2], rho)
            mu[i:i + 2] = w
            dmu[i:i + 2] = b
    z = 1 + ts * mu
    # 1 - |z| computed without cancellation: (1-|z|^2)/(1+|z|) = -ts(2Re mu + ts|mu|^2)/(1+|z|)
    d_uc = np.abs(ts * (2 * mu.real + ts * np.abs(mu) ** 2)) / (1 + np.abs(z))
    dist = np.minimum(ts * np.abs(mu), d_uc)
    disp = ts * dmu
    with np.errstate(divide="ignore", invalid="ignore"):
        margin = np.where(disp > 0, dist / disp, np.inf)
    k = int(np.argmin(margin)) if n else -1
    return {"poles_z": z, "mu": mu, "dist": dist, "disp": disp, "margin": margin,
            "min_margin": float(margin[k]) if n else np.inf,
            "worst_pole_z": complex(z[k]) if n else None, "n_integrators": int(nint),
            "rho": rho}


def _aw_gain(A, C, alpha, ts, k):
    """Minimum-gain L making eig(A - L C) lie left of -alpha.

    ``A`` is block upper triangular with the ``k`` modes right of ``-alpha`` (slow modes,
    integrators, unstable modes) in the leading block ``A11``. With ``As = A11 + alpha I``
    (anti-stable), the ``Q = 0`` Riccati equation ``As P + P As^T - P C1^T C1 P = 0`` has the
    stabilizing solution ``P = X^-1``, ``X As + As^T X = C1^T C1`` (Lyapunov). Then
    ``L = [X^-1 C1^T; 0]`` and ``A11 - L1 C1 = -X^-1 As^T X - alpha I``: each slow mode ``mu`` is
    mirrored to ``-conj(mu) - 2 alpha``; the fast block ``A22`` is untouched (triangularity).
    """
    n, p = A.shape[0], C.shape[0]
    L = np.zeros((n, p))
    if k == 0:
        return L
    As = A[:k, :k] + alpha * np.eye(k)
    C1 = C[:, :k]
    X = sla.solve_continuous_lyapunov(As.T, C1.T @ C1)
    X = 0.5 * (X + X.T)
    w = np.linalg.eigvalsh(X)
    if not (np.all(np.isfinite(w)) and w[0] > 1e-13 * w[-1] and w[-1] > 0):
        raise CodegenError(
            f"anti-windup gain: {k} controller mode(s) slower than {alpha / 2 / np.pi:.3g} Hz "
            "are (nearly) unobservable from the outputs (Gramian condition "
            f"{w[-1] / max(w[0], 1e-300):.3g}); reduce the controller to a minimal realization "
            "or generate it without anti-windup (rcrid codegen --antiwindup none; "
            "antiwindup='none' in codegen.csource.generate_c)")
    L[:k] = np.linalg.solve(X, C1.T)
    mu = np.linalg.eigvals(A - L @ C)
    if np.any(2 * mu.real + ts * np.abs(mu) ** 2 >= 0):
        raise CodegenError("anti-windup loop x+ = x + Ts (A - L C) x is not stable at this "
                           f"sample rate (f_aw = {alpha / 2 / np.pi:.3g} Hz too high); lower it "
                           "(rcrid codegen --aw-hz; aw_hz in codegen.csource.generate_c)")
    return L


def _schur_scaled(A, B, C, alpha):
    """Real Schur form (slow modes right of ``-alpha`` first), cleaned, integrators snapped,
    power-of-two balanced. Returns ``T, B, C, k_slow, info``."""
    n = A.shape[0]
    if n == 0:
        return A.copy(), B.copy(), C.copy(), 0, {}
    k_slow = 0
    if alpha is None:
        T, Z = sla.schur(A, output="real")
    else:
        def slow(x, y=None):
            return (x.real if y is None else x) > -alpha

        T, Z, k_slow = sla.schur(A, output="real", sort=slow)
    Bs, Cs = Z.T @ B, C @ Z
    # clean the structure: exact zeros below the sub-diagonal and between blocks
    T = np.triu(T, -1)
    blocks = _schur_blocks(T)
    for i, sz in blocks:
        if sz == 1 and i + 1 < n:
            T[i + 1, i] = 0.0
    # structural integrators: snap numerically-zero 1x1 diagonal entries to exact 0
    tol = 1e4 * np.finfo(float).eps * max(np.linalg.norm(A, 1), np.finfo(float).tiny)
    snapped = []
    for i, sz in blocks:
        if sz == 1 and 0.0 < abs(T[i, i]) <= tol:
            snapped.append(float(T[i, i]))
            T[i, i] = 0.0
    T, Bs, Cs, scale = _balance_pow2(T, Bs, Cs)
    return T, Bs, Cs, int(k_slow), {"integrators_snapped": snapped, "state_scaling": scale,
                                     "schur_Z": Z}


def realize(dctrl, *, precision="double", u_min=-10.0, u_max=10.0, antiwindup="observer",
            aw_hz=None, min_margin=100.0, input_names=None, output_names=None,
            input_units=None, output_units=None, max_error=None, fault_hold=None):
    """Build the C-ready realization of a discrete controller.

    Parameters
    ----------
    dctrl : DiscreteController or discrete StateSpace
        From :func:`rcrid.codegen.discretize.discretize` (preferred: exact delta matrices) or a
        shift-form discrete StateSpace.
    precision : {"double", "float32"}
        Arithmetic of the generated C code (inputs, outputs, coefficients, states, sums).
    u_min, u_max : float or array (p,)
        Actuator limits, controller output units (V). Default +-10 V per channel.
    antiwindup : {"observer", "none"}
        ``"observer"``: back-calculation ``L (u_sat - v)`` (see module doc); ``"none"``:
        naive output clamp (for comparison only).
    aw_hz : float, optional
        Anti-windup corner ``f_aw`` in Hz. Default: the prewarp (crossover) frequency if
        known, else fs / 100, divided by :data:`AW_CORNER_BELOW_CROSSOVER`. If the modes
        slower than it are not well observable from the outputs (Gramian condition > 1e13),
        it is halved (up to 7 times, with a logged warning; ``info["aw_hz"]`` is the corner
        used).
    min_margin : float
        Required pole-proximity margin (see :func:`pole_margins`); below it a
        :class:`~rcrid.errors.CodegenError` names the pole and the margin.
    input_names, output_names, input_units, output_units : sequence of str, optional
    max_error : float or array (m,), optional
        Plausibility limit of ``|r - y|`` per input (default :data:`DEFAULT_MAX_ERROR`).
    fault_hold : int, optional
        Faulty samples with the held output before the safe output (default
        :data:`DEFAULT_FAULT_HOLD`).

    Returns
    -------
    DeltaRealization

    Notes
    -----
    * State update ``x[k+1] = x[k] + Ts * (A x[k] + B e[k] + L (u_sat[k] - v[k]))`` and output
      ``v[k] = C x[k] + D e[k]``, ``u_sat = clamp(v, u_min, u_max)``. ``A`` is the
      delta-operator matrix ``(Phi - I)/Ts``; it is never formed from ``Phi`` (see
      :mod:`rcrid.codegen.discretize`).
    * ``A`` is brought to upper quasi-triangular real Schur form by an orthogonal
      transformation (condition number 1: ``B`` and ``C`` are not amplified), then diagonally
      scaled by powers of two (exact in floating point) to balance row and column norms.
    * Why (error analysis, tested in ``tests/test_realization.py``): the spectrum of a block
      upper triangular matrix is the union of the spectra of its diagonal blocks, whatever the
      off-diagonal entries are. Rounding the stored coefficients therefore moves a real pole
      ``z = 1 + Ts mu`` only through the rounding of its own diagonal entry:
      ``|d mu| <= c u |mu|`` (``u`` = unit roundoff, ``c`` = a small count of roundings, see
      :func:`pole_margins`). The displacement is *relative to the pole's distance to z = 1*,
      so the margin ``|1 - z| / |dz|`` is ``~1/(c u)`` no matter how close the pole is to
      ``z = 1``. A shift-form realization stores ``Phi = I + Ts A`` and loses that: its
      displacement is ``~u`` absolute, and for the 0.45 Hz case at 10 kHz
      (``|1 - z| ~ 2e-5 .. 5e-4``) the margin in float32 drops to ~1e2..1e4 for a triangular
      ``Phi`` and far below 1 for companion/dense forms. Integrators are stored as an exact
      ``0.0`` on the diagonal, so they stay exactly at ``z = 1``.
    * Anti-windup: observer-type back-calculation of the clamped output, ``L (u_sat - v)``,
      with ``L`` the minimum-gain stabilizing solution of the ``Q = 0`` Riccati equation for
      the shifted pair ``(A + alpha I, C)`` (computed from a Lyapunov equation on the Schur
      block of the slow modes, see :func:`_aw_gain`): every controller mode slower than
      ``alpha = 2 pi f_aw`` (integrators in particular) is mirrored to ``-conj(mu) - 2 alpha``,
      faster modes are left exactly where they are. While saturated, the state follows the
      stable dynamics ``A - L C`` driven by the applied (clamped) command instead of winding
      up. When no channel saturates ``u_sat - v = 0`` exactly, so the linear controller is
      unchanged.
    """
    if isinstance(dctrl, control.StateSpace):
        dctrl = DiscreteController.from_statespace(dctrl)
    if not isinstance(dctrl, DiscreteController):
        raise InputError("realize() needs a DiscreteController or a discrete StateSpace, got "
                         f"{type(dctrl).__name__}")
    dtype, u, x_max = PRECISIONS[check_precision(precision)]
    A, B, C, D, ts = dctrl.A, dctrl.B, dctrl.C, dctrl.D, dctrl.ts
    n, m, p = A.shape[0], D.shape[1], D.shape[0]
    if m == 0 or p == 0:
        raise InputError(f"controller must have inputs and outputs (got {p}x{m})")
    umin = np.broadcast_to(np.asarray(u_min, dtype=float), (p,)).copy()
    umax = np.broadcast_to(np.asarray(u_max, dtype=float), (p,)).copy()
    if not (np.all(np.isfinite(umin)) and np.all(np.isfinite(umax)) and np.all(umin < umax)):
        raise InputError(f"actuator limits must be finite with u_min < u_max, got {umin}, {umax}")
    emax = np.broadcast_to(np.asarray(DEFAULT_MAX_ERROR if max_error is None else max_error,
                                      dtype=float), (m,)).copy()
    if not (np.all(np.isfinite(emax)) and np.all(emax > 0) and np.all(emax < x_max)):
        raise InputError(f"max_error must be positive and finite (below {x_max:g}), got {emax}")
    hold = DEFAULT_FAULT_HOLD if fault_hold is None else fault_hold
    if isinstance(hold, bool) or not isinstance(hold, int | np.integer) or \
            not 0 <= int(hold) < 2**31:
        raise InputError(f"fault_hold_samples must be an integer >= 0, got {fault_hold!r}")

    info: dict = {"method": dctrl.method, "prewarp_hz": dctrl.prewarp_hz,
                  "precision": precision, "unit_roundoff": u}
    if antiwindup == "observer":
        if aw_hz is None:
            aw_hz = (dctrl.prewarp_hz if dctrl.prewarp_hz is not None
                     else dctrl.fs / 100) / AW_CORNER_BELOW_CROSSOVER
        aw_hz = float(aw_hz)
        if not (0 < aw_hz < dctrl.fs / 4):
            raise InputError(f"aw_hz must be in (0, fs/4), got {aw_hz}")
        alpha = 2 * np.pi * aw_hz
    elif antiwindup == "none":
        alpha = None
    else:
        raise InputError(f"antiwindup must be 'observer' or 'none', got {antiwindup!r}")
    q = lambda M: np.asarray(M, dtype=dtype).astype(float)  # noqa: E731
    # anti-windup corners to try: the requested one, then lower ones if the modes slower
    # than it are not (well) observable from the outputs
    alphas = [None] if alpha is None else [alpha / 2.0**k for k in range(8)]
    last_exc = None
    for alpha_k in alphas:
        T, Bs, Cs, k_slow, sinfo = _schur_scaled(A, B, C, alpha_k)
        # stored coefficients in the target precision (kept as float64 arrays of those values)
        Aq, Bq, Cq, Dq = q(T), q(Bs), q(Cs), q(D)
        if alpha_k is None:
            Lq = np.zeros((n, p))
            break
        try:
            Lq = q(_aw_gain(Aq, Cq, alpha_k, ts, int(k_slow)))
            break
        except CodegenError as exc:
            last_exc = exc
    else:
        raise last_exc
    info.update(sinfo)
    if alpha is not None:
        info["aw_hz"] = alpha_k / (2 * np.pi)
        info["aw_hz_requested"] = aw_hz
        if alpha_k != alpha:
            log.warning("anti-windup corner lowered from %.4g Hz to %.4g Hz: %s", aw_hz,
                        info["aw_hz"], last_exc)
        info["aw_slow_modes"] = int(k_slow)
        info["aw_poles_delta"] = np.linalg.eigvals(Aq - Lq @ Cq) if n else np.zeros(0)
    else:
        info["aw_hz"] = None
    info["antiwindup"] = antiwindup
    row_start = np.array([i - 1 if (i > 0 and Aq[i, i - 1] != 0.0) else i for i in range(n)],
                         dtype=int)
    terms = n + m + p
    pm = pole_margins(Aq, ts, u, terms_per_row=terms)
    info["pole_margin"] = pm["min_margin"]
    info["pole_margins"] = pm
    # for comparison: the margin the same coordinates would have in shift form (Phi stored)
    if n:
        Phi = np.eye(n) + ts * Aq
        w, b = pole_displacement_bound(Phi, _gamma(terms + 1, u))
        d_sh = np.minimum(np.abs(1 - w), np.abs(1 - np.abs(w)))
        with np.errstate(divide="ignore", invalid="ignore"):
            msh = np.where(b > 0, d_sh / b, np.inf)
        msh = msh[np.abs(1 - w) > 1e-300] if np.any(np.abs(1 - w) > 1e-300) else msh
        info["pole_margin_shift_form"] = float(np.min(msh)) if msh.size else np.inf
    if pm["min_margin"] < min_margin:
        zk = pm["worst_pole_z"]
        k = int(np.argmin(pm["margin"]))
        f_hz = abs(pm["mu"][k]) / (2 * np.pi)
        raise CodegenError(
            f"pole-proximity margin {pm['min_margin']:.3g} < required {min_margin:g}: pole "
            f"z = {zk:.12g} (|s| ~ {f_hz:.4g} Hz) is {pm['dist'][k]:.3g} from z = 1 / the unit "
            f"circle, but rounding to {precision} precision can move it by {pm['disp'][k]:.3g}; "
            "use precision='double' or a lower sample rate")
    # frequency-response check of the stored coefficients against the unrealized controller
    f = np.logspace(np.log10(min(1e-3, dctrl.fs * 1e-7)), np.log10(0.45 * dctrl.fs), 300)
    H0 = dctrl.freqresp(f)
    H1 = freqresp_delta(Aq, Bq, Cq, Dq, ts, f)
    rel = (np.linalg.norm(H1 - H0, 2, (1, 2))
           / np.maximum(np.linalg.norm(H0, 2, (1, 2)), np.finfo(float).tiny))
    info["realization_max_rel_freqresp_err"] = float(np.max(rel))

    def names(given, default, k, what):
        if given is None:
            return tuple(f"{default}{i}" for i in range(k))
        given = tuple(str(s) for s in given)
        if len(given) != k:
            raise InputError(f"{what} needs {k} entries, got {len(given)}")
        return given

    return DeltaRealization(
        ts=ts, A=Aq, B=Bq, C=Cq, D=Dq, L=Lq, u_min=umin, u_max=umax, row_start=row_start,
        precision=precision, x_max=x_max,
        input_names=names(input_names, "y", m, "input_names"),
        output_names=names(output_names, "u", p, "output_names"),
        input_units=("m",) * m if input_units is None else names(input_units, "", m, "input_units"),
        output_units=(("V",) * p if output_units is None
                      else names(output_units, "", p, "output_units")),
        info=info, e_max=q(emax), fault_hold=int(hold))


def realization_report(real: DeltaRealization) -> dict:
    """JSON-friendly summary of a realization (margins, errors, anti-windup)."""
    info = real.info
    pm = info.get("pole_margins", {})
    aw = info.get("aw_poles_delta")
    return {
        "form": "delta operator, real Schur (upper quasi-triangular), power-of-two scaling",
        "precision": real.precision,
        "unit_roundoff": real.unit_roundoff,
        "ts_s": real.ts,
        "nstates": real.nstates,
        "ninputs": real.ninputs,
        "noutputs": real.noutputs,
        "n_integrators": int(pm.get("n_integrators", 0)),
        "pole_margin": float(info.get("pole_margin", np.inf)),
        "pole_margin_shift_form": float(info.get("pole_margin_shift_form", np.inf)),
        "realization_max_rel_freqresp_err": float(info.get("realization_max_rel_freqresp_err",
                                                           0.0)),
        "antiwindup": info.get("antiwindup"),
        "aw_hz": info.get("aw_hz"),
        "aw_slowest_pole_per_s": (float(np.max(np.real(aw))) if aw is not None and len(aw)
                                  else None),
        "u_min": [float(v) for v in real.u_min],
        "u_max": [float(v) for v in real.u_max],
        "x_max": real.x_max,
    }


class ReferenceStepper:
    """Python reference of the generated C step (same saturation/anti-windup/fault logic).

    Arithmetic is IEEE double on Python floats, in the same operation order as the generated
    C code for ``precision="double"`` (so the two agree to the last bit on x86-64, where C99
    does not contract to FMA). For ``precision="float32"`` it is the exact-arithmetic reference
    of the float32 code with the same stored coefficients and the inputs rounded to float32
    as the C API receives them, see :func:`roundoff_error_bound`.

    Step semantics (identical to ``NAME_step`` in ``templates/c/rcrid_ctrl_core.h``):

    1. ``e = r - y``; NaN/Inf: fault 1 (input); finite but ``|e| > e_max``: fault 8 (range).
    2. good inputs after a state fault or the safe state: bumpless re-initialization
       ``x = P (u_held - D e)``, compensation reset.
    3. ``v = C x + D e``; ``|v| > x_max`` (or NaN): fault 2; ``u_sat = clamp(v)``;
       ``saturated[i]`` = ``v_i`` outside the limits.
    4. ``d = Ts (A x + B e + L (u_sat - v)) + c``, ``s = x + d``, ``c = d - (s - x)``
       (compensated sum), ``x_new = s``; ``|x_new|`` or ``|c| > x_max`` (or NaN): fault 2.
    5. no fault: commit and output ``u_sat`` (remembered as held output); fault: state
       unchanged, output held, ``saturated`` all 0, the fault bits latched and counted; a
       state fault schedules a re-initialization; after more than ``fault_hold``
       consecutive faulty steps the held output becomes ``u_safe`` (and a re-initialization
       is scheduled).
    """

    def __init__(self, real: DeltaRealization):
        self.r = real
        n, m, p = real.nstates, real.ninputs, real.noutputs
        self._n, self._m, self._p = n, m, p
        self._A = [[float(real.A[i, j]) for j in range(int(real.row_start[i]), n)]
                   for i in range(n)]
        self._rs = [int(v) for v in real.row_start]
        self._B = real.B.tolist()
        self._C = real.C.tolist()
        self._D = real.D.tolist()
        self._L = real.L.tolist()
        self._P = np.asarray(real.P, float).reshape(n, p).tolist()
        self._umin = [float(v) for v in real.u_min]
        self._umax = [float(v) for v in real.u_max]
        self._usafe = [float(v) for v in real.u_safe]
        self._emax = [float(v) for v in real.e_max]
        self._hold = int(real.fault_hold)
        self._ts = float(real.ts)
        self._xmax = float(real.x_max)
        self.reset()

    def reset(self):
        self._x = [0.0] * self._n
        self._xc = [0.0] * self._n
        self._uh = list(self._usafe)
        self.fault_count = 0
        self.fault_latch = 0
        self.fault_run = 0
        self.sat_count = 0
        self._reinit = False

    @property
    def x(self) -> np.ndarray:
        """Current state (copy)."""
        return np.array(self._x)

    @x.setter
    def x(self, value):
        self._x = [float(v) for v in np.asarray(value, float).reshape(self._n)]
        self._xc = [0.0] * self._n

    @property
    def u_hold(self) -> np.ndarray:
        return np.array(self._uh)

    @property
    def safe(self) -> bool:
        """True while the output is the safe value (hold time exceeded)."""
        return self.fault_run > self._hold

    def _step(self, r, y):
        """Core step on Python float lists; returns (u list, sat list, fault)."""
        m, p, n = self._m, self._p, self._n
        xmax = self._xmax
        big = 1.7976931348623157e308
        e = [0.0] * m
        fault = 0
        for i in range(m):
            ei = r[i] - y[i]
            lim = self._emax[i]
            if -lim <= ei <= lim:
                e[i] = ei
            else:
                fault |= FAULT_RANGE if -big <= ei <= big else FAULT_INPUT
        if fault:
            return self._fault(fault)
        if self._reinit:
            w = [0.0] * p
            for i in range(p):
                acc = self._uh[i]
                for j in range(m):
                    acc -= self._D[i][j] * e[j]
                w[i] = acc
            for i in range(n):
                acc = 0.0
                for j in range(p):
                    acc += self._P[i][j] * w[j]
                self._x[i] = acc if -xmax <= acc <= xmax else 0.0
                self._xc[i] = 0.0
            self._reinit = False
        x = self._x
        us = [0.0] * p
        du = [0.0] * p
        sat = [False] * p
        for i in range(p):
            acc = 0.0
            Ci, Di = self._C[i], self._D[i]
            for j in range(n):
                acc += Ci[j] * x[j]
            for j in range(m):
                acc += Di[j] * e[j]
            if not (-xmax <= acc <= xmax):
                fault |= FAULT_STATE
                acc = 0.0
            ui = acc
            if acc < self._umin[i]:
                ui, sat[i] = self._umin[i], True
            elif acc > self._umax[i]:
                ui, sat[i] = self._umax[i], True
            us[i] = ui
            du[i] = ui - acc
        if fault:
            return self._fault(fault)
        ts = self._ts
        any_sat = any(sat)
        xn = [0.0] * n
        cn = [0.0] * n
        xc = self._xc
        for i in range(n):
            acc = 0.0
            Ai, rs = self._A[i], self._rs[i]
            for j in range(rs, n):
                acc += Ai[j - rs] * x[j]
            Bi, Li = self._B[i], self._L[i]
            for j in range(m):
                acc += Bi[j] * e[j]
            if any_sat:  # as in C: u - v is exactly 0 otherwise
                for j in range(p):
                    acc += Li[j] * du[j]
            d = ts * acc + xc[i]
            s = x[i] + d
            c = d - (s - x[i])
            if not (-xmax <= s <= xmax and -xmax <= c <= xmax):
                fault |= FAULT_STATE
            xn[i], cn[i] = s, c
        if fault:
            return self._fault(fault)
        self._x = xn
        self._xc = cn
        self._uh = us
        self.fault_run = 0
        if any_sat:
            self.sat_count += 1
        return us, sat, 0

    def _fault(self, code):
        self.fault_count += 1
        self.fault_latch |= code
        self.fault_run += 1
        if code & FAULT_STATE:
            self._reinit = True
        if self.fault_run > self._hold:
            self._uh = list(self._usafe)
            self._reinit = True
        return list(self._uh), [False] * self._p, code

    def _io(self, v):
        """Inputs as the C API sees them: float32 for a float32 core (+-Inf beyond its range)."""
        v = np.asarray(v, dtype=float)
        if self.r.precision == "float32":
            with np.errstate(over="ignore"):
                v = v.astype(np.float32).astype(float)
        return v

    def step(self, r, y):
        """One sample. ``r``, ``y``: (m,). Returns ``(u (p,), saturated (p,) bool, fault)``."""
        r = self._io(r).reshape(self._m).tolist()
        y = self._io(y).reshape(self._m).tolist()
        u, sat, f = self._step(r, y)
        return np.array(u), np.array(sat, dtype=bool), f

    def simulate(self, r, y):
        """Run ``N`` steps; ``r``, ``y``: (N, m).

        Returns ``u (N, p)``, ``sat (N, p)``, ``fault (N,)``."""
        r = self._io(r).reshape(-1, self._m).tolist()
        y = self._io(y).reshape(-1, self._m).tolist()
        out = [self._step(rk, yk) for rk, yk in zip(r, y, strict=True)]
        U = np.array([o[0] for o in out], dtype=float).reshape(-1, self._p)
        S = np.array([o[1] for o in out], dtype=bool).reshape(-1, self._p)
        F = np.array([o[2] for o in out], dtype=int)
        return U, S, F


def roundoff_error_bound(real: DeltaRealization, e, precision=None):
    """A-posteriori bound on ``|u_impl[k] - u_exact[k]|`` for the linear (unsaturated) regime.

    ``u_exact`` is the exact-arithmetic output of the stored realization for the error input
    ``e`` (N, m); ``u_impl`` is what the generated C code computes in ``precision`` (default:
    the realization's). First-order rounding analysis:

    * per-step local state error ``eta_k <= Ts gamma_{K+3} (|A||x_k| + |B||e_k|) + u |x_{k+1}|
      + Ts |B| u |e_k|`` (K = n + m + p terms per row; cast of ``e``, dot product, ``Ts``
      product, state addition);
    * propagation through ``Phi = I + Ts A``: ``|u_impl - u_exact|_k <= G_k max_{i<k} ||eta_i||
      + gamma_{n+m+1} (|C||x_k| + |D||e_k|) + u |D||e_k|`` with ``G_k = sum_{j<k} ||C Phi^j||_inf``.

    Returns
    -------
    bound : ndarray (N, p), u_exact : ndarray (N, p)
    """
    precision = real.precision if precision is None else precision
    u = PRECISIONS[precision][1]
    e = np.asarray(e, dtype=float)
    N = e.shape[0]
    n, m, p = real.nstates, real.ninputs, real.noutputs
    K = n + m + p
    g_state = _gamma(K + 3, u)
    g_out = _gamma(n + m + 1, u)
    A, B, C, D, ts = real.A, real.B, real.C, real.D, real.ts
    aA, aB, aC, aD = (np.abs(M) for M in (A, B, C, D))
    X = np.zeros((N + 1, n))
    for k in range(N):
        X[k + 1] = X[k] + ts * (A @ X[k] + B @ e[k])
    Uex = X[:N] @ C.T + e @ D.T
    ae = np.abs(e)
    eta = (ts * g_state * (np.abs(X[:N]) @ aA.T + ae @ aB.T) + u * np.abs(X[1:])
           + ts * u * ae @ aB.T)
    eta_inf = np.maximum.accumulate(np.max(eta, axis=1)) if n else np.zeros(N)
    Phi = np.eye(n) + ts * A
    G = np.zeros(N)
    W = C.copy()
    acc = 0.0
    for k in range(1, N):
        acc += np.max(np.sum(np.abs(W), axis=1))
        G[k] = acc
        W = W @ Phi
    prop = np.zeros(N)
    prop[1:] = G[1:] * eta_inf[:-1]
    local = g_out * (np.abs(X[:N]) @ aC.T + ae @ aD.T) + u * ae @ aD.T
    bound = 1.01 * (prop[:, None] + local)  # 1 % allowance for second-order terms
    return bound, Uex
