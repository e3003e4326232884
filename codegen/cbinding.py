"""ctypes binding of a generated controller C core (for tests, cosim and benchmarks).

:func:`compile_shared` builds the generated ``NAME.c`` plus a small shim (sizeof, batch loop)
into a shared library with exactly the warning flags of :data:`rcrid.codegen.csource.GCC_FLAGS`;
:class:`CController` loads it and owns one instance (``NAME_t`` storage allocated from Python).
"""

from __future__ import annotations

import ctypes
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from rcrid.codegen.csource import GCC_FLAGS, CSources

from rcrid.errors import CodegenError, InputError

__all__ = ["CController", "Status", "compile_shared", "shim_source"]

_SHIM = """\
#include <float.h>
#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include "{name}.h"

size_t {name}_shim_sizeof(void);
void {name}_shim_dims(int d[5]);
double {name}_shim_ts(void);
void {name}_shim_limits(double umin[{name}_NUM_ACT], double umax[{name}_NUM_ACT]);
void {name}_shim_step({name}_t *c, const double *r, const double *y, double *u,
                      {name}_status_t *st);
void {name}_shim_run({name}_t *c, long n, const double *r, const double *y, double *u,
                     unsigned char *sat, int *fault);

size_t {name}_shim_sizeof(void) {{ return sizeof({name}_t); }}

void {name}_shim_dims(int d[5])
{{
    d[0] = (int){name}_NUM_REF;
    d[1] = (int){name}_NUM_MEAS;
    d[2] = (int){name}_NUM_ACT;
    d[3] = (int){name}_NUM_STATES;
    d[4] = (int)sizeof({name}_real_t);
}}

double {name}_shim_ts(void) {{ return (double){name}_TS; }}

void {name}_shim_limits(double umin[{name}_NUM_ACT], double umax[{name}_NUM_ACT])
{{
    unsigned int i;
    for (i = 0; i < {name}_NUM_ACT; ++i) {{
        umin[i] = (double){name}_U_MIN[i];
        umax[i] = (double){name}_U_MAX[i];
    }}
}}

/* double -> the controller's real type; out-of-range values become +-Inf (as IEEE does) */
static {name}_real_t {name}_shim_real(double v)
{{
    if (sizeof({name}_real_t) < sizeof(double)) {{
        if (v > (double)FLT_MAX) {{
            return ({name}_real_t)INFINITY;
        }}
        if (v < -(double)FLT_MAX) {{
            return -({name}_real_t)INFINITY;
        }}
    }}
    return ({name}_real_t)v;
}}

/* one step with double I/O: NULL pointers are passed on as NULL */
void {name}_shim_step({name}_t *c, const double *r, const double *y, double *u,
                      {name}_status_t *st)
{{
    {name}_real_t rr[{name}_NUM_REF], yy[{name}_NUM_MEAS], uu[{name}_NUM_ACT];
    unsigned int i;
    for (i = 0; i < {name}_NUM_REF; ++i) {{
        rr[i] = r != NULL ? {name}_shim_real(r[i]) : 0;
        yy[i] = y != NULL ? {name}_shim_real(y[i]) : 0;
    }}
    {name}_step(c, r != NULL ? rr : NULL, y != NULL ? yy : NULL, u != NULL ? uu : NULL, st);
    if (u != NULL) {{
        for (i = 0; i < {name}_NUM_ACT; ++i) {{
            u[i] = (double)uu[i];
        }}
    }}
}}

/* n steps; r, y: n x NUM_MEAS row-major, u, sat: n x NUM_ACT, fault: n */
void {name}_shim_run({name}_t *c, long n, const double *r, const double *y, double *u,
                     unsigned char *sat, int *fault)
{{
    long k;
    unsigned int i;
    {name}_status_t st;
    for (k = 0; k < n; ++k) {{
        {name}_shim_step(c, r + k * {name}_NUM_REF, y + k * {name}_NUM_MEAS,
                         u + k * {name}_NUM_ACT, &st);
        for (i = 0; i < {name}_NUM_ACT; ++i) {{
            sat[k * {name}_NUM_ACT + i] = st.saturated[i];
        }}
        fault[k] = (int)st.fault;
    }}
}}
"""


