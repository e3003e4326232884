"""Periodic multisine excitation design for FRF measurements.

A multisine with period ``N`` samples at sample rate ``fs`` excites the DFT bins ``k``
(frequencies ``k fs / N``) exactly, so that after transient removal every period is
identical (no leakage) and the period spectra can be averaged. :func:`log_lines` picks the
bins, :func:`design_multisine` the phases and the MIMO experiments (see its Notes).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rcrid.errors import InputError

__all__ = ["Multisine", "design_multisine", "crest_factor", "log_lines"]


def crest_factor(x) -> float:
    """Crest factor ``max|x| / rms(x)`` of a signal (1-D)."""
    x = np.asarray(x, float)
    rms = np.sqrt(np.mean(x**2))
    if rms == 0:
        raise InputError("crest factor of an all-zero signal is undefined")
    return float(np.max(np.abs(x)) / rms)


def log_lines(fs_hz: float, n_period: int, f_min_hz: float, f_max_hz: float,
              n_lines: int) -> np.ndarray:
    """Log-spaced DFT bins (integers) in [f_min, f_max] for a period of ``n_period`` samples.

    Parameters
    ----------
    fs_hz : float
        Sample rate in Hz.
    n_period : int
        Samples per period (>= 4); the bin spacing is ``fs_hz / n_period`` Hz.
    f_min_hz, f_max_hz : float
        Band in Hz, ``0 < f_min_hz < f_max_hz < fs_hz / 2``.
    n_lines : int
        Number of log-spaced target frequencies.

    Returns
    -------
    ndarray, int, shape (n,)
        Unique bins ``k`` (frequency ``k fs_hz / n_period``) in increasing order,
        ``n <= n_lines`` (fewer at the low end, where the bins are sparse).

    Raises
    ------
    InputError
        A bad rate, period or band, or no bin in the band.
    """
    if not (np.isfinite(fs_hz) and fs_hz > 0):
        raise InputError(f"sample rate must be positive, got {fs_hz}")
    if int(n_period) != n_period or n_period < 4:
        raise InputError(f"period must be an integer >= 4 samples, got {n_period}")
    df = fs_hz / n_period
    if not (0 < f_min_hz < f_max_hz):
        raise InputError(f"need 0 < f_min < f_max, got {f_min_hz}, {f_max_hz}")
    if f_max_hz >= fs_hz / 2:
        raise InputError(f"f_max = {f_max_hz} Hz must lie below the Nyquist frequency {fs_hz / 2}")
    k_lo = int(np.ceil(f_min_hz / df - 1e-9))
    k_hi = int(np.floor(f_max_hz / df + 1e-9))
    k_lo = max(k_lo, 1)
    if k_hi < k_lo:
        raise InputError(
            f"no DFT bin in [{f_min_hz}, {f_max_hz}] Hz with resolution {df:.6g} Hz; "
            "lengthen the period"
        )
    if int(n_lines) != n_lines or n_lines < 1:
        raise InputError(f"n_lines must be a positive integer, got {n_lines}")
    k = np.unique(np.round(np.geomspace(k_lo, k_hi, int(n_lines))).astype(int))
    return k


@dataclass
class Multisine:
    """A designed (MIMO) multisine.

    Attributes
    ----------
    fs_hz : float
        Sample rate.
    n_period : int
        Samples per period.
    bins : ndarray of int, shape (K,)
        Excited DFT bins; frequencies ``f_hz = bins fs / N``.
    amplitude : ndarray, shape (K,)
        Amplitude per line (before scaling to ``rms``).
    phases : ndarray, shape (n_exp, n_channels, K)
        Phase of every line, channel and experiment (rad); NaN where not excited.
    signals : ndarray, shape (n_exp, n_period, n_channels)
        One period of every experiment.
    crest : ndarray, shape (n_exp, n_channels)
        Crest factors (NaN for unexcited channels).
    mode : str
        ``"per_input"`` or ``"orthogonal"``.
    """

    fs_hz: float
    n_period: int
    bins: np.ndarray
    amplitude: np.ndarray
    phases: np.ndarray
    signals: np.ndarray
    crest: np.ndarray
    mode: str
    rms: float

    @property
    def f_hz(self) -> np.ndarray:
        return self.bins * self.fs_hz / self.n_period

    @property
    def n_exp(self) -> int:
        return self.signals.shape[0]

    @property
    def n_channels(self) -> int:
        return self.signals.shape[2]

    def periods(self, n_periods: int) -> np.ndarray:
        """``n_periods`` repetitions: shape (n_exp, n_periods * n_period, n_channels)."""
        if int(n_periods) != n_periods or n_periods < 1:
            raise InputError(f"n_periods must be a positive integer, got {n_periods}")
        return np.tile(self.signals, (1, int(n_periods), 1))

    def spectrum(self) -> np.ndarray:
        """DFT of one period at the excited bins: (n_exp, n_channels, K) complex."""
        X = np.fft.rfft(self.signals, axis=1)  # (n_exp, N/2+1, ch)
        return np.transpose(X[:, self.bins, :], (0, 2, 1))


def design_multisine(fs_hz: float, n_period: int, f_min_hz: float, f_max_hz: float, *,
                     n_lines: int = 50, phases: str = "schroeder", rms: float = 1.0,
                     n_channels: int = 1, mode: str = "per_input",
                     amplitude=None, seed: int | None = 0,
                     crest_iterations: int = 0) -> Multisine:
    """Design a periodic multisine.

    Parameters
    ----------
    fs_hz : float
        Sample rate in Hz.
    n_period : int
        Period in samples (frequency resolution ``fs / n_period``).
    f_min_hz, f_max_hz : float
        Band of the excited lines.
    n_lines : int
        Number of log-spaced lines requested (unique DFT bins are kept).
    phases : {"schroeder", "random"}
    rms : float
        RMS of every excited channel signal (units of the excitation).
    n_channels : int
        Number of excitation channels (MIMO: one experiment per channel).
    mode : {"per_input", "orthogonal"}
    amplitude : callable or array_like, optional
        Relative amplitude per line, ``amplitude(f_hz)`` or shape (K,); default flat.
    seed : int, optional
        Seed of the random phases.
    crest_iterations : int
        If > 0, lower the crest factor by iterative clipping (clip the time signal at a
        level just below its peak, restore the line amplitudes and keep the new phases;
        van der Ouderaa, Schoukens and Renneboog 1988), keeping the best iterate.

    Returns
    -------
    Multisine

    Notes
    -----
    * Excited lines: log-spaced DFT bins between ``f_min`` and ``f_max`` (duplicates after
      rounding to bins removed), so that every decade gets about the same number of lines.
    * Phases: random (uniform, seeded) or Schroeder,
      ``phi_k = -2 pi sum_{l<k} (b_k - b_l) p_l`` (bins ``b``, relative powers ``p``;
      ``-pi k (k-1) / K`` for consecutive flat lines), which keeps the crest factor low.
    * The crest factor ``max|x| / rms(x)`` of every signal is reported.
    * MIMO (``n_channels > 1``), ``n_channels`` experiments:

      - ``"per_input"``: experiment ``e`` excites only channel ``e``;
      - ``"orthogonal"``: every channel is excited in every experiment, channel ``i`` of
        experiment ``e`` with the phase shift ``2 pi i e / n`` (the DFT matrix, Dobrowiecki,
        Pintelon and Schoukens 2006), so that the excitation matrix ``R_k`` (channels x
        experiments) is ``sqrt(n)`` times a unitary matrix at every line: all inputs carry
        power in all experiments and the FRF follows from ``H_k = Z_k R_k^-1`` with condition
        number 1.
    """
    if phases not in ("schroeder", "random"):
        raise InputError(f"phases must be 'schroeder' or 'random', got {phases!r}")
    if mode not in ("per_input", "orthogonal"):
        raise InputError(f"mode must be 'per_input' or 'orthogonal', got {mode!r}")
    if int(n_channels) != n_channels or n_channels < 1:
        raise InputError(f"n_channels must be a positive integer, got {n_channels}")
    if not (np.isfinite(rms) and rms > 0):
        raise InputError(f"rms must be positive, got {rms}")
    n_period = int(n_period)
    bins = log_lines(fs_hz, n_period, f_min_hz, f_max_hz, n_lines)
    K = bins.size
    f = bins * fs_hz / n_period
    if amplitude is None:
        amp = np.ones(K)
    elif callable(amplitude):
        amp = np.asarray(amplitude(f), float).reshape(K)
    else:
        amp = np.asarray(amplitude, float).reshape(-1)
        if amp.size != K:
            raise InputError(f"amplitude has {amp.size} entries but {K} lines are excited")
    if np.any(~np.isfinite(amp)) or np.any(amp <= 0):
        raise InputError("line amplitudes must be positive and finite")
    rng = np.random.default_rng(seed)
    if phases == "schroeder":
        # Schroeder (1970) for arbitrary bins and powers: a sweep that spends time on each
        # line in proportion to its power, phi_k = -2 pi sum_{l<k} (b_k - b_l) p_l
        p = amp**2 / np.sum(amp**2)
        base = np.array([-2 * np.pi * np.sum((bins[k] - bins[:k]) * p[:k]) for k in range(K)])
    else:
        base = rng.uniform(0, 2 * np.pi, K)
    if crest_iterations:
        base = _clip_phases(amp, bins, n_period, base, int(crest_iterations))
    n = int(n_channels)
    ph = np.full((n, n, K), np.nan)
    for e in range(n):
        for i in range(n):
            if mode == "per_input":
                if i == e:
                    ph[e, i] = base
            else:
                ph[e, i] = base + 2 * np.pi * i * e / n
    t = np.arange(n_period)
    arg = 2 * np.pi * np.outer(t, bins) / n_period  # (N, K)
    sig = np.zeros((n, n_period, n))
    crest = np.full((n, n), np.nan)
    for e in range(n):
        for i in range(n):
            if np.all(np.isnan(ph[e, i])):
                continue
            x = np.cos(arg + ph[e, i][None, :]) @ amp
            x *= rms / np.sqrt(np.mean(x**2))
            sig[e, :, i] = x
            crest[e, i] = crest_factor(x)
    return Multisine(fs_hz=float(fs_hz), n_period=n_period, bins=bins, amplitude=amp,
                     phases=ph, signals=sig, crest=crest, mode=mode, rms=float(rms))


def _clip_phases(amp, bins, N, phase, iters, level=0.9):
    """Iterative clipping: returns the phases of the best (lowest crest factor) iterate."""
    best_ph, best_cf = phase.copy(), np.inf
    ph = phase.copy()
    for _ in range(iters + 1):
        X = np.zeros(N // 2 + 1, complex)
        X[bins] = amp * np.exp(1j * ph)
        x = np.fft.irfft(X, n=N)
        cf = np.max(np.abs(x)) / np.sqrt(np.mean(x**2))
        if cf < best_cf:
            best_cf, best_ph = cf, ph.copy()
        lim = level * np.max(np.abs(x))
        ph = np.angle(np.fft.rfft(np.clip(x, -lim, lim))[bins])
    return best_ph
