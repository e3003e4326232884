"""Reticle-stage plant FMU: doStep throughput at Ts = 100 us.

Each step is one full co-simulation exchange (set the 14 actuator voltages, doStep(Ts), get
the 14 sensors and the 6 decoupled coordinates), measured from a C driver that dlopens the
FMU binary (FMI 2 and 3, target >= 200 000 steps/s) and through fmpy's Python wrappers
(target >= 50 000 steps/s), against real time (10 000 steps/s) and a numpy loop of the same
exact-ZOH recursion in the same run.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path

import numpy as np

TS = 1e-4
REAL_TIME = 1.0 / TS  # steps per second needed for real time

DRIVER = r"""
#define _POSIX_C_SOURCE 199309L
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include "fmi2FunctionTypes.h"
#include "fmi3FunctionTypes.h"

#define STEP 1e-4

static void logger2(fmi2ComponentEnvironment e, fmi2String n, fmi2Status s, fmi2String c,
                    fmi2String m, ...)
{
    (void)e; (void)n; (void)c;
    fprintf(stderr, "[%d] %s\n", (int)s, m);
}

static void logger3(fmi3InstanceEnvironment e, fmi3Status s, fmi3String c, fmi3String m)
{
    (void)e; (void)c;
    fprintf(stderr, "[%d] %s\n", (int)s, m);
}