def shim_source(name: str) -> str:
    """C source of the test shim for controller ``name``."""
    return _SHIM.format(name=name)


def compile_shared(source, name=None, outdir=None, flags=None, extra_flags=()):
    """Compile ``NAME.c`` (+ shim) into ``libNAME.so``; returns the library path.

    Parameters
    ----------
    source : path or CSources
        The generated ``.c`` file (its ``.h`` must sit next to it).
    name : str, optional
        Symbol prefix (default: the file stem).
    outdir : path, optional
        Where to put the shim and the library (default: a new temporary directory).
    flags : list of str, optional
        Compiler flags (default :data:`GCC_FLAGS`), ``-shared -fPIC`` are added.
    """
    if isinstance(source, CSources):
        name = name or source.name
        source = source.source
    source = Path(source)
    if not source.is_file():
        raise InputError(f"C source {source} does not exist")
    name = name or source.stem
    outdir = Path(tempfile.mkdtemp(prefix=f"rcrid_{name}_")) if outdir is None else Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    shim = outdir / f"{name}_shim.c"
    shim.write_text(shim_source(name))
    lib = outdir / f"lib{name}.so"
    gcc = shutil.which("gcc")
    if gcc is None:
        raise CodegenError("gcc not found on PATH; cannot build the controller library")
    cmd = [gcc, *(GCC_FLAGS if flags is None else flags), *extra_flags, "-shared", "-fPIC",
           "-I", str(source.parent), str(source), str(shim), "-o", str(lib)]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise CodegenError(f"compiling {source} failed:\n{' '.join(cmd)}\n{res.stderr}")
    return lib


@dataclass
class Status:
    """Per-step status: ``saturated`` (p,) bool, ``fault`` bits of this step (0 = none),
    ``latched`` (every bit since init/reset/clear), ``count`` (faulty steps), ``safe``
    (output is the safe value)."""

    saturated: np.ndarray
    fault: int
    latched: int = 0
    count: int = 0
    safe: bool = False


