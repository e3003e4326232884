"""Discretization of continuous controllers, in delta-operator form.

A discrete controller is kept as ``x[k+1] = x[k] + Ts * (A_d x[k] + B_d e[k])``,
``u[k] = C_d x[k] + D_d e[k]``, with ``A_d`` and ``B_d`` computed directly (never as
``(Phi - I) / Ts``), so that a pole's distance to ``z = 1`` keeps full relative precision.
:func:`discretize` (Tustin or ZOH, formulas in its Notes), :func:`freqresp_error` and
:func:`closed_loop_check` (ZOH plant, ``delay_samples`` of delay) make and check it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import control
import numpy as np

from rcrid.errors import CodegenError, InputError
from rcrid.lti import ss_matrices as _ss_matrices
from rcrid.lti import zoh

__all__ = [
    "DiscreteController",
    "closed_loop_check",
    "crossover_frequency",
    "discretize",
    "discretization_report",
    "freqresp_continuous",
    "freqresp_delta",
    "freqresp_error",
]


@dataclass
class DiscreteController:
    """A discrete controller in delta-operator coordinates (not yet realized for C).

    Attributes
    ----------
    A, B, C, D : ndarray
        Delta-operator matrices, shapes (n, n), (n, m), (p, n), (p, m); ``m`` controller
        inputs (the errors ``e = r - y``), ``p`` controller outputs (actuator commands).
    ts : float
        Sample time in s.
    method : str
        ``"tustin"`` or ``"zoh"`` (or ``"given"`` for a discrete system passed in).
    prewarp_hz : float or None
        Tustin prewarping frequency in Hz (``None``: no prewarping).
    continuous : StateSpace or None
        The continuous controller it came from.
    info : dict
        Free-form provenance (e.g. how the prewarp frequency was chosen).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    ts: float
    method: str = "tustin"
    prewarp_hz: float | None = None
    continuous: control.StateSpace | None = None
    info: dict = field(default_factory=dict)

    @property
    def nstates(self) -> int:
        return self.A.shape[0]

    @property
    def ninputs(self) -> int:
        return self.B.shape[1] if self.B.ndim == 2 else self.D.shape[1]

    @property
    def noutputs(self) -> int:
        return self.D.shape[0]

    @property
    def fs(self) -> float:
        return 1.0 / self.ts

    def to_statespace(self) -> control.StateSpace:
        """Shift-form discrete StateSpace ``(I + Ts A, Ts B, C, D, dt=Ts)``."""
        n = self.nstates
        return control.ss(np.eye(n) + self.ts * self.A, self.ts * self.B, self.C, self.D,
                          dt=self.ts)

    def freqresp(self, f_hz) -> np.ndarray:
        """Exact frequency response on the unit circle, shape (N, p, m)."""
        return freqresp_delta(self.A, self.B, self.C, self.D, self.ts, f_hz)

    @classmethod
    def from_statespace(cls, dsys: control.StateSpace) -> DiscreteController:
        """Wrap a discrete shift-form StateSpace (``A_d = (A - I)/Ts`` loses some precision)."""
        if not isinstance(dsys, control.StateSpace):
            raise InputError("expected a discrete python-control StateSpace")
        dt = dsys.dt
        if dt is None or dt is True or dt == 0:
            raise InputError("the StateSpace is not discrete with a numeric sample time "
                             f"(dt={dt!r}); discretize it first (codegen.discretize.discretize)")
        A, B, C, D = _ss_matrices(dsys)
        ts = float(dt)
        n = A.shape[0]
        return cls((A - np.eye(n)) / ts, B / ts, C, D, ts, method="given")


def freqresp_continuous(A, B, C, D, f_hz) -> np.ndarray:
    """``C (j w I - A)^-1 B + D`` at ``f_hz`` (Hz), shape (N, p, m)."""
    f = np.atleast_1d(np.asarray(f_hz, dtype=float))
    s = 2j * np.pi * f
    return _resolvent(A, B, C, D, s)


