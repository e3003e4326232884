"""Bandwidth sweeps: identification and order selection for many fBW, in parallel, resumable.

:func:`run_sweep` evaluates :func:`sweep_point` for every fBW on a local process pool or a
Dask cluster, writing each finished point at once to ``DIR/points/`` so that an interrupted
sweep resumes where it stopped, and at the end ``DIR/sweep.json`` and the order-vs-fBW
figure (Fig. 7.3); the Notes of :func:`sweep_point` say what a point holds.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import json
import logging
import math
import multiprocessing
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rcrid.errors import InputError, RcridError
from rcrid.progress import progress
from rcrid.runfolder import write_json
from rcrid.study import Study

__all__ = ["bandwidth_grid", "sweep_point", "run_sweep", "point_file"]

log = logging.getLogger(__name__)


def bandwidth_grid(fbw_min: float, fbw_max: float, n: int) -> np.ndarray:
    """``n`` log-spaced target bandwidths from ``fbw_min`` to ``fbw_max`` [Hz]."""
    for name, v in (("--fbw-min", fbw_min), ("--fbw-max", fbw_max)):
        if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
            raise InputError(f"{name} must be a positive finite frequency in Hz, got {v!r}")
    if not fbw_max > fbw_min:
        raise InputError(f"--fbw-max ({fbw_max:g}) must be larger than --fbw-min ({fbw_min:g})")
    if not (isinstance(n, int) and n >= 1):
        raise InputError(f"--n must be a positive integer, got {n!r}")
    if n == 1:
        return np.array([float(fbw_min)])
    return np.logspace(np.log10(fbw_min), np.log10(fbw_max), n)


def point_file(out_dir: str | Path, fbw_hz: float) -> Path:
    """File of one finished sweep point (the name encodes fBW exactly, as its hex float)."""
    return Path(out_dir) / "points" / f"fbw_{float(fbw_hz).hex()}.json"


def sweep_point(study: Study, fbw_hz: float) -> dict[str, Any]:
    """Identification over the study's orders and order selection at one bandwidth.

    Parameters
    ----------
    study : Study
        The study (a frozen dataclass: it pickles to any worker).
    fbw_hz : float
        Target bandwidth [Hz]; it replaces ``design.fbw_hz``.

    Returns
    -------
    dict
        ``{"fbw_hz", "selected_order", "gamma": {nx: value}, "cost_W": {nx: value}, "phi",
        "J_true", "J_nominal", "J_worst_case", "J_worst_case_lower", "f_peak_hz",
        "seconds"}`` (the J figures for C_exp on the selected model set: ``J_true``,
        ``J_nominal`` exact H-infinity norms, ``J_worst_case`` the certified bound over all
        frequencies); orders that could not be identified map to ``None`` and
        their reason is listed in ``"failed"``. When the case itself cannot be identified
        (an :class:`~rcrid.errors.RcridError`, e.g. C_exp does not stabilize the plant at
        this bandwidth), ``selected_order`` is ``None`` and ``"error"`` says why.

    Notes
    -----
    Each point runs identification over the study's orders plus order selection on its own FRF
    grid, widened to two decades either side of its fBW (:func:`point_grid`), and reports the J
    of C_exp on its selected model set (exact norms and the certified worst case). A point
    without a result says why (``gap``): C_exp does not stabilize the plant, or the failure is
    not a property of the case; the figure draws it as a gap.
    """
    from rcrid.pipeline import identification_table

    t0 = time.perf_counter()
    study = study.replace({"design.fbw_hz": float(fbw_hz), **point_grid(study, fbw_hz)})
    grid = {"f_min_hz": study.frf.f_min_hz, "f_max_hz": study.frf.f_max_hz,
            "n_points": study.frf.n_points}
    try:
        table = identification_table(study, keep_models=True)
        checks = _selected_figures(table)
    except RcridError as exc:
        # a property of the case (e.g. C_exp does not stabilize the plant at this fBW):
        # recorded as the point's result, so that a resumed sweep does not retry it
        return {"fbw_hz": float(fbw_hz), "selected_order": None, "gamma": {},
                "error": f"{type(exc).__name__}: {exc}", "gap": _gap_reason(study),
                "grid": grid, "seconds": round(time.perf_counter() - t0, 3)}
    return {
        "fbw_hz": float(fbw_hz),
        "grid": grid,
        "order_rule_note": table.order_rule_note,
        "selected_order": table.selected_order,
        "gamma": {str(r["nx"]): r["gamma"] for r in table.orders},
        "cost_W": {str(r["nx"]): r["cost_W"] for r in table.orders},
        "phi": table.phi,
        "J_true": table.J_true,
        **checks,
        "failed": table.failed,
        "seconds": round(time.perf_counter() - t0, 3),
    }


#: decades of FRF grid on either side of each sweep point's fBW
GRID_DECADES = 2.0


def point_grid(study: Study, fbw_hz: float) -> dict[str, Any]:
    """The FRF grid of one sweep point: the study's grid, widened to reach ``GRID_DECADES``
    decades below and above ``fbw_hz`` at the study's density (points per decade).

    C_exp crosses over at 0.85 fBW and the weights have corners a decade or more either
    side; a grid that stops short of them cannot identify the case (0.01 Hz with the
    0.01-1000 Hz benchmark grid).
    """
    f = study.frf
    lo = min(f.f_min_hz, fbw_hz * 10.0 ** -GRID_DECADES)
    hi = max(f.f_max_hz, fbw_hz * 10.0 ** GRID_DECADES)
    if lo == f.f_min_hz and hi == f.f_max_hz:
        return {}
    per_decade = (f.n_points - 1) / math.log10(f.f_max_hz / f.f_min_hz)
    n = int(math.ceil(per_decade * math.log10(hi / lo))) + 1
    return {"frf.f_min_hz": lo, "frf.f_max_hz": hi, "frf.n_points": n}


def _gap_reason(study: Study) -> str:
    """Why a sweep point has no result: C_exp does not stabilize the plant (a gap of the
    method: identification needs a stabilizing experimental controller), or not."""
    from rcrid.closedloop import check_closed_loop_stable
    from rcrid.controllers import experimental_controller
    from rcrid.errors import StabilityError
    from rcrid.pipeline import plant_models

    Po = plant_models(study).Po
    try:
        check_closed_loop_stable(Po, experimental_controller(study.design.fbw_hz, Po))
    except StabilityError as exc:
        return f"C_exp does not stabilize the plant at this fBW ({exc})"
    return "C_exp stabilizes the plant: the failure is not a property of the case"


def _selected_figures(table) -> dict[str, Any]:
    """J(P^, C_exp) (exact) and the certified J_WC(P_RCR, C_exp) at the selected order."""
    from rcrid.closedloop import criterion_J
    from rcrid.evaluate import worst_case
    from rcrid.genplant import from_modelset

    ms = table.selection.model_sets[table.selected_order]
    Jn = float(criterion_J(ms.P_hat, ms.C_exp, ms.weights, ms.f_hz).exact)
    pk = worst_case(from_modelset(ms), ms.Cs, ms.f_hz)
    cert = pk.certificate
    return {"J_nominal": Jn, "J_worst_case": float(pk.bound),
            "J_worst_case_lower": float(cert.lower) if cert else None,
            "f_peak_hz": float(cert.w_peak / (2 * np.pi)) if cert else None,
            "gamma_set": ms.gamma_set}


#: environment of worker processes: one BLAS thread each, so that ``workers`` processes
#: share the cores instead of oversubscribing them (each would otherwise start one BLAS
#: thread per core, and two workers on two cores ran slower than one)
WORKER_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


@contextlib.contextmanager
def _worker_env():
    """Set :data:`WORKER_ENV` while worker processes are started (they inherit it)."""
    old = {k: os.environ.get(k) for k in WORKER_ENV}
    os.environ.update(WORKER_ENV)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _make_executor(kind: str, workers: int, scheduler: str | None):
    if kind == "local":
        # spawned (not forked) workers start a fresh interpreter that reads WORKER_ENV
        ctx = multiprocessing.get_context("spawn")
        return cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx), None
    if kind == "dask":
        try:
            from distributed import Client, LocalCluster
        except ImportError as exc:  # pragma: no cover - depends on the optional extra
            raise InputError("--executor dask needs the 'dask' extra: pip install "
                             "'rcrid[dask]'") from exc
        if scheduler:
            return Client(scheduler), None
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               dashboard_address=None, host="127.0.0.1")
        return Client(cluster), cluster
    raise InputError(f"unknown executor {kind!r}: use 'local' or 'dask'")


def _as_completed(kind: str, futures):
    if kind == "dask":
        from distributed import as_completed

        return as_completed(futures)
    return cf.as_completed(futures)


def run_sweep(
    study: Study,
    fbw_list: Sequence[float],
    out_dir: str | Path,
    *,
    executor: str = "local",
    workers: int = 2,
    scheduler: str | None = None,
    point_fn: Callable[[Study, float], dict[str, Any]] = sweep_point,
) -> dict[str, Any]:
    """Run a resumable bandwidth sweep.

    Parameters
    ----------
    study : Study
        The study; ``design.fbw_hz`` is replaced per point.
    fbw_list : sequence of float
        Target bandwidths [Hz].
    out_dir : str or Path
        Sweep folder; finished points live in ``out_dir/points``.
    executor : {'local', 'dask'}
        Process pool on this machine, or a Dask distributed cluster.
    workers : int
        Worker processes (local pool, or the LocalCluster started when no scheduler is given).
    scheduler : str, optional
        Address of an existing Dask scheduler (``tcp://127.0.0.1:8786``).
    point_fn : callable
        ``point_fn(study, fbw_hz) -> dict``; must be picklable (module level).

    Returns
    -------
    dict
        ``{"points": [...], "computed": int, "reused": int, "failed": {fbw: reason},
        "wall_s": float}``.
    """
    out = Path(out_dir)
    (out / "points").mkdir(parents=True, exist_ok=True)
    todo, reused = [], 0
    for fbw in fbw_list:
        if point_file(out, fbw).is_file():
            reused += 1
        else:
            todo.append(float(fbw))
    log.info("sweep: %d points, %d already done, %d to compute on %s (%d workers)",
             len(fbw_list), reused, len(todo), executor, workers)
    t0 = time.perf_counter()
    failed: dict[str, str] = {}
    if todo:
        with _worker_env():
            pool, cluster = _make_executor(executor, workers, scheduler)
            futures = {pool.submit(point_fn, study, fbw): fbw for fbw in todo}
        try:
            bar = progress(total=len(todo), desc="sweep", unit="point")
            for fut in _as_completed(executor, list(futures)):
                fbw = futures[fut]
                try:
                    point = fut.result()
                except Exception as exc:  # one bad point does not lose the others
                    failed[f"{fbw:.6g}"] = f"{type(exc).__name__}: {exc}"
                    log.error("sweep point fBW = %.6g Hz failed: %s", fbw, exc)
                else:
                    write_json(point_file(out, fbw), point)
                bar.update(1)
            bar.close()
        finally:
            if executor == "dask":
                pool.close()
                if cluster is not None:
                    cluster.close()
            else:
                pool.shutdown(wait=True, cancel_futures=True)
    points = []
    for fbw in sorted(float(f) for f in fbw_list):
        p = point_file(out, fbw)
        if p.is_file():
            points.append(json.loads(p.read_text()))
    write_json(out / "sweep.json", points)
    if points:
        from rcrid.plots import order_vs_bandwidth

        # a point without a selected order is drawn as a gap (a break in the line)
        sel = [(p["fbw_hz"], p["selected_order"] if p.get("selected_order") is not None
                else np.nan) for p in points]
        if any(np.isfinite(s[1]) for s in sel):
            order_vs_bandwidth([s[0] for s in sel], [s[1] for s in sel],
                               out / "figures" / "order_vs_fbw.png",
                               gaps=[s[0] for s in sel if not np.isfinite(s[1])])
    return {"points": points, "computed": len(todo) - len(failed), "reused": reused,
            "failed": failed, "wall_s": round(time.perf_counter() - t0, 3),
            "workers": workers, "executor": executor, "pid": os.getpid()}
