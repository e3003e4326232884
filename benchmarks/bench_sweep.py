"""Bandwidth sweep: 40 bandwidths from 0.01 to 1000 Hz on 1 and on 2 workers.

Environment: ``RCRID_BENCH_SWEEP_N`` (default 40) sets the number of bandwidths.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from rcrid.study import load_study
from rcrid.sweep import bandwidth_grid, run_sweep


def run() -> list[dict]:
    n = int(os.environ.get("RCRID_BENCH_SWEEP_N", "40"))
    study = load_study("three_mass_3p5hz")
    fbw = bandwidth_grid(0.01, 1000.0, n)
    walls = {}
    with tempfile.TemporaryDirectory() as tmp:
        for workers in (1, 2):
            res = run_sweep(study, fbw, Path(tmp) / f"w{workers}", workers=workers)
            walls[workers] = res["wall_s"]
            ok = sum(1 for p in res["points"] if p.get("selected_order") is not None)
    return [
        {"name": f"sweep {n} fBW, 2 workers", "value": walls[2], "unit": "s",
         "baseline_name": "1 worker", "baseline": walls[1], "ratio": walls[1] / walls[2],
         "target": "speed-up ~2 on 2 cores"},
        {"name": "sweep points identified", "value": float(ok), "unit": "points",
         "baseline_name": "points", "baseline": float(n), "ratio": ok / n,
         "target": "info (the others: C_exp does not stabilize)"},
    ]
