"""Step time of the generated controller C core vs a pure-Python/numpy step loop.

Cases: a 10-state SISO controller (C_exp at 3.5 Hz with two notches and a low-pass) and a
6x6 controller with 40 states. The C figure comes from a timing loop compiled from a driver
(``gcc -std=c99 -Wall -Wextra -Wpedantic -Werror -O2``, the flags the code is tested with),
not from ctypes calls; the driver cycles through 1024 precomputed random input vectors and
checks a checksum so that nothing is optimized away. Times are process CPU time (the
machine is shared), best of 5 runs. The baseline is a plain numpy loop doing the same
linear update and clamp (``x = Phi x + Gamma e``, ``u = clip(C x + D e)``), timed in this run.
"""

from __future__ import annotations

import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import control
import numpy as np

from codegen.csource import GCC_FLAGS, generate_c
from codegen.discretize import discretize
from rcrid.controllers import experimental_controller
from rcrid.plants import three_mass

FS = 1e4

DRIVER = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "{name}.h"

#define NV 1024

static double now(void)
{{
    struct timespec t;
    clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}}

int main(int argc, char **argv)
{{
    static double r[NV][{name}_NUM_REF], y[NV][{name}_NUM_MEAS];
    {name}_t c;
    {name}_status_t st;
    double u[{name}_NUM_ACT];
    double sum = 0.0, best = 1e30;
    long n = argc > 1 ? atol(argv[1]) : 1000000L, k;
    int i, rep;
    unsigned long s = 1UL;
    for (k = 0; k < NV; ++k) {{
        for (i = 0; i < {name}_NUM_MEAS; ++i) {{
            s = s * 6364136223846793005UL + 1442695040888963407UL;
            r[k][i] = {amp} * ((double)(s >> 11) / 9007199254740992.0 - 0.5);
            y[k][i] = 0.0;
        }}
    }}
    for (rep = 0; rep < 5; ++rep) {{
        double t0, t1;
        {name}_init(&c);
        t0 = now();
        for (k = 0; k < n; ++k) {{
            {name}_step(&c, r[k & (NV - 1)], y[k & (NV - 1)], u, &st);
            sum += u[0] + st.fault;
        }}
        t1 = now();
        if (t1 - t0 < best) best = t1 - t0;
    }}
    printf("%.6f %.17g\n", 1e9 * best / (double)n, sum);
    return 0;
}}
"""


def siso10() -> control.StateSpace:
    """C_exp (3.5 Hz, 3 states) * notches at 12 and 28.4 Hz * 2nd + 1st order low-pass."""
    P = three_mass()
    P = control.ss(P.A, 10.0 * P.B, P.C, P.D)
    s = control.tf("s")

    def notch(f, zz, zp):
        w = 2 * np.pi * f
        return (s**2 + 2 * zz * w * s + w**2) / (s**2 + 2 * zp * w * s + w**2)

    wl = 2 * np.pi * 1000.0
    lp = wl**2 / (s**2 + 1.4 * wl * s + wl**2) * (2 * np.pi * 2000) / (s + 2 * np.pi * 2000)
    K = control.series(experimental_controller(3.5, P), control.ss(notch(12.0, 0.02, 0.3)),
                       control.ss(notch(28.4, 0.04, 0.3)), control.ss(lp))
    assert K.nstates == 10
    return K


def mimo40(seed=7) -> control.StateSpace:
    """A stable 6x6 controller with 40 states (seeded, dense coupling)."""
    rng = np.random.default_rng(seed)
    n = 40
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    poles = -2 * np.pi * np.logspace(0, 3, n)
    A = Q @ np.diag(poles) @ Q.T
    return control.ss(A, rng.standard_normal((n, 6)) * 10, rng.standard_normal((6, n)) * 0.1,
                      rng.standard_normal((6, 6)) * 0.01)


def _c_ns_per_step(dctrl, name, work: Path, amp: float, precision="double", n=1_000_000,
                   **kw):
    src = generate_c(dctrl, name, work, precision=precision, **kw)
    drv = work / f"{name}_bench.c"
    drv.write_text(DRIVER.format(name=name, amp=repr(float(amp))))
    exe = work / f"{name}_bench"
    cmd = ["gcc", *GCC_FLAGS, "-I", str(work), str(src.source), str(drv), "-o", str(exe)]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"benchmark driver failed to compile: {res.stderr}")
    out = subprocess.run([str(exe), str(n)], capture_output=True, text=True, check=True).stdout
    ns, checksum = out.split()
    if not np.isfinite(float(checksum)):
        raise RuntimeError("benchmark checksum is not finite")
    return float(ns), src.realization


def _numpy_ns_per_step(real, amp, n=20_000):
    S = real.to_statespace()
    Phi, G, C, D = (np.asarray(M, float) for M in (S.A, S.B, S.C, S.D))
    lo, hi = real.u_min, real.u_max
    rng = np.random.default_rng(1)
    E = amp * (rng.random((1024, real.ninputs)) - 0.5)
    best = np.inf
    for _ in range(3):
        x = np.zeros(Phi.shape[0])
        t0 = time.process_time()
        for k in range(n):
            e = E[k & 1023]
            u = np.clip(C @ x + D @ e, lo, hi)
            x = Phi @ x + G @ e
        best = min(best, time.process_time() - t0)
    _ = u
    return 1e9 * best / n


def run() -> list[dict]:
    if shutil.which("gcc") is None:
        raise RuntimeError("gcc not found")
    rows = []
    with tempfile.TemporaryDirectory(prefix="rcrid_bench_cstep_") as tmp:
        work = Path(tmp)
        cases = [
            ("10-state SISO", discretize(siso10(), FS, prewarp_hz=3.0), "s10", 1e-3,
             "< 100 ns/step", {}),
            ("6x6, 40 states", discretize(mimo40(), FS, prewarp_hz=100.0), "m40", 1.0,
             "report (~1800 MACs/step)", {"aw_hz": 3.0, "n": 300_000}),
        ]
        for label, d, name, amp, target, kw in cases:
            for prec in ("double", "single"):
                ns, real = _c_ns_per_step(d, f"{name}{prec[0]}", work, amp, prec, **kw)
                base = _numpy_ns_per_step(real, amp)
                rows.append({"name": f"C step {label} ({prec})", "value": ns, "unit": "ns/step",
                             "baseline_name": "numpy step loop", "baseline": base,
                             "ratio": base / ns,
                             "target": target if prec == "double" else "report"})
    return rows


if __name__ == "__main__":
    for row in run():
        print(row)
