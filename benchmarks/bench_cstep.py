"""Step time of the generated controller C core vs a pure-Python/numpy step loop.

Cases: an 8-state SISO controller (C_exp at 3.5 Hz with two notches and a low-pass) and a
6x6 controller with 40 states, each in double and float32, timed in one C driver against the
naive dense shift-form update of the same order and precision; the method is in the Notes of
:func:`run`.
"""

from __future__ import annotations

import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import control
import numpy as np
from rcrid.codegen.csource import GCC_FLAGS, generate_c
from rcrid.codegen.discretize import discretize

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
#define NX {nx}
#define NM {name}_NUM_MEAS
#define NP {name}_NUM_ACT
typedef {name}_real_t real;

/* the naive dense shift-form update of the same order: u = clamp(C x + D e), x = Phi x + G e */
static const real PHI[NX][NX] = {phi};
static const real G[NX][NM] = {g};
static const real CC[NP][NX] = {c};
static const real DD[NP][NM] = {d};

static void dense_step(real x[NX], const real r[NM], const real y[NM], real u[NP])
{{
    real e[NM], xn[NX];
    unsigned int i, j;
    for (i = 0; i < NM; ++i) e[i] = r[i] - y[i];
    for (i = 0; i < NP; ++i) {{
        real acc = 0;
        for (j = 0; j < NX; ++j) acc += CC[i][j] * x[j];
        for (j = 0; j < NM; ++j) acc += DD[i][j] * e[j];
        u[i] = acc < {name}_U_MIN[i] ? {name}_U_MIN[i]
             : (acc > {name}_U_MAX[i] ? {name}_U_MAX[i] : acc);
    }}
    for (i = 0; i < NX; ++i) {{
        real acc = 0;
        for (j = 0; j < NX; ++j) acc += PHI[i][j] * x[j];
        for (j = 0; j < NM; ++j) acc += G[i][j] * e[j];
        xn[i] = acc;
    }}
    for (i = 0; i < NX; ++i) x[i] = xn[i];
}}

static double now(void)
{{
    struct timespec t;
    clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}}

