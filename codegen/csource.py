"""Render the controller C core (``NAME.h`` / ``NAME.c``) from the Jinja templates.

Entry point :func:`generate_c`. The generated API (see the header comment it writes)::

    typedef struct NAME_s NAME_t;            /* full definition in NAME.h, caller-owned */
    void NAME_init(NAME_t *c);
    void NAME_reset(NAME_t *c);
    void NAME_step(NAME_t *c, const double r[NAME_NUM_REF], const double y[NAME_NUM_MEAS],
                   double u[NAME_NUM_ACT], NAME_status_t *st);

with ``NAME_NUM_REF``, ``NAME_NUM_MEAS``, ``NAME_NUM_ACT``, ``NAME_NUM_STATES``, ``NAME_TS``,
``NAME_U_MIN`` / ``NAME_U_MAX`` (const arrays) and ``NAME_status_t`` (``saturated[]``,
``fault``). The controller input is ``e = r - y``.
"""

from __future__ import annotations

import importlib.resources
import keyword
import re
from dataclasses import dataclass
from pathlib import Path

import control
import jinja2
import numpy as np

from codegen.discretize import DiscreteController
from codegen.realization import DeltaRealization, realize
from rcrid import __version__
from rcrid.errors import CodegenError, InputError

__all__ = ["GCC_FLAGS", "CSources", "generate_c", "render_c"]

#: the warning flags the generated code is tested with
GCC_FLAGS = ["-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-O2"]

_C_KEYWORDS = set("""auto break case char const continue default do double else enum extern
float for goto if inline int long register restrict return short signed sizeof static struct
switch typedef union unsigned void volatile while _Bool _Complex _Imaginary""".split())
_IDENT = re.compile(r"^[A-Za-z][A-Za-z0-9_]{0,40}$")


@dataclass
class CSources:
    """Result of :func:`generate_c`; iterates as ``(header, source)``."""

    name: str
    header: Path
    source: Path
    realization: DeltaRealization

    def __iter__(self):
        return iter((self.header, self.source))

    @property
    def paths(self) -> tuple[Path, Path]:
        return self.header, self.source


def _check_name(name: str) -> str:
    if not isinstance(name, str) or not _IDENT.match(name) or name in _C_KEYWORDS \
            or keyword.iskeyword(name):
        raise InputError(f"controller name {name!r} must be a C identifier (letter first, then "
                         "letters/digits/_, at most 41 characters, not a keyword)")
    return name


def _env() -> jinja2.Environment:
    root = importlib.resources.files("rcrid.templates") / "c"
    return jinja2.Environment(loader=jinja2.FileSystemLoader(str(root)),
                              undefined=jinja2.StrictUndefined, keep_trailing_newline=True,
                              autoescape=False)


def _lit(x: float, precision: str) -> str:
    """C literal that round-trips exactly (shortest repr; float32: 9 digits + f)."""
    x = float(x)
    if not np.isfinite(x):
        raise CodegenError(f"non-finite coefficient {x} cannot be emitted")
    if precision == "single":
        s = f"{float(np.float32(x)):.9g}"
        if "e" not in s and "." not in s:
            s += ".0"
        return s + "f"
    s = repr(x)
    return s


def _rows(M, precision):
    M = np.atleast_2d(M)
    return [", ".join(_lit(v, precision) for v in row) for row in M]


def _c_comment(s: str) -> str:
    return str(s).replace("*/", "* /").replace("\n", " ")