def freqresp_delta(A, B, C, D, ts, f_hz) -> np.ndarray:
    """Delta-form response ``C (g I - A)^-1 B + D``, ``g = (exp(j w Ts) - 1)/Ts`` (via expm1)."""
    f = np.atleast_1d(np.asarray(f_hz, dtype=float))
    g = np.expm1(2j * np.pi * f * ts) / ts
    return _resolvent(A, B, C, D, g)


def _resolvent(A, B, C, D, s):
    n = A.shape[0]
    if n == 0:
        return np.broadcast_to(D.astype(complex), (s.size,) + D.shape).copy()
    M = s[:, None, None] * np.eye(n)[None] - A[None]
    X = np.linalg.solve(M, np.broadcast_to(B.astype(complex), (s.size,) + B.shape))
    return C[None] @ X + D[None]


def crossover_frequency(plant, controller, f_min_hz=1e-3, f_max_hz=None, n_grid=4000):
    """Lowest frequency (Hz) at which the loop gain ``|P C|`` falls through 1.

    For MIMO loops the largest singular value of ``P(jw) C(jw)`` is used.

    Parameters
    ----------
    plant, controller : StateSpace or TransferFunction (continuous)
        ``plant``: nu -> ny; ``controller``: ny -> nu (error in, actuation out).
    f_min_hz, f_max_hz : float
        Search interval in Hz (default upper end: 1e5 Hz).
    """
    Ap, Bp, Cp, Dp = _ss_matrices(plant, "plant")
    Ac, Bc, Cc, Dc = _ss_matrices(controller, "controller")
    if Dp.shape[1] != Dc.shape[0] or Dp.shape[0] != Dc.shape[1]:
        raise InputError(f"plant is {Dp.shape[0]}x{Dp.shape[1]} but controller is "
                         f"{Dc.shape[0]}x{Dc.shape[1]}; need plant ny x nu, controller nu x ny")
    f_max_hz = 1e5 if f_max_hz is None else f_max_hz

    def gain(f):
        L = freqresp_continuous(Ap, Bp, Cp, Dp, f) @ freqresp_continuous(Ac, Bc, Cc, Dc, f)
        return np.linalg.svd(L, compute_uv=False)[:, 0]

    f = np.logspace(np.log10(f_min_hz), np.log10(f_max_hz), n_grid)
    lg = np.log(gain(f))
    idx = np.nonzero((lg[:-1] >= 0) & (lg[1:] < 0))[0]
    if idx.size == 0:
        raise InputError(f"the loop gain does not cross 1 between {f_min_hz} and {f_max_hz} Hz")
    i = idx[0]
    lo, hi = np.log(f[i]), np.log(f[i + 1])
    for _ in range(60):  # bisection on log f
        mid = 0.5 * (lo + hi)
        if np.log(gain(np.exp(mid)))[0] >= 0:
            lo = mid
        else:
            hi = mid
    return float(np.exp(0.5 * (lo + hi)))


