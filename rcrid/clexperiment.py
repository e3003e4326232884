"""Closed-loop identification experiment through the FMUs.

C_exp (Table 7.1), as a controller FMU, runs in closed loop with the plant FMU; a periodic
random-phase multisine is added to the plant input after the DAC, and the FRF is estimated
at the excited lines from the steady-state periods (:func:`rcrid.estimation.estimate_four_block`)
and then identified like the exact-model FRF. :func:`closed_loop_identification` says in its
Notes what the result is compared with and with which tolerance; ``docs/cosim.md`` gives the
measured figures.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from rcrid.errors import InputError
from rcrid.multisine import design_multisine, log_lines
from rcrid.scenarios import Scenario

log = logging.getLogger(__name__)

__all__ = [
    "ExperimentConfig",
    "ExperimentResult",
    "excited_lines",
    "multisine",
    "run_experiments",
    "estimate_frf",
    "weighted_distance",
    "closed_loop_identification",
    "benchmark_rows",
    "reticle_frf_experiment",
    "experiment_frf",
    "excitation",
]


@dataclass
class ExperimentConfig:
    """Closed-loop multisine experiment.

    Parameters
    ----------
    fbw_hz : float
        Bandwidth of C_exp (Table 7.1).
    f_min_hz, f_max_hz : float
        Lowest and highest excited line; the period is ``1 / f_min_hz`` unless
        ``period_s`` is given (then lines are multiples of ``1 / period_s``).
    n_lines : int
        Number of log-spaced target lines (duplicates after rounding to the harmonic grid
        are merged, so fewer lines may be excited).
    periods, transient_periods : int
        Steady-state periods used and leading periods discarded.
    amplitude : float
        RMS of the multisine at the plant input (V), the ``r1`` excitation.
    channels : {"r1", "r2r1"}
        ``"r1"``: one experiment per plant input (Po only); ``"r2r1"``: also one experiment
        per reference (``r2``, added to the reference) -- the full four-block T(Po, C_exp).
    amplitude_r2 : float
        RMS of the ``r2`` multisine (m or rad).
    noise_std : float
        Sensor noise standard deviation (m).
    seed : int
        Seed of the multisine phases and of the noise.
    fs_hz : float
    k_act : float
        Actuator constant (N/V).
    orders, alpha, nx0, nx1
        Order selection (7.3)-(7.4).
    fit_tol : float
        Relative fit tolerance in the gamma comparison (see
        :func:`closed_loop_identification`, Notes).
    """

    fbw_hz: float = 3.5
    f_min_hz: float = 0.01
    f_max_hz: float = 1000.0
    n_lines: int = 1000
    period_s: float | None = None
    periods: int = 4
    transient_periods: int = 1
    amplitude: float = 1.0
    channels: str = "r1"
    amplitude_r2: float = 1e-6
    noise_std: float = 1e-9
    seed: int = 0
    fs_hz: float = 10000.0
    k_act: float = 10.0
    orders: tuple = (2, 4, 6, 8)
    alpha: float = 0.05
    nx0: int = 2
    nx1: int = 4
    fit_tol: float = 1e-3

    def __post_init__(self):
        if not (0 < self.f_min_hz < self.f_max_hz < self.fs_hz / 2):
            raise InputError("need 0 < f_min_hz < f_max_hz < fs/2")
        if self.periods < 1 or self.transient_periods < 0 or self.n_lines < 3:
            raise InputError("need periods >= 1, transient_periods >= 0, n_lines >= 3")
        if not self.amplitude > 0 or self.noise_std < 0 or not self.amplitude_r2 > 0:
            raise InputError("amplitudes must be > 0 and noise_std >= 0")
        if self.channels not in ("r1", "r2r1"):
            raise InputError(f"channels must be 'r1' or 'r2r1', got {self.channels!r}")

    @property
    def period(self) -> float:
        return 1.0 / self.f_min_hz if self.period_s is None else float(self.period_s)

    @property
    def samples_per_period(self) -> int:
        n = self.period * self.fs_hz
        if abs(n - round(n)) > 1e-6:
            raise InputError(f"period {self.period} s is not a whole number of samples")
        return int(round(n))

    @property
    def n_steps(self) -> int:
        return self.samples_per_period * (self.periods + self.transient_periods)

    @classmethod
    def from_study(cls, study, **overrides) -> ExperimentConfig:
        ex = study.frf.experiment
        kw = dict(fbw_hz=study.design.fbw_hz, f_min_hz=study.frf.f_min_hz,
                  f_max_hz=study.frf.f_max_hz, n_lines=study.frf.n_points,
                  period_s=ex.period_s, periods=ex.periods,
                  transient_periods=ex.transient_periods, amplitude=ex.amplitude,
                  channels=getattr(ex, "channels", "r1"),
                  amplitude_r2=getattr(ex, "amplitude_r2", 1e-6),
                  noise_std=ex.noise_std, seed=ex.seed, fs_hz=study.deploy.fs_hz,
                  k_act=study.deploy.actuator_gain_N_per_V, orders=tuple(study.design.orders),
                  alpha=study.design.alpha, nx0=study.design.nx0, nx1=study.design.nx1)
        kw.update(overrides)
        return cls(**kw)


def excited_lines(cfg: ExperimentConfig) -> np.ndarray:
    """Harmonic indices ``k`` (line ``k / period``) of the excited lines, increasing.

    The log-spaced DFT bins of :func:`rcrid.multisine.log_lines` (the FRF estimator's
    multisine design).
    """
    return np.asarray(log_lines(cfg.fs_hz, cfg.samples_per_period, cfg.f_min_hz,
                                cfg.f_max_hz, cfg.n_lines), dtype=np.int64)


def multisine(cfg: ExperimentConfig, lines: np.ndarray) -> np.ndarray:
    """One period of a random-phase multisine with RMS ``cfg.amplitude`` on ``lines``.

    Equal amplitudes, phases uniform in [0, 2 pi) from ``default_rng(cfg.seed)``; the
    signal is synthesized by an inverse real FFT, so it is exactly periodic.
    """
    n = cfg.samples_per_period
    rng = np.random.default_rng(cfg.seed)
    ph = rng.uniform(0.0, 2 * np.pi, size=lines.size)
    spec = np.zeros(n // 2 + 1, complex)
    spec[lines] = np.exp(1j * ph)
    x = np.fft.irfft(spec, n)
    return x * (cfg.amplitude / np.sqrt(np.mean(x**2)))


#: largest period x lines x channels for which the multisine is synthesized with
#: :func:`rcrid.multisine.design_multisine` (it forms a (period x lines) matrix); longer
#: designs (the 0.01 Hz experiment: 1e6 samples x ~700 lines) use the equivalent inverse-FFT
#: synthesis of :func:`multisine` on the same lines
DESIGN_MAX_ELEMENTS = 2e7


def excitation(cfg: ExperimentConfig, n_channels: int = 1):
    """One period of the per-input multisine experiments.

    Returns ``(signals, bins, how)``: signals (n_exp = n_channels, N, n_channels), channel
    ``e`` excited in experiment ``e`` with RMS ``cfg.amplitude`` and random phases.
    """
    bins = excited_lines(cfg)
    N = cfg.samples_per_period
    if N * bins.size * n_channels <= DESIGN_MAX_ELEMENTS:
        ms = design_multisine(cfg.fs_hz, N, cfg.f_min_hz, cfg.f_max_hz, n_lines=cfg.n_lines,
                              phases="random", rms=cfg.amplitude, n_channels=n_channels,
                              mode="per_input", seed=cfg.seed)
        if not np.array_equal(ms.bins, bins):
            raise InputError("multisine design and excited lines disagree")
        return ms.signals, bins, "rcrid.multisine.design_multisine"
    from dataclasses import replace

    sig = np.zeros((n_channels, N, n_channels))
    for e in range(n_channels):
        sig[e, :, e] = multisine(replace(cfg, seed=cfg.seed + e), bins)
    return sig, bins, "inverse-FFT synthesis (long period)"


def run_experiments(setup, cfg: ExperimentConfig, idx, *, engine: str = "c",
                    fmi_version: int = 2) -> dict:
    """The closed-loop multisine experiments on the controlled coordinates ``idx``.

    One experiment per excitation channel (``per_input``): for ``channels = "r2r1"``
    first the references ``r2`` of ``idx`` (RMS ``amplitude_r2``), then the plant inputs
    ``r1``; for ``"r1"`` only the latter. ``r1`` of coordinate ``j`` is added after the DAC:
    to plant input ``j`` for a SISO loop, as ``Tu[:, j] x`` (a decoupled input) with ``Tu``,
    scaled so that the most-driven actuator channel has RMS ``amplitude``. Recorded per
    experiment: ``z = [y, u]`` with ``y`` the measured coordinates (``Ty`` of the noisy
    sensors) and ``u`` the plant input applied (``Tu^+`` of it with ``Tu``). The FRF comes
    from :func:`rcrid.estimation.estimate_four_block`.

    Returns
    -------
    dict with ``estimate`` (FourBlockEstimate, in loop units: V -> m/rad), ``bins``,
    ``f_hz``, ``multisine`` (how it was synthesized), ``results`` (per-experiment
    co-simulation summaries) and the last ``cosim`` result.
    """
    from rcrid.estimation import estimate_four_block
    from rcrid.scenarios import sensor_noise

    loop = setup.loop
    idx = list(idx)
    nb = len(idx)
    n_r = 2 * nb if cfg.channels == "r2r1" else nb
    sig, bins, how = excitation(replace(cfg, amplitude=1.0), n_r)
    Tu = loop.Tu
    Tu_pinv = None if Tu is None else np.linalg.pinv(Tu)
    N = cfg.n_steps
    reps = cfg.periods + cfg.transient_periods
    r_all = np.zeros((n_r, N, n_r))
    z_all = np.zeros((n_r, N, 2 * nb))
    runner = setup.runner(fmi_version) if engine == "c" else None
    summaries, res = [], None
    for e in range(n_r):
        x = np.tile(sig[e, :, e], reps)
        r = np.zeros((N, loop.n_ref))
        d_in = np.zeros((N, loop.n_in))
        if cfg.channels == "r2r1" and e < nb:
            x = x * cfg.amplitude_r2
            r[:, idx[e]] = x
            what = f"r2[{idx[e]}]"
        else:
            j = idx[e - (n_r - nb)]
            if Tu is None:
                x = x * cfg.amplitude
                d_in[:, j] = x
            else:
                col = Tu[:, j]
                x = x * (cfg.amplitude / np.max(np.abs(col)))
                d_in = np.outer(x, col)
            what = f"r1[{j}]"
        r_all[e, :, e] = x
        noise = sensor_noise(N, loop.n_out, cfg.noise_std, cfg.seed + 100 + e)
        sc = Scenario(Ts=loop.Ts, r=r, d_in=d_in, d_out=np.zeros((N, loop.n_out)),
                      noise=noise, name=f"cl-experiment {what}",
                      meta={"excited": what, "period_s": cfg.period, "multisine": how})
        t1 = time.perf_counter()
        res = runner.run(sc) if runner is not None else setup.run(sc, engine, fmi_version)
        if res.sat.any():
            raise InputError(
                f"experiment {what}: the DAC clamped {int(res.sat.sum())} samples; the "
                "closed-loop estimate needs an unclamped loop: lower the excitation amplitude")
        z_all[e, :, :nb] = res.m[:, idx]
        u = res.u_plant if Tu_pinv is None else res.u_plant @ Tu_pinv.T
        z_all[e, :, nb:] = u[:, idx]
        summaries.append({"excited": what, "steps": res.n_steps,
                          "seconds": time.perf_counter() - t1,
                          "realtime_factor_cpu": res.realtime_factor_cpu})
    est = estimate_four_block(r_all, z_all, cfg.fs_hz, cfg.samples_per_period, bins, nb, nb,
                              n_transient=cfg.transient_periods, channels=cfg.channels)
    return {"estimate": est, "bins": bins, "f_hz": bins / cfg.period, "multisine": how,
            "results": summaries, "cosim": res, "r": r_all, "z": z_all}


def estimate_frf(u: np.ndarray, y: np.ndarray, cfg: ExperimentConfig, lines: np.ndarray):
    """Indirect closed-loop SISO FRF estimate from the steady-state periods.

    A small independent implementation (ratio of period-averaged spectra), used in the
    tests to cross-check :func:`rcrid.estimation.estimate_four_block`.

    Parameters
    ----------
    u, y : ndarray (N,)
        Plant input actually applied and measured output, whole experiment.
    Returns
    -------
    H : ndarray (n_lines,) complex
        ``mean_p Y_p / mean_p U_p``.
    var : ndarray (n_lines,)
        Variance of ``H`` from the spread of the per-period ratios over the periods
        (``var_p(Y_p/U_p) / P``; 0 for a single period).
    """
    n = cfg.samples_per_period
    P = cfg.periods
    s0 = cfg.transient_periods * n
    U = np.fft.rfft(np.asarray(u[s0:s0 + P * n]).reshape(P, n), axis=1)[:, lines]
    Y = np.fft.rfft(np.asarray(y[s0:s0 + P * n]).reshape(P, n), axis=1)[:, lines]
    H = Y.mean(axis=0) / U.mean(axis=0)
    if P > 1:
        G = Y / U
        var = np.sum(np.abs(G - G.mean(axis=0)) ** 2, axis=0) / (P - 1) / P
    else:
        var = np.zeros(lines.size)
    return H, var


def weighted_distance(H1, H2, C_exp, weights, f_hz) -> np.ndarray:
    """Per line ``sigma_max(W (T(P1, C) - T(P2, C)) V)`` for SISO FRF arrays (N,)."""
    from rcrid.closedloop import four_block
    from rcrid.frf import freqresp

    f = np.asarray(f_hz, float)
    Cf = freqresp(C_exp, f)
    T = []
    for H in (H1, H2):
        Pf = np.asarray(H, complex).reshape(-1, 1, 1)
        T.append(four_block(weights.shaped_plant(Pf, f), weights.shaped_controller(Cf, f), f))
    return np.linalg.norm(T[0] - T[1], ord=2, axis=(1, 2))


@dataclass
class ExperimentResult:
    """Outcome of :func:`closed_loop_identification` (comparison and tolerance in its Notes)."""

    config: ExperimentConfig
    f_hz: np.ndarray
    H_est: np.ndarray
    H_var: np.ndarray
    H_zoh: np.ndarray
    H_cont: np.ndarray
    selection_exp: object
    selection_ref: object
    selection_exact: object
    d_noise: float
    d_noise_3sigma: float
    d_zoh: float
    cosim: object = field(repr=False, default=None)
    timings: dict = field(default_factory=dict)
    experiments: dict = field(repr=False, default_factory=dict)

    def gamma_table(self) -> list[dict]:
        rows = []
        for i, nx in enumerate(self.selection_exp.orders):
            ge = float(self.selection_exp.gamma[i])
            gr = float(self.selection_ref.gamma[i])
            tol = self.d_noise + self.config.fit_tol * gr
            rows.append({"nx": nx, "gamma_experiment": ge, "gamma_exact_zoh_lines": gr,
                         "gamma_exact_benchmark_grid": float(
                             self.selection_exact.gamma[self.selection_exact.orders.index(nx)])
                         if nx in self.selection_exact.orders else float("nan"),
                         "abs_diff": abs(ge - gr), "tolerance": tol,
                         "ok": bool(np.isfinite(ge) and np.isfinite(gr) and abs(ge - gr) <= tol)
                         or bool(not np.isfinite(ge) and not np.isfinite(gr))})
        return rows

    @property
    def same_order(self) -> bool:
        return self.selection_exp.selected == self.selection_exact.selected

    def summary(self) -> dict:
        return {
            "n_lines": int(self.f_hz.size),
            "f_range_hz": [float(self.f_hz[0]), float(self.f_hz[-1])],
            "selected_experiment": int(self.selection_exp.selected),
            "selected_exact_benchmark_grid": int(self.selection_exact.selected),
            "selected_exact_zoh_lines": int(self.selection_ref.selected),
            "same_order": self.same_order,
            "d_noise": self.d_noise,
            "d_noise_3sigma": self.d_noise_3sigma,
            "d_zoh": self.d_zoh,
            "fit_tol": self.config.fit_tol,
            "gamma": self.gamma_table(),
            "gamma_agrees": all(r["ok"] for r in self.gamma_table()),
            "timings_s": dict(self.timings),
            "cosim_steps": None if self.cosim is None else int(self.cosim.n_steps),
            "cosim_realtime_factor_cpu": None if self.cosim is None
            else float(self.cosim.realtime_factor_cpu),
        }


def _zoh_frf(plant_ss, f_hz, ts):
    import control

    from rcrid.frf import freqresp

    Pd = control.sample_system(plant_ss, ts, "zoh")
    return freqresp(Pd, f_hz)[:, 0, 0]


def closed_loop_identification(cfg: ExperimentConfig, workdir: str | Path, *,
                               engine: str = "c", fmi_version: int = 2,
                               progress_bar: bool = False,
                               plant_fmus: dict | None = None) -> ExperimentResult:
    """Run the three-mass closed-loop experiment through the FMUs and identify from it.

    Steps: C_exp (exact model, in V) -> controller FMU; plant FMU; multisine scenario;
    co-simulation (``engine`` "c": compiled runner, "python": FMU master); FRF estimate
    at the excited lines; order selection on (a) the estimate, (b) the exact ZOH-plant FRF
    on the same lines, (c) the exact continuous FRF on the benchmark grid (the study's
    exact-model path).

    Notes
    -----
    The excitation is the ``r1`` channel (with ``channels = "r2r1"`` a second experiment excites
    the reference, ``r2``); seeded white noise is added to the sensor. The estimate is the
    indirect closed-loop one, ``Po = T_{y r1} T_{u r1}^-1``, i.e. ``mean_p Y_p / mean_p U_p`` per
    line for a SISO loop (``U`` the plant input actually applied, ``Y`` the measured sensor
    signal, ``p`` the periods), with the noise variance from the spread over the periods. The
    estimated FRF (converted from V to N with the actuator constant, as the exact-model path
    works in N) is identified exactly like the exact-model FRF (order selection (7.3)-(7.4)
    over the model orders, robust-control-relevant model sets). C_exp and the weights are
    computed once from the exact model (the controller that runs in the loop) and used for
    every path, so that the comparison isolates the data.

    What the experiment is compared with, and the tolerance:

    * **Order.** The order selected from the experiment must equal the order selected by the
      exact-model path of the study (exact continuous FRF on the benchmark grid).
    * **gamma(nx).** The experiment measures the *sampled* plant: the ZOH-discretized plant
      seen from the DAC to the ADC, ``P_zoh(e^{j w Ts})``, not the continuous ``P(j w)``. The
      noise-free reference of the experiment is therefore the exact FRF of the ZOH plant on
      the same lines, identified with the same C_exp and weights. For both data sets the
      identification minimizes ``gamma = max_k sigma_max(Fo_k - F_k)`` over the model factors
      ``F``, with data factors ``Fo`` fixed by the data, C_exp and the weights; since
      ``sigma_max(Fo1_k - Fo2_k) = sigma_max(W (T(P1, C) - T(P2, C)) V)`` at every line
      (inner/co-inner factors, :mod:`rcrid.modelset`), the triangle inequality gives, for the
      optimal fits::

          |gamma_exp(nx) - gamma_ref(nx)| <= d_noise = max_k sigma_max(W (T(P_hat) - T(P_zoh)) V).

      ``d_noise`` is the experiment's noise level expressed in gamma units (it is computed
      from the estimation error, which is known in simulation; ``d_noise_3sigma`` gives the
      same from the per-line variance estimate, as it would be on a real stage). The
      tolerance used is ``tol = d_noise + fit_tol * gamma_ref``: ``fit_tol`` (default 0.1 %)
      is slack for the Lawson-SK-GN fits being local optima with a relative stopping
      tolerance (both paths start from the same initialization, so in practice the observed
      differences stay below ``d_noise`` itself). The same bound with
      ``d_zoh = max_k sigma_max(W (T(P_zoh) - T(P)) V)`` is reported for the sampling effect
      against the continuous exact FRF on the same lines.
    """
    from rcrid.codegen.plantfmu import three_mass_model
    from rcrid.controllers import experimental_controller
    from rcrid.frf import FRF, benchmark_grid, freqresp
    from rcrid.ordersel import select_order
    from rcrid.plants import three_mass
    from rcrid.sim.setup import make_setup
    from rcrid.weights import loop_shaping_weights

    timings = {}
    P = three_mass()
    C_N = experimental_controller(cfg.fbw_hz, P)  # N/m, the exact-model path's controller
    weights = loop_shaping_weights(cfg.fbw_hz, P)
    t0 = time.perf_counter()
    setup = make_setup(three_mass_model(), C_N * (1.0 / cfg.k_act), workdir, fs_hz=cfg.fs_hz,
                       k_act=cfg.k_act, name="cexp", versions=(fmi_version,),
                       plant_fmus=plant_fmus)
    timings["build_fmus"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    exp = run_experiments(setup, cfg, [0], engine=engine, fmi_version=fmi_version)
    res = exp["cosim"]
    timings["cosim"] = time.perf_counter() - t0
    f = exp["f_hz"]
    Po = exp["estimate"].Po
    H_est = Po.H[:, 0, 0] * (1.0 / cfg.k_act)  # V -> N with the actuator constant
    var_est = Po.noise_var[:, 0, 0] / cfg.k_act**2
    H_zoh = _zoh_frf(P, f, 1.0 / cfg.fs_hz)
    H_cont = freqresp(P, f)[:, 0, 0]
    d_noise = float(np.max(weighted_distance(H_est, H_zoh, C_N, weights, f)))
    d3 = float(np.max(weighted_distance(H_est + 3 * np.sqrt(var_est), H_est, C_N, weights, f)))
    d_zoh = float(np.max(weighted_distance(H_zoh, H_cont, C_N, weights, f)))
    kw = dict(alpha=cfg.alpha, nx0=cfg.nx0, nx1=cfg.nx1, progress_bar=progress_bar,
              keep_models=False)
    units = dict(input_units=("N",), output_units=("m",))
    t0 = time.perf_counter()
    sel_exp = select_order(FRF(f, H_est, noise_var=var_est.reshape(-1, 1, 1), **units), C_N,
                           weights, cfg.orders, **kw)
    timings["identify_experiment"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    sel_ref = select_order(FRF(f, H_zoh, **units), C_N, weights, cfg.orders, **kw)
    timings["identify_exact_zoh_lines"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    fb = benchmark_grid()
    sel_exact = select_order(FRF.from_system(P, fb), C_N, weights, cfg.orders, **kw)
    timings["identify_exact_benchmark_grid"] = time.perf_counter() - t0
    return ExperimentResult(cfg, f, H_est, var_est, H_zoh, H_cont, sel_exp, sel_ref,
                            sel_exact, d_noise, d3, d_zoh, cosim=res, timings=timings,
                            experiments=exp)


def benchmark_rows(work: Path) -> list[dict]:
    """Full experiment (0.01..1000 Hz, 100 s periods, 1 + 4 periods) for the benchmark."""
    cfg = ExperimentConfig()
    out = closed_loop_identification(cfg, Path(work) / "clexp")
    s = out.summary()
    worst = max(r["abs_diff"] / r["tolerance"] for r in s["gamma"]
                if np.isfinite(r["abs_diff"]))
    gam = [{"name": f"  CL experiment gamma({r['nx']})", "value": r["gamma_experiment"],
            "unit": "-", "baseline_name": "exact ZOH FRF, same lines",
            "baseline": r["gamma_exact_zoh_lines"],
            "ratio": (r["gamma_experiment"] / r["gamma_exact_zoh_lines"]
                      if r["gamma_exact_zoh_lines"] else float("nan")),
            "target": f"|diff| <= {r['tolerance']:.3g}"}
           for r in s["gamma"] if np.isfinite(r["gamma_experiment"])]
    log.info("closed-loop experiment summary: %s", s)
    return gam + [
        {"name": f"CL experiment {out.cosim.n_steps} steps (compiled runner)",
         "value": float(out.cosim.realtime_factor_cpu), "unit": "x real time (CPU)",
         "baseline_name": "wall", "baseline": float(out.cosim.realtime_factor),
         "ratio": float(out.cosim.realtime_factor_cpu / out.cosim.realtime_factor),
         "target": "info"},
        {"name": "CL experiment: selected order (exact path)",
         "value": float(s["selected_experiment"]), "unit": "nx",
         "baseline_name": "exact-model FRF path", "baseline":
         float(s["selected_exact_benchmark_grid"]),
         "ratio": float(s["selected_experiment"] / s["selected_exact_benchmark_grid"]),
         "target": "equal"},
        {"name": "CL experiment: max |dgamma| / tolerance", "value": float(worst),
         "unit": "-", "baseline_name": "d_noise", "baseline": float(s["d_noise"]),
         "ratio": float(worst), "target": "<= 1"},
    ]


# ----------------------------------------------------------------------------------------------
# MIMO: the decoupled reticle stage


def _dof_index(dof: str) -> int:
    from rcrid.plants import DOF_NAMES

    if dof not in DOF_NAMES:
        raise InputError(f"unknown DOF {dof!r}; expected one of {DOF_NAMES}")
    return DOF_NAMES.index(dof)


def reticle_frf_experiment(cfg: ExperimentConfig, setup, dofs=("z", "Rx", "Ry"), *,
                           engine: str = "c", fmi_version: int = 2):
    """FRF of the decoupled reticle stage ``Ty P Tu`` (block ``dofs``) from closed-loop
    experiments through the FMUs (:func:`run_experiments`).

    The diagonal C_exp (``cfg.fbw_hz`` per DOF) closes all six DOFs (``setup``: the
    :func:`rcrid.cases.reticle_stage.reticle_setup` at ``cfg.fbw_hz``). The ``r1``
    experiment of DOF ``j`` adds ``Tu[:, j] x_j(t)`` to the 14 actuator inputs (a multisine
    on decoupled input ``j``, scaled so that the most-driven actuator channel has RMS
    ``cfg.amplitude`` V). The decoupled input applied is ``Tu^+ u_plant`` (exact while no
    DAC channel clamps) and the measured decoupled output is ``Ty (y + noise)``.

    Returns
    -------
    frf : rcrid.frf.FRF
        (L, n, n), inputs V (decoupled), outputs m / rad, with ``noise_var``.
    info : dict
        Per-experiment co-simulation summaries, the four-block estimate (``T``, when
        ``channels = "r2r1"``) and timings.
    """
    from rcrid.frf import FRF

    idx = [_dof_index(d) for d in dofs]
    info: dict = {}
    exp = run_experiments(setup, cfg, idx, engine=engine, fmi_version=fmi_version)
    info.update(multisine=exp["multisine"], experiments=exp["results"],
                channels=cfg.channels)
    Po = exp["estimate"].Po
    if cfg.channels == "r2r1":
        info["T"] = exp["estimate"].T
    units = {"x": "m", "y": "m", "z": "m", "Rx": "rad", "Ry": "rad", "Rz": "rad"}
    frf = FRF(Po.f_hz, Po.H, input_units=("V",) * len(dofs),
              output_units=tuple(units[d] for d in dofs), noise_var=Po.noise_var,
              input_names=tuple(f"F_{d}" for d in dofs), output_names=tuple(dofs),
              meta={"source": "closed-loop experiment through the plant FMU",
                    "controller": f"diagonal C_exp at {cfg.fbw_hz:g} Hz",
                    "channels": cfg.channels})
    return frf, info


def experiment_frf(setup, cfg: ExperimentConfig, idx, *, input_gain: float = 1.0,
                   input_units=None, output_units=None, engine: str = "c", meta=None):
    """The FRF of the controlled coordinates ``idx`` from closed-loop experiments through
    the FMUs of ``setup`` (:func:`run_experiments`), in model units.

    The estimate is in loop units (V -> sensor units); dividing by ``input_gain`` (model
    input units per volt, e.g. the actuator constant N/V of a force-input model) gives the
    FRF of the design plant. Returns ``(FRF, info)``.
    """
    from rcrid.frf import FRF

    idx = list(idx)
    exp = run_experiments(setup, cfg, idx, engine=engine)
    Po = exp["estimate"].Po
    n = len(idx)
    frf = FRF(Po.f_hz, Po.H / input_gain,
              input_units=tuple(input_units) if input_units else ("V",) * n,
              output_units=tuple(output_units) if output_units else ("m",) * n,
              noise_var=Po.noise_var / input_gain**2,
              meta={"source": "closed-loop experiment through the plant FMU",
                    "channels": cfg.channels, **(meta or {})})
    res = exp["cosim"]
    return frf, {"experiments": exp["results"], "multisine": exp["multisine"],
                 "channels": cfg.channels, "steps": res.n_steps,
                 "realtime_factor_cpu": res.realtime_factor_cpu}