static double now(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

#define SYM(T, name) T *name = (T *)dlsym(lib, #name); \
    if (!name) { fprintf(stderr, "missing %s\n", #name); return 2; }
#define CHECK(x) if ((x) > 1) { fprintf(stderr, "call failed: %s\n", #x); return 3; }

int main(int argc, char **argv)
{
    /* argv: version so_path token nsteps nu vr_u0 ny vr_y0 */
    int version = atoi(argv[1]);
    const char *so = argv[2], *token = argv[3];
    long n = atol(argv[4]);
    int nu = atoi(argv[5]), vu0 = atoi(argv[6]), ny = atoi(argv[7]), vy0 = atoi(argv[8]);
    unsigned int vru[64], vry[64];
    double u[64], y[64], t0, t1, chk = 0.0;
    long k;
    int i;
    void *lib = dlopen(so, RTLD_NOW | RTLD_LOCAL);
    (void)argc;
    if (!lib) { fprintf(stderr, "%s\n", dlerror()); return 1; }
    for (i = 0; i < nu; i++) vru[i] = (unsigned int)(vu0 + i);
    for (i = 0; i < ny; i++) vry[i] = (unsigned int)(vy0 + i);
    if (version == 2) {
        fmi2CallbackFunctions cb = {logger2, calloc, free, NULL, NULL};
        fmi2Component c;
        SYM(fmi2InstantiateTYPE, fmi2Instantiate)
        SYM(fmi2SetupExperimentTYPE, fmi2SetupExperiment)
        SYM(fmi2EnterInitializationModeTYPE, fmi2EnterInitializationMode)
        SYM(fmi2ExitInitializationModeTYPE, fmi2ExitInitializationMode)
        SYM(fmi2SetRealTYPE, fmi2SetReal)
        SYM(fmi2GetRealTYPE, fmi2GetReal)
        SYM(fmi2DoStepTYPE, fmi2DoStep)
        SYM(fmi2FreeInstanceTYPE, fmi2FreeInstance)
        c = fmi2Instantiate("bench", fmi2CoSimulation, token, "", &cb, fmi2False, fmi2False);
        if (!c) return 4;
        CHECK(fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0))
        CHECK(fmi2EnterInitializationMode(c))
        CHECK(fmi2ExitInitializationMode(c))
        t0 = now();
        for (k = 0; k < n; k++) {
            for (i = 0; i < nu; i++) u[i] = 1e-3 * (double)((k + i) % 7);
            CHECK(fmi2SetReal(c, vru, (size_t)nu, u))
            CHECK(fmi2DoStep(c, (double)k * STEP, STEP, fmi2True))
            CHECK(fmi2GetReal(c, vry, (size_t)ny, y))
            chk += y[0];
        }
        t1 = now();
        fmi2FreeInstance(c);
    } else {
        fmi3Instance c;
        fmi3Boolean ev, term, early;
        fmi3Float64 last;
        SYM(fmi3InstantiateCoSimulationTYPE, fmi3InstantiateCoSimulation)
        SYM(fmi3EnterInitializationModeTYPE, fmi3EnterInitializationMode)
        SYM(fmi3ExitInitializationModeTYPE, fmi3ExitInitializationMode)
        SYM(fmi3SetFloat64TYPE, fmi3SetFloat64)
        SYM(fmi3GetFloat64TYPE, fmi3GetFloat64)
        SYM(fmi3DoStepTYPE, fmi3DoStep)
        SYM(fmi3FreeInstanceTYPE, fmi3FreeInstance)
        c = fmi3InstantiateCoSimulation("bench", token, "", fmi3False, fmi3False, fmi3False,
                                        fmi3False, NULL, 0, NULL, logger3, NULL);
        if (!c) return 4;
        CHECK(fmi3EnterInitializationMode(c, fmi3False, 0.0, 0.0, fmi3False, 0.0))
        CHECK(fmi3ExitInitializationMode(c))
        t0 = now();
        for (k = 0; k < n; k++) {
            for (i = 0; i < nu; i++) u[i] = 1e-3 * (double)((k + i) % 7);
            CHECK(fmi3SetFloat64(c, vru, (size_t)nu, u, (size_t)nu))
            CHECK(fmi3DoStep(c, (double)k * STEP, STEP, fmi3True, &ev, &term, &early, &last))
            CHECK(fmi3GetFloat64(c, vry, (size_t)ny, y, (size_t)ny))
            chk += y[0];
        }
        t1 = now();
        fmi3FreeInstance(c);
    }
    printf("%.6e %.17g\n", (double)n / (t1 - t0), chk);
    return 0;
}
"""


def _build_fmus() -> dict:
    from rcrid.codegen.plantfmu import build_plant_file, default_build_dir

    from rcrid.plants import plant_file

    return build_plant_file(plant_file("reticle_stage"), default_build_dir())


def _vr_layout(path):
    from fmpy import read_model_description

    md = read_model_description(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    nu = sum(1 for v in md.modelVariables if v.causality == "input")
    outs = [v for v in md.modelVariables if v.causality == "output" and
            v.type in ("Real", "Float64")]
    # inputs u1..u14 and outputs y1..y14, q_x..q_Rz have consecutive value references
    return md, vr["u1"], nu, vr["y1"], len(outs)


def c_driver_rate(paths: dict, n: int = 200_000) -> dict[int, float]:
    from rcrid.codegen.fmu import fmi_headers_dir

    rates = {}
    with tempfile.TemporaryDirectory(prefix="rcrid-bench-fmu-") as tmp:
        tmp = Path(tmp)
        (tmp / "driver.c").write_text(DRIVER.replace("#define STEP 1e-4", f"#define STEP {TS!r}"))
        exe = tmp / "driver"
        subprocess.run(["gcc", "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror",
                        "-Wno-unused-parameter", f"-I{fmi_headers_dir()}", str(tmp / "driver.c"),
                        "-o", str(exe), "-ldl"], check=True, capture_output=True, text=True)
        for version, path in paths.items():
            md, vu0, nu, vy0, ny = _vr_layout(path)
            d = tmp / f"fmi{version}"
            with zipfile.ZipFile(path) as z:
                z.extractall(d)
            plat = "linux64" if version == 2 else "x86_64-linux"
            so = d / "binaries" / plat / f"{md.coSimulation.modelIdentifier}.so"
            best = 0.0
            for _ in range(3):
                out = subprocess.run([str(exe), str(version), str(so), md.guid, str(n),
                                      str(nu), str(vu0), str(ny), str(vy0)],
                                     check=True, capture_output=True, text=True)
                best = max(best, float(out.stdout.split()[0]))
            rates[version] = best
    return rates


def fmpy_rate(paths: dict, n: int = 30_000, low_level: bool = False,
              raw: bool = False) -> dict[int, float]:
    """Steps/s through fmpy. ``low_level=False``: the convenience wrappers
    (``setReal(list, list)``, ``doStep``, ``getReal(list)``), which build ctypes arrays on
    every call; ``low_level=True``: fmpy's ``fmi2SetReal``/``fmi3SetFloat64``... methods
    (status checked by fmpy) with preallocated ctypes buffers; ``raw=True``: the ctypes
    function pointers fmpy loaded (``fmu._functions``), status checked here."""
    import ctypes

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from _fmu_driver import Slave

    un = [f"u{i + 1}" for i in range(14)]
    yn = [f"y{i + 1}" for i in range(14)] + ["q_x", "q_y", "q_z", "q_Rx", "q_Ry", "q_Rz"]
    rates = {}
    for version, path in paths.items():
        s = Slave(path).init()
        try:
            vru, vry = s.vrs(un), s.vrs(yn)
            f, c = s.fmu, s.c
            if not low_level:
                setv = f.setReal if version == 2 else f.setFloat64
                getv = f.getReal if version == 2 else f.getFloat64
                u = [1e-3] * 14
                t0 = time.perf_counter()
                for k in range(n):
                    setv(vru, u)
                    f.doStep(k * TS, TS)
                    getv(vry)
            else:
                au = (ctypes.c_uint32 * 14)(*vru)
                ay = (ctypes.c_uint32 * 20)(*vry)
                bu = (ctypes.c_double * 14)(*([1e-3] * 14))
                by = (ctypes.c_double * 20)()
                p = f"fmi{version}"
                names = [p + "SetReal", p + "DoStep", p + "GetReal"] if version == 2 else \
                    [p + "SetFloat64", p + "DoStep", p + "GetFloat64"]
                if raw:
                    fset, fstep, fget = (f._functions[nm] for nm in names)
                else:
                    fset, fstep, fget = (getattr(f, nm) for nm in names)
                if version == 2:
                    t0 = time.perf_counter()
                    for k in range(n):
                        if fset(c, au, 14, bu) | fstep(c, k * TS, TS, 1) | fget(c, ay, 20, by):
                            raise RuntimeError("FMI call failed")
                else:
                    flags = [ctypes.byref(ctypes.c_bool()) for _ in range(3)]
                    last = ctypes.byref(ctypes.c_double())
                    t0 = time.perf_counter()
                    for k in range(n):
                        if fset(c, au, 14, bu, 14) | fstep(c, k * TS, TS, True, *flags, last) \
                                | fget(c, ay, 20, by, 20):
                            raise RuntimeError("FMI call failed")
            rates[version] = n / (time.perf_counter() - t0)
        finally:
            s.close()
    return rates


def numpy_rate(n: int = 30_000) -> float:
    from rcrid.codegen.plantfmu import load_plant_model

    from rcrid.lti import zoh
    from rcrid.plants import plant_file

    m = load_plant_model(plant_file("reticle_stage"))
    Ad, Bd = zoh(m.A, m.B, TS)
    C, Ty = m.C, m.Ty
    x = np.zeros(Ad.shape[0])
    u = np.full(m.B.shape[1], 1e-3)
    t0 = time.perf_counter()
    for _ in range(n):
        y = C @ x
        Ty @ y
        x = Ad @ x + Bd @ u
    return n / (time.perf_counter() - t0)


def run() -> list[dict]:
    paths = _build_fmus()
    c_rates = c_driver_rate(paths)
    py_rates = fmpy_rate(paths)
    ll_rates = fmpy_rate(paths, low_level=True)
    raw_rates = fmpy_rate(paths, low_level=True, raw=True)
    np_rate = numpy_rate()
    rows = []
    for v in (2, 3):
        rows.append({"name": f"reticle FMU set+doStep+get, C driver (FMI {v})",
                     "value": c_rates[v], "unit": "steps/s",
                     "baseline_name": "real time at Ts=100us", "baseline": REAL_TIME,
                     "ratio": c_rates[v] / REAL_TIME, "target": ">= 200000 steps/s"})
    for v in (2, 3):
        rows.append({"name": f"reticle FMU set+doStep+get, fmpy low-level (FMI {v})",
                     "value": ll_rates[v], "unit": "steps/s",
                     "baseline_name": "real time at Ts=100us", "baseline": REAL_TIME,
                     "ratio": ll_rates[v] / REAL_TIME, "target": ">= 50000 steps/s"})
    for v in (2, 3):
        rows.append({"name": f"reticle FMU set+doStep+get, fmpy-loaded ctypes (FMI {v})",
                     "value": raw_rates[v], "unit": "steps/s",
                     "baseline_name": "real time at Ts=100us", "baseline": REAL_TIME,
                     "ratio": raw_rates[v] / REAL_TIME, "target": ">= 50000 steps/s"})
    for v in (2, 3):
        rows.append({"name": f"reticle FMU set+doStep+get, fmpy wrappers (FMI {v})",
                     "value": py_rates[v], "unit": "steps/s",
                     "baseline_name": "real time at Ts=100us", "baseline": REAL_TIME,
                     "ratio": py_rates[v] / REAL_TIME, "target": "(convenience API)"})
    rows.append({"name": "reticle FMU C driver vs numpy ZOH loop (FMI 2)",
                 "value": c_rates[2], "unit": "steps/s",
                 "baseline_name": "numpy loop, same recursion", "baseline": np_rate,
                 "ratio": c_rates[2] / np_rate, "target": "> 1"})
    return rows


if __name__ == "__main__":  # pragma: no cover
    for r in run():
        print(f"{r['name']:55s} {r['value']:12.0f} {r['unit']:8s} x{r['ratio']:8.1f} "
              f"vs {r['baseline_name']} ({r['target']})")