def discretize(controller, fs, method="tustin", prewarp_hz=None, plant=None):
    """Discretize a continuous controller into delta-operator form.

    Parameters
    ----------
    controller : StateSpace or TransferFunction
        Continuous controller, m inputs (errors ``e = r - y``) -> p outputs (actuators).
    fs : float
        Sample rate in Hz (10 kHz in the studies).
    method : {"tustin", "zoh"}
        Tustin (bilinear, optionally prewarped) or zero-order hold.
    prewarp_hz : float or None
        Tustin prewarping frequency in Hz. If ``None`` and ``plant`` is given, the loop
        crossover frequency (:func:`crossover_frequency`) is used; with neither, plain Tustin.
    plant : StateSpace, optional
        Continuous plant (p inputs -> m outputs), only used to find the crossover.

    Returns
    -------
    DiscreteController

    Notes
    -----
    The delta-operator matrices are ``A_d = (Phi - I) / Ts`` and ``B_d = Gamma / Ts``; computed
    directly, the distance of a pole to ``z = 1`` keeps full relative precision even for the
    0.45 Hz controllers at 10 kHz, where ``Phi`` is ``I`` up to ~1e-5.

    * Tustin (default), prewarped at a frequency ``w0``:
      ``s = (w0 / tan(w0 Ts / 2)) (z-1)/(z+1)``. With ``T' = 2 tan(w0 Ts/2) / w0`` and
      ``M = I - A T'/2``: ``A_d = M^-1 A T'/Ts``, ``B_d = M^-1 B T'/Ts``, ``C_d = C M^-1``,
      ``D_d = D + C M^-1 B T'/2``.
    * Zero-order hold: with ``Psi = (1/Ts) int_0^Ts exp(A s) ds`` (from one matrix exponential
      of ``[[A, I], [0, 0]] Ts``), ``A_d = A Psi``, ``B_d = Psi B``, ``C_d = C``, ``D_d = D``.
    """
    A, B, C, D = _ss_matrices(controller)
    if getattr(controller, "dt", 0) not in (0, None):
        raise InputError(f"controller is already discrete (dt={controller.dt}); "
                         "use DiscreteController.from_statespace")
    fs = float(fs)
    if not np.isfinite(fs) or fs <= 0:
        raise InputError(f"sample rate fs must be positive and finite, got {fs}")
    ts = 1.0 / fs
    n = A.shape[0]
    info: dict = {}
    method = method.lower()
    if method == "tustin":
        if prewarp_hz is None and plant is not None:
            prewarp_hz = crossover_frequency(plant, controller)
            info["prewarp_source"] = "loop crossover with the given plant"
        elif prewarp_hz is not None:
            info["prewarp_source"] = "given"
        else:
            info["prewarp_source"] = "none (plain Tustin: no plant and no prewarp frequency)"
        if prewarp_hz is not None:
            prewarp_hz = float(prewarp_hz)
            if not (0 < prewarp_hz < 0.5 * fs):
                raise InputError(f"prewarp frequency {prewarp_hz} Hz must lie in (0, fs/2="
                                 f"{0.5 * fs} Hz)")
            w0 = 2 * np.pi * prewarp_hz
            tp = 2.0 * np.tan(w0 * ts / 2.0) / w0
        else:
            tp = ts
        M = np.eye(n) - A * (tp / 2.0)
        if n:
            cond = np.linalg.cond(M)
            if not np.isfinite(cond) or cond > 1e12:
                raise CodegenError(
                    f"Tustin is singular: a controller pole sits at s = 2/T' = {2 / tp:.4g} "
                    f"rad/s (cond(I - A T'/2) = {cond:.3g}); use method='zoh' or change fs")
            Minv_A = np.linalg.solve(M, A)
            Minv_B = np.linalg.solve(M, B)
            Ad = Minv_A * (tp / ts)
            Bd = Minv_B * (tp / ts)
            Cd = np.linalg.solve(M.T, C.T).T
            Dd = D + C @ Minv_B * (tp / 2.0)
        else:
            Ad, Bd, Cd, Dd = A, B, C, D
        info["tustin_T_prime"] = tp
    elif method == "zoh":
        if prewarp_hz is not None:
            raise InputError("prewarp_hz applies to method='tustin' only")
        Ad, Bd = zoh(A, B, ts, delta=True)
        Cd, Dd = C.copy(), D.copy()
    else:
        raise InputError(f"unknown discretization method {method!r}; use 'tustin' or 'zoh'")
    cont = controller if isinstance(controller, control.StateSpace) else control.ss(controller)
    return DiscreteController(Ad, Bd, Cd, Dd, ts, method, prewarp_hz, cont, info)


