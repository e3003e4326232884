"""Render the controller C core (``NAME.h``, ``NAME.c`` and the fixed ``rcrid_ctrl_core.h``).

Entry point :func:`generate_c`. As in the Reference FMUs, the algorithm lives in one fixed,
hand-written C source (``templates/c/rcrid_ctrl_core.h``, copied verbatim); the Jinja
templates emit only the coefficient tables, the sizes and the API header. The generated API
is in the Notes of :func:`generate_c`; precision, fault policy and anti-windup are
specified in ``docs/fmus.md``.
"""

from __future__ import annotations

import hashlib
import importlib.resources
import keyword
import re
from dataclasses import dataclass
from pathlib import Path

import control
import jinja2
import numpy as np
from rcrid.codegen.discretize import DiscreteController
from rcrid.codegen.realization import DeltaRealization, check_precision, realize

from rcrid import __version__
from rcrid.cnames import C_KEYWORDS
from rcrid.errors import CodegenError, InputError

__all__ = ["CORE_FILE", "GCC_FLAGS", "STATE_BLOCK", "CSources", "codegen_provenance",
           "coefficient_checksum", "core_source", "file_sha256", "discretization_text",
           "generate_c", "render_c", "state_dim"]

#: states updated together by the C step (four accumulators; the state arrays are padded to
#: a multiple of it)
STATE_BLOCK = 4

#: the warning flags the generated code is tested with
GCC_FLAGS = ["-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-O2"]

_IDENT = re.compile(r"^[A-Za-z][A-Za-z0-9_]{0,40}$")


@dataclass
class CSources:
    """Result of :func:`generate_c`; iterates as ``(header, source)``."""

    name: str
    header: Path
    source: Path
    realization: DeltaRealization
    core: Path | None = None

    def __iter__(self):
        return iter((self.header, self.source))

    @property
    def paths(self) -> tuple[Path, ...]:
        """Every file of the C core (header, tables, fixed algorithm)."""
        return (self.header, self.source) + ((self.core,) if self.core else ())


def _check_name(name: str) -> str:
    if not isinstance(name, str) or not _IDENT.match(name) or name in C_KEYWORDS \
            or keyword.iskeyword(name):
        raise InputError(f"controller name {name!r} must be a C identifier (letter first, then "
                         "letters/digits/_, at most 41 characters, not a keyword)")
    return name


def _env() -> jinja2.Environment:
    root = importlib.resources.files("rcrid.templates") / "c"
    return jinja2.Environment(loader=jinja2.FileSystemLoader(str(root)),
                              undefined=jinja2.StrictUndefined, keep_trailing_newline=True,
                              autoescape=False)


CORE_FILE = "rcrid_ctrl_core.h"


def core_source() -> str:
    """Text of the fixed algorithm ``rcrid_ctrl_core.h`` (copied next to every controller)."""
    return (importlib.resources.files("rcrid.templates") / "c" / CORE_FILE).read_text()


def _lit(x: float, precision: str) -> str:
    """C literal that round-trips exactly (shortest repr; float32: 9 digits + f)."""
    x = float(x)
    if not np.isfinite(x):
        raise CodegenError(f"non-finite coefficient {x} cannot be emitted")
    if precision == "float32":
        s = f"{float(np.float32(x)):.9g}"
        if "e" not in s and "." not in s:
            s += ".0"
        return s + "f"
    s = repr(x)
    return s


def _rows(M, precision, shape):
    """Rows of C literals of ``M`` padded with zeros to ``shape`` (C forbids empty arrays)."""
    M = np.asarray(M, dtype=float)
    full = np.zeros(shape)
    if M.size:
        full[:M.shape[0], :M.shape[1]] = M
    return [", ".join(_lit(v, precision) for v in row) for row in full]


