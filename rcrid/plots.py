"""Figures of an rcrid run, drawn with matplotlib's object API (no global pyplot state).

Each function takes plain arrays (frequencies in Hz, complex responses of shape (N,) or
(N, ny, nu)), writes one PNG and returns its path. The figures follow the thesis' Chapter 7:
coprime-factor data and fit (Fig. 7.4), the model set (Fig. 7.5), the order-selection cost
(Fig. 7.6), controllers (7.11), open loops (7.12), Nyquist (7.13), sensitivities (7.14),
the selected order against the bandwidth (7.3), and time series from co-simulation and HIL.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

__all__ = [
    "bode_magnitudes",
    "coprime_fit",
    "model_set_bode",
    "order_cost",
    "nyquist",
    "time_series",
    "order_vs_bandwidth",
    "cosim_figures",
]

_DPI = 110


def _save(fig: Figure, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    FigureCanvasAgg(fig)  # render with Agg whatever the user's pyplot backend is
    fig.savefig(path, dpi=_DPI)
    return path


def _siso(h: np.ndarray) -> np.ndarray:
    h = np.asarray(h)
    return h.reshape(h.shape[0], -1)


def _style(ax, xlabel="frequency [Hz]", ylabel="magnitude"):
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(True, which="both", alpha=0.3)


def bode_magnitudes(
    f_hz: np.ndarray,
    curves: Mapping[str, np.ndarray],
    path: str | Path,
    title: str = "",
    phase: bool = True,
    unit_line: bool = False,
) -> Path:
    """Bode plot (magnitude and optionally phase) of several responses.

    Parameters
    ----------
    f_hz : ndarray, shape (N,)
        Frequencies [Hz].
    curves : mapping of str to ndarray, shape (N,) or (N, ny, nu)
        Named complex responses. MIMO responses are drawn entry by entry.
    path : str or Path
        PNG file to write.
    title : str
        Figure title.
    phase : bool
        Add a phase subplot.
    unit_line : bool
        Draw the magnitude-one line (for open loops).
    """
    fig = Figure(figsize=(7.5, 5.2 if phase else 3.8), layout="constrained")
    axes = fig.subplots(2, 1, sharex=True) if phase else [fig.subplots()]
    for name, h in curves.items():
        h2 = _siso(h)
        for k in range(h2.shape[1]):
            label = name if h2.shape[1] == 1 else f"{name} [{k}]"
            line, = axes[0].loglog(f_hz, np.abs(h2[:, k]), label=label)
            if phase:
                axes[1].semilogx(f_hz, np.degrees(np.unwrap(np.angle(h2[:, k]))),
                                 color=line.get_color())
    if unit_line:
        axes[0].axhline(1.0, color="k", lw=0.8)
    _style(axes[-1], ylabel="phase [deg]" if phase else "magnitude")
    _style(axes[0])
    axes[0].legend(fontsize="small")
    if title:
        axes[0].set_title(title)
    return _save(fig, path)


def coprime_fit(
    f_hz: np.ndarray,
    data: np.ndarray,
    fit: np.ndarray,
    path: str | Path,
    labels: Sequence[str] | None = None,
    title: str = "coprime-factor data and fit",
) -> Path:
    """Magnitude of the coprime-factor data [No; Do] against the fitted [N̂; D̂] (Fig. 7.4).

    Parameters
    ----------
    data, fit : ndarray, shape (N, ny + nu, nu) or (N, k)
        Complex data and fit on the same grid.
    labels : sequence of str, optional
        One label per flattened entry (default ``"entry k"``).
    """
    d2, h2 = _siso(data), _siso(fit)
    fig = Figure(figsize=(7.5, 4.2), layout="constrained")
    ax = fig.subplots()
    for k in range(d2.shape[1]):
        name = labels[k] if labels else f"entry {k}"
        line, = ax.loglog(f_hz, np.abs(d2[:, k]), lw=2.2, alpha=0.5, label=f"{name} data")
        ax.loglog(f_hz, np.abs(h2[:, k]), "--", color=line.get_color(), label=f"{name} fit")
    _style(ax)
    ax.set_title(title)
    ax.legend(fontsize="small", ncol=2)
    return _save(fig, path)


def model_set_bode(
    f_hz: np.ndarray,
    data: np.ndarray,
    nominal: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    path: str | Path,
    title: str = "model set",
) -> Path:
    """Bode magnitude of a SISO model set: data, nominal model and the set's bounds (Fig. 7.5).

    Parameters
    ----------
    data, nominal : ndarray, shape (N,)
        Complex FRF of the plant and of the nominal model.
    lower, upper : ndarray, shape (N,)
        Per-frequency minimum and maximum magnitude over the model set (``upper`` may be
        ``inf`` where the set contains unbounded systems).
    """
    fig = Figure(figsize=(7.5, 4.2), layout="constrained")
    ax = fig.subplots()
    mag = np.abs(np.ravel(data))
    finite = mag[np.isfinite(mag) & (mag > 0)]
    # the set can reach |P| = 0 and |P| = inf: show it within two decades of the data
    bottom, top = (finite.min() / 100, finite.max() * 100) if finite.size else (1e-12, 1.0)
    up = np.minimum(np.where(np.isfinite(upper), upper, top), top)
    lo = np.clip(np.asarray(lower, float), bottom, top)
    ax.fill_between(f_hz, lo, up, color="tab:blue", alpha=0.2, label="model set")
    ax.set_ylim(bottom, top)
    ax.loglog(f_hz, np.abs(np.ravel(data)), "k", lw=1.0, label="data Po")
    ax.loglog(f_hz, np.abs(np.ravel(nominal)), "tab:red", ls="--", label="nominal P̂")
    _style(ax)
    ax.set_title(title)
    ax.legend(fontsize="small")
    return _save(fig, path)


def order_cost(
    orders: Sequence[int],
    gamma: Sequence[float],
    cost: Sequence[float],
    selected: int,
    path: str | Path,
    title: str = "order selection",
) -> Path:
    """γ(nx) and the cost W(nx) = γ(nx) + φ·nx against the order, selection marked (Fig. 7.6)."""
    fig = Figure(figsize=(6.5, 3.8), layout="constrained")
    ax = fig.subplots()
    ax.plot(orders, gamma, "o-", label="γ(nx)")
    ax.plot(orders, cost, "s-", label="W(nx)")
    if selected in list(orders):
        k = list(orders).index(selected)
        ax.plot([selected], [cost[k]], "r*", ms=14, label=f"selected nx = {selected}")
    _style(ax, xlabel="model order nx", ylabel="value")
    ax.set_xticks(list(orders))
    ax.set_title(title)
    ax.legend(fontsize="small")
    return _save(fig, path)


def nyquist(
    curves: Mapping[str, np.ndarray],
    path: str | Path,
    title: str = "Nyquist",
    zoom: float = 3.0,
) -> Path:
    """Nyquist plot of SISO open loops, zoomed on the critical point -1 (Fig. 7.13).

    Parameters
    ----------
    curves : mapping of str to ndarray, shape (N,)
        Named complex open-loop responses L(jω).
    zoom : float
        Half width of the shown square around the origin.
    """
    fig = Figure(figsize=(5.5, 5.2), layout="constrained")
    ax = fig.subplots()
    for name, h in curves.items():
        h = np.ravel(h)
        line, = ax.plot(h.real, h.imag, label=name)
        ax.plot(h.real, -h.imag, ":", color=line.get_color())
    ax.plot([-1], [0], "r+", ms=12, mew=2)
    t = np.linspace(0, 2 * np.pi, 200)
    ax.plot(-1 + 0.5 * np.cos(t), 0.5 * np.sin(t), color="0.6", lw=0.6, label="|1 + L| = 0.5")
    ax.set_xlim(-zoom, zoom)
    ax.set_ylim(-zoom, zoom)
    ax.set_aspect("equal")
    _style(ax, xlabel="Re", ylabel="Im")
    ax.set_title(title)
    ax.legend(fontsize="small")
    return _save(fig, path)


def time_series(
    t: np.ndarray,
    panels: Sequence[tuple[str, Mapping[str, np.ndarray]]],
    path: str | Path,
    title: str = "",
    limits: Mapping[int, tuple[float, float]] | None = None,
) -> Path:
    """Stacked time-series panels (tracking error, actuator voltage, saturation, ...).

    Parameters
    ----------
    t : ndarray, shape (K,)
        Time [s].
    panels : sequence of (ylabel, {name: ndarray (K,)})
        One subplot per entry.
    limits : mapping of int to (low, high), optional
        Horizontal limit lines per panel index (e.g. the ±10 V actuator range).
    """
    fig = Figure(figsize=(7.5, 2.2 * len(panels) + 0.6), layout="constrained")
    axes = np.atleast_1d(fig.subplots(len(panels), 1, sharex=True))
    for i, (ax, (ylabel, sig)) in enumerate(zip(axes, panels, strict=True)):
        for name, y in sig.items():
            ax.plot(t, y, lw=0.9, label=name)
        if limits and i in limits:
            for v in limits[i]:
                ax.axhline(v, color="r", lw=0.7, ls="--")
        _style(ax, xlabel="", ylabel=ylabel)
        if len(sig) > 1:
            ax.legend(fontsize="x-small", ncol=min(len(sig), 4))
    axes[-1].set_xlabel("time [s]")
    if title:
        axes[0].set_title(title)
    return _save(fig, path)


def order_vs_bandwidth(
    fbw_hz: Sequence[float],
    orders: Sequence[int],
    path: str | Path,
    title: str = "selected model order against bandwidth",
    gaps: Sequence[float] = (),
) -> Path:
    """Selected model order n*x against the target bandwidth fBW (Fig. 7.3).

    ``orders`` may hold NaN (no result: the line breaks there); ``gaps`` marks those
    bandwidths with a dotted vertical line.
    """
    fig = Figure(figsize=(6.5, 3.6), layout="constrained")
    ax = fig.subplots()
    ax.semilogx(fbw_hz, orders, "o-", drawstyle="steps-mid")
    for i, g in enumerate(gaps):
        ax.axvline(g, color="0.6", linestyle=":", label="no result" if i == 0 else None)
    if len(gaps):
        ax.legend(loc="best")
    _style(ax, xlabel="target bandwidth fBW [Hz]", ylabel="selected order n*x")
    ax.set_title(title)
    return _save(fig, path)


def cosim_figures(res, out: str | Path, prefix: str = "cosim") -> dict[str, Path]:
    """Tracking error, actuator voltage and saturation of a co-simulation run.

    ``res`` is a :class:`rcrid.sim.results.CosimResult`; writes
    ``<prefix>_tracking_error.png``, ``<prefix>_actuator_voltage.png`` and
    ``<prefix>_saturation.png`` to ``out`` and returns their paths under the keys
    ``plot_error``, ``plot_voltage`` and ``plot_saturation``.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)

    # object API: no pyplot state, the user's backend is left as it is
    def subplots(ncols=1, **kw):
        fig = Figure(figsize=kw.pop("figsize"))
        FigureCanvasAgg(fig)
        return fig, fig.subplots(1, ncols, **kw)

    n = res.n_steps
    dec = max(1, n // 20000)
    paths = {}

    def trace(ax, x, label):
        # long runs: min/max envelope per chunk of dec samples (no peak is lost)
        if dec == 1:
            ax.plot(res.t, x, lw=0.8, label=label)
            return
        m = (n // dec) * dec
        xc = x[:m].reshape(-1, dec)
        tc = res.t[:m:dec]
        lo_, hi_ = xc.min(axis=1), xc.max(axis=1)
        line = ax.plot(tc, hi_, lw=0.6, label=label)[0]
        ax.plot(tc, lo_, lw=0.6, color=line.get_color())
        ax.fill_between(tc, lo_, hi_, color=line.get_color(), alpha=0.3, lw=0)

    fig, ax = subplots(figsize=(8, 4))
    for i, nm in enumerate(res.ref_names):
        trace(ax, res.e[:, i], nm)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("tracking error r - y [m, rad]")
    ax.set_title(f"Tracking error ({res.engine})")
    ax.grid(True, alpha=0.3)
    if len(res.ref_names) <= 8:
        ax.legend(fontsize=7)
    fig.tight_layout()
    paths["plot_error"] = out / f"{prefix}_tracking_error.png"
    fig.savefig(paths["plot_error"], dpi=110)

    fig, ax = subplots(figsize=(8, 4))
    for i, nm in enumerate(res.input_names):
        trace(ax, res.v[:, i], nm)
    lo = float(np.min(res.meta.get("u_min", [-np.inf])))
    hi = float(np.max(res.meta.get("u_max", [np.inf])))
    peak = float(np.max(np.abs(res.v))) if res.v.size else 0.0
    title = "Actuator voltage (before DAC clamp)"
    if np.isfinite(hi) and np.isfinite(lo) and peak > 0.2 * max(abs(lo), abs(hi)):
        ax.axhline(hi, color="r", ls="--", lw=0.8, label="DAC range")
        ax.axhline(lo, color="r", ls="--", lw=0.8)
    elif np.isfinite(hi):
        title += f"; DAC range [{lo:g}, {hi:g}] V not approached"
    ax.set_xlabel("time [s]")
    ax.set_ylabel("actuator command [V]")
    ax.set_title(title, fontsize=10)
    ax.grid(True, alpha=0.3)
    if len(res.input_names) <= 14:
        ax.legend(fontsize=6, ncol=2)
    fig.tight_layout()
    paths["plot_voltage"] = out / f"{prefix}_actuator_voltage.png"
    fig.savefig(paths["plot_voltage"], dpi=110)

    fig, axs = subplots(2, figsize=(9, 3.5), gridspec_kw={"width_ratios": [3, 1]})
    satk = res.sat.any(axis=1)
    axs[0].plot(res.t[::dec], np.cumsum(res.sat.sum(axis=1))[::dec], lw=1.0)
    axs[0].set_xlabel("time [s]")
    axs[0].set_ylabel("cumulative saturated samples")
    axs[0].set_title(f"Saturation ({int(satk.sum())} samples with a clamp active)")
    axs[0].grid(True, alpha=0.3)
    axs[1].bar(range(len(res.input_names)), res.sat.sum(axis=0))
    axs[1].set_xticks(range(len(res.input_names)))
    axs[1].set_xticklabels(res.input_names, rotation=90, fontsize=6)
    axs[1].set_ylabel("count per actuator")
    fig.tight_layout()
    paths["plot_saturation"] = out / f"{prefix}_saturation.png"
    fig.savefig(paths["plot_saturation"], dpi=110)
    return paths
