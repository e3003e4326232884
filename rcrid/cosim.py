"""Fixed-step co-simulation of a discrete controller against a plant.

Three implementations of one signal flow live here or next to it:

* :func:`simulate_reference` -- pure Python/numpy: ZOH-discretized continuous
  plant plus a discrete controller stepper. It is the reference the others are
  tested against.
* :class:`CosimMaster` -- drives a controller FMU and a plant FMU (FMI 2.0 or
  3.0 co-simulation) through fmpy's low-level ``FMU2Slave``/``FMU3Slave`` classes,
  calling the FMI functions through their raw ctypes pointers with preallocated
  buffers.
* :mod:`codegen.cosimrunner` -- the same loop as a generated C program that
  dlopens both FMU binaries; bit-for-bit identical to :class:`CosimMaster`.

Signal flow at sample ``k`` (time ``t_k = k * Ts``, computed from the integer
``k``, never accumulated)::

    y_k    = plant output at t_k                      (n_out sensors)
    s_k    = y_k + w_k,  w_k = d_out_k + noise_k       (sensor disturbance + noise)
    s_k    = q * floor(s_k / q + 1/2)                  (optional quantization q)
    m_k    = Ty s_k                                    (controlled coordinates)
    u_k    = controller(r_k, m_k)                      (controller output)
    v_k    = Tu u_k                                    (actuator commands, before DAC)
    vs_k   = clamp(v_k, u_min, u_max)                  (DAC range, counted)
    plant input over [t_k, t_{k+1}) = g * vs_{k-1} + d_in_k,   vs_{-1} = 0

``g`` is a per-input gain after the DAC (e.g. an actuator constant in N/V when
the plant model's input is a force; 1 when the plant input is already in V).

**Computational delay.** The controller output computed at step ``k`` from the
measurement at ``t_k`` is applied to the plant at step ``k+1`` -- one full
sample, exactly as on the real-time target, where the DAC is written at the
start of the next interrupt. With ``Tu``/``Ty`` absent they are identities.
Matrix products with ``Tu``/``Ty`` inside the loop are evaluated as a fixed
sequence of multiply-adds over the nonzero entries (:class:`SparseMap`), in the
same order in Python and in C, so the two masters agree bit for bit.
"""

from __future__ import annotations

import ctypes
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rcrid.errors import InputError, RcridError, StabilityError
from rcrid.lti import ss_matrices as _plant_matrices
from rcrid.scenarios import Scenario, make_scenario

__all__ = [
    "LoopConfig",
    "SparseMap",
    "StateSpaceStepper",
    "CosimResult",
    "zoh",
    "simulate_reference",
    "closed_loop_poles",
    "check_stable",
    "quantize",
    "save_results",
    "load_results",
    "CosimError",
    "FMUInstance",
    "PlantPorts",
    "ControllerPorts",
    "CosimMaster",
    "CosimSetup",
    "make_setup",
    "reticle_setup",
    "scenario_from_study",
    "PLANT_FMU_U_MAX",
]


class CosimError(RcridError, RuntimeError):
    """An FMU call failed or the co-simulation was set up inconsistently."""


# ----------------------------------------------------------------------------------------------
# loop description


class SparseMap:
    """Matrix-vector product ``M x`` as a fixed list of multiply-adds.

    Row ``i`` is ``((j0, c0), (j1, c1), ...)`` over the nonzeros of ``M[i]`` in
    increasing ``j``; the product is ``s = c0*x[j0]; s = s + c1*x[j1]; ...``
    (an all-zero row gives ``0.0``). The C runner emits exactly this sequence.
    """

    def __init__(self, M: np.ndarray):
        M = np.asarray(M, dtype=float)
        if M.ndim != 2 or not np.all(np.isfinite(M)):
            raise InputError(f"map matrix must be a finite 2-D array, got shape {M.shape}")
        self.M = M
        self.rows: list[tuple[tuple[int, float], ...]] = [
            tuple((int(j), float(M[i, j])) for j in np.flatnonzero(M[i])) for i in range(M.shape[0])
        ]

    @property
    def shape(self) -> tuple[int, int]:
        return self.M.shape

    def apply(self, x) -> list[float]:
        out = []
        for row in self.rows:
            if not row:
                out.append(0.0)
                continue
            j, c = row[0]
            s = c * x[j]
            for j, c in row[1:]:
                s = s + c * x[j]
            out.append(s)
        return out

    def apply_array(self, X: np.ndarray) -> np.ndarray:
        """Apply to each row of ``X`` (N, n) with the same operation order, vectorized over N."""
        X = np.asarray(X, dtype=float)
        out = np.zeros((X.shape[0], len(self.rows)))
        for i, row in enumerate(self.rows):
            if not row:
                continue
            j, c = row[0]
            s = c * X[:, j]
            for j, c in row[1:]:
                s = s + c * X[:, j]
            out[:, i] = s
        return out