int main(int argc, char **argv)
{{
    static real r[NV][NM], y[NV][NM];
    {name}_t c;
    {name}_status_t st;
    real u[NP], xd[NX];
    double sum = 0.0, best = 1e30, best_dense = 1e30;
    long n = argc > 1 ? atol(argv[1]) : 1000000L, k;
    unsigned int i;
    int rep;
    unsigned long s = 1UL;
    for (k = 0; k < NV; ++k) {{
        for (i = 0; i < NM; ++i) {{
            s = s * 6364136223846793005UL + 1442695040888963407UL;
            r[k][i] = (real)({amp} * ((double)(s >> 11) / 9007199254740992.0 - 0.5));
            y[k][i] = 0;
        }}
    }}
    for (rep = 0; rep < 5; ++rep) {{
        double t0, t1;
        {name}_init(&c);
        t0 = now();
        for (k = 0; k < n; ++k) {{
            {name}_step(&c, r[k & (NV - 1)], y[k & (NV - 1)], u, &st);
            sum += (double)u[0] + (double)st.fault;
        }}
        t1 = now();
        if (t1 - t0 < best) best = t1 - t0;
        for (i = 0; i < NX; ++i) xd[i] = 0;
        t0 = now();
        for (k = 0; k < n; ++k) {{
            dense_step(xd, r[k & (NV - 1)], y[k & (NV - 1)], u);
            sum += (double)u[0];
        }}
        t1 = now();
        if (t1 - t0 < best_dense) best_dense = t1 - t0;
    }}
    printf("%.6f %.6f %.17g\n", 1e9 * best / (double)n, 1e9 * best_dense / (double)n, sum);
    return 0;
}}
"""


def _c_init(M, precision) -> str:
    from rcrid.codegen.csource import _lit

    M = np.atleast_2d(np.asarray(M, float))
    return "{" + ", ".join("{" + ", ".join(_lit(v, precision) for v in row) + "}"
                           for row in M) + "}"


def siso8() -> control.StateSpace:
    """C_exp (3.5 Hz, 3 states) * notches at 12 and 28.4 Hz * a first-order low-pass."""
    P = three_mass()
    P = control.ss(P.A, 10.0 * P.B, P.C, P.D)
    s = control.tf("s")

    def notch(f, zz, zp):
        w = 2 * np.pi * f
        return (s**2 + 2 * zz * w * s + w**2) / (s**2 + 2 * zp * w * s + w**2)

    lp = (2 * np.pi * 2000) / (s + 2 * np.pi * 2000)
    K = control.series(experimental_controller(3.5, P), control.ss(notch(12.0, 0.02, 0.3)),
                       control.ss(notch(28.4, 0.04, 0.3)), control.ss(lp))
    assert K.nstates == 8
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
    """(rcrid step ns, naive dense step ns, realization), both timed in one C driver."""
    src = generate_c(dctrl, name, work, precision=precision, max_error=1e6, **kw)
    real = src.realization
    S = real.to_statespace()
    drv = work / f"{name}_bench.c"
    drv.write_text(DRIVER.format(name=name, amp=repr(float(amp)), nx=real.nstates,
                                 phi=_c_init(S.A, precision), g=_c_init(S.B, precision),
                                 c=_c_init(S.C, precision), d=_c_init(S.D, precision)))
    exe = work / f"{name}_bench"
    cmd = ["gcc", *GCC_FLAGS, "-I", str(work), str(src.source), str(drv), "-o", str(exe)]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"benchmark driver failed to compile: {res.stderr}")
    out = subprocess.run([str(exe), str(n)], capture_output=True, text=True, check=True).stdout
    ns, ns_dense, checksum = out.split()
    if not np.isfinite(float(checksum)):
        raise RuntimeError("benchmark checksum is not finite")
    return float(ns), float(ns_dense), real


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
    """Rows of the C-step benchmark.

    Notes
    -----
    The C figures come from one timing driver (``gcc -std=c99 -Wall -Wextra -Wpedantic -Werror
    -O2``, the flags the code is tested with), not from ctypes calls; it cycles through 1024
    precomputed random input vectors and sums the outputs so that nothing is optimized away.
    The baseline, timed side by side in the same driver, is the naive dense shift-form update
    of the same order and precision (``u = clamp(C x + D e)``, ``x = Phi x + G e``) -- without
    the fault checks, the anti-windup and the compensated sum of the rcrid step. Times are
    process CPU time (the machine is shared), best of 5 runs. A numpy step loop is reported for
    scale.
    """
    if shutil.which("gcc") is None:
        raise RuntimeError("gcc not found")
    rows = []
    with tempfile.TemporaryDirectory(prefix="rcrid_bench_cstep_") as tmp:
        work = Path(tmp)
        cases = [
            ("8-state SISO", discretize(siso8(), FS, prewarp_hz=3.0), "s8", 1e-3, {}),
            ("6x6, 40 states", discretize(mimo40(), FS, prewarp_hz=100.0), "m40", 1.0,
             {"aw_hz": 3.0, "n": 300_000}),
        ]
        for label, d, name, amp, kw in cases:
            for prec in ("double", "float32"):
                ns, ns_dense, real = _c_ns_per_step(d, f"{name}{prec[0]}", work, amp, prec,
                                                    **kw)
                rows.append({"name": f"C step {label} ({prec}, -O2)", "value": ns,
                             "unit": "ns/step",
                             "baseline_name": "naive dense C update, same order",
                             "baseline": ns_dense, "ratio": ns_dense / ns,
                             "target": ">= 1 (no slower than dense)"})
            base = _numpy_ns_per_step(real, amp)
            rows.append({"name": f"C step {label} (float32) vs numpy", "value": ns,
                         "unit": "ns/step", "baseline_name": "numpy step loop",
                         "baseline": base, "ratio": base / ns, "target": "report"})
    return rows


if __name__ == "__main__":
    for row in run():
        print(row)
