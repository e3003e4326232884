"""Co-simulation speed at Ts = 100 us: Python FMU master vs compiled runner, and the overheads.

The rows are the real-time factors of both engines, from CPU and from wall-clock time, the
Python master's overhead split into FMU calls, glue and logging, the CPU cost per step of the
compiled runner's loop (its two FMUs' set/doStep/get included) and the closed-loop
identification experiment's rows (:func:`rcrid.clexperiment.benchmark_rows`); see :func:`run`.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
from rcrid.codegen.plantfmu import three_mass_model

from rcrid.cases.reticle_stage import reticle_setup
from rcrid.clexperiment import benchmark_rows
from rcrid.controllers import experimental_controller
from rcrid.plants import three_mass
from rcrid.scenarios import make_scenario
from rcrid.sim.setup import make_setup

TS = 1e-4


def _best(fn, repeat=3):
    best = None
    for _ in range(repeat):
        r = fn()
        if best is None or r.cpu_time < best.cpu_time:
            best = r
    return best


def _three_mass_scenario(duration):
    return make_scenario(Ts=TS, duration=duration, n_ref=1, n_in=1, n_out=1,
                         move={"distance": 1e-3, "duration": 0.5, "t_start": 0.01},
                         input_steps=[{"t": 0.8 * duration, "amplitude": 0.1}],
                         noise_sigma=1e-9, seed=1, quant=1e-9)


def _row(name, value, unit, bname, base, ratio, target):
    return {"name": name, "value": float(value), "unit": unit, "baseline_name": bname,
            "baseline": float(base), "ratio": float(ratio), "target": target}


def _three_mass(work: Path) -> list[dict]:
    P = three_mass() * 10.0
    s = make_setup(three_mass_model(), experimental_controller(3.5, P), work / "tm", name="cexp")
    sc = _three_mass_scenario(2.0)  # 20 000 steps
    m = s.master(2)
    full = _best(lambda: m.run(sc))
    # overhead breakdown: the three variants on short runs (2000 steps), interleaved, best
    # of 15 each -- short batches are rarely preempted on the shared machine
    short = sc.truncated(2000)
    runs = {"full": [], "nolog": [], "calls": []}
    for _ in range(15):
        runs["full"].append(m.run(short).cpu_time)
        runs["nolog"].append(m.run(short, log=False).cpu_time)
        runs["calls"].append(m.run(short, mode="calls").cpu_time)
    us = 1e6 / short.n_steps
    t_full, t_nolog, t_calls = (min(runs[k]) * us for k in ("full", "nolog", "calls"))
    m3 = s.master(3)
    full3 = _best(lambda: m3.run(sc))
    runner = s.runner(2)
    runner.run(sc.truncated(100))  # compile outside the timing
    long = _three_mass_scenario(60.0)  # 600 000 steps
    c = _best(lambda: runner.run(long), repeat=2)
    ref = s.reference(sc.truncated(5000))
    rel = np.max(np.abs(full.y[:5000] - ref.y)) / np.max(np.abs(ref.y))
    rows = [
        _row("three-mass Python master RTF, CPU (FMI 2)", full.realtime_factor_cpu,
             "x real time", "real time", 1.0, full.realtime_factor_cpu, ">= 5x"),
        _row("three-mass Python master RTF, wall (FMI 2)", full.realtime_factor,
             "x real time", "RTF, CPU", full.realtime_factor_cpu,
             full.realtime_factor / full.realtime_factor_cpu, "info (machine load)"),
        _row("three-mass Python master RTF, CPU (FMI 3)", full3.realtime_factor_cpu,
             "x real time", "real time", 1.0, full3.realtime_factor_cpu, ">= 5x"),
        _row("  overhead: FMU calls (2x set/doStep/get), CPU", t_calls, "us/step",
             "full Python step", t_full, t_calls / t_full, "share of step"),
        _row("  overhead: Python glue", t_nolog - t_calls, "us/step",
             "full Python step", t_full, (t_nolog - t_calls) / t_full, "share of step"),
        _row("  overhead: logging", t_full - t_nolog, "us/step",
             "full Python step", t_full, (t_full - t_nolog) / t_full, "share of step"),
        _row("three-mass compiled runner RTF, CPU (FMI 2, 600k steps)",
             c.realtime_factor_cpu, "x real time", "Python master RTF, CPU",
             full.realtime_factor_cpu, c.realtime_factor_cpu / full.realtime_factor_cpu,
             ">= 500x"),
        _row("  compiled runner loop, CPU per step", 1e6 * c.cpu_time / long.n_steps,
             "us/step", "Python master, CPU per step", 1e6 * full.cpu_time / sc.n_steps,
             c.cpu_time / long.n_steps / (full.cpu_time / sc.n_steps), "(profile)"),
        _row("three-mass compiled runner RTF, wall", c.realtime_factor, "x real time",
             "RTF, CPU", c.realtime_factor_cpu, c.realtime_factor / c.realtime_factor_cpu,
             "info (machine load)"),
        _row("  runner process incl. FMU extraction and I/O", long.duration /
             c.meta["process_wall_time_s"], "x real time", "loop-only RTF",
             c.realtime_factor, (long.duration / c.meta["process_wall_time_s"])
             / c.realtime_factor, "info"),
        _row("three-mass master vs pure-Python loop", rel, "rel. error",
             "tolerance", 1e-9, rel / 1e-9, "<= 1e-9"),
    ]
    return rows


def _reticle(work: Path) -> list[dict]:
    s = reticle_setup(work / "rs", versions=(2,))
    sc = make_scenario(Ts=TS, duration=2.0, n_ref=6, n_in=14, n_out=14,
                       move={"distance": 1e-4, "duration": 0.05, "axis": 2, "t_start": 0.01},
                       noise_sigma=1e-9, seed=3)
    m = s.master(2)
    py = _best(lambda: m.run(sc.truncated(2000)), repeat=2)
    runner = s.runner(2)
    runner.run(sc.truncated(100))
    c = _best(lambda: runner.run(sc), repeat=2)
    return [
        _row("reticle compiled runner RTF, CPU (14x14 plant, 6x6 ctrl, FMI 2)",
             c.realtime_factor_cpu, "x real time", "Python master RTF, CPU",
             py.realtime_factor_cpu, c.realtime_factor_cpu / py.realtime_factor_cpu,
             ">= 50x"),
        _row("  compiled runner loop, CPU per step", 1e6 * c.cpu_time / sc.n_steps,
             "us/step", "Python master, CPU per step", 1e6 * py.cpu_time / 2000,
             c.cpu_time / sc.n_steps / (py.cpu_time / 2000), "(profile)"),
        _row("reticle compiled runner RTF, wall", c.realtime_factor, "x real time",
             "RTF, CPU", c.realtime_factor_cpu, c.realtime_factor / c.realtime_factor_cpu,
             "info (machine load)"),
    ]


def run() -> list[dict]:
    """Rows of the co-simulation benchmark.

    Notes
    -----
    Real-time factor (RTF) = simulated time / time of the stepping loop (FMU instantiation,
    extraction and file I/O excluded; they are reported separately for the runner). The
    machine is shared, so each RTF is given both from the loop's CPU time (the speed of the
    code) and from its wall-clock time (what a user saw during this run). Each engine is
    timed best-of-3 (by CPU time); the overhead breakdown runs its three variants interleaved
    on short runs, best of 15 each: "FMU calls" is the loop doing only the six FMI calls per
    step with the same buffers, "Python glue" the extra cost of the signal flow (sums, clamp,
    delay, quantization) without logging, "logging" the extra cost of recording the signals.
    """
    with tempfile.TemporaryDirectory(prefix="rcrid-bench-cosim-") as tmp:
        work = Path(tmp)
        rows = _three_mass(work)
        rows += _reticle(work)
        rows += benchmark_rows(work)
    return rows