def freqresp_error(dctrl: DiscreteController, f_max_hz=None, f_min_hz=None, n=400):
    """Relative frequency-response error of the discrete controller vs the continuous one.

    ``err(f) = ||Hd(e^{jwTs}) - Hc(jw)||_2 / ||Hc(jw)||_2`` on a log grid up to fs/4.

    Returns
    -------
    dict with ``f_hz`` (N,), ``rel_err`` (N,), ``max_rel_err``, ``f_at_max_hz``, ``f_max_hz``,
    and ``rel_err_at_prewarp`` (Tustin with prewarping: should be ~0).
    """
    if dctrl.continuous is None:
        raise InputError("the discrete controller has no continuous original to compare with")
    A, B, C, D = _ss_matrices(dctrl.continuous)
    f_max_hz = dctrl.fs / 4 if f_max_hz is None else float(f_max_hz)
    if f_min_hz is None:
        f_min_hz = min(1e-3, f_max_hz * 1e-6)
    f = np.logspace(np.log10(f_min_hz), np.log10(f_max_hz), n)
    Hc = freqresp_continuous(A, B, C, D, f)
    Hd = dctrl.freqresp(f)
    num = np.linalg.norm(Hd - Hc, ord=2, axis=(1, 2))
    den = np.linalg.norm(Hc, ord=2, axis=(1, 2))
    rel = num / np.maximum(den, np.finfo(float).tiny)
    i = int(np.argmax(rel))
    out = {"f_hz": f, "rel_err": rel, "max_rel_err": float(rel[i]), "f_at_max_hz": float(f[i]),
           "f_max_hz": f_max_hz}
    if dctrl.prewarp_hz is not None:
        fp = np.array([dctrl.prewarp_hz])
        e = np.linalg.norm(dctrl.freqresp(fp) - freqresp_continuous(A, B, C, D, fp), 2, (1, 2))
        out["rel_err_at_prewarp"] = float(e[0] / np.linalg.norm(
            freqresp_continuous(A, B, C, D, fp), 2, (1, 2))[0])
    return out


def closed_loop_check(plant, dctrl, delay_samples=1):
    """Closed-loop stability of the discrete controller with the ZOH plant and a delay.

    Loop: ``e = -y``, ``u = K e``, ``u_applied[k] = u[k - delay]``, ``y = P_zoh u_applied``.
    The closed loop is assembled in delta form (``x[k+1] = x[k] + Ts A_cl x[k]``) so slow
    poles near ``z = 1`` are resolved exactly; ``z = 1 + Ts mu``.

    Returns
    -------
    dict: ``stable`` (bool), ``max_abs_pole`` (max |z|), ``decay_margin``
    (``min_i -(2 Re mu + Ts |mu|^2)/2`` in 1/s; positive iff stable), ``poles_z`` (complex).
    """
    Ap, Bp, Cp, Dp = _ss_matrices(plant, "plant")
    if plant.dt not in (0, None):
        raise InputError("closed_loop_check needs the continuous plant (it applies ZOH itself)")
    Ac, Bc, Cc, Dc = dctrl.A, dctrl.B, dctrl.C, dctrl.D
    ny, nu = Dp.shape
    if dctrl.ninputs != ny or dctrl.noutputs != nu:
        raise InputError(f"plant is {ny}x{nu} but controller is "
                         f"{dctrl.noutputs}x{dctrl.ninputs}; need controller nu x ny")
    ts = dctrl.ts
    Apd, Bpd = zoh(Ap, Bp, ts, delta=True)
    d = int(delay_samples)
    if d < 0:
        raise InputError("delay_samples must be >= 0")
    np_, nc = Ap.shape[0], Ac.shape[0]
    nd = d * nu
    N = np_ + nc + nd
    Acl = np.zeros((N, N))
    ip, ic = slice(0, np_), slice(np_, np_ + nc)
    # delay chain q[0..d-1] (each nu): q0 <- u, q_j <- q_{j-1}; applied input = q_{d-1}
    if d == 0:
        # u = Cc xc - Dc (Cp xp + Dp u) -> (I + Dc Dp) u = Cc xc - Dc Cp xp
        Mi = np.linalg.inv(np.eye(nu) + Dc @ Dp)
        Ku_p, Ku_c = -Mi @ Dc @ Cp, Mi @ Cc
        y_p, y_c = Cp + Dp @ Ku_p, Dp @ Ku_c
        Acl[ip, ip] = Apd + Bpd @ Ku_p
        Acl[ip, ic] = Bpd @ Ku_c
        Acl[ic, ip] = -Bc @ y_p
        Acl[ic, ic] = Ac - Bc @ y_c
    else:
        qlast = slice(np_ + nc + (d - 1) * nu, N)
        Acl[ip, ip] = Apd
        Acl[ip, qlast] = Bpd
        # y = Cp xp + Dp q_last ; e = -y
        Acl[ic, ip] = -Bc @ Cp
        Acl[ic, ic] = Ac
        Acl[ic, qlast] += -Bc @ Dp
        # q0[k+1] = u[k] = Cc xc - Dc y  -> delta row (u - q0)/Ts
        q0 = slice(np_ + nc, np_ + nc + nu)
        Acl[q0, ip] = -Dc @ Cp / ts
        Acl[q0, ic] = Cc / ts
        Acl[q0, qlast] += -Dc @ Dp / ts
        Acl[q0, q0] += -np.eye(nu) / ts
        for j in range(1, d):
            qj = slice(np_ + nc + j * nu, np_ + nc + (j + 1) * nu)
            qp = slice(np_ + nc + (j - 1) * nu, np_ + nc + j * nu)
            Acl[qj, qp] += np.eye(nu) / ts
            Acl[qj, qj] += -np.eye(nu) / ts
    mu = np.linalg.eigvals(Acl) if N else np.zeros(0, complex)
    decay = -(2 * mu.real + ts * np.abs(mu) ** 2) / 2  # |1+Ts mu|^2 = 1 - 2 Ts decay
    z = 1 + ts * mu
    return {"stable": bool(np.all(decay > 0)), "max_abs_pole": float(np.max(np.abs(z), initial=0)),
            "decay_margin": float(np.min(decay, initial=np.inf)), "poles_z": z,
            "delay_samples": d}