@dataclass
class LoopConfig:
    """Static description of the closed loop around the plant.

    Parameters
    ----------
    Ts : float
        Sample time in s.
    u_min, u_max : array (n_in,)
        DAC range of each plant input (V). Values outside are clamped and counted.
    Tu : array (n_in, n_act) or None
        Input transformation from controller outputs to plant inputs (None = identity).
    Ty : array (n_ref, n_out) or None
        Output transformation from sensors to controlled coordinates (None = identity).
    input_gain : float or array (n_in,)
        Gain from the DAC output to the plant input (1 = the plant input is the voltage).
    n_in, n_out : int
        Number of plant inputs and sensors.
    input_names, output_names, ref_names : list of str, optional
        Signal names for results and plots.
    """

    Ts: float
    n_in: int
    n_out: int
    u_min: np.ndarray | float = -10.0
    u_max: np.ndarray | float = 10.0
    Tu: np.ndarray | None = None
    Ty: np.ndarray | None = None
    input_gain: np.ndarray | float = 1.0
    input_names: list[str] = field(default_factory=list)
    output_names: list[str] = field(default_factory=list)
    ref_names: list[str] = field(default_factory=list)

    def __post_init__(self):
        if not (np.isfinite(self.Ts) and self.Ts > 0):
            raise InputError(f"Ts must be > 0, got {self.Ts}")
        self.u_min = np.broadcast_to(np.asarray(self.u_min, float), (self.n_in,)).copy()
        self.u_max = np.broadcast_to(np.asarray(self.u_max, float), (self.n_in,)).copy()
        self.input_gain = np.broadcast_to(np.asarray(self.input_gain, float), (self.n_in,)).copy()
        if not np.all(np.isfinite(self.input_gain)):
            raise InputError("input_gain must be finite")
        if np.any(self.u_min >= self.u_max):
            raise InputError("every u_min must be < u_max")
        if self.Tu is not None:
            self.Tu = np.asarray(self.Tu, float)
            if self.Tu.shape[0] != self.n_in:
                raise InputError(f"Tu has {self.Tu.shape[0]} rows, plant has {self.n_in} inputs")
        if self.Ty is not None:
            self.Ty = np.asarray(self.Ty, float)
            if self.Ty.shape[1] != self.n_out:
                raise InputError(
                    f"Ty has {self.Ty.shape[1]} columns, plant has {self.n_out} outputs"
                )
        if not self.input_names:
            self.input_names = [f"u{i + 1}" for i in range(self.n_in)]
        if not self.output_names:
            self.output_names = [f"y{i + 1}" for i in range(self.n_out)]
        if not self.ref_names:
            self.ref_names = [f"r{i + 1}" for i in range(self.n_ref)]

    @property
    def n_act(self) -> int:
        """Number of controller outputs."""
        return self.n_in if self.Tu is None else self.Tu.shape[1]

    @property
    def n_ref(self) -> int:
        """Number of controlled coordinates (references = controller measurements)."""
        return self.n_out if self.Ty is None else self.Ty.shape[0]

    def tu_map(self) -> SparseMap | None:
        return None if self.Tu is None else SparseMap(self.Tu)

    def ty_map(self) -> SparseMap | None:
        return None if self.Ty is None else SparseMap(self.Ty)

    def check_scenario(self, sc: Scenario) -> None:
        if abs(sc.Ts - self.Ts) > 1e-15 * self.Ts:
            raise InputError(f"scenario Ts {sc.Ts} differs from loop Ts {self.Ts}")
        exp = {"r": self.n_ref, "d_in": self.n_in, "d_out": self.n_out}
        got = {"r": sc.n_ref, "d_in": sc.n_in, "d_out": sc.n_out}
        if exp != got:
            raise InputError(f"scenario channel counts {got} do not match the loop {exp}")


def quantize(x: float, q: float) -> float:
    """Round to the nearest multiple of ``q`` (halves up): ``q * floor(x/q + 0.5)``."""
    return q * math.floor(x / q + 0.5)


# ----------------------------------------------------------------------------------------------
# pure-Python reference