def state_dim(n: int) -> int:
    """Array dimension of ``n`` states in the C core: ``n`` rounded up to a multiple of
    :data:`STATE_BLOCK`, at least one block (the step updates a block of states at a time;
    the padding states have zero rows and columns and stay exactly 0)."""
    return max(STATE_BLOCK, -(-int(n) // STATE_BLOCK) * STATE_BLOCK)


def _check_structure(real: DeltaRealization) -> None:
    """The C step skips the columns left of ``k - 1`` in row ``k`` of ``A``: they must be 0
    (upper quasi-triangular, as :func:`rcrid.codegen.realization.realize` makes it)."""
    A = np.asarray(real.A, float)
    if A.size and np.any(np.tril(A, -2) != 0.0):
        raise CodegenError("the realization's A is not upper quasi-triangular (non-zero below "
                           "the sub-diagonal); build it with codegen.realization.realize")


def _c_comment(s: str) -> str:
    return str(s).replace("*/", "* /").replace("\n", " ")


def discretization_text(info: dict) -> str:
    """Human-readable discretization method of a realization's ``info``."""
    meth = info.get("method", "?")
    if meth == "tustin":
        pw = info.get("prewarp_hz")
        return (f"Tustin, prewarped at {float(pw)!r} Hz" if pw else "Tustin (no prewarping)")
    if meth == "zoh":
        return "zero-order hold"
    return "given discrete system"


def coefficient_checksum(real: DeltaRealization) -> str:
    """SHA-256 of the emitted coefficients (the C literals of every table, in table order)."""
    prec = real.precision
    n, m, p = real.nstates, real.ninputs, real.noutputs
    nd = state_dim(n)
    parts = [_lit(real.ts, prec)]
    for M, shape in ((np.asarray(real.A).T, (nd, nd)), (np.asarray(real.B).T, (m, nd)),
                     (np.asarray(real.L).T, (p, nd)), (real.C, (p, nd)), (real.D, (p, m)),
                     (real.P, (nd, p))):
        parts.extend(_rows(M, prec, shape))
    for v in (real.u_min, real.u_max, real.u_safe, real.e_max):
        parts.append(", ".join(_lit(x, prec) for x in v))
    parts.append(" ".join(str(int(v)) for v in real.row_start))
    parts.append(str(int(real.fault_hold)))
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()


def file_sha256(path) -> str:
    """SHA-256 (hex) of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def codegen_provenance(study_hash: str | None, controller_file=None) -> dict:
    """Provenance keyword arguments of :func:`generate_c` for sources generated from a
    controller file: its SHA-256 and the command that regenerates the sources from it.

    The text names only the file's base name, so it is the same wherever the run folder
    lives (the sources regenerate byte for byte from a moved or copied run).
    """
    if controller_file is None:
        return {"study_hash": study_hash}
    name = Path(controller_file).name
    return {"study_hash": study_hash, "controller_sha256": file_sha256(controller_file),
            "regen": f"rcrid codegen {name} --out DIR (every option from its meta 'deploy')"}


def render_c(real: DeltaRealization, name: str, study_hash: str | None = None,
             method_text: str | None = None, controller_sha256: str | None = None,
             regen: str | None = None) -> tuple[str, str]:
    """Render ``(header_text, source_text)`` for a realization.

    ``study_hash``, ``controller_sha256`` (of the controller file the realization comes
    from) and ``regen`` (the command that regenerates the sources) go into the provenance
    block of the header.
    """
    name = _check_name(name)
    prec = real.precision
    n, m, p = real.nstates, real.ninputs, real.noutputs
    _check_structure(real)
    nd = state_dim(n)
    info = real.info
    if method_text is None:
        method_text = discretization_text(info)
    pw = info.get("prewarp_hz")
    aw = info.get("antiwindup", "none")
    if aw == "observer":
        aw_text = (f"back-calculation L (u - v) into the state (observer type), corner "
                   f"{info['aw_hz']:.6g} Hz;\n *                  no effect while no channel "
                   "saturates (u - v = 0 exactly).")
    else:
        aw_text = "none (naive output clamp)"
    real_t = "double" if prec == "double" else "float"
    lit = lambda v: _lit(v, prec)  # noqa: E731
    core = core_source()
    ctx = {
        "name": name,
        "guard": f"{name.upper()}_H_INCLUDED",
        "version": __version__,
        "study_hash": _c_comment(study_hash or "none (not generated from a study)"),
        "controller_sha256": _c_comment(f"sha256 {controller_sha256}" if controller_sha256
                                        else "none (not generated from a controller file)"),
        "core_sha256": hashlib.sha256(core.encode()).hexdigest(),
        "coef_sha256": coefficient_checksum(real),
        "regen_text": _c_comment(regen or "generate_c() from Python (no command line)"),
        "prewarp_text": f"; prewarp {float(pw)!r} Hz" if pw else "; no prewarp",
        "ts_repr": repr(float(real.ts)),
        "ts_lit": lit(real.ts),
        "fs_repr": f"{1.0 / real.ts:.10g}",
        "method_text": _c_comment(method_text),
        "precision": prec,
        "real_t": real_t,
        "real_max": "DBL_MAX" if prec == "double" else "FLT_MAX",
        "zero_lit": lit(0.0),
        "one_lit": lit(1.0),
        "unit_roundoff": f"{real.unit_roundoff:.3g}",
        "nstates": n,
        "nstates_dim": nd,
        "n_integrators": info.get("pole_margins", {}).get("n_integrators", 0),
        "pole_margin": f"{info.get('pole_margin', float('inf')):.3g}",
        "m": m,
        "p": p,
        "hold": int(real.fault_hold),
        "magic": hashlib.sha256(name.encode()).hexdigest()[:8].upper(),
        "x_max_lit": lit(real.x_max),
        "umin_list": ", ".join(lit(v) for v in real.u_min),
        "umax_list": ", ".join(lit(v) for v in real.u_max),
        "usafe_list": ", ".join(lit(v) for v in real.u_safe),
        "emax_list": ", ".join(lit(v) for v in real.e_max),
        "inputs": [{"name": _c_comment(a), "unit": _c_comment(b), "emax": f"{float(em):g}"}
                   for a, b, em in zip(real.input_names, real.input_units, real.e_max,
                                       strict=True)],
        "outputs": [{"name": _c_comment(a), "unit": _c_comment(b), "umin": repr(float(lo)),
                     "umax": repr(float(hi)), "usafe": repr(float(us))}
                    for a, b, lo, hi, us in zip(real.output_names, real.output_units, real.u_min,
                                                real.u_max, real.u_safe, strict=True)],
        "aw_text": aw_text,
        "AT": _rows(np.asarray(real.A).T, prec, (nd, nd)),
        "BT": _rows(np.asarray(real.B).T, prec, (m, nd)),
        "LT": _rows(np.asarray(real.L).T, prec, (p, nd)),
        "C": _rows(real.C, prec, (p, nd)),
        "D": _rows(real.D, prec, (p, m)),
        "P": _rows(real.P, prec, (nd, p)),
        "row_start": ", ".join(str(int(v)) + "u" for v in real.row_start) if n else "0u",
    }
    env = _env()
    return env.get_template("NAME.h.j2").render(**ctx), env.get_template("NAME.c.j2").render(**ctx)


def generate_c(dctrl, name, outdir, *, precision="double", u_min=-10.0, u_max=10.0,
               antiwindup="observer", aw_hz=None, min_margin=100.0, study_hash=None,
               input_names=None, output_names=None, input_units=None, output_units=None,
               max_error=None, fault_hold=None, controller_sha256=None, regen=None):
    """Write ``NAME.h``, ``NAME.c`` and the fixed ``rcrid_ctrl_core.h`` for a controller.

    Parameters
    ----------
    dctrl : DeltaRealization, DiscreteController or discrete StateSpace
        A ready realization (used as is), the output of
        :func:`rcrid.codegen.discretize.discretize`, or a discrete python-control StateSpace
        (controller input ``e = r - y``, (m,), output ``u``, (p,)).
    name : str
        C identifier used as the prefix of every symbol (``NAME_step``, ``NAME_t``...).
    outdir : path
        Directory to write into (created if missing).
    precision, u_min, u_max, antiwindup, aw_hz, min_margin, input_names, output_names, \
input_units, output_units, max_error, fault_hold
        Passed to :func:`rcrid.codegen.realization.realize` (ignored for a DeltaRealization).
        ``precision`` is ``"double"`` or ``"float32"``.
    study_hash, controller_sha256, regen : str, optional
        Provenance written into the header (study hash, SHA-256 of the controller file, the
        command that regenerates these sources).

    Returns
    -------
    CSources
        ``.header``, ``.source``, ``.core`` (paths), ``.realization``; unpacks as
        ``h, c = ...``.

    Raises
    ------
    CodegenError
        If the pole-proximity margin is insufficient or a coefficient is not finite.

    Notes
    -----
    The generated API (see the header comment it writes), with ``real`` = ``double`` or
    ``float``::

        typedef struct NAME_s NAME_t;            /* full definition in NAME.h, caller-owned */
        void NAME_init(NAME_t *c);
        void NAME_reset(NAME_t *c);
        void NAME_clear_faults(NAME_t *c);
        void NAME_step(NAME_t *c, const real r[NAME_NUM_REF], const real y[NAME_NUM_MEAS],
                       real u[NAME_NUM_ACT], NAME_status_t *st);

    with ``NAME_NUM_REF``, ``NAME_NUM_MEAS``, ``NAME_NUM_ACT``, ``NAME_NUM_STATES``,
    ``NAME_TS``, ``NAME_U_MIN`` / ``NAME_U_MAX`` / ``NAME_U_SAFE`` / ``NAME_E_MAX`` (const
    arrays) and ``NAME_status_t`` (``fault``, ``latched``, ``count``, ``safe``,
    ``saturated[]``). The controller input is ``e = r - y``. The fault policy is documented in
    the header and in ``docs/fmus.md``.
    """
    name = _check_name(name)
    if isinstance(dctrl, DeltaRealization):
        real = dctrl
    elif isinstance(dctrl, DiscreteController | control.StateSpace):
        if isinstance(dctrl, control.StateSpace) and dctrl.dt in (0, None):
            raise InputError("generate_c needs a discrete controller; discretize the continuous "
                             "one first with codegen.discretize.discretize(ctrl, fs)")
        real = realize(dctrl, precision=check_precision(precision), u_min=u_min, u_max=u_max,
                       antiwindup=antiwindup, aw_hz=aw_hz, min_margin=min_margin,
                       input_names=input_names, output_names=output_names,
                       input_units=input_units, output_units=output_units,
                       max_error=max_error, fault_hold=fault_hold)
    else:
        raise InputError(f"cannot generate C from {type(dctrl).__name__}")
    h_text, c_text = render_c(real, name, study_hash=study_hash,
                              controller_sha256=controller_sha256, regen=regen)
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    h, c, core = out / f"{name}.h", out / f"{name}.c", out / CORE_FILE
    h.write_text(h_text)
    c.write_text(c_text)
    core.write_text(core_source())
    return CSources(name, h, c, real, core)
