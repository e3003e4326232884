"""Results of a co-simulation run: the logged signals and their derived quantities
(:class:`CosimResult`), and their files (:func:`save_results`, :func:`load_results`). The
figures are drawn by :func:`rcrid.plots.cosim_figures`."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rcrid.jsonable import to_jsonable
from rcrid.scenarios import Scenario
from rcrid.sim.loop import LoopConfig

__all__ = ["CosimResult", "save_results", "load_results"]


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
    to the plant over [t_k, t_{k+1}) = ``g v_dac[k-d] + d_in[k]``, ``d`` the loop's
    ``delay_samples``, zero before the first command arrives). ``ref_units``: the unit of
    each controlled coordinate (the loop's, default ``"m"``).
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
    ref_units: list[str] = field(default_factory=list)

    def __post_init__(self):
        if not self.ref_units:  # as LoopConfig: a coordinate without a unit is a length in m
            self.ref_units = ["m"] * len(self.ref_names)

    @classmethod
    def from_raw(cls, sc: Scenario, loop: LoopConfig, Y, M, U, V, *, wall_time: float,
                 engine: str, cpu_time: float = float("nan"),
                 meta: dict | None = None) -> CosimResult:
        Y, M, U, V = (np.ascontiguousarray(a, dtype=float) for a in (Y, M, U, V))
        v_dac = np.minimum(np.maximum(V, loop.u_min), loop.u_max)
        # at or beyond a limit: a command clamped upstream (the controller's own clamp with
        # anti-windup) sits exactly at the limit and is counted as well
        sat = (V <= loop.u_min) | (V >= loop.u_max)
        d = min(loop.delay_samples, V.shape[0])
        hold = np.vstack([np.zeros((d, loop.n_in)), v_dac[:V.shape[0] - d]])
        u_plant = loop.input_gain * hold + sc.d_in
        tymap = loop.ty_map()
        y_dof = Y.copy() if tymap is None else tymap.apply_array(Y)
        e = sc.r - y_dof
        md = {"scenario": sc.name, "scenario_meta": sc.meta, "n_steps": sc.n_steps,
              "u_min": loop.u_min.tolist(), "u_max": loop.u_max.tolist(),
              "delay_samples": loop.delay_samples, "quantization_m": float(sc.quant),
              "Ty": None if loop.Ty is None else np.asarray(loop.Ty, float).tolist()}
        md.update(meta or {})
        return cls(t=sc.t, r=sc.r.copy(), y=Y, m=M, u=U, v=V, v_dac=v_dac, sat=sat,
                   u_plant=u_plant, y_dof=y_dof, e=e, Ts=sc.Ts, engine=engine,
                   wall_time=float(wall_time), cpu_time=float(cpu_time),
                   input_names=list(loop.input_names),
                   output_names=list(loop.output_names), ref_names=list(loop.ref_names),
                   meta=md, ref_units=list(loop.ref_units))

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
            "delay_samples": int(self.meta.get("delay_samples", 1)),
            # the controller's faulty steps (its fault policy acted): None when the
            # controller does not report them
            "controller_faults": self.meta.get("controller_faults"),
        }

    ARRAYS = ("t", "r", "y", "m", "u", "v", "v_dac", "sat", "u_plant", "y_dof", "e")


def _named(names, values) -> dict:
    return dict(zip(names, np.asarray(values).tolist(), strict=True))


def save_results(res: CosimResult, out_dir: str | Path, *, csv_max_rows: int = 200_000,
                 prefix: str = "cosim") -> dict[str, Path]:
    """Write ``<prefix>.npz``, ``<prefix>.csv`` and ``<prefix>_summary.json``.

    The CSV has one row per sample (decimated evenly to at most ``csv_max_rows``
    rows for long runs; the decimation factor is written in the summary). The figures
    are :func:`rcrid.plots.cosim_figures`.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {}
    arrays = {k: getattr(res, k) for k in CosimResult.ARRAYS}
    p = out / f"{prefix}.npz"
    np.savez(p, Ts=np.float64(res.Ts), input_names=np.array(res.input_names),
             output_names=np.array(res.output_names), ref_names=np.array(res.ref_names),
             ref_units=np.array(res.ref_units), engine=np.array(res.engine), **arrays)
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
    summ["meta"] = res.meta
    p = out / f"{prefix}_summary.json"
    p.write_text(json.dumps(to_jsonable(summ), indent=2, allow_nan=False))
    paths["summary"] = p
    return paths


def load_results(path: str | Path) -> dict[str, np.ndarray]:
    """Load a ``cosim.npz`` into a dict of arrays."""
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}