def _delay_line(n: int, d: int, ts: float) -> control.StateSpace:
    """``z^-d I_n`` as a shift-form StateSpace (a chain of ``d`` registers)."""
    if d == 0:
        return control.ss(np.zeros((0, 0)), np.zeros((0, n)), np.zeros((n, 0)), np.eye(n), ts)
    N = d * n
    A = np.zeros((N, N))
    A[n:, :-n] = np.eye(N - n)
    B = np.zeros((N, n))
    B[:n] = np.eye(n)
    C = np.zeros((n, N))
    C[:, -n:] = np.eye(n)
    return control.ss(A, B, C, np.zeros((n, n)), ts)


def deployed_sensitivities(plant, dctrl: DiscreteController, delay_samples=1):
    """Output and input sensitivity of the deployed loop, as shift-form StateSpaces.

    The loop of :func:`closed_loop_check`: the plant sampled with a zero-order hold, the
    discrete controller, ``delay_samples`` samples from the controller output to the DAC.
    ``S_o = (I + P_zoh z^-d C_d)^-1`` (ny x ny) and ``S_i = (I + z^-d C_d P_zoh)^-1``
    (nu x nu).
    """
    Ap, Bp, Cp, Dp = _ss_matrices(plant, "plant")
    if plant.dt not in (0, None):
        raise InputError("deployed_sensitivities needs the continuous plant (it applies ZOH)")
    ts = dctrl.ts
    Apd, Bpd = zoh(Ap, Bp, ts)
    ny, nu = Dp.shape
    Pd = control.ss(Apd, Bpd, Cp, Dp, ts)
    Cd = dctrl.to_statespace()
    Dl = _delay_line(nu, int(delay_samples), ts)
    Lo = control.series(Cd, Dl, Pd)
    Li = control.series(Pd, Cd, Dl)
    So = control.feedback(control.ss(np.zeros((0, 0)), np.zeros((0, ny)), np.zeros((ny, 0)),
                                     np.eye(ny), ts), Lo)
    Si = control.feedback(control.ss(np.zeros((0, 0)), np.zeros((0, nu)), np.zeros((nu, 0)),
                                     np.eye(nu), ts), Li)
    return So, Si