class CController:
    """One instance of a generated controller, stepped through ctypes.

    Parameters
    ----------
    lib_or_sources : CSources, path to ``NAME.c``, or path to a library from
        :func:`compile_shared`.
    name : str, optional
        Symbol prefix (default: from the CSources / file name).

    Examples
    --------
    >>> cc = CController(generate_c(dctrl, "ctrl", outdir))   # doctest: +SKIP
    >>> u, status = cc.step([0.0], [1e-3])                     # doctest: +SKIP
    """

    def __init__(self, lib_or_sources, name=None, *, _lib=None):
        if _lib is not None:
            self._lib, self.name, self.lib_path = _lib
        else:
            obj = lib_or_sources
            if isinstance(obj, CSources):
                name = name or obj.name
                path = compile_shared(obj, name)
            else:
                p = Path(obj)
                if p.suffix == ".c":
                    name = name or p.stem
                    path = compile_shared(p, name)
                elif p.suffix == ".so":
                    name = name or (p.stem[3:] if p.stem.startswith("lib") else p.stem)
                    path = p
                else:
                    raise InputError(f"expected CSources, a .c file or a .so library, got {obj!r}")
            self.name, self.lib_path = name, path
            self._lib = ctypes.CDLL(str(path))
        lib, nm = self._lib, self.name
        self._f_init = getattr(lib, f"{nm}_init")
        self._f_reset = getattr(lib, f"{nm}_reset")
        # the double-I/O wrapper (converts for a float32 core); NAME_step itself is _f_core
        self._f_step = getattr(lib, f"{nm}_shim_step")
        self._f_core = getattr(lib, f"{nm}_step")
        self._f_clear = getattr(lib, f"{nm}_clear_faults")
        self._f_clear.argtypes, self._f_clear.restype = [ctypes.c_void_p], None
        self._f_run = getattr(lib, f"{nm}_shim_run")
        for f in (self._f_init, self._f_reset):
            f.argtypes, f.restype = [ctypes.c_void_p], None
        dp = ctypes.POINTER(ctypes.c_double)
        self._f_step.argtypes = [ctypes.c_void_p, dp, dp, dp, ctypes.c_void_p]
        self._f_step.restype = None
        self._f_run.argtypes = [ctypes.c_void_p, ctypes.c_long, dp, dp, dp,
                                ctypes.POINTER(ctypes.c_ubyte), ctypes.POINTER(ctypes.c_int)]
        self._f_run.restype = None
        getattr(lib, f"{nm}_shim_sizeof").restype = ctypes.c_size_t
        getattr(lib, f"{nm}_shim_ts").restype = ctypes.c_double
        dims = (ctypes.c_int * 5)()
        getattr(lib, f"{nm}_shim_dims")(dims)
        self.nref, self.nmeas, self.nact, self.nstates, real_size = list(dims)
        self.precision = "double" if real_size == 8 else "float32"
        self.ts = float(getattr(lib, f"{nm}_shim_ts")())
        self.u_min = np.zeros(self.nact)
        self.u_max = np.zeros(self.nact)
        getattr(lib, f"{nm}_shim_limits")(self.u_min.ctypes.data_as(dp),
                                          self.u_max.ctypes.data_as(dp))
        size = int(getattr(lib, f"{nm}_shim_sizeof")())
        self._inst = (ctypes.c_char * size)()
        # NAME_status_t: uint32_t fault, latched, count; uint8_t safe, saturated[p]
        fields = [("fault", ctypes.c_uint32), ("latched", ctypes.c_uint32),
                  ("count", ctypes.c_uint32), ("safe", ctypes.c_uint8),
                  ("saturated", ctypes.c_uint8 * self.nact)]
        self._Status = type("st", (ctypes.Structure,), {"_fields_": fields})
        self._f_init(ctypes.addressof(self._inst))

    def spawn(self) -> CController:
        """A new, independent instance sharing the loaded library."""
        return CController(None, _lib=(self._lib, self.name, self.lib_path))

    def reset(self):
        self._f_reset(ctypes.addressof(self._inst))

    def clear_faults(self):
        """Clear the latched fault bits."""
        self._f_clear(ctypes.addressof(self._inst))

    def step(self, r, y):
        """One sample. Returns ``(u (p,), Status)``."""
        r = np.ascontiguousarray(r, dtype=float).reshape(self.nref)
        y = np.ascontiguousarray(y, dtype=float).reshape(self.nmeas)
        u = np.zeros(self.nact)
        st = self._Status()
        dp = ctypes.POINTER(ctypes.c_double)
        self._f_step(ctypes.addressof(self._inst), r.ctypes.data_as(dp), y.ctypes.data_as(dp),
                     u.ctypes.data_as(dp), ctypes.addressof(st))
        return u, Status(np.array(st.saturated[:], dtype=bool), int(st.fault),
                         int(st.latched), int(st.count), bool(st.safe))

    def run(self, r, y):
        """``N`` steps in one C loop. ``r``, ``y``: (N, m). Returns ``u (N, p)``,
        ``saturated (N, p)`` bool, ``fault (N,)`` int."""
        r = np.ascontiguousarray(np.asarray(r, dtype=float).reshape(-1, self.nref))
        y = np.ascontiguousarray(np.asarray(y, dtype=float).reshape(-1, self.nmeas))
        if r.shape[0] != y.shape[0]:
            raise InputError(f"r has {r.shape[0]} rows but y has {y.shape[0]}")
        N = r.shape[0]
        u = np.zeros((N, self.nact))
        sat = np.zeros((N, self.nact), dtype=np.uint8)
        fault = np.zeros(N, dtype=np.intc)
        dp = ctypes.POINTER(ctypes.c_double)
        self._f_run(ctypes.addressof(self._inst), N, r.ctypes.data_as(dp), y.ctypes.data_as(dp),
                    u.ctypes.data_as(dp), sat.ctypes.data_as(ctypes.POINTER(ctypes.c_ubyte)),
                    fault.ctypes.data_as(ctypes.POINTER(ctypes.c_int)))
        return u, sat.astype(bool), fault.astype(int)

    def state_bytes(self) -> bytes:
        """Raw copy of the instance struct (the complete controller state)."""
        return bytes(self._inst)
