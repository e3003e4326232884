"""Exact FRF evaluation: rcrid.frf.freqresp vs python-control's frequency_response.

Cases: the 14x14 reticle stage (``fmus/reticle_stage.toml``, 22 states) and the SISO
three-mass plant on the 1000-point benchmark grid (0.01..1000 Hz). Times are process CPU
time (the machine is shared), best of several runs, against ``control.frequency_response``
(SLICOT TB05AD per frequency) in the same process; targets < 50 ms and >= 10x faster, and
the two results are compared (max relative difference) so that speed is not bought with
accuracy.
"""

from __future__ import annotations

import time

import control
import numpy as np

from rcrid.frf import benchmark_grid, freqresp
from rcrid.plants import reticle_stage, three_mass


def _best(fn, reps: int) -> float:
    best = np.inf
    for _ in range(reps):
        t0 = time.process_time()
        fn()
        best = min(best, time.process_time() - t0)
    return best


def _case(name, sys, f, reps_ours=30, reps_base=7):
    w = 2 * np.pi * f
    freqresp(sys, f)  # warm up
    control.frequency_response(sys, w)
    t_ours = _best(lambda: freqresp(sys, f), reps_ours)
    t_base = _best(lambda: control.frequency_response(sys, w), reps_base)
    H = freqresp(sys, f)
    Hc = np.transpose(np.asarray(control.frequency_response(sys, w).complex).reshape(
        sys.noutputs, sys.ninputs, f.size), (2, 0, 1))
    rel = float(np.max(np.abs(H - Hc)) / np.max(np.abs(Hc)))
    return [
        {
            "name": f"freqresp {name} ({sys.noutputs}x{sys.ninputs}, {sys.nstates} states, "
                    f"{f.size} freqs)",
            "value": t_ours * 1e3,
            "unit": "ms",
            "baseline_name": "control.frequency_response",
            "baseline": t_base * 1e3,
            "ratio": t_base / t_ours,
            "target": "< 50 ms, ratio >= 10" if name == "reticle" else "ratio > 1",
        },
        {
            "name": f"freqresp {name}: max |H - H_control| / max |H_control|",
            "value": rel,
            "unit": "1",
            "baseline_name": "control.frequency_response",
            "baseline": 0.0,
            "ratio": rel,
            "target": "< 1e-8",
        },
    ]


def run() -> list[dict]:
    f = benchmark_grid()
    return _case("reticle", reticle_stage().P, f) + _case("three_mass", three_mass(), f)


if __name__ == "__main__":  # pragma: no cover
    for row in run():
        print(row)
