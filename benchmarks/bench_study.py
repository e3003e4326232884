"""Study loading: full validation against the raw tomllib parse of the same file."""

from __future__ import annotations

import time
import tomllib
from pathlib import Path

from rcrid.study import load_study

STUDY = Path(__file__).resolve().parents[1] / "studies" / "reticle_stage.toml"


def _best_of(fn, repeat: int = 5, number: int = 50) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        best = min(best, (time.perf_counter() - t0) / number)
    return best


def run() -> list[dict]:
    raw = _best_of(lambda: tomllib.loads(STUDY.read_text()))
    full = _best_of(lambda: load_study(STUDY))
    hashed = _best_of(lambda: load_study(STUDY).hash())
    return [
        {"name": "study load + validate", "value": full * 1e3, "unit": "ms",
         "baseline_name": "tomllib parse", "baseline": raw * 1e3, "ratio": full / raw,
         "target": "< 10 ms"},
        {"name": "study load + hash", "value": hashed * 1e3, "unit": "ms",
         "baseline_name": "tomllib parse", "baseline": raw * 1e3, "ratio": hashed / raw,
         "target": "< 10 ms"},
    ]
