"""The controller file: one ``.npz`` format and one reader for all commands that take one.

The pipeline writes it (``artifacts/controller.npz``, :func:`save_controller`, layout in its
Notes); ``rcrid cosim``, ``rcrid hil`` and ``rcrid codegen`` read it with
:func:`load_controller`, which also reads a plain ``.npz`` of ``A, B, C, D[, Ts]`` and never
unpickles, and :func:`load_for_study` converts it to the volts the deployed controller
outputs.
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path

import control
import numpy as np

from rcrid.errors import InputError
from rcrid.jsonable import to_jsonable

__all__ = ["save_controller", "load_controller", "load_for_study", "controller_in_volts",
           "output_unit", "find_run_controller", "read_npz", "FORMAT", "VERSION"]

log = logging.getLogger(__name__)

FORMAT = "rcrid-controller"
VERSION = 1
#: largest controller file read (bytes): a controller of a few hundred states is < 10 MB
MAX_BYTES = 64 * 2**20


def _meta_json(meta):
    # non-finite values stay readable ("inf"), as in the DK history
    try:
        return to_jsonable(meta or {}, nonfinite="string")
    except TypeError as exc:
        raise InputError(f"controller metadata is not JSON-serializable: {exc}") from None


def _strings(vals, n, what, default):
    if vals is None:
        return [default(i) for i in range(n)]
    if isinstance(vals, str):
        vals = [vals] * n
    out = [str(v) for v in vals]
    if len(out) != n:
        raise InputError(f"need {n} {what}, got {len(out)}")
    return out


def save_controller(path, C, meta: dict | None = None, input_names=None,
                    output_names=None, *, input_units=None, output_units=None) -> Path:
    """Write a continuous-time controller and its metadata to ``path`` (``.npz``).

    Parameters
    ----------
    path : str or Path
        Target file; ``.npz`` is appended if missing.
    C : control.StateSpace
        Continuous-time controller (nu x ny); sample-free form (discretization happens later).
    meta : dict, optional
        JSON-serializable metadata (numpy scalars/arrays are converted).
    input_names, output_names : sequence of str, optional
        Signal names (default ``e0..``, ``u0..``).
    input_units, output_units : str or sequence of str, optional
        Units of the controller inputs (errors, e.g. ``"m"``) and outputs (``"V"`` for a
        deployable controller, ``"N"`` for one in three-mass model units); a single string
        applies to every signal. Default: not stated (``""``).

    Notes
    -----
    Layout (``numpy.savez``, no pickles): arrays ``A``, ``B``, ``C``, ``D`` (float64), and
    ``meta_json`` (a 0-d unicode array holding a JSON object). The JSON carries
    ``format = "rcrid-controller"``, ``version = 1``, the signal names, the signal units
    (``input_units``, ``output_units``; ``""`` = not stated) and whatever metadata the caller
    passes (fBW, model order, J values, DK history, ...). A plain ``.npz`` with arrays
    ``A, B, C, D`` and optionally ``Ts`` (> 0: discrete, shift form) is read too, with no
    names, units or metadata.
    """
    if isinstance(C, control.TransferFunction):
        C = control.ss(C)
    if not isinstance(C, control.StateSpace):
        raise InputError(f"controller must be a python-control StateSpace, got {type(C).__name__}")
    if not C.isctime():
        raise InputError(f"save_controller stores continuous-time controllers; got dt={C.dt}")
    mats = {k: np.asarray(getattr(C, k), float) for k in "ABCD"}
    for k, v in mats.items():
        if not np.all(np.isfinite(v)):
            raise InputError(f"controller matrix {k} has non-finite entries")
    nu, ny = mats["D"].shape
    doc = {"format": FORMAT, "version": VERSION,
           "input_names": _strings(input_names, ny, "input names", lambda i: f"e{i}"),
           "output_names": _strings(output_names, nu, "output names", lambda i: f"u{i}"),
           "input_units": _strings(input_units, ny, "input units", lambda i: ""),
           "output_units": _strings(output_units, nu, "output units", lambda i: ""),
           "nstates": int(mats["A"].shape[0]), "meta": _meta_json(meta)}
    p = Path(path)
    if p.suffix != ".npz":
        p = p.with_name(p.name + ".npz")
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(f".{p.name}.part")
    with open(tmp, "wb") as fh:  # a file object: savez must not append another ".npz"
        np.savez(fh, **mats, meta_json=np.array(json.dumps(doc)))
    os.replace(tmp, p)
    return p


def read_npz(path, what: str = "controller file", *, max_bytes: int = MAX_BYTES) -> dict:
    """All arrays of an ``.npz`` file (:func:`rcrid.safeio.read_npz`, no unpickling)."""
    from rcrid.safeio import read_npz as _read

    return _read(path, what, max_bytes=max_bytes,
                 reason="a controller of a few hundred states takes well under 10 MiB")


def _matrix(p, k, m, *, strict_float):
    if m.dtype.kind not in ("f", "i", "u") or (strict_float and m.dtype.kind != "f"):
        raise InputError(f"{p}: array '{k}' must hold real numbers, got dtype {m.dtype}")
    return np.asarray(m, dtype=float)


def _check_shapes(p, A, B, Cm, D):
    n = A.shape[0]
    if A.shape != (n, n) or B.shape[0] != n or Cm.shape[1] != n or \
            D.shape != (Cm.shape[0], B.shape[1]):
        raise InputError(f"{p}: inconsistent shapes A{A.shape} B{B.shape} C{Cm.shape} D{D.shape}")
    for k, m in zip("ABCD", (A, B, Cm, D), strict=True):
        if not np.all(np.isfinite(m)):
            raise InputError(f"{p}: non-finite entries in matrix {k}")


def load_controller(path) -> tuple[control.StateSpace, dict]:
    """Read a controller file (the rcrid format or a plain ``A, B, C, D[, Ts]`` ``.npz``).

    Returns
    -------
    C : control.StateSpace
        Continuous time for rcrid files and plain files without ``Ts`` (or ``Ts = 0``),
        discrete (``dt = Ts``) for a plain file with ``Ts > 0``.
    doc : dict
        ``format`` (``"rcrid-controller"`` or ``"plain"``), ``version``, ``input_names``,
        ``output_names`` (lists, ``None`` for a plain file), ``input_units``,
        ``output_units`` (lists of str, ``""`` = not stated), ``meta`` (dict) and ``path``.

    Raises
    ------
    InputError
        Missing file, a folder, empty or truncated file, object arrays, not a controller
        file, unsupported version, inconsistent shapes or non-finite matrices.

    Notes
    -----
    Loading never unpickles (``allow_pickle=False``) and turns every way a file can be wrong
    (missing, a folder, empty, truncated, not a zip archive, object arrays, wrong shapes,
    non-finite entries) into one :class:`rcrid.errors.InputError` naming the file.
    """
    p = Path(path)
    z = read_npz(p, "controller file")
    if "meta_json" not in z:
        return _plain(p, z)
    missing = {"A", "B", "C", "D"} - set(z)
    if missing:
        raise InputError(f"{p}: not an rcrid controller file (missing {sorted(missing)})")
    try:
        doc = json.loads(str(z["meta_json"]))
    except (ValueError, TypeError) as exc:
        raise InputError(f"{p}: metadata 'meta_json' is not valid JSON ({exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise InputError(f"{p}: format tag is not '{FORMAT}'")
    if doc.get("version") != VERSION:
        raise InputError(f"{p}: unsupported controller file version {doc.get('version')!r}")
    mats = {k: z[k] for k in "ABCD"}
    if any(m.ndim != 2 for m in mats.values()):
        raise InputError(f"{p}: matrices must be 2-D float arrays")
    A, B, Cm, D = (_matrix(p, k, mats[k], strict_float=True) for k in "ABCD")
    _check_shapes(p, A, B, Cm, D)
    nu, ny = D.shape
    for key, n in (("input_names", ny), ("output_names", nu)):
        v = doc.get(key)
        if not isinstance(v, list) or len(v) != n or not all(isinstance(s, str) for s in v):
            raise InputError(f"{p}: '{key}' must list {n} names to match the matrix sizes")
    for key, n in (("input_units", ny), ("output_units", nu)):
        v = doc.get(key)
        if v is None:
            doc[key] = [""] * n
        elif not isinstance(v, list) or len(v) != n or not all(isinstance(s, str) for s in v):
            raise InputError(f"{p}: '{key}' must list {n} units to match the matrix sizes")
    if not isinstance(doc.get("meta", {}), dict):
        raise InputError(f"{p}: 'meta' must be a JSON object")
    doc.setdefault("meta", {})
    doc["path"] = str(p)
    C = control.ss(A, B, Cm, D, inputs=doc["input_names"], outputs=doc["output_names"])
    return C, doc


def _plain(p: Path, z: dict):
    missing = [k for k in ("A", "B", "C", "D") if k not in z]
    if missing:
        raise InputError(f"{p}: controller .npz lacks array(s) {', '.join(missing)} (missing "
                         "for an rcrid controller file, or a plain .npz with A, B, C, D and "
                         "optionally Ts)")
    A, B, Cm, D = (np.atleast_2d(_matrix(p, k, z[k], strict_float=False)) for k in "ABCD")
    if any(m.ndim != 2 for m in (A, B, Cm, D)):
        raise InputError(f"{p}: matrices must be 2-D")
    _check_shapes(p, A, B, Cm, D)
    ts = 0.0
    if "Ts" in z:
        t = z["Ts"]
        if t.size != 1 or t.dtype.kind not in "fiu":
            raise InputError(f"{p}: Ts must be one number (s; 0: continuous)")
        ts = float(t.ravel()[0])
    if not np.isfinite(ts) or ts < 0:
        raise InputError(f"{p}: Ts must be >= 0 (0: continuous), got {ts}")
    sys = control.ss(A, B, Cm, D, ts) if ts > 0 else control.ss(A, B, Cm, D)
    nu, ny = D.shape
    doc = {"format": "plain", "version": None, "input_names": None, "output_names": None,
           "input_units": [""] * ny, "output_units": [""] * nu, "meta": {}, "path": str(p)}
    return sys, doc


def output_unit(doc: dict) -> str:
    """The unit of the controller outputs (``""`` when the file does not state it).

    Raises :class:`InputError` when the outputs have different units.
    """
    units = {u for u in doc.get("output_units") or [] if u}
    if not units:
        legacy = (doc.get("meta") or {}).get("units_out")
        units = {legacy} if isinstance(legacy, str) and legacy else set()
    if len(units) > 1:
        raise InputError(f"{doc.get('path', 'controller file')}: controller outputs have "
                         f"different units {sorted(units)}; expected one actuator unit")
    return units.pop() if units else ""


def controller_in_volts(C, doc: dict, *, model_unit: str | None, actuator_gain: float | None):
    """The controller with outputs in V.

    ``model_unit`` is the plant model's input unit for which ``actuator_gain`` (model unit
    per V) converts (``"N"`` for the three-mass system); ``None``: the controller is used as
    stored. The unit rules are in the Notes of :func:`load_for_study`.
    """
    unit = output_unit(doc)
    src = doc.get("path", "controller file")
    if model_unit is None or unit == "V":
        return C
    if unit == "":
        log.warning("%s does not state its output unit; taken as %s (plant model units) and "
                    "divided by the actuator gain %g %s/V", src, model_unit, actuator_gain,
                    model_unit)
        unit = model_unit
    if unit != model_unit:
        raise InputError(f"{src}: controller outputs are in {unit!r}; expected 'V' or "
                         f"{model_unit!r} (converted with the actuator gain)")
    if not (actuator_gain and np.isfinite(actuator_gain) and actuator_gain > 0):
        raise InputError(f"{src}: controller outputs are in {unit!r}; converting them to V "
                         "needs a positive actuator gain")
    return C * (1.0 / float(actuator_gain))


def load_for_study(path, *, shapes, what: str, model_unit: str | None = None,
                   actuator_gain: float | None = None) -> tuple[control.StateSpace, dict]:
    """Read a controller file for a plant: outputs in V, size checked.

    Parameters
    ----------
    path : path
    shapes : collection of (int, int)
        Accepted ``(outputs, inputs)`` sizes.
    what : str
        The plant as named in the size error (e.g. ``"the three-mass study 'x' is 1x1"``).
    model_unit, actuator_gain
        See :func:`controller_in_volts` (``None``: the controller is used as stored).

    Notes
    -----
    :func:`rcrid.cases.load_controller_for_study` gives these from a study's plant case.

    Units. A controller designed on the three-mass model outputs force (N); the deployed one
    outputs volts, ``C_V = C_N / k_act`` with ``deploy.actuator_gain_N_per_V``. The output
    unit is read from ``output_units`` (older files: from ``meta["units_out"]``). A three-mass
    controller whose output unit is not stated is taken to be in the plant model's unit (N),
    with a warning; any other unit is refused. The reticle stage's decoupled commands are
    mapped to the actuators by ``Tu`` and are used as stored.
    """
    C, doc = load_controller(path)
    ny, nu = C.ninputs, C.noutputs
    if (nu, ny) not in set(shapes):
        raise InputError(f"{path}: controller is {nu}x{ny} (outputs x inputs), but {what}")
    if model_unit is not None:
        C = controller_in_volts(C, doc, model_unit=model_unit, actuator_gain=actuator_gain)
    if not C.isctime():
        raise InputError(f"{path}: a discrete controller (Ts = {C.dt}) cannot be used for "
                         "a study (it is discretized at deploy.fs_hz); store it in continuous "
                         "time")
    return C, doc


def find_run_controller(run_dir) -> Path | None:
    """The controller file of a run folder: artifact ``controller`` of ``results.json``,
    else ``artifacts/controller.npz``; ``None`` when the run has none."""
    run_dir = Path(run_dir)
    res = run_dir / "results.json"
    if res.is_file():
        try:
            arts = json.loads(res.read_text(encoding="utf-8")).get("artifacts") or {}
        except (ValueError, AttributeError, UnicodeDecodeError) as exc:
            raise InputError(f"{res}: not a valid results file ({exc})") from None
        rel = arts.get("controller") if isinstance(arts, dict) else None
        if isinstance(rel, str) and rel and (run_dir / rel).is_file():
            return run_dir / rel
        if isinstance(rel, str) and rel and not (run_dir / "artifacts/controller.npz").is_file():
            raise InputError(f"{res} names the controller file {rel}, which does not exist")
    p = run_dir / "artifacts" / "controller.npz"
    return p if p.is_file() else None
