"""Save and load a controller: continuous-time state space plus metadata, in one ``.npz`` file.

Layout (``numpy.savez``, no pickles): arrays ``A``, ``B``, ``C``, ``D`` (float64), and
``meta_json`` (a 0-d unicode array holding a JSON object). The JSON carries
``format = "rcrid-controller"``, ``version = 1``, the signal names and whatever metadata the
caller passes (fBW, model order, J values, DK history, ...). Loading validates everything and
raises :class:`rcrid.errors.InputError` with the reason.
"""

from __future__ import annotations

import json
from pathlib import Path

import control
import numpy as np

from rcrid.errors import InputError

__all__ = ["save_controller", "load_controller", "FORMAT", "VERSION"]

FORMAT = "rcrid-controller"
VERSION = 1


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        if np.iscomplexobj(x):
            return {"real": x.real.tolist(), "imag": x.imag.tolist()}
        return x.tolist()
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if np.isfinite(v) else repr(v)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.bool_,)):
        return bool(x)
    if isinstance(x, complex):
        return {"real": x.real, "imag": x.imag}
    if x is None or isinstance(x, (str, int, bool)):
        return x
    raise InputError(f"metadata value of type {type(x).__name__} is not JSON-serializable")


def save_controller(path, C, meta: dict | None = None, input_names=None,
                    output_names=None) -> Path:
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
    ins = list(input_names) if input_names is not None else [f"e{i}" for i in range(ny)]
    outs = list(output_names) if output_names is not None else [f"u{i}" for i in range(nu)]
    if len(ins) != ny or len(outs) != nu:
        raise InputError(f"need {ny} input names and {nu} output names")
    doc = {"format": FORMAT, "version": VERSION, "input_names": ins, "output_names": outs,
           "nstates": int(mats["A"].shape[0]), "meta": _jsonable(meta or {})}
    p = Path(path)
    if p.suffix != ".npz":
        p = p.with_name(p.name + ".npz")
    p.parent.mkdir(parents=True, exist_ok=True)
    np.savez(p, **mats, meta_json=np.array(json.dumps(doc)))
    return p


def load_controller(path) -> tuple[control.StateSpace, dict]:
    """Read a controller written by :func:`save_controller`.

    Returns
    -------
    C : control.StateSpace (continuous time)
    doc : dict  with keys ``format``, ``version``, ``input_names``, ``output_names``, ``meta``

    Raises
    ------
    InputError
        Missing file, not an rcrid controller file, unsupported version, inconsistent shapes or
        non-finite matrices.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"controller file {p} does not exist")
    try:
        with np.load(p, allow_pickle=False) as z:
            files = set(z.files)
            missing = {"A", "B", "C", "D", "meta_json"} - files
            if missing:
                raise InputError(f"{p}: not an rcrid controller file (missing {sorted(missing)})")
            mats = {k: np.asarray(z[k]) for k in "ABCD"}
            doc = json.loads(str(z["meta_json"]))
    except InputError:
        raise
    except (OSError, ValueError, json.JSONDecodeError) as exc:
        raise InputError(f"{p}: cannot read controller file ({exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise InputError(f"{p}: format tag is not '{FORMAT}'")
    if doc.get("version") != VERSION:
        raise InputError(f"{p}: unsupported controller file version {doc.get('version')!r}")
    A, B, Cm, D = (mats[k] for k in "ABCD")
    if any(m.ndim != 2 for m in (A, B, Cm, D)) or any(
            not np.issubdtype(m.dtype, np.floating) for m in (A, B, Cm, D)):
        raise InputError(f"{p}: matrices must be 2-D float arrays")
    n = A.shape[0]
    nu, ny = D.shape
    if A.shape != (n, n) or B.shape != (n, ny) or Cm.shape != (nu, n):
        raise InputError(f"{p}: inconsistent shapes A{A.shape} B{B.shape} C{Cm.shape} D{D.shape}")
    if not all(np.all(np.isfinite(m)) for m in (A, B, Cm, D)):
        raise InputError(f"{p}: non-finite matrix entries")
    if len(doc.get("input_names", [])) != ny or len(doc.get("output_names", [])) != nu:
        raise InputError(f"{p}: signal names do not match the matrix sizes")
    C = control.ss(A, B, Cm, D, inputs=doc["input_names"], outputs=doc["output_names"])
    return C, doc