def deployed_modulus_margin(plant, dctrl: DiscreteController, delay_samples=1,
                            n_grid: int = 2000) -> dict:
    """``1 / ||S||_inf`` of the deployed loop (:func:`deployed_sensitivities`).

    The norm is the exact H-infinity norm on the unit circle (SLICOT AB13DD, the larger of
    output and input sensitivity for MIMO), never below the largest singular value sampled
    on a grid of ``n_grid`` frequencies up to Nyquist (the grid value is taken when it is
    larger). An unstable deployed loop has margin 0.

    Returns
    -------
    dict
        ``margin``, ``f_peak_hz`` (``nan`` when unstable), ``norm`` and ``grid_norm``.
    """
    from rcrid.closedloop import hinf_norm
    from rcrid.frf import freqresp

    So, Si = deployed_sensitivities(plant, dctrl, delay_samples)
    ny, nu = So.noutputs, Si.noutputs
    best, f_best = -1.0, float("nan")
    for S in ((So,) if ny == nu == 1 else (So, Si)):
        g, f = hinf_norm(S)
        if g > best:
            best, f_best = float(g), float(f)
    if not np.isfinite(best):
        return {"margin": 0.0, "f_peak_hz": float("nan"), "norm": float("inf"),
                "grid_norm": float("inf")}
    nyq = 0.5 / dctrl.ts
    f = np.geomspace(nyq * 1e-6, nyq * (1 - 1e-9), n_grid)
    grid = 0.0
    for S in ((So,) if ny == nu == 1 else (So, Si)):
        H = freqresp(S, f)
        sv = np.linalg.norm(H, ord=2, axis=(1, 2))
        k = int(np.argmax(sv))
        if sv[k] > grid:
            grid = float(sv[k])
            f_grid = float(f[k])
    norm = best
    if grid > best:
        norm, f_best = grid, f_grid
    return {"margin": 1.0 / norm, "f_peak_hz": f_best, "norm": norm, "grid_norm": grid}


def discretization_report(dctrl: DiscreteController, plant=None, delay_samples=1):
    """Frequency-response error up to fs/4 and (with a plant) the delayed closed-loop check."""
    rep: dict = {"method": dctrl.method, "fs_hz": dctrl.fs, "prewarp_hz": dctrl.prewarp_hz,
                 "nstates": dctrl.nstates}
    if dctrl.continuous is not None:
        fe = freqresp_error(dctrl)
        rep["freqresp_max_rel_err"] = fe["max_rel_err"]
        rep["freqresp_f_at_max_hz"] = fe["f_at_max_hz"]
        rep["freqresp_f_max_hz"] = fe["f_max_hz"]
        if "rel_err_at_prewarp" in fe:
            rep["freqresp_rel_err_at_prewarp"] = fe["rel_err_at_prewarp"]
    if plant is not None:
        cl = closed_loop_check(plant, dctrl, delay_samples)
        rep.update({"closed_loop_stable": cl["stable"], "closed_loop_max_abs_pole":
                    cl["max_abs_pole"], "closed_loop_decay_margin_per_s": cl["decay_margin"],
                    "closed_loop_delay_samples": delay_samples})
        mm = deployed_modulus_margin(plant, dctrl, delay_samples) if cl["stable"] else \
            {"margin": 0.0, "f_peak_hz": float("nan")}
        rep["modulus_margin"] = mm["margin"]
        rep["modulus_margin_f_hz"] = mm["f_peak_hz"]
        if dctrl.continuous is not None:
            from rcrid.closedloop import check_closed_loop_stable, modulus_margin
            from rcrid.errors import StabilityError

            try:
                check_closed_loop_stable(plant, dctrl.continuous)
                rep["modulus_margin_continuous"] = modulus_margin(plant, dctrl.continuous)[0]
            except StabilityError:
                rep["modulus_margin_continuous"] = 0.0
    return rep
