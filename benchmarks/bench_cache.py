"""Stage cache: writing and reading the data-only, authenticated cache files of the model
stages, against computing those stages (what the cache saves on a rerun)."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from rcrid import pipeline
from rcrid.cachefile import read_cache, write_cache
from rcrid.study import loads_study

STUDY = """
[plant]
kind = "three_mass"
[frf]
n_points = 400
[design]
fbw_hz = 3.5
orders = [2, 4, 6]
"""
STAGES = ("frf", "experimental", "identification")


def run() -> list[dict]:
    study = loads_study(STUDY)
    stages = [s for s in pipeline.STAGES if s.name in STAGES]
    with tempfile.TemporaryDirectory(prefix="rcrid-bench-cache-") as tmp:
        root = Path(tmp) / "run"
        saved = pipeline.STAGES
        pipeline.STAGES = stages
        try:
            t0 = time.perf_counter()
            res = pipeline.run_pipeline(study, root, echo=None)
            compute = time.perf_counter() - t0
        finally:
            pipeline.STAGES = saved
        keys = {n: res["stages"][n]["key"] for n in STAGES}
        files = {n: root / "cache" / f"{n}.npz" for n in STAGES}
        payloads = {n: read_cache(files[n], keys[n], root) for n in STAGES}  # warm imports
        best = float("inf")
        for _ in range(5):
            t0 = time.perf_counter()
            for n in STAGES:
                write_cache(files[n], keys[n], payloads[n], root)
                read_cache(files[n], keys[n], root)
            best = min(best, time.perf_counter() - t0)
    return [{"name": "cache write + read (frf, experimental, identification)",
             "value": best * 1e3, "unit": "ms",
             "baseline_name": "computing the stages", "baseline": compute * 1e3,
             "ratio": compute / best, "target": ">= 20x"}]