def zoh(A: np.ndarray, B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretization ``(Ad, Bd)`` of ``dx/dt = A x + B u`` with step ``h``.

    The same computation the plant FMU is built with
    (:func:`codegen.plantfmu.zoh_matrices`: one matrix exponential of
    ``[[A, B], [0, 0]] * h``), so the reference and the FMU integrate identically.
    """
    from rcrid.codegen.plantfmu import zoh_matrices

    A = np.atleast_2d(np.asarray(A, float))
    return zoh_matrices(A, np.asarray(B, float).reshape(A.shape[0], -1), h)


class StateSpaceStepper:
    """Discrete state-space controller ``u = C x + D e``, ``x+ = A x + B e``, ``e = r - y``.

    A minimal reference stepper (no anti-windup; output optionally clamped) used
    when no controller-specific stepper is supplied. Objects with the same
    ``step(r, y) -> u`` / ``reset()`` interface (e.g. the code generator's
    reference stepper with its anti-windup semantics) can be used instead.

    Parameters
    ----------
    sys : python-control StateSpace (discrete) or tuple (A, B, C, D)
    u_min, u_max : float or array, optional
        Output clamp.
    """

    def __init__(self, sys, u_min=None, u_max=None):
        if isinstance(sys, tuple):
            A, B, C, D = (np.atleast_2d(np.asarray(m, float)) for m in sys)
        else:
            A, B, C, D = (np.atleast_2d(np.asarray(m, float)) for m in (sys.A, sys.B, sys.C, sys.D))
        self.A, self.B, self.C, self.D = A, B, C, D
        self.n_ref = B.shape[1]
        self.n_act = C.shape[0]
        def lim(x):
            return None if x is None else np.broadcast_to(np.asarray(x, float), (self.n_act,))

        self.u_min, self.u_max = lim(u_min), lim(u_max)
        self.x = np.zeros(A.shape[0])

    def reset(self) -> None:
        self.x = np.zeros(self.A.shape[0])

    def step(self, r, y) -> np.ndarray:
        e = np.asarray(r, float) - np.asarray(y, float)
        u = self.C @ self.x + self.D @ e
        self.x = self.A @ self.x + self.B @ e
        if self.u_min is not None:
            u = np.maximum(u, self.u_min)
        if self.u_max is not None:
            u = np.minimum(u, self.u_max)
        return u


def simulate_reference(
    plant,
    controller,
    scenario: Scenario,
    loop: LoopConfig,
    *,
    x0: np.ndarray | None = None,
    substeps: int = 1,
) -> CosimResult:
    """Pure-Python discrete closed loop (the reference of every co-simulation test).

    Parameters
    ----------
    plant : python-control StateSpace, continuous
        Plant from the plant inputs (after the DAC) to the sensors, ``n_out x n_in``.
        It is discretized exactly (ZOH) with internal step ``Ts / substeps``.
    controller : object with ``step(r, y) -> u`` and ``reset()``
        Discrete controller stepper at ``Ts`` (e.g. :class:`StateSpaceStepper`).
    scenario : Scenario
    loop : LoopConfig
    x0 : array (nx,), optional
        Initial plant state.
    substeps : int
        Internal ZOH steps per sample (the plant FMU's ``Ts / h``).

    Returns
    -------
    CosimResult
    """
    loop.check_scenario(scenario)
    A, B, C, D = _plant_matrices(plant)
    if C.shape[0] != loop.n_out or B.shape[1] != loop.n_in:
        raise InputError(
            f"plant is {C.shape[0]}x{B.shape[1]}, loop expects {loop.n_out}x{loop.n_in}"
        )
    Ad, Bd = zoh(A, B, loop.Ts / substeps)
    x = np.zeros(A.shape[0]) if x0 is None else np.asarray(x0, float).copy()
    controller.reset()
    N = scenario.n_steps
    w = scenario.d_out + scenario.noise
    q = scenario.quant
    Tu = loop.Tu
    Ty = loop.Ty
    Y = np.empty((N, loop.n_out))
    M = np.empty((N, loop.n_ref))
    U = np.empty((N, loop.n_act))
    V = np.empty((N, loop.n_in))
    hold = np.zeros(loop.n_in)
    gain = loop.input_gain
    u_prev_in = np.zeros(loop.n_in)
    t0 = time.perf_counter()
    c0 = time.process_time()
    for k in range(N):
        y = C @ x + D @ u_prev_in
        s = y + w[k]
        if q > 0:
            s = q * np.floor(s / q + 0.5)
        m = s if Ty is None else Ty @ s
        out = controller.step(scenario.r[k], m)
        u = np.asarray(out[0] if isinstance(out, tuple) else out, float).reshape(-1)
        v = u if Tu is None else Tu @ u
        vs = np.minimum(np.maximum(v, loop.u_min), loop.u_max)
        u_in = gain * hold + scenario.d_in[k]
        for _ in range(substeps):
            x = Ad @ x + Bd @ u_in
        u_prev_in = u_in
        hold = vs
        Y[k], M[k], U[k], V[k] = y, m, u, v
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0
    return CosimResult.from_raw(scenario, loop, Y, M, U, V, wall_time=wall, cpu_time=cpu,
                                engine="reference")


def closed_loop_poles(plant, ctrl_d, loop: LoopConfig) -> np.ndarray:
    """Poles of the linear (unsaturated) sampled loop including the one-sample delay.

    State ``[x_plant (ZOH), x_ctrl, hold]``; the plant feedthrough must be zero.
    Raises :class:`StabilityError` never; returns the eigenvalues (z-plane).
    """
    A, B, C, D = _plant_matrices(plant)
    if np.any(D != 0):
        raise InputError("closed_loop_poles assumes a strictly proper plant (D = 0)")
    Ad, Bd = zoh(A, B, loop.Ts)
    Ac, Bc, Cc, Dc = _plant_matrices(ctrl_d)
    Tu = np.eye(loop.n_in) if loop.Tu is None else loop.Tu
    Ty = np.eye(loop.n_out) if loop.Ty is None else loop.Ty
    n, nc, ni = Ad.shape[0], Ac.shape[0], loop.n_in
    # e = -Ty C x ; u = Cc xc + Dc e ; hold+ = Tu u
    F = np.zeros((n + nc + ni, n + nc + ni))
    F[:n, :n] = Ad
    F[:n, n + nc:] = Bd * loop.input_gain
    F[n:n + nc, :n] = -Bc @ Ty @ C
    F[n:n + nc, n:n + nc] = Ac
    F[n + nc:, :n] = -Tu @ Dc @ Ty @ C
    F[n + nc:, n:n + nc] = Tu @ Cc
    return np.linalg.eigvals(F)


def check_stable(plant, ctrl_d, loop: LoopConfig, margin: float = 0.0) -> float:
    """Spectral radius of the sampled loop; raise :class:`StabilityError` if >= 1 - margin."""
    rho = float(np.max(np.abs(closed_loop_poles(plant, ctrl_d, loop))))
    if rho >= 1.0 - margin:
        raise StabilityError(
            f"sampled closed loop (with one sample delay) is unstable: spectral radius {rho:.6f}; "
            "lower the controller bandwidth or check the plant/controller units"
        )
    return rho


# ----------------------------------------------------------------------------------------------
# results


@dataclass
class CosimResult:
    """Logged signals of one co-simulation run (all arrays have N rows, ``t = k*Ts``).

    Raw signals (logged inside the loop): ``y`` (N, n_out) sensors at ``t_k``;
    ``m`` (N, n_ref) controller measurement; ``u`` (N, n_act) controller output;
    ``v`` (N, n_in) actuator command before the DAC clamp.
    Derived: ``r``, ``e = r - y_dof`` (true tracking error, ``y_dof = Ty y``),
    ``v_dac`` (clamped), ``sat`` (bool: command at or beyond the DAC range; a command
    clamped upstream by the controller's own limits sits exactly at the limit and is
    counted too), ``u_plant`` (input applied
    to the plant over [t_k, t_{k+1}) = ``v_dac[k-1] + d_in[k]``).
    """

    t: np.ndarray
    r: np.ndarray
    y: np.ndarray
    m: np.ndarray
    u: np.ndarray
    v: np.ndarray
    v_dac: np.ndarray
    sat: np.ndarray
    u_plant: np.ndarray
    y_dof: np.ndarray
    e: np.ndarray
    Ts: float
    engine: str
    wall_time: float
    cpu_time: float
    input_names: list[str]
    output_names: list[str]
    ref_names: list[str]
    meta: dict = field(default_factory=dict)

    @classmethod
    def from_raw(cls, sc: Scenario, loop: LoopConfig, Y, M, U, V, *, wall_time: float,
                 engine: str, cpu_time: float = float("nan"),
                 meta: dict | None = None) -> CosimResult:
        Y, M, U, V = (np.ascontiguousarray(a, dtype=float) for a in (Y, M, U, V))
        v_dac = np.minimum(np.maximum(V, loop.u_min), loop.u_max)
        # at or beyond a limit: a command clamped upstream (the controller's own clamp with
        # anti-windup) sits exactly at the limit and is counted as well
        sat = (V <= loop.u_min) | (V >= loop.u_max)
        hold = np.vstack([np.zeros((1, loop.n_in)), v_dac[:-1]])
        u_plant = loop.input_gain * hold + sc.d_in
        tymap = loop.ty_map()
        y_dof = Y.copy() if tymap is None else tymap.apply_array(Y)
        e = sc.r - y_dof
        md = {"scenario": sc.name, "scenario_meta": sc.meta, "n_steps": sc.n_steps,
              "u_min": loop.u_min.tolist(), "u_max": loop.u_max.tolist(),
              "delay_samples": 1}
        md.update(meta or {})
        return cls(t=sc.t, r=sc.r.copy(), y=Y, m=M, u=U, v=V, v_dac=v_dac, sat=sat,
                   u_plant=u_plant, y_dof=y_dof, e=e, Ts=sc.Ts, engine=engine,
                   wall_time=float(wall_time), cpu_time=float(cpu_time),
                   input_names=list(loop.input_names),
                   output_names=list(loop.output_names), ref_names=list(loop.ref_names),
                   meta=md)

    @property
    def n_steps(self) -> int:
        return self.t.shape[0]

    @property
    def sim_time(self) -> float:
        return self.n_steps * self.Ts

    @property
    def realtime_factor(self) -> float:
        """Simulated time / wall-clock time of the stepping loop."""
        return self.sim_time / self.wall_time if self.wall_time > 0 else float("inf")

    @property
    def realtime_factor_cpu(self) -> float:
        """Simulated time / CPU time of the stepping loop (insensitive to a loaded machine)."""
        return self.sim_time / self.cpu_time if self.cpu_time > 0 else float("inf")

    def summary(self) -> dict:
        """RMS and peak tracking error per controlled coordinate, saturation count per input."""
        e = self.e
        return {
            "engine": self.engine,
            "n_steps": self.n_steps,
            "Ts": self.Ts,
            "sim_time_s": self.sim_time,
            "wall_time_s": self.wall_time,
            "realtime_factor": self.realtime_factor,
            "cpu_time_s": self.cpu_time,
            "realtime_factor_cpu": self.realtime_factor_cpu,
            "rms_error": _named(self.ref_names, np.sqrt(np.mean(e**2, axis=0))),
            "peak_error": _named(self.ref_names, np.max(np.abs(e), axis=0)),
            "saturation_count": _named(self.input_names, self.sat.sum(axis=0).astype(int)),
            "saturation_total": int(self.sat.sum()),
            "peak_command": _named(self.input_names, np.max(np.abs(self.v), axis=0)),
        }

    ARRAYS = ("t", "r", "y", "m", "u", "v", "v_dac", "sat", "u_plant", "y_dof", "e")


def _named(names, values) -> dict:
    return dict(zip(names, np.asarray(values).tolist(), strict=True))


def save_results(res: CosimResult, out_dir: str | Path, *, plots: bool = True,
                 csv_max_rows: int = 200_000, prefix: str = "cosim",
                 figures_dir: str | Path | None = None) -> dict[str, Path]:
    """Write ``<prefix>.npz``, ``<prefix>.csv``, ``<prefix>_summary.json`` and PNG plots.

    The CSV has one row per sample (decimated evenly to at most ``csv_max_rows``
    rows for long runs; the decimation factor is written in the summary). Plots go to
    ``figures_dir`` (default ``out_dir``).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    fig_out = out if figures_dir is None else Path(figures_dir)
    fig_out.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {}
    arrays = {k: getattr(res, k) for k in CosimResult.ARRAYS}
    p = out / f"{prefix}.npz"
    np.savez(p, Ts=np.float64(res.Ts), input_names=np.array(res.input_names),
             output_names=np.array(res.output_names), ref_names=np.array(res.ref_names),
             engine=np.array(res.engine), **arrays)
    paths["npz"] = p
    dec = max(1, -(-res.n_steps // csv_max_rows))
    cols = [("t", res.t[:, None], ["t"])]
    cols += [("r", res.r, [f"r_{n}" for n in res.ref_names])]
    cols += [("e", res.e, [f"e_{n}" for n in res.ref_names])]
    cols += [("y", res.y, [f"y_{n}" for n in res.output_names])]
    cols += [("u", res.u, [f"u_ctrl{i + 1}" for i in range(res.u.shape[1])])]
    cols += [("v", res.v, [f"v_{n}" for n in res.input_names])]
    cols += [("v_dac", res.v_dac, [f"dac_{n}" for n in res.input_names])]
    cols += [("sat", res.sat.astype(float), [f"sat_{n}" for n in res.input_names])]
    data = np.hstack([c[1] for c in cols])[::dec]
    header = ",".join(h for c in cols for h in c[2])
    p = out / f"{prefix}.csv"
    np.savetxt(p, data, delimiter=",", header=header, comments="", fmt="%.17g")
    paths["csv"] = p
    summ = res.summary()
    summ["csv_decimation"] = dec
    summ["meta"] = _jsonable(res.meta)
    p = out / f"{prefix}_summary.json"
    p.write_text(json.dumps(summ, indent=2))
    paths["summary"] = p
    if plots:
        paths.update(_plots(res, fig_out, prefix))
    return paths


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def _plots(res: CosimResult, out: Path, prefix: str) -> dict[str, Path]:
    # object API: no pyplot state, the user's backend is left as it is
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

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


def load_results(path: str | Path) -> dict[str, np.ndarray]:
    """Load a ``cosim.npz`` into a dict of arrays."""
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}



# ----------------------------------------------------------------------------------------------
# FMU master


class FMUInstance:
    """One co-simulation FMU instance (FMI 2.0 or 3.0) on fmpy's low-level classes.

    The FMU is extracted, instantiated, given ``start`` values (parameters) in
    initialization mode and brought into step mode. The hot-path calls
    (``get``/``set``/``doStep``) bypass fmpy's Python wrappers and use the
    raw ctypes function pointers fmpy loaded, with preallocated buffers.

    Parameters
    ----------
    path : str or Path
        The ``.fmu`` file.
    instance_name : str
    start : dict name -> float, optional
        Values set in initialization mode (parameters, initial inputs).
    """

    def __init__(self, path, instance_name: str, start: dict | None = None):
        import tempfile

        import fmpy
        from fmpy.fmi2 import FMU2Slave
        from fmpy.fmi3 import FMU3Slave

        self.path = Path(path)
        if not self.path.is_file():
            raise InputError(f"FMU not found: {self.path} (run `rcrid build-fmus`?)")
        self.md = fmpy.read_model_description(str(self.path))
        if self.md.coSimulation is None:
            raise InputError(f"{self.path.name} has no co-simulation interface")
        self.version = int(self.md.fmiVersion.split(".")[0])
        self._tmp = tempfile.TemporaryDirectory(prefix="rcrid-fmu-")
        self.unzip_dir = fmpy.extract(str(self.path), unzipdir=self._tmp.name)
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.model_identifier = self.md.coSimulation.modelIdentifier
        guid = self.md.guid if self.version == 2 else self.md.instantiationToken
        self.guid = guid
        kw = dict(guid=guid, unzipDirectory=self.unzip_dir, modelIdentifier=self.model_identifier,
                  instanceName=instance_name)
        if self.version == 2:
            self.fmu = FMU2Slave(**kw)
            self.fmu.instantiate()
            self.fmu.setupExperiment(startTime=0.0)
            self.fmu.enterInitializationMode()
        elif self.version == 3:
            self.fmu = FMU3Slave(**kw)
            self.fmu.instantiate()
            self.fmu.enterInitializationMode(startTime=0.0)
        else:
            raise InputError(f"{self.path.name}: FMI version {self.md.fmiVersion} not supported")
        for name, val in (start or {}).items():
            self.fmu.setReal([self.vr(name)], [float(val)]) if self.version == 2 else \
                self.fmu.setFloat64([self.vr(name)], [float(val)])
        self.fmu.exitInitializationMode()
        self.component = self.fmu.component
        # Hot-path functions: fresh ctypes function pointers into the same loaded library
        # (dlopen of the same path returns the same handle) *without* argtypes, called with
        # ready-made ctypes objects -- about twice as fast as fmpy's argtype-converting
        # pointers, which stay untouched for fmpy's own calls.
        self._lib = ctypes.CDLL(self.fmu.dll._name)
        self._c = ctypes.c_void_p(self.component)

        def raw(name):
            fn = self._lib[name]
            fn.restype = ctypes.c_int
            fn.argtypes = None
            return fn

        if self.version == 2:
            self._raw_get = raw("fmi2GetReal")
            self._raw_set = raw("fmi2SetReal")
            self._raw_step = raw("fmi2DoStep")
        else:
            self._raw_get = raw("fmi3GetFloat64")
            self._raw_set = raw("fmi3SetFloat64")
            self._raw_step = raw("fmi3DoStep")
            self._ev = ctypes.c_bool(False)
            self._term = ctypes.c_bool(False)
            self._early = ctypes.c_bool(False)
            self._last = ctypes.c_double(0.0)
        self._closed = False

    @property
    def binary_path(self) -> Path:
        plat = "linux64" if self.version == 2 else "x86_64-linux"
        return Path(self.unzip_dir) / "binaries" / plat / f"{self.model_identifier}.so"

    def vr(self, name: str) -> int:
        try:
            return int(self.vars[name].valueReference)
        except KeyError:
            raise InputError(
                f"{self.path.name} has no variable {name!r}; it has "
                f"{sorted(self.vars)[:40]}"
            ) from None

    def names(self, causality: str) -> list[str]:
        return [v.name for v in self.md.modelVariables if v.causality == causality]

    def getter(self, names: list[str]):
        """Return ``(buffer, call)``; ``call()`` fills ``buffer`` and returns the FMI status."""
        n = len(names)
        vrs = (ctypes.c_uint32 * n)(*[self.vr(nm) for nm in names])
        buf = (ctypes.c_double * n)()
        f, c, nn = self._raw_get, self._c, ctypes.c_size_t(n)
        if self.version == 2:
            return buf, (lambda: f(c, vrs, nn, buf))
        return buf, (lambda: f(c, vrs, nn, buf, nn))

    def setter(self, names: list[str]):
        """Return ``(buffer, call)``; ``call()`` writes ``buffer`` to the FMU."""
        n = len(names)
        vrs = (ctypes.c_uint32 * n)(*[self.vr(nm) for nm in names])
        buf = (ctypes.c_double * n)()
        f, c, nn = self._raw_set, self._c, ctypes.c_size_t(n)
        if self.version == 2:
            return buf, (lambda: f(c, vrs, nn, buf))
        return buf, (lambda: f(c, vrs, nn, buf, nn))

    def stepper(self):
        """Return ``step(t, h) -> status``."""
        f, c = self._raw_step, self._c
        tt, hh = ctypes.c_double(0.0), ctypes.c_double(0.0)
        if self.version == 2:
            yes = ctypes.c_int(1)

            def step2(t, h):
                tt.value = t
                hh.value = h
                return f(c, tt, hh, yes)

            return step2
        yes3 = ctypes.c_bool(True)
        ev, term, early, last = (ctypes.byref(x) for x in (self._ev, self._term, self._early,
                                                          self._last))

        def step3(t, h):
            tt.value = t
            hh.value = h
            return f(c, tt, hh, yes3, ev, term, early, last)

        return step3

    def get_values(self, names: list[str]) -> list[float]:
        buf, call = self.getter(names)
        st = call()
        if st > 1:
            raise CosimError(f"{self.path.name}: get of {names} failed with status {st}")
        return list(buf)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self.fmu.terminate()
        except Exception:  # noqa: BLE001 - an FMU in error state may refuse terminate
            pass
        try:
            self.fmu.freeInstance()
        finally:
            self._tmp.cleanup()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


@dataclass
class PlantPorts:
    """Variable names of the plant FMU used by the loop (in signal order)."""

    inputs: list[str]
    outputs: list[str]
    start: dict = field(default_factory=dict)


@dataclass
class ControllerPorts:
    """Variable names of the controller FMU: references, measurements, outputs."""

    ref: list[str]
    meas: list[str]
    out: list[str]
    start: dict = field(default_factory=dict)


class CosimMaster:
    """Fixed-step master for a controller FMU and a plant FMU (see the module docstring).

    Parameters
    ----------
    controller_fmu, plant_fmu : path
        Co-simulation FMUs (FMI 2.0 or 3.0, need not be the same version).
    loop : LoopConfig
    controller_ports : ControllerPorts
    plant_ports : PlantPorts
    """

    def __init__(self, controller_fmu, plant_fmu, loop: LoopConfig,
                 controller_ports: ControllerPorts, plant_ports: PlantPorts):
        self.controller_fmu = Path(controller_fmu)
        self.plant_fmu = Path(plant_fmu)
        self.loop = loop
        self.cports = controller_ports
        self.pports = plant_ports
        if len(plant_ports.inputs) != loop.n_in or len(plant_ports.outputs) != loop.n_out:
            raise InputError(
                f"plant ports {len(plant_ports.inputs)} in / {len(plant_ports.outputs)} out do "
                f"not match the loop ({loop.n_in} in / {loop.n_out} out)"
            )
        if len(controller_ports.out) != loop.n_act or len(controller_ports.meas) != loop.n_ref:
            raise InputError(
                f"controller ports {len(controller_ports.meas)} meas / {len(controller_ports.out)}"
                f" out do not match the loop ({loop.n_ref} / {loop.n_act})"
            )
        if controller_ports.ref and len(controller_ports.ref) != loop.n_ref:
            raise InputError("controller reference ports must match the number of references")

    def open(self) -> tuple[FMUInstance, FMUInstance]:
        ctrl = FMUInstance(self.controller_fmu, "controller", self.cports.start)
        try:
            plant = FMUInstance(self.plant_fmu, "plant", self.pports.start)
        except Exception:
            ctrl.close()
            raise
        return ctrl, plant

    def run(self, scenario: Scenario, *, log: bool = True, mode: str = "full") -> CosimResult:
        """Run the scenario from fresh FMU instances.

        Parameters
        ----------
        scenario : Scenario
        log : bool
            Log the signals (False only for overhead measurements; the result then
            holds zeros).
        mode : {"full", "calls"}
            ``"calls"`` performs only the FMU calls with the same buffers and no
            signal processing (overhead breakdown in the benchmark).
        """
        self.loop.check_scenario(scenario)
        ctrl, plant = self.open()
        try:
            t0 = time.perf_counter()
            c0 = time.process_time()
            raw = self._loop(ctrl, plant, scenario, log=log, mode=mode)
            wall = time.perf_counter() - t0
            cpu = time.process_time() - c0
        finally:
            ctrl.close()
            plant.close()
        meta = {"controller_fmu": str(self.controller_fmu), "plant_fmu": str(self.plant_fmu),
                "fmi_versions": [ctrl.version, plant.version]}
        return CosimResult.from_raw(scenario, self.loop, *raw, wall_time=wall, cpu_time=cpu,
                                    engine="python-master", meta=meta)

    def _loop(self, ctrl: FMUInstance, plant: FMUInstance, sc: Scenario, *, log: bool,
              mode: str):
        loop = self.loop
        N, Ts = sc.n_steps, loop.Ts
        n_in, n_out, n_ref, n_act = loop.n_in, loop.n_out, loop.n_ref, loop.n_act
        ybuf, pget = plant.getter(self.pports.outputs)
        pin, pset = plant.setter(self.pports.inputs)
        pstep = plant.stepper()
        cin_names = list(self.cports.ref) + list(self.cports.meas)
        cin, cset = ctrl.setter(cin_names)
        ubuf, cget = ctrl.getter(self.cports.out)
        cstep = ctrl.stepper()
        has_ref = bool(self.cports.ref)
        off = n_ref if has_ref else 0
        w = (sc.d_out + sc.noise).tolist()
        r = sc.r.tolist()
        d_in = sc.d_in.tolist()
        q = sc.quant
        lo = loop.u_min.tolist()
        hi = loop.u_max.tolist()
        gain = loop.input_gain.tolist()
        tymap, tumap = loop.ty_map(), loop.tu_map()
        Y, M, U, V = [], [], [], []
        hold = [0.0] * n_in
        rng_out, rng_in, rng_ref, rng_act = range(n_out), range(n_in), range(n_ref), range(n_act)
        floor = math.floor
        if mode == "calls":
            for k in range(N):
                t = k * Ts
                st = pget() | cset() | cstep(t, Ts) | cget() | pset() | pstep(t, Ts)
                if st > 1:
                    self._fail(ctrl, plant, k)
            Z = np.zeros
            return Z((N, n_out)), Z((N, n_ref)), Z((N, n_act)), Z((N, n_in))
        siso = n_in == n_out == n_ref == n_act == 1 and tymap is None and tumap is None
        if siso:
            lo0, hi0 = lo[0], hi[0]
            g0 = gain[0]
            h0 = 0.0
            for k in range(N):
                t = k * Ts
                st = pget()
                y = ybuf[0]
                s = y + w[k][0]
                if q > 0.0:
                    s = q * floor(s / q + 0.5)
                if has_ref:
                    cin[0] = r[k][0]
                    cin[1] = s
                else:
                    cin[0] = s
                st |= cset() | cstep(t, Ts) | cget()
                u = ubuf[0]
                pin[0] = g0 * h0 + d_in[k][0]
                st |= pset() | pstep(t, Ts)
                if st > 1:
                    self._fail(ctrl, plant, k)
                h0 = hi0 if u > hi0 else (lo0 if u < lo0 else u)
                if log:
                    Y.append(y)
                    M.append(s)
                    U.append(u)
            if not log:
                Z = np.zeros
                return Z((N, 1)), Z((N, 1)), Z((N, 1)), Z((N, 1))
            Ya = np.array(Y)[:, None]
            Ua = np.array(U)[:, None]
            return Ya, np.array(M)[:, None], Ua, Ua.copy()
        for k in range(N):
            t = k * Ts
            st = pget()
            y = ybuf[:]
            wk = w[k]
            s = [y[i] + wk[i] for i in rng_out]
            if q > 0.0:
                s = [q * floor(x / q + 0.5) for x in s]
            m = s if tymap is None else tymap.apply(s)
            if has_ref:
                rk = r[k]
                for i in rng_ref:
                    cin[i] = rk[i]
            for i in rng_ref:
                cin[off + i] = m[i]
            st |= cset() | cstep(t, Ts) | cget()
            u = ubuf[:]
            v = u if tumap is None else tumap.apply(u)
            dk = d_in[k]
            for i in rng_in:
                pin[i] = gain[i] * hold[i] + dk[i]
            st |= pset() | pstep(t, Ts)
            if st > 1:
                self._fail(ctrl, plant, k)
            hold = [hi[i] if v[i] > hi[i] else (lo[i] if v[i] < lo[i] else v[i]) for i in rng_in]
            if log:
                Y.append(y)
                M.append(m)
                U.append(u)
                V.append(v)
        _ = rng_act
        if not log:
            Z = np.zeros
            return Z((N, n_out)), Z((N, n_ref)), Z((N, n_act)), Z((N, n_in))
        return np.array(Y), np.array(M), np.array(U), np.array(V)

    @staticmethod
    def _fail(ctrl: FMUInstance, plant: FMUInstance, k: int):
        raise CosimError(
            f"an FMI call failed at step {k} (t = {k} * Ts); see the FMU log messages above "
            f"(controller {ctrl.path.name}, plant {plant.path.name})"
        )


# ----------------------------------------------------------------------------------------------
# setups: plant FMU + controller FMU + loop for a plant kind


#: value of the plant FMU's internal clamp parameter ``u_max`` in co-simulation: the DAC
#: clamp lives in the master (counted there), and the input disturbance -- a force acting
#: on the mechanics, not a voltage through the amplifier -- must not be clipped by it
PLANT_FMU_U_MAX = 1e9


@dataclass
class CosimSetup:
    """Everything needed to run one loop with FMUs and with the reference.

    Attributes
    ----------
    loop : LoopConfig
    plant_ss : StateSpace
        Continuous plant from the plant-FMU inputs (V) to its sensors (m), i.e. the model
        the plant FMU integrates (including its force constant).
    controller_fmus, plant_fmus : dict FMI version -> Path
    controller_ports, plant_ports : ControllerPorts, PlantPorts
    realization : codegen.realization.DeltaRealization
        The realized discrete controller inside the controller FMU.
    model_input_per_volt : ndarray (n_in,)
        Plant-model input units (N for the three-mass system, V for the reticle stage) per
        FMU input volt; converts an input disturbance given in model units to FMU units.
    info : dict
    channel_index : list of int or None
        Controlled coordinate of each designed channel (``cosim.move_channel`` indexes
        it), or None when the design covers every coordinate.
    """

    loop: LoopConfig
    plant_ss: object
    controller_fmus: dict
    plant_fmus: dict
    controller_ports: ControllerPorts
    plant_ports: PlantPorts
    realization: object
    model_input_per_volt: np.ndarray
    info: dict = field(default_factory=dict)
    channel_index: list[int] | None = None

    def reference_stepper(self):
        from rcrid.codegen.realization import ReferenceStepper

        return ReferenceStepper(self.realization)

    def reference(self, scenario: Scenario) -> CosimResult:
        """Pure-Python reference run of ``scenario``."""
        return simulate_reference(self.plant_ss, self.reference_stepper(), scenario, self.loop)

    def master(self, fmi_version: int = 2, plant_fmi_version: int | None = None) -> CosimMaster:
        pv = fmi_version if plant_fmi_version is None else plant_fmi_version
        return CosimMaster(self.controller_fmus[fmi_version], self.plant_fmus[pv], self.loop,
                           self.controller_ports, self.plant_ports)

    def runner(self, fmi_version: int = 2, plant_fmi_version: int | None = None,
               build_dir: Path | None = None):
        from rcrid.codegen.cosimrunner import CompiledRunner

        pv = fmi_version if plant_fmi_version is None else plant_fmi_version
        return CompiledRunner(self.controller_fmus[fmi_version], self.plant_fmus[pv], self.loop,
                              self.controller_ports, self.plant_ports, build_dir=build_dir)

    def run(self, scenario: Scenario, engine: str = "c", fmi_version: int = 2) -> CosimResult:
        """Run with ``engine`` in {"c", "python", "reference"}."""
        if engine == "c":
            return self.runner(fmi_version).run(scenario)
        if engine == "python":
            return self.master(fmi_version).run(scenario)
        if engine == "reference":
            return self.reference(scenario)
        raise InputError(f"engine must be 'c', 'python' or 'reference', got {engine!r}")


def make_setup(model, controller, workdir: str | Path, *, fs_hz: float = 10000.0,
               u_min: float = -10.0, u_max: float = 10.0, ctrl_limit: float | None = None,
               method: str = "tustin", prewarp_hz: float | None = None,
               name: str = "ctrl", k_act: float | None = None, Tu=None,
               versions=(2, 3), plant_fmus: dict | None = None,
               codegen_options: dict | None = None) -> CosimSetup:
    """Build the plant FMUs and the controller FMUs for ``controller`` in ``workdir``.

    Parameters
    ----------
    model : codegen.plantfmu.PlantModel
        The plant the plant FMU integrates (FMU inputs in V).
    controller : StateSpace (continuous) or codegen DiscreteController / DeltaRealization
        Controller from the errors ``e = r - m`` (controlled coordinates) to the controller
        outputs in V: the plant input for the three-mass system, the decoupled (Tu) input
        for the reticle stage. A continuous one is discretized at ``fs_hz`` (Tustin,
        prewarped at the loop crossover unless ``prewarp_hz`` is given).
    workdir : path
        Where the C sources and FMUs go.
    u_min, u_max : float
        DAC range per plant input (V).
    ctrl_limit : float, optional
        Output limit of the controller core. Default: the DAC range when the controller
        drives the plant inputs directly (SISO), else ``1e3`` (the decoupled commands are
        mapped by Tu before the DAC, which is the physical limit).
    k_act : float, optional
        Replaces the model's actuator constant (N/V).
    Tu : ndarray (n_in, n_act), optional
        Input decoupling: controller outputs -> plant inputs (with ``model.Ty`` the
        controller sees the decoupled coordinates).
    plant_fmus : dict, optional
        Reuse already built plant FMUs (FMI version -> path).
    codegen_options : dict, optional
        Extra keyword arguments of :func:`codegen.csource.generate_c` (precision, fault
        policy, provenance).
    """
    import control

    from rcrid.codegen.controllerfmu import build_controller_fmus, controller_variable_names
    from rcrid.codegen.csource import generate_c
    from rcrid.codegen.discretize import DiscreteController as CGDiscrete
    from rcrid.codegen.discretize import discretize
    from rcrid.codegen.plantfmu import build_plant_fmus, plant_variable_names
    from rcrid.codegen.realization import DeltaRealization

    work = Path(workdir)
    work.mkdir(parents=True, exist_ok=True)
    import dataclasses

    if k_act is not None:
        model = dataclasses.replace(model, k_act=float(k_act))
    Tu = None if Tu is None else np.asarray(Tu, float)
    Ty = model.Ty
    gain = model.input_gain
    plant_ss = control.ss(model.A, model.B * gain, model.C, model.D)
    if Ty is not None and Tu is not None:
        design_plant = control.ss(model.A, model.B * gain @ Tu, Ty @ model.C,
                                  Ty @ model.D @ Tu)
    else:
        design_plant = plant_ss
    ts = 1.0 / fs_hz
    if isinstance(controller, control.StateSpace) and not controller.isdtime():
        dctrl = discretize(controller, fs_hz, method,
                           prewarp_hz=prewarp_hz,
                           plant=design_plant if prewarp_hz is None else None)
    elif isinstance(controller, CGDiscrete | DeltaRealization | control.StateSpace):
        dctrl = controller
    else:
        raise InputError(f"cannot co-simulate a controller of type {type(controller).__name__}")
    lim = ctrl_limit if ctrl_limit is not None else (u_max if Tu is None else 1e3)
    lo = u_min if (ctrl_limit is None and Tu is None) else -lim
    csrc = generate_c(dctrl, name, work / "controller", u_min=lo, u_max=lim,
                      **(codegen_options or {}))
    cfmus = build_controller_fmus(csrc, work / "controller", versions=versions)
    if plant_fmus is None:
        plant_fmus = build_plant_fmus(model, work / "plant", step=ts, versions=versions)
    real = csrc.realization
    cn = controller_variable_names(real)
    pn = plant_variable_names(model)
    loop = LoopConfig(Ts=ts, n_in=len(pn["inputs"]), n_out=len(pn["outputs"]), u_min=u_min,
                      u_max=u_max, Tu=Tu, Ty=Ty, input_gain=1.0,
                      input_names=list(pn["inputs"]), output_names=list(pn["outputs"]),
                      ref_names=[q for q in pn["decoupled"]] if Ty is not None
                      else list(model.output_names))
    if abs(real.ts - ts) > 1e-12 * ts:
        raise InputError(f"controller sample time {real.ts} differs from 1/fs_hz = {ts}")
    return CosimSetup(
        loop=loop,
        plant_ss=plant_ss,
        controller_fmus=cfmus,
        plant_fmus=plant_fmus,
        controller_ports=ControllerPorts(ref=cn["ref"], meas=cn["meas"], out=cn["out"]),
        plant_ports=PlantPorts(inputs=pn["inputs"], outputs=pn["outputs"],
                               start={"u_max": PLANT_FMU_U_MAX}),
        realization=real,
        model_input_per_volt=np.full(loop.n_in, gain),
        info={"plant": model.name, "name": name, "fs_hz": fs_hz, "k_act": model.k_act,
              "k_nominal": model.k_nominal, "ctrl_limit": [lo, lim],
              "design_plant": design_plant},
    )


def reticle_setup(workdir: str | Path, *, fbw_hz: float | list[float] = 20.0,
                  versions=(2, 3), name: str = "cexp6", **kw) -> CosimSetup:
    """Reticle stage with a diagonal experimental controller on the decoupled plant.

    ``C_exp`` (Table 7.1) per DOF on ``Ty P Tu`` (6x6, V -> m/rad) at ``fbw_hz`` (default
    20 Hz, a factor 4 below the first flexible mode), mapped to the 14 actuators with Tu
    and fed from the 14 sensors through Ty. The closed sampled loop (with one sample of
    delay) is checked to be stable against the full 14x14 plant before anything is built.
    """
    import control

    from rcrid.controllers import experimental_controller
    from rcrid.plants import reticle_stage

    st = reticle_stage()
    C = experimental_controller(fbw_hz, st.decoupled())
    loop = LoopConfig(Ts=1e-4, n_in=st.P.ninputs, n_out=st.P.noutputs, Tu=st.Tu, Ty=st.Ty)
    check_stable(st.P, control.sample_system(C, loop.Ts, "tustin"), loop)
    from rcrid.codegen.plantfmu import plant_model_from_definition

    model = plant_model_from_definition(st, name="reticle_stage")
    return make_setup(model, C, workdir, name=name, versions=versions, Tu=st.Tu, **kw)


# ----------------------------------------------------------------------------------------------
# studies


def scenario_from_study(study, setup: CosimSetup, *, duration_s: float | None = None) -> Scenario:
    """The ``[cosim]`` scenario of a study for a setup.

    The move is on ``cosim.move_channel``: an index into ``setup.channel_index`` (the
    controlled coordinates of a designed block) when the setup has one, else into the
    controlled coordinates. Input disturbances are given in the
    plant model's input units (N for the three-mass system, V for the reticle stage)
    and converted to FMU input volts.
    """
    cs = study.cosim
    loop = setup.loop
    axis = cs.move_channel
    chan = setup.channel_index
    if chan is not None:
        if axis >= len(chan):
            raise InputError(f"cosim.move_channel {axis} is outside the {len(chan)} designed "
                             f"channels; set cosim.move_channel to 0..{len(chan) - 1}")
        axis = int(chan[axis])
    if axis >= loop.n_ref:
        raise InputError(f"cosim.move_channel {axis} is out of range 0..{loop.n_ref - 1}")
    ins, outs = [], []
    for d in cs.disturbances:
        if d.kind == "input_step":
            if d.channel >= loop.n_in:
                raise InputError(f"input disturbance channel {d.channel} >= {loop.n_in}")
            amp = d.amplitude / setup.model_input_per_volt[d.channel]
            ins.append({"t": d.time_s, "amplitude": amp, "channel": d.channel})
        else:
            if d.channel >= loop.n_out:
                raise InputError(f"output disturbance channel {d.channel} >= {loop.n_out}")
            outs.append({"t": d.time_s, "amplitude": d.amplitude, "channel": d.channel})
    return make_scenario(
        Ts=loop.Ts, duration=cs.duration_s if duration_s is None else duration_s,
        n_ref=loop.n_ref, n_in=loop.n_in, n_out=loop.n_out,
        move={"distance": cs.move_m, "duration": cs.move_time_s, "t_start": cs.move_start_s,
              "axis": axis} if cs.move_m != 0 else None,
        input_steps=ins, output_steps=outs, noise_sigma=cs.noise_std, seed=cs.seed,
        quant=cs.quantization_m, name=f"{study.name}:cosim",
    )
