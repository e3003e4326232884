"""Co-simulation scenarios: reference moves, disturbances and sensor noise.

A :class:`Scenario` holds every exogenous signal of a closed-loop run as arrays sampled at
``t_k = k * Ts``, generated once up front (the sensor noise from a seeded generator), so that
the reference loop, the FMU master and the compiled runner see bit-identical inputs; the
signals, shapes and units are listed in its Notes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from rcrid.errors import InputError

__all__ = [
    "Scenario",
    "MoveProfile",
    "jerk_limited_move",
    "step_signal",
    "sensor_noise",
    "make_scenario",
]


@dataclass
class MoveProfile:
    """Sampled jerk-limited point-to-point move.

    Attributes
    ----------
    t : ndarray (N,)
        Sample times in s.
    p, v, a, j : ndarray (N,)
        Position (m), velocity (m/s), acceleration (m/s^2) and jerk (m/s^3).
    jerk_max, accel_max, vel_max : float
        Peak values of the profile (absolute).
    """

    t: np.ndarray
    p: np.ndarray
    v: np.ndarray
    a: np.ndarray
    j: np.ndarray
    jerk_max: float
    accel_max: float
    vel_max: float


def jerk_limited_move(
    distance: float,
    duration: float,
    t: np.ndarray,
    *,
    t_start: float = 0.0,
    jerk_fraction: float = 1.0 / 6.0,
    cruise_fraction: float = 0.0,
) -> MoveProfile:
    """Symmetric seven-segment (jerk-limited, "S-curve") point-to-point move.

    The move starts at rest at ``t_start`` and ends at rest at
    ``t_start + duration`` at position ``distance``. Its segments are
    ``[+J, 0, -J, 0, -J, 0, +J]`` with durations ``[tj, ta, tj, tv, tj, ta, tj]``,
    ``tj = jerk_fraction * duration``, ``tv = cruise_fraction * duration`` and
    ``ta`` filling the rest; the jerk ``J`` follows from the distance (the
    position is linear in J). Samples are evaluated exactly (piecewise cubic),
    not integrated numerically.

    Parameters
    ----------
    distance : float
        Move length in m (sign gives the direction).
    duration : float
        Move time in s, > 0.
    t : ndarray (N,)
        Sample times in s.
    t_start : float
        Start of the move in s.
    jerk_fraction, cruise_fraction : float
        Segment split, ``4*jerk_fraction + cruise_fraction <= 1``.

    Returns
    -------
    MoveProfile
    """
    t = np.asarray(t, dtype=float)
    if not (np.isfinite(distance) and np.isfinite(duration) and duration > 0):
        raise InputError(f"move needs finite distance and duration > 0, got {distance}, {duration}")
    if not (0 < jerk_fraction <= 0.25) or cruise_fraction < 0:
        raise InputError("jerk_fraction must be in (0, 0.25] and cruise_fraction >= 0")
    ta_frac = (1.0 - 4.0 * jerk_fraction - cruise_fraction) / 2.0
    if ta_frac < -1e-12:
        raise InputError("4*jerk_fraction + cruise_fraction must be <= 1")
    ta_frac = max(ta_frac, 0.0)
    tj, ta, tv = jerk_fraction * duration, ta_frac * duration, cruise_fraction * duration
    durs = np.array([tj, ta, tj, tv, tj, ta, tj])
    signs = np.array([1.0, 0.0, -1.0, 0.0, -1.0, 0.0, 1.0])

    def integrate(jerk: float):
        # state (p, v, a) at each segment start, for jerk magnitude `jerk`
        starts = np.zeros((8, 3))
        for i in range(7):
            p, v, a = starts[i]
            h, jj = durs[i], signs[i] * jerk
            starts[i + 1] = (
                p + v * h + a * h**2 / 2 + jj * h**3 / 6,
                v + a * h + jj * h**2 / 2,
                a + jj * h,
            )
        return starts

    J = distance / integrate(1.0)[7, 0]
    starts = integrate(J)
    edges = t_start + np.concatenate([[0.0], np.cumsum(durs)])
    edges[-1] = t_start + duration
    tau_all = t - t_start
    p = np.zeros_like(t)
    v = np.zeros_like(t)
    a = np.zeros_like(t)
    j = np.zeros_like(t)
    after = t >= edges[-1]
    p[after] = distance
    for i in range(7):
        m = (t >= edges[i]) & (t < edges[i + 1])
        if not m.any():
            continue
        tau = tau_all[m] - (edges[i] - t_start)
        p0, v0, a0 = starts[i]
        jj = signs[i] * J
        p[m] = p0 + v0 * tau + a0 * tau**2 / 2 + jj * tau**3 / 6
        v[m] = v0 + a0 * tau + jj * tau**2 / 2
        a[m] = a0 + jj * tau
        j[m] = jj
    return MoveProfile(
        t=t,
        p=p,
        v=v,
        a=a,
        j=j,
        jerk_max=abs(J),
        accel_max=abs(J) * tj,
        vel_max=abs(starts[3, 1]),
    )


def step_signal(t: np.ndarray, t_step: float, amplitude: float) -> np.ndarray:
    """Step of height ``amplitude`` switching on at the first sample ``t_k >= t_step``."""
    t = np.asarray(t, dtype=float)
    return np.where(t >= t_step, float(amplitude), 0.0)


def sensor_noise(n_steps: int, n_out: int, sigma: float | Sequence[float], seed: int) -> np.ndarray:
    """Seeded white Gaussian sensor noise, (n_steps, n_out), standard deviation ``sigma`` (m).

    Parameters
    ----------
    n_steps, n_out : int
        Samples and sensor channels.
    sigma : float or sequence of float, shape (n_out,)
        Standard deviation per channel in m, finite and >= 0 (all zero: no noise).
    seed : int
        Seed of ``numpy.random.default_rng`` (PCG64); the same seed gives the same array on
        every platform numpy supports.

    Returns
    -------
    ndarray, shape (n_steps, n_out)
        Noise in m.
    """
    sig = np.broadcast_to(np.asarray(sigma, dtype=float), (n_out,))
    if np.any(sig < 0) or not np.all(np.isfinite(sig)):
        raise InputError(f"noise sigma must be finite and >= 0, got {sigma}")
    if not np.any(sig > 0):
        return np.zeros((int(n_steps), int(n_out)))
    rng = np.random.default_rng(int(seed))
    return rng.standard_normal((int(n_steps), int(n_out))) * sig


@dataclass
class Scenario:
    """All exogenous signals of one closed-loop run (conventions in the Notes).

    Attributes
    ----------
    Ts : float
        Sample time in s.
    r : ndarray (N, n_ref)
    d_in : ndarray (N, n_in)
    d_out : ndarray (N, n_out)
    noise : ndarray (N, n_out)
    quant : float
        Sensor quantization step in m (0 = off).
    name : str
    meta : dict
        Free-form description (move parameters, seeds) written to the results.

    Notes
    -----
    Signal conventions (``k = 0 .. n_steps-1``; the loop itself is described in
    ``docs/cosim.md``)::

        r      (N, n_ref)  reference of each controlled coordinate (m or rad).
        d_in   (N, n_in)   input disturbance, added to the plant input *after* the DAC clamp,
                           in the plant's input units (V for a plant with voltage inputs);
                           d_in[k] acts over [t_k, t_{k+1}).
        d_out  (N, n_out)  output disturbance, added to the sensor signals (m).
        noise  (N, n_out)  sensor noise (m), added after d_out.
        quant  float       sensor quantization step (m); 0 disables it.
    """

    Ts: float
    r: np.ndarray
    d_in: np.ndarray
    d_out: np.ndarray
    noise: np.ndarray
    quant: float = 0.0
    name: str = "scenario"
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        if not (np.isfinite(self.Ts) and self.Ts > 0):
            raise InputError(f"Ts must be > 0, got {self.Ts}")
        arrs = {}
        for nm in ("r", "d_in", "d_out", "noise"):
            a = np.ascontiguousarray(np.asarray(getattr(self, nm), dtype=float))
            if a.ndim == 1:
                a = a[:, None]
            if a.ndim != 2:
                raise InputError(f"scenario.{nm} must be (n_steps, n_channels), got {a.shape}")
            if not np.all(np.isfinite(a)):
                raise InputError(f"scenario.{nm} contains NaN or Inf")
            arrs[nm] = a
            setattr(self, nm, a)
        n = {a.shape[0] for a in arrs.values()}
        if len(n) != 1:
            shapes = {k: v.shape for k, v in arrs.items()}
            raise InputError(f"scenario arrays differ in length: {shapes}")
        if self.d_out.shape != self.noise.shape:
            raise InputError(f"d_out {self.d_out.shape} and noise {self.noise.shape} must match")
        if not (np.isfinite(self.quant) and self.quant >= 0):
            raise InputError(f"quantization step must be >= 0, got {self.quant}")
        if self.n_steps < 1:
            raise InputError("scenario needs at least one step")

    @property
    def n_steps(self) -> int:
        return self.r.shape[0]

    @property
    def n_ref(self) -> int:
        return self.r.shape[1]

    @property
    def n_in(self) -> int:
        return self.d_in.shape[1]

    @property
    def n_out(self) -> int:
        return self.d_out.shape[1]

    @property
    def t(self) -> np.ndarray:
        """Sample times ``k * Ts`` (computed, never accumulated)."""
        return np.arange(self.n_steps) * self.Ts

    @property
    def duration(self) -> float:
        return self.n_steps * self.Ts

    def truncated(self, n_steps: int) -> Scenario:
        """The first ``n_steps`` samples of this scenario."""
        n = int(n_steps)
        return Scenario(
            Ts=self.Ts,
            r=self.r[:n],
            d_in=self.d_in[:n],
            d_out=self.d_out[:n],
            noise=self.noise[:n],
            quant=self.quant,
            name=self.name,
            meta=dict(self.meta),
        )


def make_scenario(
    *,
    Ts: float,
    duration: float,
    n_ref: int,
    n_in: int,
    n_out: int,
    move: dict | None = None,
    input_steps: Sequence[dict] = (),
    output_steps: Sequence[dict] = (),
    noise_sigma: float | Sequence[float] = 0.0,
    seed: int = 0,
    quant: float = 0.0,
    name: str = "scenario",
) -> Scenario:
    """Build a :class:`Scenario` from a compact description.

    Parameters
    ----------
    Ts, duration : float
        Sample time and total simulated time in s; ``n_steps = round(duration/Ts)``.
    n_ref, n_in, n_out : int
        Number of references (controlled coordinates), plant inputs and sensors.
    move : dict, optional
        ``{"distance": m, "duration": s, "t_start": s, "axis": int or list}`` for a
        :func:`jerk_limited_move` on the given reference axes (default axis 0).
    input_steps, output_steps : sequence of dict
        ``{"t": s, "amplitude": value, "channel": int}`` step disturbances on the
        plant input (after the clamp) or on a sensor.
    noise_sigma : float or sequence, seed : int
        White sensor noise level (m) per sensor and its seed.
    quant : float
        Sensor quantization step (m), 0 = off.
    """
    n_steps = int(round(duration / Ts))
    if n_steps < 1:
        raise InputError(f"duration {duration} s is shorter than one sample of {Ts} s")
    t = np.arange(n_steps) * Ts
    r = np.zeros((n_steps, n_ref))
    meta: dict = {"Ts": Ts, "n_steps": n_steps, "seed": int(seed), "quant": float(quant)}
    if move:
        axes = move.get("axis", 0)
        axes = [axes] if np.isscalar(axes) else list(axes)
        prof = jerk_limited_move(
            move["distance"],
            move["duration"],
            t,
            t_start=move.get("t_start", 0.0),
            jerk_fraction=move.get("jerk_fraction", 1.0 / 6.0),
        )
        for ax in axes:
            if not 0 <= ax < n_ref:
                raise InputError(f"move axis {ax} out of range 0..{n_ref - 1}")
            r[:, ax] = prof.p
        meta["move"] = dict(move, accel_max=prof.accel_max, jerk_max=prof.jerk_max,
                            vel_max=prof.vel_max)
    d_in = np.zeros((n_steps, n_in))
    for st in input_steps:
        ch = int(st.get("channel", 0))
        if not 0 <= ch < n_in:
            raise InputError(f"input disturbance channel {ch} out of range 0..{n_in - 1}")
        d_in[:, ch] += step_signal(t, st["t"], st["amplitude"])
    d_out = np.zeros((n_steps, n_out))
    for st in output_steps:
        ch = int(st.get("channel", 0))
        if not 0 <= ch < n_out:
            raise InputError(f"output disturbance channel {ch} out of range 0..{n_out - 1}")
        d_out[:, ch] += step_signal(t, st["t"], st["amplitude"])
    meta["input_steps"] = list(input_steps)
    meta["output_steps"] = list(output_steps)
    meta["noise_sigma"] = np.broadcast_to(np.asarray(noise_sigma, float), (n_out,)).tolist()
    noise = sensor_noise(n_steps, n_out, noise_sigma, seed)
    return Scenario(Ts=Ts, r=r, d_in=d_in, d_out=d_out, noise=noise, quant=quant,
                    name=name, meta=meta)
