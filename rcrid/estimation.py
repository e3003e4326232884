"""Closed-loop FRF estimation from periodic time data (four-block T(Po, C_exp), then Po).

:func:`estimate_four_block` estimates ``T`` per excited line from multisine periods
(:mod:`rcrid.multisine`), with its variance, and the plant ``Po`` from the r1 columns; the
estimator's formulas are in its Notes.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from rcrid.errors import FRFError, InputError
from rcrid.frf import FRF

__all__ = ["FourBlockEstimate", "estimate_four_block", "period_spectra"]

log = logging.getLogger(__name__)


def period_spectra(x: np.ndarray, n_period: int, bins: np.ndarray, n_transient: int):
    """DFT of every full period after the transient, at ``bins``.

    Parameters
    ----------
    x : ndarray, shape (n_exp, n_samples, n_sig)
    n_period : int
    bins : ndarray of int (K,)
    n_transient : int
        Number of leading periods discarded.

    Returns
    -------
    X : ndarray, complex, shape (n_exp, P, K, n_sig)
    """
    x = np.asarray(x, float)
    if x.ndim != 3:
        raise InputError(f"time data must have shape (n_exp, n_samples, n_signals), got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise InputError("time data contain non-finite samples")
    n_exp, n_s, n_sig = x.shape
    P_total = n_s // n_period
    P = P_total - int(n_transient)
    if n_transient < 0:
        raise InputError(f"n_transient must be >= 0, got {n_transient}")
    if P < 2:
        raise InputError(
            f"{P_total} full period(s) of {n_period} samples, {n_transient} discarded as "
            "transient: at least 2 periods must remain to estimate the noise variance"
        )
    seg = x[:, n_transient * n_period:(n_transient + P) * n_period, :]
    seg = seg.reshape(n_exp, P, n_period, n_sig)
    X = np.fft.rfft(seg, axis=2)[:, :, bins, :]
    return X


@dataclass
class FourBlockEstimate:
    """Result of :func:`estimate_four_block`.

    Attributes
    ----------
    T : FRF
        Four-block estimate (lines, ny+nu, n_r) with ``noise_var``; columns are the excited
        channels (``[r2; r1]`` or ``r1`` only).
    Po : FRF
        Plant estimate (lines, ny, nu) with ``noise_var``.
    n_periods : int
        Periods averaged.
    transient_fraction : float
        Transient check: the fraction of (line, entry) pairs of T where the means of the
        first and the second half of the kept periods differ beyond the 0.999 quantile
        of their noise distribution, the noise taken from the second half (about 0.001
        for a decayed transient; a warning is logged above 5 %: discard more periods).
    """

    T: FRF
    Po: FRF
    n_periods: int
    ny: int
    nu: int
    transient_fraction: float = 0.0


def _transient_fraction(Tp: np.ndarray, alpha: float = 1e-3) -> float:
    """Fraction of the entries of the per-period estimates ``Tp`` (P, ...) whose mean over
    the first half of the periods differs from the mean over the second half.

    The later half is the steady-state reference (a transient also inflates the spread of
    the early periods, so their own variance would hide it). For complex Gaussian noise,
    ``|d|^2 / (2 v_b)`` (``d`` the difference of the half means, ``v_b`` the variance of
    the second half's mean estimated from its ``h`` periods) follows an F(2, 2(h - 1))
    distribution, so an entry counts when that ratio exceeds its ``1 - alpha`` quantile:
    pure noise is flagged at the rate ``alpha`` whatever the number of periods. (A fixed
    4-sigma threshold flags 1/17, about 6 %, of pure noise lines with four periods, where
    v_b rests on two periods only.) Needs at least 4 periods; returns 0 otherwise.
    """
    from scipy.stats import f as f_dist

    P = Tp.shape[0]
    if P < 4:
        return 0.0
    h = P // 2
    a, b = Tp[:h], Tp[P - h:]
    vb = np.sum(np.abs(b - b.mean(0)) ** 2, axis=0) / (h - 1) / h
    d2 = np.abs(a.mean(0) - b.mean(0)) ** 2
    return float(np.mean(d2 > 2 * vb * f_dist.isf(alpha, 2, 2 * (h - 1))))


def estimate_four_block(r, z, fs_hz: float, n_period: int, bins, ny: int, nu: int, *,
                        n_transient: int = 1, channels: str = "r2r1",
                        input_units=None, output_units=None) -> FourBlockEstimate:
    """Estimate T(Po, C) and Po from periodic closed-loop data.

    Parameters
    ----------
    r : ndarray, shape (n_exp, n_samples, n_r)
        Applied excitations: ``[r2 (ny), r1 (nu)]`` for ``channels="r2r1"`` (n_r = ny+nu),
        ``r1`` (n_r = nu) for ``channels="r1"``.
    z : ndarray, shape (n_exp, n_samples, ny + nu)
        Recorded ``[y, u]``.
    fs_hz : float
        Sample rate.
    n_period : int
        Samples per period.
    bins : array_like of int
        Excited DFT bins (e.g. :attr:`rcrid.multisine.Multisine.bins`).
    ny, nu : int
        Numbers of plant outputs and inputs.
    n_transient : int
        Leading periods discarded (transient removal).
    channels : {"r2r1", "r1"}

    Returns
    -------
    FourBlockEstimate

    Notes
    -----
    Set-up (thesis Fig. 2.1): ``u = r1 + C (r2 - y)``, ``y = Po u + v`` with measurement noise
    ``v``. The excitations ``r = [r2; r1]`` (``ny + nu`` channels) are periodic multisines
    (:mod:`rcrid.multisine`), one experiment per channel or orthogonal; the recorded signals
    are ``z = [y; u]``. Per excited line ``k`` and period ``p``::

        Z_pk = T_k R_pk + N_pk   (Z: (ny+nu) x n_exp, R: (ny+nu) x n_exp)

    so ``T_pk = Z_pk R_pk^-1`` (``n_exp >= ny + nu``; least squares if more). The estimate is
    the mean over the periods kept after transient removal, and its per-line noise variance
    is the sample variance over the periods divided by their number (variance of the mean,
    ``E|T_hat - T|^2``). The plant follows from the r1 columns::

        Po = T_{y r1} T_{u r1}^-1 = (Po Si)(Si)^-1,

    with its variance from first-order propagation of the per-period deviations
    ``(dT_{y r1} - Po dT_{u r1}) T_{u r1}^-1``. If only ``r1`` is excited (``channels="r1"``)
    the same formulas give ``[Po Si; Si]`` and ``Po``.
    """
    if channels not in ("r2r1", "r1"):
        raise InputError(f"channels must be 'r2r1' or 'r1', got {channels!r}")
    r = np.asarray(r, float)
    z = np.asarray(z, float)
    if r.ndim != 3 or z.ndim != 3:
        raise InputError("r and z must have shape (n_exp, n_samples, n_signals)")
    n_r = ny + nu if channels == "r2r1" else nu
    if r.shape[2] != n_r:
        raise InputError(f"r must have {n_r} channels for channels={channels!r}, got {r.shape[2]}")
    if z.shape[2] != ny + nu:
        raise InputError(f"z must have ny + nu = {ny + nu} signals [y, u], got {z.shape[2]}")
    if r.shape[:2] != z.shape[:2]:
        raise InputError(f"r and z differ in experiments/samples: {r.shape[:2]} vs {z.shape[:2]}")
    if r.shape[0] < n_r:
        raise InputError(f"{r.shape[0]} experiment(s) cannot separate {n_r} excitation channels")
    bins = np.asarray(bins, int)
    if bins.ndim != 1 or bins.size == 0 or np.any(bins <= 0) or np.any(bins >= n_period // 2):
        raise InputError("bins must be DFT bins 0 < k < n_period/2")
    R = period_spectra(r, n_period, bins, n_transient)  # (E, P, K, n_r)
    Z = period_spectra(z, n_period, bins, n_transient)  # (E, P, K, nz)
    P = R.shape[1]
    # per period and line: matrices with experiments as columns
    Rm = np.transpose(R, (1, 2, 3, 0))  # (P, K, n_r, E)
    Zm = np.transpose(Z, (1, 2, 3, 0))  # (P, K, nz, E)
    sv = np.linalg.svd(Rm, compute_uv=False)
    if np.any(sv[..., -1] <= 1e-12 * sv[..., 0]):
        k = int(np.argwhere(sv[..., -1] <= 1e-12 * sv[..., 0])[0][1])
        raise FRFError(
            f"the excitation does not reach every channel at line {k} (bin {bins[k]}): "
            "the experiments are not independent there"
        )
    # T_pk = Z_pk R_pk^+  (least squares over experiments)
    Tp = Zm @ np.linalg.pinv(Rm)  # (P, K, nz, n_r)
    T = Tp.mean(axis=0)
    varT = np.sum(np.abs(Tp - T) ** 2, axis=0) / (P - 1) / P
    frac = _transient_fraction(Tp)
    if frac > 0.05:
        log.warning("transient not decayed: %.0f %% of the lines differ between the first "
                    "and the second half of the periods; discard more periods", 100 * frac)
    # plant from the r1 columns
    c1 = slice(ny, ny + nu) if channels == "r2r1" else slice(0, nu)
    Ty1 = T[:, :ny, c1]
    Tu1 = T[:, ny:, c1]
    try:
        Tu1_inv = np.linalg.inv(Tu1)
    except np.linalg.LinAlgError:
        raise FRFError("T_{u r1} = Si is singular at some line: Po cannot be formed") from None
    Po = Ty1 @ Tu1_inv
    dev = (Tp[:, :, :ny, c1] - Po[None] @ Tp[:, :, ny:, c1]) @ Tu1_inv[None]
    varPo = np.sum(np.abs(dev - dev.mean(axis=0)) ** 2, axis=0) / (P - 1) / P
    f = bins * fs_hz / n_period
    in_u = tuple(input_units) if input_units is not None else ("",) * nu
    out_u = tuple(output_units) if output_units is not None else ("",) * ny
    r_units = (out_u + in_u) if channels == "r2r1" else in_u
    r_names = tuple([f"r2_{i + 1}" for i in range(ny)] * (channels == "r2r1")) + tuple(
        f"r1_{j + 1}" for j in range(nu))
    Tfrf = FRF(f, T, input_units=r_units, output_units=out_u + in_u, noise_var=varT,
               input_names=r_names,
               output_names=tuple(f"y{i + 1}" for i in range(ny)) + tuple(
                   f"u{j + 1}" for j in range(nu)))
    Pfrf = FRF(f, Po, input_units=in_u, output_units=out_u, noise_var=varPo)
    return FourBlockEstimate(T=Tfrf, Po=Pfrf, n_periods=P, ny=ny, nu=nu,
                             transient_fraction=frac)
