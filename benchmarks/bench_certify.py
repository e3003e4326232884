"""Cost of certification: certified worst case and gamma over the band vs the gridded values.

Case: three-mass plant, fBW = 3.5 Hz, identified from the exact FRF on the benchmark grid
(1000 lines, 0.01-1000 Hz) at nx = 4, experimental controller C_exp; the rows are in the
Notes of :func:`run`.
"""

from __future__ import annotations

import time

import numpy as np

from rcrid.controllers import experimental_controller
from rcrid.evaluate import worst_case
from rcrid.frf import FRF, benchmark_grid
from rcrid.genplant import from_modelset
from rcrid.modelset import identify, prepare_problem
from rcrid.plants import three_mass
from rcrid.weights import loop_shaping_weights


def _best(fn, reps):
    best, out = np.inf, None
    for _ in range(reps):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def _row(name, value, unit, baseline_name, baseline, ratio, target):
    return {"name": name, "value": float(value), "unit": unit, "baseline_name": baseline_name,
            "baseline": float(baseline), "ratio": float(ratio), "target": target}


def run() -> list[dict]:
    """Rows of the certification benchmark, measured in the same process.

    Notes
    -----
    * J_WC(P_RCR, C_exp): :func:`rcrid.evaluate.worst_case` with its certificates (all
      frequencies and the band) against the refined grid evaluation alone
      (``certify=False``);
    * gamma: :func:`rcrid.modelset.identify` with the known plant (gamma = supremum over the
      band, refined between the lines) against gamma at the lines only.
    """
    Po = three_mass()
    f = benchmark_grid()
    frf = FRF.from_system(Po, f)
    C = experimental_controller(3.5, frf)
    W = loop_shaping_weights(3.5, frf)
    prob = prepare_problem(frf, C, W)
    ms = identify(frf, C, W, 4, problem=prob)
    gp = from_modelset(ms)
    t_grid, pk0 = _best(lambda: worst_case(gp, ms.Cs, f, certify=False), 5)
    t_cert, pk = _best(lambda: worst_case(gp, ms.Cs, f), 5)
    t_lines, _ = _best(lambda: identify(frf, C, W, 4, problem=prob), 5)
    t_band, msb = _best(lambda: identify(frf, C, W, 4, problem=prob, plant=Po), 5)
    return [
        _row("J_WC certified (all freq + band)", t_cert, "s", "refined grid only", t_grid,
             t_cert / t_grid, "ratio <= 3"),
        _row("J_WC certificate gap (relative)", pk.certificate.rel_gap, "-",
             "refined grid peak vs bound", (pk.bound - pk0.peak_upper) / pk.bound,
             pk.certificate.rel_gap / 1e-6, "<= 1e-6 (ratio <= 1)"),
        _row("identify nx=4, gamma over the band", t_band, "s", "gamma at the lines",
             t_lines, t_band / t_lines, "ratio <= 2"),
        _row("gamma band / gamma lines", msb.gamma / msb.gamma_lines, "-", "lines", 1.0,
             msb.gamma / msb.gamma_lines, ">= 1"),
    ]