def render_c(real: DeltaRealization, name: str, study_hash: str | None = None,
             method_text: str | None = None) -> tuple[str, str]:
    """Render ``(header_text, source_text)`` for a realization."""
    name = _check_name(name)
    prec = real.precision
    n, m, p = real.nstates, real.ninputs, real.noutputs
    info = real.info
    if method_text is None:
        meth = info.get("method", "?")
        if meth == "tustin":
            pw = info.get("prewarp_hz")
            method_text = f"Tustin, prewarped at {pw:.6g} Hz" if pw else "Tustin (no prewarping)"
        elif meth == "zoh":
            method_text = "zero-order hold"
        else:
            method_text = "given discrete system"
    aw = info.get("antiwindup", "none")
    if aw == "observer":
        aw_text = (f"back-calculation L (u - v) into the state (observer type), corner "
                   f"{info['aw_hz']:.6g} Hz;\n *                  no effect while no channel "
                   "saturates (u - v = 0 exactly).")
    else:
        aw_text = "none (naive output clamp)"
    real_t = "double" if prec == "double" else "float"
    ctx = {
        "name": name,
        "guard": f"{name.upper()}_H_INCLUDED",
        "version": __version__,
        "study_hash": _c_comment(study_hash or "none (not generated from a study)"),
        "ts_repr": repr(float(real.ts)),
        "fs_repr": f"{1.0 / real.ts:.10g}",
        "method_text": _c_comment(method_text),
        "precision": prec,
        "real_t": real_t,
        "unit_roundoff": f"{real.unit_roundoff:.3g}",
        "nstates": n,
        "nstates_dim": max(n, 1),
        "n_integrators": info.get("pole_margins", {}).get("n_integrators", 0),
        "pole_margin": f"{info.get('pole_margin', float('inf')):.3g}",
        "m": m,
        "p": p,
        "x_max_repr": repr(float(real.x_max)),
        "umin_list": ", ".join(repr(float(v)) for v in real.u_min),
        "umax_list": ", ".join(repr(float(v)) for v in real.u_max),
        "inputs": [{"name": _c_comment(a), "unit": _c_comment(b)}
                   for a, b in zip(real.input_names, real.input_units, strict=True)],
        "outputs": [{"name": _c_comment(a), "unit": _c_comment(b), "umin": repr(float(lo)),
                     "umax": repr(float(hi))}
                    for a, b, lo, hi in zip(real.output_names, real.output_units, real.u_min,
                                            real.u_max, strict=True)],
        "aw_text": aw_text,
        "A": _rows(real.A, prec) if n else [],
        "B": _rows(real.B, prec) if n else [],
        "C": _rows(real.C, prec) if n else [],
        "D": _rows(real.D, prec),
        "L": _rows(real.L, prec) if n else [],
        "row_start": ", ".join(str(int(v)) + "u" for v in real.row_start),
    }
    env = _env()
    return env.get_template("NAME.h.j2").render(**ctx), env.get_template("NAME.c.j2").render(**ctx)


def generate_c(dctrl, name, outdir, *, precision="double", u_min=-10.0, u_max=10.0,
               antiwindup="observer", aw_hz=None, min_margin=100.0, study_hash=None,
               input_names=None, output_names=None, input_units=None, output_units=None):
    """Write ``NAME.h`` and ``NAME.c`` for a discrete controller.

    Parameters
    ----------
    dctrl : DeltaRealization, DiscreteController or discrete StateSpace
        A ready realization (used as is), the output of
        :func:`codegen.discretize.discretize`, or a discrete python-control StateSpace
        (controller input ``e = r - y``, (m,), output ``u``, (p,)).
    name : str
        C identifier used as the prefix of every symbol (``NAME_step``, ``NAME_t``...).
    outdir : path
        Directory to write into (created if missing).
    precision, u_min, u_max, antiwindup, aw_hz, min_margin, input_names, output_names, \
input_units, output_units
        Passed to :func:`codegen.realization.realize` (ignored for a DeltaRealization).
    study_hash : str, optional
        Written into the header comment.

    Returns
    -------
    CSources
        ``.header``, ``.source`` (paths), ``.realization``; unpacks as ``h, c = ...``.

    Raises
    ------
    CodegenError
        If the pole-proximity margin is insufficient or a coefficient is not finite.
    """
    name = _check_name(name)
    if isinstance(dctrl, DeltaRealization):
        real = dctrl
    elif isinstance(dctrl, DiscreteController | control.StateSpace):
        if isinstance(dctrl, control.StateSpace) and dctrl.dt in (0, None):
            raise InputError("generate_c needs a discrete controller; discretize the continuous "
                             "one first with codegen.discretize.discretize(ctrl, fs)")
        real = realize(dctrl, precision=precision, u_min=u_min, u_max=u_max,
                       antiwindup=antiwindup, aw_hz=aw_hz, min_margin=min_margin,
                       input_names=input_names, output_names=output_names,
                       input_units=input_units, output_units=output_units)
    else:
        raise InputError(f"cannot generate C from {type(dctrl).__name__}")
    h_text, c_text = render_c(real, name, study_hash=study_hash)
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    h, c = out / f"{name}.h", out / f"{name}.c"
    h.write_text(h_text)
    c.write_text(c_text)
    return CSources(name, h, c, real)
